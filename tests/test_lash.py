"""empc_lash: the traversal law's design, its goals against FF + eMPC with
ideal and realistic sensors, the C loop back to back with the spec, the
robust check of ``calib verify``, and the stuck-in-the-gap cases of issue 22
with a plant in the loop (pinned examples and a hypothesis property)."""

from __future__ import annotations

import importlib.util
import math
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from calib.design import design_point
from calib.lash import gap_time_bound, impact_inertia
from calib.sensor_config import sensors_preset
from conftest import record_figure
from firmware_sim.ecu.c_binding import CLoop
from firmware_sim.evaluation.lash_goals import (DEMAND_SLACK, GOAL_SCENARIOS, IMPACT_RATIO, IMPACT_RATIO_REAL, goal_table,
                                     measure_goals)
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.plant import GAP, HybridPlant, PlantParams, PlantState
from firmware_sim.vehicle.scenario import load_scenario
from firmware_sim.evaluation.sim_checks import LASH_CHECKS, lash_checks, wide_factors
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.spec_loop import (LASH_BAND_SLACK, LASH_BRAKE_SHARE, LASH_MARGIN_FLOOR, LASH_UNKNOWN, SpecLoop)

ROOT = Path(__file__).resolve().parents[1]
GOAL_PAGE = ROOT / "docs" / "empc_lash.md"
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")


@pytest.fixture(scope="module")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="module")
def libs(default_libs):
    return default_libs


def _impact_peak(config, mass, gear, speed):
    """Peak shaft torque of a gap closing at ``speed`` (rad/s) on the undamped plant with no road load, N m."""
    p = PlantParams.from_config(config, mass=mass, gear_ratio=gear, c=0.0)
    p = replace(p, rolling=np.zeros(1), drag_area=np.zeros(1))
    plant = HybridPlant(p, config.controller.ts, 16)
    s = PlantState(0.0, np.array([p.alpha[0] - 1e-6]), np.array([gear * (1.0 + speed)]), np.array([1.0]),
                   np.array([p.alpha[0] - 1e-6]), np.array([GAP], dtype=np.int8))
    peak = 0.0
    for _ in range(10):
        z = np.empty((plant.substeps, 1, 6))
        mode = np.empty((plant.substeps, 1), dtype=np.int8)
        s = plant.step(s, np.zeros(1), log_z=z, log_mode=mode)
        peak = max(peak, plant.signals(z, mode)["shaft_torque"].max())
    return peak


def test_design_tables_against_the_physics(default_config, dataset):
    """Per point: lash_gain = i J_m / ts; a gap closing at lash_speed raises
    the shaft torque by impact_torque_max, and one at the approach speed of a
    request of impact_request (lash_rate sqrt(impact_request)) by
    impact_torque: checked on the hybrid plant (undamped, so the spring-mass
    peak is exact), not against the formula."""
    v, lash = default_config.vehicle, default_config.lash
    gear = dataset.gear_axis[None, :]
    np.testing.assert_allclose(dataset.lash_gain, np.broadcast_to(gear * v.J_m / default_config.controller.ts,
                                                                  dataset.lash_gain.shape), rtol=1e-15)
    for a, b in [(0, 0), (10, 5), (4, 2)]:
        mass, i = dataset.mass_axis[a], dataset.gear_axis[b]
        assert _impact_peak(default_config, mass, i, dataset.lash_speed[a, b]) == pytest.approx(
            lash.impact_torque_max, rel=2e-3), (mass, i)
        approach = dataset.lash_rate[a, b] * math.sqrt(lash.impact_request)
        assert _impact_peak(default_config, mass, i, approach) == pytest.approx(lash.impact_torque, rel=2e-3)


