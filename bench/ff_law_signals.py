"""The optimal feedforward's compact law on request signals that are not steps.

The law chooses its class whenever the request changes; a request that
changes every sample is then a run of small steps, all in class 0, whose
taps are the most aggressive. Two measurements on the built-in van, the law
fitted at the nominal grid point (as ``calib simulate --feedforward``):

* **taps**: each class's slope factor, sum of |taps| and 2-norm;
* **noise**: a request of 100 N m plus white noise of 1 N m RMS (seeded),
  the loop alone (``ff``): the RMS of ``d_ff`` about its mean and of its
  sample-to-sample change, law against rate limiter;
* **ramps**: ``lash_slow_ramp`` (0.5 s ramps through the gap) in closed loop
  with ``ff``, ``empc`` and ``empc_lash``: shaft time to demand, jerk RMS
  and peak, and the ECU samples whose ``d_ff`` moves against the ramp.

    python bench/ff_law_signals.py
"""

from __future__ import annotations

import sys

import numpy as np

MASS, GEAR = 1800.0, 8.658


def _noise(config, dataset, law_loop, spec_loop):
    rng = np.random.default_rng(1)
    request = 100.0 + rng.standard_normal(2000)
    speed = 20.0 / config.vehicle.wheel_radius
    out = {}
    for name, loop in (("rate limiter", spec_loop), ("law", law_loop)):
        state = loop.init(1, 100.0, MASS, GEAR)
        d_ff = []
        for r in request:
            o, state = loop.step(state, [GEAR * speed], [speed], [r], [MASS], [GEAR])
            d_ff.append(o.d_ff[0])
        d_ff = np.array(d_ff[200:])
        out[name] = (float(np.std(d_ff)), float(np.sqrt(np.mean(np.diff(d_ff) ** 2))))
    return out


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop.runs import run_loops
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.feedforward_front import fitted_law_loop
    from firmware_sim.vehicle.scenario import load_scenario

    config = load_config(None)
    dataset = map_dataset(sweep(config))
    law = fitted_law_loop(config, dataset, "ff", MASS, GEAR)
    for k, (slope, taps) in enumerate((c.slope, c.taps) for c in law.point_laws()[0]):
        print(f"class {k}: slope factor {slope:g}, sum of |taps| {np.abs(taps).sum():.2f}, "
              f"2-norm (RMS gain on white noise) {np.sqrt(np.sum(taps ** 2)):.2f}")
    noise = _noise(config, dataset, law, SpecLoop(dataset.tables("ff"), "ff"))
    print("request 100 N m + 1 N m RMS white noise, ff, the loop alone:")
    for name, (rms, step) in noise.items():
        print(f"  {name:>12}: d_ff RMS {rms:.3f} N m, sample-to-sample change RMS {step:.3f} N m")
    scenario = load_scenario("lash_slow_ramp")
    print("\n| controller | event | shaft time to demand [s] | jerk RMS [m/s^3] | peak jerk [m/s^3] | "
          "samples against the ramp |")
    print("| --- | --- | --- | --- | --- | --- |")
    for ctl in ("ff", "empc", "empc_lash"):
        loops = {"rl": SpecLoop(dataset.tables(ctl), ctl),
                 "law": fitted_law_loop(config, dataset, ctl, scenario.mass or MASS, scenario.gear_ratio or GEAR)}
        results, metrics = run_loops(dataset, scenario, loops)
        prev = scenario.initial_request
        for ev in scenario.events:
            direction = np.sign(ev.request - prev)
            cells = []
            for name in ("rl", "law"):
                res = results[name]
                sub = res.plant.substeps
                t = res.t[::sub]
                d_ff = res.signals["d_ff"][::sub, 0]
                win = (t >= ev.time) & (t < ev.time + (ev.ramp or 0.0) + 0.3)
                against = int(np.sum(direction * np.diff(d_ff[win]) < -1e-9))
                cells.append((metrics[name][ev.name], against))
            (a, na), (b, nb) = cells
            f = lambda x: "-" if x is None else f"{x:.4g}"  # noqa: E731
            print(f"| {ctl} | {ev.name} | {f(a['shaft_time_to_demand'])} / {f(b['shaft_time_to_demand'])} | "
                  f"{f(a['jerk_rms'])} / {f(b['jerk_rms'])} | {f(a['jerk_peak'])} / {f(b['jerk_peak'])} | "
                  f"{na} / {nb} |", flush=True)
            prev = ev.request
    return 0


if __name__ == "__main__":
    sys.exit(main())
