"""Input checks shared by the parameter constructors: errors that name the value and range."""

from __future__ import annotations

import math

__all__ = ["checked_float"]


def checked_float(name: str, value, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False,
                  unit: str = "", allow_inf: bool = False) -> float:
    """``float(value)`` if it lies in the range, else a ``ValueError`` naming it and the range.

    ``lo_open``/``hi_open`` exclude the bounds; ``allow_inf`` admits ``+inf`` (e.g. "no bound").
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    lo_ok = v > lo if lo_open else v >= lo
    hi_ok = v < hi if hi_open else v <= hi
    finite_ok = math.isfinite(v) or (allow_inf and v == math.inf)
    if not (finite_ok and lo_ok and hi_ok):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        allowed = f"{lb}{lo:g}, {hi:g}{rb} {unit}".rstrip()
        raise ValueError(f"{name}: got {value!r}, allowed range {allowed}")
    return v
