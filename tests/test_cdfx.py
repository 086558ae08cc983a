"""CDFX (ASAM CDF 2.0) beside the DCM: structure, exact round trip, re-verification and import, bad files.

Oracles: the DCM of the same map (its own tested parser), the sidecar's
float32 values, this project's XSD of the written subset (validated by lxml,
an independent XML Schema implementation), and the DCM path's verdicts.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import run_cli
from codegen.cdfx import cdfx_text, parse_cdfx
from codegen.dcm import AXES, SCALARS, TABLES, DcmError, parse_dcm, table_values
from codegen.dcm_edit import apply_dcm

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "maps" / "thesis_van.json"
DCM = REPO / "maps" / "thesis_van.dcm"
CDFX = REPO / "maps" / "thesis_van.cdfx"
XSD = Path(__file__).resolve().parent / "data" / "cdfx_subset.xsd"


@pytest.fixture(scope="module")
def side():
    return json.loads(MAP.read_text())


def test_the_file_matches_the_subset_schema():
    from lxml import etree

    schema = etree.XMLSchema(etree.parse(str(XSD)))
    doc = etree.parse(str(CDFX))
    assert schema.validate(doc), schema.error_log
    root = doc.getroot()
    assert root.tag == "MSRSW" and root.findtext("CATEGORY") == "CDF20"
    cats = [i.findtext("CATEGORY") for i in root.iter("SW-INSTANCE")]
    assert cats.count("MAP") == len(TABLES) and cats.count("COM_AXIS") == 2 and cats.count("VALUE") == len(SCALARS)
    k0 = next(i for i in root.iter("SW-INSTANCE") if i.findtext("SHORT-NAME") == "thesis_van_K0")
    refs = [c.findtext("SW-INSTANCE-REF") for c in k0.iter("SW-AXIS-CONT")]
    assert refs == ["thesis_van_mass_axis", "thesis_van_gear_axis"]
    assert [v.text for v in k0.find("SW-VALUE-CONT/SW-ARRAYSIZE")] == ["11", "6"]
    # A broken file is caught by the schema too (it is not a schema that accepts anything).
    bad = etree.fromstring(CDFX.read_bytes().replace(b"<V>11</V><V>6</V>", b"<V>11</V><V>6</V><V>2</V>", 1))
    assert not schema.validate(bad)


def test_a_map_is_laid_out_as_asam_example_files_lay_it_out(side):
    """One VG per Y (gear-ratio, second axis) breakpoint, LABEL that breakpoint, holding one V per X (mass)
    breakpoint, with SW-ARRAYSIZE (X, Y): the layout of the MAPs in ASAM's and ETAS's public CDF example
    files (an X axis of 7 points: 6 VG of 7 V for a 7 x 6 map). The map is not square (11 x 6), so a
    transposed file cannot pass."""
    from lxml import etree

    root = etree.parse(str(CDFX)).getroot()
    k0 = next(i for i in root.iter("SW-INSTANCE") if i.findtext("SHORT-NAME") == "thesis_van_K0")
    groups = k0.findall("SW-VALUE-CONT/SW-VALUES-PHYS/VG")
    mass, gear = side["axes"]["mass"], side["axes"]["gear_ratio"]
    assert len(groups) == len(gear) and len(mass) != len(gear)
    table = np.asarray(side["K"], dtype=float)[..., 0].astype(np.float32)
    for j, vg in enumerate(groups):
        assert np.float32(float(vg.findtext("LABEL"))) == np.float32(gear[j])
        assert [np.float32(float(v.text)) for v in vg.findall("V")] == list(table[:, j])


def test_values_equal_the_dcm_and_the_sidecar_in_float32(side):
    cdfx = parse_cdfx(CDFX.read_text(), "c")
    dcm = parse_dcm(DCM.read_text(), "d")
    assert set(cdfx) == set(dcm)
    name = side["name"]
    for key, block in dcm.items():
        other = cdfx[key]
        assert (other.kind, other.x, other.y, other.values) == (block.kind, block.x, block.y, block.values), key
    f32 = lambda a: np.asarray(a, dtype=float).astype(np.float32)  # noqa: E731
    for suffix, key, index, _, _ in TABLES:
        got = np.asarray(cdfx[f"{name}_{suffix}"].values, dtype=float).T
        assert (f32(got) == f32(table_values(side, key, index))).all(), suffix
    for suffix, key, _, _ in AXES:
        assert (f32(cdfx[f"{name}_{suffix}"].x) == f32(side["axes"][key])).all()
    for suffix, _, _ in SCALARS:
        assert f32(cdfx[f"{name}_{suffix}"].values[0][0]) == f32(side["scalars"][suffix])
    assert apply_dcm(side, cdfx, "c", cdfx=True)[1] == []  # an untouched file changes nothing


# Distinct axis values drawn from hypothesis' favoured floats (0, -0, 1, the extremes) collide often,
# so many draws are rejected by unique=True: a cost of generation, not a weaker test (every example
# that runs has distinct axes). The health check on it failed the suite now and then.
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(n_mass=st.integers(2, 5), n_gear=st.integers(2, 4), data=st.data())
def test_round_trip_is_exact_for_any_float32_tables(side, n_mass, n_gear, data):
    """Any finite float32 in any table (subnormals, -0, the extremes) reads back bit for bit."""
    f32 = st.floats(width=32, allow_nan=False, allow_infinity=False, allow_subnormal=True)
    plain = json.loads(json.dumps(side))
    plain["axes"] = {"mass": sorted(data.draw(st.lists(f32, min_size=n_mass, max_size=n_mass, unique=True))),
                     "gear_ratio": sorted(data.draw(st.lists(f32, min_size=n_gear, max_size=n_gear, unique=True)))}
    for key in ("A", "B", "F0", "K", "gamma", "L", "K_lqr", "lash_gain", "lash_speed", "lash_rate"):
        shape = (n_mass, n_gear) + np.shape(side[key])[2:]
        flat = data.draw(st.lists(f32, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
        plain[key] = np.asarray(flat, dtype=float).reshape(shape).tolist()
    blocks = parse_cdfx(cdfx_text(plain, "h"), "c")
    for suffix, key, index, _, _ in TABLES:
        got = np.asarray(blocks[f"{plain['name']}_{suffix}"].values, dtype=float).T.astype(np.float32)
        want = table_values(plain, key, index).astype(np.float32)
        assert got.tobytes() == want.tobytes(), suffix


def test_sweep_output_is_deterministic(side):
    from codegen.sidecar import load_sidecar
    from codegen.serialize import to_plain

    ds = load_sidecar(MAP)
    plain = to_plain(ds.as_dict())
    assert cdfx_text(plain, ds.hash) == cdfx_text(plain, ds.hash) == CDFX.read_text()
    assert "prelimcalibrated" in CDFX.read_text() and ds.hash in CDFX.read_text()


def _scaled(text: str, instance: str, factor: float) -> str:
    """CDFX text with every V of the MAP ``instance``'s values multiplied by ``factor`` (as a calibrator would)."""
    start = text.index(f"<SHORT-NAME>{instance}</SHORT-NAME>")
    lo, hi = text.index("<SW-VALUES-PHYS>", start), text.index("</SW-VALUES-PHYS>", start)
    body = re.sub(r"<V>([^<]+)</V>", lambda m: f"<V>{float(m.group(1)) * factor!r}</V>", text[lo:hi])
    return text[:lo] + body + text[hi:]


