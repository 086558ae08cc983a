"""The approach speed of ``empc_lash`` designed per vehicle: ``lash.approach_scale: auto``.

The approach speeds come from ``lash.impact_torque`` and
``lash.impact_torque_max`` through each grid point's stiffness and inertias
(:mod:`calib.lash`). How hard that is *relative to FF + eMPC*, which the
robust checks judge, also depends on the backlash: FF + eMPC accelerates
through the whole gap, so a vehicle with a smaller gap closes it more
slowly, and the same impact torque that leaves the thesis van a margin of
0.14 on ``sim_lash_impact_ratio`` fails a van with 0.7 x its backlash.
With ``auto`` the release gate therefore tries the factors of
:data:`calib.lash.APPROACH_LADDER` on the approach speeds, fastest first,
and keeps the first whose ``sim_lash_impact_ratio`` and
``sim_lash_wide_ratio`` both stay ``lash.approach_margin`` below their
limits (the very checks of the gate: box corners at the grid's corners
and nominal point, the plausible backlash band, ideal and realistic
sensors). If none has that margin, the first that passes at all; if none
passes, 1 (the gate then fails and says so). A vehicle that passes at 1
costs nothing: the gate's own run is the first try.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calib.lash import APPROACH_LADDER, with_approach_scale

__all__ = ["RATIO_CHECKS", "ratio_margins", "resolve_approach"]

#: The robust checks the approach factor is chosen by.
RATIO_CHECKS = ("sim_lash_impact_ratio", "sim_lash_wide_ratio")


def ratio_margins(checks) -> dict:
    """``{check name: (value, limit)}`` of :data:`RATIO_CHECKS` among ``checks``."""
    return {c.name: (float(c.value), float(c.value) - float(c.excess)) for c in checks if c.name in RATIO_CHECKS}


def _verdict(scale, ratios, margin):
    ok = bool(ratios) and all(np.isfinite(v) and v <= lim for v, lim in ratios.values())
    spare = bool(ratios) and all(np.isfinite(v) and v <= lim - margin for v, lim in ratios.values())
    return {"scale": float(scale), "passed": ok, "with_margin": spare,
            **{name: {"value": v, "limit": lim, "margin": lim - v} for name, (v, lim) in sorted(ratios.items())}}


def resolve_approach(result, scenario, first_checks=None):
    """Resolve ``lash.approach_scale: auto`` of a swept map.

    Parameters
    ----------
    result : calib.sweep.SweepResult
        Swept with ``auto`` (the ladder's first factor, 1).
    scenario : Scenario
        The gate's scenario (its reversals are what the ratio checks run).
    first_checks : list of Check, optional
        The gate's checks of ``result`` when already run (its first try);
        else the ratio checks are run on it.

    Returns
    -------
    result : SweepResult
        Swept with the chosen factor in ``lash.approach_scale``; its tables
        are those of ``result`` exactly when the factor is the ladder's first.
    record : dict
        ``scale`` (the factor chosen), ``margin`` (``lash.approach_margin``)
        and ``tried`` (per factor: ``scale``, ``passed``, ``with_margin`` and
        each ratio check's ``value``, ``limit`` and ``margin``).
    """
    from calib.sweep import sweep

    config = result.config
    margin = float(config.lash.approach_margin)
    first = _ratio_checks(result, scenario) if first_checks is None else first_checks
    tried = [_verdict(APPROACH_LADDER[0], ratio_margins(first), margin)]
    results = {APPROACH_LADDER[0]: result}
    if not tried[0]["with_margin"]:
        for scale in APPROACH_LADDER[1:]:
            results[scale] = sweep(with_approach_scale(config, scale))
            tried.append(_verdict(scale, ratio_margins(_ratio_checks(results[scale], scenario)), margin))
            if tried[-1]["with_margin"]:
                break
    chosen = next((t for t in tried if t["with_margin"]), None) or next((t for t in tried if t["passed"]), tried[0])
    scale = chosen["scale"]
    # The chosen factor goes into the map's config (its tables were designed with it).
    resolved = replace(results[scale], config=with_approach_scale(results[scale].config, scale))
    return resolved, {"scale": scale, "margin": margin, "tried": tried}


def _ratio_checks(result, scenario):
    """The robust lash checks of a swept map alone, as the gate runs them."""
    from calib.sweep import map_dataset
    from firmware_sim.evaluation.sim_checks import gate_shuffle_hz, lash_checks

    config = result.config
    checks, _ = lash_checks(config, map_dataset(result), scenario, config.verification.sample_vehicles,
                            gate_shuffle_hz(config, scenario))
    return checks
