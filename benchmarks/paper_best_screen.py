"""Issue 28's screen, by the rules `benchmarks/results/paper_best_plan.md` fixed before the
search: R1 picks the candidates from the search's tables, R2 picks the configuration from the
screen's validation episodes. Neither reads a test episode.

    .venv/bin/python benchmarks/paper_best_screen.py specs
    uavflow sweep run examples/sweeps/paper_best_screen_today.yaml      # and each candidate's
    .venv/bin/python benchmarks/paper_best_screen.py decide --sweeps-dir sweeps

``specs`` (R1) reads the committed ``trials.json`` of both PPO+LSTM search parts, takes the
:data:`CANDIDATES` trials with the highest validation SR among those that ran to the full
budget (ties: the higher training-time score, then the trial id) and writes one sweep spec
per candidate, 3 seeds x 8M env steps, plus ``paper_best_screen_today.yaml``: today's
PPO+LSTM, `lstm_decline`'s cell D, on the same seeds and budget. It prints each spec's
estimated wall time from the trial's measured env steps/s.

``decide`` (R2) re-flies each finished screen run's best checkpoints on the validation
episodes (``uavflow select``; a selection already made is reused, as ``uavflow sweep
report`` does), and writes ``screen.md`` and ``screen.json``: per candidate the mean per-seed
validation SR of its selected checkpoint, the chosen one, and whether it beats today's.

``confirm`` (stage 3) writes the confirmation's sweep specs from ``screen.json``: the
``paper-best`` agent preset, 5 seeds x 30M env steps in the groups ``decide`` fixed from the
chosen configuration's measured speed. It refuses while the preset differs from the choice.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "paper_best"
SPECS = ROOT / "examples" / "sweeps"
#: The two search parts (plan, stage 1), each kept under RESULTS/<name>/.
PARTS = ("tune_paper_ppo_lstm_a", "tune_paper_ppo_lstm_b")
CANDIDATES = 3  # R1
SEEDS = (0, 1, 2)
STEPS = 8_000_000
PREFIX = "paper_best_screen"
TODAY = f"{PREFIX}_today"
#: `lstm_decline`'s cell D as `examples/sweeps/lstm_decline.yaml` states it.
TODAY_AGENT = {"agent.target_kl": None, "agent.chunk_len": 80}
TRAINING = {"eval_every": 5, "eval_episodes": 100, "checkpoint_every": 10}  # as lstm_decline
PAPER = {"ppo-lstm": [98.7, 0.1]}


def _rank_key(row: dict[str, Any]) -> tuple[float, float, str]:
    score = row["score"] if row["score"] is not None else float("-inf")
    return (-row["val_score"], -score, row["trial"])


def candidates(tables: dict[str, list[dict[str, Any]]], count: int = CANDIDATES
               ) -> list[dict[str, Any]]:
    """R1: the ``count`` rows with the highest validation SR over every part's table, among
    the trials that ran to the full budget (a validation SR exists only for those); each row
    gains its ``part``."""
    rows = [{**r, "part": part} for part, table in tables.items() for r in table
            if r.get("val_score") is not None]
    return sorted(rows, key=_rank_key)[:count]


def sweep_name(row: dict[str, Any]) -> str:
    """``paper_best_screen_a_tae492a4c`` for trial ``ppo-lstm-tae492a4c`` of part a."""
    return f"{PREFIX}_{row['part'].rsplit('_', 1)[-1]}_{row['trial'].rsplit('-', 1)[-1]}"


def spec_text(name: str, agent: dict[str, Any], why: str) -> str:
    """A screen sweep spec: the `paper` env preset, ``agent`` overrides, 3 seeds x 8M."""
    import yaml

    doc = {"name": name, "algos": ["ppo-lstm"], "seeds": list(SEEDS),
           "overrides": {"env.preset": "paper", **agent}, "flows": ["builtin"],
           "steps": STEPS, "training": TRAINING, "resources": {"cpus": 1, "torch_threads": 1},
           "paper": PAPER}
    head = (f"# Issue 28's screen (benchmarks/results/paper_best_plan.md, stage 2): {why}\n"
            "# Written by benchmarks/paper_best_screen.py specs; not edited by hand.\n"
            f"#   uavflow sweep run examples/sweeps/{name}.yaml\n")
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


def steps_per_s(run_dir: Path) -> float | None:
    """The median env steps/s of a run's iterations after the first (which compiles)."""
    import csv

    path = run_dir / "timing.csv"
    if not path.is_file():
        return None
    with path.open(newline="") as fh:
        rates = [float(r["steps_per_s"]) for r in csv.DictReader(fh)][1:]
    return statistics.median(rates) if rates else None


