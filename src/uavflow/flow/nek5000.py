"""Nek5000 field files (``<case>0.f00001``): a memory-mapped reader and a writer.

The binary layout (Nek5000 ``core/prepost.f``, ``mfo_write_hdr``/``mfo_outv``):

- 132 ASCII bytes ``#std wdsz lx ly lz nelo nelgt time istep fid nfileo rdcode ...``;
- the float32 endianness tag 6.54321 (its byte order is the file's);
- ``nelo`` int32 global element ids (1-based in Nek5000, 0-based in Neko/pySEMTools);
- per field, in the order X, U, P, T, S01.., the element blocks: vectors element
  by element, component by component, ``x`` index fastest (``wdsz``-byte floats);
- in 3D, optionally a trailing float32 block of per-element min/max values.

A dump may be split over ``nfileo`` files ``<case><fid>.f<step>`` (optionally in
``A<fid>/`` folders); :func:`read_dump` reassembles them by element id. A time
series is a list of dumps, or a ``.nek5000`` metadata file naming them
(:func:`series_from_metadata`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavflow.errors import UavflowError
from uavflow.io import atomic_path

HEADER_BYTES = 132
ENDIAN_TAG = 6.54321

_HEADER_RE = re.compile(
    r"^#std\s*(?P<wdsz>\d)\s+(?P<lx>\d+)\s+(?P<ly>\d+)\s+(?P<lz>\d+)\s+(?P<nelo>\d+)\s+"
    r"(?P<nelgt>\d+)\s+(?P<time>\S+)\s+(?P<istep>\d+)\s+(?P<fid>\d+)\s+(?P<nfileo>\d+)\s*"
    r"(?P<rdcode>[XUPT]*(?:S\d\d)?)"
)


class NekFormatError(UavflowError):
    """A file is not a readable Nek5000 field file (or a series is inconsistent)."""


@dataclass(frozen=True)
class NekHeader:
    """What the 132-byte header says."""

    wdsz: int
    lx: int
    ly: int
    lz: int
    nelo: int
    nelgt: int
    time: float
    istep: int
    fid: int
    nfileo: int
    rdcode: str
    has_x: bool
    has_u: bool
    has_p: bool
    has_t: bool
    nscalars: int

    @property
    def ndim(self) -> int:
        return 3 if self.lz > 1 else 2

    @property
    def nxyz(self) -> int:
        return self.lx * self.ly * self.lz

    def blocks(self) -> list[tuple[str, int]]:
        """(field name, component count) in file order."""
        out: list[tuple[str, int]] = []
        if self.has_x:
            out.append(("X", self.ndim))
        if self.has_u:
            out.append(("U", self.ndim))
        if self.has_p:
            out.append(("P", 1))
        if self.has_t:
            out.append(("T", 1))
        out += [(f"S{k + 1:02d}", 1) for k in range(self.nscalars)]
        return out


def _parse_rdcode(code: str) -> tuple[bool, bool, bool, bool, int]:
    m = re.fullmatch(r"(X?)(U?)(P?)(T?)(?:S(\d\d))?", code)
    if m is None:
        raise NekFormatError(f"unrecognised field code {code!r} in header")
    return bool(m[1]), bool(m[2]), bool(m[3]), bool(m[4]), int(m[5] or 0)


def parse_header(raw: bytes, path: str | os.PathLike[str] = "<bytes>") -> NekHeader:
    """Parse the 132-byte ``#std`` header, tolerating the known writer quirks
    (a time printed as `` .314E+01`` or with a ``D`` exponent, nfileo run into the rdcode)."""
    text = raw[:HEADER_BYTES].decode("ascii", errors="replace")
    if not text.startswith("#std"):
        if str(path).endswith(".fld") or re.match(r"^\s*\d+\s+\d+\s+\d+", text):
            raise NekFormatError(
                f"{path}: legacy pre-2008 Nek5000 .fld format is not supported "
                "(write '#std' field files instead, as current Nek5000 and Neko do)"
            )
        raise NekFormatError(f"{path}: not a Nek5000 field file (header does not start "
                             f"with '#std', starts with {text[:8]!r})")
    m = _HEADER_RE.match(text)
    if m is None:
        raise NekFormatError(f"{path}: malformed '#std' header: {text.strip()[:90]!r}")
    try:
        time = float(m["time"].replace("D", "E").replace("d", "e"))
    except ValueError:
        raise NekFormatError(f"{path}: malformed time {m['time']!r} in header") from None
    has_x, has_u, has_p, has_t, nscal = _parse_rdcode(m["rdcode"])
    hdr = NekHeader(
        wdsz=int(m["wdsz"]), lx=int(m["lx"]), ly=int(m["ly"]), lz=int(m["lz"]),
        nelo=int(m["nelo"]), nelgt=int(m["nelgt"]), time=time, istep=int(m["istep"]),
        fid=int(m["fid"]), nfileo=int(m["nfileo"]), rdcode=m["rdcode"],
        has_x=has_x, has_u=has_u, has_p=has_p, has_t=has_t, nscalars=nscal,
    )
    if hdr.wdsz not in (4, 8):
        raise NekFormatError(f"{path}: word size {hdr.wdsz} in header, expected 4 or 8")
    if min(hdr.lx, hdr.ly, hdr.lz) < 1 or hdr.lx < 2 or hdr.ly < 2:
        raise NekFormatError(f"{path}: bad element size {hdr.lx}x{hdr.ly}x{hdr.lz} in header")
    if hdr.nelo > hdr.nelgt or hdr.nfileo < 1 or hdr.fid >= hdr.nfileo:
        raise NekFormatError(f"{path}: inconsistent header (nelo={hdr.nelo}, nelgt={hdr.nelgt}, "
                             f"fid={hdr.fid}, nfileo={hdr.nfileo})")
    return hdr


class NekFile:
    """One field file, memory-mapped: fields are read-only views in file element order.

    ``element_ids`` are the raw ids stored in the file (0- or 1-based; the base is
    decided per dump by :func:`read_dump`). Field arrays have shape
    ``(nelo, ncomp, lz, ly, lx)`` (vectors) or ``(nelo, lz, ly, lx)`` (scalars).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            size = self.path.stat().st_size
            with open(self.path, "rb") as fh:
                head = fh.read(HEADER_BYTES + 4)
        except OSError as exc:
            raise NekFormatError(f"cannot read {self.path}: {exc.strerror}") from None
        if len(head) < HEADER_BYTES + 4 and (head.startswith(b"#std") or not head):
            raise NekFormatError(f"{self.path}: file is truncated ({size} bytes, the header "
                                 f"alone takes {HEADER_BYTES + 4})")
        self.header = parse_header(head, self.path)
        tag = head[HEADER_BYTES:HEADER_BYTES + 4]
        for order in ("<", ">"):
            if abs(float(np.frombuffer(tag, dtype=f"{order}f4")[0]) - ENDIAN_TAG) < 1e-5:
                self.byteorder = order
                break
        else:
            raise NekFormatError(f"{self.path}: unknown endianness tag {tag.hex()} "
                                 f"(expected the float32 {ENDIAN_TAG} in either byte order)")
        h = self.header
        self._offsets: dict[str, tuple[int, int]] = {}
        off = HEADER_BYTES + 4 + 4 * h.nelo
        for name, ncomp in h.blocks():
            self._offsets[name] = (off, ncomp)
            off += h.nelo * ncomp * h.nxyz * h.wdsz
        self.data_bytes = off
        if size < off:
            raise NekFormatError(f"{self.path}: file is truncated ({size} bytes, the header "
                                 f"promises {off})")
        self.element_ids = np.fromfile(self.path, dtype=f"{self.byteorder}i4", count=h.nelo,
                                       offset=HEADER_BYTES + 4).astype(np.int64)

    @property
    def fields(self) -> list[str]:
        return list(self._offsets)

    def field(self, name: str) -> np.ndarray:
        """Memory-mapped view of field ``name`` ('X', 'U', 'P', 'T', 'S01', ...)."""
        if name not in self._offsets:
            raise NekFormatError(f"{self.path}: no field {name!r} (file holds "
                                 f"{self.header.rdcode or 'nothing'})")
        h = self.header
        off, ncomp = self._offsets[name]
        shape = (h.nelo, ncomp, h.lz, h.ly, h.lx) if ncomp > 1 else (h.nelo, h.lz, h.ly, h.lx)
        # A fresh map per call: a long series must not hold one open map per file.
        return np.memmap(self.path, dtype=f"{self.byteorder}f{h.wdsz}", mode="r", offset=off,
                         shape=shape)


