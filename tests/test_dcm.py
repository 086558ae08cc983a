"""DCM export (exact float32 round trip), parser errors, ``calib verify EDITED.dcm`` and ``calib import-dcm``."""

import itertools
import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import run_cli
from codegen.dcm import AXES, SCALARS, TABLES, DcmError, dcm_text, f32_text, parse_dcm, table_values
from codegen.dcm_edit import apply_dcm

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "maps" / "thesis_van.json"
DCM = REPO / "maps" / "thesis_van.dcm"


@pytest.fixture(scope="module")
def side():
    return json.loads(MAP.read_text())


def scaled(text, block, factor):
    """DCM text with every WERT of GRUPPENKENNFELD `block` multiplied by `factor` (as a calibrator would)."""
    out, inside = [], False
    for line in text.splitlines():
        w = line.split()
        if w and w[0] == "GRUPPENKENNFELD":
            inside = w[1] == block
        if inside and w and w[0] == "WERT":
            line = "   WERT " + " ".join(repr(float(x) * factor) for x in w[1:])
        out.append(line)
    return "\n".join(out) + "\n"


# --- float32 exactness ---------------------------------------------------------

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False, allow_subnormal=True)


@given(f32)
def test_every_float32_reads_back_exactly(v):
    # Invariant over all finite float32 (0, -0, subnormals, max): the text reads back to the same bits.
    assert np.float32(float(f32_text(v))).tobytes() == np.float32(v).tobytes()


@pytest.mark.parametrize("v", [float("nan"), float("inf"), -float("inf"), 3.5e38, -1e39])
def test_non_finite_or_out_of_range_is_never_written(v):
    with pytest.raises(ValueError):
        f32_text(v)


def _synthetic(values, n_mass, n_gear):
    """A minimal map (what dcm_text reads) whose every table is filled from `values`."""
    it = itertools.cycle(values)
    take = lambda *shape: np.array([next(it) for _ in range(int(np.prod(shape)))], dtype=float).reshape(shape)  # noqa: E731
    plain = {"name": "van", "tool_version": "t",
             "axes": {"mass": np.cumsum(1.0 + np.abs(take(n_mass)) % 7).tolist(),
                      "gear_ratio": np.cumsum(0.5 + np.abs(take(n_gear)) % 3).tolist()},
             "scalars": {s: float(next(it)) for s, _, _ in SCALARS}}
    for key, shape in (("A", (2, 2)), ("B", (2,)), ("F0", (2,)), ("K", (2,)), ("gamma", ()), ("L", (2,)),
                       ("K_lqr", (2,)), ("lash_gain", ()), ("lash_speed", ()), ("lash_rate", ())):
        plain[key] = take(n_mass, n_gear, *shape).tolist()
    return plain


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 4), st.integers(2, 4), st.lists(f32, min_size=1, max_size=50))
def test_dcm_round_trip_is_exact_for_any_float32_tables(n_mass, n_gear, values):
    plain = _synthetic(values, n_mass, n_gear)
    blocks = parse_dcm(dcm_text(plain, "0" * 64))
    for suffix, key, index, _, _ in TABLES:
        b = blocks[f"van_{suffix}"]
        got = np.asarray(b.values, dtype=float).T.astype(np.float32)
        assert got.tobytes() == table_values(plain, key, index).astype(np.float32).tobytes()
    # and applying the untouched file to the map changes nothing
    edited, changes = apply_dcm(plain, blocks)
    assert changes == []
    assert all(edited[k] == plain[k] for k in ("A", "B", "F0", "K", "gamma", "L", "K_lqr", "lash_gain", "lash_speed",
                                               "lash_rate", "scalars"))


def test_repository_dcm_equals_the_c_tables(side):
    # Oracle: the float32 literals of the generated C file (the values the ECU holds): every DCM
    # table is the C array of the same name, [mass][gear].
    c_text = (REPO / "maps" / "thesis_van.c").read_text()
    shape = (len(side["axes"]["mass"]), len(side["axes"]["gear_ratio"]))
    blocks = parse_dcm(DCM.read_text())
    for suffix, *_ in TABLES:
        body = c_text.split(f"const aj_real_t thesis_van_{suffix}[THESIS_VAN_N_MASS][THESIS_VAN_N_GEAR] = {{")[1]
        floats = [float(x) for x in re.findall(r"AJ_R\(([^f]+)f,", body.split("};\n")[0])]
        c_table = np.array(floats, dtype=np.float32).reshape(shape)
        got = np.asarray(blocks[f"thesis_van_{suffix}"].values, dtype=float).T.astype(np.float32)
        assert got.tobytes() == c_table.tobytes(), suffix


