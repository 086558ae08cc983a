"""Speed and memory measurements, printed as a table of ratios measured in one run.

    python -m bench.run [--quick] [--json FILE] [--only NAME ...]

Not run in CI except as a smoke test (``--quick``, tiny sizes). Every row
gives our figure and the comparison figure measured in the same run, the
same way: the same number of repetitions and the same statistics (median and
minimum of the runs), and for C code the callgrind instruction count per
step beside the wall time (instruction counts do not move with machine load;
wall times do). A row whose comparison cannot be built on this machine says
why instead of giving figures.

Rows are built with :func:`row` from two :class:`Measure` s; a bench is a
function ``bench(quick) -> list[dict]`` registered in :data:`BENCHES`.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from calib.config import load_config, parse_config

HERE = Path(__file__).resolve().parent


@dataclass
class Measure:
    """One side of a row.

    Attributes
    ----------
    label : str
    runs : list of float
        Every repetition's figure (in ``unit``); empty when unavailable.
    unit : str
    instr : float, optional
        Callgrind instructions per step (C code only).
    unavailable : str
        Why there are no figures ("" when there are).
    """

    label: str
    runs: list = field(default_factory=list)
    unit: str = "s"
    instr: Optional[float] = None
    unavailable: str = ""

    @property
    def median(self):
        return float(statistics.median(self.runs)) if self.runs else None

    @property
    def min(self):
        return float(min(self.runs)) if self.runs else None


def row(name: str, what: str, ours: Measure, ref: Measure) -> dict:
    """A table row: both sides' median and min, instructions, and ratios ref/ours."""
    r = {"name": name, "what": what, "unit": ours.unit,
         "ours_label": ours.label, "ours": ours.median, "ours_min": ours.min, "ours_instr": ours.instr,
         "ours_runs": len(ours.runs),
         "reference_label": ref.label, "reference": ref.median, "reference_min": ref.min,
         "reference_instr": ref.instr, "reference_runs": len(ref.runs), "reference_unit": ref.unit,
         "unavailable": ours.unavailable or ref.unavailable}
    ok = not r["unavailable"]
    r["ratio"] = ref.median / ours.median if ok else None
    r["ratio_min"] = ref.min / ours.min if ok else None
    r["instr_ratio"] = ref.instr / ours.instr if ok and ref.instr and ours.instr else None
    r["goal"] = None
    return r


def goal_row(name: str, what: str, ours: Measure, goal: float) -> dict:
    """A row checked against a goal (an upper bound in ``ours.unit``), not a
    measured comparison: no ratio, ``goal`` and ``goal_met`` instead."""
    r = row(name, what, ours, Measure("goal", unit=ours.unit, unavailable="a goal, not a measurement"))
    r.update(unavailable=ours.unavailable, goal=goal, goal_met=None if ours.median is None else ours.median <= goal)
    return r


