"""Gain maps over vehicle mass x gear ratio, verified before they are written.

The sweep designs at every grid point in one vectorised call (the same code
as the single-point design), then verifies

* every grid point: closed loop of plant + observer + controller (eMPC and
  LQR) with spectral radius below ``1 - stability_margin``, filter pole
  ``1 + gamma`` in (-1, 1);
* every cell midpoint: the gains (K, gamma, L, and the observer's A, B)
  bilinearly interpolated from the four corners, exactly as the ECU
  interpolates them, against the exact plant at the midpoint.

The result is a map dataset (plain arrays plus the resolved config) that
``codegen`` turns into files.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from calib import __version__
from calib.acceptance import failed, map_stability_checks
from calib.controllers import MAP_KINDS, controller_gains
from calib.loop_matrix import closed_loop_matrix, spectral_radius
from calib.config import Config
from calib.design import Design, design_batch
from calib.map_dataset import RADIUS_KEYS, TABLE_KEYS, MapDataset, MapScalars
from calib.model import discrete_plant
from calib.sweep_budget import check_sweep_budget

__all__ = ["SweepResult", "WorstRadius", "worst_radius", "sweep", "map_dataset", "midpoint_radii"]

@dataclass(frozen=True)
class WorstRadius:
    """The largest closed-loop spectral radius of a map and where it is.

    Attributes
    ----------
    radius : float
        -.
    controller : {"eMPC", "LQR"}
    mass, gear_ratio : float
        kg, -.
    where : {"grid point", "cell midpoint"}
    """

    radius: float
    controller: str
    mass: float
    gear_ratio: float
    where: str


@dataclass(frozen=True)
class SweepResult:
    """Designs over the grid and their verification.

    Attributes
    ----------
    config : Config
    mass_axis, gear_axis : ndarray
        Breakpoints, kg and -.
    design : Design
        Arrays of shape (n_mass, n_gear, ...).
    mid_radius_empc, mid_radius_lqr : ndarray, (n_mass - 1, n_gear - 1)
        Closed-loop spectral radii at the cell midpoints with interpolated gains.
    checks : list of Check
        The stability checks (:func:`calib.acceptance.map_stability_checks`).
    """

    config: Config
    mass_axis: np.ndarray
    gear_axis: np.ndarray
    design: Design
    mid_radius_empc: np.ndarray
    mid_radius_lqr: np.ndarray
    checks: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when every check passed."""
        return all(c.passed for c in self.checks)

    @property
    def violations(self) -> list:
        """The failed checks, worst first; empty when the map passes."""
        return failed(self.checks)

    @property
    def worst_radius(self) -> WorstRadius:
        """The largest radius over grid points and midpoints, eMPC and LQR."""
        return worst_radius(self.mass_axis, self.gear_axis,
                            {"empc": self.design.cl_radius_empc, "lqr": self.design.cl_radius_lqr},
                            {"empc": self.mid_radius_empc, "lqr": self.mid_radius_lqr})


def worst_radius(mass_axis, gear_axis, grid: dict, mid: dict) -> WorstRadius:
    """The largest closed-loop radius of a map (on a tie the first of eMPC grid,
    eMPC midpoint, LQR grid, LQR midpoint).

    Parameters
    ----------
    mass_axis, gear_axis : ndarray
    grid, mid : dict
        :data:`~calib.controllers.MAP_KINDS` -> radii at the grid points and at the cell midpoints.
    """
    mm, gm = _midpoints(mass_axis), _midpoints(gear_axis)
    cands = []
    for kind, label in (("empc", "eMPC"), ("lqr", "LQR")):
        for where, radius, m_axis, g_axis in (("grid point", grid[kind], mass_axis, gear_axis),
                                              ("cell midpoint", mid[kind], mm, gm)):
            radius = np.asarray(radius)
            a, b = np.unravel_index(int(np.argmax(radius)), radius.shape)
            cands.append(WorstRadius(float(radius[a, b]), label, float(m_axis[a]), float(g_axis[b]), where))
    return max(cands, key=lambda w: w.radius)


def _midpoints(axis):
    return 0.5 * (axis[:-1] + axis[1:])


def _corner_mean(arr):
    """Bilinear interpolation at the cell centres: the mean of 4 corners."""
    return 0.25 * (arr[:-1, :-1] + arr[1:, :-1] + arr[:-1, 1:] + arr[1:, 1:])


