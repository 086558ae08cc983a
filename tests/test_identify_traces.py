"""``calib.identify.traces``: reading logged traces (calib simulate's CSV and MDF4, hand-written files).

The round trip runs one short closed-loop simulation (3 s, one tip-in,
controller ``none``, realistic sensors so the ECU's speeds differ from the
plant's), writes its CSV and MDF4 with the project's own writers and reads
them back. The other tests write small files by hand; every error is checked
to be one line naming the file and the channel.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from calib.errors import ConfigError
from calib.identify.traces import (DEFAULT_CHANNELS, MIN_SAMPLES, OPTIONAL, REQUIRED, SIGNALS, Trace, parse_channels,
                                   read_trace, read_traces)

RPM = 2 * math.pi / 60

SCENARIO = """\
name: short_tip_in
duration: 3.0
initial_speed: 5.0
initial_request: 10.0
events:
  - {name: tip_in, time: 1.0, request: 80.0}
"""


@pytest.fixture(scope="module")
def sim(default_dataset, tmp_path_factory):
    """``(SimResult, csv path, mf4 path)`` of a 3 s run of controller none."""
    from calib.sensor_config import sensors_preset
    from firmware_sim.closed_loop.runs import run_controllers
    from firmware_sim.outputs.mdf4 import traces_mf4
    from firmware_sim.outputs.run_files import timeseries_csv
    from firmware_sim.vehicle.scenario import load_scenario

    out = tmp_path_factory.mktemp("identify_sim")
    (out / "short.yaml").write_text(SCENARIO)
    scenario = load_scenario(str(out / "short.yaml"))
    results, _ = run_controllers(default_dataset, scenario, ("none",), sensors=sensors_preset("realistic"))
    res = results["none"]
    (out / "none.csv").write_bytes(timeseries_csv(res))
    (out / "traces.mf4").write_bytes(traces_mf4(results, scenario.name, default_dataset.name, "0" * 64, "test"))
    (out / "two.mf4").write_bytes(traces_mf4({"none": res, "ff": res}, scenario.name, default_dataset.name,
                                             "0" * 64, "test"))
    return res, out / "none.csv", out / "traces.mf4"


def _sig(res, name):
    return np.asarray(res.signals[name][:, 0], dtype=float)


def _write_csv(path, columns: dict):
    """``{header cell: array}`` as a CSV file, every float exactly (``%.17g``)."""
    header = ",".join(columns)
    np.savetxt(path, np.column_stack([np.asarray(v, dtype=float) for v in columns.values()]), delimiter=",",
               fmt="%.17g", header=header, comments="")
    return path


def _basic(n=400, dt=0.01):
    """A plain synthetic trace: ``{header cell: array}``, 4 s at 100 Hz by default."""
    t = np.arange(n) * dt
    return {"t [s]": t, "motor_torque [N m]": 50 + 10 * np.sin(t), "ecu_omega_m [rad/s]": 100 + t,
            "ecu_omega_w [rad/s]": 12 + t / 8, "ecu_gear [-]": np.full(n, 8.0), "ecu_mass [kg]": np.full(n, 1800.0)}


def _write_mf4(path, groups):
    """An MDF4 file: ``groups`` is a list of lists of ``(name, samples, timestamps, unit)``, one list per group."""
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    for k, group in enumerate(groups):
        mdf.append([Signal(np.asarray(v, dtype=float), np.asarray(t, dtype=float), name=name, unit=unit)
                    for name, v, t, unit in group], acq_name=f"g{k}")
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def _problems(path, channels=None):
    """The problem lines of reading ``path``; each must be one line naming the file."""
    with pytest.raises(ConfigError) as err:
        read_trace(path, channels)
    lines = err.value.problems
    for line in lines:
        assert "\n" not in line and line.startswith(f"{path}: "), line
    return lines


def _one(path, channels=None):
    lines = _problems(path, channels)
    assert len(lines) == 1, lines
    return lines[0]


# --------------------------------------------------------------------------- round trip

def test_csv_reads_back_the_simulation(sim):
    res, csv_path, _ = sim
    tr = read_trace(str(csv_path))
    assert isinstance(tr, Trace) and tr.path == str(csv_path)
    assert tr.channels == {"motor_speed": "ecu_omega_m", "wheel_speed": "ecu_omega_w",
                           "motor_torque": "motor_torque", "gear_ratio": "ecu_gear"}
    # %.10g in the file: 10 significant digits
    np.testing.assert_allclose(tr.t, res.t, rtol=1e-9, atol=0)
    for field, signal in (("motor_speed", "ecu_omega_m"), ("wheel_speed", "ecu_omega_w"),
                          ("motor_torque", "motor_torque"), ("gear_ratio", "ecu_gear")):
        got = getattr(tr, field)
        assert got.dtype == np.float64 and got.flags.c_contiguous
        np.testing.assert_allclose(got, _sig(res, signal), rtol=1e-9, atol=0, err_msg=field)
    assert tr.mass is None  # no mass by default, even though the file has ecu_mass
    assert (np.diff(tr.t) > 0).all()


def test_mdf4_reads_back_the_simulation_exactly(sim):
    res, _, mf4 = sim
    tr = read_trace(mf4)
    assert tr.path == str(mf4)
    assert tr.channels == {"motor_speed": "none.ecu_omega_m", "wheel_speed": "none.ecu_omega_w",
                           "motor_torque": "none.motor_torque", "gear_ratio": "none.ecu_gear"}
    assert np.array_equal(tr.t, res.t)
    assert np.array_equal(tr.motor_speed, _sig(res, "ecu_omega_m"))
    assert np.array_equal(tr.wheel_speed, _sig(res, "ecu_omega_w"))
    assert np.array_equal(tr.motor_torque, _sig(res, "motor_torque"))
    assert np.array_equal(tr.gear_ratio, _sig(res, "ecu_gear"))
    assert tr.mass is None


def test_the_ecu_speed_wins_over_the_plant_speed_and_channels_picks_the_plant(sim):
    res, csv_path, mf4 = sim
    exact, ecu = _sig(res, "omega_m"), _sig(res, "ecu_omega_m")
    assert np.abs(exact - ecu).max() > 1e-3  # realistic sensors: the two differ, so the test can tell
    tr = read_trace(csv_path, parse_channels("motor_speed=omega_m, mass=ecu_mass"))
    np.testing.assert_allclose(tr.motor_speed, exact, rtol=1e-9, atol=0)
    np.testing.assert_allclose(tr.mass, _sig(res, "ecu_mass"), rtol=1e-9, atol=0)
    assert tr.channels["motor_speed"] == "omega_m" and tr.channels["mass"] == "ecu_mass"
    tr = read_trace(mf4, {"motor_speed": "none.omega_m"})
    assert np.array_equal(tr.motor_speed, exact) and tr.channels["motor_speed"] == "none.omega_m"


def test_a_mapped_name_must_match_exactly(sim):
    _, _, mf4 = sim
    line = _one(mf4, {"motor_speed": "omega_m"})  # the suffix rule is for the defaults only
    assert "motor_speed" in line and "'omega_m'" in line and "none.omega_m" in line  # the channels found


def test_several_groups_are_ambiguous_until_mapped(sim):
    res, csv_path, _ = sim
    two = csv_path.parent / "two.mf4"
    lines = _problems(two)
    assert len(lines) == 4  # motor_speed, wheel_speed, motor_torque, gear_ratio
    speed = next(line for line in lines if ": motor_speed:" in line)
    assert "ff.ecu_omega_m" in speed and "none.ecu_omega_m" in speed and "--channels motor_speed=" in speed
    mapping = parse_channels("motor_speed=ff.ecu_omega_m,wheel_speed=ff.ecu_omega_w,"
                             "motor_torque=ff.motor_torque,gear_ratio=ff.ecu_gear")
    tr = read_trace(two, mapping)
    assert tr.channels == mapping
    assert np.array_equal(tr.motor_speed, _sig(res, "ecu_omega_m"))
    # One mapped channel picks the group the others' defaults come from.
    one = read_trace(two, parse_channels("motor_torque=ff.motor_torque"))
    assert one.channels == mapping
    assert np.array_equal(one.wheel_speed, tr.wheel_speed) and np.array_equal(one.gear_ratio, tr.gear_ratio)


def test_read_traces_keeps_the_order(sim):
    _, csv_path, mf4 = sim
    traces = read_traces([mf4, csv_path])
    assert [t.path for t in traces] == [str(mf4), str(csv_path)]


# --------------------------------------------------------------------------- units, time bases

def test_rpm_ms_and_unstated_units_are_converted(tmp_path):
    cols = _basic()
    t_ms = cols["t [s]"] * 1000.0
    path = _write_csv(tmp_path / "rpm.csv", {
        "time [ms]": t_ms,
        "torque [Nm]": cols["motor_torque [N m]"],
        "motor_speed [rpm]": cols["ecu_omega_m [rad/s]"] / RPM,
        "wheel_speed [U/min]": cols["ecu_omega_w [rad/s]"] / RPM,
        "gear_ratio": cols["ecu_gear [-]"],  # no unit stated
        "m [kg]": cols["ecu_mass [kg]"],
    })
    tr = read_trace(path, {"mass": "m"})
    np.testing.assert_allclose(tr.t, cols["t [s]"], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(tr.motor_speed, cols["ecu_omega_m [rad/s]"], rtol=1e-14)
    np.testing.assert_allclose(tr.wheel_speed, cols["ecu_omega_w [rad/s]"], rtol=1e-14)
    assert np.array_equal(tr.motor_torque, cols["motor_torque [N m]"])
    assert np.array_equal(tr.gear_ratio, cols["ecu_gear [-]"]) and np.array_equal(tr.mass, cols["ecu_mass [kg]"])
    assert tr.channels == {"motor_speed": "motor_speed", "wheel_speed": "wheel_speed", "motor_torque": "torque",
                           "gear_ratio": "gear_ratio", "mass": "m"}


@pytest.mark.parametrize("unit, factor", [("rad/s", 1.0), ("1/s", 1.0), ("RPM", RPM), ("1/min", RPM),
                                          ("min^-1", RPM), ("", 1.0)])
def test_every_speed_unit(tmp_path, unit, factor):
    cols = _basic()
    cols[f"ecu_omega_m [{unit}]"] = cols.pop("ecu_omega_m [rad/s]")
    tr = read_trace(_write_csv(tmp_path / "u.csv", cols))
    np.testing.assert_allclose(tr.motor_speed, (100 + cols["t [s]"]) * factor, rtol=1e-14)


def test_mdf4_rpm_and_channels_on_different_rates_are_interpolated(tmp_path):
    t_fast = np.arange(0, 4.0, 0.0025)  # torque: the time base
    t_speed = np.arange(0.1, 3.9, 0.01)  # later start, earlier end: the overlap is [0.1, 3.89]
    t_gear = np.arange(0.0, 4.0, 0.1)

    def omega(t):
        return 100 + 5 * np.sin(3 * t)

    path = _write_mf4(tmp_path / "rates.mf4", [
        [("motor_torque", 50 + 10 * np.sin(t_fast), t_fast, "N m")],
        [("motor_speed", omega(t_speed) / RPM, t_speed, "rpm"), ("wheel_speed", omega(t_speed) / 8, t_speed, "")],
        [("gear_ratio", 8 + 0.01 * t_gear, t_gear, "-")],
    ])
    tr = read_trace(path)
    keep = (t_fast >= t_speed[0]) & (t_fast <= t_speed[-1])
    assert np.array_equal(tr.t, t_fast[keep])
    assert np.array_equal(tr.motor_torque, (50 + 10 * np.sin(t_fast))[keep])
    np.testing.assert_allclose(tr.motor_speed, np.interp(tr.t, t_speed, omega(t_speed) / RPM) * RPM, rtol=1e-14)
    np.testing.assert_allclose(tr.wheel_speed, np.interp(tr.t, t_speed, omega(t_speed) / 8), rtol=1e-14)
    np.testing.assert_allclose(tr.gear_ratio, 8 + 0.01 * tr.t, rtol=1e-12)
    # linear interpolation of a smooth signal at 10 ms: close to the signal itself
    np.testing.assert_allclose(tr.motor_speed, omega(tr.t), atol=2e-3)


def test_mdf4_without_overlap_is_too_short(tmp_path):
    t1, t2 = np.arange(0, 3, 0.01), np.arange(5, 8, 0.01)
    path = _write_mf4(tmp_path / "apart.mf4", [
        [("motor_torque", np.ones_like(t1), t1, "N m")],
        [("motor_speed", np.ones_like(t2), t2, "rad/s"), ("wheel_speed", np.ones_like(t2), t2, "rad/s")],
    ])
    line = _one(path)
    assert "too short" in line and "overlap" in line


# --------------------------------------------------------------------------- --channels

@pytest.mark.parametrize("text, expected", [
    (None, {}),
    ("mass=est_mass", {"mass": "est_mass"}),
    (" motor_speed = a.b , gear_ratio=g=1", {"motor_speed": "a.b", "gear_ratio": "g=1"}),
])
def test_parse_channels(text, expected):
    assert parse_channels(text) == expected


@pytest.mark.parametrize("text, words", [
    ("speed=x", ["unknown name 'speed'", ", ".join(SIGNALS)]),
    ("motor_speed", ["no '='"]),
    ("mass=", ["mass=", "no channel"]),
    ("mass=a,mass=b", ["mass is given twice", "'a'", "'b'"]),
    ("mass=a,", ["empty entry"]),
    ("  ", ["empty"]),
])
def test_parse_channels_errors(text, words):
    with pytest.raises(ConfigError) as err:
        parse_channels(text)
    assert len(err.value.problems) == 1
    line = err.value.problems[0]
    assert line.startswith("--channels") and all(w in line for w in words), line


def test_parse_channels_reports_every_problem():
    with pytest.raises(ConfigError) as err:
        parse_channels("x=1,mass=,wheel_speed")
    assert len(err.value.problems) == 3


def test_a_bad_mapping_from_code_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="unknown name 'speed'"):
        read_trace(tmp_path / "x.csv", {"speed": "a"})


def test_defaults_are_the_documented_ones():
    assert REQUIRED + OPTIONAL == SIGNALS and set(DEFAULT_CHANNELS) == set(SIGNALS)
    assert DEFAULT_CHANNELS["motor_speed"][0] == "ecu_omega_m" and DEFAULT_CHANNELS["mass"] == ()


def test_importing_the_module_is_light():
    # the CLI imports it while parsing arguments (tests/test_cli_startup.py)
    code = ("import sys, calib.identify.traces; "
            "print(sorted(m for m in ('numpy', 'asammdf', 'yaml', 'pydantic') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------- file errors

def test_missing_directory_suffix_unreadable(tmp_path):
    assert _one(tmp_path / "nope.csv") == f"{tmp_path / 'nope.csv'}: no such file"
    assert "is a directory" in _one(tmp_path)
    (tmp_path / "log.txt").write_text("t,motor_torque\n")
    line = _one(tmp_path / "log.txt")
    assert "'.txt'" in line and ".csv, .mf4, .mdf" in line
    (tmp_path / "latin1.csv").write_bytes("t [s],Drehmoment [N\xb7m]\n".encode("latin-1"))
    assert "cannot read" in _one(tmp_path / "latin1.csv")
    (tmp_path / "empty.csv").write_text("")
    assert "empty" in _one(tmp_path / "empty.csv")


def test_a_file_that_is_not_mdf4(tmp_path):
    (tmp_path / "fake.mf4").write_text("t [s],motor_torque [N m]\n0,1\n")
    assert "not an MDF4 file" in _one(tmp_path / "fake.mf4")
    (tmp_path / "Upper.MF4").write_bytes(b"")  # the suffix is case-insensitive: read as MDF4, and refused as one
    assert "not an MDF4 file" in _one(tmp_path / "Upper.MF4")


def test_read_traces_needs_paths_and_reports_every_file(tmp_path):
    with pytest.raises(ConfigError, match="no trace files"):
        read_traces([])
    good = _write_csv(tmp_path / "good.csv", _basic())
    with pytest.raises(ConfigError) as err:
        read_traces([tmp_path / "a.csv", good, tmp_path / "b.mf4", tmp_path / "." / "good.csv"])
    lines = err.value.problems
    assert len(lines) == 3
    assert lines[0].startswith(str(tmp_path / "a.csv")) and lines[1].startswith(str(tmp_path / "b.mf4"))
    assert "named twice" in lines[2]


# --------------------------------------------------------------------------- channel errors

def test_a_missing_channel_lists_the_channels_found(tmp_path):
    cols = _basic()
    del cols["ecu_omega_w [rad/s]"]
    line = _one(_write_csv(tmp_path / "w.csv", cols))
    assert ": wheel_speed:" in line and "ecu_omega_w, wheel_speed or omega_w" in line
    assert "channels found: ecu_gear, ecu_mass, ecu_omega_m, motor_torque, t;" in line
    assert "--channels wheel_speed=CHANNEL" in line


def test_a_long_channel_list_is_cut(tmp_path):
    cols = {"t [s]": np.arange(300) * 0.01}
    cols.update({f"x{k:02d}": np.zeros(300) for k in range(40)})
    lines = _problems(_write_csv(tmp_path / "many.csv", cols))
    assert len(lines) == 3 and all("... and 11 more" in line for line in lines)  # 41 names, 30 shown


def test_no_time_column(tmp_path):
    cols = _basic()
    cols["stamp [s]"] = cols.pop("t [s]")
    line = _one(_write_csv(tmp_path / "nt.csv", cols))
    assert "no time column" in line and "stamp" in line


@pytest.mark.parametrize("header, unit, words", [
    ("ecu_omega_m [deg/s]", "deg/s", ["motor_speed", "'ecu_omega_m'", "'deg/s'", "rad/s, 1/s, rpm"]),
    ("motor_torque [kN m]", "kN m", ["motor_torque", "'kN m'", "N m, Nm"]),
    ("t [h]", "h", ["time", "channel 't'", "'h'", "s, ms"]),
    ("ecu_gear [%]", "%", ["gear_ratio", "'ecu_gear'", "'%'"]),
])
def test_a_unit_not_accepted(tmp_path, header, unit, words):
    cols = _basic()
    name = header.split(" [")[0]
    key = next(k for k in cols if k.split(" [")[0] == name)
    cols[header] = cols.pop(key)
    line = _one(_write_csv(tmp_path / "unit.csv", cols))
    assert all(w in line for w in words), line


def test_a_mass_unit_is_checked_only_when_mapped(tmp_path):
    cols = _basic()
    cols["ecu_mass [t]"] = cols.pop("ecu_mass [kg]") / 1000
    path = _write_csv(tmp_path / "mass.csv", cols)
    assert read_trace(path).mass is None
    assert "'t'; accepted: kg" in _one(path, {"mass": "ecu_mass"})


# --------------------------------------------------------------------------- data errors

def test_time_not_strictly_increasing(tmp_path):
    cols = _basic()
    cols["t [s]"][120] = cols["t [s]"][119]
    line = _one(_write_csv(tmp_path / "t.csv", cols))
    assert "channel 't'" in line and "not strictly increasing at sample 120" in line and "t = 1.19 s" in line


@pytest.mark.parametrize("n, dt, words", [(150, 0.01, ["1.49 s", "150 samples"]),
                                          (MIN_SAMPLES - 1, 0.1, ["4.8 s", f"{MIN_SAMPLES - 1} samples"])])
def test_too_short(tmp_path, n, dt, words):
    line = _one(_write_csv(tmp_path / "short.csv", _basic(n, dt)))
    assert "too short" in line and all(w in line for w in words), line


def test_nan_and_inf(tmp_path):
    cols = _basic()
    cols["ecu_omega_w [rad/s]"][[200, 300]] = [np.nan, np.inf]
    line = _one(_write_csv(tmp_path / "nan.csv", cols))
    assert "wheel_speed (channel 'ecu_omega_w')" in line and "2 of 400 samples" in line
    assert "t = 2 s" in line and "cut the trace" in line


def test_nan_in_an_mdf4_channel(tmp_path):
    t = np.arange(0, 4, 0.01)
    speed = np.ones_like(t)
    speed[50:60] = np.nan
    path = _write_mf4(tmp_path / "nan.mf4", [[("motor_torque", t, t, "Nm"), ("motor_speed", speed, t, "rad/s"),
                                               ("wheel_speed", speed, t, "rad/s")]])
    lines = _problems(path)
    assert len(lines) == 2 and all("10 of 400 samples" in line and "t = 0.5 s" in line for line in lines)


@pytest.mark.parametrize("column, mapping, words", [
    ("ecu_gear [-]", None, ["gear_ratio (channel 'ecu_gear')", "1 samples are <= 0", "(-0)", "positive"]),
    ("ecu_mass [kg]", {"mass": "ecu_mass"}, ["mass (channel 'ecu_mass')", "1 samples are <= 0", "positive"]),
])
def test_gear_ratio_and_mass_must_be_positive(tmp_path, column, mapping, words):
    cols = _basic()
    cols[column][77] = -0.0
    line = _one(_write_csv(tmp_path / "neg.csv", cols), mapping)
    assert all(w in line for w in words) and "t = 0.77 s" in line, line


def test_unreadable_cells_name_the_column_and_the_line(tmp_path):
    path = _write_csv(tmp_path / "cells.csv", _basic())
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[1] = ""  # motor_torque, data row 4
    lines[5] = ",".join(cells)
    cells = lines[9].split(",")
    cells[3] = "n/a"  # ecu_omega_w
    lines[9] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    got = _problems(path)
    assert got == [f"{path}: column 'motor_torque', line 6 (data row 5): empty cell",
                   f"{path}: column 'ecu_omega_w', line 10 (data row 9): 'n/a' is not a number"]


def test_a_row_with_a_cell_too_many(tmp_path):
    path = _write_csv(tmp_path / "cells.csv", _basic())
    lines = path.read_text().splitlines()
    lines[3] += ",1"
    path.write_text("\n".join(lines) + "\n")
    assert _one(path) == f"{path}: line 4: 7 cells, the header has 6"


def test_a_row_with_a_cell_too_few_is_named_once(tmp_path):
    path = _write_csv(tmp_path / "cells.csv", _basic())
    lines = path.read_text().splitlines()
    lines[3] = lines[3].rsplit(",", 1)[0]  # the mass column, which is not read: still a damaged row
    lines[7] = lines[7].rsplit(",", 2)[0]  # ecu_gear (read) and the mass
    path.write_text("\n".join(lines) + "\n")
    assert _problems(path) == [f"{path}: line 4: 5 cells, the header has 6 (and 1 more such lines)"]


def test_blank_lines_are_no_samples(tmp_path):
    path = _write_csv(tmp_path / "blank.csv", _basic())
    lines = path.read_text().splitlines()
    lines[50:50] = ["", "   "]
    path.write_text("\n".join(lines) + "\n\n")
    assert read_trace(path).t.size == 400


def test_a_bad_cell_and_a_bad_unit_are_reported_together(tmp_path):
    cols = _basic()
    cols["ecu_omega_m [deg/s]"] = cols.pop("ecu_omega_m [rad/s]")
    path = _write_csv(tmp_path / "both.csv", cols)
    lines = path.read_text().splitlines()
    lines[2] = lines[2].replace(",", ",x", 1)
    path.write_text("\n".join(lines) + "\n")
    got = _problems(path)
    assert len(got) == 2 and "'deg/s'" in got[0] and "column 'motor_torque', line 3" in got[1]


def test_interpolation_that_overflows_is_refused(tmp_path):
    t_fast, t_slow = np.arange(0, 4, 0.01), np.arange(0, 4.01, 0.5)
    huge = np.where(np.arange(t_slow.size) % 2, 1e308, -1e308)
    path = _write_mf4(tmp_path / "huge.mf4", [
        [("motor_torque", np.ones_like(t_fast), t_fast, "N m")],
        [("motor_speed", huge, t_slow, "rad/s"), ("wheel_speed", np.ones_like(t_slow), t_slow, "rad/s")],
    ])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        line = _one(path)
    assert "motor_speed (channel 'motor_speed')" in line and "too large to interpolate" in line


def test_every_problem_of_a_file_at_once(tmp_path):
    cols = _basic()
    cols["motor_torque [N m]"][10] = np.nan
    cols["ecu_gear [-]"][20] = 0.0
    cols["ecu_omega_m [deg/s]"] = cols.pop("ecu_omega_m [rad/s]")
    del cols["ecu_omega_w [rad/s]"]
    lines = _problems(_write_csv(tmp_path / "all.csv", cols))
    assert len(lines) == 4
    assert [next(s for s in SIGNALS if f": {s}" in line) for line in lines] == \
        ["wheel_speed", "motor_speed", "motor_torque", "gear_ratio"]


# --------------------------------------------------------------------------- property

_EDITS = ["nan", "inf", "-inf", "-0", "5e-324", "1e308", "-1e308", "", "x"]


@pytest.fixture(scope="module")
def fuzz_base(sim, tmp_path_factory):
    """Every 4th row (10 ms) of the simulation's CSV, as ``(header cells, rows of cells)``, and a folder."""
    _, csv_path, _ = sim
    lines = csv_path.read_text().splitlines()
    header = lines[0].split(",")
    keep = [k for k, h in enumerate(header) if h.split(" [")[0] in
            ("t", "motor_torque", "omega_m", "omega_w", "ecu_gear", "ecu_mass", "ecu_omega_m", "ecu_omega_w")]
    rows = [[line.split(",")[k] for k in keep] for line in lines[1::4]]
    return [header[k] for k in keep], rows, tmp_path_factory.mktemp("identify_fuzz")


