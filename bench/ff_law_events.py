"""The compact feedforward law on the events of the thesis and the lash goal scenarios (docs/optimal_feedforward.md).

For every event (as ``bench/ff_front.py`` takes them: settled before it,
over its metric window) and each controller (``ff``, ``empc``): the rate
limiter's front (``K_ff`` x 0.25 ... 4) and the law of
:mod:`calib.feedforward_law` fitted at the event's grid point, run on the
request signal itself by ``LawLoop`` (the class chosen whenever the
request changes) on the exact hybrid plant. Per row: the law's jerk RMS
and peak jerk as multiples of the rate limiter's at ``K_ff``, its shaft
time to demand minus the rate limiter's, its gap openings and peak shaft
torque against the rate limiter's, and whether it is below the front (no
rate-limiter point that is no slower has less jerk).

    python bench/ff_law_events.py [--config CONFIG] [--scenario NAME ...] [--step-response LO,HI|none]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

SCENARIOS = ("thesis", "lash_light_low", "lash_light_high", "lash_heavy_low", "lash_heavy_high", "lash_slow_ramp",
             "lash_creep", "lash_reversals", "lash_regen_drive")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="vehicle config (default: the built-in van)")
    ap.add_argument("--step-response", default=None, metavar="LO,HI",
                    help="bounds of the filter's step response (default: calib.feedforward_law.STEP_RESPONSE)")
    ap.add_argument("--scenario", action="append", default=None, help="only this scenario (repeatable)")
    args = ap.parse_args(argv)

    from calib.config import load_config
    from calib.design import design_point
    from firmware_sim.evaluation.feedforward_front import event_parts, law_point, rate_limiter_front
    from firmware_sim.evaluation.map_checks import designed_map
    from firmware_sim.vehicle.scenario import load_scenario

    sr = None if args.step_response is None else (
        (-np.inf, np.inf) if args.step_response == "none" else tuple(float(x) for x in args.step_response.split(",")))
    config = load_config(args.config)
    dataset = designed_map(config)[1]
    hz = float(design_point(config).shuffle_hz)
    ts = config.controller.ts
    print("| scenario | event | controller | jerk RMS | peak jerk | shaft time to demand | gap openings | "
          "peak shaft torque | below the front |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    below = total = 0
    for name in args.scenario or SCENARIOS:
        for part in event_parts(load_scenario(name)):
            for ctrl in ("ff", "empc"):
                front = rate_limiter_front(config, dataset, part, ctrl, hz)
                ref = next(p for p in front if p.factor == 1.0).metrics
                law = law_point(config, dataset, part, ctrl, hz, sr).metrics
                t_r, t_l = ref["shaft_time_to_demand"], law["shaft_time_to_demand"]
                if t_l is None:
                    dt, ok = "never", False
                else:
                    dt = f"{t_l - t_r:+.4f} s" if t_r is not None else f"{t_l:.4f} s (rate limiter never)"
                    faster = [p for p in front if p.metrics["shaft_time_to_demand"] is not None
                              and p.metrics["shaft_time_to_demand"] <= t_l + ts / 4 + 1e-9]
                    ok = all(p.metrics["jerk_rms"] >= law["jerk_rms"] for p in faster)
                below += int(ok)
                total += 1
                print(f"| {name} | {part.events[0].name} | {ctrl} | {law['jerk_rms'] / ref['jerk_rms']:.2f} x | "
                      f"{law['jerk_peak'] / ref['jerk_peak']:.2f} x | {dt} | {law['gap_openings']} ({ref['gap_openings']}) | "
                      f"{law['peak_shaft_torque']:.0f} ({ref['peak_shaft_torque']:.0f}) N m | {'yes' if ok else 'no'} |",
                      flush=True)
    print(f"\nbelow the rate limiter's front on {below} of {total} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
