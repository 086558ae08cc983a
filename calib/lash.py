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
``lash_speed`` (rad/s)
    ``impact_torque / sqrt(k J_eq)``: the approach speed whose impact
    raises the shaft torque by at most ``impact_torque``. When the gap
    closes at speed ``v``, the shaft absorbs the relative motion of the
    two inertias, ``J_eq = i^2 J_m J_w / (i^2 J_m + J_w)``, and its torque
    rises by ``v sqrt(k J_eq)`` (undamped spring-mass impact).
``lash_rate`` (rad/s per N m)
    ``impact_fraction i J_w / (J_w + i^2 J_m) / sqrt(k J_eq)``: the speed
    whose impact spike is ``impact_fraction`` of the steady shaft torque a
    request of 1 N m gives; the loop approaches at
    ``max(lash_speed, lash_rate |d|)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LashTables", "lash_tables", "impact_inertia"]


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
    shaft_per_request = gear * J_w / (J_w + gear**2 * v.J_m)
    return LashTables(lash_gain=gear * v.J_m / config.controller.ts,
                      lash_speed=lash.impact_torque / stiffness,
                      lash_rate=lash.impact_fraction * shaft_per_request / stiffness)
