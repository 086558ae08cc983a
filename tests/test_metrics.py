"""Metrics on synthetic signals with known answers."""

import numpy as np
import pytest

from firmware_sim.simulate import SimResult
from firmware_sim.metrics import event_metrics
from firmware_sim.plant import Event
from firmware_sim.scenario import Scenario


def _result(t, ts_sig, events=(), accel=None, motor=None):
    n = t.size
    sig = {k: np.zeros((n, 1)) for k in ("request", "d_ff", "motor_torque", "shaft_torque", "theta_d",
                                         "theta_b", "omega_m", "omega_w", "accel", "mode")}
    sig["shaft_torque"][:, 0] = ts_sig
    sig["accel"][:, 0] = ts_sig / 1000.0 if accel is None else accel
    sig["motor_torque"][:, 0] = 100.0 if motor is None else motor
    return SimResult("x", t, sig, list(events), None, 0.01)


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


def test_no_oscillation_gives_null_frequency():
    t = np.arange(0, 4.0001, 0.0025)
    Ts = np.where(t >= 1.0, 100.0 + 100.0 * (1 - np.exp(-10 * (t - 1.0))), 100.0)
    sc = Scenario(name="s", duration=4.0, events=[{"name": "e", "time": 1.0, "request": 100.0}])
    m = event_metrics(_result(t, Ts), sc, design_shuffle_hz=5.0)["e"]
    assert m["shuffle_hz"] is None and m["traversal_time"] is None and m["gap_openings"] == 0
