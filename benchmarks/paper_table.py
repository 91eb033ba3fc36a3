"""Write benchmarks/results/paper_table.md, the paper's table reproduced, from sweep reports.

Nothing is trained or evaluated here: every figure is read from a committed report's JSON
(``report.json`` of ``uavflow sweep report``). The file has two parts, two experiments:

- **the paper's task** (the `paper` env preset, issue 13): experiments C
  (``memory_ablation/``), D (``lstm_decline/``), B (``paper_task_tuned/``) and A
  (``paper_task_authors/``);
- **our task, beyond the paper** (the `default` env preset, with motion sensors):
  ``paper_table/``, made by one sweep and its report::

    uavflow sweep run examples/sweeps/paper_table.yaml
    uavflow sweep report paper_table --reference --out benchmarks/results/paper_table
    .venv/bin/python benchmarks/keep_sweep.py sweeps/paper_table \\
        benchmarks/results/paper_table/paper_table
    .venv/bin/python benchmarks/paper_table.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from uavflow.sweeps.report import LABELS as NAMES
from uavflow.sweeps.report import pct as _pct

sys.path.insert(0, str(Path(__file__).resolve().parent))
from keep_sweep import FAMILIES_DIRTY  # noqa: E402  (benchmarks/ is not a package)
from paper_claim_rule import verdict  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
OUT = RESULTS / "paper_table.md"
ORDER = {"ppo-lstm": 0, "ppo": 1, "td3": 2}
#: The table's runs before it was a sweep (``uavflow train`` one after another).
EARLIER, EARLIER_COMMIT = "paper_table_runs", "207e166"
COLUMNS = "| agent | seeds x env steps | SR % (pooled [95 %], per seed) | CR % | paper SR / CR % |"
HEADER = COLUMNS + " source |\n|---|---|---|---|---|---|"
#: The paper's table (SR, CR %), for a sweep whose spec states no ``paper`` key: the
#: head_vel specs were frozen without one, and the table is the same for every task.
PAPER = {"ppo-lstm": {"success": 98.7, "crash": 0.1}, "ppo": {"success": 75.6, "crash": 18.6},
         "td3": {"success": 77.4, "crash": 14.5}}


def _paper(cell: dict) -> dict:
    """The paper's SR/CR (%) for a report cell: its spec's, else the paper's table."""
    return cell.get("paper") or PAPER[cell["algo"]]


def _steps(cell: dict) -> str:
    m = max(r["steps"] for r in cell["runs"])
    return f"{m / 1e6:.0f}M" if m >= 1e6 else f"{m / 1e3:.0f}k"


def _row(cell: dict, source: str | None = None) -> str:
    per = " / ".join(f"{100 * r:.1f}" for r in cell["per_seed"]["success"])
    sr, cr = _paper(cell)["success"], _paper(cell)["crash"]
    return (f"| {NAMES[cell['algo']]} | {len(cell['seeds'])} x {_steps(cell)} | "
            f"{_pct(cell['success'])} ({per}) | {_pct(cell['crash'])} | {sr} / {cr} |"
            + (f" {source} |" if source is not None else ""))


def _report(name: str) -> dict | None:
    path = RESULTS / name / "report.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _cells(name: str) -> list[dict]:
    doc = _report(name)
    return doc["cells"] if doc else []


#: Experiment B re-run on today's flow (v2), and the same sweeps on v1 (the table above).
B_V2, B_V1 = "paper_task_tuned_v2", "paper_task_tuned"
#: An experiment re-run on today's built-in flow (v2): its report directory -> the name its
#: sweep specs start with (``examples/sweeps/<experiment>_*.yaml``, the same as on v1).
RERUNS = {B_V2: B_V1}


def _missing_parts(name: str) -> list[str]:
    """The experiment's sweep specs (``examples/sweeps/<name>_*.yaml``) not in its report."""
    doc = _report(name)
    reported = set(doc["sweeps"]) if doc else set()
    prefix = RERUNS.get(name, name)
    specs = sorted((RESULTS.parents[1] / "examples" / "sweeps").glob(f"{prefix}_*.yaml"))
    return [p.stem for p in specs if p.stem not in reported]


def _not_yet(name: str) -> str:
    missing = _missing_parts(name)
    if not missing:
        return ""
    parts = "parts" if len(missing) > 1 else "part"
    return (f"Not in the table yet, the {parts} " + ", ".join(f"`{m}`" for m in missing)
            + " (`examples/sweeps/<part>.yaml`).\n\n")


