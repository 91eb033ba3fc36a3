"""``ingest``: input files -> (slice) -> regular grid -> streamed flow file.

With ``volume`` a 3D Nek5000 series is interpolated onto a regular 3D grid
instead and written as a volume record (the 3D extension of the contract).
Geometric options (``bounds``, ``dx``, ``obstacles``, ``z0``) are in output
units (``h``): input coordinates are divided by ``length_scale``, velocities by
``velocity_scale`` and times by ``length_scale / velocity_scale``.
"""

from __future__ import annotations

import contextlib
import math
import os
import shlex
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavflow.flow.dataset import boxes_mask, provenance, shapes_mask
from uavflow.flow.ingest.detect import FORMATS, detect_format
from uavflow.flow.ingest.errors import IngestError
from uavflow.flow.ingest.obstacles import solid_and_boxes, solid_and_obstacles
from uavflow.flow.ingest.regrid import (
    GridInterpolator,
    grid_axes,
    grid_permutation,
    regular_axis,
    scattered_interpolator,
    sem_interpolator,
    volume_interpolator,
)
from uavflow.flow.ingest.sources import (
    NekSource,
    Source,
    csv_source,
    hdf5_source,
    history_source,
)
from uavflow.flow.ingest.writer import stream_flow, stream_flow3d


@dataclass(frozen=True)
class GridSpec:
    """Target grid: ``bounds`` (xmin, xmax, ymin, ymax, and zmin, zmax for a volume;
    default the data's extent) and either node counts ``nx``/``ny``/``nz`` or spacings
    ``dx``/``dy``/``dz`` (dy and dz default to dx unless their count is given; with
    neither, about the mean node spacing of the input)."""

    bounds: tuple[float, ...] | None = None
    nx: int | None = None
    ny: int | None = None
    dx: float | None = None
    dy: float | None = None
    nz: int | None = None
    dz: float | None = None

    @property
    def given(self) -> bool:
        return any(v is not None for v in (self.bounds, self.nx, self.ny, self.dx, self.dy,
                                           self.nz, self.dz))


def open_source(fmt: str, inputs: Sequence[Path], z0: float) -> Source:
    """Open ``inputs`` with the reader of format ``fmt`` (``z0`` in input units)."""
    if fmt == "nek5000":
        return NekSource(inputs, z0)
    if len(inputs) != 1 and fmt in ("his", "hdf5"):
        raise IngestError(f"format {fmt} takes one input file, got {len(inputs)}")
    if fmt == "his":
        return history_source(inputs[0])
    if fmt == "csv":
        return csv_source(inputs)
    if fmt == "hdf5":
        return hdf5_source(inputs[0])
    raise IngestError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")


def _frame_indices(n: int, frames: tuple[int | None, int | None] | None, every: int) -> np.ndarray:
    if every < 1:
        raise IngestError(f"--every must be at least 1, got {every}")
    start, stop = frames if frames is not None else (None, None)
    idx = np.arange(n)[slice(start, stop)][::every]
    if idx.size == 0:
        raise IngestError(f"no snapshots selected (the input has {n}; --frames {start}:{stop}, "
                          f"--every {every})")
    return idx


def _grid(spec: GridSpec, coords: Sequence[np.ndarray], npts: int) -> list[np.ndarray]:
    """The grid axes (x, y[, z]) for input points ``coords`` (one array per axis)."""
    d = len(coords)
    if spec.bounds is not None:
        if len(spec.bounds) != 2 * d:
            raise IngestError(f"--bounds takes {2 * d} numbers for a {d}D grid "
                              f"({','.join(f'{a}min,{a}max' for a in 'xyz'[:d])}), got "
                              f"{len(spec.bounds)}")
        lo, hi = list(spec.bounds[0::2]), list(spec.bounds[1::2])
    else:
        lo, hi = [float(c.min()) for c in coords], [float(c.max()) for c in coords]
    spacing = (math.prod(b - a for a, b in zip(lo, hi, strict=True)) / max(npts, 1)) ** (1 / d)
    counts = (spec.nx, spec.ny, spec.nz)[:d]
    steps = (spec.dx, spec.dy, spec.dz)[:d]
    axes = []
    for a in range(d):
        n, step = counts[a], steps[a]
        if a > 0 and step is None and n is None:
            step = steps[0]  # dy, dz = dx unless their count is given
        if n is None and step is None:
            n = max(2, int(round((hi[a] - lo[a]) / spacing)) + 1)
        axes.append(regular_axis(float(lo[a]), float(hi[a]), n, step, "xyz"[a]))
    return axes


