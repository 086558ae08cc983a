"""The optimal feedforward's compact law in the spec loop (firmware_sim/ecu/law_loop.py) and
``calib simulate --feedforward`` (docs/optimal_feedforward.md, "Comparing in one run").

Oracles: the law's own definition in calib.feedforward_law (``law_profile``: its rate limiter
and FIR filter written out on a step), the plain spec loop's validation (which samples are
faults), and the loop's invariants over the whole input space (hypothesis, with edge values).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from calib.feedforward_law import law_profile, rate_limited, step_class
from firmware_sim.ecu.law_loop import LAW_CONTROLLERS, LawLoop
from firmware_sim.ecu.spec_loop import FLAG_FAULT, MAX_MOTOR_SPEED, MAX_WHEEL_SPEED, SpecLoop
from firmware_sim.evaluation.feedforward_front import fitted_law_loop, nearest_grid_point

from conftest import run_cli
from test_loop_properties import _rule_fault  # the input-validation rule, written out

MASS, GEAR = 1800.0, 8.658


@pytest.fixture(scope="module")
def loops(default_dataset):
    """The law fitted at the nominal grid point, per controller (the eMPC's fit serves empc_lash too)."""
    ds = default_dataset
    out = {c: fitted_law_loop(ds.config, ds, c, MASS, GEAR) for c in ("ff", "lqr", "empc")}
    out["empc_lash"] = LawLoop(ds.tables("empc_lash"), "empc_lash", *out["empc"].point_laws())
    return out


def _laws(loop):
    """The classes' laws of a LawLoop (its one grid point)."""
    return loop.point_laws()[0]


@pytest.mark.parametrize("d0, d1", [(10.0, 80.0), (80.0, -20.0), (-20.0, 200.0), (0.0, 5.0), (150.0, 140.0),
                                    (10.0, 250.0), (0.0, -250.0), (-50.0, 0.0), (-20.0, -0.0), (-30.0, -120.0)])
def test_a_step_gives_the_laws_own_profile(default_dataset, loops, d0, d1):
    """On a request step the loop's d_ff is calib.feedforward_law.law_profile of the step's class
    (the rate limiter at the class's slope, then the FIR filter) to rounding."""
    loop = loops["ff"]
    sc = default_dataset.scalars
    n = 300
    state = loop.init(1, d0, MASS, GEAR)
    got = []
    for _ in range(n):
        out, state = loop.step(state, [0.0], [0.0], [d1], [MASS], [GEAR])
        got.append(out.d_ff[0])
    if (d0 >= 0) != (d1 >= 0):
        # a reversal (through the gap; 0 is on the positive side): the rate limiter itself, not a class's law
        want = np.clip(rate_limited(d0, d1, sc.K_ff, sc.d_min, sc.ts, n), sc.torque_min, sc.torque_max)
    else:
        cls = step_class(d0, d1, sc.K_ff, sc.d_min, loop.point_laws()[1])
        law = _laws(loop)[cls]
        want = np.clip(law_profile(law, d0, d1, sc.K_ff, sc.d_min, sc.ts, n), sc.torque_min, sc.torque_max)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(abs(d0), abs(d1), 1.0))
    assert np.all((np.array(got) >= sc.torque_min) & (np.array(got) <= sc.torque_max))
    assert got[-1] == pytest.approx(d1, abs=1e-9)  # the taps sum to 1: the law ends at the request
    # and it is not the rate limiter (the taps shape the ramp)
    rl = SpecLoop(default_dataset.tables("ff"), "ff")
    s = rl.init(1, d0, MASS, GEAR)
    plain = []
    for _ in range(n):
        o, s = rl.step(s, [0.0], [0.0], [d1], [MASS], [GEAR])
        plain.append(o.d_ff[0])
    gap = np.abs(np.array(got) - np.array(plain)).max()
    if (d0 >= 0) != (d1 >= 0):
        assert gap <= 1e-12 * max(abs(d0), abs(d1))  # a reversal: the spec's own rate limiter, to rounding
    else:
        assert gap > 1e-3 * abs(d1 - d0)


