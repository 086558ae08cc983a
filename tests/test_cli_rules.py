"""CLI rules: exit codes, stale outputs, no files in the current directory,
refused combinations, ECU traces, units, --check wording."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from calib_cli.main import main
from codegen.files import MANIFEST, read_manifest, write_files_atomic

from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
SIDECAR = REPO / "maps" / "thesis_van.json"

SHORT = """name: short
duration: 1.5
initial_speed: 5.0
initial_request: 10.0
events:
  - {name: step, time: 0.5, request: 300.0}
"""



def listing(folder: Path):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else None


@pytest.fixture()
def short_scenario(tmp_path):
    path = tmp_path / "short.yaml"
    path.write_text(SHORT)
    return path


def read_csv(path):
    rows = list(csv.reader(path.open()))
    return rows[0], np.array(rows[1:], dtype=float)


# --- 9. exit codes -------------------------------------------------------------

def test_simulate_of_a_map_failing_verification_exits_1(capsys, write_config, tmp_path):
    cfg = write_config({"controller": {"Q": [[1e-9, 0.0], [0.0, 10.0]]}})
    code, out, err = run_cli(capsys, "simulate", cfg, "--scenario", "tip_in_80", "-o", tmp_path / "o")
    assert code == 1 and out == ""
    assert err.startswith("calib: failed: map verification failed:") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("cc,word", [("/nonexistent/bin/cc", "not found"), ("false", "failed")])
def test_missing_or_failing_compiler_exits_3(capsys, monkeypatch, tmp_path, short_scenario, cc, word):
    monkeypatch.setenv("CC", cc)
    out = tmp_path / "o"
    code, stdout, err = run_cli(capsys, "simulate", "--scenario", short_scenario, "--engine", "c",
                                "--controller", "empc", "--no-plots", "-o", out)
    assert code == 3 and stdout == ""
    assert err.startswith("calib: tool failed: ") and word in err and err.count("\n") == 1, err
    assert not out.exists()


def test_missing_cross_compiler_or_emulator_exits_3(capsys, monkeypatch, tmp_path, short_scenario):
    monkeypatch.setenv("ARM_CC", "/nonexistent/bin/arm-none-eabi-gcc")
    code, stdout, err = run_cli(capsys, "simulate", "--scenario", short_scenario, "--engine", "arm",
                                "--controller", "empc", "--no-plots", "-o", tmp_path / "o")
    assert code == 3 and stdout == "" and err.startswith("calib: tool failed: ") and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_tool_failure_from_the_console_script_has_no_traceback(tmp_path, short_scenario):
    env = {**os.environ, "CC": "false"}
    proc = subprocess.run([sys.executable, "-m", "calib_cli.main", "simulate", "--scenario", str(short_scenario),
                           "--engine", "c", "--controller", "ff", "--no-plots", "-o", str(tmp_path / "o")],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 3 and "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_internal_error_is_one_line(capsys, monkeypatch):
    import calib_cli.design_cmd as design_cmd

    def broken(args):
        raise KeyError("a bug")

    monkeypatch.setattr(design_cmd, "run", broken)
    code, _, err = run_cli(capsys, "design")
    assert code == 4 and err.startswith("calib: internal error") and "KeyError" in err and err.count("\n") == 1


def test_argument_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--no-such-flag"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("calib: error: unrecognized arguments: --no-such-flag") and err.count("\n") == 1
    # the sub-command's help lists the flags it takes (a user check found calib --help named instead)
    assert "(see: calib sweep --help)" in err


# --- 10. stale outputs: a run replaces its own earlier files -----------------------

def test_simulate_replaces_the_earlier_run(capsys, tmp_path, short_scenario):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert run_cli(capsys, "simulate", "--scenario", short_scenario, "--controller", "all", "--no-plots",
                   "-o", out)[0] == 0
    assert {"none.csv", "ff.csv", "lqr.csv", "empc.csv", "impc.csv"} <= set(listing(out))
    assert run_cli(capsys, "verify", SIDECAR, "--vehicles", "1", "-o", out)[0] == 0  # another command's file
    assert run_cli(capsys, "simulate", "--scenario", short_scenario, "--controller", "ff", "--no-plots",
                   "-o", out)[0] == 0
    assert sorted(listing(out)) == [MANIFEST, "ff.csv", "metrics.json", "notes.txt", "verify.json"]
    assert set(json.loads((out / "metrics.json").read_text())) == {"ff"}
    assert read_manifest(out) == {"simulate": ["ff.csv", "metrics.json"], "verify": ["verify.json"]}


def test_manifest_never_deletes_outside_or_foreign_files(tmp_path):
    out, outside = tmp_path / "o", tmp_path / "keep.txt"
    outside.write_text("x")
    write_files_atomic(out, {"a.txt": b"1"}, run="r")
    (out / MANIFEST).write_text(json.dumps({"runs": {"r": ["a.txt", "../keep.txt", "/etc/passwd", ".", ""]}}))
    write_files_atomic(out, {"b.txt": b"2"}, run="r")
    assert outside.read_text() == "x" and sorted(listing(out)) == [MANIFEST, "b.txt"]
    (out / MANIFEST).write_text("not json")  # unreadable: remove nothing, start afresh
    write_files_atomic(out, {"c.txt": b"3"}, run="r")
    assert sorted(listing(out)) == [MANIFEST, "b.txt", "c.txt"]


NAMES = st.sets(st.sampled_from(["a.csv", "b.csv", "c.png", "d.json", "e.h"]), max_size=5)


@settings(max_examples=40, deadline=None)
@given(runs=st.lists(st.tuples(st.sampled_from(["sweep x", "sweep y", "simulate"]), NAMES), min_size=1, max_size=6))
def test_output_directory_describes_the_last_run_of_each_command(tmp_path_factory, runs):
    """Invariant (model-checked): after any sequence of runs, OUTDIR holds the
    user's files, plus for every run key the files of its last run that no
    later run took over, with the bytes last written; nothing else."""
    out = tmp_path_factory.mktemp("out")
    (out / "user.txt").write_text("never touched")
    owned: dict[str, set] = {}
    content: dict[str, bytes] = {}
    for i, (key, names) in enumerate(runs):
        files = {n: f"{key} {i} {n}".encode() for n in names}
        write_files_atomic(out, files, run=key)
        for other in owned:
            owned[other] -= set(names)
        owned[key] = set(names)
        content.update(files)
        expected = {"user.txt": b"never touched", **{n: content[n] for s in owned.values() for n in s}}
        got = listing(out)
        assert got.pop(MANIFEST)
        assert got == expected


# --- 11. nothing written into the current directory ---------------------------------

def test_verify_without_output_writes_nothing(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, "verify", SIDECAR, "--vehicles", "1")
    assert code == 0, err
    assert "grid_stability_empc" in out and list(tmp_path.iterdir()) == []
    code, out, _ = run_cli(capsys, "verify", SIDECAR, "--vehicles", "1", "--json")
    assert code == 0 and list(tmp_path.iterdir()) == []
    rep = json.loads(out)
    assert rep["passed"] is True and rep["simulation"]["n_vehicles"] == 1


# --- 12. silent combinations, extrapolation, clipping -------------------------------

@pytest.mark.parametrize("argv,field", [
    (["--controller", "impc", "--engine", "c"], "--controller impc"),
    (["--precision", "double"], "--precision double"),
    (["--precision", "float", "--engine", "python"], "--precision float"),
])
def test_ignored_combinations_are_errors(capsys, tmp_path, argv, field):
    code, out, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", *argv, "-o", tmp_path / "o")
    assert code == 2 and out == "" and err.startswith(f"calib: error: {field}:") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_engine_c_all_runs_the_c_controllers_and_says_so(capsys, tmp_path, short_scenario):
    code, out, err = run_cli(capsys, "simulate", "--scenario", short_scenario, "--engine", "c", "--no-plots",
                             "-o", tmp_path / "o")
    assert code == 0, err
    assert set(json.loads((tmp_path / "o" / "metrics.json").read_text())) == {"none", "ff", "lqr", "empc",
                                                                                 "empc_lash"}
    assert "impc has no c engine, not run" in out


@pytest.mark.parametrize("key,value,flag", [("mass", 4000.0, 0x02), ("gear_ratio", 5.0, 0x04)])
def test_scenario_outside_the_grid(capsys, tmp_path, key, value, flag):
    sc = tmp_path / "s.yaml"
    sc.write_text(SHORT.replace("name: short", f"name: short\n{key}: {value}"))
    code, out, err = run_cli(capsys, "simulate", "--scenario", sc, "--controller", "empc", "--no-plots",
                             "-o", tmp_path / "o")
    assert code == 2 and f"{key}: {value:g}" in err and "outside the map's grid" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
    code, out, err = run_cli(capsys, "simulate", "--scenario", sc, "--controller", "empc", "--no-plots",
                             "--allow-extrapolation", "-o", tmp_path / "o")
    assert code == 0 and "EXTRAPOLATED" in out
    head, data = read_csv(tmp_path / "o" / "empc.csv")
    flags = data[:, head.index("flags [-]")].astype(int)
    assert np.all(flags & flag)


def test_clipped_request_is_reported(capsys, tmp_path, short_scenario):
    code, out, _ = run_cli(capsys, "simulate", "--scenario", short_scenario, "--controller", "ff", "--no-plots",
                           "-o", tmp_path / "o")
    assert code == 0
    assert "clipped: step: request 300 N m is beyond the motor limits [-250, 250] N m" in out
    head, data = read_csv(tmp_path / "o" / "ff.csv")
    t, flags = data[:, 0], data[:, head.index("flags [-]")].astype(int)
    assert np.all((flags & 0x08 != 0) == (t >= 0.5 - 1e-9))


# --- 13. traces show what the ECU did ---------------------------------------------------

@pytest.mark.parametrize("engine", ["python", "c"])
def test_trace_columns_are_the_loop_outputs(capsys, tmp_path, short_scenario, engine):
    code, _, err = run_cli(capsys, "simulate", "--scenario", short_scenario, "--controller", "empc", "--no-plots",
                           "--engine", engine, "-o", tmp_path / "o")
    assert code == 0, err
    head, data = read_csv(tmp_path / "o" / "empc.csv")
    for col in ("u [N m]", "xh_theta_d [rad]", "xh_dtheta_d [rad/s]", "flags [-]", "ecu_mass [kg]", "ecu_gear [-]"):
        assert col in head
    c = {h.split(" [")[0]: data[:, i] for i, h in enumerate(head)}
    # The command is the rate-limited request plus feedback, within the motor limits.
    np.testing.assert_allclose(c["motor_torque"], np.clip(c["d_ff"] + c["u"], -250, 250), atol=1e-3)
    assert np.all(c["ecu_mass"] == 1800.0) and np.allclose(c["ecu_gear"], 8.658, rtol=1e-6)
    # The observer tracks the shaft's twist (theta_d less the backlash angle) once in contact.
    late = c["t"] > 1.0
    assert np.max(np.abs(c["xh_theta_d"][late] - (c["theta_d"] - c["theta_b"])[late])) < 0.005
    assert np.max(np.abs(c["u"])) > 1.0  # feedback acts


# --- 14. units and help ------------------------------------------------------------------

def test_simulate_table_carries_units(capsys, tmp_path, short_scenario):
    _, out, _ = run_cli(capsys, "simulate", "--scenario", short_scenario, "--controller", "ff", "--no-plots",
                        "-o", tmp_path / "o")
    for label in ("peak_shaft_torque [N m]", "overshoot_pct [%]", "settling_time [s]", "jerk_rms [m/s^3]",
                  "shuffle_hz [Hz]", "gap_openings [-]"):
        assert label in out


def test_simulate_help_lists_every_builtin_scenario(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    shipped = sorted(p.name[:-5] for p in resources.files("firmware_sim.vehicle.scenarios").iterdir()
                     if p.name.endswith(".yaml"))
    assert "tip_in_limit" in shipped
    for name in shipped:
        assert name in out, name


def test_design_table_carries_units(capsys):
    _, out, _ = run_cli(capsys, "design")
    rows = {line.split("  ")[0]: line for line in out.splitlines()}
    for row, unit in (("LQR K", "N m/rad"), ("observer L", "s, -"), ("eMPC gamma", " - "), ("A", "1/s")):
        assert unit in rows[row], rows[row]


# --- 15. --check and directory messages ---------------------------------------------------

def test_check_names_missing_and_stale(capsys, tmp_path):
    out = tmp_path / "m"
    assert run_cli(capsys, "sweep", "-o", out)[0] == 0
    (out / "thesis_van.h").unlink()
    (out / "thesis_van.c").write_text("/* edited */\n")
    code, _, err = run_cli(capsys, "sweep", "-o", out, "--check")
    assert code == 1
    assert f"calib: failed: {out / 'thesis_van.h'}: missing" in err
    assert f"calib: failed: {out / 'thesis_van.c'}: stale" in err
    assert "thesis_van.json" not in err


@pytest.mark.parametrize("argv", [
    ["sweep"], ["sweep", "--check"], ["simulate", "--scenario", "tip_in_80"], ["verify", str(SIDECAR)],
    ["report", str(SIDECAR)],
])
def test_not_a_directory_is_said_the_same_everywhere(capsys, tmp_path, argv):
    f = tmp_path / "f"
    f.write_text("x")
    code, out, err = run_cli(capsys, *argv, "-o", f)
    assert code == 2 and out == ""
    assert err == f"calib: error: -o {f}: exists and is not a directory\n"
    assert f.read_text() == "x"


def test_check_writable_leaves_the_file_system_as_it_was(tmp_path, monkeypatch):
    """The up-front check of an output folder (calib_cli.inputs.check_writable): a missing folder
    is created for the check and removed again (the command creates it when it writes); one that
    cannot be written is one line, and the folders created for the check are removed."""
    import errno
    import tempfile

    from calib.errors import CalibError
    from calib_cli.inputs import check_writable

    assert check_writable(tmp_path / "a" / "b", "the map") == tmp_path / "a" / "b"
    (tmp_path / "kept").mkdir()
    check_writable(tmp_path / "kept", "the map")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["kept"]

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(CalibError) as exc:
        check_writable(tmp_path / "a" / "b", "report.html")
    assert str(exc.value) == f"{tmp_path / 'a' / 'b'}: cannot write report.html ({os.strerror(errno.EROFS)}); " \
                             "nothing written"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["kept"]


@pytest.mark.parametrize("argv, what", [
    (["verify", str(SIDECAR)], "verify.json"),
    (["verify", str(SIDECAR.with_suffix(".dcm")), "--map", str(SIDECAR)], "verify.json"),
    (["import-dcm", str(SIDECAR.with_suffix(".dcm")), "--map", str(SIDECAR)], "the map"),
    (["identify", str(SIDECAR)], "the identification"),
    (["sil", str(SIDECAR), "--xcp", "127.0.0.1:0"], "the SIL run's files"),
])
def test_an_unwritable_output_is_one_line_before_any_work(capsys, monkeypatch, tmp_path, argv, what):
    """verify, import-dcm, identify and sil check -o up front as sweep, simulate, report and campaign do
    (calib_cli.inputs.check_writable): -o under a regular file (unwritable also for root) is exit 2 and
    one line naming the folder, before the work (the verification, the fit, the server: replaced by a
    failure here), and nothing is left."""
    import errno

    import firmware_sim.evaluation.map_checks as map_checks
    import firmware_sim.identification.fit as fit
    import firmware_sim.sil.run as sil_run

    def must_not_run(*args, **kwargs):
        raise AssertionError("the work ran before the output folder was checked")

    for module, name in ((map_checks, "verification"), (map_checks, "verify_dcm"), (fit, "fit_windows"),
                         (sil_run, "run_sil")):
        monkeypatch.setattr(module, name, must_not_run)
    f = tmp_path / "f"
    f.write_text("x")
    code, out, err = run_cli(capsys, *argv, "-o", f / "out")
    assert code == 2 and out == "" and "Traceback" not in err
    assert err == f"calib: error: {f / 'out'}: cannot write {what} ({os.strerror(errno.ENOTDIR)}); nothing written\n"
    assert [p.name for p in tmp_path.iterdir()] == ["f"] and f.read_text() == "x"
