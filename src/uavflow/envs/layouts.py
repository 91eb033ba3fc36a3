"""Layouts: the city geometries one 2D urban env flies over, one drawn per episode.

An :class:`EnvLayout` is a flow record (its buildings included) with, optionally, its own
start and target areas; an env given several (``UrbanFlowVectorEnv(n, flow=[...])``) draws
one uniformly at every reset. The layouts of one env share their domain, grid, frames and
frame spacing (:func:`check_shared_grid`), and all their velocity is held in memory, packed
for the kernels, up to a budget (:data:`MAX_FLOW_BYTES`, :func:`check_budget`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, overload

import numpy as np

from uavflow.envs.config import Area
from uavflow.errors import ConfigError
from uavflow.flow.dataset import FlowField

#: Default budget of the packed velocity of an env over several layouts, in bytes: each
#: layout on the built-in record's grid (241 x 121 nodes, 300 frames) takes 70 MB of float32
#: (u, v), so 4 GiB holds about 60 of them. The records' own u and v arrays, which the env
#: also keeps (to render), take as much again.
MAX_FLOW_BYTES = 4 * 2**30

AreaLike = Area | Mapping[str, Any] | Sequence[Sequence[float]]


def _area(value: AreaLike | None) -> Area | None:
    """An Area from itself, a dict of it, or ``((x0, x1), (y0, y1))``; None stays None."""
    if value is None or isinstance(value, Area):
        return value
    if isinstance(value, Mapping):
        return Area.model_validate(dict(value))
    (x0, x1), (y0, y1) = value
    return Area(x=(float(x0), float(x1)), y=(float(y0), float(y1)))


@dataclass(frozen=True)
class EnvLayout:
    """One layout of an env: a 2D flow record, its start and target areas (None: the env
    config's) and a name (reported with each episode's layout index)."""

    flow: FlowField
    start_area: Area | None = None
    target_area: Area | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.flow, FlowField):
            raise ConfigError(f"layout {self.name!r}: its flow must be a 2D FlowField, got "
                              f"{type(self.flow).__name__}")
        object.__setattr__(self, "start_area", _area(self.start_area))
        object.__setattr__(self, "target_area", _area(self.target_area))


def named_layouts(items: Sequence[EnvLayout | FlowField]) -> tuple[EnvLayout, ...]:
    """The layouts of a sequence of layouts or records, each named (``layout k`` for a record
    or a layout without a name); refuses an empty sequence and repeated names."""
    if len(items) == 0:
        raise ConfigError("an env over layouts needs at least one layout")
    out = []
    for k, item in enumerate(items):
        lay = item if isinstance(item, EnvLayout) else EnvLayout(item)
        if not lay.name:
            lay = EnvLayout(lay.flow, lay.start_area, lay.target_area, f"layout {k}")
        out.append(lay)
    names = [lay.name for lay in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"layout names must be distinct; repeated: {dup}")
    return tuple(out)


class FamilyLayoutLike(Protocol):
    """What :func:`family_layouts` reads of a family's layout
    (:class:`uavflow.flow.family.Layout`)."""

    id: str
    start_area: AreaLike
    target_area: AreaLike

    def open(self, record: str = "train") -> FlowField: ...


def family_layouts(layouts: Sequence[FamilyLayoutLike], record: str = "train"
                   ) -> tuple[EnvLayout, ...]:
    """The env layouts of a family's layouts (e.g. ``family.split("train")``): each one's
    ``record`` ("train" or "heldout"), its own start and target areas, named by its id."""
    return tuple(EnvLayout(lay.open(record), lay.start_area, lay.target_area, lay.id)
                 for lay in layouts)


class FamilyFlow(Sequence[EnvLayout]):
    """One split of a city family (a manifest of ``uavflow flow generate -c urban-family``)
    as an env flies it: the ``split``'s layouts ("train", "val" or "test"), each on its
    ``record`` ("train" or "heldout") with its own start and target areas.

    A sequence of :class:`EnvLayout` (so an env takes it as its ``flow``), plus what runs and
    evaluations freeze of it: the manifest ``path``, ``digests`` (layout id -> the content
    digest the manifest froze for that record, which the records here were checked against)
    and ``family_key`` (the identity of the whole family: every layout's id, split and
    records, so that a run's test split is the one it was split from). ``v_ref`` is the
    largest of its records' (what an env's speed caps scale with, as for several layouts).
    """

    def __init__(self, manifest: str | os.PathLike[str], split: str = "train",
                 record: str = "train", verify: bool = True) -> None:
        from uavflow.flow.family import RECORDS, check_record, family_key, read_manifest

        if record not in RECORDS:
            raise ConfigError(f"unknown family record {record!r}; choose one of "
                              f"{', '.join(RECORDS)}")
        family, _ = read_manifest(manifest)
        members = family.split(split)
        if not members:
            raise ConfigError(f"family {family.path} has no {split} layouts")
        for lay in members:
            check_record(family, lay, record, verify)
        self.path = Path(manifest).expanduser().resolve()
        self.name = family.spec.name
        self.split, self.record = split, record
        self.digests = {lay.id: lay.digests[record] for lay in members}
        self.family_key = family_key(family)
        self.layouts = family_layouts(members, record)
        self.v_ref = max(lay.flow.v_ref for lay in self.layouts)
        self.attrs = {"title": f"family {self.name}: {split} layouts, {record} records"}

    @overload
    def __getitem__(self, index: int) -> EnvLayout: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[EnvLayout]: ...
    def __getitem__(self, index: int | slice) -> EnvLayout | Sequence[EnvLayout]:
        return self.layouts[index]

    def __len__(self) -> int:
        return len(self.layouts)

    def __iter__(self) -> Iterator[EnvLayout]:
        return iter(self.layouts)

    def __repr__(self) -> str:
        return (f"FamilyFlow({str(self.path)!r}, split={self.split!r}, "
                f"record={self.record!r}: {len(self)} layouts)")


def is_manifest(path: str | os.PathLike[str]) -> bool:
    """Whether a flow argument names a family manifest (a ``.json`` file) rather than a
    record."""
    return Path(path).suffix.lower() == ".json"


def check_shared_grid(layouts: Sequence[EnvLayout]) -> None:
    """Refuse, naming the layout, one whose domain, grid shape, grid spacing, frames, frame
    spacing, start time or periodicity differs from the first layout's."""
    f0 = layouts[0].flow
    for lay in layouts[1:]:
        f = lay.flow
        exact = (
            ("grid", (f0.x.size, f0.y.size), (f.x.size, f.y.size)),
            ("frames", f0.nt, f.nt),
            ("periodicity (x, y, time)", (f0.periodic_x, f0.periodic_y, f0.periodic_time),
             (f.periodic_x, f.periodic_y, f.periodic_time)),
        )
        close = (
            ("domain", f0.bounds, f.bounds),
            ("grid spacing", (f0.dx, f0.dy), (f.dx, f.dy)),
            ("frame spacing", f0.dt, f.dt),
            ("start time", float(f0.time[0]), float(f.time[0])),
        )
        for k, (what, want, got) in enumerate((*exact, *close)):
            same = (want == got if k < len(exact)
                    else bool(np.allclose(want, got, rtol=1e-9, atol=1e-12)))
            if not same:
                raise ConfigError(
                    f"layout {lay.name!r} does not share layout {layouts[0].name!r}'s {what}: "
                    f"{_show(got)} vs {_show(want)} (an env's layouts share their domain, "
                    "grid, frames and frame spacing)")


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return "(" + ", ".join(_show(v) for v in value) + ")"
    return f"{value:g}" if isinstance(value, float) else str(value)


