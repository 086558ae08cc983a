"""Stacked closed-loop runs: several loops, scenarios and sensor settings in
one batch give each vehicle exactly the result of a run of its own; the
release gate's side process gives the verdict of the inline run."""

import os

import numpy as np
import pytest

from calib.design import design_point
from calib.sensor_config import sensors_preset
from calib.sweep import map_dataset, sweep
from firmware_sim.closed_loop.simulate import simulate_metrics
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.ecu.stacked_loop import StackedLoop
from firmware_sim.evaluation import side_process
from firmware_sim.evaluation.sim_checks import reversal_scenarios, simulation_checks
from firmware_sim.vehicle.plant import HybridPlant, PlantParams
from firmware_sim.vehicle.scenario import load_scenario


#: A forked child needs the fork start method (Linux; CI runs there).
NEEDS_FORK = pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(),
                                reason="no fork start method on this platform")


@pytest.fixture(scope="module")
def setup(default_config):
    return default_config, map_dataset(sweep(default_config)), float(design_point(default_config).shuffle_hz)


def _params(cfg, masses, ks):
    return PlantParams.from_config(cfg, mass=masses, k=ks)


def test_a_stacked_batch_is_each_run_on_its_own(setup):
    """Two reversals x two controllers x ideal / realistic sensors, three
    vehicles each, in one batch: every vehicle's metrics equal (==, every
    key) those of a run of its scenario, loop and sensors alone."""
    cfg, ds, hz = setup
    parts = reversal_scenarios(load_scenario("thesis"))
    assert len(parts) == 2
    masses, ks = np.array([1700.0, 2400.0, 3100.0]), np.array([9000.0, 10556.0, 12500.0])
    n = masses.size
    ideal, real = sensors_preset("ideal"), sensors_preset("realistic", 3)
    layout = [(ctl, part, spec) for ctl in ("empc", "empc_lash") for part in parts for spec in (ideal, real)]
    tiled = _params(cfg, np.tile(masses, len(layout)), np.tile(ks, len(layout)))
    block = n * len(parts) * 2
    loop = StackedLoop([(SpecLoop(ds.tables("empc"), "empc"), block),
                        (SpecLoop(ds.tables("empc_lash"), "empc_lash"), block)])
    stacked = simulate_metrics([(part, n) for _, part, _ in layout], loop, HybridPlant(tiled, cfg.controller.ts), hz,
                               ecu_mass=1800.0, sensors=[(spec, n) for _, _, spec in layout])
    assert len(stacked) == n * len(layout)
    for j, (ctl, part, spec) in enumerate(layout):
        alone = simulate_metrics(part, SpecLoop(ds.tables(ctl), ctl), HybridPlant(_params(cfg, masses, ks),
                                 cfg.controller.ts), hz, ecu_mass=1800.0, sensors=spec)
        assert stacked[j * n:(j + 1) * n] == alone, (ctl, part.name, spec.preset)


def test_stacked_loop_outputs_are_its_parts(setup):
    """StackedLoop steps each part on its slice and joins the outputs in order."""
    cfg, ds, _ = setup
    a, b = SpecLoop(ds.tables("empc"), "empc"), SpecLoop(ds.tables("lqr"), "lqr")
    loop = StackedLoop([(a, 2), (b, 3)])
    assert loop.controller == "empc+lqr" and loop.n == 5
    args = (np.linspace(200, 400, 5), np.linspace(20, 40, 5), np.linspace(-50, 150, 5), np.full(5, 1900.0),
            np.full(5, 8.6))
    out, _ = loop.step(loop.init(5, args[2], args[3], args[4]), *args)
    out_a, _ = a.step(a.init(2, args[2][:2], 1900.0, 8.6), *(x[:2] for x in args))
    out_b, _ = b.step(b.init(3, args[2][2:], 1900.0, 8.6), *(x[2:] for x in args))
    np.testing.assert_array_equal(out.torque, np.concatenate([out_a.torque, out_b.torque]))
    np.testing.assert_array_equal(out.xh, np.concatenate([out_a.xh, out_b.xh]))
    with pytest.raises(ValueError, match="n: the stacked loops run 5"):
        loop.init(4, 0.0, 1900.0, 8.6)
    with pytest.raises(ValueError, match="at least one"):
        StackedLoop([(a, 0)])


