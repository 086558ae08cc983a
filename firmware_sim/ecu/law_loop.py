"""The spec loop with the optimal feedforward's compact law in place of the rate limiter.

The law (:mod:`calib.feedforward_law`, docs/optimal_feedforward.md) is, per
request class, a rate limiter with its own slope factor followed by a FIR
filter of its output. :class:`LawLoop` runs it on any request signal, under
every controller that has a feedforward (``ff``, ``lqr``, ``empc``,
``empc_lash``), with the spec loop's faults, resets and ``empc_lash``
hand-overs. It is the Python reference of the law: the C loop does not run
it yet (``calib simulate --feedforward optimal`` is a Python-engine run).
"""

from __future__ import annotations

import numpy as np

from calib.feedforward_law import rate_limiter_law, step_classes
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
    :class:`~firmware_sim.ecu.ecu_loop.EcuState`.
    """

    def __init__(self, tables, controller: str, laws, period: float):
        if controller not in LAW_CONTROLLERS:
            raise ValueError(f"LawLoop: controller {controller!r} has no feedforward the law replaces "
                             f"(one of {', '.join(LAW_CONTROLLERS)})")
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"LawLoop: period must be a positive number of seconds (got {period!r})")
        super().__init__(tables, controller)
        self._period = float(period)
        # The classes' laws, then the rate limiter for reversals (index len(laws)).
        laws = [*laws, rate_limiter_law(np.asarray(laws[0].taps).size)]
        self._taps = np.stack([np.asarray(law.taps, dtype=float) for law in laws])
        self._slopes = np.array([float(law.slope) for law in laws])
        self._reversal = len(laws) - 1
        self._restarting = False
        self._held = np.zeros(0, dtype=bool)

    def init(self, n, request, mass, gear):
        state = super().init(n, request, mass, gear)
        d_ff = np.array(state.d_ff, dtype=float)
        # Settled at d_ff; the first sample chooses the class (d_prev NaN).
        self._r, self._d_prev = d_ff.copy(), np.full(n, np.nan)
        self._cls = np.zeros(n, dtype=np.int64)
        self._hist = np.repeat(d_ff[:, None], self._taps.shape[1], axis=1)
        return state

    def _restart(self, where, value):
        """The law's state at ``value`` (N m) where ``where``; the class is chosen again."""
        self._r = np.where(where, value, self._r)
        self._d_prev = np.where(where, np.nan, self._d_prev)
        self._hist = np.where(where[:, None], value[:, None], self._hist)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        out, new = super().step(state, omega_m, omega_w, request, mass, gear)
        moved = new.d_ff != self._out
        if moved.any():
            self._restart(moved, new.d_ff)
        return out, new

    def _validate(self, state, omega_m, omega_w, request, mass, gear):
        # A non-finite request is replaced by d_ff (the spec's rule): the law then holds there.
        self._held = ~np.isfinite(np.asarray(request, dtype=float))
        return super()._validate(state, omega_m, omega_w, request, mass, gear)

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
        changed = ~(d == self._d_prev)  # d_prev is NaN after a restart: the class is chosen again
        if changed.any():
            cls = np.where((self._r >= 0.0) != (d >= 0.0), self._reversal,
                           step_classes(self._r, d, sc.K_ff, sc.d_min, self._period))
            self._cls = np.where(changed, cls, self._cls)
        self._d_prev = d.copy()
        step = self._slopes[self._cls] * sc.K_ff * np.sqrt(np.maximum(np.abs(d), sc.d_min)) * sc.ts
        self._r = np.clip(d, self._r - step, self._r + step)
        self._hist = np.concatenate([self._r[:, None], self._hist[:, :-1]], axis=1)
        out = np.clip(np.sum(self._taps[self._cls] * self._hist, axis=1), sc.torque_min, sc.torque_max)
        # A non-finite request: the spec feeds d_ff back as the request, so the rate limiter stays
        # where it is; the law holds there too and restarts from there (its own r and history moved).
        if self._held.any():
            out = np.where(self._held, state.d_ff, out)
            self._restart(self._held, state.d_ff)
        self._out = out
        return out
