"""Python float64 reference of the ECU anti-jerk loop (what the C loop does).

One call per sample with explicit state; arrays carry a leading batch
dimension so many vehicles run at once. Each sample:

1. validate inputs: a non-finite (or implausible) motor speed, wheel speed,
   request, mass or gear ratio sets ``FLAG_FAULT``; the output is then the
   rate-limited request alone, and the observer and filter are reset
   (``xh = F0 d_ff``, ``u(k-1) = 0``); the loop resumes once inputs are valid;
2. clip the request to the motor limits, and mass and gear ratio to the map's
   axes (flagged), then interpolate every table bilinearly (prelookup: index
   and fraction per axis);
3. feedforward rate limiter (Eq. 21): ``|rate| = K_ff sqrt(max(|d|, d_min))``;
4. reference ``r = F0 d_ff``; measurement ``y = omega_m / i - omega_w``;
5. control law ``u = K (r - xh) + (1 + gamma) u(k-1)``;
6. total torque ``T = d_ff + u`` saturated to the motor limits; anti-windup:
   the stored ``u(k-1)`` is ``T_sat - d_ff``, consistent with the command;
7. observer, predictor form (Eq. 45): ``xh+ = A xh + B T_sat + L (y - xh_2)``.

Controllers: ``none`` (request passed through, clipped to the motor limits),
``ff`` (feedforward only), ``lqr`` (FF + LQR table, ``1 + gamma = 0``),
``empc`` (FF + eMPC).
"""

from __future__ import annotations

import numpy as np

from calib.map_dataset import MapTables
from firmware_sim.ecu_loop import EcuOutput, EcuState

__all__ = [
    "MapTables", "EcuState", "EcuOutput", "SpecLoop", "CONTROLLERS",
    "FLAG_FAULT", "FLAG_MASS_CLIPPED", "FLAG_GEAR_CLIPPED", "FLAG_REQUEST_CLIPPED", "FLAG_SATURATED",
    "MAX_MOTOR_SPEED", "MAX_WHEEL_SPEED", "prelookup",
]

CONTROLLERS = ("none", "ff", "lqr", "empc")

FLAG_FAULT = 1 << 0            # an input was non-finite or implausible: safe output
FLAG_MASS_CLIPPED = 1 << 1     # vehicle mass outside the map's axis
FLAG_GEAR_CLIPPED = 1 << 2     # gear ratio outside the map's axis
FLAG_REQUEST_CLIPPED = 1 << 3  # torque request beyond the motor limits
FLAG_SATURATED = 1 << 4        # d_ff + u beyond the motor limits (anti-windup active)

#: Plausibility limits, rad/s: beyond them a speed signal is treated as faulty.
MAX_MOTOR_SPEED = 3000.0
MAX_WHEEL_SPEED = 500.0


def prelookup(axis: np.ndarray, x: np.ndarray):
    """Index and fraction of ``x`` on a strictly increasing axis, clipped.

    Returns
    -------
    j : ndarray of int
        Lower breakpoint, ``0 <= j <= len(axis) - 2``.
    f : ndarray
        Fraction in [0, 1] between ``axis[j]`` and ``axis[j + 1]``.
    clipped : ndarray of bool
        ``x`` was outside ``[axis[0], axis[-1]]``.
    """
    clipped = (x < axis[0]) | (x > axis[-1])
    xc = np.clip(x, axis[0], axis[-1])
    j = np.clip(np.searchsorted(axis, xc, side="right") - 1, 0, axis.size - 2)
    f = (xc - axis[j]) / (axis[j + 1] - axis[j])
    return j, f, clipped


def _bilinear(table, jm, fm, jg, fg):
    """``(w00 t00 + w10 t10) + (w01 t01 + w11 t11)``, the C loop's order of operations."""
    w = lambda f: f.reshape(f.shape + (1,) * (table.ndim - 2))  # noqa: E731
    fm_, fg_ = w(fm), w(fg)
    w00, w10 = (1.0 - fm_) * (1.0 - fg_), fm_ * (1.0 - fg_)
    w01, w11 = (1.0 - fm_) * fg_, fm_ * fg_
    return (w00 * table[jm, jg] + w10 * table[jm + 1, jg]) + (w01 * table[jm, jg + 1] + w11 * table[jm + 1, jg + 1])


