"""Comfort and responsiveness metrics per scenario event, in SI units.

Each event is analysed over its window: from the event time to the next
event (or the end), at most :data:`WINDOW_MAX` seconds. Definitions:

``peak_shaft_torque`` (N m)
    Extreme shaft torque in the direction of the request change (the
    largest value after a tip-in, the most negative after a tip-out).
``overshoot_pct`` (%)
    ``100 (peak - final) / (final - initial)`` of the shaft torque, where
    ``initial`` is its value at the event and ``final`` its mean over the
    last :data:`FINAL_SPAN` seconds of the window.
``settling_time`` (s)
    Time after the event from which the shaft torque stays within
    ``max(SETTLE_BAND_REL |final - initial|, SETTLE_BAND_MIN)`` of ``final``.
``gap_openings`` (-)
    Number of times contact is lost (contact -> gap switches) in the window.
``traversal_time`` (s)
    Duration of the first gap traversal in the window; ``null`` if none.
``impact_speed`` (rad/s)
    ``|omega_m / i - omega_w|`` when that traversal ends in contact; ``null``
    if none. Only the first traversal opened in the window: see
    ``impact_count`` and ``impact_speed_max`` for every closing.
``time_to_demand`` (s)
    Time after the event until the motor torque first comes within
    ``max(1 %, 1 N m)`` of the request. What the ECU commands, not what the
    driver feels: kept for comparison; see ``shaft_time_to_demand``.
``shaft_time_to_demand`` (s)
    Time after the event until the shaft torque first comes within
    ``max(SETTLE_BAND_REL |step|, SETTLE_BAND_MIN)`` of the shaft torque the
    request demands, ``T_s* = (J_w i d + i^2 J_m T_l) / (J_w + i^2 J_m)``
    (the quasi-steady shaft torque of a motor torque ``d`` against the road
    load ``T_l`` at that moment), ``step = T_s*(event) - T_s(event)``: when
    the wheels get the torque. No motor-torque profile can meet it while the
    gap is still open.
``impact_count`` (-)
    Gap closings (gap -> contact) in the window, whenever the gap opened.
``impact_speed_max`` (rad/s)
    The largest ``|omega_m / i - omega_w|`` of those closings (the hardest
    clunk); ``null`` if none.
``shaft_delivered_pct`` (%)
    ``100 (peak - T_s(event)) / (T_s*(end) - T_s(event))``: how much of the
    demanded shaft-torque change the window delivered at its peak (100: the
    demand was reached; above it, overshoot); ``null`` for a step below
    ``SETTLE_BAND_MIN``. Short windows (rapid reversals) show whether the
    torque arrives at all.
``torque_ripple`` (N m)
    Standard deviation of the motor torque command over the window's last
    ``FINAL_SPAN`` seconds, the window's end sample left out (it answers the
    next event): how much the command moves once the manoeuvre is over
    (sensor noise through the loop).
``accel_p2p`` (m/s^2)
    Peak-to-peak vehicle acceleration over the first shuffle period after
    the event (``1 / shuffle_hz`` of the design model).
``jerk_rms`` (m/s^3)
    RMS over the window of the time derivative of the vehicle acceleration
    after a causal 2nd-order Butterworth low-pass at :data:`JERK_FILTER_HZ`
    (the band of shuffle and clunk that occupants feel).
``jerk_peak`` (m/s^3)
    The largest ``|jerk|`` of that same filtered signal over the window:
    the single hardest jolt, which an RMS over 3 s can hide.
``shuffle_hz`` (Hz)
    Oscillation frequency of the shaft torque about its final value, from
    the median spacing of its upward crossings (hysteresis 2 % of the
    step); ``null`` with fewer than two (no sustained oscillation).
"""

from __future__ import annotations

import math

import numpy as np

from calib.errors import CalibError

