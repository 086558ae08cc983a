"""What bounding the compact law's noise gain costs its jerk gain.

The fit bounds the taps' step response but not their magnitude, and every
class's taps amplify a request that changes every sample about 3 x RMS
(``bench/ff_law_signals.py``). This bench refits the law at the nominal
grid point with every tap bounded, ``|w_i| <= b`` (``fit_law(...,
tap_bound=b)``; the 2-norm, the RMS gain on white noise, is then at most
``b sqrt(12)``), and reports per bound, with ``ff`` and with ``empc``:

* the largest 2-norm over the classes;
* the held-out steps' jerk RMS over the rate limiter's on the contact model
  (median and largest over the three classes' held-out steps);
* on the exact plant: the thesis tip-in to 80 N m (jerk RMS ratio, shaft
  time to demand against the rate limiter's), and a request of 100 N m with
  1 N m RMS of white noise (``d_ff``'s RMS gain).

    python bench/ff_law_noise.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: Tap bounds tried (None: the fit as it is).
BOUNDS = (None, 1.5, 1.0, 0.7, 0.5, 0.45, 0.4, 0.36, 0.35, 0.3)
MASS, GEAR = 1800.0, 8.658


def main(argv=None) -> int:
    from ff_law_signals import _noise

    from calib.config import load_config
    from calib.design import design_point
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop.metrics import event_metrics
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.law_loop import LawLoop
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import point_laws
    from firmware_sim.vehicle.scenario import load_scenario

    config = load_config(None)
    dataset = map_dataset(sweep(config))
    hz = float(design_point(config).shuffle_hz)
    scenario = load_scenario("tip_in_80")
    print("| controller | tap bound | largest 2-norm | held-out jerk RMS / rate limiter (median, max; model) | "
          "tip_in_80 jerk RMS / rate limiter | tip_in_80 shaft time to demand - rate limiter's [s] | "
          "noise RMS gain (rate limiter 1.02) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for ctl in ("ff", "empc"):
        tables = dataset.tables(ctl)
        plain = simulate(scenario, SpecLoop(tables, ctl), scenario_plant(config, scenario))
        ref = event_metrics(plain, scenario, hz)["tip_in_80"]
        for bound in BOUNDS:
            try:
                laws, period = point_laws(config, dataset, ctl, MASS, GEAR, tap_bound=bound)
            except ValueError as exc:
                print(f"| {ctl} | {bound} | infeasible: {exc} | | | | |", flush=True)
                continue
            loop = LawLoop(tables, ctl, laws, period)
            run = simulate(scenario, loop, scenario_plant(config, scenario))
            m = event_metrics(run, scenario, hz)["tip_in_80"]
            held = np.concatenate([law.held_out for law in laws])
            norm = max(float(np.sqrt(np.sum(np.asarray(law.taps) ** 2))) for law in laws)
            rms = _noise(config, dataset, LawLoop(tables, ctl, laws, period), SpecLoop(tables, ctl))
            gain = rms["law"][0] / rms["rate limiter"][0]
            print(f"| {ctl} | {'none' if bound is None else bound} | {norm:.2f} | {np.median(held):.3f}, "
                  f"{held.max():.3f} | {m['jerk_rms'] / ref['jerk_rms']:.3f} | "
                  f"{m['shaft_time_to_demand'] - ref['shaft_time_to_demand']:+.4f} | {gain:.2f} x |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
