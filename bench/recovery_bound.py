"""Recovery after ECU input-fault bursts: how long until the command is back on the clean run.

    python bench/recovery_bound.py [--cases N] [--seed S]

For each controller (ff, lqr, empc; the Python spec loop, which the double C
build equals bit for bit), N random cases in one batch, in closed loop with
the reference plant (thesis van, 1800 kg, gear 8.658, 5 m/s): a settled
request r0, a step to r1 at sample k_step, and a burst of 1..50 samples
starting at k0 in which one input (omega_m, omega_w, request, mass or gear)
takes a bad value (NaN, +-Inf, 0, -0, 1e-40, 1e30, -5). Half of the
requests are drawn near 0 N m, where the drivetrain floats in the backlash
gap and recovery is slowest. Printed: per controller and delay t after the
burst, the worst |command - clean command| from t on, and how many cases
exceed 1 N m. The recovery bound asserted by
tests/test_loop_properties.py (RECOVERY_TOL, RECOVERY_TIME) comes from it.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

BAD = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-40, 1e30, -5.0)
DELAYS = (1.0, 2.0, 2.5, 3.0, 4.0)


def worst_after(controller, n, rng, config, dataset, horizon=5.0):
    """Per delay of DELAYS after the burst: ``(delay s, worst command difference N m, cases above 1 N m,
    largest |final request| N m among those cases or None)``."""
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.ecu.spec_loop import SpecLoop

    ts = config.controller.ts

    def near_zero_or_wide():
        return np.where(rng.random(n) < 0.5, rng.uniform(-100.0, 200.0, n), rng.uniform(-20.0, 20.0, n))

    r0, r1 = near_zero_or_wide(), near_zero_or_wide()
    k_step, k0, length = rng.integers(0, 101, n), rng.integers(0, 101, n), rng.integers(1, 51, n)
    field, bad = rng.integers(0, 5, n), np.array(BAD)[rng.integers(0, len(BAD), n)]
    mass, gear = np.full(n, 1800.0), np.full(n, 8.658)
    params = PlantParams.from_config(config, mass=mass, gear_ratio=gear)
    steps = 101 + 50 + int(round(horizon / ts)) + 1

    def run(burst):
        loop, plant = SpecLoop(dataset.tables(controller), controller), HybridPlant(params, ts, 4)
        x = plant.settled_state(r0, np.full(n, 5.0) / params.r_w)
        state = loop.init(n, r0, mass, gear)
        cmd = np.empty((steps, n))
        for k in range(steps):
            cols = [x.omega_m, x.omega_w, np.where(k < k_step, r0, r1), mass, gear]
            if burst:
                on = (k >= k0) & (k < k0 + length)
                cols = [np.where(on & (field == f), bad, c) for f, c in enumerate(cols)]
            out, state = loop.step(state, *cols)
            cmd[k] = out.torque
            x = plant.step(x, out.torque)
        return cmd

    diff = np.abs(run(True) - run(False))
    end = k0 + length
    rows = []
    for t in DELAYS:
        start = end + int(round(t / ts))
        worst = np.array([diff[start[v]:, v].max() for v in range(n)])
        above = worst > 1.0
        rows.append((t, float(worst.max()), int(np.sum(above)), float(np.abs(r1[above]).max()) if above.any() else None))
    return rows


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=6000, help="random cases per controller (default 6000)")
    ap.add_argument("--seed", type=int, default=2)
    args = ap.parse_args(argv)
    config = load_config(None)
    dataset = map_dataset(sweep(config))
    rng = np.random.default_rng(args.seed)
    print(f"recovery after fault bursts, {args.cases} cases per controller, seed {args.seed}")
    print(f"{'controller':<10} " + " ".join(f"{f'after {t:g} s':>16}" for t in DELAYS))
    for controller in ("ff", "lqr", "empc"):
        rows = worst_after(controller, args.cases, rng, config, dataset)
        print(f"{controller:<10} " + " ".join(f"{f'{w:.3f} ({k})':>16}" for _, w, k, _ in rows))
        for t, _, k, r in rows:
            if k:
                print(f"{'':<10} after {t:g} s: the {k} cases above 1 N m end with |request| <= {r:.2f} N m")
    print("worst |command - clean| in N m from that delay on (cases above 1 N m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
