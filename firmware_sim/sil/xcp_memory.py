"""The XCP address space of the SIL build and the A2L that describes it.

The slave (``aj_xcp.c``) sees four regions of the 32-bit XCP address space
(address extension 0):

========================  =============  =================================================
address                   region         bytes
========================  =============  =================================================
:data:`EPK_ADDRESS`       EPK            the EPK string and its NUL (read-only)
:data:`CAL_ADDRESS`       calibration    segment 0, two pages: the eMPC map's scalars, the
                                         LQR map's scalars, then every table
                                         (:data:`codegen.records.TABLE_SPECS`); page 0 RAM
                                         (writable), page 1 the generated map (const)
:data:`AXES_ADDRESS`      axes           mass then gear-ratio breakpoints (read-only)
:data:`MEAS_ADDRESS`      measurements   the loop's inputs, outputs and context, and the
                                         calibration status, refreshed every sample
                                         (read-only)
:data:`LAW_ADDRESS`       law            a map with the optimal feedforward's law only
                                         (``AJ_FF_LAW``): the shuffle period, then per
                                         feedback set (ff, lqr, empc) the slope factors
                                         and the taps, as the C tables; page 0 a
                                         working copy (writable), page 1 the generated
                                         law (const), switched with segment 0
========================  =============  =================================================

The A2L of the running build is the map's A2L (:func:`codegen.a2l.a2l_text`)
with these addresses instead of ELF symbols, ``ADDR_EPK``, and an
``IF_DATA XCP`` with the protocol layer and ``XCP_ON_UDP_IP``, so that a
master needs nothing else.
"""

from __future__ import annotations

import ctypes
import re
from importlib import resources
from dataclasses import dataclass

import numpy as np

from calib.controllers import MAP_KINDS
from codegen.a2l import (a2l_text, LAW_MEASUREMENTS, loop_header, measurement_names, MEASUREMENTS, READ_ONLY_SCALARS,
                         SCALAR_OBJECTS, set_addr_epk)
from codegen.records import KIND_TABLES, TABLE_OWNER, TABLE_SPECS


def xcp_constants() -> dict[str, int]:
    """Every ``#define AJ_XCP_<NAME> <number>u`` of the shipped ``aj_xcp.h``, as ``{NAME: value}``:
    the server and the A2L's ``IF_DATA XCP`` read the slave's limits and bits from its header."""
    text = resources.files("firmware_sim.ecu.c").joinpath("xcp", "aj_xcp.h").read_text(encoding="utf-8")
    return {name: int(value, 0) for name, value in
            re.findall(r"^#define AJ_XCP_(\w+)\s+(0x[0-9A-Fa-f]+|\d+)u\b", text, re.MULTILINE)}


XCP = xcp_constants()

__all__ = ["EPK_ADDRESS", "CAL_ADDRESS", "AXES_ADDRESS", "MEAS_ADDRESS", "LAW_ADDRESS", "CAL_STATUS", "CalLayout",
           "law_region", "law_problem", "sil_a2l"]

EPK_ADDRESS = 0x0001_0000
CAL_ADDRESS = 0x0010_0000
AXES_ADDRESS = 0x0020_0000
MEAS_ADDRESS = 0x0030_0000
LAW_ADDRESS = 0x0040_0000
#: Values of the ``<name>_sil_cal_status`` measurement.
CAL_STATUS = {"working": 0, "reference": 1, "rejected": 2}


def _prefix(name: str, kind: str) -> str:
    return name if kind == "empc" else f"{name}_{kind}"