def test_edit_is_reverified_and_imported_like_a_dcm(capsys, tmp_path, side):
    """K0 x 1.3 in the CDFX: the same changed cells as the same edit in the DCM; verify passes, import writes
    the bundle (with a CDFX of the new values); K0 x 3 fails verification and import writes nothing."""
    from test_dcm import scaled as scaled_dcm

    x13 = tmp_path / "k13.cdfx"
    x13.write_text(_scaled(CDFX.read_text(), "thesis_van_K0", 1.3))
    d13 = tmp_path / "k13.dcm"
    d13.write_text(scaled_dcm(DCM.read_text(), "thesis_van_K0", 1.3))
    code, out, err = run_cli(capsys, "verify", x13, "--map", MAP, "-o", tmp_path / "v", "--vehicles", "2")
    assert code == 0, err
    code, out_d, err = run_cli(capsys, "verify", d13, "--map", MAP, "-o", tmp_path / "vd", "--vehicles", "2")
    assert code == 0, err
    rep = json.loads((tmp_path / "v" / "verify.json").read_text())
    rep_d = json.loads((tmp_path / "vd" / "verify.json").read_text())
    assert rep["changes"] == rep_d["changes"] and len(rep["changes"]) == 66
    assert rep["passed"] and "thesis_van_K0: 66 cells" in out

    x3 = tmp_path / "k3.cdfx"
    x3.write_text(_scaled(CDFX.read_text(), "thesis_van_K0", 3.0))
    code, out, err = run_cli(capsys, "verify", x3, "--map", MAP, "--vehicles", "2")
    assert code == 1 and "grid_stability_empc" in err
    code, out, err = run_cli(capsys, "import-dcm", x3, "--map", MAP, "-o", tmp_path / "none", "--vehicles", "2")
    assert code == 1 and not (tmp_path / "none").exists()

    code, out, err = run_cli(capsys, "import-dcm", x13, "--map", MAP, "-o", tmp_path / "new", "--vehicles", "2")
    assert code == 0, err
    new = json.loads((tmp_path / "new" / "thesis_van.json").read_text())
    assert new["verification"]["dcm_import"]["source"] == "k13.cdfx"
    blocks = parse_cdfx((tmp_path / "new" / "thesis_van.cdfx").read_text(), "n")
    want = np.asarray(parse_cdfx(x13.read_text(), "x")["thesis_van_K0"].values, dtype=float).astype(np.float32)
    assert (np.asarray(blocks["thesis_van_K0"].values, dtype=float).astype(np.float32) == want).all()