def _repeat(fn, repeat):
    """Wall time (s) of each of ``repeat`` calls of ``fn``."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


# ----- Python-side rows -------------------------------------------------------------------------

def bench_sweep(quick: bool) -> list[dict]:
    """Vectorised sweep vs a per-point loop of single-point designs."""
    from calib.design import design_point
    from calib.sweep import sweep

    n = 8 if quick else 100
    reps = 1 if quick else 3
    data = load_config().model_dump()
    data["grid"] = {"mass": {"start": 1650.0, "stop": 3150.0, "count": n},
                    "gear_ratio": {"start": 6.5, "stop": 12.0, "count": n}}
    cfg = parse_config(data)
    masses, gears = cfg.grid.mass_values(), cfg.grid.gear_values()

    def loop():
        for m in masses:
            for i in gears:
                design_point(cfg, m, i)

    # Interleaved, so both sides see the same machine load.
    t_vec, t_loop = [], []
    for _ in range(reps):
        t_vec += _repeat(lambda: sweep(cfg), 1)
        t_loop += _repeat(loop, 1)
    return [row("sweep", f"{n}x{n} grid (Np 30, Nc 10, observer, LQR, verification)",
                Measure("vectorised sweep", t_vec), Measure("per-point design loop (no midpoint check)", t_loop))]


def bench_plant(quick: bool) -> list[dict]:
    """Closed-loop thesis scenario: exact-step plant vs solve_ivp; a batch of vehicles; memory."""
    from calib.sweep import map_dataset, sweep
    from firmware_sim.vehicle.ivp_oracle import IvpPlant
    from firmware_sim.vehicle.plant import HybridPlant
    from firmware_sim.vehicle.scenario import load_scenario
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.vehicle.vehicle_batch import spread_batch

    cfg = load_config()
    tables = map_dataset(sweep(cfg)).tables("empc")
    name = "tip_in_80" if quick else "thesis"
    sc = load_scenario(name)
    reps = 1 if quick else 3
    one = scenario_plant(cfg, sc).params
    ts = cfg.controller.ts
    t_ours, t_ivp = [], []
    for _ in range(reps):
        t_ours += _repeat(lambda: simulate(sc, SpecLoop(tables, "empc"), HybridPlant(one, ts)), 1)
        t_ivp += _repeat(lambda: simulate(sc, SpecLoop(tables, "empc"), IvpPlant(one, ts)), 1)
    n = 20 if quick else 1000
    params = spread_batch(cfg, n)
    # The batch's peak memory is the memory row's business: its trajectories are dropped here.
    t_batch = _repeat(lambda: simulate(sc, SpecLoop(tables, "empc"), HybridPlant(params, ts)), reps)
    rows = [
        row("plant", f"{sc.name} scenario ({sc.duration:g} s), FF+eMPC, Python loop, one vehicle",
            Measure("exact-step hybrid plant", t_ours), Measure("solve_ivp DOP853 rtol 1e-10 with events", t_ivp)),
        row("batch", f"{sc.name} scenario, {n} vehicles (mass, k, c spread) in one batch",
            Measure(f"batch of {n}", t_batch), Measure(f"{n} x one-vehicle run", [t * n for t in t_ours])),
    ]
    return rows + _memory_rows(quick, name)


def _memory_rows(quick, scenario):
    """Peak RSS per vehicle: metrics-only batch vs whole trajectories (fresh processes)."""
    n_full, n_metrics = (20, 20) if quick else (100, 1000)

    def measure(mode, n):
        out = subprocess.run([sys.executable, str(HERE / "batch_memory.py"), mode, str(n), scenario],
                             check=True, capture_output=True, text=True).stdout.split()
        return float(out[1]), float(out[out.index("wall_s") + 1])

    mib_m, wall_m = measure("metrics", n_metrics)
    mib_f, wall_f = measure("full", n_full)
    return [
        row("memory", f"{scenario} scenario, FF+eMPC batch: peak RSS over the pre-run RSS, per vehicle "
                      f"(python bench/batch_memory.py {{metrics {n_metrics},full {n_full}}} {scenario}; goal <= 0.1 MiB; "
                      f"wall time per vehicle {wall_m / n_metrics * 1e3:.3g} ms / {wall_f / n_full * 1e3:.3g} ms)",
            Measure(f"metrics-only batch of {n_metrics} (simulate_metrics)", [mib_m], unit="MiB/vehicle"),
            Measure(f"whole trajectories, batch of {n_full} (simulate + event_metrics)", [mib_f],
                    unit="MiB/vehicle")),
    ]


# ----- C rows -----------------------------------------------------------------------------------

def _timed_ns(exe, mode, n, reps, eps=1e-6, check=0):
    out = []
    for _ in range(reps):
        text = subprocess.run([str(exe), *_qp_peers().driver_args(mode, n, "timed", eps, check)], check=True,
                              capture_output=True, text=True).stdout
        out.append(float(text.split()[1]))
    return out


def _osqp_iterations(exe, mode, n, eps, check):
    """(mean, max) OSQP iterations per solve over ``n`` steps of ``c_step MODE``."""
    err = subprocess.run([str(exe), *_qp_peers().driver_args(mode, n, "run", eps, check)], check=True,
                         capture_output=True, text=True).stderr.split()
    i = err.index("iterations")
    return float(err[i + 1]), int(err[i + 2])


def _callgrind(exe, mode, func, n, eps=1e-6, check=0):
    """Instructions per step of ``func`` (inclusive) over ``n`` steps, or None without valgrind."""
    import shutil
    import tempfile

    if shutil.which("valgrind") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        out_file = Path(tmp) / "cg.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--toggle-collect={func}",
                        f"--callgrind-out-file={out_file}", str(exe),
                        *_qp_peers().driver_args(mode, n, "run", eps, check)],
                       check=True, capture_output=True, text=True)
        summary = [line for line in out_file.read_text().splitlines() if line.startswith(("summary:", "totals:"))]
    return int(summary[-1].split()[1]) / n


def _section_sizes(obj):
    out = subprocess.run(["size", "-A", str(obj)], check=True, capture_output=True, text=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith((".text", ".rodata", ".data.rel.ro")):
            key = ".rodata" if parts[0].startswith((".rodata", ".data.rel.ro")) else ".text"
            sizes[key] = sizes.get(key, 0) + int(parts[1])
    return sizes


def _ctx_size(src):
    (src / "ctx_size.c").write_text('#include <stdio.h>\n#include "aj_loop.h"\n'
                                    'int main(void) { printf("%u\\n", (unsigned)sizeof(aj_ctx_t)); return 0; }\n')
    subprocess.run(["gcc", "-std=c99", "-o", "ctx_size", "ctx_size.c"], cwd=src, check=True, capture_output=True)
    return int(subprocess.run([str(src / "ctx_size")], check=True, capture_output=True, text=True).stdout)


@functools.lru_cache(maxsize=None)
def _qp_peers():
    """bench/qp_peers.py, loaded from its file (bench/ is not an installed package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_qp_peers", HERE / "qp_peers.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def bench_cstep(quick: bool) -> list[dict]:
    """C step vs the Python reference loop, vs its online-QP peers in the same driver, sizes."""
    import tempfile

    from calib.design import design_point
    from calib.sweep import map_dataset, sweep
    from firmware_sim.peers.impc import ImplicitMpc
    from firmware_sim.ecu.spec_loop import SpecLoop

    qp_mod = _qp_peers()
    cfg = load_config()
    # Every C row runs the same consecutive samples of one closed-loop run, in order.
    seq = qp_mod.closed_loop_sequence(cfg)
    n_seq = len(seq.states)
    reps = 1 if quick else 5
    n_fast = 20_000 if quick else 2_000_000   # steps per timed run: aj_step, law, Cholesky
    n_qp = 100 if quick else n_seq             # steps per timed run: OSQP (one pass over the sequence)
    n_cg = n_seq                               # steps counted by callgrind (one pass)
    n_cg_qp = 100 if quick else n_seq
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        exe, osqp_missing = qp_mod.build_driver(Path(tmp), seq=seq)
        src = exe.parent
        aj = Measure("C aj_step, float -O2", _timed_ns(exe, "aj", n_fast, reps), "ns/step",
                     _callgrind(exe, "aj", "aj_step", n_cg))

        # Python reference loop, one vehicle, the same closed-loop inputs, same repetitions.
        ref = SpecLoop(map_dataset(sweep(cfg)).tables(), "empc")
        n_py = 300 if quick else n_seq

        def py_loop():
            st = ref.init(1, seq.initial_request, seq.mass, seq.gear)
            for w_m, w_w, req, mass, gear in seq.inputs[:n_py]:
                _, st = ref.step(st, [w_m], [w_w], [req], [mass], [gear])

        py = Measure("Python float64 reference loop", [t / n_py * 1e9 for t in _repeat(py_loop, reps)], "ns/step")
        rows.append(row("cstep", f"one ECU step incl. interpolation (float, -O2), wall clock, on the closed-loop "
                                 f"sequence ({n_seq} consecutive samples)", aj, py))
        if aj.instr is not None:
            rows.append(goal_row("callgrind", "instructions per aj_step, float build, x86-64 -O2, "
                                              "on the closed-loop sequence",
                                 Measure("instructions/step (callgrind, aj_step inclusive)", [aj.instr], "instr"),
                                 300.0))
            lash = _callgrind(exe, "lash", "aj_step", n_cg)
            rows.append(goal_row("callgrind_lash", "instructions per aj_step with AJ_CTRL_LASH (empc_lash: mode "
                                                   "estimator + traversal law), same sequence",
                                 Measure("instructions/step (callgrind, aj_step inclusive)", [lash], "instr"),
                                 450.0))

        # The QP and its reference first moves.
        d = design_point(cfg)
        qp = qp_mod.condensed_qp(cfg, d.A, d.B, d.F0)
        cases = seq.states
        c32 = cases.astype(np.float32).astype(float)  # the driver's inputs are float
        closed = np.array([qp.first_move(c[:2], c[2], c[3]) for c in c32])
        law_err = float(np.abs(qp_mod.first_moves(exe, "law", len(cases)) - closed).max())
        chol_err = float(np.abs(qp_mod.first_moves(exe, "chol", len(cases)) - closed).max())
        rows.append(row("law", f"explicit first move with fixed gains, no map interpolation "
                               f"(float; within {law_err:.2g} N m of the float64 closed form)",
                        aj, Measure("explicit law alone", _timed_ns(exe, "law", n_fast, reps), "ns/step",
                                    _callgrind(exe, "law", "peer_law", n_cg))))
        rows.append(row("chol", f"unconstrained QP (Nc {cfg.controller.Nc}) solved online in C with its cached "
                                f"Cholesky factor (float; within {chol_err:.2g} N m)",
                        aj, Measure("cached-Cholesky QP solve", _timed_ns(exe, "chol", n_fast, reps), "ns/step",
                                    _callgrind(exe, "chol", "peer_chol", n_cg))))

        # qpOASES with the limits, exact active set, as the constrained reference.
        limits = (cfg.motor.torque_min, cfg.motor.torque_max)
        c_impc = ImplicitMpc(cfg.controller.Np, cfg.controller.Nc, cfg.controller.Q, cfg.controller.R, limits)
        constrained = np.array([c_impc.first_move(d.A, d.B, d.F0, c[:2], c[2], c[3]) for c in c32])
        active = float(np.mean(np.abs(constrained - closed) > 1e-9))
        osqp_modes = (("osqp_u", "unconstrained", False), ("osqp_c", "motor limits", True),
                      ("osqp_u_mat", "unconstrained, P re-sent every step", False),
                      ("osqp_c_mat", "motor limits, P and A re-sent every step", True))
        if osqp_missing:
            for mode, label, _ in osqp_modes:
                rows.append(row(mode, f"OSQP generated C, {label}", aj,
                                Measure("OSQP embedded solve", unit="ns/step", unavailable=osqp_missing)))
        else:
            refs = {m: (constrained if con else closed) for m, _, con in osqp_modes}

            def seconds(check, eps):
                # Fastest of 3 passes over the sequence, all four modes (a tuning probe).
                return sum(min(_timed_ns(exe, m, n_qp, 3, eps, check)) for m in refs)

            check, eps, errors = qp_mod.tune_osqp(exe, refs, law_err, seconds)
            ladder = ", ".join(f"{e:g}" for e in qp_mod.EPS_LADDER)
            checks = ", ".join(str(c) for c in qp_mod.CHECK_LADDER)
            if max(errors.values()) <= law_err:
                how = f"loosest of {ladder} with every first move within the float law's {law_err:.2g} N m"
            else:
                how = f"tightest of {ladder}; none reaches the float law's {law_err:.2g} N m"
            for mode, label, con in osqp_modes:
                where = f"; limits active in {100 * active:.1f} % of the states" if con else ""
                it_mean, it_max = _osqp_iterations(exe, mode, n_qp, eps, check)
                rows.append(row(mode, (
                    f"OSQP {qp_mod.osqp_version()} generated C (embedded mode 2), {label}, eps_abs = eps_rel = "
                    f"{eps:g} ({how} of the exact QP solution: {errors[mode]:.2g} N m), check_termination "
                    f"{check} (of {checks}, with its own tolerance, the fastest on the sequence){where}; "
                    f"warm-started from the previous sample: {it_mean:.3g} iterations per solve on average, "
                    f"{it_max} at most"),
                    aj, Measure("OSQP embedded solve", _timed_ns(exe, mode, n_qp, reps, eps, check), "ns/step",
                                _callgrind(exe, mode, "peer_osqp", n_cg_qp, eps, check))))

        # The same QP through CasADi from Python: a call from Python, not a compiled solver.
        n_impc = 50 if quick else len(cases)
        for label, lim in (("unconstrained", None), ("motor limits as constraints", limits)):
            mpc = c_impc if lim is not None else ImplicitMpc(cfg.controller.Np, cfg.controller.Nc,
                                                             cfg.controller.Q, cfg.controller.R, None)

            def solve_all(mpc=mpc):
                for c in c32[:n_impc]:
                    mpc.first_move(d.A, d.B, d.F0, c[:2], c[2], c[3])

            rows.append(row("impc_c" if lim else "impc_u", f"same QP (Np {cfg.controller.Np}, Nc {cfg.controller.Nc}), {label}, "
                                    f"qpOASES called from Python through CasADi", aj,
                            Measure("one qpOASES solve called from Python",
                                    [t / n_impc * 1e9 for t in _repeat(solve_all, reps)], "ns/step")))

        sizes = {name: _section_sizes(src / f"{name}.o") for name in ("aj_loop", "thesis_van")}
        ctx_bytes = _ctx_size(src)
        rows.append(row("size", (
            f"aj_loop.o .text {sizes['aj_loop'].get('.text', 0)} B, .rodata {sizes['aj_loop'].get('.rodata', 0)} B; "
            f"thesis_van.o .text {sizes['thesis_van'].get('.text', 0)} B, .rodata "
            f"{sizes['thesis_van'].get('.rodata', 0)} B; RAM: aj_ctx_t {ctx_bytes} B"),
            Measure("map .rodata", [float(sizes["thesis_van"].get(".rodata", 0))], "B"),
            Measure("loop .text", [float(sizes["aj_loop"].get(".text", 0))], "B")))
    return rows


def bench_armstep(quick: bool) -> list[dict]:
    """aj_step on the emulated Cortex-M4F (instructions, estimated cycles) next to x86-64 callgrind.

    Both run c_step.c's ``aj`` inputs (the closed-loop sequence of
    ``bench/qp_peers.py``, one pass): the target build counted by the
    emulator's instruction hook, the host build by callgrind.
    """
    import shutil
    import tempfile

    what = ("instructions per aj_step: Cortex-M4F -Os emulated (unicorn) vs x86-64 -O2 (callgrind), c_step.c's aj "
            "inputs (the closed-loop sequence)")
    ours_label, ref_label = "Cortex-M4F -Os, emulated", "x86-64 -O2, callgrind"
    missing = [t for t in ("arm-none-eabi-gcc", "valgrind") if shutil.which(t) is None]
    if missing:
        why = f"{' and '.join(missing)} not installed"
        return [row("armstep", what, Measure(ours_label, unit="instr/step", unavailable=why),
                    Measure(ref_label, unit="instr/step", unavailable=why))]
    from calib.sweep import map_dataset, sweep
    from codegen.render import render_map
    from firmware_sim.ecu.arm_emulator import CYCLE_MODEL, ArmLoop, ArmTarget
    from firmware_sim.ecu.build import c_sources
    from firmware_sim.ecu.cross_build import cross_build

    cfg = load_config()
    qp_mod = _qp_peers()
    seq = qp_mod.closed_loop_sequence(cfg)
    n = 50 if quick else len(seq.inputs)
    with tempfile.TemporaryDirectory() as tmp:
        exe, _ = qp_mod.build_driver(Path(tmp), with_osqp=False, seq=seq)
        x86 = _callgrind(exe, "aj", "aj_step", n)
        target = ArmTarget(cross_build({**render_map(map_dataset(sweep(cfg))), **c_sources()}, cfg.name,
                                       workdir=tmp))
    loop = ArmLoop(target, "empc", count=True)
    state = loop.init(1, seq.initial_request, seq.mass, seq.gear)
    for w_m, w_w, req, mass, gear in seq.inputs[:n].astype(np.float32):  # c_step.c's run_aj, in float
        _, state = loop.step(state, [w_m], [w_w], [req], [mass], [gear])
    ins = float(np.mean([c.instructions for c in loop.counts]))
    cyc = float(np.mean([c.cycles for c in loop.counts]))
    mhz, ts = 168.0, cfg.controller.ts
    what += (f"; est. {cyc:.0f} cycles on the M4F (1 per instruction, "
             f"{', '.join(f'{k} +{v}' for k, v in CYCLE_MODEL.items())}) = {cyc / mhz:.1f} us at {mhz:g} MHz, "
             f"{100 * cyc / (mhz * 1e6 * ts):.2f} % of the {ts * 1e3:g} ms sample")
    return [row("armstep", what, Measure(ours_label, [ins], "instr/step"), Measure(ref_label, [x86], "instr/step"))]


BENCHES = {"sweep": bench_sweep, "plant": bench_plant, "cstep": bench_cstep, "armstep": bench_armstep}


def _fmt(x, unit):
    return "n/a" if x is None else f"{x:.4g} {unit}"


def format_row(r: dict) -> str:
    """Two or three lines: what, both sides (median, min, runs, instructions), ratios
    (or, for a goal row, ours and the goal)."""
    head = f"{r['name']:<10} {r['what']}"
    if r.get("goal") is not None and not r["unavailable"]:
        met = "met" if r["goal_met"] else "NOT met"
        return f"{head}\n           ours {r['ours_label']}: {_fmt(r['ours'], r['unit'])}\n" \
               f"           goal <= {r['goal']:g} {r['unit']}: {met}"
    if r["unavailable"]:
        return f"{head}\n           ours {r['ours_label']}: {_fmt(r['ours'], r['unit'])}  vs  " \
               f"{r['reference_label']}: not built: {r['unavailable']}"

    def side(p):
        unit = r["unit"] if p == "ours" else r["reference_unit"]
        s = f"{r[p + '_label']}: median {_fmt(r[p], unit)}"
        if r[p + "_runs"] > 1:
            s += f", min {_fmt(r[p + '_min'], unit)} ({r[p + '_runs']} runs)"
        if r[p + "_instr"] is not None:
            s += f", {r[p + '_instr']:.4g} instr/step"
        return s

    ratios = f"ratio {r['ratio']:.3g}x (min/min {r['ratio_min']:.3g}x)"
    if r["instr_ratio"] is not None:
        ratios += f", instructions {r['instr_ratio']:.3g}x"
    return f"{head}\n           ours {side('ours')}\n           vs   {side('reference')}\n           {ratios}"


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
        print(format_row(r))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
