"""Time the 3D (D3Q19) lattice-Boltzmann generator; write benchmarks/results/lbm3d.md.

Parts (all by default; pick with --parts):

- ``speed``: lattice updates per second of one time step on the default ``urban3d``
  lattice (16 cells per h, the paper's two buildings as boxes, free-slip sides; and
  the same with a periodic span), one core, several rounds (median); the cost of one
  frame's output (moments, resampling onto the 3D record and the z = 0 slice); the
  memory of the lattice. From these: the extrapolated time of the default 300-frame
  record (spin-up included) against the issue's goal of 15 minutes on one core.
- ``record``: ``uavflow flow generate -c urban3d`` as a user runs it, in a fresh
  process, with ``--frames`` frames after ``--spinup`` (small by default): wall and CPU
  time, peak RSS, file sizes.
- ``check``: physical checks on the last ``record`` part's files (velocity 0 in solids,
  volume flux through every cross-section, unsteadiness behind building 1, spanwise
  velocity, the slice equal to the volume's z = 0 plane) and a side/top-view figure.
- ``sphere``: the solver against a published 3D answer, the drag coefficient of a sphere
  at Re = 100 (steady, axisymmetric wake), at several resolutions (``--diameters``): a
  quarter of the flow (the sphere's centre on the free-slip top and the free-slip z = 0
  side, both planes of mirror symmetry), 4 D upstream, 8 D downstream, 4 D to the
  ground and to the far side, free-slip too (no boundary layer but the sphere's); the
  drag by momentum exchange (:meth:`D3Q19Channel.force_on`), averaged over the last 5 D/U
  of 20 from a uniform start (a sponge in the last 2 D absorbs the start's pressure
  waves); extrapolated to D -> infinity from the three finest grids at their observed
  order. Reference: Schiller and Naumann's correlation 24/Re (1 + 0.15 Re^0.687), which
  the resolved simulations of Johnson and Patel (1999) agree with at this Re; goal 5 %.
- ``sphere-curved``: the same with the wall where the sphere is: interpolated bounce-back
  (:meth:`D3Q19Channel.set_wall_distances`, Bouzidi et al. 2001) at the exact distance of
  the sphere's surface along each link, instead of half-way between the staircase's cells.

The machine is shared: every timing comes with the load average and CPU time next to
wall time; the extrapolation uses CPU time (what the run takes on an idle core).

    .venv/bin/python benchmarks/bench_lbm3d.py
    .venv/bin/python benchmarks/bench_lbm3d.py --parts speed --rounds 5
    .venv/bin/python benchmarks/bench_lbm3d.py --parts sphere --diameters 8 12 16
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
GOAL_S = 15 * 60


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def bench_speed(steps: int, rounds: int) -> dict:
    from uavflow.flow.generate import LatticeUnits
    from uavflow.flow.lbm3d import build_solver3d, simulate_urban3d, urban3d_config

    cfg = urban3d_config()
    rows = []
    for sides in ("free-slip", "periodic"):
        c = cfg.with_(sides=sides)
        solver, lat = build_solver3d(c)
        solver.step(2)  # compile / warm up
        walls, cpus = [], []
        before = load()
        for _ in range(rounds):
            w0, c0 = time.perf_counter(), time.process_time()
            solver.step(steps)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        cells = int(np.prod(solver.shape))
        rows.append({"sides": sides, "lattice": list(solver.shape), "cells": cells,
                     "fluid_cells": int((~solver.solid).sum()), "steps": steps,
                     "rounds": rounds, "mlups_wall": cells * steps / statistics.median(walls) / 1e6,
                     "mlups_cpu": cells * steps / statistics.median(cpus) / 1e6,
                     "lattice_mb": solver.nbytes / 2**20, "load_before": before,
                     "load_after": load()})
        print(f"{sides:9s} {solver.shape}: {rows[-1]['mlups_cpu']:.2f} MLUPS per CPU-second "
              f"({rows[-1]['mlups_wall']:.2f} wall), lattice {rows[-1]['lattice_mb']:.0f} MB, "
              f"load {before}")
        del solver

    # One frame's output: run a 3-frame record and time the frames after the first
    # (each = steps_per_frame steps + the output), minus the steps.
    lat = LatticeUnits.of(cfg)
    probe = cfg.with_(spinup=0.0, ramp=0.0, records=(("", 4),))
    c0 = time.process_time()
    for _ in simulate_urban3d(probe, progress=False):
        pass
    total = time.process_time() - c0
    cells = rows[0]["cells"]
    step_cpu = cells / (rows[0]["mlups_cpu"] * 1e6)
    output_cpu = max(0.0, (total - 3 * lat.steps_per_frame * step_cpu) / 4)
    frames = 300  # the goal's record: one record of 300 frames after the spin-up
    n_steps = lat.spinup_steps + (frames - 1) * lat.steps_per_frame
    predicted = n_steps * step_cpu + frames * output_cpu
    nx = round((cfg.window[1] - cfg.window[0]) * cfg.output_resolution) + 1
    ny = round((cfg.window[3] - cfg.window[2]) * cfg.output_resolution) + 1
    nz = round((cfg.window_span[1] - cfg.window_span[0]) * cfg.output_resolution) + 1
    record_mb = 3 * frames * nx * ny * nz * 4 / 2**20
    extrap = {
        "resolution": cfg.resolution, "span": cfg.span, "frames": frames,
        "spinup": cfg.spinup, "steps": n_steps, "steps_per_frame": lat.steps_per_frame,
        "step_cpu_s": step_cpu, "output_cpu_s_per_frame": output_cpu,
        "predicted_cpu_s": predicted, "goal_s": GOAL_S, "meets_goal": predicted <= GOAL_S,
        "record_grid": [nz, ny, nx], "record_frames_mb": record_mb,
        "lattice_mb": rows[0]["lattice_mb"],
    }
    print(f"300-frame record at {cfg.resolution} cells per h: {n_steps} steps x "
          f"{step_cpu * 1e3:.0f} ms + {frames} frames x {output_cpu * 1e3:.0f} ms output = "
          f"{predicted / 60:.1f} min CPU (goal 15 min); lattice {rows[0]['lattice_mb']:.0f} MB, "
          f"3D frames {record_mb:.0f} MB")
    return {"rows": rows, "extrapolation": extrap}


def bench_record(frames: int, spinup: float) -> dict:
    out = Path(tempfile.mkdtemp(prefix="uavflow-bench3d-"))
    cmd = [sys.executable, "-c", "from uavflow.cli import main; main()", "flow", "generate",
           "-c", "urban3d", "-O", f'records=[["",{frames}]]', "--spinup", str(spinup),
           "--out", str(out),
           "--no-progress", "--json"]
    before = load()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - w0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"generation failed:\n{proc.stderr}")
    paths = [Path(p) for p in json.loads(proc.stdout)["paths"]]
    facts = {"command": " ".join(["uavflow", *cmd[3:]]), "frames": frames, "spinup": spinup,
             "wall_s": wall, "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
             "peak_rss_mb": r1.ru_maxrss / 1024, "load_before": before, "load_after": load(),
             "out": str(out), "files": {p.name: p.stat().st_size / 2**20 for p in paths}}
    print(f"urban3d record, {frames} frames after {spinup} h/U: {wall:.0f} s wall, "
          f"{facts['cpu_s']:.0f} s CPU, peak RSS {facts['peak_rss_mb']:.0f} MB, files "
          f"{facts['files']}")
    return facts


PROBE = (0.75, 1.0, 0.0)  # behind building 1, at its roof height, centre plane


def check_record(out: Path) -> dict:
    from uavflow.flow.dataset import open_flow, open_flow3d

    vol = open_flow3d(out / "urban3d.nc")
    cut = open_flow(out / "urban3d_slice.nc")
    solid = vol.solid.astype(bool)
    u = vol.u.astype(np.float64)
    flux = np.trapezoid(np.trapezoid(u, vol.y, axis=2), vol.z, axis=1)  # (time, x)
    mean = flux.mean(axis=0)
    faces = np.isclose(vol.x[:, None], vol.obstacles[:, :2].ravel()[None, :]).any(axis=1)
    i, j, k = (int(np.argmin(abs(a - p))) for a, p in zip((vol.x, vol.y, vol.z), PROBE,
                                                            strict=True))
    kz = int(np.flatnonzero(vol.z == 0.0)[0])
    step = round((cut.x.size - 1) / (vol.x.size - 1))
    facts = {
        "frames": vol.nt, "grid_zyx": list(vol.solid.shape), "slice_grid_yx": list(cut.solid.shape),
        "v_max": vol.v_max, "max_abs_velocity_in_solids": float(max(
            np.abs(a[:, solid]).max() for a in (vol.u, vol.v, vol.w))),
        "flux_time_avg_range_off_faces": float(
            (mean[~faces].max() - mean[~faces].min()) / mean[~faces].mean()),
        "flux_instantaneous_max_dev": float(np.abs(flux / flux.mean(axis=1, keepdims=True)
                                                   - 1)[:, ~faces].max()),
        "probe": PROBE, "probe_v_std": float(vol.v[:, k, j, i].std()),
        "probe_u_mean": float(vol.u[:, k, j, i].mean()),
        "probe_w_std": float(vol.w[:, k, j, i].std()),
        "w_rms": float(np.sqrt(np.mean(vol.w.astype(np.float64) ** 2))),
        # 0 while the flow keeps the mirror symmetry of the set-up about z = 0
        "w_rms_centre_plane": float(np.sqrt(np.mean(vol.w[:, kz].astype(np.float64) ** 2))),
        "w_abs_max": float(np.abs(vol.w).max()),
        "slice_equals_volume_plane": bool(np.array_equal(cut.u[:, ::step, ::step], vol.u[:, kz])),
    }
    print(f"check: {json.dumps(facts)}")
    _figure(vol, kz, (k, j, i))
    return facts


def _figure(vol, kz: int, probe: tuple[int, int, int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    jy = int(np.argmin(abs(vol.y - 0.5)))
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), constrained_layout=True,
                             height_ratios=(1, 1.2, 0.8))
    t = vol.nt - 1
    side = axes[0].pcolormesh(vol.x, vol.y, vol.u[t, kz], cmap="RdBu_r", vmin=-1.5, vmax=2.5,
                              shading="auto")
    axes[1].pcolormesh(vol.x, vol.z, vol.u[t, :, jy], cmap="RdBu_r", vmin=-1.5, vmax=2.5,
                       shading="auto")
    for x0, x1, y0, y1, z0, z1 in vol.obstacles:
        axes[0].add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="red", lw=1.5))
        if y1 >= vol.y[jy]:
            axes[1].add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, fill=False, ec="red", lw=1.5))
    axes[0].set_title(f"side view z = 0 (the paper's plane), t = {vol.time[t]:.2f} h/U: u / U")
    axes[1].set_title(f"top view y = {vol.y[jy]:.2f} h: u / U")
    for ax, ylabel in zip(axes[:2], ("y / h", "z / h"), strict=True):
        ax.set_aspect("equal")
        ax.set_xlabel("x / h")
        ax.set_ylabel(ylabel)
    fig.colorbar(side, ax=axes[:2], shrink=0.7)
    for name in ("u", "v", "w"):
        axes[2].plot(vol.time, getattr(vol, name)[(slice(None), *probe)], label=name)
    axes[2].set_xlabel("t / (h/U), from the end of the spin-up")
    axes[2].set_ylabel("velocity / U")
    axes[2].set_title(f"probe at (x, y, z) = {PROBE} (behind building 1)")
    axes[2].legend(ncol=3, fontsize=8)
    fig.savefig(RESULTS / "lbm3d_urban_views.png", dpi=110)
    plt.close(fig)


SPHERE_RE = 100.0
SPHERE_GOAL = 0.05
SPONGE_STRENGTH = 0.05  # the urban generator's


def schiller_naumann(re: float) -> float:
    """Drag coefficient of a sphere, Schiller and Naumann's correlation (Re < 800)."""
    return 24.0 / re * (1.0 + 0.15 * re ** 0.687)


