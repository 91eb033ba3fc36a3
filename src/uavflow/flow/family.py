"""Procedural city families: many building layouts, their records, and their manifest.

A *family* is a set of seeded, random 2D layouts of 2 to 4 wall-mounted buildings, each
simulated by the ``urban`` channel (:func:`~uavflow.flow.generate.simulate_channel`) into a
train and a held-out record, so that a policy can train on some cities and be judged on
cities it has never seen. :class:`FamilySpec` says how to draw the layouts (seed, counts,
ranges, split sizes) and how to simulate them (resolution, spin-up, frames);
:func:`sample_layouts` draws them (layout ``i`` from its own stream of ``seed``, so the
same seed gives the same layouts for any worker count, and a larger count only appends);
:func:`generate_family` simulates them in parallel and writes the manifest
(``family.json``); :func:`load_family` reads it back, checking every record against the
content digest the manifest froze.

Every layout carries a split (``train``, ``val`` or ``test``); the paper's own two
buildings (:data:`~uavflow.flow.generate.PAPER_BUILDINGS`, with the env's default start
and target areas) are always one more ``test`` layout, ``paper``. Each layout also carries
its start and target areas (x range, y range): the start area before the first building,
the target area after the last one, both clear of every building by ``area_margin``.

The API that consumers of a family (the envs, training, evaluation) rely on, kept stable::

    family = load_family("family.json")      # -> Family; every record checked, else one line
    family.layouts                           # list[Layout], sampled ones in split order, paper last
    family.split("train")                    # the layouts of "train", "val" or "test"
    family.layout("L003")                    # one layout by id
    family.spec, family.grid                 # the FamilySpec; the records' shared grid
    lay.id, lay.split                        # "L003", "train"
    lay.rectangles                           # ((xmin, xmax, ymin=0, ymax), ...) in h, sorted by x
    lay.start_area, lay.target_area          # ((x0, x1), (y0, y1)) in h
    lay.reynolds, lay.inflow_exponent        # the layout's flow parameters
    lay.records["train"], lay.records["heldout"]  # absolute Paths of its two records
    lay.open("heldout")                      # that record as a FlowField

A manifest's records are checked by their file sha256 or, where that differs (the same
flow rewritten), by their content digest (:mod:`uavflow.flow.identity`); a layout whose
geometry breaks the rules, or differs from what its records were simulated with, is refused.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import numpy as np

from uavflow.errors import ConfigError, UavflowError
from uavflow.flow.builtin import _locked, cache_dir, config_key
from uavflow.flow.generate import GENERATOR_VERSION, PAPER_BUILDINGS, ChannelFlowConfig

if TYPE_CHECKING:
    from uavflow.flow.dataset import FlowField

SCHEMA = "uavflow-family"
SCHEMA_VERSION = 1
MANIFEST_NAME = "family.json"
SPLITS = ("train", "val", "test")
RECORDS = ("train", "heldout")
PAPER_LAYOUT_ID = "paper"

Rect = tuple[float, float, float, float]
AreaBounds = tuple[tuple[float, float], tuple[float, float]]

#: The env's default start and target areas (``uavflow.envs.config.EnvConfig``; the flow
#: layer cannot import it, tests/test_family.py checks that they agree).
PAPER_START_AREA: AreaBounds = ((-1.8, -1.0), (0.2, 1.0))
PAPER_TARGET_AREA: AreaBounds = ((2.2, 3.8), (0.2, 1.0))
_TOL = 1e-9


# -- the spec ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class FamilySpec:
    """How to draw a family's layouts and simulate them (lengths in h, times in h/U_inf).

    Layout ``i`` has ``buildings`` (min, max) buildings of width in ``width`` and height in
    ``height``, gaps in [``min_gap``, ``max_gap``], all inside ``x_span``; its Reynolds
    number and inflow shear exponent are drawn from ``reynolds`` / ``inflow_exponent``
    where given, else fixed at the built-in flow's values. ``splits`` (train, val, test)
    sums to ``count`` (None: an eighth each to val and test, rounded, the rest to train);
    the paper layout comes on top, in test. Each layout is simulated on ``domain``, kept on
    ``window``, for ``spinup`` and then ``train_frames`` + ``heldout_frames`` frames.
    """

    name: str = "urban-family"
    count: int = 32
    seed: int = 0
    splits: tuple[int, int, int] | None = None
    buildings: tuple[int, int] = (2, 4)
    width: tuple[float, float] = (0.3, 0.8)
    height: tuple[float, float] = (0.4, 1.5)
    min_gap: float = 0.3
    max_gap: float = 1.5
    x_span: tuple[float, float] = (-0.6, 2.6)
    reynolds: tuple[float, float] | None = None
    inflow_exponent: tuple[float, float] | None = None
    start_area: AreaBounds = PAPER_START_AREA
    target_area: AreaBounds = PAPER_TARGET_AREA
    area_margin: float = 0.3
    min_area: float = 0.2
    domain: tuple[float, float, float, float] = ChannelFlowConfig.domain
    window: tuple[float, float, float, float] = ChannelFlowConfig.window
    resolution: int = 40
    output_resolution: int = 40
    u_lattice: float = 0.05
    spinup: float = 20.0
    frame_dt: float = ChannelFlowConfig.frame_dt
    train_frames: int = 150
    heldout_frames: int = 100
    max_tries: int = 1000

    def __post_init__(self) -> None:
        def ordered(pair: tuple[float, float] | None, positive: bool = True) -> bool:
            return pair is None or (pair[0] <= pair[1] and (pair[0] > 0 or not positive))

        checks = [
            (bool(self.name) and "/" not in self.name, "name must be a non-empty file name"),
            (self.count >= 1, f"count must be >= 1 (got {self.count})"),
            (1 <= self.buildings[0] <= self.buildings[1],
             f"buildings must be (min, max) with 1 <= min <= max (got {self.buildings})"),
            (ordered(self.width) and ordered(self.height),
             "width and height must be ordered positive ranges"),
            (0 <= self.min_gap <= self.max_gap, "gaps must satisfy 0 <= min_gap <= max_gap"),
            (ordered(self.x_span, positive=False), "x_span must be ordered"),
            (ordered(self.reynolds) and ordered(self.inflow_exponent),
             "reynolds and inflow_exponent must be ordered positive ranges"),
            (self.area_margin >= 0 and self.min_area > 0,
             "area_margin must be >= 0 and min_area > 0"),
            (self.train_frames >= 1 and self.heldout_frames >= 1,
             "train_frames and heldout_frames must be >= 1"),
            (self.max_tries >= 1, "max_tries must be >= 1"),
            (self.splits is None or (len(self.splits) == 3 and min(self.splits) >= 0
                                     and sum(self.splits) == self.count),
             f"splits (train, val, test) must be >= 0 and sum to count {self.count} "
             f"(got {self.splits})"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"family spec: {msg}")
        self.base_config()  # the channel's own checks (domain, window, resolution, ...)

    @property
    def split_sizes(self) -> tuple[int, int, int]:
        """(train, val, test) counts of the sampled layouts (the paper layout not counted)."""
        if self.splits is not None:
            return self.splits
        val = test = round(self.count / 8)
        return self.count - val - test, val, test

    def base_config(self) -> ChannelFlowConfig:
        """The channel every layout shares: its settings, the paper's buildings."""
        try:
            return ChannelFlowConfig(
                domain=self.domain, window=self.window, resolution=self.resolution,
                output_resolution=self.output_resolution, u_lattice=self.u_lattice,
                spinup=self.spinup,
                frame_dt=self.frame_dt,
                records=(("train", self.train_frames), ("heldout", self.heldout_frames)))
        except ConfigError as exc:
            raise ConfigError(f"family spec: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def key(self) -> str:
        """Short hash of the spec and the generator version (names a cached manifest)."""
        import hashlib

        text = f"{GENERATOR_VERSION}\n{json.dumps(self.to_dict(), sort_keys=True)}"
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Self:
        """A spec from a mapping (a YAML/JSON file, a manifest): unknown keys are errors."""
        if not isinstance(data, Mapping):
            raise ConfigError("family spec must be a mapping of field names to values")
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ConfigError(f"family spec: unknown field(s) {unknown}; known: {sorted(names)}")
        raw: dict[str, Any] = {}
        for key, value in data.items():
            default = names[key].default
            raw[key] = _typed(key, value, default)
        try:
            return cls(**raw)
        except (TypeError, ValueError, IndexError) as exc:
            raise ConfigError(f"family spec: {exc}") from None

    def with_options(self, options: Mapping[str, Any]) -> FamilySpec:
        """The spec with ``name=value`` overrides; strings are parsed as JSON where the field
        is not a string (``-O train_frames=60``, ``-O 'reynolds=[800,1500]'``)."""
        merged = self.to_dict()
        for name, value in options.items():
            if name not in merged:
                raise ConfigError(f"family spec has no field {name!r}; it knows "
                                  f"{sorted(merged)}")
            if isinstance(value, str) and not isinstance(getattr(self, name), str):
                try:
                    value = json.loads(value)
                except ValueError:
                    raise ConfigError(f"family option {name}={value!r} is not valid JSON "
                                      "or a number") from None
            merged[name] = value
        return self.from_mapping(merged)


def _typed(key: str, value: Any, default: Any) -> Any:
    """A spec field's value from JSON/YAML: lists as tuples, ints as floats where the field is
    a float; anything else of the wrong type is refused."""
    if value is None:
        return None
    if isinstance(value, list | tuple):
        return tuple(_typed(key, v, None) for v in value)
    if isinstance(value, bool):
        raise ConfigError(f"family spec: {key} must be a number or a range, not {value!r}")
    if isinstance(default, float) and isinstance(value, int):
        return float(value)
    if default is not None and not isinstance(default, tuple) and type(value) is not type(
            default):
        raise ConfigError(f"family spec: {key} must be of type {type(default).__name__} "
                          f"(got {value!r})")
    return value


def read_spec(path: str | os.PathLike[str]) -> FamilySpec:
    """A :class:`FamilySpec` from a YAML (``.yaml``/``.yml``) or JSON file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read family spec {p}: {exc.strerror or exc}") from None
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except ValueError as exc:  # yaml.YAMLError derives from Exception: caught below
        raise ConfigError(f"family spec {p} is not valid JSON: {exc}") from None
    except Exception as exc:  # noqa: BLE001  (yaml's own error types)
        raise ConfigError(f"family spec {p} is not valid YAML: "
                          f"{' '.join(str(exc).split())}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"family spec {p} must hold a mapping of field names to values")
    return FamilySpec.from_mapping(data)


# -- layouts ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """One city of a family: its buildings (xmin, xmax, 0, height), sorted by x, its flow
    parameters, its start and target areas ((x0, x1), (y0, y1)), and its records."""

    id: str
    split: str
    rectangles: tuple[Rect, ...]
    start_area: AreaBounds
    target_area: AreaBounds
    reynolds: float = ChannelFlowConfig.reynolds
    inflow_exponent: float = ChannelFlowConfig.inflow_exponent
    #: record name ("train", "heldout") -> its file; empty until generated or loaded
    records: Mapping[str, Path] = field(default_factory=dict, compare=False, hash=False)
    #: record name -> the content digest the manifest froze
    digests: Mapping[str, str] = field(default_factory=dict, compare=False, hash=False)
    #: record name -> the file sha256 the manifest froze
    sha256: Mapping[str, str] = field(default_factory=dict, compare=False, hash=False)

    def config(self, spec: FamilySpec) -> ChannelFlowConfig:
        """The generator config of this layout under ``spec``."""
        title = ("uavflow built-in urban flow" if self.id == PAPER_LAYOUT_ID
                 else "uavflow urban family layout")
        return dataclasses.replace(spec.base_config(), title=title, rectangles=self.rectangles,
                                   reynolds=self.reynolds, inflow_exponent=self.inflow_exponent)

    def open(self, record: str = "train") -> FlowField:
        """The layout's ``record`` ("train" or "heldout") as a :class:`FlowField`."""
        from uavflow.flow.dataset import open_flow

        if record not in RECORDS:
            raise UavflowError(f"layout {self.id}: unknown record {record!r}; choose one of "
                               f"{', '.join(RECORDS)}")
        path = self.records.get(record)
        if path is None:
            raise UavflowError(f"layout {self.id} has no {record} record yet (generate the "
                               "family, or load it with load_family)")
        return open_flow(path)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "split": self.split,
                "rectangles": [list(r) for r in self.rectangles],
                "reynolds": self.reynolds, "inflow_exponent": self.inflow_exponent,
                "start_area": [list(a) for a in self.start_area],
                "target_area": [list(a) for a in self.target_area]}