@dataclass
class NekDump:
    """One output step reassembled over its files, elements in global order (0-based id)."""

    header: NekHeader
    paths: list[Path]
    files: list[NekFile]
    _order: list[np.ndarray]  # per file: the 0-based global id of each stored element

    @property
    def time(self) -> float:
        return self.header.time

    @property
    def nelgt(self) -> int:
        return self.header.nelgt

    def has(self, name: str) -> bool:
        return name in self.files[0].fields

    def field(self, name: str, elements: np.ndarray | None = None,
              dtype: np.dtype | type = np.float64) -> np.ndarray:
        """Field ``name`` gathered over all files (a copy): row ``k`` holds global element
        ``elements[k]`` (default: all elements in order)."""
        h = self.header
        ncomp = dict(h.blocks()).get(name)
        if ncomp is None:
            raise NekFormatError(f"{self.paths[0]}: no field {name!r} (file holds "
                                 f"{h.rdcode or 'nothing'})")
        tail = ((ncomp,) if ncomp > 1 else ()) + (h.lz, h.ly, h.lx)
        n = self.nelgt if elements is None else len(elements)
        out = np.empty((n, *tail), dtype=dtype)
        if elements is not None:
            pos = np.full(self.nelgt, -1, np.int64)
            pos[np.asarray(elements)] = np.arange(n)
        for f, ids in zip(self.files, self._order, strict=True):
            view = f.field(name)
            if elements is None:
                out[ids] = view
            else:
                want = pos[ids]
                hit = want >= 0
                out[want[hit]] = view[hit]
        return out


