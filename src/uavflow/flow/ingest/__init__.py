"""Bring external flow data into the netCDF flow contract (``uavflow ingest``).

Readers (:mod:`.sources`) for Nek5000 field files (2D, or 3D sliced at z = z0 by
:mod:`.slicing`, or 3D kept whole for a volume record), Nek5000 history points,
ParaView/VisIt CSV slices and the paper authors' HDF5 layout; format detection
(:mod:`.detect`); reusable interpolation onto a regular 2D or 3D grid
(:mod:`.regrid`); solid mask and obstacle rectangles or boxes (:mod:`.obstacles`);
a streaming, atomic flow writer for 2D and volume records (:mod:`.writer`); and
the pipeline tying them together (:mod:`.pipeline`).
"""

from uavflow.flow.ingest.detect import FORMATS, detect_format
from uavflow.flow.ingest.errors import IngestError
from uavflow.flow.ingest.obstacles import (
    boxes_from_mask,
    rectangles_from_mask,
    solid_and_boxes,
    solid_and_obstacles,
)
from uavflow.flow.ingest.pipeline import GridSpec, build_interpolator, ingest, open_source
from uavflow.flow.ingest.regrid import (
    GridInterpolator,
    VolumeInterpolator,
    locate_on_elements,
    scattered_interpolator,
    sem_interpolator,
    volume_interpolator,
)
from uavflow.flow.ingest.slicing import PlaneSlice
from uavflow.flow.ingest.writer import FlowStreamWriter, stream_flow, stream_flow3d

__all__ = [
    "FORMATS",
    "FlowStreamWriter",
    "GridInterpolator",
    "GridSpec",
    "IngestError",
    "PlaneSlice",
    "VolumeInterpolator",
    "boxes_from_mask",
    "build_interpolator",
    "detect_format",
    "ingest",
    "locate_on_elements",
    "open_source",
    "rectangles_from_mask",
    "scattered_interpolator",
    "sem_interpolator",
    "solid_and_boxes",
    "solid_and_obstacles",
    "stream_flow",
    "stream_flow3d",
    "volume_interpolator",
]