def paper_layout() -> Layout:
    """The paper's two buildings with the env's default areas: always a test layout."""
    return Layout(PAPER_LAYOUT_ID, "test", PAPER_BUILDINGS, PAPER_START_AREA, PAPER_TARGET_AREA)


def _gap(a: Rect, b: Rect) -> float:
    """Distance between two rectangles (0 where they touch or overlap)."""
    dx = max(a[0] - b[1], b[0] - a[1], 0.0)
    dy = max(a[2] - b[3], b[2] - a[3], 0.0)
    return math.hypot(dx, dy)


def _area_rect(area: AreaBounds) -> Rect:
    return (area[0][0], area[0][1], area[1][0], area[1][1])


def validate_layout(layout: Layout, spec: FamilySpec) -> None:
    """Refuse ``layout`` with one line that names it: a split other than train/val/test,
    buildings not wall-mounted, out of the width/height ranges, outside ``x_span`` or the
    window, overlapping or closer than ``min_gap``; a start or target area that is missing,
    too small, outside the window, within ``area_margin`` of a building, or not before the
    first (after the last) building."""
    where = f"layout {layout.id}"

    def fail(msg: str) -> None:
        raise ConfigError(f"{where}: {msg}")

    if layout.split not in SPLITS:
        fail(f"split {layout.split!r} is not one of {', '.join(SPLITS)}")
    rects = layout.rectangles
    lo, hi = spec.buildings
    if not lo <= len(rects) <= hi:
        fail(f"has {len(rects)} building(s); the family's layouts have {lo} to {hi}")
    if not (layout.reynolds > 0 and layout.inflow_exponent > 0):
        fail("reynolds and inflow_exponent must be positive")
    wx0, wx1, wy0, wy1 = spec.window
    sx0, sx1 = spec.x_span
    for k, r in enumerate(rects):
        if len(r) != 4 or not (r[0] < r[1] and r[2] < r[3]):
            fail(f"building {k} {tuple(r)} must be (xmin, xmax, ymin, ymax) with min < max")
        if abs(r[2] - spec.domain[2]) > _TOL:
            fail(f"building {k} starts at y = {r[2]:g}, not on the ground y = "
                 f"{spec.domain[2]:g} (buildings are wall-mounted)")
        w, h = r[1] - r[0], r[3] - r[2]
        if not spec.width[0] - _TOL <= w <= spec.width[1] + _TOL:
            fail(f"building {k} is {w:.4g} h wide, outside the width range {spec.width}")
        if not spec.height[0] - _TOL <= h <= spec.height[1] + _TOL:
            fail(f"building {k} is {h:.4g} h high, outside the height range {spec.height}")
        if r[0] < sx0 - _TOL or r[1] > sx1 + _TOL:
            fail(f"building {k} (x in [{r[0]:g}, {r[1]:g}]) lies outside the buildings' "
                 f"span x in [{sx0:g}, {sx1:g}]")
        if r[0] < wx0 or r[1] > wx1 or r[3] >= wy1:
            fail(f"building {k} (x in [{r[0]:g}, {r[1]:g}], height {r[3]:g}) lies outside "
                 f"the record's window {spec.window}")
    for k in range(len(rects) - 1):
        a, b = rects[k], rects[k + 1]
        if b[0] < a[0]:
            fail(f"buildings must be sorted by x (building {k + 1} starts before building {k})")
        gap = b[0] - a[1]
        if gap < 0:
            fail(f"buildings {k} and {k + 1} overlap (x in [{a[0]:g}, {a[1]:g}] and "
                 f"[{b[0]:g}, {b[1]:g}])")
        if gap < spec.min_gap - _TOL:
            fail(f"the gap between buildings {k} and {k + 1} is {gap:.4g} h, below the "
                 f"minimum {spec.min_gap:g} h")
    for name, area in (("start", layout.start_area), ("target", layout.target_area)):
        if area is None:
            fail(f"has no {name} area")
        (x0, x1), (y0, y1) = area
        if x1 - x0 < spec.min_area - _TOL or y1 - y0 < spec.min_area - _TOL:
            fail(f"its {name} area x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}] is smaller "
                 f"than {spec.min_area:g} h a side")
        if x0 < wx0 or x1 > wx1 or y0 < wy0 or y1 > wy1:
            fail(f"its {name} area x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}] lies outside "
                 f"the record's window {spec.window}")
        for k, r in enumerate(rects):
            d = _gap(_area_rect(area), r)
            if d < spec.area_margin - _TOL:
                fail(f"its {name} area x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}] comes "
                     f"within {d:.3g} h of building {k} (the margin is {spec.area_margin:g} h)")
    if rects and layout.start_area[0][1] > rects[0][0]:
        fail("its start area does not lie before the first building")
    if rects and layout.target_area[0][0] < rects[-1][1]:
        fail("its target area does not lie after the last building")


