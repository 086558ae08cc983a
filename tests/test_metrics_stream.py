"""Metrics-only batch simulation: the event metrics computed while stepping
equal, value for value, the ones computed from the full trajectory.

Oracle: :func:`event_metrics` on :func:`simulate`'s full log (the trajectory
path every other test checks against the thesis and solve_ivp). Invariant:
for any event layout (adjacent windows sharing a row, a window running to the
end of the log, windows cut at WINDOW_MAX) and any chunk size, every metric
of every event of every vehicle is identical (``==``, not approximately).
"""

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calib.design import design_point
from calib.errors import CalibError
from calib.sweep import map_dataset, sweep
from firmware_sim.closed_loop.metrics import METRIC_NAMES, event_metrics
from firmware_sim.vehicle.plant import HybridPlant
from firmware_sim.vehicle.scenario import Scenario, load_scenario
from firmware_sim.closed_loop.simulate import scenario_plant, simulate, simulate_metrics
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.vehicle.vehicle_batch import spread_batch

from conftest import record_figure

MEMORY = Path(__file__).resolve().parents[1] / "bench" / "batch_memory.py"


@pytest.fixture(scope="module")
def tables(default_config):
    return map_dataset(sweep(default_config)).tables("empc")


@pytest.fixture(scope="module")
def hz(default_config):
    return float(design_point(default_config).shuffle_hz)


def _trajectory_metrics(cfg, sc, tables, hz, params, **kw):
    res = simulate(sc, SpecLoop(tables, "empc"), HybridPlant(params, cfg.controller.ts), **kw)
    return [event_metrics(res, sc, hz, vehicle=v) for v in range(params.n)]


def _assert_identical(streamed, full):
    assert len(streamed) == len(full)
    for v, (s, f) in enumerate(zip(streamed, full)):
        assert list(s) == list(f), f"vehicle {v}: events {list(s)} != {list(f)}"
        for ev in f:
            assert set(s[ev]) == set(METRIC_NAMES)
            for m in METRIC_NAMES:
                assert s[ev][m] == f[ev][m], f"vehicle {v} {ev} {m}: {s[ev][m]!r} != {f[ev][m]!r}"


def test_thesis_batch_identical(default_config, tables, hz):
    # Three vehicles, the thesis' three events (with and without gap
    # traversals), a chunk size that does not divide the run.
    params = spread_batch(default_config, 3)
    sc = load_scenario("thesis")
    full = _trajectory_metrics(default_config, sc, tables, hz, params)
    assert any(f["tip_out"]["gap_openings"] > 0 for f in full)  # the event path is exercised
    _assert_identical(simulate_metrics(sc, SpecLoop(tables, "empc"), HybridPlant(params, default_config.controller.ts), hz, chunk_samples=37),
                      full)


def test_robustness_inputs_identical(default_config, tables, hz):
    # ecu_mass / ecu_gear as verify passes them, chunk of one sample.
    params = spread_batch(default_config, 2, seed=3)
    sc = load_scenario("tip_out")
    kw = dict(ecu_mass=2400.0, ecu_gear=default_config.vehicle.gear_ratio)
    _assert_identical(simulate_metrics(sc, SpecLoop(tables, "empc"), HybridPlant(params, default_config.controller.ts), hz, chunk_samples=1, **kw),
                      _trajectory_metrics(default_config, sc, tables, hz, params, **kw))


@st.composite
def _layouts(draw):
    # Up to three events in a 1.2 s run on the 10 ms grid or off it: gaps
    # shorter and longer than WINDOW_MAX do not fit in 1.2 s, so windows end
    # at the next event (sharing its row) or at the end of the log.
    n_ev = draw(st.integers(1, 3))
    times = sorted(set(draw(st.lists(st.floats(0.05, 1.15), min_size=n_ev, max_size=n_ev))))
    # Events closer than the log spacing are refused (test below); keep the
    # layouts here more than one log spacing (2.5 ms) apart.
    times = [t for j, t in enumerate(times) if j == 0 or t - times[j - 1] >= 3e-3]
    reqs = draw(st.lists(st.sampled_from([-60.0, -20.0, 0.0, 10.0, 80.0, 200.0]), min_size=len(times),
                         max_size=len(times)))
    events = [{"name": f"e{j}", "time": t, "request": r} for j, (t, r) in enumerate(zip(times, reqs))]
    return Scenario(name="layout", duration=1.2, initial_request=draw(st.sampled_from([-20.0, 10.0, 80.0])),
                    events=events), draw(st.integers(1, 130))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_layouts())
def test_any_layout_and_chunk_identical(default_config, tables, hz, layout):
    sc, chunk = layout
    params = spread_batch(default_config, 2, seed=1)
    _assert_identical(simulate_metrics(sc, SpecLoop(tables, "empc"), HybridPlant(params, default_config.controller.ts), hz, chunk_samples=chunk),
                      _trajectory_metrics(default_config, sc, tables, hz, params))


def test_events_closer_than_the_log_spacing_are_refused(default_config, tables, hz):
    # Both paths refuse a window without samples (its metrics are undefined)
    # with the same one-line error naming the event, instead of an IndexError.
    sc = Scenario(name="close", duration=1.2, initial_request=10.0,
                  events=[{"name": "a", "time": 0.501, "request": 80.0}, {"name": "b", "time": 0.5011, "request": 0.0},
                          {"name": "c", "time": 0.8, "request": 10.0}])
    params = spread_batch(default_config, 1, seed=1)
    with pytest.raises(CalibError, match="a at 0.501 s is followed at 0.5011 s"):
        simulate_metrics(sc, SpecLoop(tables, "empc"), HybridPlant(params, default_config.controller.ts), hz)
    with pytest.raises(CalibError, match="a at 0.501 s is followed at 0.5011 s"):
        _trajectory_metrics(default_config, sc, tables, hz, params)


def test_chunk_samples_must_be_positive(default_config, tables, hz):
    with pytest.raises(ValueError, match="chunk_samples"):
        sc = load_scenario("tip_out")
        simulate_metrics(sc, SpecLoop(tables, "empc"), scenario_plant(default_config, sc), hz, chunk_samples=0)


def test_metrics_only_memory_goal():
    # Goal of issue 15: <= 0.1 MiB per vehicle for 1000 vehicles on the thesis
    # scenario. Peak RSS is measured in a fresh process, over its RSS before
    # the run (interpreter, libraries and the map are not per vehicle).
    out = subprocess.run([sys.executable, str(MEMORY), "metrics", "1000"], check=True, capture_output=True,
                         text=True).stdout
    per_vehicle = float(out.split()[1])
    record_figure("metrics-only batch, thesis, 1000 vehicles: peak RSS per vehicle",
                  f"{per_vehicle:.4f} MiB (goal <= 0.1)")
    assert per_vehicle <= 0.1
