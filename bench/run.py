"""Speed measurements, printed as a table of ratios measured in one run.

    python -m bench.run [--quick] [--json FILE] [--only NAME ...]

Not run in CI except as a smoke test (``--quick``, tiny sizes). Every row
gives our figure, the comparison figure measured in the same run, and the
ratio between them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from calib.config import load_config, parse_config


def _best_of(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_sweep(quick: bool) -> list[dict]:
    """Vectorised sweep vs a per-point loop of single-point designs."""
    from calib.design import design_point
    from calib.sweep import sweep

    n = 8 if quick else 100
    data = load_config().model_dump()
    data["grid"] = {"mass": {"start": 1650.0, "stop": 3150.0, "count": n},
                    "gear_ratio": {"start": 6.5, "stop": 12.0, "count": n}}
    cfg = parse_config(data)
    t_vec = _best_of(lambda: sweep(cfg), 1 if quick else 3)
    masses, gears = cfg.grid.mass_values(), cfg.grid.gear_values()

    def loop():
        for m in masses:
            for i in gears:
                design_point(cfg, m, i)

    t_loop = _best_of(loop, 1)
    return [{
        "name": "sweep",
        "what": f"{n}x{n} grid (Np 30, Nc 10, observer, LQR, verification)",
        "ours": t_vec, "ours_label": "vectorised sweep, s",
        "reference": t_loop, "reference_label": "per-point design loop (no midpoint check), s",
        "ratio": t_loop / t_vec,
    }]


def bench_plant(quick: bool) -> list[dict]:
    """Closed-loop thesis scenario: exact-step plant vs solve_ivp; a batch of vehicles."""
    from calib.sweep import map_dataset, sweep
    from firmware_sim.simulate import scenario_plant, simulate
    from firmware_sim.spec_loop import SpecLoop
    from firmware_sim.ivp_oracle import IvpPlant
    from firmware_sim.plant import HybridPlant, PlantParams
    from firmware_sim.scenario import load_scenario

    cfg = load_config()
    tables = map_dataset(sweep(cfg)).tables("empc")
    sc = load_scenario("tip_in_80" if quick else "thesis")
    one = scenario_plant(cfg, sc).params
    t_ours = _best_of(lambda: simulate(sc, SpecLoop(tables, "empc"), HybridPlant(one, cfg.controller.ts)),
                      1 if quick else 3)
    t_ivp = _best_of(lambda: simulate(sc, SpecLoop(tables, "empc"), IvpPlant(one, cfg.controller.ts)), 1)
    n = 20 if quick else 1000
    rng = np.random.default_rng(0)
    params = PlantParams.from_config(cfg, mass=rng.uniform(1650.0, 3150.0, n),
                                     k=cfg.vehicle.k * rng.uniform(0.8, 1.2, n),
                                     c=cfg.vehicle.c * rng.uniform(0.8, 1.2, n))
    t_batch = _best_of(lambda: simulate(sc, SpecLoop(tables, "empc"), HybridPlant(params, cfg.controller.ts)), 1)
    return [
        {"name": "plant", "what": f"{sc.name} scenario ({sc.duration:g} s), FF+eMPC, Python loop, one vehicle",
         "ours": t_ours, "ours_label": "exact-step hybrid plant, s",
         "reference": t_ivp, "reference_label": "solve_ivp DOP853 rtol 1e-10 with events, s",
         "ratio": t_ivp / t_ours},
        {"name": "batch", "what": f"{sc.name} scenario, {n} vehicles (mass, k, c spread) in one batch",
         "ours": t_batch, "ours_label": f"batch of {n}, s",
         "reference": t_ours * n, "reference_label": f"{n} x one-vehicle run, s",
         "ratio": t_ours * n / t_batch},
    ]


def _c_bench_build(folder):
    """Build bench/c_step.c with the loop and the default map; return the exe path."""
    import shutil
    import subprocess
    from pathlib import Path

    from calib.sweep import map_dataset, sweep
    from codegen.render import render_map
    from firmware_sim.build import CFLAGS, stage_sources

    files = render_map(map_dataset(sweep(load_config())))
    src = stage_sources(files, folder)
    shutil.copy(Path(__file__).with_name("c_step.c"), src / "c_step.c")
    flags = [f for f in CFLAGS if f not in ("-fPIC", "-Wmissing-prototypes")]
    subprocess.run(["gcc", *flags, "-o", "c_step", "c_step.c", "aj_loop.c", "thesis_van.c", "-lm"],
                   cwd=src, check=True, capture_output=True, text=True)
    for name in ("aj_loop.c", "thesis_van.c"):
        subprocess.run(["gcc", *CFLAGS, "-c", name], cwd=src, check=True, capture_output=True, text=True)
    return src


def _section_sizes(obj):
    import subprocess

    out = subprocess.run(["size", "-A", str(obj)], check=True, capture_output=True, text=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith((".text", ".rodata", ".data.rel.ro")):
            key = ".rodata" if parts[0].startswith((".rodata", ".data.rel.ro")) else ".text"
            sizes[key] = sizes.get(key, 0) + int(parts[1])
    return sizes


def bench_cstep(quick: bool) -> list[dict]:
    """C step: callgrind instructions, ns per step; vs the Python reference loop; sizes."""
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    from calib.sweep import map_dataset, sweep
    from firmware_sim.spec_loop import SpecLoop

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        src = _c_bench_build(tmp)
        exe = str(src / "c_step")
        n_timed = 20000 if quick else 20_000_000
        ns = min(float(subprocess.run([exe, str(n_timed), "timed"], check=True, capture_output=True,
                                      text=True).stdout.split()[1]) for _ in range(1 if quick else 3))
        # Python reference loop, one vehicle, same kind of inputs.
        ref = SpecLoop(map_dataset(sweep(load_config())).tables(), "empc")
        st = ref.init(1, 10.0, 1800.0, 8.658)
        n_py = 300 if quick else 5000
        t0 = time.perf_counter()
        for k in range(n_py):
            ph = k % 1000
            w, g = 20.0 + 0.001 * ph, 7.9 + 0.0005 * ph
            _, st = ref.step(st, [g * w], [w], [80.0 if ph < 500 else -20.0], [1700.0 + ph], [g])
        py_ns = (time.perf_counter() - t0) / n_py * 1e9
        rows.append({"name": "cstep", "what": "one ECU step incl. interpolation (float, -O2), wall clock",
                     "ours": ns, "ours_label": "C aj_step, ns/step",
                     "reference": py_ns, "reference_label": "Python float64 reference loop, ns/step",
                     "ratio": py_ns / ns})
        rows.extend(_impc_rows(ns, quick))
        if shutil.which("valgrind"):
            # Count only inside aj_step (and what it calls): the driver is excluded.
            n_cg = 2000
            out_file = Path(tmp) / "cg.out"
            subprocess.run(["valgrind", "--tool=callgrind", "--toggle-collect=aj_step",
                            f"--callgrind-out-file={out_file}", exe, str(n_cg)],
                           check=True, capture_output=True, text=True)
            summary = [l for l in out_file.read_text().splitlines() if l.startswith(("summary:", "totals:"))]
            per_step = int(summary[-1].split()[1]) / n_cg
            rows.append({"name": "callgrind", "what": "instructions per aj_step, float build, x86-64 -O2 (goal <= 300)",
                         "ours": per_step, "ours_label": "instructions/step (callgrind, aj_step inclusive)",
                         "reference": 300.0, "reference_label": "goal",
                         "ratio": 300.0 / per_step})
        sizes = {name: _section_sizes(src / f"{name}.o") for name in ("aj_loop", "thesis_van")}
        ctx_bytes = _ctx_size(src)
        rows.append({"name": "size", "what": (
            f"aj_loop.o .text {sizes['aj_loop'].get('.text', 0)} B, .rodata {sizes['aj_loop'].get('.rodata', 0)} B; "
            f"thesis_van.o .text {sizes['thesis_van'].get('.text', 0)} B, .rodata {sizes['thesis_van'].get('.rodata', 0)} B; "
            f"RAM: aj_ctx_t {ctx_bytes} B"),
            "ours": float(sizes["thesis_van"].get(".rodata", 0)), "ours_label": "map .rodata, B",
            "reference": float(sizes["aj_loop"].get(".text", 0)), "reference_label": "loop .text, B",
            "ratio": float(sizes["aj_loop"].get(".text", 0)) / max(1.0, float(sizes["thesis_van"].get(".rodata", 0)))})
    return rows


def _impc_rows(c_ns, quick):
    """The same QP solved online (CasADi + qpOASES), per control step, vs the C step."""
    from calib.design import design_point
    from firmware_sim.impc import ImplicitMpc

    cfg = load_config()
    c, m = cfg.controller, cfg.motor
    d = design_point(cfg)
    rng = np.random.default_rng(0)
    n = 50 if quick else 2000
    cases = [(rng.normal(size=2) * [0.05, 1.0], rng.uniform(-240, 240), rng.normal() * 20) for _ in range(n)]
    rows = []
    for label, limits in (("unconstrained", None), ("motor limits as constraints", (m.torque_min, m.torque_max))):
        mpc = ImplicitMpc(c.Np, c.Nc, c.Q, c.R, limits)
        t0 = time.perf_counter()
        for x, dd, up in cases:
            mpc.first_move(d.A, d.B, d.F0, x, dd, up)
        ns = (time.perf_counter() - t0) / n * 1e9
        rows.append({"name": "impc", "what": f"implicit MPC, same QP (Np {c.Np}, Nc {c.Nc}), {label}, qpOASES via CasADi",
                     "ours": c_ns, "ours_label": "C eMPC step, ns",
                     "reference": ns, "reference_label": "one QP solve per step, ns", "ratio": ns / c_ns})
    return rows


def _ctx_size(src):
    import subprocess

    (src / "ctx_size.c").write_text('#include <stdio.h>\n#include "aj_loop.h"\n'
                                    'int main(void) { printf("%u\\n", (unsigned)sizeof(aj_ctx_t)); return 0; }\n')
    subprocess.run(["gcc", "-std=c99", "-o", "ctx_size", "ctx_size.c"], cwd=src, check=True, capture_output=True)
    return int(subprocess.run([str(src / "ctx_size")], check=True, capture_output=True, text=True).stdout)


BENCHES = {"sweep": bench_sweep, "plant": bench_plant, "cstep": bench_cstep}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke test)")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--only", nargs="+", choices=sorted(BENCHES), help="run only these")
    args = p.parse_args(argv)
    rows = []
    for name in args.only or list(BENCHES):
        rows.extend(BENCHES[name](args.quick))
    for r in rows:
        print(f"{r['name']:<8} {r['what']}\n         ours {r['ours']:.4g} ({r['ours_label']})  vs  "
              f"{r['reference']:.4g} ({r['reference_label']})  ratio {r['ratio']:.1f}x")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