@dataclass(frozen=True)
class CalLayout:
    """Where every calibration object lies in the calibration segment.

    Attributes
    ----------
    name : str
        Map name.
    n_cells : int
        Grid points (``n_mass * n_gear``).
    real_size : int
        Bytes of one real of the build (4 float, 8 double).
    offsets : dict
        A2L name -> byte offset in the segment.
    size : int
        Bytes of the segment.
    """

    name: str
    n_cells: int
    real_size: int
    offsets: dict
    size: int

    @classmethod
    def of(cls, name: str, n_cells: int, real_size: int) -> "CalLayout":
        offsets, pos = {}, 0
        for kind in MAP_KINDS:
            for suffix, *_ in SCALAR_OBJECTS:
                offsets[f"{_prefix(name, kind)}_{suffix}"] = pos
                pos += real_size
        for spec in TABLE_SPECS:
            offsets[f"{name}_{spec.suffix}"] = pos
            pos += real_size * n_cells
        return cls(name, n_cells, real_size, offsets, pos)

    @property
    def dtype(self):
        return np.float32 if self.real_size == 4 else np.float64

    def read_only(self) -> list[tuple[int, int]]:
        """(offset, bytes) of the objects the A2L marks READ_ONLY: a working page that changed them is
        not activated (``ts``, the derived backlash scalars, the LQR map's gamma table)."""
        out = []
        for kind in MAP_KINDS:
            for suffix in READ_ONLY_SCALARS:
                out.append((self.offsets[f"{_prefix(self.name, kind)}_{suffix}"], self.real_size))
        for spec in TABLE_SPECS:
            if spec.constant:
                out.append((self.offsets[f"{self.name}_{spec.suffix}"], self.real_size * self.n_cells))
        return out

    def page(self, maps: dict) -> bytes:
        """The segment's bytes for the ctypes maps ``{kind: aj_map_t}`` (the reference page)."""
        buf = np.zeros(self.size, dtype=np.uint8)
        for kind in MAP_KINDS:
            m = maps[kind]
            for suffix, *_ in SCALAR_OBJECTS:
                off = self.offsets[f"{_prefix(self.name, kind)}_{suffix}"]
                buf[off:off + self.real_size] = np.frombuffer(self.dtype(getattr(m, suffix)).tobytes(), np.uint8)
        for spec in TABLE_SPECS:
            kind = TABLE_OWNER[spec.suffix]
            m = maps[kind]
            e = KIND_TABLES[kind].index(spec.suffix)
            values = np.ctypeslib.as_array(m.tables[e], shape=(self.n_cells,))
            off = self.offsets[f"{self.name}_{spec.suffix}"]
            buf[off:off + self.real_size * self.n_cells] = np.frombuffer(values.astype(self.dtype).tobytes(), np.uint8)
        return buf.tobytes()

    def scalars(self, page, kind: str) -> dict:
        """The scalars of the ``kind`` map on a page (bytes-like), by ``aj_map_t`` member."""
        out = {}
        for suffix, *_ in SCALAR_OBJECTS:
            off = self.offsets[f"{_prefix(self.name, kind)}_{suffix}"]
            out[suffix] = float(np.frombuffer(bytes(page[off:off + self.real_size]), self.dtype)[0])
        return out

    def table_offset(self, kind: str, e: int) -> int:
        """Byte offset of the table that record value ``e`` of the ``kind`` map reads."""
        return self.offsets[f"{self.name}_{KIND_TABLES[kind][e]}"]


def law_region(name: str, maps: dict, real, n_cells: int, classes: int, taps: int) -> tuple[bytes, dict]:
    """The law region's bytes and the A2L name -> byte offset of each law object in it, read from the
    tables the build's maps point at (``aj_map_t.ff_law``): ``<name>_ff_law_period``, then for ff, lqr and
    empc ``<name>_ff_law_<set>_slope`` and ``..._taps`` (the eMPC map's set 0 is the ff set)."""
    size = ctypes.sizeof(real)
    from firmware_sim.ecu.c_binding import FfLaw

    laws = {kind: FfLaw.from_address(maps[kind].ff_law) for kind in MAP_KINDS}

    def read(address, count):
        return ctypes.string_at(address, count * size)

    parts = [(f"{name}_ff_law_period", read(laws["empc"].period, n_cells))]
    sets = {"ff": (laws["empc"], 0), "lqr": (laws["lqr"], 1), "empc": (laws["empc"], 1)}
    for fb, (law, k) in sets.items():
        parts.append((f"{name}_ff_law_{fb}_slope", read(law.slope[k], n_cells * classes)))
        parts.append((f"{name}_ff_law_{fb}_taps", read(law.taps[k], n_cells * classes * taps)))
    offsets, pos = {}, 0
    for obj, data in parts:
        offsets[obj] = pos
        pos += len(data)
    return b"".join(data for _, data in parts), offsets


def law_problem(region, offsets: dict, real, mass_axis, gear_axis, classes: int, taps: int) -> str:
    """Why the law region's bytes ``region`` (:func:`law_region`'s layout, ``offsets``) are not a law
    the sidecar would hold, or ``""``: the taps of a class at a point do not sum to 1, or their partial
    sums (the filter's step response) leave :data:`calib.feedforward_law.STEP_RESPONSE`, within
    :data:`calib.feedforward_map.EDITED_TAP_SUM_TOL` plus the build's rounding of 12 taps. What
    ``aj_set_map`` does not check (it checks the bands); the edited DCM or CDFX gets both checks
    again from ``calib verify``."""
    from calib.feedforward_law import STEP_RESPONSE
    from calib.feedforward_map import EDITED_TAP_SUM_TOL, FEEDBACKS, tap_rule_break

    n_mass, n_gear = len(mass_axis), len(gear_axis)
    dtype = np.float32 if ctypes.sizeof(real) == 4 else np.float64
    tol = EDITED_TAP_SUM_TOL + 4 * taps * float(np.finfo(dtype).eps)
    lo, hi = STEP_RESPONSE
    data = np.frombuffer(bytes(region), dtype=dtype)
    size = ctypes.sizeof(real)
    for fb in FEEDBACKS:
        off = offsets[next(k for k in offsets if k.endswith(f"_ff_law_{fb}_taps"))] // size
        w = data[off:off + n_mass * n_gear * classes * taps].reshape(n_mass, n_gear, classes, taps)
        broken = tap_rule_break(w, tol)
        if broken is not None:
            (i, j, k), n, value = broken
            at = f"the law's {fb} taps of class {k} at mass {float(mass_axis[i]):g} kg, gear {float(gear_axis[j]):g}"
            if n == taps - 1:
                return f"{at} sum to {value:.9g} (they must sum to 1)"
            return (f"{at}: the filter's step response leaves [{lo:g}, {hi:g}] (the sum of taps 00 .. {n:02d} is "
                    f"{value:.9g})")
    return ""


