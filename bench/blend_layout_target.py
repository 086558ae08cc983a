"""The map layout measured on the target: the corner blend of aj_step for packed records and for contiguous tables.

Issue 25 asks whether the tables can be stored as one contiguous
``[mass][gear]`` table per quantity (what an A2L ``CHARACTERISTIC MAP`` over
``COM_AXIS`` axes describes) instead of the packed ``aj_point_t`` record of
16 floats per grid point. The only code of ``aj_step`` that depends on the
layout is the corner blend of ``aj_interpolate`` (it blends the four corner
records into a local record; everything after reads that local), so the
layouts are compared on that blend, optimised alike (one index computation,
the four weights once; ``bench/blend_layout.c``: ``blend_aos`` one 16-wide
blend, ``blend_soa`` one 4-corner gather per field, all 16 fields):

* Cortex-M4F, ``-Os`` and the bundle's flags, built with arm-none-eabi-gcc
  and run on the emulated target (unicorn; the project's cycle estimate),
  instructions per call, mean and max over the 1000 calls of the C file's
  own ``main`` (indices ``k % 10``, ``k % 5``);
* x86-64 ``-O2`` (callgrind), per call.

Beside them, ``aj_step`` itself on the emulated target with the packed
layout (FF + eMPC and ``empc_lash`` on the closed-loop sequence of
``bench/qp_peers.py``, as ``python -m bench.run --only armstep``), and what
it becomes with contiguous tables: that minus the packed blend plus the
contiguous one.

    python bench/blend_layout_target.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

CALLS = 1000


def target_blend(folder: Path) -> dict:
    """Instructions and estimated cycles per call of each blend on the emulated Cortex-M4F."""
    from firmware_sim.ecu.arm_emulator import ArmTarget
    from firmware_sim.ecu.build import REQUIRED_CFLAGS
    from firmware_sim.ecu.cross_build import CORTEX_M4F, TargetBuild, arm_gcc

    elf = folder / "blend_m4f.elf"
    flags = (*CORTEX_M4F, "-Os", *REQUIRED_CFLAGS)
    subprocess.run([arm_gcc(), *flags, "-DBLEND_NO_MAIN", "-nostartfiles", "-Wl,--gc-sections", "-Wl,-e,blend_aos",
                    "-Wl,--undefined=blend_soa", str(HERE / "blend_layout.c"), "-o", str(elf)],
                   check=True, capture_output=True, text=True)
    target = ArmTarget(TargetBuild(folder=folder, map_name="blend", objects={}, elf=elf, flags=flags))
    dst = target.alloc(64)
    out = {"flags": " ".join(flags)}
    for fn in ("blend_aos", "blend_soa"):
        counts = [target.call(fn, ints=(k % 10, k % 5, dst), floats=(0.3, 0.6), count=True)[1] for k in range(CALLS)]
        ins = [c.instructions for c in counts]
        out[fn] = {"instructions_mean": float(np.mean(ins)), "instructions_max": int(max(ins)),
                   "cycles_mean": float(np.mean([c.cycles for c in counts]))}
    return out


def x86_blend(folder: Path) -> dict:
    """Instructions per call of each blend, x86-64 -O2, callgrind (None without valgrind)."""
    sys.path.insert(0, str(HERE))
    from bench.run import _callgrind_total

    exe = folder / "blend_x86"
    subprocess.run(["gcc", "-O2", "-std=c99", "-ffp-contract=off", "-o", str(exe), str(HERE / "blend_layout.c")],
                   check=True, capture_output=True, text=True)
    aos, soa = _callgrind_total([str(exe)], "blend_aos"), _callgrind_total([str(exe), "soa"], "blend_soa")
    return {"blend_aos": None if aos is None else aos / CALLS, "blend_soa": None if soa is None else soa / CALLS}


def target_step(folder: Path) -> dict:
    """aj_step on the emulated Cortex-M4F with today's packed layout: FF + eMPC and empc_lash."""
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep
    from codegen.render import render_map
    from firmware_sim.ecu.arm_emulator import ArmLoop, ArmTarget
    from firmware_sim.ecu.build import c_sources
    from firmware_sim.ecu.cross_build import cross_build

    sys.path.insert(0, str(HERE))
    from bench.run import _qp_peers

    cfg = load_config()
    seq = _qp_peers().closed_loop_sequence(cfg)
    build = cross_build({**render_map(map_dataset(sweep(cfg))), **c_sources()}, cfg.name, workdir=folder)
    target = ArmTarget(build)
    out = {}
    for ctl in ("empc", "empc_lash"):
        loop = ArmLoop(target, ctl, count=True)
        state = loop.init(1, seq.initial_request, seq.mass, seq.gear)
        for w_m, w_w, req, mass, gear in seq.inputs.astype(np.float32):
            _, state = loop.step(state, [w_m], [w_w], [req], [mass], [gear])
        ins = [c.instructions for c in loop.counts]
        out[ctl] = {"instructions_mean": float(np.mean(ins)), "instructions_max": int(max(ins)), "steps": len(ins)}
    return out


def measure() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        res = {"target_blend": target_blend(tmp), "x86_blend": x86_blend(tmp), "target_step": target_step(tmp)}
    tb = res["target_blend"]
    delta_mean = tb["blend_soa"]["instructions_mean"] - tb["blend_aos"]["instructions_mean"]
    delta_max = tb["blend_soa"]["instructions_max"] - tb["blend_aos"]["instructions_max"]
    res["contiguous_step"] = {ctl: {"instructions_mean": s["instructions_mean"] + delta_mean,
                                    "instructions_max": s["instructions_max"] + delta_max,
                                    "increase_pct": 100 * delta_mean / s["instructions_mean"]}
                              for ctl, s in res["target_step"].items()}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    r = measure()
    tb, xb = r["target_blend"], r["x86_blend"]
    print("corner blend per call        packed (aj_point_t)     contiguous tables")
    print(f"  Cortex-M4F -Os, emulated    {tb['blend_aos']['instructions_mean']:6.1f} (max {tb['blend_aos']['instructions_max']})"
          f"          {tb['blend_soa']['instructions_mean']:6.1f} (max {tb['blend_soa']['instructions_max']})  instructions")
    print(f"                              {tb['blend_aos']['cycles_mean']:6.1f}                  "
          f"{tb['blend_soa']['cycles_mean']:6.1f}  est. cycles")
    if xb["blend_aos"] is not None:
        print(f"  x86-64 -O2, callgrind       {xb['blend_aos']:6.1f}                  {xb['blend_soa']:6.1f}  instructions")
    for ctl, s in r["target_step"].items():
        c = r["contiguous_step"][ctl]
        print(f"aj_step {ctl:9s} on the M4F: packed {s['instructions_mean']:.1f} mean / {s['instructions_max']} max; "
              f"contiguous {c['instructions_mean']:.1f} / {c['instructions_max']} ({c['increase_pct']:+.1f} %)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
