"""``uavflow ingest --volume``: a 3D Nek5000 field onto a regular 3D grid, as a volume record."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from tests.cli_helpers import run_cli
from tests.test_ingest import SEM_TOL
from tests.test_nek5000 import analytic_velocity, box_mesh, nek_data
from uavflow.errors import FlowValidationError
from uavflow.flow.dataset import boxes_mask, is_volume, open_flow, open_flow3d, validate_flow
from uavflow.flow.ingest import GridSpec, IngestError, boxes_from_mask, ingest, pipeline
from uavflow.flow.ingest.gll import gll_points
from uavflow.flow.nek5000 import read_dump, write_field

# Float32 output of values of order 1 (and float32 node coordinates in the real files).
ROUNDING = 2e-6
REAL_BOX = (0.1, 2.0, 0.1, 1.0, 0.1, 1.0)  # the extent of the real 3D io_test case


def lagrange_product(r: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """``L[..., i]`` at ``r`` by the product formula (independent of the ingest code's
    Legendre-based evaluation)."""
    r = np.asarray(r, np.float64)[..., None]
    out = np.ones(r.shape[:-1] + (nodes.size,))
    for i, xi in enumerate(nodes):
        for m, xm in enumerate(nodes):
            if m != i:
                out[..., i] *= (r[..., 0] - xm) / (xi - xm)
    return out


def spectral_at(path: Path, pts: np.ndarray) -> np.ndarray:
    """(u, v, w) of the dump at ``path`` at points ``(P, 3)``, evaluated directly: each
    element of the real io_test mesh is an axis-aligned box with GLL nodes (checked), so
    the reference coordinates follow from its corners."""
    d = read_dump(path)
    X, U = d.field("X"), d.field("U")
    n = X.shape[-1]
    nodes = gll_points(n)
    lo, hi = X.min(axis=(2, 3, 4)), X.max(axis=(2, 3, 4))
    g = (nodes + 1) / 2
    assert np.abs(X[:, 0] - (lo[:, 0, None, None, None] + (hi - lo)[:, 0, None, None, None]
                             * g)).max() < 1e-6
    inside = ((pts[:, None] >= lo[None] - 1e-6) & (pts[:, None] <= hi[None] + 1e-6)).all(-1)
    e = np.argmax(inside, axis=1)
    assert inside[np.arange(len(pts)), e].all()
    ref = 2 * (pts - lo[e]) / (hi[e] - lo[e]) - 1  # (P, 3): r along x, s along y, t along z
    la, lb, lc = (lagrange_product(ref[:, a], nodes) for a in range(3))
    # U is (nel, 3, lz, ly, lx): x is the fast node index.
    return np.einsum("pckji,pi,pj,pk->pc", U[e], la, lb, lc)


def sample_nodes(flow, count: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    k, j, i = (rng.integers(0, a.size, count) for a in (flow.z, flow.y, flow.x))
    return k, j, i, np.stack([flow.x[i], flow.y[j], flow.z[k]], axis=1)


# -- the real 3D files --------------------------------------------------------------------


@pytest.mark.parametrize("name", ["m12io_test0.f00001", "m22io_test1.f00001"])
def test_regridded_volume_equals_spectral_interpolation(tmp_path, name):
    path = nek_data() / name
    grid = GridSpec(bounds=REAL_BOX, nx=41, ny=23, nz=17)
    flow = open_flow3d(ingest([path], tmp_path / "v.nc", volume=True, grid=grid,
                              progress=False))
    assert (flow.nt, flow.z.size, flow.y.size, flow.x.size) == (1, 17, 23, 41)
    assert flow.solid.sum() == 0 and flow.obstacles.shape == (0, 6)
    k, j, i, pts = sample_nodes(flow, 400)
    want = spectral_at(path, pts)
    for c, comp in enumerate((flow.u, flow.v, flow.w)):
        got = comp[0, k, j, i]
        assert np.abs(got - want[:, c]).max() < ROUNDING, "uvw"[c]
    # Not a trivial field: it varies by order 1 over the box.
    assert np.ptp(flow.u) > 1 and np.ptp(flow.w) > 0.5


def test_plane_of_the_volume_equals_the_slice(tmp_path):
    path = nek_data() / "m12io_test0.f00001"
    # dz = 0.05 puts a grid plane at z = 0.55 (index 9), inside the elements.
    vol = open_flow3d(ingest([path], tmp_path / "v.nc", volume=True, progress=False,
                             grid=GridSpec(bounds=REAL_BOX, nx=39, ny=19, nz=19)))
    k = int(np.argmin(np.abs(vol.z - 0.55)))
    assert vol.z[k] == pytest.approx(0.55, abs=1e-12)
    sl = open_flow(ingest([path], tmp_path / "s.nc", z0=0.55, progress=False,
                          grid=GridSpec(bounds=REAL_BOX[:4], nx=39, ny=19)))
    np.testing.assert_array_equal(sl.x, vol.x)
    np.testing.assert_array_equal(sl.y, vol.y)
    np.testing.assert_allclose(vol.u[0, k], sl.u[0], rtol=0, atol=ROUNDING)
    np.testing.assert_allclose(vol.v[0, k], sl.v[0], rtol=0, atol=ROUNDING)


def test_record_round_trips_and_scales(tmp_path):
    root = nek_data()
    grid = GridSpec(nx=24, ny=12, nz=12)
    out = ingest([root / "m22io_test0.f00001"], tmp_path / "v.nc", volume=True, grid=grid,
                 length_scale=0.5, velocity_scale=2.0, title="io test", reynolds_number=10,
                 progress=False)
    assert is_volume(out)
    with xr.open_dataset(out, engine="netcdf4") as ds:
        assert not validate_flow(ds)
        assert ds["u"].dims == ("time", "z", "y", "x") and ds["solid"].dims == ("z", "y", "x")
        assert all(ds[c].dtype == np.float32 for c in "uvw")
        assert ds["u"].encoding["chunksizes"] == (1, *ds["u"].shape[1:])
        assert list(ds["bound"].values) == ["xmin", "xmax", "ymin", "ymax", "zmin", "zmax"]
    flow = open_flow3d(out)
    assert flow.bounds == pytest.approx((0.2, 4, 0.2, 2, 0.2, 2), abs=1e-6)  # lengths / 0.5
    assert flow.time == pytest.approx([np.pi * 2.0 / 0.5], abs=1e-4)  # times * U / L
    assert flow.attrs["length_scale"] == 0.5 and flow.attrs["velocity_scale"] == 2.0
    assert flow.attrs["title"] == "io test" and flow.attrs["reynolds_number"] == 10
    prov = json.loads(flow.attrs["provenance"])
    assert prov["volume"] and len(prov["inputs"]) == 2  # both files of the two-file dump
    # Velocities are divided by the velocity scale.
    raw = open_flow3d(ingest([root / "m22io_test0.f00001"], tmp_path / "raw.nc", volume=True,
                             grid=grid, length_scale=0.5, progress=False))
    np.testing.assert_allclose(flow.w, raw.w / 2, atol=1e-7)
    with pytest.raises(FlowValidationError, match="3D"):
        open_flow(out)
    # Default grid: about the mesh's node spacing (6 GLL nodes per 0.3).
    step = open_flow3d(ingest([root / "m12io_test0.f00001"], tmp_path / "d.nc", volume=True,
                              progress=False)).summary()["grid"]
    assert [step[k] for k in ("dx", "dy", "dz")] == pytest.approx([0.3 / 5] * 3, rel=0.2)


def test_weights_computed_once_for_a_series(tmp_path, monkeypatch):
    d = read_dump(nek_data() / "m12io_test0.f00001")
    coords, vel = d.field("X"), d.field("U")
    paths = [write_field(tmp_path / f"s0.f{k + 1:05d}", coords=coords if k == 0 else None,
                         velocity=(k + 1) * vel, time=0.5 * k) for k in range(3)]
    calls = []
    real = pipeline.volume_interpolator
    monkeypatch.setattr(pipeline, "volume_interpolator",
                        lambda *a, **kw: calls.append(1) or real(*a, **kw))
    flow = open_flow3d(ingest(paths, tmp_path / "v.nc", volume=True, progress=False,
                              grid=GridSpec(dx=0.1)))
    assert len(calls) == 1 and flow.time.tolist() == [0.0, 0.5, 1.0]
    step = flow.summary()["grid"]
    assert [step[k] for k in ("dx", "dy", "dz")] == pytest.approx([0.1] * 3)  # dy = dz = dx
    np.testing.assert_allclose(flow.u[2], 3 * flow.u[0], rtol=1e-6, atol=1e-6)


# -- obstacles: holes in a (synthetic) curved mesh ----------------------------------------


def test_analytic_field_on_a_curved_mesh(tmp_path):
    coords = box_mesh(5, 3, 8, xr=(0, 2 * np.pi), yr=(0, np.pi), ez=3, zr=(-0.5, 1.0),
                      warp=0.1, stretch=1.3)
    src = [write_field(tmp_path / "c0.f00001", coords=coords, velocity=analytic_velocity(coords),
                       time=0.0)]
    flow = open_flow3d(ingest(src, tmp_path / "v.nc", volume=True, progress=False,
                              grid=GridSpec(bounds=(0.2, 6.0, 0.2, 3.0, -0.5, 1.0), nx=30,
                                            ny=15, nz=8)))
    assert flow.solid.sum() == 0
    Z, Y, X = np.meshgrid(flow.z, flow.y, flow.x, indexing="ij")
    exact = analytic_velocity(np.stack([X, Y, Z])[None])[0]
    for c, comp in enumerate((flow.u, flow.v, flow.w)):
        assert np.abs(comp[0] - exact[c]).max() < SEM_TOL, "uvw"[c]


def test_holes_become_boxes(tmp_path):
    # Two buildings on the ground across the span of the mesh.
    coords = box_mesh(10, 5, 5, xr=(0, 5), yr=(0, 2.5), ez=2, zr=(-0.5, 0.5),
                      holes={(2, 0), (2, 1), (6, 0)})
    src = [write_field(tmp_path / "b0.f00001", coords=coords,
                       velocity=analytic_velocity(coords), time=0.0)]
    flow = open_flow3d(ingest(src, tmp_path / "v.nc", volume=True, progress=False,
                              grid=GridSpec(bounds=(0, 5, 0, 2.5, -0.5, 0.5), dx=0.1)))
    # Grid nodes on the walls (x = 1, 1.5, y = 1, ...) lie on the mesh, so fluid; each box
    # reaches half a cell past its outer solid nodes.
    np.testing.assert_allclose(flow.obstacles, [[1.05, 1.45, 0, 0.95, -0.5, 0.5],
                                                [3.05, 3.45, 0, 0.45, -0.5, 0.5]], atol=1e-9)
    fluid = flow.solid == 0
    for comp in (flow.u, flow.v, flow.w):
        assert (comp[0][~fluid] == 0).all() and np.isfinite(comp).all()
    # Given boxes replace the detected ones; a hole no box covers is refused.
    given = [[0.95, 1.55, 0, 1.05, -0.5, 0.5], [2.95, 3.55, 0, 0.55, -0.5, 0.5]]
    flow = open_flow3d(ingest(src, tmp_path / "g.nc", volume=True, progress=False,
                              obstacles=given, grid=GridSpec(dx=0.125)))
    np.testing.assert_array_equal(flow.obstacles, given)
    with pytest.raises(IngestError, match="inside no --obstacle"):
        ingest(src, tmp_path / "h.nc", volume=True, progress=False, obstacles=given[:1],
               grid=GridSpec(dx=0.125))
    assert not (tmp_path / "h.nc").exists()


def test_boxes_from_mask_covers_exactly():
    x, y, z = np.arange(10.0), np.arange(6.0), np.arange(5.0)
    solid = np.zeros((5, 6, 10), bool)
    solid[1:4, 0:3, 2:4] = True  # a building
    solid[0:5, 0:1, 6:9] = True  # a low wall across the span ...
    solid[2:3, 1:2, 7:8] = True  # ... with a step on it
    boxes = boxes_from_mask(x, y, z, solid)
    assert len(boxes) == 3
    np.testing.assert_allclose(boxes[0], [1.5, 3.5, 0, 2.5, 0.5, 3.5])
    np.testing.assert_array_equal(boxes_mask(x, y, z, boxes), solid)
    assert len(boxes_from_mask(x, y, z, np.zeros_like(solid))) == 0


# -- errors: one line, exit 2, nothing written ----------------------------------------------


def test_2d_input_with_volume_through_the_console_script(tmp_path):
    exe = Path(sys.executable).parent / "uavflow"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-c",
                                           "from uavflow.cli import main; main()"]
    out = tmp_path / "out" / "v.nc"
    r = subprocess.run([*cmd, "ingest", str(nek_data() / "mixlay0.f00001"), "-o", str(out),
                        "--volume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("error: --volume needs 3D input") and "2D field" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_refusals_one_line_and_nothing_written(tmp_path, monkeypatch, capsys):
    real3d = str(nek_data() / "m12io_test0.f00001")
    csv = tmp_path / "s.csv"
    csv.write_text("x,y,u,v\n0,0,1,0\n1,0,1,0\n0,1,1,0\n")
    cases = [
        ([real3d, "--volume", "--z0", "0.5"], "--z0 cuts a plane and --volume keeps"),
        ([real3d, "--volume", "--bounds", "0,1,0,1"], "--bounds with --volume takes 6"),
        ([real3d, "--volume", "--obstacle", "0,1,0,1"], "--obstacle with --volume takes 6"),
        ([real3d, "--nz", "5"], "--nz and --dz set a 3D grid"),
        ([real3d, "--volume", "--bounds", "5,6,5,6,5,6"], "outside the input data"),
        ([str(csv), "--volume"], "--volume reads 3D Nek5000 field files; csv input"),
    ]
    for args, message in cases:
        out = tmp_path / "out" / "v.nc"
        code, _, err = run_cli(monkeypatch, capsys, "ingest", *args, "-o", str(out),
                               "--no-progress")
        assert code == 2 and err.startswith("error:") and message in err, (args, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
        assert not (tmp_path / "out").exists(), args
    code, out, err = run_cli(monkeypatch, capsys, "ingest", real3d, "-o",
                             str(tmp_path / "ok.nc"), "--volume", "--nx", "20", "--ny", "10",
                             "--nz", "9", "--no-progress")
    assert code == 0, err
    assert "1 frame(s) on 20 x 10 x 9, 0 obstacle(s)" in out