EDGES = [0.0, -0.0, 5e-324, -5e-324, 1e-40, 1e-20, 1e30, -1e30, 1e308, -1e308, math.nan, math.inf, -math.inf]


def _value(lo, hi, limits):
    near = [v for x in limits for v in (x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf))]
    return st.one_of(st.floats(lo, hi), st.floats(lo, hi), st.sampled_from(EDGES + near),
                     st.floats(allow_nan=True, allow_infinity=True))


def _rows(sc):
    return st.lists(st.tuples(_value(-3500.0, 3500.0, [MAX_MOTOR_SPEED, -MAX_MOTOR_SPEED]),
                              _value(-600.0, 600.0, [MAX_WHEEL_SPEED, -MAX_WHEEL_SPEED]),
                              _value(-300.0, 300.0, [sc.torque_min, sc.torque_max]),
                              _value(1000.0, 5000.0, [sc.mass_min, sc.mass_max]),
                              _value(4.0, 19.0, [sc.gear_min, sc.gear_max])), min_size=1, max_size=30)


#: Samples of clean, constant inputs after the fuzzed rows: the slowest class ramp of a 500 N m
#: step to a request of at least 50 N m (slope factor >= 0.7) plus the filter's length fits in it.
HOLD = 220


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_invariants_and_recovery_over_the_input_space(default_dataset, loops, data):
    """Any inputs (NaN, Inf, denormals, huge, just inside and outside every band) under every controller:
    torque and d_ff finite and within the motor limits, the same samples flagged as faults as the plain
    spec loop flags; then clean constant inputs: d_ff reaches the request and stays there."""
    sc = default_dataset.scalars
    ctl = data.draw(st.sampled_from(LAW_CONTROLLERS), "controller")
    rows = data.draw(_rows(sc), "rows")
    init = data.draw(st.tuples(_value(-300.0, 300.0, [sc.torque_min, sc.torque_max]),
                               st.floats(1650.0, 3150.0), st.floats(6.5, 12.0)), "init")
    hold = data.draw(st.one_of(st.floats(50.0, 200.0), st.floats(-200.0, -50.0)), "hold request")
    loop, plain = loops[ctl], SpecLoop(default_dataset.tables(ctl), ctl)
    speed = 20.0 / 0.33  # rad/s at the wheel, 20 m/s: the clean rows' speeds
    clean = (GEAR * speed, speed, hold, MASS, GEAR)
    states = [loop.init(1, *init), plain.init(1, *init)]
    torque, d_ff, faults = [], [], [[], []]
    for row in list(rows) + [clean] * HOLD:
        for j, lp in enumerate((loop, plain)):
            out, states[j] = lp.step(states[j], *([v] for v in row))
            faults[j].append(bool(out.flags[0] & FLAG_FAULT))
            if j == 0:
                torque.append(out.torque[0])
                d_ff.append(out.d_ff[0])
    torque, d_ff = np.array(torque), np.array(d_ff)
    assert np.all(np.isfinite(torque)) and np.all(np.isfinite(d_ff))
    assert np.all((torque >= sc.torque_min) & (torque <= sc.torque_max))
    assert np.all((d_ff >= sc.torque_min) & (d_ff <= sc.torque_max))
    assert faults[0] == faults[1] == [_rule_fault(r, sc, "double") for r in list(rows) + [clean] * HOLD]
    assert np.abs(d_ff[-20:] - hold).max() <= 1e-9 * abs(hold)


def _run_law(loop, d0, rows):
    """d_ff per sample of ``loop`` from a settled ``d0`` through ``rows`` of (omega_m, omega_w, request, mass, gear)
    arrays (one value per vehicle)."""
    state = loop.init(len(np.atleast_1d(d0)), d0, MASS, GEAR)
    out = []
    for row in rows:
        o, state = loop.step(state, *row)
        out.append(o.d_ff.copy())
    return np.array(out)