def test_independent_reader_dcmreader(side, tmp_path, caplog):
    # dcmReader (PyPI) parses the exported file on its own: same names, units and float32 values.
    from dcmReader.dcm_reader import DcmReader

    caplog.set_level(logging.WARNING)
    reader = DcmReader()
    reader.read(str(DCM))
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
    maps = {m.name: m for m in reader.get_group_characteristic_maps()}
    assert set(maps) == {f"thesis_van_{s}" for s, *_ in TABLES}
    mass, gear = (np.asarray(side["axes"][k], dtype=np.float32) for k in ("mass", "gear_ratio"))
    for suffix, key, index, unit, _ in TABLES:
        m = maps[f"thesis_van_{suffix}"]
        assert (m.unit_values, m.unit_x, m.x_mapping, m.y_mapping) == (unit, "kg", "thesis_van_mass_axis",
                                                                       "thesis_van_gear_axis")
        ys = np.array(list(m.values), dtype=np.float32)
        assert ys.tobytes() == gear.tobytes()
        table = np.array([[m.values[y][x] for y in m.values] for x in list(m.values.values())[0]], dtype=np.float32)
        # By value, not by bits: dcmReader reads "-0" as the integer 0, so it
        # cannot return the sign of a zero (our own parser's exact round trip
        # of every float32 bit pattern is tested above).
        np.testing.assert_array_equal(table, table_values(side, key, index).astype(np.float32), err_msg=suffix)
        assert np.array(list(list(m.values.values())[0]), dtype=np.float32).tobytes() == mass.tobytes()
    params = {p.name: p for p in reader.get_parameters()}
    for suffix, unit, _ in SCALARS:
        assert np.float32(params[f"thesis_van_{suffix}"].value) == np.float32(side["scalars"][suffix])
        assert params[f"thesis_van_{suffix}"].unit == unit
    dists = {d.name: d for d in reader.get_distributions()}
    for suffix, key, unit, _ in AXES:
        assert np.array(dists[f"thesis_van_{suffix}"].values, dtype=np.float32).tobytes() == \
            np.asarray(side["axes"][key], dtype=np.float32).tobytes()
    assert side["hash"] in reader._file_header


# --- bad input: one line naming the block and the line --------------------------

def _line_of(text, needle):
    return next(i for i, line in enumerate(text.splitlines(), start=1) if needle in line)


@pytest.mark.parametrize("edit, block, msg", [
    (lambda t: t.replace("GRUPPENKENNFELD thesis_van_K1 ", "KENNFELD thesis_van_K1 "), "KENNFELD",
     "a block kind a map never holds"),
    (lambda t: t.replace("GRUPPENKENNFELD thesis_van_K1 ", "BOGUS thesis_van_K1 "), "BOGUS", "unknown block"),
    (lambda t: t.replace("GRUPPENKENNFELD thesis_van_K1 11 6", "GRUPPENKENNFELD thesis_van_K1 11 5"),
     "GRUPPENKENNFELD thesis_van_K1", "6 ST/Y rows, header says 5"),
    (lambda t: t.replace("GRUPPENKENNFELD thesis_van_K1 11 6", "GRUPPENKENNFELD thesis_van_K9 11 6"),
     "GRUPPENKENNFELD thesis_van_K9", "has no such object"),
    (lambda t: t.replace("ST/X   6.5 7.5 8.65799999", "ST/X   6.5 7.6 8.65799999"),
     "STUETZSTELLENVERTEILUNG thesis_van_gear_axis", "breakpoints differ"),
    (lambda t: t.replace("WERT 250", "WERT 25O"), "FESTWERT thesis_van_torque_max", "'25O' is not a number"),
    (lambda t: t.replace("WERT 0.00999999978", "WERT 0.02"), "FESTWERT thesis_van_ts", "cannot be edited"),
    (lambda t: t.replace('EINHEIT_W "N m s/rad"', 'EINHEIT_W "N m/rad"', 1), "GRUPPENKENNFELD thesis_van_K1",
     "unit 'N m/rad'"),
])
def test_bad_dcm_names_block_and_line(side, edit, block, msg):
    text = edit(DCM.read_text())
    with pytest.raises(DcmError) as err:
        apply_dcm(side, parse_dcm(text, "e.dcm"), "e.dcm")
    line = str(err.value)
    assert "\n" not in line and block in line and msg in line, line
    m = re.match(r"e\.dcm:(\d+): ", line)
    assert m, line
    n = int(m.group(1))
    assert block.split()[-1] in text.splitlines()[n - 1] or block.split()[0] in "".join(
        text.splitlines()[max(0, n - 30):n]), (n, line)