__all__ = ["event_metrics", "window_metrics", "event_windows", "StreamingMetrics", "METRIC_NAMES", "METRIC_UNITS",
           "demand_coefficients",
           "WINDOW_MAX", "FINAL_SPAN", "SETTLE_BAND_REL",
           "SETTLE_BAND_MIN", "JERK_FILTER_HZ", "jerk_filter", "lowpass_settled_state", "lowpass"]

WINDOW_MAX = 3.0          # s
FINAL_SPAN = 0.5          # s
SETTLE_BAND_REL = 0.05    # of the shaft-torque step
SETTLE_BAND_MIN = 10.0    # N m
JERK_FILTER_HZ = 10.0     # Hz

METRIC_NAMES = ("peak_shaft_torque", "overshoot_pct", "settling_time", "gap_openings", "traversal_time",
                "impact_speed", "time_to_demand", "accel_p2p", "jerk_rms", "shuffle_hz", "shaft_time_to_demand",
                "impact_count", "impact_speed_max", "shaft_delivered_pct", "torque_ripple", "jerk_peak")

#: Unit of each metric (ASCII, ``^`` for exponents), as in the definitions above.
METRIC_UNITS = {"peak_shaft_torque": "N m", "overshoot_pct": "%", "settling_time": "s", "gap_openings": "-",
                "traversal_time": "s", "impact_speed": "rad/s", "time_to_demand": "s", "accel_p2p": "m/s^2",
                "jerk_rms": "m/s^3", "shuffle_hz": "Hz", "shaft_time_to_demand": "s", "impact_count": "-",
                "impact_speed_max": "rad/s", "shaft_delivered_pct": "%", "torque_ripple": "N m", "jerk_peak": "m/s^3"}


def _none_if_nan(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)


def event_windows(scenario, t):
    """Analysis window of every scenario event on the time grid ``t``.

    Parameters
    ----------
    scenario : Scenario
    t : ndarray, (n_t,)
        s, the logged time grid.

    Returns
    -------
    list of (event, previous_request, t0, t1, rows)
        ``rows`` is the boolean mask of ``t`` in ``[t0, t1]`` (s), contiguous
        and never empty.

    Raises
    ------
    CalibError
        An event's window holds no sample of ``t`` (the next event follows
        closer than the log spacing): its metrics would be undefined.
    """
    out = []
    times = [e.time for e in scenario.events] + [scenario.duration]
    prev_request = scenario.initial_request
    for ev, t_next in zip(scenario.events, times[1:]):
        t0, t1 = ev.time, min(t_next, ev.time + WINDOW_MAX)
        rows = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        if not rows.any():
            raise CalibError(f"scenario {scenario.name}: events: {ev.name} at {t0:g} s is followed at {t1:g} s, "
                             f"closer than the log spacing {t[1] - t[0]:g} s")
        out.append((ev, prev_request, t0, t1, rows))
        prev_request = ev.request
    return out


def demand_coefficients(params, vehicle):
    """``(a, b)`` with the demanded shaft torque ``T_s* = a d + b T_l`` of vehicle ``vehicle``
    (``a = J_w i / (J_w + i^2 J_m)``, ``b = i^2 J_m / (J_w + i^2 J_m)``; ``d`` motor torque, ``T_l``
    road load, both N m)."""
    J_w, J_m, i = (float(np.asarray(x)[vehicle]) for x in (params.J_w, params.J_m, params.i))
    total = J_w + i * i * J_m
    return J_w * i / total, i * i * J_m / total


