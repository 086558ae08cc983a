"""The compact feedforward law fitted at every grid point, judged on held-out steps (docs/optimal_feedforward.md).

At every grid point (mass x gear) of the config and for each controller
(``ff``: the feedforward alone, ``empc``: FF + eMPC), the law of
:mod:`calib.feedforward_law` (per request class: a rate limiter of its own
slope and a 12-tap FIR filter of its output) is fitted on the training
steps of each class by its quadratic programme on the linear contact
model. Every held-out step (the other half of the steps of the class) is
then played on the exact hybrid plant in the spec loop, with the law and
with the rate limiter. Printed per controller and class, over all grid
points:

* the law's jerk RMS on the held-out steps as a multiple of the rate
  limiter's (min / median / max), and the per-step optimum's on the model;
* the "fit error": the law's held-out jerk RMS over the optimum's (max);
* held-out steps that reach the demanded shaft torque more than one
  sub-step later than the rate limiter;
* the largest difference between the model's and the exact plant's ratio;

then, at the grid's four corners and the nominal point, the same held-out
steps on the 16 corners of the verification box (the law fitted on the
nominal plant): the worst jerk RMS ratio to the rate limiter on the same
corner, the corner-steps later than the rate limiter there, and those with
more gap openings.

    python bench/ff_law_grid.py [--config CONFIG] [--no-box] [--step-response LO,HI|none] [--tap-bound B]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="vehicle config (default: the built-in van)")
    ap.add_argument("--no-box", action="store_true", help="skip the verification box")
    ap.add_argument("--step-response", default=None, metavar="LO,HI",
                    help="bounds of the filter's step response (default: calib.feedforward_law.STEP_RESPONSE; "
                         "'none' for no bound)")
    ap.add_argument("--tap-bound", type=float, default=None, metavar="B",
                    help="bound every tap's magnitude (fit_law's tap_bound, the noise gain; default: none); "
                         "grid points where no slope factor is then feasible are counted and left out")
    args = ap.parse_args(argv)

    from calib.config import load_config
    from calib.design import design_point
    from calib.feedforward_law import (CLASS_BOUNDS, START_SPEED, ContactModel, class_steps, fit_law, law_profile,
                                       model_jerk, shuffle_period, step_case)
    from calib.feedforward_ocp import Drivetrain
    from firmware_sim.closed_loop.simulate import simulate
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import (LEAD, ProfileLoop, _point, ecu_law, on_box, plant_for)
    from firmware_sim.evaluation.map_checks import designed_map
    from firmware_sim.vehicle.plant import HybridPlant
    from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent

    if args.step_response is None:
        from calib.feedforward_law import STEP_RESPONSE as step_response
    elif args.step_response == "none":
        step_response = (-np.inf, np.inf)
    else:
        step_response = tuple(float(x) for x in args.step_response.split(","))
    config = load_config(args.config)
    dataset = designed_map(config)[1]
    tables = dataset.tables("empc")
    sc, ts = tables.scalars, config.controller.ts
    hz = float(design_point(config).shuffle_hz)
    limits = (config.motor.torque_min, config.motor.torque_max)
    k0 = int(round(LEAD / ts))
    masses, gears = [float(m) for m in tables.mass_axis], [float(g) for g in tables.gear_axis]
    box_points = {(masses[0], gears[0]), (masses[0], gears[-1]), (masses[-1], gears[0]), (masses[-1], gears[-1]),
                  (config.vehicle.mass_nominal, config.vehicle.gear_ratio)}
    n_classes = len(CLASS_BOUNDS) + 1

    def part(d0, d1, mass, gear):
        return Scenario(name="step", duration=LEAD + 3.0, initial_speed=START_SPEED, initial_request=float(d0),
                        mass=mass, gear_ratio=gear,
                        events=[ScenarioEvent(name="step", time=LEAD, request=float(d1), ramp=0.0)])

    print(f"{len(masses)} x {len(gears)} grid points; classes by the rate limiter's ramp in shuffle periods, "
          f"bounds {CLASS_BOUNDS}; steps at {START_SPEED:g} m/s; the filter's step response within {step_response}")
    rows, box_rows = [], []
    for ctrl in ("ff", "empc"):
        stats = [dict(law=[], opt=[], err=[], late=0, model=0.0, slopes=set(), n_train=0, n_held=0)
                 for _ in range(n_classes)]
        box = [dict(worst=0.0, late=0, opened=0, n=0) for _ in range(n_classes)]
        fit_s, norms, infeasible = [], [], 0
        for mass in masses:
            for gear in gears:
                p = Drivetrain.from_config(config, mass, gear)
                model = ContactModel(p, ts, START_SPEED / p.r_w, None if ctrl == "ff" else ecu_law(tables, mass, gear))
                t0 = time.perf_counter()
                try:
                    laws = fit_law(model, sc.K_ff, sc.d_min, limits, step_response=step_response,
                                   tap_bound=args.tap_bound)
                except ValueError:
                    infeasible += 1
                    continue
                fit_s.append(time.perf_counter() - t0)
                norms += [float(np.sqrt(np.sum(np.asarray(law.taps) ** 2))) for law in laws]
                plant = HybridPlant(plant_for(config, mass, gear), ts)
                splits = class_steps(limits[1], sc.K_ff, sc.d_min, shuffle_period(p))
                for k, (law, (train, held)) in enumerate(zip(laws, splits)):
                    st = stats[k]
                    st["slopes"].add(law.slope)
                    st["n_train"] += len(train)
                    st["n_held"] += len(held)
                    for (d0, d1), opt in zip(held, law.optimum):
                        sc_part = part(d0, d1, mass, gear)
                        prof = law_profile(law, d0, d1, sc.K_ff, sc.d_min, ts, int(round(3.0 / ts)))
                        ref = _point(simulate(sc_part, SpecLoop(tables, ctrl), plant), sc_part, hz)
                        m = _point(simulate(sc_part, ProfileLoop(tables, ctrl, k0, prof), plant), sc_part, hz)
                        r = m["jerk_rms"] / ref["jerk_rms"]
                        st["law"].append(r)
                        st["opt"].append(opt)
                        st["err"].append(r / opt)
                        t_law = m["shaft_time_to_demand"]
                        st["late"] += int(t_law is None or t_law > ref["shaft_time_to_demand"] + ts / 4 + 1e-9)
                        c = step_case(model, d0, d1, sc.K_ff, sc.d_min)
                        st["model"] = max(st["model"], abs(np.sqrt(model_jerk(model, c, prof)) - r))
                        if args.no_box or (mass, gear) not in box_points:
                            continue
                        for (_, rl_m), (_, law_m) in zip(on_box(config, dataset, sc_part, ctrl, hz, None),
                                                         on_box(config, dataset, sc_part, ctrl, hz, prof)):
                            b = box[k]
                            b["n"] += 1
                            b["worst"] = max(b["worst"], law_m["jerk_rms"] / rl_m["jerk_rms"])
                            t_b, t_r = law_m["shaft_time_to_demand"], rl_m["shaft_time_to_demand"]
                            b["late"] += int(t_b is None or (t_r is not None and t_b > t_r + ts / 4 + 1e-9))
                            b["opened"] += int(law_m["gap_openings"] > rl_m["gap_openings"])
        for k, st in enumerate(stats):
            law, opt = st["law"], st["opt"]
            rows.append(f"| {ctrl} | {k} | {st['n_train']} / {st['n_held']} | "
                        f"{', '.join(f'{s:g}' for s in sorted(st['slopes']))} | "
                        f"{min(law):.2f} / {np.median(law):.2f} / {max(law):.2f} | "
                        f"{np.nanmin(opt):.2f} / {np.nanmedian(opt):.2f} / {np.nanmax(opt):.2f} | "
                        f"{np.nanmax(st['err']):.2f} | {st['late']} of {len(law)} | {st['model']:.3f} |")
            b = box[k]
            if b["n"]:
                box_rows.append(f"| {ctrl} | {k} | {b['worst']:.2f} | {b['late']} of {b['n']} | {b['opened']} of {b['n']} |")
        print(f"  {ctrl}: fit {np.median(fit_s):.2f} s per grid point (median, with the held-out optima); taps' "
              f"2-norm (RMS gain on white noise) median {np.median(norms):.2f}, max {max(norms):.2f}; no feasible "
              f"law at {infeasible} of {len(masses) * len(gears)} grid points", flush=True)
    print("| controller | class | training / held-out steps (all points) | slope factors | law held-out jerk RMS "
          "(min / median / max) | per-step optimum (model) | law / optimum (max) | later than the rate limiter | "
          "model error (max) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))
    if box_rows:
        print()
        print("| controller | class | worst jerk RMS ratio on a box corner | later than the rate limiter there | "
              "more gap openings |")
        print("| --- | --- | --- | --- | --- |")
        print("\n".join(box_rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
