"""Which pedestrians are marked in an image, in which colour, and how the boxes are drawn.

Used by the dataset writer and by the VLM policy alike, so the colour boxes in training
images and in closed-loop images follow the same rule (docs/ARCHITECTURE.md).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

# Ordered: the nearest marked pedestrian is always "red", the next "blue", ...
# One-word names so the text can name a box without ambiguity.
PALETTE: list[tuple[str, tuple[int, int, int]]] = [
    ("red", (230, 25, 25)),
    ("blue", (30, 90, 255)),
    ("green", (20, 190, 40)),
    ("yellow", (255, 225, 0)),
    ("purple", (150, 40, 200)),
    ("orange", (255, 130, 0)),
    ("cyan", (0, 215, 230)),
    ("pink", (255, 105, 180)),
]
COLOR_NAMES: tuple[str, ...] = tuple(name for name, _ in PALETTE)
_RGB = dict(PALETTE)


def color_rgb(name: str) -> tuple[int, int, int]:
    """RGB triple of a palette colour name."""
    try:
        return _RGB[name]
    except KeyError:
        raise ValueError(f"unknown marking colour {name!r}; palette: {', '.join(COLOR_NAMES)}") from None


def select_marked(
    peds: Sequence[Mapping[str, Any]],
    min_visible: float = 0.3,
    max_marked: int = len(PALETTE),
) -> list[tuple[Mapping[str, Any], str]]:
    """Pedestrians to mark with their colours: visible enough, nearest first.

    Keeps peds whose ``bbox`` is not None and ``visible_fraction >= min_visible``, sorts them by
    ground distance ``|position|`` (robot frame; ties by ``id`` when present, then input order),
    keeps at most ``max_marked`` and pairs them with ``PALETTE`` colours in order.
    """
    if not 0 <= max_marked <= len(PALETTE):
        raise ValueError(f"max_marked must be in [0, {len(PALETTE)}], got {max_marked}")
    if not 0.0 <= min_visible <= 1.0:
        raise ValueError(f"min_visible must be in [0, 1], got {min_visible}")
    candidates = []
    for index, ped in enumerate(peds):
        if ped.get("bbox") is None:
            continue
        visible = ped.get("visible_fraction")
        if visible is None or float(visible) < min_visible:
            continue
        x, y = ped["position"][0], ped["position"][1]
        ped_id = ped.get("id")
        tie = ped_id if isinstance(ped_id, (int, np.integer)) else index
        candidates.append((math.hypot(float(x), float(y)), tie, index, ped))
    candidates.sort(key=lambda item: item[:3])
    return [(item[3], COLOR_NAMES[rank]) for rank, item in enumerate(candidates[:max_marked])]


def draw_marks(
    image: np.ndarray,
    marked: Sequence[tuple[Mapping[str, Any], str]],
    thickness: int = 2,
) -> np.ndarray:
    """A copy of the RGB ``image`` with each marked box outlined in its colour.

    The outline lies inside the box ``[x0, y0, x1, y1)`` (x1, y1 exclusive), clipped to the image,
    so a box touching the border stays fully visible.
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"draw_marks expects an (H, W, 3) RGB image, got shape {image.shape}")
    if thickness < 1:
        raise ValueError(f"thickness must be >= 1, got {thickness}")
    out = np.array(image, copy=True)
    height, width = out.shape[:2]
    for ped, colour in marked:
        rgb = np.asarray(color_rgb(colour), dtype=out.dtype)
        x0, y0, x1, y1 = (int(round(float(v))) for v in ped["bbox"])
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, width), min(y1, height)
        if x1 <= x0 or y1 <= y0:
            continue  # box entirely outside the image
        t = min(thickness, (x1 - x0 + 1) // 2, (y1 - y0 + 1) // 2) or 1
        out[y0 : y0 + t, x0:x1] = rgb
        out[y1 - t : y1, x0:x1] = rgb
        out[y0:y1, x0 : x0 + t] = rgb
        out[y0:y1, x1 - t : x1] = rgb
    return out
