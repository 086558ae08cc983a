"""Optimal feedforward profiles: the torque step solved as an optimal control problem (CasADi + IPOPT).

The thesis' first Future Work item asks whether an optimal feedforward beats
the rate limiter of Eq. 21. This module answers it offline, per vehicle and
request step, by direct multiple shooting.

Model (one vehicle, wheel side; thesis Eqs. 6-20 with the gap smoothed)::

    dtheta_d/dt = omega_m / i - omega_w
    J_m domega_m/dt = T_m - T_s / i
    J_w domega_w/dt = T_s - T_l(omega_w)
    T_s = k dz(theta_d) + c sigma(theta_d) dtheta_d/dt
    dz(x) = ((x - alpha) + sqrt((x - alpha)^2 + eps^2)) / 2
            + ((x + alpha) - sqrt((x + alpha)^2 + eps^2)) / 2
    sigma = d dz / dx                                  (0 in the gap, 1 in contact)
    T_l = r_w (F_roll tanh(v / 0.1) + F_grade + D v sqrt(v^2 + 0.01^2)),  v = r_w omega_w

``eps`` (:data:`GAP_SMOOTHING` alpha) smooths the stops so IPOPT has
gradients; every profile is then re-simulated on the exact hybrid plant
(``firmware_sim``), and only those figures are reported.

Discretisation: the motor torque is held over each controller sample
``ts`` (ZOH, as the ECU applies it); each sample is integrated by
:data:`SUBSTEPS` RK4 steps of ``h = ts / SUBSTEPS``. The vehicle
acceleration ``a = r_w (T_s - T_l) / J_w`` at every sub-step goes through
the jerk metric's own 10 Hz Butterworth section (``jerk_sos``), and the
jerk is its central difference, as ``firmware_sim.closed_loop.metrics``
computes ``jerk_rms`` (``np.gradient``, here without its two one-sided ends).

Problem, for a step of the request from ``d0`` to ``d1`` at t = 0 (from
the plant state given, or settled on the stop of ``d0``)::

    minimise   sum_j jerk_j^2 h  +  w_T sum_k (T_k - T_{k-1})^2 / ts
    subject to the model, T_min <= T_k <= T_max,
               |T_s(t) - T_s*| <= BAND_SHARE band   for every sub-step t >= t_d,
               T_k = d1 over the last TAIL samples, dtheta_d / dt = 0 at the end,

with ``T_s* = a d1 + b T_l`` the demanded shaft torque and ``band`` the
settling band of ``shaft_time_to_demand`` (5 % of the step, at least
10 N m): a profile feasible for ``t_d`` reaches the demand on the shaft by
``t_d`` and stays there, with no twist rate at the end of the horizon (a
residual oscillation within the band is not excluded). ``w_T`` (:data:`TORQUE_WEIGHT`) is a small
regulariser of the torque's own rate (it keeps the solution unique where
the jerk does not see the torque, in the gap).

With the eMPC in the loop (``ecu`` given) the decision is the feedforward
output ``d_ff`` and the model carries the ECU's linear part exactly as
the loop computes it (Eqs. 36-45): ``u = K (F0 d_ff - xh) + (1 + gamma)
u_prev``, ``T = d_ff + u``, ``xh+ = A xh + B T + L (y - xh_2)`` with
``y = omega_m / i - omega_w`` measured at the sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

#: Sub-steps per controller sample (RK4), as the plant logs (``substeps=4``).
SUBSTEPS = 4
#: Smoothing of the stops, as a share of the half gap alpha.
GAP_SMOOTHING = 0.02
#: Weight of the torque's rate in the cost, (m/s^3)^2 s per (N m)^2 / s.
TORQUE_WEIGHT = 1e-6
#: Samples at the end of the horizon where the profile must rest at d1, settled.
TAIL = 10
#: Share of the settling band the model is held to (the exact plant's stops are not smoothed).
BAND_SHARE = 0.8
#: The settling band of ``shaft_time_to_demand``: share of the shaft-torque step, least N m
#: (``SETTLE_BAND_REL``, ``SETTLE_BAND_MIN`` of ``firmware_sim.closed_loop.metrics``; ``calib``
#: imports nothing of ours).
BAND_REL, BAND_MIN = 0.05, 10.0


@dataclass(frozen=True)
class Drivetrain:
    """One vehicle's parameters (wheel side), SI units.

    Attributes
    ----------
    J_m, J_w : kg m^2.  k : N m/rad.  c : N m s/rad.  alpha : half gap, rad.
    i : gear ratio.  r_w : m.
    roll : N, ``m g C_rr cos(grade)``.  climb : N, ``m g sin(grade)``.
    drag : kg/m, ``rho c_d A / 2``.
    """

    J_m: float
    J_w: float
    k: float
    c: float
    alpha: float
    i: float
    r_w: float
    roll: float
    climb: float
    drag: float

    @classmethod
    def from_config(cls, config, mass: float, gear_ratio: float) -> "Drivetrain":
        from calib.model import load_inertia

        v, rl = config.vehicle, config.road_load
        weight = mass * rl.gravity
        return cls(J_m=v.J_m, J_w=float(load_inertia(mass, v.J_w0, v.mass_nominal, v.wheel_radius)), k=v.k, c=v.c,
                   alpha=v.alpha, i=gear_ratio, r_w=v.wheel_radius,
                   roll=weight * rl.rolling_coefficient * np.cos(rl.grade), climb=weight * np.sin(rl.grade),
                   drag=0.5 * rl.air_density * rl.drag_area)

    def demand_coefficients(self):
        """``(a, b)``: the demanded shaft torque is ``a d + b T_l``, N m."""
        total = self.J_w + self.i * self.i * self.J_m
        return self.J_w * self.i / total, self.i * self.i * self.J_m / total


@dataclass(frozen=True)
class EcuLaw:
    """The ECU's linear part at one grid point (record fields of ``calib.map_record``)."""

    A: np.ndarray      # (2, 2)
    B: np.ndarray      # (2,)
    L: np.ndarray      # (2,)
    F0: np.ndarray     # (2,)
    K: np.ndarray      # (2,)
    gamma: float