def test_gap_time_bound_and_the_scalars(default_config, dataset):
    """The stated bound 4 alpha_max / (min lash_rate sqrt(impact_request_min))
    is the map's lash_timeout (in samples, rounded up), and the plausible band
    and margins are the config's."""
    cfg, sc = default_config, dataset.scalars
    alpha_max = cfg.lash.plausible[1] * cfg.vehicle.alpha
    bound = 4 * alpha_max / (dataset.lash_rate.min() * math.sqrt(cfg.lash.impact_request_min))
    assert gap_time_bound(cfg, dataset.lash_rate) == pytest.approx(bound, rel=1e-15)
    assert sc.lash_timeout == math.ceil(bound / cfg.controller.ts)
    assert (sc.lash_alpha_min, sc.lash_alpha_max) == pytest.approx(
        (cfg.lash.plausible[0] * cfg.vehicle.alpha, alpha_max), rel=1e-15)
    assert sc.lash_margin == pytest.approx(2 * cfg.lash.size_tolerance * cfg.vehicle.alpha, rel=1e-15)
    record_figure("empc_lash gap-phase bound (lash_timeout ts), built-in vehicle", f"{sc.lash_timeout * sc.ts:.2f} s")


def _gap_run(loop, request, n=400):
    """The law alone on the exact gap model at 1800 kg, 8.658 (a double
    integrator, no road load), from rest at the far stop: (samples to the
    near stop, arrival speed, speeds on the way, distances to go, torques)."""
    sc = loop.tables.scalars
    P = loop._packed[1, 2][None, :]
    gain = float(loop.tables.lash_gain[1, 2])
    sigma = np.sign(request)
    state = loop.init(1, request, 1800.0, 8.658)
    state = replace(state, lash_from=np.array([-int(sigma)]), lash_q=np.array([-sigma * sc.lash_alpha]))
    q, y = -sigma * sc.lash_alpha, 0.0
    speeds, dists, torques = [], [], []
    for k in range(n):
        if sigma * q >= sc.lash_alpha:
            return k, abs(y), np.array(speeds), np.array(dists), np.array(torques)
        state = replace(state, lash_q=np.array([q]))
        T = float(loop._lash_law(P, state, np.array([request]), np.array([y]))[0])
        speeds.append(sigma * y)
        dists.append(sc.lash_alpha - sigma * q)
        torques.append(sigma * T)
        y_next = y + T / gain
        q += 0.5 * sc.ts * (y + y_next)
        y = y_next
    raise AssertionError("the law never reached the stop")


@pytest.mark.parametrize("request_nm", [-20.0, 200.0])
def test_traversal_law_minimum_time_with_a_bounded_approach(dataset, request_nm):
    """On the exact gap model the law starts with the whole traversal torque,
    never moves faster than the continuous switching curve that ends at the
    approach speed before the band, arrives at the approach speed v_b, and
    takes no longer than the continuous minimum time of the same bounds plus
    the slow approach (the band at v_b, the early zone at lash_early v_b)."""
    tables = dataset.tables("empc_lash")
    loop = SpecLoop(tables, "empc_lash")
    sc = tables.scalars
    k, arrival, speeds, dists, torques = _gap_run(loop, request_nm)
    vb = min(tables.lash_speed[1, 2], tables.lash_rate[1, 2] * math.sqrt(max(abs(request_nm), sc.lash_floor)))
    gain = float(tables.lash_gain[1, 2])
    assert torques[0] == pytest.approx(sc.lash_torque, rel=1e-12)
    assert vb * 0.9 <= arrival <= vb * (1 + 1e-9), (arrival, vb)
    a_acc = sc.lash_torque / (gain * sc.ts)
    a_brk = LASH_BRAKE_SHARE * a_acc
    end = sc.lash_margin + LASH_BAND_SLACK * LASH_MARGIN_FLOOR * sc.lash_margin  # where the curve reaches v_b
    curve = np.sqrt(vb**2 + 2 * a_brk * np.maximum(dists - end, 0.0))
    assert np.all(speeds <= curve + a_brk * sc.ts + 1e-9)
    # Continuous bang-bang over the distance to the curve's end (accelerate, brake to vb), then the rest
    # of the way at vb at worst; the early zone's cap (lash_early vb) over its depth.
    dist = 2 * sc.lash_alpha - end
    vp = np.sqrt((dist + vb**2 / (2 * a_brk)) / (1 / (2 * a_acc) + 1 / (2 * a_brk)))
    t_min = vp / a_acc + (vp - vb) / a_brk
    early = min(2 * (sc.lash_alpha - sc.lash_alpha_min), sc.lash_zone * sc.lash_margin)
    t_bound = t_min + end / vb + early / (sc.lash_early * vb)
    record_figure(f"empc_lash law on the gap model, request {request_nm:g} N m: traversal, bound "
                  "(continuous minimum time + slow approach)", f"{k * sc.ts:.3f} s, {t_bound:.3f} s")
    assert k * sc.ts <= t_bound + 2 * sc.ts


