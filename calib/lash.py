"""Design of the backlash traversal law of ``empc_lash`` at every grid point.

In the gap the shaft carries no torque (thesis Eqs. 18-19): the motor side
is a free inertia and the relative speed ``y = omega_m / i - omega_w``
obeys ``dy/dt = T_m / (i J_m) + T_l / J_w``. Over one sample with the
torque held this is a double integrator, so the traversal is the
minimum-time problem of a double integrator with a bounded input (the
traversal torque ``T_tr``) and a bounded final speed ``v_b`` (Lagerberg &
Egardt, IFAC 2005). Its explicit solution is bang-bang with the switching
curve ``v = sqrt(v_b^2 + 2 a_b D)``: accelerate with ``T_tr`` until the
curve, brake along it, arrive at ``v_b``. The loop brakes with
``a_b = 0.8 T_tr / (i J_m)`` (``AJ_LASH_BRAKE_SHARE``): the rest of the
torque is margin for the road load and the position estimate.

What depends on the grid point is stored per point (``calib.map_record``):

``lash_gain`` (N m s/rad)
    ``i J_m / ts``: the motor torque that changes ``y`` by 1 rad/s within
    one sample in the gap (the deadbeat gain of the speed law).
``lash_rate`` (rad/s per sqrt(N m))
    ``impact_torque / sqrt(k J_eq) / sqrt(impact_request)``: the loop
    approaches the stop at ``v_b = lash_rate sqrt(|d|)``, so a request of
    ``impact_request`` closes the gap with a shaft-torque spike of
    ``impact_torque``. When the gap closes at speed ``v``, the shaft absorbs
    the relative motion of the two inertias,
    ``J_eq = i^2 J_m J_w / (i^2 J_m + J_w)``, and its torque rises by
    ``v sqrt(k J_eq)`` (undamped spring-mass impact). The square root
    follows FF + eMPC, whose own impact speed grows about as ``sqrt(|d|)``
    (docs/empc_lash.md), so the ratio
    of the two stays about the same for small and large requests.
``lash_speed`` (rad/s)
    ``impact_torque_max / sqrt(k J_eq)``: the largest approach speed, for
    large requests; below ``impact_request_min`` the request counts as that.

Both speeds are multiplied by ``lash.approach_scale``, the vehicle's own
factor: with ``auto`` the release gate
(:mod:`firmware_sim.evaluation.approach_design`) takes the first factor of
:data:`APPROACH_LADDER` whose robust checks pass with margin, because the
impact torque that suits one vehicle's box is too fast for a vehicle with a
smaller backlash (FF + eMPC's own impact, the yardstick, is slower there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LashTables", "lash_tables", "impact_inertia", "lash_scalars", "gap_time_bound", "APPROACH_LADDER",
           "approach_factor", "with_approach_scale"]

#: The approach-speed factors ``lash.approach_scale: auto`` tries, fastest
#: first (steps of 0.1: finer than the checks' seed-to-seed spread of the
#: ratios with realistic sensors, about 0.05, would be noise).
APPROACH_LADDER = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5)


def approach_factor(config) -> float:
    """``lash.approach_scale`` as a number: ``auto`` (not resolved yet) is the ladder's first step."""
    scale = config.lash.approach_scale
    return APPROACH_LADDER[0] if scale == "auto" else float(scale)


@dataclass(frozen=True)
class LashTables:
    """The traversal law's per-point values (arrays of the grid's shape).

    Attributes
    ----------
    lash_gain : ndarray
        N m s/rad.
    lash_speed : ndarray
        rad/s.
    lash_rate : ndarray
        rad/(s N m).
    """

    lash_gain: np.ndarray
    lash_speed: np.ndarray
    lash_rate: np.ndarray


def impact_inertia(J_m, J_w, gear_ratio):
    """Inertia the shaft stops at an impact, ``J_eq = i^2 J_m J_w / (i^2 J_m + J_w)``, kg m^2
    (wheel side; ``J_m`` motor side, ``J_w`` load, both kg m^2)."""
    motor = np.asarray(gear_ratio, dtype=float) ** 2 * J_m
    return motor * J_w / (motor + J_w)