def build_interpolator(source: Source, spec: GridSpec, length_scale: float
                       ) -> tuple[np.ndarray, np.ndarray, GridInterpolator]:
    """Output grid (in h) and the reusable interpolator onto it."""
    g = source.geometry
    gx_in, gy_in = g.x / length_scale, g.y / length_scale
    if g.kind == "sem":
        nel, nb, na = gx_in.shape
        npts = nel * (nb - 1) * (na - 1)
        x, y = _grid(spec, (gx_in, gy_in), npts)
        return x, y, sem_interpolator(gx_in, gy_in, x, y)
    axes = grid_axes(gx_in, gy_in)
    if axes is not None and not spec.given:
        x, y = axes
        return x, y, grid_permutation(gx_in, gy_in, x, y)
    x, y = _grid(spec, (gx_in, gy_in), gx_in.size)
    return x, y, scattered_interpolator(gx_in, gy_in, x, y)


def _times(source: Source, idx: np.ndarray, dt: float | None) -> np.ndarray:
    if dt is not None:
        if not dt > 0:
            raise IngestError(f"--dt must be positive, got {dt}")
        return idx * float(dt)
    if source.times is None:
        if idx.size > 1:
            raise IngestError("the input carries no times; pass --dt (the spacing of "
                              "consecutive input snapshots, in input time units)")
        return np.zeros(1)
    t = np.asarray(source.times, np.float64)[idx]
    if idx.size > 1 and not np.all(np.diff(t) > 0):
        k = int(np.argmin(np.diff(t) > 0))
        raise IngestError(f"snapshot times do not increase ({source.label(int(idx[k]))} at "
                          f"t={t[k]:.6g}, then {source.label(int(idx[k + 1]))} at "
                          f"t={t[k + 1]:.6g}); order the inputs or pass --dt")
    return t