def test_a_batch_is_its_vehicles_run_alone(loops):
    """Three vehicles with different steps in one batch: each d_ff is its run alone, bit for bit."""
    loop = loops["empc"]
    speed = 20.0 / 0.33
    d0, d1 = np.array([10.0, 80.0, -20.0]), np.array([80.0, -20.0, 200.0])
    row = lambda r: (np.full(r.size, GEAR * speed), np.full(r.size, speed), r, np.full(r.size, MASS),  # noqa: E731
                     np.full(r.size, GEAR))
    batch = _run_law(loop, d0, [row(d1)] * 120)
    for v in range(3):
        alone = _run_law(loop, d0[v:v + 1], [row(d1[v:v + 1])] * 120)
        np.testing.assert_array_equal(batch[:, v], alone[:, 0])


@pytest.mark.parametrize("field, bad", [(0, math.nan), (0, 5000.0), (1, -math.inf), (3, 1.0), (4, 0.0), (2, math.nan)])
def test_faults_on_any_input(default_dataset, loops, field, bad):
    """A faulty speed, mass or gear ratio leaves the request valid: the law goes on as without the fault
    (the rate limiter does). A non-finite request holds d_ff; the law then restarts there: afterwards
    d_ff is law_profile of the step from the held value (the oracle of test_a_step_gives_the_laws_own_profile)."""
    loop = loops["ff"]
    sc = default_dataset.scalars
    speed = 20.0 / 0.33
    clean_row = [np.array([GEAR * speed]), np.array([speed]), np.array([200.0]), np.array([MASS]), np.array([GEAR])]
    k0, length, n = 30, 4, 200  # a burst shorter than the filter: the law must restart, not settle
    rows = []
    for k in range(n):
        row = list(clean_row)
        if k0 <= k < k0 + length:
            row[field] = np.array([bad])
        rows.append(row)
    got = _run_law(loop, 10.0, rows)[:, 0]
    clean = _run_law(loop, 10.0, [clean_row] * n)[:, 0]
    if field != 2:
        np.testing.assert_array_equal(got, clean)
        return
    held = got[k0 - 1]
    assert np.all(got[k0:k0 + length] == held)
    cls = step_class(held, 200.0, sc.K_ff, sc.d_min, loop.point_laws()[1])
    want = law_profile(_laws(loop)[cls], held, 200.0, sc.K_ff, sc.d_min, sc.ts, n - k0 - length)
    np.testing.assert_allclose(got[k0 + length:], np.clip(want, sc.torque_min, sc.torque_max), rtol=0, atol=1e-10)


def test_a_fault_holds_and_a_hand_over_restarts_the_law_where_the_loop_is(default_dataset, loops):
    """A non-finite request holds d_ff (the rate limiter's rule) and the law goes on from there; through
    the tip-in to 200 N m with the plant, every sample either ends where the law put d_ff or restarts the
    law at the loop's d_ff (empc_lash's hand-over), and the hand-over does happen."""
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.vehicle.scenario import load_scenario

    loop = loops["empc"]
    state = loop.init(1, 20.0, MASS, GEAR)
    speed = 20.0 / 0.33
    prev = None
    for k in range(40):
        req = math.nan if 10 <= k < 15 else 120.0
        out, state = loop.step(state, [GEAR * speed], [speed], [req], [MASS], [GEAR])
        if 10 <= k < 15:
            assert out.flags[0] & FLAG_FAULT and out.d_ff[0] == prev
        prev = out.d_ff[0]
    assert prev > 20.0  # moving again after the burst

    class Watched(LawLoop):
        restarts = 0

        def step(self, state, *inputs):
            out, new = super().step(state, *inputs)
            at_law = new.d_ff[0] == self._out[0]
            restarted = self._r[0] == new.d_ff[0] and np.all(self._hist[0] == new.d_ff[0])
            assert at_law or restarted
            Watched.restarts += int(not at_law)
            return out, new

    lash = loops["empc_lash"]
    config = default_dataset.config
    scenario = load_scenario("tip_in_200")
    simulate(scenario, Watched(lash.tables, "empc_lash", *lash.point_laws()), scenario_plant(config, scenario))
    assert Watched.restarts >= 1


