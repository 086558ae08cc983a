"""Candidate compact feedforward laws against the optimum and the rate limiter (docs/optimal_feedforward.md).

Issue 27 asks for a compact law, fitted to the optimal profiles, that an
ECU runs on any request. This bench measures four families on the built-in
van's nominal point, each in the spec loop on the exact plant, with the
feedforward alone (``ff``) and with the eMPC (``empc``):

* ``s_curve``: a jerk-limited rate limiter (slope ``s K_ff sqrt(|d|)``,
  slope rate ``slope / tau``), best (s, tau) of a grid;
* ``flatness``: the flat inverse of the shuffle mode on a 3rd-order filter
  ``r`` of a rate limiter ``s K_ff``: ``d_ff = r + (2 zeta omega r' + r'') / omega^2``,
  best (s, tau) of a grid;
* ``biquad``: one 2nd-order prefilter on the request, fitted by least
  squares to the optimal profiles of the training steps;
* ``fir``: ridge regression of the optimal ``d_ff`` on the last ``NTAPS``
  rate-limiter outputs (taps summing to 1), fitted to the training steps.

Steps: tip-ins and tip-outs in contact from a settled start at 5 m/s,
``TRAIN`` to fit and ``HELD_OUT`` to test. Each row: the law's jerk RMS
as a multiple of the rate limiter's at ``K_ff`` (the grid laws: the best
whose shaft time to demand is no later), the optimum's, and the law's shaft
time to demand minus the rate limiter's.

    python bench/ff_laws.py
"""

from __future__ import annotations

import sys

import numpy as np

TRAIN = [(10, 40), (10, 120), (40, 160), (120, 30), (160, 60), (200, 20)]
HELD_OUT = [(20, 80), (30, 200), (150, 50), (80, 10)]
NTAPS = 20
RIDGE = 1e-5  # relative to the mean eigenvalue: 1e-3 already shrinks the taps (0.91-0.95 x instead of 0.69-0.91 x)
S_GRID = (1.0, 1.5, 2.0, 3.0, 5.0)
TAU_GRID = (0.01, 0.02, 0.03, 0.04, 0.06)


def _loops():
    """The law families as spec-loop subclasses (built lazily: the import is the library's)."""
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import scaled_rate_limiter

    class _Limited(SpecLoop):
        """A rate limiter of its own (the base class' d_ff is the law's output)."""

        def __init__(self, tables, controller, scale=1.0):
            super().__init__(tables, controller)
            self._K = tables.scalars.K_ff * scale
            self._u = None

        def init(self, n, request, mass, gear):
            state = super().init(n, request, mass, gear)
            self._u = np.array(state.d_ff, dtype=float)
            self.start(self._u)
            return state

        def limited(self, d):
            sc = self.tables.scalars
            step = self._K * np.sqrt(np.maximum(np.abs(d), sc.d_min)) * sc.ts
            self._u = np.clip(d, self._u - step, self._u + step)
            return self._u

        def _feedforward(self, state, d):
            sc = self.tables.scalars
            return np.clip(self.law(d), sc.torque_min, sc.torque_max)

    class SCurve(_Limited):
        def __init__(self, tables, controller, scale, tau):
            super().__init__(tables, controller, 1.0)
            self._s, self._tau = scale, tau

        def start(self, u):
            self._y, self._r = u.copy(), np.zeros_like(u)

        def law(self, d):
            sc = self.tables.scalars
            R = self._s * sc.K_ff * np.sqrt(np.maximum(np.abs(d), sc.d_min))
            A = R / self._tau
            e = d - self._y
            target = np.sign(e) * np.minimum(R, np.sqrt(2 * A * np.abs(e)))
            r = self._r + np.clip(target - self._r, -A * sc.ts, A * sc.ts)
            y = self._y + r * sc.ts
            over = (y - d) * np.sign(e) > 0
            self._y, self._r = np.where(over, d, y), np.where(over, 0.0, r)
            return self._y

    class Flatness(_Limited):
        def __init__(self, tables, controller, scale, tau, omega, two_zeta_omega):
            super().__init__(tables, controller, scale)
            self._tau, self._q = tau, 1.0 - np.exp(-tables.scalars.ts / tau)
            self._w2, self._zw = omega * omega, two_zeta_omega

        def start(self, u):
            self._x = [u.copy(), u.copy(), u.copy()]

        def law(self, d):
            u = self.limited(d)
            x1, x2, x3 = self._x
            x1 = x1 + self._q * (u - x1)
            x2 = x2 + self._q * (x1 - x2)
            x3 = x3 + self._q * (x2 - x3)
            self._x = [x1, x2, x3]
            r_dot, r_ddot = (x2 - x3) / self._tau, (x1 - 2 * x2 + x3) / self._tau ** 2
            return x3 + (self._zw * r_dot + r_ddot) / self._w2

    class Biquad(_Limited):
        def __init__(self, tables, controller, b, a):
            super().__init__(tables, controller, 1.0)
            self._b, self._a = b, a

        def start(self, u):
            self._zx, self._zy = [u.copy(), u.copy()], [u.copy(), u.copy()]

        def law(self, d):
            b, a = self._b, self._a
            y = b[0] * d + b[1] * self._zx[0] + b[2] * self._zx[1] - a[1] * self._zy[0] - a[2] * self._zy[1]
            self._zx, self._zy = [d.copy(), self._zx[0]], [y, self._zy[0]]
            return y

    class Fir(_Limited):
        def __init__(self, tables, controller, taps):
            super().__init__(tables, controller, 1.0)
            self._w = np.asarray(taps, dtype=float)

        def start(self, u):
            self._h = [u.copy() for _ in self._w]

        def law(self, d):
            self._h = [self.limited(d).copy()] + self._h[:-1]
            return sum(w * h for w, h in zip(self._w, self._h))

    return SCurve, Flatness, Biquad, Fir, scaled_rate_limiter


