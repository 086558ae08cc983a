"""The optimal feedforward's compact law on vehicles the map was not designed for.

The law is fitted at the nominal grid point (1800 kg, gear 8.658: what
``calib simulate --feedforward optimal`` runs there) and played, like the
rate limiter, on plants whose stiffness, damping, mass or backlash differ
from the map's by the factors below (the ECU told the nominal mass), for
every event of the thesis scenario started settled, with ``ff`` and with
``empc``. Each row is the law's figure over the rate limiter's on the same
plant.

    python bench/ff_law_offnominal.py
"""

from __future__ import annotations

import sys

import numpy as np

#: (label, plant_for keyword arguments).
CASES = (("nominal", {}), ("k x 0.5", {"k_scale": 0.5}), ("k x 1.5", {"k_scale": 1.5}),
         ("c x 0.5", {"c_scale": 0.5}), ("c x 1.5", {"c_scale": 1.5}), ("mass x 0.7", {"mass_scale": 0.7}),
         ("mass x 1.5", {"mass_scale": 1.5}), ("backlash x 0.5", {"alpha_scale": 0.5}),
         ("backlash x 2", {"alpha_scale": 2.0}))
MASS, GEAR = 1800.0, 8.658


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop.metrics import event_metrics
    from firmware_sim.closed_loop.simulate import simulate
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import event_parts, fitted_law_loop, plant_for
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.vehicle.scenario import load_scenario

    config = load_config(None)
    dataset = map_dataset(sweep(config))
    hz = float(design_point(config).shuffle_hz)
    plants = [plant_for(config, MASS, GEAR, **kw) for _, kw in CASES]
    params = PlantParams(**{f: np.concatenate([getattr(p, f) for p in plants]) for f in PlantParams.__dataclass_fields__})
    n = len(CASES)
    print("| controller | event | plant | jerk RMS | peak jerk | shaft time to demand [s] | gap openings | "
          "peak shaft torque |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for ctl in ("ff", "empc"):
        law = fitted_law_loop(config, dataset, ctl, MASS, GEAR)
        for part in event_parts(load_scenario("thesis")):
            ev = part.events[0].name
            runs = {}
            for name, loop in (("rl", SpecLoop(dataset.tables(ctl), ctl)), ("law", law)):
                res = simulate(part, loop, HybridPlant(params, config.controller.ts), ecu_mass=np.full(n, MASS),
                               ecu_gear=np.full(n, GEAR))
                runs[name] = [event_metrics(res, part, hz, v)[ev] for v in range(n)]
            for v, (label, _) in enumerate(CASES):
                a, b = runs["rl"][v], runs["law"][v]
                late = (b["shaft_time_to_demand"] - a["shaft_time_to_demand"]
                        if None not in (a["shaft_time_to_demand"], b["shaft_time_to_demand"]) else float("nan"))
                print(f"| {ctl} | {ev} | {label} | {b['jerk_rms'] / a['jerk_rms']:.3f} x | "
                      f"{b['jerk_peak'] / a['jerk_peak']:.3f} x | {late:+.4f} | {a['gap_openings']} -> "
                      f"{b['gap_openings']} | {abs(b['peak_shaft_torque']) / abs(a['peak_shaft_torque']):.3f} x |",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
