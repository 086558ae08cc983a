"""Speed and memory measurements, printed as a table of ratios measured in one run.

    python -m bench.run [--quick] [--only NAME ...] [--results FILE] [--json FILE]

Not run in CI except as a smoke test (``--quick``, tiny sizes). Every row
gives our figure and the comparison figure measured in the same run, the
same way: the same number of repetitions and the same statistics (median and
minimum of the runs), and for C code the callgrind instruction count per
step beside the wall time (instruction counts do not move with machine load;
wall times do). A row whose comparison cannot be built on this machine says
why instead of giving figures.

A full run writes its rows with the machine they were measured on
(:mod:`bench.record`) to ``bench/results/run.json`` (or ``--results FILE``),
one section per bench: ``--only`` replaces those benches' sections and keeps
the others. ``--quick`` writes no results file unless given ``--results``,
and never the committed one. ``python -m bench.render`` renders the docs'
tables from it. ``--json FILE`` writes the bare rows (a list).

Rows are built with :func:`row` from two :class:`Measure` s; a bench is a
function ``bench(quick) -> list[dict]`` registered in :data:`BENCHES`.
"""

from __future__ import annotations

import argparse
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
#: The committed results file of a full run (``--results`` default).
RESULTS_FILE = HERE / "results" / "run.json"
#: Vehicles of the batch row: both sides are run, so the one-vehicle-at-a-time
#: side (about 0.7 s a vehicle on the thesis scenario) sets the size.
BATCH_VEHICLES = 100
#: Goal of the metrics-only batch's peak memory, MiB per vehicle.
MEMORY_GOAL_MIB = 0.1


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


def row(name: str, what: str, ours: Measure, ref: Measure, **details) -> dict:
    """A table row: both sides' median and min, instructions, and ratios ref/ours.

    ``details`` are the row's other figures (JSON values, units in their
    names), kept under ``"details"`` for the renderer.
    """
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
    r["details"] = details
    return r


def goal_row(name: str, what: str, ours: Measure, goal: float, **details) -> dict:
    """A row checked against a goal (an upper bound in ``ours.unit``), not a
    measured comparison: no ratio, ``goal`` and ``goal_met`` instead."""
    r = row(name, what, ours, Measure("goal", unit=ours.unit, unavailable="a goal, not a measurement"), **details)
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
    c = cfg.controller
    return [row("sweep", f"{n}x{n} grid (Np {c.Np}, Nc {c.Nc}, observer, LQR, verification)",
                Measure("vectorised sweep", t_vec), Measure("per-point design loop (no midpoint check)", t_loop),
                grid=n, Np=c.Np, Nc=c.Nc)]


def _one_vehicle(params, i):
    """Vehicle ``i`` of a batch's parameters, as a batch of one."""
    import dataclasses

    return type(params)(**{f.name: getattr(params, f.name)[i:i + 1] for f in dataclasses.fields(params)})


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
    # The batch against the same vehicles run one at a time, both measured (no
    # extrapolation), interleaved; n is what the one-at-a-time side allows in
    # a few minutes. Its trajectories are dropped: memory is the next row's.
    n = 4 if quick else BATCH_VEHICLES
    params = spread_batch(cfg, n)
    singles = [_one_vehicle(params, i) for i in range(n)]

    def one_by_one():
        for p in singles:
            simulate(sc, SpecLoop(tables, "empc"), HybridPlant(p, ts))

    t_batch, t_single = [], []
    for _ in range(reps):
        t_batch += _repeat(lambda: simulate(sc, SpecLoop(tables, "empc"), HybridPlant(params, ts)), 1)
        t_single += _repeat(one_by_one, 1)
    rows = [
        row("plant", f"{sc.name} scenario ({sc.duration:g} s), FF+eMPC, Python loop, one vehicle",
            Measure("exact-step hybrid plant", t_ours), Measure("solve_ivp DOP853 rtol 1e-10 with events", t_ivp),
            scenario=sc.name, duration_s=sc.duration),
        row("batch", f"{sc.name} scenario, {n} vehicles (mass, k, c spread): one batch against the same {n} "
                     "vehicles run one at a time",
            Measure(f"one batch of {n}", t_batch), Measure(f"{n} one-vehicle runs", t_single),
            scenario=sc.name, vehicles=n),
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
                      f"(python bench/batch_memory.py {{metrics {n_metrics},full {n_full}}} {scenario}; goal <= {MEMORY_GOAL_MIB:g} MiB; "
                      f"wall time per vehicle {wall_m / n_metrics * 1e3:.3g} ms / {wall_f / n_full * 1e3:.3g} ms)",
            Measure(f"metrics-only batch of {n_metrics} (simulate_metrics)", [mib_m], unit="MiB/vehicle"),
            Measure(f"whole trajectories, batch of {n_full} (simulate + event_metrics)", [mib_f],
                    unit="MiB/vehicle"),
            scenario=scenario, metrics_vehicles=n_metrics, full_vehicles=n_full, goal_mib=MEMORY_GOAL_MIB,
            metrics_wall_ms_per_vehicle=wall_m / n_metrics * 1e3, full_wall_ms_per_vehicle=wall_f / n_full * 1e3),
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
    """Instructions per step of ``func`` (inclusive) over ``n`` steps of ``c_step``, or None without valgrind."""
    total = _callgrind_total([str(exe), *_qp_peers().driver_args(mode, n, "run", eps, check)], func)
    return None if total is None else total / n