def jerk_filter(dt):
    """The jerk low-pass for sample spacing ``dt`` (s): one second-order section ``[b0, b1, b2, 1, a1, a2]``.

    A 2nd-order Butterworth low-pass at :data:`JERK_FILTER_HZ`, discretised
    by the bilinear transform with the cut-off pre-warped, in closed form:
    with ``K = tan(pi fc dt)`` and ``n = 1 + sqrt(2) K + K^2``,
    ``b = K^2 / n [1, 2, 1]``, ``a1 = 2 (K^2 - 1) / n``,
    ``a2 = (1 - sqrt(2) K + K^2) / n``. This is what
    ``scipy.signal.butter(2, fc, fs=1/dt, output="sos")`` returns (to 1e-12,
    ``tests/test_metrics.py``), without importing ``scipy.signal`` (0.75 s).
    """
    fc_dt = JERK_FILTER_HZ * float(dt)
    if not 0.0 < fc_dt < 0.5:
        raise ValueError(f"jerk filter: {JERK_FILTER_HZ:g} Hz needs a sample spacing below {0.5 / JERK_FILTER_HZ:g} s "
                         f"(got {dt!r})")
    k = math.tan(math.pi * fc_dt)
    r2 = math.sqrt(2.0)
    n = 1.0 + r2 * k + k * k
    b0 = k * k / n
    return np.array([b0, 2.0 * b0, b0, 1.0, 2.0 * (k * k - 1.0) / n, (1.0 - r2 * k + k * k) / n])


def lowpass_settled_state(sos, x0):
    """State ``(2,) + shape(x0)`` of :func:`lowpass` settled on the constant input ``x0``
    (as ``scipy.signal.sosfilt_zi(sos) * x0``)."""
    b0, b1, b2, _, a1, a2 = sos
    gain = (b0 + b1 + b2) / (1.0 + a1 + a2)  # DC gain (1 up to rounding)
    x0 = np.asarray(x0, dtype=float)
    return np.stack([(gain - b0) * x0, (b2 - a2 * gain) * x0])


def lowpass(sos, x, z):
    """Filter ``x`` along axis 0 with the section ``sos`` from state ``z``; returns ``(y, z_end)``.

    Direct form II transposed, the recursion (and operation order) of
    ``scipy.signal.sosfilt``: ``y = b0 x + z0``, ``z0 <- b1 x - a1 y + z1``,
    ``z1 <- b2 x - a2 y``. Filtering in pieces, each from the state the last
    one ended in, gives bit-identical output to filtering the whole.

    Parameters
    ----------
    sos : ndarray, (6,)
        From :func:`jerk_filter`.
    x : ndarray, (m,) or (m, n)
    z : ndarray, (2,) or (2, n)
    """
    b0, b1, b2, _, a1, a2 = (float(c) for c in sos)
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        # Python floats: the same IEEE double operations, without per-sample array overhead.
        z0, z1 = float(z[0]), float(z[1])
        out = []
        for xk in x.tolist():
            yk = b0 * xk + z0
            z0 = b1 * xk - a1 * yk + z1
            z1 = b2 * xk - a2 * yk
            out.append(yk)
        return np.array(out, dtype=float), np.array([z0, z1])
    y = np.empty_like(x)
    z0, z1 = np.array(z[0], dtype=float), np.array(z[1], dtype=float)
    for k in range(x.shape[0]):
        xk = x[k]
        yk = b0 * xk + z0
        z0 = b1 * xk - a1 * yk + z1
        z1 = b2 * xk - a2 * yk
        y[k] = yk
    return y, np.stack([z0, z1])


def vehicle_jerk(result, vehicle: int = 0) -> np.ndarray:
    """The jerk ``jerk_rms`` is the RMS of, m/s^3, on the logged grid: the
    acceleration through :func:`jerk_filter` (started settled on its first
    value, so no start-up jerk), differentiated by ``np.gradient``."""
    dt = result.t[1] - result.t[0]
    acc = result.signals["accel"][:, vehicle]
    sos = jerk_filter(dt)
    acc_f, _ = lowpass(sos, acc, lowpass_settled_state(sos, acc[0]))
    return np.gradient(acc_f, dt)