def layout_areas(lid: str, rects: tuple[Rect, ...], spec: FamilySpec) -> tuple[AreaBounds,
                                                                                    AreaBounds]:
    """The start and target areas of buildings ``rects``: the spec's areas, cut to end
    ``area_margin`` before the first building and to begin that far after the last."""
    (s0, s1), sy = spec.start_area
    (t0, t1), ty = spec.target_area
    s1 = min(s1, rects[0][0] - spec.area_margin)
    t0 = max(t0, rects[-1][1] + spec.area_margin)
    if s1 - s0 < spec.min_area:
        raise ConfigError(f"layout {lid}: no start area: the first building starts at x = "
                          f"{rects[0][0]:g}, which leaves less than {spec.min_area:g} h in "
                          f"x in [{s0:g}, {spec.start_area[0][1]:g}] before it (with the margin "
                          f"{spec.area_margin:g} h)")
    if t1 - t0 < spec.min_area:
        raise ConfigError(f"layout {lid}: no target area: the last building ends at x = "
                          f"{rects[-1][1]:g}, which leaves less than {spec.min_area:g} h in "
                          f"x in [{spec.target_area[0][0]:g}, {t1:g}] after it (with the "
                          f"margin {spec.area_margin:g} h)")
    return ((round(s0, 6), round(s1, 6)), sy), ((round(t0, 6), round(t1, 6)), ty)