@pytest.mark.parametrize("block", ["FESTWERT thesis_van_K_ff", "GRUPPENKENNFELD thesis_van_K0 ",
                                   "STUETZSTELLENVERTEILUNG thesis_van_mass_axis"])
def test_block_without_end_says_missing_end(block):
    # The END of one block deleted: the next block header is where it should have been.
    lines = DCM.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(block))
    end = next(i for i in range(start, len(lines)) if lines[i].strip() == "END")
    del lines[end]
    nxt = next(i for i in range(end, len(lines)) if lines[i].split()[:1]
               and lines[i].split()[0] in ("FESTWERT", "STUETZSTELLENVERTEILUNG", "GRUPPENKENNFELD"))
    with pytest.raises(DcmError) as err:
        parse_dcm("\n".join(lines), "e.dcm")
    label = " ".join(block.split()[:2])
    assert str(err.value) == (f"e.dcm:{start + 1}: block {label} (line {start + 1}): missing END before line "
                              f"{nxt + 1} ({' '.join(lines[nxt].split()[:2])})")


def test_missing_table_is_named(side):
    text = DCM.read_text()
    start = text.index("GRUPPENKENNFELD thesis_van_gamma ")
    text = text[:start] + text[text.index("END\n", start) + 4:]
    with pytest.raises(DcmError, match=r"GRUPPENKENNFELD thesis_van_gamma: missing"):
        apply_dcm(side, parse_dcm(text, "e.dcm"), "e.dcm")


def test_gear_axis_of_one_table_differs(side):
    text = DCM.read_text()
    k0 = text.index("GRUPPENKENNFELD thesis_van_K0 ")
    text = text[:k0] + text[k0:].replace("ST/Y   8.65799999", "ST/Y   8.7", 1)
    with pytest.raises(DcmError) as err:
        apply_dcm(side, parse_dcm(text, "e.dcm"), "e.dcm")
    assert str(err.value).startswith(f"e.dcm:{_line_of(text, 'GRUPPENKENNFELD thesis_van_K0 ')}: ")
    assert "ST/Y differs from the map's gear axis" in str(err.value)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_non_numeric_value_is_refused_at_its_line(side, data):
    # Invariant: replacing any one number of any WERT/ST line by a non-number is an error at that line.
    lines = DCM.read_text().splitlines()
    numeric = [i for i, l in enumerate(lines) if l.split()[:1] and l.split()[0] in ("WERT", "ST/X", "ST/Y")]
    i = data.draw(st.sampled_from(numeric))
    words = lines[i].split()
    j = data.draw(st.integers(1, len(words) - 1))
    bad = data.draw(st.sampled_from(["nan", "NaN", "inf", "-Infinity", "1e999", "x", "1,5", "0x10", "--1", "1e"]))
    words[j] = bad
    lines[i] = "   " + " ".join(words)
    with pytest.raises(DcmError) as err:
        parse_dcm("\n".join(lines), "e.dcm")
    assert str(err.value).startswith(f"e.dcm:{i + 1}: "), str(err.value)


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_any_missing_or_extra_value_is_refused_in_its_block(side, data):
    # Invariant: dropping one number from, or adding one to, any WERT / ST line of a block is a count error
    # naming that block (at its END line), never a silently shifted table.
    lines = DCM.read_text().splitlines()
    numeric = [i for i, l in enumerate(lines) if l.split()[:1] and l.split()[0] in ("WERT", "ST/X")]
    i = data.draw(st.sampled_from(numeric))
    words = lines[i].split()
    if data.draw(st.booleans()) and len(words) > 2:
        del words[data.draw(st.integers(1, len(words) - 1))]
    else:
        words.append("1.5")
    lines[i] = "   " + " ".join(words)
    header = next(j for j in range(i, -1, -1) if lines[j].split()[0] in ("FESTWERT", "STUETZSTELLENVERTEILUNG",
                                                                         "GRUPPENKENNFELD"))
    end = next(j for j in range(i, len(lines)) if lines[j].strip() == "END")
    with pytest.raises(DcmError) as err:
        apply_dcm(side, parse_dcm("\n".join(lines), "e.dcm"), "e.dcm")
    msg = str(err.value)
    assert msg.startswith(f"e.dcm:{end + 1}: ") and " ".join(lines[header].split()[:2]) in msg, msg


