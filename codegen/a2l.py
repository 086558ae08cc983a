"""ASAM MCD-2 MC (A2L, ASAP2 1.71) description of a map and the ECU loop's signals.

What a calibration tool needs to find, show and edit the calibration in ECU
memory: the tables, axes and scalars of ``<name>.c`` (float build), the
EPK version string, and the loop's inputs, outputs and context state.

Memory layout. Each table of the map (one value of the loop's record over
the grid, :data:`codegen.records.TABLE_SPECS`) is a contiguous
``const float <name>_<table>[n_mass][n_gear]`` in ``<name>.c``, and the A2L
describes it as a ``CHARACTERISTIC`` of type ``MAP`` whose two
``AXIS_DESCR`` entries are ``COM_AXIS`` references to the shared ``AXIS_PTS``
``<name>_mass_axis`` (X) and ``<name>_gear_axis`` (Y), the same X and Y as
the DCM and the CDFX. The gear ratio (Y) varies fastest in memory: the
RECORD_LAYOUT is ``FNC_VALUES 1 FLOAT32_IEEE COLUMN_DIR DIRECT`` (a map's
values stored column by column: for each X breakpoint all Y values, the
calibration tools' view with X across the columns and one row per Y
breakpoint, as a DCM ``GRUPPENKENNFELD`` writes one ``WERT`` row per
``ST/Y``). The loop does not read these tables directly: ``aj_init`` packs
them into RAM records (``aj_map_t.points``) that ``aj_step`` blends in one
vectorisable pass (docs/calibration-tools.md has the measured cost of
both layouts).

Addresses are ``0x0`` placeholders plus a ``SYMBOL_LINK`` on every object;
``a2ltool --update ADDRESSES --update-mode STRICT`` fills them from the
firmware ELF (docs/calibration-tools.md). STRICT also
compares each object's data type with the ELF's debug info, so every type
here is what gcc x86-64 and arm-none-eabi-gcc both emit by default:
FLOAT32_IEEE for ``aj_real_t`` (float build), ULONG / SLONG for
``uint32_t`` / ``int32_t`` (``unsigned int`` on x86-64, ``unsigned long`` on
ARM: 4 bytes either way), and UBYTE for the EPK string, which the C source
declares ``unsigned char`` because plain ``char`` is signed on x86-64 and
unsigned on ARM EABI (an SBYTE or ``char`` EPK fails STRICT on one of them).
"""

from __future__ import annotations

import re
from importlib import resources

import numpy as np

from calib.feedforward_law import TAPS
from calib.map_bands import SCALAR_BANDS
from codegen.dcm import LASH_DERIVED, LASH_SCALARS
from codegen.records import TABLE_SPECS

__all__ = ["MAP_LAYOUT", "READ_ONLY_SCALARS", "SCALAR_OBJECTS", "MEASUREMENTS", "LAW_MEASUREMENTS", "measurement_names", "a2l_text", "set_addr_epk", "parse_flags",
           "loop_header"]

_BIG = 3.4e38
#: RECORD_LAYOUT of every table MAP: float32 values only, the gear ratio (Y) fastest (C ``[mass][gear]``).
MAP_LAYOUT = "FNC_VALUES 1 FLOAT32_IEEE COLUMN_DIR DIRECT"