def sample_layout(spec: FamilySpec, index: int, split: str) -> Layout:
    """Layout ``index`` of ``spec``, drawn from its own stream of ``spec.seed``.

    The number of buildings is drawn first (uniform in ``buildings``), then, by rejection
    (at most ``max_tries`` draws), their widths and heights, and the room the buildings and
    minimum gaps leave in ``x_span`` shared at random (Dirichlet) between the space before,
    the gaps' excess and the space after; lengths on a 0.01 h grid.
    """
    lid = f"L{index:03d}"
    rng = np.random.default_rng([spec.seed, index])
    lo, hi = spec.buildings
    sx0, sx1 = spec.x_span
    n = int(rng.integers(lo, hi + 1))
    refusals: dict[str, list[Any]] = {}  # the kind of refusal -> [count, its last message]

    def refuse(msg: str) -> None:
        kind = re.sub(r"-?\d+(\.\d+)?", "#", msg)
        refusals.setdefault(kind, [0, msg])[0] += 1
        refusals[kind][1] = msg

    for _ in range(spec.max_tries):
        widths = np.round(rng.uniform(*spec.width, n), 2)
        heights = np.round(rng.uniform(*spec.height, n), 2)
        room = (sx1 - sx0) - widths.sum() - (n - 1) * spec.min_gap
        share = rng.dirichlet(np.ones(n + 1))
        if room < 0:
            refuse(f"{n} buildings {widths.sum():.2f} h wide with gaps >= {spec.min_gap:g} h "
                   f"do not fit x in [{sx0:g}, {sx1:g}]")
            continue
        gaps = np.round(spec.min_gap + room * share[1:n], 2)
        if n > 1 and gaps.max() > spec.max_gap + _TOL:
            refuse(f"a gap of {gaps.max():.2f} h is above the maximum {spec.max_gap:g} h")
            continue
        x = sx0 + round(float(room * share[0]), 2)
        rects = []
        for k in range(n):
            rects.append((round(x, 6), round(x + float(widths[k]), 6), 0.0,
                          round(float(heights[k]), 6)))
            x += float(widths[k]) + (float(gaps[k]) if k < n - 1 else 0.0)
        rects_t = tuple(rects)
        re_ = (ChannelFlowConfig.reynolds if spec.reynolds is None
               else round(float(rng.uniform(*spec.reynolds)), 1))
        expo = (ChannelFlowConfig.inflow_exponent if spec.inflow_exponent is None
                else round(float(rng.uniform(*spec.inflow_exponent)), 4))
        try:
            start, target = layout_areas(lid, rects_t, spec)
            layout = Layout(lid, split, rects_t, start, target, re_, expo)
            validate_layout(layout, spec)
        except ConfigError as exc:  # a draw the rules refuse: draw again
            refuse(str(exc).removeprefix(f"layout {lid}: "))
            continue
        return layout
    count, msg = max(refusals.values(), key=lambda c: c[0])
    raise ConfigError(f"layout {lid}: no draw of {n} buildings (width {spec.width}, height "
                      f"{spec.height}, gaps in [{spec.min_gap:g}, {spec.max_gap:g}], x in "
                      f"[{sx0:g}, {sx1:g}]) kept the family's rules in {spec.max_tries} tries; "
                      f"the commonest refusal ({count} of them): {msg}")


