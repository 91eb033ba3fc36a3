"""Validate and time the lattice-Boltzmann flow generator; write benchmarks/results/lbm.md.

Parts (all by default; pick with --parts):

- ``speed``: million lattice updates per second (MLUPS) of one time step on the default
  urban lattice: the numba kernels (serial; parallel on 1 and 2 threads) next to the
  plain vectorised-numpy reference of the same scheme.
- ``default``: ``uavflow flow generate`` of the two default records, as a user runs it,
  in a fresh process: wall and CPU time, peak RSS; then the physical checks on the
  records (velocity 0 in solids, volume flux through every vertical section, unsteadiness
  behind building 1) and figures.
- ``cylinder``: Schäfer & Turek (1996) 2D-2 at Re = 100 at several resolutions: the
  Strouhal number of the shedding (reference 0.295-0.305) and figures. Takes minutes.

The machine is shared: every timing is reported with the load average around it and
CPU time next to wall time. Nothing here asserts on time.

    .venv/bin/python benchmarks/bench_lbm.py                 # everything
    .venv/bin/python benchmarks/bench_lbm.py --parts speed default
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PROBE = (0.75, 1.0)  # behind building 1, at its roof height
ST_REF = (0.295, 0.305)


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def bench_speed(steps: int, numpy_steps: int) -> dict:
    import numba

    from uavflow.flow.generate import build_solver, urban_config

    cfg = urban_config()
    rows = []
    variants = [("numba serial", "numba", False, 1), ("numba parallel", "numba", True, 1),
                ("numba parallel", "numba", True, 2), ("numpy reference", "numpy", False, 1)]
    for name, backend, parallel, threads in variants:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        solver, lat = build_solver(cfg, backend=backend, parallel=parallel)
        solver.step(3)  # compile / warm up
        n = steps if backend == "numba" else numpy_steps
        before = load()
        w0, c0 = time.perf_counter(), time.process_time()
        solver.step(n)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        cells = lat.nx * lat.ny
        rows.append({"variant": name, "threads": threads, "steps": n,
                     "mlups_wall": cells * n / wall / 1e6, "mlups_cpu": cells * n / cpu / 1e6,
                     "wall_s": wall, "cpu_s": cpu, "load_before": before, "load_after": load()})
        print(f"{name:16s} threads={threads}  {rows[-1]['mlups_wall']:6.1f} MLUPS (wall), "
              f"{rows[-1]['mlups_cpu']:6.1f} per CPU-second  load {before}")
    return {"lattice": [lat.ny, lat.nx], "rows": rows}


def bench_default(threads: int | None) -> dict:
    from uavflow.flow.dataset import open_flow, validate_flow
    from uavflow.flow.generate import LatticeUnits, urban_config

    out = Path(tempfile.mkdtemp(prefix="uavflow-bench-"))
    cmd = [sys.executable, "-c", "from uavflow.cli import main; main()", "flow", "generate",
           "--out", str(out), "--no-progress", "--json"]
    if threads is not None:
        cmd += ["--threads", str(threads)]
    base = subprocess.run([sys.executable, "-c", "import resource, uavflow.flow.generate, "
                           "uavflow.cli; print(resource.getrusage(resource.RUSAGE_SELF)."
                           "ru_maxrss)"], capture_output=True, text=True, check=True)
    before = load()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - w0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"generation failed:\n{proc.stderr}")
    paths = [Path(p) for p in json.loads(proc.stdout)["paths"]]
    cfg = urban_config()
    lat = LatticeUnits.of(cfg)
    steps = lat.spinup_steps + (sum(n for _, n in cfg.records) - 1) * lat.steps_per_frame
    facts: dict = {
        "command": " ".join(["uavflow", *cmd[3:]]), "wall_s": wall,
        "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
        "peak_rss_mb": r1.ru_maxrss / 1024, "import_rss_mb": int(base.stdout) / 1024,
        "load_before": before, "load_after": load(),
        "lattice": {"nx": lat.nx, "ny": lat.ny, "steps": steps, "u_lattice": lat.u,
                    "tau": lat.tau, "dt": lat.dt},
        "records": {},
    }
    facts["lattice"]["mlups_wall"] = lat.nx * lat.ny * steps / wall / 1e6
    print(f"default records: {wall:.1f} s wall, {facts['cpu_s']:.1f} s CPU, peak RSS "
          f"{facts['peak_rss_mb']:.0f} MB (imports alone {facts['import_rss_mb']:.0f} MB), "
          f"load {before} -> {facts['load_after']}")
    flows = {}
    for p in paths:
        import xarray as xr

        with xr.open_dataset(p, engine="netcdf4") as ds:
            errs = validate_flow(ds.load())
        flow = open_flow(p)
        split = flow.attrs["record"]
        flows[split] = flow
        solid = flow.solid.astype(bool)
        u = flow.u.astype(np.float64)
        flux = np.trapezoid(u, flow.y, axis=1)  # (time, x)
        mean = flux.mean(axis=0)
        faces = np.isclose(flow.x[:, None], flow.obstacles[:, :2].ravel()[None, :]).any(axis=1)
        inst = np.abs(flux / flux.mean(axis=1, keepdims=True) - 1).max()
        j = int(np.argmin(abs(flow.y - PROBE[1])))
        i = int(np.argmin(abs(flow.x - PROBE[0])))
        probe_v = flow.v[:, j, i]
        facts["records"][split] = {
            "path": str(p), "frames": flow.nt, "grid": [flow.y.size, flow.x.size],
            "t": [float(flow.time[0]), float(flow.time[-1])], "dt": flow.dt,
            "valid": not errs, "max_abs_velocity_in_solids": float(
                max(np.abs(flow.u[:, solid]).max(), np.abs(flow.v[:, solid]).max())),
            "flux_time_avg_range_all": float((mean.max() - mean.min()) / mean.mean()),
            "flux_time_avg_range_off_faces": float(
                (mean[~faces].max() - mean[~faces].min()) / mean[~faces].mean()),
            "flux_instantaneous_max_dev": float(inst),
            "probe": PROBE, "probe_v_std": float(probe_v.std()),
            "probe_u_mean": float(flow.u[:, j, i].mean()), "v_max": flow.v_max,
            "file_mb": p.stat().st_size / 2**20,
        }
        print(f"  {split}: {json.dumps(facts['records'][split])}")
    _figures_default(flows)
    return facts


def _figures_default(flows: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    train, held = flows["train"], flows["heldout"]
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), constrained_layout=True)
    for ax, flow, k in ((axes[0], train, 0), (axes[1], held, held.nt - 1)):
        im = ax.pcolormesh(flow.x, flow.y, flow.u[k], cmap="RdBu_r", vmin=-1.5, vmax=2.5,
                           shading="auto")
        for x0, x1, y0, y1 in flow.obstacles:
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="red", lw=1.5))
        ax.plot(*PROBE, "k+", ms=10)
        ax.set_aspect("equal")
        ax.set_title(f"{flow.attrs['record']} record, t = {flow.time[k]:.2f} h/U: u / U_inf")
        ax.set_xlabel("x / h")
        ax.set_ylabel("y / h")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.savefig(RESULTS / "lbm_urban_snapshots.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), constrained_layout=True)
    j = int(np.argmin(abs(train.y - PROBE[1])))
    i = int(np.argmin(abs(train.x - PROBE[0])))
    for flow in (train, held):
        axes[0].plot(flow.time, flow.v[:, j, i], label=f"v ({flow.attrs['record']})")
        axes[0].plot(flow.time, flow.u[:, j, i], "--", label=f"u ({flow.attrs['record']})")
    axes[0].set_xlabel("t / (h/U)")
    axes[0].set_ylabel("velocity / U")
    axes[0].set_title(f"probe at x = {PROBE[0]}, y = {PROBE[1]} (behind building 1)")
    axes[0].legend(ncol=4, fontsize=8)
    for flow in (train, held):
        flux = np.trapezoid(flow.u.astype(np.float64), flow.y, axis=1)
        mean = flux.mean(axis=0)
        axes[1].plot(flow.x, mean / mean.mean(), label=f"time average ({flow.attrs['record']})")
        axes[1].fill_between(flow.x, flux.min(0) / mean.mean(), flux.max(0) / mean.mean(),
                             alpha=0.2, label=f"instantaneous range ({flow.attrs['record']})")
    for x0, x1, *_ in train.obstacles:
        axes[1].axvspan(x0, x1, color="0.85")
    axes[1].set_xlabel("x / h")
    axes[1].set_ylabel("flux / mean flux")
    axes[1].set_title("volume flux through vertical sections")
    axes[1].legend(fontsize=8)
    fig.savefig(RESULTS / "lbm_urban_probe_flux.png", dpi=110)
    plt.close(fig)


def bench_cylinder(resolutions: list[int], threads: int | None) -> dict:
    from uavflow.flow.generate import (
        LatticeUnits,
        cylinder_config,
        probe_frequency,
        simulate_channel,
    )

    rows, series = [], {}
    for res in resolutions:
        cfg = cylinder_config().with_(resolution=res, output_resolution=res)
        lat = LatticeUnits.of(cfg)
        before = load()
        w0, c0 = time.perf_counter(), time.process_time()
        ((_, ds),) = simulate_channel(cfg, progress=False, threads=threads)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        v = ds.v.sel(x=3.5, y=2.0, method="nearest").values
        st = probe_frequency(v, cfg.frame_dt)
        lo, hi = ST_REF[0] * 0.95, ST_REF[1] * 1.05
        rows.append({"cells_per_D": res, "lattice": [lat.ny, lat.nx], "tau": lat.tau,
                     "u_lattice": lat.u, "strouhal": st, "within_5pct": bool(lo <= st <= hi),
                     "wall_s": wall, "cpu_s": cpu, "load_before": before})
        series[res] = (ds.time.values, v)
        print(f"cylinder D = {res} cells: St = {st:.4f}  ({wall:.0f} s wall, load {before})")
        last = ds
    _figures_cylinder(series, last)
    return {"rows": rows, "reference": ST_REF}


def _figures_cylinder(series: dict, ds) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), constrained_layout=True)
    im = axes[0].pcolormesh(ds.x, ds.y, ds.v[-1], cmap="RdBu_r", shading="auto", vmin=-1,
                            vmax=1)
    xc, yc, r = ds.circles.values[0]
    axes[0].add_patch(Circle((xc, yc), r, fill=False, ec="red"))
    axes[0].set_aspect("equal")
    axes[0].set_title("Schäfer & Turek 2D-2, Re = 100: v / U_mean at the last frame")
    fig.colorbar(im, ax=axes[0], shrink=0.7)
    for res, (t, v) in series.items():
        axes[1].plot(t, v, label=f"D = {res} cells")
    axes[1].set_xlabel("t / (D/U_mean)")
    axes[1].set_ylabel("v / U_mean at (3.5 D, 2 D)")
    axes[1].legend(fontsize=8)
    fig.savefig(RESULTS / "lbm_cylinder.png", dpi=110)
    plt.close(fig)


def _measured(facts: dict, part: str) -> str:
    when = facts.get("measured", {}).get(part)
    return (f"Measured {when}." if when else
            "Measured before this file recorded when: see its git history.")


def write_markdown(facts: dict) -> None:
    lines = ["# Lattice-Boltzmann generator: validation and speed", "",
             f"Written by `benchmarks/bench_lbm.py` on {facts['host']} "
             f"({facts['cpus']} CPUs, shared by several users: timings are noisy; the load "
             "average is given around each). Re-run: "
             "`.venv/bin/python benchmarks/bench_lbm.py`.", ""]
    if "speed" in facts:
        s = facts["speed"]
        lines += ["## Speed of one time step", "", _measured(facts, "speed"), "",
                  f"Default urban lattice, {s['lattice'][0]} x {s['lattice'][1]} cells (D2Q9, "
                  "recursive regularised BGK + Smagorinsky, all boundary conditions).", "",
                  "| implementation | threads | steps | MLUPS (wall) | MLUPS per CPU-second "
                  "| load before -> after |", "|---|---|---|---|---|---|"]
        for r in s["rows"]:
            lines.append(f"| {r['variant']} | {r['threads']} | {r['steps']} | "
                         f"{r['mlups_wall']:.1f} | {r['mlups_cpu']:.1f} | "
                         f"{r['load_before']} -> {r['load_after']} |")
        lines.append("")
    if "default" in facts:
        d = facts["default"]
        la = d["lattice"]
        lines += ["## Default records (`uavflow flow generate`)", "",
                  _measured(facts, "default"), "",
                  f"Command: `{d['command']}`", "",
                  f"- lattice {la['nx']} x {la['ny']} cells, {la['steps']} steps (u_lattice = "
                  f"{la['u_lattice']:.3f}, tau = {la['tau']:.4f}, dt = {la['dt']:.4g} h/U)",
                  f"- wall time **{d['wall_s']:.1f} s** for both records (CPU {d['cpu_s']:.1f} "
                  f"s; {la['mlups_wall']:.1f} MLUPS overall incl. start-up, output and "
                  f"writing); load average {d['load_before']} -> {d['load_after']}",
                  f"- the process got {d['cpu_s'] / d['wall_s']:.0%} of a core on average "
                  "(one thread on a shared machine): its CPU time is what the run takes on "
                  "an idle core",
                  f"- peak RSS **{d['peak_rss_mb']:.0f} MB** (importing the package alone: "
                  f"{d['import_rss_mb']:.0f} MB); generation holds one record's frames "
                  "(u, v float32: 70 MB at the default) plus the copy `make_flow_dataset` "
                  "makes of them, the lattice (2 x 3 MB) and the numba runtime", "",
                  "| check | train | held-out |", "|---|---|---|"]
        tr, he = d["records"]["train"], d["records"]["heldout"]

        def row(label: str, key: str, fmt: str) -> None:
            lines.append(f"| {label} | {format(tr[key], fmt)} | {format(he[key], fmt)} |")

        lines.append(f"| frames, grid (y, x) | {tr['frames']}, {tr['grid']} | "
                     f"{he['frames']}, {he['grid']} |")
        lines.append(f"| time span (h/U) | {tr['t'][0]:.4f} .. {tr['t'][1]:.4f} | "
                     f"{he['t'][0]:.4f} .. {he['t'][1]:.4f} |")
        row("validate_flow passes", "valid", "")
        row("max abs velocity in solids", "max_abs_velocity_in_solids", ".3g")
        row("time-averaged flux, (max-min)/mean, all sections", "flux_time_avg_range_all", ".3%")
        row("same, sections off building faces", "flux_time_avg_range_off_faces", ".3%")
        row("instantaneous flux, max deviation from the frame's mean",
            "flux_instantaneous_max_dev", ".3%")
        row(f"std of v at probe {tuple(tr['probe'])} (U)", "probe_v_std", ".3f")
        row("mean u at the probe (U)", "probe_u_mean", ".3f")
        row("v_max (U)", "v_max", ".3f")
        row("file size (MB)", "file_mb", ".1f")
        lines += ["", "![snapshots](lbm_urban_snapshots.png)", "",
                  "![probe and flux](lbm_urban_probe_flux.png)", ""]
    if "cylinder" in facts:
        c = facts["cylinder"]
        lines += ["## Schäfer & Turek (1996) 2D-2: cylinder in a channel, Re = 100", "",
                  _measured(facts, "cylinder"), "",
                  "Channel 22 D x 4.1 D, cylinder at (2 D, 2 D), parabolic inflow with mean "
                  "U_mean (Re = U_mean D / nu), no-slip walls; Strouhal number St = f D / "
                  "U_mean from the mean crossings of v at (3.5 D, 2 D) over 40 D/U after a "
                  f"40 D/U spin-up. Reference {c['reference'][0]}-{c['reference'][1]}; "
                  "5 % band 0.280-0.320.", "",
                  "| cells per D | lattice | tau | St | within 5 % | wall (s) | load |",
                  "|---|---|---|---|---|---|---|"]
        for r in c["rows"]:
            lines.append(f"| {r['cells_per_D']} | {r['lattice'][1]} x {r['lattice'][0]} | "
                         f"{r['tau']:.3f} | {r['strouhal']:.4f} | {r['within_5pct']} | "
                         f"{r['wall_s']:.0f} | {r['load_before']} |")
        lines += ["", "![cylinder](lbm_cylinder.png)", ""]
    (RESULTS / "lbm.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "lbm.json").write_text(json.dumps(facts, indent=2, default=str) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="+", default=["speed", "default", "cylinder"],
                    choices=["speed", "default", "cylinder"])
    ap.add_argument("--steps", type=int, default=2000, help="numba steps timed (speed)")
    ap.add_argument("--numpy-steps", type=int, default=100, help="numpy steps timed (speed)")
    ap.add_argument("--threads", type=int, default=None, help="generator threads")
    ap.add_argument("--resolutions", type=int, nargs="+", default=[16, 20, 24],
                    help="cylinder cells per diameter")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    # Parts not run this time keep their figures from the last run (lbm.json).
    previous = RESULTS / "lbm.json"
    facts: dict = json.loads(previous.read_text()) if previous.exists() else {}
    facts.update({"host": os.uname().nodename, "cpus": os.cpu_count()})
    from datetime import UTC, datetime

    from uavflow.runs.trainer import git_commit

    when = (f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC on commit "
            f"`{git_commit(short=True, ignore=('benchmarks/results',)) or 'unknown'}`")
    facts["measured"] = {**facts.get("measured", {}), **dict.fromkeys(args.parts, when)}
    if "speed" in args.parts:
        facts["speed"] = bench_speed(args.steps, args.numpy_steps)
    if "default" in args.parts:
        facts["default"] = bench_default(args.threads)
    if "cylinder" in args.parts:
        facts["cylinder"] = bench_cylinder(args.resolutions, args.threads)
    write_markdown(facts)
    print(f"wrote {RESULTS / 'lbm.md'}")


if __name__ == "__main__":
    main()
