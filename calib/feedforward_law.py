"""A compact feedforward law fitted to the optimal control problem in contact (issue 27, item 2).

The law: the rate limiter of Eq. 21 followed by a causal FIR filter of
``n`` taps on its output (taps summing to 1, so every steady state is the
rate limiter's)::

    d_ff(k) = sum_j w_j rl(k - j),      sum_j w_j = 1

with one tap set per grid point (mass x gear) and controller. A filter
of the rate limiter keeps its scaling with the request (the ramp's slope
``K_ff sqrt(|d|)``) and acts on any request signal, not only on steps.

The fit is the optimal control problem of :mod:`calib.feedforward_ocp`
restricted to the law: the taps minimise the summed jerk energy of a set
of training steps, each normalised by the rate limiter's own, subject to
the shaft torque being within ``BAND_SHARE`` of the settling band at the
rate limiter's own shaft time to demand on every step (so the law is no
slower than the rate limiter it replaces)::

    minimise   sum_s  ||J_s w||^2 / ||j_s(rl)||^2
    subject to |S_s w - T_s*| <= BAND_SHARE band_s   at t_d,s (every s),   sum w = 1

``J_s w`` and ``S_s w`` are linear in the taps because, in contact, the
loop is linear: :class:`ContactModel` is the drivetrain on a stop
(the road load linearised at the start speed), the jerk metric's filter
and, with the eMPC, the ECU's observer, gain and filter, discretised
exactly (ZOH per sample, :data:`~calib.feedforward_ocp.SUBSTEPS`
sub-steps). It is a quadratic programme of ``n`` variables (DAQP
through CasADi), milliseconds per grid point. :func:`step_optimum` is the
same problem with the whole profile free (the per-step optimum the law is
compared with on held-out steps).

Steps that cross the gap are not in the training set: through the gap the
loop is not linear and no fixed filter of the request can time a
traversal; ``empc_lash`` has its own traversal law for those.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from calib.feedforward_ocp import BAND_SHARE, SUBSTEPS, TAIL, Drivetrain, EcuLaw, jerk_sos

#: Taps of the law (10 ms apart at the default sample time).
TAPS = 12
#: Training steps (d0, d1) as shares of the motor's largest torque, in contact from a settled start.
TRAIN_STEPS = ((0.04, 0.16), (0.04, 0.48), (0.16, 0.64), (0.48, 0.12), (0.64, 0.24), (0.8, 0.08))
#: Held-out steps (sizes and start torques not in the training set).
HELD_OUT_STEPS = ((0.08, 0.32), (0.12, 0.8), (0.6, 0.2), (0.32, 0.04))
#: Window of each step, s (the metric's event window).
WINDOW = 3.0
#: Start speed of the steps, m/s.
START_SPEED = 5.0
#: Settling band of the shaft time to demand: share of the step, least N m (the metric's).
BAND_REL, BAND_MIN = 0.05, 10.0


#: Weight of the law's torque rate against its jerk, (m/s^3)^2 s per (N m)^2 per sample, relative to
#: the rate limiter's jerk energy: keeps the taps from trading large opposite
#: swings for a little jerk (such taps amplify any model error).
RATE_WEIGHT = 1e-3


def _load_slope(p: Drivetrain, omega_w: float) -> float:
    """dT_l / domega_w at ``omega_w`` (N m s/rad), of the road load of :func:`calib.feedforward_ocp._model`."""
    v = p.r_w * omega_w
    s = np.sqrt(v * v + 1e-4)
    return p.r_w * p.r_w * (p.roll * 10.0 / np.cosh(v / 0.1) ** 2 + p.drag * (s + v * v / s))


@dataclass(frozen=True)
class ContactModel:
    """The loop in contact, linear in deviations from a settled start.

    State per sample ``[theta, omega_m, omega_w, z0, z1, xh0, xh1, u_prev]``
    (deviations; the last three only with ``ecu``). Outputs per sub-step:
    the filtered acceleration (m/s^2) and the shaft torque minus its demand
    ``a_dem d + b_dem T_l`` for ``d`` = 0 (N m).
    """

    p: Drivetrain
    ts: float
    omega_w: float
    ecu: Optional[EcuLaw] = None

    def _plant(self):
        from scipy.linalg import expm

        p, h = self.p, self.ts / SUBSTEPS
        ell = _load_slope(p, self.omega_w)
        # x = [theta, omega_m, omega_w]; T_s = k theta + c (omega_m / i - omega_w)
        ts_row = np.array([p.k, p.c / p.i, -p.c])
        Ac = np.array([[0.0, 1.0 / p.i, -1.0],
                       -ts_row / (p.i * p.J_m),
                       (ts_row - np.array([0.0, 0.0, ell])) / p.J_w])
        Bc = np.array([0.0, 1.0 / p.J_m, 0.0])
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = Ac * h, Bc * h
        E = expm(M)
        acc_row = p.r_w * (ts_row - np.array([0.0, 0.0, ell])) / p.J_w
        a_dem, b_dem = p.demand_coefficients()
        dem_row = ts_row - b_dem * np.array([0.0, 0.0, ell])
        return E[:3, :3], E[:3, 3], acc_row, dem_row, a_dem

    def simulate(self, V: np.ndarray):
        """Responses to feedforward deviations ``V`` (samples, columns), N m.

        Returns ``(acc_f, shaft, torque)``: the filtered acceleration (m/s^2)
        and the shaft torque minus the road load's share of the demand
        ``b_dem T_l`` (N m; subtract ``a_dem d1`` for a step's error), each
        ``(samples SUBSTEPS, columns)`` at the end of every sub-step, and the
        motor torque per sample ``(samples, columns)`` (N m).
        """
        Ad, Bd, acc_row, dem_row, _ = self._plant()
        b0, b1, b2, _, a1, a2 = jerk_sos(self.ts / SUBSTEPS)
        V = np.atleast_2d(np.asarray(V, dtype=float).T).T
        n, m = V.shape
        x = np.zeros((3, m))
        z = np.zeros((2, m))
        xh, u_prev = np.zeros((2, m)), np.zeros(m)
        e = self.ecu
        acc, err, torque = np.empty((n * SUBSTEPS, m)), np.empty((n * SUBSTEPS, m)), np.empty((n, m))
        for k in range(n):
            v = V[k]
            if e is None:
                T = v
            else:
                u = e.K[0] * (e.F0[0] * v - xh[0]) + e.K[1] * (e.F0[1] * v - xh[1]) + (1 + e.gamma) * u_prev
                T = v + u
                innov = (x[1] / self.p.i - x[2]) - xh[1]
                xh = np.stack([e.A[0, 0] * xh[0] + e.A[0, 1] * xh[1] + e.B[0] * T + e.L[0] * innov,
                               e.A[1, 0] * xh[0] + e.A[1, 1] * xh[1] + e.B[1] * T + e.L[1] * innov])
                u_prev = u
            torque[k] = T
            for s in range(SUBSTEPS):
                x = Ad @ x + np.outer(Bd, T)
                a = acc_row @ x
                y = b0 * a + z[0]
                z = np.stack([b1 * a - a1 * y + z[1], b2 * a - a2 * y])
                acc[k * SUBSTEPS + s] = y
                err[k * SUBSTEPS + s] = dem_row @ x
        return acc, err, torque


def jerk_of(acc: np.ndarray, h: float) -> np.ndarray:
    """The metric's jerk of a filtered acceleration (``np.gradient`` along the rows), m/s^3."""
    return np.gradient(acc, h, axis=0)


def rate_limited(d0: float, d1: float, K_ff: float, d_min: float, ts: float, n: int) -> np.ndarray:
    """The rate limiter's output (N m) for a request step d0 -> d1 at sample 0, ``n`` samples."""
    slope = K_ff * np.sqrt(max(abs(d1), d_min)) * ts
    k = np.arange(1, n + 1)
    return d0 + np.sign(d1 - d0) * np.minimum(slope * k, abs(d1 - d0))


def fir(taps: np.ndarray, x: np.ndarray, x0: float) -> np.ndarray:
    """``sum_j taps_j x(k - j)`` with ``x = x0`` before sample 0 (rows of ``x``)."""
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    for j, w in enumerate(taps):
        out += w * np.concatenate([np.full(j, x0), x[:x.size - j]])
    return out


@dataclass
class StepCase:
    """One step on the linear model: what the QP needs and the rate limiter's figures."""

    d0: float
    d1: float
    rl: np.ndarray          # rate-limiter output, N m per sample
    t_d: float              # the rate limiter's shaft time to demand on the model, s
    entry: int              # sub-step row of t_d
    band: float             # settling band, N m
    jerk_rl: float          # the rate limiter's jerk energy (sum j^2 h), (m/s^3)^2 s


def step_case(model: ContactModel, d0: float, d1: float, K_ff: float, d_min: float) -> StepCase:
    """The rate limiter's run of ``d0 -> d1`` on ``model``: its shaft time to demand and jerk energy."""
    ts, h = model.ts, model.ts / SUBSTEPS
    n = int(round(WINDOW / ts))
    rl = rate_limited(d0, d1, K_ff, d_min, ts, n)
    acc, err, _ = model.simulate((rl - d0)[:, None])
    a_dem = model._plant()[4]
    e = err[:, 0] - a_dem * (d1 - d0)
    band = max(BAND_REL * abs(a_dem * (d1 - d0)), BAND_MIN)
    inside = np.nonzero(np.abs(e) <= band)[0]
    if not inside.size:
        raise ValueError(f"feedforward fit: the rate limiter never reaches the demand of {d0:g} -> {d1:g} N m "
                         f"within {WINDOW:g} s")
    j = jerk_of(acc[:, 0], h)
    return StepCase(d0, d1, rl, (inside[0] + 1) * h, int(inside[0]), band, float(np.sum(j * j) * h))


def _qp(H, g, A, lba, uba):
    import casadi as ca

    H = 0.5 * (H + H.T) + 1e-10 * np.trace(H) / H.shape[0] * np.eye(H.shape[0])
    # DAQP: a dense active-set solver for small QPs, silent (qpOASES prints a banner).
    S = ca.conic("law", "daqp", {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()},
                 {"error_on_fail": False})
    r = S(h=ca.DM(H), g=ca.DM(g), a=ca.DM(A), lba=ca.DM(lba), uba=ca.DM(uba))
    return np.array(r["x"]).ravel(), bool(S.stats()["success"])


def fit_taps(model: ContactModel, cases, torque_limits, ntaps: int = TAPS):
    """The law's taps for ``cases`` (list of :class:`StepCase`): the QP of the module docstring,
    with the motor torque within ``torque_limits`` (N m) on every step.

    Returns ``(taps, success)``.
    """
    h = model.ts / SUBSTEPS
    a_dem = model._plant()[4]
    H, g, rows, lo, hi = np.zeros((ntaps, ntaps)), np.zeros(ntaps), [], [], []
    for c in cases:
        cols = np.stack([fir(np.eye(ntaps)[j], c.rl - c.d0, 0.0) for j in range(ntaps)], 1)
        acc, err, torque = model.simulate(cols)
        J = jerk_of(acc, h)
        dv = np.diff(np.vstack([np.zeros((1, ntaps)), cols]), axis=0)
        H += 2.0 * h * J.T @ J / c.jerk_rl + 2.0 * RATE_WEIGHT * model.ts * dv.T @ dv / c.jerk_rl
        rows.append(torque)
        lo.append(np.full(torque.shape[0], torque_limits[0] - c.d0))
        hi.append(np.full(torque.shape[0], torque_limits[1] - c.d0))
        rows.append(err[c.entry][None, :])  # shaft torque minus the road load's share of the demand
        target = a_dem * (c.d1 - c.d0)
        lo.append([target - BAND_SHARE * c.band])
        hi.append([target + BAND_SHARE * c.band])
    rows.append(np.ones((1, ntaps)))
    lo.append([1.0])
    hi.append([1.0])
    return _qp(H, g, np.vstack(rows), np.concatenate(lo), np.concatenate(hi))


def step_optimum(model: ContactModel, case: StepCase, torque_limits, horizon: float = 1.5):
    """The whole profile free (at ``d1`` after ``horizon`` s): the per-step optimum, N m per sample,
    with the motor torque within ``torque_limits`` (N m).

    Returns ``(d_ff, success)``.
    """
    h = model.ts / SUBSTEPS
    n = case.rl.size
    nf = int(round(horizon / model.ts)) - TAIL
    a_dem = model._plant()[4]
    cols = np.zeros((n, nf + 1))
    cols[np.arange(nf), np.arange(nf)] = 1.0
    cols[nf:, nf] = case.d1 - case.d0
    acc, err, torque = model.simulate(cols)
    J = jerk_of(acc, h)
    Jv, Jt = J[:, :nf], J[:, nf]
    D = np.eye(nf) - np.eye(nf, k=-1)
    reg = 1e-6 * np.trace(Jv.T @ Jv) / nf
    H = 2.0 * h * (Jv.T @ Jv) + 2.0 * reg * (D.T @ D)
    last = np.zeros(nf)
    last[-1] = 1.0
    g = 2.0 * h * Jv.T @ Jt - 2.0 * reg * (case.d1 - case.d0) * last
    target = a_dem * (case.d1 - case.d0)
    r = err[case.entry]
    A = np.vstack([r[None, :nf], torque[:, :nf]])
    lba = np.concatenate([[target - r[nf] - BAND_SHARE * case.band], torque_limits[0] - case.d0 - torque[:, nf]])
    uba = np.concatenate([[target - r[nf] + BAND_SHARE * case.band], torque_limits[1] - case.d0 - torque[:, nf]])
    x, ok = _qp(H, g, A, lba, uba)
    return case.d0 + np.concatenate([x, np.full(n - nf, case.d1 - case.d0)]), ok


def model_jerk(model: ContactModel, case: StepCase, d_ff: np.ndarray) -> float:
    """Jerk energy of a profile on the model, as a share of the rate limiter's (-)."""
    acc, _, _ = model.simulate((np.asarray(d_ff, dtype=float) - case.d0)[:, None])
    j = jerk_of(acc[:, 0], model.ts / SUBSTEPS)
    return float(np.sum(j * j) * model.ts / SUBSTEPS / case.jerk_rl)
