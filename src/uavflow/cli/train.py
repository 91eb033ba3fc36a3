"""``uavflow train``: train PPO+LSTM, PPO or TD3 into a run directory (or resume one)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from uavflow.cli._app import app, err_console
from uavflow.errors import ConfigError

ALGOS = ("ppo-lstm", "ppo", "td3")


@app.command("train")
def train(
    algo: str | None = typer.Option(None, "--algo", help="ppo-lstm, ppo or td3."),
    config: Path | None = typer.Option(None, "--config", help="A JSON run config (examples/)."),
    flow: Path | None = typer.Option(None, "--flow", help="Flow file (default: built-in)."),
    eval_flow: Path | None = typer.Option(
        None, "--eval-flow", help="Held-out flow for evaluation (default: the --flow file, or "
                                  "the built-in held-out flow)."),
    steps: int | None = typer.Option(None, "--steps", help="Total env steps to train to."),
    seed: int | None = typer.Option(None, "--seed", help="Seed (default 0)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where runs/<id>/ goes."),
    sets: list[str] = typer.Option([], "--set", help="Override: key.sub=value (JSON value)."),
    resume: Path | None = typer.Option(None, "--resume", help="Continue runs/<id> from last."),
    tensorboard: bool = typer.Option(False, "--tensorboard", help="Also log TensorBoard."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Train an agent; prints the run directory on stdout when done.

    Ctrl-C finishes the current iteration, writes a checkpoint and exits (code 130);
    `uavflow train --resume runs/<id> [--steps N]` continues bit-exactly.
    """
    from uavflow.runs import apply_sets, prepare, read_config_file, resume_run, start_run

    argv = ["uavflow", *sys.argv[1:]]
    if resume is not None:
        given = (("--algo", algo), ("--config", config), ("--flow", flow),
                 ("--eval-flow", eval_flow), ("--seed", seed), ("--set", sets or None),
                 ("--tensorboard", tensorboard or None))
        extra = [name for name, v in given if v]
        if extra:
            raise ConfigError(f"--resume continues a frozen run; it takes only --steps, "
                              f"not {', '.join(extra)}")
        trainer = resume_run(resume, total_steps=steps, argv=argv)
    else:
        spec = read_config_file(config) if config is not None else {}
        spec = apply_sets(spec, sets)
        if algo is not None:
            if algo not in ALGOS:
                raise ConfigError(f"unknown --algo {algo!r}; choose one of {', '.join(ALGOS)}")
            if spec.get("algo") not in (None, algo):
                raise ConfigError(f"--algo {algo} contradicts the config's algo "
                                  f"{spec['algo']!r}")
            spec["algo"] = algo
        if spec.get("algo") is None:
            raise ConfigError("--algo is required (or an algo in --config)")
        training = dict(spec.get("training") or {})
        if steps is not None:
            training["total_steps"] = steps
        if tensorboard:
            training["tensorboard"] = True
        spec["training"] = training
        if seed is not None:
            spec["seed"] = seed
        trainer = start_run(prepare(spec, flow, eval_flow), runs_dir, argv)

    cfg = trainer.config
    err_console.print(f"[bold]{cfg.algo}[/] run [cyan]{trainer.run_dir}[/] "
                      f"({cfg.agent.num_envs} envs, {cfg.training.threads} thread(s))",
                      highlight=False)
    progress = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(),
        TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
        TextColumn("{task.fields[sps]:>7} steps/s"), TextColumn("return {task.fields[ret]:>7}"),
        TextColumn("SR {task.fields[sr]:>6}"), TimeElapsedColumn(), TimeRemainingColumn(),
        console=err_console, disable=quiet,
    )
    with progress:
        task = progress.add_task("train", total=cfg.training.total_steps,
                                 completed=trainer.agent.env_steps, sps="-", ret="-", sr="-")

        def on_iteration(row: dict) -> None:
            ret, sr = row.get("rolling_return_mean"), row.get("rolling_success_rate")
            progress.update(task, completed=row["env_steps"], sps=f"{row['steps_per_s']:,.0f}",
                            ret="-" if ret != ret else f"{ret:.2f}",
                            sr="-" if sr != sr else f"{sr:.1%}")

        result = trainer.run(on_iteration=on_iteration)
    ev = result.last_eval
    if ev:
        err_console.print(f"eval: SR {ev['eval_success_rate']:.1%}, CR {ev['eval_crash_rate']:.1%}"
                          f", return {ev['eval_return_mean']:.2f} over "
                          f"{ev['eval_episodes']:.0f} held-out episodes", highlight=False)
    if result.status == "interrupted":
        err_console.print(f"interrupted at {result.env_steps:,} steps; checkpoint written. "
                          f"Resume: uavflow train --resume {result.run_dir}", highlight=False)
        typer.echo(str(result.run_dir))
        raise typer.Exit(130)
    typer.echo(str(result.run_dir))
