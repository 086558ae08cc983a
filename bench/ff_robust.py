"""A first robust optimal feedforward: one profile shared by the nominal plant and four box corners.

The nominal optimal profile of ``bench/ff_front.py`` opens the gap once more
than the rate limiter on some corners of the verification box. Here the
profile is solved for the nominal plant together with the four corners of
backlash (1 -/+ ``lash.size_tolerance``) x stiffness (1 -/+
``robust_stiffness_fraction``) at the light, less damped end of the box
(mass and damping at their lower bounds), each plant held to the shaft time
to demand the rate limiter reaches on it; the cost is the sum of their jerk
energies. Both profiles are then played on all 16 corners.

    python bench/ff_robust.py [SCENARIO EVENT CONTROLLER]     (default: thesis tip_out empc)
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.feedforward_ocp import Drivetrain
    from firmware_sim.evaluation.feedforward_front import (event_parts, on_box, optimal_point, part_point,
                                                           rate_limiter_front)
    from firmware_sim.evaluation.map_checks import designed_map
    from firmware_sim.vehicle.scenario import load_scenario

    argv = sys.argv[1:] if argv is None else argv
    scenario, event, controller = argv if argv else ("thesis", "tip_out", "empc")
    config = load_config(None)
    dataset = designed_map(config)[1]
    hz = float(design_point(config).shuffle_hz)
    part = next(p for p in event_parts(load_scenario(scenario)) if p.events[0].name == event)
    mass, gear = part_point(part, config)
    ref = rate_limiter_front(config, dataset, part, controller, hz, (1.0,))[0].metrics
    ver = config.verification
    rl_box = on_box(config, dataset, part, controller, hz, None)
    plants, times = [], []
    for scales, m in rl_box:
        if scales["mass_scale"] < 1 and scales["c_scale"] < 1:
            d = Drivetrain.from_config(config, mass * scales["mass_scale"], gear)
            if m["shaft_time_to_demand"] is None:
                raise SystemExit(f"the rate limiter never reaches the demand on the corner {scales}: no time to hold it to")
            plants.append(replace(d, alpha=d.alpha * scales["alpha_scale"], k=d.k * scales["k_scale"],
                                  c=d.c * scales["c_scale"]))
            times.append(m["shaft_time_to_demand"])
    print(f"{scenario} {event} {controller}: corners {len(plants)} (mass x{1 - ver.robust_mass_fraction:g}, "
          f"c x{1 - ver.robust_damping_fraction:g}), their rate limiter's times {[round(t, 4) for t in times]} s")
    print("| profile | solve [s] | status | nominal jerk RMS ratio | peak jerk ratio | shaft ttd opt / RL [s] "
          "| box: worst jerk RMS ratio | corners with an extra opening | worst ttd opt - RL [s] |")
    print("| " + " | ".join(["---"] * 9) + " |")
    t = time.perf_counter()
    nominal = optimal_point(config, dataset, part, controller, hz, ref["shaft_time_to_demand"])
    runs = [("nominal", nominal, time.perf_counter() - t)]
    t = time.perf_counter()
    robust = optimal_point(config, dataset, part, controller, hz, ref["shaft_time_to_demand"], plants=plants,
                           plant_times=times, guess=nominal.profile.d_ff, max_iter=1500)
    runs.append(("robust, 5 plants", robust, time.perf_counter() - t))
    for name, opt, seconds in runs:
        box = on_box(config, dataset, part, controller, hz, opt.profile.d_ff)
        pairs = [(a, b) for (_, a), (_, b) in zip(rl_box, box)]
        jr = max(b["jerk_rms"] / a["jerk_rms"] for a, b in pairs)
        more = sum(1 for a, b in pairs if b["gap_openings"] > a["gap_openings"])
        dt = max((b["shaft_time_to_demand"] if b["shaft_time_to_demand"] is not None else float("inf"))
                 - a["shaft_time_to_demand"] for a, b in pairs if a["shaft_time_to_demand"] is not None)
        m = opt.metrics
        t_opt = float("inf") if m["shaft_time_to_demand"] is None else m["shaft_time_to_demand"]
        print(f"| {name} | {seconds:.0f} | {opt.profile.status} | {m['jerk_rms'] / ref['jerk_rms']:.2f} | "
              f"{m['jerk_peak'] / ref['jerk_peak']:.2f} | {t_opt:.4f} / "
              f"{ref['shaft_time_to_demand']:.4f} | {jr:.2f} | {more} of {len(pairs)} | {dt:+.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