def _field_offset(struct, member: str) -> int:
    m = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", member)
    field = getattr(struct, m.group(1))
    index = int(m.group(2) or 0)
    base = dict(struct._fields_)[m.group(1)]
    elem = getattr(base, "_type_", base) if issubclass(base, ctypes.Array) else base
    return field.offset + index * ctypes.sizeof(elem)


def measurement_layout(symbols: dict, structs, law: bool = False) -> dict:
    """MEASUREMENT name -> address in the measurement region for the ctypes (Inputs, Outputs, Ctx)
    (``law``: the law's state too, :data:`codegen.a2l.LAW_MEASUREMENTS`, in an ``AJ_FF_LAW`` context)."""
    inputs, outputs, ctx = structs
    base = {"inputs": 0, "outputs": ctypes.sizeof(inputs), "context": ctypes.sizeof(inputs) + ctypes.sizeof(outputs)}
    kinds = {"inputs": inputs, "outputs": outputs, "context": ctx}
    out = {}
    rows = MEASUREMENTS + (LAW_MEASUREMENTS if law else ())
    for meas, (struct, member, *_) in zip(measurement_names(symbols, law), rows):
        out[meas] = MEAS_ADDRESS + base[struct] + _field_offset(kinds[struct], member)
    return out


def status_address(structs) -> int:
    """Address of the calibration status (uint32) after the three structs."""
    return MEAS_ADDRESS + sum(ctypes.sizeof(s) for s in structs)


_OBJECT = re.compile(r"^\s*/begin (CHARACTERISTIC|AXIS_PTS|MEASUREMENT) (\S+)")