def sphere_wall_distance(centre: tuple[float, float, float], radius: float):
    """For :meth:`D3Q19Channel.set_wall_distances`: where along each link (from a fluid cell
    centre ``x`` by ``c``) the sphere's surface is, as a fraction of the link."""
    ctr = np.asarray(centre, float)

    def distance(x: np.ndarray, c: np.ndarray) -> np.ndarray:
        rel = x - ctr
        cc, cr = (c * c).sum(axis=1), (c * rel).sum(axis=1)
        disc = np.maximum(cr * cr - cc * ((rel * rel).sum(axis=1) - radius ** 2), 0.0)
        return np.clip((-cr - np.sqrt(disc)) / cc, 1e-6, 1.0)  # the first crossing

    return distance


def sphere_quarter(d: int, u: float, re: float, width: float = 4.0, curved: bool = False):
    """The quarter-domain sphere case at ``d`` cells per diameter, inflow ``u`` (lattice),
    ``width`` diameters from the centre to the ground and to the far side; ``curved``:
    bounce back off the true surface (:func:`sphere_wall_distance`)."""
    from uavflow.flow.lbm3d import D3Q19Channel

    nz = ny = round(width * d)
    nx = 12 * d
    # Centre on cell faces: on the top's and the z = 0 side's mirror planes, 4 D downstream.
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij",
                          sparse=True)
    solid = (i - (4 * d - 0.5)) ** 2 + (j - (ny - 0.5)) ** 2 + (k + 0.5) ** 2 < (d / 2) ** 2
    tau = 3.0 * u * d / re + 0.5
    # The last 2 D absorb the start's pressure waves, which would ring in the slip channel.
    sponge = SPONGE_STRENGTH * np.clip((np.arange(nx) + 0.5 - 10 * d) / (2 * d), 0, 1) ** 2
    s = D3Q19Channel(solid, tau, (np.full(ny, u), np.zeros(ny)), top="free-slip",
                     sides="free-slip", ground="free-slip",
                     sponge=np.broadcast_to(sponge, (nz, ny, nx)))
    if curved:
        s.set_wall_distances(sphere_wall_distance((4 * d - 0.5, ny - 0.5, -0.5), d / 2))
    s.initialise(np.full(s.shape, u), np.zeros(s.shape), np.zeros(s.shape))
    return s, tau


