"""The usable events of a trace: torque steps from a steady torque, each cut into a fit window.

An engineer drives tip-ins and tip-outs with the anti-jerk controller off;
each is a fast change of motor torque after a stretch of steady torque. The
fit starts every window from a settled drivetrain (both inertias
accelerating together, the shaft in contact on the side of its torque), so
a window starts :data:`PRE` s before its step and the torque must have been
steady over that stretch. A step whose torque changes sign crosses the
backlash gap (a reversal): only those tell the gap's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FIT_PERIOD", "PRE", "POST", "MIN_POST", "MIN_STEP", "Window", "fit_period", "on_grid", "find_windows",
           "traces_windows"]

#: s, sample period the fit runs at (or the trace's own, if coarser): the ECU
#: task rate, ten samples per period of a 10 Hz shuffle.
FIT_PERIOD = 0.01
#: s, steady torque before a step (the window's settled start).
PRE = 0.3
#: s, window length after the step: about eight shuffle periods at 5 Hz.
POST = 1.7
#: s, shortest stretch after a step that is still used (a step closer to the
#: next step or the trace's end is skipped).
MIN_POST = 1.0
#: N m, smallest torque step used: about 10 % of a small tip-in; smaller
#: ones excite the shuffle too little above the sensors' noise.
MIN_STEP = 15.0
#: N m, largest torque change over the steady stretch (plus 5 % of the level).
STEADY_TOL = 2.0
#: s, a step is the torque's change within this time.
STEP_SPAN = 0.3


@dataclass(frozen=True)
class Window:
    """One event of a trace on the fit grid.

    Attributes
    ----------
    trace : int
        Index of the trace (the order the files were given).
    source : str
        The trace's file.
    name : str
        ``<kind>@<time>``, e.g. ``tip_in@6.00s``.
    kind : {"tip_in", "tip_out", "reversal_in", "reversal_out"}
        A reversal changes the torque's sign (crosses the backlash gap).
    t_step : float
        s, trace time of the step.
    t0 : float
        s, trace time of the window's first sample.
    h : float
        s, sample period.
    torque : ndarray, (L,)
        N m, motor torque held over ``[t0 + j h, t0 + (j + 1) h)``.
    motor_speed, wheel_speed : ndarray, (L + 1,)
        rad/s, measured at ``t0 + j h``.
    gear : float
        -, gear ratio over the window.
    gear_from_channel : bool
        Whether ``gear`` comes from the trace's gear channel (else the base config's).
    mass : float or None
        kg, the trace's mass channel over the window (None: no channel).
    """

    trace: int
    source: str
    name: str
    kind: str
    t_step: float
    t0: float
    h: float
    torque: np.ndarray
    motor_speed: np.ndarray
    wheel_speed: np.ndarray
    gear: float
    mass: float | None
    gear_from_channel: bool = False

    @property
    def reversal(self) -> bool:
        """Whether the step crosses the backlash gap."""
        return self.kind.startswith("reversal")

    @property
    def samples(self) -> int:
        """Torque samples ``L`` (the window lasts ``L h`` s)."""
        return int(self.torque.size)


def _decimation(t) -> tuple[float, int]:
    """``(dt, N)``: the trace's median sample period and the whole number of its samples per fit sample."""
    dt = float(np.median(np.diff(t)))
    return dt, max(1, int(round(FIT_PERIOD / dt)))


def fit_period(t) -> float:
    """The fit's sample period for a trace sampled at ``t`` (s): an integer
    multiple of its median period, :data:`FIT_PERIOD` or just above."""
    dt, n = _decimation(t)
    return dt * n


def on_grid(trace, h: float):
    """``(t, motor_speed, wheel_speed, torque, gear, mass)`` on a uniform grid of period ``h`` from the trace's start.

    A trace sampled uniformly at ``h / N`` gives every ``N``-th sample as
    logged (no interpolation, no drift of the grid against the samples);
    otherwise speeds, gear and mass are interpolated linearly and the torque
    is the value in force at each grid time (zero-order hold, as a logged
    command is).
    """
    t = np.asarray(trace.t, dtype=float)
    dt, n_dec = _decimation(t)
    steps = np.diff(t)
    if abs(dt * n_dec - h) <= 1e-6 * h and np.ptp(steps) <= 1e-6 * dt:
        pick = lambda y: None if y is None else np.asarray(y, dtype=float)[::n_dec].copy()  # noqa: E731
        return t[::n_dec].copy(), pick(trace.motor_speed), pick(trace.wheel_speed), pick(trace.motor_torque), \
            pick(trace.gear_ratio), pick(trace.mass)
    n = int(np.floor((t[-1] - t[0]) / h + 1e-6)) + 1
    grid = t[0] + np.arange(n) * h
    # The torque in force at each grid time: the last logged sample at or before it
    # (a grid time within 0.1 % of a period before its sample counts as at it).
    held = np.clip(np.searchsorted(t, grid + 1e-3 * h, side="right") - 1, 0, t.size - 1)
    lin = lambda y: None if y is None else np.interp(grid, t, np.asarray(y, dtype=float))  # noqa: E731
    return grid, lin(trace.motor_speed), lin(trace.wheel_speed), np.asarray(trace.motor_torque, float)[held], \
        lin(trace.gear_ratio), lin(trace.mass)


