"""The optimal feedforward's optimal control problem (calib/feedforward_ocp.py, issue 27 item 1).

Oracles: the exact hybrid plant (matrix exponential, event location) for
the solver's smoothed RK4 model; an independent QP (exact discretisation
by scipy's expm, solved by scipy's SLSQP) for the optimum in contact; the
spec loop for the ECU's linear part; the rate limiter's own run for the
claim that the optimum lies below its trade-off.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import minimize

from calib.design import design_point
from calib.feedforward_ocp import (BAND_SHARE, SUBSTEPS, TAIL, Drivetrain, jerk_sos, settled, simulate_model,
                                   solve_step)
from firmware_sim.closed_loop.metrics import jerk_filter, lowpass, lowpass_settled_state
from firmware_sim.closed_loop.simulate import simulate
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.evaluation.feedforward_front import (ProfileLoop, ecu_law, event_parts, optimal_point, plant_for,
                                                       rate_limiter_front)
from firmware_sim.vehicle.plant import HybridPlant, PlantParams
from firmware_sim.vehicle.scenario import load_scenario

MASS, GEAR = 1800.0, 8.658
#: Horizon of the thesis tip-in's optimum here, s (the bench's is 1.5 s; the
#: tip-in has settled well within this, and the solve is three times faster).
SHORT = 0.7


def _exact_run(config, torques, request0=80.0, speed=5.0, road=True):
    """The exact plant driven by ``torques`` (held per sample): shaft torque per sub-step, events, start state."""
    pp = PlantParams.from_config(config, mass=MASS, gear_ratio=GEAR)
    if not road:
        pp = replace(pp, rolling=np.zeros(1), drag_area=np.zeros(1))
    plant = HybridPlant(pp, config.controller.ts, SUBSTEPS)
    st = plant.settled_state(np.array([request0]), np.array([speed / config.vehicle.wheel_radius]))
    x0 = np.array([st.theta_d[0], st.omega_m[0], st.omega_w[0]])
    n = len(torques) * SUBSTEPS
    z, mode, events = np.empty((n, 1, 6)), np.empty((n, 1), dtype=np.int8), []
    for k, t in enumerate(torques):
        st = plant.step(st, np.array([t]), log_z=z[k * SUBSTEPS:(k + 1) * SUBSTEPS],
                        log_mode=mode[k * SUBSTEPS:(k + 1) * SUBSTEPS], events=events)
    return plant.signals(z, mode)["shaft_torque"][:, 0], events, x0


def test_the_model_is_the_exact_plant_in_contact_and_closes_the_gap_with_it(default_config):
    """The smoothed RK4 model against the exact hybrid plant, same torque:
    in contact within 0.1 N m of shaft torque (of 660) while the twist is
    clear of the stop (above 100 N m), within 1 N m near it (the smoothed
    stop); through the gap the closing within 1.5 sub-steps and its
    shaft-torque peak within 2 %."""
    torques = np.concatenate([np.linspace(80.0, -20.0, 30), np.full(40, -20.0)])
    exact, events, x0 = _exact_run(default_config, torques)
    model = simulate_model(Drivetrain.from_config(default_config, MASS, GEAR), default_config.controller.ts, x0, torques)
    h = default_config.controller.ts / SUBSTEPS
    opened = next(e.t for e in events if e.new == 0)
    closed = next(e.t for e in events if e.old == 0)
    contact = slice(0, int(opened / h) - 2)
    diff = np.abs(model["shaft_torque"][contact] - exact[contact])
    clear = exact[contact] > 100.0
    assert clear.sum() > 20 and diff[clear].max() < 0.1 and diff.max() < 1.0
    # The first sub-step with a clearly negative shaft torque: the closing.
    first = int(np.argmax(model["shaft_torque"] < -50.0))
    assert abs((first + 1) * h - closed) <= 1.5 * h
    after = slice(int(closed / h), int(closed / h) + 40)
    assert model["shaft_torque"][after].min() == pytest.approx(exact[after].min(), rel=0.02)


def _contact_qp(p: Drivetrain, ts, x0, d0, d1, t_d, N, torque_limits):
    """The problem of ``solve_step`` in contact without road load, built
    independently: exact ZOH discretisation (expm) of the contact dynamics on
    the positive stop, responses by superposition, SLSQP. Returns ``(T, cost(T))``."""
    h = ts / SUBSTEPS
    A = np.array([[0.0, 1.0 / p.i, -1.0], [-p.k / (p.i * p.J_m), -p.c / (p.i ** 2 * p.J_m), p.c / (p.i * p.J_m)],
                  [p.k / p.J_w, p.c / (p.i * p.J_w), -p.c / p.J_w]])
    B = np.array([0.0, 1.0 / p.J_m, 0.0])
    e = np.array([0.0, p.k * p.alpha / (p.i * p.J_m), -p.k * p.alpha / p.J_w])  # the stop's offset
    M = np.zeros((5, 5))
    M[:3, :3], M[:3, 3], M[:3, 4] = A, B, e
    E = expm(M * h)
    Ad, Bd, ed = E[:3, :3], E[:3, 3], E[:3, 4]
    row_s = np.array([p.k, p.c / p.i, -p.c])

    def run(T):
        x, shaft = np.asarray(x0, dtype=float), []
        for t in T:
            for _ in range(SUBSTEPS):
                x = Ad @ x + Bd * t + ed
                shaft.append(row_s @ x - p.k * p.alpha)
        return np.array(shaft), x

    shaft0, xN0 = run(np.zeros(N))
    S = np.empty((N * SUBSTEPS, N))
    R = np.empty((3, N))
    for k in range(N):
        unit = np.zeros(N)
        unit[k] = 1.0
        s, xN = run(unit)
        S[:, k], R[:, k] = s - shaft0, xN - xN0
    sos = jerk_filter(h)
    a0 = p.r_w * (row_s @ x0 - p.k * p.alpha) / p.J_w
    acc_free, _ = lowpass(sos, p.r_w * shaft0 / p.J_w, lowpass_settled_state(sos, a0))
    acc_unit, _ = lowpass(sos, p.r_w * S / p.J_w, lowpass_settled_state(sos, np.zeros(N)))
    D = np.zeros((N * SUBSTEPS - 2, N * SUBSTEPS))
    idx = np.arange(N * SUBSTEPS - 2)
    D[idx, idx], D[idx, idx + 2] = -1.0 / (2 * h), 1.0 / (2 * h)
    Jm, jf = D @ acc_unit, D @ acc_free
    from calib.feedforward_ocp import TORQUE_WEIGHT
    Dt = np.diff(np.eye(N), axis=0)

    def cost(T):
        j = Jm @ T + jf
        return float(j @ j * h + TORQUE_WEIGHT * np.sum((Dt @ T) ** 2) / ts)

    def grad(T):
        return 2 * h * Jm.T @ (Jm @ T + jf) + 2 * TORQUE_WEIGHT * Dt.T @ (Dt @ T) / ts

    a_dem = p.demand_coefficients()[0]
    band = max(0.05 * abs(a_dem * (d1 - d0)), 10.0) * BAND_SHARE
    j_d = int(np.ceil(t_d / h - 1e-9))
    rows = np.arange(j_d - 1, N * SUBSTEPS)
    dem = a_dem * d1
    rate = np.array([1.0 / p.i, -1.0]) @ R[1:]
    rate0 = np.array([1.0 / p.i, -1.0]) @ xN0[1:]
    cons = [{"type": "ineq", "fun": lambda T: band - (S[rows] @ T + shaft0[rows] - dem), "jac": lambda T: -S[rows]},
            {"type": "ineq", "fun": lambda T: band + (S[rows] @ T + shaft0[rows] - dem), "jac": lambda T: S[rows]},
            {"type": "eq", "fun": lambda T: np.array([rate @ T + rate0]), "jac": lambda T: rate[None, :]}]
    bounds = [torque_limits] * (N - TAIL) + [(d1, d1)] * TAIL
    guess = np.full(N, d1)
    res = minimize(cost, guess, jac=grad, bounds=bounds, constraints=cons, method="SLSQP",
                   options={"maxiter": 500, "ftol": 1e-12})
    assert res.success, res.message
    return res.x, cost


def test_the_optimum_in_contact_is_the_independent_qps(default_config):
    """A tip-in in contact (no road load: then the problem is a convex QP):
    IPOPT on the smoothed RK4 model and SLSQP on the exact discretisation
    find the same profile (within 1 % of the step) and the same cost (within
    1 %, each judged on the exact model)."""
    ts = default_config.controller.ts
    p = replace(Drivetrain.from_config(default_config, MASS, GEAR), roll=0.0, climb=0.0, drag=0.0)
    x0 = settled(p, 80.0, 5.0 / p.r_w)
    d0, d1, t_d, N = 80.0, 150.0, 0.15, 60
    limits = (default_config.motor.torque_min, default_config.motor.torque_max)
    prof = solve_step(p, ts, d0, d1, t_d, N * ts, x0[2], limits)
    assert prof.status == "Solve_Succeeded"
    T_qp, cost = _contact_qp(p, ts, x0, d0, d1, t_d, N, limits)
    assert np.abs(prof.d_ff - T_qp).max() <= 0.01 * (d1 - d0)
    assert cost(prof.d_ff) == pytest.approx(cost(T_qp), rel=0.01)
    # The optimum really is a transition: not the step itself, and at d1 over the tail.
    assert np.all(prof.d_ff[-TAIL:] == pytest.approx(d1))
    assert np.abs(prof.d_ff - d1).max() > 0.05 * (d1 - d0)


def test_jerk_filter_is_the_metrics(default_config):
    """``calib`` restates the jerk metric's section (it imports nothing of ours): the same to 1e-15."""
    for dt in (0.0025, 0.01 / 3, 0.02):
        assert np.allclose(jerk_sos(dt), jerk_filter(dt), rtol=0, atol=1e-15)


