"""Discrete LQR benchmark with the eMPC's Q and R (batched DARE).

The LQR minimises ``sum e' Q e + R u^2`` over an infinite horizon for the
same model, and runs through the same control law as the eMPC with
``1 + gamma = 0``: ``u = K_lqr (r - x)``.
"""

from __future__ import annotations

import numpy as np

from calib.errors import DesignError

__all__ = ["solve_dare", "dlqr_gain"]


def solve_dare(A, B, Q, R, *, tol=1e-14, max_iter=200):
    """Stabilising solution of the discrete algebraic Riccati equation.

    ``X = A' X A - A' X B (R + B' X B)^-1 B' X A + Q``, solved by the
    structure-preserving doubling algorithm, which is quadratically
    convergent and vectorises over a batch of small systems (scipy's
    ``solve_discrete_are`` handles one system per call).

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (..., n)
        Single input.
    Q : array_like, shape (n, n)
        Symmetric positive semi-definite.
    R : float
        Positive.
    tol : float
        Relative convergence tolerance on X.
    max_iter : int

    Returns
    -------
    X : ndarray, shape (..., n, n)

    Raises
    ------
    DesignError
        If the iteration does not converge (not stabilisable/detectable).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[-1]
    eye = np.eye(n)
    Ak = A.copy()
    Gk = np.einsum("...i,...j->...ij", B, B) / R
    Hk = np.broadcast_to(np.asarray(Q, dtype=float), A.shape).copy()
    for _ in range(max_iter):
        W = eye + Gk @ Hk
        WA = np.linalg.solve(W, Ak)
        WG = np.linalg.solve(W, Gk)
        At = np.swapaxes(Ak, -1, -2)
        H_next = Hk + At @ Hk @ WA
        Gk = Gk + Ak @ WG @ At
        Ak = Ak @ WA
        change = np.abs(H_next - Hk).max(axis=(-1, -2)) / np.maximum(np.abs(H_next).max(axis=(-1, -2)), 1e-300)
        Hk = H_next
        if not np.all(np.isfinite(Hk)):
            raise DesignError("LQR: Riccati iteration diverged (is (A, Q) detectable?)")
        if np.all(change <= tol):
            return 0.5 * (Hk + np.swapaxes(Hk, -1, -2))
    raise DesignError("LQR: Riccati iteration did not converge (is (A, B) stabilisable?)")


def dlqr_gain(A, B, Q, R):
    """LQR gain ``K = (R + B' X B)^-1 B' X A`` for ``u = -K x`` (= ``K e``).

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (..., n)
    Q : array_like, shape (n, n)
    R : float

    Returns
    -------
    K : ndarray, shape (..., n)
        N m per unit state.
    X : ndarray, shape (..., n, n)
        Riccati solution.
    """
    X = solve_dare(A, B, Q, R)
    BX = np.einsum("...i,...ij->...j", B, X)
    K = np.einsum("...j,...jk->...k", BX, A) / (R + np.einsum("...j,...j->...", BX, B))[..., None]
    return K, X