_PATH = "MSRSW/SW-SYSTEMS/SW-SYSTEM[1]/SW-INSTANCE-SPEC/SW-INSTANCE-TREE[1]/SW-INSTANCE["


@pytest.mark.parametrize("edit, expect", [
    (lambda t: t.replace("</MSRSW>", ""), "not well-formed XML"),
    (lambda t: t.replace("<V>11</V><V>6</V>", "<V>11</V><V>5</V>", 1), "SW-VALUES-PHYS: 6 VG, SW-ARRAYSIZE says 5"),
    (lambda t: t.replace("<VG>", "<VG><V>1.0</V>", 1), "/VG[1]: 12 V values, SW-ARRAYSIZE says 11"),
    (lambda t: t.replace("<V>11</V><V>6</V>", "<V>11</V><V>²</V>", 1), "'²' is not a positive integer"),
    (lambda t: t.replace("<V>60</V>", "<V>6_0</V>", 1), "'6_0' is not a number"),
    (lambda t: t.replace("thesis_van_K0<", "thesis_van_K9<", 1), "MAP thesis_van_K9: the map thesis_van has no such"),
    (lambda t: t.replace("<V>60</V>", "<V>sixty</V>", 1), "(thesis_van_K_ff)/SW-VALUE-CONT/SW-VALUES-PHYS/V[1]: 'sixty'"),
    (lambda t: t.replace("<V>60</V>", "<V>\u0666\u0660</V>", 1), "is not a number"),
    (lambda t: t.replace("<V>60</V>", "<V>1e39</V>", 1), "beyond the float32 range"),
    (lambda t: t.replace("<CATEGORY>MAP</CATEGORY>", "<CATEGORY>CURVE</CATEGORY>", 1), "category 'CURVE'"),
    (lambda t: t.replace("<CATEGORY>CDF20</CATEGORY>", "<CATEGORY>CDF10</CATEGORY>", 1), "only CDF20 is read"),
    (lambda t: t.replace("<SW-INSTANCE-REF>thesis_van_gear_axis</SW-INSTANCE-REF>",
                         "<SW-INSTANCE-REF>thesis_van_gears</SW-INSTANCE-REF>", 1), "'thesis_van_gears' is not a COM_AXIS"),
    (lambda t: t.replace("<UNIT-DISPLAY-NAME>N m/rad</UNIT-DISPLAY-NAME>", "<UNIT-DISPLAY-NAME>Nm/deg</UNIT-DISPLAY-NAME>",
                         1), "unit 'Nm/deg'"),
    # Entities: an exponential expansion would hang the parser, an external one read a file.
    (lambda t: t.replace('"cdf_v2.0.0.sl.dtd">', '"cdf_v2.0.0.sl.dtd" [<!ENTITY a "aaaaaaaaaa"><!ENTITY b '
                         '"&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;"><!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">]>', 1)
     .replace("<SHORT-NAME>thesis_van</SHORT-NAME>", "<SHORT-NAME>&c;</SHORT-NAME>", 1), "declares the entity 'a'"),
    (lambda t: t.replace('"cdf_v2.0.0.sl.dtd">', '"cdf_v2.0.0.sl.dtd" [<!ENTITY x SYSTEM "file:///etc/passwd">]>', 1)
     .replace("<SHORT-NAME>thesis_van</SHORT-NAME>", "<SHORT-NAME>&x;</SHORT-NAME>", 1), "declares the entity 'x'"),
    (lambda t: "", "not well-formed XML"),
])
def test_bad_cdfx_one_line_exit_2_nothing_written(capsys, tmp_path, edit, expect):
    bad = tmp_path / "bad.cdfx"
    bad.write_text(edit(CDFX.read_text()))
    for argv in (("verify", bad, "--map", MAP, "-o", tmp_path / "v"),
                 ("import-dcm", bad, "--map", MAP, "-o", tmp_path / "o")):
        code, out, err = run_cli(capsys, *argv)
        assert code == 2, err
        assert err.count("\n") == 1 and expect in err and f"{bad}:" in err, err
    assert not (tmp_path / "v").exists() and not (tmp_path / "o").exists()


