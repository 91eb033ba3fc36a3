"""The non-learning baselines on each distinct set of the runs' test episodes."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from uavflow.sweeps.report.runs import EvalPlan, Progress, _result_key, _say

BASELINE_NAMES = ("straight", "planner")


def _env_key(run_dir: Path) -> tuple[str, str]:
    """(eval record's identity, eval env config): the runs whose test episodes are the same."""
    from uavflow.runs import FlowRef

    config = json.loads((run_dir / "config.json").read_text())
    ref = FlowRef.model_validate(config["eval_flow"])
    # a run on a city family is tested on the family's test split (as _result_key names it)
    key = f"family {ref.family_key} test" if ref.family is not None else ref.key
    return key, json.dumps(config["eval_env"], sort_keys=True)


def baseline_results(runs: list[Path], out_dir: Path, plan: EvalPlan,
                   progress: Progress | None = None) -> list[dict[str, Any]]:
    """Straight and planner on the test episodes of every distinct (eval record, eval env)
    among ``runs`` (one group for a sweep on one flow), cached in ``out_dir``; on a city
    family's test layouts, straight only (the planner plans on one layout)."""
    from uavflow.evaluate import evaluate_baseline, load_result, write_result

    groups: dict[tuple[str, str], Path] = {}
    for r in runs:
        groups.setdefault(_env_key(r), r)
    out = []
    for key, first in groups.items():
        tag = "" if len(groups) == 1 else "-" + hashlib.sha256(
            "|".join(key).encode()).hexdigest()[:8]
        # the planner plans on one record's flow; a family's test flies several
        names = BASELINE_NAMES if not key[0].startswith("family ") else ("straight",)
        for name in names:
            path = out_dir / f"{name}-n{plan.episodes}-s{plan.seed}{tag}.json"
            doc = load_result(path) if path.is_file() else None
            if doc is None or not _same_episodes(doc, key, plan):
                _say(progress, f"flying the {name} baseline")
                write_result(evaluate_baseline(name, episodes=plan.episodes, seed=plan.seed,
                                               num_envs=plan.num_envs, run_dir=first),
                             out_dir, path.stem)
                doc = load_result(path)
            out.append({"name": name, "group": tag.lstrip("-") or None, "doc": doc,
                        "runs": [str(r) for r in runs if _env_key(r) == key]})
    return out


def _same_episodes(doc: dict[str, Any], key: tuple[str, str], plan: EvalPlan) -> bool:
    return (_result_key(doc) == key[0]
            and json.dumps(doc.get("env"), sort_keys=True) == key[1]
            and (doc.get("episodes"), doc.get("seed"), doc.get("num_envs"))
            == (plan.episodes, plan.seed, plan.num_envs))
