"""Accuracy of ``calib identify`` over random true vehicles from the verification box.

Each vehicle's mass, stiffness and damping are drawn uniformly from the
default config's verification box, its backlash log-uniformly from
0.5 x - 2 x and its motor inertia within +/-10 % (:func:`firmware_sim.evaluation.identify_traces.box_vehicles`); the
``identify`` scenario (one tip-out and one tip-in through the gap, the
controller off) runs for all of them in one batch, once with ideal and once
with realistic sensors; each vehicle's trace is identified as
``calib identify`` does (the same functions), from the built-in default as
the base config. Printed per parameter and sensor setting: the error
distribution (median, 90th and 95th percentile and worst of |error|), the
share of vehicles within the issue's tolerance, and the share whose 95 %
interval covers the truth; and the fit's time per trace.

    python bench/identify_accuracy.py [--vehicles 100] [--seed 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: Tolerances of the issue: relative (or, for alpha, 0.005 rad absolute, whichever is looser).
TOLERANCE = {"k": 0.03, "c": 0.15, "alpha": 0.10, "J_w0": 0.05, "J_m": 0.05}
ALPHA_ABS = 0.005
SETTINGS = ("ideal", "realistic")


def _fit_one(args):
    from calib.config import load_config
    from calib.identify.events import find_windows
    from firmware_sim.identification.fit import fit_windows

    trace, = args
    cfg = load_config(None)
    t0 = time.perf_counter()
    windows, _ = find_windows(trace, 0, cfg.vehicle.gear_ratio)
    res = fit_windows(windows, cfg)
    dt = time.perf_counter() - t0
    return {p: (res.estimates[p].value, res.estimates[p].low, res.estimates[p].high) for p in TOLERANCE}, dt, \
        min(res.fit_share.values())


def within(p, est, truth):
    """Whether ``est`` meets the tolerance of parameter ``p``."""
    err = abs(est - truth)
    if p == "alpha":
        return err <= max(TOLERANCE[p] * truth, ALPHA_ABS)
    return err <= TOLERANCE[p] * truth


def measure(n: int, seed: int, jobs: int) -> dict:
    from calib.config import load_config
    from calib.sensor_config import sensors_preset
    from firmware_sim.evaluation.identify_traces import box_vehicles, synthetic_traces

    cfg = load_config(None)
    truth = box_vehicles(cfg, n, seed=seed)
    truths = {"k": truth.k, "c": truth.c, "alpha": truth.alpha, "J_w0": truth.J_w, "J_m": truth.J_m}
    out = {"vehicles": n, "seed": seed, "settings": {}}
    for setting in SETTINGS:
        traces = synthetic_traces(cfg, truth, sensors=sensors_preset(setting))
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            fits = list(pool.map(_fit_one, [(tr,) for tr in traces]))
        rows = {}
        for p, tol in TOLERANCE.items():
            est = np.array([f[0][p][0] for f in fits])
            lo = np.array([f[0][p][1] for f in fits])
            hi = np.array([f[0][p][2] for f in fits])
            t = truths[p]
            rel = np.abs(est / t - 1.0)
            rows[p] = {
                "median_pct": 100 * float(np.median(rel)), "p90_pct": 100 * float(np.percentile(rel, 90)),
                "p95_pct": 100 * float(np.percentile(rel, 95)), "max_pct": 100 * float(rel.max()),
                "within_pct": 100 * float(np.mean([within(p, e, tt) for e, tt in zip(est, t)])),
                "tolerance_pct": 100 * tol,
                "coverage_pct": 100 * float(np.mean((lo <= t) & (t <= hi))),
            }
        times = np.array([f[1] for f in fits])
        out["settings"][setting] = {"parameters": rows, "fit_time_median_s": float(np.median(times)),
                                    "fit_time_max_s": float(times.max()),
                                    "worst_fit_share": float(min(f[2] for f in fits))}
    return out


def table(res: dict) -> str:
    lines = ["| sensors | parameter | median err | 90 % | 95 % | worst | within tolerance | 95 % interval covers truth |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for setting, s in res["settings"].items():
        for p, r in s["parameters"].items():
            tol = f"{r['tolerance_pct']:g} %" + (" or 0.005 rad" if p == "alpha" else "")
            lines.append(f"| {setting} | {p} | {r['median_pct']:.3f} % | {r['p90_pct']:.3f} % | {r['p95_pct']:.3f} % | "
                         f"{r['max_pct']:.3f} % | {r['within_pct']:.0f} % (tolerance {tol}) | {r['coverage_pct']:.0f} % |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    res = measure(args.vehicles, args.seed, args.jobs)
    print(f"{args.vehicles} vehicles from the verification box (seed {args.seed}), backlash 0.5 x - 2 x, "
          "scenario identify (one tip-out, one tip-in), controller off")
    print(table(res))
    for setting, s in res["settings"].items():
        print(f"{setting}: fit time per trace median {s['fit_time_median_s']:.2f} s, worst {s['fit_time_max_s']:.2f} s; "
              f"worst fit share {s['worst_fit_share']:.4f}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