def run_sphere(d: int, u: float, lengths: float, width: float = 4.0,
               curved: bool = False) -> dict:
    """One sphere run: C_d every 0.25 D/U for ``lengths`` D/U, its mean over the last 5."""
    ref = schiller_naumann(SPHERE_RE)
    s, tau = sphere_quarter(d, u, SPHERE_RE, width, curved)
    area = np.pi * d * d / 4.0
    every = max(1, round(0.25 * d / u))
    n = round(lengths * d / u / every)
    times, cds = [], []
    before = load()
    c0, w0 = time.process_time(), time.perf_counter()
    for m in range(1, n + 1):
        s.step(every)
        times.append(m * every * u / d)
        cds.append(float(4.0 * s.force_on()[0] / (0.5 * u * u * area)))
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    last5 = [c for t, c in zip(times, cds, strict=True) if t > times[-1] - 5.0]
    cd = float(np.mean(last5))
    d_eq = (6.0 * 4 * int(s.solid.sum()) / np.pi) ** (1 / 3)
    row = {"d": d, "width": width, "lattice_zyx": list(s.shape), "cells": int(np.prod(s.shape)),
           "u": u, "tau": tau, "steps": s.steps, "cd": cd, "error": cd / ref - 1,
           "drift_last_5": max(last5) - min(last5), "d_volume_equivalent": d_eq,
           "cd_volume_equivalent": cd * (d / d_eq) ** 2, "cpu_s": cpu, "wall_s": wall,
           "load_before": before, "load_after": load(), "t": times, "cd_t": cds}
    row["curved"] = curved
    print(f"sphere D = {d} cells{' (curved walls)' if curved else ''}, walls {width:g} D away: "
          f"Cd = {cd:.4f} ({cd / ref - 1:+.2%} of "
          f"{ref:.4f}), drift over the last 5 D/U {row['drift_last_5']:.1e}; {s.steps} steps, "
          f"{cpu:.0f} s CPU, {wall:.0f} s wall, load {before}")
    return row