def paper_task() -> str:
    """The paper's task: our tuned agents (B, C, D), then the authors' schedule (A)."""
    rows = []
    for c in _cells("memory_ablation"):
        if "motion=false" in c["label"]:
            rows.append((c, "C, 5M: `memory_ablation/report.md`"))
    for c in _cells("lstm_decline"):
        if c["label"].startswith("PPO+LSTM (target_kl=null, chunk_len=80)"):
            rows.append((c, "D, today's PPO+LSTM: `lstm_decline/report.md`"))
    rows += [(c, "B: `paper_task_tuned/report.md`") for c in _cells("paper_task_tuned")]
    rows.sort(key=lambda r: (ORDER[r[0]["algo"]], max(x["steps"] for x in r[0]["runs"])))
    title = "The paper's task (the `paper` env preset: its 12 observations, no velocity, no flow)"
    text = f"""## {title}

The paper's agents and numbers (SR / CR %, at 3000 iterations x 256 episodes, about 61M env
steps) beside ours on the same task, from the issue-13 sweeps (test: 1000 held-out episodes
per seed, eval seed 0, the checkpoint chosen on validation episodes; intervals: Wilson 95 %,
episode noise only; the plan and its decision rules, written before the runs:
`paper_claim_plan.md`).

### Our tuned agents (the `default` agent presets)

{HEADER}
{chr(10).join(_row(c, s) for c, s in rows)}

{_not_yet("paper_task_tuned")}### The authors' schedule (experiment A, the `authors` agent preset)

"""
    authors = sorted(_cells("paper_task_authors"), key=lambda c: ORDER[c["algo"]])
    if authors:
        text += HEADER + "\n" + "\n".join(
            _row(c, "A: `paper_task_authors/report.md`") for c in authors) + "\n\n"
        text += _not_yet("paper_task_authors")
    else:
        text += "Not run yet (`examples/sweeps/paper_task_authors_{ppo_lstm,ppo,td3}.yaml`).\n\n"
    best = max((c for c, _ in rows if c["algo"] == "ppo-lstm"),
               key=lambda c: c["success"]["rate"], default=None)
    if best is not None:
        paper_sr = _paper(best)["success"]
        reached = best["success"]["rate"] * 100 >= paper_sr
        text += (f"Our best PPO+LSTM cell on the paper's task: "
                 f"{100 * best['success']['rate']:.1f} % ({len(best['seeds'])} x "
                 f"{_steps(best)}), {'at or above' if reached else 'below'} the paper's "
                 f"{paper_sr} %. ")
    text += "Where the failures are is in each report's failure analysis.\n\n"
    return text + paper_task_v2()


def paper_task_v2() -> str:
    """Experiment B's sweeps re-run on today's built-in flow (v2), beside v1's."""
    text = ("### Experiment B on today's flow (v2)\n\n"
            "The same sweep specs and seeds as B above, trained and tested on today's built-in "
            "records (v2, the grid-scale checkerboard removed: `flow_quality.md`) instead of "
            "v1's, so the test flies v2's held-out record: other episodes as well as another "
            "flow.\n\n")
    doc, old = _report(B_V2), _report(B_V1)
    if doc is None:
        return text + _not_yet(B_V2) + "Not run yet.\n\n"
    cells = sorted(doc["cells"], key=lambda c: ORDER[c["algo"]])
    text += (HEADER + "\n" + "\n".join(_row(c, f"B on v2: `{B_V2}/report.md`") for c in cells)
             + f"\n\n{_made(doc, B_V2)}.\n\n" + _not_yet(B_V2))
    if old is not None:
        text += (f"Today's flow minus v1, mean per-seed test SR (Welch 95 % over seeds): "
                 f"{_flows_moved(doc, old)}.\n\n")
    return text


#: Our task's experiment on today's built-in flow (v2), and the same sweep on v1 before it.
OURS, OURS_V1 = "paper_table_v2", "paper_table"


def _our_rows(doc: dict) -> list[str]:
    cells = sorted(doc["cells"], key=lambda c: ORDER[c["algo"]])
    lines = [COLUMNS, "|---|---|---|---|---|", *(_row(c) for c in cells)]
    return lines + [f"| baseline: {b['name']} | - | {_pct(b['success'])} | {_pct(b['crash'])} | - |"
                    for b in doc["baselines"]]


#: What a report's ``+dirty`` commit held beyond its commit, where a kept report says so.
DIRTY = {OURS: f"`+dirty`: {FAMILIES_DIRTY}"}