def sibling_paths(path: Path, header: NekHeader) -> list[Path]:
    """The ``nfileo`` files of the dump that ``path`` belongs to, ordered by fid."""
    if header.nfileo == 1:
        return [path]
    name = path.name
    m = re.fullmatch(r"(?P<stem>.*?)(?P<fid>\d+)(?P<ext>\.f\d+)", name)
    if m is None or int(m["fid"]) != header.fid:
        raise NekFormatError(f"{path}: part {header.fid} of a {header.nfileo}-file dump, but "
                             "its name does not end in '<fid>.f<step>', so its siblings cannot "
                             "be found")
    width = len(m["fid"])
    parent = path.parent
    pm = re.fullmatch(r"A(\d+)", parent.name)
    out = []
    for k in range(header.nfileo):
        folder = parent.parent / f"A{k:0{len(pm[1])}d}" if pm else parent
        out.append(folder / f"{m['stem']}{k:0{width}d}{m['ext']}")
    missing = [p for p in out if not p.exists()]
    if missing:
        raise NekFormatError(f"{path}: part of a {header.nfileo}-file dump but {missing[0]} "
                             f"is missing ({len(missing)} file(s) missing)")
    return out


def read_dump(path: str | os.PathLike[str]) -> NekDump:
    """Open the dump that ``path`` belongs to (any of its files) and check its element map."""
    first = NekFile(path)
    paths = sibling_paths(Path(path), first.header)
    files = [first if p == Path(path) else NekFile(p) for p in paths]
    files.sort(key=lambda f: f.header.fid)
    h0 = files[0].header
    for f in files[1:]:
        h = f.header
        if (h.lx, h.ly, h.lz, h.nelgt, h.rdcode, h.wdsz) != (h0.lx, h0.ly, h0.lz, h0.nelgt,
                                                              h0.rdcode, h0.wdsz):
            raise NekFormatError(f"{f.path}: header disagrees with {files[0].path} "
                                 "(element size, element count, fields or word size)")
    ids = np.concatenate([f.element_ids for f in files])
    if ids.size != h0.nelgt:
        raise NekFormatError(f"{paths[0]}: the dump's files hold {ids.size} elements, the header "
                             f"says {h0.nelgt}")
    base = int(ids.min())
    if base not in (0, 1) or not np.array_equal(np.sort(ids), np.arange(base, base + ids.size)):
        raise NekFormatError(f"{paths[0]}: element map is not a permutation of 0..nelgt-1 or "
                             "1..nelgt")
    order = [f.element_ids - base for f in files]
    return NekDump(header=h0, paths=[f.path for f in files], files=files, _order=order)


