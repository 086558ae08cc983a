"""The spec loop with the optimal feedforward's compact law in place of the rate limiter.

The law (:mod:`calib.feedforward_law`, docs/optimal_feedforward.md) is, per
request class, a rate limiter with its own slope factor followed by a FIR
filter of its output. :class:`LawLoop` runs it on any request signal, under
every controller that has a feedforward (``ff``, ``lqr``, ``empc``,
``empc_lash``), with the spec loop's faults, resets and ``empc_lash``
hand-overs. It is the Python reference of the law: the C loop's ``aj_ff_law``
(``AJ_FF_LAW`` builds of an optimal map) does the same, bit for bit in double
with ``law_map=`` (tests/test_c_law.py).
"""

from __future__ import annotations

import numpy as np

from calib.feedforward_law import ClassLaw, rate_limiter_law, step_classes
from calib.feedforward_map import feedback_of
from firmware_sim.ecu.spec_loop import SpecLoop

__all__ = ["LawLoop", "LAW_CONTROLLERS"]

#: Controllers whose feedforward the law replaces (``none`` has none; the implicit MPC is a peer).
LAW_CONTROLLERS = ("ff", "lqr", "empc", "empc_lash")


class LawLoop(SpecLoop):
    """The spec loop with the rate limiter replaced by the compact law.

    Parameters
    ----------
    tables : MapTables
    controller : str
        One of :data:`LAW_CONTROLLERS`.
    laws : sequence of ClassLaw
        The law of each request class (:func:`calib.feedforward_law.fit_law`).
    period : float
        Shuffle period the classes are counted in, s
        (:func:`calib.feedforward_law.shuffle_period`).
    law_map : dict, optional
        Instead of ``laws`` and ``period``: a map's ``feedforward_law`` (sidecar layout). The law is
        then read at the grid point nearest the validated mass and gear (each axis on its own),
        chosen with the class, as the C loop's ``aj_ff_law`` does.

    Notes
    -----
    Per sample, with ``d`` the limited request: whenever ``d`` changes, the
    class is that of the step from the law's own rate-limiter output ``r``
    to ``d`` (the ramp still to run); ``r`` moves towards ``d`` at the
    class's slope factor times the rate limiter's slope; the output is the
    class's FIR of the last ``r`` values, within the motor limits.

    Faults: a non-finite request is replaced by ``d_ff`` (the spec's
    rule), so the rate limiter stays where it is; the law holds ``d_ff``
    there too and restarts from it. A faulty speed, mass or gear ratio
    leaves the request valid: the law goes on towards it, as the rate
    limiter does. Wherever the loop's ``d_ff`` ends a sample elsewhere than
    the law put it (a reset's safe state, ``empc_lash``'s hand-over) the
    law restarts there: ``r`` and the filter's history take that value,
    and the next sample chooses the class again. The hand-over's restart
    point is the spec's (from the rate limiter, then half the step left to
    the law's ``d_ff``).

    A step whose request is on the other side of zero than ``r`` (a
    reversal, through the backlash gap; zero counts as the positive side,
    as in :func:`~firmware_sim.evaluation.sim_checks.event_parts`) runs the
    rate limiter itself (slope factor 1, one unit tap): the law is fitted on steps in contact only, and through the gap it
    was measured worse than the rate limiter over the verification box (up
    to 1.11 x the jerk RMS: docs/optimal_feedforward.md, "The law in the map").

    The class is chosen whenever the request changes, so a request that
    changes every sample (a pedal ramp, noise) is a run of small steps in
    class 0; the taps of every class amplify such a signal (their 2-norm is
    about 3: docs/optimal_feedforward.md, "On requests that are not steps").

    The law's state is held in this object (one run at a time), not in
    :class:`~firmware_sim.ecu.ecu_loop.EcuState` (the C loop holds it in
    ``aj_ctx_t``). The FIR is summed in tap order, as in C.
    """

    def __init__(self, tables, controller: str, laws=None, period: float = None, law_map=None):
        if controller not in LAW_CONTROLLERS:
            raise ValueError(f"LawLoop: controller {controller!r} has no feedforward the law replaces "
                             f"(one of {', '.join(LAW_CONTROLLERS)})")
        super().__init__(tables, controller)
        if law_map is not None:
            arr = law_map[feedback_of(controller)]
            slopes = np.asarray(arr["slope_factor"], dtype=float)
            nm, ng, nc = slopes.shape
            self._slopes = slopes.reshape(nm * ng, nc)
            self._taps = np.asarray(arr["taps"], dtype=float).reshape(nm * ng, nc, -1)
            self._periods = np.asarray(law_map["shuffle_period"], dtype=float).reshape(nm * ng)
            self._axes = (np.asarray(tables.mass_axis, dtype=float), np.asarray(tables.gear_axis, dtype=float))
        else:
            if laws is None or period is None:
                raise ValueError("LawLoop: give laws and period (one grid point), or law_map")
            if not (np.isfinite(period) and period > 0):
                raise ValueError(f"LawLoop: period must be a positive number of seconds (got {period!r})")
            self._slopes = np.array([[float(law.slope) for law in laws]])
            self._taps = np.stack([np.asarray(law.taps, dtype=float) for law in laws])[None]
            self._periods = np.array([float(period)])
            self._axes = None
        # The reversal's law (index nc): the rate limiter, slope factor 1 and one unit tap.
        rl = rate_limiter_law(self._taps.shape[2])
        n_pts = self._slopes.shape[0]
        self._slopes = np.concatenate([self._slopes, np.ones((n_pts, 1))], axis=1)
        self._taps = np.concatenate([self._taps, np.broadcast_to(rl.taps, (n_pts, 1, rl.taps.size))], axis=1)
        self._reversal = self._slopes.shape[1] - 1
        self._restarting = False
        self._held = np.zeros(0, dtype=bool)

    def point_laws(self, point: int = 0):
        """``(laws, period)``: the classes' laws at ``point`` (row-major grid index, 0 for a one-point
        loop) as :class:`~calib.feedforward_law.ClassLaw` (no figures), and the shuffle period, s."""
        n = self._reversal  # the row after the classes' is the reversals' rate limiter
        laws = [ClassLaw(float(self._slopes[point, k]), self._taps[point, k].copy(), [], [], []) for k in range(n)]
        return laws, float(self._periods[point])

    def init(self, n, request, mass, gear):
        state = super().init(n, request, mass, gear)
        d_ff = np.array(state.d_ff, dtype=float)
        # Settled at d_ff; the first sample chooses the class (d_prev NaN).
        self._r, self._d_prev = d_ff.copy(), np.full(n, np.nan)
        self._cls = np.zeros(n, dtype=np.int64)
        self._pt = np.zeros(n, dtype=np.int64)
        self._hist = np.repeat(d_ff[:, None], self._taps.shape[2], axis=1)
        self._still = np.zeros(n, dtype=np.int64)
        self._last = d_ff.copy()
        return state

    def _restart(self, where, value):
        """The law's state at ``value`` (N m) where ``where``; the class is chosen again."""
        self._r = np.where(where, value, self._r)
        self._d_prev = np.where(where, np.nan, self._d_prev)
        self._hist = np.where(where[:, None], value[:, None], self._hist)
        self._still = np.where(where, 0, self._still)
        self._last = np.where(where, value, self._last)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        out, new = super().step(state, omega_m, omega_w, request, mass, gear)
        moved = new.d_ff != self._out
        if moved.any():
            self._restart(moved, new.d_ff)
        return out, new

    def _validate(self, state, omega_m, omega_w, request, mass, gear):
        # A non-finite request is replaced by d_ff (the spec's rule): the law then holds there.
        self._held = ~np.isfinite(np.asarray(request, dtype=float))
        valid = super()._validate(state, omega_m, omega_w, request, mass, gear)
        self._mass, self._gear = valid[1], valid[2]
        return valid

    def _lash_restart(self, P, state, twist, d, d_ff):
        # The spec's restart (from the rate limiter); the law then restarts from its result (step).
        self._restarting = True
        try:
            return super()._lash_restart(P, state, twist, d, d_ff)
        finally:
            self._restarting = False

    def _feedforward(self, state, d):
        if self._restarting:
            return super()._feedforward(state, d)
        sc = self.tables.scalars
        ntaps = self._taps.shape[2]
        changed = ~(d == self._d_prev)  # d_prev is NaN after a restart: the class is chosen again
        # Settled: r stood still for ntaps samples under the same taps and d is where it was, so the
        # window holds r alone: the output is the last one (aj_ff_law repeats it, to the sign of a zero).
        settled = ~changed & (self._still >= ntaps)
        if changed.any():
            if self._axes is not None:
                # The grid point nearest the validated mass and gear, each axis on its own (aj_ff_law_nearest).
                i = np.argmin(np.abs(self._axes[0][None, :] - self._mass[:, None]), axis=1)
                j = np.argmin(np.abs(self._axes[1][None, :] - self._gear[:, None]), axis=1)
                self._pt = np.where(changed, i * self._axes[1].size + j, self._pt)
            # The class of the ramp from r to d (d is finite: a non-finite request is replaced by d_ff).
            cls = step_classes(self._r, d, sc.K_ff, sc.d_min, self._periods[self._pt])
            cls = np.where((self._r >= 0.0) != (d >= 0.0), self._reversal, cls)
            self._cls = np.where(changed, cls, self._cls)
            self._still = np.where(changed, 0, self._still)
            self._d_prev = np.where(changed, d, self._d_prev)  # as aj_ff_law: the request of the class choice
        mag = np.abs(d)
        step = ((self._slopes[self._pt, self._cls] * sc.K_ff) * np.sqrt(np.where(mag > sc.d_min, mag, sc.d_min))) * sc.ts
        lo, hi = self._r - step, self._r + step
        r = np.where(d < lo, lo, np.where(d > hi, hi, d))
        self._still = np.where(~settled & (r != self._r), 0, self._still)
        self._r = np.where(settled, self._r, r)
        self._hist = np.where(settled[:, None], self._hist,
                              np.concatenate([self._r[:, None], self._hist[:, :-1]], axis=1))
        taps = self._taps[self._pt, self._cls]
        acc = taps[:, 0] * self._hist[:, 0]
        for k in range(1, taps.shape[1]):  # in tap order, as aj_ff_law (a bit-identical sum)
            acc = acc + taps[:, k] * self._hist[:, k]
        acc = np.where(self._cls == self._reversal, self._r, acc)  # a reversal: the rate limiter's output
        out = np.where(acc < sc.torque_min, sc.torque_min, np.where(acc > sc.torque_max, sc.torque_max, acc))
        out = np.where(settled, self._last, out)
        self._still = np.where(settled, self._still, self._still + 1)
        self._last = out
        # A non-finite request: the spec feeds d_ff back as the request, so the rate limiter stays
        # where it is; the law holds there too and restarts from there (its own r and history moved).
        if self._held.any():
            out = np.where(self._held, state.d_ff, out)
            self._restart(self._held, state.d_ff)
        self._out = out
        return out
