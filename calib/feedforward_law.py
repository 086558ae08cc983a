"""A compact feedforward law fitted to the optimal control problem in contact (issue 27, item 2).

The law, per request class: a rate limiter of its own slope ``s K_ff
sqrt(|d|)`` followed by a causal FIR filter of ``n`` taps on its output
(taps summing to 1, so every steady state is the rate limiter's)::

    d_ff(k) = sum_j w_j rl_s(k - j),      sum_j w_j = 1

with one slope factor ``s`` and tap set ``w`` per grid point (mass x
gear), controller and class. The class of a step is the rate limiter's
ramp duration ``|d1 - d0| / (K_ff sqrt(max(|d1|, d_min)))`` in shuffle
periods (:data:`CLASS_BOUNDS`): the best filter of a short ramp is not the
best of a long one. A filter of a rate limiter keeps its scaling with the
request and acts on any request signal, not only on steps.

The fit is the optimal control problem of :mod:`calib.feedforward_ocp`
restricted to the law. For each slope factor of :data:`SLOPE_FACTORS`
the taps minimise the summed jerk energy of the class's training steps,
each normalised by the rate limiter's own (at ``K_ff``), subject to the
shaft torque being within ``BAND_SHARE`` of the settling band at that rate
limiter's shaft time to demand (the metric's definition: the first entry)
and the motor torque within its limits, on every step (:func:`fit_taps`)::

    minimise   sum_s ( ||J_s w||^2 + w_R ||diff(d_ff,s)||^2 ) / E_s
    subject to |S_s w - T_s*| <= BAND_SHARE band_s   at t_d,s,   T_min <= T_m,s <= T_max,
               sum w = 1,   lo <= w_0 + ... + w_j <= hi   (j < n - 1)

and the factor with the least cost is kept (:func:`fit_law`). The last
constraint bounds the filter's step response by :data:`STEP_RESPONSE`:
without it the best taps are a derivative-like filter (sum |w| up to 86
at the built-in van's nominal point), which multiplies a request step the
rate limiter passes unlimited (smaller than one sample's slope) up to 16
times. ``J_s w``
and ``S_s w`` are linear in the taps because, in contact, the loop is
linear: :class:`ContactModel` is the drivetrain on a stop (the road load
linearised at the start speed), the jerk metric's filter and, with the
eMPC, the ECU's observer, gain and filter, discretised exactly (ZOH per
sample, :data:`~calib.feedforward_ocp.SUBSTEPS` sub-steps). Each fit is a
quadratic programme of ``n`` variables (DAQP through CasADi).
:func:`step_optimum` is the same problem with the whole profile free (the
per-step optimum the law is compared with on held-out steps).

Steps that cross the gap are not in the training set: through the gap the
loop is not linear and no fixed filter of the request can time a
traversal; ``empc_lash`` has its own traversal law for those.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from calib.feedforward_ocp import BAND_MIN, BAND_REL, BAND_SHARE, SUBSTEPS, TAIL, Drivetrain, EcuLaw, jerk_sos

#: Taps of the law (10 ms apart at the default sample time).
TAPS = 12
#: Window of each step, s (the metric's event window).
WINDOW = 3.0
#: Start speed of the steps, m/s.
START_SPEED = 5.0


#: Weight of the law's torque rate against its jerk, (m/s^3)^2 s per (N m)^2 per sample, relative to
#: the rate limiter's jerk energy: keeps the taps from trading large opposite
#: swings for a little jerk (such taps amplify any model error).
RATE_WEIGHT = 1e-3
#: Bounds of the filter's step response (the taps' partial sums), as multiples of the step.
STEP_RESPONSE = (-0.25, 1.5)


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
    #: Pulse responses by length (``simulate``'s cache; not part of the model's identity).
    _pulses: dict = field(default_factory=dict, init=False, repr=False, compare=False)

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
        b_dem = p.demand_coefficients()[1]
        dem_row = ts_row - b_dem * np.array([0.0, 0.0, ell])
        return E[:3, :3], E[:3, 3], acc_row, dem_row

    def simulate(self, V: np.ndarray):
        """Responses to feedforward deviations ``V`` (samples, columns), N m: as
        :meth:`simulate_direct`, by convolution with the model's pulse response
        (the model is linear and time-invariant; cached per length).

        Each output sub-step is a causal convolution of ``V`` with one pulse
        response; all nine (four sub-steps of the acceleration and of the
        shaft torque, the motor torque) are done with one forward transform
        of ``V`` and the responses' transforms cached with the pulse.
        """
        from scipy import fft

        V = np.atleast_2d(np.asarray(V, dtype=float).T).T
        n = V.shape[0]
        cache = self._pulses
        if n not in cache:
            # Sub-step s of sample k: sum_j h[(k - j) SUBSTEPS + s] V[j], per response (n, 9).
            resp = self._pulse(n)
            nfft = fft.next_fast_len(2 * n - 1, real=True)
            cache[n] = (nfft, fft.rfft(resp, nfft, axis=0), resp)
        nfft, H, _ = cache[n]
        out = fft.irfft(H[:, :, None] * fft.rfft(V, nfft, axis=0)[:, None, :], nfft, axis=0)[:n]  # (n, 9, m)
        m = V.shape[1]
        acc = out[:, :SUBSTEPS].reshape(n * SUBSTEPS, m)
        err = out[:, SUBSTEPS:2 * SUBSTEPS].reshape(n * SUBSTEPS, m)
        return acc, err, out[:, 2 * SUBSTEPS]

    def _pulse(self, n: int) -> np.ndarray:
        """The responses to a unit pulse at sample 0, ``(n, 9)``: the filtered acceleration and the
        shaft output at each of the four sub-steps of every sample, then the motor torque. The
        recursion of :meth:`simulate_direct` for one column, in plain floats (a few ms instead of a
        NumPy call per operation; :meth:`simulate_direct` stays the reference it is tested against)."""
        Ad, Bd, acc_row, dem_row = (np.asarray(a, dtype=float).tolist() for a in self._plant())
        b0, b1, b2, _, a1, a2 = (float(c) for c in jerk_sos(self.ts / SUBSTEPS))
        e, i = self.ecu, float(self.p.i)
        if e is not None:
            K0, K1, F0, F1, g1 = float(e.K[0]), float(e.K[1]), float(e.F0[0]), float(e.F0[1]), 1.0 + float(e.gamma)
            (A00, A01), (A10, A11) = np.asarray(e.A, dtype=float).tolist()
            B0, B1, L0, L1 = float(e.B[0]), float(e.B[1]), float(e.L[0]), float(e.L[1])
        x0 = x1 = x2 = z0 = z1 = xh0 = xh1 = u_prev = 0.0
        out = np.empty((n, 2 * SUBSTEPS + 1))
        for k in range(n):
            v = 1.0 if k == 0 else 0.0
            if e is None:
                T = v
            else:
                u = K0 * (F0 * v - xh0) + K1 * (F1 * v - xh1) + g1 * u_prev
                T = v + u
                innov = (x1 / i - x2) - xh1
                xh0, xh1 = (A00 * xh0 + A01 * xh1 + B0 * T + L0 * innov,
                            A10 * xh0 + A11 * xh1 + B1 * T + L1 * innov)
                u_prev = u
            out[k, 2 * SUBSTEPS] = T
            for s in range(SUBSTEPS):
                x0, x1, x2 = (Ad[0][0] * x0 + Ad[0][1] * x1 + Ad[0][2] * x2 + Bd[0] * T,
                              Ad[1][0] * x0 + Ad[1][1] * x1 + Ad[1][2] * x2 + Bd[1] * T,
                              Ad[2][0] * x0 + Ad[2][1] * x1 + Ad[2][2] * x2 + Bd[2] * T)
                a = acc_row[0] * x0 + acc_row[1] * x1 + acc_row[2] * x2
                y = b0 * a + z0
                z0, z1 = b1 * a - a1 * y + z1, b2 * a - a2 * y
                out[k, s] = y
                out[k, SUBSTEPS + s] = dem_row[0] * x0 + dem_row[1] * x1 + dem_row[2] * x2
        return out

    def shaft_at(self, x: np.ndarray, row: int, ntaps: int) -> np.ndarray:
        """The shaft output of :meth:`simulate` at sub-step ``row`` for each of ``ntaps`` inputs, ``x``
        delayed by 0 .. ``ntaps - 1`` samples (:func:`_delays`), N m: one row of the QP, by direct
        sums over the pulse response instead of the whole run of every column."""
        x = np.asarray(x, dtype=float)
        n = x.size
        if n not in self._pulses:
            self.simulate(np.zeros((n, 1)))  # fills the cache
        resp = self._pulses[n][2]
        k, sub = divmod(int(row), SUBSTEPS)
        h = resp[:, SUBSTEPS + sub]  # the shaft response at this sub-step, per sample of delay
        out = np.zeros(ntaps)
        for t in range(min(ntaps, k + 1)):
            q = k - t  # y_t = sum_{i <= q} h[q - i] x[i]
            out[t] = np.dot(h[q::-1], x[:q + 1])
        return out

    def simulate_direct(self, V: np.ndarray):
        """Responses to feedforward deviations ``V`` (samples, columns), N m, step by step.

        Returns ``(acc_f, shaft, torque)``: the filtered acceleration (m/s^2)
        and the shaft torque minus the road load's share of the demand
        ``b_dem T_l`` (N m; subtract ``a_dem d1`` for a step's error), each
        ``(samples SUBSTEPS, columns)`` at the end of every sub-step, and the
        motor torque per sample ``(samples, columns)`` (N m).
        """
        Ad, Bd, acc_row, dem_row = self._plant()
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


def _delays(x: np.ndarray, ntaps: int) -> np.ndarray:
    """``(len(x), ntaps)``: column ``j`` is ``x`` delayed by ``j`` samples (zeros before), the response of
    :func:`fir` to a unit tap ``j`` with ``x0 = 0``."""
    x = np.asarray(x, dtype=float)
    out = np.zeros((x.size, ntaps))
    for j in range(ntaps):
        out[j:, j] = x[:x.size - j]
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
    a_dem = model.p.demand_coefficients()[0]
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
    Hd, Ad = ca.DM(H), ca.DM(A)  # built once: A holds a row per sample of every step
    S = ca.conic("law", "daqp", {"h": Hd.sparsity(), "a": Ad.sparsity()}, {"error_on_fail": False})
    r = S(h=Hd, g=ca.DM(g), a=Ad, lba=ca.DM(lba), uba=ca.DM(uba))
    return np.array(r["x"]).ravel(), bool(S.stats()["success"])


def fit_taps(model: ContactModel, cases, torque_limits, ntaps: int = TAPS, step_response=None,
             tap_bound=None, corners=()):
    """The law's taps for ``cases`` (list of :class:`StepCase`): the QP of the module docstring,
    with the motor torque within ``torque_limits`` (N m) on every step; ``tap_bound`` (optional,
    a positive number, else ValueError) bounds every tap's magnitude, and with it the filter's
    noise gain (its 2-norm is at most ``tap_bound sqrt(ntaps)``; below ``1 / ntaps`` no taps
    summing to 1 exist and the fit is infeasible). ``corners``: ``(model, cases)`` pairs of other
    plants (the verification box's corners) whose steps must also be within their settling band
    at their own rate limiter's shaft time to demand (so the law is no later there either); the
    cost stays ``model``'s.

    Returns ``(taps, success)``.
    """
    step_response = STEP_RESPONSE if step_response is None else step_response
    if tap_bound is not None and not (np.isfinite(tap_bound) and tap_bound > 0):
        raise ValueError(f"tap_bound must be a positive number (got {tap_bound!r})")
    h = model.ts / SUBSTEPS
    a_dem = model.p.demand_coefficients()[0]
    H, g, rows, lo, hi = np.zeros((ntaps, ntaps)), np.zeros(ntaps), [], [], []
    for c in cases:
        cols = _delays(c.rl - c.d0, ntaps)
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
    for cm, ccases in corners:
        ca_dem = cm.p.demand_coefficients()[0]
        for c in ccases:
            rows.append(cm.shaft_at(c.rl - c.d0, c.entry, ntaps)[None, :])
            target = ca_dem * (c.d1 - c.d0)
            lo.append([target - c.band])
            hi.append([target + c.band])
    rows.append(np.ones((1, ntaps)))
    lo.append([1.0])
    hi.append([1.0])
    # The filter's step response (partial sums of the taps) within STEP_RESPONSE: a request
    # step the rate limiter passes unlimited (smaller than one sample's slope) is never
    # multiplied by more than that (a derivative-like filter would amplify it many times).
    rows.append(np.tril(np.ones((ntaps, ntaps)))[:-1])
    lo.append(np.full(ntaps - 1, step_response[0]))
    hi.append(np.full(ntaps - 1, step_response[1]))
    if tap_bound is not None:
        rows.append(np.eye(ntaps))
        lo.append(np.full(ntaps, -float(tap_bound)))
        hi.append(np.full(ntaps, float(tap_bound)))
    return _qp(H, g, np.vstack(rows), np.concatenate(lo), np.concatenate(hi))


def step_optimum(model: ContactModel, case: StepCase, torque_limits, horizon: float = 1.5):
    """The whole profile free (at ``d1`` after ``horizon`` s): the per-step optimum, N m per sample,
    with the motor torque within ``torque_limits`` (N m).

    Returns ``(d_ff, success)``.
    """
    h = model.ts / SUBSTEPS
    n = case.rl.size
    nf = int(round(horizon / model.ts)) - TAIL
    a_dem = model.p.demand_coefficients()[0]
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


# ---- the law per request class -------------------------------------------------

#: Torque shares (of the motor's largest torque) whose ordered pairs are the steps of a fit.
STEP_SHARES = (0.04, 0.1, 0.2, 0.32, 0.48, 0.64, 0.8, 0.96)
#: Class bounds: the rate limiter's ramp duration in shuffle periods (short, medium, long).
CLASS_BOUNDS = (0.5, 1.0)
#: Slope factors of the law's own rate limiter (times K_ff) tried per class.
SLOPE_FACTORS = (0.7, 1.0, 1.4, 2.0, 2.8)


def shuffle_period(p: Drivetrain) -> float:
    """The undamped shuffle period in contact, s: ``2 pi / sqrt(k (1 / J_w + 1 / (i^2 J_m)))``."""
    return float(2.0 * np.pi / np.sqrt(p.k * (1.0 / p.J_w + 1.0 / (p.i * p.i * p.J_m))))


def ramp_periods(d0, d1, K_ff: float, d_min: float, period: float):
    """The rate limiter's ramp d0 -> d1 (N m; numbers or arrays) in shuffle periods:
    ``|d1 - d0| / (K_ff sqrt(max(|d1|, d_min))) / period``."""
    return np.abs(d1 - d0) / (K_ff * np.sqrt(np.maximum(np.abs(d1), d_min))) / period


def step_classes(d0, d1, K_ff: float, d_min: float, period: float, bounds=CLASS_BOUNDS) -> np.ndarray:
    """The class of each step d0 -> d1 (arrays, N m): 0 (shortest ramps) to ``len(bounds)``."""
    return np.searchsorted(bounds, ramp_periods(d0, d1, K_ff, d_min, period), side="right")


def step_class(d0: float, d1: float, K_ff: float, d_min: float, period: float, bounds=CLASS_BOUNDS) -> int:
    """The class of one step: 0 (shortest ramps) to ``len(bounds)``."""
    return int(step_classes(d0, d1, K_ff, d_min, period, bounds))


def class_steps(torque_max: float, K_ff: float, d_min: float, period: float, bounds=CLASS_BOUNDS):
    """Every ordered pair of :data:`STEP_SHARES` (N m), by class, split alternately (in order of the ramp's
    duration) into training and held-out steps: ``[(train, held_out), ...]`` one per class."""
    steps = [(a * torque_max, b * torque_max) for a in STEP_SHARES for b in STEP_SHARES if a != b]
    out = []
    for k in range(len(bounds) + 1):
        mine = sorted((s for s in steps if step_class(*s, K_ff, d_min, period, bounds) == k),
                      key=lambda s: (ramp_periods(*s, K_ff, d_min, period), s))
        out.append((mine[0::2], mine[1::2]))
    return out


@dataclass
class ClassLaw:
    """The law of one request class: its rate limiter's slope factor and FIR taps, and its figures on the
    model (jerk RMS as a multiple of the rate limiter's at ``K_ff``: ``train`` and ``held_out`` lists,
    ``optimum`` the per-step optimum of each held-out step)."""

    slope: float
    taps: np.ndarray
    train: list
    held_out: list
    optimum: list


def _slope_cases(model, steps, K_ff, d_min, slope, refs=None):
    """Step cases whose profile is the law's rate limiter (``slope K_ff``) but whose time to demand,
    band and reference jerk are the rate limiter's at ``K_ff`` (``refs``: those cases, if computed)."""
    refs = [step_case(model, d0, d1, K_ff, d_min) for d0, d1 in steps] if refs is None else refs
    return [replace(ref, rl=rate_limited(ref.d0, ref.d1, K_ff * slope, d_min, model.ts, ref.rl.size)) for ref in refs]


def rate_limiter_law(ntaps: int = TAPS) -> ClassLaw:
    """The rate limiter itself as a law: slope factor 1 and one unit tap (no figures)."""
    taps = np.zeros(ntaps)
    taps[0] = 1.0
    return ClassLaw(1.0, taps, [], [], [])


def law_profile(law: ClassLaw, d0: float, d1: float, K_ff: float, d_min: float, ts: float, n: int) -> np.ndarray:
    """The law's d_ff (N m per sample) for a request step d0 -> d1 at sample 0."""
    return d0 + fir(law.taps, rate_limited(d0, d1, K_ff * law.slope, d_min, ts, n) - d0, 0.0)


def fit_law(model: ContactModel, K_ff: float, d_min: float, torque_limits, ntaps: int = TAPS,
            bounds=CLASS_BOUNDS, slopes=SLOPE_FACTORS, optimum: bool = True, step_response=None,
            tap_bound=None, strict: bool = True, corners=()):
    """The law of every class at one grid point: for each slope factor the taps of :func:`fit_taps` on
    the class's training steps, the factor with the least training cost kept.

    Returns a list of :class:`ClassLaw`, one per class (``optimum``: also solve the held-out steps'
    per-step optima). ``step_response`` and ``tap_bound``: as :func:`fit_taps`. When no slope factor
    gives a feasible fit of a class (or the class has no training step), ``strict`` raises
    ValueError, else that class's entry is None. ``corners``: other plants' contact models (the
    verification box's corners), on which the training steps must reach their demand no later
    than the rate limiter does there (:func:`fit_taps`).
    """
    period = shuffle_period(model.p)
    laws = []
    for k, (train, held) in enumerate(class_steps(torque_limits[1], K_ff, d_min, period, bounds)):
        best = None
        try:
            refs = [step_case(model, d0, d1, K_ff, d_min) for d0, d1 in train]  # the same for every slope
            corner_refs = [(cm, [step_case(cm, d0, d1, K_ff, d_min) for d0, d1 in train]) for cm in corners]
            held_refs = [step_case(model, d0, d1, K_ff, d_min) for d0, d1 in held]
        except ValueError:  # the rate limiter itself never reaches a step's demand: nothing to hold the law to
            if strict:
                raise
            laws.append(None)
            continue
        for slope in slopes:
            cases = _slope_cases(model, train, K_ff, d_min, slope, refs)
            at_corners = [(cm, _slope_cases(cm, train, K_ff, d_min, slope, r)) for cm, r in corner_refs]
            taps, ok = fit_taps(model, cases, torque_limits, ntaps, step_response, tap_bound, at_corners)
            if not ok:
                continue
            cost = [model_jerk(model, c, c.d0 + fir(taps, c.rl - c.d0, 0.0)) for c in cases]
            if best is None or sum(cost) < sum(best[2]):
                best = (slope, taps, cost)
        if best is None or not train:
            if not strict:
                laws.append(None)
                continue
            raise ValueError(f"feedforward fit: no slope factor of {slopes} gives a feasible law for class {k}")
        slope, taps, cost = best
        law = ClassLaw(slope, taps, [float(np.sqrt(c)) for c in cost], [], [])
        for c in _slope_cases(model, held, K_ff, d_min, slope, held_refs):
            law.held_out.append(float(np.sqrt(model_jerk(model, c, c.d0 + fir(taps, c.rl - c.d0, 0.0)))))
            if optimum:
                # c's time, band and reference jerk are the rate limiter's at K_ff (only its rl is the law's).
                opt, ok = step_optimum(model, c, torque_limits)
                law.optimum.append(float(np.sqrt(model_jerk(model, c, opt))) if ok else float("nan"))
        laws.append(law)
    return laws
