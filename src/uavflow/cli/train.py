"""``uavflow train``: train PPO+LSTM, PPO or TD3 into a run directory (or resume one)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from uavflow.cli._app import LineProgress, app, err_console, say
from uavflow.errors import ConfigError

ALGOS = ("ppo-lstm", "ppo", "td3")
#: uavflow.agents.config.PresetName, named here so that --help imports no agent code (a test
#: keeps the two equal).
AGENT_PRESETS = ("paper", "default", "authors-text", "authors-code", "paper-best")


@app.command("train")
def train(
    algo: str | None = typer.Option(None, "--algo", help="ppo-lstm, ppo or td3."),
    config: Path | None = typer.Option(None, "--config", help="A JSON run config (examples/)."),
    env_preset: str | None = typer.Option(
        None, "--env-preset", help="Env preset (paper, default, head_vel), as --set env.preset."),
    agent_preset: str | None = typer.Option(
        None, "--agent-preset", help=f"Agent preset ({', '.join(AGENT_PRESETS)}; default "
                                     f"default), as --set preset."),
    flow: Path | None = typer.Option(
        None, "--flow", help="Flow file (default: built-in), or a city family's manifest "
                             "(uavflow flow generate -c urban-family): train on its train "
                             "layouts, evaluate during training on its val layouts."),
    eval_flow: Path | None = typer.Option(
        None, "--eval-flow", help="Held-out flow for evaluation (default: the --flow file, or "
                                  "the built-in held-out flow; a family's val layouts)."),
    steps: int | None = typer.Option(None, "--steps", help="Total env steps to train to."),
    seed: int | None = typer.Option(None, "--seed", help="Seed (default 0)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where runs/<id>/ goes."),
    sets: list[str] = typer.Option([], "--set", metavar="KEY.SUB=VALUE",
                                   help="Override a config value (JSON value); repeatable."),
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
        given = (("--algo", algo), ("--config", config), ("--env-preset", env_preset),
                 ("--agent-preset", agent_preset), ("--flow", flow),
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
        if env_preset is not None:
            env = spec.get("env")
            env = dict(env) if isinstance(env, dict) else {}
            if env.get("preset") not in (None, env_preset):
                raise ConfigError(f"--env-preset {env_preset} contradicts the config's env "
                                  f"preset {env['preset']!r}")
            spec["env"] = {**env, "preset": env_preset}
        if agent_preset is not None:
            if spec.get("preset") not in (None, agent_preset):
                raise ConfigError(f"--agent-preset {agent_preset} contradicts the config's "
                                  f"agent preset {spec['preset']!r}")
            spec["preset"] = agent_preset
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
    err_console.print(f"[bold]{cfg.algo}[/] run [cyan]{escape(str(trainer.run_dir))}[/] "
                      f"({cfg.agent.num_envs} envs, {cfg.training.threads} thread(s))",
                      highlight=False, soft_wrap=True)
    total = cfg.training.total_steps
    if quiet:
        result = trainer.run()
    elif err_console.is_terminal:
        result = _run_with_bar(trainer, total)
    else:  # a log file or a pipe: a plain line now and then
        report = LineProgress(err_console)
        result = trainer.run(
            on_iteration=lambda row: report(row["env_steps"], total, _line(row, total)))
    ev = result.last_eval
    if ev:
        # A finished run's is of its final weights (last.pt); a stopped one's is the latest
        # training-time evaluation, of the weights at that iteration.
        which = "eval of last.pt" if result.status == "finished" else "latest training-time eval"
        say(err_console, f"{which}: SR {ev['eval_success_rate']:.1%}, CR "
                         f"{ev['eval_crash_rate']:.1%}, return {ev['eval_return_mean']:.2f} "
                         f"over {ev['eval_episodes']:.0f} held-out episodes")
    if result.status == "interrupted":
        say(err_console, f"interrupted at {result.env_steps:,} steps; checkpoint written. "
                         f"Resume: uavflow train --resume {result.run_dir}")
        typer.echo(str(result.run_dir))
        raise typer.Exit(130)
    typer.echo(str(result.run_dir))


def _fields(row: dict[str, Any]) -> dict[str, str]:
    """Steps/s, rolling return and success rate of an iteration row, formatted."""
    ret, sr = row.get("rolling_return_mean"), row.get("rolling_success_rate")
    return {"sps": f"{row['steps_per_s']:,.0f}",
            "ret": "-" if ret is None or ret != ret else f"{ret:.2f}",
            "sr": "-" if sr is None or sr != sr else f"{sr:.1%}"}


def _line(row: dict[str, Any], total: int) -> str:
    """The plain progress line of a non-terminal (a log file, a pipe)."""
    f = _fields(row)
    return (f"train {row['env_steps']:,}/{total:,} steps, {f['sps']} steps/s, "
            f"return {f['ret']}, SR {f['sr']}")


def _run_with_bar(trainer: Any, total: int) -> Any:
    """Train under a live rich progress bar (a terminal only)."""
    progress = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(),
        TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
        TextColumn("{task.fields[sps]:>7} steps/s"), TextColumn("return {task.fields[ret]:>7}"),
        TextColumn("SR {task.fields[sr]:>6}"), TimeElapsedColumn(), TimeRemainingColumn(),
        console=err_console,
    )
    with progress:
        task = progress.add_task("train", total=total, completed=trainer.agent.env_steps,
                                 sps="-", ret="-", sr="-")
        return trainer.run(on_iteration=lambda row: progress.update(
            task, completed=row["env_steps"], **_fields(row)))
