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
    ``|omega_m / i - omega_w|`` when that traversal ends in contact; ``null`` if none.
``time_to_demand`` (s)
    Time after the event until the motor torque first comes within
    ``max(1 %, 1 N m)`` of the request.
``accel_p2p`` (m/s^2)
    Peak-to-peak vehicle acceleration over the first shuffle period after
    the event (``1 / shuffle_hz`` of the design model).
``jerk_rms`` (m/s^3)
    RMS over the window of the time derivative of the vehicle acceleration
    after a causal 2nd-order Butterworth low-pass at :data:`JERK_FILTER_HZ`
    (the band of shuffle and clunk that occupants feel).
``shuffle_hz`` (Hz)
    Oscillation frequency of the shaft torque about its final value, from
    the median spacing of its upward crossings (hysteresis 2 % of the
    step); ``null`` with fewer than two (no sustained oscillation).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi

__all__ = ["event_metrics", "METRIC_NAMES", "WINDOW_MAX", "FINAL_SPAN", "SETTLE_BAND_REL",
           "SETTLE_BAND_MIN", "JERK_FILTER_HZ"]

WINDOW_MAX = 3.0          # s
FINAL_SPAN = 0.5          # s
SETTLE_BAND_REL = 0.05    # of the shaft-torque step
SETTLE_BAND_MIN = 10.0    # N m
JERK_FILTER_HZ = 10.0     # Hz

METRIC_NAMES = ("peak_shaft_torque", "overshoot_pct", "settling_time", "gap_openings", "traversal_time",
                "impact_speed", "time_to_demand", "accel_p2p", "jerk_rms", "shuffle_hz")


def _none_if_nan(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)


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
    dt = t[1] - t[0]
    sos = butter(2, JERK_FILTER_HZ, btype="low", fs=1.0 / dt, output="sos")
    # Start the filter settled on the initial acceleration (no start-up jerk).
    acc_f, _ = sosfilt(sos, sig["accel"], zi=sosfilt_zi(sos) * sig["accel"][0])
    jerk = np.gradient(acc_f, dt)
    events = [e for e in result.events if e.vehicle == vehicle]
    out = {}
    times = [e.time for e in scenario.events] + [scenario.duration]
    prev_request = scenario.initial_request
    for ev, t_next in zip(scenario.events, times[1:]):
        t0, t1 = ev.time, min(t_next, ev.time + WINDOW_MAX)
        w = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        tw, Ts = t[w], sig["shaft_torque"][w]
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
        reached = np.nonzero(np.abs(sig["motor_torque"][w] - ev.request) <= tol)[0]
        to_demand = float(tw[reached[0]] - t0) if reached.size else float("nan")
        p = (tw >= t0) & (tw <= t0 + 1.0 / design_shuffle_hz)
        acc = sig["accel"][w][p]
        p2p = float(acc.max() - acc.min())
        jerk_rms = float(np.sqrt(np.mean(jerk[w] ** 2)))
        # Oscillation frequency from upward crossings of Ts - final (with
        # hysteresis): whole periods only, so an offset of the centre line
        # does not bias it.
        dev = Ts - final
        hyst = max(0.02 * abs(step), 1.0)
        state, ups = 0, []
        for j, x in enumerate(dev):
            s = 1 if x > hyst else (-1 if x < -hyst else 0)
            if s != 0 and s != state:
                if state == -1 and s == 1:
                    # Locate the zero crossing before j, linearly between samples.
                    q = j
                    while q > 0 and dev[q - 1] >= 0:
                        q -= 1
                    if q > 0:
                        ups.append(tw[q - 1] + (tw[q] - tw[q - 1]) * (-dev[q - 1]) / (dev[q] - dev[q - 1]))
                state = s
        # The median period is robust to a crossing lost in the decaying tail.
        hz = 1.0 / float(np.median(np.diff(ups))) if len(ups) >= 2 else float("nan")
        out[ev.name] = {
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
        }
        prev_request = ev.request
    return out