def write_specs(results: Path = RESULTS, out: Path = SPECS) -> list[tuple[Path, float | None]]:
    """R1's specs, and today's; (spec path, estimated core-hours) each."""
    from uavflow.io import atomic_write_text

    tables = {}
    for part in PARTS:
        path = results / part / "trials.json"
        if not path.is_file():
            raise SystemExit(f"{path} is missing: run and keep both search parts first")
        tables[part] = json.loads(path.read_text())["rows"]
    written = []
    for row in candidates(tables):
        name = sweep_name(row)
        agent = {k: v for k, v in row["params"].items()}
        why = (f"candidate {row['trial']} of {row['part']}, validation SR {row['val_score']:.3f} "
               f"at {row['env_steps']:,} env steps")
        atomic_write_text(out / f"{name}.yaml", spec_text(name, agent, why))
        rate = steps_per_s(results / row["part"] / "runs" / row["trial"])
        hours = len(SEEDS) * STEPS / rate / 3600 if rate else None
        written.append((out / f"{name}.yaml", hours))
    atomic_write_text(out / f"{TODAY}.yaml", spec_text(
        TODAY, TODAY_AGENT, "today's PPO+LSTM (the `default` agent preset, lstm_decline's "
        "cell D) on flow v2, the yardstick of rule R2"))
    written.append((out / f"{TODAY}.yaml", None))
    return written


# -- R2 ---------------------------------------------------------------------------------------
def validation_srs(sweep: Path, select: bool = True) -> list[float | None]:
    """Per trial of a screen sweep (seed order): its selected checkpoint's validation SR,
    selecting first where a finished run has none; None for a run not finished. Reads a
    sweep folder or its copy by ``keep_sweep.py``."""
    from uavflow.evaluate.selection import select_checkpoint
    from uavflow.sweeps.report.runs import _validation

    out: list[float | None] = []
    for run in _run_dirs(sweep):
        facts = json.loads((run / "sweep_facts.json").read_text()) \
            if (run / "sweep_facts.json").is_file() else {}
        if not (run / "checkpoints" / "selected.json").is_file():
            if not (facts.get("finished") and select):
                out.append(None)
                continue
            select_checkpoint(run)
        out.append(_validation(run))
    return out


def _run_dirs(sweep: Path) -> list[Path]:
    """A screen sweep's trial folders in seed order, live or kept by ``keep_sweep.py``
    (``runs/<id>``)."""
    trials = sorted(json.loads((sweep / "sweep.json").read_text())["trials"],
                    key=lambda t: t["seed"])
    return [sweep / t["id"] if (sweep / t["id"]).is_dir() else sweep / "runs" / t["id"]
            for t in trials]


def decide(srs: dict[str, list[float | None]], today: str = TODAY) -> dict[str, Any]:
    """R2 on per-seed validation SRs of each screen sweep (``today`` among them): the
    candidate with the highest mean, and whether that mean beats today's. A sweep with an
    unfinished seed has no mean and cannot be chosen."""
    means = {name: (statistics.fmean(v) if v and all(x is not None for x in v) else None)
             for name, v in srs.items()}
    ranked = sorted((n for n in srs if n != today and means[n] is not None),
                    key=lambda n: (-means[n], n))
    chosen = ranked[0] if ranked else None
    base = means.get(today)
    beats = None if chosen is None or base is None else means[chosen] > base
    return {"means": means, "per_seed": srs, "chosen": chosen, "today": base,
            "beats_today": beats}


#: The confirmation (plan, stage 3): 5 seeds x 30M, split into sweeps that each finish in one
#: session of 2 cores (about 2.5 h of training).
CONFIRM_SEEDS, CONFIRM_STEPS, CORES, SESSION_H = 5, 30_000_000, 2, 2.5


