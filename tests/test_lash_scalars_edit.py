"""The backlash scalars of empc_lash in the exchange files: in the A2L, the DCM and the CDFX, editable where they
are a config value, read-only where they derive from others, and re-verified on import like the tables."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from conftest import run_cli
from codegen.dcm import LASH_DERIVED, LASH_SCALARS

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "maps" / "thesis_van.json"
DCM = REPO / "maps" / "thesis_van.dcm"
CDFX = REPO / "maps" / "thesis_van.cdfx"
A2L = REPO / "maps" / "thesis_van.a2l"


def _dcm_edit(text: str, name: str, value: float) -> str:
    i = text.index(f"FESTWERT {name}\n")
    j = text.index("   WERT ", i)
    return text[:j] + f"   WERT {value!r}" + text[text.index("\n", j):]


def _cdfx_edit(text: str, name: str, value: float) -> str:
    i = text.index(f"<SHORT-NAME>{name}</SHORT-NAME>")
    j = text.index("<SW-VALUES-PHYS><V>", i) + len("<SW-VALUES-PHYS><V>")
    return text[:j] + repr(value) + text[text.index("</V>", j):]


def test_every_lash_scalar_is_in_the_a2l_dcm_and_cdfx():
    side = json.loads(MAP.read_text())
    a2l, dcm, cdfx = A2L.read_text(), DCM.read_text(), CDFX.read_text()
    for suffix, unit, _ in LASH_SCALARS:
        for prefix, kind in (("thesis_van", "empc"), ("thesis_van_lqr", "lqr")):
            m = re.search(rf"/begin CHARACTERISTIC {prefix}_{suffix} \"[^\"]*\" VALUE .*?/end CHARACTERISTIC", a2l, re.S)
            assert m, (prefix, suffix)
            assert f'SYMBOL_LINK "thesis_van_{kind}_map.{suffix}" 0' in m.group(0)
            assert ("READ_ONLY" in m.group(0)) == (suffix in LASH_DERIVED), suffix
        assert f"FESTWERT thesis_van_{suffix}\n" in dcm and f"<SHORT-NAME>thesis_van_{suffix}</SHORT-NAME>" in cdfx
        assert suffix in side["scalars"]


@pytest.mark.parametrize("fmt", ["dcm", "cdfx"])
def test_an_edited_gap_is_reverified_and_imported(capsys, tmp_path, fmt):
    """lash_alpha 0.05 -> 0.06 rad: the derived scalars follow (margin, plausible band, gap-phase bound), the
    edited map's config says vehicle.alpha 0.06 (the verification's plant has that gap), verify passes and
    import writes a bundle whose C map holds the new values."""
    src = DCM if fmt == "dcm" else CDFX
    edit = _dcm_edit if fmt == "dcm" else _cdfx_edit
    path = tmp_path / f"alpha.{fmt}"
    path.write_text(edit(src.read_text(), "thesis_van_lash_alpha", 0.06))
    code, out, err = run_cli(capsys, "verify", path, "--map", MAP, "-o", tmp_path / "v", "--vehicles", "2")
    assert code == 0, err
    rep = json.loads((tmp_path / "v" / "verify.json").read_text())
    changed = {c["table"]: c["new"] for c in rep["changes"]}
    assert set(changed) == {"thesis_van_lash_alpha", "thesis_van_lash_margin", "thesis_van_lash_alpha_min",
                            "thesis_van_lash_alpha_max", "thesis_van_lash_timeout"}, changed
    assert changed["thesis_van_lash_margin"] == pytest.approx(2 * 0.2 * 0.06, rel=1e-6)
    assert changed["thesis_van_lash_alpha_min"] == pytest.approx(0.5 * 0.06, rel=1e-6)
    code, out, err = run_cli(capsys, "import-dcm", path, "--map", MAP, "-o", tmp_path / "new", "--vehicles", "2")
    assert code == 0, err
    new = json.loads((tmp_path / "new" / "thesis_van.json").read_text())
    assert new["config"]["vehicle"]["alpha"] == pytest.approx(0.06) and new["scalars"]["lash_alpha"] == pytest.approx(0.06)
    header = (tmp_path / "new" / "thesis_van.h").read_text()
    assert re.search(r"#define THESIS_VAN_LASH_ALPHA AJ_R\(0\.0599999", header), header[:200]


@pytest.mark.parametrize("fmt", ["dcm", "cdfx"])
def test_a_derived_scalar_alone_is_refused(capsys, tmp_path, fmt):
    src = DCM if fmt == "dcm" else CDFX
    edit = _dcm_edit if fmt == "dcm" else _cdfx_edit
    path = tmp_path / f"margin.{fmt}"
    path.write_text(edit(src.read_text(), "thesis_van_lash_margin", 0.03))
    code, out, err = run_cli(capsys, "import-dcm", path, "--map", MAP, "-o", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1, err
    assert "thesis_van_lash_margin: derived from lash_alpha and lash.size_tolerance" in err
    assert not (tmp_path / "o").exists()


def test_an_edited_detection_threshold_goes_to_its_config_key(capsys, tmp_path):
    path = tmp_path / "detect.dcm"
    path.write_text(_dcm_edit(DCM.read_text(), "thesis_van_lash_detect", 12.0))
    code, out, err = run_cli(capsys, "import-dcm", path, "--map", MAP, "-o", tmp_path / "new", "--vehicles", "2")
    assert code == 0, err
    new = json.loads((tmp_path / "new" / "thesis_van.json").read_text())
    assert new["config"]["lash"]["contact_torque"] == 12.0 and new["scalars"]["lash_detect"] == 12.0
    assert [c["table"] for c in new["verification"]["dcm_import"]["changes"]] == ["thesis_van_lash_detect"]


@pytest.mark.parametrize("value, expect", [(0.0, "thesis_van_lash_rate: cell [0][0] is 0"),
                                           (1e-45, "thesis_van_lash_timeout: the edited values make it")])
def test_a_lash_rate_cell_that_unbounds_the_gap_phase_is_refused(capsys, tmp_path, value, expect):
    """A lash_rate cell edited to 0 (or to a denormal) leaves the gap-phase bound without a slowest approach:
    exit 2 naming the table and cell or the derived scalar, not an internal error (found by the CDFX
    corruption property)."""
    text = CDFX.read_text()
    i = text.index("<SHORT-NAME>thesis_van_lash_rate</SHORT-NAME>")
    j = text.index("<V>", text.index("<VG>", i)) + len("<V>")
    path = tmp_path / "rate.cdfx"
    path.write_text(text[:j] + repr(value) + text[text.index("</V>", j):])
    code, out, err = run_cli(capsys, "import-dcm", path, "--map", MAP, "-o", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and expect in err, err
    assert not (tmp_path / "o").exists()
