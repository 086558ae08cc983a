"""Closed loop in time: an ECU loop (any :class:`~firmware_sim.ecu.ecu_loop.EcuLoop`) + the hybrid plant.

Each controller sample ``t_k = k ts`` the ECU reads the motor and wheel
speeds and the request, computes the motor torque, which the plant holds
over ``[t_k, t_k + ts)``. The plant state is logged at every sub-interval:
:func:`simulate` keeps the whole log; :func:`simulate_metrics` runs the same
loop but hands the log to the event metrics chunk by chunk and keeps only the
metrics, so its memory does not grow with the scenario's length.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np

from firmware_sim.closed_loop.metrics import StreamingMetrics
from firmware_sim.ecu.ecu_loop import EcuLoop, EcuState
from firmware_sim.vehicle.plant import Event, HybridPlant, PlantParams
from firmware_sim.vehicle.scenario import Scenario
from firmware_sim.vehicle.sensors import make_sensors

__all__ = ["SimResult", "simulate", "simulate_metrics", "scenario_plant", "SIGNALS"]

#: Logged signals, with units (the CSV columns after ``t``). After the plant's
#: signals come what the ECU loop did each sample (held over the sample, like
#: the inputs): its feedback torque ``u``, both observer estimates, its flags
#: (``AJ_FLAG_*`` bits), the scheduling mass and gear ratio it used (after
#: clipping to the map's axes) and the motor and wheel speeds it read (the
#: sensor model's output; the plant's own speeds with ideal sensors).
ECU_SIGNALS = {
    "u": "N m",
    "xh_theta_d": "rad",
    "xh_dtheta_d": "rad/s",
    "flags": "-",
    "ecu_mass": "kg",
    "ecu_gear": "-",
    "ecu_omega_m": "rad/s",
    "ecu_omega_w": "rad/s",
}
SIGNALS = {
    "request": "N m",
    "d_ff": "N m",
    "motor_torque": "N m",
    "shaft_torque": "N m",
    "theta_d": "rad",
    "theta_b": "rad",
    "omega_m": "rad/s",
    "omega_w": "rad/s",
    "accel": "m/s^2",
    "mode": "-",
    **ECU_SIGNALS,
}


def _scheduling(loop, state):
    """Mass and gear ratio the loop scheduled on, from its state after a step."""
    if isinstance(state, EcuState):
        return state.mass, state.gear
    snapshot = getattr(loop, "snapshot", None)  # C and target loops keep the state in C contexts
    if snapshot is None:
        raise TypeError(f"{type(loop).__name__}: no EcuState and no snapshot(); cannot log the scheduling inputs")
    s = snapshot(state)
    return s.mass, s.gear


@dataclass
class SimResult:
    """Time series of a closed-loop run (arrays of shape (n_t, n)).

    Attributes
    ----------
    controller : str
    t : ndarray, (n_t,)
        s, every plant sub-interval.
    signals : dict of ndarray
        Keys of :data:`SIGNALS`.
    events : list of Event
        Mode switches of every vehicle.
    plant : HybridPlant
    ts : float
    """

    controller: str
    t: np.ndarray
    signals: dict
    events: list
    plant: HybridPlant
    ts: float
    flags: Optional[np.ndarray] = None


def scenario_plant(config, scenario: Scenario, substeps: int = 4) -> HybridPlant:
    """The default plant of a scenario: one vehicle at the scenario's mass and
    gear ratio (or the config's nominal ones), sampled at the config's ``ts``."""
    mass = scenario.mass if scenario.mass is not None else config.vehicle.mass_nominal
    gear = scenario.gear_ratio if scenario.gear_ratio is not None else config.vehicle.gear_ratio
    return HybridPlant(PlantParams.from_config(config, mass=mass, gear_ratio=gear), config.controller.ts, substeps)


def simulate(
    scenario: Scenario,
    loop: EcuLoop,
    plant: HybridPlant,
    *,
    progress: Optional[Callable[[int, int], None]] = None,
    ecu_mass=None,
    ecu_gear=None,
    sensors=None,
    sensor_keys=None,
) -> SimResult:
    """Run a scenario in closed loop.

    Parameters
    ----------
    scenario : Scenario
    loop : EcuLoop
        A constructed loop (:class:`~firmware_sim.ecu.spec_loop.SpecLoop`,
        :class:`~firmware_sim.ecu.c_binding.CLoop`,
        :class:`~firmware_sim.peers.impc.ImplicitMpcLoop`); its ``controller`` names
        the result.
    plant : HybridPlant
        A constructed plant batch (or :class:`~firmware_sim.vehicle.ivp_oracle.IvpPlant`,
        the solve_ivp oracle); its ``ts`` is the controller sample time.
        :func:`scenario_plant` gives the scenario's default vehicle.
    progress : callable, optional
        ``progress(k, n_samples)``.
    ecu_mass, ecu_gear : array_like, optional
        Scheduling inputs given to the ECU (kg, -); default the plant's own
        mass and ratio. Robustness runs pass the mass the map assumes.
    sensors : calib.sensor_config.Sensors, optional
        What the ECU reads (:mod:`firmware_sim.vehicle.sensors`); default ideal:
        the plant's speeds and the given mass and ratio, unchanged.
    sensor_keys : array_like of int, optional
        Noise stream of each vehicle (default ``0 .. n-1``).

    Returns
    -------
    SimResult
    """
    if not isinstance(scenario, Scenario):
        raise TypeError("scenario: simulate runs one Scenario (stacked segments: simulate_metrics)")
    return _run(scenario, loop, plant, progress, ecu_mass, ecu_gear,
                lambda n_samples, state: _FullLog(loop.controller, plant, n_samples, state), sensors, sensor_keys)


def simulate_metrics(
    scenario: Scenario,
    loop: EcuLoop,
    plant: HybridPlant,
    design_shuffle_hz: float,
    *,
    progress: Optional[Callable[[int, int], None]] = None,
    ecu_mass=None,
    ecu_gear=None,
    chunk_samples: int = 20,
    sensors=None,
    sensor_keys=None,
) -> list:
    """Run a scenario in closed loop and keep only the event metrics.

    The same simulation as :func:`simulate` (same arguments, same stepping),
    but the full-resolution log is handed to
    :class:`~firmware_sim.closed_loop.metrics.StreamingMetrics` every ``chunk_samples``
    controller samples and dropped: memory is a few event windows per
    vehicle instead of the whole run. The metrics are identical to
    ``[event_metrics(simulate(...), scenario, design_shuffle_hz, vehicle=v)
    for v in range(n)]``.

    Parameters
    ----------
    scenario : Scenario, or sequence of (Scenario, int)
        As :func:`simulate`; or consecutive segments of the batch, each with
        its own scenario (all of one duration), for instance several
        events' runs stacked in one batch (their results are those of a run
        per segment; the list returned is in batch order).
    loop, plant, progress, ecu_mass, ecu_gear, sensors, sensor_keys
        As :func:`simulate`.
    design_shuffle_hz : float
        Shuffle frequency of the design model, Hz (sets the accel_p2p span,
        see :func:`~firmware_sim.closed_loop.metrics.event_metrics`).
    chunk_samples : int
        Controller samples per chunk of the log (memory vs per-chunk overhead).

    Returns
    -------
    list of dict
        One entry per vehicle of the plant: ``{event_name: {metric: value}}``
        with the keys of :data:`~firmware_sim.closed_loop.metrics.METRIC_NAMES`.

    Examples
    --------
    A robustness batch that needs only the metrics (about 0.07 MiB per
    vehicle on the thesis scenario, ``python bench/batch_memory.py metrics 1000``)::

        params = PlantParams.from_config(cfg, mass=masses, k=stiffnesses, c=dampings)
        per_vehicle = simulate_metrics(load_scenario("thesis"), SpecLoop(tables, "empc"),
                                       HybridPlant(params, cfg.controller.ts), shuffle_hz)
        per_vehicle[v]["tip_out"]["gap_openings"]
    """
    if chunk_samples < 1:
        raise ValueError(f"chunk_samples: must be at least 1 (got {chunk_samples})")
    segments = _segments(scenario, plant.params.n)
    return _run(segments, loop, plant, progress, ecu_mass, ecu_gear, lambda n_samples, state: _MetricsLog(
        plant, n_samples, state, segments, design_shuffle_hz, chunk_samples), sensors, sensor_keys)


def _segments(scenario, n):
    """``[(Scenario, slice)]`` of a batch of ``n``: one scenario for all, or its segments."""
    if isinstance(scenario, Scenario):
        return [(scenario, slice(0, n))]
    out, start = [], 0
    for sc, count in scenario:
        if int(count) < 1:
            raise ValueError(f"scenario: segment {sc.name} needs at least one vehicle (got {count})")
        out.append((sc, slice(start, start + int(count))))
        start += int(count)
    if start != n:
        raise ValueError(f"scenario: the segments hold {start} vehicles, the plant {n}")
    if len({sc.duration for sc, _ in out}) > 1:
        raise ValueError("scenario: stacked segments need one duration (got "
                         + ", ".join(f"{sc.name} {sc.duration:g} s" for sc, _ in out) + ")")
    return out


def _run(scenario, loop, plant, progress, ecu_mass, ecu_gear, make_log, sensors=None, sensor_keys=None):
    """The closed loop shared by :func:`simulate` and :func:`simulate_metrics`;
    ``make_log(n_samples, state)`` says where the plant log goes; ``scenario``
    is a Scenario or a list of :func:`_segments`."""
    params = plant.params
    n = params.n
    ts = plant.ts
    segments = _segments(scenario, n) if isinstance(scenario, Scenario) else scenario
    n_samples = int(round(segments[0][0].duration / ts))
    t_samples = np.arange(n_samples) * ts
    requests = [(sl, sc.request(t_samples)) for sc, sl in segments]
    initial_request, initial_speed = np.empty(n), np.empty(n)
    for sc, sl in segments:
        initial_request[sl], initial_speed[sl] = sc.initial_request, sc.initial_speed
    # By default the ECU is told the mass and ratio the plant has (clipped to the map).
    ecu_mass = params.mass if ecu_mass is None else np.broadcast_to(np.asarray(ecu_mass, dtype=float), (n,))
    ecu_gear = params.i if ecu_gear is None else np.broadcast_to(np.asarray(ecu_gear, dtype=float), (n,))

    state = plant.settled_state(initial_request, initial_speed / params.r_w)
    model = make_sensors(sensors, params, ts, plant.substeps, sensor_keys)
    # aj_init gets the mass the ECU reads (the estimate), as a real ECU's start-up does.
    init_mass = ecu_mass if model is None else model.mass_estimate(ecu_mass)
    ecu = loop.init(n, initial_request, init_mass, ecu_gear)
    log = make_log(n_samples, state)
    events: list[Event] = []
    request_vec = np.empty(n)
    for k in range(n_samples):
        for sl, r in requests:
            request_vec[sl] = r[k]
        if model is None:
            seen = (state.omega_m, state.omega_w, ecu_mass, ecu_gear)
        else:
            seen = model.measure(state, ecu_mass, ecu_gear)
        out, ecu = loop.step(ecu, seen[0], seen[1], request_vec, seen[2], seen[3])
        log_z, log_mode = log.rows(k)
        before = state
        state = plant.step(state, out.torque, log_z=log_z, log_mode=log_mode, events=events)
        if model is not None:
            model.advance(before, log_z)
        log.record(k, request_vec, out, events, loop, ecu, seen)
        if progress is not None and (k % 100 == 0 or k == n_samples - 1):
            progress(k + 1, n_samples)
    return log.finish(events)


class _FullLog:
    """Keeps every logged row; ends as a :class:`SimResult`."""

    def __init__(self, controller, plant, n_samples, state):
        n = plant.params.n
        self.controller, self.plant, self.sub = controller, plant, plant.substeps
        n_log = n_samples * self.sub + 1
        self.z = np.empty((n_log, n, 6))
        self.mode = np.empty((n_log, n), dtype=np.int8)
        # Inputs in zero-order-hold convention: row j holds what is applied over
        # [t_j, t_j + h) (the last row repeats the last command).
        self.held = np.empty((n_log, 3 + len(ECU_SIGNALS), n))
        self.z[0, :, :4] = np.stack([state.theta_d, state.omega_m, state.omega_w, state.theta_b], axis=-1)
        self.mode[0] = state.mode
        self.flags = np.zeros((n_samples, n), dtype=np.int64)

    def rows(self, k):
        rows = slice(1 + k * self.sub, 1 + (k + 1) * self.sub)
        return self.z[rows], self.mode[rows]

    def record(self, k, request_vec, out, events, loop, ecu, seen):
        self.flags[k] = out.flags
        cmd = slice(k * self.sub, (k + 1) * self.sub)
        mass, gear = _scheduling(loop, ecu)
        xh = np.asarray(out.xh)
        for j, v in enumerate((request_vec, out.d_ff, out.torque, out.u, xh[:, 0], xh[:, 1], out.flags, mass, gear,
                               seen[0], seen[1])):
            self.held[cmd, j] = v

    def finish(self, events):
        held, z_log, mode_log = self.held, self.z, self.mode
        held[-1] = held[-2]
        derived = self.plant.signals(z_log, mode_log)
        log = {
            "request": held[:, 0], "d_ff": held[:, 1], "motor_torque": held[:, 2],
            "shaft_torque": derived["shaft_torque"], "theta_d": z_log[..., 0], "theta_b": derived["theta_b"],
            "omega_m": z_log[..., 1], "omega_w": z_log[..., 2], "accel": derived["accel"],
            "mode": mode_log.astype(float),
            **{key: held[:, 3 + j] for j, key in enumerate(ECU_SIGNALS)},
        }
        t_log = np.arange(z_log.shape[0]) * self.plant.h
        return SimResult(self.controller, t_log, log, events, self.plant, self.plant.ts, self.flags)


class _MetricsLog:
    """Keeps one chunk of rows (plus the row before it), feeds it to
    :class:`StreamingMetrics`, and reuses the buffer."""

    def __init__(self, plant, n_samples, state, segments, design_shuffle_hz, chunk_samples):
        n = plant.params.n
        self.sub, self.n_samples = plant.substeps, n_samples
        self.chunk = min(int(chunk_samples), n_samples)
        rows = self.chunk * self.sub + 1
        # Row 0 of the buffer is the last row of the previous chunk (at first
        # the initial state); its motor torque is known once the next chunk's
        # first sample is.
        self.z = np.empty((rows, n, 6))
        self.mode = np.empty((rows, n), dtype=np.int8)
        self.motor = np.empty((rows, n))
        self.z[0, :, :4] = np.stack([state.theta_d, state.omega_m, state.omega_w, state.theta_b], axis=-1)
        self.mode[0] = state.mode
        t = np.arange(n_samples * self.sub + 1) * plant.h
        if len(segments) == 1:
            self.metrics = StreamingMetrics(plant, t, segments[0][0], design_shuffle_hz)
        else:
            self.metrics = _SegmentMetrics(plant, t, segments, design_shuffle_hz)

    def rows(self, k):
        j = (k % self.chunk) * self.sub
        return self.z[1 + j:1 + j + self.sub], self.mode[1 + j:1 + j + self.sub]

    def record(self, k, request_vec, out, events, loop=None, ecu=None, seen=None):
        j = (k % self.chunk) * self.sub
        self.motor[j:j + self.sub] = out.torque
        last = k == self.n_samples - 1
        if (k + 1) % self.chunk == 0 or last:
            m = j + self.sub
            if last:
                # The last row repeats the last command, and ends the log.
                self.motor[m] = out.torque
                m += 1
            self.metrics.feed(self.z[:m], self.mode[:m], self.motor[:m], events)
            if not last:
                self.z[0], self.mode[0] = self.z[m], self.mode[m]

    def finish(self, events):
        return self.metrics.result()


class _PlantSlice:
    """What :class:`StreamingMetrics` reads of a plant (``params``, ``signals``),
    for the vehicles ``which`` of it."""

    def __init__(self, plant, which):
        self.params = plant.params.vehicles(which)

    def signals(self, z, mode):
        return HybridPlant.signals(self, z, mode)  # reads self.params only


class _SegmentMetrics:
    """:class:`StreamingMetrics` per segment of a stacked batch, each fed its
    vehicles' columns and events (numbered within the segment)."""

    def __init__(self, plant, t, segments, design_shuffle_hz):
        self.parts = [(sl, StreamingMetrics(_PlantSlice(plant, sl), t, sc, design_shuffle_hz), [])
                      for sc, sl in segments]
        self.seen = 0  # events of the run sorted into the segments so far

    def feed(self, z, mode, motor, events):
        new = events[self.seen:]
        self.seen = len(events)
        for sl, metrics, own in self.parts:
            own.extend(replace(e, vehicle=e.vehicle - sl.start) for e in new if sl.start <= e.vehicle < sl.stop)
            metrics.feed(z[:, sl], mode[:, sl], motor[:, sl], own)

    def result(self) -> list:
        return [m for _, metrics, _ in self.parts for m in metrics.result()]
