"""``uavflow sweep run`` and ``uavflow sweep report``: experiments at scale on Ray Tune."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from uavflow.cli._app import app, console, err_console, print_json, say
from uavflow.errors import UavflowError

sweep_app = typer.Typer(
    help="Run a grid of training runs on Ray Tune (embedded, or a cluster) and tabulate it.",
    no_args_is_help=False,
)
app.add_typer(sweep_app, name="sweep")

#: Seconds between the summary lines printed to a non-terminal.
LINE_EVERY_S = 60.0


class Board:
    """The state of every trial, shown as a live rich table on a terminal, else as a plain
    line per state change and a summary line now and then."""

    def __init__(self, trial_ids: list[str], live: bool, what: str = "sweep") -> None:
        self.rows: dict[str, dict[str, Any]] = {
            t: {"state": "pending", "steps": None, "total": None, "sps": None, "sr": None}
            for t in trial_ids}
        self.live_mode = live
        self.what = what  # the summary line's name: "sweep" or "search"
        self._lock = threading.Lock()
        self._last_line = time.monotonic()
        self._live: Any = None

    # -- events from the sweep (Tune's callback thread or the main thread) --
    def __call__(self, trial: str, event: str, data: dict[str, Any]) -> None:
        with self._lock:
            row = self.rows.setdefault(trial, {"state": "pending", "steps": None,
                                               "total": None, "sps": None, "sr": None})
            before = row["state"]
            if event == "skip":
                row["state"] = "done before"
            elif event == "start":
                row["state"] = "running"
            elif event == "recover":
                row["state"] = "restarting"
            elif event == "error":
                row["state"] = "failed"
                row["error"] = data.get("error")
            elif event == "interrupted":
                row["state"] = "interrupted"
            elif event == "complete":
                if row["state"] not in ("failed", "finished"):
                    row["state"] = "stopped"
            if event in ("skip", "result"):
                self._take(row, data, event)
            changed = row["state"] != before
        if self.live_mode and self._live is None:
            self._start()
        if self._live is not None:
            self._live.update(self.table())
        elif changed or time.monotonic() - self._last_line >= LINE_EVERY_S:
            self._line(trial, row, changed)

    @staticmethod
    def _take(row: dict[str, Any], data: dict[str, Any], event: str) -> None:
        for key, name in (("env_steps", "steps"), ("total_steps", "total"),
                          ("steps_per_s", "sps"), ("eval_success_rate", "sr")):
            if data.get(key) is not None:
                row[name] = data[key]
        status = data.get("status")
        if status == "error":
            row["state"], row["error"] = "failed", data.get("error")
        elif status == "finished" and event == "result":
            row["state"] = "finished"
        elif status in ("finished", "skipped") and event == "skip":
            row["state"] = "done before"

    # -- output --
    def table(self) -> Table:
        table = Table(title=None)
        for col, just in (("trial", "left"), ("state", "left"), ("steps", "right"),
                          ("steps/s", "right"), ("SR", "right")):
            table.add_column(col, justify=just)  # type: ignore[arg-type]
        for tid, r in self.rows.items():
            steps = "-" if r["steps"] is None else (
                f"{r['steps']:,}" + (f"/{r['total']:,}" if r["total"] else ""))
            table.add_row(tid, r["state"], steps,
                          "-" if r["sps"] is None else f"{r['sps']:,.0f}",
                          "-" if r["sr"] is None else f"{100 * r['sr']:.1f}%")
        return table

    def _line(self, trial: str, row: dict[str, Any], changed: bool) -> None:
        self._last_line = time.monotonic()
        if changed:
            sr = "" if row["sr"] is None else f", SR {100 * row['sr']:.1f}%"
            steps = "" if row["steps"] is None else f", {row['steps']:,} steps"
            tail = f": {row['error']}" if row.get("error") else ""
            say(err_console, f"trial {trial}: {row['state']}{steps}{sr}{tail}")
        counts: dict[str, int] = {}
        for r in self.rows.values():
            counts[r["state"]] = counts.get(r["state"], 0) + 1
        if not changed:
            say(err_console, f"{self.what}: " + ", ".join(f"{n} {s}" for s, n in counts.items()))

    def _start(self) -> None:
        """The live table, from the first trial event on (so that an error before any
        trial stays one line)."""
        from rich.live import Live

        self._live = Live(self.table(), console=err_console, refresh_per_second=2,
                          transient=False)
        self._live.__enter__()

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._live is not None:
            self._live.update(self.table())
            self._live.__exit__(*exc)
            self._live = None


@sweep_app.command("run")
def run_cmd(
    spec: Path = typer.Argument(..., help="The sweep spec (YAML or JSON; examples/sweeps/)."),
    address: str | None = typer.Option(
        None, "--address", help="Join this Ray cluster (default: RAY_ADDRESS, else start Ray "
                                "embedded on this machine)."),
    max_concurrent: int | None = typer.Option(
        None, "--max-concurrent", min=1, help="Trials at a time (default: as CPUs allow)."),
    sweeps_dir: Path = typer.Option(Path("sweeps"), "--sweeps-dir",
                                    help="Where <sweep>/ goes (shared storage on a cluster)."),
    num_cpus: int | None = typer.Option(
        None, "--num-cpus", min=1, help="CPUs of the embedded Ray (default: all cores)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live table."),
) -> None:
    """Train every trial of SPEC on Ray Tune into <sweeps-dir>/<name>/<trial>/.

    Each trial is an ordinary run directory (as uavflow train makes). Running the same spec
    again skips finished trials and resumes the others from their last checkpoint; another
    spec under the same name is refused. Prints the sweep directory on stdout.
    """
    from uavflow.sweeps import prepare_sweep, run_sweep

    plan = prepare_sweep(spec, sweeps_dir)
    board = Board([t.id for t in plan.trials], live=err_console.is_terminal and not quiet)
    argv = ["uavflow", *sys.argv[1:]]
    with board:
        outcome = run_sweep(plan, address, max_concurrent, num_cpus, board,
                            note=lambda text: say(err_console, text), argv=argv)
        for tid in outcome.unfinished:
            board(tid, "interrupted", {})
    if not board.live_mode:
        err_console.print(board.table())
    if outcome.skipped:
        say(err_console, f"{len(outcome.skipped)} trial(s) had finished before: skipped")
    for tid, msg in outcome.errors.items():
        say(err_console, f"trial {tid} failed: {msg}")
    typer.echo(str(plan.sweep_dir))
    if outcome.unfinished:
        say(err_console, f"{len(outcome.unfinished)} trial(s) did not finish; run the same "
                         f"command again to resume them from their last checkpoint")
        raise typer.Exit(130)
    if outcome.errors:
        raise typer.Exit(1)


@sweep_app.command("report")
def report_cmd(
    sweeps: list[Path] = typer.Argument(..., help="Sweep directories, or sweep names under "
                                                  "--sweeps-dir; several make one table."),
    sweeps_dir: Path = typer.Option(Path("sweeps"), "--sweeps-dir",
                                    help="Where to look for a sweep given by name."),
    out: Path | None = typer.Option(None, "--out", "-o",
                                    help="Where the report goes (default: the sweep's "
                                         "report/; required for several sweeps)."),
    title: str | None = typer.Option(None, "--title", help="The report's heading."),
    episodes: int = typer.Option(1000, "--episodes", "-n", min=1,
                                 help="Test episodes (held-out record, seed 0)."),
    select_episodes: int = typer.Option(500, "--select-episodes", min=1,
                                        help="Validation episodes per candidate checkpoint."),
    candidates: int = typer.Option(16, "--candidates", "-k", min=1,
                                   help="Checkpoints re-flown on validation episodes."),
    figure: bool = typer.Option(True, "--figure/--no-figure",
                                help="Write curves.png, cells.png and failures.png."),
    reference: bool = typer.Option(
        False, "--reference", help="Also judge each cell against the optimal reference of its "
                                   "test episodes (uavflow.reference; about 10 min per 1000 "
                                   "new episodes, then cached)."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Tabulate sweeps: pooled SR/CR per cell, beside the baselines.

    Per (algo, overrides) cell: the pooled SR/CR with Wilson intervals and the per-seed values
    of the checkpoint chosen on validation episodes, tested on disjoint held-out episodes
    beside the straight and planner baselines, and the published SR/CR the spec states under
    its paper key; Welch comparisons between cells; the selected
    checkpoints' validation SR and late-training drop; where the failures are; with
    --reference, the optimal reference's bounds. Writes report.md, report.json, curves.png,
    cells.png and failures.png (in the sweep's report/ folder, or --out). Several sweeps
    make one table, their cells in the order given: trials that differ only in the seed pool
    into one cell, so a sweep split into parts reads as one.
    """
    import torch

    from uavflow.sweeps.report import find_sweep, sweep_report

    # One thread, as training: the networks are tiny and a shared machine makes more cost
    # several times as much (benchmarks/results/train.md).
    torch.set_num_threads(1)
    folders = [find_sweep(s, sweeps_dir) for s in sweeps]
    if len(folders) > 1 and out is None:
        raise UavflowError("several sweeps make one table: say where it goes with --out DIR")
    progress = None if json_out else (lambda text: say(err_console, text))
    report = sweep_report(folders, episodes=episodes, select_episodes=select_episodes,
                          candidates=candidates, figure=figure, progress=progress,
                          out_dir=out, title=title, reference=reference)
    if json_out:
        print_json(report.document)
        return
    console.print(report.markdown_table, markup=False, highlight=False, soft_wrap=True)
    for path in report.files:
        say(console, f"[green]{escape(str(path))}[/]", markup=True)


