"""Ray: start an embedded instance or join a cluster, and run a sweep's trials on Ray Tune.

Ray is imported here only, and only when a sweep runs, so ``import uavflow`` and every other
command never pay for it. Settings:

- ``RAY_USAGE_STATS_ENABLED=0`` (no usage reporting), no dashboard, Tune's console output
  and its automatic result loggers off (``RAY_AIR_NEW_OUTPUT=0``, ``verbose=0``,
  ``TUNE_DISABLE_AUTO_CALLBACK_LOGGERS=1``): the sweep's own table shows progress;
- ``RAY_worker_niceness=0``: trials run at the driver's priority. Ray's default niceness of
  15 for workers made any other process on the machine preempt the training (three trials
  on 2 shared cores ran at about half their speed beside a test run); ``nice uavflow sweep
  run`` still puts a whole sweep in the background. A joined cluster has its own setting
  (start its nodes with the same variable);
- embedded (no ``--address``, no ``RAY_ADDRESS``): a fresh local instance
  (``address="local"``, never one found on the machine) with ``num_cpus`` CPUs (default:
  all), bound to 127.0.0.1;
- joined (``--address`` or ``RAY_ADDRESS``): the driver connects to that cluster, on
  127.0.0.1 when the address is a loopback one.

Each trial is a function trainable that trains its run directory (:func:`run_trial`) and
reports every periodic evaluation with ``ray.tune.report``. Models are checkpointed by the
trainer in the run directory, not in Tune's storage: a trial that Tune restarts (a node died)
resumes from its ``last.pt`` wherever it lands, so the sweeps folder must be on storage
every node sees (on one machine, any local path).
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import os
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from uavflow.errors import UavflowError

RAY_SPEC = "ray[tune]>=2.61,<2.62"
INSTALL_HINT = (f"uavflow sweep needs Ray Tune, which is not installed: "
                f"pip install '{RAY_SPEC}' 'optuna>=5.1,<5.2' (or reinstall uavflow: "
                f"pip install -e .)")
#: Restarts of a trial whose worker or node died; each resumes from the run's last.pt.
MAX_FAILURES = 3
_SETTINGS = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AIR_NEW_OUTPUT": "0",
             "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1", "RAY_DEDUP_LOGS": "0",
             "RAY_worker_niceness": "0"}
#: One trial event for the display: (trial id, event, data).
Event = Callable[[str, str, dict[str, Any]], None]


def import_ray(address: str | None = None) -> Any:
    """``ray`` (with the uavflow settings in the environment), or one line on how to get it.

    For an embedded Ray, or a cluster at 127.0.0.1/localhost, Ray is told to stay on
    loopback (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``: Ray otherwise swaps 127.0.0.1 for the
    machine's outward address, and its servers then listen on every interface). Read when
    Ray is first imported.
    """
    for key, value in _SETTINGS.items():
        os.environ.setdefault(key, value)
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None or _host(address) in ("127.0.0.1", "localhost"):
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
        import ray.tune  # noqa: F401
    except ImportError:
        raise UavflowError(INSTALL_HINT) from None
    return ray


def _host(address: str) -> str:
    return address.removeprefix("ray://").rsplit(":", 1)[0].strip("[]")


def _loopback_host(address: str) -> str | None:
    """The address's host when it is a loopback address (127.0.0.0/8, ::1), else None."""
    host = _host(address)
    if host == "localhost":
        return "127.0.0.1"
    try:
        return host if ipaddress.ip_address(host).is_loopback else None
    except ValueError:
        return None


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[str]:
    """Ray for the duration of the block: joined at ``address`` (else ``RAY_ADDRESS``), or
    embedded with ``num_cpus`` CPUs. Yields a description of the cluster."""
    ray = import_ray(address)
    address = address or os.environ.get("RAY_ADDRESS") or None
    common = {"log_to_driver": False, "logging_level": logging.WARNING,
              "configure_logging": True}
    if ray.is_initialized():  # pragma: no cover - a caller that already holds a session
        raise UavflowError("Ray is already initialised in this process")
    try:
        if address:
            if num_cpus is not None:
                raise UavflowError("--num-cpus sizes the embedded Ray; a cluster has its own")
            # A driver beside a loopback cluster is a process of its head node's address.
            host = _loopback_host(address)
            kwargs = {"_node_ip_address": host} if host else {}
            ray.init(address=address, **kwargs, **common)
        else:
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1,
                     include_dashboard=False, _node_ip_address="127.0.0.1", **common)
    except UavflowError:
        raise
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        where = f"join the Ray cluster at {address}" if address else "start Ray"
        raise UavflowError(f"could not {where}: {' '.join(str(exc).split())}") from None
    for name in ("ray", "ray.tune", "ray.train", "ray.air"):
        logging.getLogger(name).setLevel(logging.ERROR)
    try:
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        cpus = int(ray.cluster_resources().get("CPU", 0))
        kind = f"cluster at {address}" if address else "embedded Ray"
        yield f"{kind}: {len(nodes)} node(s), {cpus} CPU(s)"
    finally:
        ray.shutdown()


def _node() -> dict[str, Any]:
    import ray

    node_id = ray.get_runtime_context().get_node_id()
    ip = next((n.get("NodeManagerAddress") for n in ray.nodes() if n.get("NodeID") == node_id),
              None)
    return {"node_id": node_id, "node_ip": ip, "niceness": os.nice(0)}


#: The flow records last opened in this worker process, by (name, references): actors are
#: reused from trial to trial (``reuse_actors``), so a slot reads a sweep's flow once.
_FLOWS: dict[tuple[str, ...], Any] = {}


