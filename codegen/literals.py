"""C literals that round-trip exactly; NaN and Inf are refused."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["c_float", "c_double", "c_real"]

_F32_MAX = float(np.finfo(np.float32).max)


def _check(value, what):
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what} {v!r} cannot be written as a C literal")
    return v


def _with_point(text: str) -> str:
    # "1" + "f" is not a floating literal in C; "1.0f" is.
    return text if any(ch in text for ch in ".eEn") else text + ".0"


def c_float(value) -> str:
    """float32 literal, ``%.9g`` of the nearest float32 plus ``f``.

    Nine significant digits identify every float32 uniquely, so the C
    compiler reads back exactly ``numpy.float32(value)``.
    """
    v = _check(value, "value")
    if abs(v) > _F32_MAX:
        raise ValueError(f"value {v!r} overflows float32")
    return _with_point("%.9g" % float(np.float32(v))) + "f"


def c_double(value) -> str:
    """double literal, ``%.17g`` (17 digits round-trip every double)."""
    return _with_point("%.17g" % _check(value, "value"))


def c_real(value) -> str:
    """``AJ_R(float literal, double literal)``: the build picks one (aj_map.h)."""
    return f"AJ_R({c_float(value)}, {c_double(value)})"