@app.command("tune")
def tune_cmd(
    spec: Path = typer.Argument(..., help="The tune spec (YAML or JSON; examples/sweeps/)."),
    address: str | None = typer.Option(
        None, "--address", help="Join this Ray cluster (default: RAY_ADDRESS, else start Ray "
                                "embedded on this machine)."),
    max_concurrent: int | None = typer.Option(
        None, "--max-concurrent", min=1, help="Trials at a time (default: as CPUs allow)."),
    tunes_dir: Path = typer.Option(Path("tunes"), "--tunes-dir",
                                   help="Where <name>/ goes (shared storage on a cluster)."),
    num_cpus: int | None = typer.Option(
        None, "--num-cpus", min=1, help="CPUs of the embedded Ray (default: all cores)."),
    json_out: bool = typer.Option(False, "--json", help="Print the trials as JSON."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live table of the trials."),
) -> None:
    """Search hyperparameters on Ray Tune (Optuna TPE, ASHA early stopping).

    TPE proposes configs, ASHA stops weak trials early, and the best trial on validation
    episodes is written as <name>/best_config.json (for uavflow train --config), beside a
    table of all trials (trials.md, trials.csv).

    Scores come from the trials' training-time evaluations and, at the end, validation
    episodes; the test episodes of uavflow eval are never flown.
    """
    from uavflow.sweeps.tune import load_tune_spec, plan_tune, run_tune

    plan = plan_tune(load_tune_spec(spec), tunes_dir)
    argv = ["uavflow", *sys.argv[1:]]
    say(err_console, f"search {plan.spec.name}: {plan.spec.trials} trial(s) of "
                     f"{plan.spec.algo} -> {plan.tune_dir}")
    board = Board([], live=err_console.is_terminal and not quiet, what="search")
    with board:
        outcome = run_tune(plan, address, max_concurrent, num_cpus,
                           note=lambda text: say(err_console, text), argv=argv,
                           on_event=board)
    if json_out:
        print_json({"rows": outcome.rows, "best": outcome.best,
                    "best_config": str(outcome.best_config) if outcome.best_config else None})
    else:
        keys = list(plan.spec.space)
        console.print(_trials_table(outcome.rows, keys if len(keys) <= TABLE_KNOBS else [],
                                    outcome.best))
        if len(keys) > TABLE_KNOBS:
            say(err_console, f"every trial's {len(keys)} knobs: {plan.tune_dir / 'trials.md'}")
    if outcome.best_config is None:
        say(err_console, "no trial ran to the end: no best config")
        raise typer.Exit(1)
    say(err_console, f"best: {outcome.best['trial']} {outcome.best['params']} -> "
                     f"{outcome.best_config}")


#: Above this many knobs the printed table leaves them to trials.md: a row of 18 knobs is
#: unreadable at any terminal width.
TABLE_KNOBS = 4


def _trials_table(rows: list[dict[str, Any]], keys: list[str], best: dict[str, Any] | None
                  ) -> Table:
    table = Table()
    for col in ("trial", "state", *keys, "env steps", "score", "validation"):
        table.add_column(col)
    for r in rows:
        mark = " *" if best is not None and r["trial"] == best["trial"] else ""
        table.add_row(r["trial"] + mark, r["state"],
                      *(_short(r["params"].get(k)) for k in keys), _short(r["env_steps"]),
                      _short(r["score"]), _short(r["val_score"]))
    return table


def _short(v: Any) -> str:
    from uavflow.sweeps.tune import format_cell

    return format_cell(v, str)
