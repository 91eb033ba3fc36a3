"""Pooling over seeds and the report's markdown: the main table, the comparisons and their
reading, the runs, the sections, and the JSON of the cells."""

from __future__ import annotations

import json
import os
import platform
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavflow.sweeps.report.runs import ALGOS, DROP_WINDOW, REACH, EvalPlan


def pct(r: dict[str, Any]) -> str:
    return f"{100 * r['rate']:.1f} [{100 * r['low']:.1f}, {100 * r['high']:.1f}]"


def pooled(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """All seeds' episodes as one sample: its rate (= the mean over seeds, equal n) and its
    Wilson interval (episode noise only; the seed spread is shown separately)."""
    from uavflow.evaluate import wilson_interval

    k, n = sum(r[key]["k"] for r in rows), sum(r[key]["n"] for r in rows)
    low, high = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": k / n, "low": low, "high": high}


@dataclass
class Cell:
    """One line of the main table: the runs of one (algo, overrides[, flow]) over seeds."""

    label: str
    algo: str
    rows: list[dict[str, Any]]
    overrides: dict[str, Any] = field(default_factory=dict)
    flow: str | None = None
    trials: list[str] = field(default_factory=list)
    env_kind: str = "urban"
    #: The published (SR %, CR %) of this agent that the sweep's spec prints beside ours
    #: (its ``paper`` key), None where it states none.
    paper: tuple[float, float] | None = None


def git_commit() -> str:
    """The commit of the code making the report (``+dirty`` when code, not results or
    figures, changed), wherever the command is run."""
    from uavflow.runs.trainer import git_commit as commit

    return commit(short=True, ignore=("benchmarks/results", "docs/figures")) or "unknown"


def machine() -> str:
    return (f"{platform.node()}, {os.cpu_count()} CPUs, "
            f"{platform.processor() or platform.machine()}")


def main_table(cells: list[Cell], baselines: list[dict[str, Any]]) -> list[str]:
    """The "mean over seeds" table: pooled SR/CR, the paper's (where the sweep's spec states
    them, else "-"), and the per-seed rates."""
    lines = [
        "| agent | seeds | env steps / seed | SR % (ours) | CR % (ours) | SR % (paper) "
        "| CR % (paper) | SR per seed (0 / 1 / ...) | CR per seed |",
        "|---|---:|---:|---|---|---:|---:|---|---|",
    ]
    for cell in cells:
        paper = cell.paper or ("-", "-")
        mine = sorted(cell.rows, key=lambda r: r["seed"])
        if not mine:
            lines.append(f"| {cell.label} | 0 | - | not run | not run | {paper[0]} | "
                         f"{paper[1]} | | |")
            continue
        steps = sorted({r["steps"] for r in mine})
        sr, cr = pooled(mine, "success"), pooled(mine, "crash")
        per_seed = {key: " / ".join(f"{100 * r[key]['rate']:.1f}" for r in mine)
                    for key in ("success", "crash")}
        lines.append(
            f"| {cell.label} | {len(mine)} | {', '.join(f'{s:,}' for s in steps)} | {pct(sr)} "
            f"| {pct(cr)} | {paper[0]} | {paper[1]} | "
            f"{per_seed['success']} | {per_seed['crash']} |")
    for b in baselines:
        rates = b["doc"]["summary"]["rates"]
        group = f" ({b['group']})" if b["group"] else ""
        lines.append(f"| baseline: {b['name']}{group} | - | - | {pct(rates['success'])} | "
                     f"{pct(rates['crash'])} | - | - | | |")
    return lines


def run_path(run: Path, base: Path | None) -> str:
    """A run's folder as the report names it: relative to ``base`` (the sweep folder, or the
    folder holding several sweeps) where it lies inside it."""
    if base is not None:
        try:
            return Path(run).resolve().relative_to(base.resolve()).as_posix()
        except ValueError:
            pass
    return str(run)


def runs_table(cells: list[Cell], base: Path | None = None) -> list[str]:
    """Every run: each test (selected and best), steps, time, and the commit it trained at;
    run folders relative to ``base`` (:func:`run_path`)."""
    lines = ["| agent | seed | env steps | train time (s) | checkpoint | SR % | CR % "
             "| mean return | run | trained at |", "|---|---:|---:|---:|---|---|---|---:|---|---|"]
    for cell in cells:
        for r in sorted(cell.rows, key=lambda r: r["seed"]):
            partial = " (partial: still training or stopped)" if r["partial"] else ""
            for name, doc in r["tests"].items():
                rates = doc["summary"]["rates"]
                which = (f"selected = `{doc['chosen']}`" if name == "selected"
                         else doc["pilot"]["checkpoint"])
                lines.append(f"| {cell.label} | {r['seed']} | {r['steps']:,}{partial} "
                             f"| {r['train_s']:.0f} | {which} | {pct(rates['success'])} "
                             f"| {pct(rates['crash'])} | {doc['summary']['return']['mean']:.2f} "
                             f"| `{run_path(r['run'], base)}` | `{r['commit']}` |")
    return lines


def reading(c: Any) -> str:
    """Where the Welch 95% interval of a :class:`~uavflow.evaluate.Contrast` lies: above 0
    "higher", below 0 "lower", else "unresolved" (an experiment's own decision rule, such as
    ``benchmarks/paper_claim_rule.py``, reads the same numbers in its own way)."""
    if c.df is None:
        return "unresolved (a side has < 2 seeds)"
    if c.low > 0:
        return "higher"
    if c.high < 0:
        return "lower"
    return "unresolved"


def _seed_rates(cell: Cell) -> list[float]:
    return [r["success"]["rate"] for r in sorted(cell.rows, key=lambda r: r["seed"])]


def comparisons(cells: list[Cell]) -> list[dict[str, Any]]:
    """Differences of mean per-seed test SR, with Welch 95% intervals: every two agents on
    the same settings, the same agent on two settings that differ in one key, and for every
    2 x 2 (two agents x a key with two values) the interaction (how much the agents'
    difference changes with the key)."""
    from uavflow.evaluate import welch_contrast

    done = [c for c in cells if c.rows]
    by_key = {(c.algo, json.dumps(c.overrides, sort_keys=True), c.flow): c for c in done}
    out: list[dict[str, Any]] = []

    def add(kind: str, label: str, groups: list[Cell], weights: list[float]) -> None:
        c = welch_contrast([_seed_rates(g) for g in groups], weights)
        out.append({"kind": kind, "label": label, "cells": [g.label for g in groups],
                    "weights": weights, "seeds": [len(g.rows) for g in groups],
                    **c.as_dict(), "reading": reading(c)})

    order = {a: i for i, a in enumerate(ALGOS)}
    same_setting = []  # (cell, cell) of one agent whose settings differ in one key
    for i, a in enumerate(done):
        for b in done[i + 1:]:
            if a.overrides == b.overrides and a.flow == b.flow and a.algo != b.algo:
                first, second = sorted((a, b), key=lambda c: order.get(c.algo, 99))
                add("agents", f"{first.label} - {second.label}", [first, second], [1, -1])
            elif a.algo == b.algo and a.flow == b.flow and _differ_in_one(a, b):
                same_setting.append((a, b))
                add("setting", f"{b.label} - {a.label}", [b, a], [1, -1])
    for c0, c1 in same_setting:  # the interaction with every other agent run on both
        for other in sorted({c.algo for c in done} - {c0.algo},
                            key=lambda x: order.get(x, 99)):
            if order.get(other, 99) < order.get(c0.algo, 99):
                continue  # each pair of agents once, the first in ALGOS order leading
            d0 = by_key.get((other, json.dumps(c0.overrides, sort_keys=True), c0.flow))
            d1 = by_key.get((other, json.dumps(c1.overrides, sort_keys=True), c1.flow))
            if d0 is not None and d1 is not None:
                add("interaction", f"({c1.label} - {d1.label}) - ({c0.label} - {d0.label})",
                    [c1, d1, c0, d0], [1, -1, -1, 1])
    return out


def _differ_in_one(a: Cell, b: Cell) -> bool:
    """The two cells set the same keys and differ in the value of exactly one."""
    return set(a.overrides) == set(b.overrides) and sum(
        a.overrides[k] != b.overrides[k] for k in a.overrides) == 1


def comparisons_table(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    lines = ["| comparison | seeds | difference of mean SR (points) | Welch 95% interval | "
             "df | reading (interval against 0) |", "|---|---|---:|---|---:|---|"]
    for r in rows:
        df = "-" if r["df"] is None else f"{r['df']:.1f}"
        lines.append(f"| {r['label']} | {' / '.join(map(str, r['seeds']))} "
                     f"| {100 * r['estimate']:+.1f} | [{100 * r['low']:+.1f}, "
                     f"{100 * r['high']:+.1f}] | {df} | {r['reading']} |")
    return lines


def _mean_and_seeds(values: list[float | None]) -> str:
    got = [v for v in values if v is not None]
    if not got:
        return "-"
    return (f"{100 * sum(got) / len(got):.1f} ("
            + " / ".join("-" if v is None else f"{100 * v:.1f}" for v in values) + ")")


def _steps(n: int) -> str:
    return f"{n / 1e6:.1f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def reach_text(values: list[int | None]) -> str:
    """Env steps to the first training-time SR >= REACH: the median over seeds (a seed that
    never got there counts as beyond every other), the range, and the seeds not reached."""
    got = sorted(v for v in values if v is not None)
    if not got:
        return "not reached"
    missed = len(values) - len(got)
    ranked = got + [None] * missed
    mid = ranked[(len(ranked) - 1) // 2], ranked[len(ranked) // 2]
    median = ("not reached" if None in mid
              else _steps(mid[0]) if mid[0] == mid[1] else _steps((mid[0] + mid[1]) // 2))
    span = f"{_steps(got[0])}-{_steps(got[-1])}" if len(got) > 1 else _steps(got[0])
    return f"{median} ({span}" + (f"; {missed} not reached)" if missed else ")")


def stability_table(cells: list[Cell]) -> list[str]:
    """Per cell: the selected checkpoint's validation SR, the late-training drop, mean and
    per seed, and the env steps until the training-time SR first reaches REACH."""
    lines = ["| agent | seeds | validation SR % of the selected checkpoint, mean (per seed) "
             f"| late drop, points: best minus last {DROP_WINDOW}-evaluation moving average of "
             "the training-time SR, mean (per seed) | env steps to the first training-time "
             f"SR >= {100 * REACH:.0f} %, median (range) |", "|---|---:|---|---|---|"]
    for cell in cells:
        rows = sorted(cell.rows, key=lambda r: r["seed"])
        if rows:
            lines.append(f"| {cell.label} | {len(rows)} "
                         f"| {_mean_and_seeds([r['validation'] for r in rows])} "
                         f"| {_mean_and_seeds([r['late_drop'] for r in rows])} "
                         f"| {reach_text([r['reach'] for r in rows])} |")
    return lines


def reference_section(analyses: list[tuple[Cell, dict[str, Any]]],
                      pooled: dict[str, Any] | None = None) -> list[str]:
    if not analyses:
        return []

    def stat(x: dict[str, Any]) -> str:
        if not x.get("n"):
            return "-"
        return f"{x['median']:.2f} / {x['mean']:.2f} ({x['n']})"

    lines = ["## Against the optimal reference", "",
             "Each test episode's bounds from `uavflow.reference` (pilot-free: the same for "
             "every agent): feasible = an optimised open-loop flight reached the target in the "
             "real env, infeasible = the level-set front cannot reach it within the horizon, "
             "else undecided. The agent's own successes also prove their episodes feasible, so "
             "its failures are split by the class that is left. Feasible is dynamic: the "
             "proving flights know the flow (open loop) or are other policies' (other sensors), "
             "so it does not prove an episode solvable from this agent's observations. "
             "T_RL / T_upper in env steps, on its successes whose episode has a certified "
             "flight.", "",
             "| agent | test episodes | reference: feasible / infeasible / undecided "
             "| failures on feasible / infeasible / undecided episodes "
             "| T_RL / T_upper: median / mean (successes) |", "|---|---:|---|---|---|"]
    for cell, a in analyses:
        rc, fc = a["reference_classes"], a["failures_by_class"]
        lines.append(f"| {cell.label} | {a['episodes']} | {rc['feasible']} / "
                     f"{rc['infeasible']} / {rc['undecided']} | {fc['feasible']} / "
                     f"{fc['infeasible']} / {fc['undecided']} | "
                     f"{stat(a['t_rl_over_t_upper'])} |")
    lines.append("")
    if pooled:
        c, n = pooled["classes"], pooled["episodes"]
        lines += [f"With any of the {pooled['trials']} trials' successes as proof as well: "
                  f"{c['feasible']} of the {n} test episodes are certainly feasible, "
                  f"{c['infeasible']} certainly infeasible, {c['undecided']} undecided: an SR "
                  f"of {c['feasible'] / n:.1%} is known to be attainable on them"
                  + (f", above {(n - c['infeasible']) / n:.1%} none is" if c["infeasible"]
                     else "") + ".", ""]
    return lines


def failures_section(analyses: list[tuple[Cell, dict[str, Any], dict[str, Any]]],
                     figure: Path | None) -> list[str]:
    from uavflow.evaluate.failures import FAILURE_HEADER, failure_row

    if not analyses:
        return []
    lines = ["## Where the failures are", "",
             "Each cell's test episodes pooled over seeds (the tested checkpoint of each run). "
             "Out of bounds is split by the domain edge the UAV left by (ground = below the "
             "floor), crashes by the building hit (numbered by x), timeouts by the distance "
             "left to the target's edge (h) at the end; the worst bin is the part of the "
             "target area (4 x 2 bins over the targets' extent) with the highest failure "
             "rate.", "", FAILURE_HEADER,
             *(failure_row(cell.label, a) for cell, _, a in analyses)]
    if figure is not None:
        lines += ["", f"Failed paths and failure rate by target position: "
                      f"![failures]({figure.name})"]
    return [*lines, ""]


def method_text(plan: EvalPlan, what: str) -> str:
    return (
        f"Test: {plan.episodes} episodes on {what}, eval seed {plan.seed}, {plan.num_envs} "
        "sub-envs, deterministic (mean) actions. All policies and baselines fly the same test "
        "episodes. Intervals: Wilson 95%. Checkpoint: `selected` (`uavflow select`: the "
        f"{plan.candidates} checkpoints with the best 100-episode training-time scores, eval "
        f"seed 1000003, plus `last`, re-flown on {plan.select_episodes} validation episodes, "
        "seed 2000003; the winner is tested). Three disjoint episode sets, so the choice never "
        "sees the test. `best` (the top training-time score alone) is shown beside it per run: "
        "on a plateau the maximum of ~300 noisy 100-episode scores is mostly luck.")


def markdown(title: str, plan: EvalPlan, cells: list[Cell], baselines: list[dict[str, Any]],
             figure: Path | None, commands: list[str], what: str,
             failures: list[str] | None = None, cell_figure: Path | None = None,
             base: Path | None = None) -> str:
    """The whole report as markdown (the layout of ``benchmarks/results/paper_table.md``);
    run folders relative to ``base``."""
    rows = [r for c in cells for r in c.rows]
    lines = [
        f"# {title}", "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; commit `{git_commit()}`; machine: {machine()}"
        " (shared by several users, so times are noisy).", "",
        method_text(plan, what), "",
        "## Mean over seeds", "",
        *main_table(cells, baselines),
        "", "Mean over seeds = the pooled rate of all seeds' episodes (equal episode "
        "counts); its interval counts episode noise only.", "",
    ]
    if cell_figure is not None:
        lines += [f"Training-time evaluation SR (100 episodes, seed 1000003) against env "
                  f"steps, per cell: the mean over seeds, the band from the lowest to the "
                  f"highest seed: ![SR per cell]({cell_figure.name})", ""]
    compared = comparisons_table(comparisons(cells))
    if compared:
        lines += [
            "## Comparisons", "",
            "Differences of the mean per-seed test SR (each seed's 1000 test episodes give "
            "one value), with Welch 95% intervals over seeds; the reading says where the "
            "interval lies: above 0 = higher, below 0 = lower, else unresolved.", "",
            *compared, ""]
    if any(r["validation"] is not None or r["late_drop"] is not None for r in rows):
        lines += ["## Selection and late-training drop", "",
                  "Validation episodes only (never the test): the validation SR of each "
                  "run's selected checkpoint, and how far its training-time SR fell from its "
                  "best by the end of training.", "", *stability_table(cells), ""]
    where = " (run folders relative to the sweep's folder)" if base is not None else ""
    lines += [*(failures or []), "## Runs", "", f"Every trained trial{where}.", "",
              *runs_table(cells, base)]
    if len({r["flow"] for r in rows}) > 1:
        lines += ["", "**Warning:** the runs were evaluated on different flow records."]
    if figure is not None:
        lines += ["", f"Learning curves (uavflow compare): ![learning curves]({figure.name})"]
    lines += ["", "## Commands", "", "```", *commands, "```", ""]
    return "\n".join(lines)


def _json_rate(r: dict[str, Any]) -> dict[str, Any]:
    return {k: r[k] for k in ("k", "n", "rate", "low", "high")}


def row_json(r: dict[str, Any]) -> dict[str, Any]:
    return {"run": str(r["run"]), "seed": r["seed"], "steps": r["steps"],
            "partial": r["partial"], "train_s": r["train_s"], "commit": r["commit"],
            "checkpoint": r["checkpoint"], "validation_success": r["validation"],
            "late_drop": r["late_drop"], "reach_steps": r["reach"],
            "success": _json_rate(r["success"]),
            "crash": _json_rate(r["crash"]), "return": r["return"],
            "tests": {name: {"checkpoint": d["pilot"]["checkpoint"],
                             "chosen": d.get("chosen"),
                             "success": _json_rate(d["summary"]["rates"]["success"]),
                             "crash": _json_rate(d["summary"]["rates"]["crash"]),
                             "return": d["summary"]["return"]["mean"]}
                      for name, d in r["tests"].items()}}


def cells_json(cells: list[Cell], baselines: list[dict[str, Any]]) -> dict[str, Any]:
    out = []
    for c in cells:
        rows = sorted(c.rows, key=lambda r: r["seed"])
        entry: dict[str, Any] = {"label": c.label, "algo": c.algo, "overrides": c.overrides,
                                 "flow": c.flow, "trials": c.trials,
                                 "paper": dict(zip(("success", "crash"), c.paper, strict=True))
                                 if c.paper else None,
                                 "runs": [row_json(r) for r in rows]}
        if rows:
            entry.update(seeds=[r["seed"] for r in rows],
                         success=pooled(rows, "success"), crash=pooled(rows, "crash"),
                         per_seed={"success": [r["success"]["rate"] for r in rows],
                                   "crash": [r["crash"]["rate"] for r in rows]})
        out.append(entry)
    return {"cells": out,
            "baselines": [{"name": b["name"], "group": b["group"], "runs": b["runs"],
                           "success": _json_rate(b["doc"]["summary"]["rates"]["success"]),
                           "crash": _json_rate(b["doc"]["summary"]["rates"]["crash"]),
                           "result": b["doc"]["name"]} for b in baselines]}