#: Loop signals: (struct, member, datatype, unit, description, lower, upper). ``struct`` is the key of
#: the config's ``a2l`` section that names the firmware variable (``a2l.inputs``, ``a2l.outputs``,
#: ``a2l.context``; by default the example's ``aj_example_in``, ``aj_example_out``, ``aj_example_ctx``):
#: the MEASUREMENT is ``<symbol>.<member>``.
MEASUREMENTS = (
    ("inputs", "omega_m", "FLOAT32_IEEE", "rad/s", "input: motor speed", -3000.0, 3000.0),
    ("inputs", "omega_w", "FLOAT32_IEEE", "rad/s", "input: wheel speed", -500.0, 500.0),
    ("inputs", "request", "FLOAT32_IEEE", "N m", "input: driver torque request at the motor", "tmin", "tmax"),
    ("inputs", "mass", "FLOAT32_IEEE", "kg", "input: vehicle mass estimate", "m0", "m1"),
    ("inputs", "gear", "FLOAT32_IEEE", "-", "input: engaged gear ratio", "g0", "g1"),
    ("outputs", "torque", "FLOAT32_IEEE", "N m", "output: motor torque command", "tmin", "tmax"),
    ("outputs", "d_ff", "FLOAT32_IEEE", "N m", "output: rate-limited request (Eq. 21)", "tmin", "tmax"),
    ("outputs", "u", "FLOAT32_IEEE", "N m", "output: feedback torque applied (after anti-windup)", "-dt", "dt"),
    ("outputs", "xh[0]", "FLOAT32_IEEE", "rad", "output: observer estimate of the shaft twist", -1.0, 1.0),
    ("outputs", "xh[1]", "FLOAT32_IEEE", "rad/s", "output: observer estimate of the twist rate", -100.0, 100.0),
    ("outputs", "flags", "ULONG", "-", "output: AJ_FLAG_* bits (see the *_flag_* measurements)", 0, 4294967295),
    ("context", "ctrl", "ULONG", "-", "state: controller, AJ_CTRL_* (0 none, 1 ff, 2 feedback, 3 lash)", 0, 3),
    ("context", "d_ff", "FLOAT32_IEEE", "N m", "state: rate-limited request of the previous sample", "tmin",
     "tmax"),
    ("context", "u_prev", "FLOAT32_IEEE", "N m", "state: feedback torque of the previous sample", "-dt", "dt"),
    ("context", "xh[0]", "FLOAT32_IEEE", "rad", "state: observer shaft twist for this sample", -1.0, 1.0),
    ("context", "xh[1]", "FLOAT32_IEEE", "rad/s", "state: observer twist rate for this sample", -100.0, 100.0),
    ("context", "mass", "FLOAT32_IEEE", "kg", "state: last valid scheduling mass (clipped)", "m0", "m1"),
    ("context", "gear", "FLOAT32_IEEE", "-", "state: last valid scheduling gear ratio (clipped)", "g0", "g1"),
    ("context", "mass_idx", "ULONG", "-", "state: prelookup index on the mass axis", 0, "nm"),
    ("context", "gear_idx", "ULONG", "-", "state: prelookup index on the gear axis", 0, "ng"),
    ("context", "lash_mode", "SLONG", "-", "state: empc_lash mode estimate (-1, 0 gap, +1, 2 side unknown)", -1, 2),
    ("context", "lash_from", "SLONG", "-", "state: empc_lash stop the gap was entered from (-1, +1; 0 none yet)", -1, 1),
    ("context", "lash_q", "FLOAT32_IEEE", "rad", "state: empc_lash theta_d estimate from the gap centre", -3.0, 3.0),
    ("context", "lash_n", "FLOAT32_IEEE", "-", "state: empc_lash samples in the gap (or side test held)", 0.0, 1e4),
    ("context", "lash_res", "FLOAT32_IEEE", "N m", "state: empc_lash filtered shaft-torque estimate (contact test)",
     "-dt", "dt"),
    ("context", "lash_ahat", "FLOAT32_IEEE", "rad", "state: empc_lash learnt half backlash gap", 0.0, 1.0),
    ("context", "lash_mhat", "FLOAT32_IEEE", "rad", "state: empc_lash learnt approach margin", 0.0, 2.0),
    ("context", "y_prev", "FLOAT32_IEEE", "rad/s", "state: relative speed of the previous sample", -1000.0, 1000.0),
    ("context", "torque_prev", "FLOAT32_IEEE", "N m", "state: motor torque of the previous sample", "tmin", "tmax"),
)

#: The optimal feedforward's state in ``aj_ctx_t`` (``AJ_FF_LAW`` builds; the taps pointer aside): measured
#: in the A2L of an optimal map after :data:`MEASUREMENTS`.
LAW_MEASUREMENTS = (
    ("context", "law_r", "FLOAT32_IEEE", "N m", "state: optimal feedforward's own rate-limiter output", "tmin", "tmax"),
    ("context", "law_prev", "FLOAT32_IEEE", "N m", "state: optimal feedforward's request at the last class choice",
     "tmin", "tmax"),
    ("context", "law_out", "FLOAT32_IEEE", "N m", "state: optimal feedforward's d_ff of the last sample", "tmin",
     "tmax"),
    *(("context", f"law_hist[{k}]", "FLOAT32_IEEE", "N m", f"state: optimal feedforward's history ring, value {k}",
       "tmin", "tmax") for k in range(2 * TAPS)),
    ("context", "law_pos", "ULONG", "-", "state: where the ring's newest value is", 0, TAPS - 1),
    ("context", "law_still", "ULONG", "-", f"state: samples the law's rate limiter stood still ({TAPS}: settled)",
     0, TAPS),
    ("context", "law_slope", "FLOAT32_IEEE", "-", "state: slope factor of the chosen class", 0.0, 100.0),
    ("context", "law_point", "ULONG", "-", "state: grid point of the chosen class (row-major)", 0, "np"),
    ("context", "law_class", "ULONG", "-", "state: request class (0, 1, 2; 3 a reversal: the rate limiter)", 0, 3),
    ("context", "law_choose", "ULONG", "-", "state: 1 choose the class at the next sample, 2 hold d_ff (settling)",
     0, 2),
)

