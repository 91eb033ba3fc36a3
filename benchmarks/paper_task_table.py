"""Write the lead of benchmarks/results/paper_table.md: the paper's task (issue 13).

Everything comes from committed sweep reports (``report.json`` of ``uavflow sweep report``):
experiment C (``memory_ablation/``), D (``lstm_decline/``) and B (``paper_task_tuned/``),
and A (``paper_task_authors/``) once it exists. The part of the file below the marker, our
own task, is ``benchmarks/paper_table.py``'s and is kept as it is.

    .venv/bin/python benchmarks/paper_task_table.py
"""

from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
OUT = RESULTS / "paper_table.md"
MARKER = "<!-- our task: written by benchmarks/paper_table.py from here on -->"
PAPER = {"ppo-lstm": (98.7, 0.1), "ppo": (75.6, 18.6), "td3": (77.4, 14.5)}
NAMES = {"ppo-lstm": "PPO+LSTM", "ppo": "PPO", "td3": "TD3"}


def _pct(x: dict) -> str:
    return f"{100 * x['rate']:.1f} [{100 * x['low']:.1f}, {100 * x['high']:.1f}]"


def _steps(cell: dict) -> str:
    m = max(r["steps"] for r in cell["runs"])
    return f"{m / 1e6:.0f}M" if m >= 1e6 else f"{m / 1e3:.0f}k"


def _row(cell: dict, source: str) -> str:
    per = " / ".join(f"{100 * r:.1f}" for r in cell["per_seed"]["success"])
    sr, cr = PAPER[cell["algo"]]
    return (f"| {NAMES[cell['algo']]} | {len(cell['seeds'])} x {_steps(cell)} | "
            f"{_pct(cell['success'])} ({per}) | {_pct(cell['crash'])} | {sr} / {cr} | "
            f"{source} |")


def _cells(name: str) -> list[dict]:
    path = RESULTS / name / "report.json"
    return json.loads(path.read_text())["cells"] if path.is_file() else []


def _missing_parts(name: str) -> list[str]:
    """The experiment's sweep specs (``examples/sweeps/<name>_*.yaml``) not in its report."""
    path = RESULTS / name / "report.json"
    reported = set(json.loads(path.read_text())["sweeps"]) if path.is_file() else set()
    specs = sorted((RESULTS.parents[1] / "examples" / "sweeps").glob(f"{name}_*.yaml"))
    return [p.stem for p in specs if p.stem not in reported]


def lead() -> str:
    rows = []
    for c in _cells("memory_ablation"):
        if "motion=false" in c["label"]:
            rows.append((c, "C, 5M: `memory_ablation/report.md`"))
    for c in _cells("lstm_decline"):
        if c["label"].startswith("PPO+LSTM (target_kl=null, chunk_len=80)"):
            rows.append((c, "D, today's PPO+LSTM: `lstm_decline/report.md`"))
    tuned = _cells("paper_task_tuned")
    for c in tuned:
        rows.append((c, "B: `paper_task_tuned/report.md`"))
    order = {"ppo-lstm": 0, "ppo": 1, "td3": 2}
    rows.sort(key=lambda r: (order[r[0]["algo"]], max(x["steps"] for x in r[0]["runs"])))
    authors = _cells("paper_task_authors")
    missing = _missing_parts("paper_task_tuned")
    table = "\n".join(_row(c, s) for c, s in rows)
    text = f"""# The paper's table, reproduced: first the paper's task, then ours

## The paper's task (the `paper` env preset: its 12 observations, no velocity, no flow)

The paper's agents and numbers (SR / CR %, at 3000 iterations x 256 episodes, about 61M env
steps) beside ours on the same task, from the issue-13 sweeps (test: 1000 held-out episodes
per seed, eval seed 0, the checkpoint chosen on validation episodes; intervals: Wilson 95 %,
episode noise only; the plan and its decision rules, written before the runs:
`paper_claim_plan.md`). Written by `benchmarks/paper_task_table.py` from the reports' JSON.

### Our tuned agents (the `default` agent presets)

| agent | seeds x env steps | SR % (pooled [95 %], per seed) | CR % | paper SR / CR % | source |
|---|---|---|---|---|---|
{table}

"""
    if missing:
        parts = "parts" if len(missing) > 1 else "part"
        text += (f"Not in the table yet, B's {parts} " + ", ".join(f"`{m}`" for m in missing)
                 + " (`examples/sweeps/<part>.yaml`).\n\n")
    text += "### The authors' schedule (experiment A, the `authors` agent preset)\n\n"
    if authors:
        text += ("| agent | seeds x env steps | SR % (pooled [95 %], per seed) | CR % | "
                 "paper SR / CR % | source |\n|---|---|---|---|---|---|\n")
        text += "\n".join(_row(c, "A: `paper_task_authors/report.md`") for c in authors)
        text += "\n\n"
    else:
        text += ("Not run yet (`examples/sweeps/paper_task_authors_{ppo,td3}.yaml`).\n\n")
    best = max((c for c, _ in rows if c["algo"] == "ppo-lstm"),
               key=lambda c: c["success"]["rate"], default=None)
    if best is not None:
        reached = best["success"]["rate"] * 100 >= PAPER["ppo-lstm"][0]
        text += (f"Our best PPO+LSTM cell: {100 * best['success']['rate']:.1f} % "
                 f"({len(best['seeds'])} x {_steps(best)}), "
                 f"{'at or above' if reached else 'below'} the paper's "
                 f"{PAPER['ppo-lstm'][0]} %. ")
    text += ("Where the failures are is in each report's failure analysis.\n\n")
    return text


def main() -> None:
    text = OUT.read_text() if OUT.exists() else MARKER + "\n"
    body = text[text.index(MARKER):] if MARKER in text else MARKER + "\n\n" + text
    OUT.write_text(lead() + body)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