def confirmation_split(rate: float, seeds: int = CONFIRM_SEEDS, steps: int = CONFIRM_STEPS,
                       cores: int = CORES, session_h: float = SESSION_H) -> list[list[int]]:
    """The confirmation's seeds in groups, one sweep each, from a trial's env steps/s with
    ``cores`` trials at a time: as many rounds per sweep as fit in ``session_h``, at least
    one round (a trial longer than a session is then split no further here)."""
    hours = steps / rate / 3600
    per_sweep = cores * max(1, int(session_h // hours))
    order = list(range(seeds))
    return [order[i:i + per_sweep] for i in range(0, seeds, per_sweep)]


def markdown(result: dict[str, Any], specs: dict[str, dict[str, Any]]) -> str:
    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}"

    lines = ["# Issue 28's screen: rule R2 on validation episodes", "",
             "Each screen sweep: 3 seeds (0-2) x 8M env steps on the `paper` task, flow v2. "
             "Per seed, the validation SR (500 episodes, seed 2000003) of the checkpoint "
             "`uavflow select` chose; the test episodes were not flown. Written by "
             "`benchmarks/paper_best_screen.py decide`.", "",
             "| sweep | validation SR %, mean | per seed | agent overrides |", "|---|---:|---|---|"]
    for name in sorted(result["means"], key=lambda n: (n != TODAY, n)):
        agent = {k.removeprefix("agent."): v for k, v in specs[name].items()
                 if k.startswith("agent.")}
        mark = " **chosen**" if name == result["chosen"] else ""
        lines.append(f"| {name}{mark} | {pct(result['means'][name])} | "
                     f"{' / '.join(pct(v) for v in result['per_seed'][name])} | "
                     f"{json.dumps(agent, sort_keys=True)} |")
    lines.append("")
    if result["chosen"] is None:
        lines.append("No candidate has finished all its seeds: nothing is chosen yet.")
    elif result["beats_today"]:
        lines.append(f"Chosen: {result['chosen']}, whose mean beats today's PPO+LSTM "
                     f"({pct(result['means'][result['chosen']])} against {pct(result['today'])}).")
    else:
        lines.append(f"No candidate's mean beats today's PPO+LSTM ({pct(result['today'])}): by "
                     f"rule R2 the search found nothing, and the confirmation runs the best "
                     f"candidate, {result['chosen']}, labelled as such.")
    if result.get("steps_per_s"):
        hours = CONFIRM_STEPS / result["steps_per_s"] / 3600
        lines += ["", f"The chosen configuration trained at {result['steps_per_s']:,.0f} env "
                  f"steps/s per trial (median of its screen runs, {CORES} at a time), so a "
                  f"{CONFIRM_STEPS // 1_000_000}M run takes about {hours:.1f} h: the "
                  f"confirmation's seeds split into sweeps "
                  f"{' and '.join(str(g) for g in result['confirmation_split'])}."]
    return "\n".join(lines) + "\n"


def run_decide(sweeps_dir: Path, results: Path = RESULTS, select: bool = True
               ) -> dict[str, Any]:
    from uavflow.io import atomic_write_json, atomic_write_text
    from uavflow.sweeps.spec import load_spec

    names = sorted(p.stem for p in SPECS.glob(f"{PREFIX}_*.yaml"))
    if TODAY not in names or len(names) < 2:
        raise SystemExit(f"no screen specs in {SPECS}: run `paper_best_screen.py specs` first")
    srs, specs = {}, {}
    for name in names:
        specs[name] = dict(load_spec(SPECS / f"{name}.yaml").overrides)
        sweep = sweeps_dir / name
        srs[name] = validation_srs(sweep, select) if (sweep / "sweep.json").is_file() \
            else [None] * len(SEEDS)
    result = decide(srs)
    result["agent"] = None if result["chosen"] is None else {
        k.removeprefix("agent."): v for k, v in specs[result["chosen"]].items()
        if k.startswith("agent.")}
    rates = [steps_per_s(run) for run in _run_dirs(sweeps_dir / result["chosen"])] \
        if result["chosen"] else []
    rates = [r for r in rates if r is not None]
    result["steps_per_s"] = statistics.median(rates) if rates else None
    result["confirmation_split"] = (confirmation_split(result["steps_per_s"])
                                    if result["steps_per_s"] else None)
    atomic_write_json(results / "screen.json", result)
    atomic_write_text(results / "screen.md", markdown(result, specs))
    return result


# -- stage 3 ----------------------------------------------------------------------------------
CONFIRM = "paper_best_confirm"
PRESET = "paper-best"
#: As experiment B's tuned runs (`paper_task_tuned_ppo_lstm_a.yaml`), the baselines of rules 2-3.
CONFIRM_TRAINING = {"eval_every": 5, "eval_episodes": 100, "checkpoint_every": 10}


def confirm_text(name: str, seeds: list[int], groups: list[list[int]], rate: float) -> str:
    """One confirmation sweep: the `paper-best` preset on `paper`, ``seeds`` x 30M."""
    import yaml

    doc = {"name": name, "algos": ["ppo-lstm"], "seeds": seeds,
           "overrides": {"preset": PRESET, "env.preset": "paper"}, "flows": ["builtin"],
           "steps": CONFIRM_STEPS, "training": CONFIRM_TRAINING,
           "resources": {"cpus": 1, "torch_threads": 1}, "paper": PAPER}
    names = " ".join(f"{CONFIRM}_{chr(97 + i)}" for i in range(len(groups)))
    head = (f"# Issue 28's confirmation (benchmarks/results/paper_best_plan.md, stage 3): the "
            f"`{PRESET}` agent preset,\n# seeds {seeds} of {CONFIRM_SEEDS} x "
            f"{CONFIRM_STEPS // 1_000_000}M env steps; split {groups} from the screen's "
            f"{rate:,.0f} env steps/s per trial.\n"
            "# Written by benchmarks/paper_best_screen.py confirm; not edited by hand.\n"
            f"#   uavflow sweep run examples/sweeps/{name}.yaml --num-cpus {CORES}\n"
            f"#   uavflow sweep report {names} \\\n"
            "#       paper_task_tuned_ppo_lstm_a paper_task_tuned_ppo_lstm_b paper_task_tuned_ppo "
            "--reference --out <dir>\n")
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


def write_confirm(results: Path = RESULTS, out: Path = SPECS) -> list[Path]:
    """The confirmation's specs, one per group of ``screen.json``'s split."""
    from uavflow.agents.config import _preset_values
    from uavflow.errors import ConfigError
    from uavflow.io import atomic_write_text

    path = results / "screen.json"
    if not path.is_file():
        raise SystemExit(f"{path} is missing: run `paper_best_screen.py decide` first")
    screen = json.loads(path.read_text())
    if not screen.get("confirmation_split") or not screen.get("agent"):
        raise SystemExit(f"{path} chose nothing yet: the screen has not finished")
    want = {**_preset_values("ppo-lstm", "default"), **screen["agent"]}
    try:
        have = _preset_values("ppo-lstm", PRESET)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise SystemExit(f"agent preset {PRESET} is missing ({exc}): add it first") from None
    if have != want:
        diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
        raise SystemExit(f"agent preset {PRESET} differs from {path.name}'s choice at {diff}")
    groups = screen["confirmation_split"]
    written = []
    for i, seeds in enumerate(groups):
        name = f"{CONFIRM}_{chr(97 + i)}"
        atomic_write_text(out / f"{name}.yaml",
                          confirm_text(name, seeds, groups, screen["steps_per_s"]))
        written.append(out / f"{name}.yaml")
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("specs", help="R1: write the screen's sweep specs")
    d = sub.add_parser("decide", help="R2: choose on the screen's validation episodes")
    d.add_argument("--sweeps-dir", type=Path, default=Path("sweeps"))
    sub.add_parser("confirm", help="stage 3: write the confirmation's sweep specs")
    args = parser.parse_args(argv)
    if args.command == "confirm":
        for path in write_confirm():
            print(path.relative_to(ROOT))
    elif args.command == "specs":
        for path, hours in write_specs():
            est = "" if hours is None else f" (about {hours:.1f} core-hours at the trial's rate)"
            print(f"{path.relative_to(ROOT)}{est}")
    else:
        result = run_decide(args.sweeps_dir)
        print(f"chosen: {result['chosen']}; beats today's: {result['beats_today']}; "
              f"written {(RESULTS / 'screen.md').relative_to(ROOT)}")


if __name__ == "__main__":
    sys.exit(main())
