"""The approach speed of ``empc_lash`` designed per vehicle (issue 22, item 4):
``lash.approach_scale: auto`` lets the release gate pick, per vehicle, the
fastest factor of ``calib.lash.APPROACH_LADDER`` on the approach speeds whose
robust checks pass with ``lash.approach_margin`` to spare.

Oracle: the gate's own checks, run on the same vehicle with the factor fixed
(``approach_scale: 1``): the smaller-backlash van fails them there, so the
automatic choice is what makes it pass, and ``calib verify`` of the written
map (an independent run of every check) agrees with the sweep.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from calib.config import load_config
from calib.lash import APPROACH_LADDER
from calib.sweep import sweep
from conftest import run_cli
from firmware_sim.evaluation.map_checks import release_gate

#: A van with 0.7 x the thesis van's backlash and a softer shaft (the
#: vehicle `calib identify` was tried on): with the thesis van's approach
#: speeds its box corners close the gap at 0.72 x FF + eMPC's impact (limit
#: 0.6) and a 0.5 x backlash at 1.24 x (limit 1).
SMALL_GAP_VAN = {"name": "van_b", "vehicle": {"k": 8400.0, "c": 70.0, "alpha": 0.035, "J_w0": 230.0, "gear_ratio": 9.73},
                 "grid": {"mass": {"start": 1400.0, "stop": 2400.0, "count": 6}, "gear_ratio": [8.0, 9.0, 9.73, 11.0]}}


def _config(tmp_path, overlay, name="vehicle.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(overlay))
    return path


def test_a_smaller_backlash_gets_a_slower_approach_and_passes(capsys, tmp_path):
    fixed = _config(tmp_path, {**SMALL_GAP_VAN, "lash": {"approach_scale": 1.0}}, "fixed.yaml")
    # Its own approach speeds fixed at the thesis van's: the gate refuses the map.
    code, _, err = run_cli(capsys, "sweep", fixed, "-o", tmp_path / "fixed")
    assert code == 1 and "map verification failed: sim_lash_" in err and not (tmp_path / "fixed").exists()
    # With the default (auto) the gate slows the approach until both ratio checks have their margin.
    code, text, err = run_cli(capsys, "sweep", _config(tmp_path, SMALL_GAP_VAN), "-o", tmp_path / "maps")
    assert code == 0, err
    side = json.loads((tmp_path / "maps" / "van_b.json").read_text())
    record = side["verification"]["lash_approach"]
    assert side["verification"]["passed"] is True
    scale = record["scale"]
    assert scale in APPROACH_LADDER and scale < 1.0
    assert side["config"]["lash"]["approach_scale"] == scale  # the map's config records the factor
    tried = record["tried"]
    assert [t["scale"] for t in tried] == list(APPROACH_LADDER[:len(tried)]) and tried[-1]["scale"] == scale
    assert not any(t["with_margin"] for t in tried[:-1]) and tried[-1]["with_margin"]
    for name in ("sim_lash_impact_ratio", "sim_lash_wide_ratio"):
        assert tried[-1][name]["margin"] >= record["margin"] == 0.05
    assert f"x {scale:g} of the configured speeds" in text
    # calib verify of the written map runs every check again: the same verdict.
    code, _, err = run_cli(capsys, "verify", tmp_path / "maps" / "van_b.json", "-o", tmp_path / "verify")
    assert code == 0, err
    report = json.loads((tmp_path / "verify" / "verify.json").read_text())
    assert report["passed"] is True
    # So does calib verify of the config itself: it designs the tables the sweep wrote.
    code, _, err = run_cli(capsys, "verify", _config(tmp_path, SMALL_GAP_VAN), "-o", tmp_path / "verify_cfg")
    assert code == 0, err
    assert json.loads((tmp_path / "verify_cfg" / "verify.json").read_text())["passed"] is True


def test_a_vehicle_with_margin_keeps_its_speeds(capsys, tmp_path):
    # The built-in van passes with margin at x 1: one try, and the map is the
    # one a config that fixes the factor at 1 gives (every table and scalar,
    # the resolved config); only the search record, and with it the content
    # hash (EPK), differ.
    code, _, err = run_cli(capsys, "sweep", "-o", tmp_path / "auto")
    assert code == 0, err
    code, _, err = run_cli(capsys, "sweep", _config(tmp_path, {"lash": {"approach_scale": 1}}), "-o", tmp_path / "one")
    assert code == 0, err
    auto, one = (json.loads((tmp_path / d / "thesis_van.json").read_text()) for d in ("auto", "one"))
    assert [t["scale"] for t in auto["verification"]["lash_approach"]["tried"]] == [1.0]
    assert "lash_approach" not in one["verification"]  # a fixed factor is not searched
    auto["verification"].pop("lash_approach")
    for side in (auto, one):
        side.pop("hash")
    assert auto == one


def test_a_fixed_factor_scales_both_speed_tables_and_nothing_else(tmp_path):
    base, half = (sweep(load_config(_config(tmp_path, {"lash": {"approach_scale": s}}, f"s{s}.yaml")))
                  for s in (1.0, 0.5))
    assert np.array_equal(half.design.lash_rate, 0.5 * base.design.lash_rate)
    assert np.array_equal(half.design.lash_speed, 0.5 * base.design.lash_speed)
    for key in ("K", "gamma", "L", "A", "B", "F0", "lash_gain", "K_lqr"):
        assert np.array_equal(getattr(half.design, key), getattr(base.design, key)), key
    # A slower approach lengthens the gap-phase bound with it (lash_timeout follows min(lash_rate)).
    from calib.lash import gap_time_bound
    assert gap_time_bound(half.config, half.design.lash_rate) == pytest.approx(
        2.0 * gap_time_bound(base.config, base.design.lash_rate), rel=1e-12)


def test_the_gate_falls_back_to_the_first_passing_factor_then_to_one(tmp_path):
    # Unreachable margin: no factor has it, so the first that passes at all
    # is kept; an unreachable limit: none passes, the factor stays 1 and the gate fails.
    overlay = {"verification": {"sample_vehicles": 4}, "lash": {"approach_margin": 0.99}}
    ds, _ = release_gate(sweep(load_config(_config(tmp_path, overlay, "m.yaml"))))
    rec = ds.verification["lash_approach"]
    assert len(rec["tried"]) == len(APPROACH_LADDER) and rec["scale"] == 1.0 and ds.verification["passed"]
    overlay = {"verification": {"sample_vehicles": 4, "max_lash_impact_ratio": 0.05}}
    ds, _ = release_gate(sweep(load_config(_config(tmp_path, overlay, "s.yaml"))))
    rec = ds.verification["lash_approach"]
    assert not any(t["passed"] for t in rec["tried"]) and rec["scale"] == 1.0 and not ds.verification["passed"]


@pytest.mark.parametrize("value", [0, -0.0, -1e-320, 1.0000000000000002, 1.5, "fast", True, None, "nan", ".inf", [0.5]])
def test_a_bad_factor_is_one_line_naming_the_key(capsys, tmp_path, value):
    path = tmp_path / "v.yaml"
    text = yaml.safe_dump({"lash": {"approach_scale": value}})
    if value in ("nan", ".inf"):
        text = f"lash:\n  approach_scale: .{value.lstrip('.')}\n"
    path.write_text(text)
    code, out, err = run_cli(capsys, "sweep", path, "-o", tmp_path / "maps")
    assert code == 2 and not (tmp_path / "maps").exists()
    line = err.strip()
    assert "\n" not in line and "lash.approach_scale" in line and "must be 'auto' or a number in (0, 1]" in line
    assert "Traceback" not in err


def test_a_denormal_factor_is_refused_by_the_map_bands(capsys, tmp_path):
    # Inside (0, 1] but no approach to speak of: the gap-phase bound leaves its
    # plausible band (aj_init would refuse the map), so the gate fails on
    # map_bands naming lash_timeout and writes nothing (it used to be an
    # internal error: the infinite bound did not fit an integer).
    for scale in (1e-320, 1e-6):
        path = _config(tmp_path, {"lash": {"approach_scale": scale}}, f"v{scale}.yaml")
        code, _, err = run_cli(capsys, "sweep", path, "-o", tmp_path / "maps")
        assert code == 1 and not (tmp_path / "maps").exists() and "internal error" not in err, err
        assert "map verification failed: map_bands" in err and "lash_timeout" in err
