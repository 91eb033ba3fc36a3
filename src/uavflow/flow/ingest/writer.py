"""Streaming writer of a flow file: one frame at a time, atomic, validated.

The layout (dimensions, variables, their order, dtypes, attributes, chunking,
compression, fill values) is the one ``save_flow(make_flow_dataset(...))``
produces; the variable and global attributes are taken from a one-frame
``make_flow_dataset`` template so there is one home for them.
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
from uavflow.flow.dataset import FlowField, make_flow_dataset
from uavflow.io import atomic_path


class FlowStreamWriter:
    """Write frames with :meth:`write`; see :func:`stream_flow`."""

    def __init__(self, nc: netCDF4.Dataset, nt: int, solid: np.ndarray) -> None:
        self._nc = nc
        self._fluid = solid == 0
        self.nt = nt
        self.written = 0

    def write(self, u: np.ndarray, v: np.ndarray) -> None:
        """Append the next frame (velocity inside solids is set to 0)."""
        if self.written >= self.nt:
            raise ValueError("all frames already written")
        k = self.written
        zero = np.float32(0)
        self._nc["u"][k] = np.where(self._fluid, np.asarray(u, np.float32), zero)
        self._nc["v"][k] = np.where(self._fluid, np.asarray(v, np.float32), zero)
        self.written += 1


@contextlib.contextmanager
def stream_flow(
    path: str | os.PathLike[str], x: np.ndarray, y: np.ndarray, time: np.ndarray,
    solid: np.ndarray, obstacles: np.ndarray, **dataset_kwargs: Any,
) -> Iterator[FlowStreamWriter]:
    """Open ``path`` for ``len(time)`` frames; on exit check that every frame was
    written, validate the file with the flow contract and rename it into place.
    On any error nothing is left at ``path``. ``dataset_kwargs`` go to
    :func:`make_flow_dataset` (title, source, scales, provenance_json, ...)."""
    path = Path(path)
    ny, nx = len(y), len(x)
    one = np.zeros((1, ny, nx), np.float32)
    tmpl = make_flow_dataset(x, y, np.asarray(time)[:1], one, one, solid, obstacles,
                             **dataset_kwargs)
    with atomic_path(path, suffix=".nc") as tmp:
        nc = netCDF4.Dataset(tmp, "w", format="NETCDF4")
        try:
            nc.createDimension("time", len(time))
            nc.createDimension("y", ny)
            nc.createDimension("x", nx)
            nc.createDimension("obstacle", tmpl.sizes["obstacle"])
            nc.createDimension("bound", tmpl.sizes["bound"])
            comp = {"zlib": True, "complevel": 4, "shuffle": True}
            for name in ("u", "v"):
                var = nc.createVariable(name, "f4", ("time", "y", "x"), chunksizes=(1, ny, nx),
                                        fill_value=None, **comp)
                var.setncatts(tmpl[name].attrs)
            var = nc.createVariable("solid", "u1", ("y", "x"), **comp)
            var.setncatts(tmpl["solid"].attrs)
            var[:] = tmpl["solid"].values
            var = nc.createVariable("obstacles", "f8", ("obstacle", "bound"), fill_value=np.nan,
                                    **comp)
            var.setncatts(tmpl["obstacles"].attrs)
            var[:] = tmpl["obstacles"].values
            for name, values in (("time", time), ("y", y), ("x", x)):
                var = nc.createVariable(name, "f8", (name,), fill_value=np.nan)
                var.setncatts(tmpl[name].attrs)
                var[:] = np.asarray(values, np.float64)
            var = nc.createVariable("bound", str, ("bound",))
            var[:] = np.asarray(tmpl["bound"].values, dtype=object)
            nc.setncatts(tmpl.attrs)
            writer = FlowStreamWriter(nc, len(time), tmpl["solid"].values)
            yield writer
        finally:
            nc.close()
        if writer.written != writer.nt:
            raise FlowValidationError(f"{path}: only {writer.written} of {writer.nt} frames "
                                      "were written")
        try:
            with xr.open_dataset(tmp, engine="netcdf4") as ds:
                FlowField.from_dataset(ds.load(), path=path)
        except FlowValidationError as exc:
            raise FlowValidationError(f"ingested flow fails validation: {exc}") from None
