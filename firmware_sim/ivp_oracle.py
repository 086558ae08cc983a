"""Independent reference of the hybrid plant: scipy ``solve_ivp`` with events.

Same physics as :mod:`firmware_sim.plant` but integrated by an adaptive
Runge-Kutta method (DOP853) at tight tolerances, with the *exact* road load
(not frozen over the sample), and mode switches located by ``solve_ivp``'s
event detection. Used to validate the exact-step plant, and in ``bench/`` as
the speed comparison. Slow by design; one vehicle at a time.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from firmware_sim.plant import GAP, NEG_CONTACT, POS_CONTACT, Event, HybridPlant, PlantState

__all__ = ["IvpPlant"]

#: Switches closer together than this count as chattering (s).
_CHATTER_DT = 1e-12


class IvpPlant(HybridPlant):
    """Drop-in for :class:`HybridPlant` (same ``step``/logging interface).

    Parameters
    ----------
    params : PlantParams
    ts : float
        Sample time, s.
    substeps : int
        Logging points per sample (same times as the exact-step plant).
    rtol, atol : float
        ``solve_ivp`` tolerances.
    """

    def __init__(self, params, ts, substeps=4, rtol=1e-10, atol=1e-12):
        super().__init__(params, ts, substeps)
        self.rtol, self.atol = rtol, atol

    def _rhs(self, v, mode, T_m):
        p = self.params
        J_m, J_w, k, c, i = p.J_m[v], p.J_w[v], p.k[v], p.c[v], p.i[v]

        def road(omega_w):
            return float(p.road_load(np.full(p.n, omega_w))[v])

        def f(t, y):
            th_d, w_m, w_w, th_b = y
            rate = w_m / i - w_w
            T_l = road(w_w)
            if mode == GAP:  # Eq. 11
                Ts, dth_b = 0.0, (rate + k / c * (th_d - th_b) if c > 0 else rate)
            else:
                Ts, dth_b = k * (th_d - th_b) + c * rate, 0.0
            return [rate, (T_m - Ts / i) / J_m, (Ts - T_l) / J_w, dth_b]

        return f

    def _events(self, v, mode):
        p = self.params
        k, c, i, alpha = p.k[v], p.c[v], p.i[v], p.alpha[v]
        if mode == GAP:
            def hi(t, y):
                return y[3] - alpha
            hi.terminal, hi.direction = True, 1.0

            def lo(t, y):
                return -y[3] - alpha
            lo.terminal, lo.direction = True, 1.0
            return [hi, lo], [POS_CONTACT, NEG_CONTACT]

        def ts_(t, y):
            return (k * (y[0] - y[3]) + c * (y[1] / i - y[2])) * (1.0 if mode == NEG_CONTACT else -1.0)
        ts_.terminal, ts_.direction = True, 1.0
        return [ts_], [GAP]

    def step(self, s: PlantState, T_m, log_z=None, log_mode=None, events=None) -> PlantState:
        p = self.params
        T_m = np.broadcast_to(np.asarray(T_m, dtype=float), (p.n,))
        new = s.copy()
        t_log = s.t + self.h * np.arange(1, self.substeps + 1)
        for v in range(p.n):
            y = np.array([s.theta_d[v], s.omega_m[v], s.omega_w[v], s.theta_b[v]])
            mode = int(s.mode[v])
            t, t_end = s.t, s.t + self.ts
            logged = 0
            last_switch, rapid, hold = -np.inf, 0, False
            while True:
                fns, targets = self._events(v, mode) if not hold else ([], [])
                sol = solve_ivp(self._rhs(v, mode, float(T_m[v])), (t, t_end), y, method="DOP853",
                                rtol=self.rtol, atol=self.atol, events=fns, dense_output=True)
                t_stop = sol.t[-1]
                # Log every requested time reached in this segment.
                while logged < self.substeps and t_log[logged] <= t_stop + 1e-15:
                    if log_z is not None:
                        zz = sol.sol(min(t_log[logged], t_stop))
                        log_z[logged, v, :4] = zz
                        log_z[logged, v, 4] = T_m[v]
                        log_z[logged, v, 5] = float(p.road_load(np.full(p.n, zz[2]))[v])
                    if log_mode is not None:
                        log_mode[logged, v] = mode
                    logged += 1
                y = sol.y[:, -1].copy()
                if sol.status != 1:  # reached t_end
                    break
                which = next(j for j, te in enumerate(sol.t_events) if te.size)
                old, mode = mode, targets[which]
                if old == GAP:
                    y[3] = mode * p.alpha[v]
                rapid = rapid + 1 if t_stop - last_switch < _CHATTER_DT else 0
                last_switch = t_stop
                if events is not None:
                    events.append(Event(v, float(t_stop), old, mode, float(y[1] / p.i[v] - y[2])))
                if rapid > 8:  # chattering at zero shaft torque: hold contact
                    mode = POS_CONTACT if y[3] > 0 else NEG_CONTACT
                    y[3] = mode * p.alpha[v]
                    self.chatter_holds[v] += 1
                    hold = True
                t = t_stop
            new.theta_d[v], new.omega_m[v], new.omega_w[v], new.theta_b[v] = y
            new.mode[v] = mode
        new.t = s.t + self.ts
        return new
