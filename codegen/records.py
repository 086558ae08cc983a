"""The map record prepared for the templates, from the field table.

The templates format what this module hands them and decide nothing: the
record layout of ``aj_record.h`` (:func:`record_layout`) and the map's
calibration tables, one contiguous ``[mass][gear]`` table per record value,
shared by the record sets where they hold the same values, with the tables
each record set's ``aj_map_t`` points at (:func:`table_sets`). The layout is
:data:`calib.map_record.RECORD_FIELDS`; what an LQR record holds is
:mod:`calib.controllers`; the table names are the DCM's
(:data:`codegen.dcm.TABLES`), so the C array, the A2L MAP, the DCM and the
CDFX name a table alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.controllers import MAP_KINDS, record_source
from calib.map_dataset import MapDataset
from calib.map_record import POINT_LEN, RECORD_FIELDS, RECORD_USED, RecordField
from codegen.dcm import TABLES
from codegen.literals import c_real, c_real_array

__all__ = ["record_layout", "TableSpec", "TABLE_SPECS", "KIND_TABLES", "TABLE_OWNER", "table_sets"]


def _dims(field) -> str:
    return field.name + "".join(f"[{n}]" for n in field.shape)


def record_layout() -> dict:
    """Context of ``aj_record.h``.

    Returns
    -------
    dict
        ``point_len``; ``offsets``, ``(macro, offset)`` per field; ``comment``,
        one line per field (name and shape, description, units) and one for
        the padding; ``lo``, ``hi``: the C literals of every value's band,
        in record order (the padding's band is [0, 0]).
    """
    lo, hi = [], []
    for f in RECORD_FIELDS:
        lo += [c_real(f.bounds[0])] * f.length
        hi += [c_real(f.bounds[1])] * f.length
    lo += [c_real(0.0)] * (POINT_LEN - RECORD_USED)
    hi += [c_real(0.0)] * (POINT_LEN - RECORD_USED)
    width = max(len(_dims(f)) for f in RECORD_FIELDS) + 2
    comment = [f"{_dims(f):<{width}}{f.description}; {', '.join(c.unit for c in f.components)}"
               for f in RECORD_FIELDS]
    comment.append(f"{f'{POINT_LEN - RECORD_USED} zeros':<{width}}padding to {POINT_LEN} values")
    return {"point_len": POINT_LEN, "n_tables": RECORD_USED,
            "offsets": [(f"AJ_P_{f.name.upper()}", f.offset) for f in RECORD_FIELDS],
            "comment": comment, "lo": lo, "hi": hi}


@dataclass(frozen=True)
class TableSpec:
    """One calibration table of a map: one value of the record over the grid.

    Attributes
    ----------
    suffix : str
        Name after ``<name>_``: the C array ``<name>_<suffix>``, the A2L MAP,
        the DCM ``GRUPPENKENNFELD`` and the CDFX instance (one name in all).
    field : RecordField
        The record field it is a value of.
    position : int
        Index of the value in the field (row-major over ``field.shape``).
    source : str or float
        Design table it is read from (:func:`calib.controllers.record_source`),
        or the constant every cell holds (an LQR map's gamma).
    unit : str
    description : str
    """

    suffix: str
    field: RecordField
    position: int
    source: object
    unit: str
    description: str

    @property
    def constant(self) -> bool:
        """The table holds one constant (not editable: it is what makes the map the LQR law)."""
        return not isinstance(self.source, str)

    def values(self, dataset: MapDataset, kind: str) -> np.ndarray:
        """The ``[mass][gear]`` table (float64) of the ``kind`` record set."""
        table = np.asarray(getattr(dataset.tables(kind), self.field.table), dtype=float)
        grid = table.shape[:2]
        return table.reshape(grid + (self.field.length,))[..., self.position]


#: Literals per line of a C table row.
_PER_LINE = 4


def _table_layout() -> tuple:
    """(every table once, in C order; per kind the suffix of each used record value)."""
    dcm = {(key, tuple(index)): (suffix, unit, text) for suffix, key, index, unit, text in TABLES}
    specs, per_kind = {}, {}
    for kind in MAP_KINDS:
        names = []
        for f in RECORD_FIELDS:
            source = record_source(kind, f.table)
            for i, c in enumerate(f.components):
                index = tuple(int(j) for j in np.unravel_index(i, f.shape)) if f.shape else ()
                if isinstance(source, str):
                    suffix, unit, text = dcm[(source, index)]
                else:
                    suffix, unit, text = (f"{kind}_{c.name}", c.unit,
                                             f"{kind.upper()} {f.description}: {source:g} in every cell (not editable)")
                specs.setdefault(suffix, TableSpec(suffix, f, i, source, unit, text))
                names.append(suffix)
        per_kind[kind] = tuple(names)
    return tuple(specs.values()), per_kind


#: Every calibration table of a map, each once; and per record set (:data:`~calib.controllers.MAP_KINDS`)
#: the suffixes of its record values in record order (the ``tables`` of its ``aj_map_t``). The model,
#: observer and backlash tables are shared by both record sets.
TABLE_SPECS, KIND_TABLES = _table_layout()
#: The record set each table's values are taken from: the first that reads it (a shared table holds the
#: same values in both).
TABLE_OWNER = {t.suffix: next(k for k in MAP_KINDS if t.suffix in KIND_TABLES[k]) for t in TABLE_SPECS}


def table_sets(dataset: MapDataset) -> dict:
    """The calibration tables of a map, prepared for ``map.c.j2`` / ``map.h.j2``.

    Returns
    -------
    dict
        ``tables``: one per :data:`TABLE_SPECS` entry, ``{"suffix", "comment",
        "rows"}``, ``rows`` one per mass breakpoint ``{"mass": kg, "line":
        text}`` with the gear ratios' values as ``AJ_R(float, double)``
        literals (:func:`codegen.literals.c_real`); ``maps``: per record set
        ``{"kind", "tables": [suffix, ...]}`` in record order.

    Raises
    ------
    ValueError
        A value that cannot be written as a literal (NaN, Inf, beyond float32).

    Notes
    -----
    Every literal of a table is formatted in one call
    (:func:`codegen.literals.c_real_array`), not one filter call per value in
    the template: a 100 x 100 grid has 320k of them.
    """
    n_gear = len(dataset.gear_axis)
    tables = []
    for spec in TABLE_SPECS:
        literals = c_real_array(spec.values(dataset, TABLE_OWNER[spec.suffix]))
        users = [k for k in MAP_KINDS if spec.suffix in KIND_TABLES[k]]
        comment = f"{spec.description}; {spec.unit} ({' and '.join(users)} map{'s' if len(users) > 1 else ''})"
        rows = [{"mass": float(m), "line": ",\n      ".join(
                    ", ".join(literals[a * n_gear + b:a * n_gear + min(b + _PER_LINE, n_gear)])
                    for b in range(0, n_gear, _PER_LINE))}
                for a, m in enumerate(dataset.mass_axis)]
        tables.append({"suffix": spec.suffix, "comment": comment, "rows": rows})
    return {"tables": tables, "maps": [{"kind": k, "tables": list(KIND_TABLES[k])} for k in MAP_KINDS]}
