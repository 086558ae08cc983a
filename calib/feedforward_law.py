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

from dataclasses import dataclass, field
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
        """
        V = np.atleast_2d(np.asarray(V, dtype=float).T).T
        n = V.shape[0]
        cache = self._pulses
        if n not in cache:
            pulse = np.zeros((n, 1))
            pulse[0] = 1.0
            cache[n] = self.simulate_direct(pulse)
        acc1, err1, torque1 = cache[n]

        def conv(h, per):
            # Sub-step s of sample k: sum_j h[(k - j) per + s] V[j].
            hs = h[:, 0].reshape(n, per)
            out = np.empty((n, per, V.shape[1]))
            for s in range(per):
                out[:, s, :] = _causal_convolve(hs[:, s], V)
            return out.reshape(n * per, V.shape[1])

        return conv(acc1, SUBSTEPS), conv(err1, SUBSTEPS), conv(torque1, 1)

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


def _causal_convolve(h: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``y[k] = sum_{j <= k} h[k - j] V[j]`` for every column of ``V`` (the first ``len(h)`` rows)."""
    from scipy.signal import fftconvolve

    return fftconvolve(h[:, None], V, axes=0)[:V.shape[0]]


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
    S = ca.conic("law", "daqp", {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()},
                 {"error_on_fail": False})
    r = S(h=ca.DM(H), g=ca.DM(g), a=ca.DM(A), lba=ca.DM(lba), uba=ca.DM(uba))
    return np.array(r["x"]).ravel(), bool(S.stats()["success"])


def fit_taps(model: ContactModel, cases, torque_limits, ntaps: int = TAPS, step_response=None,
             tap_bound=None):
    """The law's taps for ``cases`` (list of :class:`StepCase`): the QP of the module docstring,
    with the motor torque within ``torque_limits`` (N m) on every step; ``tap_bound`` (optional,
    a positive number, else ValueError) bounds every tap's magnitude, and with it the filter's
    noise gain (its 2-norm is at most ``tap_bound sqrt(ntaps)``; below ``1 / ntaps`` no taps
    summing to 1 exist and the fit is infeasible).

    Returns ``(taps, success)``.
    """
    step_response = STEP_RESPONSE if step_response is None else step_response
    if tap_bound is not None and not (np.isfinite(tap_bound) and tap_bound > 0):
        raise ValueError(f"tap_bound must be a positive number (got {tap_bound!r})")
    h = model.ts / SUBSTEPS
    a_dem = model.p.demand_coefficients()[0]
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


def _slope_cases(model, steps, K_ff, d_min, slope):
    """Step cases whose profile is the law's rate limiter (``slope K_ff``) but whose time to demand,
    band and reference jerk are the rate limiter's at ``K_ff``."""
    out = []
    for d0, d1 in steps:
        ref = step_case(model, d0, d1, K_ff, d_min)
        ref.rl = rate_limited(d0, d1, K_ff * slope, d_min, model.ts, ref.rl.size)
        out.append(ref)
    return out


def law_profile(law: ClassLaw, d0: float, d1: float, K_ff: float, d_min: float, ts: float, n: int) -> np.ndarray:
    """The law's d_ff (N m per sample) for a request step d0 -> d1 at sample 0."""
    return d0 + fir(law.taps, rate_limited(d0, d1, K_ff * law.slope, d_min, ts, n) - d0, 0.0)


def fit_law(model: ContactModel, K_ff: float, d_min: float, torque_limits, ntaps: int = TAPS,
            bounds=CLASS_BOUNDS, slopes=SLOPE_FACTORS, optimum: bool = True, step_response=None,
            tap_bound=None, strict: bool = True):
    """The law of every class at one grid point: for each slope factor the taps of :func:`fit_taps` on
    the class's training steps, the factor with the least training cost kept.

    Returns a list of :class:`ClassLaw`, one per class (``optimum``: also solve the held-out steps'
    per-step optima). ``step_response`` and ``tap_bound``: as :func:`fit_taps`. When no slope factor
    gives a feasible fit of a class (or the class has no training step), ``strict`` raises
    ValueError, else that class's entry is None.
    """
    period = shuffle_period(model.p)
    laws = []
    for k, (train, held) in enumerate(class_steps(torque_limits[1], K_ff, d_min, period, bounds)):
        best = None
        for slope in slopes:
            cases = _slope_cases(model, train, K_ff, d_min, slope)
            taps, ok = fit_taps(model, cases, torque_limits, ntaps, step_response, tap_bound)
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
        for c in _slope_cases(model, held, K_ff, d_min, slope):
            law.held_out.append(float(np.sqrt(model_jerk(model, c, c.d0 + fir(taps, c.rl - c.d0, 0.0)))))
            if optimum:
                # c's time, band and reference jerk are the rate limiter's at K_ff (only its rl is the law's).
                opt, ok = step_optimum(model, c, torque_limits)
                law.optimum.append(float(np.sqrt(model_jerk(model, c, opt))) if ok else float("nan"))
        laws.append(law)
    return laws