def step_part(d0, d1, lead, window=3.0):
    from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent

    return Scenario(name=f"step_{d0:g}_{d1:g}", duration=lead + window, initial_speed=5.0, initial_request=float(d0),
                    mass=None, gear_ratio=None, events=[ScenarioEvent(name="step", time=lead, request=float(d1), ramp=0.0)])


def fir_features(rl, d0, ntaps):
    """(N, ntaps): the rate limiter's output k, k - 1, ... (d0 before the step)."""
    x = np.concatenate([np.full(ntaps, d0), rl])
    return np.stack([x[ntaps + k - np.arange(ntaps)] for k in range(len(rl))])


def fit_fir(cases, ntaps=NTAPS, ridge=RIDGE):
    """Taps summing to 1, least squares of the optimal profiles on the rate limiter's outputs (ridge on the rest)."""
    X = np.concatenate([fir_features(rl, d0, ntaps) - d0 for d0, rl, prof in cases])
    y = np.concatenate([prof - d0 for d0, rl, prof in cases])
    A, b = X[:, 1:] - X[:, :1], y - X[:, 0]
    rest = np.linalg.solve(A.T @ A + ridge * np.trace(A.T @ A) / A.shape[1] * np.eye(ntaps - 1), A.T @ b)
    return np.concatenate([[1.0 - rest.sum()], rest])


