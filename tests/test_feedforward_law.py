"""The compact feedforward law and its fit (calib/feedforward_law.py, issue 27 item 2).

Oracles: the spec loop on the exact hybrid plant (the linear contact model
must predict its jerk and shaft time to demand, with and without the
eMPC); the problem's own structure (the rate limiter is a feasible law, so
the fitted law cannot be worse on the model; a law's profile is a feasible
profile, so the per-step optimum cannot be worse than the law).
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.design import design_point
from calib.feedforward_law import (BAND_SHARE, HELD_OUT_STEPS, START_SPEED, TAPS, TRAIN_STEPS, ContactModel, fir,
                                   fit_taps, model_jerk, rate_limited, step_case, step_optimum)
from calib.feedforward_ocp import Drivetrain
from firmware_sim.closed_loop.simulate import simulate
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.evaluation.feedforward_front import LEAD, ProfileLoop, _point, ecu_law, plant_for
from firmware_sim.evaluation.map_checks import designed_map
from firmware_sim.vehicle.plant import HybridPlant
from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent

MASS, GEAR = 1800.0, 8.658


@pytest.fixture(scope="module")
def setup(default_config):
    config = default_config
    tables = designed_map(config)[1].tables("empc")
    p = Drivetrain.from_config(config, MASS, GEAR)
    limits = (config.motor.torque_min, config.motor.torque_max)
    models = {ctrl: ContactModel(p, config.controller.ts, START_SPEED / p.r_w,
                                 None if ctrl == "ff" else ecu_law(tables, MASS, GEAR)) for ctrl in ("ff", "empc")}
    return config, tables, models, limits


def _step(d0, d1):
    return Scenario(name="step", duration=LEAD + 3.0, initial_speed=START_SPEED, initial_request=float(d0),
                    mass=MASS, gear_ratio=GEAR, events=[ScenarioEvent(name="step", time=LEAD, request=float(d1), ramp=0.0)])


def _exact(config, tables, ctrl, d0, d1, profile=None):
    ts = config.controller.ts
    part = _step(d0, d1)
    plant = HybridPlant(plant_for(config, MASS, GEAR), ts)
    loop = SpecLoop(tables, ctrl) if profile is None else ProfileLoop(tables, ctrl, int(round(LEAD / ts)), profile)
    run = simulate(part, loop, plant)
    return _point(run, part, float(design_point(config).shuffle_hz)), run


@pytest.mark.parametrize("ctrl", ["ff", "empc"])
def test_the_contact_model_predicts_the_exact_plant(setup, ctrl):
    """The rate limiter's step 40 -> 160 N m: the model's shaft time to
    demand within one sub-step of the exact plant's, its rate-limiter
    profile the loop's own d_ff to 1e-9 N m, and a law's jerk RMS ratio
    within 2 % of the exact plant's (the road load is linearised)."""
    config, tables, models, limits = setup
    model, sc = models[ctrl], tables.scalars
    case = step_case(model, 40.0, 160.0, sc.K_ff, sc.d_min)
    ref, run = _exact(config, tables, ctrl, 40.0, 160.0)
    ts = config.controller.ts
    k0 = int(round(LEAD / ts))
    sub = HybridPlant(plant_for(config, MASS, GEAR), ts).substeps  # the log's rows per sample
    loop_dff = run.signals["d_ff"][k0 * sub::sub, 0][:20]
    np.testing.assert_allclose(case.rl[:20], loop_dff, atol=1e-9)
    assert abs(case.t_d - ref["shaft_time_to_demand"]) <= ts / 4 + 1e-12
    taps = np.zeros(TAPS)
    taps[:3] = [2.0, -1.5, 0.5]  # a lead filter: not the rate limiter, same steady state
    law = case.d0 + fir(taps, case.rl - case.d0, 0.0)
    exact, _ = _exact(config, tables, ctrl, 40.0, 160.0, law)
    assert np.sqrt(model_jerk(model, case, law)) == pytest.approx(exact["jerk_rms"] / ref["jerk_rms"], rel=0.02)


