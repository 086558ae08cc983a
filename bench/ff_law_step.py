"""Instructions per ``aj_step``: the optimal feedforward's build (``AJ_FF_LAW``) against the rate
limiter's, on the same inputs (callgrind, float, gcc -O2 x86-64, as the bench's ``callgrind`` rows).

The built-in vehicle with ``feedforward: {kind: optimal}`` is swept (the law at all 66 grid points,
about a minute); both builds are the same map's C files, with and without the law
(``codegen.render.render_map(..., law=False)``). The inputs are the spec loop's closed-loop run of
a scenario with the law (the plant's speeds, the request, mass and gear per sample), fed to both
builds; the statistic is callgrind's inclusive count of ``aj_step`` over the run divided by the
samples (the mean per step). The goal of issue 27: at most 60 more than the rate limiter.

    python bench/ff_law_step.py [--scenario tip_in_80 thesis ...] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

DRIVER = r"""
#include <stdio.h>
#include "aj_loop.h"
#include "inputs.h"
extern const aj_map_t %(name)s_%(kind)s_map;
int main(void)
{
    aj_ctx_t ctx;
    aj_outputs_t out;
    double sum = 0.0;
    unsigned k;
    if (aj_init(&ctx, &%(name)s_%(kind)s_map, %(ctrl)su, (aj_real_t)INPUTS[0][2], (aj_real_t)INPUTS[0][3],
                (aj_real_t)INPUTS[0][4], 0u) != 0) {
        return 1;
    }
    for (k = 0u; k < N_INPUTS; ++k) {
        aj_inputs_t in = {(aj_real_t)INPUTS[k][0], (aj_real_t)INPUTS[k][1], (aj_real_t)INPUTS[k][2],
                          (aj_real_t)INPUTS[k][3], (aj_real_t)INPUTS[k][4]};
        aj_step(&ctx, &in, &out);
        sum += (double)out.torque;
    }
    printf("%%.17g\n", sum);
    return 0;
}
"""

CTRL = {"ff": 1, "lqr": 2, "empc": 2, "empc_lash": 3}


def _inputs(dataset, scenario_name: str, controller: str):
    """The loop inputs per sample of the spec's closed-loop run with the law, ``(n, 5)``."""
    import numpy as np

    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.law_loop import LawLoop
    from firmware_sim.vehicle.scenario import load_scenario

    sc = load_scenario(scenario_name)
    plant = scenario_plant(dataset.config, sc)
    res = simulate(sc, LawLoop(dataset.tables(controller), controller, law_map=dataset.feedforward_law), plant)
    at = slice(0, int(round(sc.duration / plant.ts)) * plant.substeps, plant.substeps)
    sig = {k: v[at, 0] for k, v in res.signals.items()}
    return np.column_stack([sig["ecu_omega_m"], sig["ecu_omega_w"], sig["request"], sig["ecu_mass"],
                            sig["ecu_gear"]])


def _count(files: dict, name: str, controller: str, inputs, folder: Path) -> float:
    """callgrind's ``aj_step`` instructions per step of the build ``files`` on ``inputs``."""
    from firmware_sim.ecu.build import CFLAGS, stage_sources

    src = stage_sources(files, folder)
    rows = ",\n".join("{" + ", ".join(f"{v!r}" for v in row) + "}" for row in inputs.tolist())
    (src / "inputs.h").write_text(f"#define N_INPUTS {len(inputs)}u\nstatic const double INPUTS[][5] = {{\n{rows}\n}};\n")
    kind = "lqr" if controller == "lqr" else "empc"
    (src / "driver.c").write_text(DRIVER % {"name": name, "kind": kind, "ctrl": CTRL[controller]})
    flags = [f for f in CFLAGS if f not in ("-fPIC", "-Wmissing-prototypes", "-Werror")]
    subprocess.run(["gcc", *flags, "-o", "driver", "driver.c", "aj_loop.c", f"{name}.c", "-lm"], cwd=src,
                   check=True, capture_output=True, text=True)
    out = src / "cg.out"
    subprocess.run(["valgrind", "--tool=callgrind", "--toggle-collect=aj_step", f"--callgrind-out-file={out}",
                    "./driver"], cwd=src, check=True, capture_output=True, text=True)
    summary = re.search(r"^summary:\s+(\d+)", out.read_text(), re.MULTILINE)
    return int(summary.group(1)) / len(inputs)


def main(argv=None) -> int:
    from calib.config import load_config
    from codegen.render import render_map
    from firmware_sim.evaluation.map_checks import designed_map

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["tip_in_80", "thesis"])
    ap.add_argument("--controller", nargs="+", default=["ff", "empc", "empc_lash"])
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "optimal.yaml"
        path.write_text("feedforward: {kind: optimal}\n")
        config = load_config(str(path))  # the built-in vehicle, the law in the map
    print("sweeping the built-in vehicle with feedforward.kind optimal (the law at every grid point) ...",
          file=sys.stderr)
    result, dataset = designed_map(config, law=True)
    law_files = render_map(dataset)
    rl_files = render_map(dataset, law=False)
    rows = []
    print("| scenario | controller | rate limiter [instr/step] | optimal law [instr/step] | more | goal |")
    print("| --- | --- | --- | --- | --- | --- |")
    for scenario in args.scenario:
        for ctl in args.controller:
            inputs = _inputs(dataset, scenario, ctl)
            with tempfile.TemporaryDirectory() as tmp:
                rl = _count(rl_files, config.name, ctl, inputs, Path(tmp))
                law = _count(law_files, config.name, ctl, inputs, Path(tmp))
            more = law - rl
            rows.append({"scenario": scenario, "controller": ctl, "rate_limiter": rl, "law": law, "more": more,
                         "samples": len(inputs)})
            print(f"| {scenario} | {ctl} | {rl:.1f} | {law:.1f} | {more:+.1f} | <= +60: "
                  f"{'met' if more <= 60 else 'NOT met'} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
