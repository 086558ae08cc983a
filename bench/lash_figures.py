"""Figures of the backlash traversal (docs/empc_lash.md): docs/lash_tip_out.png and docs/lash_tip_in_200.png.

    python bench/lash_figures.py docs/

The built-in thesis scenario with the built-in thesis van, controllers none,
ff, empc and empc_lash (Python spec loop); the tip_out and tip_in_200
traversal zooms of :func:`firmware_sim.outputs.run_files.traversal_figures`, renamed
``lash_<event>.png``. The bytes are deterministic, so a rerun that changes a
file means the simulation or the figure changed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EVENTS = ("tip_out", "tip_in_200")


def main(argv=None) -> int:
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep
    from firmware_sim.outputs.run_files import traversal_figures
    from firmware_sim.closed_loop.runs import run_controllers
    from firmware_sim.vehicle.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outdir", type=Path, help="directory to write into (the docs pages': docs/)")
    args = ap.parse_args(argv)
    scenario = load_scenario("thesis")
    results, _ = run_controllers(map_dataset(sweep(load_config(None))), scenario, ("none", "ff", "empc", "empc_lash"))
    figs = traversal_figures(results, scenario)
    missing = [e for e in EVENTS if f"{e}_traversal.png" not in figs]
    if missing:  # a documented figure that silently stops being written would go stale unnoticed
        print(f"no gap traversal after {', '.join(missing)}; nothing written", file=sys.stderr)
        return 1
    args.outdir.mkdir(parents=True, exist_ok=True)
    for e in EVENTS:
        path = args.outdir / f"lash_{e}.png"
        path.write_bytes(figs[f"{e}_traversal.png"])
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
