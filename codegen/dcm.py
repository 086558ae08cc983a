"""DCM calibration-data files (KONSERVIERUNG_FORMAT 2.0): write a map, parse an edited one.

A DCM file is how calibration tools (INCA, CANape, asammdf's tools) exchange
values. One map becomes:

* ``STUETZSTELLENVERTEILUNG <name>_mass_axis`` (kg) and ``<name>_gear_axis`` (-);
* one ``GRUPPENKENNFELD <name>_<table>`` per calibratable table
  (:data:`TABLES`), X = mass, Y = gear ratio, over those two axes;
* one ``FESTWERT <name>_<scalar>`` per scalar (:data:`SCALARS`).

Every number is the float32 the C tables hold, printed with ``%.9g``: nine
significant digits identify every float32, so ``float32(float(text))`` is
exactly the C value. The parser is written here (not ``dcmreader``) because
an edited file must be refused with the block and line of the first problem,
and ``dcmreader`` logs and continues on wrong counts, keys rows by axis value
(so repeated breakpoints collapse) and configures the root logger on import.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from calib.errors import ConfigError

__all__ = ["TABLES", "SCALARS", "LASH_SCALARS", "LASH_DERIVED", "AXES", "DcmError", "DcmBlock", "dcm_text", "parse_dcm", "f32_text", "f32_texts",
           "table_values", "law_tables", "LAW_NOTE", "LAW_HEADER"]

#: Calibratable tables: (suffix, sidecar key, index into the per-point array, unit, description).
#: The eMPC map's K and gamma, the LQR map's K, and the model tables both maps share.
TABLES = (
    ("A00", "A", (0, 0), "-", "discrete state matrix A[0][0]"),
    ("A01", "A", (0, 1), "s", "discrete state matrix A[0][1]"),
    ("A10", "A", (1, 0), "1/s", "discrete state matrix A[1][0]"),
    ("A11", "A", (1, 1), "-", "discrete state matrix A[1][1]"),
    ("B0", "B", (0,), "rad/(N m)", "input vector B[0]"),
    ("B1", "B", (1,), "rad/(s N m)", "input vector B[1]"),
    ("F0_0", "F0", (0,), "rad/(N m)", "reference gain (I - A)^-1 B [0]"),
    ("F0_1", "F0", (1,), "rad/(s N m)", "reference gain (I - A)^-1 B [1]"),
    ("K0", "K", (0,), "N m/rad", "eMPC feedback gain on the shaft twist"),
    ("K1", "K", (1,), "N m s/rad", "eMPC feedback gain on the twist rate"),
    ("gamma", "gamma", (), "-", "eMPC filter constant, pole 1 + gamma"),
    ("L0", "L", (0,), "s", "observer gain L[0], predictor form (Eq. 45)"),
    ("L1", "L", (1,), "-", "observer gain L[1], predictor form (Eq. 45)"),
    ("K_lqr0", "K_lqr", (0,), "N m/rad", "LQR feedback gain on the shaft twist"),
    ("K_lqr1", "K_lqr", (1,), "N m s/rad", "LQR feedback gain on the twist rate"),
    ("lash_gain", "lash_gain", (), "N m s/rad", "empc_lash: motor torque per rad/s of relative speed in one sample"),
    ("lash_speed", "lash_speed", (), "rad/s", "empc_lash: approach speed, impact_torque / sqrt(k J_eq)"),
    ("lash_rate", "lash_rate", (), "rad/(s sqrt(N m))", "empc_lash: approach speed per square root of the request"),
)

#: The backlash scalars of ``empc_lash`` (``aj_map_t`` members ``lash_*``): (suffix, unit, description).
#: Those in :data:`LASH_DERIVED` follow from the others and the config (read-only in the A2L; an
#: edit of them is refused, an edit of what they follow from recomputes them).
LASH_SCALARS = (
    ("lash_alpha", "rad", "empc_lash: half backlash gap the map assumes (vehicle.alpha)"),
    ("lash_torque", "N m", "empc_lash: most motor torque used in the gap (lash.traversal_torque)"),
    ("lash_detect", "N m", "empc_lash: contact when the filtered shaft-torque estimate exceeds this (lash.contact_torque)"),
    ("lash_early", "-", "empc_lash: approach speed factor in the early zone (lash.early_ratio)"),
    ("lash_filter", "-", "empc_lash: gain of the contact detector's filter per sample (lash.detection_filter)"),
    ("lash_learn", "-", "empc_lash: weight of a measured gap on the learnt size (lash.learning_gain)"),
    ("lash_side", "N m", "empc_lash: motor torque whose twist makes the contact side known (lash.side_torque)"),
    ("lash_floor", "N m", "empc_lash: smallest request the approach speed is computed for (lash.impact_request_min)"),
    ("lash_margin", "rad", "empc_lash: approach band half width before a gap is learnt, 2 size_tolerance alpha (derived)"),
    ("lash_alpha_min", "rad", "empc_lash: smallest plausible half gap, lash.plausible[0] alpha (derived)"),
    ("lash_alpha_max", "rad", "empc_lash: largest plausible half gap, lash.plausible[1] alpha (derived)"),
    ("lash_zone", "-", "empc_lash: early zone depth per unit of margin (derived)"),
    ("lash_confirm", "samples", "empc_lash: the side test must hold this long, lash.side_time / ts (derived)"),
    ("lash_timeout", "samples", "empc_lash: longest gap phase, the bound of docs/empc_lash.md (derived)"),
)
#: Backlash scalars computed from the others and the config (:func:`calib.lash.lash_scalars`).
LASH_DERIVED = ("lash_margin", "lash_alpha_min", "lash_alpha_max", "lash_zone", "lash_confirm", "lash_timeout")

#: Scalars: (suffix, unit, description).
SCALARS = (
    ("ts", "s", "sample time the tables were designed for"),
    ("torque_min", "N m", "motor torque limit, lower"),
    ("torque_max", "N m", "motor torque limit, upper"),
    ("K_ff", "N m^0.5/s", "feedforward rate gain (Eq. 21)"),
    ("d_min", "N m", "floor of |d| in the feedforward rate"),
    *LASH_SCALARS,
)

#: Axes: (suffix, sidecar axes key, unit, description).
AXES = (
    ("mass_axis", "mass", "kg", "vehicle mass breakpoints"),
    ("gear_axis", "gear_ratio", "-", "gear ratio breakpoints"),
)

_PER_LINE = 6
#: Smallest magnitude that rounds to float32 infinity (2^128 - 2^103): anything below is a finite float32.
_F32_OVERFLOW = 2.0 ** 128 - 2.0 ** 103


class DcmError(ConfigError):
    """A DCM file that cannot be applied: one line naming file, line and block."""


@dataclass
class DcmBlock:
    """One parsed block.

    Attributes
    ----------
    kind : str
        ``FESTWERT``, ``STUETZSTELLENVERTEILUNG`` or ``GRUPPENKENNFELD``.
    name : str
    line : int
        1-based line of the block header.
    x, y : list of float
        Axis values (``ST/X``, ``ST/Y``).
    values : list of list of float
        ``FESTWERT``: ``[[v]]``; ``GRUPPENKENNFELD``: one row per ``ST/Y``.
    units : dict
        ``EINHEIT_X``/``_Y``/``_W`` as found.
    refs : dict
        ``SSTX``/``SSTY`` axis names from the ``*SSTX``/``*SSTY`` comments.
    """

    kind: str
    name: str
    line: int
    nx: int = 1
    ny: int = 1
    x: list = field(default_factory=list)
    y: list = field(default_factory=list)
    values: list = field(default_factory=list)
    units: dict = field(default_factory=dict)
    refs: dict = field(default_factory=dict)
    #: ``SOURCE:LINE: KIND NAME`` of error messages when the block came from
    #: another format (a CDFX instance: its category and element line).
    where: str = ""


def f32_text(value) -> str:
    """``%.9g`` of the nearest float32: reads back to exactly that float32.

    Raises
    ------
    ValueError
        NaN, Inf, or beyond the float32 range (never written).
    """
    v = float(value)
    if not math.isfinite(v) or abs(v) >= _F32_OVERFLOW:
        raise ValueError(f"value {v!r} cannot be written as a float32")
    return "%.9g" % float(np.float32(v))


def f32_texts(values) -> list[str]:
    """:func:`f32_text` of every value (flattened in C order), checked and rounded
    by NumPy and formatted with one ``%`` over all of them; the same strings,
    and the same error for the first bad value."""
    v = np.asarray(values, dtype=float).ravel()
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(v) | (np.abs(v) >= _F32_OVERFLOW)
    if bad.any():
        f32_text(v[int(np.argmax(bad))])  # raises
    if v.size == 0:
        return []
    return (("%.9g\0" * v.size) % tuple(v.astype(np.float32).astype(float).tolist())).split("\0")[:-1]


#: What a DCM or CDFX says of the optimal feedforward's law objects (``<name>_ff_law_*``), in the
#: file's header comment (:data:`LAW_HEADER`).
LAW_NOTE = ("the optimal feedforward's law (ff_law_*) is fitted by calib sweep; calib import-dcm keeps edited law "
            "cells as edited (each edited class's taps must still sum to 1) and fits the law again on the edited "
            "tables when no law cell changed")
LAW_HEADER = LAW_NOTE[0].upper() + LAW_NOTE[1:] + "."


def law_tables(plain: dict) -> list:
    """The optimal feedforward's law of an optimal map as [mass][gear] tables over the shared axes,
    ``[(suffix, values, unit, description), ...]`` (empty without a law): the shuffle period, and per
    feedback set (``ff``, ``lqr``, ``empc``) the slope factor of each class (``<fb>_slope_c<k>``) and
    each tap of each class (``<fb>_tap_c<k>_<jj>``). Editable in the DCM and the CDFX (:data:`LAW_NOTE`)."""
    law = plain.get("feedforward_law")
    if law is None:
        return []
    from calib.feedforward_map import FEEDBACKS

    out = [("ff_law_period", np.asarray(law["shuffle_period"], dtype=float), "s",
            "optimal feedforward: shuffle period the request classes count ramps in")]
    for fb in FEEDBACKS:
        slope = np.asarray(law[fb]["slope_factor"], dtype=float)
        taps = np.asarray(law[fb]["taps"], dtype=float)
        for k in range(slope.shape[2]):
            out.append((f"ff_law_{fb}_slope_c{k}", slope[:, :, k], "-",
                        f"optimal feedforward ({fb} set): slope factor of class {k}"))
        for k in range(taps.shape[2]):
            for j in range(taps.shape[3]):
                out.append((f"ff_law_{fb}_tap_c{k}_{j:02d}", taps[:, :, k, j], "-",
                            f"optimal feedforward ({fb} set): tap {j} of class {k} (the taps of a class sum to 1)"))
    return out


def table_values(plain: dict, key: str, index: tuple) -> np.ndarray:
    """The [mass][gear] table of one field of a per-point sidecar array (float64)."""
    arr = np.asarray(plain[key], dtype=float)
    return arr[(Ellipsis, *index)] if index else arr


def _rows(keyword, values):
    texts = f32_texts(list(values))
    return [f"   {keyword:<6} " + " ".join(texts[i:i + _PER_LINE]) for i in range(0, len(texts), _PER_LINE)]


def _quote(text):
    return '"' + text.replace('"', "'") + '"'


def dcm_text(plain: dict, digest: str) -> str:
    """The ``<name>.dcm`` of a map.

    Parameters
    ----------
    plain : dict
        Map dataset as plain data (:func:`codegen.serialize.to_plain`).
    digest : str
        Its content hash, written in the header comment.
    """
    name = plain["name"]
    law = law_tables(plain)
    mass = plain["axes"]["mass"]
    gear = plain["axes"]["gear_ratio"]
    out = [
        f"* {name}.dcm - calibration data of the anti-jerk map \"{name}\" (calib {plain['tool_version']}).",
        f"* Content hash: {digest}",
        "* Values are the float32 of the C tables, %.9g: they read back exactly.",
        f"* Maps: X = vehicle mass ({name}_mass_axis, kg), Y = gear ratio ({name}_gear_axis, -);",
        "* the C tables are indexed [mass][gear]. Observer gains are for the predictor form (Eq. 45).",
        f"* Re-verify an edited file: calib verify EDITED.dcm --map {name}.json",
        *([f"* {LAW_HEADER}"] if law else []),
        "",
        "KONSERVIERUNG_FORMAT 2.0",
        "",
    ]
    for suffix, unit, text in SCALARS:
        out += [f"FESTWERT {name}_{suffix}", f"   LANGNAME {_quote(text)}", f"   EINHEIT_W {_quote(unit)}",
                f"   WERT {f32_text(plain['scalars'][suffix])}", "END", ""]
    for suffix, key, unit, text in AXES:
        values = plain["axes"][key]
        out += [f"STUETZSTELLENVERTEILUNG {name}_{suffix} {len(values)}", f"   LANGNAME {_quote(text)}",
                f"   EINHEIT_X {_quote(unit)}", *_rows("ST/X", values), "END", ""]
    for suffix, table, unit, text in [(s, table_values(plain, k, i), u, t) for s, k, i, u, t in TABLES] + law:
        out += [f"GRUPPENKENNFELD {name}_{suffix} {len(mass)} {len(gear)}", f"   LANGNAME {_quote(text)}",
                '   EINHEIT_X "kg"', '   EINHEIT_Y "-"', f"   EINHEIT_W {_quote(unit)}",
                f"*SSTX {name}_mass_axis", f"*SSTY {name}_gear_axis", *_rows("ST/X", mass)]
        for j, g in enumerate(gear):
            out += [f"   ST/Y   {f32_text(g)}", *_rows("WERT", table[:, j])]
        out += ["END", ""]
    return "\n".join(out)


_KINDS = ("FESTWERT", "STUETZSTELLENVERTEILUNG", "GRUPPENKENNFELD")
#: Block keywords of KONSERVIERUNG_FORMAT 2.0 that a map never holds: named in the error.
_OTHER_KINDS = ("FESTWERTEBLOCK", "KENNLINIE", "KENNFELD", "FESTKENNLINIE", "FESTKENNFELD", "GRUPPENKENNLINIE",
                "TEXTSTRING", "FUNKTIONEN", "VARIANTENKODIERUNG", "MODULKOPF")
#: A number as the files hold it: ASCII digits only (``\d`` would take other scripts' digits).
_NUMBER = re.compile(r"\A[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?\Z")


def _numbers(words, source, lineno, block):
    out = []
    for w in words:
        if not _NUMBER.match(w):
            raise DcmError(f"{source}:{lineno}: {block}: {w!r} is not a number")
        v = float(w)
        if not math.isfinite(v) or abs(v) >= _F32_OVERFLOW:
            raise DcmError(f"{source}:{lineno}: {block}: {w} is beyond the float32 range")
        out.append(v)
    return out


def _header(words, kind, source, lineno):
    want = {"FESTWERT": 2, "STUETZSTELLENVERTEILUNG": 3, "GRUPPENKENNFELD": 4}[kind]
    if len(words) != want:
        raise DcmError(f"{source}:{lineno}: {kind}: header must be '{kind} NAME"
                       + {2: "", 3: " NX", 4: " NX NY"}[want] + f"', got {' '.join(words)!r}")
    name = words[1]
    dims = []
    for w in words[2:]:
        if not re.fullmatch(r"[0-9]+", w) or int(w) < 1:  # ASCII: isdigit() takes superscripts
            raise DcmError(f"{source}:{lineno}: {kind} {name}: count {w!r} is not a positive integer")
        dims.append(int(w))
    return DcmBlock(kind, name, lineno, *dims)


def _close(block, source, lineno):
    label = f"{block.kind} {block.name}"
    if block.kind == "FESTWERT":
        if len(block.values) != 1 or len(block.values[0]) != 1:
            raise DcmError(f"{source}:{lineno}: {label}: needs exactly one WERT value")
    elif block.kind == "STUETZSTELLENVERTEILUNG":
        if len(block.x) != block.nx:
            raise DcmError(f"{source}:{lineno}: {label}: {len(block.x)} ST/X values, header says {block.nx}")
    else:
        if len(block.x) != block.nx:
            raise DcmError(f"{source}:{lineno}: {label}: {len(block.x)} ST/X values, header says {block.nx}")
        if len(block.y) != block.ny:
            raise DcmError(f"{source}:{lineno}: {label}: {len(block.y)} ST/Y rows, header says {block.ny}")
        for j, row in enumerate(block.values):
            if len(row) != block.nx:
                raise DcmError(f"{source}:{lineno}: {label}: ST/Y row {j + 1} has {len(row)} WERT values, "
                               f"header says {block.nx}")


def parse_dcm(text: str, source: str = "DCM") -> dict[str, DcmBlock]:
    """Blocks of a DCM file by name (the subset a map holds, strictly checked).

    Raises
    ------
    DcmError
        ``SOURCE:LINE: BLOCK NAME: problem`` for the first problem: no
        ``KONSERVIERUNG_FORMAT 2.0`` line, a block kind a map never holds, a
        duplicate name, an unknown keyword inside a block, a non-numeric or
        out-of-range value, counts that differ from the header, a block
        without ``END`` (before the next block header, or the end of the
        file).
    """
    blocks: dict[str, DcmBlock] = {}
    block = None
    seen_format = False
    lineno = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith(("*", "!", ".")):
            m = re.match(r"^\*\s*(SSTX|SSTY)\s+(\S+)\s*$", line)
            if m and block is not None:
                block.refs[m.group(1)] = m.group(2)
            continue
        words = line.split()
        key = words[0]
        if block is None:
            if key == "KONSERVIERUNG_FORMAT":
                if words[1:] != ["2.0"]:
                    raise DcmError(f"{source}:{lineno}: KONSERVIERUNG_FORMAT {' '.join(words[1:])}: only 2.0 is read")
                seen_format = True
                continue
            if not seen_format:
                raise DcmError(f"{source}:{lineno}: {key}: expected 'KONSERVIERUNG_FORMAT 2.0' first")
            if key in _KINDS:
                block = _header(words, key, source, lineno)
                if block.name in blocks:
                    raise DcmError(f"{source}:{lineno}: {key} {block.name}: defined twice "
                                   f"(first on line {blocks[block.name].line})")
                continue
            what = "a block kind a map never holds" if key in _OTHER_KINDS else "unknown block"
            raise DcmError(f"{source}:{lineno}: {key}: {what} (a map has FESTWERT, STUETZSTELLENVERTEILUNG, "
                           "GRUPPENKENNFELD)")
        label = f"{block.kind} {block.name}"
        if key == "END":
            _close(block, source, lineno)
            blocks[block.name] = block
            block = None
        elif key in ("LANGNAME", "FUNKTION", "DISPLAYNAME", "VAR"):
            continue
        elif key in ("EINHEIT_X", "EINHEIT_Y", "EINHEIT_W"):
            block.units[key] = line.split(None, 1)[1].strip().strip('"') if len(words) > 1 else ""
        elif key == "WERT":
            vals = _numbers(words[1:], source, lineno, label)
            if block.kind == "STUETZSTELLENVERTEILUNG":
                raise DcmError(f"{source}:{lineno}: {label}: WERT in an axis block (use ST/X)")
            if block.kind == "GRUPPENKENNFELD":
                if not block.y:
                    raise DcmError(f"{source}:{lineno}: {label}: WERT before the first ST/Y")
                block.values[-1].extend(vals)
            elif block.values:
                block.values[0].extend(vals)
            else:
                block.values.append(vals)
        elif key == "ST/X" and block.kind != "FESTWERT":
            if block.y:
                raise DcmError(f"{source}:{lineno}: {label}: ST/X after ST/Y")
            block.x.extend(_numbers(words[1:], source, lineno, label))
        elif key == "ST/Y" and block.kind == "GRUPPENKENNFELD":
            vals = _numbers(words[1:], source, lineno, label)
            if len(vals) != 1:
                raise DcmError(f"{source}:{lineno}: {label}: ST/Y takes one value, got {len(vals)}")
            block.y.extend(vals)
            block.values.append([])
        elif key in _KINDS or key in _OTHER_KINDS or key == "KONSERVIERUNG_FORMAT":
            # A block header inside a block: the open block lacks its END.
            raise DcmError(f"{source}:{block.line}: block {label} (line {block.line}): missing END before "
                           f"line {lineno} ({' '.join(words[:2])})")
        else:
            raise DcmError(f"{source}:{lineno}: {label}: unknown keyword {key!r}")
    if block is not None:
        raise DcmError(f"{source}:{block.line}: {block.kind} {block.name}: no END before the end of the file")
    if not seen_format:
        raise DcmError(f"{source}:{lineno}: no 'KONSERVIERUNG_FORMAT 2.0' line: not a DCM file")
    return blocks
