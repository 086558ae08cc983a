"""Closed loop: ECU loop (Python reference, or the C loop later) + hybrid plant.

Each controller sample ``t_k = k ts`` the ECU reads the motor and wheel
speeds and the request, computes the motor torque, which the plant holds
over ``[t_k, t_k + ts)``. The plant state is logged at every sub-interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from firmware_sim.spec_loop import MapTables, SpecLoop
from firmware_sim.plant import Event, HybridPlant, PlantParams
from firmware_sim.scenario import Scenario

__all__ = ["SimResult", "simulate", "SIGNALS"]

#: Logged signals, with units (the CSV columns after ``t``).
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
}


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


def simulate(
    config,
    scenario: Scenario,
    controller: str,
    tables: Optional[MapTables],
    params: Optional[PlantParams] = None,
    loop_factory: Optional[Callable] = None,
    progress: Optional[Callable[[int, int], None]] = None,
    substeps: int = 4,
    plant_factory: Optional[Callable] = None,
    ecu_mass=None,
    ecu_gear=None,
) -> SimResult:
    """Run a scenario in closed loop.

    Parameters
    ----------
    config : Config
    scenario : Scenario
    controller : {"none", "ff", "lqr", "empc"}
    tables : MapTables
        Calibration for the loop (its gains must match ``controller``).
    params : PlantParams, optional
        Plant batch; default one vehicle at the scenario's (or nominal) mass
        and gear ratio.
    loop_factory : callable, optional
        ``loop_factory(tables, controller)`` returning an object with the
        :class:`~firmware_sim.spec_loop.SpecLoop` interface (``init``,
        ``step``); default the Python reference loop.
    progress : callable, optional
        ``progress(k, n_samples)``.
    substeps : int
        Plant sub-intervals per sample.
    plant_factory : callable, optional
        ``plant_factory(params, ts, substeps)``; default :class:`HybridPlant`
        (``IvpPlant`` runs the solve_ivp reference instead).
    ecu_mass, ecu_gear : array_like, optional
        Scheduling inputs given to the ECU (kg, -); default the plant's own
        mass and ratio. Robustness runs pass the mass the map assumes.

    Returns
    -------
    SimResult
    """
    mass = scenario.mass if scenario.mass is not None else config.vehicle.mass_nominal
    gear = scenario.gear_ratio if scenario.gear_ratio is not None else config.vehicle.gear_ratio
    if params is None:
        params = PlantParams.from_config(config, mass=mass, gear_ratio=gear)
    n = params.n
    ts = config.controller.ts
    plant = (plant_factory or HybridPlant)(params, ts, substeps)
    loop = (loop_factory or SpecLoop)(tables, controller)
    n_samples = int(round(scenario.duration / ts))
    t_samples = np.arange(n_samples) * ts
    requests = scenario.request(t_samples)
    # By default the ECU is told the mass and ratio the plant has (clipped to the map).
    ecu_mass = params.mass if ecu_mass is None else np.broadcast_to(np.asarray(ecu_mass, dtype=float), (n,))
    ecu_gear = params.i if ecu_gear is None else np.broadcast_to(np.asarray(ecu_gear, dtype=float), (n,))

    state = plant.settled_state(scenario.initial_request, scenario.initial_speed / params.r_w)
    ecu = loop.init(n, scenario.initial_request, ecu_mass, ecu_gear)

    sub = plant.substeps
    n_log = n_samples * sub + 1
    z_log = np.empty((n_log, n, 6))
    mode_log = np.empty((n_log, n), dtype=np.int8)
    # Inputs in zero-order-hold convention: row j holds what is applied over
    # [t_j, t_j + h) (the last row repeats the last command).
    held = np.empty((n_log, 3, n))
    z_log[0, :, :4] = np.stack([state.theta_d, state.omega_m, state.omega_w, state.theta_b], axis=-1)
    mode_log[0] = state.mode
    flags = np.zeros((n_samples, n), dtype=np.int64)
    events: list[Event] = []
    request_vec = np.empty(n)
    for k in range(n_samples):
        request_vec.fill(requests[k])
        out, ecu = loop.step(ecu, state.omega_m, state.omega_w, request_vec, ecu_mass, ecu_gear)
        flags[k] = out.flags
        rows = slice(1 + k * sub, 1 + (k + 1) * sub)
        cmd = slice(k * sub, (k + 1) * sub)
        held[cmd, 0], held[cmd, 1], held[cmd, 2] = request_vec, out.d_ff, out.torque
        state = plant.step(state, out.torque, log_z=z_log[rows], log_mode=mode_log[rows], events=events)
        if progress is not None and (k % 100 == 0 or k == n_samples - 1):
            progress(k + 1, n_samples)
    held[-1] = held[-2]
    derived = plant.signals(z_log, mode_log)
    log = {
        "request": held[:, 0], "d_ff": held[:, 1], "motor_torque": held[:, 2],
        "shaft_torque": derived["shaft_torque"], "theta_d": z_log[..., 0], "theta_b": derived["theta_b"],
        "omega_m": z_log[..., 1], "omega_w": z_log[..., 2], "accel": derived["accel"],
        "mode": mode_log.astype(float),
    }
    t_log = np.arange(n_log) * plant.h
    return SimResult(controller, t_log, log, events, plant, ts, flags)
