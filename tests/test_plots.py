"""Figures: what they show is the data (oracle: the map tables and the simulated
signals themselves), labelled with units, and the same input gives the same bytes."""

import dataclasses
import json
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest

from calib.sweep import map_dataset, sweep
from calib_cli.main import main
from codegen.figure_io import PLOT_FORMATS, figure_bytes, style
from codegen.plots import GAIN_PANELS, gain_figures, heatmap_figure, lines_figure
from firmware_sim.outputs.run_files import CONTROLLER_COLORS, response_figure

from conftest import run_cli

SIGNATURES = {"png": b"\x89PNG\r\n\x1a\n", "svg": b"<?xml", "pdf": b"%PDF-"}


@pytest.fixture(scope="module")
def dataset(default_config):
    return map_dataset(sweep(default_config))


def _table(dataset, panel):
    data = np.asarray(getattr(dataset, panel.key), dtype=float)
    return data[..., panel.component] if panel.component is not None else data


def test_every_table_and_both_radii_have_a_panel():
    keys = {(p.key, p.component) for p in GAIN_PANELS}
    assert keys == {("K", 0), ("K", 1), ("gamma", None), ("L", 0), ("L", 1), ("K_lqr", 0), ("K_lqr", 1),
                    ("cl_radius_empc", None), ("cl_radius_lqr", None)}
    assert len({p.suffix for p in GAIN_PANELS}) == len(GAIN_PANELS)


@pytest.mark.parametrize("panel", GAIN_PANELS, ids=lambda p: p.suffix)
def test_heatmap_shows_the_table_with_a_labelled_colorbar(dataset, panel):
    with style() as plt:
        fig = heatmap_figure(plt, dataset, panel)
        ax, cax = fig.axes
        mesh = ax.collections[0]
        # gouraud shading keeps the values at the breakpoints: the table itself
        np.testing.assert_array_equal(np.asarray(mesh.get_array()).reshape(_table(dataset, panel).shape),
                                      _table(dataset, panel))
        assert cax.get_ylabel() == panel.label and panel.unit in cax.get_ylabel()
        assert ax.get_xlabel() == "gear ratio, -" and ax.get_ylabel() == "vehicle mass, kg"
        plt.close(fig)


@pytest.mark.parametrize("panel", GAIN_PANELS, ids=lambda p: p.suffix)
def test_lines_vs_mass_one_line_per_gear_ratio(dataset, panel):
    mass, gear = dataset.mass_axis, dataset.gear_axis
    with style() as plt:
        fig = lines_figure(plt, dataset, panel)
        ax = fig.axes[0]
        lines = ax.get_lines()
        assert len(lines) == gear.size
        for j, line in enumerate(lines):
            np.testing.assert_array_equal(line.get_xdata(), mass)
            np.testing.assert_array_equal(line.get_ydata(), _table(dataset, panel)[:, j])
        legend = ax.get_legend()
        assert legend.get_title().get_text() == "gear ratio"
        assert [t.get_text() for t in legend.get_texts()] == [f"{g:g}" for g in gear]
        assert len({mcolors.to_hex(line.get_color()) for line in lines}) == gear.size
        assert ax.get_ylabel() == panel.label and ax.get_xlabel() == "vehicle mass, kg"
        plt.close(fig)


def test_many_gear_ratios_get_a_colorbar_not_a_legend(dataset):
    big = dataclasses.replace(dataset, gear_axis=np.linspace(6, 12, 20), K=np.zeros((dataset.mass_axis.size, 20, 2)))
    with style() as plt:
        fig = lines_figure(plt, big, GAIN_PANELS[0])
        assert len(fig.axes[0].get_lines()) == 20 and fig.axes[0].get_legend() is None
        assert fig.axes[1].get_ylabel() == "gear ratio, -"
        plt.close(fig)


@pytest.fixture(scope="module")
def responses(default_config, dataset):
    from firmware_sim.vehicle.scenario import load_scenario
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.spec_loop import SpecLoop

    scenario = load_scenario("tip_out")
    return scenario, {ctl: simulate(scenario, SpecLoop(dataset.tables(ctl), ctl), scenario_plant(default_config, scenario))
                      for ctl in ("none", "lqr", "empc")}


def test_response_controllers_by_colour_signals_by_line_style(responses):
    scenario, results = responses
    ev = scenario.events[0]
    with style() as plt:
        fig = response_figure(plt, results, "t", ev.time - 0.25, ev.time + 2.0)
        axes = fig.axes
        # figure legend: one entry per controller, in that controller's colour
        (legend,) = fig.legends
        assert [t.get_text() for t in legend.get_texts()] == list(results)
        assert [mcolors.to_hex(h.get_color()) for h in legend.legend_handles] == [
            mcolors.to_hex(CONTROLLER_COLORS[c]) for c in results]
        assert len({mcolors.to_hex(CONTROLLER_COLORS[c]) for c in CONTROLLER_COLORS}) == len(CONTROLLER_COLORS)
        # theta panel: per controller a solid theta_d and a dashed theta_b with that controller's colour
        lines = axes[2].get_lines()
        assert len(lines) == 2 * len(results)
        for k, (ctl, res) in enumerate(results.items()):
            d, b = lines[2 * k], lines[2 * k + 1]
            assert mcolors.to_hex(d.get_color()) == mcolors.to_hex(b.get_color()) == mcolors.to_hex(CONTROLLER_COLORS[ctl])
            assert d.get_linestyle() == "-" and b.get_linestyle() == "--"
            w = (res.t >= ev.time - 0.25) & (res.t <= ev.time + 2.0)
            np.testing.assert_array_equal(d.get_ydata(), res.signals["theta_d"][w, 0])
            np.testing.assert_array_equal(b.get_ydata(), res.signals["theta_b"][w, 0])
        # the legend of that panel explains the line styles, the axis label is only quantity and unit
        assert [t.get_text() for t in axes[2].get_legend().get_texts()] == [
            r"$\theta_d$ shaft twist", r"$\theta_b$ backlash position"]
        assert axes[2].get_ylabel() == "angle, rad"
        assert axes[4].get_ylabel() == r"acceleration, m/s$^2$"
        assert all(ax.yaxis.label.get_fontsize() >= 10 for ax in axes)
        plt.close(fig)


