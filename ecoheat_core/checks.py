"""The one finiteness check of values that cross a boundary (sensors, previews, commands)."""

from __future__ import annotations

import math


def finite(*xs) -> bool:
    """All of ``xs`` are finite numbers (``math.isfinite`` refuses what is not a number: a
    ``None``, a string, a NaN, an infinity all give ``False``)."""
    try:
        return all(map(math.isfinite, xs))
    except TypeError:
        return False
