"""Values read from a map sidecar: one rule for every array (numbers, shape, finite)."""

from __future__ import annotations

import numpy as np

__all__ = ["checked_array"]


def checked_array(value, where: str, shape, source: str) -> np.ndarray:
    """``value`` as a float array of ``shape`` (None: any one-dimensional), every element finite.

    Raises
    ------
    ValueError
        ``"<source>: <where> ..."``: not numbers, the wrong shape, or a non-finite value.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: {where} is not an array of numbers") from None
    if (arr.ndim != 1) if shape is None else (arr.shape != shape):
        expected = "one dimension" if shape is None else shape
        raise ValueError(f"{source}: {where} has shape {arr.shape}, expected {expected}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{source}: {where} holds a non-finite value")
    return arr