def test_nearest_grid_point(default_dataset):
    m, g = nearest_grid_point(default_dataset, 1870.0, 8.1)
    assert m == 1800.0 and g == min(default_dataset.gear_axis, key=lambda x: abs(x - 8.1))
    m, g = nearest_grid_point(default_dataset, 1e9, -1.0)
    assert m == default_dataset.mass_axis[-1] and g == default_dataset.gear_axis[0]


def test_simulate_feedforward_both(capsys, tmp_path):
    """--feedforward both: each controller with the rate limiter (its metrics as without the flag) and with
    the law (<controller>_optimal); in contact without the eMPC the law has less jerk (0.71 x measured)."""
    code, out, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "--controller", "ff", "--feedforward",
                             "both", "--no-plots", "-o", tmp_path / "both")
    assert code == 0, err
    m = json.loads((tmp_path / "both" / "metrics.json").read_text())
    assert set(m) == {"ff", "ff_optimal"}
    assert (tmp_path / "both" / "ff_optimal.csv").exists()
    assert "feedforward: the rate limiter and the optimal feedforward's compact law" in out
    assert "1800 kg, gear 8.658" in out
    code, _, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "--controller", "ff", "--no-plots",
                           "-o", tmp_path / "plain")
    assert code == 0, err
    assert json.loads((tmp_path / "plain" / "metrics.json").read_text())["ff"] == m["ff"]
    assert not (tmp_path / "plain" / "feedforward.json").exists()  # the rate limiter alone fits nothing
    # the law it ran, as fitted at that grid point (the same fit again: deterministic)
    fitted = json.loads((tmp_path / "both" / "feedforward.json").read_text())["runs"]
    assert set(fitted) == {"ff_optimal"}
    law = fitted["ff_optimal"]
    assert law["grid_point"] == {"mass": 1800.0, "gear_ratio": 8.658}
    assert [c["ramp_periods"] for c in law["classes"]] == [[0.0, 0.5], [0.5, 1.0], [1.0, None]]
    from firmware_sim.evaluation.feedforward_front import fitted_law_loop
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep

    config = load_config(None)
    again = fitted_law_loop(config, map_dataset(sweep(config)), "ff", 1800.0, 8.658)
    assert law == json.loads(json.dumps(again.summary))
    for c in law["classes"]:
        assert sum(c["taps"]) == pytest.approx(1.0) and c["training_steps"] > 0 and c["held_out_steps"] > 0
    a, b = m["ff"]["tip_in_80"], m["ff_optimal"]["tip_in_80"]
    assert b["jerk_rms"] <= 0.8 * a["jerk_rms"] and b["shaft_time_to_demand"] <= a["shaft_time_to_demand"] + 1e-9
    # optimal alone: the law's run only
    code, _, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "--controller", "ff", "--feedforward",
                           "optimal", "--no-plots", "-o", tmp_path / "opt")
    assert code == 0, err
    assert json.loads((tmp_path / "opt" / "metrics.json").read_text()) == {"ff_optimal": m["ff_optimal"]}
    # a later rate-limiter run in the same folder removes the law it no longer ran
    code, _, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "--controller", "ff", "--no-plots",
                           "-o", tmp_path / "opt")
    assert code == 0, err
    assert not (tmp_path / "opt" / "feedforward.json").exists() and (tmp_path / "opt" / "ff.csv").exists()


@pytest.mark.parametrize("args, msg", [
    (["--engine", "c", "--feedforward", "optimal"], "--feedforward optimal --engine c: the C loop runs the law of "
                                                    "a map whose feedforward.kind is optimal"),
    (["--engine", "arm", "--feedforward", "both"], "--feedforward both --engine arm: the C loop runs the law of a "
                                                   "map whose feedforward.kind is optimal"),
    (["--controller", "none", "--feedforward", "both"], "--feedforward both: controller none has no feedforward"),
    (["--controller", "impc", "--feedforward", "optimal"], "controller impc has no feedforward"),
])
def test_simulate_feedforward_refusals(capsys, tmp_path, args, msg):
    code, _, err = run_cli(capsys, "simulate", *args, "-o", tmp_path / "out")
    assert code == 2 and msg in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
