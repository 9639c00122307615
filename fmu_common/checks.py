"""Plain value checks shared by the kernels' parameter classes (no pythonfmu, no numpy)."""
from __future__ import annotations

import math
import numbers


def finite_number(value) -> bool:
    """A real number (not a bool; numpy scalars count) that is finite as a float; huge
    integers are not."""
    if isinstance(value, bool) or type(value).__name__ == "bool_" or not isinstance(value, numbers.Real):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def all_finite(values) -> bool:
    """All of `values` are finite numbers (a per-step check in one C-level pass; the caller
    names the culprit on the slow path)."""
    try:
        return all(map(math.isfinite, values))
    except TypeError:
        return False