def bench_sphere(diameters: list[int], u: float, lengths: float, curved: bool = False) -> dict:
    ref = schiller_naumann(SPHERE_RE)
    rows = [run_sphere(d, u, lengths, curved=curved) for d in diameters]
    facts = {"re": SPHERE_RE, "reference": ref, "goal": SPHERE_GOAL, "lengths": lengths,
             "rows": rows, "meets_goal": abs(rows[-1]["error"]) <= SPHERE_GOAL}
    sphere_fits(facts)
    return facts


def sphere_fits(facts: dict) -> None:
    """Both extrapolations to D -> infinity, from the rows (again when re-rendering)."""
    if len(facts["rows"]) < 2:
        return
    for key, fit in (("extrapolated", sphere_extrapolation), ("first_order", first_order)):
        facts[key] = x = fit(facts["rows"])
        x["error"] = x["cd"] / facts["reference"] - 1
        print(f"extrapolated from D = {x['from']} at order {x['order']:.2f}: "
              f"Cd = {x['cd']:.4f} ({x['error']:+.2%})")


def bench_sphere_walls(sphere: dict, width: float) -> dict:
    """The confinement check: the coarsest grid again with the walls ``width`` D away."""
    base = min(sphere["rows"], key=lambda r: r["d"])
    row = run_sphere(base["d"], base["u"], sphere["lengths"], width)
    return {"d": base["d"], "width": width, "cd": row["cd"], "base_width": 4.0,
            "base_cd": base["cd"], "change": row["cd"] / base["cd"] - 1, "cpu_s": row["cpu_s"]}