def test_cli_bad_dcm_exit_2_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.dcm"
    bad.write_text(DCM.read_text().replace("WERT 60", "WERT sixty", 1))
    code, out, err = run_cli(capsys, "verify", bad, "--map", MAP, "-o", tmp_path / "v")
    assert code == 2 and err.count("\n") == 1 and "FESTWERT thesis_van_K_ff" in err and "bad.dcm:" in err, err
    assert not (tmp_path / "v").exists()
    code, out, err = run_cli(capsys, "import-dcm", bad, "--map", MAP, "-o", tmp_path / "o")
    assert code == 2 and "FESTWERT thesis_van_K_ff" in err and not (tmp_path / "o").exists()
    code, _, err = run_cli(capsys, "verify", bad)
    assert code == 2 and "--map" in err


# --- re-verification and import -------------------------------------------------

def test_scaled_k_table_verify_and_import(capsys, tmp_path, side):
    x13 = tmp_path / "k13.dcm"
    x13.write_text(scaled(DCM.read_text(), "thesis_van_K0", 1.3))
    code, out, err = run_cli(capsys, "verify", x13, "--map", MAP, "-o", tmp_path / "v", "--vehicles", "2")
    assert code == 0, err
    n_cells = len(side["axes"]["mass"]) * len(side["axes"]["gear_ratio"])
    assert f"{n_cells} changed values in 1 object" in out and "thesis_van_K0: 66 cells: [0][0] (mass 1650 kg" in out
    assert "worst check:" in out
    rep = json.loads((tmp_path / "v" / "verify.json").read_text())
    assert rep["passed"] and len(rep["changes"]) == n_cells and rep["map_hash"] == side["hash"]
    k0 = np.asarray(side["K"])[..., 0]
    k0_text = np.asarray(parse_dcm(DCM.read_text())["thesis_van_K0"].values, dtype=float).T
    k0_x13 = (k0_text * 1.3).astype(np.float32)  # what the edited file says, as the C table would hold it
    for ch in rep["changes"]:
        a, b = ch["index"]
        assert ch["table"] == "thesis_van_K0" and ch["new"] == float(k0_x13[a, b])

    # x3 destabilises: verify exits 1 naming the failed checks; import-dcm writes nothing
    x3 = tmp_path / "k3.dcm"
    x3.write_text(scaled(DCM.read_text(), "thesis_van_K0", 3.0))
    code, out, err = run_cli(capsys, "verify", x3, "--map", MAP, "-o", tmp_path / "v3", "--vehicles", "2")
    assert code == 1 and "grid_stability_empc" in err and "worst check:" in out
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("x")
    for outdir in (tmp_path / "none", existing):
        code, out, err = run_cli(capsys, "import-dcm", x3, "--map", MAP, "-o", outdir, "--vehicles", "2")
        assert code == 1 and "nothing written" in err
    assert not (tmp_path / "none").exists() and sorted(p.name for p in existing.iterdir()) == ["keep.txt"]

    # x1.3 imports: a new bundle, a new hash, the record of the import; the new DCM holds the new values
    code, out, err = run_cli(capsys, "import-dcm", x13, "--map", MAP, "-o", tmp_path / "new", "--vehicles", "2")
    assert code == 0, err
    names = sorted(p.name for p in (tmp_path / "new").iterdir())
    assert names == sorted(p.name for p in (REPO / "maps").iterdir())  # the bundle calib sweep writes
    new = json.loads((tmp_path / "new" / "thesis_van.json").read_text())
    rec = new["verification"]["dcm_import"]
    assert new["hash"] != side["hash"] and rec["parent_hash"] == side["hash"] and rec["source"] == "k13.dcm"
    assert len(rec["changes"]) == n_cells and new["verification"]["passed"]
    assert new["hash"] in (tmp_path / "new" / "thesis_van.c").read_text()
    assert np.asarray(new["K"])[..., 1].tolist() == np.asarray(side["K"])[..., 1].tolist()
    blocks = parse_dcm((tmp_path / "new" / "thesis_van.dcm").read_text())
    assert (np.asarray(blocks["thesis_van_K0"].values).T.astype(np.float32) == k0_x13).all()
    # the imported sidecar is a map calib verify accepts (hash intact) and it passes
    code, _, err = run_cli(capsys, "verify", tmp_path / "new" / "thesis_van.json", "-o", tmp_path / "v4",
                           "--vehicles", "2")
    assert code == 0, err

    # ... and calib simulate runs its own (edited) tables: the eMPC response changes, the feedforward's does not
    runs = {}
    for label, source in (("parent", MAP), ("edited", tmp_path / "new" / "thesis_van.json")):
        code, out, err = run_cli(capsys, "simulate", source, "--scenario", "tip_in_80", "--controller", "all",
                                 "--no-plots", "-o", tmp_path / f"sim-{label}")
        assert code == 0, err
        assert f"map: {source}, its own tables" in out
        runs[label] = json.loads((tmp_path / f"sim-{label}" / "metrics.json").read_text())
    parent, edited = runs["parent"]["empc"]["tip_in_80"], runs["edited"]["empc"]["tip_in_80"]
    assert abs(edited["settling_time"] - parent["settling_time"]) > 0.02, (parent, edited)  # > 2 samples
    shaft = {label: np.loadtxt(tmp_path / f"sim-{label}" / "empc.csv", delimiter=",", skiprows=1)[:, 4]
             for label in runs}
    assert np.abs(shaft["edited"] - shaft["parent"]).max() > 1.0  # N m
    assert runs["edited"]["ff"] == runs["parent"]["ff"] and runs["edited"]["none"] == runs["parent"]["none"]
    assert runs["edited"]["lqr"] == runs["parent"]["lqr"]  # K_lqr was not edited
    # calib design of the imported map: designed from its config, and it says the map's K differs there
    code, out, err = run_cli(capsys, "design", tmp_path / "new" / "thesis_van.json")
    assert code == 0, err
    note = out.strip().splitlines()[-1]
    assert note.startswith(f"map: designed from the config recorded in {tmp_path / 'new' / 'thesis_van.json'}")
    assert "differ from it in K (" in note and "imported from an edited k13.dcm" in note, note
    assert "K_lqr" not in note and "gamma" not in note

