"""The Nek5000 field-file reader and writer: headers, round trips, dumps, errors, real files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from uavflow.flow.ingest.gll import gll_points, lagrange
from uavflow.flow.nek5000 import (
    HEADER_BYTES,
    NekFile,
    NekFormatError,
    format_header,
    fortran_e,
    parse_header,
    read_dump,
    series_from_metadata,
    write_field,
    write_metadata,
)

# -- shared fixtures (test_ingest imports these) ------------------------------------------


def nek_data() -> Path:
    """The folder of real Nek5000/Neko files; fails in CI, skips elsewhere, when absent."""
    default = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "nek5000"
    root = Path(os.environ.get("UAVFLOW_NEK_DATA", default)).resolve()
    if not (root / "mixlay0.f00001").is_file():
        msg = (f"real Nek5000 files not found in {root} (set UAVFLOW_NEK_DATA to the folder "
               "holding mixlay0.f00001)")
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return root


def box_mesh(ex: int, ey: int, n: int, xr=(0.0, 1.0), yr=(0.0, 1.0), ez: int = 0,
             zr=(0.0, 1.0), warp: float = 0.0, stretch: float = 1.0,
             holes=()) -> np.ndarray:
    """Coordinates ``(nel, ndim, lz, ly, lx)`` of a box of ex x ey (x ez) elements with
    GLL nodes; ``warp`` bends it (smoothly, conforming), ``stretch`` > 1 clusters nodes
    towards y = yr[0]; element cells (i, j) listed in ``holes`` are left out."""
    g = (gll_points(n) + 1) / 2
    out = []
    for k in range(max(ez, 1)):
        for j in range(ey):
            for i in range(ex):
                if (i, j) in holes:
                    continue
                a, b = (i + g) / ex, (j + g) / ey
                c = (k + g) / ez if ez else np.zeros(1)
                C, B, A = np.meshgrid(c, b, a, indexing="ij")
                Bs = B ** stretch
                X = xr[0] + (xr[1] - xr[0]) * A + warp * np.sin(np.pi * Bs) * np.sin(2 * np.pi * A)
                Y = yr[0] + (yr[1] - yr[0]) * Bs + warp * np.sin(2 * np.pi * A) * np.sin(np.pi * Bs)
                comps = [X, Y]
                if ez:
                    comps.append(zr[0] + (zr[1] - zr[0]) * C)
                out.append(np.stack(comps))
    return np.array(out)


def analytic_velocity(coords: np.ndarray, t: float = 0.0) -> np.ndarray:
    """u = sin(x) cos(y) (1 + z^2/2) + t, v = cos(x) sin(y) - t (w = x*z in 3D)."""
    x, y = coords[:, 0], coords[:, 1]
    z = coords[:, 2] if coords.shape[1] == 3 else 0.0
    u = np.sin(x) * np.cos(y) * (1 + 0.5 * z ** 2) + t
    v = np.cos(x) * np.sin(y) - t
    comps = [u, v] + ([x * z] if coords.shape[1] == 3 else [])
    return np.stack(comps, axis=1)


# -- headers -------------------------------------------------------------------------------


def test_fortran_e_matches_nek5000():
    assert fortran_e(np.pi) == " 0.3141592653590E+01"
    assert fortran_e(148.752677327) == " 0.1487526773270E+03"
    assert fortran_e(-1e-3) == "-0.1000000000000E-02"
    assert fortran_e(0.0) == " 0.0000000000000E+00"


def test_header_round_trip_and_layout():
    raw = format_header(wdsz=4, lx=6, ly=6, lz=6, nelo=36, nelgt=36, time=np.pi, istep=7, fid=0,
                        nfileo=1, rdcode="XUPTS02")
    assert len(raw) == HEADER_BYTES
    # Byte-for-byte the layout of a real Nek5000 file (m12io_test0.f00001, up to istep).
    assert raw.startswith(b"#std 4  6  6  6         36         36  0.3141592653590E+01")
    h = parse_header(raw)
    assert (h.wdsz, h.lx, h.lz, h.nelo, h.nelgt, h.istep, h.fid, h.nfileo) == (4, 6, 6, 36, 36,
                                                                               7, 0, 1)
    assert h.time == pytest.approx(np.pi, rel=1e-12)
    assert (h.has_x, h.has_u, h.has_p, h.has_t, h.nscalars, h.ndim) == (True, True, True, True,
                                                                       2, 3)
    assert h.blocks() == [("X", 3), ("U", 3), ("P", 1), ("T", 1), ("S01", 1), ("S02", 1)]


@pytest.mark.parametrize("text, time, nfileo, code", [
    ("#std 4  8  8  1 1600 1600  .314E+01 10 0 1 XUP", 3.14, 1, "XUP"),  # no leading zero
    ("#std 4  8  8  1 1600 1600 0.1D+01 10 0 12XUPTS01", 1.0, 12, "XUPTS01"),  # D, run together
    ("#std 8 8 8 1 1600 1600 -.5E-02 10 3 4 UP 1.0 F", -0.005, 4, "UP"),
])
def test_header_quirks(text, time, nfileo, code):
    h = parse_header(text.ljust(HEADER_BYTES).encode())
    assert h.time == pytest.approx(time)
    assert h.nfileo == nfileo and h.rdcode == code


def test_header_rejections():
    with pytest.raises(NekFormatError, match="does not start with '#std'"):
        parse_header(b"#xyz 4 8 8 1".ljust(HEADER_BYTES))
    with pytest.raises(NekFormatError, match="legacy pre-2008"):
        parse_header(b"  1600  8  8  1  0.1487E+03  1000  XUPT".ljust(HEADER_BYTES))
    with pytest.raises(NekFormatError, match="word size"):
        parse_header(b"#std 6 8 8 1 16 16 0.0 0 0 1 XU".ljust(HEADER_BYTES))
    with pytest.raises(NekFormatError, match="inconsistent header"):
        parse_header(b"#std 4 8 8 1 16 8 0.0 0 0 1 XU".ljust(HEADER_BYTES))


# -- round trips ---------------------------------------------------------------------------


def _fields(ndim: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    coords = box_mesh(3, 2, 5, ez=2 if ndim == 3 else 0)
    nel = coords.shape[0]
    vel = analytic_velocity(coords)
    shape = coords.shape[2:]
    p = rng.normal(size=(nel, *shape))
    t = rng.normal(size=(nel, *shape))
    s = [rng.normal(size=(nel, *shape)) for _ in range(2)]
    return coords, vel, p, t, s


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("byteorder", ["<", ">"])
@pytest.mark.parametrize("wdsz", [4, 8])
@pytest.mark.parametrize("one_based", [True, False])
def test_round_trip(tmp_path, ndim, byteorder, wdsz, one_based):
    coords, vel, p, t, s = _fields(ndim)
    nel = coords.shape[0]
    perm = np.random.default_rng(1).permutation(nel)  # file order != global order
    path = write_field(tmp_path / "case0.f00001", coords=coords[perm], velocity=vel[perm],
                       pressure=p[perm], temperature=t[perm], scalars=[a[perm] for a in s],
                       time=1.25, istep=40, element_ids=perm, wdsz=wdsz, byteorder=byteorder,
                       one_based=one_based)
    f = NekFile(path)
    assert f.byteorder == byteorder and f.header.wdsz == wdsz
    assert f.element_ids.min() == int(one_based)
    assert isinstance(f.field("U"), np.memmap)
    d = read_dump(path)
    assert d.time == 1.25 and d.header.istep == 40 and d.header.ndim == ndim
    rtol = 1e-6 if wdsz == 4 else 1e-15
    for name, want in [("X", coords), ("U", vel), ("P", p), ("T", t), ("S01", s[0]),
                       ("S02", s[1])]:
        np.testing.assert_allclose(d.field(name), want, rtol=rtol, atol=rtol)
    sub = np.array([4, 0, 2])
    np.testing.assert_allclose(d.field("U", elements=sub), vel[sub], rtol=rtol, atol=rtol)


def test_3d_without_minmax_block(tmp_path):
    coords, vel, *_ = _fields(3)
    a = write_field(tmp_path / "a0.f00001", coords=coords, velocity=vel)
    b = write_field(tmp_path / "b0.f00001", coords=coords, velocity=vel, minmax=False)
    nel, nxyz = coords.shape[0], coords[0, 0].size
    assert a.stat().st_size - b.stat().st_size == 2 * 6 * nel * 4
    assert b.stat().st_size == HEADER_BYTES + 4 + 4 * nel + 6 * nel * nxyz * 4
    np.testing.assert_array_equal(read_dump(a).field("U"), read_dump(b).field("U"))


def _write_parts(folder: Path, coords, vel, nparts: int, step: int = 1, dirs: bool = False,
                 time: float = 0.0, one_based: bool = True) -> list[Path]:
    nel = coords.shape[0]
    perm = np.random.default_rng(step).permutation(nel)
    paths = []
    for fid, ids in enumerate(np.array_split(perm, nparts)):
        where = folder / f"A{fid:02d}" if dirs else folder
        paths.append(write_field(where / f"case{fid}.f{step:05d}", coords=coords[ids],
                                 velocity=vel[ids], element_ids=ids, nelgt=nel, fid=fid,
                                 nfileo=nparts, time=time, one_based=one_based))
    return paths


@pytest.mark.parametrize("dirs", [False, True])
@pytest.mark.parametrize("one_based", [True, False])
def test_multi_file_dump_reassembled(tmp_path, dirs, one_based):
    coords, vel, *_ = _fields(3)
    paths = _write_parts(tmp_path, coords, vel, 3, dirs=dirs, one_based=one_based)
    for p in paths:  # any part opens the whole dump
        d = read_dump(p)
        assert d.paths == paths
        np.testing.assert_allclose(d.field("X"), coords, rtol=1e-6)
        np.testing.assert_allclose(d.field("U"), vel, rtol=1e-6, atol=1e-7)


def test_multi_file_dump_missing_part(tmp_path):
    coords, vel, *_ = _fields(2)
    paths = _write_parts(tmp_path, coords, vel, 2)
    paths[1].unlink()
    with pytest.raises(NekFormatError, match="missing"):
        read_dump(paths[0])


def test_metadata_file_names_the_series(tmp_path):
    coords, vel, *_ = _fields(2)
    for step in (3, 4, 5):
        _write_parts(tmp_path, coords, vel, 2, step=step)
    meta = write_metadata(tmp_path / "case.nek5000", "case%01d.f%05d", 3, 3)
    assert series_from_metadata(meta) == [tmp_path / f"case0.f{s:05d}" for s in (3, 4, 5)]
    bad = write_metadata(tmp_path / "bad.nek5000", "case%01d.f%05d", 3, 4)
    with pytest.raises(NekFormatError, match="missing"):
        series_from_metadata(bad)
    sub = tmp_path / "dirs"
    for step in (1, 2):
        _write_parts(sub, coords, vel, 2, step=step, dirs=True)
    meta = write_metadata(sub / "case.nek5000", "A%02d/case%01d.f%05d", 1, 2)
    series = series_from_metadata(meta)
    assert series == [sub / "A00" / f"case0.f{s:05d}" for s in (1, 2)]
    assert read_dump(series[1]).paths == [sub / "A00/case0.f00002", sub / "A01/case1.f00002"]


def test_missing_real_data_fails_in_ci_and_skips_elsewhere(monkeypatch, tmp_path):
    monkeypatch.setenv("UAVFLOW_NEK_DATA", str(tmp_path / "nowhere"))
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="real Nek5000 files not found"):
        nek_data()
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match="set UAVFLOW_NEK_DATA"):
        nek_data()


# -- broken files ------------------------------------------------------------------------


def _good(tmp_path) -> Path:
    coords, vel, *_ = _fields(2)
    return write_field(tmp_path / "good0.f00001", coords=coords, velocity=vel)


def test_truncated_file(tmp_path):
    good = _good(tmp_path)
    data = good.read_bytes()
    for cut in (60, HEADER_BYTES + 2, len(data) - 5):
        bad = tmp_path / "bad0.f00001"
        bad.write_bytes(data[:cut])
        with pytest.raises(NekFormatError, match="truncated"):
            NekFile(bad)


def test_unknown_endianness_tag(tmp_path):
    data = bytearray(_good(tmp_path).read_bytes())
    data[HEADER_BYTES:HEADER_BYTES + 4] = np.array([1.5], "<f4").tobytes()
    bad = tmp_path / "bad0.f00001"
    bad.write_bytes(bytes(data))
    with pytest.raises(NekFormatError, match="unknown endianness tag"):
        NekFile(bad)


def test_element_map_not_a_permutation(tmp_path):
    coords, vel, *_ = _fields(2)
    ids = np.arange(coords.shape[0])
    ids[1] = 0
    path = write_field(tmp_path / "dup0.f00001", coords=coords, velocity=vel, element_ids=ids)
    with pytest.raises(NekFormatError, match="not a permutation"):
        read_dump(path)


# -- real files ----------------------------------------------------------------------------


def test_real_mixing_layer_2d():
    d = read_dump(nek_data() / "mixlay0.f00001")
    h = d.header
    assert (h.lx, h.ly, h.lz, h.nelgt, h.istep, h.rdcode) == (8, 8, 1, 1600, 1000, "XUPTS02")
    assert h.time == pytest.approx(148.75, abs=0.01) and d.files[0].byteorder == "<"
    u = d.field("U")[:, 0]
    assert -0.47 < u.min() < -0.45 and 1.54 < u.max() < 1.56
    x = d.field("X")
    # The nodes of every element are the GLL points of its (straight) edges.
    e = x[0, 0, 0, 0]
    g = (gll_points(8) + 1) / 2
    np.testing.assert_allclose((e - e[0]) / (e[-1] - e[0]), g, atol=1e-6)


def test_real_two_file_dump_is_the_36_element_field():
    root = nek_data()
    one, two = read_dump(root / "m12io_test0.f00001"), read_dump(root / "m22io_test1.f00001")
    assert [p.name for p in two.paths] == ["m22io_test0.f00001", "m22io_test1.f00001"]
    assert one.nelgt == two.nelgt == 36 and one.time == two.time
    assert {f.header.nelo for f in two.files} == {18}
    x1, x2 = one.field("X"), two.field("X")
    # Element e spans the same box in both files (lx = 6 and 10, the same mesh).
    for k in range(3):
        np.testing.assert_allclose(x1[:, k].min(axis=(1, 2, 3)), x2[:, k].min(axis=(1, 2, 3)),
                                   atol=1e-6)
        np.testing.assert_allclose(x1[:, k].max(axis=(1, 2, 3)), x2[:, k].max(axis=(1, 2, 3)),
                                   atol=1e-6)
    # And the velocity agrees where the node sets coincide (element corners).
    u1, u2 = one.field("U"), two.field("U")
    np.testing.assert_allclose(u1[:, :, ::5, ::5, ::5], u2[:, :, ::9, ::9, ::9], atol=2e-3)


def test_lagrange_reproduces_polynomials():
    r = np.linspace(-1, 1, 11)
    lag, dlag = lagrange(r, 7, deriv=True)
    nodes = gll_points(7)
    np.testing.assert_allclose(lag @ nodes ** 6, r ** 6, atol=1e-13)
    np.testing.assert_allclose(dlag @ nodes ** 6, 6 * r ** 5, atol=1e-12)
