"""Metrics on synthetic signals with known answers."""

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from firmware_sim.closed_loop.simulate import SimResult
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.plant import Event
from firmware_sim.vehicle.scenario import Scenario


def _plant():
    """The default vehicle (its inertias and ratio set the demanded shaft torque); the wheel
    stands still in these signals, so the road load is 0."""
    from types import SimpleNamespace

    from calib.config import load_config
    from firmware_sim.vehicle.plant import PlantParams

    return SimpleNamespace(params=PlantParams.from_config(load_config()))


def _result(t, ts_sig, events=(), accel=None, motor=None):
    n = t.size
    sig = {k: np.zeros((n, 1)) for k in ("request", "d_ff", "motor_torque", "shaft_torque", "theta_d",
                                         "theta_b", "omega_m", "omega_w", "accel", "mode")}
    sig["shaft_torque"][:, 0] = ts_sig
    sig["accel"][:, 0] = ts_sig / 1000.0 if accel is None else accel
    sig["motor_torque"][:, 0] = 100.0 if motor is None else motor
    return SimResult("x", t, sig, list(events), _plant(), 0.01)


def _shaft_per_request():
    p = _plant().params
    J_w, J_m, i = p.J_w[0], p.J_m[0], p.i[0]
    return J_w * i / (J_w + i * i * J_m)


def test_damped_oscillation():
    t = np.arange(0, 4.0001, 0.0025)
    f, zeta_w = 4.4, 3.0
    step = np.where(t >= 1.0, 1.0 - np.exp(-zeta_w * (t - 1.0)) * np.cos(2 * np.pi * f * (t - 1.0)), 0.0)
    Ts = 200.0 + 500.0 * step
    motor = np.where(t >= 1.0, np.minimum(20.0 + 400.0 * (t - 1.0), 100.0), 20.0)
    sc = Scenario(name="s", duration=4.0, initial_request=20.0, events=[{"name": "e", "time": 1.0, "request": 100.0}])
    ev = [Event(0, 1.3, 1, 0, 0.0), Event(0, 1.35, 0, 1, -2.5)]
    m = event_metrics(_result(t, Ts, ev, motor=motor), sc, design_shuffle_hz=5.0)["e"]
    assert m["shuffle_hz"] == pytest.approx(f, rel=5e-3)  # zero crossings of e^-at cos(2 pi f t)
    # Band 5 % of the 500 N m step = 25 N m: envelope 500 e^{-3 t} < 25 after ln(20)/3 s.
    assert m["settling_time"] == pytest.approx(np.log(20.0) / 3.0, abs=0.12)
    assert m["peak_shaft_torque"] == pytest.approx(Ts.max())
    assert m["gap_openings"] == 1
    assert m["traversal_time"] == pytest.approx(0.05) and m["impact_speed"] == pytest.approx(2.5)
    assert m["time_to_demand"] == pytest.approx(0.2 - 0.0025, abs=0.003)
    assert m["overshoot_pct"] == pytest.approx(100 * (Ts.max() - 700.0) / 500.0, rel=1e-3)


def test_shaft_metrics_every_closing_and_the_ripple():
    """The metrics the driver feels, on a signal with known answers: the
    shaft reaches the demanded torque a d (a = J_w i / (J_w + i^2 J_m), no
    road load at standstill) within the 5 % band of the step; two gap
    closings in the window are both counted, the hardest is the max (the
    first-traversal metric keeps the first); the delivered share is the
    peak over the demand; the ripple is the spread of the last 0.5 s."""
    t = np.arange(0, 4.0001, 0.0025)
    a = _shaft_per_request()
    demand = a * 100.0
    Ts = np.where(t >= 1.0, np.minimum(200.0 + 1000.0 * (t - 1.0), 1.1 * demand), 200.0)
    Ts = np.where(t >= 2.0, demand, Ts)
    motor = np.where(t >= 3.5, 100.0 + np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0), 100.0)
    sc = Scenario(name="s", duration=4.0, initial_request=20.0, events=[{"name": "e", "time": 1.0, "request": 100.0}])
    ev = [Event(0, 1.1, 1, 0, 0.0), Event(0, 1.2, 0, 1, 0.8), Event(0, 1.3, 1, 0, 0.0), Event(0, 1.4, 0, 1, 1.5)]
    m = event_metrics(_result(t, Ts, ev, motor=motor), sc, design_shuffle_hz=5.0)["e"]
    band = max(0.05 * (demand - 200.0), 10.0)
    assert m["shaft_time_to_demand"] == pytest.approx((demand - band - 200.0) / 1000.0, abs=0.003)
    assert m["impact_count"] == 2 and m["impact_speed_max"] == pytest.approx(1.5)
    assert m["impact_speed"] == pytest.approx(0.8)  # the first traversal's
    assert m["shaft_delivered_pct"] == pytest.approx(100.0 * (1.1 * demand - 200.0) / (demand - 200.0), rel=1e-9)
    assert m["torque_ripple"] == pytest.approx(1.0, rel=1e-3)
    # A traversal torque equal to the request reaches the demand on the motor, not on the shaft.
    flat = event_metrics(_result(t, np.full(t.size, 0.0), motor=np.full(t.size, 100.0)), sc, 5.0)["e"]
    assert flat["time_to_demand"] == 0.0 and flat["shaft_time_to_demand"] is None