_SCALARS = (
    ("ts", "s", "sample time the tables were designed for (not editable: the tables are discretised at it)"),
    ("torque_min", "N m", "motor torque limit, lower"),
    ("torque_max", "N m", "motor torque limit, upper"),
    ("K_ff", "N m^0.5/s", "feedforward rate gain (Eq. 21)"),
    ("d_min", "N m", "floor of |d| in the feedforward rate"),
    # The backlash scalars of empc_lash; the derived ones read-only (they follow the others).
    *((suffix, unit, text + (" (not editable: edit what it derives from)" if suffix in LASH_DERIVED else ""))
      for suffix, unit, text in LASH_SCALARS),
)
#: Scalars the A2L marks READ_ONLY.
#: The map scalars the A2L marks READ_ONLY (the sample time and what the backlash scalars derive).
READ_ONLY_SCALARS = ("ts", *LASH_DERIVED)
#: The map scalars of the A2L (``<name>_<suffix>``, ``<name>_lqr_<suffix>``): (``aj_map_t`` member, unit,
#: description), in A2L order.
SCALAR_OBJECTS = _SCALARS


def measurement_names(symbols: dict, law: bool = False) -> list[str]:
    """MEASUREMENT names (= SYMBOL_LINK paths) of :data:`MEASUREMENTS` (and with ``law`` of
    :data:`LAW_MEASUREMENTS`) for the config's ``a2l`` section ``symbols`` (``{"inputs": ..., "outputs":
    ..., "context": ...}``), in order."""
    rows = MEASUREMENTS + (LAW_MEASUREMENTS if law else ())
    return [f"{symbols[struct]}.{member}" for struct, member, *_ in rows]


def loop_header() -> str:
    """Text of the shipped ``aj_loop.h`` (package data; no code of ``firmware_sim`` is imported)."""
    return resources.files("firmware_sim.ecu.c").joinpath("aj_loop.h").read_text(encoding="utf-8")


def parse_flags(loop_header: str) -> list[tuple[str, int, str]]:
    """``(name, mask, description)`` of every ``#define AJ_FLAG_<NAME> 0x..u /* text */`` in ``aj_loop.h``."""
    found = re.findall(r"^#define AJ_FLAG_(\w+)\s+(0x[0-9A-Fa-f]+)u\s*/\*\s*(.*?)\s*\*/", loop_header, re.MULTILINE)
    return [(n, int(m, 16), d) for n, m, d in found]


def _num(v) -> str:
    """A2L number: ``%.9g`` (exact for float32 limits; integers stay integers)."""
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return "%.9g" % float(v)


def _q(text: str) -> str:
    return '"' + text.replace('"', "'") + '"'


def _cm(unit: str) -> str:
    """COMPU_METHOD name of a unit (identity conversion)."""
    slug = re.sub(r"[^A-Za-z0-9]+", "_", unit).strip("_") or "none"
    return "AJ_CM_" + slug.replace("0_5", "0p5")