def test_the_ecu_model_is_the_spec_loop(default_config, default_dataset):
    """With the eMPC, the torque the solver predicts for its profile is the
    spec loop's (which runs the same d_ff on the exact plant) within 0.5 N m
    in contact: the observer, gain and filter are the map's, in the loop's order."""
    part = event_parts(load_scenario("thesis"))[0]  # tip_in_80: in contact throughout
    hz = float(design_point(default_config).shuffle_hz)
    t_d = next(p for p in rate_limiter_front(default_config, default_dataset, part, "empc", hz, (1.0,))).metrics[
        "shaft_time_to_demand"]
    opt = optimal_point(default_config, default_dataset, part, "empc", hz, t_d, horizon=SHORT)
    ts = default_config.controller.ts
    k0 = int(round(part.events[0].time / ts))
    mass, gear = part.mass or default_config.vehicle.mass_nominal, part.gear_ratio or default_config.vehicle.gear_ratio
    plant = HybridPlant(plant_for(default_config, mass, gear), ts)
    run = simulate(part, ProfileLoop(default_dataset.tables("empc"), "empc", k0, opt.profile.d_ff), plant)
    played = run.signals["motor_torque"][k0 * plant.substeps::plant.substeps, 0][:opt.profile.torque.size]
    assert np.abs(played - opt.profile.torque).max() < 0.5
    law = ecu_law(default_dataset.tables("empc"), mass, gear)
    assert law.A.shape == (2, 2) and np.isfinite(law.gamma) and abs(1 + law.gamma) < 1


