"""Deterministic JSON of a map dataset and its content hash."""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

import numpy as np

__all__ = ["to_plain", "content_hash", "sidecar_text"]


def to_plain(obj: Any, where: str = "") -> Any:
    """NumPy arrays and scalars to lists and Python numbers, refusing NaN/Inf.

    Raises
    ------
    ValueError
        Naming the key path of the first non-finite number.
    """
    if isinstance(obj, dict):
        return {str(k): to_plain(v, f"{where}.{k}" if where else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f":
            # A float array is checked and converted by NumPy (a 100 x 100 map holds
            # 300k values); the error names the same first element, in C order.
            bad = ~np.isfinite(obj)
            if bad.any():
                index = tuple(int(i) for i in np.argwhere(bad)[0])
                path = where + "".join(f"[{i}]" for i in index)
                raise ValueError(f"{path} is {float(obj[index])!r}: NaN and Inf are never written")
            return obj.tolist()
        return to_plain(obj.tolist(), where)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            raise ValueError(f"{where} is {v!r}: NaN and Inf are never written")
        return v
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"{where}: cannot serialise {type(obj).__name__}")


def content_hash(plain: dict) -> str:
    """SHA-256 (hex) of the canonical JSON of ``plain`` without its ``hash`` key."""
    body = {k: v for k, v in plain.items() if k != "hash"}
    canon = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canon.encode("utf-8")).hexdigest()


def sidecar_text(plain: dict) -> str:
    """The ``<name>.json`` sidecar text: ``plain`` plus ``hash``, stable layout."""
    data = dict(plain)
    data["hash"] = content_hash(plain)
    return json.dumps(data, indent=1, allow_nan=False) + "\n"
