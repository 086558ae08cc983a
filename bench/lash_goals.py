"""The goal table of ``empc_lash`` (README, "Mode-aware control through the backlash gap").

Runs what ``calib simulate --scenario S --controller all`` runs (the same
``run_controllers``), for eMPC and empc_lash, on every goal scenario, and
prints the markdown goal table; exit 1 if a goal is missed.

    python bench/lash_goals.py [--engine python|c]
"""

from __future__ import annotations

import argparse
import sys

from calib.config import load_config
from calib.sweep import map_dataset, sweep
from calib_cli.simulate_cmd import run_controllers
from firmware_sim.lash_goals import GOAL_SCENARIOS, goal_rows, goal_table
from firmware_sim.scenario import load_scenario


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", choices=("python", "c"), default="python")
    args = ap.parse_args(argv)
    config = load_config(None)
    dataset = map_dataset(sweep(config))
    library = None
    if args.engine == "c":
        from codegen.render import render_map
        from firmware_sim.c_binding import CLibrary

        library = CLibrary(render_map(dataset), config.name, "double")
    rows = []
    for name in GOAL_SCENARIOS:
        _, metrics = run_controllers(dataset, load_scenario(name), ("empc", "empc_lash"), library)
        rows += goal_rows(name, metrics)
    print(goal_table(rows))
    missed = [r for r in rows if not r.passed]
    print(f"\n{len(rows) - len(missed)} of {len(rows)} goals met")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
