"""C literals that round-trip exactly; NaN and Inf are refused.

Two forms with the same output: one value at a time (:func:`c_float`,
:func:`c_double`, :func:`c_real`: the Jinja filters of the few scalars) and
a whole array at once (:func:`c_float_array`, :func:`c_double_array`,
:func:`c_real_array`: the map's tables, 16 values per grid point and record
set, so 320k literals for a 100 x 100 grid). The array forms check every
value with NumPy, round to float32 in one cast and format with one ``%``
over all values, so they spend no Python call per value; they give the same
strings, and refuse the same first bad value with the same message, as the
per-value forms (``tests/test_codegen_c.py`` compares them).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["c_float", "c_double", "c_real", "c_float_array", "c_double_array", "c_real_array"]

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


# --- whole arrays ------------------------------------------------------------------

def _checked(values, float32: bool) -> np.ndarray:
    """``values`` as a flat float64 array (C order); the per-value error of the first bad one."""
    v = np.asarray(values, dtype=float).ravel()
    bad = ~np.isfinite(v)
    if float32:
        with np.errstate(invalid="ignore"):
            bad |= np.abs(v) > _F32_MAX
    if bad.any():
        first = float(v[int(np.argmax(bad))])
        _check(first, "value")
        raise ValueError(f"value {first!r} overflows float32")
    return v


def _format(fmt: str, values: np.ndarray) -> list[str]:
    """``_with_point(fmt % x)`` for every x, with one ``%`` over the whole array."""
    if values.size == 0:
        return []
    texts = ((fmt + "\0") * values.size % tuple(values.tolist())).split("\0")[:-1]
    return [t if "." in t or "e" in t else t + ".0" for t in texts]  # finite: never "E" or "n"


def c_float_array(values) -> list[str]:
    """:func:`c_float` of every value of an array (flattened in C order)."""
    v = _checked(values, float32=True)
    return [t + "f" for t in _format("%.9g", v.astype(np.float32).astype(float))]


def c_double_array(values) -> list[str]:
    """:func:`c_double` of every value of an array (flattened in C order)."""
    return _format("%.17g", _checked(values, float32=False))


def c_real_array(values) -> list[str]:
    """:func:`c_real` of every value of an array (flattened in C order)."""
    v = _checked(values, float32=True)
    f32 = _format("%.9g", v.astype(np.float32).astype(float))
    f64 = _format("%.17g", v)
    return [f"AJ_R({a}f, {b})" for a, b in zip(f32, f64)]
