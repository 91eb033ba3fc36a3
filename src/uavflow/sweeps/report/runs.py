"""Per run: how runs are judged (:class:`EvalPlan`), a run's tests and its line of the table."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavflow.errors import UavflowError

ALGOS = ("ppo-lstm", "ppo", "td3")
LABELS = {"ppo-lstm": "PPO+LSTM", "ppo": "PPO", "td3": "TD3"}
TEST_EPISODES, TEST_SEED, TEST_ENVS = 1000, 0, 100
#: ``uavflow select``: the top 16 checkpoints by training-time score (and last), each
#: re-flown on 500 validation episodes, never on the test episodes.
SELECT_CANDIDATES, SELECT_EPISODES = 16, 500
Progress = Callable[[str], None]


@dataclass(frozen=True)
class EvalPlan:
    """How runs are judged: test episodes, and how their checkpoint is chosen."""

    episodes: int = TEST_EPISODES
    seed: int = TEST_SEED
    num_envs: int = TEST_ENVS
    candidates: int = SELECT_CANDIDATES
    select_episodes: int = SELECT_EPISODES
    prefix: str = "test"  # name of the cached results in eval/: <prefix>-<ckpt>-n<N>-s<seed>


def _say(progress: Progress | None, text: str) -> None:
    if progress is not None:
        progress(text)


def held_out_test(run_dir: Path, checkpoint: str, plan: EvalPlan) -> dict[str, Any]:
    """The run's test of ``checkpoint`` (computed once, again when the checkpoint is newer)."""
    from uavflow.evaluate import evaluate_run, load_result, write_result

    name = f"{plan.prefix}-{checkpoint}-n{plan.episodes}-s{plan.seed}"
    path = run_dir / "eval" / f"{name}.json"
    ckpt = run_dir / "checkpoints" / f"{checkpoint}.pt"
    if not path.is_file() or path.stat().st_mtime_ns < ckpt.stat().st_mtime_ns:  # resumed
        result = evaluate_run(run_dir, checkpoint, episodes=plan.episodes, seed=plan.seed,
                              num_envs=plan.num_envs)
        write_result(result, run_dir / "eval", name)
    doc = load_result(path)
    doc["path"] = str(path)
    return doc


def ensure_selected(run_dir: Path, plan: EvalPlan, progress: Progress | None = None) -> bool:
    """``checkpoints/selected.pt`` chosen on validation episodes (``uavflow select``), made
    again when the run has moved on since; False when there is nothing to select from."""
    from uavflow.evaluate import select_checkpoint

    sel, last = run_dir / "checkpoints" / "selected.pt", run_dir / "checkpoints" / "last.pt"
    if sel.is_file() and sel.with_suffix(".json").is_file() and (
            not last.is_file() or sel.stat().st_mtime_ns >= last.stat().st_mtime_ns):
        doc = json.loads(sel.with_suffix(".json").read_text())
        if doc.get("episodes") == plan.select_episodes:
            return True
    try:
        select_checkpoint(run_dir, plan.candidates, plan.select_episodes,
                          num_envs=plan.num_envs)
    except UavflowError as exc:
        _say(progress, f"{run_dir}: no selection ({exc})")
        return False
    return True


def _commit(run_dir: Path) -> str:
    facts = run_dir / "facts.json"
    try:
        commit = json.loads(facts.read_text()).get("git_commit") or "?"
    except (OSError, json.JSONDecodeError):
        return "?"
    return commit[:7] + ("+dirty" if commit.endswith("+dirty") else "")


#: The late-training drop compares moving averages of this many training-time evaluations.
DROP_WINDOW = 5


def late_drop(eval_success: list[float], window: int = DROP_WINDOW) -> float | None:
    """The best moving average of ``window`` training-time evaluation SRs minus the last one
    (how far the SR declined late in training); None with fewer than ``window``
    evaluations."""
    if len(eval_success) < window:
        return None
    c = [0.0]
    for v in eval_success:
        c.append(c[-1] + v)
    means = [(c[i + window] - c[i]) / window for i in range(len(eval_success) - window + 1)]
    return max(means) - means[-1]