def event_metrics(result, scenario, design_shuffle_hz: float, vehicle: int = 0) -> dict:
    """Metrics of every event of a run, ``{event_name: {metric: value}}``.

    Parameters
    ----------
    result : SimResult
    scenario : Scenario
    design_shuffle_hz : float
        Shuffle frequency of the design model, Hz (sets the accel_p2p span).
    vehicle : int
        Which vehicle of a batch.
    """
    t = result.t
    sig = {k: v[:, vehicle] for k, v in result.signals.items()}
    jerk = vehicle_jerk(result, vehicle)
    events = [e for e in result.events if e.vehicle == vehicle]
    params = result.plant.params
    # This vehicle's road load only: a batch's whole log would cost n^2 over the batch.
    load = params.vehicle(vehicle).road_load(result.signals["omega_w"][:, vehicle:vehicle + 1])[:, 0]
    coef = demand_coefficients(params, vehicle)
    out = {}
    for ev, prev_request, t0, t1, w in event_windows(scenario, t):
        out[ev.name] = window_metrics(ev, prev_request, t0, t1, t[w], sig["shaft_torque"][w],
                                      sig["motor_torque"][w], sig["accel"][w], jerk[w], events,
                                      design_shuffle_hz, load[w], coef)
    return out


def _upward_crossings(tw, dev, hyst):
    """Times (s) where ``dev`` crosses zero upwards, with hysteresis ``hyst``.

    A crossing counts where ``dev`` rises above ``+hyst`` after it was last
    outside the band below ``-hyst``; its time is the zero crossing just
    before, linear between the two samples around it.
    """
    s = np.where(dev > hyst, 1, np.where(dev < -hyst, -1, 0))
    nz = np.nonzero(s)[0]
    sv = s[nz]
    # Entering +1 straight from -1 (the band in between does not count).
    j = nz[1:][(sv[1:] == 1) & (sv[:-1] == -1)]
    # The last negative sample before each: the crossing lies after it.
    neg = np.nonzero(dev < 0)[0]
    i = neg[np.searchsorted(neg, j) - 1]
    q = i + 1
    return tw[q - 1] + (tw[q] - tw[q - 1]) * (-dev[q - 1]) / (dev[q] - dev[q - 1])


