"""Scalar table lookup shared by the plant and the controllers (plain floats, no numpy: hot path)."""

from __future__ import annotations

import bisect
from typing import Sequence


def interp_held(x: float, xs: Sequence[float], ys: Sequence[float]) -> float:
    """Piecewise-linear interpolation of ``ys`` over increasing ``xs``, held at the ends."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x) - 1
    return ys[i] + (x - xs[i]) / (xs[i + 1] - xs[i]) * (ys[i + 1] - ys[i])


def interp_held_run(t0: float, dt: float, n: int, xs: Sequence[float], ys: Sequence[float]) -> tuple[float, ...]:
    """``interp_held(t0 + k dt, xs, ys)`` for k = 0 .. n-1, the same values, with one search for
    the whole run of increasing points (dt > 0) instead of one per point."""
    if not dt > 0.0:
        return tuple(interp_held(t0 + k * dt, xs, ys) for k in range(n))
    last = len(xs) - 1
    out = []
    i = None
    for k in range(n):
        x = t0 + k * dt
        if x <= xs[0]:
            out.append(ys[0])
        elif x >= xs[-1]:
            out.append(ys[-1])
        else:
            if i is None:
                i = bisect.bisect_right(xs, x) - 1
            while i + 1 < last and xs[i + 1] <= x:  # i: the last knot at or before x
                i += 1
            out.append(ys[i] + (x - xs[i]) / (xs[i + 1] - xs[i]) * (ys[i + 1] - ys[i]))
    return tuple(out)