@dataclass(frozen=True)
class Profile:
    """A solved step.

    Attributes
    ----------
    d_ff : (N,) feedforward output per sample from the step on, N m (the
        motor torque when there is no eMPC).
    torque : (N,) motor torque per sample as the model predicts it, N m.
    jerk_rms : model's jerk RMS over the horizon, m/s^3.
    t_d : the shaft-time-to-demand the profile was held to, s.
    status : IPOPT's return status.
    """

    d_ff: np.ndarray
    torque: np.ndarray
    jerk_rms: float
    t_d: float
    status: str


def jerk_sos(dt: float) -> np.ndarray:
    """The jerk metric's 10 Hz Butterworth section for spacing ``dt`` (the closed form of
    ``firmware_sim.closed_loop.metrics.jerk_filter``; restated here: ``calib`` imports nothing of ours)."""
    K = np.tan(np.pi * 10.0 * dt)
    n = 1.0 + np.sqrt(2.0) * K + K * K
    return np.array([K * K / n, 2 * K * K / n, K * K / n, 1.0, 2 * (K * K - 1) / n, (1 - np.sqrt(2.0) * K + K * K) / n])


def _model(ca, p: Drivetrain):
    """CasADi expressions: ``f(x, T) -> dx/dt`` and ``shaft(x)``, ``load(x)`` for x = [theta_d, omega_m, omega_w]."""
    eps = GAP_SMOOTHING * p.alpha

    def shaft(x):
        th, rel = x[0], x[1] / p.i - x[2]
        lo, hi = th + p.alpha, th - p.alpha
        rlo, rhi = ca.sqrt(lo * lo + eps * eps), ca.sqrt(hi * hi + eps * eps)
        dz = 0.5 * (hi + rhi) + 0.5 * (lo - rlo)
        sig = 0.5 * (1 + hi / rhi) + 0.5 * (1 - lo / rlo)
        return p.k * dz + p.c * sig * rel

    def load(x):
        v = p.r_w * x[2]
        return p.r_w * (p.roll * ca.tanh(v / 0.1) + p.climb + p.drag * v * ca.sqrt(v * v + 1e-4))

    def f(x, T):
        Ts = shaft(x)
        return ca.vertcat(x[1] / p.i - x[2], (T - Ts / p.i) / p.J_m, (Ts - load(x)) / p.J_w)

    return f, shaft, load


