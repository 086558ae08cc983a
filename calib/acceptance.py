"""The acceptance rule and its one result type, for design, sweep and verify.

A calibration is accepted when every closed loop (plant + observer +
controller, eMPC and LQR) has spectral radius below ``1 - margin`` and the
eMPC filter pole ``1 + gamma`` lies in (-1, 1). The same named checks are
evaluated by ``calib design`` (at its operating point), ``calib sweep`` (at
every grid point and cell midpoint) and ``calib verify`` (the same, plus the
robustness box and the batch simulation); their names are pinned (docs/cli.md,
"calib verify"):

``grid_stability_empc``, ``grid_stability_lqr``
    Radius at the design points (grid points; the one operating point of
    ``calib design``), ``< 1 - stability_margin``.
``midpoint_stability_empc``, ``midpoint_stability_lqr``
    Radius at the cell midpoints with bilinearly interpolated tables.
``filter_pole``
    ``1 + gamma`` in (-1, 1) at every design point.
``robust_stability_empc``, ``robust_stability_lqr``
    Radius over the model-error box, ``< 1 - robust_stability_margin``.
``sim_*``
    Batch-simulation metrics against their limits (``firmware_sim.evaluation.sim_checks``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from calib.lash import APPROACH_LADDER

__all__ = ["Check", "worst_check", "stability_limit", "radius_check", "filter_pole_check", "upper_limit_check",
           "map_stability_checks", "failed", "CHECK_HINTS", "check_hint"]

#: What to change when a check fails (the config keys that move it), by check name.
CHECK_HINTS = {
    "grid_stability_empc": "retune controller.Q, controller.R or the observer, or shorten controller.ts",
    "grid_stability_lqr": "retune controller.Q, controller.R or the observer, or shorten controller.ts",
    "midpoint_stability_empc": "add grid breakpoints where the tables change fast (grid.mass, grid.gear_ratio)",
    "midpoint_stability_lqr": "add grid breakpoints where the tables change fast (grid.mass, grid.gear_ratio)",
    "filter_pole": "retune controller.Q / controller.R (the eMPC's filter constant gamma)",
    "robust_stability_empc": "retune controller.Q / controller.R for more margin, or narrow verification.robust_*_fraction "
                             "to the real spread",
    "robust_stability_lqr": "retune controller.Q / controller.R for more margin, or narrow verification.robust_*_fraction "
                            "to the real spread",
    "sim_settling_time": "retune controller.Q / controller.R (more damping) or lower feedforward.K_ff",
    "sim_gap_openings": "lower feedforward.K_ff or retune controller.Q / controller.R (more damping)",
    "sim_overshoot_pct": "lower feedforward.K_ff or retune controller.Q / controller.R (more damping)",
    "sim_lash_impact_ratio": ("lower lash.impact_torque (the approach speed; lash.approach_scale: auto already tried "
                              f"down to x {min(APPROACH_LADDER):g} of it) or raise lash.size_tolerance"),
    "sim_lash_wide_ratio": "lower lash.early_ratio, or narrow lash.plausible to the real backlash spread",
    "sim_lash_impact_torque": "lower lash.impact_torque / lash.impact_torque_max",
    "sim_lash_settling_time": "raise lash.impact_torque (a faster approach) or retune controller.Q / controller.R",
    "sim_lash_gap_time": "raise lash.impact_request_min (the slowest approach) or narrow lash.plausible",
    "sim_ff_law_jerk_ratio": ("set feedforward.kind: rate_limiter (the law is not robust on this box), bound the "
                              "law with feedforward.tap_bound, or raise verification.max_ff_law_jerk_ratio"),
    "sim_ff_law_delay": ("set feedforward.kind: rate_limiter (the law is not robust on this box) or raise "
                         "verification.max_ff_law_delay"),
    "map_bands": "a table value or scalar is outside the ECU's plausible band: check the config value it comes from",
}


#: The impact hint when the config fixes ``lash.approach_scale`` (auto did not search).
_FIXED_SCALE_HINT = ("lower lash.impact_torque or lash.approach_scale (fixed at {scale:g} here; auto tries the "
                     "factors down to x {slowest:g} and takes the first that passes) or raise lash.size_tolerance")


#: The impact hint when ``auto`` did not search (the design's stability checks failed first).
_UNSEARCHED_HINT = ("lower lash.impact_torque or raise lash.size_tolerance (lash.approach_scale: auto searched "
                    "no slower factor: the design failed its stability checks first; fix those)")


def check_hint(name: str, config=None, searched: bool = True) -> str:
    """What to change when the check ``name`` fails (one phrase; empty when unknown).

    Parameters
    ----------
    name : str
    config : calib.config.Config, optional
        The swept config: the hint of ``sim_lash_impact_ratio`` depends on
        whether ``lash.approach_scale`` was searched (``auto``) or fixed.
    searched : bool
        With ``auto``: whether the gate searched the approach factors (it
        does not when the design fails its stability checks).
    """
    scale = getattr(getattr(config, "lash", None), "approach_scale", "auto")
    if name == "sim_lash_impact_ratio" and scale != "auto":
        return _FIXED_SCALE_HINT.format(scale=scale, slowest=min(APPROACH_LADDER))
    if name == "sim_lash_impact_ratio" and not searched:
        return _UNSEARCHED_HINT
    return CHECK_HINTS.get(name, "")


@dataclass(frozen=True)
class Check:
    """One named acceptance check, evaluated over a set of points.

    Attributes
    ----------
    name : str
        Pinned identifier, e.g. ``grid_stability_empc``.
    passed : bool
        The rule holds at every point.
    value : float
        The worst case measured.
    limit : str
        The rule, e.g. ``"< 0.999"``.
    where : dict
        Operating point / perturbation / vehicle of the worst case.
    excess : float
        How far the worst case is past the limit (> 0 failing; orders failures).
    """

    name: str
    passed: bool
    value: float
    limit: str
    where: dict = field(default_factory=dict)
    excess: float = 0.0

    def as_dict(self) -> dict:
        """The ``verify.json`` entry: ``name``, ``passed``, ``value`` (None if not finite), ``limit``, ``where``."""
        value = float(self.value)
        return {"name": self.name, "passed": bool(self.passed), "value": value if np.isfinite(value) else None,
                "limit": self.limit, "where": self.where}

    def __str__(self) -> str:
        where = ", ".join(_where_text(k, v) for k, v in self.where.items())
        return f"{self.name} {self.value:.9g} (must be {self.limit})" + (f" at {where}" if where else "")


def _where_text(key, value) -> str:
    unit = {"mass": " kg"}.get(key, "")
    label = key.replace("_", " ")
    return f"{label} {value:g}{unit}" if isinstance(value, float) else f"{label} {value}"


def stability_limit(margin: float) -> float:
    """The radius bound ``1 - margin`` every closed loop must stay below."""
    return 1.0 - float(margin)


def _argmax(arr):
    return np.unravel_index(int(np.argmax(arr)), arr.shape)


def radius_check(name: str, radius, margin: float, where_of: Callable[[tuple], dict]) -> Check:
    """``radius < 1 - margin`` everywhere; the worst point is the largest radius.

    Parameters
    ----------
    name : str
    radius : array_like
        Spectral radii at the checked points, -.
    margin : float
        Stability margin.
    where_of : callable
        Index of the worst point -> its ``where`` dict.
    """
    radius = np.asarray(radius, dtype=float)
    bound = stability_limit(margin)
    # NaN fails (it is not below the bound) and is the worst case.
    severity = np.where(np.isnan(radius), np.inf, radius)
    idx = _argmax(severity)
    return Check(name, bool(np.all(radius < bound)), float(radius[idx]), f"< {bound:.9g}", where_of(idx),
                 float(severity[idx] - bound))


def filter_pole_check(filter_pole, where_of: Callable[[tuple], dict]) -> Check:
    """``filter_pole`` (``1 + gamma``) in (-1, 1) everywhere; the worst is the largest ``|pole|``."""
    pole = np.asarray(filter_pole, dtype=float)
    severity = np.where(np.isnan(pole), np.inf, np.abs(pole))
    idx = _argmax(severity)
    return Check("filter_pole", bool(np.all(np.abs(pole) < 1.0)), float(pole[idx]), "in (-1, 1)", where_of(idx),
                 float(severity[idx] - 1.0))


def upper_limit_check(name: str, value: float, bound, limit: str, where: dict) -> Check:
    """``value <= bound`` for one worst-case value (e.g. a simulated metric)."""
    value = float(value)
    return Check(name, bool(value <= bound), value, limit, where, value - float(bound))


def _grid_where(mass_axis, gear_axis):
    mass_axis, gear_axis = np.atleast_1d(mass_axis), np.atleast_1d(gear_axis)
    return lambda idx: {"mass": float(mass_axis[idx[0]]), "gear_ratio": float(gear_axis[idx[1]])}


def map_stability_checks(margin: float, mass_axis, gear_axis, grid: dict, filter_pole,
                         mid: dict | None = None) -> list[Check]:
    """The stability checks of a map (or of one design point), in the pinned order.

    Parameters
    ----------
    margin : float
        ``verification.stability_margin``.
    mass_axis, gear_axis : array_like
        Breakpoints (kg, -); one each for a single design point.
    grid : dict
        ``{"empc": radius, "lqr": radius}`` at the design points, shape
        (n_mass, n_gear).
    filter_pole : array_like
        ``1 + gamma`` of the eMPC at the design points.
    mid : dict, optional
        The same at the cell midpoints, (n_mass - 1, n_gear - 1).

    Returns
    -------
    list of Check
        ``grid_stability_empc``, ``midpoint_stability_empc`` (with ``mid``),
        ``grid_stability_lqr``, ``midpoint_stability_lqr``, ``filter_pole``.
    """
    mass_axis, gear_axis = np.atleast_1d(np.asarray(mass_axis, float)), np.atleast_1d(np.asarray(gear_axis, float))
    shape = (mass_axis.size, gear_axis.size)
    on_grid = _grid_where(mass_axis, gear_axis)
    on_mid = _grid_where(0.5 * (mass_axis[:-1] + mass_axis[1:]), 0.5 * (gear_axis[:-1] + gear_axis[1:]))
    checks = []
    for kind in ("empc", "lqr"):
        checks.append(radius_check(f"grid_stability_{kind}", np.reshape(grid[kind], shape), margin, on_grid))
        if mid is not None:
            checks.append(radius_check(f"midpoint_stability_{kind}", mid[kind], margin, on_mid))
    checks.append(filter_pole_check(np.reshape(filter_pole, shape), on_grid))
    return checks


def failed(checks) -> list[Check]:
    """The checks that failed, worst (furthest past its limit) first."""
    return sorted((c for c in checks if not c.passed), key=lambda c: -c.excess)


def _bound(limit: str) -> float:
    # Every check's limit is one number, or an interval symmetric about 0 ("in (-1, 1)").
    import re

    numbers = re.findall(r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", limit)
    return abs(float(numbers[-1])) if numbers else float("nan")


def worst_check(checks) -> Check:
    """The check closest to (or furthest beyond) its limit.

    A failed check ranks before every passed one; within each group the
    largest ``|value| / limit`` (a non-finite value first).
    """
    def use(c):
        b = _bound(c.limit)
        v = abs(float(c.value))
        return np.inf if not np.isfinite(v) else (v / b if b > 0 else v)
    return max(checks, key=lambda c: (not c.passed, use(c)))
