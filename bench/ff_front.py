"""The optimal feedforward against the rate limiter's trade-off curve (docs/optimal_feedforward.md).

For every event of the scenarios (default: the thesis scenario and the
goal scenarios of empc_lash), with the feedforward alone (``ff``) and with
the eMPC (``empc``), on the built-in van (or CONFIG):

* the rate limiter's front: jerk RMS and shaft time to demand with
  ``K_ff`` x 0.25 ... 4 (``firmware_sim.evaluation.feedforward_front``);
* the optimal profile (``calib.feedforward_ocp``, CasADi + IPOPT) held
  to the shaft time to demand of the config's ``K_ff``, re-simulated on
  the exact hybrid plant;
* both on the 16 corners of the verification box (mass, k, c, backlash).

Prints the goal table (markdown) and, with ``--figure DIR``, writes
``DIR/ff_front.png``: the thesis events' fronts with the optimal points.

    python bench/ff_front.py [--config CONFIG] [--scenario NAME ...] [--figure docs/]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

GOAL_RATIO = 0.7


def measure(config, dataset, scenarios, controllers=("ff", "empc"), box=True, progress=None):
    """Rows per (scenario, event, controller): the front, the optimal point, box figures."""
    from calib.design import design_point
    from firmware_sim.evaluation.feedforward_front import event_parts, on_box, optimal_point, rate_limiter_front
    from firmware_sim.vehicle.scenario import load_scenario

    hz = float(design_point(config).shuffle_hz)
    rows = []
    for name in scenarios:
        for part in event_parts(load_scenario(name)):
            for ctrl in controllers:
                t = time.perf_counter()
                front = rate_limiter_front(config, dataset, part, ctrl, hz)
                ref = next(p for p in front if p.factor == 1.0)
                t_d = ref.metrics["shaft_time_to_demand"]
                if t_d is None or not math.isfinite(t_d):
                    continue  # the rate limiter never reaches the demand: no time to hold the optimum to
                opt = optimal_point(config, dataset, part, ctrl, hz, t_d)
                row = {"scenario": name, "event": part.events[0].name, "controller": ctrl, "front": front,
                       "rate_limiter": ref, "optimal": opt}
                if ctrl != "ff":
                    # The lowest jerk RMS of any motor-torque sequence at this shaft time to
                    # demand: the feedforward alone, unconstrained by a controller.
                    row["bound"] = optimal_point(config, dataset, part, "ff", hz, t_d)
                row["seconds"] = time.perf_counter() - t
                if box:
                    rl_box = on_box(config, dataset, part, ctrl, hz, None)
                    op_box = on_box(config, dataset, part, ctrl, hz, opt.profile.d_ff)
                    row["box"] = [(a, b) for (_, a), (_, b) in zip(rl_box, op_box)]
                rows.append(row)
                if progress:
                    progress(row)
    return rows


def _ratio(a, b):
    return abs(a) / abs(b) if b else float("nan")


def _time(x):
    """A shaft time to demand, s: ``inf`` for a run that never reaches the demand."""
    return float("inf") if x is None else float(x)


def below_front(front, point) -> bool:
    """True when ``point`` has less jerk RMS than every front point that is no
    slower, and less than the front interpolated (piecewise linear in the time
    to demand, over the points sorted by it) at its own time."""
    t, j = _time(point.metrics["shaft_time_to_demand"]), point.metrics["jerk_rms"]
    pts = sorted((_time(p.metrics["shaft_time_to_demand"]), p.metrics["jerk_rms"]) for p in front)
    if any(pt <= t + 1e-9 and pj <= j for pt, pj in pts):
        return False
    finite = [(pt, pj) for pt, pj in pts if math.isfinite(pt)]
    for (t0, j0), (t1, j1) in zip(finite, finite[1:]):
        if t0 <= t <= t1 and t1 > t0:
            return j < j0 + (j1 - j0) * (t - t0) / (t1 - t0)
    return True


def table(rows) -> str:
    head = ("| scenario | event | ctrl | shaft ttd RL / opt [s] | jerk RMS RL / opt (ratio) | peak jerk RL / opt (ratio) "
            "| peak shaft torque RL / opt [N m] | openings RL / opt | feedforward-alone optimum (ratio) "
            "| below the whole front | goal |")
    lines = [head, "| " + " | ".join(["---"] * 11) + " |"]
    for r in rows:
        a, b = r["rate_limiter"].metrics, r["optimal"].metrics
        jr, jp = _ratio(b["jerk_rms"], a["jerk_rms"]), _ratio(b["jerk_peak"], a["jerk_peak"])
        low = r.get("bound", r["optimal"] if r["controller"] == "ff" else None)
        bound = "-" if low is None else f"{low.metrics['jerk_rms']:.3f} ({_ratio(low.metrics['jerk_rms'], a['jerk_rms']):.2f})"
        ok = (jr <= GOAL_RATIO and jp <= GOAL_RATIO and b["gap_openings"] <= a["gap_openings"]
              and abs(b["peak_shaft_torque"]) <= abs(a["peak_shaft_torque"]) + 0.5
              and _time(b["shaft_time_to_demand"]) <= a["shaft_time_to_demand"] + 1e-9)
        below = "yes" if below_front(r["front"], r["optimal"]) else "NO"
        lines.append(f"| {r['scenario']} | {r['event']} | {r['controller']} | {a['shaft_time_to_demand']:.4f} / "
                     f"{_time(b['shaft_time_to_demand']):.4f} | {a['jerk_rms']:.3f} / {b['jerk_rms']:.3f} ({jr:.2f}) | "
                     f"{a['jerk_peak']:.2f} / {b['jerk_peak']:.2f} ({jp:.2f}) | {a['peak_shaft_torque']:.0f} / "
                     f"{b['peak_shaft_torque']:.0f} | {a['gap_openings']} / {b['gap_openings']} | {bound} | "
                     f"{below} | {'yes' if ok else 'NO'} |")
    return "\n".join(lines)


def box_table(rows) -> str:
    lines = ["| scenario | event | ctrl | worst jerk RMS ratio | worst peak shaft torque ratio | more openings "
             "| worst ttd opt - RL [s] |", "| " + " | ".join(["---"] * 7) + " |"]
    for r in rows:
        if "box" not in r:
            continue
        jr = max(_ratio(b["jerk_rms"], a["jerk_rms"]) for a, b in r["box"])
        pk = max(_ratio(b["peak_shaft_torque"], a["peak_shaft_torque"]) for a, b in r["box"])
        more = sum(1 for a, b in r["box"] if b["gap_openings"] > a["gap_openings"])
        reached = [(a, b) for a, b in r["box"] if a["shaft_time_to_demand"] is not None]
        late = sum(1 for a, b in reached if b["shaft_time_to_demand"] is None)
        dt = max((b["shaft_time_to_demand"] - a["shaft_time_to_demand"] for a, b in reached
                  if b["shaft_time_to_demand"] is not None), default=float("nan"))
        # (RL corners that never reach the demand are left out: there is no time to compare.)
        lines.append(f"| {r['scenario']} | {r['event']} | {r['controller']} | {jr:.2f} | {pk:.2f} | {more} of "
                     f"{len(r['box'])} | {dt:+.3f}" + (f" ({late} never)" if late else "") + " |")
    return "\n".join(lines)


def figure(rows, path: Path) -> None:
    from codegen.figure_io import figure_bytes, style

    shown = [r for r in rows if r["scenario"] == "thesis"]
    events = list(dict.fromkeys(r["event"] for r in shown))
    with style() as plt:
        fig, axes = plt.subplots(1, len(events), figsize=(4.2 * len(events), 3.6), squeeze=False)
        for ax, ev in zip(axes[0], events):
            for r in (x for x in shown if x["event"] == ev):
                colour = "C0" if r["controller"] == "ff" else "C1"
                label = "FF alone" if r["controller"] == "ff" else "FF + eMPC"
                pts = sorted((p.metrics["shaft_time_to_demand"], p.metrics["jerk_rms"], p.factor) for p in r["front"])
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "-o", color=colour, ms=3,
                        label=f"rate limiter, {label}")
                a = r["rate_limiter"].metrics
                ax.plot(a["shaft_time_to_demand"], a["jerk_rms"], "s", color=colour, mfc="none", ms=8)
                b = r["optimal"].metrics
                ax.plot(b["shaft_time_to_demand"], b["jerk_rms"], "*", color=colour, ms=12, label=f"optimal, {label}")
            ax.set_title(ev)
            ax.set_xlabel("shaft time to demand [s]")
            ax.set_ylabel("jerk RMS [m/s^3]")
            ax.grid(True, alpha=0.3)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        data = figure_bytes(fig)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def main(argv=None) -> int:
    from calib.config import load_config
    from firmware_sim.evaluation.lash_goals import GOAL_SCENARIOS
    from firmware_sim.evaluation.map_checks import designed_map

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="vehicle config (default: the built-in thesis van)")
    ap.add_argument("--scenario", nargs="*", default=None, help="scenarios (default: thesis and the lash goal scenarios)")
    ap.add_argument("--figure", type=Path, default=None, help="write ff_front.png into this directory")
    ap.add_argument("--no-box", action="store_true", help="skip the verification box corners")
    args = ap.parse_args(argv)
    config = load_config(args.config)
    dataset = designed_map(config)[1]
    names = args.scenario or list(GOAL_SCENARIOS)  # the thesis scenario first
    rows = measure(config, dataset, names, box=not args.no_box,
                   progress=lambda r: print(f"  {r['scenario']} {r['event']} {r['controller']}: "
                                            f"{r['seconds']:.1f} s, {r['optimal'].profile.status}", file=sys.stderr))
    print(table(rows))
    if not args.no_box:
        print()
        print(box_table(rows))
    if args.figure is not None:
        args.figure.mkdir(parents=True, exist_ok=True)
        figure(rows, args.figure / "ff_front.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
