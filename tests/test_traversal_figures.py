"""Backlash-traversal zoom figures: which events get one, and their bytes."""

import pytest

from calib.config import load_config
from calib.sweep import map_dataset, sweep
from calib_cli.simulate_cmd import run_controllers
from firmware_sim.outputs.run_files import event_figures, traversal_figures
from firmware_sim.vehicle.scenario import load_scenario

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def dataset():
    return map_dataset(sweep(load_config(None)))


def _run(dataset, name):
    scenario = load_scenario(name)
    return run_controllers(dataset, scenario, ("none", "empc"))[0], scenario


def test_tip_out_has_a_deterministic_traversal_figure(dataset):
    results, scenario = _run(dataset, "tip_out")
    figs = traversal_figures(results, scenario)
    assert list(figs) == ["tip_out_traversal.png"]
    assert figs["tip_out_traversal.png"].startswith(PNG)
    assert traversal_figures(results, scenario) == figs
    # calib simulate writes what event_figures returns: the zoom is among them, byte-stable too
    every = event_figures(results, scenario)
    assert set(every) == {"tip_out.png", "overview.png", "tip_out_traversal.png"}
    assert event_figures(results, scenario) == every


def test_event_without_traversal_gets_no_figure(dataset):
    results, scenario = _run(dataset, "tip_in_80")
    assert traversal_figures(results, scenario) == {}
    assert set(event_figures(results, scenario)) == {"tip_in_80.png", "overview.png"}