def _callgrind_total(cmd, func):
    """Instructions executed inside ``func`` (inclusive) by the command ``cmd``, or None without valgrind."""
    import shutil
    import tempfile

    if shutil.which("valgrind") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        out_file = Path(tmp) / "cg.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--toggle-collect={func}",
                        f"--callgrind-out-file={out_file}", *cmd],
                       check=True, capture_output=True, text=True)
        summary = [line for line in out_file.read_text().splitlines() if line.startswith(("summary:", "totals:"))]
    return int(summary[-1].split()[1])


#: Calls of each blend in bench/blend_layout.c's main.
BLEND_CALLS = 1000


def _blend_rows(folder):
    """Instructions per call of the corner blend for the two map layouts (bench/blend_layout.c)."""
    what = ("corner blend of aj_step per call, gcc -O2 x86-64 (bench/blend_layout.c, callgrind): "
            "aj_point_t records (one 16-wide blend) against one contiguous table per field (16 gathers)")
    ours, ref = "records of 16 floats (the C layout)", "one table per field (a CHARACTERISTIC MAP's layout)"
    exe = Path(folder) / "blend"
    subprocess.run(["gcc", "-O2", "-std=c99", "-ffp-contract=off", "-o", str(exe), str(HERE / "blend_layout.c")],
                   check=True, capture_output=True, text=True)
    aos = _callgrind_total([str(exe)], "blend_aos")
    if aos is None:
        return [row("blend", what, Measure(ours, unit="instr/call", unavailable="valgrind not installed"),
                    Measure(ref, unit="instr/call", unavailable="valgrind not installed"))]
    soa = _callgrind_total([str(exe), "soa"], "blend_soa")
    return [row("blend", what, Measure(ours, [aos / BLEND_CALLS], "instr/call"),
                Measure(ref, [soa / BLEND_CALLS], "instr/call"), calls=BLEND_CALLS)]


