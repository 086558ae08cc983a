"""Hybrid plant against scipy solve_ivp with events, and its invariants."""

import math

import numpy as np
import pytest

from calib.design import design_point
from calib.sweep import map_dataset, sweep
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.vehicle.ivp_oracle import IvpPlant
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.plant import GAP, HybridPlant, PlantParams
from firmware_sim.vehicle.scenario import load_scenario

from conftest import config_with


@pytest.fixture(scope="module")
def setup(default_config):
    ds = map_dataset(sweep(default_config))
    return default_config, ds, load_scenario("thesis"), float(design_point(default_config).shuffle_hz)


@pytest.mark.parametrize("controller", ["none", "ff", "empc"])
def test_exact_plant_matches_solve_ivp_on_thesis_manoeuvres(setup, controller):
    """Peak shaft torque, gap traversal time and impact speed within 0.1 % of
    DOP853 at rtol 1e-10 with exact road load and located events."""
    cfg, ds, sc, hz = setup
    tables = ds.tables(controller)
    ours = simulate(sc, SpecLoop(tables, controller), scenario_plant(cfg, sc))
    ref = simulate(sc, SpecLoop(tables, controller), IvpPlant(scenario_plant(cfg, sc).params, cfg.controller.ts))
    m_ours, m_ref = event_metrics(ours, sc, hz), event_metrics(ref, sc, hz)
    traversals = 0
    for ev in m_ref:
        a, b = m_ours[ev], m_ref[ev]
        assert a["peak_shaft_torque"] == pytest.approx(b["peak_shaft_torque"], rel=1e-3), ev
        assert a["gap_openings"] == b["gap_openings"], ev
        for key in ("traversal_time", "impact_speed"):
            assert (a[key] is None) == (b[key] is None), (ev, key)
            if b[key] is not None:
                traversals += 1
                assert a[key] == pytest.approx(b[key], rel=1e-3), (ev, key)
    assert traversals >= 4  # both gap traversals of the scenario were compared
    assert len(ours.events) == len(ref.events)
    for e, f in zip(ours.events, ref.events):
        assert (e.old, e.new) == (f.old, f.new) and e.t == pytest.approx(f.t, abs=1e-6)


def test_backlash_position_is_exactly_on_the_stop_in_contact(setup):
    cfg, ds, sc, _ = setup
    res = simulate(sc, SpecLoop(ds.tables("none"), "none"), scenario_plant(cfg, sc))
    mode, theta_b = res.signals["mode"][:, 0], res.signals["theta_b"][:, 0]
    alpha = cfg.vehicle.alpha
    assert np.all(theta_b[mode == 1] == alpha) and np.all(theta_b[mode == -1] == -alpha)
    assert np.all(np.abs(theta_b) <= alpha)
    # Inside the gap the shaft carries no torque.
    assert np.all(res.signals["shaft_torque"][mode == GAP, 0] == 0.0)
    assert (mode == GAP).any() and (mode == -1).any()


def test_gap_dynamics_decouple_motor_and_wheel(default_config):
    """In the gap the motor accelerates at T_m / J_m and the shaft twist decays at k/c."""
    p = PlantParams.from_config(default_config)
    plant = HybridPlant(p, 0.01)
    s = plant.settled_state(0.0, 10.0)
    s.theta_b[:] = 0.0  # middle of the gap, twist 0.02 rad
    s.theta_d[:] = 0.02
    s.mode[:] = GAP
    s2 = plant.step(s, 5.0)
    assert s2.mode[0] == GAP
    assert s2.omega_m[0] - s.omega_m[0] == pytest.approx(5.0 / p.J_m[0] * 0.01, rel=1e-12)
    twist = s2.theta_d[0] - s2.theta_b[0]
    assert twist == pytest.approx(0.02 * np.exp(-p.k[0] / p.c[0] * 0.01), rel=1e-9)


