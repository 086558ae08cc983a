"""Speed of ``calib identify``: a 10 s trace at 100 Hz, against one plant simulation of the same trace.

The trace: the ``identify`` scenario (one tip-out, one tip-in through the
gap, controller off) on a vehicle of the verification box, realistic
sensors, every 4th row of ``calib simulate``'s CSV (100 Hz, 1001 rows). Timed,
interleaved, ``--repeat`` times each after one warm-up:

* ``calib identify TRACE.csv -o DIR`` as a user runs it (a fresh process:
  start-up, reading, the fit, the figures, the files);
* the fit alone in this process (read, events, fit);
* one simulation of the same trace by the plant the fit runs
  (:class:`~firmware_sim.vehicle.plant.HybridPlant`, one vehicle, the logged
  torque held over each 10 ms sample), the unit of the fit's work.

    python bench/identify_speed.py [--repeat 5] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _trace_csv(folder: Path) -> Path:
    from calib.config import load_config
    from calib.sensor_config import sensors_preset
    from firmware_sim.evaluation.identify_traces import box_vehicles, synthetic_traces

    cfg = load_config(None)
    tr = synthetic_traces(cfg, box_vehicles(cfg, 1, seed=3), sensors=sensors_preset("realistic"))[0]
    rows = np.column_stack([tr.t, tr.motor_torque, tr.motor_speed, tr.wheel_speed, tr.gear_ratio])[::4]
    path = folder / "trace_100hz.csv"
    np.savetxt(path, rows, delimiter=",", fmt="%.10g", comments="",
               header="t [s],motor_torque [N m],motor_speed [rad/s],wheel_speed [rad/s],gear_ratio [-]")
    return path


def _fit(path):
    from calib.config import load_config
    from calib.identify.events import find_windows
    from calib.identify.traces import read_traces
    from firmware_sim.identification.fit import fit_windows

    cfg = load_config(None)
    tr = read_traces([path])[0]
    windows, _ = find_windows(tr, 0, cfg.vehicle.gear_ratio)
    return fit_windows(windows, cfg)


def _plant_run(path):
    from calib.config import load_config
    from calib.identify.traces import read_traces
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams

    cfg = load_config(None)
    tr = read_traces([path])[0]
    plant = HybridPlant(PlantParams.from_config(cfg), 0.01, substeps=1)
    state = plant.settled_state(tr.motor_torque[0], tr.wheel_speed[0])
    for torque in tr.motor_torque[:-1]:
        state = plant.step(state, np.array([torque]))
    return state


def measure(repeat: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = _trace_csv(tmp)
        cli = [sys.executable, "-m", "calib_cli.main", "identify", str(path), "-o", str(tmp / "out")]
        cases = {
            "cli": lambda: subprocess.run(cli, check=True, capture_output=True, cwd=REPO),
            "fit": lambda: _fit(path),
            "plant": lambda: _plant_run(path),
        }
        times = {k: [] for k in cases}
        for k, fn in cases.items():  # warm-up
            fn()
        for _ in range(repeat):
            for k, fn in cases.items():
                t0 = time.perf_counter()
                fn()
                times[k].append(time.perf_counter() - t0)
        res = _fit(path)
        rows = int(np.loadtxt(path, delimiter=",", skiprows=1).shape[0])
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"repeat": repeat, "rows": rows, "duration_s": 10.0,
            "seconds": {k: {"median": med[k], "min": min(v)} for k, v in times.items()},
            "cli_over_plant": med["cli"] / med["plant"], "fit_over_plant": med["fit"] / med["plant"],
            "simulations": res.evaluations}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    r = measure(args.repeat)
    s = r["seconds"]
    print(f"10 s trace at 100 Hz ({r['rows']} rows); median (min) of {r['repeat']} interleaved runs:")
    print(f"  calib identify (whole command)   {s['cli']['median']:.3f} s ({s['cli']['min']:.3f})  "
          f"= {r['cli_over_plant']:.1f} x one plant simulation")
    print(f"  the fit (read, events, fit)      {s['fit']['median']:.3f} s ({s['fit']['min']:.3f})  "
          f"= {r['fit_over_plant']:.1f} x; {r['simulations']} batched simulations")
    print(f"  one plant simulation             {s['plant']['median']:.4f} s ({s['plant']['min']:.4f})")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
