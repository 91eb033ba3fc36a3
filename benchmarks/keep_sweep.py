"""Copy the small files of a finished sweep or search into the repository, so its table
re-derives.

    .venv/bin/python benchmarks/keep_sweep.py SWEEP_DIR DEST
    .venv/bin/python benchmarks/keep_sweep.py TUNE_DIR DEST     # a `uavflow tune` folder

Per trial: ``config.json``, ``facts.json``, ``metrics.csv``, ``sweep_facts.json``,
``timing.csv``, the evaluation summaries ``eval/*.json``, ``checkpoints/selected.json`` and
``checkpoints/selected.pt`` with the policy only (optimiser states and the replay buffer
dropped: they are most of a checkpoint's size and no table needs them); and the sweep's
``sweep.json``. Of a search (``tune.json``): its record (``tune.json``, ``trials.*``,
``best_config.json``) and per trial the same small files and validation summaries, no
checkpoint (no table tests a search trial). Never flow records. Prints the total size.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
from pathlib import Path

#: Agent-state keys a tested policy does not need (PPO's optimiser; TD3's two and its replay).
DROPPED = ("optimizer", "actor_opt", "critic_opt", "replay")
SMALL_FILES = ("config.json", "facts.json", "metrics.csv", "sweep_facts.json", "timing.csv")

#: What a kept report's ``+dirty`` commit held beyond its commit, for the sweeps of issue 31
#: (their results pages quote it).
FAMILIES_DIRTY = ("the worktree also held the untracked `families/` folder of issue 31's city "
                  "family, data only, which the commit check counted until commit 93c10c8 "
                  "ignored it; the code was the commit's")


def keep(sweep: Path, dest: Path) -> int:
    """Copy ``sweep``'s small files under ``dest``; the bytes written."""
    import torch

    from uavflow.io import atomic_write_bytes

    doc = json.loads((sweep / "sweep.json").read_text())
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(sweep / "sweep.json", dest / "sweep.json")
    for trial in doc["trials"]:
        src, out = sweep / trial["id"], dest / "runs" / trial["id"]
        if not (src / "checkpoints" / "selected.pt").is_file():
            raise SystemExit(f"{src} has no selected checkpoint: run uavflow sweep report first")
        (out / "checkpoints").mkdir(parents=True, exist_ok=True)
        (out / "eval").mkdir(exist_ok=True)
        for name in SMALL_FILES:
            if (src / name).is_file():
                shutil.copy2(src / name, out / name)
        for f in (src / "eval").glob("*.json"):
            shutil.copy2(f, out / "eval" / f.name)
        shutil.copy2(src / "checkpoints" / "selected.json", out / "checkpoints" / "selected.json")
        ck = torch.load(src / "checkpoints" / "selected.pt", weights_only=False)
        for key in DROPPED:
            ck["agent"].pop(key, None)
        buf = io.BytesIO()
        torch.save(ck, buf)
        atomic_write_bytes(out / "checkpoints" / "selected.pt", buf.getvalue())
    return sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())


#: A search's own record (``uavflow tune``), beside its trials' folders.
TUNE_FILES = ("tune.json", "trials.md", "trials.csv", "trials.json", "trials.png",
              "best_config.json")


def keep_tune(tune: Path, dest: Path) -> int:
    """Copy a search's record and its trials' small files under ``dest``; the bytes written."""
    rows = json.loads((tune / "trials.json").read_text())["rows"]
    dest.mkdir(parents=True, exist_ok=True)
    for name in TUNE_FILES:
        if (tune / name).is_file():
            shutil.copy2(tune / name, dest / name)
    for row in rows:
        src, out = tune / row["trial"], dest / "runs" / row["trial"]
        if not src.is_dir():
            continue  # a trial that failed before its folder existed: its row says so
        out.mkdir(parents=True, exist_ok=True)
        for name in SMALL_FILES:
            if (src / name).is_file():
                shutil.copy2(src / name, out / name)
        for f in (src / "eval").glob("*.json"):
            (out / "eval").mkdir(exist_ok=True)
            shutil.copy2(f, out / "eval" / f.name)
    return sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", type=Path, help="the sweep's folder (<sweeps-dir>/<name>) or "
                        "a search's (<tunes-dir>/<name>)")
    parser.add_argument("dest", type=Path, help="where its small files go")
    args = parser.parse_args()
    copy = keep_tune if (args.sweep / "tune.json").is_file() else keep
    print(f"{copy(args.sweep, args.dest) / 1e6:.1f} MB in {args.dest}")


if __name__ == "__main__":
    main()
