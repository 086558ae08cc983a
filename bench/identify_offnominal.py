"""``calib identify`` off the named case: wrong start values, wrong data-sheet values, other logs and manoeuvres.

One true vehicle of the verification box (seed 7), realistic sensors unless
said; each row identifies it as ``calib identify`` does and prints the error
of every estimate against the truth (``!``: its 95 % interval misses the
truth), the smallest share of the relative speed's variance the fit explains
and the verdict (``refused``: the lines ``calib identify`` would print, exit 1).

    python bench/identify_offnominal.py
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PARAMS = ("k", "c", "alpha", "J_w0", "J_m")


def _identify(traces, base):
    from calib.identify.events import traces_windows
    from firmware_sim.identification.files import verdict_problems
    from firmware_sim.identification.fit import fit_windows

    res = fit_windows(traces_windows(traces, base.vehicle.gear_ratio)[0], base)
    return res, verdict_problems(res)


def _every(tr, step):
    return replace(tr, t=tr.t[::step], motor_speed=tr.motor_speed[::step], wheel_speed=tr.wheel_speed[::step],
                   motor_torque=tr.motor_torque[::step], gear_ratio=tr.gear_ratio[::step])


def cases():
    from calib.config import load_config, parse_config
    from calib.sensor_config import sensors_preset
    from firmware_sim.evaluation.identify_traces import box_vehicles, synthetic_traces

    cfg = load_config(None)
    v = cfg.vehicle
    truth = box_vehicles(cfg, 1, seed=7)
    real = sensors_preset("realistic")
    tr = synthetic_traces(cfg, truth, sensors=real)
    yield "nominal: identify scenario, default base", tr, cfg
    for f in (0.5, 2.0):
        yield (f"base k, c, alpha, J_w0, J_m all {f:g} x the default", tr,
               parse_config({"vehicle": {"k": v.k * f, "c": v.c * f, "alpha": v.alpha * f, "J_w0": v.J_w0 * f,
                                         "J_m": v.J_m * f}}))
    yield "no gear channel, base gear ratio right", [replace(t, gear_ratio=None) for t in tr], cfg
    yield ("no gear channel, base gear ratio 9.73 (truth 8.658)", [replace(t, gear_ratio=None) for t in tr],
           parse_config({"vehicle": {"gear_ratio": 9.73}}))
    for seed in (1, 2, 3):
        yield f"realistic sensors, noise seed {seed}", synthetic_traces(cfg, truth, sensors=sensors_preset(
            "realistic", seed)), cfg
    yield "ideal sensors", synthetic_traces(cfg, truth), cfg
    thesis = synthetic_traces(cfg, truth, scenario="thesis", sensors=real)
    yield "thesis scenario (30 s: 80 N m tip-in, tip-out, 200 N m tip-in)", thesis, cfg
    yield "80 N m tip-in only (no reversal)", synthetic_traces(cfg, truth, scenario="tip_in_80", sensors=real), cfg
    yield "two files: identify + thesis", tr + thesis, cfg
    yield "log at 100 Hz (every 4th row)", [_every(tr[0], 4)], cfg
    yield "log at 50 Hz (every 8th row)", [_every(tr[0], 8)], cfg


def main() -> int:
    from calib.config import load_config

    from firmware_sim.evaluation.identify_traces import box_vehicles

    truth = box_vehicles(load_config(None), 1, seed=7)
    true = {"k": truth.k[0], "c": truth.c[0], "alpha": truth.alpha[0], "J_w0": truth.J_w[0], "J_m": truth.J_m[0]}
    print("truth: " + ", ".join(f"{p} {x:.5g}" for p, x in true.items()))
    print("| case | " + " | ".join(PARAMS) + " | fit share | verdict | time |")
    print("| --- |" + " --- |" * (len(PARAMS) + 3))
    for label, traces, base in cases():
        t0 = time.perf_counter()
        res, problems = _identify(traces, base)
        dt = time.perf_counter() - t0
        cells = []
        for p in PARAMS:
            e = res.estimates[p]
            if not e.identified:
                cells.append("kept (base)")
                continue
            miss = "" if e.low <= true[p] <= e.high else " !"
            cells.append(f"{100 * (e.value / true[p] - 1):+.2f} %{miss}")
        verdict = "written" if not problems else f"refused ({len(problems)} lines)"
        print(f"| {label} | " + " | ".join(cells) + f" | {min(res.fit_share.values()):.3f} | {verdict} | {dt:.1f} s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