def _made(doc: dict, name: str) -> str:
    note = f" ({DIRTY[name]})" if doc["commit"].endswith("+dirty") and name in DIRTY else ""
    runs = ", ".join(f"`{name}/{s}/runs/`" for s in doc["sweeps"])
    return (f"report: `{name}/report.md`, made {doc['created'][:16].replace('T', ' ')} UTC on "
            f"the code of commit `{doc['commit']}`{note}; every trial's small files and "
            f"policy-only selected checkpoint in {runs}")


def _flows_moved(new: dict, old: dict) -> str:
    """Per agent, the v2 sweep's mean per-seed test SR minus the v1 sweep's (Welch 95 %)."""
    from uavflow.flights.stats import welch_contrast

    before = {c["algo"]: c for c in old["cells"]}
    out = []
    for c in sorted(new["cells"], key=lambda c: ORDER[c["algo"]]):
        if c["algo"] in before:
            d = welch_contrast([c["per_seed"]["success"],
                                before[c["algo"]]["per_seed"]["success"]], [1, -1])
            out.append(f"{NAMES[c['algo']]} {100 * d.estimate:+.1f} [{100 * d.low:+.1f}, "
                       f"{100 * d.high:+.1f}] ({verdict(d)})")
    return "; ".join(out)


def our_task() -> str:
    """Our task (the `default` env preset): the ``paper_table`` sweep on today's built-in flow
    (v2), beside the same sweep on the first generator's records (v1)."""
    doc, old = _report(OURS), _report(OURS_V1)
    text = "## Our task, beyond the paper (the `default` env preset, with motion sensors)\n\n"
    if doc is None:
        return text + ("Not run yet on today's flow: `uavflow sweep run "
                       "examples/sweeps/paper_table.yaml`, then `uavflow sweep report "
                       f"paper_table --reference --out benchmarks/results/{OURS}`.\n")
    comps = [f"{c['label']} = {100 * c['estimate']:+.1f} [{100 * c['low']:+.1f}, "
             f"{100 * c['high']:+.1f}] points ({verdict(c)})"
             for c in doc["comparisons"] if c["kind"] == "agents"]
    test = doc["test"]
    text += (f"The same agents with our `default` presets on the same flow, with the motion "
             f"sensors (airspeed, ground velocity, omega) the paper's observations lack: a "
             f"nearly Markov task, so a different experiment from the one above. One sweep, "
             f"`examples/sweeps/paper_table.yaml`, on today's built-in flow "
             f"({_flow_version(OURS)}; {_made(doc, OURS)}). Test: "
             f"{test['episodes']} held-out episodes per seed, eval seed {test['seed']}; the "
             f"baselines fly the same episodes.\n\n" + "\n".join(_our_rows(doc)) + "\n\n")
    if comps:
        text += ("Differences of the mean per-seed test SR (Welch 95 % over seeds): "
                 + "; ".join(comps) + ".\n\n")
    pooled = doc.get("reference_pooled")
    if pooled:
        cls = pooled["classes"]
        text += (f"Feasibility: the optimal reference and the {pooled['trials']} trials' "
                 f"successes prove {cls['feasible']} of the {pooled['episodes']} test "
                 f"episodes feasible ({cls['undecided']} undecided, {cls['infeasible']} "
                 f"infeasible).\n\n")
    if old is not None:
        text += (f"### The same sweep on the first generator's records (v1)\n\n"
                 f"Before the built-in flow's grid-scale checkerboard was removed "
                 f"(`flow_quality.md`), the same spec and seeds gave ({_made(old, OURS_V1)}; "
                 f"test on v1's held-out record, so other episodes):\n\n"
                 + "\n".join(_our_rows(old)) + "\n\n"
                 f"Today's flow minus v1, mean per-seed test SR (Welch 95 % over seeds): "
                 f"{_flows_moved(doc, old)}.\n\n")
        text += earlier(sorted(old["cells"], key=lambda c: ORDER[c["algo"]]))
    return text + (f"Learning curves: ![SR per cell]({OURS}/cells.png)\n\n"
                   "Commands:\n\n```\nuavflow sweep run examples/sweeps/paper_table.yaml\n"
                   "uavflow sweep report paper_table --reference --out "
                   f"benchmarks/results/{OURS}\n.venv/bin/python benchmarks/paper_table.py"
                   "\n```\n")


