"""Plain-data views of a design: the pinned JSON keys of ``calib design``.

Kept in calib (not the CLI) because the sweep's sidecar and tests use the
same key names.
"""

from __future__ import annotations

import numpy as np

from calib.acceptance import Check, map_stability_checks
from calib.config import Config
from calib.design import Design

__all__ = ["design_record", "design_checks"]


def _complex_pairs(z):
    return [[float(v.real), float(v.imag)] for v in np.asarray(z).ravel()]


def design_checks(config: Config, design: Design) -> list[Check]:
    """The acceptance checks at one design point (``grid_stability_empc``,
    ``grid_stability_lqr``, ``filter_pole``; :mod:`calib.acceptance`)."""
    return map_stability_checks(config.verification.stability_margin, design.mass, design.gear_ratio,
                                {"empc": design.cl_radius_empc, "lqr": design.cl_radius_lqr}, design.filter_pole)


def design_record(config: Config, design: Design) -> dict:
    """The design at one point as JSON-ready data (float64, full precision).

    Keys (pinned; scripts rely on them): ``A``, ``B``, ``K``, ``gamma``,
    ``alpha``, ``L``, ``K_lqr``, ``ts``, ``Np``, ``Nc``, ``Q``, ``R``, ``mass``,
    ``gear_ratio``, ``J_m``, ``J_w``, ``k``, ``c``, ``shuffle_hz``,
    ``damping_ratio``, ``cl_radius_empc``, ``cl_radius_lqr``; plus ``name``,
    ``F0``, ``filter_pole``, ``observer_form``, ``observer_poles``,
    ``cl_eig_empc``, ``cl_eig_lqr``, ``stability_margin``, ``stable``.
    """
    ctl, veh = config.controller, config.vehicle
    f = float
    return {
        "name": config.name,
        "mass": f(design.mass),
        "gear_ratio": f(design.gear_ratio),
        "J_m": f(veh.J_m),
        "J_w": f(design.J_w),
        "k": f(veh.k),
        "c": f(veh.c),
        "ts": f(ctl.ts),
        "Np": int(ctl.Np),
        "Nc": int(ctl.Nc),
        "Q": [[f(v) for v in row] for row in ctl.Q],
        "R": f(ctl.R),
        "A": design.A.tolist(),
        "B": design.B.tolist(),
        "F0": design.F0.tolist(),
        "K": design.K.tolist(),
        "alpha": f(design.alpha),
        "gamma": f(design.gamma),
        "filter_pole": f(design.filter_pole),
        "L": design.L.tolist(),
        "observer_form": "predictor",
        "observer_poles": _complex_pairs(design.observer_poles),
        "K_lqr": design.K_lqr.tolist(),
        "shuffle_hz": f(design.shuffle_hz),
        "damping_ratio": f(design.damping_ratio),
        "cl_eig_empc": _complex_pairs(design.cl_eig_empc),
        "cl_eig_lqr": _complex_pairs(design.cl_eig_lqr),
        "cl_radius_empc": f(design.cl_radius_empc),
        "cl_radius_lqr": f(design.cl_radius_lqr),
        "stability_margin": f(config.verification.stability_margin),
        "stable": all(c.passed for c in design_checks(config, design)),
    }
