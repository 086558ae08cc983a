"""``calib identify``: accuracy over the verification box, one tested path identify -> sweep -> verify, refusals.

Oracles: the true parameters the synthetic traces were made with (the
project's plant and, independently, the ``solve_ivp`` oracle plant, through
the sensor model), and the release gate of ``calib sweep`` / ``calib verify``.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import run_cli

from calib.config import load_config, parse_config
from calib.errors import CalibError
from calib.identify.events import find_windows, traces_windows
from firmware_sim.identification.fit import BANDS, fit_windows
from firmware_sim.identification.files import verdict_problems
from calib.sensor_config import sensors_preset
from firmware_sim.evaluation.identify_traces import box_vehicles, synthetic_traces

#: The issue's tolerances (alpha: 10 % or 0.005 rad, whichever is looser); J_m: this tool's own.
TOLERANCE = {"k": 0.03, "c": 0.15, "alpha": 0.10, "J_w0": 0.05, "J_m": 0.05}

#: A vehicle the project never saw (its true config), and the engineer's first guess of it:
#: the built-in default's drivetrain numbers with the vehicle's own gear ratio and grid.
VAN_C = {"name": "van_c", "vehicle": {"k": 9000.0, "c": 80.0, "alpha": 0.06, "J_w0": 225.0, "J_m": 0.16,
                                      "gear_ratio": 9.73},
         "road_load": {"rolling_coefficient": 0.012},
         "grid": {"mass": {"start": 1400.0, "stop": 2400.0, "count": 6}, "gear_ratio": [8.0, 9.0, 9.73, 11.0]}}
VAN_C_GUESS = {"name": "van_c", "vehicle": {"gear_ratio": 9.73},
               "grid": {"mass": {"start": 1400.0, "stop": 2400.0, "count": 6}, "gear_ratio": [8.0, 9.0, 9.73, 11.0]}}


def _within(p, est, truth):
    tol = TOLERANCE[p] * truth
    return abs(est - truth) <= (max(tol, 0.005) if p == "alpha" else tol)


def _identify(traces, config):
    return fit_windows(traces_windows(traces, config.vehicle.gear_ratio)[0], config)


@pytest.mark.parametrize("setting", ["ideal", "realistic"])
def test_accuracy_over_the_box(setting):
    """100 true vehicles from the box (k, c, mass, backlash 0.5 x - 2 x, J_m +/-10 %), one tip-out and one
    tip-in each: 95 % of them within the tolerances, and each 95 % interval covers the truth in >= 90 %."""
    cfg = load_config(None)
    truth = box_vehicles(cfg, 100, seed=11)
    traces = synthetic_traces(cfg, truth, sensors=sensors_preset(setting))
    truths = {"k": truth.k, "c": truth.c, "alpha": truth.alpha, "J_w0": truth.J_w, "J_m": truth.J_m}
    hits = {p: [] for p in TOLERANCE}
    covered = {p: [] for p in TOLERANCE}
    for v, tr in enumerate(traces):
        res = _identify([tr], cfg)
        assert verdict_problems(res) == [], f"vehicle {v}"
        for p in TOLERANCE:
            e, t = res.estimates[p], truths[p][v]
            hits[p].append(_within(p, e.value, t))
            covered[p].append(e.low <= t <= e.high)
    for p in TOLERANCE:
        assert np.mean(hits[p]) >= 0.95, (p, np.mean(hits[p]))
        assert np.mean(covered[p]) >= 0.90, (p, np.mean(covered[p]))


def test_independent_plant_and_sensor_seeds():
    """Traces from the solve_ivp oracle plant (exact road load, adaptive steps: no code shared with the
    fit's model) are identified to 0.1 %; realistic sensors with other noise seeds stay within tolerance."""
    from firmware_sim.vehicle.ivp_oracle import IvpPlant

    cfg = load_config(None)
    truth = box_vehicles(cfg, 2, seed=5)
    for v, tr in enumerate(synthetic_traces(cfg, truth, plant_class=IvpPlant)):
        res = _identify([tr], cfg)
        for p, t in {"k": truth.k, "c": truth.c, "alpha": truth.alpha, "J_w0": truth.J_w, "J_m": truth.J_m}.items():
            assert abs(res.estimates[p].value / t[v] - 1) < 1e-3, (v, p)
    one = box_vehicles(cfg, 1, seed=7)
    for seed in (1, 2, 3):
        res = _identify(synthetic_traces(cfg, one, sensors=sensors_preset("realistic", seed)), cfg)
        for p, t in {"k": one.k, "c": one.c, "alpha": one.alpha, "J_w0": one.J_w, "J_m": one.J_m}.items():
            assert _within(p, res.estimates[p].value, t[0]), (seed, p)


def test_start_values_far_off_and_coarse_logs():
    """A base config 0.5 x or 2 x the truth in k, c, alpha (and J_w0, J_m) finds the same optimum; a log at
    100 Hz or 50 Hz (every 4th / 8th row of calib simulate's) stays within tolerance."""
    cfg = load_config(None)
    one = box_vehicles(cfg, 1, seed=7)
    tr = synthetic_traces(cfg, one, sensors=sensors_preset("realistic"))
    ref = _identify(tr, cfg)
    from calib.config import parse_config

    for f in (0.5, 2.0):
        v = cfg.vehicle
        base = parse_config({"vehicle": {"k": v.k * f, "c": v.c * f, "alpha": v.alpha * f, "J_w0": v.J_w0 * f,
                                         "J_m": v.J_m * f}})
        res = _identify(tr, base)
        for p in TOLERANCE:
            assert res.estimates[p].value == pytest.approx(ref.estimates[p].value, rel=1e-3), (f, p)
    for step in (4, 8):
        t = tr[0]
        coarse = replace(t, t=t.t[::step], motor_speed=t.motor_speed[::step], wheel_speed=t.wheel_speed[::step],
                         motor_torque=t.motor_torque[::step], gear_ratio=t.gear_ratio[::step])
        res = _identify([coarse], cfg)
        for p, tv in {"k": one.k, "c": one.c, "alpha": one.alpha, "J_w0": one.J_w, "J_m": one.J_m}.items():
            assert _within(p, res.estimates[p].value, tv[0]), (step, p)


def test_no_reversal_keeps_the_backlash():
    """A trace without a gap crossing (the 80 N m tip-in) estimates k, c, J_w0, J_m and keeps alpha, saying why."""
    cfg = load_config(None)
    one = box_vehicles(cfg, 1, seed=3)
    res = _identify(synthetic_traces(cfg, one, scenario="tip_in_80", sensors=sensors_preset("realistic")), cfg)
    a = res.estimates["alpha"]
    assert not a.identified and a.value == cfg.vehicle.alpha and "reversal" in a.reason
    assert _within("k", res.estimates["k"].value, one.k[0])


# ----- the command line ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def van_c_run(tmp_path_factory):
    """calib simulate of the true van_c (controller off, realistic sensors, CSV and MDF4)."""
    root = tmp_path_factory.mktemp("van_c")
    (root / "true.yaml").write_text(yaml.safe_dump(VAN_C))
    (root / "guess.yaml").write_text(yaml.safe_dump(VAN_C_GUESS))
    from calib_cli.main import main

    assert main(["simulate", str(root / "true.yaml"), "--scenario", "identify", "--controller", "none",
                 "--sensors", "realistic", "--no-plots", "--mdf4", "-o", str(root / "sim")]) == 0
    return root


def _files(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else {}


def test_identify_sweep_verify_one_path(van_c_run, capsys):
    """A vehicle the tool never saw: its traces (MDF4, realistic sensors) -> calib identify from a first
    guess -> calib sweep of the overlay as written -> calib verify: every estimate within tolerance of the
    truth, the sweep's release gate and verify pass, the outputs are deterministic."""
    root = van_c_run
    code, out, err = run_cli(capsys, "identify", root / "sim" / "traces.mf4", "--config", root / "guess.yaml",
                             "-o", root / "id")
    assert code == 0, err
    assert "reversal_out@2.00s" in out and "reversal_in@6.00s" in out
    doc = json.loads((root / "id" / "identify.json").read_text())
    truth = {"k": 9000.0, "c": 80.0, "alpha": 0.06, "J_w0": 225.0, "J_m": 0.16}
    for p, t in truth.items():
        e = doc["estimates"][p]
        assert e["identified"] and _within(p, e["value"], t), (p, e)
    assert doc["estimates"]["rolling_coefficient"]["value"] == pytest.approx(0.012, abs=1e-3)
    assert {e["name"] for e in doc["events_used"]} == {"reversal_out@2.00s", "reversal_in@6.00s"}
    assert doc["traces"][0]["channels"]["motor_speed"].endswith("ecu_omega_m")
    overlay = yaml.safe_load((root / "id" / "vehicle.yaml").read_text())
    assert overlay["grid"] == VAN_C_GUESS["grid"] and overlay["vehicle"]["gear_ratio"] == 9.73
    names = {p.name for p in (root / "id").iterdir()}
    assert {"fit_01_reversal_out_2.00s.png", "fit_02_reversal_in_6.00s.png"} <= names
    # Same input, same bytes.
    first = _files(root / "id")
    assert run_cli(capsys, "identify", root / "sim" / "traces.mf4", "--config", root / "guess.yaml",
                   "-o", root / "id")[0] == 0
    assert _files(root / "id") == first
    # identify -> sweep -> verify.
    code, out, err = run_cli(capsys, "sweep", root / "id" / "vehicle.yaml", "-o", root / "maps")
    assert code == 0, err
    assert "VAN_C_VERIFIED 1u" in (root / "maps" / "van_c.h").read_text()
    code, out, err = run_cli(capsys, "verify", root / "maps" / "van_c.json")
    assert code == 0, err


def test_csv_of_calib_simulate(van_c_run, capsys, tmp_path):
    """The CSV of the same run gives the same events and estimates within the tolerances."""
    code, out, err = run_cli(capsys, "identify", van_c_run / "sim" / "none.csv", "--config", van_c_run / "guess.yaml",
                             "--no-plots", "-o", tmp_path)
    assert code == 0, err
    doc = json.loads((tmp_path / "identify.json").read_text())
    assert _within("k", doc["estimates"]["k"]["value"], 9000.0)
    assert {p.name for p in tmp_path.iterdir()} - {".calib-manifest.json"} == {"identify.json", "vehicle.yaml"}


def _csv_without(src: Path, dst: Path, drop: str) -> None:
    lines = src.read_text().splitlines()
    head = lines[0].split(",")
    keep = [j for j, h in enumerate(head) if not h.startswith(drop + " ")]
    dst.write_text("\n".join(",".join(row.split(",")[j] for j in keep) for row in lines) + "\n")


def test_poor_fit_is_refused_and_nothing_written(van_c_run, capsys, tmp_path):
    """A trace without its gear channel, with the base config's wrong gear ratio (8.658 for 9.73): exit 1, one
    line per problem naming the event, the output folder as it was."""
    trace = tmp_path / "no_gear.csv"
    _csv_without(van_c_run / "sim" / "none.csv", trace, "ecu_gear")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "mine.txt").write_text("a user's file\n")
    before = _files(out_dir)
    code, out, err = run_cli(capsys, "identify", trace, "-o", out_dir)
    assert code == 1
    lines = err.strip().splitlines()
    assert lines[0].startswith("calib: failed: the fit is too poor")
    assert any("reversal_out@2.00s" in line and "relative speed" in line for line in lines)
    assert all(line.startswith("calib: failed: ") for line in lines)
    assert _files(out_dir) == before


def test_bad_input_exit_2(van_c_run, capsys, tmp_path):
    """Missing file, missing channel (listing those found), no usable event: exit 2, one line, nothing written."""
    out_dir = tmp_path / "out"
    code, _, err = run_cli(capsys, "identify", tmp_path / "nope.csv", "-o", out_dir)
    assert code == 2 and "nope.csv" in err and len(err.strip().splitlines()) == 1
    trace = tmp_path / "no_wheel.csv"
    for col in ("ecu_omega_w", "omega_w"):
        _csv_without(van_c_run / "sim" / "none.csv" if col == "ecu_omega_w" else trace, trace, col)
    code, _, err = run_cli(capsys, "identify", trace, "-o", out_dir)
    assert code == 2 and "wheel_speed" in err and "ecu_omega_m" in err
    flat = tmp_path / "flat.csv"
    t = np.arange(0, 5, 0.01)
    flat.write_text("t [s],motor_torque [N m],motor_speed [rad/s],wheel_speed [rad/s]\n"
                    + "\n".join(f"{x:.4f},30,130,15" for x in t) + "\n")
    code, _, err = run_cli(capsys, "identify", flat, "-o", out_dir)
    assert code == 2 and "no usable event" in err
    code, _, err = run_cli(capsys, "identify", flat, "--channels", "speed=x", "-o", out_dir)
    assert code == 2 and "speed" in err
    assert not out_dir.exists()


@settings(max_examples=8, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(torque_scale=st.sampled_from([1.0, -1.0, 0.5, 3.0, 1e-3, 1000.0]),
       speed_noise=st.sampled_from([0.0, 0.5, 5.0, 50.0]),
       cut=st.floats(min_value=0.2, max_value=1.0),
       gear=st.sampled_from([None, 4.0, 8.658, 20.0]))
def test_any_trace_gives_a_verdict(torque_scale, speed_noise, cut, gear):
    """Whatever the trace (torque scaled or flipped, speeds noisy, trace cut short, gear ratio wrong): the
    identification either raises a one-line CalibError, or gives finite estimates inside the plausible bands
    with finite intervals, and a verdict (possibly refusals, one line each)."""
    cfg = load_config(None)
    tr = _trace_cache()
    n = max(int(cut * tr.t.size), 2)
    rng = np.random.default_rng(0)
    t = replace(tr, t=tr.t[:n], motor_torque=tr.motor_torque[:n] * torque_scale,
                motor_speed=tr.motor_speed[:n] + speed_noise * rng.standard_normal(n),
                wheel_speed=tr.wheel_speed[:n] + speed_noise / 8 * rng.standard_normal(n),
                gear_ratio=None if gear is None else np.full(n, gear))
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # nothing may leak to the user's terminal as a warning
            windows, _ = find_windows(t, 0, cfg.vehicle.gear_ratio)
            if not windows:
                assert torque_scale == 1e-3 or cut < 0.7, "the full trace has two steps of 80 and 160 N m"
                return
            res = fit_windows(windows, cfg)
    except CalibError as exc:
        assert all("\n" not in p for p in exc.problems)
        return
    for name, e in res.estimates.items():
        assert np.isfinite(e.value), name
        if e.identified:
            lo, hi, kind = BANDS[name]
            lo, hi = (lo, hi) if kind == "abs" else (lo * e.base, hi * e.base)
            assert lo - 1e-9 * abs(lo) <= e.value <= hi + 1e-9 * abs(hi), name
            assert not (e.low > e.value or e.high < e.value), name  # the interval holds the estimate
    problems = verdict_problems(res)
    assert all("\n" not in line for line in problems)
    # An interval that is not finite is never accepted.
    if any(e.identified and not (np.isfinite(e.low) and np.isfinite(e.high)) for e in res.estimates.values()):
        assert problems


_TRACE = []


def _trace_cache():
    if not _TRACE:
        cfg = load_config(None)
        _TRACE.append(synthetic_traces(cfg, box_vehicles(cfg, 1, seed=2), sensors=sensors_preset("realistic"))[0])
    return _TRACE[0]


# ----- found by review: long logs, several files, noisy torque, dropouts, rates, delays, gear, low SNR --------
LONG = """name: long
duration: 60.0
initial_speed: 5.0
initial_request: 40.0
events:
""" + "".join(f"  - {{name: e{k}, time: {2.0 + 4.0 * k:.1f}, request: {-40.0 if k % 2 == 0 else 120.0}}}\n"
              for k in range(14))


def test_a_long_log_keeps_its_grid_on_the_samples(tmp_path):
    """60 s and 14 steps of calib simulate's 400 Hz log: every step found at its own time (the fit's grid is
    the log's own samples, it does not drift), and the estimates are exact with ideal sensors."""
    cfg = load_config(None)
    (tmp_path / "long.yaml").write_text(LONG)
    one = box_vehicles(cfg, 1, seed=4)
    res = _identify(synthetic_traces(cfg, one, scenario=str(tmp_path / "long.yaml")), cfg)
    assert [w.name for w in res.windows] == [f"{'reversal_out' if k % 2 == 0 else 'reversal_in'}@{2 + 4 * k:.2f}s"
                                             for k in range(14)]
    for p, t in {"k": one.k, "c": one.c, "alpha": one.alpha, "J_w0": one.J_w, "J_m": one.J_m}.items():
        assert res.estimates[p].value == pytest.approx(t[0], rel=1e-5), p


def _csv(path: Path, tr, **columns):
    cols = {"t [s]": tr.t, "motor_torque [N m]": tr.motor_torque, "motor_speed [rad/s]": tr.motor_speed,
            "wheel_speed [rad/s]": tr.wheel_speed, "gear_ratio [-]": tr.gear_ratio, **columns}
    cols = {k: v for k, v in cols.items() if v is not None}
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",", fmt="%.10g", comments="",
               header=",".join(cols))
    return path


@pytest.fixture(scope="module")
def two_vehicle_traces(tmp_path_factory):
    cfg = load_config(None)
    folder = tmp_path_factory.mktemp("two")
    traces = synthetic_traces(cfg, box_vehicles(cfg, 2, seed=8), sensors=sensors_preset("realistic"))
    return folder, traces


def test_two_files_with_the_same_event_times(capsys, two_vehicle_traces):
    """Events of two files at the same times keep names of their own: four residual entries, four figures."""
    folder, traces = two_vehicle_traces
    a = _csv(folder / "a.csv", traces[0])
    b = _csv(folder / "b.csv", traces[0])
    code, out, err = run_cli(capsys, "identify", a, b, "-o", folder / "out")
    assert code == 0, err
    doc = json.loads((folder / "out" / "identify.json").read_text())
    names = ["a.csv:reversal_out@2.00s", "a.csv:reversal_in@6.00s", "b.csv:reversal_out@2.00s",
             "b.csv:reversal_in@6.00s"]
    assert [e["name"] for e in doc["events_used"]] == names and sorted(doc["residuals"]) == sorted(names)
    assert len([p for p in (folder / "out").iterdir() if p.suffix == ".png"]) == 4


def test_noisy_torque_steps_are_found_at_their_time(two_vehicle_traces):
    """An inverter's torque estimate with 1 N m RMS noise: the steps are found at 2.00 s and 6.00 s."""
    cfg = load_config(None)
    _, traces = two_vehicle_traces
    tr = traces[1]
    noisy = replace(tr, motor_torque=tr.motor_torque + np.random.default_rng(3).normal(0.0, 1.0, tr.t.size))
    windows, skipped = find_windows(noisy, 0, cfg.vehicle.gear_ratio)
    assert [w.name for w in windows] == ["reversal_out@2.00s", "reversal_in@6.00s"] and not skipped


def test_dropouts_slow_logs_and_a_wrong_config_are_bad_input(capsys, two_vehicle_traces, tmp_path):
    """A 60 ms gap in the time, a log at 20 Hz (or in ms without a unit) and a --config that is no config:
    exit 2, one line naming the file and what to do, nothing written."""
    folder, traces = two_vehicle_traces
    tr = traces[0]
    keep = np.ones(tr.t.size, bool)
    keep[2000:2024] = False  # 60 ms at 400 Hz
    gap = _csv(tmp_path / "gap.csv", replace(tr, t=tr.t[keep], motor_torque=tr.motor_torque[keep],
                                             motor_speed=tr.motor_speed[keep], wheel_speed=tr.wheel_speed[keep],
                                             gear_ratio=tr.gear_ratio[keep]))
    slow = _csv(tmp_path / "slow.csv", replace(tr, t=tr.t[::20], motor_torque=tr.motor_torque[::20],
                                               motor_speed=tr.motor_speed[::20], wheel_speed=tr.wheel_speed[::20],
                                               gear_ratio=tr.gear_ratio[::20]))
    cases = [((gap,), "a gap of 0.0625 s"), ((slow,), "sampled every 0.05 s (20 Hz)"),
             ((_csv(tmp_path / "a.csv", tr), "--config", REPO_MAP), "--config takes CONFIG")]
    for argv, expect in cases:
        code, _, err = run_cli(capsys, "identify", *argv, "-o", tmp_path / "out")
        assert code == 2 and expect in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


REPO_MAP = Path(__file__).resolve().parents[1] / "maps" / "thesis_van.json"


def test_a_lagging_speed_signal_is_refused(capsys, two_vehicle_traces, tmp_path):
    """The wheel speed 60 ms late (beyond any sensor's delay): the fitted delay sits at its band's edge, exit 1."""
    _, traces = two_vehicle_traces
    tr = traces[0]
    late = np.interp(tr.t - 0.06, tr.t, tr.wheel_speed)
    code, _, err = run_cli(capsys, "identify", _csv(tmp_path / "late.csv", tr, **{"wheel_speed [rad/s]": late}),
                           "-o", tmp_path / "out")
    assert code == 1 and "delay_wheel_speed: 50.0 ms, at the edge of its band" in err
    assert not (tmp_path / "out").exists()


def test_the_traces_gear_ratio_goes_into_the_overlay(capsys, tmp_path):
    """A vehicle at gear 9.73 identified from the default base (8.658): the overlay says 9.73 and where from."""
    cfg = load_config(None)
    truth = box_vehicles(cfg, 1, seed=2)
    geared = parse_config({"vehicle": {"gear_ratio": 9.73}})
    tr = synthetic_traces(geared, truth)[0]
    code, out, err = run_cli(capsys, "identify", _csv(tmp_path / "g.csv", tr), "--no-plots", "-o", tmp_path / "o")
    assert code == 0, err
    text = (tmp_path / "o" / "vehicle.yaml").read_text()
    assert yaml.safe_load(text)["vehicle"]["gear_ratio"] == 9.73 and "from the traces' gear channel" in text


TIPINS = """name: tipins
duration: 11.0
initial_speed: 5.0
initial_request: 10.0
events:
  - {name: a, time: 2.0, request: 60.0}
  - {name: b, time: 5.0, request: 120.0}
  - {name: c, time: 8.0, request: 180.0}
"""


def test_small_steps_with_noisy_sensors_are_not_called_a_mismatch(tmp_path):
    """Tip-ins of 50-60 N m with realistic sensors (a small shuffle beside the noise): the fit share, taken
    below 10 Hz, accepts the exact model, and the estimates are within tolerance."""
    cfg = load_config(None)
    (tmp_path / "tipins.yaml").write_text(TIPINS)
    one = box_vehicles(cfg, 1, seed=6)
    res = _identify(synthetic_traces(cfg, one, scenario=str(tmp_path / "tipins.yaml"),
                                     sensors=sensors_preset("realistic")), cfg)
    assert verdict_problems(res) == [] and min(res.fit_share.values()) > 0.9
    for p, t in {"k": one.k, "c": one.c, "J_w0": one.J_w, "J_m": one.J_m}.items():
        assert _within(p, res.estimates[p].value, t[0]), p