# -- goals -----------------------------------------------------------------

#: The goals the design misses, each (sensors, scenario, event, metric): all
#: on shaft_time_to_demand, the responsiveness rule, and reported in the
#: docs/empc_lash.md (bench/lash_reach.py shows each is physically reachable with the
#: backlash known exactly; the law approaches at the impact bound over the
#: whole uncertainty band of the backlash, and that costs the time).
KNOWN_MISSES = {("ideal", s, e) for s, e in [
    ("thesis", "tip_out"), ("lash_light_high", "tip_out"), ("lash_heavy_high", "tip_out"),
    ("lash_slow_ramp", "tip_out"), ("lash_creep", "creep_out"), ("lash_creep", "creep_in"),
    ("lash_regen_drive", "regen_to_drive"), ("lash_regen_drive", "drive_to_regen")]} | {
    ("realistic", s, e) for s, e in [
    ("thesis", "tip_out"), ("lash_light_high", "tip_out"), ("lash_heavy_high", "tip_out"),
    ("lash_slow_ramp", "tip_out"), ("lash_creep", "creep_out"), ("lash_regen_drive", "regen_to_drive"),
    ("lash_regen_drive", "drive_to_regen")]}
#: How late a known miss may be beyond its goal at most, s (the worst today: 0.1225 s, realistic lash_light_high tip-out).
MISS_MAX = 0.15


@pytest.fixture(scope="module")
def goals(dataset):
    return measure_goals(dataset)


def test_goals_with_ideal_and_realistic_sensors(goals):
    """Every impact, gap-opening, jerk, peak, ripple and delivered-torque goal
    holds with both sensor settings; the responsiveness goal holds except on
    the known misses, none later than MISS_MAX beyond its goal."""
    rows, _ = goals
    missed = [r for r in rows if not r.passed]
    assert all(r.metric == "shaft_time_to_demand" for r in missed), [r for r in missed
                                                                      if r.metric != "shaft_time_to_demand"]
    assert {(r.sensors, r.scenario, r.event) for r in missed} == KNOWN_MISSES
    assert max(r.lash - r.limit for r in missed) <= MISS_MAX
    for sensors, bound in (("ideal", IMPACT_RATIO), ("realistic", IMPACT_RATIO_REAL)):
        ratios = [r.lash / r.empc for r in rows if r.metric == "impact_speed_max" and r.sensors == sensors]
        assert ratios and max(ratios) <= bound
        record_figure(f"empc_lash worst impact speed ratio to eMPC, {sensors} sensors (python bench/lash_goals.py)",
                      f"{max(ratios):.3f} (goal {bound:g})")
    assert {r.metric for r in rows} >= {"impact_speed_max", "shaft_time_to_demand", "gap_openings", "jerk_rms",
                                        "peak_shaft_torque", "torque_ripple", "shaft_delivered_pct"}
    record_figure("empc_lash goals met (python bench/lash_goals.py)", f"{len(rows) - len(missed)} of {len(rows)}; "
                  f"missed: {len(missed)} shaft_time_to_demand rows, at most "
                  f"{max(r.lash - r.limit for r in missed):+.3f} s beyond empc + {DEMAND_SLACK:g} s")


