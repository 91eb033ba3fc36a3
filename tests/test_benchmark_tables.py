"""The committed results tables are what their generators make of the committed reports."""

from __future__ import annotations

from pathlib import Path

from tests.bench_helpers import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


_load = load_benchmark


def test_paper_table_md_is_regenerated_from_the_committed_reports(tmp_path, monkeypatch):
    """benchmarks/results/paper_table.md is never edited by hand: rebuilding it from the
    reports' JSON gives the committed file, both parts, each labelled with its task."""
    paper_table = _load("paper_table")
    monkeypatch.setattr(paper_table, "OUT", tmp_path / "paper_table.md")
    paper_table.main()
    text = (tmp_path / "paper_table.md").read_text()
    assert text == (ROOT / "benchmarks" / "results" / "paper_table.md").read_text()
    first, second = text.index("## The paper's task"), text.index("## Our task, beyond")
    assert first < second
    assert "examples/sweeps/paper_table.yaml" in text[second:]


def test_unseen_cities_md_is_regenerated_from_the_committed_evaluations(tmp_path, monkeypatch):
    """benchmarks/results/unseen_cities.md is what its generator makes of the kept evaluation
    JSONs, and its main table is the one docs/cities.md shows."""
    unseen = _load("unseen_cities")
    monkeypatch.setattr(unseen, "OUT", tmp_path / "unseen_cities.md")
    unseen.main()
    text = (tmp_path / "unseen_cities.md").read_text()
    assert text == (ROOT / "benchmarks" / "results" / "unseen_cities.md").read_text()
    docs = (ROOT / "docs" / "cities.md").read_text()
    lines = text.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("| agent | trained on"))
    rows = [line for line in lines[first + 2:lines.index("", first)] if line.startswith("| PPO")]
    assert len(rows) >= 4
    for row in rows:
        assert row in docs, f"docs/cities.md lacks {row}"


def test_unseen_cities_pools_each_seed_on_the_same_test_cities():
    """Every kept evaluation flies the family's test split and the same episodes; the pooled
    unseen-city counts are the sum over seeds of the per-city counts, the paper's left out."""
    unseen = _load("unseen_cities")
    t = unseen.table()
    assert "paper" in t["layouts"] and "paper" not in t["unseen"] and len(t["unseen"]) >= 8
    fam = t["rows"]["family, 8M/ppo-lstm"]
    assert fam["seeds"] == 3
    total = sum(fam["by_layout"][n]["success"]["k"] for n in t["unseen"])
    assert fam["unseen"]["success"]["k"] == total
    assert fam["unseen"]["success"]["n"] + fam["paper"]["success"]["n"] == 3 * fam["episodes"]
    readme = " ".join((ROOT / "README.md").read_text().split())
    for key in ("family, 8M/ppo-lstm", "family, 30M/ppo-lstm",
                "the paper's layout alone, 8M/ppo-lstm"):
        u = t["rows"][key]["unseen"]
        said = f"{100 * u['success']['rate']:.1f} / {100 * u['crash']['rate']:.1f}"
        assert said in readme, f"the README lacks {key}'s {said}"


def test_rule3_reads_e2s_cell_as_the_plan_wrote_it():
    """head_vel_plan.md rule 3: within 5 points of 98.7 blames the task, below 50 % the
    schedule, anything between names no cause; a cell short of the 3 seeds says so."""
    paper_table = _load("paper_table")

    def cell(rate: float, seeds: int = 3) -> dict:
        return {"algo": "ppo-lstm", "success": {"rate": rate}, "seeds": list(range(seeds))}

    assert paper_table.rule3(cell(0.95)).endswith("the task is")
    assert "(-3.7)" in paper_table.rule3(cell(0.95))
    assert paper_table.rule3(cell(0.936)).endswith("names no cause")  # 5.1 points below
    assert "the schedule or its implementation" in paper_table.rule3(cell(0.49))
    assert "names no cause" in paper_table.rule3(cell(0.5))
    assert "on 2 of the plan's 3 seeds" in paper_table.rule3(cell(0.99, seeds=2))
    assert "seeds" not in paper_table.rule3(cell(0.99))


def test_e3_tables_are_regenerated_from_the_kept_evaluations():
    """Each experiment's e3.md table is what benchmarks/e3_table.py makes of the kept
    `uavflow eval --json` outputs and the experiment's report; the E1 page has its table."""
    e3 = _load("e3_table")
    pages = [e3.RESULTS / name / "e3.md" for name in e3.EXPERIMENTS]
    assert pages[0].is_file()
    for name, page in zip(e3.EXPERIMENTS, pages, strict=True):
        if page.is_file():
            text = page.read_text()
            assert e3.updated(name, text) == text, f"python benchmarks/e3_table.py ({name})"
    assert "| PPO+LSTM, pooled | 0-4 | 99.9 / 0.0 (4996 / 5000)" in pages[0].read_text()


