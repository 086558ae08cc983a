"""Closed loop of plant + observer + controller, for stability checks.

States ``z = [x (2), xh (2), u(k-1)]`` with the request and reference at
zero (the loop is linear, so stability does not depend on them):

    u      = -K xh + g u(k-1)           g = 1 + gamma (0 for LQR)
    x+     = A x + B u
    xh+    = Ao xh + Bo u + L C (x - xh)
    u(k)   = u

``Ao, Bo`` is the model inside the observer: the plant's own at a design
point, the interpolated tables between grid points, or the nominal model
when the plant is perturbed (robustness).
"""

from __future__ import annotations

import numpy as np

from calib.model import C_MEAS

__all__ = ["closed_loop_matrix", "spectral_radius"]


def closed_loop_matrix(A, B, K, g, L, A_obs=None, B_obs=None):
    """Closed-loop matrix (..., 5, 5) of the loop above.

    Parameters
    ----------
    A : ndarray, shape (..., 2, 2)
        Plant (the design model, or a perturbed one for robustness).
    B : ndarray, shape (..., 2)
    K : ndarray, shape (..., 2)
        Feedback gain on ``e = r - xh``.
    g : ndarray, shape (...)
        Filter pole ``1 + gamma``.
    L : ndarray, shape (..., 2)
        Observer gain (predictor form).
    A_obs, B_obs : ndarray, optional
        Model used by the observer; default ``A``, ``B``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    K = np.asarray(K, dtype=float)
    g = np.asarray(g, dtype=float)
    L = np.asarray(L, dtype=float)
    A_obs = A if A_obs is None else np.asarray(A_obs, dtype=float)
    B_obs = B if B_obs is None else np.asarray(B_obs, dtype=float)
    batch = np.broadcast_shapes(
        A.shape[:-2], B.shape[:-1], K.shape[:-1], g.shape, L.shape[:-1], A_obs.shape[:-2], B_obs.shape[:-1]
    )
    M = np.zeros(batch + (5, 5))
    BK = B[..., :, None] * K[..., None, :]
    BoK = B_obs[..., :, None] * K[..., None, :]
    LC = L[..., :, None] * C_MEAS
    M[..., 0:2, 0:2] = A
    M[..., 0:2, 2:4] = -BK
    M[..., 0:2, 4] = B * g[..., None]
    M[..., 2:4, 0:2] = LC
    M[..., 2:4, 2:4] = A_obs - BoK - LC
    M[..., 2:4, 4] = B_obs * g[..., None]
    M[..., 4, 2:4] = -K
    M[..., 4, 4] = g
    return M


def spectral_radius(M):
    """Largest eigenvalue modulus of each matrix in a batch."""
    return np.abs(np.linalg.eigvals(M)).max(axis=-1)
