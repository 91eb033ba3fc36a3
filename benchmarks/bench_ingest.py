"""Wall time and peak memory of ``uavflow ingest`` on a 300-snapshot 2D Nek5000 series.

    .venv/bin/python benchmarks/bench_ingest.py [--snapshots 300] [--keep DIR]

Writes a synthetic series with the project's own Nek5000 writer into a temporary
folder: the paper's domain (x in [-2, 4], y in [0, 3], h = 1) meshed by 48 x 24
spectral elements of 10 x 10 GLL nodes with the two buildings cut out as holes
(1104 elements, 110,400 nodal points), an unsteady analytic velocity, single
precision, coordinates in the first file only. Then runs the real console script
``uavflow ingest ... --nx 240 --ny 120`` in a child process limited to 2 threads
and reports its wall-clock time and peak RSS (``ru_maxrss`` of the child). The
input files were just written, so they are read from the page cache. The machine
is shared: the load average is reported beside the figures, which are the best
of ``--repeats`` runs. Writes ``benchmarks/results/ingest.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from uavflow.flow.dataset import open_flow
from uavflow.flow.ingest.gll import gll_points
from uavflow.flow.nek5000 import write_field
from uavflow.io import atomic_write_text

OUT = Path(__file__).parent / "results" / "ingest.md"
BUILDINGS = ((-0.25, 0.25, 0.0, 1.0), (1.25, 1.75, 0.0, 0.5))


def paper_mesh(ex: int = 48, ey: int = 24, n: int = 10) -> np.ndarray:
    """Coordinates ``(nel, 2, 1, n, n)`` of the paper's domain minus the buildings."""
    g = (gll_points(n) + 1) / 2
    hx, hy = 6.0 / ex, 3.0 / ey
    out = []
    for j in range(ey):
        for i in range(ex):
            x0, y0 = -2.0 + i * hx, j * hy
            cx, cy = x0 + hx / 2, y0 + hy / 2
            if any(a < cx < b and c < cy < d for a, b, c, d in BUILDINGS):
                continue
            X, Y = np.meshgrid(x0 + hx * g, y0 + hy * g)
            out.append(np.stack([X, Y])[:, None])
    return np.array(out)


def velocity(coords: np.ndarray, t: float) -> np.ndarray:
    x, y = coords[:, 0], coords[:, 1]
    u = 1.0 + 0.3 * np.sin(2.0 * x - 3.0 * t) * np.cos(1.5 * y) * np.tanh(4 * y)
    v = 0.3 * np.cos(2.0 * x - 3.0 * t) * np.sin(1.5 * y) * np.tanh(4 * y)
    return np.stack([u, v], axis=1)


def write_series(folder: Path, snapshots: int, dt: float = 0.0875) -> tuple[list[Path], int]:
    coords = paper_mesh()
    paths = []
    for k in range(snapshots):
        t = k * dt
        vel = velocity(coords, t)
        paths.append(write_field(folder / f"urban0.f{k + 1:05d}",
                                 coords=coords if k == 0 else None, velocity=vel,
                                 pressure=vel[:, 0] ** 2, time=t, istep=100 * k))
    return paths, coords[:, 0].size


def run_once(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MiB) of one child process."""
    env = dict(os.environ, OMP_NUM_THREADS="2", OPENBLAS_NUM_THREADS="2", MKL_NUM_THREADS="2",
               NUMBA_NUM_THREADS="2")
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode:
        sys.exit(f"ingest failed: {r.stderr.strip()}")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    # ru_maxrss of the children is the largest of any child so far (KiB on Linux).
    return wall, max(peak, before) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshots", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="write the series here and keep it")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_ingest_") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        paths, npts = write_series(folder, args.snapshots)
        t_write = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in paths) / 2**20
        out = Path(tmp) / "urban.nc"
        exe = Path(sys.executable).parent / "uavflow"
        cmd = [str(exe), "ingest", *map(str, paths), "-o", str(out), "--nx", "240", "--ny",
               "120", "--no-progress", "--force"]
        load = os.getloadavg()
        runs = [run_once(cmd) for _ in range(args.repeats)]
        wall = min(w for w, _ in runs)
        rss = runs[0][1]  # the first child's peak (later ones cannot lower the maximum)
        flow = open_flow(out)
        out_mb = out.stat().st_size / 2**20
        summary = (f"{flow.nt} frames, {flow.x.size} x {flow.y.size}, "
                   f"{len(flow.obstacles)} obstacle(s) {flow.obstacles.round(3).tolist()}")

    all_runs = ", ".join(f"{w:.1f}" for w, _ in runs)
    shown = shlex.join(cmd[:2] + [str(folder / "urban0.f00001"), "...",
                                  str(folder / f"urban0.f{args.snapshots:05d}")] + cmd[-8:])
    text = f"""# `uavflow ingest` benchmark

Command: `.venv/bin/python benchmarks/bench_ingest.py --snapshots {args.snapshots} \\
--repeats {args.repeats}`

| input | value |
|---|---|
| series | {args.snapshots} Nek5000 files, 2D, lx = 10, {npts:,} nodal points, single precision, \
coordinates in the first file only ({size:.0f} MiB, written in {t_write:.1f} s, page-cached) |
| output | {summary}, {out_mb:.1f} MiB netCDF |
| ingest command | `{shown}` |

| figure | value | target |
|---|---|---|
| wall time (best of {args.repeats}) | **{wall:.1f} s** (all runs: {all_runs} s) | <= 30 s |
| peak RSS of the ingest process | **{rss:.0f} MiB** | < 1024 MiB |

Machine: {platform.machine()}, {os.cpu_count()} CPU(s), Python {platform.python_version()}, \
child limited to 2 threads; load average at start {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} \
(the machine is shared: other people's jobs make these timings noisy and pessimistic).
"""
    atomic_write_text(OUT, text)
    print(text)


if __name__ == "__main__":
    main()