def settled(p: Drivetrain, d0: float, omega_w: float):
    """The state ``[theta_d, omega_m, omega_w]`` at rest on the stop of ``d0`` (the twist of the demanded shaft torque)."""
    a, b = p.demand_coefficients()
    v = p.r_w * omega_w
    T_l = p.r_w * (p.roll * np.tanh(v / 0.1) + p.climb + p.drag * v * np.sqrt(v * v + 1e-4))
    Ts = a * d0 + b * T_l
    # Shaft torque k (theta_d -/+ alpha) on the stop of Ts's sign (the smoothing is negligible at a real twist).
    theta = Ts / p.k + (p.alpha if Ts >= 0 else -p.alpha)
    return np.array([theta, p.i * omega_w, omega_w])


class _Constraints:
    """``g(w)`` with its bounds, collected in order."""

    def __init__(self):
        self.g, self.lo, self.hi = [], [], []

    def equal(self, expr):
        self.within(expr, 0.0, 0.0)

    def within(self, expr, lo, hi):
        self.g.append(expr)
        self.lo.append(np.full(expr.shape[0], lo, dtype=float))
        self.hi.append(np.full(expr.shape[0], hi, dtype=float))


def _rk4(f, x, T, h):
    k1 = f(x, T)
    k2 = f(x + 0.5 * h * k1, T)
    k3 = f(x + 0.5 * h * k2, T)
    k4 = f(x + h * k3, T)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def _shoot(ca, p, ecu, V, x0, ts, d0, d1, j_d, torque_limits, con, guess):
    """One plant's multiple-shooting variables and constraints for the shared d_ff ``V``.

    Returns ``(variables, initial_values, jerk, torque)``: the variables as
    one column, their initial values (the forward simulation of ``guess``),
    the jerk per sub-step and the motor torque per sample (CasADi).
    """
    N, h = V.shape[0], ts / SUBSTEPS
    f, shaft, load = _model(ca, p)
    a_dem, b_dem = p.demand_coefficients()
    b0, b1, b2, _, a1, a2 = jerk_sos(h)
    band = max(BAND_REL * abs(a_dem * (d1 - d0)), BAND_MIN) * BAND_SHARE
    X, Z = ca.SX.sym("X", 3, N + 1), ca.SX.sym("Z", 2, N + 1)
    XH = ca.SX.sym("XH", 2, N + 1) if ecu is not None else None
    U = ca.SX.sym("U", N + 1) if ecu is not None else None
    x0_dm = ca.DM(x0)
    a0 = p.r_w * (float(shaft(x0_dm)) - float(load(x0_dm))) / p.J_w
    # The jerk filter starts settled on the initial acceleration, as the metric's does.
    z_start = ca.DM([(b1 - a1) * a0 + (b2 - a2) * a0, (b2 - a2) * a0])
    con.equal(X[:, 0] - x0_dm)
    con.equal(Z[:, 0] - z_start)
    if ecu is not None:
        con.equal(XH[:, 0] - ca.DM(np.asarray(ecu.F0, dtype=float) * d0))
        con.equal(U[0:1])

    def sample(x, z, v, xh, u_prev):
        """One controller sample from (x, z) with d_ff v: the next x, z, xh, u, the torque, the accelerations."""
        if ecu is None:
            T, xh_next, u = v, None, None
        else:
            u = ecu.K[0] * (ecu.F0[0] * v - xh[0]) + ecu.K[1] * (ecu.F0[1] * v - xh[1]) + (1 + ecu.gamma) * u_prev
            T = v + u
            innov = (x[1] / p.i - x[2]) - xh[1]
            xh_next = ca.vertcat(ecu.A[0, 0] * xh[0] + ecu.A[0, 1] * xh[1] + ecu.B[0] * T + ecu.L[0] * innov,
                                 ecu.A[1, 0] * xh[0] + ecu.A[1, 1] * xh[1] + ecu.B[1] * T + ecu.L[1] * innov)
        acc, rows = [], []
        for _ in range(SUBSTEPS):
            x = _rk4(f, x, T, h)
            Ts, Tl = shaft(x), load(x)
            a = p.r_w * (Ts - Tl) / p.J_w
            y = b0 * a + z[0]
            z = ca.vertcat(b1 * a - a1 * y + z[1], b2 * a - a2 * y)
            acc.append(y)
            rows.append(Ts - (a_dem * d1 + b_dem * Tl))
        return x, z, xh_next, u, T, acc, rows

    accel, torques = [], []
    for k in range(N):
        x, z, xh, u, T, acc, rows = sample(X[:, k], Z[:, k], V[k], None if ecu is None else XH[:, k],
                                           None if ecu is None else U[k])
        torques.append(T)
        if ecu is not None:
            con.equal(XH[:, k + 1] - xh)
            con.equal(U[k + 1] - u)
            con.within(T, torque_limits[0], torque_limits[1])
        for a, r in zip(acc, rows):
            accel.append(a)
            if len(accel) >= j_d:  # sub-step j ends at (j + 1) h
                con.within(r, -band, band)
        con.equal(X[:, k + 1] - x)
        con.equal(Z[:, k + 1] - z)
    con.equal(X[1, N] / p.i - X[2, N])  # no twist rate left: no shuffle after the horizon
    af = ca.vertcat(*accel)
    jerk = (af[2:] - af[:-2]) / (2 * h)
    # Initial values: the forward simulation of the guess.
    xs, zs, xhs, us = [x0], [np.array(z_start).ravel()], [], [0.0]
    x, z = x0_dm, z_start
    xh, u = (ca.DM(np.asarray(ecu.F0, dtype=float) * d0), ca.DM(0.0)) if ecu is not None else (None, None)
    if ecu is not None:
        xhs.append(np.array(xh).ravel())
    for k in range(N):
        x, z, xh, u, _, _, _ = sample(x, z, guess[k], xh, u)
        xs.append(np.array(x).ravel())
        zs.append(np.array(z).ravel())
        if ecu is not None:
            xhs.append(np.array(xh).ravel())
            us.append(float(u))
    variables = [ca.vec(X), ca.vec(Z)] + ([ca.vec(XH), U] if ecu is not None else [])
    values = [np.array(xs).ravel(), np.array(zs).ravel()] + (
        [np.array(xhs).ravel(), np.array(us)] if ecu is not None else [])
    return ca.vertcat(*variables), np.concatenate(values), jerk, ca.vertcat(*torques)