def _check_finite(a: np.ndarray, name: str, label: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        raise IngestError(f"{label}: {name} has {int(bad.sum())} NaN/inf value(s)")


def ingest(
    inputs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    *,
    fmt: str = "auto",
    z0: float | None = None,
    volume: bool = False,
    grid: GridSpec = GridSpec(),
    obstacles: Sequence[Sequence[float]] | None = None,
    length_scale: float = 1.0,
    velocity_scale: float = 1.0,
    dt: float | None = None,
    every: int = 1,
    frames: tuple[int | None, int | None] | None = None,
    title: str | None = None,
    reynolds_number: float | None = None,
    command: str | None = None,
    progress: bool = True,
) -> Path:
    """Turn ``inputs`` into the flow file ``output`` (see the module docstring): a 2D
    record (3D input sliced at ``z0``, default 0), or with ``volume`` a 3D record of a 3D
    Nek5000 series (``grid`` and ``obstacles`` then in 3D: 6 bounds, boxes).

    Returns the output path; raises :class:`IngestError` (or another
    :class:`uavflow.errors.UavflowError`) on bad input, leaving no output file.
    """
    paths = [Path(p) for p in inputs]
    if not paths:
        raise IngestError("no input files given")
    if not (length_scale > 0 and velocity_scale > 0):
        raise IngestError("--length-scale and --velocity-scale must be positive")
    given = _obstacles(obstacles, 6 if volume else 4)
    if volume and z0 is not None:
        raise IngestError("--z0 cuts a plane and --volume keeps the whole field: pass one of "
                          "them")
    if not volume and (grid.nz is not None or grid.dz is not None):
        raise IngestError("--nz and --dz set a 3D grid: pass --volume, or drop them")
    fmt = detect_format(paths) if fmt == "auto" else fmt
    if fmt not in FORMATS:
        raise IngestError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if volume and fmt != "nek5000":
        raise IngestError(f"--volume reads 3D Nek5000 field files; {fmt} input holds a single "
                          "plane: drop --volume")
    cmd = command if command is not None else shlex.join(sys.argv)
    if volume:
        return _ingest_volume(paths, Path(output), grid, given, length_scale, velocity_scale,
                              dt, every, frames, title, reynolds_number, cmd, progress)
    source = open_source(fmt, paths, (z0 or 0.0) * length_scale)
    idx = _frame_indices(len(source), frames, every)
    time = _times(source, idx, dt) * velocity_scale / length_scale
    x, y, interp = build_interpolator(source, grid, length_scale)
    if given is not None:
        stray = interp.outside & ~shapes_mask(x, y, given, pad=1.01 * max(np.diff(x)[0],
                                                                           np.diff(y)[0]))
        if stray.any():
            raise IngestError(f"{int(stray.sum())} grid node(s) lie outside the input mesh but "
                              "inside no --obstacle; narrow --bounds or add obstacles")
    solid, obst = solid_and_obstacles(x, y, interp.outside, given,
                                      snap=source.geometry.kind == "points")
    if solid.all():
        raise IngestError("every grid node lies outside the input data; check --bounds and "
                          "--length-scale")
    prov = provenance(_unique_inputs(source), cmd, ingest_format=fmt,
                      frames=[int(i) for i in idx])
    first = source.label(int(idx[0]))
    with stream_flow(
        output, x, y, time, solid, obst,
        title=title or f"{fmt} data ingested from {Path(first).name}",
        source=f"{fmt}: {first}" + (f" and {len(idx) - 1} more" if len(idx) > 1 else ""),
        length_scale=length_scale, velocity_scale=velocity_scale,
        reynolds_number=reynolds_number, provenance_json=prov,
    ) as writer, _progress_bar(progress) as bar:
        for k in bar.track(idx, description=f"ingest -> {Path(output).name}"):
            u, v = source.velocity(int(k))
            label = source.label(int(k))
            _check_finite(u, "u", label)
            _check_finite(v, "v", label)
            writer.write(interp(u) / np.float32(velocity_scale),
                         interp(v) / np.float32(velocity_scale))
    return Path(output)


def _obstacles(obstacles: Sequence[Sequence[float]] | None, width: int) -> np.ndarray | None:
    if not obstacles:
        return None
    bad = [o for o in obstacles if len(o) != width]
    if bad:
        what = "xmin,xmax,ymin,ymax" + (",zmin,zmax" if width == 6 else "")
        raise IngestError(f"an obstacle takes {width} numbers ({what}), got {len(bad[0])}")
    return np.asarray(obstacles, np.float64).reshape(-1, width)


def _ingest_volume(paths: list[Path], output: Path, grid: GridSpec, given: np.ndarray | None,
                   length_scale: float, velocity_scale: float, dt: float | None, every: int,
                   frames: tuple[int | None, int | None] | None, title: str | None,
                   reynolds_number: float | None, command: str, progress: bool) -> Path:
    """:func:`ingest` with ``volume``: a 3D Nek5000 series onto a regular 3D grid."""
    source = NekSource(paths, volume=True)
    idx = _frame_indices(len(source), frames, every)
    time = _times(source, idx, dt) * velocity_scale / length_scale
    g = source.geometry
    assert g.z is not None
    xe, ye, ze = g.x / length_scale, g.y / length_scale, g.z / length_scale
    nel, n = xe.shape[0], xe.shape[-1]
    x, y, z = _grid(grid, (xe, ye, ze), nel * (n - 1) ** 3)
    nodes = x.size * y.size * z.size
    with _progress_bar(progress) as bar:
        # Counted in grid nodes; the work is over (grid node, element) candidate pairs.
        task = bar.add_task("weights: grid nodes in elements", total=nodes)
        interp = volume_interpolator(
            xe, ye, ze, x, y, z,
            on_chunk=lambda done, total: bar.update(task, completed=nodes * done // total))
    if given is not None:
        cell = 1.01 * max(float(np.diff(a)[0]) for a in (x, y, z))
        stray = interp.outside & ~boxes_mask(x, y, z, given, pad=cell)
        if stray.any():
            raise IngestError(f"{int(stray.sum())} grid node(s) lie outside the input mesh but "
                              "inside no --obstacle; narrow --bounds or add obstacles")
    solid, boxes = solid_and_boxes(x, y, z, interp.outside, given)
    if solid.all():
        raise IngestError("every grid node lies outside the input data; check --bounds and "
                          "--length-scale")
    prov = provenance(_unique_inputs(source), command, ingest_format="nek5000", volume=True,
                      frames=[int(i) for i in idx])
    first = source.label(int(idx[0]))
    scale = np.float32(velocity_scale)
    with stream_flow3d(
        output, x, y, z, time, solid, boxes,
        title=title or f"nek5000 volume ingested from {Path(first).name}",
        source=f"nek5000: {first}" + (f" and {len(idx) - 1} more" if len(idx) > 1 else ""),
        reynolds_number=reynolds_number, provenance_json=prov,
        attrs={"length_scale": float(length_scale), "velocity_scale": float(velocity_scale)},
    ) as writer, _progress_bar(progress) as bar:
        for k in bar.track(idx, description=f"ingest -> {output.name}"):
            label = source.label(int(k))
            vel = source.velocity(int(k))
            for name, a in zip("uvw", vel, strict=True):
                _check_finite(a, name, label)
            writer.write(*(interp(a) / scale for a in vel))
    return output


def _unique_inputs(source: Source) -> list[Path]:
    """Every input file read, each once, in reading order."""
    seen: dict[Path, None] = {}
    for p in source.inputs:
        seen.setdefault(p, None)
    return list(seen)


@contextlib.contextmanager
def _progress_bar(enabled: bool) -> Iterator:
    """A transient rich progress bar on stderr (disabled unless ``enabled`` and a terminal)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    console = Console(stderr=True)
    # No bar on a pipe or a file (rich would leave one cut at 80 columns there).
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=console,
                  disable=not (enabled and console.is_terminal), transient=True) as bar:
        yield bar