@st.composite
def _csv_edits(draw, ncols, nrows):
    edits = draw(st.lists(st.one_of(
        st.tuples(st.just("cell"), st.integers(0, ncols - 1), st.integers(0, nrows - 1), st.sampled_from(_EDITS)),
        st.tuples(st.just("shuffle"), st.integers(0, nrows - 2), st.integers(2, 20)),
        st.tuples(st.just("delete"), st.integers(0, ncols - 1)),
    ), min_size=1, max_size=5))
    return edits, draw(st.sampled_from([None, {"mass": "ecu_mass"}, {"motor_speed": "omega_m"}]))


@settings(max_examples=120, suppress_health_check=[HealthCheck.function_scoped_fixture], deadline=None)
@given(data=st.data())
def test_random_edits_give_a_clean_trace_or_one_line_errors(fuzz_base, data):
    header, rows, folder = fuzz_base
    header, rows = list(header), [list(r) for r in rows]
    edits, mapping = data.draw(_csv_edits(len(header), len(rows)))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    for edit in edits:
        if edit[0] == "cell" and edit[1] < len(header):
            rows[edit[2]][edit[1]] = edit[3]
        elif edit[0] == "shuffle":
            t_col = next((k for k, h in enumerate(header) if h.startswith("t [")), None)
            if t_col is not None:
                lo, hi = edit[1], min(edit[1] + edit[2], len(rows))
                values = [r[t_col] for r in rows[lo:hi]]
                for r, v in zip(rows[lo:hi], rng.permutation(values)):
                    r[t_col] = v
        elif edit[0] == "delete" and edit[1] < len(header):
            del header[edit[1]]
            for r in rows:
                del r[edit[1]]
    path = folder / "edited.csv"
    path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no overflow warning either (values near 1e308)
            tr = read_trace(path, mapping)
    except ConfigError as err:
        event("refused")
        assert err.problems
        for line in err.problems:
            assert "\n" not in line and line.startswith(f"{path}: "), line
        return
    event("read")
    arrays = [tr.t, tr.motor_speed, tr.wheel_speed, tr.motor_torque]
    arrays += [a for a in (tr.gear_ratio, tr.mass) if a is not None]
    assert all(a.shape == tr.t.shape and a.dtype == np.float64 and np.isfinite(a).all() for a in arrays)
    assert (np.diff(tr.t) > 0).all() and tr.t.size >= MIN_SAMPLES
    assert tr.gear_ratio is None or (tr.gear_ratio > 0).all()
    assert tr.mass is None or (tr.mass > 0).all()