class SpecLoop:
    """The ECU loop in float64 for a batch of vehicles.

    Parameters
    ----------
    tables : MapTables
        ``MapDataset.tables(controller)``.
    controller : {"none", "ff", "lqr", "empc"}

    Implements :class:`~firmware_sim.ecu_loop.EcuLoop`.
    """

    #: Controllers this class runs, and those of them with feedback.
    ACCEPTS = CONTROLLERS
    FEEDBACK = ("lqr", "empc")

    def __init__(self, tables: MapTables, controller: str = "empc"):
        if controller not in self.ACCEPTS:
            raise ValueError(f"controller must be one of {', '.join(self.ACCEPTS)} (got {controller!r})")
        self.tables = tables
        self.controller = controller
        # All tables side by side, so one bilinear interpolation serves them all:
        # A (4), B (2), F0 (2), K (2), L (2), gamma (1).
        nm, ng = tables.gamma.shape
        self._packed = np.concatenate(
            [tables.A.reshape(nm, ng, 4), tables.B, tables.F0, tables.K, tables.L, tables.gamma[..., None]], axis=-1)

    def init(self, n: int, request, mass, gear) -> EcuState:
        """State settled at a constant request (N m): ``xh = F0 d``, ``u(k-1) = 0``."""
        t = self.tables
        mass = np.broadcast_to(np.asarray(mass, dtype=float), (n,)).copy()
        gear = np.broadcast_to(np.asarray(gear, dtype=float), (n,)).copy()
        mass = np.clip(np.nan_to_num(mass, nan=t.mass_axis[0]), t.mass_axis[0], t.mass_axis[-1])
        gear = np.clip(np.nan_to_num(gear, nan=t.gear_axis[0]), t.gear_axis[0], t.gear_axis[-1])
        d = np.clip(np.broadcast_to(np.asarray(request, dtype=float), (n,)), t.torque_min, t.torque_max).copy()
        jm, fm, _ = prelookup(t.mass_axis, mass)
        jg, fg, _ = prelookup(t.gear_axis, gear)
        F0 = _bilinear(t.F0, jm, fm, jg, fg)
        return EcuState(d_ff=d, u_prev=np.zeros(n), xh=F0 * d[:, None], mass=mass, gear=gear)

    def _feedback(self, P, d_ff, state, valid):
        """Feedback torque u (N m) from the interpolated record ``P`` (n, 13):
        ``u = K (F0 d_ff - xh) + (1 + gamma) u(k-1)``. ``valid`` marks the
        vehicles without a fault (the others' u is discarded)."""
        K, F0, g = P[:, 8:10], P[:, 6:8], 1.0 + P[:, 12]
        return np.einsum("ni,ni->n", K, F0 * d_ff[:, None] - state.xh) + g * state.u_prev

    def step(self, state: EcuState, omega_m, omega_w, request, mass, gear):
        """One sample. Returns ``(EcuOutput, new EcuState)``; ``state`` is not modified."""
        t = self.tables
        omega_m, omega_w, request, mass, gear = (np.asarray(a, dtype=float) for a in (omega_m, omega_w, request, mass, gear))
        flags = np.zeros(omega_m.shape, dtype=np.int64)
        finite = np.isfinite(omega_m) & np.isfinite(omega_w) & np.isfinite(request) & np.isfinite(mass) & np.isfinite(gear)
        plausible = finite & (np.abs(omega_m) <= MAX_MOTOR_SPEED) & (np.abs(omega_w) <= MAX_WHEEL_SPEED)
        fault = ~plausible
        flags |= np.where(fault, FLAG_FAULT, 0)

        # Scheduling: the last valid (clipped) point while inputs are faulty.
        m_in = np.where(np.isfinite(mass), mass, state.mass)
        g_in = np.where(np.isfinite(gear), gear, state.gear)
        jm, fm, cm = prelookup(t.mass_axis, m_in)
        jg, fg, cg = prelookup(t.gear_axis, g_in)
        flags |= np.where(cm, FLAG_MASS_CLIPPED, 0) | np.where(cg, FLAG_GEAR_CLIPPED, 0)
        m_used = np.clip(m_in, t.mass_axis[0], t.mass_axis[-1])
        g_used = np.clip(g_in, t.gear_axis[0], t.gear_axis[-1])

        # Request: clipped to what the motor can give; a faulty one holds d_ff.
        d = np.where(np.isfinite(request), request, state.d_ff)
        flags |= np.where((d < t.torque_min) | (d > t.torque_max), FLAG_REQUEST_CLIPPED, 0)
        d = np.clip(d, t.torque_min, t.torque_max)

        # Feedforward rate limiter (Eq. 21).
        if self.controller == "none":
            d_ff = d
        else:
            step_max = t.K_ff * np.sqrt(np.maximum(np.abs(d), t.d_min)) * t.ts
            d_ff = state.d_ff + np.clip(d - state.d_ff, -step_max, step_max)

        P = _bilinear(self._packed, jm, fm, jg, fg)
        A, B, F0, L = P[:, 0:4].reshape(-1, 2, 2), P[:, 4:6], P[:, 6:8], P[:, 10:12]
        feedback = self.controller in self.FEEDBACK
        if feedback:
            u = np.where(fault, 0.0, self._feedback(P, d_ff, state, ~fault))
        else:
            u = np.zeros_like(d_ff)
        total = d_ff + u
        flags |= np.where(feedback & ((total < t.torque_min) | (total > t.torque_max)), FLAG_SATURATED, 0)
        torque = np.clip(total, t.torque_min, t.torque_max)
        u = torque - d_ff  # anti-windup: what was actually applied

        if feedback:
            y = omega_m / np.where(fault, 1.0, gear) - omega_w
            xh_next = (np.einsum("nij,nj->ni", A, state.xh) + B * torque[:, None]
                       + L * (y - state.xh[:, 1])[:, None])
            xh_next = np.where(fault[:, None], F0 * d_ff[:, None], xh_next)
        else:
            xh_next = state.xh
        # A non-finite mass or gear already fell back to the stored value.
        new = EcuState(d_ff=d_ff, u_prev=np.where(fault, 0.0, u), xh=xh_next, mass=m_used, gear=g_used)
        return EcuOutput(torque=torque, d_ff=d_ff, u=u, xh=state.xh, flags=flags), new