def sample_layouts(spec: FamilySpec) -> list[Layout]:
    """Every layout of ``spec``: ``count`` sampled ones in split order (train, val, test),
    then the paper layout (test)."""
    n_train, n_val, _ = spec.split_sizes
    layouts = []
    for i in range(spec.count):
        split = "train" if i < n_train else "val" if i < n_train + n_val else "test"
        layouts.append(sample_layout(spec, i, split))
    paper = paper_layout()
    validate_layout(paper, spec)
    return [*layouts, paper]


# -- the family ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Family:
    """A loaded family: its spec, its layouts (records resolved), its manifest's path, the
    generator version and the grid its records share (x and y ends, node counts)."""

    spec: FamilySpec
    layouts: list[Layout]
    path: Path | None = None
    generator_version: str = GENERATOR_VERSION
    grid: Mapping[str, Any] | None = None

    def split(self, name: str) -> list[Layout]:
        """The layouts of split ``name`` ("train", "val" or "test")."""
        if name not in SPLITS:
            raise UavflowError(f"unknown split {name!r}; choose one of {', '.join(SPLITS)}")
        return [lay for lay in self.layouts if lay.split == name]

    def layout(self, layout_id: str) -> Layout:
        for lay in self.layouts:
            if lay.id == layout_id:
                return lay
        raise UavflowError(f"the family has no layout {layout_id!r}; it has "
                           f"{', '.join(lay.id for lay in self.layouts)}")

    def summary(self) -> dict[str, Any]:
        """Counts and ranges for ``uavflow flow info``."""
        rects = [r for lay in self.layouts for r in lay.rectangles]
        buildings: dict[int, int] = {}
        for lay in self.layouts:
            buildings[len(lay.rectangles)] = buildings.get(len(lay.rectangles), 0) + 1

        def span(values: Iterable[float]) -> list[float]:
            v = list(values)
            return [min(v), max(v)]

        return {
            "name": self.spec.name, "seed": self.spec.seed,
            "generator_version": self.generator_version,
            "layouts": len(self.layouts),
            "splits": {s: [lay.id for lay in self.split(s)] for s in SPLITS},
            "buildings_per_layout": dict(sorted(buildings.items())),
            "width": span(r[1] - r[0] for r in rects),
            "height": span(r[3] - r[2] for r in rects),
            "reynolds": span(lay.reynolds for lay in self.layouts),
            "inflow_exponent": span(lay.inflow_exponent for lay in self.layouts),
            "window": list(self.spec.window), "resolution": self.spec.output_resolution,
            "frame_dt": self.spec.frame_dt,
            "frames": {"train": self.spec.train_frames, "heldout": self.spec.heldout_frames},
        }


