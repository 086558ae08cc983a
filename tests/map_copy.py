"""A writable copy of a built map for the tests of aj_init's map rules.

A map's calibration data are its contiguous tables (``aj_map_t.tables``, one
per value of the loop's record); ``aj_init`` packs them into the RAM records
``aj_map_t.points``. The copy has its own axes, tables and records, so a test
can break one value (addressed as in the packed records: point-major, value
``e`` of point ``k`` at ``k * POINT_LEN + e``) and hand the copy to aj_init.
"""

from __future__ import annotations

import ctypes

from calib.map_record import POINT_LEN, RECORD_USED

__all__ = ["writable_map", "set_record_value", "record_values"]


def writable_map(lib, kind: str = "empc"):
    """``(map, arrays)``: a ctypes copy of ``lib.maps[kind]`` and the arrays it points at
    (``mass_axis``, ``gear_axis``, ``tables``: one ctypes array per table, ``points``: the RAM records)."""
    real, src = lib.real, lib.maps[kind]
    m = lib.Map.from_buffer_copy(src)
    n = m.n_mass * m.n_gear
    arrays = {"mass_axis": (real * m.n_mass)(*src.mass_axis[:m.n_mass]),
              "gear_axis": (real * m.n_gear)(*src.gear_axis[:m.n_gear]),
              "points": (real * (n * POINT_LEN))(),
              "tables": [(real * n)(*src.tables[e][:n]) for e in range(RECORD_USED)]}
    for key in ("mass_axis", "gear_axis", "points"):
        setattr(m, key, ctypes.cast(arrays[key], type(getattr(m, key))))
    for e, table in enumerate(arrays["tables"]):
        m.tables[e] = ctypes.cast(table, ctypes.POINTER(real))
    return m, arrays


def set_record_value(arrays, index: int, value: float) -> None:
    """Set value ``index`` of the point-major record view (negative counts from the end) in its table."""
    n = len(arrays["tables"][0])
    k, e = divmod(index % (n * POINT_LEN), POINT_LEN)
    if e >= RECORD_USED:
        raise IndexError(f"record value {e} is padding, not a table")
    arrays["tables"][e][k] = value


def record_values(arrays) -> list[float]:
    """Every table value in the point-major record view (padding as 0.0)."""
    n = len(arrays["tables"][0])
    return [arrays["tables"][e][k] if e < RECORD_USED else 0.0 for k in range(n) for e in range(POINT_LEN)]
