"""What a plot PNG shows: its size and which of matplotlib's default line colours (C0..C9)
are drawn in it, so a plot test fails on a blank figure or an empty axes (axes, ticks,
labels and the grid are black or grey; only plotted data is coloured)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

CYCLE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
         "#bcbd22", "#17becf"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5)])


def read_png(path: Path) -> np.ndarray:
    from matplotlib.image import imread

    assert Path(path).read_bytes()[:8] == PNG_MAGIC, f"{path} is not a PNG"
    return imread(str(path))[..., :3]


def cycle_colours_drawn(path: Path, min_pixels: int = 40, tol: float = 0.06) -> set[int]:
    """Indices of the default colours (grey C7 excluded) drawn in at least ``min_pixels`` pixels."""
    img = read_png(path)
    found = set()
    for i, c in enumerate(CYCLE):
        if i == 7:
            continue
        near = np.all(np.abs(img - _rgb(c)) <= tol, axis=-1)
        if int(near.sum()) >= min_pixels:
            found.add(i)
    return found


def assert_plotted(path: Path, min_width: int = 500, min_height: int = 250, colours: int = 1) -> None:
    """``path`` is a PNG of at least the given size with data drawn in ``colours`` colours or more."""
    img = read_png(path)
    h, w = img.shape[:2]
    assert w >= min_width and h >= min_height, f"{Path(path).name}: {w}x{h} px"
    drawn = cycle_colours_drawn(path)
    assert len(drawn) >= colours, f"{Path(path).name}: data drawn in colours {sorted(drawn)}"