def test_bulk_float32_texts_equal_the_per_value_ones():
    """f32_texts (every table row of the file in one call) == f32_text value by value: random bit
    patterns and decimals, both zeros, subnormals of both formats, and the float32 overflow edge
    (values just below 2^128 - 2^103 round to the largest float32 and are written as it)."""
    from codegen.dcm import _F32_OVERFLOW, f32_text, f32_texts

    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**64, size=20000, dtype=np.uint64).view(np.float64)
    edges = [0.0, -0.0, 5e-324, 1e-45, 7e-46, 1.4e-45, float(np.finfo(np.float32).max),
             float(np.nextafter(_F32_OVERFLOW, 0.0)), -float(np.nextafter(_F32_OVERFLOW, 0.0)), 1.0, 60.0, 0.01]
    v = np.concatenate([bits, rng.normal(size=5000) * 10.0 ** rng.integers(-45, 38, size=5000), edges])
    v = v[np.isfinite(v) & (np.abs(v) < _F32_OVERFLOW)]
    assert f32_texts(v) == [f32_text(x) for x in v]
    for bad in (np.nan, np.inf, _F32_OVERFLOW, -1e39):
        with pytest.raises(ValueError) as one:
            f32_text(bad)
        with pytest.raises(ValueError) as bulk:
            f32_texts([1.0, bad, np.nan])
        assert str(bulk.value) == str(one.value)