def test_the_optimum_is_below_the_rate_limiters_front_without_the_empc(default_config, default_dataset):
    """The thesis tip-in of 80 N m, feedforward alone: held to the shaft time
    to demand of the config's K_ff, the optimal profile on the exact plant
    reaches the demand no later, with at most 0.7 x the jerk RMS, and below
    every point of the rate limiter's front that is not slower."""
    part = event_parts(load_scenario("thesis"))[0]
    hz = float(design_point(default_config).shuffle_hz)
    front = rate_limiter_front(default_config, default_dataset, part, "ff", hz)
    ref = next(p for p in front if p.factor == 1.0).metrics
    opt = optimal_point(default_config, default_dataset, part, "ff", hz, ref["shaft_time_to_demand"], horizon=SHORT).metrics
    assert opt["shaft_time_to_demand"] <= ref["shaft_time_to_demand"] + 1e-9
    assert opt["jerk_rms"] <= 0.7 * ref["jerk_rms"]
    assert opt["peak_shaft_torque"] <= ref["peak_shaft_torque"]
    for p in front:
        if p.metrics["shaft_time_to_demand"] <= opt["shaft_time_to_demand"] + 1e-9:
            assert opt["jerk_rms"] < p.metrics["jerk_rms"], p.factor


def test_bad_arguments_are_named(default_config):
    p = Drivetrain.from_config(default_config, MASS, GEAR)
    with pytest.raises(ValueError, match="horizon"):
        solve_step(p, 0.01, 80.0, 150.0, 0.5, 0.55, 15.0, (-250.0, 250.0))
    with pytest.raises(ValueError, match="x0"):
        solve_step([p, p], 0.01, 80.0, 150.0, 0.1, 0.5, 15.0, (-250.0, 250.0), x0=[None])


def test_plants_sharing_a_profile(default_config):
    """Two identical plants held to the same time share the single plant's
    optimum (the cost is the sum of two equal jerk energies). Each plant is
    held to its own time: with a soft second shaft (k x 0.5) allowed 0.3 s,
    that plant leaves the band between 0.15 s and 0.3 s (it would not if it
    were held to the first plant's 0.15 s) and is in it from 0.3 s on."""
    ts = default_config.controller.ts
    p = replace(Drivetrain.from_config(default_config, MASS, GEAR), roll=0.0, climb=0.0, drag=0.0)
    limits = (default_config.motor.torque_min, default_config.motor.torque_max)
    one = solve_step(p, ts, 80.0, 150.0, 0.15, 0.5, 15.0, limits)
    two = solve_step([p, p], ts, 80.0, 150.0, 0.15, 0.5, 15.0, limits)
    assert one.status == two.status == "Solve_Succeeded"
    assert np.abs(one.d_ff - two.d_ff).max() <= 1e-4 * 70.0
    soft = replace(p, k=0.5 * p.k)
    both = solve_step([p, soft], ts, 80.0, 150.0, [0.15, 0.3], 0.5, 15.0, limits)
    assert both.status == "Solve_Succeeded" and both.t_d == 0.15
    h = ts / SUBSTEPS
    a = p.demand_coefficients()[0]
    band = max(0.05 * a * 70.0, 10.0) * BAND_SHARE
    for plant, t_own in ((p, 0.15), (soft, 0.3)):
        shaft = simulate_model(plant, ts, settled(plant, 80.0, 15.0), both.d_ff)["shaft_torque"] - a * 150.0
        j = int(np.ceil(t_own / h - 1e-9)) - 1  # sub-step j ends at (j + 1) h
        assert np.abs(shaft[j:]).max() <= band * (1 + 1e-6)
        if plant is soft:
            assert np.abs(shaft[int(np.ceil(0.15 / h)) - 1:j]).max() > band