def sphere_extrapolation(rows: list[dict]) -> dict:
    """C_d at D -> infinity, fitting C_d(D) = C_inf + a D^-p exactly on the three finest
    grids (the observed order p, as in Roache's grid-convergence index), or at first order
    (a staircase wall's formal order) on two when there are only two or the three do not
    converge monotonically."""
    (d2, c2), (d3, c3) = ((r["d"], r["cd"]) for r in rows[-2:])
    if len(rows) >= 3:
        d1, c1 = rows[-3]["d"], rows[-3]["cd"]
        if (c1 - c2) * (c2 - c3) > 0:
            target = (c1 - c2) / (c2 - c3)

            def ratio(p: float) -> float:
                return (d1 ** -p - d2 ** -p) / (d2 ** -p - d3 ** -p)

            lo, hi = 0.05, 8.0  # ratio(p) grows with p
            if ratio(lo) < target < ratio(hi):
                for _ in range(100):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if ratio(mid) < target else (lo, mid)
                p = 0.5 * (lo + hi)
                a = (c1 - c3) / (d1 ** -p - d3 ** -p)
                return {"from": [d1, d2, d3], "order": p, "cd": c3 - a * d3 ** -p}
    return first_order(rows)


def first_order(rows: list[dict]) -> dict:
    """C_d at D -> infinity at first order (a staircase wall's formal order), two finest."""
    (d2, c2), (d3, c3) = ((r["d"], r["cd"]) for r in rows[-2:])
    return {"from": [d2, d3], "order": 1.0, "cd": (d3 * c3 - d2 * c2) / (d3 - d2)}


