"""A2L (ASAP2 1.71): a2ltool checks it, pya2ldb reads it, and after the STRICT ELF address update, against
an x86-64 gcc ELF and an arm-none-eabi-gcc (Cortex-M4F) ELF, the bytes at every described address equal the
sidecar's tables (float32 exact)."""

import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib_cli.main import main
from calib.config import load_config
from codegen.a2l import measurement_names, parse_flags
from codegen.dcm import TABLES
from conftest import record_figure, require_tool, run_cli
from firmware_sim.ecu.cross_build import CORTEX_M4F

REPO = Path(__file__).resolve().parents[1]
MAPS = REPO / "maps"
NAME = "thesis_van"


def a2ltool():
    """The a2ltool of this environment (pip puts it beside the interpreter), else on PATH."""
    beside = Path(sys.executable).parent / "a2ltool"
    return str(beside) if beside.is_file() else require_tool("a2ltool", "A2L checks and ELF address update")


@pytest.fixture(scope="module")
def side():
    return json.loads((MAPS / f"{NAME}.json").read_text())


#: The ELFs the A2L must update against with STRICT, each built by its compiler's defaults (no
#: -fsigned-char / -funsigned-char): plain char is signed on x86-64 and unsigned on ARM EABI.
#: The Cortex-M4F ELF is linked without start-up code (as firmware_sim/ecu/cross_build.py does).
TARGETS = {
    "x86-64": ("gcc", ("-O2",)),
    "cortex-m4f": ("arm-none-eabi-gcc", (*CORTEX_M4F, "-Os", "-nostartfiles")),
}