def test_segments_must_fit_the_batch(setup):
    cfg, ds, hz = setup
    plant = HybridPlant(_params(cfg, np.full(3, 1800.0), np.full(3, 10556.0)), cfg.controller.ts)
    loop = SpecLoop(ds.tables("empc"), "empc")
    tip_out, tip_in = load_scenario("tip_out"), load_scenario("tip_in_80")
    with pytest.raises(ValueError, match="segments hold 2 vehicles, the plant 3"):
        simulate_metrics([(tip_out, 2)], loop, plant, hz)
    if tip_out.duration != tip_in.duration:
        with pytest.raises(ValueError, match="one duration"):
            simulate_metrics([(tip_out, 1), (tip_in, 2)], loop, plant, hz)
    part = reversal_scenarios(load_scenario("thesis"))[0]
    with pytest.raises(ValueError, match="one duration"):
        simulate_metrics([(part, 1), (part.model_copy(update={"duration": part.duration + 1.0}), 2)], loop, plant, hz)


@NEEDS_FORK
def test_the_side_process_gives_the_inline_verdict(setup):
    """The gate's simulation checks with the robust lash check in a forked
    child and inline: the same checks, values and summary."""
    cfg, ds, _ = setup
    sc = load_scenario("thesis")
    forked = simulation_checks(cfg, ds, sc, 4, parallel=True)
    inline = simulation_checks(cfg, ds, sc, 4, parallel=False)
    assert [c.as_dict() for c in forked.checks] == [c.as_dict() for c in inline.checks]
    assert forked.summary == inline.summary


def _fails():
    raise ValueError("lash: the map has no lash tables")


def _dies():
    os._exit(3)


def _unpicklable():
    return lambda: None  # a lambda does not pickle


@NEEDS_FORK
def test_the_side_process_hands_back_errors():
    with pytest.raises(ValueError, match="no lash tables"):
        side_process.start(_fails, parallel=True)()
    with pytest.raises(RuntimeError, match="ended without a result \\(exit code 3\\)"):
        side_process.start(_dies, parallel=True)()
    with pytest.raises(RuntimeError, match="result could not be sent back"):
        side_process.start(_unpicklable, parallel=True)()
    assert side_process.start(sum, [1, 2], parallel=True)() == 3
    assert side_process.start(sum, [1, 2], parallel=False)() == 3


def _can_fork_here(_):
    return side_process.can_fork()


@NEEDS_FORK
def test_a_daemonic_process_runs_the_gate_inline():
    """A worker of a process pool is daemonic and may not fork: the gate runs inline there."""
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(1) as pool:
        assert pool.map(_can_fork_here, [0]) == [False]


def test_one_vehicle_segments_are_one_vehicle_runs(setup):
    """A segment of one vehicle, as the goals of empc_lash stack them: the
    metrics of a one-vehicle run of its own (one plant formula for any batch size)."""
    cfg, ds, hz = setup
    sc = load_scenario("lash_creep")
    one = PlantParams.from_config(cfg, mass=sc.mass, gear_ratio=sc.gear_ratio)
    tiled = one.tiled(4)
    real = sensors_preset("realistic", 1)
    loop = StackedLoop([(SpecLoop(ds.tables("empc"), "empc"), 2), (SpecLoop(ds.tables("empc_lash"), "empc_lash"), 2)])
    stacked = simulate_metrics(sc, loop, HybridPlant(tiled, cfg.controller.ts), hz,
                               sensors=[(None, 1), (real, 1), (None, 1), (real, 1)])
    for j, (ctl, spec) in enumerate([("empc", None), ("empc", real), ("empc_lash", None), ("empc_lash", real)]):
        alone = simulate_metrics(sc, SpecLoop(ds.tables(ctl), ctl), HybridPlant(one, cfg.controller.ts), hz,
                                 sensors=spec)
        assert stacked[j:j + 1] == alone, (ctl, spec)


def test_simulate_takes_one_scenario(setup):
    cfg, ds, _ = setup
    sc = load_scenario("tip_out")
    plant = HybridPlant(_params(cfg, np.full(2, 1800.0), np.full(2, 10556.0)), cfg.controller.ts)
    with pytest.raises(TypeError, match="simulate_metrics"):
        from firmware_sim.closed_loop.simulate import simulate

        simulate([(sc, 2)], SpecLoop(ds.tables("empc"), "empc"), plant)