def test_errors_name_the_line_and_element_path():
    text = CDFX.read_text().replace("<V>60</V>", "<V>x</V>", 1)
    with pytest.raises(DcmError) as err:
        parse_cdfx(text, "e.cdfx")
    line = next(k for k, row in enumerate(text.splitlines(), start=1) if "<V>x</V>" in row)
    msg = str(err.value)
    assert msg.startswith(f"e.cdfx:{line}: {_PATH}") and "(thesis_van_K_ff)" in msg, msg


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_corrupted_value_is_refused_or_read_exactly(side, data):
    """Any V of the file replaced by any text: a one-line DcmError, or a value read as that number."""
    text = CDFX.read_text()
    spots = [m.start(1) for m in re.finditer(r"<V>([^<]*)</V>", text)]
    at = data.draw(st.sampled_from(spots))
    end = text.index("</V>", at)
    word = data.draw(st.one_of(st.text(alphabet="0123456789.eE+-x ,", max_size=8),
                               st.sampled_from(["nan", "inf", "-0", "1e-45", "3.4e38", "3.5e38", ""])))
    edited = text[:at] + word + text[end:]
    try:
        blocks = parse_cdfx(edited, "e.cdfx")
        apply_dcm(side, blocks, "e.cdfx", cdfx=True)
    except DcmError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("e.cdfx:")
        return
    # Accepted: an ASCII number within float32, and the value the file now holds at that place.
    from codegen.dcm import _NUMBER

    assert _NUMBER.match(word.strip()), word
    v = float(word)
    assert np.isfinite(v) and abs(v) < 2.0 ** 128
    if text.rfind("<SW-ARRAYSIZE>", 0, at) > text.rfind("</SW-ARRAYSIZE>", 0, at):
        return  # a count: accepted only as the count it was
    held = {float(np.float32(x)) for b in blocks.values() for x in [*b.x, *b.y, *(u for row in b.values for u in row)]}
    assert float(np.float32(v)) in held, word