#: The three tasks of the headline: (env preset, label, its experiment's report directories,
#: today's flow first, then the same experiment on v1).
RUNS_OF = (("paper", "the paper's text", (B_V2, B_V1)),
           ("head_vel", "the authors' code", ("head_vel_tuned",)),
           ("default", "ours", (OURS, OURS_V1)))


def _complete(name: str) -> bool:
    doc = _report(name)
    return doc is not None and {c["algo"] for c in doc["cells"]} >= set(ORDER)


def tasks() -> list[tuple[str, str, str]]:
    """Per task, the report that rules 1-2 read: its newest flow's, once all three agents are
    measured on it, else the newest that has them all (else the newest there is)."""
    out = []
    for preset, label, names in RUNS_OF:
        chosen = next((n for n in names if _complete(n)),
                      next((n for n in names if _report(n) is not None), names[0]))
        out.append((preset, label, chosen))
    return out
#: The built-in records' cache keys by generator version (a kept run's config names its key).
FLOWS = {"urban_1881fbcb854c": "v1", "urban_5aa473b319f8": "v2"}
CLOSE = 0.05  # head_vel_plan.md rule 1: within 5 points of the paper


def _flow_version(name: str) -> str:
    """The built-in generator version that the experiment's kept runs flew."""
    found = set()
    for config in (RESULTS / name).glob("**/runs/*/config.json"):
        text = config.read_text()
        found |= {v for key, v in FLOWS.items() if key in text}
    return "/".join(sorted(found)) or "unknown"


def _contrast(doc: dict, first: str, second: str) -> dict | None:
    for c in doc["comparisons"]:
        names = [n.split(" [")[0] for n in c["cells"]]
        if c["kind"] == "agents" and names == [NAMES[first], NAMES[second]]:
            return c
    return None


def rule1(doc: dict) -> tuple[str, float | None]:
    """head_vel_plan.md's rules 1 and 2 on one task's report: the verdict in words, and the
    mean |SR - paper| over the three agents (None until all three are measured)."""
    cells = {c["algo"]: c for c in doc["cells"]}
    missing = [NAMES[a] for a in ORDER if a not in cells]
    misses = {a: c["success"]["rate"] - _paper(c)["success"] / 100 for a, c in cells.items()}
    said = ", ".join(f"{NAMES[a]} {100 * m:+.1f}" for a, m in sorted(
        misses.items(), key=lambda x: ORDER[x[0]]))
    if missing:
        return (f"not decidable yet ({', '.join(missing)} not measured); SR minus the "
                f"paper's, points: {said}"), None
    near = all(abs(m) <= CLOSE for m in misses.values())
    lstm_ppo, ppo_td3 = _contrast(doc, "ppo-lstm", "ppo"), _contrast(doc, "ppo", "td3")
    order = (lstm_ppo is not None and lstm_ppo["low"] > 0 and ppo_td3 is not None
             and (ppo_td3["low"] <= 0 <= ppo_td3["high"] or abs(ppo_td3["estimate"]) <= CLOSE))
    mean_miss = sum(abs(m) for m in misses.values()) / len(misses)
    word = "reproduced" if near and order else "not reproduced"
    why = [] if near else ["an agent misses by more than 5 points"]
    why += [] if order else ["the order PPO+LSTM > PPO ~ TD3 does not hold"]
    return (f"{word}{' (' + '; '.join(why) + ')' if why else ''}; SR minus the paper's, "
            f"points: {said}; mean miss {100 * mean_miss:.1f}"), mean_miss


def _fingerprint() -> str | None | bool:
    """E4's verdict (rule 4): the task it favours, None when inconclusive, False when not run."""
    path = RESULTS / "return_fingerprint.json"
    if not path.is_file():
        return False
    return json.loads(path.read_text())["rule4"]["favoured"]


def rule5(best: str, favoured: str | None | bool) -> str:
    """head_vel_plan.md's rule 5, the verdict on the hypothesis that the paper's table was
    measured on `head_vel`, from rule 2's best task and E4's verdict."""
    if favoured is False:
        return "Rule 5 (the verdict on the hypothesis) waits for E4 (`return_fingerprint.py`)."
    e4 = f"E4 favours `{favoured}`" if favoured else "E4 is inconclusive"
    if best == "paper" or favoured == "paper":
        word = "contradicted"
    elif best == "head_vel":
        word = "supported"
    else:
        word = "undecided"
    return (f"Rule 5, the hypothesis that the paper's table was measured on `head_vel`: "
            f"**{word}** (rule 2's best task is `{best}`; {e4}; `head_vel_plan.md`: supported "
            "when `head_vel` wins rule 2 and E4 does not favour `paper`, contradicted when "
            "`paper` wins rule 2 or E4 favours it, undecided otherwise).")


