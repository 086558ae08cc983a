"""Independent oracle of the hybrid plant: scipy ``solve_ivp`` with events.

Written from the thesis equations alone (Eqs. 6-20, road load as in
:class:`calib.config.RoadLoad`), sharing no code with
:mod:`firmware_sim.vehicle.plant` beyond its data types (parameters, state, event
record): the right-hand side, the switching functions, the quasi-steady
initial state, the road load and the derived signals are all restated here.
Integrated by an adaptive Runge-Kutta method (DOP853) at tight tolerances,
with the *exact* road load (not frozen over the sample) and mode switches
located by ``solve_ivp``'s event detection. Used to validate the exact-step
plant, and in ``bench/`` as the speed comparison. Slow by design; one vehicle
at a time.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from firmware_sim.vehicle.plant import GAP, NEG_CONTACT, POS_CONTACT, Event, PlantParams, PlantState

__all__ = ["IvpPlant", "road_load_torque"]

#: Switches closer together than this count as chattering (s).
_CHATTER_DT = 1e-12
#: Speed scale of the smoothed sign of rolling resistance, m/s.
_ROLLING_SIGN_SPEED = 0.1


def road_load_torque(p: PlantParams, v: int, omega_w: float) -> float:
    """Load torque at the wheel of vehicle ``v``, N m, at wheel speed ``omega_w`` (rad/s).

    Rolling resistance ``C_rr m g cos(grade)`` with a tanh-smoothed sign of the
    speed, climbing force ``m g sin(grade)`` and aerodynamic drag
    ``rho c_d A u |u| / 2`` at road speed ``u = omega_w r_w``, times ``r_w``.
    """
    u = omega_w * p.r_w[v]
    weight = p.mass[v] * p.gravity[v]
    force = (p.rolling[v] * weight * np.cos(p.grade[v]) * np.tanh(u / _ROLLING_SIGN_SPEED)
             + weight * np.sin(p.grade[v]) + 0.5 * p.air_density[v] * p.drag_area[v] * u * abs(u))
    return float(p.r_w[v] * force)


class IvpPlant:
    """Drop-in for :class:`~firmware_sim.vehicle.plant.HybridPlant` in :func:`~firmware_sim.closed_loop.simulate.simulate`.

    Parameters
    ----------
    params : PlantParams
    ts : float
        Sample time, s.
    substeps : int
        Logging points per sample.
    rtol, atol : float
        ``solve_ivp`` tolerances.
    """

    def __init__(self, params: PlantParams, ts: float, substeps: int = 4, rtol: float = 1e-10, atol: float = 1e-12):
        self.params = params
        self.ts = float(ts)
        self.substeps = int(substeps)
        self.h = self.ts / self.substeps
        self.rtol, self.atol = rtol, atol
        self.chatter_holds = np.zeros(params.n, dtype=np.int64)

    def settled_state(self, request, omega_w) -> PlantState:
        """Contact with zero twist rate under a constant motor torque ``request`` (N m).

        With ``omega_m = i omega_w`` held, ``J_m omega_m' = T_m - T_s / i`` and
        ``J_w omega_w' = T_s - T_l`` give the shaft torque
        ``T_s = (T_m / J_m + i T_l / J_w) / (1 / (i J_m) + i / J_w)``; the
        backlash rests on the stop of its sign and the twist carries ``T_s``.
        """
        p = self.params
        T_m = np.broadcast_to(np.asarray(request, dtype=float), (p.n,))
        w = np.broadcast_to(np.asarray(omega_w, dtype=float), (p.n,))
        theta_d, theta_b, mode = np.empty(p.n), np.empty(p.n), np.empty(p.n, dtype=np.int8)
        for v in range(p.n):
            J_m, J_w, i = p.J_m[v], p.J_w[v], p.i[v]
            T_l = road_load_torque(p, v, float(w[v]))
            T_s = (T_m[v] / J_m + i * T_l / J_w) / (1.0 / (i * J_m) + i / J_w)
            mode[v] = POS_CONTACT if T_s >= 0 else NEG_CONTACT
            theta_b[v] = mode[v] * p.alpha[v]
            theta_d[v] = theta_b[v] + T_s / p.k[v]
        return PlantState(0.0, theta_d, p.i * w, w.copy(), theta_b, mode)

    def _shaft_torque(self, v, mode, y):
        """Eq. 13 in contact; zero in the gap (Eq. 11 makes the shaft end follow)."""
        p = self.params
        if mode == GAP:
            return 0.0
        return p.k[v] * (y[0] - y[3]) + p.c[v] * (y[1] / p.i[v] - y[2])

    def _rhs(self, v, mode, T_m):
        p = self.params
        J_m, J_w, k, c, i = p.J_m[v], p.J_w[v], p.k[v], p.c[v], p.i[v]

        def f(t, y):
            rate = y[1] / i - y[2]
            if mode == GAP:  # Eq. 11: massless shaft end, no torque through the gap
                dth_b = rate + k / c * (y[0] - y[3]) if c > 0 else rate
            else:
                dth_b = 0.0
            T_s = self._shaft_torque(v, mode, y)
            return [rate, (T_m - T_s / i) / J_m, (T_s - road_load_torque(p, v, y[2])) / J_w, dth_b]

        return f

    def _events(self, v, mode):
        """Switching functions of ``mode`` (Fig. 5), each crossing zero upwards, and the mode they lead to."""
        alpha = self.params.alpha[v]
        if mode == GAP:
            def hit_positive(t, y):
                return y[3] - alpha

            def hit_negative(t, y):
                return -y[3] - alpha

            fns, targets = [hit_positive, hit_negative], [POS_CONTACT, NEG_CONTACT]
        else:
            def lose_contact(t, y):  # shaft torque changing sign leaves the contact
                return -mode * self._shaft_torque(v, mode, y)

            fns, targets = [lose_contact], [GAP]
        for fn in fns:
            fn.terminal, fn.direction = True, 1.0
        return fns, targets

    def step(self, s: PlantState, T_m, log_z=None, log_mode=None, events=None) -> PlantState:
        """Advance every vehicle by ``ts`` with motor torque ``T_m`` (N m) held (``s`` not modified)."""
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
                while logged < self.substeps and t_log[logged] <= t_stop + 1e-15:
                    if log_z is not None:
                        zz = sol.sol(min(t_log[logged], t_stop))
                        log_z[logged, v, :4] = zz
                        log_z[logged, v, 4] = T_m[v]
                        log_z[logged, v, 5] = road_load_torque(p, v, zz[2])
                    if log_mode is not None:
                        log_mode[logged, v] = mode
                    logged += 1
                y = sol.y[:, -1].copy()
                if sol.status != 1:  # reached t_end
                    break
                which = next(j for j, te in enumerate(sol.t_events) if te.size)
                old, mode = mode, targets[which]
                if old == GAP:
                    y[3] = mode * p.alpha[v]  # onto the stop exactly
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

    def signals(self, z, mode):
        """``shaft_torque`` (N m), ``theta_b`` (rad) and vehicle ``accel`` (m/s^2) of logged states.

        ``z`` (..., n, 6) as logged by :meth:`step`, ``mode`` (..., n).
        """
        p = self.params
        z = np.asarray(z, dtype=float)
        mode = np.asarray(mode)
        T_s = np.zeros(mode.shape)
        accel = np.zeros(mode.shape)
        for idx in np.ndindex(mode.shape):
            v = idx[-1]
            y = z[idx]
            T_s[idx] = self._shaft_torque(v, int(mode[idx]), y)
            accel[idx] = p.r_w[v] * (T_s[idx] - road_load_torque(p, v, y[2])) / p.J_w[v]
        return {"shaft_torque": T_s, "theta_b": z[..., 3].copy(), "accel": accel}
