"""empc_lash: the traversal law's design, its goals against FF + eMPC, the C
loop back to back with the spec, and the robust check of ``calib verify``."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from calib.config import load_config
from calib.design import design_point
from calib.sweep import map_dataset, sweep
from calib_cli.simulate_cmd import run_controllers
from codegen.render import render_map
from conftest import record_figure
from firmware_sim.c_binding import CLibrary, CLoop
from firmware_sim.lash_goals import GOAL_SCENARIOS, IMPACT_RATIO, goal_rows
from firmware_sim.metrics import event_metrics
from firmware_sim.plant import GAP, HybridPlant, PlantParams, PlantState
from firmware_sim.scenario import load_scenario
from firmware_sim.sim_checks import lash_checks, simulation_checks
from firmware_sim.simulate import scenario_plant, simulate
from firmware_sim.spec_loop import LASH_BRAKE_SHARE, SpecLoop

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="module")
def libs(default_libs):
    return default_libs


def test_design_tables_against_the_physics(default_config, dataset):
    """Per point: lash_gain = i J_m / ts, and the impact of a gap closing at
    lash_speed raises the shaft torque by impact_torque: checked on the hybrid
    plant (undamped, so the spring-mass peak is exact), not the formula."""
    v, lash = default_config.vehicle, default_config.lash
    gear = dataset.gear_axis[None, :]
    np.testing.assert_allclose(dataset.lash_gain, np.broadcast_to(gear * v.J_m / default_config.controller.ts,
                                                                  dataset.lash_gain.shape), rtol=1e-15)
    for a, b in [(0, 0), (10, 5), (4, 2)]:
        mass, i = dataset.mass_axis[a], dataset.gear_axis[b]
        p = PlantParams.from_config(default_config, mass=mass, gear_ratio=i, c=0.0)
        p = replace(p, rolling=np.zeros(1), drag_area=np.zeros(1))
        plant = HybridPlant(p, default_config.controller.ts, 16)
        speed = dataset.lash_speed[a, b]
        # In the gap just short of the positive stop, closing at lash_speed, no motor torque.
        s = PlantState(0.0, np.array([p.alpha[0] - 1e-6]), np.array([i * (1.0 + speed)]), np.array([1.0]),
                       np.array([p.alpha[0] - 1e-6]), np.array([GAP], dtype=np.int8))
        peak = 0.0
        for _ in range(10):
            z = np.empty((plant.substeps, 1, 6))
            mode = np.empty((plant.substeps, 1), dtype=np.int8)
            s = plant.step(s, np.zeros(1), log_z=z, log_mode=mode)
            peak = max(peak, plant.signals(z, mode)["shaft_torque"].max())
        assert peak == pytest.approx(lash.impact_torque, rel=2e-3), (mass, i)
        # lash_rate: lash_speed's fraction of the steady shaft torque per N m of request.
        shaft_per_nm = i * p.J_w[0] / (p.J_w[0] + i**2 * v.J_m)
        assert dataset.lash_rate[a, b] * lash.impact_torque == pytest.approx(
            speed * lash.impact_fraction * shaft_per_nm, rel=1e-12)


def _gap_run(loop, request, q0, n=200):
    """The law alone on the exact gap model at 1800 kg, 8.658 (a double
    integrator, no road load): samples until the target stop's approach
    zone, the speed there and the point's lash_gain."""
    sc = loop.tables.scalars
    P = loop._packed[1, 2][None, :]
    gain = float(loop.tables.lash_gain[1, 2])
    q, y = q0, 0.0
    for k in range(n):
        if sc.lash_alpha - np.sign(request) * q <= sc.lash_margin:
            return k, abs(y), gain
        T = float(loop._lash_law(P, np.array([q]), np.array([request]), np.array([y]))[0])
        y_next = y + T / gain
        q += 0.5 * sc.ts * (y + y_next)
        y = y_next
    raise AssertionError("the law never reached the approach zone")


@pytest.mark.parametrize("request_nm", [-20.0, 200.0])
def test_traversal_law_is_the_minimum_time_one(dataset, request_nm):
    """On the exact gap model the law reaches the approach zone at the
    approach speed, no later than two samples after the continuous minimum
    time of the same bounds (bang-bang: accelerate with the traversal torque,
    brake with its braking share) and never before it."""
    tables = dataset.tables("empc_lash")
    loop = SpecLoop(tables, "empc_lash")
    sc = tables.scalars
    sigma = np.sign(request_nm)
    k, speed, gain = _gap_run(loop, request_nm, -sigma * sc.lash_alpha)
    vb = max(tables.lash_speed[1, 2], tables.lash_rate[1, 2] * abs(request_nm))
    assert speed == pytest.approx(vb, rel=1e-9, abs=1e-9)
    a_acc = sc.lash_torque / (gain * sc.ts)
    a_brk = LASH_BRAKE_SHARE * a_acc
    dist = 2 * sc.lash_alpha - sc.lash_margin
    # Accelerate from rest to v_p, brake to vb: v_p^2 / (2 a_acc) + (v_p^2 - vb^2) / (2 a_brk) = dist.
    vp = np.sqrt((dist + vb**2 / (2 * a_brk)) / (1 / (2 * a_acc) + 1 / (2 * a_brk)))
    t_min = vp / a_acc + (vp - vb) / a_brk
    record_figure(f"empc_lash law on the gap model, request {request_nm:g} N m: samples to the approach zone, "
                  "continuous minimum time", f"{k} x {sc.ts:g} s, {t_min:.4f} s")
    assert t_min - sc.ts <= k * sc.ts <= t_min + 2 * sc.ts


@pytest.fixture(scope="module")
def goal_metrics(dataset):
    out = {}
    for name in GOAL_SCENARIOS:
        _, metrics = run_controllers(dataset, load_scenario(name), ("empc", "empc_lash"))
        out[name] = metrics
    return out


