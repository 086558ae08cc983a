"""Instructions per ``aj_step``: the optimal feedforward's build (``AJ_FF_LAW``) against the rate
limiter's, on the same inputs (callgrind, float, gcc -O2 x86-64, as the bench's ``callgrind`` rows).

The built-in vehicle with ``feedforward: {kind: optimal}`` is swept (the law at all 66 grid points,
about a minute); both builds are the same map's C files, with and without the law
(``codegen.render.render_map(..., law=False)``). The inputs are the spec loop's closed-loop run of
a scenario with the law (the plant's speeds, the request, mass and gear per sample), fed to both
builds; the statistic is callgrind's inclusive count of ``aj_step`` over the run divided by the
samples (the mean per step), and the same over the busy samples alone (where the law computes its
FIR: its rate limiter moved or its class was chosen in the last 12 samples; otherwise the C loop
repeats the last sum, which is the same bits). The goal of issue 27: at most 60 more than the rate
limiter.

The same inputs run on the emulated Cortex-M4F too (``--no-target`` skips it): both builds
cross-compiled (arm-none-eabi-gcc -Os, firmware_sim/ecu/cross_build.py), every executed instruction of
``aj_step`` counted in the Unicorn emulator (firmware_sim/ecu/arm_emulator.py, its cycle estimate
beside it); the same statistics.

    python bench/ff_law_step.py [--scenario tip_in_80 thesis ...] [--no-target] [--json FILE]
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
/* Two call sites, so callgrind counts the samples of each on its own. */
__attribute__((noinline)) static void step_busy(aj_ctx_t *c, const aj_inputs_t *i, aj_outputs_t *o) { aj_step(c, i, o); }
__attribute__((noinline)) static void step_quiet(aj_ctx_t *c, const aj_inputs_t *i, aj_outputs_t *o) { aj_step(c, i, o); }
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
        if (BUSY[k] != 0u) {
            step_busy(&ctx, &in, &out);
        } else {
            step_quiet(&ctx, &in, &out);
        }
        sum += (double)out.torque;
    }
    printf("%%.17g\n", sum);
    return 0;
}
"""

CTRL = {"ff": 1, "lqr": 2, "empc": 2, "empc_lash": 3}


def _inputs(dataset, scenario_name: str, controller: str):
    """The loop inputs per sample of the spec's closed-loop run with the law, ``(n, 5)``, and the
    samples where the law computes its FIR (busy: its rate limiter moved or its class was chosen in the
    last ``TAPS`` samples; else the C loop repeats the last sum)."""
    import numpy as np

    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.law_loop import LawLoop
    from firmware_sim.vehicle.scenario import load_scenario

    from calib.feedforward_law import TAPS

    class Watched(LawLoop):
        def _feedforward(self, state, d):
            before = (self._r.copy(), self._cls.copy(), np.isnan(self._d_prev) | (d != self._d_prev))
            out = super()._feedforward(state, d)
            if not self._restarting:
                self.events.append(bool((self._r != before[0]).any() or before[2].any()))
            return out

    sc = load_scenario(scenario_name)
    plant = scenario_plant(dataset.config, sc)
    loop = Watched(dataset.tables(controller), controller, law_map=dataset.feedforward_law)
    loop.events = []
    res = simulate(sc, loop, plant)
    moved = np.array(loop.events)
    busy = np.array([moved[max(0, k - TAPS + 1):k + 1].any() for k in range(moved.size)])
    at = slice(0, int(round(sc.duration / plant.ts)) * plant.substeps, plant.substeps)
    sig = {k: v[at, 0] for k, v in res.signals.items()}
    inputs = np.column_stack([sig["ecu_omega_m"], sig["ecu_omega_w"], sig["request"], sig["ecu_mass"],
                              sig["ecu_gear"]])
    return inputs, busy[:len(inputs)]


def _count(files: dict, name: str, controller: str, inputs, busy, folder: Path) -> tuple:
    """callgrind's ``aj_step`` instructions per step of the build ``files`` on ``inputs``: over every
    sample, and over the ``busy`` ones alone."""
    from firmware_sim.ecu.build import CFLAGS, stage_sources

    src = stage_sources(files, folder)
    rows = ",\n".join("{" + ", ".join(f"{v!r}" for v in row) + "}" for row in inputs.tolist())
    flags_ = ", ".join("1u" if b else "0u" for b in busy)
    (src / "inputs.h").write_text(f"#define N_INPUTS {len(inputs)}u\nstatic const double INPUTS[][5] = {{\n{rows}\n}};\n"
                                  f"static const unsigned BUSY[] = {{ {flags_} }};\n")
    kind = "lqr" if controller == "lqr" else "empc"
    (src / "driver.c").write_text(DRIVER % {"name": name, "kind": kind, "ctrl": CTRL[controller]})
    flags = [f for f in CFLAGS if f not in ("-fPIC", "-Wmissing-prototypes", "-Werror")]
    # The loop as the bench builds it; the driver without identical-code folding (its two wrappers
    # are the same code, and callgrind must tell them apart).
    for source, extra in (("aj_loop.c", []), (f"{name}.c", []), ("driver.c", ["-fno-ipa-icf"])):
        subprocess.run(["gcc", *flags, *extra, "-c", source], cwd=src, check=True, capture_output=True, text=True)
    subprocess.run(["gcc", "-o", "driver", "driver.o", "aj_loop.o", f"{name}.o", "-lm"], cwd=src, check=True,
                   capture_output=True, text=True)

    def total(func):
        out = src / f"cg_{func}.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--toggle-collect={func}", f"--callgrind-out-file={out}",
                        "./driver"], cwd=src, check=True, capture_output=True, text=True)
        return int(re.search(r"^summary:\s+(\d+)", out.read_text(), re.MULTILINE).group(1))

    n_busy = int(busy.sum())
    busy_total, quiet_total = total("step_busy"), total("step_quiet")
    return (busy_total + quiet_total) / len(inputs), busy_total / max(n_busy, 1)


