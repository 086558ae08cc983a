"""The compact feedforward law fitted at every grid point, judged on held-out steps (docs/optimal_feedforward.md).

At every grid point (mass x gear) of the config and for each controller
(``ff``: the feedforward alone, ``empc``: FF + eMPC), the law of
:mod:`calib.feedforward_law` (the rate limiter and a 12-tap FIR filter of
its output) is fitted on the training steps by its quadratic programme on
the linear contact model. Every held-out step (sizes and start torques
not in the training set) is then played on the exact hybrid plant in the
spec loop, with the law, with the per-step optimum of the same model, and
with the rate limiter. Printed per controller, over all grid points:

* the law's jerk RMS on the held-out steps as a multiple of the rate
  limiter's (min / median / max), and the per-step optimum's;
* the law's held-out "fit error": its jerk RMS over the optimum's;
* how many held-out steps reach the demanded shaft torque later than the
  rate limiter (more than one sub-step);
* the largest difference between the model's and the exact plant's ratio
  (what the linear model gets wrong);
* the fit time per grid point.

    python bench/ff_law_grid.py [--config CONFIG]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="vehicle config (default: the built-in van)")
    args = ap.parse_args(argv)

    from calib.config import load_config
    from calib.design import design_point
    from calib.feedforward_law import (HELD_OUT_STEPS, START_SPEED, TRAIN_STEPS, ContactModel, fir, fit_taps,
                                       model_jerk, step_case, step_optimum)
    from calib.feedforward_ocp import Drivetrain
    from firmware_sim.closed_loop.simulate import simulate
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import LEAD, ProfileLoop, _point, ecu_law, plant_for
    from firmware_sim.evaluation.map_checks import designed_map
    from firmware_sim.vehicle.plant import HybridPlant
    from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent

    config = load_config(args.config)
    dataset = designed_map(config)[1]
    tables = dataset.tables("empc")
    sc, ts = tables.scalars, config.controller.ts
    hz = float(design_point(config).shuffle_hz)
    limits = (config.motor.torque_min, config.motor.torque_max)
    tmax = config.motor.torque_max
    k0 = int(round(LEAD / ts))
    print(f"{len(tables.mass_axis)} x {len(tables.gear_axis)} grid points, {len(TRAIN_STEPS)} training and "
          f"{len(HELD_OUT_STEPS)} held-out steps at {START_SPEED:g} m/s")
    print("| controller | law held-out jerk RMS (min / median / max) | optimum held-out | law / optimum (max) | "
          "later than the rate limiter | model error (max) | fit s per point |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for ctrl in ("ff", "empc"):
        law_r, opt_r, fit_err, late, model_err, fit_s = [], [], [], 0, 0.0, []
        for mass in tables.mass_axis:
            for gear in tables.gear_axis:
                mass, gear = float(mass), float(gear)
                p = Drivetrain.from_config(config, mass, gear)
                model = ContactModel(p, ts, START_SPEED / p.r_w, None if ctrl == "ff" else ecu_law(tables, mass, gear))
                t0 = time.perf_counter()
                cases = [step_case(model, a * tmax, b * tmax, sc.K_ff, sc.d_min) for a, b in TRAIN_STEPS]
                taps, ok = fit_taps(model, cases, limits)
                fit_s.append(time.perf_counter() - t0)
                if not ok:
                    raise SystemExit(f"the fit failed at {mass:g} kg, gear {gear:g} ({ctrl})")
                plant = HybridPlant(plant_for(config, mass, gear), ts)
                for a, b in HELD_OUT_STEPS:
                    c = step_case(model, a * tmax, b * tmax, sc.K_ff, sc.d_min)
                    part = Scenario(name="step", duration=LEAD + 3.0, initial_speed=START_SPEED,
                                    initial_request=c.d0, mass=mass, gear_ratio=gear,
                                    events=[ScenarioEvent(name="step", time=LEAD, request=c.d1, ramp=0.0)])
                    ref = _point(simulate(part, SpecLoop(tables, ctrl), plant), part, hz)
                    law = c.d0 + fir(taps, c.rl - c.d0, 0.0)
                    opt, ok2 = step_optimum(model, c, limits)
                    m_law = _point(simulate(part, ProfileLoop(tables, ctrl, k0, law), plant), part, hz)
                    m_opt = _point(simulate(part, ProfileLoop(tables, ctrl, k0, opt), plant), part, hz)
                    law_r.append(m_law["jerk_rms"] / ref["jerk_rms"])
                    opt_r.append(m_opt["jerk_rms"] / ref["jerk_rms"])
                    fit_err.append(law_r[-1] / opt_r[-1])
                    t_ref = ref["shaft_time_to_demand"]
                    t_law = m_law["shaft_time_to_demand"]
                    late += int(t_law is None or t_law > t_ref + ts / 4 + 1e-9)
                    model_err = max(model_err, abs(np.sqrt(model_jerk(model, c, law)) - law_r[-1]))
        q = np.percentile
        print(f"| {ctrl} | {min(law_r):.2f} / {q(law_r, 50):.2f} / {max(law_r):.2f} | "
              f"{min(opt_r):.2f} / {q(opt_r, 50):.2f} / {max(opt_r):.2f} | {max(fit_err):.2f} | "
              f"{late} of {len(law_r)} | {model_err:.3f} | {np.median(fit_s):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
