"""empc_lash against FF + eMPC when the true backlash differs from the map's.

The thesis tip-out and 200 N m tip-in (each from a settled start 0.5 s
before it, as the robust check of ``calib verify`` runs them) at the nominal
point, on plants whose backlash is a factor of the map's, with ideal and
with realistic sensors: the ratio of ``empc_lash``'s hardest gap closing
(``impact_speed_max``) to FF + eMPC's. The plausible band of the built-in
config is 0.5 x - 2 x (``lash.plausible``); 0.3 x and 3 x lie outside it.

    python bench/lash_backlash.py
"""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np

FACTORS = (0.3, 0.5, 0.6, 0.7, 0.75, 0.8, 1.0, 1.25, 1.5, 2.0, 3.0)


def main() -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.sensor_config import sensors_preset
    from calib.sweep import map_dataset, sweep
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.vehicle.scenario import load_scenario
    from firmware_sim.evaluation.sim_checks import reversal_scenarios
    from firmware_sim.closed_loop.simulate import simulate_metrics
    from firmware_sim.ecu.spec_loop import SpecLoop

    config = load_config(None)
    dataset = map_dataset(sweep(config))
    hz = float(design_point(config).shuffle_hz)
    factors = np.array(FACTORS)
    params = PlantParams.from_config(config, mass=np.full(factors.size, config.vehicle.mass_nominal),
                                     gear_ratio=config.vehicle.gear_ratio)
    plant = HybridPlant(replace(params, alpha=params.alpha * factors), config.controller.ts)
    print("| sensors | event | " + " | ".join(f"{f:g} x" for f in FACTORS) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in FACTORS) + " |")
    for sensors in ("ideal", "realistic"):
        spec = sensors_preset(sensors, config.sensors.seed)
        for part in reversal_scenarios(load_scenario("thesis")):
            ev = part.events[0].name
            runs = {c: simulate_metrics(part, SpecLoop(dataset.tables(c), c), plant, hz, sensors=spec)
                    for c in ("empc", "empc_lash")}
            cells = []
            for v in range(factors.size):
                a, b = (runs[c][v][ev]["impact_speed_max"] for c in ("empc", "empc_lash"))
                cells.append("-" if not a else f"{(b or 0.0) / a:.2f}")
            print(f"| {sensors} | {ev} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
