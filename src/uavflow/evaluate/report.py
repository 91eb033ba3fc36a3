"""The figures of a run (``uavflow plot``) and of several runs (``uavflow compare``)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavflow.envs.config import resolve_time_mode
from uavflow.errors import UavflowError
from uavflow.evaluate.evaluation import (
    RunInfo,
    checkpoint_path,
    evaluate_run,
    load_result,
    load_trajectories,
    open_run,
    result_flow_path,
    step_checkpoints,
    write_result,
)
from uavflow.flow.dataset import open_flow, open_flow3d
from uavflow.flow.identity import record_key
from uavflow.io import atomic_write_text

#: Episodes of the evaluation ``plot`` runs when the run has none yet.
PLOT_EPISODES = 100


@dataclass(frozen=True)
class Written:
    """A figure written, and what it shows."""

    path: Path
    what: str


def policy_results(run: RunInfo) -> list[Path]:
    """The run's standard evaluations of its own policy (not baselines, nor those labelled
    with another record or start frame), oldest first."""
    out = []
    for p in sorted((run.path / "eval").glob("*.json"), key=lambda p: p.stat().st_mtime_ns):
        try:
            doc = load_result(p)
            if doc.get("pilot", {}).get("kind") == "policy" and not doc.get("protocol"):
                out.append(p)
        except UavflowError:
            continue
    return out


def _default_checkpoint(run: RunInfo) -> str:
    return "best" if (run.path / "checkpoints" / "best.pt").is_file() else "last"


def ensure_evaluation(run: RunInfo, result: str | os.PathLike[str] | None = None,
                      episodes: int = PLOT_EPISODES, seed: int = 0) -> tuple[Path, bool]:
    """A result JSON of the run's policy: ``result`` (a path or a name in eval/), else the
    latest, else a new evaluation (written to eval/). Returns (path, newly evaluated)."""
    if result is not None:
        p = Path(result)
        if not p.is_file():
            p = run.path / "eval" / f"{result}.json"
        if not p.is_file():
            raise UavflowError(f"run {run.run_id} has no evaluation {str(result)!r}")
        return p, False
    found = policy_results(run)
    if found:
        return found[-1], False
    res = evaluate_run(run.path, _default_checkpoint(run), episodes=episodes, seed=seed)
    return write_result(res, run.path / "eval")["json"], True


#: Episodes each checkpoint flies for the mu/sigma figure, which shows one of them (a success
#: where there is one: ``uavflow.plots.training.pick_shown_episode``).
MU_SIGMA_EPISODES = 8


def _trace(run: RunInfo, checkpoint: Path, seed: int, label: str) -> Any:
    from uavflow.plots.training import PolicyTrace

    res = evaluate_run(run.path, checkpoint, episodes=MU_SIGMA_EPISODES, seed=seed,
                       stochastic=True, num_envs=1)
    traj = res.trajectories
    if "mean" not in traj:
        raise UavflowError(f"the policy of run {run.run_id} does not expose its action "
                           f"distribution")
    return PolicyTrace(label, traj["mean"], traj["std"],
                       outcomes=[str(o) for o in res.table["outcome"]],
                       lengths=[int(n) for n in traj["length"]])


def _steps_of(path: Path) -> int | None:
    try:
        return int(path.stem.removeprefix("step_"))
    except ValueError:
        return None


def _who(doc: dict[str, Any]) -> str:
    p = doc["pilot"]
    return f"{p['algo']} {p['checkpoint']}" if p["kind"] == "policy" else f"{p['name']} baseline"


def plot_result(json_path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                animate: bool = True, max_trajectories: int = 40, note: str = ""
                ) -> list[Written]:
    """The trajectory figures (and an animation) of one evaluation result, run or baseline."""
    from uavflow.plots.trajectories import (
        render_episode_animation,
        render_trajectories,
        render_trajectory_panels,
    )

    json_path, out = Path(json_path), Path(out_dir)
    doc = load_result(json_path)
    traj = load_trajectories(json_path)
    if doc["flow"].get("family"):
        return _plot_family(doc, traj, out, max_trajectories, json_path.name + note)
    try:
        flow_path = result_flow_path(doc["flow"])
    except UavflowError as exc:
        raise UavflowError(f"{json_path.name}: {exc}") from None
    rates = doc["summary"]["rates"]
    who = _who(doc)
    tag = (f"{who} on {flow_path.stem}: SR {100 * rates['success']['rate']:.1f}%, "
           f"CR {100 * rates['crash']['rate']:.1f}% ({doc['episodes']} episodes)")
    if "start_volume" in doc["env"]:
        return _plot_result3d(doc, traj, open_flow3d(flow_path), out, animate,
                              max_trajectories, tag, json_path.name + note)
    flow = open_flow(flow_path)
    radius = doc["env"]["target_radius"]
    written = [
        Written(render_trajectories(flow, traj, out / "trajectories.png",
                                    max_episodes=max_trajectories, title=tag),
                f"trajectories of {json_path.name}{note}"),
        Written(render_trajectory_panels(flow, traj, out / "trajectories_panels.png",
                                         target_radius=radius, title=tag),
                "four episodes over their own snapshots"),
    ]
    if animate:
        e, outcome = animated_episode(traj)
        written.append(Written(render_episode_animation(
            flow, traj, e, out / "episode.gif", time_mode=_time_mode(doc, flow),
            target_radius=radius, title=f"{who}, episode {e} ({outcome})"),
            f"animation of episode {e}"))
    return written


def _plot_family(doc: dict[str, Any], traj: dict[str, np.ndarray], out: Path,
                 max_trajectories: int, what: str) -> list[Written]:
    """The figures of an evaluation over a city family's layouts: a panel per layout with
    its flights, and each layout's SR/CR beside the pooled ones (no animation)."""
    from uavflow.envs.layouts import FamilyFlow
    from uavflow.plots.family import render_layout_panels, render_layout_rates

    f = doc["flow"]
    flow = FamilyFlow(f["family"], f["split"], f["record"])
    if flow.digests != f["layouts"]:
        raise UavflowError(f"{what}: the family {f['family']} here holds other {f['split']} "
                           "layouts or records than this result flew")
    s = doc["summary"]
    by = s.get("by_layout") or {lay.name: {"episodes": doc["episodes"], "rates": s["rates"]}
                                for lay in flow}
    who = _who(doc)
    tag = (f"{who} on family {f['family_name']}, {f['split']} layouts: SR "
           f"{100 * s['rates']['success']['rate']:.1f}%, CR "
           f"{100 * s['rates']['crash']['rate']:.1f}% ({doc['episodes']} episodes)")
    per_layout = max(1, max_trajectories // len(flow))
    return [
        Written(render_layout_panels([(lay.name, lay.flow) for lay in flow], traj,
                                     out / "trajectories_layouts.png", per_layout, tag, by),
                f"trajectories of {what}, one panel per layout"),
        Written(render_layout_rates(by, s["rates"], out / "layout_rates.png", tag),
                "SR/CR per layout and pooled"),
    ]


def animated_episode(traj: dict[str, np.ndarray]) -> tuple[int, str]:
    """The episode an animation shows (the first success, else the first) and its outcome."""
    outcomes = np.asarray(traj["outcome"], dtype=str)
    ok = np.flatnonzero(outcomes == "success")
    e = int(ok[0]) if ok.size else 0
    return e, str(outcomes[e])


def _plot_result3d(doc: dict[str, Any], traj: dict[str, np.ndarray], flow: Any, out: Path,
                   animate: bool, max_trajectories: int, tag: str, what: str) -> list[Written]:
    """The 3D env's figures: side and top views of the trajectories, an episode's GIF."""
    from uavflow.plots.trajectories3d import render_episode_animation3d, render_trajectories3d

    written = [Written(render_trajectories3d(flow, traj, out / "trajectories.png",
                                             max_episodes=max_trajectories, title=tag),
                       f"trajectories of {what}: side and top views")]
    if animate:
        e, outcome = animated_episode(traj)
        written.append(Written(render_episode_animation3d(
            flow, traj, e, out / "episode.gif", time_mode=_time_mode(doc, flow),
            title=f"{_who(doc)}, episode {e} ({outcome})"), f"animation of episode {e}"))
    return written


def _time_mode(doc: dict[str, Any], flow: Any) -> str:
    """The time mode the evaluation flew (older results store "wrap" whatever the record)."""
    mode = doc["env"].get("time_mode")
    return "wrap" if mode == "wrap" and flow.periodic_time else resolve_time_mode(
        None if mode == "wrap" else mode, flow.periodic_time)


def plot_run(run_dir: str | os.PathLike[str], result: str | os.PathLike[str] | None = None,
             out_dir: str | os.PathLike[str] | None = None, episodes: int = PLOT_EPISODES,
             seed: int = 0, animate: bool = True, max_trajectories: int = 40
             ) -> list[Written]:
    """Write every figure of a run to ``runs/<id>/plots/`` (or ``out_dir``)."""
    from uavflow.plots.style import AGENT_COLOURS
    from uavflow.plots.training import (
        read_final_eval,
        read_metrics,
        render_learning_curve,
        render_mu_sigma,
    )

    run = open_run(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path / "plots"
    algo = run.config.algo
    written: list[Written] = []

    metrics = read_metrics(run.path / "metrics.csv")
    written.append(Written(render_learning_curve(
        metrics, out / "learning_curve.png", title=f"{algo} — {run.run_id}",
        colour=AGENT_COLOURS.get(algo, "tab:red"), final=read_final_eval(run.path, metrics)),
        "learning curve (return EMA ± std, SR/CR)"))

    json_path, fresh = ensure_evaluation(run, result, episodes, seed)
    note = " (evaluated now)" if fresh else ""
    written += plot_result(json_path, out, animate, max_trajectories, note)

    steps = step_checkpoints(run)
    late = checkpoint_path(run, "last")
    if steps and steps[0].resolve() != late.resolve():
        early = steps[0]
        n_early, n_late = _steps_of(early), _torch_steps(late)
        fig = render_mu_sigma(
            _trace(run, early, seed, f"early ({n_early:,} steps)" if n_early else early.stem),
            _trace(run, late, seed, f"late ({n_late:,} steps)" if n_late else "last"),
            out / "mu_sigma.png", title=f"{algo}: action mean and std along one episode "
                                        f"(same draw, stochastic policy)")
        written.append(Written(fig, f"mu/sigma: {early.name} vs {late.name}"))
    return written


def _torch_steps(path: Path) -> int | None:
    from uavflow.runs.checkpoint import load_checkpoint

    try:
        return int(load_checkpoint(path).get("env_steps"))
    except (UavflowError, TypeError, ValueError):
        return None


def compare_runs(run_dirs: list[str | os.PathLike[str]], out_dir: str | os.PathLike[str],
                 episodes: int = 1000, seed: int = 0, labels: list[str] | None = None,
                 title: str = "") -> tuple[list[Written], list[dict]]:
    """Overlaid learning curves of several runs, and their SR/CR with Wilson intervals
    (from each run's latest evaluation of its policy; evaluated now where there is none).
    ``labels`` name the runs (default: algorithm and the end of the run id)."""
    from uavflow.plots.training import CurveSpec, read_metrics, render_compare

    if labels is not None and len(labels) != len(run_dirs):
        raise UavflowError(f"{len(labels)} labels for {len(run_dirs)} runs")
    specs, rows = [], []
    for i, d in enumerate(run_dirs):
        run = open_run(d)
        label = labels[i] if labels else f"{run.config.algo} ({run.run_id[-6:]})"
        specs.append(CurveSpec(label, run.config.algo, read_metrics(run.path / "metrics.csv")))
        json_path, _ = ensure_evaluation(run, None, episodes, seed)
        doc = load_result(json_path)
        rates = doc["summary"]["rates"]
        rows.append({"label": label, "run": run.run_id, "algo": run.config.algo,
                     "evaluation": json_path.stem, "episodes": doc["episodes"],
                     "seed": doc["seed"], "num_envs": doc["num_envs"],
                     "flow_record": record_key(doc["flow"].get("digest"),
                                               doc["flow"]["sha256"]), "success": rates["success"],
                     "crash": rates["crash"], "return": doc["summary"]["return"]["mean"]})
    out = Path(out_dir)
    fig = render_compare(specs, out / "compare.png", rows, title=title)
    atomic_write_text(out / "compare.csv", _rows_csv(rows))
    return [Written(fig, "learning curves + SR/CR table"),
            Written(out / "compare.csv", "SR/CR table")], rows


def unpaired(rows: list[dict]) -> list[str]:
    """Why the evaluations in a comparison did not fly the same episodes (empty if they did:
    same flow record, seed and sub-envs; episode counts may differ, the shorter set being a
    prefix of the longer)."""
    why = []
    for key, what in (("flow_record", "flow records"), ("seed", "seeds"),
                      ("num_envs", "sub-env counts")):
        if len({r[key] for r in rows}) > 1:
            why.append(what)
    return why


def _rows_csv(rows: list[dict]) -> str:
    head = ("run,algo,evaluation,episodes,seed,sr,sr_low,sr_high,cr,cr_low,cr_high,"
            "return_mean\n")
    lines = [",".join(str(v) for v in (
        r["run"], r["algo"], r["evaluation"], r["episodes"], r["seed"],
        r["success"]["rate"], r["success"]["low"], r["success"]["high"],
        r["crash"]["rate"], r["crash"]["low"], r["crash"]["high"], r["return"])) for r in rows]
    return head + "\n".join(lines) + "\n"