def sil_a2l(plain: dict, digest: str, epk: str, layout: CalLayout, structs, host: str, port: int,
            precision: str, law_offsets=None, law_size: int = 0) -> str:
    """The A2L of the running SIL build: every object at its XCP address, ``ADDR_EPK``, ``IF_DATA XCP``
    (``law_offsets``, ``law_size``: of a map with the law, its objects' offsets in the law region and the
    region's bytes, :func:`law_region`).

    Raises
    ------
    ValueError
        An object of the A2L without an address here (the layout and the A2L disagree).
    """
    name = plain["name"]
    n_mass = len(plain["axes"]["mass"])
    addresses = {f"{name}_epk": EPK_ADDRESS, f"{name}_mass_axis": AXES_ADDRESS,
                 f"{name}_gear_axis": AXES_ADDRESS + layout.real_size * n_mass}
    addresses.update({k: CAL_ADDRESS + v for k, v in layout.offsets.items()})
    addresses.update({k: LAW_ADDRESS + v for k, v in (law_offsets or {}).items()})
    meas = measurement_layout(plain["config"]["a2l"], structs, law=plain.get("feedforward_law") is not None)
    addresses.update(meas)
    out_flags = f"{plain['config']['a2l']['outputs']}.flags"
    text = a2l_text(plain, digest, epk, loop_header())
    lines, current, kind = [], None, None
    for line in text.splitlines():
        m = _OBJECT.match(line)
        if m:
            kind, current = m.group(1), m.group(2)
            key = out_flags if kind == "MEASUREMENT" and current.startswith(out_flags + ".") else current
            if key not in addresses:
                raise ValueError(f"{current}: no XCP address in the SIL layout")
            if kind != "MEASUREMENT":
                line = line.replace(" 0x0 ", f" 0x{addresses[key]:X} ", 1)
            current = key
        elif current is not None and line.strip() == "ECU_ADDRESS 0x0":
            line = line.replace("0x0", f"0x{addresses[current]:X}")
        elif line.strip().startswith("SYMBOL_LINK"):
            continue  # the addresses are XCP addresses of this build, not ELF symbols
        if line.strip().startswith("/end"):
            current = None if line.strip() in ("/end CHARACTERISTIC", "/end AXIS_PTS", "/end MEASUREMENT") else current
        lines.append(line)
    text = set_addr_epk("\n".join(lines) + "\n", name)  # ADDR_EPK: the EPK's XCP address, set above
    if precision == "double":
        # Every real of the build is 8 bytes; MOD_COMMON's ALIGNMENT_FLOAT32_IEEE stays beside the
        # ALIGNMENT_FLOAT64_IEEE it already has (a second one is an error for a2ltool --strict).
        text = re.sub(r"(?<!ALIGNMENT_)FLOAT32_IEEE", "FLOAT64_IEEE", text)
    status = (f"    /begin MEASUREMENT {name}_sil_cal_status "
              f"\"calib sil: 0 the working page runs, 1 the reference page, 2 the last working page was "
              f"refused by the map rules (the loop keeps the last good page)\" ULONG AJ_CM_none 0 0 0 2\n"
              f"      ECU_ADDRESS 0x{status_address(structs):X}\n    /end MEASUREMENT\n")
    segment = (f"      /begin MEMORY_SEGMENT {name}_cal \"calibration segment 0: page 0 RAM (working), "
               f"page 1 the generated map (reference)\" DATA RAM INTERN 0x{CAL_ADDRESS:X} 0x{layout.size:X} "
               "-1 -1 -1 -1 -1\n"
               "        /begin IF_DATA XCP\n"
               "          /begin SEGMENT 0 2 0 0 0\n"
               "            /begin PAGE 0 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE "
               "XCP_WRITE_ACCESS_DONT_CARE /end PAGE\n"
               "            /begin PAGE 1 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE "
               "XCP_WRITE_ACCESS_NOT_ALLOWED /end PAGE\n"
               "          /end SEGMENT\n"
               "        /end IF_DATA\n"
               "      /end MEMORY_SEGMENT\n")
    if law_offsets:
        # The law's region: calibration memory too, switched with segment 0's page by the slave (its
        # SET_CAL_PAGE acts on every region), so it carries no page description of its own.
        segment += (f"      /begin MEMORY_SEGMENT {name}_law \"optimal feedforward's law: working copy, on the "
                    f"reference page the generated law (follows segment 0's page)\" DATA RAM INTERN "
                    f"0x{LAW_ADDRESS:X} 0x{law_size:X} -1 -1 -1 -1 -1\n      /end MEMORY_SEGMENT\n")
    # The one event channel: the loop's sample, its cycle in ms (time unit 6).
    event_cycle = max(1, int(round(float(plain["scalars"]["ts"]) * 1e3)))
    if_data = ("    /begin IF_DATA XCP\n"
               f"      /begin PROTOCOL_LAYER 0x0104 1000 2000 0 0 0 0 0 {XCP['MAX_CTO']} {XCP['MAX_DTO']} "
               "BYTE_ORDER_MSB_LAST "
               "ADDRESS_GRANULARITY_BYTE\n"
               "        OPTIONAL_CMD GET_COMM_MODE_INFO OPTIONAL_CMD SHORT_UPLOAD OPTIONAL_CMD SHORT_DOWNLOAD\n"
               "        OPTIONAL_CMD SET_CAL_PAGE OPTIONAL_CMD GET_CAL_PAGE OPTIONAL_CMD GET_DAQ_PROCESSOR_INFO\n"
               "        OPTIONAL_CMD GET_DAQ_RESOLUTION_INFO OPTIONAL_CMD FREE_DAQ OPTIONAL_CMD ALLOC_DAQ\n"
               "        OPTIONAL_CMD ALLOC_ODT OPTIONAL_CMD ALLOC_ODT_ENTRY\n"
               "      /end PROTOCOL_LAYER\n"
               f"      /begin DAQ DYNAMIC {XCP['MAX_DAQ']} {XCP['EVENTS']} 0 OPTIMISATION_TYPE_DEFAULT "
               "ADDRESS_EXTENSION_FREE IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE "
               # the largest entry: one DTO less its PID and a first ODT's timestamp
               f"{XCP['MAX_DTO'] - 1 - XCP['TIMESTAMP_BYTES']} NO_OVERLOAD_INDICATION\n"
               "        /begin TIMESTAMP_SUPPORTED 0x1 SIZE_DWORD UNIT_1US /end TIMESTAMP_SUPPORTED\n"
               f"        /begin EVENT \"sample\" \"sample\" 0 DAQ 0xFF {event_cycle} 6 0 /end EVENT\n"
               "      /end DAQ\n"
               f"      /begin XCP_ON_UDP_IP 0x0104 {int(port)} ADDRESS \"{host}\" /end XCP_ON_UDP_IP\n"
               "    /end IF_DATA\n")
    text = text.replace("    /end MOD_PAR\n", segment + "    /end MOD_PAR\n", 1)
    return text.replace("  /end MODULE\n", status + if_data + "  /end MODULE\n", 1)
