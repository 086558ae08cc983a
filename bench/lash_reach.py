"""How fast any controller could deliver the shaft torque through the gap with a soft landing.

The goal ``shaft_time_to_demand <= empc + 0.05 s`` of ``empc_lash``
(``firmware_sim/evaluation/lash_goals.py``) competes with ``impact_speed_max <= 0.35 x
empc``: FF + eMPC reaches the demanded shaft torque partly *by* its impact
(the spike of a hard closing is the torque). This bench computes, per goal
event, the earliest time any command within the motor's torque limits can
bring the shaft torque into the demand band of the metric while closing the
gap no faster than ``ratio x`` FF + eMPC's impact speed, on the same plant
and sample time:

1. FF + eMPC until its gap opens (both controllers are in the same state
   there: empc_lash runs FF + eMPC in contact);
2. full motor torque towards the request for ``k_s`` samples (accelerate
   through the gap), then full torque the other way (brake) until the gap
   closes, then full torque towards the request again (the backlash known
   exactly: a real controller knows it only to ``lash.size_tolerance``);
3. the closing speed grows with ``k_s`` (a real number of samples: the
   switching sample blends the two torques), so bisection finds the largest
   switch whose gap closing is no harder than the bound: the bound.

Bang-bang is the minimum-time structure for the double integrator of the
gap and, after contact, full torque raises the shaft torque fastest until
its first peak; the command ignores every limit but the motor's (no rate
limit, no observer, exact knowledge of the contact), so the figure is a
lower bound on what a real controller can reach. Where it is later than
``empc + 0.05 s`` the goal is out of physical reach with that impact bound.

    python bench/lash_reach.py [--ratio 0.35]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np


class _Script:
    """FF + eMPC until sample ``k0``; then per vehicle full torque towards the
    request for ``k_s`` samples (a real number: the switching sample blends),
    full torque the other way until sample ``k_b``, no torque until ``k_c``,
    full torque towards the request from ``k_c`` on."""

    controller = "bang_bang"

    def __init__(self, inner, k0, k_s, k_b, k_c, t_dir, t_opp):
        self.inner, self.k0 = inner, k0
        self.k_s, self.k_b, self.k_c = np.asarray(k_s), np.asarray(k_b), np.asarray(k_c)
        self.t_dir, self.t_opp, self.k = t_dir, t_opp, 0

    def init(self, n, request, mass, gear):
        self.k = 0
        return self.inner.init(n, request, mass, gear)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        out, state = self.inner.step(state, omega_m, omega_w, request, mass, gear)
        j = self.k - self.k0
        if j >= 0:
            share = np.clip(self.k_s - j, 0.0, 1.0)
            torque = share * self.t_dir + (1.0 - share) * self.t_opp
            torque = np.where(self.k < self.k_b, torque, np.where(self.k < self.k_c, 0.0, self.t_dir))
            out = replace(out, torque=torque.astype(float))
        self.k += 1
        return out, state


def reach_bound(dataset, scenario, event, v_max, horizon=0.2, points=16, levels=6):
    """Earliest shaft time to demand of ``event`` with the gap closing at most ``v_max``.

    FF + eMPC runs until its gap opens after the event (so the bound starts
    where both controllers are in the same state); from that sample on the
    bang-bang command, on the true plant with its backlash known exactly.
    The switch is searched on ``points`` values per level, ``levels`` times
    narrowed to the bracket where the closing speed passes ``v_max``.

    Returns
    -------
    float or None
        The time from the event, s; None when no switch meets the bound.
    """
    from calib.design import design_point
    from firmware_sim.closed_loop.metrics import event_metrics
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.spec_loop import SpecLoop

    config = dataset.config
    ts = config.controller.ts
    ev = next(e for e in scenario.events if e.name == event)
    prev = scenario.initial_request
    for e in scenario.events:
        if e.name == event:
            break
        prev = e.request
    sign = 1.0 if ev.request >= prev else -1.0
    s = dataset.scalars
    t_dir, t_opp = (s.torque_max, s.torque_min) if sign > 0 else (s.torque_min, s.torque_max)
    # Up to 1 s after the event (the metric's window), the later events left out.
    short = scenario.model_copy(update={"duration": min(scenario.duration, ev.time + 1.0),
                                        "events": [e for e in scenario.events if e.time <= ev.time]})
    ref = simulate(short, SpecLoop(dataset.tables("empc"), "empc"), scenario_plant(config, scenario))
    opening = next((e for e in ref.events if e.t > ev.time - 1e-9 and e.new == 0), None)
    if opening is None:
        return None
    k0 = int(np.ceil(opening.t / ts - 1e-9))
    mass = scenario.mass if scenario.mass is not None else config.vehicle.mass_nominal
    gear = scenario.gear_ratio if scenario.gear_ratio is not None else config.vehicle.gear_ratio
    hz = float(design_point(config).shuffle_hz)
    never = np.iinfo(np.int64).max

    def run(k_s, k_c):
        n = len(k_s)
        plant = HybridPlant(PlantParams.from_config(config, mass=np.full(n, mass), gear_ratio=np.full(n, gear)), ts, 4)
        loop = _Script(SpecLoop(dataset.tables("empc"), "empc"), k0, k_s, k_c, k_c, t_dir, t_opp)
        return simulate(short, loop, plant)

    def closings(res, n):
        """Per vehicle the first closing after the opening: (sample after it, speed, side) or None."""
        out = [None] * n
        for e in res.events:
            if e.t > opening.t + 1e-9 and e.old == 0 and out[e.vehicle] is None:
                out[e.vehicle] = (int(np.ceil(e.t / ts - 1e-9)), abs(e.rel_speed), e.new)
        return out

    def attempt(k_s):
        """Closing speed (0 where the brake turned the motion back) and shaft time to demand per switch."""
        n = len(k_s)
        first = closings(run(k_s, np.full(n, never)), n)
        k_c = np.array([never if c is None or c[2] != sign else c[0] for c in first])
        res = run(k_s, k_c)
        speed, ttd = np.zeros(n), np.full(n, np.nan)
        for v, c in enumerate(closings(res, n)):
            if c is not None and c[2] == sign and k_c[v] != never:
                speed[v] = max(c[1], first[v][1])
                t = event_metrics(res, short, hz, vehicle=v)[event]["shaft_time_to_demand"]
                ttd[v] = np.nan if t is None else t
        return speed, ttd

    # The closing speed grows with the switch: the fastest admissible run is
    # (close to) the largest switch whose closing is no harder than v_max.
    lo, hi, best = 0.0, horizon / ts, None
    for _ in range(levels):
        grid = np.linspace(lo, hi, points)
        speed, ttd = attempt(grid)
        fine = (speed <= v_max) & np.isfinite(ttd)
        if fine.any():
            t = float(np.nanmin(np.where(fine, ttd, np.nan)))
            best = t if best is None else min(best, t)
        admissible = np.nonzero(speed <= v_max)[0]
        if admissible.size == 0:
            break
        j = admissible[-1]
        lo, hi = grid[j], grid[min(j + 1, points - 1)]
        if hi <= lo:
            break
    return best


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep
    from firmware_sim.evaluation.lash_goals import DEMAND_SLACK, GOAL_SCENARIOS, IMPACT_RATIO
    from firmware_sim.closed_loop.runs import run_controllers
    from firmware_sim.vehicle.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratio", type=float, default=IMPACT_RATIO, help="impact bound, x FF + eMPC's (default %(default)s)")
    ap.add_argument("--scenario", action="append", help="goal scenario (default: all of them)")
    args = ap.parse_args(argv)
    dataset = map_dataset(sweep(load_config(None)))
    print(f"| scenario | event | empc [s] | empc_lash [s] | bound [s] | goal: empc + {DEMAND_SLACK:g} s [s] | "
          f"empc_lash - goal [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    fmt = (lambda x: "-" if x is None else f"{x:.4f}")
    for name in args.scenario or GOAL_SCENARIOS:
        scenario = load_scenario(name)
        _, m = run_controllers(dataset, scenario, ("empc", "empc_lash"))
        for ev in scenario.events:
            a, b = m["empc"][ev.name], m["empc_lash"][ev.name]
            if not a["gap_openings"] or a["impact_speed_max"] is None or a["shaft_time_to_demand"] is None:
                continue
            bound = reach_bound(dataset, scenario, ev.name, args.ratio * a["impact_speed_max"])
            goal = a["shaft_time_to_demand"] + DEMAND_SLACK
            late = None if b["shaft_time_to_demand"] is None else b["shaft_time_to_demand"] - goal
            print(f"| {name} | {ev.name} | {fmt(a['shaft_time_to_demand'])} | {fmt(b['shaft_time_to_demand'])} | "
                  f"{fmt(bound)} | {fmt(goal)} | {'-' if late is None else f'{late:+.4f}'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
