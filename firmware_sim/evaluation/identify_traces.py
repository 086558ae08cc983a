"""Synthetic identification traces: random true vehicles from the verification box, driven with the controller off.

What ``calib identify`` is measured on (``bench/identify_accuracy.py``,
``tests/test_identify.py``): each vehicle differs from the base config by a
mass, stiffness and damping error drawn uniformly from the verification box
(``verification.robust_*_fraction``) and a backlash drawn log-uniformly from
0.5 x - 2 x, and the motor-side inertia ``J_m`` uniformly within +/-10 %
of the config's (a data-sheet value is not exact either); the ``identify`` scenario (a tip-out and a tip-in through the
gap) runs with the ``none`` controller (the request straight to the motor)
in one batch, through the sensor model, and each vehicle's logged motor
torque and the speeds the ECU read become a trace.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["TrueVehicles", "box_vehicles", "synthetic_traces"]


@dataclass(frozen=True)
class TrueVehicles:
    """The true parameters of a batch (arrays of shape (n,)), SI units.

    ``J_w0`` is the wheel-side inertia at the config's ``mass_nominal`` that
    gives the vehicle's ``J_w`` at its ``mass`` (what ``calib identify``
    estimates when the trace carries no mass channel: the vehicle is taken at
    ``mass_nominal``).
    """

    k: np.ndarray
    c: np.ndarray
    alpha: np.ndarray
    mass: np.ndarray
    J_w: np.ndarray
    J_m: np.ndarray

    @property
    def n(self) -> int:
        return int(self.k.size)


def box_vehicles(config, n: int, seed: int = 0, backlash=(0.5, 2.0), motor_inertia: float = 0.1) -> TrueVehicles:
    """``n`` vehicles drawn from the config's verification box (seeded).

    Mass, stiffness and damping uniform within ``1 -/+`` the box fractions
    about the nominal vehicle; the backlash log-uniform over ``backlash``
    (factors on ``vehicle.alpha``); ``J_m`` uniform within ``1 -/+ motor_inertia``.
    """
    from calib.model import load_inertia

    rng = np.random.default_rng(seed)
    v, ver = config.vehicle, config.verification
    u = lambda f: 1.0 + f * rng.uniform(-1.0, 1.0, n)  # noqa: E731
    mass = v.mass_nominal * u(ver.robust_mass_fraction)
    k = v.k * u(ver.robust_stiffness_fraction)
    c = v.c * u(ver.robust_damping_fraction)
    alpha = v.alpha * np.exp(rng.uniform(np.log(backlash[0]), np.log(backlash[1]), n))
    J_m = v.J_m * u(motor_inertia)
    return TrueVehicles(k, c, alpha, mass, load_inertia(mass, v.J_w0, v.mass_nominal, v.wheel_radius), J_m)


def synthetic_traces(config, truth: TrueVehicles, scenario: str = "identify", sensors=None, substeps: int = 4,
                     plant_class=None):
    """One :class:`~calib.identify.traces.Trace` per true vehicle, from one batched closed-loop run.

    Parameters
    ----------
    config : calib.config.Config
        The base config (gear ratio, inertia of the motor, road load, ``ts``).
    truth : TrueVehicles
    scenario : str
        Built-in scenario or YAML file.
    sensors : calib.sensor_config.Sensors, optional
        What is logged (default ideal: the plant's own speeds).
    substeps : int
        Plant sub-intervals per controller sample (the log's rows, as ``calib simulate`` writes).
    plant_class : type, optional
        The truth model: :class:`~firmware_sim.vehicle.plant.HybridPlant` (default) or the
        independent ``solve_ivp`` oracle :class:`~firmware_sim.vehicle.ivp_oracle.IvpPlant`
        (exact road load, adaptive integration: a model the fit does not share).

    Returns
    -------
    list of Trace
        Named ``synthetic-<v>``; motor torque, the speeds the ECU read, the gear ratio.
    """
    from calib.identify.traces import Trace
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop.simulate import simulate
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.vehicle.scenario import load_scenario

    sc = load_scenario(scenario)
    dataset = map_dataset(sweep(config), allow_unstable=True)
    params = PlantParams.from_config(config, mass=truth.mass, k=truth.k, c=truth.c, J_m=truth.J_m)
    params = replace(params, alpha=np.asarray(truth.alpha, float))
    plant = (plant_class or HybridPlant)(params, config.controller.ts, substeps)
    res = simulate(sc, SpecLoop(dataset.tables("none"), "none"), plant, sensors=sensors)
    s = res.signals
    return [Trace(f"synthetic-{v}", res.t.copy(), s["ecu_omega_m"][:, v].copy(), s["ecu_omega_w"][:, v].copy(),
                  s["motor_torque"][:, v].copy(), s["ecu_gear"][:, v].copy(), None,
                  {"motor_speed": "ecu_omega_m", "wheel_speed": "ecu_omega_w", "motor_torque": "motor_torque",
                   "gear_ratio": "ecu_gear"})
            for v in range(truth.n)]
