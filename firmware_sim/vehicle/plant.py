"""Hybrid plant (the simulation's truth model): two-inertia drivetrain with physical backlash.

Thesis Eqs. 6-20. States per vehicle (all on the wheel side of the gear
except ``omega_m``)::

    z = [theta_d, omega_m, omega_w, theta_b]     + inputs [T_m, T_l]

* ``theta_d = theta_m / i - theta_w`` (rad), displacement angle (Eq. 2);
* ``omega_m`` motor speed, ``omega_w`` wheel speed (rad/s);
* ``theta_b`` (rad), backlash position in ``[-alpha, alpha]``; the shaft
  twist is ``theta_s = theta_d - theta_b`` (Eq. 5).

The shaft torque is ``T_s = k (theta_d - theta_b) + c (dtheta_d - dtheta_b)``
in every mode (Eq. 13). Three modes are held as a discrete variable ``mode``
in {-1, 0, +1}:

* contact (+1 at ``theta_b = +alpha``, -1 at ``-alpha``): ``theta_b`` is
  constant (its row of the transition matrix is the identity, so it stays
  bit-exactly on the stop) and ``T_s = k (theta_d - theta_b) + c dtheta_d``
  (Eqs. 15-16);
* gap (0): the physical backlash model, Eq. 11,
  ``dtheta_b = dtheta_d + (k/c)(theta_d - theta_b)``, makes ``T_s = 0``;
  motor and wheel are decoupled (Eqs. 18-19). With ``c = 0`` the massless
  shaft end follows the motor, ``theta_b = theta_d``.

Switching (Fig. 5): contact +1 is left when ``T_s`` would turn negative,
contact -1 when it would turn positive; the gap is left when ``theta_b``
reaches ``+/-alpha``, where it is projected exactly onto the stop.

Integration: over each sub-interval every mode is linear with constant
inputs (motor torque held by ZOH over the controller sample, road load
frozen at its value at the start of the sample), so the step is exact, by a
precomputed matrix exponential. Where a switching function leaves its mode's
domain, the switching time is located by root-finding on the exact solution
(a Taylor series of the matrix exponential, validated against the
exponential at construction), the mode is switched, and the rest of the interval continues
in the new mode. Near zero shaft torque a contact that would chatter is
held after a bounded number of switches, so the simulation never stalls.

Every array has a leading batch dimension: many vehicles, each with its own
parameters, step together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from calib.model import expm_batch, load_inertia

__all__ = ["PlantParams", "PlantState", "HybridPlant", "Event", "NEG_CONTACT", "GAP", "POS_CONTACT"]

NEG_CONTACT, GAP, POS_CONTACT = -1, 0, 1

#: Most mode switches handled within one sub-interval before a contact is
#: held (chattering at zero shaft torque).
MAX_SWITCHES_PER_SUBSTEP = 8


@dataclass(frozen=True)
class PlantParams:
    """Per-vehicle physical parameters, each an array of shape (n,).

    Attributes
    ----------
    J_m : motor + gearbox inertia, kg m^2.
    J_w : wheel + vehicle inertia, kg m^2.
    k : shaft stiffness, N m/rad.
    c : shaft damping, N m s/rad.
    alpha : half backlash gap, rad.
    i : gear ratio, -.
    r_w : wheel radius, m.
    mass : vehicle mass, kg (road load).
    rolling, grade, drag_area, air_density, gravity : road load, see
        :class:`calib.config.RoadLoad`.
    """

    J_m: np.ndarray
    J_w: np.ndarray
    k: np.ndarray
    c: np.ndarray
    alpha: np.ndarray
    i: np.ndarray
    r_w: np.ndarray
    mass: np.ndarray
    rolling: np.ndarray
    grade: np.ndarray
    drag_area: np.ndarray
    air_density: np.ndarray
    gravity: np.ndarray

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.J_m.shape[0])

    @classmethod
    def from_config(cls, config, mass=None, gear_ratio=None, k=None, c=None, J_m=None) -> "PlantParams":
        """Parameters from a config, with per-vehicle overrides that broadcast.

        ``J_w`` follows ``mass`` through ``J_w0 + (m - m0) r_w^2``.
        """
        v, rl = config.vehicle, config.road_load
        mass = v.mass_nominal if mass is None else mass
        gear_ratio = v.gear_ratio if gear_ratio is None else gear_ratio
        arrays = np.broadcast_arrays(
            np.atleast_1d(np.asarray(mass, dtype=float)),
            np.atleast_1d(np.asarray(gear_ratio, dtype=float)),
            np.atleast_1d(np.asarray(v.k if k is None else k, dtype=float)),
            np.atleast_1d(np.asarray(v.c if c is None else c, dtype=float)),
            np.atleast_1d(np.asarray(v.J_m if J_m is None else J_m, dtype=float)),
        )
        mass, gear, kk, cc, jm = (np.array(a, dtype=float) for a in arrays)
        full = lambda x: np.full(mass.shape, float(x))  # noqa: E731
        return cls(
            J_m=jm, J_w=load_inertia(mass, v.J_w0, v.mass_nominal, v.wheel_radius), k=kk, c=cc,
            alpha=full(v.alpha), i=gear, r_w=full(v.wheel_radius), mass=mass,
            rolling=full(rl.rolling_coefficient), grade=full(rl.grade), drag_area=full(rl.drag_area),
            air_density=full(rl.air_density), gravity=full(rl.gravity),
        )

    def road_load(self, omega_w):
        """Load torque at the wheel, N m, for wheel speed ``omega_w`` (rad/s).

        ``T_l = r_w (m g (C_rr cos(grade) s(v) + sin(grade)) + rho c_d A v |v| / 2)``
        with ``v = omega_w r_w`` and ``s(v) = tanh(v / 0.1 m/s)``, a
        smoothed sign so rolling resistance is continuous through standstill.
        """
        v = omega_w * self.r_w
        weight = self.mass * self.gravity
        rolling = weight * self.rolling * np.cos(self.grade) * np.tanh(v / 0.1)
        return self.r_w * (rolling + weight * np.sin(self.grade) + 0.5 * self.air_density * self.drag_area * v * np.abs(v))


@dataclass
class PlantState:
    """Plant state of a batch of vehicles (arrays of shape (n,)).

    Attributes
    ----------
    t : float
        Time, s.
    theta_d, omega_m, omega_w, theta_b : ndarray
        See the module docstring.
    mode : ndarray of int8
        -1 negative contact, 0 gap, +1 positive contact.
    """

    t: float
    theta_d: np.ndarray
    omega_m: np.ndarray
    omega_w: np.ndarray
    theta_b: np.ndarray
    mode: np.ndarray

    def copy(self) -> "PlantState":
        return replace(self, theta_d=self.theta_d.copy(), omega_m=self.omega_m.copy(),
                       omega_w=self.omega_w.copy(), theta_b=self.theta_b.copy(), mode=self.mode.copy())


@dataclass(frozen=True)
class Event:
    """A mode switch of one vehicle.

    Attributes
    ----------
    vehicle : int
    t : float
        Switching time, s.
    old, new : int
        Modes before and after.
    rel_speed : float
        ``omega_m / i - omega_w`` at the switch, rad/s (the impact speed
        when a gap closes).
    """

    vehicle: int
    t: float
    old: int
    new: int
    rel_speed: float


def _mode_matrices(p: PlantParams):
    """Continuous 6x6 matrices of z = [theta_d, omega_m, omega_w, theta_b, T_m, T_l]
    for contact and gap, shape (n, 2, 6, 6): index 0 contact, 1 gap."""
    n = p.n
    M = np.zeros((n, 2, 6, 6))
    inv_i = 1.0 / p.i
    for m in (0, 1):
        M[:, m, 0, 1] = inv_i
        M[:, m, 0, 2] = -1.0
        M[:, m, 1, 4] = 1.0 / p.J_m
        M[:, m, 2, 5] = -1.0 / p.J_w
    # contact: T_s = k (theta_d - theta_b) + c (omega_m / i - omega_w); theta_b constant
    Ts = _shaft_torque_row(p)
    M[:, 0, 1, :4] = -Ts[:, :4] / (p.i * p.J_m)[:, None]
    M[:, 0, 2, :4] = Ts[:, :4] / p.J_w[:, None]
    # gap: dtheta_b = dtheta_d + (k/c) (theta_d - theta_b), so T_s = 0
    M[:, 1, 3, 1] = inv_i
    M[:, 1, 3, 2] = -1.0
    kc = np.where(p.c > 0, p.k / np.where(p.c > 0, p.c, 1.0), 0.0)
    M[:, 1, 3, 0] = kc
    M[:, 1, 3, 3] = -kc
    return M


def _shaft_torque_row(p: PlantParams):
    """``T_s = row . z`` in contact, shape (n, 6)."""
    row = np.zeros((p.n, 6))
    row[:, 0] = p.k
    row[:, 3] = -p.k
    row[:, 1] = p.c / p.i
    row[:, 2] = -p.c
    return row


def _switch_functions(p: PlantParams):
    """Linear switching functions per mode, ``g = W z + w0``; a mode is left
    where ``g > 0``. Shape (n, 3, 2, 6) and (n, 3, 2), mode index = mode + 1."""
    n = p.n
    W = np.zeros((n, 3, 2, 6))
    w0 = np.full((n, 3, 2), -1.0)  # unused second function: never positive
    Ts = _shaft_torque_row(p)
    W[:, 0, 0] = Ts      # negative contact left when T_s > 0
    w0[:, 0, 0] = 0.0
    W[:, 2, 0] = -Ts     # positive contact left when T_s < 0
    w0[:, 2, 0] = 0.0
    W[:, 1, 0, 3] = 1.0  # gap: theta_b - alpha > 0 -> +1
    w0[:, 1, 0] = -p.alpha
    W[:, 1, 1, 3] = -1.0  # gap: -theta_b - alpha > 0 -> -1
    w0[:, 1, 1] = -p.alpha
    return W, w0


class HybridPlant:
    """Batched hybrid drivetrain plant stepped at the controller sample time.

    Parameters
    ----------
    params : PlantParams
    ts : float
        Controller sample time, s (motor torque is held over it).
    substeps : int
        Sub-intervals per sample at which switching functions are checked
        and the state is logged (doubled automatically until the series
        used for root-finding matches ``expm`` to 1e-12).
    """

    TAYLOR_ORDER = 24

    def __init__(self, params: PlantParams, ts: float, substeps: int = 4):
        self.params = params
        self.ts = float(ts)
        self.M = _mode_matrices(params)
        self.W, self.w0 = _switch_functions(params)
        self.substeps = int(substeps)
        while True:
            h = self.ts / self.substeps
            self.Phi = expm_batch(self.M * h)  # (n, 2, 6, 6), every vehicle and mode at once
            # In contact theta_b is constant: exactly, not to rounding.
            self.Phi[:, 0, 3, :] = 0.0
            self.Phi[:, 0, 3, 3] = 1.0
            if self._taylor_error(h) <= 1e-12 or self.substeps >= 4096:
                break
            self.substeps *= 2
        self.h = self.ts / self.substeps
        self._fact = np.array([1.0 / math.factorial(k) for k in range(self.TAYLOR_ORDER + 1)])
        self.chatter_holds = np.zeros(params.n, dtype=np.int64)
        self._ts_rows = _shaft_torque_row(params)
        self._ts_row = self._ts_rows[0].copy()

    def _taylor_error(self, h):
        T = np.broadcast_to(np.eye(6), self.M.shape).copy()
        term = T.copy()
        for k in range(1, self.TAYLOR_ORDER + 1):
            term = term @ (self.M * h) / k
            T = T + term
        return float(np.abs(T - self.Phi).max() / max(1.0, np.abs(self.Phi).max()))

    # ----- state helpers -------------------------------------------------------------
    def settled_state(self, request, omega_w) -> PlantState:
        """Quasi-steady contact under a constant motor torque (N m) at wheel speed (rad/s).

        Both inertias accelerate together, ``a = (i T_m - T_l) / (J_w + i^2 J_m)``,
        and the shaft carries ``T_s = J_w a + T_l``; the mode follows its sign
        (positive contact for ``T_s >= 0``), the twist rate is zero.
        """
        p = self.params
        request = np.broadcast_to(np.asarray(request, dtype=float), (p.n,)).copy()
        omega_w = np.broadcast_to(np.asarray(omega_w, dtype=float), (p.n,)).copy()
        T_l = p.road_load(omega_w)
        acc = (p.i * request - T_l) / (p.J_w + p.i**2 * p.J_m)
        T_s = p.J_w * acc + T_l
        mode = np.where(T_s >= 0, POS_CONTACT, NEG_CONTACT).astype(np.int8)
        theta_b = mode * p.alpha
        theta_d = T_s / p.k + theta_b
        return PlantState(0.0, theta_d, p.i * omega_w, omega_w, theta_b, mode)

    # ----- stepping --------------------------------------------------------------------
    def step(self, s: PlantState, T_m, log_z=None, log_mode=None, events=None) -> PlantState:
        """Advance every vehicle by one sample ``ts`` with motor torque ``T_m`` held.

        Parameters
        ----------
        s : PlantState
            Not modified.
        T_m : array_like, shape (n,)
            Motor torque, N m.
        log_z : ndarray, shape (substeps, n, 6), optional
            Filled with ``[theta_d, omega_m, omega_w, theta_b, T_m, T_l]`` at the
            end of every sub-interval.
        log_mode : ndarray, shape (substeps, n), optional
            Filled with the mode at the end of every sub-interval.
        events : list, optional
            :class:`Event` records of every mode switch are appended.

        Returns
        -------
        PlantState
        """
        p = self.params
        n = p.n
        z = np.empty((n, 6))
        z[:, 0], z[:, 1], z[:, 2], z[:, 3] = s.theta_d, s.omega_m, s.omega_w, s.theta_b
        z[:, 4] = T_m
        z[:, 5] = p.road_load(s.omega_w)  # frozen over the sample
        mode = s.mode.copy()
        t = s.t
        Phi_c, Phi_g = self.Phi[:, 0], self.Phi[:, 1]
        for j in range(self.substeps):
            gap = mode == GAP
            if gap.any():
                z_new = np.where(gap[:, None], np.einsum("nij,nj->ni", Phi_g, z), np.einsum("nij,nj->ni", Phi_c, z))
            else:
                z_new = np.einsum("nij,nj->ni", Phi_c, z)
            # Leaving the mode's domain: g = W z + w0 > 0 (see _switch_functions).
            Ts = z_new @ self._ts_row if n == 1 else np.einsum("nj,nj->n", self._ts_rows, z_new)
            theta_b = z_new[:, 3]
            out = np.where(mode == POS_CONTACT, Ts < 0,
                           np.where(mode == NEG_CONTACT, Ts > 0, np.abs(theta_b) > p.alpha))
            if out.any():
                for v in np.nonzero(out)[0]:
                    z_new[v], mode[v] = self._substep_with_switches(int(v), z[v], int(mode[v]), t, events)
            z = z_new
            t += self.h
            if log_z is not None:
                log_z[j] = z
            if log_mode is not None:
                log_mode[j] = mode
        return PlantState(s.t + self.ts, z[:, 0].copy(), z[:, 1].copy(), z[:, 2].copy(), z[:, 3].copy(), mode)

    def signals(self, z, mode):
        """Derived signals of logged states ``z`` (..., n, 6) and ``mode`` (..., n).

        Returns
        -------
        dict
            ``shaft_torque`` (N m), ``theta_b`` (rad), ``accel`` (m/s^2).
        """
        p = self.params
        Ts = np.where(mode == GAP, 0.0, p.k * (z[..., 0] - z[..., 3]) + p.c * (z[..., 1] / p.i - z[..., 2]))
        return {
            "shaft_torque": Ts,
            "theta_b": z[..., 3],
            "accel": p.r_w * (Ts - p.road_load(z[..., 2])) / p.J_w,
        }

    def _series(self, v, cls, z):
        """Taylor coefficients ``M^k z / k!`` (K+1, 6) of the exact solution."""
        M = self.M[v, cls]
        out = np.empty((self.TAYLOR_ORDER + 1, 6))
        out[0] = z
        for k in range(1, self.TAYLOR_ORDER + 1):
            out[k] = M @ out[k - 1] / k
        return out

    @staticmethod
    def _powers(tau, order):
        return np.power.outer(np.asarray(tau, dtype=float), np.arange(order + 1))

    def _substep_with_switches(self, v, z, mode, t0, events):
        """One sub-interval of vehicle ``v`` with located mode switches."""
        p = self.params
        remaining = self.h
        elapsed = 0.0
        switches = 0
        K = self.TAYLOR_ORDER
        while remaining > 0.0:
            cls = 1 if mode == GAP else 0
            coef = self._series(v, cls, z)  # z(tau) = sum coef[k] tau^k
            Wm, w0m = self.W[v, mode + 1], self.w0[v, mode + 1]
            gcoef = coef @ Wm.T  # (K+1, 2), offset added on evaluation
            taus = remaining * np.arange(1, 17) / 16.0
            gs = self._powers(taus, K) @ gcoef + w0m
            outside = np.nonzero((gs > 0).any(axis=1))[0]
            if outside.size == 0 or switches >= MAX_SWITCHES_PER_SUBSTEP:
                if outside.size and mode == GAP:
                    # Chattering at the stop: hold the contact it keeps returning to.
                    mode = POS_CONTACT if z[3] > 0 else NEG_CONTACT
                    z = z.copy()
                    z[3] = mode * p.alpha[v]
                    self.chatter_holds[v] += 1
                    continue
                if outside.size:
                    self.chatter_holds[v] += 1
                return self._powers(remaining, K) @ coef, mode
            j = int(outside[0])
            lo, hi = (0.0 if j == 0 else taus[j - 1]), taus[j]
            # Narrow the bracket 64x per pass on the exact solution.
            for _ in range(10):
                grid = np.linspace(lo, hi, 65)
                gg = (self._powers(grid, K) @ gcoef + w0m).max(axis=1)
                first = int(np.argmax(gg > 0))
                if first == 0:  # outside already at lo: switch right there
                    hi = lo
                    break
                lo, hi = grid[first - 1], grid[first]
                if hi - lo <= 1e-15 * self.ts:
                    break
            tau = hi
            zs = self._powers(tau, K) @ coef
            gfun = int(np.argmax(self._powers(tau, K) @ gcoef + w0m))
            old = mode
            if mode == GAP:
                mode = POS_CONTACT if gfun == 0 else NEG_CONTACT
                zs[3] = mode * p.alpha[v]  # theta_b exactly on the stop
            else:
                mode = GAP
            if events is not None:
                events.append(Event(v, t0 + elapsed + tau, old, mode, float(zs[1] / p.i[v] - zs[2])))
            switches += 1
            z = zs
            elapsed += tau
            remaining = self.h - elapsed
            if remaining <= 1e-15 * self.ts:
                break
        return z, mode