def fit_biquad(cases):
    """Biquad with unit DC gain, output error against the optimal profiles (stable poles)."""
    from scipy.optimize import least_squares
    from scipy.signal import lfilter

    def shaped(theta, d0, d1, n):
        b, a = theta[:3].copy(), np.concatenate([[1.0], theta[3:]])
        b = b * (a.sum() / b.sum())
        return lfilter(b, a, np.full(n, d1 - d0)) + d0, b, a

    def resid(theta):
        return np.concatenate([(shaped(theta, d0, d1, prof.size)[0] - prof) / abs(d1 - d0) for d0, d1, prof in cases])

    best = None
    rng = np.random.default_rng(0)
    for _ in range(30):
        th0 = np.concatenate([[1.0], rng.normal(0, 0.5, 2), rng.normal(0, 0.3, 2)])
        res = least_squares(resid, th0)
        a = np.concatenate([[1.0], res.x[3:]])
        if np.max(np.abs(np.roots(a))) < 0.999 and (best is None or res.cost < best.cost):
            best = res
    _, b, a = shaped(best.x, 0.0, 1.0, 1)
    return b, a


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.feedforward_ocp import Drivetrain
    from firmware_sim.closed_loop.simulate import simulate
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import (LEAD, HybridPlant, _point, optimal_point, part_point,
                                                           plant_for)
    from firmware_sim.evaluation.map_checks import designed_map

    SCurve, Flatness, Biquad, Fir, _ = _loops()
    config = load_config(None)
    dataset = designed_map(config)[1]
    tables = dataset.tables("empc")
    hz = float(design_point(config).shuffle_hz)
    ts = config.controller.ts
    p = Drivetrain.from_config(config, config.vehicle.mass_nominal, config.vehicle.gear_ratio)
    J_e = 1.0 / (1.0 / (p.i ** 2 * p.J_m) + 1.0 / p.J_w)
    omega, two_zeta_omega = np.sqrt(p.k / J_e), p.c / J_e
    k0 = int(round(LEAD / ts))
    print("| ctrl | step | set | rate limiter jerk RMS | optimum | fir | biquad | flatness | s_curve |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for ctrl in ("ff", "empc"):
        solved = {}
        for d0, d1 in TRAIN + HELD_OUT:
            part = step_part(d0, d1, LEAD)
            plant = HybridPlant(plant_for(config, *part_point(part, config)), ts)
            run = simulate(part, SpecLoop(tables, ctrl), plant)
            ref = _point(run, part, hz)
            if ref["shaft_time_to_demand"] is None:
                raise SystemExit(f"the rate limiter never reaches the demand of {d0} -> {d1} N m: choose another step")
            rl = run.signals["d_ff"][k0 * plant.substeps::plant.substeps, 0][:150]
            opt = optimal_point(config, dataset, part, ctrl, hz, ref["shaft_time_to_demand"])
            solved[(d0, d1)] = (part, plant, ref, rl, opt)
            print(f"  solved {ctrl} {d0} -> {d1}: {opt.profile.status}", file=sys.stderr)
        taps = fit_fir([(float(c[0]), solved[c][3], solved[c][4].profile.d_ff) for c in TRAIN])
        b, a = fit_biquad([(float(c[0]), float(c[1]), solved[c][4].profile.d_ff) for c in TRAIN])

        def cell(part, plant, ref, loop):
            m = _point(simulate(part, loop, plant), part, hz)
            if m["shaft_time_to_demand"] is None:
                return m, f"{m['jerk_rms'] / ref['jerk_rms']:.2f} (never at the demand)"
            return m, f"{m['jerk_rms'] / ref['jerk_rms']:.2f} ({m['shaft_time_to_demand'] - ref['shaft_time_to_demand']:+.3f} s)"

        def best_of(part, plant, ref, make):
            ok = []
            for s in S_GRID:
                for tau in TAU_GRID:
                    m = _point(simulate(part, make(s, tau), plant), part, hz)
                    if m["shaft_time_to_demand"] is not None and m["shaft_time_to_demand"] <= ref["shaft_time_to_demand"] + 1e-9:
                        ok.append(m["jerk_rms"] / ref["jerk_rms"])
            return f"{min(ok):.2f}" if ok else "none as fast"

        for c in TRAIN + HELD_OUT:
            part, plant, ref, rl, opt = solved[c]
            _, fir = cell(part, plant, ref, Fir(tables, ctrl, taps))
            _, bq = cell(part, plant, ref, Biquad(tables, ctrl, b, a))
            flat = best_of(part, plant, ref, lambda s, tau: Flatness(tables, ctrl, s, tau, omega, two_zeta_omega))
            sc = best_of(part, plant, ref, lambda s, tau: SCurve(tables, ctrl, s, tau))
            print(f"| {ctrl} | {c[0]} -> {c[1]} N m | {'train' if c in TRAIN else 'held-out'} | "
                  f"{ref['jerk_rms']:.3f} | {opt.metrics['jerk_rms'] / ref['jerk_rms']:.2f} | {fir} | {bq} | {flat} | {sc} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