def midpoint_radii(config: Config, mass_axis, gear_axis, design):
    """Spectral radii at cell midpoints with bilinearly interpolated tables.

    Parameters
    ----------
    config : Config
    mass_axis, gear_axis : ndarray
    design : Design, or any object with the table arrays ``A``, ``B``, ``K``,
        ``gamma``, ``L``, ``K_lqr`` of shape (n_mass, n_gear, ...) (e.g. read
        back from a map sidecar).

    Returns
    -------
    dict
        :data:`~calib.controllers.MAP_KINDS` -> radii, (n_mass - 1, n_gear - 1).
    """
    mm, gm = np.meshgrid(_midpoints(mass_axis), _midpoints(gear_axis), indexing="ij")
    A, B = discrete_plant(config, mm, gm)
    A_o, B_o, L = _corner_mean(design.A), _corner_mean(design.B), _corner_mean(design.L)
    radii = {}
    for kind in MAP_KINDS:
        gains = controller_gains(design, kind)
        pole = 1.0 + _corner_mean(gains.gamma)
        radii[kind] = spectral_radius(closed_loop_matrix(A, B, _corner_mean(gains.K), pole, L, A_o, B_o))
    return radii


def sweep(config: Config, progress: Optional[Callable[[int, int], None]] = None,
          allow_large: bool = False) -> SweepResult:
    """Design and verify the whole grid of ``config``.

    Parameters
    ----------
    config : Config
    progress : callable, optional
        Called as ``progress(done_rows, total_rows)`` while mass rows are
        processed (in chunks, so the heavy work stays vectorised).
    allow_large : bool
        Sweep even when the estimate of :mod:`calib.sweep_budget` is above
        its work or memory limit.

    Returns
    -------
    SweepResult
        Check ``result.ok`` / ``result.violations`` before writing a map.

    Raises
    ------
    DesignError
        A point cannot be designed (non-finite result, non-physical inertia);
        the message names the point.
    ConfigError
        The estimated work or memory is above the limit (``allow_large`` off).
    """
    budget = check_sweep_budget(config, allow_large)
    mass_axis, gear_axis = config.grid.mass_values(), config.grid.gear_values()
    n_m = mass_axis.size
    # Chunks of up to 2000 points (fewer with long horizons, to bound the
    # temporaries) keep the batched linear algebra in cache and give the
    # progress bar something to report on big grids.
    rows = budget.chunk_rows
    parts = []
    for start in range(0, n_m, rows):
        stop = min(n_m, start + rows)
        parts.append(design_batch(config, mass_axis[start:stop, None], gear_axis[None, :]))
        if progress is not None:
            progress(stop, n_m)
    design = parts[0] if len(parts) == 1 else Design(
        **{f: np.concatenate([getattr(p, f) for p in parts], axis=0) for f in Design.__dataclass_fields__}
    )
    mid = midpoint_radii(config, mass_axis, gear_axis, design)
    checks = map_stability_checks(config.verification.stability_margin, mass_axis, gear_axis,
                                  {"empc": design.cl_radius_empc, "lqr": design.cl_radius_lqr}, design.filter_pole, mid)
    return SweepResult(config, mass_axis, gear_axis, design, mid["empc"], mid["lqr"],
                       checks + [_bands(config, design)])


def _bands(config: Config, design: Design):
    """``map_bands`` of the tables and scalars the map would carry (:mod:`calib.map_bands`)."""
    from dataclasses import asdict
    from types import SimpleNamespace

    from calib.map_bands import band_check

    sets = {}
    for kind in MAP_KINDS:
        gains = controller_gains(design, kind)
        sets[kind] = SimpleNamespace(A=design.A, B=design.B, F0=design.F0, K=gains.K, L=design.L, gamma=gains.gamma,
                                     lash_gain=design.lash_gain, lash_speed=design.lash_speed,
                                     lash_rate=design.lash_rate)
    return band_check(asdict(MapScalars.from_config(config, design.lash_rate)), sets)


def map_dataset(result: SweepResult, *, allow_unstable: bool = False) -> MapDataset:
    """The map for ``codegen`` and the loops: resolved config, axes, tables, verification.

    Parameters
    ----------
    result : SweepResult
    allow_unstable : bool
        Record that the map was written although it failed verification.
    """
    cfg = result.config
    d = result.design
    worst = result.worst_radius
    return MapDataset(
        name=cfg.name,
        tool_version=__version__,
        config=cfg,
        mass_axis=result.mass_axis,
        gear_axis=result.gear_axis,
        **{key: getattr(d, key) for key in TABLE_KEYS + RADIUS_KEYS},
        scalars=MapScalars.from_config(cfg, d.lash_rate),
        verification={
            "passed": result.ok,
            "allow_unstable": bool(allow_unstable and not result.ok),
            "stability_margin": cfg.verification.stability_margin,
            "worst_radius": worst.radius,
            "worst_controller": worst.controller,
            "worst_mass": worst.mass,
            "worst_gear_ratio": worst.gear_ratio,
            "worst_where": worst.where,
            "mid_radius_empc": result.mid_radius_empc,
            "mid_radius_lqr": result.mid_radius_lqr,
            "violations": [str(v) for v in result.violations],
        },
    )
