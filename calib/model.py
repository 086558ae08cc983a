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

__all__ = [
    "continuous_plant",
    "discrete_plant",
    "load_inertia",
    "continuous_matrices",
    "discretize_zoh",
    "expm_batch",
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
    E = expm_batch(M)
    return E[..., :n, :n].copy(), E[..., :n, n].copy()


#: Pade approximants of exp used by :func:`expm_batch` (Al-Mohy and Higham
#: 2009, Table 3.1 and Eq. 3.4): per degree m, the bound ``theta_m`` on the
#: matrix's scaled powers, the coefficients b_0 ... b_m, and
#: ``|c_{2m+1}|``, the leading coefficient of the backward-error series
#: (for the overscaling correction ``ell``).
_PADE = {
    3: (1.495585217958292e-2, (120.0, 60.0, 12.0, 1.0), 1.0 / 100800.0),
    5: (2.539398330063230e-1, (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0), 1.0 / 10059033600.0),
    7: (9.504178996162932e-1, (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
        1.0 / 4487938430976000.0),
    9: (2.097847961257068, (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0,
                            110880.0, 3960.0, 90.0, 1.0), 1.0 / 5914384781877411840000.0),
    13: (4.25, (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
                129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
                40840800.0, 960960.0, 16380.0, 182.0, 1.0), 1.0 / 113250775606021113483283660800000000.0),
}
_UNIT_ROUNDOFF = 2.0 ** -53


def _norm1(X):
    """1-norm (largest column sum of magnitudes) of every matrix of a stack."""
    return np.abs(X).sum(axis=-2).max(axis=-1)


def _ell(log2_abs_power_norm, norm, m):
    """Al-Mohy and Higham's ``ell(A, m)``: extra squarings so that the
    backward error of degree m stays below the unit roundoff, from
    ``log2 ||(|A|)^(2m+1)||_1`` and ``||A||_1`` (logarithms: no overflow)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        log2_alpha = np.log2(_PADE[m][2]) + log2_abs_power_norm - np.log2(norm)
        ell = np.ceil((log2_alpha - np.log2(_UNIT_ROUNDOFF)) / (2 * m))
    return np.where(norm > 0, np.nan_to_num(np.maximum(ell, 0.0), nan=0.0, posinf=1000.0), 0.0)


def _pade(m, X, X2, X4, X6):
    """``r_m(X) = I + 2 (V - U)^-1 U`` of the degree-m approximant, for a stack."""
    b = _PADE[m][1]
    eye = np.eye(X.shape[-1])
    if m == 13:
        U = X @ (X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2) + b[7] * X6 + b[5] * X4 + b[3] * X2 + b[1] * eye)
        V = X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2) + b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * eye
    else:
        powers = (eye, X2, X4, X6, X4 @ X4)[: m // 2 + 1]
        U = X @ sum(b[2 * j + 1] * P for j, P in enumerate(powers))
        V = sum(b[2 * j] * P for j, P in enumerate(powers))
    # U and V - U are polynomials in X, so they commute: (V - U)^-1 U is also
    # U (V - U)^-1, solved from the LU factors of (V - U)^T, as scipy does.
    # Row pivoting on V - U itself loses the small entries (B[0] of the
    # augmented model, 1e-5 of the largest) to 1e-14 of their value; with
    # the transpose they keep their own last digit.
    T = lambda Z: np.swapaxes(Z, -1, -2)  # noqa: E731
    return eye + 2.0 * T(np.linalg.solve(T(V - U), T(U)))


def expm_batch(M):
    """Matrix exponential of every matrix of a stack, in one batched computation.

    The scaling and squaring algorithm of Al-Mohy and Higham (2009,
    Algorithm 3.1), which ``scipy.linalg.expm`` runs one matrix at a time in
    a Python loop (10^4 small matrices for a 100 x 100 sweep): per matrix,
    the Pade degree m (3, 5, 7, 9 or 13) and the scaling ``2^-s`` are chosen
    from the norms of its powers (``||X^k||^(1/k)``, so a badly scaled
    matrix such as the augmented drivetrain model, entries 0.01 and 17, is
    not over-scaled) with the correction ``ell`` that keeps the backward
    error below the unit roundoff; each degree is then evaluated for all the
    matrices that chose it with stacked products and one stacked solve, as
    ``I + 2 (V - U)^-1 U``, and each result is squared its own ``s`` times.
    Diagonal matrices get ``exp`` of the diagonal. ``tests/test_model.py``
    compares the results with ``scipy.linalg.expm`` on the design's matrices
    (every entry within 1e-14 of its table's scale) and with 40-digit
    ``mpmath.expm`` on random ones (within 20 unit roundoffs times the norm).

    Parameters
    ----------
    M : array_like, shape (..., n, n)

    Returns
    -------
    ndarray, shape (..., n, n)
        ``expm(M)``; NaN for a matrix with a non-finite entry.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise ValueError(f"expm_batch: a stack of square matrices is needed (got shape {M.shape})")
    shape, n = M.shape, M.shape[-1]
    X = M.reshape((-1, n, n))
    if X.shape[0] == 0:
        return np.empty(shape)
    finite = np.isfinite(X).all(axis=(-2, -1))
    X = np.where(finite[:, None, None], X, 0.0)
    absX = np.abs(X)
    norm = _norm1(X)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # a huge matrix: s follows its norm
        X2 = X @ X
        X4 = X2 @ X2
        X6 = X4 @ X2
        d4, d6 = _norm1(X4) ** 0.25, _norm1(X6) ** (1 / 6)
        d8, d10 = _norm1(X4 @ X4) ** 0.125, _norm1(X4 @ X6) ** 0.1
        # log2 ||(|X|)^k||_1, k = 7, 11, 15, 19, 27: a row of ones through powers of
        # |X| (its largest entry is the 1-norm, exactly, as |X| >= 0)
        P2 = absX @ absX
        P4 = P2 @ P2
        w = np.ones((X.shape[0], 1, n)) @ absX @ P2 @ P4
        log2_abs = {}
        for m in (3, 5, 7, 9):
            log2_abs[m] = np.log2(w.max(axis=(-2, -1)))
            w = w @ P4
        log2_abs[13] = np.log2((w @ P4).max(axis=(-2, -1)))  # w is |X|^23 here
    eta1, eta2 = np.maximum(d4, d6), np.maximum(d6, d8)
    degree = np.full(X.shape[0], 13)
    for m, eta in ((9, eta2), (7, eta2), (5, eta1), (3, eta1)):  # the lowest degree that suffices wins
        ok = (eta < _PADE[m][0]) & (_ell(log2_abs[m], norm, m) == 0)
        degree = np.where(ok, m, degree)
    with np.errstate(divide="ignore", invalid="ignore"):
        eta = np.minimum(eta2, np.maximum(d8, d10))
        eta = np.where(np.isfinite(eta), eta, norm)  # powers that overflow: the 1-norm bounds them
        s = np.where(eta > 0, np.clip(np.ceil(np.log2(eta / _PADE[13][0])), 0.0, 1000.0), 0.0)
    # ell of the scaled matrix 2^-s X: its |.|^27 norm is 2^(-27 s) that of X, its norm 2^-s
    ell = _ell(log2_abs[13] - 26.0 * s, norm, 13)
    s = np.where(degree == 13, np.minimum(s + ell, 1000.0), 0.0).astype(np.int64)
    E = np.empty_like(X)
    for m in np.unique(degree):
        i = degree == m
        c = np.ldexp(1.0, -s[i])[:, None, None]
        E[i] = _pade(int(m), X[i] * c, X2[i] * c**2, X4[i] * c**4, X6[i] * c**6)
    for k in range(int(s.max())):
        E = np.where((s > k)[:, None, None], E @ E, E)
    diagonal = ~(X * (1.0 - np.eye(n))).any(axis=(-2, -1))
    if diagonal.any():
        E[diagonal] = np.eye(n) * np.exp(np.diagonal(X[diagonal], axis1=-2, axis2=-1))[:, None, :]
    return np.where(finite[:, None, None], E, np.nan).reshape(shape)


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