def test_batch_equals_single_vehicles(setup):
    cfg, ds, sc, _ = setup
    masses, ks = np.array([1700.0, 2500.0, 3100.0]), np.array([9000.0, 10556.0, 12000.0])
    params = PlantParams.from_config(cfg, mass=masses, k=ks)
    tables = ds.tables()
    ts = cfg.controller.ts
    batch = simulate(load_scenario("tip_out"), SpecLoop(tables, "empc"), HybridPlant(params, ts))
    for v in range(3):
        one = simulate(load_scenario("tip_out"), SpecLoop(tables, "empc"),
                       HybridPlant(PlantParams.from_config(cfg, mass=masses[v], k=ks[v]), ts))
        for key in ("shaft_torque", "omega_m", "theta_b", "motor_torque"):
            np.testing.assert_array_equal(batch.signals[key][:, v], one.signals[key][:, 0])
    # Each vehicle has its own dynamics.
    assert not np.allclose(batch.signals["shaft_torque"][:, 0], batch.signals["shaft_torque"][:, 2])


def test_chattering_at_zero_shaft_torque_does_not_stall(default_config):
    """Held exactly at zero shaft torque, then pushed slowly across zero."""
    p = PlantParams.from_config(default_config, mass=[1800.0, 1800.0])
    plant = HybridPlant(p, 0.01)
    T_l = p.road_load(np.full(2, 10.0))
    balance = -p.i * p.J_m * T_l / p.J_w  # motor torque giving T_s = 0 exactly
    s = plant.settled_state(balance, 10.0)
    events = []
    for k in range(300):
        ramp = balance + np.array([0.0, 1.0]) * max(2.0 - k / 15.0, -10.0)
        s = plant.step(s, ramp, events=events)
        assert np.all(np.isfinite(s.theta_d)) and np.all(np.abs(s.theta_b) <= p.alpha + 1e-15)
    # A bounded number of switches (no Zeno loop), and vehicle 1 did cross the gap.
    assert len(events) < 50
    assert s.mode[1] == -1


@pytest.mark.parametrize("grade,v", [(0.06, 20.0), (-0.08, 5.0), (0.03, -3.0), (0.0, 0.0)])
def test_road_load_on_a_grade(default_data, grade, v):
    """The documented road load (calib.config.RoadLoad) with every term active:
    rolling m g C_rr cos(grade) sign(v) (smoothed), climbing m g sin(grade),
    drag rho c_d A v |v| / 2, all times r_w; and the ivp oracle's own copy."""
    from firmware_sim.vehicle.ivp_oracle import road_load_torque

    cfg = config_with(default_data, **{"road_load.grade": grade})
    rl, veh = cfg.road_load, cfg.vehicle
    p = PlantParams.from_config(cfg)
    m, g = veh.mass_nominal, rl.gravity
    force = (m * g * rl.rolling_coefficient * math.cos(grade) * math.tanh(v / 0.1) + m * g * math.sin(grade)
             + 0.5 * rl.air_density * rl.drag_area * v * abs(v))
    omega_w = v / veh.wheel_radius
    expected = veh.wheel_radius * force
    assert float(p.road_load(np.array([omega_w]))[0]) == pytest.approx(expected, rel=1e-14, abs=1e-12)
    assert road_load_torque(p, 0, omega_w) == pytest.approx(expected, rel=1e-14, abs=1e-12)