def test_documented_goal_table_is_the_measured_one(goals):
    """The goal table of docs/empc_lash.md is goal_table() of today's measurement, row for row."""
    rows, _ = goals
    text = GOAL_PAGE.read_text(encoding="utf-8")
    table = [line for line in text.splitlines() if re.match(r"\| (ideal|realistic) \| (thesis|lash_\w+) \|", line)]
    measured = goal_table(rows).splitlines()[2:]
    assert table == measured


# -- C against the spec ------------------------------------------------------

#: Float build against the spec in closed loop, N m: in the gap the law's
#: deadbeat gain (lash_gain, up to 200 N m s/rad at gear 12) multiplies the
#: float32 rounding of y = omega_m / i - omega_w (two speeds of about
#: 25 rad/s: 2 ulps are 4e-6 rad/s) and of the integrated gap position, so
#: the float command differs by up to 2.4e-3 N m there (1e-3 N m outside the
#: gap: test_c_loop.py).
FLOAT_TOL_LASH = 3e-3


@needs_gcc
def test_float_tolerance_in_the_gap_is_the_inputs_own_resolution(default_config):
    """Why FLOAT_TOL_LASH is not 1e-3 N m in the gap (bench/lash_float.py):
    the double spec handed the same inputs rounded to float32 (what a float32
    ECU receives) already moves by more than 1e-3 N m there, and the float
    build's own rounding is of that size; outside the gap both stay within
    1e-3 N m."""
    spec = importlib.util.spec_from_file_location("bench_lash_float_t", ROOT / "bench" / "lash_float.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = {r[0]: r[1:] for r in bench.measure(default_config, ["thesis", "lash_heavy_high"])}
    for name, (in_gap, in_out, ar_gap, ar_out, total) in rows.items():
        record_figure(f"empc_lash float32 in the gap, {name} (python bench/lash_float.py): input rounding / "
                      "float arithmetic", f"{in_gap:.2e} / {ar_gap:.2e} N m")
        assert in_out <= 1e-3 and ar_out <= 1e-3, name
        assert 1e-4 <= ar_gap <= FLOAT_TOL_LASH, name  # the build's own rounding: real, and within the tolerance
    assert max(r[0] for r in rows.values()) > 1e-3


@needs_gcc
@pytest.mark.parametrize("sensors", ["ideal", "realistic"])
@pytest.mark.parametrize("scenario", GOAL_SCENARIOS)
def test_c_loop_back_to_back_in_closed_loop(default_config, dataset, libs, scenario, sensors):
    """Double build bit for bit the spec (any sensors). Ideal sensors: float
    within FLOAT_TOL_LASH and every metric within 1 %. Realistic sensors:
    the float build's few-ulp differences move the plant a little, and the
    tooth-wheel sensor turns that into an edge a sample earlier or later, so
    the runs part by up to a few N m for a sample; the metrics the goals use
    still agree (impact within 0.01 rad/s, time to demand within one
    plant sub-step, the same gap openings, ripple within 0.15 N m)."""
    sc = load_scenario(scenario)
    spec = sensors_preset(sensors, default_config.sensors.seed)
    hz = float(design_point(default_config).shuffle_hz)
    ref = simulate(sc, SpecLoop(dataset.tables("empc_lash"), "empc_lash"), scenario_plant(default_config, sc),
                   sensors=spec)
    res = {p: simulate(sc, CLoop(libs[p], "empc_lash"), scenario_plant(default_config, sc), sensors=spec)
           for p in libs}
    for key in ("motor_torque", "d_ff", "u"):
        np.testing.assert_array_equal(res["double"].signals[key], ref.signals[key])
    err = float(np.abs(res["float"].signals["motor_torque"] - ref.signals["motor_torque"]).max())
    record_figure(f"empc_lash float build vs spec, {scenario} closed loop, {sensors} sensors: max torque difference",
                  f"{err:.2e} N m")
    py, c = event_metrics(ref, sc, hz), event_metrics(res["float"], sc, hz)
    if sensors == "ideal":
        assert err <= FLOAT_TOL_LASH
        for ev in py:
            for name, want in py[ev].items():
                got = c[ev][name]
                assert (want is None) == (got is None), (ev, name)
                if want is not None:
                    absolute = 0.0026 if "time" in name else (2e-3 if name == "torque_ripple" else 1e-6)
                    assert got == pytest.approx(want, rel=0.01, abs=absolute), (ev, name)
        return
    for ev in py:
        a, b = py[ev], c[ev]
        assert a["gap_openings"] == b["gap_openings"] and a["impact_count"] == b["impact_count"], ev
        for name, tol in (("impact_speed_max", 0.01), ("shaft_time_to_demand", 0.0026), ("torque_ripple", 0.15)):
            assert (a[name] is None) == (b[name] is None), (ev, name)
            if a[name] is not None:
                assert abs(a[name] - b[name]) <= tol, (ev, name, a[name], b[name])


# -- the robust check ---------------------------------------------------------

def test_robust_check_covers_its_box_and_can_fail(default_config, dataset):
    """calib verify's lash checks: the box's 16 corners at the grid's four
    corners and the nominal point, random vehicles, the wide backlash band,
    each with ideal and realistic sensors; the built-in map passes; a map
    whose approach speeds are three times too high fails."""
    hz = float(design_point(default_config).shuffle_hz)
    checks, summary = lash_checks(default_config, dataset, load_scenario("thesis"), 4, hz)
    by = {c.name: c for c in checks}
    assert list(by) == list(LASH_CHECKS) and all(c.passed for c in checks), checks
    assert summary["box_corners"] == 16 and len(summary["points"]) == 5 and summary["sensors"] == ["ideal", "realistic"]
    assert summary["wide_factors"] == list(wide_factors(default_config)) and min(summary["wide_factors"]) == 0.5
    assert max(summary["wide_factors"]) == 2.0
    ratio = by["sim_lash_impact_ratio"]
    record_figure("empc_lash robust check, built-in map: worst box-corner impact ratio, margin",
                  f"{ratio.value:.3f} at {ratio.where['kind']} ({ratio.where['sensors']} sensors), "
                  f"margin {0.6 - ratio.value:.3f}")
    assert ratio.where["kind"] in ("corner", "random") and ratio.where["alpha_factor"] in (0.8, 1.2)
    fast = replace(dataset, lash_speed=dataset.lash_speed * 3.0, lash_rate=dataset.lash_rate * 3.0)
    bad, _ = lash_checks(default_config, fast, load_scenario("tip_out"), 0, hz)
    bad = {c.name: c for c in bad}
    assert not bad["sim_lash_impact_ratio"].passed and bad["sim_lash_impact_ratio"].value > 0.6


def test_near_zero_request_keeps_the_contact(default_config, dataset):
    """Coasting at 0 N m (no reversal) runs the eMPC as FF + eMPC does: the
    traversal law never runs, so no creep pulses (a limit cycle hypothesis
    found when the gap mode started on any twist sign change)."""
    from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent

    sc = Scenario(name="coast", duration=4.0, initial_speed=5.0, initial_request=0.0,
                  events=[ScenarioEvent(name="still", time=1.0, request=0.0)])
    a = simulate(sc, SpecLoop(dataset.tables("empc"), "empc"), scenario_plant(default_config, sc))
    b = simulate(sc, SpecLoop(dataset.tables("empc_lash"), "empc_lash"), scenario_plant(default_config, sc))
    np.testing.assert_allclose(a.signals["motor_torque"], b.signals["motor_torque"], atol=1e-9)


def test_config_lash_fields_are_validated(default_data):
    from calib.errors import ConfigError

    from conftest import config_with

    for key, value in (("lash.size_tolerance", 1.5), ("lash.size_tolerance", 0.0), ("lash.traversal_torque", 0.0),
                       ("lash.impact_torque", -1.0), ("lash.learning_gain", 1.5), ("lash.plausible", [2.0, 0.5]),
                       ("verification.max_lash_impact_ratio", 0.0), ("verification.max_lash_impact_torque", 0.0)):
        with pytest.raises(ConfigError, match=re.escape(key)):
            config_with(default_data, **{key: value})


# -- never stuck: a plant in the loop -------------------------------------------

#: 1800 kg at gear 8.658 (the nominal point), 5 m/s.
MASS, GEAR, SPEED = 1800.0, 8.658, 5.0
#: Within this of the clean run, N m, from this long after the reversal and the burst, s (issue 22, item 7).
CLEAN_TOL, CLEAN_AFTER = 1.0, 3.0


def _closed_loop(config, dataset, engine, libs, *, plant_request, ecu_request, requests, alpha_factor=1.0,
                 burst=None):
    """Run empc_lash against the hybrid plant sample by sample.

    The plant starts settled under ``plant_request`` (so on that side of the
    gap), the ECU is initialised at ``ecu_request``; ``requests`` is the
    request per sample; ``burst`` = (first sample, length, input index,
    value) replaces one input. Returns (torque per sample, mode per sample,
    longest gap phase in samples, learnt gap per sample).
    """
    params = PlantParams.from_config(config, mass=MASS, gear_ratio=GEAR)
    params = replace(params, alpha=params.alpha * alpha_factor)
    plant = HybridPlant(params, config.controller.ts, 4)
    loop = SpecLoop(dataset.tables("empc_lash"), "empc_lash") if engine == "python" else CLoop(libs[engine],
                                                                                                "empc_lash")
    x = plant.settled_state(plant_request, SPEED / params.r_w)
    e = loop.init(1, ecu_request, MASS, GEAR)
    torque, modes, ahat = [], [], []
    run = longest = 0
    for k, r in enumerate(requests):
        inputs = [x.omega_m, x.omega_w, np.array([r]), np.array([MASS]), np.array([GEAR])]
        if burst is not None and burst[0] <= k < burst[0] + burst[1]:
            inputs[burst[2]] = np.array([burst[3]])
        out, e = loop.step(e, *inputs)
        snap = e if engine == "python" else loop.snapshot(e)
        mode = int(snap.lash_mode[0])
        run = run + 1 if mode == 0 else 0
        longest = max(longest, run)
        torque.append(float(out.torque[0]))
        modes.append(mode)
        ahat.append(float(snap.lash_ahat[0]))
        x = plant.step(x, out.torque)
    return np.array(torque), np.array(modes), longest, np.array(ahat)


def _steps(ts, *pieces):
    """Requests per sample from (request, duration s) pieces."""
    return np.concatenate([np.full(int(round(d / ts)), r, dtype=float) for r, d in pieces])


ENGINES = ["python", pytest.param("double", marks=needs_gcc), pytest.param("float", marks=needs_gcc)]


@pytest.mark.parametrize("engine", ENGINES)
def test_wrong_initial_side_is_not_stuck(default_config, dataset, libs, engine):
    """The issue's first case: initialised at -0.5 N m while the drivetrain
    rests on the positive stop, +20 N m from 0.5 s. Before: 9.5 s in gap
    mode, 45-67 N m above the request. Now: the side is acquired from the
    twist, no gap phase beyond the bound, and 3 s after the step the torque
    is the clean run's (ECU initialised on the drivetrain's side)."""
    ts = default_config.controller.ts
    req = _steps(ts, (-0.5, 0.5), (20.0, 4.0))
    bound = dataset.scalars.lash_timeout
    bad, modes, longest, _ = _closed_loop(default_config, dataset, engine, libs, plant_request=5.0, ecu_request=-0.5,
                                          requests=req)
    clean, _, _, _ = _closed_loop(default_config, dataset, engine, libs, plant_request=5.0, ecu_request=5.0,
                                  requests=req)
    assert longest < bound and (modes[-50:] == 1).all()
    after = int(round((0.5 + CLEAN_AFTER) / ts))
    assert np.abs(bad[after:] - clean[after:]).max() <= CLEAN_TOL
    assert np.abs(bad[after:] - 20.0).max() < 5.0  # the command is the request plus the eMPC's load term


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("request_nm", [-20.0, -30.0])
def test_half_the_backlash_is_not_stuck(default_config, dataset, libs, engine, request_nm):
    """The issue's second case: true backlash 0.5 x the map's, tip-out from
    80 N m. Before: contact outside the detection band, the loop held -37.3
    instead of -20 N m. Now: contact is found, the gap phase ends within the
    bound, and 3 s later the command equals the run on the map's backlash."""
    ts = default_config.controller.ts
    req = _steps(ts, (80.0, 1.0), (request_nm, 4.0))
    half, modes, longest, ahat = _closed_loop(default_config, dataset, engine, libs, plant_request=80.0,
                                              ecu_request=80.0, requests=req, alpha_factor=0.5)
    nominal, _, _, _ = _closed_loop(default_config, dataset, engine, libs, plant_request=80.0, ecu_request=80.0,
                                    requests=req)
    assert longest < dataset.scalars.lash_timeout and (modes[-100:] == -1).all()
    after = int(round((1.0 + CLEAN_AFTER) / ts))
    assert np.abs(half[after:] - nominal[after:]).max() <= CLEAN_TOL
    # the learnt gap moved towards the true one (0.025 rad), within the plausible band
    assert ahat[-1] < default_config.vehicle.alpha and ahat[-1] >= dataset.scalars.lash_alpha_min


@pytest.mark.parametrize("factor", [0.5, 0.7, 1.5, 2.0])
def test_learning_converges_to_the_true_gap(default_config, dataset, factor):
    """Reversals every 1.5 s on a plant whose backlash is ``factor`` x the
    map's: the learnt gap (lash_ahat) ends within 15 % of the true one, in
    the plausible band."""
    ts = default_config.controller.ts
    req = _steps(ts, *[(r, 1.5) for r in (60.0, -30.0) * 5])
    _, _, longest, ahat = _closed_loop(default_config, dataset, "python", libs=None, plant_request=60.0,
                                       ecu_request=60.0, requests=req, alpha_factor=factor)
    true = default_config.vehicle.alpha * factor
    record_figure(f"empc_lash learnt gap after 10 reversals, true backlash {factor:g} x", f"{ahat[-1]:.4f} rad "
                  f"(true {true:.4f} rad)")
    assert ahat[-1] == pytest.approx(true, rel=0.15)
    assert longest < dataset.scalars.lash_timeout


@needs_gcc
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
# the NaN burst: 38 samples on the motor speed at a small constant request
@example(engine="python", factor=1.0, plant_request=3.0, ecu_request=3.0, r1=3.0, burst=(40, 38, 0, math.nan))
@example(engine="double", factor=0.5, plant_request=80.0, ecu_request=80.0, r1=-20.0, burst=None)
@example(engine="python", factor=1.0, plant_request=5.0, ecu_request=-0.5, r1=20.0, burst=None)
@example(engine="python", factor=3.0, plant_request=-30.0, ecu_request=40.0, r1=150.0, burst=(60, 10, 1, math.inf))
# found by this property: a motor speed of 0 (plausible, so no fault) right after start-up turns the
# observer, the side is taken wrongly, and the law pushed 150 N m against the true stop until the time-out
@example(engine="python", factor=2.0084, plant_request=4.883, ecu_request=-58.47, r1=13.035, burst=(3, 5, 0, 0.0))
@example(engine="double", factor=2.4981, plant_request=30.376, ecu_request=-41.012, r1=167.054, burst=(5, 6, 0, -5.0))
# found by this property: a NaN request at start-up, the ECU initialised at 99 N m on a drivetrain at rest at
# -1 N m with 2.75 x the backlash: the start-up torque crosses the gap unseen, the side is taken as the negative
# stop, and the law, slowed to v_b in the early zone, pushed 49.5 N m against the positive stop until the time-out
# (3.49 s): below the stall test's 75 N m (half lash_torque). Now the stall is half min(push, lash_gain v_b).
@example(engine="python", factor=2.75, plant_request=-1.0, ecu_request=99.0, r1=12.0, burst=(1, 10, 2, math.nan))
@example(engine="double", factor=2.75, plant_request=-1.0, ecu_request=99.0, r1=12.0, burst=(1, 10, 2, math.nan))
@given(engine=st.sampled_from(["python", "double"]), factor=st.floats(0.3, 3.0),
       plant_request=st.floats(-60.0, 120.0), ecu_request=st.floats(-60.0, 120.0),
       r1=st.one_of(st.floats(-100.0, -5.0), st.floats(5.0, 200.0)),
       burst=st.one_of(st.none(), st.tuples(st.integers(0, 80), st.integers(1, 50), st.integers(0, 4),
                                            st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e30, -5.0]))))
