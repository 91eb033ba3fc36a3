"""Run directories: frozen configs, checkpoints, metrics, resume, and loading a policy.

Public API::

    prepared = prepare(spec, flow=None)          # resolve + check; raises ConfigError
    trainer = start_run(prepared, runs_dir)      # creates runs/<id>/ (config.json, facts.json)
    result = trainer.run(on_iteration=None)      # TrainResult(run_dir, status, env_steps, ...)
    trainer = resume_run(run_dir, total_steps)   # continue from checkpoints/last.pt
    policy = load_policy(run_dir, "best")        # Policy: reset(n), act(obs), observe(...)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uavflow.envs.layouts import is_manifest
from uavflow.runs.config import (
    FlowRef,
    RunConfig,
    TrainingConfig,
    apply_sets,
    load_run_config,
    read_config_file,
    resolve,
)
from uavflow.runs.trainer import (
    Prepared,
    Trainer,
    TrainResult,
    check,
    checked_flow_path,
    default_flow_refs,
    family_ref,
    family_test_flow,
    flow_ref,
    freeze_flow_constants,
    load_policy,
    locate_flow,
    open_ref,
    resume_run,
    same_file,
    start_run,
)


def prepare(spec: dict[str, Any], flow: str | Path | None = None,
            eval_flow: str | Path | None = None) -> Prepared:
    """Resolve a user spec (see :mod:`uavflow.runs.config`) and check it end to end.

    The flow comes from ``flow``, else ``spec["flow"]``, else the built-in training flow (then
    evaluation uses the built-in held-out flow); the eval flow defaults to the training flow.
    A city family's manifest trains on its training layouts (training records) and evaluates,
    during training and checkpoint selection, on its validation layouts (held-out records);
    ``uavflow eval`` tests on its test layouts. Nothing is written.
    """
    flow = flow or spec.get("flow")
    eval_flow = eval_flow or spec.get("eval_flow")
    if flow is None:
        flow, builtin_heldout = default_flow_refs()
        eval_flow = eval_flow or builtin_heldout
    ref, field = flow_ref(flow)
    if ref.family is not None and eval_flow is None:
        eval_flow = flow
    if eval_flow is not None and is_manifest(eval_flow):
        eval_ref, eval_field = flow_ref(eval_flow, "val", "heldout")
    elif eval_flow is None or same_file(eval_flow, flow):
        eval_ref, eval_field = ref, field
    else:
        eval_ref, eval_field = flow_ref(eval_flow)
    config = resolve({k: v for k, v in spec.items() if k not in ("flow", "eval_flow")},
                     ref, eval_ref)
    return check(freeze_flow_constants(config, field), field, eval_field)


__all__ = [
    "FlowRef",
    "Prepared",
    "RunConfig",
    "TrainResult",
    "Trainer",
    "TrainingConfig",
    "apply_sets",
    "load_policy",
    "checked_flow_path",
    "family_ref",
    "family_test_flow",
    "load_run_config",
    "locate_flow",
    "open_ref",
    "prepare",
    "read_config_file",
    "resume_run",
    "start_run",
]