def a2l_text(plain: dict, digest: str, epk: str, loop_header: str) -> str:
    """The ``<name>.a2l`` of a map (ASAP2 1.71), addresses ``0x0`` until ``a2ltool --update``.

    Parameters
    ----------
    plain : dict
        Map dataset as plain data (:func:`codegen.serialize.to_plain`).
    digest : str
        Its content hash.
    epk : str
        The EPK version string (:func:`codegen.epk.epk_string`), as in ``<name>_epk``.
    loop_header : str
        Text of ``aj_loop.h`` (the flag bits are read from it).
    """
    name = plain["name"]
    mass, gear = plain["axes"]["mass"], plain["axes"]["gear_ratio"]
    tmin, tmax = plain["scalars"]["torque_min"], plain["scalars"]["torque_max"]
    bounds = {"tmin": tmin, "tmax": tmax, "-dt": tmin - tmax, "dt": tmax - tmin, "m0": mass[0], "m1": mass[-1],
              "g0": gear[0], "g1": gear[-1], "nm": len(mass) - 1, "ng": len(gear) - 1,
              "np": len(mass) * len(gear) - 1}
    flags = parse_flags(loop_header)
    units = sorted({t.unit for t in TABLE_SPECS} | {u for _, u, _ in _SCALARS} | {"kg", "-"}
                   | {m[3] for m in MEASUREMENTS})
    L = [
        "ASAP2_VERSION 1 71",
        f"/begin PROJECT {name} {_q(f'anti-jerk calibration {name}')}",
        "  /begin HEADER " + _q(f"generated by calib {plain['tool_version']} from the map {name}"),
        f"    VERSION {_q(digest[:16])}",
        f"    PROJECT_NO {name[:16]}",
        "  /end HEADER",
        f"  /begin MODULE {name} {_q(f'anti-jerk ECU loop (aj_step) with the map {name}; content hash {digest}')}",
        "    /begin MOD_PAR " + _q("float build (aj_real_t = float); little-endian target"),
        f"      EPK {_q(epk)}",
        "      ADDR_EPK 0x0",
        "    /end MOD_PAR",
        "    /begin MOD_COMMON " + _q("C99, natural alignment"),
        "      BYTE_ORDER MSB_LAST",
        "      ALIGNMENT_BYTE 1",
        "      ALIGNMENT_WORD 2",
        "      ALIGNMENT_LONG 4",
        "      ALIGNMENT_FLOAT32_IEEE 4",
        "      ALIGNMENT_FLOAT64_IEEE 8",
        "    /end MOD_COMMON",
    ]
    for unit in units:
        L += [f"    /begin COMPU_METHOD {_cm(unit)} {_q(f'identity, {unit}')} IDENTICAL \"%.9\" {_q(unit)}",
              "    /end COMPU_METHOD"]
    L += ["    /begin COMPU_METHOD AJ_CM_flag " + _q("one flag bit") + ' TAB_VERB "%.0" ""',
          "      COMPU_TAB_REF AJ_VT_flag", "    /end COMPU_METHOD",
          "    /begin COMPU_VTAB AJ_VT_flag " + _q("flag bit") + ' TAB_VERB 2 0 "clear" 1 "set"',
          "    /end COMPU_VTAB"]
    L += [
        "    /begin RECORD_LAYOUT AJ_RL_VALUE_F32", "      FNC_VALUES 1 FLOAT32_IEEE ROW_DIR DIRECT",
        "    /end RECORD_LAYOUT",
        "    /begin RECORD_LAYOUT AJ_RL_AXIS_F32", "      AXIS_PTS_X 1 FLOAT32_IEEE INDEX_INCR DIRECT",
        "    /end RECORD_LAYOUT",
        "    /begin RECORD_LAYOUT AJ_RL_ASCII", "      FNC_VALUES 1 UBYTE ROW_DIR DIRECT", "    /end RECORD_LAYOUT",
        "    /begin RECORD_LAYOUT AJ_RL_MAP_F32", f"      {MAP_LAYOUT}", "    /end RECORD_LAYOUT",
    ]
    inputs = plain["config"]["a2l"]["inputs"]
    for suffix, key, axis, unit, text in (("mass_axis", "mass", mass, "kg", "vehicle mass breakpoints"),
                                          ("gear_axis", "gear", gear, "-", "gear ratio breakpoints")):
        L += [f"    /begin AXIS_PTS {name}_{suffix} {_q(text + ' (not editable: re-run calib sweep)')} 0x0 "
              f"{inputs}.{key} AJ_RL_AXIS_F32 0 {_cm(unit)} {len(axis)} {_num(axis[0])} {_num(axis[-1])}",
              "      READ_ONLY", f"      SYMBOL_LINK {_q(f'{name}_{suffix}')} 0", "    /end AXIS_PTS"]
    L += [f"    /begin CHARACTERISTIC {name}_epk {_q('EPK version string: map, content hash, tool, ABI version')} "
          f"VAL_BLK 0x0 AJ_RL_ASCII 0 NO_COMPU_METHOD 0 255",
          f"      MATRIX_DIM {len(epk) + 1}", "      READ_ONLY", f"      SYMBOL_LINK {_q(f'{name}_epk')} 0",
          "    /end CHARACTERISTIC"]
    for kind in ("empc", "lqr"):
        prefix = name if kind == "empc" else f"{name}_lqr"
        for suffix, unit, text in _SCALARS:
            value = plain["scalars"][suffix]
            lo, hi = {"ts": (value, value), "torque_min": (-_BIG, tmax), "torque_max": (tmin, _BIG),
                      "K_ff": (0.0, _BIG), "d_min": (0.0, _BIG)}.get(suffix) or SCALAR_BANDS[suffix]
            if suffix in LASH_DERIVED:
                lo, hi = value, value
            lo_text, hi_text = _num(lo), _num(hi)
            if lo == hi:
                # Read-only: the limits are the float32 the C map holds, written in full (repr of its
                # double), so a tool reading in either precision finds the value within them.
                lo_text = hi_text = repr(float(np.float32(value)))
            L += [f"    /begin CHARACTERISTIC {prefix}_{suffix} {_q(f'{text} ({kind} map)')} VALUE 0x0 "
                  f"AJ_RL_VALUE_F32 0 {_cm(unit)} {lo_text} {hi_text}"]
            if suffix in READ_ONLY_SCALARS:
                L.append("      READ_ONLY")
            L += [f"      SYMBOL_LINK {_q(f'{name}_{kind}_map.{suffix}')} 0", "    /end CHARACTERISTIC"]
    symbols = plain["config"]["a2l"]
    axes = ((f"{name}_mass_axis", f"{symbols['inputs']}.mass", "kg", mass),
            (f"{name}_gear_axis", f"{symbols['inputs']}.gear", "-", gear))
    for t in TABLE_SPECS:
        lo, hi = t.field.bounds or (-_BIG, _BIG)
        if t.constant:  # the constant the LQR law needs: its value as the limits, not editable
            lo = hi = t.source
        L += [f"    /begin CHARACTERISTIC {name}_{t.suffix} {_q(f'{t.description} [mass][gear]')} MAP 0x0 "
              f"AJ_RL_MAP_F32 0 {_cm(t.unit)} {_num(lo)} {_num(hi)}"]
        for ref, quantity, unit, axis in axes:
            L += [f"      /begin AXIS_DESCR COM_AXIS {quantity} {_cm(unit)} {len(axis)} {_num(axis[0])} "
                  f"{_num(axis[-1])}", f"        AXIS_PTS_REF {ref}", "      /end AXIS_DESCR"]
        if t.constant:
            L.append("      READ_ONLY")
        L += [f"      SYMBOL_LINK {_q(f'{name}_{t.suffix}')} 0", "    /end CHARACTERISTIC"]
    law_names = []
    if plain.get("feedforward_law") is not None:
        L, law_names = _law_characteristics(L, plain, axes)
    has_law = plain.get("feedforward_law") is not None
    for meas, (_, _, dtype, unit, text, lo, hi) in zip(measurement_names(symbols, has_law),
                                                        MEASUREMENTS + (LAW_MEASUREMENTS if has_law else ())):
        lo, hi = (bounds.get(v, v) if isinstance(v, str) else v for v in (lo, hi))
        L += [f"    /begin MEASUREMENT {meas} {_q(text)} {dtype} {_cm(unit)} 0 0 {_num(lo)} {_num(hi)}",
              "      ECU_ADDRESS 0x0", f"      SYMBOL_LINK {_q(meas)} 0", "    /end MEASUREMENT"]
    out_flags = f"{symbols['outputs']}.flags"
    for flag, mask, text in flags:
        L += [f"    /begin MEASUREMENT {out_flags}.{flag} {_q(f'AJ_FLAG_{flag} (0x{mask:02X}): {text}')} "
              "ULONG AJ_CM_flag 0 0 0 1",
              f"      BIT_MASK 0x{mask:X}", "      ECU_ADDRESS 0x0", f"      SYMBOL_LINK {_q(out_flags)} 0",
              "    /end MEASUREMENT"]
    groups = [f"{name}_epk", f"{name}_mass_axis", f"{name}_gear_axis"] + \
        [f"{p}_{s}" for p in (name, f"{name}_lqr") for s, _, _ in _SCALARS] + [f"{name}_{t.suffix}" for t in TABLE_SPECS] + \
        law_names
    L += [f"    /begin GROUP {name} {_q(f'calibration of the map {name}')}", "      ROOT",
          "      /begin REF_CHARACTERISTIC", *[f"        {g}" for g in groups], "      /end REF_CHARACTERISTIC",
          "    /end GROUP"]
    L += ["  /end MODULE", "/end PROJECT", ""]
    return "\n".join(L)