def test_impc_is_drawn_visible_under_empc(responses):
    _, results = responses
    both = {"empc": results["empc"], "impc": results["empc"]}  # identical traces: the worst case
    with style() as plt:
        fig = response_figure(plt, both, "t", 0.0, 1.0)
        empc, impc = fig.axes[1].get_lines()
        assert impc.get_linewidth() > 2 * empc.get_linewidth() and impc.get_zorder() < empc.get_zorder()
        plt.close(fig)


@pytest.mark.parametrize("fmt", PLOT_FORMATS)
def test_figure_bytes_deterministic(fmt, dataset):
    def once():
        with style() as plt:
            return figure_bytes(heatmap_figure(plt, dataset, GAIN_PANELS[0]), fmt)

    a, b = once(), once()
    assert a == b and a.startswith(SIGNATURES[fmt])


def test_figure_bytes_rejects_unknown_format():
    with style() as plt:
        fig = plt.figure()
        with pytest.raises(ValueError, match="png, svg, pdf"):
            figure_bytes(fig, "jpg")
        plt.close(fig)


def test_gain_figures_names(dataset):
    names = set(gain_figures(dataset, "svg"))
    assert names == {f"thesis_van_{p.suffix}.svg" for p in GAIN_PANELS} | {
        f"thesis_van_{p.suffix}_vs_mass.svg" for p in GAIN_PANELS}



def test_sweep_plot_format_svg(capsys, tmp_path):
    code, _, err = run_cli(capsys, "sweep", "--plot", "--plot-format", "svg", "-o", tmp_path / "m")
    assert code == 0, err
    figs = tmp_path / "m-figures"
    svgs = sorted(p.name for p in figs.glob("*.svg"))
    assert len(svgs) == 2 * len(GAIN_PANELS) and not list(figs.glob("*.png"))
    assert all((figs / n).read_bytes().startswith(SIGNATURES["svg"]) for n in svgs)
    assert json.loads((tmp_path / "m" / "thesis_van.json").read_text())["name"] == "thesis_van"


def test_sweep_plot_format_needs_plot(capsys, tmp_path):
    code, _, err = run_cli(capsys, "sweep", "--plot-format", "pdf", "-o", tmp_path / "m")
    assert code == 2 and "--plot-format" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()


def test_sweep_plot_format_unknown(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:  # argparse's choices, through calib's parser: exit 2
        main(["sweep", "--plot", "--plot-format", "jpg", "-o", str(tmp_path / "m")])
    assert exc.value.code == 2 and "--plot-format" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_simulate_plot_format_pdf(capsys, tmp_path):
    out = tmp_path / "s"
    code, _, err = run_cli(capsys, "simulate", "--scenario", "tip_in_80", "--controller", "empc",
                           "--plot-format", "pdf", "-o", out)
    assert code == 0, err
    assert sorted(p.name for p in Path(out).iterdir()) == [".calib-manifest.json", "empc.csv", "metrics.json", "overview.pdf", "tip_in_80.pdf"]
    assert (out / "tip_in_80.pdf").read_bytes().startswith(SIGNATURES["pdf"])


def test_batch_figure_one_line_per_vehicle_coloured_by_mass(default_config, dataset):
    from firmware_sim.outputs.run_files import batch_figure
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.vehicle.scenario import load_scenario
    from firmware_sim.closed_loop.simulate import simulate
    from firmware_sim.ecu.spec_loop import SpecLoop

    scenario = load_scenario("tip_in_80")
    masses = np.array([1700.0, 2100.0, 2900.0])
    params = PlantParams.from_config(default_config, mass=masses, gear_ratio=8.658)
    res = simulate(scenario, SpecLoop(dataset.tables("empc"), "empc"), HybridPlant(params, default_config.controller.ts))
    ev = scenario.events[0]
    with style() as plt:
        fig = batch_figure(plt, res, scenario, "t")
        torque_ax, accel_ax, cbar = fig.axes
        w = (res.t >= ev.time - 0.25) & (res.t <= ev.time + 2.0)
        for ax, signal in ((torque_ax, "shaft_torque"), (accel_ax, "accel")):
            lines = ax.get_lines()
            assert len(lines) == masses.size
            for v, line in enumerate(lines):
                np.testing.assert_array_equal(line.get_ydata(), res.signals[signal][w, v])
            # heaviest vehicle yellow end of viridis, lightest the dark end
            assert mcolors.to_hex(lines[0].get_color()) == mcolors.to_hex(plt.get_cmap("viridis")(0.0))
            assert mcolors.to_hex(lines[-1].get_color()) == mcolors.to_hex(plt.get_cmap("viridis")(1.0))
        assert cbar.get_ylabel() == "plant mass, kg"
        assert accel_ax.get_ylabel() == r"acceleration, m/s$^2$"
        plt.close(fig)
