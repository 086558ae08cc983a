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

import functools
import math
from dataclasses import dataclass, fields, replace

import numpy as np

from calib.model import expm_batch, load_inertia

__all__ = ["PlantParams", "PlantState", "HybridPlant", "Event", "NEG_CONTACT", "GAP", "POS_CONTACT"]

NEG_CONTACT, GAP, POS_CONTACT = -1, 0, 1

#: Most mode switches handled within one sub-interval before a contact is
#: held (chattering at zero shaft torque).
MAX_SWITCHES_PER_SUBSTEP = 8

#: Fractions of the bracket evaluated per narrowing pass of a switch search.
_GRID65 = np.arange(65) / 64.0

#: A switching time is located within this fraction of the sample time
#: (1e-15 s at 10 ms): the state is taken at the bracket's outer end.
_SWITCH_TOL = 1e-13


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

    def vehicle(self, v: int) -> "PlantParams":
        """The parameters of vehicle ``v`` alone (arrays of shape (1,), views)."""
        return self.vehicles(slice(v, v + 1))

    def vehicles(self, which) -> "PlantParams":
        """The parameters of the vehicles ``which`` (a slice: views; or an index array: copies)."""
        return type(self)(**{f.name: getattr(self, f.name)[which] for f in fields(self)})

    def tiled(self, copies: int) -> "PlantParams":
        """``copies`` copies of the batch one after the other (for a stacked run)."""
        return type(self)(**{f.name: np.tile(getattr(self, f.name), copies) for f in fields(self)})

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
        rolling_max, climbing, drag = self._road_terms
        return self.r_w * (rolling_max * np.tanh(v / 0.1) + climbing + drag * v * np.abs(v))

    @functools.cached_property
    def _road_terms(self):
        """The speed-independent factors of :meth:`road_load`, computed once
        (in the order of operations the formula has, so the load is bit-identical)."""
        weight = self.mass * self.gravity
        return weight * self.rolling * np.cos(self.grade), weight * np.sin(self.grade), \
            0.5 * self.air_density * self.drag_area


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
            # One formula for any batch size: a vehicle's bits do not depend on the batch it runs in.
            Ts = np.einsum("nj,nj->n", self._ts_rows, z_new)
            theta_b = z_new[:, 3]
            out = np.where(mode == POS_CONTACT, Ts < 0,
                           np.where(mode == NEG_CONTACT, Ts > 0, np.abs(theta_b) > p.alpha))
            if out.any():
                v = np.nonzero(out)[0]
                z_new[v], mode[v] = self._substeps_with_switches(v, z[v], mode[v], t, events)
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
        """Taylor coefficients ``M^k z / k!`` (a, K+1, 6) of the exact solution
        of vehicles ``v`` (a,) in mode classes ``cls`` (a,) from states ``z`` (a, 6)."""
        M = self.M[v, cls]
        out = np.empty((v.size, self.TAYLOR_ORDER + 1, 6))
        out[:, 0] = z
        for k in range(1, self.TAYLOR_ORDER + 1):
            out[:, k] = np.einsum("aij,aj->ai", M, out[:, k - 1]) / k
        return out

    @staticmethod
    def _powers(tau, order):
        """``tau^k`` for ``k = 0 .. order`` along a new last axis, by repeated
        multiplication (a few ulps from ``pow``, at a fraction of its cost)."""
        tau = np.asarray(tau, dtype=float)
        out = np.empty(tau.shape + (order + 1,))
        out[..., 0] = 1.0
        out[..., 1:] = tau[..., None]
        np.cumprod(out[..., 1:], axis=-1, out=out[..., 1:])
        return out

    def _substeps_with_switches(self, v, z, mode, t0, events):
        """One sub-interval of vehicles ``v`` (a,) from ``z`` (a, 6) in ``mode``
        (a,), with located mode switches; returns the end states and modes.

        Vectorised over the vehicles: each pass handles, for every vehicle
        still in the sub-interval, its next switch (or the rest of the
        interval). Each vehicle's arithmetic is its own (no value depends on
        another vehicle of the batch); its events are appended in time
        order, vehicle by vehicle.
        """
        p = self.params
        K = self.TAYLOR_ORDER
        z, mode = np.array(z, dtype=float), np.array(mode, dtype=np.int64)
        a = v.size
        z_end, mode_end = np.empty((a, 6)), np.empty(a, dtype=np.int64)
        remaining, elapsed = np.full(a, self.h), np.zeros(a)
        switches = np.zeros(a, dtype=np.int64)
        found = []  # (vehicle row, pass, Event)
        act = np.arange(a)
        n_pass = 0
        while act.size:
            n_pass += 1
            va, ma, za, ra = v[act], mode[act], z[act], remaining[act]
            coef = self._series(va, (ma == GAP).astype(np.int64), za)  # z(tau) = sum coef[k] tau^k
            Wm, w0m = self.W[va, ma + 1], self.w0[va, ma + 1]
            gcoef = coef @ Wm.transpose(0, 2, 1)  # (a, K+1, 2), offset added on evaluation
            taus = ra[:, None] * np.arange(1, 17) / 16.0
            out16 = ((self._powers(taus, K) @ gcoef + w0m[:, None, :]) > 0).any(axis=2)
            has = out16.any(axis=1)
            stop = ~has | (switches[act] >= MAX_SWITCHES_PER_SUBSTEP)
            # Chattering at the stop: hold the contact it keeps returning to, and go on in it.
            hold = stop & has & (ma == GAP)
            if hold.any():
                rows = act[hold]
                mode[rows] = np.where(z[rows, 3] > 0, POS_CONTACT, NEG_CONTACT)
                z[rows, 3] = mode[rows] * p.alpha[v[rows]]
                np.add.at(self.chatter_holds, v[rows], 1)
            fin = stop & ~hold
            if fin.any():
                rows = act[fin]
                np.add.at(self.chatter_holds, v[rows[has[fin]]], 1)
                z_end[rows] = np.einsum("ak,aki->ai", self._powers(ra[fin], K), coef[fin])
                mode_end[rows] = mode[rows]
            sw = ~stop
            if not sw.any():
                act = act[hold]
                continue
            rows, coef, gcoef, w0m, taus = act[sw], coef[sw], gcoef[sw], w0m[sw], taus[sw]
            j = np.argmax(out16[sw], axis=1)
            idx = np.arange(rows.size)
            lo = np.where(j == 0, 0.0, taus[idx, np.maximum(j - 1, 0)])
            hi = taus[idx, j]
            # Narrow the bracket 64x per pass on the exact solution.
            narrowing = np.ones(rows.size, dtype=bool)
            for _ in range(10):
                r = np.nonzero(narrowing)[0]
                if r.size == 0:
                    break
                # np.linspace(lo, hi, 65) per row, its last point exactly hi.
                grid = lo[r][:, None] + (hi[r] - lo[r])[:, None] * _GRID65
                grid[:, -1] = hi[r]
                gg = (self._powers(grid, K) @ gcoef[r] + w0m[r][:, None, :]).max(axis=2)
                first = np.argmax(gg > 0, axis=1)
                at_lo = first == 0  # outside already at lo: switch right there
                hi[r[at_lo]] = lo[r[at_lo]]
                mid = ~at_lo
                rr, f = r[mid], first[mid]
                lo[rr], hi[rr] = grid[mid, f - 1], grid[mid, f]
                narrowing[r[at_lo]] = False
                narrowing[rr[hi[rr] - lo[rr] <= _SWITCH_TOL * self.ts]] = False
                # After the first pass the bracket is a 1/1024 of a sub-interval, where the
                # switching function is a straight line to rounding: one secant step,
                # confirmed by the sign on both sides, ends the search (else narrow on).
                rr = rr[narrowing[rr]]
                if rr.size:
                    gl, gh = gg[mid, f - 1][narrowing[r[mid]]], gg[mid, f][narrowing[r[mid]]]
                    width = hi[rr] - lo[rr]
                    guess = lo[rr] + width * (gl / (gl - gh))
                    half = 0.5 * _SWITCH_TOL * self.ts
                    a = np.maximum(lo[rr], guess - half)
                    b = np.minimum(hi[rr], guess + half)
                    ends = np.stack([a, b], axis=1)
                    ge = (self._powers(ends, K) @ gcoef[rr] + w0m[rr][:, None, :]).max(axis=2)
                    ok = (ge[:, 0] <= 0) & (ge[:, 1] > 0)
                    lo[rr[ok]], hi[rr[ok]] = a[ok], b[ok]
                    narrowing[rr[ok]] = False
            tau = hi
            pw = self._powers(tau, K)
            zs = np.einsum("ak,aki->ai", pw, coef)
            gfun = np.argmax(np.einsum("ak,akf->af", pw, gcoef) + w0m, axis=1)
            old = mode[rows]
            vr = v[rows]
            new = np.where(old == GAP, np.where(gfun == 0, POS_CONTACT, NEG_CONTACT), GAP)
            entering = old == GAP
            zs[entering, 3] = new[entering] * p.alpha[vr[entering]]  # theta_b exactly on the stop
            if events is not None:
                for q in range(rows.size):
                    found.append((int(rows[q]), n_pass, Event(int(vr[q]), t0 + elapsed[rows[q]] + tau[q], int(old[q]),
                                                              int(new[q]), float(zs[q, 1] / p.i[vr[q]] - zs[q, 2]))))
            switches[rows] += 1
            z[rows], mode[rows] = zs, new
            elapsed[rows] += tau
            remaining[rows] = self.h - elapsed[rows]
            done = remaining[rows] <= 1e-15 * self.ts
            z_end[rows[done]], mode_end[rows[done]] = zs[done], new[done]
            act = np.concatenate([act[hold], rows[~done]])
            act.sort()
        if events is not None:
            events.extend(e for _, _, e in sorted(found, key=lambda f: (f[0], f[1])))
        return z_end, mode_end
