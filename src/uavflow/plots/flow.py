"""Render a flow record: streamwise velocity with buildings outlined (the paper's Figure 1)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.patches import Circle, Rectangle

from uavflow.errors import UavflowError
from uavflow.flow.dataset import FlowField
from uavflow.io import atomic_path
from uavflow.plots.style import (
    BUILDING_COLOUR,
    FLOW_CMAP,
    OBSTACLE_COLOUR,
    plt,
    save_figure,
    write_gif,
)

COMPONENTS = ("u", "v", "speed", "vorticity")


def field_values(flow: FlowField, frame: int, component: str) -> np.ndarray:
    """One frame of ``component`` as a (y, x) array (0 inside solids)."""
    if component == "u":
        f = flow.u[frame]
    elif component == "v":
        f = flow.v[frame]
    elif component == "speed":
        f = np.hypot(flow.u[frame], flow.v[frame])
    elif component == "vorticity":
        dvdx = np.gradient(flow.v[frame], flow.dx, axis=1)
        f = dvdx - np.gradient(flow.u[frame], flow.dy, axis=0)
    else:
        raise UavflowError(
            f"unknown component {component!r}; choose one of {', '.join(COMPONENTS)}")
    # Solids hold 0; the obstacle patches drawn on top hide them, and keeping
    # finite values avoids the NaN halo that bilinear image interpolation makes.
    return np.where(flow.solid == 1, 0.0, f)


def colour_limits(flow: FlowField, component: str, frames: np.ndarray) -> tuple[float, float]:
    """Robust colour limits over ``frames`` (symmetric for u, v and vorticity)."""
    vals = np.concatenate([np.ravel(field_values(flow, int(k), component)) for k in frames])
    vals = vals[np.isfinite(vals)] if vals.size else np.zeros(1)
    if component in ("v", "vorticity"):
        m = float(np.percentile(np.abs(vals), 99.5)) or 1.0
        return -m, m
    lo, hi = float(np.percentile(vals, 0.5)), float(np.percentile(vals, 99.5))
    if component == "u":  # centre the diverging map on 0 so reversed flow stands out
        m = max(abs(lo), abs(hi)) or 1.0
        return -m, m
    return lo, hi if hi > lo else lo + 1.0


def draw_obstacles(ax: Any, flow: FlowField) -> None:
    """The record's buildings on ``ax``, and its axes set to the domain (equal aspect)."""
    xmin, xmax, ymin, ymax = flow.bounds
    for x0, x1, y0, y1 in flow.obstacles:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=True, facecolor=BUILDING_COLOUR,
                               edgecolor=OBSTACLE_COLOUR, linewidth=1.8, zorder=3))
    for xc, yc, r in flow.circles:
        ax.add_patch(Circle((xc, yc), r, facecolor=BUILDING_COLOUR, edgecolor=OBSTACLE_COLOUR,
                            linewidth=1.8, zorder=3))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x / h")
    ax.set_ylabel("y / h")


def draw_flow(
    ax: Any,
    flow: FlowField,
    frame: int = 0,
    component: str = "u",
    vlim: tuple[float, float] | None = None,
    colorbar: bool = True,
) -> Any:
    """Draw one frame of ``component`` on ``ax`` with obstacles outlined; return the image."""
    if not 0 <= frame < flow.nt:
        raise UavflowError(f"frame {frame} out of range: the record has {flow.nt} frames")
    data = field_values(flow, frame, component)
    lo, hi = vlim if vlim is not None else colour_limits(flow, component, np.array([frame]))
    xmin, xmax, ymin, ymax = flow.bounds
    hx, hy = flow.dx / 2, flow.dy / 2
    im = ax.imshow(data, origin="lower", extent=(xmin - hx, xmax + hx, ymin - hy, ymax + hy),
                   cmap=FLOW_CMAP, vmin=lo, vmax=hi, interpolation="bilinear")
    draw_obstacles(ax, flow)
    if colorbar:
        label = {"u": "u / U∞", "v": "v / U∞", "speed": "|u| / U∞",
                 "vorticity": "ω h / U∞"}[component]
        ax.figure.colorbar(im, ax=ax, label=label, shrink=0.9, pad=0.02)
    return im


def _figure(flow: FlowField) -> tuple[Any, Any]:
    xmin, xmax, ymin, ymax = flow.bounds
    aspect = (ymax - ymin) / (xmax - xmin)
    fig, ax = plt.subplots(figsize=(9.0, max(2.5, 9.0 * aspect * 0.95 + 0.6)), dpi=120,
                           layout="constrained")
    return fig, ax


def render_flow_png(
    flow: FlowField, path: str | os.PathLike[str], frame: int = 0, component: str = "u",
    title: str | None = None,
) -> Path:
    """Write a PNG of one frame (atomically) and return its path."""
    fig, ax = _figure(flow)
    try:
        draw_flow(ax, flow, frame, component)
        t = float(flow.time[frame])
        ax.set_title(title or f"{flow.attrs.get('title', 'flow')} — t = {t:.3f} h/U∞")
    except BaseException:
        plt.close(fig)
        raise
    return save_figure(fig, path)


def render_flow_animation(
    flow: FlowField, path: str | os.PathLike[str], frames: range | None = None,
    component: str = "u", fps: int = 12,
) -> Path:
    """Write a GIF (or MP4, when ffmpeg is available and the suffix is .mp4) over time; a
    GIF's frames share one palette (:func:`~uavflow.plots.style.write_gif`)."""
    from matplotlib import animation

    path = Path(path)
    frames = frames if frames is not None else range(flow.nt)
    if len(frames) == 0:
        raise UavflowError("no frames to animate")
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise UavflowError("MP4 needs ffmpeg on PATH; write a .gif instead")
    elif suffix != ".gif":
        raise UavflowError(f"animation must end in .gif or .mp4, got {path.name!r}")
    fig, ax = _figure(flow)
    try:
        sample = np.asarray(list(frames))[:: max(1, len(frames) // 20)]
        vlim = colour_limits(flow, component, sample)
        im = draw_flow(ax, flow, frames[0], component, vlim=vlim)
        title = ax.set_title("")

        def update(k: int) -> tuple[Any, ...]:
            im.set_data(field_values(flow, k, component))
            t = float(flow.time[k])
            title.set_text(f"{flow.attrs.get('title', 'flow')} — t = {t:.3f} h/U∞")
            return im, title

        if suffix == ".gif":
            fig.canvas.draw()
            fig.set_layout_engine("none")  # freeze the layout: the frames only change data

            def draw(i: int) -> np.ndarray:
                update(frames[i])
                fig.canvas.draw()
                return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

            write_gif(path, draw, len(frames), fps, cmap=FLOW_CMAP,
                      fixed=("white", "black", OBSTACLE_COLOUR, BUILDING_COLOUR))
        else:
            anim = animation.FuncAnimation(fig, update, frames=list(frames), blit=False)
            with atomic_path(path, suffix=suffix) as tmp:
                anim.save(str(tmp), writer=animation.FFMpegWriter(fps=fps))
    finally:
        plt.close(fig)
    return path
