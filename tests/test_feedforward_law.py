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
from calib.feedforward_law import (BAND_SHARE, CLASS_BOUNDS, STEP_RESPONSE, STEP_SHARES, START_SPEED, TAPS,
                                   ContactModel, class_steps, fir, fit_law, law_profile, model_jerk, ramp_periods,
                                   rate_limited, shuffle_period, step_case, step_optimum)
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


@pytest.fixture(scope="module")
def laws(setup):
    config, tables, models, limits = setup
    sc = tables.scalars
    return {ctrl: fit_law(models[ctrl], sc.K_ff, sc.d_min, limits, optimum=False) for ctrl in ("ff", "empc")}


@pytest.mark.parametrize("ctrl", ["ff", "empc"])
def test_the_fitted_law_is_no_worse_than_the_rate_limiter_and_no_slower(setup, laws, ctrl):
    """In every class the rate limiter itself (slope 1, taps 1, 0, ...) is a
    feasible law, so the kept law's summed normalised jerk energy on the
    training steps is at most their number; the taps sum to 1; every
    training step is in the band at its rate limiter's shaft time to demand
    on the model, within the motor limits; the filter's step response (the
    taps' partial sums) is within STEP_RESPONSE, so a request step the rate
    limiter passes unlimited is multiplied by at most its upper bound (fed
    through the filter here: a 5 N m step). On the exact plant the first
    training step of each class has less jerk than the rate limiter and
    reaches the shaft demand no more than one sub-step later."""
    config, tables, models, limits = setup
    model, sc = models[ctrl], tables.scalars
    splits = class_steps(limits[1], sc.K_ff, sc.d_min, shuffle_period(model.p))
    assert len(laws[ctrl]) == len(CLASS_BOUNDS) + 1
    for law, (train, held) in zip(laws[ctrl], splits):
        assert law.taps.sum() == pytest.approx(1.0, abs=1e-9)
        partial = np.cumsum(law.taps)
        assert partial.min() >= STEP_RESPONSE[0] - 1e-9 and partial.max() <= STEP_RESPONSE[1] + 1e-9
        small = fir(law.taps, np.full(30, 5.0), 0.0)
        assert small.max() <= 5.0 * STEP_RESPONSE[1] + 1e-9 and small.min() >= 5.0 * STEP_RESPONSE[0] - 1e-9
        assert sum(r * r for r in law.train) <= len(train) + 1e-9
        assert np.abs(law.taps[1:]).max() > 0.01 or law.slope != 1.0  # not the rate limiter again
        for d0, d1 in train:
            c = step_case(model, d0, d1, sc.K_ff, sc.d_min)
            prof = law_profile(law, d0, d1, sc.K_ff, sc.d_min, model.ts, c.rl.size)
            acc, err, torque = model.simulate((prof - d0)[:, None])
            a_dem = model.p.demand_coefficients()[0]
            assert abs(err[c.entry, 0] - a_dem * (d1 - d0)) <= BAND_SHARE * c.band + 1e-6
            assert np.all(d0 + torque[:, 0] <= limits[1] + 1e-6) and np.all(d0 + torque[:, 0] >= limits[0] - 1e-6)
        d0, d1 = train[0]
        ref, _ = _exact(config, tables, ctrl, d0, d1)
        prof = law_profile(law, d0, d1, sc.K_ff, sc.d_min, model.ts, int(round(3.0 / model.ts)))
        m, _ = _exact(config, tables, ctrl, d0, d1, prof)
        assert m["jerk_rms"] < ref["jerk_rms"]
        assert m["shaft_time_to_demand"] <= ref["shaft_time_to_demand"] + config.controller.ts / 4 + 1e-12