def lash_tables(config, J_w, gear_ratio) -> LashTables:
    """The traversal law at every point of a design batch.

    Parameters
    ----------
    config : Config
        ``vehicle`` (``J_m``, ``k``), ``controller.ts`` and ``lash``.
    J_w : ndarray
        Load inertia at each point, kg m^2.
    gear_ratio : ndarray
        Gear ratio at each point, -.
    """
    v, lash = config.vehicle, config.lash
    J_w, gear = np.broadcast_arrays(np.asarray(J_w, dtype=float), np.asarray(gear_ratio, dtype=float))
    stiffness = np.sqrt(v.k * impact_inertia(v.J_m, J_w, gear))
    scale = approach_factor(config)
    return LashTables(lash_gain=gear * v.J_m / config.controller.ts,
                      lash_speed=scale * (lash.impact_torque_max / stiffness),
                      lash_rate=scale * (lash.impact_torque / (stiffness * math.sqrt(lash.impact_request))))


def gap_time_bound(config, lash_rate) -> float:
    """Longest gap phase ``empc_lash`` allows, s: ``4 alpha_max / v_min``,
    ``v_min = min(lash_rate) sqrt(lash.impact_request_min)``.

    In the gap the law always aims at a speed towards the target stop of at
    least the approach speed ``v_b >= v_min`` (faster everywhere but in
    the approach band). Crossing the largest plausible gap, ``2 alpha_max``,
    at no more than that slowest speed anywhere takes ``2 alpha_max / v_b``;
    twice that allows for the request turning round mid-gap once. A gap
    phase that lasts longer ends anyway (``lash_timeout``): the side is then
    taken as unknown and the eMPC runs alone until the measured twist shows
    a side again.

    Parameters
    ----------
    config : Config
    lash_rate : ndarray
        The ``lash_rate`` table, rad/s per sqrt(N m).
    """
    alpha_max = config.lash.plausible[1] * config.vehicle.alpha
    return 4.0 * alpha_max / (float(np.min(lash_rate)) * math.sqrt(config.lash.impact_request_min))


def _samples(x: float) -> float:
    """``ceil(x)`` as a float, infinite when ``x`` is (``math.ceil`` raises there)."""
    return float(math.ceil(x)) if math.isfinite(x) else math.inf


def lash_scalars(config, lash_rate) -> dict:
    """The map scalars of ``empc_lash`` (``aj_map_t`` members ``lash_*``), from the config.

    Parameters
    ----------
    config : Config
    lash_rate : ndarray
        The ``lash_rate`` table (rad/s per sqrt(N m)): it sets the gap-phase bound.

    Returns
    -------
    dict
        ``lash_alpha`` (rad, the map's half gap), ``lash_margin`` (rad, the
        approach band's half width before any gap was measured,
        ``2 size_tolerance alpha``), ``lash_torque`` (N m), ``lash_detect``
        (N m), ``lash_alpha_min``, ``lash_alpha_max`` (rad, the plausible
        band), ``lash_early`` (-), ``lash_zone`` (-, the early zone's depth
        per unit of margin, ``2 (alpha - alpha_min) / lash_margin``),
        ``lash_filter``, ``lash_learn`` (-), ``lash_side``, ``lash_floor`` (N m),
        ``lash_confirm`` and ``lash_timeout`` (samples, whole numbers).
    """
    v, lash, ts = config.vehicle, config.lash, config.controller.ts
    margin = 2.0 * lash.size_tolerance * v.alpha
    alpha_min, alpha_max = lash.plausible[0] * v.alpha, lash.plausible[1] * v.alpha
    return {
        "lash_alpha": v.alpha,
        "lash_margin": margin,
        "lash_torque": lash.traversal_torque,
        "lash_detect": lash.contact_torque,
        "lash_alpha_min": alpha_min,
        "lash_alpha_max": alpha_max,
        "lash_early": lash.early_ratio,
        "lash_zone": (1.0 - lash.plausible[0]) / lash.size_tolerance,
        "lash_filter": lash.detection_filter,
        "lash_learn": lash.learning_gain,
        "lash_side": lash.side_torque,
        "lash_floor": lash.impact_request_min,
        "lash_confirm": float(max(1, round(lash.side_time / ts))),
        # An approach too slow to bound (a denormal lash.approach_scale) gives
        # an infinite bound: the map bands then refuse it by name.
        "lash_timeout": _samples(gap_time_bound(config, lash_rate) / ts),
    }


def with_approach_scale(config, scale: float):
    """``config`` with ``lash.approach_scale`` set to the number ``scale`` (in (0, 1]).

    The release gate resolves ``auto`` with it, so the map's config records
    the factor its tables were designed with.
    """
    # Validated by the config's own rule for the key (model_copy alone would not check it).
    lash = type(config.lash).model_validate({**config.lash.model_dump(), "approach_scale": scale})
    return config.model_copy(update={"lash": lash})