def headline() -> str:
    """The three tasks by the three agents, the paper's numbers above, and the plan's reading."""
    lines = ["| task (env preset) | flow | PPO+LSTM | PPO | TD3 | reading (head_vel_plan.md "
             "rules 1-2) | report |", "|---|---|---|---|---|---|---|",
             "| the paper's figures | the authors' DNS | " + " | ".join(
                 f"{PAPER[a]['success']} / {PAPER[a]['crash']}" for a in ORDER)
             + " | | the paper |"]
    best: list[tuple[float, str]] = []
    counted = tasks()
    rows = []
    for (preset, label, names), (_, _, chosen) in zip(RUNS_OF, counted, strict=True):
        rows.append((preset, label, chosen, ""))
        for name in names:
            if name != chosen and _report(name) is not None:
                newer = names.index(name) < names.index(chosen)
                plural = "s" * (len(_report(name)["sweeps"]) > 1)
                rows.append((preset, f"{label}, the same sweep{plural} on flow "
                             f"{_flow_version(name)}", name,
                             "in progress on today's flow, not read until its three agents are "
                             "measured; " if newer else
                             "superseded by the row above (today's flow); "))
    for preset, label, name, role in rows:
        doc = _report(name)
        if doc is None:
            lines.append(f"| {label} (`{preset}`) | | not yet measured | not yet measured | "
                         f"not yet measured | | `{name}/` |")
            continue
        cells = {c["algo"]: c for c in doc["cells"]}
        sr = [(f"{_pct(cells[a]['success'])} / {100 * cells[a]['crash']['rate']:.1f}"
               f" ({len(cells[a]['seeds'])} x {_steps(cells[a])})") if a in cells
              else "not yet measured" for a in ORDER]
        reading, miss = rule1(doc)
        if role:
            reading = role + reading
        elif miss is not None:
            best.append((miss, preset))
        lines.append(f"| {label} (`{preset}`) | built-in {_flow_version(name)} | "
                     f"{' | '.join(sr)} | {reading} | `{name}/report.md` |")
    text = ("## The headline: the paper's table on three tasks\n\n"
            "SR [Wilson 95 %] / CR %, pooled over seeds (seeds x env steps in brackets), on 1000 "
            "held-out "
            "test episodes per seed, each run's checkpoint chosen on validation episodes. The "
            "rules are those of `head_vel_plan.md`, written before its runs: a task reproduces "
            "the table when every agent lies within 5 points of the paper's SR and PPO+LSTM > "
            "PPO ~ TD3 (Welch 95 % over seeds); the task with the smallest mean miss reproduces "
            "it best. The flow column names the built-in generator version each experiment "
            "flew (v1 had the grid-scale checkerboard, `flow_quality.md`): rows on different "
            "versions are different flows as well as different tasks.\n\n"
            + "\n".join(lines) + "\n\n")
    if len(best) == len(counted):
        miss, preset = min(best)
        versions = {_flow_version(name) for _, _, name in counted}
        text += (f"Rule 2: `{preset}` reproduces the table best, missing by "
                 f"{100 * miss:.1f} points on average"
                 + (f" (the tasks' rows are on flows {' and '.join(sorted(versions))}: a "
                    "comparison across flows as well as tasks until every row is on one)"
                    if len(versions) > 1 else "") + ".\n\n")
        text += rule5(preset, _fingerprint()) + "\n\n"
    else:
        text += ("Rule 2 waits for all three tasks with all three agents: "
                 + ", ".join(f"`{p}`" for p, _, _ in counted if p not in {q for _, q in best})
                 + " incomplete.\n\n")
    return text


def head_vel_task() -> str:
    """The authors' code's task (`head_vel`, issue 27 E1): our tuned agents."""
    title = "The authors' code's task (the `head_vel` env preset: commanded heading and airspeed)"
    cells = sorted(_cells("head_vel_tuned"), key=lambda c: ORDER[c["algo"]])
    text = (f"## {title}\n\nExperiment E1 of `head_vel_plan.md` (written before the runs): "
            "our tuned (`default`) agent presets on the task that the authors' training script "
            "trains, every training episode from frame 0; selection and test on the held-out "
            "record from drawn start frames, as for the other tasks.\n\n")
    if not cells:
        return text + _not_yet("head_vel_tuned") + "Not run yet.\n\n"
    text += HEADER + "\n" + "\n".join(
        _row(c, "E1: `head_vel_tuned/report.md`") for c in cells) + "\n\n"
    return text + _not_yet("head_vel_tuned") + head_vel_authors()


