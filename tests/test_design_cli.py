"""``calib design``: output keys, bad input and unstable designs."""

import json
import subprocess
import sys

import numpy as np
import pytest

from calib_cli.main import main
from calib.design import design_point

from conftest import run_cli, set_dotted

PINNED_KEYS = {
    "A", "B", "K", "gamma", "alpha", "L", "K_lqr", "ts", "Np", "Nc", "Q", "R", "mass",
    "gear_ratio", "J_m", "J_w", "k", "c", "shuffle_hz", "damping_ratio",
    "cl_radius_empc", "cl_radius_lqr",
}



def test_json_has_pinned_keys_at_full_precision(capsys, default_config):
    code, out, err = run_cli(capsys, "design", "--json", "--mass", "2400", "--gear", "9.5")
    assert code == 0, err
    rec = json.loads(out)
    assert PINNED_KEYS <= rec.keys()
    d = design_point(default_config, 2400.0, 9.5)
    # Full float64 precision: the JSON round-trips to the same doubles.
    assert rec["K"] == d.K.tolist()
    assert rec["gamma"] == float(d.gamma)
    assert rec["A"] == d.A.tolist()
    assert rec["mass"] == 2400.0 and rec["gear_ratio"] == 9.5
    assert np.asarray(rec["A"]).shape == (2, 2) and len(rec["B"]) == 2 and len(rec["L"]) == 2
    assert rec["stable"] is True and rec["cl_radius_empc"] < 1


def test_table_is_default_and_readable(capsys):
    code, out, _ = run_cli(capsys, "design")
    assert code == 0
    assert "eMPC K" in out and "observer L" in out and "verdict" in out and "stable" in out
    assert "8.658" in out and "1800 kg" in out