def _open_planned(name: str, want: dict[str, Any]) -> Any:
    """The sweep's flow ``name`` as planned (a user's file at the path the driver resolved:
    every node must see it there; a built-in record in this node's cache), refused when a
    record's content changed since the sweep was planned."""
    from uavflow.runs import FlowRef
    from uavflow.runs.trainer import checked_flow_path
    from uavflow.sweeps.spec import open_planned

    key = (name, json.dumps(want, sort_keys=True))
    flow = _FLOWS.pop(key, None)
    if flow is None:
        flow = open_planned(name, want)
    else:  # opened by an earlier trial: checking the content again is cheaper than opening
        for part in ("train", "eval"):
            checked_flow_path(FlowRef.model_validate(want[part]), f"flow {name}",
                              "the sweep was planned")
    _FLOWS.clear()  # one flow's records in memory at a time
    _FLOWS[key] = flow
    return flow


def _trainable(config: dict[str, Any], plan: dict[str, Any]) -> None:
    """The Tune function trainable of one trial (``config["trial"]`` is its id)."""
    from ray import tune

    from uavflow.sweeps.spec import Trial, prepare_trial
    from uavflow.sweeps.trial import run_trial

    trial = Trial(**plan["trials"][config["trial"]])

    def prepare() -> Any:
        try:
            flow = _open_planned(trial.flow, plan["flows"][trial.flow])
        except UavflowError as exc:
            raise UavflowError(f"trial {trial.id}: {exc}") from None
        return prepare_trial(trial, flow)

    try:
        run_trial(trial.id, Path(plan["sweep_dir"]) / trial.id, prepare, tune.report,
                  where=_node(), argv=plan["argv"])
    except UavflowError as exc:
        # A mistake in the input, not a crash: retrying cannot help, so end the trial with
        # the message instead of letting Tune restart it.
        tune.report({"trial": trial.id, "status": "error", "error": str(exc)})


def events_callback(on_event: Event, name: Callable[[Any], str] | None = None) -> Any:
    """A Tune callback that forwards trial events to ``on_event`` (in the driver), each
    under ``name(trial)`` (default: the sweep's trial id in its config).

    Tune pickles its callbacks with the experiment state; the sink (a live display with a
    lock) stays out of the pickle.
    """
    from ray import tune

    class Events(tune.Callback):
        def __init__(self, sink: Event | None) -> None:
            self.sink = sink

        def __getstate__(self) -> dict[str, Any]:
            return {"sink": None}

        def _send(self, trial: Any, event: str, data: dict[str, Any]) -> None:
            if self.sink is not None:
                self.sink(name(trial) if name else trial.config["trial"], event, data)

        def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._send(trial, "start", {})

        def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict,
                            **info: Any) -> None:
            self._send(trial, "result", dict(result))

        def on_trial_complete(self, iteration: int, trials: list, trial: Any,
                              **info: Any) -> None:
            self._send(trial, "complete", {})

        def on_trial_recover(self, iteration: int, trials: list, trial: Any,
                             **info: Any) -> None:
            self._send(trial, "recover", {})

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._send(trial, "error", {"error": _trial_error(trial)})

    return Events(on_event)


def _trial_error(trial: Any) -> str:
    path = getattr(trial, "error_file", None)
    text = ""
    if path:
        with contextlib.suppress(OSError):
            text = open(path).read().strip()  # noqa: SIM115 - read once
    last = [ln for ln in text.splitlines() if ln.strip()]
    return last[-1].strip() if last else "the trial's worker failed"


def plan_payload(plan: Any, argv: list[str]) -> dict[str, Any]:
    """What every trial needs, as plain data for Ray's object store."""
    return {"sweep_dir": str(plan.sweep_dir), "argv": argv,
            "flows": {f.name: f.planned() for f in plan.flows},
            "trials": {t.id: {"id": t.id, "algo": t.algo, "seed": t.seed, "flow": t.flow,
                              "overrides": t.overrides, "run_spec": t.run_spec}
                       for t in plan.trials}}


def run_trials(plan: Any, trial_ids: list[str], argv: list[str], on_event: Event,
               max_concurrent: int | None = None) -> dict[str, dict[str, Any]]:
    """Run ``trial_ids`` of ``plan`` as Tune trials in the current Ray session.

    Returns, per trial id, Tune's view of its end: ``{"error": message}`` for a trial that
    failed (in the input, or after :data:`MAX_FAILURES` restarts), else ``{}``.
    """
    from ray import tune

    payload = plan_payload(plan, argv)
    cpus = plan.spec.resources.cpus
    trainable = tune.with_resources(tune.with_parameters(_trainable, plan=payload),
                                    {"cpu": cpus})
    storage = plan.sweep_dir / "tune"
    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search(trial_ids)},
        tune_config=tune.TuneConfig(
            max_concurrent_trials=max_concurrent, reuse_actors=True,
            trial_name_creator=lambda t: t.config["trial"],
            trial_dirname_creator=lambda t: t.config["trial"]),
        run_config=tune.RunConfig(
            name=f"run-{datetime.now(UTC):%Y%m%d-%H%M%S}-{os.getpid()}",
            storage_path=str(storage), verbose=0,
            failure_config=tune.FailureConfig(max_failures=MAX_FAILURES),
            callbacks=[events_callback(on_event)]),
    )
    try:
        grid = tuner.fit()
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # Tune wraps a failed experiment in its own errors
        raise UavflowError(f"Ray Tune failed: {' '.join(str(exc).split())[:300]}") from None
    out: dict[str, dict[str, Any]] = {}
    for result in grid:
        tid = (result.config or {}).get("trial")
        if tid is None:
            continue
        metrics = result.metrics or {}
        if metrics.get("status") == "error":
            out[tid] = {"error": metrics.get("error", "failed")}
        elif result.error is not None:
            out[tid] = {"error": " ".join(str(result.error).split())[-300:]}
        else:
            out[tid] = {}
    return out