def _law_characteristics(L: list, plain: dict, axes) -> tuple[list, list]:
    """The optimal feedforward's law (``AJ_FF_LAW`` maps), editable as the tables are (fitted by
    ``calib sweep``; an edited law is verified by ``calib verify`` / ``calib import-dcm`` on the DCM or
    CDFX a tool exports, and ``calib sil`` activates an edited one only if the loop's rules pass; each
    class's taps must sum to 1): the shuffle period as a MAP over the
    shared axes, and per feedback set the slope factors and taps as VAL_BLKs in the C layout
    (``MATRIX_DIM`` n_mass n_gear width, the C array's dimensions in declaration order, the last
    fastest; width: the classes, for the taps class x 12 + tap).
    Returns ``(L, names)``."""
    from calib.feedforward_map import FEEDBACKS
    from calib.map_bands import LAW_BANDS

    name, law = plain["name"], plain["feedforward_law"]
    nm, ng = len(plain["axes"]["mass"]), len(plain["axes"]["gear_ratio"])
    nc = len(law["class_bounds"]) + 1
    lo, hi = LAW_BANDS["ff_period"]
    names = [f"{name}_ff_law_period"]
    L += [f"    /begin CHARACTERISTIC {name}_ff_law_period "
          f"{_q('optimal feedforward: shuffle period per grid point, s [mass][gear]')} "
          f"MAP 0x0 AJ_RL_MAP_F32 0 {_cm('s')} {_num(lo)} {_num(hi)}"]
    for ref, quantity, unit, axis in axes:
        L += [f"      /begin AXIS_DESCR COM_AXIS {quantity} {_cm(unit)} {len(axis)} {_num(axis[0])} "
              f"{_num(axis[-1])}", f"        AXIS_PTS_REF {ref}", "      /end AXIS_DESCR"]
    L += [f"      SYMBOL_LINK {_q(f'{name}_ff_law_period')} 0", "    /end CHARACTERISTIC"]
    for fb in FEEDBACKS:
        for key, band, width, text in (("slope", "ff_slope", nc, "slope factor per grid point and class"),
                                       ("taps", "ff_tap", nc * TAPS, "FIR taps per grid point and class")):
            lo, hi = LAW_BANDS[band]
            obj = f"{name}_ff_law_{fb}_{key}"
            names.append(obj)
            L += [f"    /begin CHARACTERISTIC {obj} "
                  f"{_q(f'optimal feedforward ({fb} set): {text}, - [mass][gear][class]' + ('[tap], the taps of a class summing to 1' if key == 'taps' else ''))} "
                  f"VAL_BLK 0x0 AJ_RL_VALUE_F32 0 {_cm('-')} {_num(lo)} {_num(hi)}",
                  f"      MATRIX_DIM {nm} {ng} {width}", f"      SYMBOL_LINK {_q(obj)} 0",
                  "    /end CHARACTERISTIC"]
    return L, names


def set_addr_epk(a2l: str, name: str) -> str:
    """``ADDR_EPK`` set to the address of CHARACTERISTIC ``<name>_epk`` (a2ltool does not update ADDR_EPK).

    Raises
    ------
    ValueError
        No such CHARACTERISTIC, or no ``ADDR_EPK`` line.
    """
    m = re.search(rf"/begin CHARACTERISTIC {re.escape(name)}_epk \"[^\"]*\"\s+VAL_BLK\s+(0x[0-9A-Fa-f]+)", a2l)
    if m is None:
        raise ValueError(f"no CHARACTERISTIC {name}_epk of type ASCII")
    out, n = re.subn(r"(ADDR_EPK\s+)0x[0-9A-Fa-f]+", lambda k: k.group(1) + m.group(1), a2l, count=1)
    if n != 1:
        raise ValueError("no ADDR_EPK in MOD_PAR")
    return out
