"""Grey-box output-error fit of the hybrid drivetrain to measured event windows.

The model is the simulation's own plant (:class:`~firmware_sim.vehicle.plant.HybridPlant`:
two inertias, a shaft of stiffness ``k`` and damping ``c``, a backlash gap of
half-width ``alpha``, the road load), driven by the logged motor torque held
over each sample. Each window starts settled
(:meth:`~firmware_sim.vehicle.plant.HybridPlant.settled_state`) at a wheel speed of
its own; the measured motor and wheel speeds are compared with the model's,
each read a delay of its own later (sensor processing, CAN), each weighted by
its noise. Parameters (``theta``, all windows together)::

    log k, log c, log alpha, log J_w0, log J_m, C_rr, delay_m, delay_w   + omega_w0 per window

``J_m`` is the motor-side inertia (the shuffle frequency and the ratio of the
motor's and the wheel's oscillation tell it); ``J_w0`` is the wheel-side inertia at the base config's ``mass_nominal``
(at a window's mass ``m``: ``J_w0 + (m - m0) r_w^2``); ``C_rr`` is the
rolling-resistance coefficient (it takes any constant road-load force the
traces show, a grade's included). The parameters the windows cannot tell
(``alpha`` without a reversal) stay at the base config's.

Method (:func:`fit_windows`):

1. start values: ``J_w0`` and ``C_rr`` from the momentum balance of the
   windows (linear least squares); ``k`` from the shuffle frequency of the
   relative speed after the steps; ``alpha`` and ``k`` refined on a grid
   evaluated as one batched simulation (against the local minima of an
   output-error fit, where a gap time or a frequency a few percent off
   puts the oscillation out of phase);
2. ``scipy.optimize.least_squares`` (trust-region reflective, bounds the
   plausible band), the Jacobian by forward differences computed as one
   batched simulation of ``1 + n_free`` parameter sets;
3. the channel weights re-estimated from the residuals, and the fit
   repeated from its result;
4. 95 % intervals from the Jacobian, ``cov = s^2 (J^T J)^-1``, widened by
   ``(1 + rho) / (1 - rho)`` for the residuals' lag-one autocorrelation
   ``rho`` (coloured noise: ripple, quantisation, held samples; a negative
   ``rho`` is taken as 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["IDENTIFIED", "BANDS", "INTERVAL_LIMITS", "MIN_FIT_SHARE", "Estimate", "FitResult", "fit_windows"]

#: Physical parameters ``calib identify`` estimates, with their config keys.
IDENTIFIED = {
    "k": "vehicle.k",
    "c": "vehicle.c",
    "alpha": "vehicle.alpha",
    "J_w0": "vehicle.J_w0",
    "J_m": "vehicle.J_m",
    "rolling_coefficient": "road_load.rolling_coefficient",
}
#: Nuisance parameters of the fit (reported, not written to the config), s.
NUISANCE = ("delay_motor_speed", "delay_wheel_speed")
_ORDER = tuple(IDENTIFIED) + NUISANCE
#: Plausible band of each parameter (the fit's bounds): a factor on the base
#: config's value, or (``abs``) absolute.
BANDS = {
    "k": (0.25, 4.0, "x base"),
    "c": (0.1, 10.0, "x base"),
    "alpha": (0.25, 4.0, "x base"),
    "J_w0": (1 / 3, 3.0, "x base"),
    "J_m": (1 / 3, 3.0, "x base"),
    "rolling_coefficient": (-0.1, 0.1, "abs"),
    "delay_motor_speed": (0.0, 0.05, "abs"),
    "delay_wheel_speed": (0.0, 0.05, "abs"),
}
#: Widest 95 % interval accepted, as a fraction of the estimate (``abs``:
#: absolute); wider, the data do not pin the parameter down.
INTERVAL_LIMITS = {"k": 0.10, "c": 0.50, "alpha": 0.25, "J_w0": 0.10, "J_m": 0.10, "rolling_coefficient": 0.01}
#: Smallest share of the relative speed's variance (``omega_m / i - omega_w``
#: about its mean) the fit must explain in every window.
MIN_FIT_SHARE = 0.8
#: s, length of the centred moving mean both relative speeds pass before the fit share is
#: taken (first zero at 20 Hz: the 4-6 Hz shuffle stays, white noise and ripple go).
SHARE_SMOOTHING = 0.05
_LOG = {"k", "c", "alpha", "J_w0", "J_m"}
_Z95 = 1.959963984540054


@dataclass(frozen=True)
class Estimate:
    """One parameter's estimate.

    Attributes
    ----------
    value : float
        The estimate (SI units), or the base config's value when not identified.
    low, high : float or None
        95 % interval (None when not identified).
    base : float
        The base config's value.
    identified : bool
    reason : str
        Why it is not identified ("" when it is).
    """

    value: float
    low: float | None
    high: float | None
    base: float
    identified: bool
    reason: str = ""


@dataclass
class FitResult:
    """Outcome of :func:`fit_windows`.

    Attributes
    ----------
    estimates : dict
        Name (:data:`IDENTIFIED` and :data:`NUISANCE`) -> :class:`Estimate`.
    windows : list of Window
    residual_rms : dict
        ``{window name: {"motor_speed": rad/s, "wheel_speed": rad/s}}``.
    fit_share : dict
        ``{window name: share}`` of the relative speed's variance explained.
    predicted : dict
        ``{window name: {"motor_speed": ndarray, "wheel_speed": ndarray,
        "shaft_torque": ndarray}}`` of the fitted model, at the window's samples.
    noise : dict
        Channel -> rad/s, the residuals' RMS the weights use.
    autocorrelation : float
        Lag-one autocorrelation of the weighted residuals.
    evaluations : int
        Batched simulations run.
    """

    estimates: dict
    windows: list
    residual_rms: dict
    fit_share: dict
    predicted: dict
    noise: dict
    autocorrelation: float
    evaluations: int = 0


class _Model:
    """The windows, the fixed parameters and the free ones, and the batched simulation."""

    def __init__(self, windows, config, free):
        self.windows = windows
        self.config = config
        self.free = list(free)  # names of _ORDER that the fit moves
        v, rl = config.vehicle, config.road_load
        self.base = {"k": v.k, "c": v.c, "alpha": v.alpha, "J_w0": v.J_w0, "J_m": v.J_m, "rolling_coefficient": rl.rolling_coefficient,
                     "delay_motor_speed": 0.0, "delay_wheel_speed": 0.0}
        self.W = len(windows)
        self.L = max(w.samples for w in windows)
        self.h = windows[0].h
        # Torque padded with each window's last value (samples past a window's end are not compared).
        self.torque = np.stack([np.pad(w.torque, (0, self.L - w.samples), mode="edge") for w in windows])
        self.gear = np.array([w.gear for w in windows])
        self.mass = np.array([w.mass if w.mass is not None else v.mass_nominal for w in windows])
        self.meas_m = [w.motor_speed for w in windows]
        self.meas_w = [w.wheel_speed for w in windows]
        self.w0_meas = np.array([float(np.mean(w.wheel_speed[:3])) for w in windows])
        self.evaluations = 0

    # -- parameter vectors ------------------------------------------------------------------
    def to_vector(self, values: dict, w0) -> np.ndarray:
        u = [np.log(values[p]) if p in _LOG else values[p] for p in self.free]
        return np.concatenate([u, np.asarray(w0, float) - self.w0_meas])

    def from_vectors(self, X):
        """Natural parameters ``{name: (P,)}`` and window speeds ``(P, W)`` of the rows of ``X``."""
        X = np.atleast_2d(X)
        out = {p: np.full(X.shape[0], float(self.base[p])) for p in _ORDER}
        for j, p in enumerate(self.free):
            out[p] = np.exp(X[:, j]) if p in _LOG else X[:, j].copy()
        return out, X[:, len(self.free):] + self.w0_meas

    def bounds(self):
        lo, hi = [], []
        for p in self.free:
            a, b, kind = BANDS[p]
            if kind == "abs":
                lo.append(a), hi.append(b)
            else:
                lo.append(np.log(a * self.base[p])), hi.append(np.log(b * self.base[p]))
        lo += [-20.0] * self.W  # rad/s, the window's start speed about its measured one
        hi += [20.0] * self.W
        return np.array(lo), np.array(hi)

    # -- simulation --------------------------------------------------------------------------
    def simulate(self, values, w0, shaft: bool = False):
        """Model speeds ``(P, W, L + 1)`` (motor, wheel, and with ``shaft`` the shaft torque, else None) for
        parameter rows ``values`` / ``w0``."""
        from firmware_sim.vehicle.plant import HybridPlant, PlantParams

        self.evaluations += 1
        P, W, cfg = w0.shape[0], self.W, self.config
        v, rl = cfg.vehicle, cfg.road_load
        rep = lambda x: np.repeat(np.asarray(x, float), W)  # noqa: E731  per parameter row, one per window
        tile = lambda x: np.tile(np.asarray(x, float), P)  # noqa: E731   per window, one per parameter row
        mass = tile(self.mass)
        full = lambda x: np.full(P * W, float(x))  # noqa: E731
        params = PlantParams(
            J_m=rep(values["J_m"]), J_w=rep(values["J_w0"]) + (mass - v.mass_nominal) * v.wheel_radius ** 2,
            k=rep(values["k"]), c=rep(values["c"]), alpha=rep(values["alpha"]), i=tile(self.gear),
            r_w=full(v.wheel_radius), mass=mass, rolling=rep(values["rolling_coefficient"]),
            grade=full(rl.grade), drag_area=full(rl.drag_area), air_density=full(rl.air_density),
            gravity=full(rl.gravity))
        plant = HybridPlant(params, self.h, substeps=1)
        torque = np.tile(self.torque, (P, 1))
        state = plant.settled_state(torque[:, 0], w0.reshape(-1))
        # The states in the plant's log layout [theta_d, omega_m, omega_w, theta_b, ...], so the
        # shaft torque of the figures is the plant's own (HybridPlant.signals).
        z = np.zeros((self.L + 1, P * W, 6))
        mode = np.empty((self.L + 1, P * W), dtype=np.int8)
        for j in range(self.L + 1):
            if j:
                state = plant.step(state, torque[:, j - 1])
            z[j, :, 0], z[j, :, 1], z[j, :, 2], z[j, :, 3] = state.theta_d, state.omega_m, state.omega_w, state.theta_b
            mode[j] = state.mode
        ts = plant.signals(z, mode)["shaft_torque"] if shaft else None
        shape = (self.L + 1, P, W)
        om, ow = (np.moveaxis(a.reshape(shape), 0, -1) for a in (z[..., 1], z[..., 2]))
        ts = None if ts is None else np.moveaxis(ts.reshape(shape), 0, -1)
        # Each sensor reads its speed a delay later: the model's value at t - delay (linear interpolation).
        om = _delayed(om, values["delay_motor_speed"] / self.h)
        ow = _delayed(ow, values["delay_wheel_speed"] / self.h)
        return om, ow, ts

    def residuals(self, X, sigma):
        """Weighted residuals, one row per parameter row of ``X``."""
        values, w0 = self.from_vectors(X)
        om, ow, _ = self.simulate(values, w0)
        rows = []
        for p in range(om.shape[0]):
            parts = []
            for j, w in enumerate(self.windows):
                n = w.samples + 1
                parts.append((self.meas_m[j] - om[p, j, :n]) / sigma["motor_speed"])
                parts.append((self.meas_w[j] - ow[p, j, :n]) / sigma["wheel_speed"])
            rows.append(np.concatenate(parts))
        return np.array(rows)


def _delayed(y, lag):
    """``y[..., j - lag]`` by linear interpolation along the last axis (the first value before the start)."""
    lag = np.asarray(lag, float).reshape(-1, *([1] * (y.ndim - 1)))
    j = np.arange(y.shape[-1]) - lag
    j = np.clip(j, 0.0, y.shape[-1] - 1)
    lo = np.floor(j).astype(int)
    hi = np.minimum(lo + 1, y.shape[-1] - 1)
    frac = j - lo
    lo_v = np.take_along_axis(y, np.broadcast_to(lo, y.shape), axis=-1)
    hi_v = np.take_along_axis(y, np.broadcast_to(hi, y.shape), axis=-1)
    return lo_v + frac * (hi_v - lo_v)


# ----- start values ------------------------------------------------------------------------------
def _momentum_start(model):
    """``J_w0`` and ``C_rr`` from the momentum balance of every window (linear least squares).

    Over a stretch ``[t_a, t_b]`` both inertias' momentum changes by the impulse of the
    motor torque less that of the road load::

        J_m i^2 D(omega_m / i) + J_w D(omega_w) = i int T_m dt - int T_l dt

    with ``J_w = J_w0 + (m - m0) r^2`` and ``T_l = r (m g C_rr + drag)`` (level road
    taken for the start value). Stretches of 0.2 s.
    """
    cfg = model.config
    v, rl = cfg.vehicle, cfg.road_load
    rows, rhs = [], []
    span = max(1, int(round(0.2 / model.h)))
    for j, w in enumerate(model.windows):
        i, m = model.gear[j], model.mass[j]
        wm, ww = model.meas_m[j] / i, model.meas_w[j]
        for a in range(0, w.samples - span + 1, span):
            b = a + span
            impulse = i * np.sum(w.torque[a:b]) * w.h
            vel = ww[a:b] * v.wheel_radius
            drag = v.wheel_radius * 0.5 * rl.air_density * rl.drag_area * float(np.sum(vel * np.abs(vel))) * w.h
            d_w = ww[b] - ww[a]
            rows.append([d_w, v.wheel_radius * m * rl.gravity * np.sign(np.mean(vel) or 1.0) * (b - a) * w.h])
            rhs.append(impulse - drag - v.J_m * i ** 2 * (wm[b] - wm[a]) - (m - v.mass_nominal) * v.wheel_radius ** 2 * d_w)
    A, y = np.array(rows), np.array(rhs)
    (J_w0, c_rr), *_ = np.linalg.lstsq(A, y, rcond=None)
    lo, hi, _ = BANDS["J_w0"]
    J_w0 = float(np.clip(J_w0, lo * v.J_w0, hi * v.J_w0)) if np.isfinite(J_w0) else v.J_w0
    c_rr = float(np.clip(c_rr, *BANDS["rolling_coefficient"][:2])) if np.isfinite(c_rr) else rl.rolling_coefficient
    return J_w0, c_rr


def _frequency_start(model, J_w0):
    """``k`` from the shuffle frequency of the relative speed after each step (median over the windows)."""
    v = model.config.vehicle
    pre = int(round(0.3 / model.h))
    guesses = []
    for j, w in enumerate(model.windows):
        i = model.gear[j]
        rel = model.meas_m[j] / i - model.meas_w[j]
        seg = rel[pre + int(round(0.3 / model.h)):]
        if seg.size < 32:
            continue
        x = np.arange(seg.size)
        seg = seg - np.polyval(np.polyfit(x, seg, 1), x)
        nfft = 16 * seg.size
        spec = np.abs(np.fft.rfft(seg * np.hanning(seg.size), nfft))
        f = np.fft.rfftfreq(nfft, model.h)
        band = (f >= 1.0) & (f <= min(25.0, 0.4 / model.h))
        if not band.any() or spec[band].max() <= 0:
            continue
        f_peak = float(f[band][np.argmax(spec[band])])
        J_w = J_w0 + (model.mass[j] - v.mass_nominal) * v.wheel_radius ** 2
        guesses.append((2 * np.pi * f_peak) ** 2 / (1.0 / J_w + 1.0 / (i ** 2 * v.J_m)))
    if not guesses:
        return v.k
    lo, hi, _ = BANDS["k"]
    return float(np.clip(np.median(guesses), lo * v.k, hi * v.k))


def _grid_start(model, start, sigma):
    """The best of a grid over ``k`` (about its start value) and ``alpha`` (if free), one batched simulation."""
    k_grid = start["k"] * np.array([0.85, 0.92, 1.0, 1.08, 1.17])
    a_base = model.base["alpha"]
    a_grid = a_base * np.array([0.3, 0.4, 0.5, 0.63, 0.8, 1.0, 1.25, 1.6, 2.0, 2.5, 3.2]) if "alpha" in model.free \
        else np.array([start["alpha"]])
    K, A = (g.ravel() for g in np.meshgrid(k_grid, a_grid))
    rows = []
    for kk, aa in zip(K, A):
        vals = dict(start, k=kk, alpha=aa)
        rows.append(model.to_vector(vals, model.w0_meas))
    X = np.array(rows)
    lo, hi = model.bounds()
    X = np.clip(X, lo, hi)
    cost = np.sum(model.residuals(X, sigma) ** 2, axis=1)
    return X[int(np.argmin(cost))]


# ----- the fit -----------------------------------------------------------------------------------
def fit_windows(windows, config, *, max_nfev: int = 60) -> FitResult:
    """Fit the drivetrain model to ``windows``.

    Parameters
    ----------
    windows : list of :class:`~calib.identify.events.Window`
        All on one sample period.
    config : calib.config.Config
        The base config: the parameters not identified, the start values and
        the plausible bands.
    max_nfev : int
        Most Jacobian evaluations per least-squares pass.

    Returns
    -------
    FitResult
    """
    from scipy.optimize import least_squares

    reversal = any(w.reversal for w in windows)
    free = [p for p in _ORDER if p != "alpha" or reversal]
    model = _Model(windows, config, free)
    J_w0, c_rr = _momentum_start(model)
    start = dict(model.base, J_w0=J_w0, rolling_coefficient=c_rr)
    start["k"] = _frequency_start(model, J_w0)
    mean_gear = float(np.mean(model.gear))
    # Start weights: the wheel speed's noise taken as a tenth of the motor's on the wheel side.
    sigma = {"motor_speed": 0.5, "wheel_speed": 0.5 / mean_gear}
    x0 = _grid_start(model, start, sigma)
    lo, hi = model.bounds()
    # One batched simulation gives the residuals at x and at its finite-difference neighbours
    # for about the cost of x alone (the plant's per-sample overhead dominates), so every
    # evaluation also computes the Jacobian there: trust-region-reflective asks for it at each
    # step it accepts, and a vehicle's result does not depend on the batch it runs in.
    cache = {}

    def evaluate(x):
        key = x.tobytes()
        if key not in cache:
            steps = np.full(x.size, 1e-6)
            steps[len(model.free):] = 1e-5  # rad/s on the start speeds
            # Step inward at an upper bound, so every perturbed set is feasible.
            steps = np.where(x + steps > hi, -steps, steps)
            R = model.residuals(np.vstack([x, x + np.diag(steps)]), sigma)
            cache.clear()
            cache[key] = (R[0], ((R[1:] - R[0]) / steps[:, None]).T)
        return cache[key]

    def fun(x):
        return evaluate(x)[0]

    def jac(x):
        return evaluate(x)[1]

    x = np.clip(x0, lo + 1e-12, hi - 1e-12)
    for _ in range(2):
        sol = least_squares(fun, x, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_nfev,
                            xtol=1e-8, ftol=1e-10, gtol=1e-10)
        x = sol.x
        # Re-weight each channel by its residuals' RMS, then fit again from here.
        r = _split(model, fun(x), sigma)
        sigma = {ch: max(float(np.sqrt(np.mean(np.concatenate(parts) ** 2))), 1e-9) for ch, parts in r.items()}
        cache.clear()  # the residuals cached were weighted with the old sigma
    J = jac(x)  # also caches the residuals at x with the final weights
    r_w = fun(x)
    return _result(model, x, r_w, J, sigma)


def _split(model, r, sigma):
    """Weighted residual vector -> ``{channel: [unweighted residuals per window]}``."""
    out = {"motor_speed": [], "wheel_speed": []}
    k = 0
    for w in model.windows:
        n = w.samples + 1
        out["motor_speed"].append(r[k:k + n] * sigma["motor_speed"])
        out["wheel_speed"].append(r[k + n:k + 2 * n] * sigma["wheel_speed"])
        k += 2 * n
    return out


def _autocorrelation(model, r):
    """Mean lag-one autocorrelation of the weighted residual series (per window and channel)."""
    rhos, k = [], 0
    for w in model.windows:
        n = w.samples + 1
        for seg in (r[k:k + n], r[k + n:k + 2 * n]):
            s = seg - seg.mean()
            den = float(np.dot(s, s))
            if den > 0:
                rhos.append(float(np.dot(s[1:], s[:-1])) / den)
        k += 2 * n
    return float(np.mean(rhos)) if rhos else 0.0


def _result(model, x, r, J, sigma) -> FitResult:
    n_obs, n_par = J.shape
    dof = max(n_obs - n_par, 1)
    s2 = float(np.dot(r, r)) / dof
    rho = _autocorrelation(model, r)
    # Positively correlated residuals carry less information than their count says; a
    # negative correlation is not taken as more (the widening is at least 1).
    rho_used = float(np.clip(rho, 0.0, 0.95))
    try:
        cov = np.linalg.pinv(J.T @ J) * s2 * (1 + rho_used) / (1 - rho_used)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sd = np.full(n_par, np.inf)
    values, w0 = model.from_vectors(x[None])
    estimates = {}
    for p in _ORDER:
        base = float(model.base[p])
        if p in model.free:
            j = model.free.index(p)
            u, s = x[j], sd[j]
            if p in _LOG:
                with np.errstate(over="ignore"):  # an unbounded interval is reported as such (inf)
                    lo_, hi_ = float(np.exp(u - _Z95 * s)), float(np.exp(u + _Z95 * s))
            else:
                lo_, hi_ = float(u - _Z95 * s), float(u + _Z95 * s)
            if p in NUISANCE:  # a delay is not negative: its interval within the band
                lo_, hi_ = max(lo_, BANDS[p][0]), min(hi_, BANDS[p][1])
            estimates[p] = Estimate(float(values[p][0]), lo_, hi_, base, True)
        else:
            estimates[p] = Estimate(base, None, None, base, False,
                                    "no event crosses the backlash gap (a reversal: torque changing sign)")
    om, ow, ts = model.simulate(values, w0, shaft=True)
    predicted, rms, share = {}, {}, {}
    for j, w in enumerate(model.windows):
        n = w.samples + 1
        pm, pw = om[0, j, :n], ow[0, j, :n]
        predicted[w.name] = {"motor_speed": pm, "wheel_speed": pw, "shaft_torque": ts[0, j, :n]}
        rms[w.name] = {"motor_speed": float(np.sqrt(np.mean((w.motor_speed - pm) ** 2))),
                       "wheel_speed": float(np.sqrt(np.mean((w.wheel_speed - pw) ** 2)))}
        # Compared below 10 Hz (a centred 50 ms mean): the shuffle, not the sensors' white noise
        # and ripple, which no model explains (a small step would read as a mismatch).
        rel_meas = _smoothed(w.motor_speed / w.gear - w.wheel_speed, w.h)
        rel_fit = _smoothed(pm / w.gear - pw, w.h)
        spread = float(np.sum((rel_meas - rel_meas.mean()) ** 2))
        share[w.name] = 1.0 - float(np.sum((rel_meas - rel_fit) ** 2)) / spread if spread > 0 else 0.0
    return FitResult(estimates, list(model.windows), rms, share, predicted, dict(sigma), rho, model.evaluations)


def _smoothed(y, h):
    """``y`` through a centred moving mean of about 50 ms (odd length; the ends use what there is)."""
    n = max(1, int(round(SHARE_SMOOTHING / h)) | 1)
    if n == 1 or y.size < n:
        return y
    kernel = np.ones(n)
    return np.convolve(y, kernel, mode="same") / np.convolve(np.ones_like(y), kernel, mode="same")
