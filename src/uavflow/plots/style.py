"""Shared figure conventions: a non-interactive backend, the paper's colours, and GIFs
with one palette per animation."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")  # files only; never open a window (CLI, CI, headless servers)

import matplotlib.pyplot as plt  # noqa: E402

from uavflow.io import atomic_path  # noqa: E402

# The paper's colours for the three agents.
AGENT_COLOURS = {"ppo-lstm": "tab:red", "td3": "tab:blue", "ppo": "tab:green"}
OBSTACLE_COLOUR = "red"
BUILDING_COLOUR = "0.85"
FLOW_CMAP = "RdBu_r"
#: GIF palettes: at most this many of their 256 colours are entries of the colour map, and a
#: grey ramp of GIF_GREYS (text) is always there; the rest adapts to the other colours drawn.
GIF_MAP_LEVELS = 160
GIF_GREYS = 16
#: Pixels this close (sum of |dR|, |dG|, |dB|) to a palette colour are represented by it.
_GIF_POOR = 4


def save_figure(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as a PNG atomically and close it (also on error)."""
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return Path(path)


def _rgb(colour: Any) -> tuple[int, int, int]:
    from matplotlib.colors import to_rgb

    r, g, b = to_rgb(colour)
    return round(255 * r), round(255 * g), round(255 * b)


class _Nearest:
    """Exact nearest palette colour of every pixel (Pillow's own palette lookup is coarse
    enough to band a smooth colour map), cached by colour over the frames of an animation."""

    def __init__(self, palette: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.palette = np.asarray(palette, dtype=np.uint8).reshape(-1, 3)
        self._tree = cKDTree(self.palette.astype(np.float64))
        self._index = np.full(1 << 24, -1, dtype=np.int16)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """Palette indices (uint8, the shape of ``rgb`` without its last axis)."""
        rgb = np.asarray(rgb, dtype=np.uint8)
        code = ((rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8)
                | rgb[..., 2])
        idx = self._index[code]
        new = np.unique(code[idx < 0])
        if new.size:
            colours = np.stack([new >> 16, (new >> 8) & 255, new & 255], axis=1)
            self._index[new] = self._tree.query(colours.astype(np.float64))[1]
            idx = self._index[code]
        return idx.astype(np.uint8)


def _map_levels(pixels: np.ndarray, lut: np.ndarray, count: int) -> np.ndarray:
    """``count`` colours of a colour map (``lut``: its (256, 3) uint8 entries) for these
    pixels: spread along the map by the density of the pixels that show it, plus an even
    floor (a third of them) so every part of the map, its colour bar's ends too, has some."""
    idx = _Nearest(lut)(pixels)
    on_map = np.abs(lut[idx].astype(int) - pixels).sum(axis=1) <= _GIF_POOR
    density = np.bincount(idx[on_map], minlength=len(lut)).astype(np.float64)
    weight = np.full(len(lut), 1.0 / len(lut))
    if density.sum() > 0:
        weight = weight / 3 + 2 / 3 * density / density.sum()
    cdf = np.cumsum(weight)
    picks = np.searchsorted(cdf, (np.arange(count) + 0.5) / count * cdf[-1])
    return lut[np.unique(np.minimum(picks, len(lut) - 1))]


def gif_palette(samples: Sequence[np.ndarray], cmap: str | None = None,
                fixed: Sequence[Any] = ()) -> np.ndarray:
    """One palette, (<= 256, 3) uint8, for every frame of an animation.

    It holds exactly the ``fixed`` colours (artists that must keep their colour) and a grey
    ramp (text); up to :data:`GIF_MAP_LEVELS` entries of ``cmap``, denser where the
    ``samples`` (RGB frames) show more of the map but never absent from any part of it (a
    smooth field and its colour bar stay smooth: colours on the map, not averages off it);
    and a median cut of the other pixels of the samples that those represent poorly.
    """
    from PIL import Image

    pixels = np.concatenate([np.asarray(s, dtype=np.uint8)[..., :3].reshape(-1, 3)
                             for s in samples])
    colours = [_rgb(c) for c in fixed]
    colours += [(g, g, g) for g in np.linspace(0, 255, GIF_GREYS).round().astype(int).tolist()]
    if cmap is not None:
        lut = np.round(255 * matplotlib.colormaps[cmap](np.linspace(0.0, 1.0, 256))[:, :3])
        colours += [tuple(c) for c in
                    _map_levels(pixels, lut.astype(np.uint8), GIF_MAP_LEVELS).tolist()]
    base = np.array(list(dict.fromkeys(colours))[:256], dtype=np.uint8)
    rest = 256 - len(base)
    if rest == 0 or pixels.size == 0:
        return base
    near = base[_Nearest(base)(pixels)]
    poor = pixels[np.abs(near.astype(int) - pixels).sum(axis=1) > _GIF_POOR]
    if poor.size == 0:
        return base
    cut = Image.fromarray(poor[:, None]).quantize(min(rest, len(poor)),
                                                  method=Image.Quantize.MEDIANCUT,
                                                  dither=Image.Dither.NONE)
    extra = np.reshape(cut.getpalette() or [], (-1, 3))[:rest].astype(np.uint8)
    return np.concatenate([base, extra])


def write_gif(path: str | os.PathLike[str], frame: Callable[[int], np.ndarray], count: int,
              fps: float, cmap: str | None = None, fixed: Sequence[Any] = (),
              samples: int = 8) -> Path:
    """Write ``count`` frames (``frame(i)``: an (H, W, 3) uint8 array) as a looping GIF
    (atomically), every pixel mapped without dithering to its nearest colour in one
    :func:`gif_palette` made from ``samples`` evenly spaced frames: colours stay put from
    frame to frame, and ``fixed`` ones are exact."""
    from PIL import Image

    if count < 1:
        raise ValueError("a GIF needs at least one frame")
    picks = np.unique(np.linspace(0, count - 1, min(samples, count)).round().astype(int))
    palette = gif_palette([frame(int(i)) for i in picks], cmap, fixed)
    nearest = _Nearest(palette)
    flat = palette.ravel().tolist()
    flat += flat[:3] * (256 - len(palette))
    images = []
    for i in range(count):
        idx = nearest(frame(i)[..., :3])
        im = Image.frombytes("P", (idx.shape[1], idx.shape[0]), idx.tobytes())
        im.putpalette(flat)
        images.append(im)
    with atomic_path(path, suffix=".gif") as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(round(1000 / fps)), loop=0)
    return Path(path)


__all__ = ["AGENT_COLOURS", "BUILDING_COLOUR", "FLOW_CMAP", "OBSTACLE_COLOUR", "gif_palette",
           "plt", "save_figure", "write_gif"]