def test_rule5_combines_rule2_and_the_fingerprint_as_the_plan_wrote_it():
    paper_table = _load("paper_table")
    assert "**supported**" in paper_table.rule5("head_vel", None)
    assert "**supported**" in paper_table.rule5("head_vel", "head_vel")
    assert "**contradicted**" in paper_table.rule5("head_vel", "paper")
    assert "**contradicted**" in paper_table.rule5("paper", None)
    assert "**undecided**" in paper_table.rule5("default", None)
    assert "**undecided**" in paper_table.rule5("default", "head_vel")
    assert "waits for E4" in paper_table.rule5("head_vel", False)


def test_readme_states_the_rule2_mean_misses_of_paper_table():
    """The README's answer (the mean miss per task, rules 1-2 of head_vel_plan.md) is what
    benchmarks/paper_table.py reads from the committed reports, and rule 5's word with it."""
    import re

    paper_table = _load("paper_table")
    readme = " ".join((ROOT / "README.md").read_text().split())
    said = re.search(r"`default`'s ([\d.]+) points \(`head_vel` ([\d.]+), `paper` ([\d.]+)\)",
                     readme)
    assert said, "README lacks the mean misses"
    misses = {}
    for preset, _, name in paper_table.tasks():
        _, miss = paper_table.rule1(paper_table._report(name))
        misses[preset] = f"{100 * miss:.1f}"
    assert said.groups() == (misses["default"], misses["head_vel"], misses["paper"])
    best = min(misses, key=lambda k: float(misses[k]))
    word = re.search(r"\*\*(\w+)\*\*", paper_table.rule5(best, paper_table._fingerprint()))
    assert f"measured `head_vel` stays {word.group(1)}" in readme


def test_rules_read_a_tasks_v2_rerun_only_once_its_three_agents_are_measured(monkeypatch):
    """A task re-run on today's flow replaces its v1 report in rules 1-2 only when PPO+LSTM,
    PPO and TD3 are all on v2; until then the v2 row is shown and labelled in progress."""
    paper_table = _load("paper_table")

    def doc(*algos: str) -> dict:
        cells = [{"algo": a, "label": a, "seeds": [0], "runs": [{"steps": 1}],
                  "success": {"rate": 0.9, "low": 0.8, "high": 0.95},
                  "crash": {"rate": 0.0, "low": 0.0, "high": 0.01},
                  "per_seed": {"success": [0.9]}} for a in algos]
        return {"cells": cells, "comparisons": [], "sweeps": ["a", "b"]}

    full = doc("ppo-lstm", "ppo", "td3")
    reports = {paper_table.B_V1: full, paper_table.B_V2: doc("ppo-lstm"),
               "head_vel_tuned": full, paper_table.OURS: full}
    monkeypatch.setattr(paper_table, "_report", reports.get)
    chosen = dict((p, n) for p, _, n in paper_table.tasks())
    assert chosen == {"paper": paper_table.B_V1, "head_vel": "head_vel_tuned",
                      "default": paper_table.OURS}
    text = paper_table.headline()
    row = next(line for line in text.splitlines() if "the same sweeps on flow" in line)
    assert "in progress on today's flow" in row and "not decidable yet (PPO, TD3" in row
    assert "Rule 2: " in text
    reports[paper_table.B_V2] = full
    assert dict((p, n) for p, _, n in paper_table.tasks())["paper"] == paper_table.B_V2
    assert "superseded by the row above" in paper_table.headline()


def test_readme_states_what_the_flow_moved_on_the_papers_task():
    """The README's v2-minus-v1 differences for experiment B are paper_table.py's, agent by
    agent (the reading in brackets left out)."""
    import re

    paper_table = _load("paper_table")
    moved = paper_table._flows_moved(paper_table._report(paper_table.B_V2),
                                     paper_table._report(paper_table.B_V1))
    readme = " ".join((ROOT / "README.md").read_text().split())
    pieces = [re.sub(r" \(.*\)$", "", piece) for piece in moved.split("; ")]
    assert len(pieces) >= 2
    said = re.search(r"re-run on v2 with the same specs and seeds \(the row below it\), (.*?) "
                     r"points \(Welch 95 %\)", readme)
    assert said, "README lacks the v2 re-run sentence"
    assert said.group(1) == " and ".join(pieces)