def window_metrics(ev, prev_request, t0, t1, tw, Ts, motor, accel, jerk, events, design_shuffle_hz, load,
                   demand_coef) -> dict:
    """Metrics of one event from its window's samples (the definitions above).

    Parameters
    ----------
    ev : ScenarioEvent
    prev_request : float
        Request before the event, N m.
    t0, t1 : float
        Window, s.
    tw : ndarray, (m,)
        Sample times in the window, s.
    Ts, motor, accel, jerk : ndarray, (m,)
        Shaft torque (N m), motor torque (N m), acceleration (m/s^2) and
        filtered jerk (m/s^3) over the window, contiguous.
    events : list of Event
        This vehicle's mode switches (any time; the window's are picked).
    design_shuffle_hz : float
        Hz.
    load : ndarray, (m,)
        Road load ``T_l`` over the window, N m.
    demand_coef : (float, float)
        :func:`demand_coefficients` of the vehicle.

    Returns
    -------
    dict
        ``{metric: value}`` for :data:`METRIC_NAMES`.
    """
    direction = 1.0 if ev.request >= prev_request else -1.0
    initial = Ts[0]
    final = float(np.mean(Ts[tw >= t1 - FINAL_SPAN]))
    peak = float(Ts.max() if direction > 0 else Ts.min())
    step = final - initial
    overshoot = 100.0 * (peak - final) / step if abs(step) > 1e-9 else float("nan")
    band = max(SETTLE_BAND_REL * abs(step), SETTLE_BAND_MIN)
    outside = np.nonzero(np.abs(Ts - final) > band)[0]
    settling = float(tw[outside[-1] + 1] - t0) if outside.size and outside[-1] + 1 < tw.size else (
        0.0 if not outside.size else float("nan"))
    in_win = [e for e in events if t0 <= e.t <= t1]
    openings = sum(1 for e in in_win if e.old != 0 and e.new == 0)
    traversal, impact = float("nan"), float("nan")
    for a, e in enumerate(in_win):
        if e.new == 0:
            close = next((c for c in in_win[a + 1:] if c.old == 0), None)
            if close is not None:
                traversal, impact = close.t - e.t, abs(close.rel_speed)
            break
    tol = max(0.01 * abs(ev.request), 1.0)
    reached = np.nonzero(np.abs(motor - ev.request) <= tol)[0]
    to_demand = float(tw[reached[0]] - t0) if reached.size else float("nan")
    closings = [e for e in in_win if e.old == 0]
    impact_max = max((abs(e.rel_speed) for e in closings), default=float("nan"))
    a, b = demand_coef
    demand = a * ev.request + b * load
    shaft_step = demand[0] - initial
    shaft_band = max(SETTLE_BAND_REL * abs(shaft_step), SETTLE_BAND_MIN)
    there = np.nonzero(np.abs(Ts - demand) <= shaft_band)[0]
    shaft_to_demand = float(tw[there[0]] - t0) if there.size else float("nan")
    delivered_step = demand[-1] - initial
    delivered = (100.0 * (peak - initial) / delivered_step if abs(delivered_step) >= SETTLE_BAND_MIN
                 else float("nan"))
    # The sample at t1 already answers the next event's request: not ripple.
    last = (tw >= t1 - FINAL_SPAN) & (tw < t1 - 1e-9)
    ripple = float(np.std(motor[last])) if last.sum() >= 2 else float("nan")
    p = (tw >= t0) & (tw <= t0 + 1.0 / design_shuffle_hz)
    acc = accel[p]
    p2p = float(acc.max() - acc.min())
    jerk_rms = float(np.sqrt(np.mean(jerk ** 2)))
    jerk_peak = float(np.max(np.abs(jerk)))
    # Oscillation frequency from upward crossings of Ts - final (with
    # hysteresis): whole periods only, so an offset of the centre line
    # does not bias it.
    dev = Ts - final
    hyst = max(0.02 * abs(step), 1.0)
    ups = _upward_crossings(tw, dev, hyst)
    # The median period is robust to a crossing lost in the decaying tail.
    hz = 1.0 / float(np.median(np.diff(ups))) if ups.size >= 2 else float("nan")
    return {
        "peak_shaft_torque": peak,
        "overshoot_pct": _none_if_nan(overshoot),
        "settling_time": _none_if_nan(settling),
        "gap_openings": int(openings),
        "traversal_time": _none_if_nan(traversal),
        "impact_speed": _none_if_nan(impact),
        "time_to_demand": _none_if_nan(to_demand),
        "accel_p2p": p2p,
        "jerk_rms": jerk_rms,
        "shuffle_hz": _none_if_nan(hz),
        "shaft_time_to_demand": _none_if_nan(shaft_to_demand),
        "impact_count": len(closings),
        "impact_speed_max": _none_if_nan(impact_max),
        "shaft_delivered_pct": _none_if_nan(delivered),
        "torque_ripple": ripple,
        "jerk_peak": jerk_peak,
    }