def test_never_stuck_and_back_to_the_clean_run(default_config, dataset, libs, engine, factor, plant_request,
                                               ecu_request, r1, burst):
    """Issue 22, item 7, spec and C: for any true backlash in 0.3 x - 3 x,
    any side the drivetrain starts on (and any the ECU believes), a reversal
    at 0.5 s and any fault burst, no gap phase is longer than the bound, and
    from 3 s after the reversal and the burst the command is within 1 N m of
    the clean run (no burst, the ECU initialised on the drivetrain's side).
    Requests of at least 5 N m: below that the drivetrain floats in the gap
    and two runs cross it at different times (test_loop_properties.py)."""
    ts = default_config.controller.ts
    req = _steps(ts, (plant_request, 0.5), (r1, 4.5))
    bad, _, longest, _ = _closed_loop(default_config, dataset, engine, libs, plant_request=plant_request,
                                      ecu_request=ecu_request, requests=req, alpha_factor=factor, burst=burst)
    clean, _, longest_clean, _ = _closed_loop(default_config, dataset, engine, libs, plant_request=plant_request,
                                              ecu_request=plant_request, requests=req, alpha_factor=factor)
    assert max(longest, longest_clean) < dataset.scalars.lash_timeout
    end = 50 if burst is None else max(50, burst[0] + burst[1])
    after = end + int(round(CLEAN_AFTER / ts))
    assert np.all(np.isfinite(bad))
    assert np.abs(bad[after:] - clean[after:]).max() <= CLEAN_TOL


def test_unknown_side_after_a_fault_is_decided_by_the_twist(default_config, dataset):
    """After a fault the side is unknown (mode 2), never taken from the
    request's sign: a 2-sample motor-speed fault at 40 N m on the positive
    stop leaves the side unknown, the measured twist gives it back (positive)
    within lash_confirm samples, and the later tip-out to -5 N m crosses the
    gap to the negative side within the bound."""
    ts = default_config.controller.ts
    req = _steps(ts, (40.0, 1.0), (-5.0, 3.0))
    _, modes, longest, _ = _closed_loop(default_config, dataset, "python", None, plant_request=40.0,
                                        ecu_request=40.0, requests=req, burst=(80, 2, 0, math.nan))
    confirm = int(dataset.scalars.lash_confirm)
    assert modes[79] == 1 and modes[80] == LASH_UNKNOWN and modes[81] == LASH_UNKNOWN
    assert (modes[82 + confirm:100] == 1).all(), modes[80:100]
    assert (modes[-50:] == -1).all() and longest < dataset.scalars.lash_timeout
