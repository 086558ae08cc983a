"""Peak memory of a batch simulation per simulated vehicle (run in a fresh process).

    python bench/batch_memory.py {full,metrics} N [SCENARIO]

Prints ``per_vehicle_mib X`` then the figures it comes from: the process's
peak RSS during the run (``VmHWM``, its high-water mark reset just before the
run through ``/proc/self/clear_refs``) over its RSS just before the run (after
the imports, the sweep and the map tables, which do not grow with the batch),
divided by N; and the run's wall time. (Not ``ru_maxrss``: Linux carries it
over from the parent through fork and exec, so a child of a big process
would report the parent's peak.) ``full`` runs :func:`simulate` (whole
trajectories) and computes the metrics from them; ``metrics`` runs
:func:`simulate_metrics` (metrics while stepping).
"""

from __future__ import annotations

import sys
import time


def _status_kib(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {key} in /proc/self/status")


def _reset_peak() -> None:
    # "5" resets the peak RSS (VmHWM) to the current RSS (Linux >= 4.0).
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop.metrics import event_metrics
    from firmware_sim.vehicle.plant import HybridPlant
    from firmware_sim.vehicle.scenario import load_scenario
    from firmware_sim.closed_loop.simulate import simulate, simulate_metrics
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.vehicle.vehicle_batch import spread_batch

    argv = sys.argv[1:] if argv is None else argv
    mode, n = argv[0], int(argv[1])
    name = argv[2] if len(argv) > 2 else "thesis"
    if mode not in ("full", "metrics") or n < 1:
        print("usage: batch_memory.py {full,metrics} N [SCENARIO]", file=sys.stderr)
        return 2
    cfg = load_config()
    tables = map_dataset(sweep(cfg)).tables("empc")
    sc = load_scenario(name)
    params = spread_batch(cfg, n)
    hz = float(design_point(cfg).shuffle_hz)
    base = _status_kib("VmRSS")
    _reset_peak()
    t0 = time.perf_counter()
    if mode == "metrics":
        simulate_metrics(sc, SpecLoop(tables, "empc"), HybridPlant(params, cfg.controller.ts), hz)
    else:
        res = simulate(sc, SpecLoop(tables, "empc"), HybridPlant(params, cfg.controller.ts))
        [event_metrics(res, sc, hz, vehicle=v) for v in range(n)]
    wall = time.perf_counter() - t0
    peak = _status_kib("VmHWM")
    per_vehicle = (peak - base) / 1024.0 / n
    print(f"per_vehicle_mib {per_vehicle:.6f} peak_kib {peak} base_kib {base} wall_s {wall:.4f} "
          f"mode {mode} n {n} scenario {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
