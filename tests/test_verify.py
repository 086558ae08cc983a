"""``calib verify``: stability, robustness box, batch simulation, exit codes."""

import json
from pathlib import Path

import numpy as np
import pytest

from calib.loop_matrix import closed_loop_matrix, spectral_radius
from calib.model import discrete_plant
from calib.verify import robustness_box
from codegen.sidecar import load_sidecar
from codegen.serialize import content_hash

from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
CHECKS = ["grid_stability_empc", "midpoint_stability_empc", "grid_stability_lqr", "midpoint_stability_lqr",
          "filter_pole", "map_bands", "robust_stability_empc", "robust_stability_lqr", "sim_settling_time",
          "sim_gap_openings", "sim_overshoot_pct", "sim_lash_impact_ratio", "sim_lash_wide_ratio",
          "sim_lash_impact_torque", "sim_lash_settling_time", "sim_lash_gap_time"]



def test_repository_map_passes(capsys, tmp_path):
    code, out, err = run_cli(capsys, "verify", REPO / "maps" / "thesis_van.json", "-o", tmp_path, "--vehicles", "6")
    assert code == 0, err
    rep = json.loads((tmp_path / "verify.json").read_text())
    assert rep["passed"] is True and [c["name"] for c in rep["checks"]] == CHECKS
    assert rep["simulation"]["n_vehicles"] == 6 and set(rep["simulation"]["worst"]) == {"tip_in_80", "tip_out", "tip_in_200"}
    side = json.loads((REPO / "maps" / "thesis_van.json").read_text())
    assert rep["hash"] == side["hash"]
    grid = next(c for c in rep["checks"] if c["name"] == "grid_stability_empc")
    assert grid["value"] == pytest.approx(max(map(max, side["cl_radius_empc"])), rel=1e-12)
    assert "robust_stability_empc" in out and "pass" in out


def test_robust_radius_by_hand(default_config):
    """The worst corner reported equals a loop rebuilt by hand for that corner."""
    side = json.loads((REPO / "maps" / "thesis_van.json").read_text())
    t = load_sidecar(REPO / "maps" / "thesis_van.json")
    ma, ga = t.mass_axis, t.gear_axis
    check = robustness_box(default_config, t)[0]
    w = check.where
    a, b = list(ma).index(w["mass"]), list(ga).index(w["gear_ratio"])
    A, B = discrete_plant(default_config, w["mass"] * (1 + w["mass_error"]), w["gear_ratio"],
                          1 + w["stiffness_error"], 1 + w["damping_error"])
    M = closed_loop_matrix(A, B, t.K[a, b], np.asarray(1 + t.gamma[a, b]), t.L[a, b], t.A[a, b], t.B[a, b])
    assert float(spectral_radius(M)) == pytest.approx(check.value, rel=1e-12)
    # And it is worse than the nominal loop at that point.
    assert check.value > side["cl_radius_empc"][a][b]


def test_sidecar_of_an_earlier_version(capsys, tmp_path):
    """A sidecar whose config predates the robustness keys still verifies (defaults apply)."""
    side = json.loads((REPO / "maps" / "thesis_van.json").read_text())
    for key in ("robust_mass_fraction", "robust_stiffness_fraction", "robust_damping_fraction",
                "robust_stability_margin", "sample_vehicles", "seed", "max_settling_time",
                "max_gap_openings", "max_overshoot_pct"):
        side["config"]["verification"].pop(key)
    side["tool_version"] = "0.0.9"
    side["hash"] = content_hash(side)
    old = tmp_path / "old.json"
    old.write_text(json.dumps(side))
    code, _, err = run_cli(capsys, "verify", old, "-o", tmp_path, "--vehicles", "2")
    assert code == 0, err
    assert json.loads((tmp_path / "verify.json").read_text())["tool_version"] == "0.0.9"


def test_edited_sidecar_is_rejected(capsys, tmp_path):
    side = json.loads((REPO / "maps" / "thesis_van.json").read_text())
    side["K"][0][0][0] *= 2
    bad = tmp_path / "edited.json"
    bad.write_text(json.dumps(side))
    code, _, err = run_cli(capsys, "verify", bad, "-o", tmp_path)
    assert code == 2 and "content hash mismatch" in err and not (tmp_path / "verify.json").exists()


@pytest.mark.parametrize("text,msg", [("{", "not a readable map sidecar"), ("[1]", "top level is not an object"),
                                      ('{"A": 1}', "missing config")])
def test_not_a_sidecar(capsys, tmp_path, text, msg):
    f = tmp_path / "x.json"
    f.write_text(text)
    code, _, err = run_cli(capsys, "verify", f, "-o", tmp_path)
    assert code == 2 and msg in err and err.count("\n") == 1


def test_failing_limits_exit_1_and_name_them(capsys, default_data, write_config, tmp_path):
    default_data["verification"]["max_settling_time"] = 0.1
    default_data["verification"]["robust_stability_margin"] = 0.2  # radius must stay below 0.8
    code, out, err = run_cli(capsys, "verify", write_config(default_data), "-o", tmp_path, "--vehicles", "2")
    assert code == 1
    assert "sim_settling_time" in err and "robust_stability_empc" in err
    rep = json.loads((tmp_path / "verify.json").read_text())
    failed = {c["name"] for c in rep["checks"] if not c["passed"]}
    # max_settling_time limits empc_lash's settling too (its robust check).
    assert failed == {"sim_settling_time", "robust_stability_empc", "robust_stability_lqr", "sim_lash_settling_time"}
    assert rep["passed"] is False


def test_same_seed_same_vehicles(capsys, tmp_path):
    for sub in ("a", "b"):
        assert run_cli(capsys, "verify", "-o", tmp_path / sub, "--vehicles", "3")[0] == 0
    a = json.loads((tmp_path / "a" / "verify.json").read_text())["simulation"]
    b = json.loads((tmp_path / "b" / "verify.json").read_text())["simulation"]
    assert a == b


def test_design_sweep_and_verify_share_the_check_names(default_config, default_data):
    """One engine: the same names (and, at a grid point, the same verdict) in all three commands."""
    from calib.design import design_point
    from calib.report import design_checks
    from calib.sweep import sweep
    from calib.verify import stability_checks
    from codegen.sidecar import load_sidecar

    res = sweep(default_config)
    ds = load_sidecar(REPO / "maps" / "thesis_van.json")
    assert [c.name for c in res.checks] == [c.name for c in stability_checks(default_config, ds)] == CHECKS[:6]
    point = design_checks(default_config, design_point(default_config, res.mass_axis[2], res.gear_axis[1]))
    assert [c.name for c in point] == ["grid_stability_empc", "grid_stability_lqr", "filter_pole"]
    grid = {c.name: c for c in res.checks}
    for c in point:  # the worst grid point bounds every single point
        assert c.passed and abs(c.value) <= abs(grid[c.name].value)
