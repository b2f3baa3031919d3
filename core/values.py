"""Checks of numbers read from user files (configs, recipes, datasets)."""
from __future__ import annotations

import math


def is_int(v) -> bool:
    """An integer, not a bool (JSON's true is not a count)."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_finite_number(v) -> bool:
    """A real, finite int or float (not a bool); ints too large for a float are not."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False
