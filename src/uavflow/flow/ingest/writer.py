"""Streaming writer of a flow file: one frame at a time, atomic, validated.

The layout (dimensions, variables, their order, dtypes, attributes, chunking,
compression, fill values) is the one ``save_flow(make_flow_dataset(...))``
produces (``make_flow_dataset3d`` for a volume record); the variable and global
attributes are taken from a one-frame template built by that function, so there
is one home for them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np
import xarray as xr

from uavflow.errors import FlowValidationError
from uavflow.flow.dataset import FlowField, FlowField3D, make_flow_dataset, make_flow_dataset3d
from uavflow.io import atomic_path


class FlowStreamWriter:
    """Write frames with :meth:`write`; see :func:`stream_flow` and :func:`stream_flow3d`."""

    def __init__(self, nc: netCDF4.Dataset, nt: int, solid: np.ndarray,
                 components: tuple[str, ...] = ("u", "v")) -> None:
        self._nc = nc
        self._fluid = solid == 0
        self._components = components
        self.nt = nt
        self.written = 0

    def write(self, *velocity: np.ndarray) -> None:
        """Append the next frame, one array per component (u, v, and w for a volume);
        velocity inside solids is set to 0."""
        if self.written >= self.nt:
            raise ValueError("all frames already written")
        if len(velocity) != len(self._components):
            raise ValueError(f"expected {len(self._components)} components, got {len(velocity)}")
        k = self.written
        zero = np.float32(0)
        for name, a in zip(self._components, velocity, strict=True):
            self._nc[name][k] = np.where(self._fluid, np.asarray(a, np.float32), zero)
        self.written += 1


@contextlib.contextmanager
def _stream(path: Path, tmpl: xr.Dataset, time: np.ndarray, components: tuple[str, ...],
            validate: type[FlowField] | type[FlowField3D]) -> Iterator[FlowStreamWriter]:
    """Lay out ``tmpl`` (a one-frame record) with the frames at ``time`` of
    ``components`` in a temporary file, yield the frame writer, then check, validate
    (``validate.from_dataset``) and rename."""
    nt = len(time)
    space = tuple(str(d) for d in tmpl["solid"].dims)
    sizes = {d: tmpl.sizes[d] for d in space}
    with atomic_path(path, suffix=".nc") as tmp:
        nc = netCDF4.Dataset(tmp, "w", format="NETCDF4")
        try:
            nc.createDimension("time", nt)
            for d in space:
                nc.createDimension(d, sizes[d])
            nc.createDimension("obstacle", tmpl.sizes["obstacle"])
            nc.createDimension("bound", tmpl.sizes["bound"])
            comp = {"zlib": True, "complevel": 4, "shuffle": True}
            for name in components:
                var = nc.createVariable(name, "f4", ("time", *space),
                                        chunksizes=(1, *sizes.values()), fill_value=None, **comp)
                var.setncatts(tmpl[name].attrs)
            var = nc.createVariable("solid", "u1", space, **comp)
            var.setncatts(tmpl["solid"].attrs)
            var[:] = tmpl["solid"].values
            var = nc.createVariable("obstacles", "f8", ("obstacle", "bound"), fill_value=np.nan,
                                    **comp)
            var.setncatts(tmpl["obstacles"].attrs)
            var[:] = tmpl["obstacles"].values
            for name in ("time", *space):
                values = time if name == "time" else tmpl[name].values
                var = nc.createVariable(name, "f8", (name,), fill_value=np.nan)
                var.setncatts(tmpl[name].attrs)
                var[:] = np.asarray(values, np.float64)
            var = nc.createVariable("bound", str, ("bound",))
            var[:] = np.asarray(tmpl["bound"].values, dtype=object)
            nc.setncatts(tmpl.attrs)
            writer = FlowStreamWriter(nc, nt, tmpl["solid"].values, components)
            yield writer
        finally:
            nc.close()
        if writer.written != writer.nt:
            raise FlowValidationError(f"{path}: only {writer.written} of {writer.nt} frames "
                                      "were written")
        try:
            with xr.open_dataset(tmp, engine="netcdf4") as ds:
                validate.from_dataset(ds.load(), path=path)
        except FlowValidationError as exc:
            raise FlowValidationError(f"ingested flow fails validation: {exc}") from None


@contextlib.contextmanager
def stream_flow(
    path: str | os.PathLike[str], x: np.ndarray, y: np.ndarray, time: np.ndarray,
    solid: np.ndarray, obstacles: np.ndarray, **dataset_kwargs: Any,
) -> Iterator[FlowStreamWriter]:
    """Open ``path`` for ``len(time)`` frames of (u, v); on exit check that every frame
    was written, validate the file with the flow contract and rename it into place.
    On any error nothing is left at ``path``. ``dataset_kwargs`` go to
    :func:`make_flow_dataset` (title, source, scales, provenance_json, ...)."""
    one = np.zeros((1, len(y), len(x)), np.float32)
    tmpl = make_flow_dataset(x, y, np.asarray(time)[:1], one, one, solid, obstacles,
                             **dataset_kwargs)
    with _stream(Path(path), tmpl, np.asarray(time), ("u", "v"), FlowField) as writer:
        yield writer


@contextlib.contextmanager
def stream_flow3d(
    path: str | os.PathLike[str], x: np.ndarray, y: np.ndarray, z: np.ndarray,
    time: np.ndarray, solid: np.ndarray, obstacles: np.ndarray, **dataset_kwargs: Any,
) -> Iterator[FlowStreamWriter]:
    """:func:`stream_flow` for a volume record (dims time, z, y, x; frames of u, v, w;
    ``solid`` ``(z, y, x)``, ``obstacles`` boxes ``(n, 6)``), validated by
    :func:`uavflow.flow.dataset.open_flow3d`'s rules; ``dataset_kwargs`` go to
    :func:`make_flow_dataset3d`."""
    one = np.zeros((1, len(z), len(y), len(x)), np.float32)
    tmpl = make_flow_dataset3d(x, y, z, np.asarray(time)[:1], one, one, one, solid, obstacles,
                               **dataset_kwargs)
    with _stream(Path(path), tmpl, np.asarray(time), ("u", "v", "w"), FlowField3D) as writer:
        yield writer
