"""The thesis' qualitative claims, measured on our plant (chapters V and VI)."""

import pytest

from calib.design import design_point
from calib.sweep import map_dataset, sweep
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.scenario import load_scenario


@pytest.fixture(scope="module")
def metrics(default_config):
    ds = map_dataset(sweep(default_config))
    sc = load_scenario("thesis")
    hz = float(design_point(default_config).shuffle_hz)
    return {c: event_metrics(simulate(sc, SpecLoop(ds.tables(c), c), scenario_plant(default_config, sc)), sc, hz)
            for c in ("none", "ff", "lqr", "empc")}


@pytest.mark.parametrize("event", ["tip_in_80", "tip_in_200"])
def test_feedforward_lowers_peak_shaft_torque_at_tip_in(metrics, event):
    assert metrics["ff"][event]["peak_shaft_torque"] < metrics["none"][event]["peak_shaft_torque"]


def test_feedforward_opens_the_gap_fewer_times_at_tip_out(metrics):
    assert metrics["ff"]["tip_out"]["gap_openings"] < metrics["none"]["tip_out"]["gap_openings"]


@pytest.mark.parametrize("event", ["tip_in_80", "tip_out", "tip_in_200"])
def test_feedback_settles_faster_than_feedforward(metrics, event):
    for c in ("lqr", "empc"):
        assert metrics[c][event]["settling_time"] < metrics["ff"][event]["settling_time"], c


@pytest.mark.parametrize("event", ["tip_in_80", "tip_out", "tip_in_200"])
def test_empc_settles_no_later_than_lqr(metrics, event):
    assert metrics["empc"][event]["settling_time"] <= metrics["lqr"][event]["settling_time"]


def test_empc_opens_the_gap_no_more_than_lqr_at_tip_out(metrics):
    assert metrics["empc"]["tip_out"]["gap_openings"] <= metrics["lqr"]["tip_out"]["gap_openings"]


@pytest.mark.parametrize("event", ["tip_in_80", "tip_in_200"])
def test_lqr_loses_less_responsiveness_than_empc(metrics, event):
    assert metrics["lqr"][event]["time_to_demand"] < metrics["empc"][event]["time_to_demand"]
