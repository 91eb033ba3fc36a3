"""``uavflow eval``, ``uavflow plot`` and ``uavflow compare``: judge runs and baselines."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from uavflow.cli._app import LineProgress, app, console, err_console, print_json, say
from uavflow.errors import UavflowError


def _rate(r: dict[str, Any]) -> str:
    return f"{100 * r['rate']:.1f}%  [{100 * r['low']:.1f}, {100 * r['high']:.1f}]"


def _mean(stat: dict[str, Any], fmt: str = ".3f") -> str:
    if stat.get("mean") is None:
        return "-"
    return f"{stat['mean']:{fmt}} ± {stat['std']:{fmt}}"


def _summary_title(doc: dict[str, Any]) -> str:
    p = doc["pilot"]
    who = (f"{p['algo']} {p['checkpoint']} ({p['run']})" if p["kind"] == "policy"
           else f"baseline {p['name']}")
    mode = "deterministic" if p.get("deterministic", True) else "stochastic"
    flow = doc["flow"]
    where = (f"family {flow['family_name']}, {flow['split']} layouts" if flow.get("family")
             else f"flow {Path(flow['path']).name}")
    title = f"{who} — {doc['episodes']} episodes, seed {doc['seed']}, {mode}, {where}"
    label = doc.get("protocol")
    return title if not label else f"{title} — {label['label']}"


def _summary_table(doc: dict[str, Any]) -> Table:
    """The outcome table; its title goes on a line of its own (a rich title wraps at the
    table's width)."""
    s = doc["summary"]
    table = Table()
    table.add_column("", style="bold cyan")
    table.add_column("value", justify="right")
    for name, r in s["rates"].items():
        label = {"success": "success rate (SR)", "crash": "crash rate (CR)"}.get(
            name, name.replace("_", " "))
        table.add_row(label, f"{_rate(r)}  ({r['k']}/{r['n']})")
    table.add_row("mean return", _mean(s["return"], ".2f"))
    for key, label in (("flight_time", "time to target (h/U∞)"),
                       ("path_length", "path length (h)"), ("energy", "energy (h)")):
        if key in s["successful"]:
            table.add_row(f"{label}, successes", _mean(s["successful"][key]))
    for term, v in s["reward_terms"].items():
        table.add_row(f"reward: {term}", f"{v:.3f}")
    return table


def _layout_table(doc: dict[str, Any]) -> Table | None:
    """SR and CR per layout of a result over several layouts (None for one layout)."""
    by = doc["summary"].get("by_layout")
    if not by:
        return None
    table = Table()
    for col, justify in (("layout", "left"), ("episodes", "right"), ("SR", "right"),
                         ("CR", "right")):
        table.add_column(col, justify=justify, style="bold cyan" if col == "layout" else None)
    for lid, row in by.items():
        rates = row["rates"] or {}
        table.add_row(lid, str(row["episodes"]),
                      *(_rate(rates[k]) if k in rates else "-" for k in ("success", "crash")))
    return table


EVAL_HELP = (
    "Fly N fixed episodes and report outcome rates with Wilson 95% intervals.\n\n"
    "Episode e is the same start/target/heading/snapshot draw for every policy evaluated with "
    "the same --seed and --envs, so results are paired. Writes <name>.json, a per-episode "
    "<name>.episodes.csv and <name>.trajectories.npz."
)


@app.command("eval", help=EVAL_HELP)
def eval_cmd(
    run: Path | None = typer.Argument(None, help="A run directory (runs/<id>)."),
    policy: str | None = typer.Option(
        None, "--policy", help="Fly a baseline instead of the run's policy: straight, planner, "
                               "or optimal (the time-optimised open-loop controls of each "
                               "episode, computed once per flow and episode set, cached)."),
    checkpoint: str | None = typer.Option(
        None, "--checkpoint", "-c", show_default=False,
        help="best (the default; last for a run that never evaluated during training), "
             "last, selected (see uavflow select), step_<n> or a checkpoint file."),
    flow: Path | None = typer.Option(
        None, "--flow", help="Flow file (default: the run's held-out record, or its family's "
                             "test layouts; for a baseline without a run, the built-in "
                             "held-out record), or a city family's manifest (see --split)."),
    episodes: int = typer.Option(1000, "--episodes", "-n", min=1, help="Episodes to fly."),
    seed: int = typer.Option(0, "--seed", help="Fixes the episodes: same seed, same draws."),
    stochastic: bool = typer.Option(False, "--stochastic",
                                    help="Sample actions instead of the mean action."),
    envs: int = typer.Option(100, "--envs", min=1,
                             help="Sub-envs; part of what fixes the episodes, keep it."),
    env_preset: str = typer.Option("default", "--env-preset",
                                   help="Env preset for a baseline without a run."),
    sets: list[str] = typer.Option([], "--set", metavar="KEY.SUB=VALUE",
                                   help="Env override for a baseline without a run (JSON "
                                        "value); repeatable."),
    name: str | None = typer.Option(None, "--name", help="Result name (default: derived)."),
    out: Path | None = typer.Option(None, "--out", help="Output folder (default: runs/<id>/"
                                                        "eval, or runs/baselines)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    record: str | None = typer.Option(
        None, "--record", metavar="train|heldout",
        help="Fly this one of the run's records (default: heldout, its evaluation record). "
             "With train or --start-frame the result is labelled, and named, apart from the "
             "standard held-out test."),
    start_frame: int | None = typer.Option(
        None, "--start-frame", metavar="N",
        help="Start every episode at frame N (the eval env's start_frames become (N, N+1)); "
             "nothing else of the task changes. Labelled as --record is."),
    split: str | None = typer.Option(
        None, "--split", metavar="train|val|test",
        help="For a city family (a run trained on one, or a manifest given with --flow): "
             "fly this split's layouts on their held-out records (default: test, the "
             "layouts no training or selection saw). SR/CR are reported per layout and "
             "pooled."),
    reference: bool = typer.Option(
        False, "--reference", help="Also set the flights against the optimal reference of "
                                   "the same episodes: T_lower (level set), T_upper "
                                   "(trajectory optimisation, the policy's own flights one of "
                                   "its guesses), the episodes' classes, failures by class and "
                                   "T_RL/T_upper. Cached per flow and episode set; the first "
                                   "time costs minutes (72 s for 50 episodes on 2 shared "
                                   "cores)."),
) -> None:
    from uavflow.evaluate.baselines import BASELINES
    from uavflow.evaluate.evaluation import (
        baseline_env_config,
        evaluate_baseline,
        evaluate_run,
        flew_own_record,
        load_result,
        write_result,
    )

    if run is None and policy is None:
        from uavflow.evaluate import BASELINES

        raise UavflowError(f"give a run directory, or --policy {'|'.join((*BASELINES, 'optimal'))}"
                           " for a baseline")
    if policy is not None:
        if record is not None or start_frame is not None:
            raise UavflowError("--record/--start-frame apply to a run's policy, not to a "
                               "baseline")
        if policy not in (*BASELINES, "optimal"):
            raise UavflowError(f"unknown policy {policy!r}; known: {', '.join(BASELINES)}, "
                               "optimal")
        fly: Callable[..., Any] = functools.partial(evaluate_baseline, policy)
        if policy == "optimal":
            from uavflow.reference.episodes import evaluate_optimal as fly
        if policy == "optimal" and split is not None:
            raise UavflowError("the optimal reference flies one record; --split names a "
                               "family's layouts")
        extra = {} if split is None else {"split": split}
        if run is None:
            cfg = baseline_env_config(env_preset, sets)
            result = fly(flow, cfg, episodes, seed, envs, **extra)
        else:
            if sets or env_preset != "default":
                raise UavflowError("--env-preset/--set apply to baselines without a run; a "
                                   "run's baseline uses the run's env config")
            result = fly(flow, None, episodes, seed, envs, run_dir=run, **extra)
        out_dir = out or (run / "eval" if run is not None else Path("runs") / "baselines")
    else:
        assert run is not None
        if sets or env_preset != "default":
            raise UavflowError("--env-preset/--set apply to baselines only; a run is "
                               "evaluated on its own env config")
        result = evaluate_run(run, checkpoint or _default_checkpoint(run), flow, episodes,
                              seed, stochastic, envs, record=record, start_frame=start_frame,
                              split=split)
        out_dir = out or run / "eval"
    paths = write_result(result, out_dir, name)
    doc = load_result(paths["json"])
    ref = None
    if reference:
        from uavflow.reference.episodes import reference_summary

        ref = reference_summary(result, pilot_guess=result.meta["pilot"]["kind"] == "policy")
    if json_out:
        print_json({**doc, **({"reference": ref} if ref else {}),
                    "paths": {k: str(v) for k, v in paths.items()}})
        return
    say(console, _summary_title(doc))
    console.print(_summary_table(doc))
    layouts = _layout_table(doc)
    if layouts is not None:
        console.print(layouts)
    if ref is not None:
        say(console, "optimal reference of the same episodes (T in h/U∞, ratios in env steps)")
        console.print(_reference_table(ref))
    if not flew_own_record(doc) and not doc.get("protocol"):  # a label says it already
        t = doc["pilot"]["trained_on"]
        say(err_console, f"note: run {doc['pilot']['run']} was trained on {t['flow']} (its "
                         f"evaluation record: {t['eval_flow']}); this result flew another "
                         f"record, {doc['flow']['path']}")
    say(err_console, f"wrote {paths['json']}, {paths['episodes'].name}, "
                     f"{paths['trajectories'].name}")


def _reference_table(ref: dict[str, Any]) -> Table:
    """The pilot against the reference (see uavflow.reference.episodes.reference_summary)."""
    def counts(d: dict[str, int]) -> str:
        return ", ".join(f"{k} {v}" for k, v in d.items())

    def stat(d: dict[str, Any]) -> str:
        return "-" if not d["n"] else f"mean {d['mean']:.3f}, median {d['median']:.3f} (n {d['n']})"

    table = Table()
    table.add_column("", style="bold cyan")
    table.add_column("value", justify="right")
    table.add_row("classes (the pilot's successes as proof)", counts(ref["classes"]))
    table.add_row("classes, the optimiser alone (pilot-free)",
                  counts(ref["pilot_free"]["reference_classes"]))
    table.add_row("the pilot's failures by class", counts(ref["failures_by_class"]))
    table.add_row("T_lower (level set)", stat(ref["t_lower"]))
    table.add_row("T_upper (certified flights)", stat(ref["t_upper"]))
    table.add_row("T_RL / T_upper, successes", stat(ref["t_rl_over_t_upper"]))
    table.add_row("T_RL / T_upper, pilot-free T_upper",
                  stat(ref["pilot_free"]["t_rl_over_t_upper"]))
    return table


def _default_checkpoint(run: Path) -> str:
    """``best``; ``last`` (with a note on stderr) for a run that never evaluated during
    training and so has no ``best.pt``."""
    ckpts = run / "checkpoints"
    if (ckpts / "best.pt").is_file() or not (ckpts / "last.pt").is_file():
        return "best"  # a missing run or checkpoints: evaluate_run says what is wrong
    say(err_console, "note: run has no 'best' checkpoint (it never evaluated during "
                     "training); evaluating 'last'")
    return "last"


@app.command("plot", help=(
    "Write a run's figures to runs/<id>/plots: learning curve, trajectories over the flow, an "
    "animation of one episode, and the action mean/std of an early and a late checkpoint. "
    "Given an evaluation JSON instead (e.g. a baseline's), draw its trajectories only."))
def plot_cmd(
    run: Path = typer.Argument(..., help="A run directory, or an evaluation <name>.json."),
    result: str | None = typer.Option(
        None, "--eval", help="Evaluation to draw (name in eval/ or a JSON path; default: "
                             "the latest of the run's policy, evaluated now if none)."),
    episodes: int = typer.Option(100, "--episodes", "-n", min=1,
                                 help="Episodes if an evaluation has to be run."),
    seed: int = typer.Option(0, "--seed", help="Seed of that evaluation and of mu/sigma."),
    trajectories: int = typer.Option(40, "--trajectories", min=1,
                                     help="Trajectories drawn in the overview figure."),
    animate: bool = typer.Option(True, "--animate/--no-animate", help="Write episode.gif."),
    out: Path | None = typer.Option(None, "--out", help="Folder (default: runs/<id>/plots)."),
    reference: bool = typer.Option(
        False, "--reference", help="Also draw the evaluation against the optimal reference: "
                                   "the agent's paths beside the fastest certified ones, "
                                   "T_RL/T_upper and the failures by class (computes the "
                                   "reference when it is not cached: see eval --reference)."),
) -> None:
    from uavflow.evaluate.evaluation import open_run
    from uavflow.evaluate.report import Written, ensure_evaluation, plot_result, plot_run

    if run.suffix == ".json" and run.is_file():
        folder = out or run.parent / f"{run.stem}-plots"
        written = plot_result(run, folder, animate, trajectories)
        json_path = run
    else:
        written = plot_run(run, result, out, episodes, seed, animate, trajectories)
        folder = out or run / "plots"
        json_path = ensure_evaluation(open_run(run), result, episodes, seed)[0] if reference \
            else None
    if reference:
        from uavflow.reference.figures import plot_reference

        written += [Written(p, what) for p, what in plot_reference(json_path, folder)]
    for w in written:
        say(console, f"[green]{escape(str(w.path))}[/]  {escape(w.what)}", markup=True)


@app.command("compare", help=(
    "Overlay the learning curves of several runs (PPO+LSTM red, TD3 blue, PPO green) and "
    "tabulate SR/CR with Wilson 95% intervals from their latest evaluations."))
def compare_cmd(
    runs: list[Path] = typer.Argument(..., help="Run directories."),
    out: Path = typer.Option(Path("runs") / "compare", "--out", help="Output folder."),
    episodes: int = typer.Option(1000, "--episodes", "-n", min=1,
                                 help="Episodes for runs not evaluated yet."),
    seed: int = typer.Option(0, "--seed", help="Seed for runs not evaluated yet."),
    json_out: bool = typer.Option(False, "--json", help="Print the table as JSON."),
) -> None:
    from uavflow.evaluate.report import compare_runs, unpaired

    written, rows = compare_runs(list(runs), out, episodes, seed)
    why = unpaired(rows)
    if json_out:
        print_json({"rows": rows, "paired": not why, "files": [str(w.path) for w in written]})
        return
    if why:
        say(err_console, f"[yellow]note:[/] not a paired comparison: the evaluations differ "
                         f"in {escape(', '.join(why))}", markup=True)
    say(console, "SR / CR with Wilson 95% intervals")
    table = Table()
    for col in ("run", "evaluation", "SR", "CR", "return"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["label"], r["evaluation"], _rate(r["success"]), _rate(r["crash"]),
                      f"{r['return']:.2f}")
    console.print(table)
    for w in written:
        say(console, f"[green]{escape(str(w.path))}[/]  {escape(w.what)}", markup=True)


@app.command("select", help=(
    "Choose a run's checkpoint on validation episodes: re-evaluate the checkpoints with the "
    "best training-time scores (and last) on --episodes fresh held-out episodes and copy the "
    "winner to checkpoints/selected.pt (then: uavflow eval RUN -c selected).\n\n"
    "The validation episodes (--seed) are disjoint from the training-time evaluations and "
    "from the test episodes of uavflow eval (seed 0), so the test stays untouched by the "
    "choice. Writes checkpoints/selected.json (the table) beside it."))
def select_cmd(
    run: Path = typer.Argument(..., help="A run directory (runs/<id>)."),
    candidates: int = typer.Option(16, "--candidates", "-k", min=1,
                                   help="Top checkpoints by training-time success to re-fly."),
    episodes: int = typer.Option(500, "--episodes", "-n", min=1,
                                 help="Validation episodes per candidate."),
    seed: int = typer.Option(2_000_003, "--seed", help="Seed of the validation episodes."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    json_out: bool = typer.Option(False, "--json", help="Print the selection as JSON."),
) -> None:
    from uavflow.evaluate.selection import select_checkpoint

    with _validation_progress(enabled=not (quiet or json_out)) as progress:
        doc = select_checkpoint(run, candidates, episodes, seed, progress=progress)
    if json_out:
        print_json(doc)
        return
    say(console, f"{doc['run']}: {doc['episodes']} validation episodes per checkpoint, "
                 f"seed {doc['seed']}")
    table = Table()
    for col in ("checkpoint", "env steps", "SR", "CR", "return"):
        table.add_column(col, justify="right" if col != "checkpoint" else "left")
    for r in sorted(doc["candidates"], key=lambda r: r["env_steps"]):
        mark = " *" if r["checkpoint"] == doc["selected"] else ""
        table.add_row(r["checkpoint"] + mark, f"{r['env_steps']:,}",
                      f"{100 * r['success']:.1f}%  [{100 * r['success_low']:.1f}, "
                      f"{100 * r['success_high']:.1f}]", f"{100 * r['crash']:.1f}%",
                      f"{r['return']:.2f}")
    console.print(table)
    say(err_console, f"selected {doc['selected']} -> {doc['selected_path']}")


@contextmanager
def _validation_progress(enabled: bool) -> Iterator[Callable[[int, int], None] | None]:
    """A ``progress(i, n)`` callback for select: a transient bar on a terminal, a plain
    line now and then elsewhere, None when disabled."""
    if not enabled:
        yield None
    elif not err_console.is_terminal:
        lines = LineProgress(err_console)
        yield lambda i, n: lines(i, n, f"validating {i}/{n} checkpoints")
    else:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        with Progress(TextColumn("validating"), BarColumn(), MofNCompleteColumn(),
                      console=err_console, transient=True) as bar:
            task = bar.add_task("select", total=None)
            yield lambda i, n: bar.update(task, completed=i, total=n)