def _target_count(target, controller: str, inputs, busy) -> dict:
    """Emulated Cortex-M4F ``aj_step`` instructions and cycle estimate per step of the loaded build
    ``target`` on ``inputs``: the mean over every sample and over the ``busy`` ones."""
    import numpy as np

    from firmware_sim.ecu.arm_emulator import ArmLoop

    loop = ArmLoop(target, controller, count=True)
    state = loop.init(1, inputs[0, 2], inputs[0, 3], inputs[0, 4])
    for row in inputs:
        _, state = loop.step(state, *([x] for x in row))
    ins = np.array([c.instructions for c in loop.counts], dtype=float)
    cyc = np.array([c.cycles for c in loop.counts], dtype=float)
    return {"instructions": float(ins.mean()), "instructions_busy": float(ins[busy].mean()),
            "cycles": float(cyc.mean()), "cycles_busy": float(cyc[busy].mean())}


def _targets(law_files: dict, rl_files: dict, name: str, folder: Path):
    """The two builds cross-compiled and loaded in the emulator: ``(rate limiter, law)``."""
    from firmware_sim.ecu.arm_emulator import ArmTarget
    from firmware_sim.ecu.build import c_sources
    from firmware_sim.ecu.cross_build import cross_build

    return tuple(ArmTarget(cross_build({**files, **c_sources()}, name, "float", workdir=folder))
                 for files in (rl_files, law_files))


def main(argv=None) -> int:
    from calib.config import load_config
    from codegen.render import render_map
    from firmware_sim.evaluation.map_checks import designed_map

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["tip_in_80", "thesis"])
    ap.add_argument("--controller", nargs="+", default=["ff", "empc", "empc_lash"])
    ap.add_argument("--no-target", action="store_true", help="skip the emulated Cortex-M4F counts")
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
    work = tempfile.TemporaryDirectory()
    targets = None if args.no_target else _targets(law_files, rl_files, config.name, Path(work.name))
    print("| scenario | controller | samples (busy) | rate limiter [instr/step] | optimal law [instr/step] | more "
          "| busy samples: rate limiter / law / more | goal <= +60 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for scenario in args.scenario:
        for ctl in args.controller:
            inputs, busy = _inputs(dataset, scenario, ctl)
            with tempfile.TemporaryDirectory() as tmp:
                rl, rl_busy = _count(rl_files, config.name, ctl, inputs, busy, Path(tmp))
                law, law_busy = _count(law_files, config.name, ctl, inputs, busy, Path(tmp))
            more, more_busy = law - rl, law_busy - rl_busy
            rows.append({"scenario": scenario, "controller": ctl, "samples": len(inputs), "busy": int(busy.sum()),
                         "rate_limiter": rl, "law": law, "more": more, "rate_limiter_busy": rl_busy,
                         "law_busy": law_busy, "more_busy": more_busy})
            if targets is not None:
                m4 = [_target_count(t, ctl, inputs, busy) for t in targets]
                rows[-1]["cortex_m4f"] = {"rate_limiter": m4[0], "law": m4[1]}
            print(f"| {scenario} | {ctl} | {len(inputs)} ({int(busy.sum())}) | {rl:.1f} | {law:.1f} | {more:+.1f} | "
                  f"{rl_busy:.1f} / {law_busy:.1f} / {more_busy:+.1f} | mean: {'met' if more <= 60 else 'NOT met'}, "
                  f"busy: {'met' if more_busy <= 60 else 'NOT met'} |")
    if targets is not None:
        print("\n| scenario | controller | Cortex-M4F rate limiter [instr/step] | law | more | busy: rate limiter / "
              "law / more | cycles (estimate): rate limiter / law |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for r in rows:
            a, b = r["cortex_m4f"]["rate_limiter"], r["cortex_m4f"]["law"]
            print(f"| {r['scenario']} | {r['controller']} | {a['instructions']:.1f} | {b['instructions']:.1f} | "
                  f"{b['instructions'] - a['instructions']:+.1f} | {a['instructions_busy']:.1f} / "
                  f"{b['instructions_busy']:.1f} / {b['instructions_busy'] - a['instructions_busy']:+.1f} | "
                  f"{a['cycles']:.1f} / {b['cycles']:.1f} |")
    work.cleanup()
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