def _section_sizes(obj):
    out = subprocess.run(["size", "-A", str(obj)], check=True, capture_output=True, text=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith((".text", ".rodata", ".data.rel.ro", ".bss")):
            key = next(k for k, prefixes in ((".rodata", (".rodata", ".data.rel.ro")), (".bss", (".bss",)),
                                             (".text", (".text",))) if parts[0].startswith(prefixes))
            sizes[key] = sizes.get(key, 0) + int(parts[1])
    return sizes


def _ctx_size(src):
    (src / "ctx_size.c").write_text('#include <stdio.h>\n#include "aj_loop.h"\n'
                                    'int main(void) { printf("%u\\n", (unsigned)sizeof(aj_ctx_t)); return 0; }\n')
    subprocess.run(["gcc", "-std=c99", "-o", "ctx_size", "ctx_size.c"], cwd=src, check=True, capture_output=True)
    return int(subprocess.run([str(src / "ctx_size")], check=True, capture_output=True, text=True).stdout)


def _qp_peers():
    """bench/qp_peers.py, loaded from its file (bench/ is not an installed package)."""
    return _sibling("qp_peers")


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
                                 f"sequence ({n_seq} consecutive samples)", aj, py, samples=n_seq))
        if aj.instr is not None:
            rows.append(goal_row("callgrind", "instructions per aj_step, float build, x86-64 -O2, "
                                              "on the closed-loop sequence",
                                 Measure("instructions/step (callgrind, aj_step inclusive)", [aj.instr], "instr"),
                                 300.0, samples=n_cg))
            lash = _callgrind(exe, "lash", "aj_step", n_cg)
            rows.append(goal_row("callgrind_lash", "instructions per aj_step with AJ_CTRL_LASH (empc_lash: mode "
                                                   "estimator + traversal law), same sequence",
                                 Measure("instructions/step (callgrind, aj_step inclusive)", [lash], "instr"),
                                 450.0, samples=n_cg))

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
                                    _callgrind(exe, "law", "peer_law", n_cg)), error_nm=law_err))
        rows.append(row("chol", f"unconstrained QP (Nc {cfg.controller.Nc}) solved online in C with its cached "
                                f"Cholesky factor (float; within {chol_err:.2g} N m)",
                        aj, Measure("cached-Cholesky QP solve", _timed_ns(exe, "chol", n_fast, reps), "ns/step",
                                    _callgrind(exe, "chol", "peer_chol", n_cg)), error_nm=chol_err, Nc=cfg.controller.Nc))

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
            have_valgrind = aj.instr is not None

            def instructions(check, eps):
                # Exact counts, the choice's criterion; the chosen pair's are the rows' figures.
                return {m: _callgrind(exe, m, "peer_osqp", n_cg_qp, eps, check) for m in refs}

            # A smoke run counts two checks at their loosest accurate tolerance only.
            tried = (5, 25) if quick else qp_mod.CHECK_LADDER
            tuned = qp_mod.tune_osqp(exe, refs, law_err, instructions if have_valgrind else None,
                                     checks=tried, loosest_only=quick)
            check, eps, errors = tuned["check"], tuned["eps"], tuned["errors"]
            ladder = ", ".join(f"{e:g}" for e in qp_mod.EPS_LADDER)
            checks = ", ".join(str(c) for c in sorted({c["check"] for c in tuned["candidates"]}))
            if tuned["accurate"]:
                how = f"every first move within the float law's {law_err:.2g} N m"
            else:
                how = f"none of {ladder} reaches the float law's {law_err:.2g} N m"
            for k, (mode, label, con) in enumerate(osqp_modes):
                where = f"; limits active in {100 * active:.1f} % of the states" if con else ""
                it_mean, it_max = _osqp_iterations(exe, mode, n_qp, eps, check)
                instr = tuned["instructions"][mode] if tuned["instructions"] else None
                details = dict(eps=eps, check_termination=check, error_nm=errors[mode], law_error_nm=law_err,
                               iterations_mean=it_mean, iterations_max=it_max, criterion=tuned["criterion"],
                               active_pct=100 * active if con else None, osqp=qp_mod.osqp_version())
                if k == 0:
                    details["candidates"] = tuned["candidates"]  # the evidence of the choice, once
                rows.append(row(mode, (
                    f"OSQP {qp_mod.osqp_version()} generated C (embedded mode 2), {label}, eps_abs = eps_rel = "
                    f"{eps:g}, check_termination {check}: {tuned['criterion']} (check_termination {checks} x "
                    f"eps {ladder}; {how} of the exact QP solution: {errors[mode]:.2g} N m){where}; "
                    f"warm-started from the previous sample: {it_mean:.3g} iterations per solve on average, "
                    f"{it_max} at most"),
                    aj, Measure("OSQP embedded solve", _timed_ns(exe, mode, n_qp, reps, eps, check), "ns/step",
                                instr), **details))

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
                                    [t / n_impc * 1e9 for t in _repeat(solve_all, reps)], "ns/step"),
                            solves=n_impc))

        sizes = {name: _section_sizes(src / f"{name}.o") for name in ("aj_loop", "thesis_van")}
        ctx_bytes = _ctx_size(src)
        rows.append(row("size", (
            f"aj_loop.o .text {sizes['aj_loop'].get('.text', 0)} B, .rodata {sizes['aj_loop'].get('.rodata', 0)} B; "
            f"thesis_van.o .text {sizes['thesis_van'].get('.text', 0)} B, .rodata "
            f"{sizes['thesis_van'].get('.rodata', 0)} B, .bss {sizes['thesis_van'].get('.bss', 0)} B; RAM: aj_ctx_t {ctx_bytes} B"),
            Measure("map .rodata", [float(sizes["thesis_van"].get(".rodata", 0))], "B"),
            Measure("loop .text", [float(sizes["aj_loop"].get(".text", 0))], "B"),
            loop_text_b=sizes["aj_loop"].get(".text", 0), loop_rodata_b=sizes["aj_loop"].get(".rodata", 0),
            map_text_b=sizes["thesis_van"].get(".text", 0), map_rodata_b=sizes["thesis_van"].get(".rodata", 0),
            map_bss_b=sizes["thesis_van"].get(".bss", 0), ctx_b=ctx_bytes, gcc_flags="-O2 -ffp-contract=off"))
        rows += _blend_rows(tmp)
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
        build = cross_build({**render_map(map_dataset(sweep(cfg))), **c_sources()}, cfg.name, workdir=tmp)
        loop_sizes, map_sizes = build.section_sizes("aj_loop.c"), build.section_sizes(f"{cfg.name}.c")
        stack, stack_kind = build.stack["aj_step"]
        target = ArmTarget(build)
    loop = ArmLoop(target, "empc", count=True)
    state = loop.init(1, seq.initial_request, seq.mass, seq.gear)
    for w_m, w_w, req, mass, gear in seq.inputs[:n].astype(np.float32):  # c_step.c's run_aj, in float
        _, state = loop.step(state, [w_m], [w_w], [req], [mass], [gear])
    ins = float(np.mean([c.instructions for c in loop.counts]))
    cyc = float(np.mean([c.cycles for c in loop.counts]))
    mhz, ts = 168.0, cfg.controller.ts
    what += (f"; est. {cyc:.0f} cycles on the M4F (1 per instruction, "
             f"{', '.join(f'{k} +{v}' for k, v in CYCLE_MODEL.items())}) = {cyc / mhz:.1f} us at {mhz:g} MHz, "
             f"{100 * cyc / (mhz * 1e6 * ts):.2f} % of the {ts * 1e3:g} ms sample; -Os aj_loop.o .text "
             f"{loop_sizes['.text']} B, .rodata {loop_sizes['.rodata']} B, map .rodata {map_sizes['.rodata']} B, "
             f"aj_step stack {stack} B ({stack_kind})")
    return [row("armstep", what, Measure(ours_label, [ins], "instr/step"), Measure(ref_label, [x86], "instr/step"),
                samples=n, cycles=cyc, cycles_max=int(max(c.cycles for c in loop.counts)),
                instructions_max=int(max(c.instructions for c in loop.counts)), mhz=mhz, ts_s=ts,
                us=cyc / mhz, sample_pct=100 * cyc / (mhz * 1e6 * ts),
                cycle_model=dict(CYCLE_MODEL), target_flags=" ".join(build.flags),
                loop_text_b=loop_sizes[".text"], loop_rodata_b=loop_sizes[".rodata"],
                loop_data_b=loop_sizes[".data"] + loop_sizes[".bss"], map_rodata_b=map_sizes[".rodata"],
                map_bss_b=map_sizes.get(".bss", 0),
                stack_b=stack, stack_kind=stack_kind)]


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


