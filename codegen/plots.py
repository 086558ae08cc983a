"""Figures of a map's gains over mass x gear ratio: heatmaps and lines vs mass.

Two views of every table: a heatmap over the whole grid (breakpoints
marked, the colorbar labelled with the quantity and its unit) and line
plots against mass with one line per gear ratio, which is what a
calibration engineer reads values off. Both closed-loop spectral radii
(eMPC and LQR) are included.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from calib.map_dataset import MapDataset
from codegen.figure_io import figure_bytes, style

__all__ = ["GainPanel", "GAIN_PANELS", "heatmap_figure", "lines_figure", "gain_heatmaps", "gain_lines",
           "gain_figures", "radius_heatmaps"]

#: Gear ratios up to this many get a legend entry each; more get a colorbar.
MAX_LEGEND_LINES = 12


class GainPanel(NamedTuple):
    """One table of the map as a figure.

    Attributes
    ----------
    suffix : str
        File name part, ``<name>_<suffix>.<fmt>``.
    key : str
        Dataset key of the table.
    component : int or None
        Index of the last axis for vector tables (``K``, ``L``, ``K_lqr``).
    title : str
        What the table is.
    symbol : str
        Matplotlib mathtext symbol of the quantity.
    unit : str
        Unit in mathtext, ``"-"`` for dimensionless.
    """

    suffix: str
    key: str
    component: Optional[int]
    title: str
    symbol: str
    unit: str

    @property
    def label(self) -> str:
        """Axis or colorbar label, ``symbol, unit``."""
        return f"{self.symbol}, {self.unit}"


GAIN_PANELS = (
    GainPanel("K_theta", "K", 0, "eMPC gain on the twist error", r"$K_0$", "N m/rad"),
    GainPanel("K_rate", "K", 1, "eMPC gain on the twist-rate error", r"$K_1$", "N m s/rad"),
    GainPanel("gamma", "gamma", None, "eMPC filter constant (filter pole 1 + gamma)", r"$\gamma$", "-"),
    GainPanel("L_theta", "L", 0, "observer gain on twist (predictor form)", r"$L_0$", "s"),
    GainPanel("L_rate", "L", 1, "observer gain on twist rate (predictor form)", r"$L_1$", "-"),
    GainPanel("K_lqr_theta", "K_lqr", 0, "LQR gain on the twist error", r"$K_{\mathrm{LQR},0}$", "N m/rad"),
    GainPanel("K_lqr_rate", "K_lqr", 1, "LQR gain on the twist-rate error", r"$K_{\mathrm{LQR},1}$", "N m s/rad"),
    GainPanel("radius_empc", "cl_radius_empc", None, "eMPC closed-loop spectral radius", r"$\rho_\mathrm{eMPC}$", "-"),
    GainPanel("radius_lqr", "cl_radius_lqr", None, "LQR closed-loop spectral radius", r"$\rho_\mathrm{LQR}$", "-"),
)


def _table(dataset: MapDataset, panel: GainPanel) -> np.ndarray:
    data = np.asarray(getattr(dataset, panel.key), dtype=float)
    return data[..., panel.component] if panel.component is not None else data


def _axes(dataset: MapDataset):
    return dataset.mass_axis, dataset.gear_axis


def _heatmap(plt, mass, gear, data, title: str, label: str):
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    mesh = ax.pcolormesh(gear, mass, data, shading="gouraud", cmap="viridis")
    gg, mm = np.meshgrid(gear, mass)
    ax.plot(gg.ravel(), mm.ravel(), "k.", markersize=4, clip_on=False, zorder=3)
    ax.set_xlabel("gear ratio, -")
    ax.set_ylabel("vehicle mass, kg")
    ax.set_title(title)
    fig.colorbar(mesh, ax=ax, label=label)
    fig.tight_layout()
    return fig


def heatmap_figure(plt, dataset: MapDataset, panel: GainPanel):
    """The heatmap of one table over gear ratio (x) and mass (y), breakpoints marked.

    Returns the matplotlib Figure (the caller saves and closes it).
    """
    mass, gear = _axes(dataset)
    return _heatmap(plt, mass, gear, _table(dataset, panel), f"{dataset.name}: {panel.title}", panel.label)


def lines_figure(plt, dataset: MapDataset, panel: GainPanel):
    """One table against mass, one line per gear ratio (breakpoints marked).

    Up to :data:`MAX_LEGEND_LINES` gear ratios are named in a legend beside
    the axes; with more, a colorbar maps the line colour to the gear ratio.
    Returns the matplotlib Figure.
    """
    mass, gear = _axes(dataset)
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(gear[0], gear[-1])
    data = _table(dataset, panel)
    fig, ax = plt.subplots(figsize=(7.4, 4.8))
    for j, g in enumerate(gear):
        ax.plot(mass, data[:, j], "-", marker="." if mass.size <= 50 else None, color=cmap(norm(g)), label=f"{g:g}")
    ax.set_xlabel("vehicle mass, kg")
    ax.set_ylabel(panel.label)
    ax.set_title(f"{dataset.name}: {panel.title}")
    ax.grid(True, alpha=0.3)
    if gear.size <= MAX_LEGEND_LINES:
        ax.legend(title="gear ratio", loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="gear ratio, -")
    fig.tight_layout()
    return fig


def gain_heatmaps(dataset: MapDataset, fmt: str = "png") -> dict[str, bytes]:
    """One heatmap per table of :data:`GAIN_PANELS`, ``<name>_<suffix>.<fmt>`` -> bytes.

    Parameters
    ----------
    dataset : MapDataset
    fmt : {"png", "svg", "pdf"}
    """
    with style() as plt:
        return {f"{dataset.name}_{p.suffix}.{fmt}": figure_bytes(heatmap_figure(plt, dataset, p), fmt)
                for p in GAIN_PANELS}


def gain_lines(dataset: MapDataset, fmt: str = "png") -> dict[str, bytes]:
    """One :func:`lines_figure` per table, ``<name>_<suffix>_vs_mass.<fmt>`` -> bytes."""
    with style() as plt:
        return {f"{dataset.name}_{p.suffix}_vs_mass.{fmt}": figure_bytes(lines_figure(plt, dataset, p), fmt)
                for p in GAIN_PANELS}


def gain_figures(dataset: MapDataset, fmt: str = "png") -> dict[str, bytes]:
    """:func:`gain_heatmaps` and :func:`gain_lines` together (what ``calib sweep --plot`` writes)."""
    return {**gain_heatmaps(dataset, fmt), **gain_lines(dataset, fmt)}


def radius_heatmaps(name: str, mass_axis, gear_axis, radii: dict, limit: float, suffix: str, title: str,
                    fmt: str = "png") -> dict[str, bytes]:
    """Heatmaps of spectral radii over the grid, one per controller, ``<name>_<suffix>_<ctl>.<fmt>``.

    Parameters
    ----------
    name : str
        Map name (title and file name).
    mass_axis, gear_axis : array_like
        Breakpoints, kg and -.
    radii : dict
        Controller (``"empc"``, ``"lqr"``) -> radius array [mass][gear], -.
    limit : float
        The verification limit; the title states the worst value against it.
    suffix : str
        File-name part, e.g. ``"robust_radius"``.
    title : str
        What the radius is, e.g. ``"worst radius over the robustness box"``.
    fmt : {"png", "svg", "pdf"}
    """
    mass, gear = np.asarray(mass_axis, dtype=float), np.asarray(gear_axis, dtype=float)
    out = {}
    with style() as plt:
        for ctl, r in radii.items():
            r = np.asarray(r, dtype=float)
            label = "eMPC" if ctl == "empc" else ctl.upper()
            fig = _heatmap(plt, mass, gear, r, f"{name}: {title}, {label}\n(max {np.max(r):.4f}, limit < {limit:g})",
                           r"$\rho_\mathrm{%s}$, -" % label)
            out[f"{name}_{suffix}_{ctl}.{fmt}"] = figure_bytes(fig, fmt)
    return out
