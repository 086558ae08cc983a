"""Controller design at one operating point or over a batch of them.

A design bundles the discrete model, the eMPC gains (K, gamma, alpha), the
reference gain F0, the observer gain L, the LQR benchmark gain and the
closed-loop eigenvalues of plant + observer + controller for both
controllers. The same vectorised code serves ``calib design`` (one point)
and the mass x gear-ratio sweep, so a sweep point equals the single-point
design.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.loop_matrix import closed_loop_matrix
from calib.config import Config
from calib.controllers import lqr_gains
from calib.empc import empc_gains
from calib.errors import ConfigError, DesignError
from calib.lash import lash_tables
from calib.lqr import dlqr_gain
from calib.map_dataset import RADIUS_KEYS, TABLE_KEYS
from calib.model import continuous_plant, discretize_zoh, modal
from calib.observer import default_observer_poles, place_observer

__all__ = ["Design", "design_batch", "design_point", "check_operating_point"]


@dataclass(frozen=True)
class Design:
    """Design results; every array has the batch shape in front.

    Attributes
    ----------
    mass : ndarray
        kg.
    gear_ratio : ndarray
        -.
    J_w : ndarray
        Load inertia at ``mass``, kg m^2.
    A_c, B_c : ndarray, (..., 2, 2) and (..., 2)
        Continuous model.
    A, B : ndarray, (..., 2, 2) and (..., 2)
        ZOH-discretised model at ``ts``.
    F0 : ndarray, (..., 2)
        Reference gain ``(I - A)^-1 B``, rad/N m and rad/s/N m.
    K : ndarray, (..., 2)
        eMPC feedback gain on ``r - xh``, N m/rad and N m s/rad.
    alpha : ndarray
        eMPC gain on the request (``= K F0``), -.
    gamma : ndarray
        eMPC filter constant (filter pole ``1 + gamma``), -.
    L : ndarray, (..., 2)
        Observer gain, predictor form (Eq. 45).
    observer_poles : ndarray, (..., 2) complex
        Eigenvalues requested for ``A - L C``.
    K_lqr : ndarray, (..., 2)
        LQR gain with the same Q and R (``u = K_lqr (r - xh)``).
    shuffle_hz, damping_ratio : ndarray
        Plant shuffle mode: undamped natural frequency (Hz) and damping ratio.
    cl_eig_empc, cl_eig_lqr : ndarray, (..., 5) complex
        Eigenvalues of plant + observer + controller, sorted by modulus
        (largest first).
    cl_radius_empc, cl_radius_lqr : ndarray
        Spectral radii of those closed loops.
    lash_gain, lash_speed, lash_rate : ndarray
        The backlash traversal law of ``empc_lash`` (:mod:`calib.lash`):
        N m s/rad, rad/s, rad/(s N m).
    """

    mass: np.ndarray
    gear_ratio: np.ndarray
    J_w: np.ndarray
    A_c: np.ndarray
    B_c: np.ndarray
    A: np.ndarray
    B: np.ndarray
    F0: np.ndarray
    K: np.ndarray
    alpha: np.ndarray
    gamma: np.ndarray
    L: np.ndarray
    observer_poles: np.ndarray
    K_lqr: np.ndarray
    shuffle_hz: np.ndarray
    damping_ratio: np.ndarray
    cl_eig_empc: np.ndarray
    cl_eig_lqr: np.ndarray
    cl_radius_empc: np.ndarray
    cl_radius_lqr: np.ndarray
    lash_gain: np.ndarray
    lash_speed: np.ndarray
    lash_rate: np.ndarray

    @property
    def filter_pole(self) -> np.ndarray:
        """``1 + gamma``, the pole of the eMPC's first-order filter (Eq. 44)."""
        return 1.0 + self.gamma


#: Config fields each design step depends on, named in its error messages.
_FIELDS = {
    "inertia": "vehicle.J_w0, vehicle.mass_nominal, vehicle.wheel_radius, grid.mass",
    "lqr": "controller.ts, controller.Q, controller.R, vehicle.k, vehicle.c, vehicle.J_m",
    "empc": "controller.ts, controller.Np, controller.Nc, controller.Q, controller.R",
    "observer": "controller.ts, observer.poles, observer.bandwidth_factor, observer.damping",
    "result": "controller.ts, controller.Np, controller.Nc, controller.Q, controller.R, vehicle.*, lash.*",
}


def _point(mass, gear_ratio, idx) -> str:
    return f"mass {float(mass[idx]):g} kg, gear ratio {float(gear_ratio[idx]):g}"


def _locate(step, mass, gear_ratio, *arrays):
    """On a batch failure, the first point where ``step`` fails on its own."""
    for n, idx in enumerate(np.ndindex(mass.shape)):
        if n >= 10000:
            break
        try:
            step(*(a[idx] for a in arrays))
        except (DesignError, np.linalg.LinAlgError):
            return _point(mass, gear_ratio, idx)
    return f"mass {mass.min():g}..{mass.max():g} kg, gear ratio {gear_ratio.min():g}..{gear_ratio.max():g}"


def _sorted_eigs(M):
    eig = np.linalg.eigvals(M)
    order = np.argsort(-np.abs(eig), axis=-1, kind="stable")
    return np.take_along_axis(eig, order, axis=-1)