def test_jerk_rms_and_peak_are_scipys_filter_of_the_acceleration():
    """jerk_rms and jerk_peak against scipy: butter(2, 10 Hz) as an SOS,
    sosfilt started settled on the first acceleration, np.gradient, then the
    RMS and the largest |value| over the event window [1, 3] s; a chirp of
    acceleration whose hardest jolt is short (the peak sees it, the RMS
    hardly does)."""
    from scipy.signal import butter, sosfilt, sosfilt_zi

    dt = 0.0025
    t = np.arange(0, 3.0001, dt)
    accel = 0.4 + 0.3 * np.sin(2 * np.pi * (2.0 + 2.0 * t) * t) + np.where(np.abs(t - 1.6) < 0.02, 1.5, 0.0)
    sc = Scenario(name="s", duration=3.0, initial_request=20.0, events=[{"name": "e", "time": 1.0, "request": 100.0}])
    m = event_metrics(_result(t, np.full(t.size, 200.0), accel=accel), sc, design_shuffle_hz=5.0)["e"]
    sos = butter(2, 10.0, fs=1.0 / dt, output="sos")
    filtered, _ = sosfilt(sos, accel, zi=sosfilt_zi(sos) * accel[0])
    jerk = np.gradient(filtered, dt)[t >= 1.0 - 1e-12]
    assert m["jerk_rms"] == pytest.approx(np.sqrt(np.mean(jerk ** 2)), rel=1e-9)
    assert m["jerk_peak"] == pytest.approx(np.abs(jerk).max(), rel=1e-9)
    assert m["jerk_peak"] > 3.0 * m["jerk_rms"]


def test_no_oscillation_gives_null_frequency():
    t = np.arange(0, 4.0001, 0.0025)
    Ts = np.where(t >= 1.0, 100.0 + 100.0 * (1 - np.exp(-10 * (t - 1.0))), 100.0)
    sc = Scenario(name="s", duration=4.0, events=[{"name": "e", "time": 1.0, "request": 100.0}])
    m = event_metrics(_result(t, Ts), sc, design_shuffle_hz=5.0)["e"]
    assert m["shuffle_hz"] is None and m["traversal_time"] is None and m["gap_openings"] == 0


# --- the jerk low-pass: closed form against scipy.signal ------------------------

DT_CASES = [0.0025, 0.001, 0.01, 1e-4, 0.02, 0.049]