def test_goals_are_met_on_every_goal_scenario(goal_metrics):
    rows = [r for name, m in goal_metrics.items() for r in goal_rows(name, m)]
    assert len(rows) == 50  # 5 scenarios, a tip-out and a tip-in each, 5 goals per event
    missed = [r for r in rows if not r.passed]
    assert not missed, missed
    worst = max((r.lash / r.empc for r in rows if r.metric == "impact_speed"))
    assert worst <= IMPACT_RATIO
    record_figure("empc_lash goals met (python bench/lash_goals.py); worst impact speed ratio to eMPC",
                  f"{len(rows)} of {len(rows)}; {worst:.3f}")


def test_readme_goal_table_holds_the_measured_values(goal_metrics):
    """Every row of the README's goal table is what the goal scenarios give."""
    text = README.read_text(encoding="utf-8")
    table = re.findall(r"^\| (thesis|lash_\w+) \| (\w+) \| (\w+) \[[^]]*\] \| ([^|]+) \| ([^|]+) \|", text, re.M)
    assert len(table) == 50
    for scenario, event, metric, empc, lash in table:
        for ctl, shown in (("empc", empc), ("empc_lash", lash)):
            value = goal_metrics[scenario][ctl][event][metric]
            assert float(shown) == pytest.approx(value, rel=5e-5, abs=1e-9), (scenario, event, metric, ctl)


@pytest.mark.parametrize("scenario", GOAL_SCENARIOS)
def test_c_loop_back_to_back_in_closed_loop(default_config, dataset, libs, scenario):
    """Double build bit for bit the spec, float within 1e-3 N m, every metric within 1 %."""
    sc = load_scenario(scenario)
    hz = float(design_point(default_config).shuffle_hz)
    ref = simulate(sc, SpecLoop(dataset.tables("empc_lash"), "empc_lash"), scenario_plant(default_config, sc))
    res = {p: simulate(sc, CLoop(libs[p], "empc_lash"), scenario_plant(default_config, sc)) for p in libs}
    for key in ("motor_torque", "d_ff", "u"):
        np.testing.assert_array_equal(res["double"].signals[key], ref.signals[key])
    err = float(np.abs(res["float"].signals["motor_torque"] - ref.signals["motor_torque"]).max())
    assert err <= 1e-3
    record_figure(f"empc_lash float build vs spec, {scenario} closed loop: max torque difference", f"{err:.2e} N m")
    py, c = event_metrics(ref, sc, hz), event_metrics(res["float"], sc, hz)
    for ev in py:
        for name, want in py[ev].items():
            got = c[ev][name]
            assert (want is None) == (got is None), (ev, name)
            if want is not None:
                assert got == pytest.approx(want, rel=0.01, abs=0.0026 if "time" in name else 1e-6), (ev, name)
    # The traversal law ran: only it commands exactly the traversal torque
    # (FF + eMPC never does on these events).
    T_tr = default_config.lash.traversal_torque
    assert (np.abs(ref.signals["motor_torque"]) == T_tr).any()


def test_robust_check_runs_in_verify_and_can_fail(default_config, dataset):
    """The robust version (calib verify): over the box with the backlash
    +/-20 %, the worst impact ratio stays below 0.6 and every event settles;
    a map whose approach speed is ten times too high fails the check."""
    sim = simulation_checks(default_config, dataset, load_scenario("thesis"), 4)
    checks = {c.name: c for c in sim.checks}
    assert checks["sim_lash_impact_ratio"].passed and checks["sim_lash_settling_time"].passed
    assert sim.summary["lash"]["alpha_factors"] == [0.8, 1.2]
    assert checks["sim_lash_impact_ratio"].where["alpha"] in (0.04, 0.06) or np.isclose(
        checks["sim_lash_impact_ratio"].where["alpha"], (0.04, 0.06)).any()
    fast = replace(dataset, lash_speed=dataset.lash_speed * 10.0)
    params = PlantParams.from_config(default_config, mass=np.full(2, 1800.0), gear_ratio=8.658)
    bad, _ = lash_checks(default_config, fast, load_scenario("tip_out"), params, 1800.0, 8.658,
                         float(design_point(default_config).shuffle_hz))
    ratio = {c.name: c for c in bad}["sim_lash_impact_ratio"]
    assert not ratio.passed and ratio.value > 0.6


def test_near_zero_request_keeps_the_contact(default_config, dataset):
    """Coasting at 0 N m (no reversal) runs the eMPC as FF + eMPC does: the
    traversal law never runs, so no 50 N m creep pulses (a limit cycle
    hypothesis found when the gap mode started on any twist sign change)."""
    from firmware_sim.scenario import Scenario, ScenarioEvent

    sc = Scenario(name="coast", duration=4.0, initial_speed=5.0, initial_request=0.0,
                  events=[ScenarioEvent(name="still", time=1.0, request=0.0)])
    a = simulate(sc, SpecLoop(dataset.tables("empc"), "empc"), scenario_plant(default_config, sc))
    b = simulate(sc, SpecLoop(dataset.tables("empc_lash"), "empc_lash"), scenario_plant(default_config, sc))
    np.testing.assert_array_equal(a.signals["motor_torque"], b.signals["motor_torque"])


def test_config_lash_fields_are_validated(default_data):
    from calib.errors import ConfigError

    from conftest import config_with

    for key, value in (("lash.size_tolerance", 1.5), ("lash.traversal_torque", 0.0), ("lash.impact_torque", -1.0),
                       ("verification.max_lash_impact_ratio", 0.0)):
        with pytest.raises(ConfigError, match=re.escape(key)):
            config_with(default_data, **{key: value})
