"""Wall time and peak memory of ``uavflow ingest`` on a 300-snapshot 2D Nek5000 series,
or (``--volume``) of ``uavflow ingest --volume`` on the largest real 3D Nek5000 file.

    .venv/bin/python benchmarks/bench_ingest.py [--snapshots 300] [--keep DIR]
    .venv/bin/python benchmarks/bench_ingest.py --volume [--dx 0.02 0.01] [--series 20]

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

``--volume``: the two-file dump ``m22io_test0/1.f00001`` of ``shared/data/nek5000``
(Nek5000's io_test, 3D, 36 elements of 10^3 GLL nodes; ``UAVFLOW_NEK_DATA`` names
the folder) regridded by the console script onto the default grid and onto grids
of spacing ``--dx``; then a ``--series``-snapshot series on the same real mesh
(its velocity scaled per snapshot, written by the project's writer, coordinates
in the first file only) at the first ``--dx``, which shows the per-snapshot cost
with the weights computed once. Each child's peak RSS comes from ``wait4``.
Writes ``benchmarks/results/ingest_volume.md``.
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
OUT_VOLUME = Path(__file__).parent / "results" / "ingest_volume.md"
NEK_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "nek5000"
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


def run_child(cmd: list[str]) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak RSS (MiB) of one child: its own
    usage, from ``wait4``."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1")
    with tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            err.seek(0)
            sys.exit(f"ingest failed: {err.read().strip()}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024  # KiB on Linux


def volume_main(args: argparse.Namespace) -> None:
    root = Path(os.environ.get("UAVFLOW_NEK_DATA", NEK_DATA)).resolve()
    src = root / "m22io_test0.f00001"
    if not src.is_file():
        sys.exit(f"real Nek5000 files not found in {root} (set UAVFLOW_NEK_DATA)")
    from uavflow.flow.dataset import open_flow3d
    from uavflow.flow.nek5000 import read_dump

    dump = read_dump(src)
    h = dump.header
    in_mib = sum(p.stat().st_size for p in dump.paths) / 2**20
    exe = str(Path(sys.executable).parent / "uavflow")
    rows = []
    load = os.getloadavg()
    _, cpu0, rss0 = run_child([exe, "ingest", "--help"])  # the console script's start-up
    with tempfile.TemporaryDirectory(prefix="bench_ingest3d_") as tmp:
        out = Path(tmp) / "v.nc"
        for dx in [None, *args.dx]:
            cmd = [exe, "ingest", str(src), "-o", str(out), "--volume", "--no-progress",
                   "--force"] + ([] if dx is None else ["--dx", f"{dx:g}"])
            wall, cpu, rss = run_child(cmd)
            f = open_flow3d(out)
            shown = f"uavflow ingest {src.name} -o v.nc --volume" + (
                "" if dx is None else f" --dx {dx:g}")
            rows.append((f"`--dx {dx:g}`" if dx is not None else "default grid", 1,
                         f"{f.x.size} x {f.y.size} x {f.z.size}", f.x.size * f.y.size * f.z.size,
                         wall, cpu, rss, out.stat().st_size / 2**20, shown))
        if args.series > 1 and args.dx:
            coords, vel = dump.field("X"), dump.field("U")
            paths = [write_field(Path(tmp) / f"io0.f{k + 1:05d}", coords=coords if k == 0
                                 else None, velocity=(1 + 0.1 * k) * vel, time=0.1 * k)
                     for k in range(args.series)]
            dx = args.dx[0]
            cmd = [exe, "ingest", *map(str, paths), "-o", str(out), "--volume", "--no-progress",
                   "--force", "--dx", f"{dx:g}"]
            wall, cpu, rss = run_child(cmd)
            f = open_flow3d(out)
            rows.append((f"`--dx {dx:g}`, series", args.series,
                         f"{f.x.size} x {f.y.size} x {f.z.size}", f.x.size * f.y.size * f.z.size,
                         wall, cpu, rss, out.stat().st_size / 2**20,
                         f"uavflow ingest io0.f00001 ... io0.f{args.series:05d} -o v.nc --volume "
                         f"--dx {dx:g}"))
    single = {r[0].split(",")[0]: r[5] for r in rows if r[1] == 1}
    per_frame = ""
    series = [r for r in rows if r[1] > 1]
    if series:
        r = series[0]
        c1 = single[r[0].split(",")[0]]
        per_frame = (f"\nPer extra snapshot on the {r[2]} grid, the weights reused (CPU time, "
                     f"which other jobs on the machine disturb less than wall time): "
                     f"({r[5]:.1f} - {c1:.1f}) s / {r[1] - 1} = "
                     f"**{(r[5] - c1) / (r[1] - 1):.2f} CPU-s** (reading, 3 components, "
                     "writing, validating).\n")
    table = "\n".join(f"| {r[0]} | {r[1]} | {r[2]} ({r[3]:,}) | **{r[4]:.1f} s** | "
                       f"{r[5]:.1f} s | **{r[6]:.0f} MiB** | {r[7]:.1f} MiB | `{r[8]}` |"
                       for r in rows)
    dx_args = " ".join(f"{d:g}" for d in args.dx)
    text = f"""# `uavflow ingest --volume` benchmark

Command: `.venv/bin/python benchmarks/bench_ingest.py --volume --dx {dx_args} \\
--series {args.series}`

Input: `{src.name}` + its sibling (a two-file dump, the largest real 3D file of
`shared/data/nek5000`, {in_mib:.1f} MiB): Nek5000 io_test, 3D, {h.nelgt} elements of
{h.lx}^3 GLL nodes ({h.nelgt * h.lx ** 3:,} nodal values per component), single precision,
x in [0.1, 2], y and z in [0.1, 1].

| grid | snapshots | nodes | wall time | CPU time | peak RSS | output | command |
|---|---|---|---|---|---|---|---|
{table}
{per_frame}
Wall and CPU time are the console script's, start-up (imports) included; CPU time and peak
RSS are the child's own (`wait4`). The start-up alone (`uavflow ingest --help`) takes
{cpu0:.1f} CPU-s and {rss0:.0f} MiB.
Machine: {platform.machine()}, {os.cpu_count()} CPU(s), Python \
{platform.python_version()}, child limited to 1 thread; load average at start \
{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (shared with other jobs: pessimistic timings).
"""
    atomic_write_text(OUT_VOLUME, text)
    print(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshots", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="write the series here and keep it")
    ap.add_argument("--volume", action="store_true",
                    help="benchmark ingest --volume on the largest real 3D file instead")
    ap.add_argument("--dx", type=float, nargs="*", default=[0.02, 0.01],
                    help="--volume: grid spacings to run besides the default grid")
    ap.add_argument("--series", type=int, default=20,
                    help="--volume: snapshots of the series run at the first --dx")
    args = ap.parse_args()
    if args.volume:
        volume_main(args)
        return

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
