"""Speed measurements, printed as a table of ratios measured in one run.

    python -m bench.run [--quick] [--json FILE] [--only NAME ...]

Not run in CI except as a smoke test (``--quick``, tiny sizes). Every row
gives our figure, the comparison figure measured in the same run, and the
ratio between them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from calib.config import load_config, parse_config


def _best_of(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_sweep(quick: bool) -> list[dict]:
    """Vectorised sweep vs a per-point loop of single-point designs."""
    from calib.design import design_point
    from calib.sweep import sweep

    n = 8 if quick else 100
    data = load_config().model_dump()
    data["grid"] = {"mass": {"start": 1650.0, "stop": 3150.0, "count": n},
                    "gear_ratio": {"start": 6.5, "stop": 12.0, "count": n}}
    cfg = parse_config(data)
    t_vec = _best_of(lambda: sweep(cfg), 1 if quick else 3)
    masses, gears = cfg.grid.mass_values(), cfg.grid.gear_values()

    def loop():
        for m in masses:
            for i in gears:
                design_point(cfg, m, i)

    t_loop = _best_of(loop, 1)
    return [{
        "name": "sweep",
        "what": f"{n}x{n} grid (Np 30, Nc 10, observer, LQR, verification)",
        "ours": t_vec, "ours_label": "vectorised sweep, s",
        "reference": t_loop, "reference_label": "per-point design loop (no midpoint check), s",
        "ratio": t_loop / t_vec,
    }]


def bench_plant(quick: bool) -> list[dict]:
    """Closed-loop thesis scenario: exact-step plant vs solve_ivp; a batch of vehicles."""
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop import simulate
    from firmware_sim.ecu_ref import MapTables
    from firmware_sim.ivp_reference import IvpPlant
    from firmware_sim.plant import PlantParams
    from firmware_sim.scenario import load_scenario

    cfg = load_config()
    tables = MapTables.from_dataset(map_dataset(sweep(cfg)))
    sc = load_scenario("tip_in_80" if quick else "thesis")
    t_ours = _best_of(lambda: simulate(cfg, sc, "empc", tables), 1 if quick else 3)
    t_ivp = _best_of(lambda: simulate(cfg, sc, "empc", tables, plant_factory=IvpPlant), 1)
    n = 20 if quick else 1000
    rng = np.random.default_rng(0)
    params = PlantParams.from_config(cfg, mass=rng.uniform(1650.0, 3150.0, n),
                                     k=cfg.vehicle.k * rng.uniform(0.8, 1.2, n),
                                     c=cfg.vehicle.c * rng.uniform(0.8, 1.2, n))
    t_batch = _best_of(lambda: simulate(cfg, sc, "empc", tables, params=params), 1)
    return [
        {"name": "plant", "what": f"{sc.name} scenario ({sc.duration:g} s), FF+eMPC, Python loop, one vehicle",
         "ours": t_ours, "ours_label": "exact-step hybrid plant, s",
         "reference": t_ivp, "reference_label": "solve_ivp DOP853 rtol 1e-10 with events, s",
         "ratio": t_ivp / t_ours},
        {"name": "batch", "what": f"{sc.name} scenario, {n} vehicles (mass, k, c spread) in one batch",
         "ours": t_batch, "ours_label": f"batch of {n}, s",
         "reference": t_ours * n, "reference_label": f"{n} x one-vehicle run, s",
         "ratio": t_ours * n / t_batch},
    ]


BENCHES = {"sweep": bench_sweep, "plant": bench_plant}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke test)")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--only", nargs="+", choices=sorted(BENCHES), help="run only these")
    args = p.parse_args(argv)
    rows = []
    for name in args.only or list(BENCHES):
        rows.extend(BENCHES[name](args.quick))
    for r in rows:
        print(f"{r['name']:<8} {r['what']}\n         ours {r['ours']:.4g} ({r['ours_label']})  vs  "
              f"{r['reference']:.4g} ({r['reference_label']})  ratio {r['ratio']:.1f}x")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