def test_the_law_generalises_and_the_per_step_optimum_is_its_floor(setup, laws):
    """Feedforward alone, every class: each held-out step has less jerk with
    the law than with the rate limiter on the model; on a held-out step
    where the law's profile is feasible for the per-step problem (in the
    band at t_d, at d1 within the horizon), the optimum has no more jerk,
    and both are no later than the rate limiter on the exact plant."""
    config, tables, models, limits = setup
    model, sc = models["ff"], tables.scalars
    splits = class_steps(limits[1], sc.K_ff, sc.d_min, shuffle_period(model.p))
    a_dem = model.p.demand_coefficients()[0]
    for law, (train, held) in zip(laws["ff"], splits):
        feasible = None
        for d0, d1 in held:
            c = step_case(model, d0, d1, sc.K_ff, sc.d_min)
            prof = law_profile(law, d0, d1, sc.K_ff, sc.d_min, model.ts, c.rl.size)
            assert model_jerk(model, c, prof) < 1.0, (d0, d1)
            _, err, _ = model.simulate((prof - d0)[:, None])
            at_d1 = np.abs(prof[int(round(1.5 / model.ts)) - 10:] - d1).max() < 1e-9
            if feasible is None and at_d1 and abs(err[c.entry, 0] - a_dem * (d1 - d0)) <= BAND_SHARE * c.band:
                feasible = (c, prof)
        assert feasible is not None
        c, prof = feasible
        opt, ok = step_optimum(model, c, limits)
        assert ok and model_jerk(model, c, opt) <= model_jerk(model, c, prof) + 1e-9
        ref, _ = _exact(config, tables, "ff", c.d0, c.d1)
        for p in (prof, opt):
            m, _ = _exact(config, tables, "ff", c.d0, c.d1, p)
            assert m["shaft_time_to_demand"] <= ref["shaft_time_to_demand"] + config.controller.ts / 4 + 1e-12


@pytest.mark.parametrize("ctrl", ["ff", "empc"])
def test_the_convolution_is_the_step_by_step_model(setup, ctrl):
    """``simulate`` (the pulse response convolved) against ``simulate_direct``
    (the model stepped sample by sample) on random profiles: within 1e-12
    of the largest value."""
    _, _, models, _ = setup
    V = np.random.default_rng(3).normal(size=(300, 4)) * 50.0
    for a, b in zip(models[ctrl].simulate_direct(V), models[ctrl].simulate(V)):
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()


def test_the_classes_split_every_step(setup, default_config):
    """Every ordered pair of STEP_SHARES is in exactly one class, by its ramp
    in shuffle periods against CLASS_BOUNDS, half of each class to training
    (alternately); the shuffle period is the design's (its eigenvalues) at
    the nominal point and at a grid corner."""
    config, tables, models, limits = setup
    sc = tables.scalars
    for mass, gear in ((MASS, GEAR), (float(tables.mass_axis[-1]), float(tables.gear_axis[0]))):
        p = Drivetrain.from_config(config, mass, gear)
        hz = design_point(config, mass=mass, gear_ratio=gear).shuffle_hz
        assert 1.0 / shuffle_period(p) == pytest.approx(float(hz), rel=1e-9)
    period = shuffle_period(models["ff"].p)
    splits = class_steps(limits[1], sc.K_ff, sc.d_min, period)
    seen = []
    for k, (train, held) in enumerate(splits):
        assert 0 <= len(train) - len(held) <= 1 and train
        lo, hi = ([0.0] + list(CLASS_BOUNDS))[k], (list(CLASS_BOUNDS) + [np.inf])[k]
        for d0, d1 in train + held:
            assert lo <= ramp_periods(d0, d1, sc.K_ff, sc.d_min, period) < hi
        seen += train + held
    n = len(STEP_SHARES)
    assert len(seen) == len(set(seen)) == n * (n - 1)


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


def test_a_tap_bound_bounds_the_noise_gain_and_one_keeps_the_rate_limiter_feasible(setup, laws):
    """``tap_bound``: every tap within it (so the filter's RMS gain on white noise, its 2-norm, is at most
    ``bound sqrt(TAPS)``); the unbounded law's taps exceed 1, so the bound binds and its training jerk is
    no less than the unbounded law's (the same QP with fewer feasible taps); a bound below 1/12 is
    infeasible, one that is not a positive number refused. Measured trade: bench/ff_law_noise.py."""
    config, tables, models, limits = setup
    sc = tables.scalars
    assert max(np.abs(law.taps).max() for law in laws["ff"]) > 1.0
    for bound in (1.0, 0.5):
        bounded = fit_law(models["ff"], sc.K_ff, sc.d_min, limits, optimum=False, tap_bound=bound)
        for law, free in zip(bounded, laws["ff"]):
            assert np.abs(law.taps).max() <= bound + 1e-9
            assert law.taps.sum() == pytest.approx(1.0, abs=1e-9)
            # a binding bound costs training jerk: never less than the unbounded law's
            assert sum(r * r for r in law.train) >= sum(r * r for r in free.train) - 1e-9
    # taps summing to 1 cannot all be below 1/12; a bound that is no number is refused
    with pytest.raises(ValueError, match="no slope factor"):
        fit_law(models["ff"], sc.K_ff, sc.d_min, limits, optimum=False, tap_bound=0.05)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="tap_bound must be a positive number"):
            fit_law(models["ff"], sc.K_ff, sc.d_min, limits, optimum=False, tap_bound=bad)
