"""Apply an edited DCM file to a map: which cells changed, refusing anything that does not fit.

The map (a sidecar as plain data) decides what the file must hold: every
table of :data:`codegen.dcm.TABLES`, both axes and every scalar, with the
map's breakpoints and counts. A cell counts as changed when the float32 the
C table would hold changes; unchanged cells keep the map's float64 value, so
exporting and re-importing an untouched file changes nothing.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from codegen.dcm import (_F32_OVERFLOW, AXES, LASH_DERIVED, SCALARS, TABLES, DcmError, law_tables, parse_dcm,
                         table_values)

__all__ = ["CellChange", "apply_dcm", "read_dcm_edits", "EDIT_SUFFIXES"]

#: Suffixes of the edited files a map takes back: DCM, and CDFX (ASAM CDF 2.0).
EDIT_SUFFIXES = (".dcm", ".cdfx")
#: The CDFX instance category of each DCM block kind (how a CDFX file's errors name them).
_CDFX_KIND = {"FESTWERT": "VALUE", "STUETZSTELLENVERTEILUNG": "COM_AXIS", "GRUPPENKENNFELD": "MAP"}

#: Scalars of the map and where the config holds them; ``ts`` is not editable
#: (every table is discretised at it).
_SCALAR_CONFIG = {"torque_min": ("motor", "torque_min"), "torque_max": ("motor", "torque_max"),
                  "K_ff": ("feedforward", "K_ff"), "d_min": ("feedforward", "d_min"),
                  "lash_alpha": ("vehicle", "alpha"), "lash_torque": ("lash", "traversal_torque"),
                  "lash_detect": ("lash", "contact_torque"), "lash_early": ("lash", "early_ratio"),
                  "lash_filter": ("lash", "detection_filter"), "lash_learn": ("lash", "learning_gain"),
                  "lash_side": ("lash", "side_torque"), "lash_floor": ("lash", "impact_request_min")}
#: What each derived backlash scalar follows from (named when an edit of it is refused).
_DERIVED_FROM = {"lash_margin": "lash_alpha and lash.size_tolerance", "lash_alpha_min": "lash_alpha and lash.plausible",
                 "lash_alpha_max": "lash_alpha and lash.plausible", "lash_zone": "lash.plausible and lash.size_tolerance",
                 "lash_confirm": "lash.side_time and ts",
                 "lash_timeout": "lash_alpha, lash_floor and the lash_rate table"}


@dataclass(frozen=True)
class CellChange:
    """One changed value.

    Attributes
    ----------
    table : str
        DCM/A2L object name, e.g. ``thesis_van_K0``.
    mass, gear_ratio : float or None
        Breakpoints of the cell (None for a scalar).
    index : tuple
        ``(i_mass, i_gear)`` into the C table, ``()`` for a scalar.
    old, new : float
        float32 values as the C table holds them before and after.
    """

    table: str
    mass: float | None
    gear_ratio: float | None
    index: tuple
    old: float
    new: float

    def as_dict(self) -> dict:
        return {"table": self.table, "mass": self.mass, "gear_ratio": self.gear_ratio, "index": list(self.index),
                "old": self.old, "new": self.new}


def _f32(a):
    return np.asarray(a, dtype=float).astype(np.float32)


def _same_axis(values, axis):
    return len(values) == len(axis) and bool(np.all(_f32(values) == _f32(axis)))


def _where(source, block):
    """``SOURCE:LINE: KIND NAME`` of a block (a CDFX instance says its own)."""
    return block.where or f"{source}:{block.line}: {block.kind} {block.name}"


def apply_dcm(plain: dict, blocks: dict, source: str = "DCM", cdfx: bool = False) -> tuple[dict, list[CellChange]]:
    """The map with the file's values, and the list of changed cells.

    Parameters
    ----------
    plain : dict
        The map as plain data (a loaded sidecar).
    blocks : dict
        From :func:`codegen.dcm.parse_dcm`.
    source : str
        File name used in error messages.
    cdfx : bool
        The blocks come from a CDFX file (:func:`codegen.cdfx.parse_cdfx`):
        errors name the instance categories (VALUE, COM_AXIS, MAP).

    Returns
    -------
    edited : dict
        A deep copy of ``plain`` with the tables, scalars and the scalars'
        config entries replaced (``hash``, radii and verification untouched:
        the caller re-verifies).
    changes : list of CellChange
        In table order, then mass, then gear.

    Raises
    ------
    DcmError
        One line naming the block and its line: an object the map does not
        have, a block of the wrong kind, axes or counts that differ from the
        map's, units that differ, an edited ``ts``, a missing object.
    """
    name = plain["name"]
    mass = np.asarray(plain["axes"]["mass"], dtype=float)
    gear = np.asarray(plain["axes"]["gear_ratio"], dtype=float)
    expected = {}
    for suffix, unit, _ in SCALARS:
        expected[f"{name}_{suffix}"] = ("FESTWERT", unit)
    for suffix, key, unit, _ in AXES:
        expected[f"{name}_{suffix}"] = ("STUETZSTELLENVERTEILUNG", unit)
    for suffix, key, index, unit, _ in TABLES:
        expected[f"{name}_{suffix}"] = ("GRUPPENKENNFELD", unit)
    law = law_tables(plain)
    for suffix, _, unit, _ in law:
        expected[f"{name}_{suffix}"] = ("GRUPPENKENNFELD", unit)
    shown = (lambda kind: _CDFX_KIND[kind]) if cdfx else (lambda kind: kind)  # noqa: E731
    for bname, block in blocks.items():
        where = _where(source, block)
        if bname not in expected:
            raise DcmError(f"{where}: the map {name} has no such object")
        kind, unit = expected[bname]
        if block.kind != kind:
            raise DcmError(f"{where}: is a {shown(kind)} in the map {name}")
        got = block.units.get("EINHEIT_X" if kind == "STUETZSTELLENVERTEILUNG" else "EINHEIT_W")
        if got is not None and got != unit:
            raise DcmError(f"{where}: unit {got!r}, the map's is {unit!r}")
    for bname, (kind, _) in expected.items():
        if bname not in blocks:
            raise DcmError(f"{source}: {shown(kind)} {bname}: missing (the file must hold every object of the map)")

    for suffix, key, unit, _ in AXES:
        block = blocks[f"{name}_{suffix}"]
        axis = mass if key == "mass" else gear
        if not _same_axis(block.x, axis):
            raise DcmError(f"{_where(source, block)}: breakpoints differ from the map's "
                           f"({len(axis)} values; axes cannot be edited, re-run calib sweep)")
    edited = copy.deepcopy(plain)
    changes: list[CellChange] = []
    derived_edits = {}
    for suffix, unit, _ in SCALARS:
        block = blocks[f"{name}_{suffix}"]
        old = float(plain["scalars"][suffix])
        new = block.values[0][0]
        if np.float32(new) == np.float32(old):
            continue
        if suffix == "ts":
            raise DcmError(f"{_where(source, block)}: the sample time cannot be edited "
                           "(every table is discretised at it; re-run calib sweep)")
        if suffix in LASH_DERIVED:
            derived_edits[suffix] = (block, new)  # allowed only where it is what the edits imply (below)
            continue
        edited["scalars"][suffix] = new
        section, key = _SCALAR_CONFIG[suffix]
        edited["config"][section][key] = new
        changes.append(CellChange(block.name, None, None, (), float(np.float32(old)), float(np.float32(new))))

    def table_block(suffix, old):
        """The file's [mass][gear] values of the table ``suffix`` (checked against the map's axes), and
        where they differ from ``old`` (float32)."""
        block = blocks[f"{name}_{suffix}"]
        where = _where(source, block)
        if (block.nx, block.ny) != (mass.size, gear.size):
            raise DcmError(f"{where}: size {block.nx} x {block.ny}, the map's is {mass.size} x {gear.size}")
        if block.refs.get("SSTX", f"{name}_mass_axis") != f"{name}_mass_axis" or \
                block.refs.get("SSTY", f"{name}_gear_axis") != f"{name}_gear_axis":
            raise DcmError(f"{where}: axes must be {name}_mass_axis (X) and {name}_gear_axis (Y)")
        if not _same_axis(block.x, mass):
            raise DcmError(f"{where}: ST/X differs from the map's mass axis")
        if not _same_axis(block.y, gear):
            raise DcmError(f"{where}: ST/Y differs from the map's gear axis")
        new = np.asarray(block.values, dtype=float).T  # rows are ST/Y (gear): transpose to [mass][gear]
        return block, new, _f32(new) != _f32(old)

    law_edits = []
    for suffix, old, _, _ in law:
        block, new, diff = table_block(suffix, old)
        if diff.any():
            law_edits.append((suffix, block, new, diff, old))
    for suffix, key, index, unit, _ in TABLES:
        old = table_values(plain, key, index)
        block, new, diff = table_block(suffix, old)
        if not diff.any():
            continue
        arr = np.asarray(edited[key], dtype=float)
        target = arr[(Ellipsis, *index)] if index else arr
        target[diff] = new[diff]
        edited[key] = arr.tolist()
        for a, b in zip(*np.nonzero(diff)):
            changes.append(CellChange(block.name, float(mass[a]), float(gear[b]), (int(a), int(b)),
                                      float(np.float32(old[a, b])), float(np.float32(new[a, b]))))
    # The derived backlash scalars follow the lash scalars and the lash_rate table: recomputed
    # when one of those (or a derived value itself) was edited.
    moved = {f"{name}_{s}" for s in _SCALAR_CONFIG if s.startswith("lash_")} | {f"{name}_lash_rate"}
    if derived_edits or any(c.table in moved for c in changes):
        changes += _derived_scalars(plain, edited, derived_edits, source)
    if law_edits:
        changes += _edited_law(edited, law_edits, source)
    return edited, changes


#: The ECU's band of each kind of law object (``calib.map_bands.LAW_BANDS``) and its macro in aj_loop.h.
_LAW_BAND = {"period": ("ff_period", "AJ_B_FF_PERIOD"), "slope": ("ff_slope", "AJ_B_FF_SLOPE"),
             "tap": ("ff_tap", "AJ_B_FF_TAP")}


def _edited_law(edited: dict, law_edits: list, source: str) -> list[CellChange]:
    """Write the edited law cells into ``edited["feedforward_law"]`` and check them as the ECU and the
    sidecar do; the classes an edit touched get status 4 (:data:`calib.feedforward_map.STATUS`).

    Each edited value must lie in its object's band (``aj_loop.h`` ``AJ_B_FF_*``); the taps of every
    edited class must still sum to 1 within :data:`calib.feedforward_map.EDITED_TAP_SUM_TOL` (a law's
    steady state is the request: edit two taps, not one) and keep the filter's step response (the taps'
    partial sums) in its band to the same precision; then the whole law must pass the sidecar's rules
    (:func:`calib.feedforward_map.parse_law_map`). An edited period moves the class bounds at its
    point: every class there that runs a law gets status 4 (at a point where none does, the period has
    no effect and its edit is refused).

    Raises
    ------
    DcmError
        One line naming the block, the cell and the rule.
    """
    from calib.feedforward_law import STEP_RESPONSE, TAPS
    from calib.feedforward_map import EDITED, EDITED_TAP_SUM_TOL, FEEDBACKS, RUNS_LAW, parse_law_map, tap_rule_break
    from calib.map_bands import LAW_BANDS

    name = edited["name"]
    mass, gear = edited["axes"]["mass"], edited["axes"]["gear_ratio"]
    law = edited["feedforward_law"]
    changes, touched = [], set()
    for suffix, block, new, diff, old in law_edits:
        # ff_law_period | ff_law_<fb>_slope_c<k> | ff_law_<fb>_tap_c<k>_<jj>
        parts = suffix.split("_")
        kind = "period" if suffix == "ff_law_period" else parts[3]
        band, macro = _LAW_BAND[kind]
        lo, hi = LAW_BANDS[band]
        for a, b in zip(*np.nonzero(diff)):
            a, b, value = int(a), int(b), float(new[a, b])
            at = f"{_where(source, block)}: mass {mass[a]:g} kg, gear {gear[b]:g}"
            if not lo <= value <= hi:
                raise DcmError(f"{at}: {value:.9g} is outside [{lo:g}, {hi:g}] (the ECU's band, {macro})")
            if kind == "period":
                # The period sets the class bounds at the point: each class there that runs a law is
                # edited (a class keeping the rate limiter runs it whatever its bounds).
                law["shuffle_period"][a][b] = value
                runs = [(fb, k) for fb in FEEDBACKS for k, st in enumerate(law[fb]["status"][a][b]) if st in RUNS_LAW]
                if not runs:
                    raise DcmError(f"{at}: no class at this point runs a law (each keeps the rate limiter), so "
                                   "the period has no effect here: leave it as it is")
                for fb, k in runs:
                    law[fb]["status"][a][b][k] = EDITED
            else:
                fb, k = parts[2], int(parts[4][1:])
                arr = law[fb]
                if kind == "slope":
                    arr["slope_factor"][a][b][k] = value
                else:
                    arr["taps"][a][b][k][int(parts[5])] = value
                touched.add((fb, a, b, k))
            changes.append(CellChange(block.name, float(mass[a]), float(gear[b]), (a, b),
                                      float(np.float32(old[a, b])), float(np.float32(value))))
    lo, hi = STEP_RESPONSE
    for fb, a, b, k in sorted(touched):
        law[fb]["status"][a][b][k] = EDITED
        broken = tap_rule_break(law[fb]["taps"][a][b][k], EDITED_TAP_SUM_TOL)
        if broken is None:
            continue
        _, n, value = broken
        at = f"{name}_ff_law_{fb}_tap_c{k}_*: mass {mass[a]:g} kg, gear {gear[b]:g}"
        if n == TAPS - 1:
            raise DcmError(f"{source}: {at}: the taps of class {k} sum to {value:.9g}; they must sum to 1 "
                           f"(within {EDITED_TAP_SUM_TOL:g}: the law settles at the request; change another tap too)")
        raise DcmError(f"{source}: {at}: the filter's step response leaves [{lo:g}, {hi:g}]: the sum of taps "
                       f"00 .. {n:02d} is {value:.9g}")
    try:
        parse_law_map(law, (len(mass), len(gear)), source)
    except ValueError as exc:
        raise DcmError(str(exc)) from None
    return changes


def _derived_scalars(plain, edited, derived_edits, source) -> list[CellChange]:
    """The derived backlash scalars of the edited config, and the refusal of a derived value the edits do not imply.

    An untouched derived value follows what it derives from (an edited
    ``lash_alpha`` moves ``lash_margin``, the plausible band and the gap-phase
    bound with it); a derived value changed in the file must equal that.
    """
    from calib.config import parse_config
    from calib.errors import CalibError
    from calib.lash import lash_scalars

    name = plain["name"]
    try:
        config = parse_config(edited["config"], f"{source}: edited scalars")
    except CalibError as exc:
        raise DcmError(exc.problems[0]) from None
    lash_rate = np.asarray(edited["lash_rate"], dtype=float)
    if not float(np.min(lash_rate)) > 0.0:
        # The gap-phase bound divides by the slowest approach: a cell at or below 0 has none.
        a, b = np.unravel_index(int(np.argmin(lash_rate)), lash_rate.shape)
        raise DcmError(f"{source}: {name}_lash_rate: cell [{a}][{b}] is {float(np.float32(lash_rate[a, b])):.9g}; the "
                       "approach speed per sqrt(N m) must be above 0 (the gap-phase bound lash_timeout follows it)")
    derived = lash_scalars(config, lash_rate)
    out = []
    for suffix in LASH_DERIVED:
        old, new = float(plain["scalars"][suffix]), float(derived[suffix])
        if not (math.isfinite(new) and abs(new) < _F32_OVERFLOW):
            raise DcmError(f"{source}: {name}_{suffix}: the edited values make it {new:.6g}, beyond a float32 "
                           f"(it derives from {_DERIVED_FROM[suffix]})")
        if suffix in derived_edits:
            block, wanted = derived_edits[suffix]
            if np.float32(wanted) != np.float32(new):
                raise DcmError(f"{_where(source, block)}: derived from {_DERIVED_FROM[suffix]} "
                               f"({float(np.float32(new)):.9g} with the edited values): not editable; edit what it "
                               "derives from")
        if np.float32(new) != np.float32(old):
            edited["scalars"][suffix] = new
            out.append(CellChange(f"{name}_{suffix}", None, None, (), float(np.float32(old)), float(np.float32(new))))
    return out


def read_dcm_edits(path, plain: dict) -> tuple[dict, list[CellChange]]:
    """:func:`apply_dcm` of the DCM or CDFX file at ``path`` (by suffix; read errors are one line too)."""
    source = str(path)
    what = "CDFX" if source.lower().endswith(".cdfx") else "DCM"
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise DcmError(f"{source}: no such file") from None
    except OSError as exc:
        raise DcmError(f"{source}: cannot read the {what} file: {exc}") from None
    # A CDFX file by its suffix, or by being XML (a tool may save it as .xml); the XML parser
    # decodes it as its declaration says (tools write ISO-8859-1 as well as UTF-8).
    if what == "CDFX" or raw.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"<") or raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        from codegen.cdfx import parse_cdfx

        return apply_dcm(plain, parse_cdfx(raw, source), source, cdfx=True)
    try:
        text = raw.decode("utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise DcmError(f"{source}: cannot read the DCM file: {exc}") from None
    return apply_dcm(plain, parse_dcm(text, source), source)
