"""Unconstrained explicit MPC in closed form (thesis Eqs. 33-44).

The optimal first move of the finite-horizon problem of Eq. 39 is

    u(k) = alpha d(k) + beta x(k) + (1 + gamma) u(k-1)            (Eq. 42)

which equals ``u(k) = K e(k) + (1 + gamma) u(k-1)`` with ``K = -beta``,
``e = r - x`` and ``r = F0 d``, ``F0 = (I - A)^-1 B`` (Eqs. 43-44).

All functions broadcast over leading batch dimensions of ``A`` and ``B``;
linear systems are solved, never inverted explicitly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["prediction_matrices", "reference_gain", "EmpcGains", "empc_gains"]


def prediction_matrices(A, B, Np, Nc):
    """Prediction matrices of Eq. 36, ``X = F x + G (u(k-1) + d) + H dU``.

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
        Discrete state matrix.
    B : ndarray, shape (..., n)
        Discrete input vector (single input).
    Np, Nc : int
        Prediction and control horizons, ``1 <= Nc <= Np``.

    Returns
    -------
    F : ndarray, shape (..., n Np, n)
        Stacked ``A^j``, j = 1..Np.
    G : ndarray, shape (..., n Np)
        Stacked ``S_j = (A^(j-1) + ... + I) B``.
    H : ndarray, shape (..., n Np, Nc)
        Block (j, m) is ``S_(j-m)`` for ``j > m`` and 0 otherwise
        (j = 1..Np, m = 0..Nc-1).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[-1]
    batch = A.shape[:-2]
    F = np.empty(batch + (Np, n, n))
    S = np.empty(batch + (Np, n))
    P = np.broadcast_to(np.eye(n), batch + (n, n)).copy()
    s = np.zeros(batch + (n,))
    for j in range(Np):
        s = s + np.einsum("...ij,...j->...i", P, B)  # S_(j+1) = S_j + A^j B
        P = P @ A                                    # A^(j+1)
        F[..., j, :, :] = P
        S[..., j, :] = s
    H = np.zeros(batch + (Np, n, Nc))
    for m in range(Nc):
        H[..., m:, :, m] = S[..., : Np - m, :]
    return (
        F.reshape(batch + (Np * n, n)),
        S.reshape(batch + (Np * n,)),
        H.reshape(batch + (Np * n, Nc)),
    )


def reference_gain(A, B):
    """Steady-state reference gain ``F0 = (I - A)^-1 B`` (Eq. 37), shape (..., n).

    ``r = F0 d`` is the twist and twist rate the reduced model settles to
    under a constant motor torque ``d`` (rad and rad/s per N m).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[-1]
    return np.linalg.solve(np.eye(n) - A, np.asarray(B, dtype=float)[..., None])[..., 0]


@dataclass(frozen=True)
class EmpcGains:
    """Closed-form eMPC gains (Eq. 42), each with the batch shape in front.

    Attributes
    ----------
    K : ndarray, shape (..., n)
        State-feedback gain on ``e = r - x``, N m/rad and N m s/rad.
    alpha : ndarray, shape (...)
        Gain on the request d, N m/N m.
    beta : ndarray, shape (..., n)
        Gain on the state, ``beta = -K``.
    gamma : ndarray, shape (...)
        Filter constant; the filter pole is ``1 + gamma``.
    F0 : ndarray, shape (..., n)
        Reference gain ``(I - A)^-1 B``.
    """

    K: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    F0: np.ndarray


def empc_gains(A, B, Np, Nc, Q, R):
    """Closed-form eMPC gains alpha, beta, gamma and K (Eqs. 40-44).

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (..., n)
    Np, Nc : int
        Horizons, samples.
    Q : array_like, shape (n, n)
        Weight on ``r - x`` at every predicted step 1..Np.
    R : float
        Weight on every move ``du(i)``, i = 0..Nc-1.

    Returns
    -------
    EmpcGains
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Q = np.asarray(Q, dtype=float)
    n = A.shape[-1]
    F, G, H = prediction_matrices(A, B, Np, Nc)
    F0 = reference_gain(A, B)
    Fr = np.tile(F0, Np)  # (..., n Np): F0 stacked Np times
    # Qbar H without forming the block diagonal: apply Q to each n-block.
    batch = A.shape[:-2]
    QH = np.einsum("ij,...pjm->...pim", Q, H.reshape(batch + (Np, n, Nc))).reshape(H.shape)
    hessian = np.einsum("...pi,...pj->...ij", H, QH) + R * np.eye(Nc)
    rhs = np.concatenate([F, G[..., None], Fr[..., None]], axis=-1)  # (..., nNp, n+2)
    Z = np.linalg.solve(hessian, np.einsum("...pi,...pj->...ij", QH, rhs))
    first = Z[..., 0, :]  # O (H'QH + R)^-1 H'Q [F, G, Fr]
    beta = -first[..., :n]
    gamma = -first[..., n]
    alpha = first[..., n + 1] - first[..., n]
    return EmpcGains(K=-beta, alpha=alpha, beta=beta, gamma=gamma, F0=F0)