@pytest.mark.parametrize("dt", DT_CASES)
def test_jerk_filter_is_scipys_butterworth(dt):
    from scipy.signal import butter

    from firmware_sim.closed_loop.metrics import JERK_FILTER_HZ, jerk_filter

    ref = butter(2, JERK_FILTER_HZ, btype="low", fs=1.0 / dt, output="sos")
    assert ref.shape == (1, 6)
    np.testing.assert_allclose(jerk_filter(dt), ref[0], rtol=1e-12, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("dt", DT_CASES)
def test_lowpass_is_scipys_sosfilt_settled_start(dt):
    from scipy.signal import sosfilt, sosfilt_zi

    from firmware_sim.closed_loop.metrics import jerk_filter, lowpass, lowpass_settled_state

    rng = np.random.default_rng(7)
    sos = jerk_filter(dt)
    x = np.cumsum(rng.standard_normal((3000, 4)), axis=0) + 3.0  # a wandering signal per column
    # The settled state is exact for these coefficients (rational arithmetic); scipy's linear solve
    # loses digits to the cancellation in 1 + a1 + a2 at very fine sampling (3.9e-12 at dt 1e-4).
    b0, b1, b2, _, a1, a2 = (Fraction(float(c)) for c in sos)
    gain = (b0 + b1 + b2) / (1 + a1 + a2)
    exact = np.array([float(gain - b0), float(b2 - a2 * gain)])
    np.testing.assert_allclose(lowpass_settled_state(sos, 1.0), exact, rtol=1e-14)
    np.testing.assert_allclose(lowpass_settled_state(sos, 1.0), sosfilt_zi(sos[None, :])[0],
                               rtol=1e-12 if dt >= 1e-3 else 1e-11)
    z0 = lowpass_settled_state(sos, x[0])
    y, z = lowpass(sos, x, z0)
    y_ref, z_ref = sosfilt(sos[None, :], x, axis=0, zi=z0[None])
    scale = np.abs(x).max()
    np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-12 * scale)
    np.testing.assert_allclose(z, z_ref[0], rtol=1e-12, atol=1e-12 * scale)
    # one column (the 1-D path) equals its column of the batch bit for bit
    y1, z1 = lowpass(sos, x[:, 2], z0[:, 2])
    assert np.array_equal(y1, y[:, 2]) and np.array_equal(z1, z[:, 2])
    # a constant input stays where the settled state starts it (at the DC gain of the rounded coefficients)
    yc, _ = lowpass(sos, np.full(500, 2.5), lowpass_settled_state(sos, 2.5))
    np.testing.assert_allclose(yc, 2.5 * float(gain), rtol=1e-14)


def test_lowpass_in_pieces_is_bit_identical():
    from firmware_sim.closed_loop.metrics import jerk_filter, lowpass, lowpass_settled_state

    rng = np.random.default_rng(3)
    sos = jerk_filter(0.0025)
    x = rng.standard_normal((1001, 3))
    z = lowpass_settled_state(sos, x[0])
    whole, z_whole = lowpass(sos, x, z)
    parts = []
    for a, b in ((0, 1), (1, 80), (80, 81), (81, 1001)):
        y, z = lowpass(sos, x[a:b], z)
        parts.append(y)
    assert np.array_equal(np.concatenate(parts), whole) and np.array_equal(z, z_whole)


def test_metrics_do_not_import_scipy_signal():
    import subprocess
    import sys

    code = ("import sys, firmware_sim.closed_loop.metrics as m, numpy as np; m.lowpass(m.jerk_filter(0.0025), np.ones(5), "
            "np.zeros(2)); print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def _upward_crossings_loop(tw, dev, hyst):
    """The sample-by-sample hysteresis loop the vectorised crossing search replaced."""
    state, ups = 0, []
    for j, x in enumerate(dev):
        s = 1 if x > hyst else (-1 if x < -hyst else 0)
        if s != 0 and s != state:
            if state == -1 and s == 1:
                q = j
                while q > 0 and dev[q - 1] >= 0:
                    q -= 1
                if q > 0:
                    ups.append(tw[q - 1] + (tw[q] - tw[q - 1]) * (-dev[q - 1]) / (dev[q] - dev[q - 1]))
            state = s
    return ups


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-50.0, 50.0, allow_nan=False), min_size=1, max_size=300), st.floats(0.0, 20.0))
def test_upward_crossings_equal_the_sample_loop(values, hyst):
    """Every crossing the loop finds, at the same time to the bit, and no other."""
    from firmware_sim.closed_loop.metrics import _upward_crossings

    dev = np.array(values)
    tw = np.arange(dev.size) * 2.5e-3
    got = _upward_crossings(tw, dev, hyst)
    want = _upward_crossings_loop(tw, dev, hyst)
    assert got.tolist() == want


def test_upward_crossings_of_a_sine():
    """A 4.3 Hz sine crosses upwards once a period, at k / 4.3 s."""
    from firmware_sim.closed_loop.metrics import _upward_crossings

    tw = np.arange(0.0, 2.0, 1e-3) + 0.05
    got = _upward_crossings(tw, np.sin(2 * np.pi * 4.3 * tw), 0.1)
    assert np.allclose(got, np.arange(1, 9) / 4.3, atol=1e-6)
