"""One release gate (issue 23, item 1): ``calib sweep``, ``calib verify``,
``calib report`` and ``calib import-dcm`` give the same verdict on the same
map, and only a map that passes every check is written as verified
(sidecar ``verification.passed``, ``<NAME>_VERIFIED 1u``, what ``aj_init``
accepts without ``AJ_INIT_ALLOW_UNVERIFIED``).

Three vehicles: the built-in thesis van, the new vehicle of the issue
(k = 8000 N m/rad, gear 9.73, 1400-2400 kg, gears 8 / 9 / 9.73 / 11: it
passes with the defaults since the traversal law is designed per grid
point), and the thesis van with a lash impact limit no design meets
(stability passes, a simulation check fails: the case where sweep used to
say "verification passed" and verify failed).
"""

from __future__ import annotations

import json
import re

import pytest
import yaml

from calib.config import default_config_text
from conftest import run_cli

#: 8 random vehicles instead of 32 (the box corners and the wide band are all
#: run whatever this says): the gate is the same function, a quarter of the time.
FEWER = {"verification": {"sample_vehicles": 8}}
NEW_VEHICLE = {"name": "k8000_van", "vehicle": {"k": 8000.0, "gear_ratio": 9.73},
               "grid": {"mass": {"start": 1400.0, "stop": 2400.0, "count": 6}, "gear_ratio": [8.0, 9.0, 9.73, 11.0]},
               **FEWER}
#: The approach scale fixed (auto would try all six factors in vain: 5 x the time; the search is
#: tests/test_approach_design.py's), and the hint says so.
TOO_STRICT = {"name": "strict_van", "verification": {"max_lash_impact_ratio": 0.2, "sample_vehicles": 8},
              "lash": {"approach_scale": 1.0}}
CASES = {"thesis_van": (FEWER, True), "k8000_van": (NEW_VEHICLE, True), "strict_van": (TOO_STRICT, False)}


def _config(tmp_path, overlay):
    if overlay is None:
        return None
    path = tmp_path / "vehicle.yaml"
    path.write_text(yaml.safe_dump(overlay))
    return path


@pytest.mark.parametrize("name", list(CASES))
def test_one_verdict_everywhere(capsys, tmp_path, name):
    overlay, passes = CASES[name]
    cfg = _config(tmp_path, overlay)
    args = [] if cfg is None else [cfg]
    out = tmp_path / "maps"
    code, text, err = run_cli(capsys, "sweep", *args, "-o", out)
    if not passes:
        # the gate refuses the map: nothing written, the failed check named with what to change
        assert code == 1 and not out.exists()
        assert "map verification failed: sim_lash_impact_ratio" in err and "nothing written" in err
        assert "to change: sim_lash_impact_ratio: lower lash.impact_torque or lash.approach_scale (fixed at 1 here" in err
        code, text, err = run_cli(capsys, "sweep", *args, "-o", out, "--allow-unstable")
        assert code == 0 and "writing a map that failed verification" in err
    else:
        assert code == 0, err
        assert re.search(r"verification\s+passed: all \d+ checks of calib verify", text)
    side = json.loads((out / f"{name}.json").read_text())
    header = (out / f"{name}.h").read_text()
    assert side["verification"]["passed"] is passes
    assert f"{name.upper()}_VERIFIED {'1u' if passes else '0u'}" in header
    gate = side["verification"]["gate"]

    # calib verify on the written map: the same checks, values and verdict
    code, _, err = run_cli(capsys, "verify", out / f"{name}.json", "-o", tmp_path / "v")
    assert code == (0 if passes else 1), err
    verify = json.loads((tmp_path / "v" / "verify.json").read_text())
    assert verify["passed"] is passes
    assert [(c["name"], c["passed"]) for c in verify["checks"]] == [(c["name"], c["passed"]) for c in gate["checks"]]
    for mine, theirs in zip(gate["checks"], verify["checks"]):
        assert mine["value"] == pytest.approx(theirs["value"], rel=1e-12, abs=1e-15), mine["name"]
        assert mine["limit"] == theirs["limit"]

    # calib report: the same verdict in the exit code and on the page
    code, _, err = run_cli(capsys, "report", out / f"{name}.json", "-o", tmp_path / "r")
    assert code == (0 if passes else 1), err
    html = (tmp_path / "r" / "report.html").read_text(encoding="utf-8")
    verdict = re.search(r'id="verdict"[^>]*>(.*?)<', html, re.S).group(1).strip()
    assert verdict == ("all checks pass" if passes else "FAILED")

    # calib import-dcm of the unedited DCM: the same checks, the same verdict, written only if it passes
    code, _, err = run_cli(capsys, "import-dcm", out / f"{name}.dcm", "--map", out / f"{name}.json",
                           "-o", tmp_path / "imp")
    assert code == (0 if passes else 1), err
    assert (tmp_path / "imp").exists() is passes
    if passes:
        imported = json.loads((tmp_path / "imp" / f"{name}.json").read_text())
        assert imported["verification"]["passed"] is True
        assert f"{name.upper()}_VERIFIED 1u" in (tmp_path / "imp" / f"{name}.h").read_text()


def test_the_gate_record_names_every_check_with_its_limit(capsys, tmp_path):
    """``verification.gate`` in the sidecar: the scenario and vehicles it ran and every check."""
    out = tmp_path / "maps"
    assert run_cli(capsys, "sweep", "-o", out)[0] == 0
    side = json.loads((out / "thesis_van.json").read_text())
    gate = side["verification"]["gate"]
    default = yaml.safe_load(default_config_text())
    assert gate["scenario"] == "thesis" and gate["vehicles"] == default["verification"]["sample_vehicles"]
    names = [c["name"] for c in gate["checks"]]
    assert names[:6] == ["grid_stability_empc", "midpoint_stability_empc", "grid_stability_lqr",
                         "midpoint_stability_lqr", "filter_pole", "map_bands"]
    assert {"sim_lash_impact_ratio", "sim_lash_wide_ratio", "sim_lash_impact_torque", "sim_lash_gap_time"} <= set(names)
    assert all(set(c) == {"name", "passed", "value", "limit"} and c["passed"] for c in gate["checks"])
    assert side["verification"]["violations"] == [] and side["verification"]["allow_unstable"] is False


def test_the_impact_hint_says_whether_the_approach_scale_was_searched():
    """With ``auto`` the gate already slowed the approach to the ladder's end; a fixed scale is a knob left."""
    from calib.acceptance import check_hint
    from calib.config import load_config, parse_config
    from calib.lash import APPROACH_LADDER

    auto = check_hint("sim_lash_impact_ratio", load_config(None))
    assert f"auto already tried down to x {min(APPROACH_LADDER):g}" in auto
    fixed = check_hint("sim_lash_impact_ratio", parse_config({"lash": {"approach_scale": 0.7}}))
    assert "lash.approach_scale (fixed at 0.7 here" in fixed and "already tried" not in fixed
    assert check_hint("sim_lash_impact_ratio") == auto and check_hint("no_such_check") == ""
    unsearched = check_hint("sim_lash_impact_ratio", load_config(None), searched=False)
    assert "auto searched no slower factor" in unsearched and "already tried" not in unsearched
