"""Reduced two-state drivetrain model (thesis Eqs. 22-32).

States ``x = [theta_d, dtheta_d]``: the displacement (twist) angle on the wheel
side, ``theta_d = theta_m / i - theta_w`` (rad), and its rate (rad/s). Input:
motor torque ``u + d`` (N m). Measurement: ``y = omega_m / i - omega_w``
(rad/s). The load torque is neglected for design (Eq. 25 discussion).

Every function takes NumPy arrays of parameters and broadcasts over any
leading (batch) shape, so the same code designs one operating point or a
whole mass x gear-ratio grid.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

__all__ = [
    "continuous_plant",
    "discrete_plant",
    "load_inertia",
    "continuous_matrices",
    "discretize_zoh",
    "C_MEAS",
    "modal",
]

#: Measurement row of Eqs. 30/32: the torsion rate.
C_MEAS = np.array([0.0, 1.0])


def load_inertia(mass, J_w0, mass_nominal, wheel_radius):
    """Load inertia on the wheel side, ``J_w(m) = J_w0 + (m - m0) r_w^2``.

    Parameters
    ----------
    mass : array_like
        Vehicle mass, kg.
    J_w0 : float
        Load inertia at ``mass_nominal``, kg m^2.
    mass_nominal : float
        kg.
    wheel_radius : float
        m.

    Returns
    -------
    ndarray
        kg m^2.
    """
    return J_w0 + (np.asarray(mass, dtype=float) - mass_nominal) * wheel_radius**2


def continuous_matrices(J_m, J_w, k, c, i):
    """Continuous-time ``A_c`` (..., 2, 2) and ``B_c`` (..., 2) of Eqs. 27-28.

    Parameters
    ----------
    J_m : array_like
        Motor-side inertia, kg m^2.
    J_w : array_like
        Load inertia, kg m^2.
    k : array_like
        Shaft stiffness, N m/rad.
    c : array_like
        Shaft damping, N m s/rad.
    i : array_like
        Gear ratio, -.

    Returns
    -------
    A_c : ndarray, shape (..., 2, 2)
        1/s and 1/s^2 entries.
    B_c : ndarray, shape (..., 2)
        rad/s^2 per N m of motor torque.
    """
    J_m, J_w, k, c, i = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (J_m, J_w, k, c, i)))
    s = 1.0 / (i**2 * J_m) + 1.0 / J_w
    A = np.zeros(J_m.shape + (2, 2))
    A[..., 0, 1] = 1.0
    A[..., 1, 0] = -k * s
    A[..., 1, 1] = -c * s
    B = np.zeros(J_m.shape + (2,))
    B[..., 1] = 1.0 / (i * J_m)
    return A, B


def discretize_zoh(A_c, B_c, ts):
    """Exact zero-order-hold discretisation via the augmented matrix exponential.

    ``expm([[A_c, B_c], [0, 0]] ts) = [[A, B], [0, 1]]``, which is valid for
    singular ``A_c`` too (unlike ``A_c^-1 (A - I) B_c`` of Eq. 31).

    Parameters
    ----------
    A_c : ndarray, shape (..., n, n)
    B_c : ndarray, shape (..., n)
    ts : float
        Sample time, s.

    Returns
    -------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (..., n)
    """
    A_c = np.asarray(A_c, dtype=float)
    B_c = np.asarray(B_c, dtype=float)
    n = A_c.shape[-1]
    M = np.zeros(A_c.shape[:-2] + (n + 1, n + 1))
    M[..., :n, :n] = A_c * ts
    M[..., :n, n] = B_c * ts
    E = expm(M)
    return E[..., :n, :n].copy(), E[..., :n, n].copy()


def modal(A_c):
    """Natural frequency and damping ratio of the shuffle mode.

    Parameters
    ----------
    A_c : ndarray, shape (..., 2, 2)
        Continuous-time matrix of :func:`continuous_matrices`.

    Returns
    -------
    shuffle_hz : ndarray
        Undamped natural frequency ``sqrt(-A_c[1,0]) / (2 pi)``, Hz.
    damping_ratio : ndarray
        ``-A_c[1,1] / (2 sqrt(-A_c[1,0]))``, -.
    """
    A_c = np.asarray(A_c, dtype=float)
    wn = np.sqrt(-A_c[..., 1, 0])
    return wn / (2.0 * np.pi), -A_c[..., 1, 1] / (2.0 * wn)


def continuous_plant(config, mass, gear_ratio, k_scale=1.0, c_scale=1.0):
    """Load inertia and continuous model of a config's drivetrain.

    Parameters
    ----------
    config : Config
    mass : array_like
        Vehicle mass, kg.
    gear_ratio : array_like
    k_scale, c_scale : array_like
        Factors on the shaft stiffness and damping (robustness studies).

    Returns
    -------
    J_w : ndarray
        kg m^2.
    A_c, B_c : ndarray
        See :func:`continuous_matrices`.
    """
    v = config.vehicle
    J_w = load_inertia(mass, v.J_w0, v.mass_nominal, v.wheel_radius)
    A_c, B_c = continuous_matrices(v.J_m, J_w, v.k * np.asarray(k_scale), v.c * np.asarray(c_scale), gear_ratio)
    return J_w, A_c, B_c


def discrete_plant(config, mass, gear_ratio, k_scale=1.0, c_scale=1.0):
    """Exact discrete model ``A`` (..., 2, 2), ``B`` (..., 2); arguments as
    :func:`continuous_plant`."""
    _, A_c, B_c = continuous_plant(config, mass, gear_ratio, k_scale, c_scale)
    return discretize_zoh(A_c, B_c, config.controller.ts)