#: E2's report directory, and its planned seeds (head_vel_plan.md: 3).
E2, E2_SEEDS = "head_vel_authors", 3


def rule3(cell: dict) -> str:
    """head_vel_plan.md's rule 3 on E2's PPO+LSTM cell, in words."""
    sr, paper = cell["success"]["rate"], _paper(cell)["success"] / 100
    seeds = len(cell["seeds"])
    part = "" if seeds >= E2_SEEDS else f" (on {seeds} of the plan's {E2_SEEDS} seeds)"
    if abs(sr - paper) <= CLOSE:
        return (f"within 5 points of the paper's {100 * paper:.1f} ({100 * (sr - paper):+.1f})"
                f"{part}: the schedule is not what made the table unreachable on `paper`; "
                "the task is")
    if sr < 0.5:
        return (f"below 50 %{part}: the schedule or its implementation is the problem, "
                "whatever the task")
    return (f"{100 * (sr - paper):+.1f} points from the paper's {100 * paper:.1f} and above "
            f"50 %{part}: neither of the rule's cases, so it names no cause")


def head_vel_authors() -> str:
    """E2: the authors' code's schedule (the `authors-code` agent preset) on `head_vel`."""
    text = ("### The authors' code's schedule (E2, the `authors-code` agent preset)\n\n"
            "The corrected authors' schedule (one Adam at 1e-4, the padded loss, their GAE "
            "indexing with a terminal timeout, gymnasium's running observation normaliser; "
            "`docs/training.md`) on the same task, tested alike.\n\n")
    doc = _report(E2)
    if doc is None:
        return text + _not_yet(E2) + "Not run yet.\n\n"
    cells = sorted(doc["cells"], key=lambda c: ORDER[c["algo"]])
    text += HEADER + "\n" + "\n".join(_row(c, f"E2: `{E2}/report.md`") for c in cells) + "\n\n"
    text += "".join(f"Rule 3: {rule3(c)}. What the reading rests on: on `paper` the schedule "
                    "ran as the text gives it (experiment A, `authors-text`); `authors-code` "
                    "itself was not run on `paper`.\n\n"
                    for c in cells if c["algo"] == "ppo-lstm")
    return text + _not_yet(E2)


def earlier(cells: list[dict]) -> str:
    """The same table trained one run after another by the script this one replaced (its
    runs and their tests kept in ``paper_table_runs/``), and the sweep minus it per agent."""
    from uavflow.flights.stats import welch_contrast

    rows = []
    for c in cells:
        tests = sorted((RESULTS / EARLIER / c["algo"]).glob(
            "*/eval/paper_table-selected-n1000-s0.json"))
        if not tests:
            continue
        rates = [json.loads(t.read_text())["summary"]["rates"] for t in tests]
        old = [r["success"]["rate"] for r in rates]
        crash = sum(r["crash"]["k"] for r in rates) / sum(r["crash"]["n"] for r in rates)
        d = welch_contrast([c["per_seed"]["success"], old], [1, -1])
        rows.append(f"{NAMES[c['algo']]} {100 * sum(old) / len(old):.1f} / {100 * crash:.1f} "
                    f"(per seed {' / '.join(f'{100 * x:.1f}' for x in old)}; sweep minus "
                    f"earlier {100 * d.estimate:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}]"
                    f", {verdict(d)})")
    if not rows:
        return ""
    return (f"The same nine runs trained one after another by the script this sweep replaced, "
            f"on the code of commit `{EARLIER_COMMIT}` (before the issue-14 speed-ups of "
            f"PPO+LSTM's network and TD3's update, which change their arithmetic; PPO's is "
            f"unchanged and its runs are bit-identical), kept in `{EARLIER}/` with their "
            f"tests, SR / CR %: " + "; ".join(rows) + ".\n\n")


def main() -> None:
    from uavflow.io import atomic_write_text

    text = ("# The paper's table on three tasks: the paper's text, the authors' code, ours\n\n"
            "Written by `benchmarks/paper_table.py` from the committed sweep reports' JSON "
            "(nothing here is hand-edited).\n\n" + headline() + paper_task() + head_vel_task()
            + our_task())
    atomic_write_text(OUT, text)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
