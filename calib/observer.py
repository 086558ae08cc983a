"""Luenberger observer by pole placement, predictor form (thesis Eq. 45).

    xh(k+1) = A xh(k) + B (u(k) + d(k)) + L (y(k) - C xh(k))

The error dynamics are ``A - L C``. Tools that use the filter (current)
form ``xh(k|k) = xh(k|k-1) + M (y - C xh(k|k-1))`` have ``L = A M``: the
gains exported here are NOT filter-form gains.
"""

from __future__ import annotations

import numpy as np

from calib.errors import DesignError

__all__ = ["default_observer_poles", "place_observer"]


def default_observer_poles(A_c, ts, bandwidth_factor, damping):
    """Observer poles derived from the plant's shuffle mode.

    The continuous poles ``s = wn_o (-zeta +/- j sqrt(1 - zeta^2))`` with
    ``wn_o = bandwidth_factor * wn_plant`` are mapped by ``z = exp(s ts)``.

    Parameters
    ----------
    A_c : ndarray, shape (..., 2, 2)
        Continuous plant matrix.
    ts : float
        Sample time, s.
    bandwidth_factor : float
        Observer / plant natural frequency.
    damping : float
        Observer damping ratio in (0, 1].

    Returns
    -------
    ndarray, shape (..., 2), complex
    """
    wn = bandwidth_factor * np.sqrt(-np.asarray(A_c)[..., 1, 0])
    wd = wn * np.sqrt(max(1.0 - damping**2, 0.0))
    s = -damping * wn[..., None] + 1j * np.stack([wd, -wd], axis=-1)
    return np.exp(s * ts)


def place_observer(A, poles):
    """Observer gain L placing the eigenvalues of ``A - L C`` (C = [0, 1]).

    Ackermann's formula for the dual system, in closed form for n = 2:
    ``L = p(A) O^-1 e_2`` with ``O = [C; C A]`` and ``p`` the characteristic
    polynomial of the requested poles. O is solved against, not inverted.

    Parameters
    ----------
    A : ndarray, shape (..., 2, 2)
    poles : array_like, shape (..., 2)
        Requested poles (complex poles as a conjugate pair).

    Returns
    -------
    L : ndarray, shape (..., 2)

    Raises
    ------
    DesignError
        If (A, C) is unobservable at some point.
    """
    A = np.asarray(A, dtype=float)
    poles = np.asarray(poles, dtype=complex)
    a1 = -(poles[..., 0] + poles[..., 1]).real  # p(z) = z^2 + a1 z + a0
    a0 = (poles[..., 0] * poles[..., 1]).real
    eye = np.eye(2)
    pA = A @ A + a1[..., None, None] * A + a0[..., None, None] * eye
    O = np.zeros(A.shape)
    O[..., 0, 1] = 1.0
    O[..., 1, :] = A[..., 1, :]
    det = O[..., 0, 0] * O[..., 1, 1] - O[..., 0, 1] * O[..., 1, 0]
    if np.any(np.abs(det) <= 1e-14 * np.abs(A).max(axis=(-1, -2))):
        raise DesignError("observer: (A, C) is unobservable, the twist cannot be estimated from the torsion rate")
    v = np.linalg.solve(O, np.broadcast_to(np.array([0.0, 1.0]), A.shape[:-1])[..., None])[..., 0]
    return np.einsum("...ij,...j->...i", pA, v)
