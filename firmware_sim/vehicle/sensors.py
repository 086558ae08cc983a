"""The sensor model between the plant and the ECU loop: what the ECU reads.

Each controller sample the closed loop (:mod:`firmware_sim.closed_loop.simulate`) asks
:meth:`SensorModel.measure` for the signals instead of handing the loop the
plant's state; after the plant has stepped, :meth:`SensorModel.advance`
records the sub-interval states the sensors saw. The settings are
:class:`calib.sensor_config.Sensors` (presets ``ideal`` and ``realistic``).

* **Motor speed** (resolver): ``omega_m + noise + r1 sin(theta_m + p1) +
  r2 sin(2 theta_m + p2)``, quantised to ``resolution``; ``theta_m`` is the
  motor angle (integrated from the sub-interval speeds).
* **Wheel speed**, one of

  - ``exact``: the wheel's speed;
  - ``edges``: a tooth wheel whose teeth have pitches ``2 pi / N (1 + e_j)``
    (``e_j`` a fixed random pattern of RMS ``pitch_error``, summing to one
    turn). The brake ECU divides the nominal pitch ``2 pi / N`` by the time
    between the last two edges (edge times located by linear interpolation
    of the wheel angle within a plant sub-interval), holds the value
    between edges, never reports more than ``pitch / time since the last
    edge`` (the wheel must be slower than that), and reports 0 after
    ``timeout`` without an edge. The sign follows the direction of the
    last edge (an active sensor);
  - ``count``: edges in the last ``window`` times the nominal pitch over the window;

  plus white noise, then sampled every ``period`` and delivered ``delay``
  later (CAN): the ECU reads the newest frame that has arrived.
* **Mass**: the estimate ``(1 + error)`` times the mass the ECU is told,
  quantised to ``resolution``.

Determinism: vehicle ``j`` of a batch draws everything (tooth pattern,
phases, noise) from ``SeedSequence(seed, spawn_key=(key_j,))`` in a fixed
order, so its signals depend on the seed and its key only, never on the
batch it runs in (keys default to ``0 .. n-1``; campaigns pass the variant
numbers).
"""

from __future__ import annotations

import math

import numpy as np

from calib.sensor_config import Sensors

__all__ = ["SensorModel", "StackedSensors", "make_sensors"]

TWO_PI = 2.0 * math.pi

#: Samples of noise drawn per vehicle at a time (memory vs generator calls).
_BLOCK = 256


def make_sensors(spec, params, ts, substeps, keys=None):
    """A :class:`SensorModel`, or ``None`` for ideal sensors (the plant's own
    values are then passed on unchanged, bit for bit).

    Parameters
    ----------
    spec : Sensors or None, or sequence of (Sensors or None, int)
        One setting for the batch, or consecutive segments of the batch with
        a setting each (a :class:`StackedSensors`; each segment's vehicles
        get the keys ``0 .. n_i - 1``, the signals of a run of their own).
    params : PlantParams
    ts : float
        Controller sample time, s.
    substeps : int
        Plant sub-intervals per sample.
    keys : array_like of int, optional
        Stream key of each vehicle (default ``0 .. n-1``).
    """
    if isinstance(spec, (list, tuple)):
        if keys is not None:
            raise ValueError("keys: segments of sensor settings number their vehicles themselves")
        return StackedSensors(spec, params, ts, substeps)
    if spec is None or spec.ideal:
        return None
    return SensorModel(spec, params, ts, substeps, keys)


class StackedSensors:
    """Sensor settings over consecutive segments of one batch (the
    :class:`SensorModel` interface; ideal segments pass the plant's values on).

    The segments of one setting share one :class:`SensorModel` (one call per
    sample, however many segments), each segment's vehicles keyed ``0 ..
    n_i - 1``, so every vehicle reads what it would in a run of its segment alone.

    Parameters
    ----------
    segments : sequence of (Sensors or None, int)
    params : PlantParams
        Of the whole batch.
    ts : float
        s.
    substeps : int
    """

    def __init__(self, segments, params, ts: float, substeps: int):
        self.n = params.n
        rows, keys, start = {}, {}, 0
        for spec, count in segments:
            if spec is not None and not spec.ideal:
                rows.setdefault(spec, []).append(np.arange(start, start + int(count)))
                keys.setdefault(spec, []).append(np.arange(int(count)))
            start += int(count)
        if start != self.n:
            raise ValueError(f"segments: {start} vehicles for a batch of {self.n}")
        self.parts = []
        for spec, idx in rows.items():
            idx = np.concatenate(idx)
            self.parts.append((idx, SensorModel(spec, params.vehicles(idx), ts, substeps, np.concatenate(keys[spec]))))

    @staticmethod
    def _state(state, idx):
        return type(state)(state.t, state.theta_d[idx], state.omega_m[idx], state.omega_w[idx], state.theta_b[idx],
                           state.mode[idx])

    def measure(self, state, ecu_mass, ecu_gear):
        """As :meth:`SensorModel.measure`: the plant's values, those of modelled vehicles replaced."""
        out = [np.array(state.omega_m, dtype=float), np.array(state.omega_w, dtype=float),
               np.array(np.broadcast_to(np.asarray(ecu_mass, dtype=float), (self.n,))),
               np.array(np.broadcast_to(np.asarray(ecu_gear, dtype=float), (self.n,)))]
        for idx, model in self.parts:
            got = model.measure(self._state(state, idx), out[2][idx], out[3][idx])
            for o, g in zip(out, got):
                o[idx] = g
        return tuple(out)

    def mass_estimate(self, ecu_mass):
        """As :meth:`SensorModel.mass_estimate`, segment by segment."""
        mass = np.array(np.broadcast_to(np.asarray(ecu_mass, dtype=float), (self.n,)))
        for idx, model in self.parts:
            mass[idx] = model.mass_estimate(mass[idx])
        return mass

    def advance(self, state, log_z):
        """As :meth:`SensorModel.advance`."""
        for idx, model in self.parts:
            model.advance(self._state(state, idx), log_z[:, idx])