def test_console_script_reports_without_traceback(tmp_path):
    bad = tmp_path / "v.yaml"
    bad.write_text("name: [\n")
    proc = subprocess.run([sys.executable, "-m", "calib_cli.main", "design", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def _bad(default_data, dotted, value):
    return set_dotted(default_data, dotted, value)


BAD_CASES = [
    ("vehicle.mass_nominal", "abc", "vehicle.mass_nominal", "number"),
    ("vehicle.J_m", float("nan"), "vehicle.J_m", "finite"),
    ("vehicle.k", float("inf"), "vehicle.k", "finite"),
    ("vehicle.J_m", 0.0, "vehicle.J_m", "greater than 0"),
    ("vehicle.J_w0", -203.48, "vehicle.J_w0", "greater than 0"),
    ("vehicle.k", -1.0, "vehicle.k", "greater than 0"),
    ("vehicle.gear_ratio", 0, "vehicle.gear_ratio", "greater than 0"),
    ("controller.ts", 0.0, "controller.ts", "greater than 0"),
    ("vehicle.c", -5.0, "vehicle.c", "greater than or equal to 0"),
    ("controller.Nc", 0, "controller.Nc", "greater than or equal to 1"),
    ("controller.Nc", 31, "controller.Nc", "must not exceed controller.Np (30) (got 31)"),
    ("controller.Q", [[1.0, 2.0], [0.0, 1.0]], "controller.Q", "symmetric"),
    ("controller.Q", [[1.0, 2.0], [2.0, 1.0]], "controller.Q", "positive semi-definite"),
    ("controller.Q", [[1.0, 0.0]], "controller.Q", "2x2"),
    ("controller.R", 0.0, "controller.R", "greater than 0"),
    ("controller.R", -1.0, "controller.R", "greater than 0"),
    ("observer.poles", [1.2, 0.5], "observer.poles", "outside the unit circle"),
    ("observer.poles", [[0.6, 0.9], [0.6, -0.9]], "observer.poles", "outside the unit circle"),
    ("observer.poles", [[0.5, 0.1], [0.5, 0.2]], "observer.poles", "conjugate"),
    ("vehicle.bogus", 1.0, "vehicle.bogus", "unknown key"),
    ("name", "van; int x", "name", "C identifier"),
]


@pytest.mark.parametrize("dotted,value,field,rule", BAD_CASES, ids=[f"{c[0]}={c[1]!r}" for c in BAD_CASES])
def test_bad_config_gives_one_line_error_naming_field(capsys, default_data, write_config, dotted, value, field, rule):
    path = write_config(_bad(default_data, dotted, value))
    code, out, err = run_cli(capsys, "design", str(path))
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"{field}:" in lines[0] and rule in lines[0], lines[0]
    assert str(path) in lines[0]


def test_missing_key_takes_the_default(capsys, default_data, write_config):
    """A user config is an overlay on the built-in default."""
    del default_data["vehicle"]["k"]
    code, out, err = run_cli(capsys, "design", "--json", str(write_config(default_data)))
    assert code == 0, err
    assert json.loads(out)["k"] == 10556.0


def test_missing_file(capsys, tmp_path):
    code, _, err = run_cli(capsys, "design", str(tmp_path / "nope.yaml"))
    assert code == 2 and "no such file" in err and err.count("\n") == 1


def test_yaml_syntax_error_names_line(capsys, write_config):
    code, _, err = run_cli(capsys, "design", str(write_config("name: x\nvehicle: {J_m: 1\n")))
    assert code == 2 and "YAML syntax error at line" in err and err.count("\n") == 1


def test_top_level_not_a_mapping(capsys, write_config):
    code, _, err = run_cli(capsys, "design", str(write_config("- 1\n- 2\n")))
    assert code == 2 and "top level must be a mapping" in err


@pytest.mark.parametrize(
    "argv,flag",
    [(["--mass", "500"], "--mass"), (["--mass", "5000"], "--mass"), (["--gear", "3"], "--gear"),
     (["--gear", "20"], "--gear"), (["--mass", "nan"], "--mass")],
)
def test_operating_point_outside_grid(capsys, argv, flag):
    code, out, err = run_cli(capsys, "design", *argv)
    assert code == 2 and out == ""
    assert err.startswith(f"calib: error: {flag}:") and err.count("\n") == 1


def test_wrong_type_on_command_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["design", "--mass", "abc"])
    assert exc.value.code == 2
    assert "--mass" in capsys.readouterr().err


def test_barely_penalised_twist_is_reported_unstable(capsys, default_data, write_config):
    default_data["controller"]["Q"] = [[1e-9, 0.0], [0.0, 10.0]]
    code, out, err = run_cli(capsys, "design", "--json", str(write_config(default_data)))
    assert code == 1
    rec = json.loads(out)
    assert rec["stable"] is False and rec["cl_radius_empc"] >= 1 - rec["stability_margin"]
    assert err.startswith("calib: unstable: grid_stability_empc ")


def test_unstable_table_says_so(capsys, default_data, write_config):
    default_data["controller"]["Q"] = [[1e-9, 0.0], [0.0, 10.0]]
    code, out, _ = run_cli(capsys, "design", str(write_config(default_data)))
    assert code == 1 and "UNSTABLE" in out


def test_a_sidecar_is_designed_from_its_recorded_config(capsys):
    # MAP.json: the design of the config the map records (here the built-in default's), and a note
    # saying how the map's own tables compare at that point (stdout stays one JSON object with --json).
    from pathlib import Path

    side = Path(__file__).resolve().parents[1] / "maps" / "thesis_van.json"
    code, out, err = run_cli(capsys, "design", "--json", side)
    assert code == 0 and out == run_cli(capsys, "design", "--json")[1]
    assert err.startswith(f"calib: note: map: designed from the config recorded in {side}; the map's own tables at "
                          "grid point [1][2] (mass 1800 kg, gear 8.658) equal this design"), err
    code, out, err = run_cli(capsys, "design", side, "--mass", "1900")
    assert code == 0 and err == ""
    assert out.strip().splitlines()[-1] == (f"map: designed from the config recorded in {side}; mass 1900 kg, gear "
                                            f"8.658 is not a grid point: the ECU interpolates the map's own tables "
                                            f"here (calib simulate {side} runs them)")
