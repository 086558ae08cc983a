"""The goal table of ``empc_lash`` (docs/empc_lash.md).

Runs FF + eMPC and empc_lash on every goal scenario
(``firmware_sim.evaluation.lash_goals.GOAL_SCENARIOS``) with ideal and with realistic
sensors, as ``calib simulate --scenario S --sensors ideal|realistic`` runs
them, and prints the markdown goal table and the goals missed.

    python bench/lash_goals.py [--engine python|c]
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep
    from firmware_sim.evaluation.lash_goals import goal_table, measure_goals

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", choices=("python", "c"), default="python")
    args = ap.parse_args(argv)
    config = load_config(None)
    dataset = map_dataset(sweep(config))
    library = None
    if args.engine == "c":
        from codegen.render import render_map
        from firmware_sim.ecu.c_binding import CLibrary

        library = CLibrary(render_map(dataset), config.name, "double")
    rows, _ = measure_goals(dataset, library=library)
    print(goal_table(rows))
    missed = [r for r in rows if not r.passed]
    print(f"\n{len(rows) - len(missed)} of {len(rows)} goals met; missed:")
    for r in missed:
        print(f"  {r.sensors} {r.scenario} {r.event} {r.metric}: {r.lash} against {r.limit:.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