@pytest.mark.parametrize("ctrl", ["ff", "empc"])
def test_the_fitted_law_is_no_worse_than_the_rate_limiter_and_no_slower(setup, ctrl):
    """The rate limiter itself (taps 1, 0, ...) is a feasible law, so the
    fit's summed normalised jerk energy is at most the number of steps; the
    taps sum to 1; every training step is in the band at its rate limiter's
    shaft time to demand on the model; the motor limits hold. On the exact
    plant, the training steps' jerk RMS is below the rate limiter's and no
    step reaches the shaft demand more than one sub-step later."""
    config, tables, models, limits = setup
    model, sc, tmax = models[ctrl], tables.scalars, config.motor.torque_max
    cases = [step_case(model, a * tmax, b * tmax, sc.K_ff, sc.d_min) for a, b in TRAIN_STEPS]
    taps, ok = fit_taps(model, cases, limits)
    assert ok
    assert taps.sum() == pytest.approx(1.0, abs=1e-9)
    assert np.abs(taps[1:]).max() > 0.01  # not the rate limiter again
    energies = []
    for c in cases:
        law = c.d0 + fir(taps, c.rl - c.d0, 0.0)
        energies.append(model_jerk(model, c, law))
        acc, err, torque = model.simulate((law - c.d0)[:, None])
        a_dem = model._plant()[4]
        assert abs(err[c.entry, 0] - a_dem * (c.d1 - c.d0)) <= BAND_SHARE * c.band + 1e-6
        assert np.all(c.d0 + torque[:, 0] <= limits[1] + 1e-6) and np.all(c.d0 + torque[:, 0] >= limits[0] - 1e-6)
    assert sum(energies) <= len(cases) + 1e-9
    for c in cases[:2]:
        ref, _ = _exact(config, tables, ctrl, c.d0, c.d1)
        law, _ = _exact(config, tables, ctrl, c.d0, c.d1, c.d0 + fir(taps, c.rl - c.d0, 0.0))
        assert law["jerk_rms"] < ref["jerk_rms"]
        assert law["shaft_time_to_demand"] <= ref["shaft_time_to_demand"] + config.controller.ts / 4 + 1e-12


def test_the_per_step_optimum_is_a_floor_for_the_law(setup):
    """A held-out step (feedforward alone): the law's profile reaches d1
    within the optimum's horizon, so it is feasible for the per-step
    problem, whose optimum therefore has no more jerk; both are in the
    band at the rate limiter's time on the exact plant."""
    config, tables, models, limits = setup
    model, sc, tmax = models["ff"], tables.scalars, config.motor.torque_max
    taps, ok = fit_taps(model, [step_case(model, a * tmax, b * tmax, sc.K_ff, sc.d_min) for a, b in TRAIN_STEPS],
                        limits)
    a, b = HELD_OUT_STEPS[0]
    c = step_case(model, a * tmax, b * tmax, sc.K_ff, sc.d_min)
    law = c.d0 + fir(taps, c.rl - c.d0, 0.0)
    opt, ok2 = step_optimum(model, c, limits)
    assert ok and ok2
    assert model_jerk(model, c, opt) <= model_jerk(model, c, law) + 1e-9
    ref, _ = _exact(config, tables, "ff", c.d0, c.d1)
    for prof in (law, opt):
        m, _ = _exact(config, tables, "ff", c.d0, c.d1, prof)
        assert m["shaft_time_to_demand"] <= ref["shaft_time_to_demand"] + config.controller.ts / 4 + 1e-12


def test_rate_limited_and_fir_are_the_definitions():
    """The ramp: slope K_ff sqrt(max(|d1|, d_min)) per second, ending at d1;
    the FIR with taps (1, 0, ...) is the identity, a delay tap shifts by one sample."""
    rl = rate_limited(10.0, 120.0, 60.0, 60.0, 0.01, 30)
    np.testing.assert_allclose(np.diff(rl[:10]), 60.0 * np.sqrt(120.0) * 0.01)
    assert rl[-1] == 120.0 and rl.max() == 120.0
    assert rate_limited(100.0, 20.0, 60.0, 60.0, 0.01, 50)[0] == pytest.approx(100.0 - 60.0 * np.sqrt(60.0) * 0.01)
    x = np.arange(5.0)
    np.testing.assert_array_equal(fir(np.array([1.0, 0.0]), x, -1.0), x)
    np.testing.assert_array_equal(fir(np.array([0.0, 1.0]), x, -1.0), [-1.0, 0.0, 1.0, 2.0, 3.0])