def packed_bytes(layouts: Sequence[EnvLayout]) -> int:
    """Bytes of the float32 (u, v) of every layout, packed for the kernels."""
    return sum(2 * 4 * lay.flow.u.size for lay in layouts)


def check_budget(layouts: Sequence[EnvLayout], max_bytes: int | None) -> None:
    """Refuse several layouts whose packed velocity exceeds ``max_bytes`` (None:
    :data:`MAX_FLOW_BYTES`). One record is not counted: its packed copy is shared by every
    env on it, as it always was."""
    if len(layouts) < 2:
        return
    limit = MAX_FLOW_BYTES if max_bytes is None else int(max_bytes)
    total = packed_bytes(layouts)
    if total > limit:
        nt, ny, nx = layouts[0].flow.u.shape
        raise ConfigError(
            f"{len(layouts)} layouts need {total / 2**30:.2f} GiB of packed velocity "
            f"({len(layouts)} x {nt} frames x {ny} x {nx} nodes x (u, v) float32), over the "
            f"env's budget of {limit / 2**30:.2f} GiB (max_flow_bytes); fly fewer layouts or "
            "raise max_flow_bytes")


__all__ = ["MAX_FLOW_BYTES", "EnvLayout", "FamilyFlow", "FamilyLayoutLike", "check_budget",
           "check_shared_grid", "family_layouts", "is_manifest", "named_layouts",
           "packed_bytes"]
