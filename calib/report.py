"""Plain-data views of a design: the pinned JSON keys of ``calib design``.

Kept in calib (not the CLI) because the sweep's sidecar and tests use the
same key names.
"""

from __future__ import annotations

import numpy as np

from calib.config import Config
from calib.design import Design

__all__ = ["design_record", "stability_verdict"]


def _complex_pairs(z):
    return [[float(v.real), float(v.imag)] for v in np.asarray(z).ravel()]


def stability_verdict(config: Config, design: Design) -> list[str]:
    """Reasons a single-point design fails, empty when it passes.

    A design passes when both closed loops (eMPC and LQR, each with the
    observer) have spectral radius below ``1 - stability_margin`` and the
    eMPC filter pole ``1 + gamma`` lies in (-1, 1).
    """
    limit = 1.0 - config.verification.stability_margin
    problems = []
    for label, radius in (("eMPC", design.cl_radius_empc), ("LQR", design.cl_radius_lqr)):
        r = float(radius)
        if not r < limit:
            problems.append(f"{label} closed-loop spectral radius {r:.12g} is not below 1 - stability_margin = {limit:.12g}")
    pole = float(design.filter_pole)
    if not -1.0 < pole < 1.0:
        problems.append(f"eMPC filter pole 1 + gamma = {pole:.12g} is outside (-1, 1)")
    return problems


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
        "stable": not stability_verdict(config, design),
    }
