"""Which reader an input needs, from file names and first bytes."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from uavflow.flow.ingest.errors import IngestError

FORMATS = ("nek5000", "his", "csv", "hdf5")
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def detect_one(path: Path) -> str:
    """The format of one input file."""
    name = path.name.lower()
    if not path.exists():
        raise IngestError(f"input not found: {path}")
    if path.is_dir():
        raise IngestError(f"{path} is a folder; pass the files (e.g. a shell glob) or a "
                          ".nek5000 metadata file")
    if name.endswith(".nek5000") or re.search(r"\.f\d+$", name) or re.search(r"\.fld\d*$", name):
        return "nek5000"
    if name.endswith((".h5", ".hdf5", ".hdf")):
        return "hdf5"
    if name.endswith(".csv"):
        return "csv"
    if name.endswith(".his") or name == "hpts.out":
        return "his"
    with open(path, "rb") as fh:
        head = fh.read(256)
    if head.startswith(b"#std"):
        return "nek5000"
    if head.startswith(_HDF5_MAGIC):
        return "hdf5"
    first = head.split(b"\n", 1)[0]
    if b"," in first:
        return "csv"
    if re.match(rb"^\s*\d+\s*(!.*)?$", first):
        return "his"
    raise IngestError(f"cannot tell the format of {path}; pass --format "
                      f"({', '.join(FORMATS)})")


def detect_format(paths: Sequence[Path]) -> str:
    """The one format all ``paths`` share."""
    if not paths:
        raise IngestError("no input files given")
    found = {detect_one(p) for p in paths}
    if len(found) > 1:
        raise IngestError(f"inputs mix formats ({', '.join(sorted(found))}); ingest one kind "
                          "at a time")
    return found.pop()
