"""Flow-field data: the netCDF contract, importers, built-in generators, sampling."""

from uavflow.flow.dataset import (
    FlowField,
    make_flow_dataset,
    open_flow,
    provenance,
    save_flow,
    validate_flow,
)
from uavflow.flow.sampler import FlowSampler

__all__ = [
    "FlowField",
    "FlowSampler",
    "make_flow_dataset",
    "open_flow",
    "provenance",
    "save_flow",
    "validate_flow",
]