def solve_step(plants, ts: float, d0: float, d1: float, t_d: float, horizon: float, omega_w: float,
               torque_limits, ecu: Optional[EcuLaw] = None, guess: Optional[np.ndarray] = None,
               max_iter: int = 800, x0=None) -> Profile:
    """The optimal profile of one step (see the module docstring).

    Parameters
    ----------
    plants : Drivetrain or list of Drivetrain
        Several plants share one profile and the cost is the sum of their
        jerk energies, each held to the band (a profile robust over them).
    ts : controller sample time, s.
    d0, d1 : request before and after the step, N m.
    t_d : required shaft time to demand, s (rounded up to a sub-step); one for
        all plants or one per plant.
    horizon : s, at least ``t_d + TAIL ts``.
    omega_w : wheel speed at the step, rad/s.
    torque_limits : (T_min, T_max), N m.
    ecu : the eMPC's linear part, or None for the feedforward alone.
    guess : initial d_ff per sample (for example the rate limiter's), N m; d1 beyond its end.
    x0 : list, one per plant: its state ``[theta_d, omega_m, omega_w]`` at
        the step, or None for :func:`settled` (all settled when x0 is None).

    Returns
    -------
    Profile
        ``torque`` and ``jerk_rms`` of the first plant.
    """
    import casadi as ca

    plants = [plants] if isinstance(plants, Drivetrain) else list(plants)
    N = int(round(horizon / ts))
    if N < TAIL + 2:
        raise ValueError(f"horizon {horizon:g} s is shorter than {TAIL + 2} samples")
    h = ts / SUBSTEPS
    times = np.broadcast_to(np.asarray(t_d, dtype=float), (len(plants),))
    if times.max() + TAIL * ts > horizon + 1e-12:
        raise ValueError(f"horizon {horizon:g} s is shorter than t_d + {TAIL} samples")
    given = [None] * len(plants) if x0 is None else list(x0)
    if len(given) != len(plants):
        raise ValueError(f"x0 has {len(given)} states for {len(plants)} plants")
    starts = [settled(p, d0, omega_w) if xi is None else np.asarray(xi, dtype=float) for p, xi in zip(plants, given)]
    gv = np.full(N, float(d1))
    if guess is not None:  # a shorter guess ends at d1
        g = np.asarray(guess, dtype=float)[:N]
        gv[:g.size] = g
    V = ca.SX.sym("V", N)
    con = _Constraints()
    w, w0, energies = [V], [gv], []
    for p, x_start, t_p in zip(plants, starts, times):
        j_d = int(np.ceil(t_p / h - 1e-9))
        var, val, jerk, torque = _shoot(ca, p, ecu, V, x_start, ts, d0, d1, j_d, torque_limits, con, gv)
        w.append(var)
        w0.append(val)
        energies.append(ca.sumsqr(jerk) * h)
        if len(energies) == 1:  # the first plant's torque and jerk are the ones reported
            first_torque, n_jerk = torque, jerk.shape[0]
    energy, first_energy = sum(energies[1:], energies[0]), energies[0]
    cost = energy + TORQUE_WEIGHT * len(plants) * ca.sumsqr(first_torque[1:] - first_torque[:-1]) / ts
    wv = ca.vertcat(*w)
    lbw, ubw = np.full(wv.shape[0], -np.inf), np.full(wv.shape[0], np.inf)
    if ecu is None:
        lbw[:N], ubw[:N] = torque_limits
    lbw[N - TAIL:N] = ubw[N - TAIL:N] = d1
    solver = ca.nlpsol("ff_ocp", "ipopt", {"x": wv, "f": cost, "g": ca.vertcat(*con.g)},
                       {"print_time": False,
                        "ipopt": {"print_level": 0, "max_iter": max_iter, "tol": 1e-8, "sb": "yes"}})
    res = solver(x0=np.concatenate(w0), lbx=lbw, ubx=ubw, lbg=np.concatenate(con.lo), ubg=np.concatenate(con.hi))
    status = str(solver.stats()["return_status"])
    value = ca.Function("value", [wv], [V, first_torque, first_energy])
    v_opt, t_opt, e_opt = (np.array(a).ravel() for a in value(res["x"]))
    return Profile(d_ff=v_opt, torque=t_opt, jerk_rms=float(np.sqrt(e_opt[0] / (n_jerk * h))), t_d=float(times[0]),
                   status=status)