def build_elf(target, work, sources, entry="main"):
    """``work/fw.elf`` linked from ``sources`` with debug info, as an integrator builds the firmware.

    On the target, ``aj_example.c`` is compiled without its host ``main`` and ``entry`` is the ELF's entry.
    """
    cc, flags = TARGETS[target]
    exe = require_tool(cc, f"builds the {target} ELF the A2L addresses come from")
    if target != "x86-64":
        flags = (*flags, f"-Wl,-e,{entry}", *(["-DAJ_EXAMPLE_NO_MAIN"] if "aj_example.c" in sources else []))
    elf = work / "fw.elf"
    proc = subprocess.run([exe, "-g", *flags, "-std=c99", "-ffp-contract=off", "-I.", "-o", str(elf), *sources,
                           "-lm"], cwd=work, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return elf


def update_strict(a2l, elf, out, cwd):
    """``a2ltool A2L --elffile ELF --update ADDRESSES --update-mode STRICT --output OUT``."""
    return subprocess.run([a2ltool(), str(a2l), "--elffile", str(elf), "--update", "ADDRESSES", "--update-mode",
                           "STRICT", "--output", str(out)], cwd=cwd, capture_output=True, text=True)


@pytest.fixture(scope="module", params=list(TARGETS))
def firmware(request, tmp_path_factory):
    """The repository bundle built with debug info for each target, its A2L updated from the ELF with
    STRICT and its EPK address set (the integrator's commands, docs/calibration-tools.md)."""
    work = tmp_path_factory.mktemp(f"fw_{request.param}")
    for p in MAPS.iterdir():
        shutil.copy(p, work / p.name)
    elf = build_elf(request.param, work, ["aj_example.c", f"{NAME}.c", "aj_loop.c"], entry="aj_example_init")
    proc = update_strict(f"{NAME}.a2l", elf, "fw.a2l", work)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert main(["a2l-epk", str(work / "fw.a2l")]) == 0
    return work, elf, work / "fw.a2l", request.param


def _load(path):
    import pya2l
    import pya2l.model as model

    return pya2l.import_a2l(str(path), in_memory=True), model


def test_a2ltool_check_strict_passes():
    proc = subprocess.run([a2ltool(), str(MAPS / f"{NAME}.a2l"), "--check", "--strict"], capture_output=True, text=True)
    assert proc.returncode == 0 and "No problems found" in proc.stdout, proc.stdout + proc.stderr


def _expected_tables(side) -> dict:
    """Every table MAP's [mass][gear] values, from the sidecar (the oracle), by A2L name."""
    A, B, F0, L = (np.asarray(side[k]) for k in ("A", "B", "F0", "L"))
    K, K_lqr, gamma = np.asarray(side["K"]), np.asarray(side["K_lqr"]), np.asarray(side["gamma"])
    tables = {"A00": A[..., 0, 0], "A01": A[..., 0, 1], "A10": A[..., 1, 0], "A11": A[..., 1, 1],
              "B0": B[..., 0], "B1": B[..., 1], "F0_0": F0[..., 0], "F0_1": F0[..., 1], "K0": K[..., 0],
              "K1": K[..., 1], "L0": L[..., 0], "L1": L[..., 1], "gamma": gamma, "K_lqr0": K_lqr[..., 0],
              "K_lqr1": K_lqr[..., 1], "lqr_gamma": -np.ones_like(gamma),
              **{key: np.asarray(side[key]) for key in ("lash_gain", "lash_speed", "lash_rate")}}
    return {f"{NAME}_{k}": v for k, v in tables.items()}


def test_pya2ldb_reads_every_table_as_a_map_over_the_shared_axes(side):
    """Every table is a CHARACTERISTIC MAP with two COM_AXIS descriptions (X mass, Y gear ratio) that
    reference the AXIS_PTS, float32 values with the gear ratio fastest, the unit of its DCM table, and
    the name of its DCM table and C array; no structure types are left."""
    db, model = _load(MAPS / f"{NAME}.a2l")
    n_mass, n_gear = len(side["axes"]["mass"]), len(side["axes"]["gear_ratio"])
    maps = {c.name: c for c in db.query(model.Characteristic).all() if c.type == "MAP"}
    assert set(maps) == set(_expected_tables(side))
    # the DCM's tables by name (an independent list: codegen.dcm.TABLES), with their units
    dcm_units = {f"{NAME}_{suffix}": unit for suffix, _, _, unit, _ in TABLES}
    assert set(dcm_units) == set(maps) - {f"{NAME}_lqr_gamma"}
    units = {cm.name: cm.unit for cm in db.query(model.CompuMethod).all()}
    layout = db.query(model.RecordLayout).filter(model.RecordLayout.name == "AJ_RL_MAP_F32").one()
    assert (layout.fnc_values.datatype, layout.fnc_values.indexMode, layout.fnc_values.addresstype) == (
        "FLOAT32_IEEE", "COLUMN_DIR", "DIRECT")
    for name, c in maps.items():
        assert c.deposit == "AJ_RL_MAP_F32" and c.symbol_link.symbolName == name, name
        assert units[c.conversion] == dcm_units.get(name, "-"), name
        x, y = c.axis_descr
        assert (x.attribute, x.axis_pts_ref.axisPoints, x.maxAxisPoints, x.inputQuantity) == (
            "COM_AXIS", f"{NAME}_mass_axis", n_mass, "aj_example_in.mass"), name
        assert (y.attribute, y.axis_pts_ref.axisPoints, y.maxAxisPoints, y.inputQuantity) == (
            "COM_AXIS", f"{NAME}_gear_axis", n_gear, "aj_example_in.gear"), name
        assert bool(c.read_only) == (name == f"{NAME}_lqr_gamma"), name
        assert c.lowerLimit <= float(np.min(_expected_tables(side)[name])) and \
            float(np.max(_expected_tables(side)[name])) <= c.upperLimit, name
    assert not db.query(model.Instance).all() and not db.query(model.TypedefStructure).all()
    axes = {a.name: a for a in db.query(model.AxisPts).all()}
    assert axes[f"{NAME}_mass_axis"].maxAxisPoints == n_mass and axes[f"{NAME}_gear_axis"].maxAxisPoints == n_gear
    epk = re.search(r'#define THESIS_VAN_EPK "([^"]+)"', (MAPS / f"{NAME}.h").read_text()).group(1)
    assert db.query(model.ModPar).one().epk.identifier == epk
    chars = {c.name: c for c in db.query(model.Characteristic).all()}
    for s in ("ts", "torque_min", "torque_max", "K_ff", "d_min"):
        assert chars[f"{NAME}_{s}"].type == "VALUE" and chars[f"{NAME}_lqr_{s}"].type == "VALUE"
        # The limits hold the value the C map holds (float32), which a tool reads from memory.
        held = float(np.float32(side["scalars"][s]))
        assert chars[f"{NAME}_{s}"].lowerLimit <= held <= chars[f"{NAME}_{s}"].upperLimit, s
    meas = {m.name: m for m in db.query(model.Measurement).all()}
    flags = parse_flags((MAPS / "aj_loop.h").read_text())
    assert {f"aj_example_out.flags.{f}" for f, _, _ in flags} <= set(meas)
    for f, mask, _ in flags:
        assert meas[f"aj_example_out.flags.{f}"].bit_mask.mask == mask


def _struct_members(header: str, law: bool) -> set:
    """Every member of aj_inputs_t, aj_outputs_t and aj_ctx_t in aj_loop.h as the example's measurement
    names (the map and the taps pointers aside); ``law``: the AJ_FF_LAW build's (its block included,
    ``AJ_FF_TAPS`` = 12), else without it."""
    if not law:
        header = re.sub(r"#ifdef AJ_FF_LAW.*?#endif", "", header, flags=re.S)
    header = header.replace("2u * AJ_FF_TAPS", "24")
    names = set()
    for struct_name, inst in (("aj_inputs", "aj_example_in"), ("aj_outputs", "aj_example_out"),
                              ("aj_ctx", "aj_example_ctx")):
        body = re.search(rf"typedef struct {struct_name} \{{(.*?)\}}", header, re.S).group(1)
        for typ, member, dim in re.findall(r"^\s*(?:const\s+)?(\w+)\s*\*?\s*(\w+)(?:\[(\d+)\])?;", body, re.M):
            if typ == "aj_map_t" or member == "law_taps":
                continue
            names |= {f"{inst}.{member}[{k}]" for k in range(int(dim))} if dim else {f"{inst}.{member}"}
    return names


def test_measurements_cover_the_loop_structs():
    # oracle: the members of aj_inputs_t, aj_outputs_t and aj_ctx_t in aj_loop.h (the map pointer aside),
    # the rate limiter's build and the optimal feedforward's (AJ_FF_LAW)
    header = (MAPS / "aj_loop.h").read_text()
    symbols = load_config().a2l.model_dump()
    # the default symbols are the example's variables (config a2l.inputs, a2l.outputs, a2l.context)
    assert _struct_members(header, law=False) == set(measurement_names(symbols))
    assert _struct_members(header, law=True) == set(measurement_names(symbols, law=True))
    assert (MAPS / "aj_example.c").read_text().count("static aj_inputs_t aj_example_in;") == 1


def _reader(elf):
    from elftools.elf.elffile import ELFFile

    fh = open(elf, "rb")
    ef = ELFFile(fh)
    sections = [s for s in ef.iter_sections() if s["sh_addr"] and s["sh_type"] != "SHT_NOBITS"]

    def read(addr, n):
        for s in sections:
            if s["sh_addr"] <= addr and addr + n <= s["sh_addr"] + s["sh_size"]:
                off = addr - s["sh_addr"]
                return s.data()[off:off + n]
        raise AssertionError(f"0x{addr:x}: not in a loaded section with contents")

    symtab = list(ef.get_section_by_name(".symtab").iter_symbols())
    symbols = {sym.name: sym["st_value"] for sym in symtab}
    sizes = {sym.name: sym["st_size"] for sym in symtab}
    return read, (symbols, sizes), fh


_FMT = {"FLOAT32_IEEE": "<f", "SBYTE": "<b", "UBYTE": "<B", "ULONG": "<I"}


def test_elf_round_trip_equals_the_sidecar(firmware, side):
    work, elf, a2l, target = firmware
    db, model = _load(a2l)
    read, (symbols, sizes), fh = _reader(elf)
    layouts = {r.name: r for r in db.query(model.RecordLayout).all()}
    n_mass, n_gear = len(side["axes"]["mass"]), len(side["axes"]["gear_ratio"])
    checked = 0
    # tables: each MAP's n_mass x n_gear float32 at its address, the gear ratio (Y) fastest
    # (COLUMN_DIR), decoded with its record layout's data type
    expected = _expected_tables(side)
    for ch in db.query(model.Characteristic).all():
        if ch.type != "MAP":
            continue
        assert ch.address == symbols[ch.name] != 0 and sizes[ch.name] == 4 * n_mass * n_gear, ch.name
        dtype = layouts[ch.deposit].fnc_values.datatype
        assert (dtype, layouts[ch.deposit].fnc_values.indexMode) == ("FLOAT32_IEEE", "COLUMN_DIR")
        got = np.frombuffer(read(ch.address, 4 * n_mass * n_gear), dtype="<f4").reshape(n_mass, n_gear)
        assert got.tobytes() == expected[ch.name].astype(np.float32).tobytes(), ch.name
        checked += got.size
    for ap in db.query(model.AxisPts).all():
        key = "mass" if ap.name.endswith("mass_axis") else "gear_ratio"
        assert ap.address == symbols[ap.name]
        got = np.frombuffer(read(ap.address, 4 * ap.maxAxisPoints), dtype="<f4")
        assert got.tobytes() == np.asarray(side["axes"][key], dtype=np.float32).tobytes(), ap.name
        checked += got.size
    for ch in db.query(model.Characteristic).all():
        if ch.type == "VALUE":
            prefix, suffix = (f"{NAME}_lqr_", "lqr") if ch.name.startswith(f"{NAME}_lqr_") else (f"{NAME}_", "empc")
            scalar = ch.name[len(prefix):]
            assert symbols[f"{NAME}_{suffix}_map"] < ch.address < symbols[f"{NAME}_{suffix}_map"] + sizes[f"{NAME}_{suffix}_map"], ch.name
            (v,) = struct.unpack("<f", read(ch.address, 4))
            assert np.float32(v) == np.float32(side["scalars"][scalar]), ch.name
            checked += 1
    epk = db.query(model.ModPar).one()
    addr_epk = epk.addr_epk[0].address
    assert addr_epk == symbols[f"{NAME}_epk"] != 0
    text = epk.epk.identifier.encode()
    assert read(addr_epk, len(text) + 1) == text + b"\0"
    meas = db.query(model.Measurement).all()
    for m in meas:
        base = m.symbol_link.symbolName.split(".")[0]
        assert symbols[base] <= m.ecu_address.address < symbols[base] + sizes[base], m.name
    fh.close()
    record_figure(f"A2L ELF round trip, {target} (STRICT update; float32 values equal to the sidecar)", checked)


def test_strict_update_checks_the_epk_type(firmware):
    """The EPK was SBYTE against a plain char array: STRICT stopped on whichever target's char differs
    (ARM EABI). Both ELFs declare it unsigned char; an A2L saying SBYTE fails on both."""
    work, elf, _, _ = firmware
    text = (work / f"{NAME}.a2l").read_text()
    assert "FNC_VALUES 1 UBYTE ROW_DIR DIRECT" in text
    (work / "sbyte.a2l").write_text(text.replace("FNC_VALUES 1 UBYTE ROW_DIR DIRECT", "FNC_VALUES 1 SBYTE ROW_DIR DIRECT"))
    proc = update_strict("sbyte.a2l", elf, "sbyte_fw.a2l", work)
    assert proc.returncode != 0 and f"CHARACTERISTIC {NAME}_epk" in proc.stdout + proc.stderr


def test_a2l_epk_refuses_an_a2l_without_addresses(tmp_path, capsys):
    # before a2ltool --update every address is 0x0: one line, exit 2, the file untouched
    src = tmp_path / "x.a2l"
    src.write_bytes((MAPS / f"{NAME}.a2l").read_bytes())
    code = main(["a2l-epk", str(src)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "run a2ltool --update ADDRESSES first" in err, err
    assert src.read_bytes() == (MAPS / f"{NAME}.a2l").read_bytes()
    src.write_text("not an a2l")
    assert main(["a2l-epk", str(src)]) == 2 and "not an A2L file" in capsys.readouterr().err
    assert main(["a2l-epk", str(tmp_path / "missing.a2l")]) == 2 and "cannot read" in capsys.readouterr().err


def test_a2l_is_deterministic_and_names_the_map(side):
    from codegen.render import render_map
    from codegen.sidecar import load_sidecar

    files = render_map(load_sidecar(MAPS / f"{NAME}.json"))
    assert files[f"{NAME}.a2l"] == (MAPS / f"{NAME}.a2l").read_bytes()
    assert side["hash"] in files[f"{NAME}.a2l"].decode()


# ---- the firmware's own symbol names: config a2l.inputs / outputs / context ---------------------------

#: A firmware that keeps the loop's structs under names of its own, one of them inside a struct.
OWN_FIRMWARE = """/* fw_main.c - a firmware with its own names for the loop's structs. */
#include "aj_loop.h"
#include "thesis_van.h"

int main(void);

aj_inputs_t motor_in;
struct drive_state {
    uint32_t tick;
    aj_outputs_t out;
    aj_ctx_t ctx;
} drive_state;

int main(void)
{
    if (aj_init(&drive_state.ctx, &thesis_van_empc_map, AJ_CTRL_FEEDBACK, 10.0f, 1800.0f, 8.658f, 0u) != 0) {
        return 1;
    }
    motor_in.omega_w = 20.0f;
    motor_in.omega_m = 8.658f * motor_in.omega_w;
    motor_in.request = 80.0f;
    motor_in.mass = 1800.0f;
    motor_in.gear = 8.658f;
    aj_step(&drive_state.ctx, &motor_in, &drive_state.out);
    ++drive_state.tick;
    return drive_state.out.flags == 0u ? 0 : 1;
}
"""
OWN_SYMBOLS = {"inputs": "motor_in", "outputs": "drive_state.out", "context": "drive_state.ctx"}


@pytest.fixture(scope="module")
def own_bundle(tmp_path_factory):
    """A sweep whose config names the firmware's variables (and nothing else differs)."""
    work = tmp_path_factory.mktemp("own")
    cfg = work / "van.yaml"
    cfg.write_text("a2l:\n" + "".join(f"  {k}: {v}\n" for k, v in OWN_SYMBOLS.items()))
    assert main(["sweep", str(cfg), "-o", str(work / "bundle")]) == 0
    return work / "bundle"


def _symbol_spans(elf):
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as fh:
        return {s.name: (s["st_value"], s["st_size"]) for s in ELFFile(fh).get_section_by_name(".symtab").iter_symbols()}


@pytest.mark.parametrize("target", list(TARGETS))
def test_a2l_of_a_firmware_with_its_own_names_updates_with_strict(own_bundle, tmp_path, target):
    """The MEASUREMENTs name the config's symbols, so STRICT resolves them in a firmware without the
    example (on both targets), each inside its variable; no hand edit of the A2L."""
    work = tmp_path / "fw"
    shutil.copytree(own_bundle, work)
    (work / "fw_main.c").write_text(OWN_FIRMWARE)
    elf = build_elf(target, work, ["fw_main.c", f"{NAME}.c", "aj_loop.c"])
    text = (work / f"{NAME}.a2l").read_text()
    assert "aj_example_" not in text
    check = subprocess.run([a2ltool(), f"{NAME}.a2l", "--check", "--strict"], cwd=work, capture_output=True, text=True)
    assert check.returncode == 0 and "No problems found" in check.stdout, check.stdout + check.stderr
    proc = update_strict(f"{NAME}.a2l", elf, "fw.a2l", work)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    db, model = _load(work / "fw.a2l")
    spans = _symbol_spans(elf)
    meas = {m.name: m for m in db.query(model.Measurement).all()}
    expected = set(measurement_names(OWN_SYMBOLS)) | {f"drive_state.out.flags.{f}" for f, _, _ in
                                                      parse_flags((work / "aj_loop.h").read_text())}
    assert set(meas) == expected
    for m in meas.values():
        base = m.symbol_link.symbolName.split(".")[0]
        start, size = spans[base]
        assert start != 0 and start <= m.ecu_address.address < start + size, m.name
    # the outputs and the context are the members of drive_state after its uint32_t tick
    assert meas["drive_state.out.torque"].ecu_address.address == spans["drive_state"][0] + 4
    assert meas["motor_in.omega_m"].ecu_address.address == spans["motor_in"][0]


@pytest.mark.parametrize("value,rule", [
    ({"inputs": "motor in"}, "a2l.inputs: must be a C variable or a member path"),
    ({"outputs": "state.int"}, "a2l.outputs: must be a C variable or a member path"),
    ({"context": "ctx[0]"}, "a2l.context: must be a C variable or a member path"),
    ({"context": "x" * 201}, "a2l.context: must be a C variable or a member path"),
    ({"outputs": "aj_example_in"}, "a2l.outputs: must differ from a2l.inputs"),
    ({"inputs": 3}, "a2l.inputs: Input should be a valid string"),
    ({"symbols": "a,b,c"}, "a2l.symbols: unknown key"),
])
def test_a2l_symbols_are_checked(capsys, tmp_path, value, rule):
    cfg = tmp_path / "van.yaml"
    cfg.write_text(json.dumps({"a2l": value}))
    out = tmp_path / "o"
    code, _, err = run_cli(capsys, "sweep", cfg, "-o", out)
    assert code == 2 and err.count("\n") == 1 and rule in err, err
    assert not out.exists()


@pytest.fixture(scope="module", params=list(TARGETS))
def law_firmware(request, tmp_path_factory):
    """The default map with an optimal feedforward law (synthetic values, tests/law_maps.py) built as the
    bundle (AJ_FF_LAW) for each target, its A2L updated from the ELF with STRICT: ``(work, elf, a2l,
    law, target)``."""
    from codegen.render import render_map
    from codegen.sidecar import load_sidecar
    from firmware_sim.ecu.build import c_sources
    from law_maps import with_synthetic_law

    ds = with_synthetic_law(load_sidecar(MAPS / f"{NAME}.json"))
    work = tmp_path_factory.mktemp(f"law_fw_{request.param}")
    for name, data in {**c_sources(), **render_map(ds)}.items():
        (work / name).write_bytes(data)
    shutil.copy(MAPS / "aj_example.c", work / "aj_example.c")
    check = subprocess.run([a2ltool(), f"{NAME}.a2l", "--check", "--strict"], cwd=work, capture_output=True, text=True)
    assert check.returncode == 0 and "No problems found" in check.stdout, check.stdout + check.stderr
    elf = build_elf(request.param, work, ["aj_example.c", f"{NAME}.c", "aj_loop.c"], entry="aj_example_init")
    proc = update_strict(f"{NAME}.a2l", elf, "fw.a2l", work)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return work, elf, work / "fw.a2l", ds.feedforward_law, request.param


def test_the_optimal_feedforwards_law_round_trips_through_the_elf(law_firmware):
    """An AJ_FF_LAW map's A2L describes the law editable as the tables are (the period a MAP over the shared axes, each
    set's slopes and taps a VAL_BLK in the C layout); after the STRICT update every value at its
    address is the law's float32, and every other object still is where it was named."""
    work, elf, a2l, law, target = law_firmware
    db, model = _load(a2l)
    read, (symbols, sizes), fh = _reader(elf)
    side = json.loads((MAPS / f"{NAME}.json").read_text())
    n_mass, n_gear = len(side["axes"]["mass"]), len(side["axes"]["gear_ratio"])
    expected = {f"{NAME}_ff_law_period": np.asarray(law["shuffle_period"])}
    for fb in ("ff", "lqr", "empc"):
        expected[f"{NAME}_ff_law_{fb}_slope"] = np.asarray(law[fb]["slope_factor"])
        expected[f"{NAME}_ff_law_{fb}_taps"] = np.asarray(law[fb]["taps"]).reshape(n_mass, n_gear, -1)
    found = {ch.name: ch for ch in db.query(model.Characteristic).all() if "_ff_law_" in ch.name}
    assert set(found) == set(expected)
    for name, want in expected.items():
        ch = found[name]
        assert not ch.read_only, name  # editable: verified on the exported DCM or CDFX, as the tables
        assert ch.type == ("MAP" if name.endswith("period") else "VAL_BLK"), name
        if ch.type == "VAL_BLK":
            assert list(ch.matrix_dim.numbers) == list(want.shape), name
        assert ch.address == symbols[name] != 0 and sizes[name] == 4 * want.size, name
        got = np.frombuffer(read(ch.address, 4 * want.size), dtype="<f4").reshape(want.shape)
        assert got.tobytes() == want.astype(np.float32).tobytes(), name
    ctx = symbols["aj_example_ctx"]
    law_meas = [m for m in db.query(model.Measurement).all() if ".law_" in m.name]
    assert len(law_meas) == 33
    for m in law_meas:  # the STRICT update placed every one inside the example's context
        assert ctx <= m.ecu_address.address < ctx + sizes["aj_example_ctx"], m.name
    fh.close()
    record_figure(f"A2L ELF round trip of the optimal feedforward's law, {target} (float32 values equal to the law)",
                  sum(v.size for v in expected.values()))