def find_windows(trace, index: int, default_gear: float, h: float | None = None, prefix: str = "") -> tuple[list, list]:
    """The usable events of ``trace``, and the steps it skipped with the reason.

    Parameters
    ----------
    trace : calib.identify.traces.Trace
    index : int
        The trace's position among the files.
    default_gear : float
        -, gear ratio when the trace has no gear channel (the base config's).
    h : float, optional
        s, fit period (default :func:`fit_period`).
    prefix : str
        Put before every event's name (``calib identify`` gives the file's
        name when there are several files, so names stay unique).

    Returns
    -------
    windows : list of Window
    skipped : list of str
        One line per step found but not used, e.g. ``tip_in@4.00s: torque not
        steady over the 0.3 s before it``.
    """
    h = fit_period(trace.t) if h is None else h
    t, wm, ww, tq, gear, mass = on_grid(trace, h)
    pre, post, min_post, span = (max(1, int(round(x / h))) for x in (PRE, POST, MIN_POST, STEP_SPAN))
    noise = _torque_noise(tq)
    steps = _steps(tq, span, noise)
    windows, skipped = [], []
    for j, k in enumerate(steps):
        before, after = tq[max(k - pre, 0):k], tq[k:k + span + 1]
        level0 = float(np.median(before)) if before.size else float(tq[0])
        level1 = float(np.median(tq[k + span:k + 2 * span + 1])) if k + span < tq.size else float(after[-1])
        kind = _kind(level0, level1)
        name = f"{prefix}{kind}@{t[k]:.2f}s"
        nxt = steps[j + 1] - pre if j + 1 < len(steps) else tq.size
        end = min(k + post, nxt, tq.size)
        if k < pre:
            skipped.append(f"{name}: less than {PRE:g} s of trace before it")
        elif np.ptp(before) > STEADY_TOL + 0.05 * abs(level0) + 8.0 * noise:
            skipped.append(f"{name}: torque not steady over the {PRE:g} s before it (it moved {np.ptp(before):.1f} N m)")
        elif end - k < min_post:
            skipped.append(f"{name}: only {(end - k) * h:.2f} s before the next step or the trace's end "
                           f"(at least {MIN_POST:g} s)")
        else:
            sl = slice(k - pre, end)
            g = float(np.mean(gear[sl])) if gear is not None else float(default_gear)
            m = float(np.mean(mass[sl])) if mass is not None else None
            windows.append(Window(index, str(trace.path), name, kind, float(t[k]), float(t[k - pre]), h,
                                  tq[sl][:-1].copy(), wm[sl].copy(), ww[sl].copy(), g, m, gear is not None))
    return windows, skipped


def _torque_noise(tq) -> float:
    """N m, RMS noise of the torque signal from its sample-to-sample differences (robust: the
    steps are a few samples of many), 0 for a clean command."""
    d = np.diff(tq)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0)) if d.size else 0.0


def _steps(tq, span, noise=0.0):
    """Sample indices where the torque starts a change of at least :data:`MIN_STEP` within ``span`` samples."""
    n = tq.size
    if n <= span:
        return []
    change = np.abs(tq[span:] - tq[:-span])  # change[k]: from k to k + span
    # A sample belongs to the step once it leaves the level before it by more than
    # the noise could (an inverter's torque estimate is noisy; a command is not).
    leave = max(0.5 * STEADY_TOL, 5.0 * noise)
    out, k = [], 0
    while k < change.size:
        if change[k] >= MIN_STEP:
            level = float(np.median(tq[max(k - span, 0):k + 1]))
            k0 = k + 1 + int(np.argmax(np.abs(tq[k + 1:k + span + 1] - level) > leave))
            out.append(k0)
            k = k0 + span
        else:
            k += 1
    return out


def _kind(level0: float, level1: float) -> str:
    up = level1 > level0
    if np.sign(level0) != np.sign(level1) and level0 != 0.0 and level1 != 0.0:
        return "reversal_in" if up else "reversal_out"
    return "tip_in" if up else "tip_out"


def traces_windows(traces, default_gear: float, prefixes=None) -> tuple[list, list]:
    """The usable events of every trace, on one fit period (the coarsest trace's), and the steps skipped.

    Parameters
    ----------
    traces : sequence of calib.identify.traces.Trace
    default_gear : float
        -, gear ratio of traces without a gear channel.
    prefixes : sequence of str, optional
        Event-name prefix of each trace (:func:`find_windows`); default none.

    Returns
    -------
    windows : list of Window
    skipped : list of str
        ``FILE: <reason>`` per step found but not used.
    """
    h = max(fit_period(tr.t) for tr in traces)
    prefixes = [""] * len(traces) if prefixes is None else prefixes
    windows, skipped = [], []
    for j, (tr, prefix) in enumerate(zip(traces, prefixes)):
        w, s = find_windows(tr, j, default_gear, h, prefix)
        windows += w
        skipped += [f"{tr.path}: {line}" for line in s]
    return windows, skipped