def test_the_same_names_in_two_groups_are_told_apart_by_group(tmp_path):
    """Two groups with the same unprefixed channel names: ambiguous by name (the line says NAME@GROUP), and
    one mapping with @GROUP picks that group for it and the other signals' defaults."""
    cols = _basic()
    t = cols["t [s]"]
    group = lambda off: [("ecu_omega_m", cols["ecu_omega_m [rad/s]"] + off, t, "rad/s"),  # noqa: E731
                         ("ecu_omega_w", cols["ecu_omega_w [rad/s]"] + off, t, "rad/s"),
                         ("motor_torque", cols["motor_torque [N m]"] + off, t, "N m")]
    path = _write_mf4(tmp_path / "dup.mf4", [group(0.0), group(1.0)])
    lines = _problems(path)
    assert any("choose one with --channels motor_speed=ecu_omega_m@GROUP" in line or "@GROUP" in line
               for line in lines), lines
    tr = read_trace(path, parse_channels("motor_torque=motor_torque@1"))
    assert np.allclose(tr.motor_speed, cols["ecu_omega_m [rad/s]"] + 1.0)
    assert np.allclose(tr.wheel_speed, cols["ecu_omega_w [rad/s]"] + 1.0)
    assert np.allclose(tr.motor_torque, cols["motor_torque [N m]"] + 1.0)
    lines = _problems(path, parse_channels("motor_torque=motor_torque@7"))
    assert any("motor_torque: no channel named 'motor_torque' in group 7" in line for line in lines), lines
