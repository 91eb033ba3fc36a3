"""The error every ingest step raises for bad input (one line, non-zero exit)."""

from uavflow.errors import UavflowError


class IngestError(UavflowError):
    """Input that ``uavflow ingest`` cannot turn into a flow file."""
