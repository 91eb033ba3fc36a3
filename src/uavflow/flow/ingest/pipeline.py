"""``ingest``: input files -> (slice) -> regular grid -> streamed flow file.

Geometric options (``bounds``, ``dx``, ``obstacles``, ``z0``) are in output
units (``h``): input coordinates are divided by ``length_scale``, velocities by
``velocity_scale`` and times by ``length_scale / velocity_scale``.
"""

from __future__ import annotations

import os
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavflow.flow.dataset import provenance, shapes_mask
from uavflow.flow.ingest.detect import FORMATS, detect_format
from uavflow.flow.ingest.errors import IngestError
from uavflow.flow.ingest.obstacles import solid_and_obstacles
from uavflow.flow.ingest.regrid import (
    GridInterpolator,
    grid_axes,
    grid_permutation,
    regular_axis,
    scattered_interpolator,
    sem_interpolator,
)
from uavflow.flow.ingest.sources import (
    NekSource,
    Source,
    csv_source,
    hdf5_source,
    history_source,
)
from uavflow.flow.ingest.writer import stream_flow


@dataclass(frozen=True)
class GridSpec:
    """Target grid: ``bounds`` (xmin, xmax, ymin, ymax; default the data's extent) and
    either node counts ``nx``/``ny`` or spacings ``dx``/``dy`` (default: about the
    mean node spacing of the input)."""

    bounds: tuple[float, float, float, float] | None = None
    nx: int | None = None
    ny: int | None = None
    dx: float | None = None
    dy: float | None = None

    @property
    def given(self) -> bool:
        return any(v is not None for v in (self.bounds, self.nx, self.ny, self.dx, self.dy))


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


def _grid(spec: GridSpec, px: np.ndarray, py: np.ndarray, npts: int) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    if spec.bounds is not None:
        xmin, xmax, ymin, ymax = spec.bounds
    else:
        xmin, xmax, ymin, ymax = px.min(), px.max(), py.min(), py.max()
    spacing = float(np.sqrt((xmax - xmin) * (ymax - ymin) / max(npts, 1)))
    dx = spec.dx
    dy = spec.dy if spec.dy is not None else (dx if spec.ny is None else None)
    nx, ny = spec.nx, spec.ny
    if nx is None and dx is None:
        nx = max(2, int(round((xmax - xmin) / spacing)) + 1)
    if ny is None and dy is None:
        ny = max(2, int(round((ymax - ymin) / spacing)) + 1)
    x = regular_axis(float(xmin), float(xmax), nx, dx, "x")
    y = regular_axis(float(ymin), float(ymax), ny, dy, "y")
    return x, y


def build_interpolator(source: Source, spec: GridSpec, length_scale: float
                       ) -> tuple[np.ndarray, np.ndarray, GridInterpolator]:
    """Output grid (in h) and the reusable interpolator onto it."""
    g = source.geometry
    gx_in, gy_in = g.x / length_scale, g.y / length_scale
    if g.kind == "sem":
        nel, nb, na = gx_in.shape
        npts = nel * (nb - 1) * (na - 1)
        x, y = _grid(spec, gx_in, gy_in, npts)
        return x, y, sem_interpolator(gx_in, gy_in, x, y)
    axes = grid_axes(gx_in, gy_in)
    if axes is not None and not spec.given:
        x, y = axes
        return x, y, grid_permutation(gx_in, gy_in, x, y)
    x, y = _grid(spec, gx_in, gy_in, gx_in.size)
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
    z0: float = 0.0,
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
    """Turn ``inputs`` into the flow file ``output`` (see the module docstring).

    Returns the output path; raises :class:`IngestError` (or another
    :class:`uavflow.errors.UavflowError`) on bad input, leaving no output file.
    """
    paths = [Path(p) for p in inputs]
    if not paths:
        raise IngestError("no input files given")
    if not (length_scale > 0 and velocity_scale > 0):
        raise IngestError("--length-scale and --velocity-scale must be positive")
    fmt = detect_format(paths) if fmt == "auto" else fmt
    source = open_source(fmt, paths, z0 * length_scale)
    idx = _frame_indices(len(source), frames, every)
    time = _times(source, idx, dt) * velocity_scale / length_scale
    x, y, interp = build_interpolator(source, grid, length_scale)
    given = None if not obstacles else np.asarray(obstacles, np.float64).reshape(-1, 4)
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
    cmd = command if command is not None else shlex.join(sys.argv)
    prov = provenance(_unique_inputs(source), cmd, ingest_format=fmt,
                      frames=[int(i) for i in idx])
    first = source.label(int(idx[0]))
    with stream_flow(
        output, x, y, time, solid, obst,
        title=title or f"{fmt} data ingested from {Path(first).name}",
        source=f"{fmt}: {first}" + (f" and {len(idx) - 1} more" if len(idx) > 1 else ""),
        length_scale=length_scale, velocity_scale=velocity_scale,
        reynolds_number=reynolds_number, provenance_json=prov,
    ) as writer:
        for k in _progress(idx, progress, output):
            u, v = source.velocity(int(k))
            label = source.label(int(k))
            _check_finite(u, "u", label)
            _check_finite(v, "v", label)
            writer.write(interp(u) / np.float32(velocity_scale),
                         interp(v) / np.float32(velocity_scale))
    return Path(output)


def _unique_inputs(source: Source) -> list[Path]:
    """Every input file read, each once, in reading order."""
    seen: dict[Path, None] = {}
    for p in source.inputs:
        seen.setdefault(p, None)
    return list(seen)


def _progress(idx: np.ndarray, enabled: bool, output: str | os.PathLike[str]):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    console = Console(stderr=True)
    # No bar on a pipe or a file (rich would leave one cut at 80 columns there).
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=console,
                  disable=not (enabled and console.is_terminal), transient=True) as bar:
        yield from bar.track(idx, description=f"ingest -> {Path(output).name}")