class SensorModel:
    """Sensor signals of a batch of vehicles (see the module docstring).

    Parameters
    ----------
    spec : Sensors
    params : PlantParams
    ts : float
        s.
    substeps : int
    keys : array_like of int, optional
    """

    def __init__(self, spec: Sensors, params, ts: float, substeps: int, keys=None):
        self.spec = spec
        self.n = n = params.n
        self.ts = float(ts)
        self.h = self.ts / substeps
        self.params = params
        keys = np.arange(n) if keys is None else np.asarray(keys, dtype=np.int64)
        if keys.shape != (n,):
            raise ValueError(f"keys: one per vehicle ({n}), got shape {keys.shape}")
        ws = spec.wheel_speed
        self.teeth = ws.teeth
        self.pitch = TWO_PI / ws.teeth
        self._rngs = [np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(int(k),))) for k in keys]
        # Fixed per vehicle, drawn first and always (so the noise streams do
        # not depend on which fields are set).
        self.boundaries = np.empty((n, ws.teeth + 1))
        phases = np.empty((n, 3))
        for v, rng in enumerate(self._rngs):
            e = rng.standard_normal(ws.teeth) * ws.pitch_error
            e -= e.mean()  # the teeth make one whole turn
            self.boundaries[v] = np.concatenate([[0.0], np.cumsum(self.pitch * (1.0 + e))])
            self.boundaries[v, -1] = TWO_PI
            phases[v] = rng.uniform(0.0, 1.0, 3)
        self.ripple_phase = TWO_PI * phases[:, :2]
        self.edge_phase = phases[:, 2]
        self._noise = np.zeros((n, _BLOCK, 2))
        self._used = _BLOCK
        self.frame_every = max(1, int(round(ws.period / self.ts))) if ws.period > 0 else 1
        self.delay = int(round(ws.delay / self.ts))
        self.window = max(1, int(round(ws.window / self.ts)))
        self.started = False

    # --- helpers -------------------------------------------------------------------------------
    def _draw(self):
        """The next sample's white noise, (n, 2): motor, wheel (unit variance)."""
        if self._used == _BLOCK:
            for v, rng in enumerate(self._rngs):
                self._noise[v] = rng.standard_normal((_BLOCK, 2))
            self._used = 0
        out = self._noise[:, self._used]
        self._used += 1
        return out

    def _edge_count(self, theta):
        """Number of tooth edges between angle 0 and ``theta`` (signed, rad), per vehicle."""
        turns = np.floor(theta / TWO_PI)
        r = theta - turns * TWO_PI
        within = (self.boundaries[:, 1:-1] <= r[:, None]).sum(axis=1)
        return turns * self.teeth + within

    def _edge_angle(self, e):
        """Angle of edge number ``e`` (float array of integers), rad."""
        turns = np.floor(e / self.teeth)
        j = (e - turns * self.teeth).astype(np.int64)
        return turns * TWO_PI + self.boundaries[np.arange(self.n), j]

    # --- the interface of the closed loop ----------------------------------------------------------
    def start(self, state):
        """Settle the sensors on the plant's initial state (rolling at its speed since ever)."""
        n = self.n
        self.theta_m = np.zeros(n)
        w = state.omega_w.astype(float)
        speed = np.abs(w)
        rolling = speed > 0
        inv = np.where(rolling, 1.0 / np.where(rolling, speed, 1.0), np.inf)
        # Rolling at its speed since ever: the wheel stands edge_phase of a
        # tooth past edge 0, which it passed at t_last, and edge -1 before it.
        tooth0 = self.boundaries[:, 1] - self.boundaries[:, 0]
        last_tooth = self.boundaries[:, -1] - self.boundaries[:, -2]
        self.theta_w = self.edge_phase * tooth0
        self.t = 0.0
        self.edges_w = self._edge_count(self.theta_w)
        self.t_last = np.where(rolling, -self.theta_w * inv, -np.inf)
        self.t_prev = np.where(rolling, self.t_last - last_tooth * inv, -np.inf)
        self.edge_dir = np.where(w < 0, -1.0, 1.0)
        # Counts of the window before t = 0 as if at constant speed.
        self.count_hist = self.edges_w[None, :] - (np.arange(self.window, -1, -1)[:, None]
                                                   * (w * self.ts / self.pitch)[None, :])
        value = self._abs_value(w)
        self.frames = np.broadcast_to(value, (self.delay + self.frame_every + 1, n)).copy()
        self.k = 0
        self.started = True

    def _abs_value(self, omega_w_true):
        """The brake ECU's wheel speed at the current time (before noise and CAN), rad/s."""
        ws = self.spec.wheel_speed
        if ws.method == "exact":
            return omega_w_true
        if ws.method == "count":
            counted = self.count_hist[-1] - self.count_hist[0]
            return counted * self.pitch / (self.window * self.ts)
        with np.errstate(invalid="ignore"):  # -inf - -inf: no edge yet, which gives 0 below
            since = self.t - self.t_last
            interval = self.t_last - self.t_prev
            held = np.where(interval > 0, self.pitch / np.where(interval > 0, interval, 1.0), 0.0)
            bound = np.where(since > 0, self.pitch / np.where(since > 0, since, 1.0), np.inf)
        speed = np.minimum(held, bound)
        speed = np.where(since > ws.timeout, 0.0, speed)
        return self.edge_dir * speed

    def measure(self, state, ecu_mass, ecu_gear):
        """The signals the ECU reads at the current sample.

        Returns
        -------
        omega_m, omega_w, mass, gear : ndarray, (n,)
            rad/s, rad/s, kg, -.
        """
        if not self.started:
            self.start(state)
        ms, ws = self.spec.motor_speed, self.spec.wheel_speed
        noise = self._draw()
        om = state.omega_m + ms.noise * noise[:, 0]
        if ms.ripple_1x or ms.ripple_2x:
            om = om + ms.ripple_1x * np.sin(self.theta_m + self.ripple_phase[:, 0]) \
                + ms.ripple_2x * np.sin(2.0 * self.theta_m + self.ripple_phase[:, 1])
        if ms.resolution > 0:
            om = np.round(om / ms.resolution) * ms.resolution
        # A new CAN frame every frame_every samples; the ECU reads the one
        # sent `delay` samples ago (frames[0] is the oldest kept).
        if self.k % self.frame_every == 0:
            value = self._abs_value(state.omega_w) + ws.noise * noise[:, 1]
            self.frames = np.concatenate([self.frames[1:], value[None, :]])
        else:
            self.frames = np.concatenate([self.frames[1:], self.frames[-1:]])
        ow = self.frames[-1 - self.delay]
        gear = np.broadcast_to(np.asarray(ecu_gear, dtype=float), (self.n,))
        return om, ow, self.mass_estimate(ecu_mass), gear

    def mass_estimate(self, ecu_mass):
        """The mass the ECU reads when it is told ``ecu_mass`` (kg), (n,)."""
        spec = self.spec.mass
        mass = np.broadcast_to(np.asarray(ecu_mass, dtype=float), (self.n,)) * (1.0 + spec.error)
        if spec.resolution > 0:
            mass = np.round(mass / spec.resolution) * spec.resolution
        return mass

    def advance(self, state, log_z):
        """Record the sample interval the plant just stepped.

        Parameters
        ----------
        state : PlantState
            The state at the start of the interval.
        log_z : ndarray, (substeps, n, 6)
            The plant's sub-interval end states (``omega_m`` column 1,
            ``omega_w`` column 2).
        """
        h = self.h
        wm_prev, ww_prev = state.omega_m, state.omega_w
        for j in range(log_z.shape[0]):
            wm, ww = log_z[j, :, 1], log_z[j, :, 2]
            th0 = self.theta_w
            th1 = th0 + 0.5 * h * (ww_prev + ww)
            self.theta_m = self.theta_m + 0.5 * h * (wm_prev + wm)
            e1 = self._edge_count(th1)
            crossed = e1 != self.edges_w
            if crossed.any():
                forward = e1 > self.edges_w
                # The last edge crossed in this sub-interval, and the one before it.
                last = np.where(forward, e1, e1 + 1.0)
                before = np.where(forward, last - 1.0, last + 1.0)
                dth = np.where(th1 != th0, th1 - th0, 1.0)
                t_last = self.t + h * (self._edge_angle(last) - th0) / dth
                t_before = self.t + h * (self._edge_angle(before) - th0) / dth
                two = np.abs(e1 - self.edges_w) >= 2
                self.t_prev = np.where(crossed, np.where(two, t_before, self.t_last), self.t_prev)
                self.t_last = np.where(crossed, t_last, self.t_last)
                self.edge_dir = np.where(crossed, np.where(forward, 1.0, -1.0), self.edge_dir)
                self.edges_w = e1
            self.theta_w = th1
            self.t += h
            wm_prev, ww_prev = wm, ww
        self.count_hist = np.concatenate([self.count_hist[1:], self.edges_w[None, :]])
        self.k += 1
