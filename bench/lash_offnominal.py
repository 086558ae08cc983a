"""empc_lash against FF + eMPC on plants whose parameters are off by 50 % from the map's.

The thesis tip-out and 200 N m tip-in (each from a settled start 0.5 s
before it, as the robust check of ``calib verify`` runs them) at the
nominal point of the map's config, with ideal and realistic sensors, on
plants with one parameter at 0.5 x or 1.5 x the config's: stiffness k,
damping c, motor inertia J_m, half backlash alpha, vehicle mass (the ECU
reads the mass clipped to the map's axis). Per case: the ratio of
``empc_lash``'s hardest gap closing to eMPC's, its shaft time to demand
minus eMPC's, its longest traversal, and both controllers' jerk RMS and
peak shaft torque.

    python bench/lash_offnominal.py [CONFIG]
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.sensor_config import sensors_preset
    from firmware_sim.evaluation.map_checks import designed_map
    from firmware_sim.closed_loop.simulate import simulate_metrics
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.sim_checks import reversal_scenarios
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.vehicle.scenario import load_scenario

    argv = sys.argv[1:] if argv is None else argv
    config = load_config(argv[0] if argv else None)
    dataset = designed_map(config)[1]  # the tables calib sweep writes (its approach factor)
    hz = float(design_point(config).shuffle_hz)
    v = config.vehicle
    cases = [("nominal", {}), ("k x0.5", {"k": 0.5}), ("k x1.5", {"k": 1.5}), ("c x0.5", {"c": 0.5}), ("c x1.5", {"c": 1.5}),
             ("J_m x0.5", {"J_m": 0.5}), ("J_m x1.5", {"J_m": 1.5}), ("alpha x0.5", {"alpha": 0.5}), ("alpha x1.5", {"alpha": 1.5}),
             ("mass x0.5", {"mass": 0.5}), ("mass x1.5", {"mass": 1.5})]
    mass = np.array([v.mass_nominal * f.get("mass", 1.0) for _, f in cases])
    base = PlantParams.from_config(config, mass=mass, gear_ratio=v.gear_ratio)
    params = replace(base, **{key: getattr(base, key) * np.array([f.get(key, 1.0) for _, f in cases]) for key in ("k", "c", "J_m", "alpha")})
    plant = HybridPlant(params, config.controller.ts)
    ecu_mass = np.clip(mass, dataset.config.grid.mass_values()[0], dataset.config.grid.mass_values()[-1])
    print("| sensors | event | case | impact ratio | ttd lash - empc [s] | lash traversal [s] | empc jerk | lash jerk | empc peak | lash peak |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for sensors in ("ideal", "realistic"):
        spec = sensors_preset(sensors, config.sensors.seed)
        for part in reversal_scenarios(load_scenario("thesis")):
            ev = part.events[0].name
            runs = {c: simulate_metrics(part, SpecLoop(dataset.tables(c), c), plant, hz, sensors=spec, ecu_mass=ecu_mass)
                    for c in ("empc", "empc_lash")}
            for j, (name, _) in enumerate(cases):
                a, b = runs["empc"][j][ev], runs["empc_lash"][j][ev]
                r = "-" if not a["impact_speed_max"] else f"{(b['impact_speed_max'] or 0) / a['impact_speed_max']:.2f}"
                dt = "-" if a["shaft_time_to_demand"] is None or b["shaft_time_to_demand"] is None else f"{b['shaft_time_to_demand'] - a['shaft_time_to_demand']:+.3f}"
                tr = b.get("traversal_time")
                print(f"| {sensors} | {ev} | {name} | {r} | {dt} | {'-' if tr is None else f'{tr:.3f}'} | {a['jerk_rms']:.2f} | {b['jerk_rms']:.2f} | {a['peak_shaft_torque']:.0f} | {b['peak_shaft_torque']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