def _record_module():
    """bench/record.py (the results file's machine record), loaded from its file."""
    return _sibling("record")


def _sibling(name):
    """bench/NAME.py, loaded from its file (bench/ is not an installed package)."""
    import importlib.util

    key = f"bench_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, HERE / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod  # dataclasses look their module up
        spec.loader.exec_module(mod)
    return sys.modules[key]


def merge_results(path: Path, sections: dict) -> dict:
    """The results file at ``path`` with ``sections`` ({bench: record})
    replacing its own, in :data:`BENCHES` order; the other benches' sections kept."""
    old = {}
    if path.exists():
        try:
            old = json.loads(path.read_text())["benches"]
        except (ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"python -m bench.run: {path} is not a bench.run results file ({exc}); "
                             "move it away or give another --results") from None
    merged = {**old, **sections}
    return {"format": RESULTS_FORMAT, "benches": {k: merged[k] for k in BENCHES if k in merged}}


#: Version of the results file layout (bench/render.py reads it).
RESULTS_FORMAT = 1


def results_target(quick: bool, results=None):
    """The results file a run writes: ``results`` if given, else
    :data:`RESULTS_FILE` for a full run and none for ``quick``.

    Raises
    ------
    ValueError
        ``quick`` with the committed results file: smoke-test figures are not results.
    """
    target = Path(results) if results else (None if quick else RESULTS_FILE)
    if quick and target is not None and target.resolve() == RESULTS_FILE.resolve():
        raise ValueError("--quick figures are a smoke test, not results: not writing bench/results/run.json")
    return target


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke test); writes no results file "
                                                        "unless --results")
    p.add_argument("--json", metavar="FILE", help="also write the bare rows as JSON (a list)")
    p.add_argument("--results", metavar="FILE", help="results file to update (default: bench/results/run.json "
                                                     "for a full run, none for --quick)")
    p.add_argument("--only", nargs="+", choices=sorted(BENCHES), help="run only these (their sections of the "
                                                                      "results file are replaced, the rest kept)")
    args = p.parse_args(argv)
    try:
        results = results_target(args.quick, args.results)
    except ValueError as exc:
        p.error(str(exc))
    rec = _record_module()
    rows, sections = [], {}
    for name in args.only or list(BENCHES):
        started = rec.start(f"python -m bench.run --only {name}" + (" --quick" if args.quick else ""))
        bench_rows = BENCHES[name](args.quick)
        sections[name] = rec.finish(started, quick=args.quick, rows=bench_rows)
        rows.extend(bench_rows)
    for r in rows:
        print(format_row(r))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    if results is not None:
        rec.write_json(results, merge_results(results, sections))
        print(f"results: {results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