class StreamingMetrics:
    """Event metrics of a batch computed while it is simulated.

    Fed the plant log chunk by chunk (rows of the full-resolution grid in
    order), it keeps only the running jerk-filter state and, while an event
    window is open, that window's samples; each event's metrics are computed
    by :func:`window_metrics` when its window closes, from arrays equal
    element for element to the ones :func:`event_metrics` slices out of a
    full trajectory, so both give identical values.

    Parameters
    ----------
    plant : HybridPlant
        Gives the derived signals (:meth:`HybridPlant.signals`).
    t : ndarray, (n_t,)
        s, the full log grid (``arange(n_t) * h``).
    scenario : Scenario
    design_shuffle_hz : float
        Hz.
    """

    def __init__(self, plant, t, scenario, design_shuffle_hz: float):
        self.plant = plant
        self.n = plant.params.n
        self.n_t = t.size
        self.t = t
        self.hz = float(design_shuffle_hz)
        self.dt = t[1] - t[0]
        self.sos = jerk_filter(self.dt)
        self.zi = None
        self.done = 0  # rows processed
        self.windows = []
        for ev, prev, t0, t1, w in event_windows(scenario, t):
            rows = np.nonzero(w)[0]
            a, b = int(rows[0]), int(rows[-1])
            # The jerk at a row is a central difference: one filtered row either side.
            self.windows.append({"ev": ev, "prev": prev, "t0": t0, "t1": t1, "a": a, "b": b,
                                 "fa": max(a - 1, 0), "fb": min(b + 1, self.n_t - 1), "buf": None, "closed": False})
        self.metrics = [dict() for _ in range(self.n)]

    def feed(self, z, mode, motor, events):
        """Process the next rows of the log.

        Parameters
        ----------
        z : ndarray, (m, n, 6)
            Plant states of the next ``m`` rows (see :meth:`HybridPlant.step`).
        mode : ndarray, (m, n)
        motor : ndarray, (m, n)
            Motor torque held from each row, N m.
        events : list of Event
            Mode switches so far (every window that closes here is complete).
        """
        m = z.shape[0]
        r0, r1 = self.done, self.done + m
        sig = self.plant.signals(z, mode)
        accel = sig["accel"]
        load = self.plant.params.road_load(z[..., 2])
        if self.zi is None:
            # Settled on the initial acceleration, as event_metrics starts it.
            self.zi = lowpass_settled_state(self.sos, accel[0])
        acc_f, self.zi = lowpass(self.sos, accel, self.zi)
        for w in self.windows:
            if w["closed"]:
                continue
            if w["buf"] is None and w["fa"] < r1 and w["fb"] >= r0:
                L, F = w["b"] - w["a"] + 1, w["fb"] - w["fa"] + 1
                w["buf"] = {"Ts": np.empty((L, self.n)), "motor": np.empty((L, self.n)),
                            "accel": np.empty((L, self.n)), "load": np.empty((L, self.n)),
                            "acc_f": np.empty((F, self.n))}
            if w["buf"] is None:
                continue
            buf = w["buf"]
            lo, hi = max(w["a"], r0), min(w["b"] + 1, r1)
            if lo < hi:
                for key, src in (("Ts", sig["shaft_torque"]), ("motor", motor), ("accel", accel), ("load", load)):
                    buf[key][lo - w["a"]:hi - w["a"]] = src[lo - r0:hi - r0]
            lo, hi = max(w["fa"], r0), min(w["fb"] + 1, r1)
            buf["acc_f"][lo - w["fa"]:hi - w["fa"]] = acc_f[lo - r0:hi - r0]
            if w["fb"] < r1:
                self._close(w, events)
        self.done = r1

    def _close(self, w, events):
        buf, w["buf"], w["closed"] = w["buf"], None, True
        # Rows a..b of the gradient over rows fa..fb: the same differences as
        # over the whole log (one-sided only where the log itself ends).
        jerk = np.gradient(buf["acc_f"], self.dt, axis=0)[w["a"] - w["fa"]:w["b"] - w["fa"] + 1]
        tw = self.t[w["a"]:w["b"] + 1].copy()
        by_vehicle = [[] for _ in range(self.n)]
        for e in events:
            by_vehicle[e.vehicle].append(e)
        col = np.ascontiguousarray
        for v in range(self.n):
            self.metrics[v][w["ev"].name] = window_metrics(
                w["ev"], w["prev"], w["t0"], w["t1"], tw, col(buf["Ts"][:, v]), col(buf["motor"][:, v]),
                col(buf["accel"][:, v]), col(jerk[:, v]), by_vehicle[v], self.hz, col(buf["load"][:, v]),
                demand_coefficients(self.plant.params, v))

    def result(self) -> list:
        """Per-vehicle metrics, ``[{event_name: {metric: value}}]`` (every window closed)."""
        open_ = [w["ev"].name for w in self.windows if not w["closed"]]
        if open_ or self.done != self.n_t:
            raise RuntimeError(f"log fed up to row {self.done} of {self.n_t}: windows {open_} still open")
        # Events in scenario order, as event_metrics lists them.
        return [{w["ev"].name: m[w["ev"].name] for w in self.windows} for m in self.metrics]