def _scalar_substep(plant, v, z, mode, t0, events):
    """The one-vehicle switch search the vectorised one replaced (kept as its
    oracle): bracket the first switch on 16 points, narrow it 64x a pass."""
    from firmware_sim.vehicle.plant import MAX_SWITCHES_PER_SUBSTEP, NEG_CONTACT, POS_CONTACT, Event

    p, K = plant.params, plant.TAYLOR_ORDER

    def series(cls, z):
        M = plant.M[v, cls]
        out = np.empty((K + 1, 6))
        out[0] = z
        for k in range(1, K + 1):
            out[k] = M @ out[k - 1] / k
        return out

    def powers(tau):
        return np.power.outer(np.asarray(tau, dtype=float), np.arange(K + 1))

    remaining, elapsed, switches = plant.h, 0.0, 0
    while remaining > 0.0:
        coef = series(1 if mode == GAP else 0, z)
        Wm, w0m = plant.W[v, mode + 1], plant.w0[v, mode + 1]
        gcoef = coef @ Wm.T
        taus = remaining * np.arange(1, 17) / 16.0
        outside = np.nonzero(((powers(taus) @ gcoef + w0m) > 0).any(axis=1))[0]
        if outside.size == 0 or switches >= MAX_SWITCHES_PER_SUBSTEP:
            if outside.size and mode == GAP:
                mode = POS_CONTACT if z[3] > 0 else NEG_CONTACT
                z = z.copy()
                z[3] = mode * p.alpha[v]
                continue
            return powers(remaining) @ coef, mode
        j = int(outside[0])
        lo, hi = (0.0 if j == 0 else taus[j - 1]), taus[j]
        for _ in range(10):
            grid = np.linspace(lo, hi, 65)
            first = int(np.argmax((powers(grid) @ gcoef + w0m).max(axis=1) > 0))
            if first == 0:
                hi = lo
                break
            lo, hi = grid[first - 1], grid[first]
            if hi - lo <= 1e-15 * plant.ts:
                break
        zs = powers(hi) @ coef
        gfun = int(np.argmax(powers(hi) @ gcoef + w0m))
        old = mode
        if mode == GAP:
            mode = POS_CONTACT if gfun == 0 else NEG_CONTACT
            zs[3] = mode * p.alpha[v]
        else:
            mode = GAP
        events.append(Event(v, t0 + elapsed + hi, old, mode, float(zs[1] / p.i[v] - zs[2])))
        switches += 1
        z, elapsed = zs, elapsed + hi
        remaining = plant.h - elapsed
        if remaining <= 1e-15 * plant.ts:
            break
    return z, mode


def test_vectorised_switch_search_equals_the_one_vehicle_search(default_config):
    """Every sub-interval with a switch in a batch of 24 vehicles (backlash
    0.5 x - 2 x, stiffness +/-20 %, torque reversing every 0.15 s, some
    chattering near zero shaft torque): the batched search gives each
    vehicle the state, mode and switching times of the one-vehicle search
    (to 1e-12 relative: series and powers are summed in another order)."""
    from dataclasses import replace

    rng = np.random.default_rng(7)
    n = 24
    p = PlantParams.from_config(default_config, mass=rng.uniform(1650, 3150, n), k=10556.0 * rng.uniform(0.8, 1.2, n))
    p = replace(p, alpha=p.alpha * rng.uniform(0.5, 2.0, n))
    plant = HybridPlant(p, 0.01)
    s = plant.settled_state(np.full(n, 40.0), 10.0)
    every = np.arange(n)
    compared = 0
    for k in range(120):
        torque = np.where((k // 15) % 2 == 0, -40.0, 60.0) * rng.uniform(0.2, 1.0, n)
        z = np.column_stack([s.theta_d, s.omega_m, s.omega_w, s.theta_b, torque, p.road_load(s.omega_w)])
        mode = s.mode.astype(np.int64)
        for j in range(plant.substeps):
            t0 = s.t + j * plant.h
            batch_events, one_events = [], []
            z_b, m_b = plant._substeps_with_switches(every, z, mode, t0, batch_events)
            ref = [_scalar_substep(plant, v, z[v], int(mode[v]), t0, one_events) for v in range(n)]
            np.testing.assert_allclose(z_b, np.array([r[0] for r in ref]), rtol=1e-12, atol=1e-12)
            assert m_b.tolist() == [r[1] for r in ref]
            assert [(e.vehicle, e.old, e.new) for e in batch_events] == [(e.vehicle, e.old, e.new) for e in one_events]
            np.testing.assert_allclose([e.t for e in batch_events], [e.t for e in one_events], rtol=0, atol=1e-12)
            compared += len(one_events)
            z, mode = z_b, m_b
        s = plant.step(s, torque)
    assert compared > 50  # switches seen (the property is about them)