def _figure_sphere(rows: list[dict], ref: float, extrapolated: dict | None,
                   curved: list[dict] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for r in rows:
        axes[0].plot(r["t"], r["cd_t"], label=f"D = {r['d']} cells")
    for ax in axes:
        ax.axhline(ref, color="k", lw=1)
        ax.axhspan(ref * (1 - SPHERE_GOAL), ref * (1 + SPHERE_GOAL), color="0.85", zorder=0)
    axes[0].set_ylim(0.8 * ref, 1.5 * ref)
    axes[0].set_xlabel("t U / D")
    axes[0].set_ylabel("C_d")
    axes[0].set_title("sphere at Re = 100: drag from a uniform start")
    axes[0].legend(fontsize=8)
    axes[1].plot([1 / r["d"] for r in rows], [r["cd"] for r in rows], "o-", label="nominal D")
    axes[1].plot([1 / r["d"] for r in rows], [r["cd_volume_equivalent"] for r in rows], "s--",
                 label="volume-equivalent D")
    if curved:
        axes[1].plot([1 / r["d"] for r in curved], [r["cd"] for r in curved], "^-",
                     color="C3", label="curved walls (interpolated bounce-back)")
        for n, r in enumerate(curved):
            axes[0].plot(r["t"], r["cd_t"], "--", lw=1, color=f"C{n}",
                         label=f"D = {r['d']}, curved walls")
        axes[0].legend(fontsize=7, ncol=2)
    if extrapolated:
        p, cd_inf = extrapolated["order"], extrapolated["cd"]
        a = (rows[-1]["cd"] - cd_inf) * rows[-1]["d"] ** p
        ds = np.linspace(min(extrapolated["from"]), 200.0, 200)
        axes[1].plot(1 / ds, cd_inf + a * ds ** -p, ":", color="C0")
        axes[1].plot([0], [cd_inf], "*", ms=10, color="C0",
                     label=f"extrapolated (order {p:.2f})")
    axes[1].set_xlim(left=0)
    axes[1].set_xlabel("1 / D (cells)")
    axes[1].set_ylabel("C_d at the end")
    axes[1].set_title(f"reference {ref:.3f} (Schiller-Naumann), band +/- 5 %")
    axes[1].legend(fontsize=8)
    fig.savefig(RESULTS / "lbm3d_sphere.png", dpi=100)
    plt.close(fig)


def write_markdown(facts: dict) -> None:
    lines = ["# 3D lattice-Boltzmann generator (D3Q19): speed and memory", "",
             f"Written by `benchmarks/bench_lbm3d.py` on {facts['host']} ({facts['cpus']} CPUs, "
             "shared: timings are noisy, the load average is given; per-CPU-second figures "
             "are what an idle core does). Re-run: `.venv/bin/python benchmarks/bench_lbm3d.py`.",
             ""]
    if "speed" in facts:
        s = facts["speed"]
        lines += ["## One time step, default `urban3d` lattice (one core, serial kernel)", "",
                  "| sides | lattice (z, y, x) | cells | MLUPS per CPU-second | MLUPS (wall) | "
                  "lattice memory | load before -> after |", "|---|---|---|---|---|---|---|"]
        for r in s["rows"]:
            lines.append(f"| {r['sides']} | {tuple(r['lattice'])} | {r['cells']} | "
                         f"{r['mlups_cpu']:.2f} | {r['mlups_wall']:.2f} | "
                         f"{r['lattice_mb']:.0f} MB | {r['load_before']} -> {r['load_after']} |")
        e = s["extrapolation"]
        lines += ["", "## The issue's goal: a 300-frame record at 16 cells per h in 15 min", "",
                  f"- {e['steps']} steps ({e['spinup']:g} h/U spin-up + {e['frames'] - 1} x "
                  f"{e['steps_per_frame']} steps between frames) x {e['step_cpu_s'] * 1e3:.0f} ms "
                  f"+ {e['frames']} frames x {e['output_cpu_s_per_frame'] * 1e3:.0f} ms of output "
                  f"= **{e['predicted_cpu_s'] / 60:.1f} min** on one core "
                  f"({'meets' if e['meets_goal'] else 'misses'} the 15 min goal)",
                  f"- memory: lattice {e['lattice_mb']:.0f} MB (two copies of 19 float64 "
                  f"populations + per-cell tau, sponge, kind); the 3D record's frames "
                  f"{e['record_frames_mb']:.0f} MB (u, v, w float32 on {tuple(e['record_grid'])} "
                  "nodes), held twice while the record is assembled", ""]
    if "record" in facts:
        r = facts["record"]
        lines += ["## `uavflow flow generate -c urban3d` end to end", "",
                  f"Command: `{r['command']}`", "",
                  f"- wall {r['wall_s']:.0f} s, CPU {r['cpu_s']:.0f} s, peak RSS "
                  f"**{r['peak_rss_mb']:.0f} MB**, load {r['load_before']} -> {r['load_after']}",
                  "- files: " + ", ".join(f"{k} {v:.1f} MB" for k, v in r["files"].items()), ""]
    if "check" in facts:
        c = facts["check"]
        lines += ["## Physical checks on that record", "",
                  f"- {c['frames']} frames, 3D grid (z, y, x) {tuple(c['grid_zyx'])}, slice (y, x) "
                  f"{tuple(c['slice_grid_yx'])}; v_max {c['v_max']:.2f} U",
                  f"- max |velocity| in solids: {c['max_abs_velocity_in_solids']:.3g}",
                  "- volume flux through the (y, z) cross-sections off the building faces: "
                  f"time-averaged range {c['flux_time_avg_range_off_faces']:.2%} of the mean, "
                  f"instantaneous max deviation {c['flux_instantaneous_max_dev']:.2%}",
                  f"- behind building 1 at {tuple(c['probe'])}: std of v "
                  f"{c['probe_v_std']:.3f} U, mean u {c['probe_u_mean']:.3f} U",
                  f"- spanwise velocity: rms {c['w_rms']:.3f} U, max |w| {c['w_abs_max']:.2f} U, "
                  f"rms on the centre plane z = 0 {c['w_rms_centre_plane']:.2g} U "
                  "(0 while the wake keeps the set-up's mirror symmetry); std of w at the probe "
                  f"{c['probe_w_std']:.3f} U",
                  f"- the slice file equals the volume's z = 0 plane at the common nodes: "
                  f"{c['slice_equals_volume_plane']}", "",
                  "![side and top views](lbm3d_urban_views.png)", ""]
    if "sphere" in facts:
        f = facts["sphere"]
        lines += ["## Validation: the drag of a sphere at Re = 100", "",
                  "A quarter of the flow (the centre on the free-slip top and z = 0 side, "
                  "planes of mirror symmetry), 4 D upstream, 8 D downstream, 4 D to the "
                  "ground and to the far side, free-slip too (the unfolded section is a "
                  "slip channel of 8 D x 8 D, 1.2 % blocked); uniform inflow, staircase "
                  "sphere (cells whose centre is inside), half-way bounce-back, no "
                  "Smagorinsky term; a sponge over the last 2 D absorbs the start's pressure "
                  "waves; drag by momentum exchange, averaged over the last 5 D/U "
                  f"of {f['lengths']:g} from a uniform start. "
                  "Reference: Schiller and Naumann's correlation, C_d = "
                  f"{f['reference']:.4f}, which the resolved simulations of Johnson and "
                  f"Patel (1999) agree with at Re = 100; goal within {f['goal']:.0%}.", "",
                  "| D (cells) | lattice (z, y, x) | tau | steps | C_d | error | drift, last 5 D/U "
                  "| C_d, volume-equivalent D | CPU | load before -> after |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in f["rows"]:
            lines.append(f"| {r['d']} | {tuple(r['lattice_zyx'])} | {r['tau']:.4f} | "
                         f"{r['steps']} | {r['cd']:.4f} | {r['error']:+.2%} | "
                         f"{r['drift_last_5']:.1e} | {r['cd_volume_equivalent']:.4f} | "
                         f"{r['cpu_s'] / 60:.1f} min | {r['load_before']} -> {r['load_after']} |")
        last = f["rows"][-1]
        lines += ["", f"At D = {last['d']} cells the drag is {last['error']:+.2%} off the "
                  f"reference: the goal ({f['goal']:.0%}) is "
                  f"{'met' if f['meets_goal'] else 'missed'} on the finest grid."]
        if "extrapolated" in f:
            x, y = f["extrapolated"], f["first_order"]
            lines += [f"Extrapolated to D -> infinity: from D = "
                      f"{', '.join(str(d) for d in x['from'])} at their observed order "
                      f"(C_d = C_inf + a D^-p, p = {x['order']:.2f}) C_d = {x['cd']:.4f}, "
                      f"{x['error']:+.2%} off; at first order from D = {y['from'][0]} and "
                      f"{y['from'][1]}, C_d = {y['cd']:.4f}, {y['error']:+.2%} off. The two "
                      "disagree: three grids do not pin the limit down."]
        if "walls" in f:
            w = f["walls"]
            lines += [f"Confinement: at D = {w['d']} with the ground and the far side "
                      f"{w['width']:g} D away instead of {w['base_width']:g} D, C_d = "
                      f"{w['cd']:.4f} ({w['change']:+.2%}): the slip channel's walls are not "
                      "what keeps the drag high."]
        if "sphere_curved" in facts:
            g = facts["sphere_curved"]
            lines += ["", "### The same with curved walls", "",
                      "Interpolated bounce-back (Bouzidi, Firdaouss and Lallemand 2001, "
                      "linear; `D3Q19Channel.set_wall_distances`): each link from a fluid "
                      "cell into the sphere bounces back off the sphere's surface at its "
                      "exact distance along the link, instead of half-way between the "
                      "staircase's cells. Everything else as above.", "",
                      "| D (cells) | tau | C_d | error | drift, last 5 D/U | CPU |",
                      "|---|---|---|---|---|---|"]
            for r in g["rows"]:
                lines.append(f"| {r['d']} | {r['tau']:.4f} | {r['cd']:.4f} | "
                             f"{r['error']:+.2%} | {r['drift_last_5']:.1e} | "
                             f"{r['cpu_s'] / 60:.1f} min |")
            last = g["rows"][-1]
            lines += ["", f"With curved walls at D = {last['d']} cells the drag is "
                      f"{last['error']:+.2%} off the reference: the goal ({g['goal']:.0%}) is "
                      f"{'met' if g['meets_goal'] else 'missed'} on the finest grid."]
            if "extrapolated" in g:
                x = g["extrapolated"]
                lines += [f"Observed order from D = {', '.join(str(d) for d in x['from'])}: "
                          f"{x['order']:.2f} (the scheme's formal order is 2), extrapolated "
                          f"C_d = {x['cd']:.4f} ({x['error']:+.2%})."]
        lines += ["", "![sphere drag](lbm3d_sphere.png)", ""]
    if "sphere" in facts:
        _figure_sphere(facts["sphere"]["rows"], facts["sphere"]["reference"],
                       facts["sphere"].get("extrapolated"),
                       facts.get("sphere_curved", {}).get("rows"))
    (RESULTS / "lbm3d.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "lbm3d.json").write_text(json.dumps(facts, indent=2, default=str) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="+",
                    default=["speed", "record", "check", "sphere", "sphere-walls",
                             "sphere-curved"],
                    choices=["speed", "record", "check", "sphere", "sphere-walls",
                             "sphere-curved"])
    ap.add_argument("--steps", type=int, default=20, help="steps per timed round (speed)")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds, median (speed)")
    ap.add_argument("--frames", type=int, default=10, help="frames of the record part")
    ap.add_argument("--spinup", type=float, default=1.0, help="spin-up of the record part")
    ap.add_argument("--diameters", type=int, nargs="+", default=[8, 12, 16],
                    help="cells per sphere diameter (sphere)")
    ap.add_argument("--sphere-u", type=float, default=0.08, help="inflow, lattice units (sphere)")
    ap.add_argument("--sphere-width", type=float, default=8.0,
                    help="walls' distance in D for the confinement check (sphere-walls)")
    ap.add_argument("--lengths", type=float, default=20.0,
                    help="run length in D/U (sphere)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    RESULTS.mkdir(parents=True, exist_ok=True)
    previous = RESULTS / "lbm3d.json"
    facts: dict = json.loads(previous.read_text()) if previous.exists() else {}
    facts.update({"host": os.uname().nodename, "cpus": os.cpu_count()})
    if "speed" in args.parts:
        facts["speed"] = bench_speed(args.steps, args.rounds)
    if "record" in args.parts:
        facts["record"] = bench_record(args.frames, args.spinup)
    if "check" in args.parts:
        facts["check"] = check_record(Path(facts["record"]["out"]))
    if "sphere" in args.parts:
        facts["sphere"] = bench_sphere(args.diameters, args.sphere_u, args.lengths)
    if "sphere-walls" in args.parts:
        facts["sphere"]["walls"] = bench_sphere_walls(facts["sphere"], args.sphere_width)
    if "sphere-curved" in args.parts:
        facts["sphere_curved"] = bench_sphere(args.diameters, args.sphere_u, args.lengths,
                                              curved=True)
    for key in ("sphere", "sphere_curved"):
        if key in facts:
            sphere_fits(facts[key])
    write_markdown(facts)
    print(f"wrote {RESULTS / 'lbm3d.md'}")


if __name__ == "__main__":
    main()
