"""The map record prepared for the templates, from the field table.

The templates format what this module hands them and decide nothing: the
record layout of ``aj_record.h`` (:func:`record_layout`) and, per record set
and grid point, the values in record order with their comment text
(:func:`record_sets`). The layout is :data:`calib.map_record.RECORD_FIELDS`;
what an LQR record holds is :mod:`calib.controllers`.
"""

from __future__ import annotations

from calib.controllers import MAP_KINDS, record_source
from calib.map_dataset import MapDataset
from calib.map_record import POINT_LEN, RECORD_FIELDS, RECORD_USED, pack_records
from codegen.literals import c_real, c_real_array

__all__ = ["record_layout", "record_sets"]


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
    return {"point_len": POINT_LEN, "offsets": [(f"AJ_P_{f.name.upper()}", f.offset) for f in RECORD_FIELDS],
            "comment": comment, "lo": lo, "hi": hi}


def _units_line() -> str:
    """``A -, s, 1/s, -; B and F0 rad/N m, ...``: consecutive fields with the same units share one entry."""
    groups: list[tuple[list[str], str]] = []
    for f in RECORD_FIELDS:
        if f.c_units is None:
            continue
        if groups and groups[-1][1] == f.c_units:
            groups[-1][0].append(f.name)
        else:
            groups.append(([f.name], f.c_units))
    return "; ".join(f"{' and '.join(names)} {units}" for names, units in groups) + "."


def record_sets(dataset: MapDataset) -> list[dict]:
    """Every record set of a map, prepared for ``map.c.j2``.

    Returns
    -------
    list of dict
        One per :data:`~calib.controllers.MAP_KINDS`, in that order: ``kind``;
        ``comment``, the lines of the comment above the array; ``planes``, per
        mass breakpoint ``{"mass": kg, "points": [...]}`` with, per gear ratio,
        ``{"gear": -, "lines": [text, ...]}``: the record's values in record
        order as ``AJ_R(float, double)`` literals (:func:`codegen.literals.c_real`),
        one comma-separated text per field and one for the padding.

    Raises
    ------
    ValueError
        A value that cannot be written as a literal (NaN, Inf, beyond float32).

    Notes
    -----
    Every literal of a record set is formatted in one call
    (:func:`codegen.literals.c_real_array`), not one filter call per value in
    the template: a 100 x 100 grid has 320k of them.
    """
    sets = []
    for kind in MAP_KINDS:
        sources = {f.table: record_source(kind, f.table) for f in RECORD_FIELDS}
        labels = [c.c_label(sources[f.table] if isinstance(sources[f.table], str) else f.table)
                  for f in RECORD_FIELDS for c in f.components] + ["0"] * (POINT_LEN - RECORD_USED)
        comment = [f"{kind} points [mass][gear], each", "{ " + ", ".join(labels) + " }:", _units_line()]
        gamma = sources["gamma"]
        if not isinstance(gamma, str):
            comment.append(f"gamma = {gamma:g}: filter pole 1 + gamma = {1.0 + gamma:g}, the LQR law.")
        records = pack_records(dataset.tables(kind))
        literals = c_real_array(records)  # C order: point by point, POINT_LEN each
        bounds = [(f.offset, f.offset + f.length) for f in RECORD_FIELDS] + [(RECORD_USED, POINT_LEN)]
        n_gear = len(dataset.gear_axis)
        planes = []
        for a, m in enumerate(dataset.mass_axis):
            points = []
            for b, g in enumerate(dataset.gear_axis):
                base = (a * n_gear + b) * POINT_LEN
                points.append({"gear": float(g),
                               "lines": [", ".join(literals[base + lo:base + hi]) for lo, hi in bounds]})
            planes.append({"mass": float(m), "points": points})
        sets.append({"kind": kind, "comment": comment, "planes": planes})
    return sets