def design_batch(config: Config, mass, gear_ratio) -> Design:
    """Design at every (mass, gear_ratio) pair; the inputs broadcast.

    Parameters
    ----------
    config : Config
    mass : array_like
        Vehicle mass, kg.
    gear_ratio : array_like
        Gear ratio, -.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        Non-physical point (non-positive load inertia), unobservable model,
        or a non-finite result.
    """
    ctl, obs = config.controller, config.observer
    mass, gear_ratio = np.broadcast_arrays(np.asarray(mass, dtype=float), np.asarray(gear_ratio, dtype=float))
    J_w, A_c, B_c = continuous_plant(config, mass, gear_ratio)
    if np.any(J_w <= 0):
        m = float(mass[np.unravel_index(np.argmin(J_w), J_w.shape)])
        raise DesignError(f"load inertia J_w(m) = J_w0 + (m - mass_nominal) r_w^2 is not positive at mass {m:g} kg "
                          f"(fields: {_FIELDS['inertia']})")
    A, B = discretize_zoh(A_c, B_c, ctl.ts)
    Q = np.asarray(ctl.Q, dtype=float)
    try:
        g = empc_gains(A, B, ctl.Np, ctl.Nc, Q, ctl.R)
    except np.linalg.LinAlgError:
        where = _locate(lambda a, b: empc_gains(a, b, ctl.Np, ctl.Nc, Q, ctl.R), mass, gear_ratio, A, B)
        raise DesignError(f"eMPC: the QP Hessian H'QH + R I is singular to working precision at {where} "
                          f"(fields: {_FIELDS['empc']})") from None
    try:
        K_lqr, _ = dlqr_gain(A, B, Q, ctl.R)
    except np.linalg.LinAlgError:
        where = _locate(lambda a, b: dlqr_gain(a, b, Q, ctl.R), mass, gear_ratio, A, B)
        raise DesignError(f"LQR: a Riccati step is singular to working precision at {where} "
                          f"(fields: {_FIELDS['lqr']})") from None
    except DesignError as exc:
        where = _locate(lambda a, b: dlqr_gain(a, b, Q, ctl.R), mass, gear_ratio, A, B)
        raise DesignError(f"{exc} at {where} (fields: {_FIELDS['lqr']})") from None
    poles = obs.pole_values()
    if poles is None:
        poles = default_observer_poles(A_c, ctl.ts, obs.bandwidth_factor, obs.damping)
    else:
        poles = np.broadcast_to(poles, mass.shape + (2,))
    try:
        L = place_observer(A, poles)
    except DesignError as exc:
        where = _locate(place_observer, mass, gear_ratio, A, np.broadcast_to(poles, mass.shape + (2,)))
        raise DesignError(f"{exc} at {where} (fields: {_FIELDS['observer']})") from None
    lqr = lqr_gains(K_lqr, mass.shape)
    eig_empc = _sorted_eigs(closed_loop_matrix(A, B, g.K, 1.0 + g.gamma, L))
    eig_lqr = _sorted_eigs(closed_loop_matrix(A, B, lqr.K, lqr.filter_pole, L))
    hz, zeta = modal(A_c)
    lash = lash_tables(config, J_w, gear_ratio)
    design = Design(
        mass=mass, gear_ratio=gear_ratio, J_w=J_w, A_c=A_c, B_c=B_c, A=A, B=B,
        F0=g.F0, K=g.K, alpha=g.alpha, gamma=g.gamma, L=L, observer_poles=poles,
        K_lqr=K_lqr, shuffle_hz=hz, damping_ratio=zeta,
        cl_eig_empc=eig_empc, cl_eig_lqr=eig_lqr,
        cl_radius_empc=np.abs(eig_empc[..., 0]), cl_radius_lqr=np.abs(eig_lqr[..., 0]),
        lash_gain=lash.lash_gain, lash_speed=lash.lash_speed, lash_rate=lash.lash_rate,
    )
    for field in TABLE_KEYS + RADIUS_KEYS:
        arr = getattr(design, field)
        bad = ~np.isfinite(arr)
        if np.any(bad):
            idx = np.unravel_index(int(np.argmax(bad)), bad.shape)[: mass.ndim]
            raise DesignError(
                f"design: {field} is not finite at {_point(mass, gear_ratio, idx)} (fields: {_FIELDS['result']})"
            )
    return design


def check_operating_point(config: Config, mass: float, gear_ratio: float) -> None:
    """Reject an operating point outside the configured grid ranges.

    Raises
    ------
    ConfigError
        Naming ``--mass`` or ``--gear`` and the allowed range.
    """
    for flag, value, axis, unit in (
        ("--mass", mass, config.grid.mass_values(), " kg"),
        ("--gear", gear_ratio, config.grid.gear_values(), ""),
    ):
        if not np.isfinite(value):
            raise ConfigError(f"{flag}: must be a finite number (got {value!r})")
        if not axis[0] <= value <= axis[-1]:
            raise ConfigError(
                f"{flag}: {value:g}{unit} is outside the configured grid range [{axis[0]:g}, {axis[-1]:g}]{unit}"
            )


def design_point(config: Config, mass: float | None = None, gear_ratio: float | None = None) -> Design:
    """Design at one operating point (defaults: nominal mass and gear ratio).

    Raises
    ------
    ConfigError
        Operating point outside the grid.
    DesignError
        See :func:`design_batch`.
    """
    mass = config.vehicle.mass_nominal if mass is None else float(mass)
    gear_ratio = config.vehicle.gear_ratio if gear_ratio is None else float(gear_ratio)
    check_operating_point(config, mass, gear_ratio)
    return design_batch(config, mass, gear_ratio)