def record_file_name(cfg: ChannelFlowConfig, record: str) -> str:
    """A generated record's file name, as the cache names the built-in ones."""
    return f"{cfg.case}_{config_key(cfg)}_{record}.nc"


def default_manifest_path(spec: FamilySpec) -> Path:
    """Where a family generated without ``out`` keeps its manifest (in the flow cache)."""
    return cache_dir() / "families" / f"{spec.name}_{spec.key()}.json"


def _record_facts(path: Path, digest: bool = True) -> dict[str, Any]:
    """A record's sha256, grid, frames and generator version and (with ``digest``) its
    content digest, which reads every variable: the slow part."""
    import xarray as xr

    from uavflow.flow.identity import content_digest, content_parts
    from uavflow.io import sha256_file

    try:
        with xr.open_dataset(path, engine="netcdf4", decode_cf=False, mask_and_scale=False,
                             decode_times=False) as ds:
            x, y, t = (np.asarray(ds[c].values, np.float64) for c in ("x", "y", "time"))
            version = str(ds.attrs.get("generator_version", ""))
            content = content_digest(content_parts(ds)) if digest else None
        sha = sha256_file(path)
    except (OSError, ValueError, KeyError) as exc:
        raise UavflowError(f"cannot read flow record {path}: {exc}") from None
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    return {"digest": content, "sha256": sha, "generator_version": version,
            "grid": {"x": [float(x[0]), float(x[-1])], "y": [float(y[0]), float(y[-1])],
                     "nx": int(x.size), "ny": int(y.size)},
            "frames": int(t.size), "frame_dt": round(dt, 9)}


def _generate_one(layout_id: str, cfg_json: str, paths: dict[str, str],
                  command: str | None) -> dict[str, dict[str, Any]]:
    """Simulate one layout's records into ``paths`` unless they are there (under a lock),
    and return each record's facts, with the seconds the simulation took (None where the
    records were reused). Runs in a worker process, on one numba thread."""
    from uavflow.flow.dataset import save_flow
    from uavflow.flow.generate import simulate_channel

    cfg = ChannelFlowConfig.from_json(cfg_json)
    files = {s: Path(p) for s, p in paths.items()}
    directory = next(iter(files.values())).parent
    try:
        with _locked(directory / f".{cfg.case}_{config_key(cfg)}.lock"):
            t0 = time.monotonic()
            reused = all(p.exists() for p in files.values())
            if not reused:
                for suffix, ds in simulate_channel(cfg, progress=False, threads=1,
                                                   command=command):
                    save_flow(ds, files[suffix])
                    del ds
            made = None if reused else time.monotonic() - t0
        return {s: {**_record_facts(p), "seconds": made} for s, p in files.items()}
    except UavflowError as exc:
        raise UavflowError(f"layout {layout_id}: {exc}") from None


