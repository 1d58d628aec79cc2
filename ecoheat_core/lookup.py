"""Table lookup shared by the plant and the controllers: scalar on plain floats (no numpy: the
hot path), and one vectorized run of points."""

from __future__ import annotations

import bisect
from typing import Sequence

import numpy as np


def interp_held(x: float, xs: Sequence[float], ys: Sequence[float]) -> float:
    """Piecewise-linear interpolation of ``ys`` over increasing ``xs``, held at the ends."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x) - 1
    return ys[i] + (x - xs[i]) / (xs[i + 1] - xs[i]) * (ys[i + 1] - ys[i])


def interp_held_run(t0: float, dt: float, n: int, xs, ys) -> tuple[float, ...]:
    """``interp_held(t0 + k dt, xs, ys)`` for k = 0 .. n-1, the same values bit for bit, in one
    vectorized pass (a profile's 300 s preview every second). ``xs``, ``ys``: sequences or, to
    skip the conversion, float arrays (``ProfileTarget`` keeps them)."""
    xa, ya = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    if not dt > 0.0 or len(xa) < 2:
        return tuple(float(interp_held(t0 + k * dt, xa, ya)) for k in range(n))
    x = t0 + np.arange(n) * dt  # the scalar path's t0 + k * dt, the same IEEE operations
    i = np.clip(np.searchsorted(xa, x, side="right") - 1, 0, len(xa) - 2)  # last knot <= x
    with np.errstate(divide="ignore", invalid="ignore"):  # only where the ends are held
        mid = ya[i] + (x - xa[i]) / (xa[i + 1] - xa[i]) * (ya[i + 1] - ya[i])
    return tuple(np.where(x <= xa[0], ya[0], np.where(x >= xa[-1], ya[-1], mid)).tolist())
