"""``calib simulate``: output files and bad scenario input."""

import csv
import json
from pathlib import Path

import pytest

from firmware_sim.closed_loop.metrics import METRIC_NAMES

from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]


def test_single_event_scenario_writes_everything(capsys, tmp_path):
    out = tmp_path / "sim"
    code, stdout, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "-o", out)
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"none", "ff", "lqr", "empc", "empc_lash", "impc"}
    assert set(metrics["empc"]["tip_in_80"]) == set(METRIC_NAMES)
    for ctl in metrics:
        rows = list(csv.reader((out / f"{ctl}.csv").open()))
        assert rows[0][:4] == ["t [s]", "request [N m]", "d_ff [N m]", "motor_torque [N m]"]
        assert len(rows) == 1 + 4 * 400 + 1  # 4 s at 10 ms, 4 sub-intervals, plus t = 0
    for png in ("tip_in_80.png", "overview.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert "peak_shaft_torque" in stdout and "empc" in stdout and "qpOASES" not in stdout


def test_one_controller(capsys, tmp_path):
    code, _, _ = run_cli(capsys, "simulate", "--scenario", "tip_out", "--controller", "ff", "--no-plots",
                         "-o", tmp_path / "s")
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [".calib-manifest.json", "ff.csv", "metrics.json"]


def test_a_sidecar_runs_its_own_tables(capsys, tmp_path):
    # The committed map is the built-in default's sweep: simulating the sidecar gives what sweeping
    # the default in memory gives (up to the last bits another machine may round the design in).
    side = REPO / "maps" / "thesis_van.json"
    code, out, err = run_cli(capsys, "simulate", side, "--scenario", "tip_in_80", "--controller", "empc",
                             "--no-plots", "-o", tmp_path / "map")
    assert code == 0, err
    assert f"map: {side}, its own tables (hash {json.loads(side.read_text())['hash'][:16]}" in out
    code, out, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "--controller", "empc", "--no-plots",
                             "-o", tmp_path / "config")
    assert code == 0 and "map: swept from the built-in default in memory" in out, err
    a, b = (json.loads((tmp_path / d / "metrics.json").read_text())["empc"]["tip_in_80"] for d in ("map", "config"))
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == (b[k] if b[k] is None else pytest.approx(b[k], rel=1e-9, abs=1e-12)), k
    # a sidecar is not swept: --allow-large would be ignored, so it is refused
    code, _, err = run_cli(capsys, "simulate", side, "--allow-large", "-o", tmp_path / "large")
    assert code == 2 and "--allow-large: only applies to a CONFIG" in err and not (tmp_path / "large").exists()


def test_an_unverified_sidecar_needs_allow_unstable(capsys, tmp_path):
    cfg = tmp_path / "unstable.yaml"
    cfg.write_text("controller: {Q: [[1.0e-9, 0.0], [0.0, 10.0]]}\n")
    assert run_cli(capsys, "sweep", cfg, "--allow-unstable", "-o", tmp_path / "m")[0] == 0
    side = tmp_path / "m" / "thesis_van.json"
    code, out, err = run_cli(capsys, "simulate", side, "--scenario", "tip_in_80", "--controller", "ff",
                             "--no-plots", "-o", tmp_path / "s")
    assert code == 1 and out == "" and "failed verification" in err and "--allow-unstable" in err, err
    assert not (tmp_path / "s").exists()
    code, _, err = run_cli(capsys, "simulate", side, "--scenario", "tip_in_80", "--controller", "ff", "--no-plots",
                           "--allow-unstable", "-o", tmp_path / "s")
    assert code == 0, err


SCENARIO = """name: s
duration: 3.0
initial_speed: 5.0
initial_request: 10.0
events:
  - {name: a, time: 1.0, request: 80.0}
"""


@pytest.mark.parametrize(
    "text,msg",
    [
        (SCENARIO.replace("duration: 3.0", "duration: abc"), "duration: Input should be a valid number"),
        (SCENARIO.replace("duration: 3.0", "duration: -3"), "duration: Input should be greater than 0"),
        (SCENARIO.replace("request: 80.0", "request: .nan"), "events[0].request: Input should be a finite number"),
        (SCENARIO.replace("time: 1.0", "time: 5.0"), "does not end before duration"),
        (SCENARIO + "  - {name: b, time: 0.5, request: 0.0}\n", "times must be strictly increasing"),
        (SCENARIO + "  - {name: a, time: 2.0, request: 0.0}\n", "names must be unique"),
        (SCENARIO.replace("name: a,", "name: 'a b',"), "events[0].name: must be an identifier"),
        (SCENARIO + "colour: red\n", "colour: unknown key"),
        (SCENARIO.replace("events:\n  - {name: a, time: 1.0, request: 80.0}\n", "events: []\n"), "at least one event"),
        ("name: [\n", "YAML syntax error"),
    ],
)
def test_bad_scenario(capsys, tmp_path, text, msg):
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    out = tmp_path / "results"
    code, stdout, err = run_cli(capsys, "simulate", "--scenario", path, "-o", out)
    assert code == 2 and stdout == ""
    assert msg in err and str(path) in err and err.count("\n") == 1, err
    assert not out.exists()


def test_missing_scenario_and_existing_results_untouched(capsys, tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    code, _, err = run_cli(capsys, "simulate", "--scenario", tmp_path / "nope.yaml", "-o", out)
    assert code == 2 and "no such scenario file" in err
    assert [p.name for p in out.iterdir()] == ["metrics.json"] and (out / "metrics.json").read_text() == "{}"


def test_output_is_a_file(capsys, tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    code, _, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "-o", f)
    assert code == 2 and "not a directory" in err


def test_unwritable_output_fails_before_the_runs(capsys, monkeypatch, tmp_path):
    """-o under a regular file cannot be created, also for root: exit 2, one line naming the folder,
    before the map is swept (replaced by a failure here) and anything is simulated."""
    import errno
    import os

    import firmware_sim.evaluation.map_checks as map_checks

    def must_not_run(*args, **kwargs):
        raise AssertionError("the sweep ran before the output folder was checked")

    monkeypatch.setattr(map_checks, "designed_map", must_not_run)
    f = tmp_path / "f"
    f.write_text("x")
    code, out, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "-o", f / "sim")
    assert code == 2 and out == "" and "Traceback" not in err
    assert err == (f"calib: error: {f / 'sim'}: cannot write the results ({os.strerror(errno.ENOTDIR)}); "
                   "nothing written\n")
    assert [p.name for p in tmp_path.iterdir()] == ["f"] and f.read_text() == "x"


def test_engine_c_matches_engine_python(capsys, tmp_path):
    """`--engine c` runs the C loop (float build) in the same closed loop."""
    assert run_cli(capsys, "simulate", "--scenario", "tip_out", "--controller", "empc", "--no-plots",
                   "-o", tmp_path / "py")[0] == 0
    assert run_cli(capsys, "simulate", "--scenario", "tip_out", "--controller", "empc", "--no-plots",
                   "--engine", "c", "-o", tmp_path / "c")[0] == 0
    py = json.loads((tmp_path / "py" / "metrics.json").read_text())["empc"]["tip_out"]
    c = json.loads((tmp_path / "c" / "metrics.json").read_text())["empc"]["tip_out"]
    assert c["gap_openings"] == py["gap_openings"]
    assert c["peak_shaft_torque"] == pytest.approx(py["peak_shaft_torque"], rel=1e-3)
    assert c["peak_shaft_torque"] != py["peak_shaft_torque"]  # float32 arithmetic: really the C loop