class _LayoutProgress:
    """One rich bar over layouts on a terminal (stderr); a line per layout elsewhere."""

    def __init__(self, enabled: bool, total: int, label: str) -> None:
        from rich.console import Console

        self.console = Console(stderr=True)
        self.enabled, self.total, self.label, self.done = enabled, total, label, 0
        self._bar: Any = None
        if enabled and self.console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TextColumn("layouts"),
                                 TimeElapsedColumn(), TimeRemainingColumn(),
                                 console=self.console)
            self._bar.start()
            self._task = self._bar.add_task(f"simulating {label}", total=total)

    def advance(self, n: int, what: str) -> None:
        self.done += n
        if self._bar is not None:
            self._bar.update(self._task, advance=n)
        elif self.enabled:
            self.console.print(f"{self.label}: {what} ({self.done}/{self.total} layouts)",
                               highlight=False, soft_wrap=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def generate_family(
    spec: FamilySpec,
    out: str | os.PathLike[str] | None = None,
    *,
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> Path:
    """Simulate every layout of ``spec`` and write the family's manifest; return its path.

    With ``out``, the records and ``out/family.json`` go into the directory ``out``
    (self-contained, paths relative); without, the records go into the flow cache beside the
    built-in ones and the manifest into its ``families/`` folder. Records are named by their
    generator config (``urban_<key>_<record>.nc``, the key covering the generator version),
    so records already there are reused and equal layouts share theirs. Layouts run in
    ``workers`` processes (default: one per core), each on one numba thread.
    """
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
    from multiprocessing import get_context

    layouts = sample_layouts(spec)
    if out is None:
        record_dir, manifest = cache_dir(), default_manifest_path(spec)
    else:
        record_dir = Path(out)
        if record_dir.suffix == ".json" or (record_dir.exists() and not record_dir.is_dir()):
            raise UavflowError(f"--out {record_dir} must be a directory (the manifest is "
                               f"{MANIFEST_NAME} inside it)")
        manifest = record_dir / MANIFEST_NAME
    try:
        record_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UavflowError(f"cannot create {record_dir}: {exc.strerror or exc}") from None
    # One task per distinct config: equal layouts share their records.
    tasks: dict[str, tuple[str, str, dict[str, str], list[Layout]]] = {}
    for lay in layouts:
        cfg = lay.config(spec)
        key = config_key(cfg)
        if key not in tasks:
            paths = {s: str(record_dir / record_file_name(cfg, s)) for s in RECORDS}
            tasks[key] = (lay.id, cfg.to_json(), paths, [])
        tasks[key][3].append(lay)
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    facts: dict[str, dict[str, dict[str, Any]]] = {}
    bar = _LayoutProgress(progress, len(layouts), spec.name)
    try:
        if n_workers == 1:
            for key, (lid, cfg_json, paths, members) in tasks.items():
                facts[key] = _generate_one(lid, cfg_json, paths, command)
                bar.advance(len(members), _done(lid, facts[key]))
        else:
            # spawn, not fork: a forked numba thread pool is not safe to use.
            with ProcessPoolExecutor(n_workers, mp_context=get_context("spawn")) as pool:
                futures = {pool.submit(_generate_one, lid, cfg_json, paths, command): key
                           for key, (lid, cfg_json, paths, _) in tasks.items()}
                pending = set(futures)
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_EXCEPTION)
                    for fut in finished:
                        key = futures[fut]
                        exc = fut.exception()
                        if exc is not None:
                            for other in pending:
                                other.cancel()
                            raise exc
                        facts[key] = fut.result()
                        bar.advance(len(tasks[key][3]), _done(tasks[key][0], facts[key]))
    finally:
        bar.close()
    entries = []
    for key, (_, _, paths, members) in tasks.items():
        for lay in members:
            records = {}
            for s in RECORDS:
                f = facts[key][s]
                records[s] = {"path": _relative(Path(paths[s]), manifest.parent),
                              "digest": f["digest"], "sha256": f["sha256"]}
            entries.append((lay, key, records))
    order = {lay.id: i for i, lay in enumerate(layouts)}
    entries.sort(key=lambda e: order[e[0].id])
    first = next(iter(facts.values()))["train"]
    write_manifest(manifest, spec, entries, grid=first["grid"], command=command)
    return manifest


def _done(layout_id: str, facts: dict[str, dict[str, Any]]) -> str:
    seconds = facts["train"]["seconds"]
    return (f"layout {layout_id} reused" if seconds is None
            else f"layout {layout_id} simulated in {seconds:.0f} s")


def _relative(path: Path, base: Path) -> str:
    """``path`` relative to ``base`` where it lies under it, else absolute."""
    try:
        return path.resolve().relative_to(base.resolve()).as_posix()
    except ValueError:
        return str(path.resolve())


def write_manifest(path: Path, spec: FamilySpec, entries: list[tuple[Layout, str, dict]],
                   grid: dict[str, Any], command: str | None = None) -> None:
    """Write the manifest (atomically): schema, spec, the shared grid, per layout its
    geometry, parameters, areas, config key and records (path, content digest, sha256)."""
    from datetime import UTC, datetime

    from uavflow._version import __version__
    from uavflow.io import atomic_write_json

    doc = {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION,
        "generator_version": GENERATOR_VERSION,
        "created": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "tool_version": __version__, "command": command,
        "spec": spec.to_dict(),
        "shared": {"domain": list(spec.domain), "window": list(spec.window), "grid": grid,
                   "frame_dt": spec.frame_dt,
                   "frames": {"train": spec.train_frames, "heldout": spec.heldout_frames}},
        "layouts": [{**lay.to_dict(), "config_key": key, "records": records}
                    for lay, key, records in entries],
    }
    atomic_write_json(path, doc)


def read_manifest(path: str | os.PathLike[str]) -> tuple[Family, dict[str, Any]]:
    """The family a manifest describes (records resolved, not checked) and its raw JSON."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except OSError as exc:
        raise UavflowError(f"cannot read family manifest {p}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise UavflowError(f"family manifest {p} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise UavflowError(f"{p} is not a family manifest (no \"schema\": \"{SCHEMA}\")")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise UavflowError(f"family manifest {p} has schema version "
                           f"{doc.get('schema_version')!r}; this uavflow reads {SCHEMA_VERSION}")
    try:
        spec = FamilySpec.from_mapping(doc["spec"])
        layouts = []
        seen: set[str] = set()
        for raw in doc["layouts"]:
            lid = str(raw["id"])
            if lid in seen:
                raise ConfigError(f"layout {lid} appears twice")
            seen.add(lid)
            recs = raw["records"]
            if set(recs) != set(RECORDS):
                raise ConfigError(f"layout {lid}: records {sorted(recs)}, expected "
                                  f"{list(RECORDS)}")
            areas = {}
            for name in ("start", "target"):
                if raw.get(f"{name}_area") is None:
                    raise ConfigError(f"layout {lid}: has no {name} area")
                areas[name] = _area(raw[f"{name}_area"])
            lay = Layout(
                lid, str(raw["split"]),
                tuple(tuple(float(v) for v in r) for r in raw["rectangles"]),  # type: ignore[misc]
                areas["start"], areas["target"],
                float(raw["reynolds"]), float(raw["inflow_exponent"]),
                records={s: p.resolve().parent / recs[s]["path"] for s in RECORDS},
                digests={s: str(recs[s]["digest"]) for s in RECORDS},
                sha256={s: str(recs[s]["sha256"]) for s in RECORDS})
            validate_layout(lay, spec)
            key = config_key(lay.config(spec))
            if key != raw["config_key"]:
                raise ConfigError(f"layout {lid}: its buildings or flow parameters are not the "
                                  f"ones its records were simulated with (config key {key}, "
                                  f"the records' {raw['config_key']}): regenerate the family")
            layouts.append(lay)
    except (KeyError, TypeError, ValueError) as exc:
        raise UavflowError(f"family manifest {p} is malformed: {type(exc).__name__} {exc}"
                           ) from None
    except ConfigError as exc:
        raise UavflowError(f"family manifest {p}: {exc}") from None
    family = Family(spec, layouts, p, str(doc.get("generator_version", "")),
                    (doc.get("shared") or {}).get("grid"))
    return family, doc


def _area(raw: Any) -> AreaBounds:
    (x0, x1), (y0, y1) = raw
    return (float(x0), float(x1)), (float(y0), float(y1))


def record_status(layout: Layout, record: str) -> tuple[str, dict[str, Any] | None]:
    """("ok" | "missing" | "changed", the record's facts or None) of one layout's record.

    A record is "ok" where its file sha256 is the one the manifest froze, or, where it is
    not, its content digest is (the same flow rewritten, e.g. regenerated on another
    machine: the file's bytes also hold when and where it was made).
    """
    path = layout.records[record]
    if not path.is_file():
        return "missing", None
    facts = _record_facts(path, digest=False)
    if facts["sha256"] == layout.sha256.get(record):
        return "ok", facts
    facts = _record_facts(path)
    return ("ok" if facts["digest"] == layout.digests[record] else "changed"), facts


def check_record(family: Family, lay: Layout, rec: str, verify: bool) -> None:
    """Refuse, in one line naming the file, a record that is missing or (with ``verify``)
    holds another flow than the manifest froze, or another grid or frames than the family's."""
    file = lay.records[rec]
    where = f"family {family.path}: layout {lay.id}'s {rec} record {file}"
    if not verify:
        if not file.is_file():
            raise UavflowError(f"{where} is missing")
        return
    status, facts = record_status(lay, rec)
    if facts is None:
        raise UavflowError(f"{where} is missing")
    if status != "ok":
        raise UavflowError(
            f"{where} does not match the manifest (sha256 {facts['sha256'][:16]}..., content "
            f"digest {facts['digest']}; the manifest froze {lay.sha256.get(rec, '?')[:16]}..., "
            f"{lay.digests[rec]}): it was changed or regenerated")
    if facts["generator_version"] != family.generator_version:
        raise UavflowError(f"{where} was made by generator v{facts['generator_version']}, the "
                           f"family by v{family.generator_version}")
    spec = family.spec
    frames = {"train": spec.train_frames, "heldout": spec.heldout_frames}[rec]
    if (facts["grid"] != family.grid or facts["frames"] != frames
            or (facts["frames"] > 1 and not math.isclose(facts["frame_dt"], spec.frame_dt))):
        raise UavflowError(
            f"{where} has grid {facts['grid']}, {facts['frames']} frames "
            f"{facts['frame_dt']:g} apart; the family shares grid {family.grid}, {frames} "
            f"frames {spec.frame_dt:g} apart")


def load_family(path: str | os.PathLike[str], verify: bool = True) -> Family:
    """Read a family manifest and check its records: each must exist and (with ``verify``)
    hold the flow the manifest froze (see :func:`record_status`), made by the family's
    generator on its shared grid with its frame counts. A failure is one line naming the
    layout and the file."""
    family, _ = read_manifest(path)
    for lay in family.layouts:
        for rec in RECORDS:
            check_record(family, lay, rec, verify)
    return family


def family_key(family: Family) -> str:
    """The identity of a family: a digest of every layout's id, split and records' content
    digests (so two manifests with one key split the same cities the same way)."""
    from uavflow.flow.identity import content_digest

    return content_digest({f"{lay.id} {lay.split} {rec}": lay.digests[rec]
                           for lay in family.layouts for rec in RECORDS})


__all__ = ["MANIFEST_NAME", "PAPER_LAYOUT_ID", "RECORDS", "SPLITS", "Family", "FamilySpec",
           "Layout", "check_record", "family_key", "generate_family", "layout_areas", "load_family",
           "paper_layout",
           "read_manifest", "read_spec", "record_status", "sample_layout", "sample_layouts",
           "validate_layout"]