def series_from_metadata(path: str | os.PathLike[str]) -> list[Path]:
    """The first file of each dump named by a ``.nek5000`` metadata file."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise NekFormatError(f"cannot read {path}: {exc.strerror}") from None
    meta: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            meta[key.strip().lower()] = value.strip()
    try:
        template = meta["filetemplate"]
        first = int(meta.get("firsttimestep", "1"))
        num = int(meta["numtimesteps"])
    except (KeyError, ValueError):
        raise NekFormatError(f"{path}: a .nek5000 file needs 'filetemplate:' and "
                             "'numtimesteps:' (and optionally 'firsttimestep:')") from None
    nspec = len(re.findall(r"%0?\d*d", template))
    if nspec not in (1, 2, 3):
        raise NekFormatError(f"{path}: filetemplate {template!r} needs 1 to 3 %d fields")
    out = []
    for step in range(first, first + num):
        args = (0,) * (nspec - 1) + (step,)
        out.append(path.parent / (template % args))
    missing = [p for p in out if not p.exists()]
    if missing:
        raise NekFormatError(f"{path}: names {len(out)} steps but {missing[0]} is missing")
    return out


# -- writing ------------------------------------------------------------------------------

def fortran_e(value: float, width: int = 20, digits: int = 13) -> str:
    """Format like Fortran ``Ew.d`` (``0.3141592653590E+01``)."""
    if value == 0 or not np.isfinite(value):
        body = "0." + "0" * digits + "E+00"
    else:
        mant, exp = f"{abs(value):.{digits - 1}e}".split("e")
        digs = mant.replace(".", "")
        body = f"0.{digs}E{int(exp) + 1:+03d}"
    return (("-" if value < 0 else "") + body).rjust(width)


def format_header(*, wdsz: int, lx: int, ly: int, lz: int, nelo: int, nelgt: int, time: float,
                  istep: int, fid: int, nfileo: int, rdcode: str) -> bytes:
    """The 132-byte header exactly as Nek5000's ``mfo_write_hdr`` writes it."""
    text = (f"#std {wdsz:1d} {lx:2d} {ly:2d} {lz:2d} {nelo:10d} {nelgt:10d} "
            f"{fortran_e(time)} {istep:9d} {fid:6d} {nfileo:6d} {rdcode:<10s}")
    return text.ljust(HEADER_BYTES)[:HEADER_BYTES].encode("ascii")


def write_field(
    path: str | os.PathLike[str],
    *,
    coords: np.ndarray | None = None,
    velocity: np.ndarray | None = None,
    pressure: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
    scalars: Sequence[np.ndarray] = (),
    time: float = 0.0,
    istep: int = 0,
    element_ids: np.ndarray | None = None,
    nelgt: int | None = None,
    fid: int = 0,
    nfileo: int = 1,
    wdsz: int = 4,
    byteorder: str = "<",
    one_based: bool = True,
    minmax: bool = True,
) -> Path:
    """Write one Nek5000 field file (atomically).

    Vectors are ``(nel, ndim, lz, ly, lx)``, scalars ``(nel, lz, ly, lx)``, element
    ``k`` of the arrays being global element ``element_ids[k]`` (0-based; default
    ``arange(nel)``), stored 1-based unless ``one_based`` is False. ``minmax``
    appends the 3D per-element min/max block.
    """
    given = [a for a in (coords, velocity, pressure, temperature, *scalars) if a is not None]
    if not given:
        raise ValueError("nothing to write")
    vec = next((a for a in (coords, velocity) if a is not None), None)
    if vec is not None:
        nel, ndim, lz, ly, lx = np.shape(vec)
    else:
        nel, lz, ly, lx = np.shape(given[0])
        ndim = 3 if lz > 1 else 2
    ids = np.arange(nel) if element_ids is None else np.asarray(element_ids)
    code = "".join(c for c, a in zip("XUPT", (coords, velocity, pressure, temperature),
                                     strict=True) if a is not None)
    if scalars:
        code += f"S{len(scalars):02d}"
    raw = format_header(wdsz=wdsz, lx=lx, ly=ly, lz=lz, nelo=nel, nelgt=nelgt or nel, time=time,
                        istep=istep, fid=fid, nfileo=nfileo, rdcode=code)
    fdt = np.dtype(f"{byteorder}f{wdsz}")
    blocks = [a for a in (coords, velocity, pressure, temperature, *scalars) if a is not None]
    with atomic_path(path, suffix=".tmp") as tmp, open(tmp, "wb") as fh:
        fh.write(raw)
        fh.write(np.array([ENDIAN_TAG], dtype=f"{byteorder}f4").tobytes())
        fh.write((ids + int(one_based)).astype(f"{byteorder}i4").tobytes())
        for a in blocks:
            fh.write(np.ascontiguousarray(a, dtype=fdt).tobytes())
        if ndim == 3 and minmax:
            for a in blocks:
                b = np.asarray(a).reshape(nel, -1, lx * ly * lz)
                mm = np.stack([b.min(axis=2), b.max(axis=2)], axis=2)  # (nel, ncomp, 2)
                fh.write(mm.astype(f"{byteorder}f4").tobytes())
    return Path(path)


def write_metadata(path: str | os.PathLike[str], template: str, first: int, num: int) -> Path:
    """Write a ``.nek5000`` metadata file naming ``num`` steps from ``first``."""
    from uavflow.io import atomic_write_text

    atomic_write_text(path, f"filetemplate: {template}\nfirsttimestep: {first}\n"
                            f"numtimesteps: {num}\ntype: binary\n")
    return Path(path)