#: The training-time SR whose first crossing measures sample efficiency (issue 28, rule 4).
REACH = 0.9


def first_reach(curve: list[tuple[int, float]], level: float = REACH) -> int | None:
    """The env steps of the first training-time evaluation whose SR is at least ``level``
    (None when none is)."""
    return next((steps for steps, sr in curve if sr >= level), None)


def _eval_curve(run_dir: Path) -> list[tuple[int, float]]:
    """(env steps, training-time evaluation SR) of each evaluation in ``metrics.csv``."""
    import csv

    with open(run_dir / "metrics.csv", newline="") as fh:
        return [(int(r["env_steps"]), float(r["eval_success_rate"]))
                for r in csv.DictReader(fh) if r.get("eval_success_rate")]


def _validation(run_dir: Path) -> float | None:
    """The validation SR of the selected checkpoint (``checkpoints/selected.json``)."""
    doc = json.loads((run_dir / "checkpoints" / "selected.json").read_text())
    for c in doc.get("candidates", []):
        if c["checkpoint"] == doc["selected"]:
            return float(c["success"])
    return None


def run_row(run_dir: Path, plan: EvalPlan, progress: Progress | None = None) -> dict[str, Any]:
    """A run's line of the table: its tests (``selected`` once finished, and ``best``), the
    selected checkpoint's validation SR and the late-training drop."""
    import csv

    config = json.loads((run_dir / "config.json").read_text())
    with open(run_dir / "timing.csv", newline="") as fh:
        timing = list(csv.DictReader(fh))
    steps = int(timing[-1]["env_steps"]) if timing else 0
    partial = steps < config["training"]["total_steps"]
    has_best = (run_dir / "checkpoints" / "best.pt").is_file()
    _say(progress, f"testing {run_dir.name}")
    tests = {"best": held_out_test(run_dir, "best" if has_best else "last", plan)}
    if not partial and ensure_selected(run_dir, plan, progress):
        tests["selected"] = held_out_test(run_dir, "selected", plan)
        tests["selected"]["chosen"] = json.loads(
            (run_dir / "checkpoints" / "selected.json").read_text())["selected"]
    head = tests.get("selected", tests["best"])
    curve = _eval_curve(run_dir)
    return {"validation": _validation(run_dir) if "selected" in tests else None,
            "late_drop": late_drop([sr for _, sr in curve]), "reach": first_reach(curve),
            "test_path": head["path"],
            "run": run_dir, "algo": config["algo"], "seed": config["seed"], "steps": steps,
            "total_steps": config["training"]["total_steps"], "partial": partial,
            "train_s": sum(float(r["seconds"]) for r in timing),
            "checkpoint": head["pilot"]["checkpoint"], "flow": _result_key(head),
            "success": head["summary"]["rates"]["success"],
            "crash": head["summary"]["rates"]["crash"],
            "return": head["summary"]["return"]["mean"], "tests": tests,
            "commit": _commit(run_dir)}


def _result_key(doc: dict[str, Any]) -> str | None:
    """The identity of the record an evaluation result flew (old results: by sha256)."""
    from uavflow.flow.identity import record_key

    flow = doc.get("flow", {})
    if flow.get("family"):  # one split of a family: by the family and the split
        return f"family {flow['family_key']} {flow['split']}"
    return record_key(flow.get("digest"), flow.get("sha256"))


def trained(run_dir: Path) -> bool:
    """A run directory with at least one completed iteration."""
    return (run_dir / "config.json").is_file() and (run_dir / "checkpoints" / "last.pt"
                                                    ).is_file() and (run_dir / "timing.csv"
                                                                     ).is_file()


def _eval_flow(run_dir: Path) -> Any:
    from uavflow.evaluate.evaluation import _flow_for_run, open_run

    return _flow_for_run(open_run(run_dir), None)