def simulate_model(p: Drivetrain, ts: float, x0, torques) -> dict:
    """The solver's model driven by a motor-torque sequence (held per sample).

    Returns ``{"shaft_torque": (N SUBSTEPS,), "accel": (N SUBSTEPS,), "state": (N + 1, 3)}``
    at the end of every sub-step (shaft torque N m, acceleration m/s^2) and
    at every sample: what the optimiser believes, for checks against the exact plant.
    """
    import casadi as ca

    f, shaft, load = _model(ca, p)
    h = ts / SUBSTEPS
    xs = ca.SX.sym("x", 3)
    Ts = ca.SX.sym("T")
    step = ca.Function("step", [xs, Ts], [_rk4(f, xs, Ts, h)])
    out = ca.Function("out", [xs], [shaft(xs), p.r_w * (shaft(xs) - load(xs)) / p.J_w])
    x = ca.DM(np.asarray(x0, dtype=float))
    states, shafts, accels = [np.array(x).ravel()], [], []
    for T in np.asarray(torques, dtype=float):
        for _ in range(SUBSTEPS):
            x = step(x, T)
            s, a = out(x)
            shafts.append(float(s))
            accels.append(float(a))
        states.append(np.array(x).ravel())
    return {"shaft_torque": np.array(shafts), "accel": np.array(accels), "state": np.array(states)}
