"""Geometry helpers preloaded in the code executor's sandbox: short names for what spatial answers compute.

Without them a policy writes the same numpy over and over (a mask's box, a point beside an object) inside a
JSON string, and a small policy gets that long code wrong: measured on the default profile, most of the
tool errors of a policy trained on such traces were malformed code. With them, a comparison or a placement
is one short expression over ``$variables``, e.g. ``{"expression": "within(a, m)", "variables": {"a":
"$mug_detection", "m": "$segmentation_mask"}}``.

The file depends on numpy only: the sandbox worker (``python -I``, which imports nothing of ours) loads it by
path, and the executor's tool description lists :data:`HELPERS` from the same functions, so the names and
docs the model sees are the ones that run. Coordinates follow the prompt's convention: normalised to [0, 1],
origin top-left, x to the right, y downwards; a mask is an H x W boolean (or 0/1) array.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HELPERS", "beside", "box", "centre", "helpers_summary", "midpoint", "within"]

SIDES = ("left", "right", "front", "behind")


def _pixels(m) -> tuple[np.ndarray, np.ndarray, int, int]:
    mask = np.asarray(m)
    if mask.ndim != 2:
        raise ValueError(f"a mask must be a 2D array, got shape {tuple(mask.shape)}")
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        raise ValueError("the mask is empty: nothing was segmented")
    height, width = mask.shape
    return xs, ys, width, height


def _point(p) -> tuple[float, float]:
    values = np.asarray(p, dtype=float).reshape(-1)
    if values.size < 2:
        raise ValueError(f"a point needs (x, y), got {p!r}")
    return float(values[0]), float(values[1])


def box(m) -> list[float]:
    """box(m): a mask's 2D box [x_min, y_min, x_max, y_max], normalised."""
    xs, ys, width, height = _pixels(m)
    return [round(float(xs.min()) / width, 3), round(float(ys.min()) / height, 3),
            round(float(xs.max() + 1) / width, 3), round(float(ys.max() + 1) / height, 3)]


def centre(m) -> list[float]:
    """centre(m): the mask pixel nearest the mask's centroid [x, y], a point surely on the object."""
    xs, ys, width, height = _pixels(m)
    nearest = int(np.argmin((xs - xs.mean()) ** 2 + (ys - ys.mean()) ** 2))
    return [round(float(xs[nearest] + 0.5) / width, 3), round(float(ys[nearest] + 0.5) / height, 3)]


def beside(m, side: str, gap: float) -> list[float]:
    """beside(m, side, gap): the point gap beyond the mask's box on side (left, right, front = below, behind = above), clipped to [0.01, 0.99]."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {', '.join(SIDES)}; got {side!r}")
    x0, y0, x1, y1 = box(m)
    gap = float(gap)
    x, y = {"left": (x0 - gap, (y0 + y1) / 2), "right": (x1 + gap, (y0 + y1) / 2),
            "front": ((x0 + x1) / 2, y1 + gap), "behind": ((x0 + x1) / 2, y0 - gap)}[side]
    return [round(min(max(x, 0.01), 0.99), 3), round(min(max(y, 0.01), 0.99), 3)]


def within(p, m, margin: float = 0.02, above: float = 0.1) -> bool:
    """within(p, m, margin=0.02, above=0.1): whether point p lies on the mask's box (x within margin, y from above over its top to its bottom)."""
    x, y = _point(p)
    x0, y0, x1, y1 = box(m)
    return bool(x0 - margin <= x <= x1 + margin and y0 - above <= y <= y1)


def midpoint(a, b) -> list[float]:
    """midpoint(a, b): the point halfway between points a and b."""
    (ax, ay), (bx, by) = _point(a), _point(b)
    return [round((ax + bx) / 2, 3), round((ay + by) / 2, 3)]


#: The helpers put in every sandbox namespace, by name.
HELPERS = {function.__name__: function for function in (box, centre, beside, within, midpoint)}


def helpers_summary() -> str:
    """One line per helper (its signature and what it returns), for the executor's tool description.

    >>> print(helpers_summary().splitlines()[0])
    box(m): a mask's 2D box [x_min, y_min, x_max, y_max], normalised.
    """
    return "\n".join(function.__doc__.strip() for function in HELPERS.values())
