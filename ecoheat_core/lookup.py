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
