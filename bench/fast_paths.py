"""The fast paths of issue 28 against the code they replaced, measured in one run.

    python -m bench.fast_paths [--quick] [--json FILE] [--against SRC] [--only-gate]

Rows (each side the same repetitions, interleaved, median and minimum):

* ``zoh``: the exact ZOH of every point of a 100 x 100 grid (10^4 augmented
  3x3 models): :func:`calib.model.discretize_zoh` with the batched
  exponential against scipy's ``expm`` on the stack (one matrix at a time
  in a Python loop, the code before);
* ``sweep``: :func:`calib.sweep.sweep` of that grid (design, grid and
  midpoint verification) with either exponential;
* ``plant``: building the hybrid plant of 1000 vehicles (2000 6x6
  exponentials, with the series check) with either exponential;
* ``render``: :func:`codegen.render.render_map` of that map (320k C
  literals in ``map.c``) with the literals formatted in bulk against the
  template's per-value filter (the template and record lines before, kept
  here), and the float arrays of ``to_plain`` and the DCM values converted
  in bulk against one at a time; the outputs are checked to be
  byte-identical;
* ``blas_old``: the code before (scipy's ``expm`` on the 10^4 stack) in a
  fresh process with one BLAS thread against one per core (what OpenBLAS
  starts by default), wall and CPU time of the computation: what the
  spinning second thread cost;
* ``zoh_all``: both changes together, the way a process ran before (scipy,
  one BLAS thread per core) against now (batched, one thread), fresh
  processes;
* ``blas_wall``, ``blas_cpu``: ``calib verify maps/thesis_van.json`` in a
  fresh process, one BLAS thread (what ``calib`` now asks for) against one
  per core, wall and CPU time;
* ``gate_sweep``, ``gate_verify`` (and ``_cpu``): ``calib sweep -o DIR`` of
  the default config and ``calib verify maps/thesis_van.json``, each with
  its whole release gate, in fresh processes, this checkout against the
  sources given by ``--against SRC`` (the code before, e.g. ``git archive
  COMMIT | tar -x -C SRC``), wall and CPU time (the CPU time counts the
  gate's child process). Only with ``--against``.

The in-process rows run with one BLAS thread on both sides, so that they
measure the code change alone. The old code is not in the package: the
minimal copies below are the functions as they were.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent

from calib.blas_threads import BLAS_THREAD_VARIABLES, one_blas_thread  # noqa: E402

one_blas_thread()  # before NumPy: both sides of the in-process rows with one thread

import numpy as np  # noqa: E402


def _bench_run():
    """bench/run.py (Measure, row, format_row), loaded from its file."""
    spec = importlib.util.spec_from_file_location("bench_run_for_fast_paths", HERE / "run.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


# ----- the code before, kept for the comparison ------------------------------------------------

def old_expm_stack(M):
    """The exponential as ``calib.model.discretize_zoh`` and ``HybridPlant`` called it."""
    from scipy.linalg import expm

    return expm(M)


OLD_MAP_C_TABLE_ROWS = '''{% for row in table.rows %}
    { /* mass {{ row.mass | f64 }} kg */
      {%+ for chunk in row.numbers | batch(4) %}{{ chunk | map("real") | join(", ") }}{{ ",\n      " if not loop.last }}{% endfor %} },
{% endfor %}
'''


def old_table_sets(dataset):
    """``codegen.records.table_sets`` the old way: the values as floats, formatted one filter call at a
    time by the template."""
    from codegen import records

    new = records.table_sets(dataset)
    for table, spec in zip(new["tables"], records.TABLE_SPECS):
        values = spec.values(dataset, records.TABLE_OWNER[spec.suffix])
        table["rows"] = [{"mass": row["mass"], "numbers": [float(x) for x in values[a]]}
                         for a, row in enumerate(table["rows"])]
    return new


@contextlib.contextmanager
def old_exponential():
    """calib.model and firmware_sim.vehicle.plant with scipy's expm, as before."""
    import calib.model
    import firmware_sim.vehicle.plant

    saved = calib.model.expm_batch, firmware_sim.vehicle.plant.expm_batch
    calib.model.expm_batch = firmware_sim.vehicle.plant.expm_batch = old_expm_stack
    try:
        yield
    finally:
        calib.model.expm_batch, firmware_sim.vehicle.plant.expm_batch = saved


def old_to_plain(obj, where=""):
    """``codegen.serialize.to_plain`` as it was: element by element."""
    import math

    if isinstance(obj, dict):
        return {str(k): old_to_plain(v, f"{where}.{k}" if where else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [old_to_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return old_to_plain(obj.tolist(), where)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            raise ValueError(f"{where} is {v!r}: NaN and Inf are never written")
        return v
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"{where}: cannot serialise {type(obj).__name__}")


def old_dcm_rows(keyword, values):
    """``codegen.dcm._rows`` as it was: one ``f32_text`` call per value."""
    from codegen.dcm import _PER_LINE, f32_text

    vals = list(values)
    return [f"   {keyword:<6} " + " ".join(f32_text(v) for v in vals[i:i + _PER_LINE])
            for i in range(0, len(vals), _PER_LINE)]


@contextlib.contextmanager
def old_rendering():
    """codegen.render as before: per-value template filters for the C literals,
    element-by-element to_plain, one DCM value at a time."""
    import jinja2

    import codegen.dcm as dcm
    import codegen.render as render

    new_env, new_sets, new_plain, new_rows = render.environment, render.table_sets, render.to_plain, dcm._rows

    def environment():
        env = new_env()
        text = env.loader.get_source(env, "map.c.j2")[0]
        start = text.index("{% for row in table.rows %}")
        end = text.index("{% endfor %}", start) + len("{% endfor %}\n")
        old = text[:start] + OLD_MAP_C_TABLE_ROWS + text[end:]
        env.loader = jinja2.ChoiceLoader([jinja2.DictLoader({"map.c.j2": old}), env.loader])
        return env

    render.environment, render.table_sets, render.to_plain, dcm._rows = (environment, old_table_sets, old_to_plain,
                                                                         old_dcm_rows)
    try:
        yield
    finally:
        render.environment, render.table_sets, render.to_plain, dcm._rows = new_env, new_sets, new_plain, new_rows


# ----- rows ---------------------------------------------------------------------------------------

def _grid_config(n):
    from calib.config import load_config, parse_config

    data = load_config().model_dump()
    data["grid"] = {"mass": {"start": 1650.0, "stop": 3150.0, "count": n},
                    "gear_ratio": {"start": 6.5, "stop": 12.0, "count": n}}
    return parse_config(data)


def _pair(fn_new, fn_old, reps):
    """Interleaved wall times (s) of ``fn_new()`` and ``fn_old()`` (under the old code)."""
    new, old = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn_new()
        new.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fn_old()
        old.append(time.perf_counter() - t0)
    return new, old


def bench_python(quick, B):
    from calib.model import continuous_plant, discretize_zoh
    from calib.sweep import map_dataset, sweep
    from codegen.render import render_map
    from firmware_sim.vehicle.plant import HybridPlant
    from firmware_sim.vehicle.vehicle_batch import spread_batch

    n, n_veh, reps = (10, 20, 1) if quick else (100, 1000, 5)
    cfg = _grid_config(n)
    mass, gear = np.meshgrid(cfg.grid.mass_values(), cfg.grid.gear_values(), indexing="ij")
    _, A_c, B_c = continuous_plant(cfg, mass, gear)
    ts = cfg.controller.ts

    def old(fn):
        def run():
            with old_exponential():
                fn()
        return run

    zoh = lambda: discretize_zoh(A_c, B_c, ts)  # noqa: E731
    with old_exponential():
        A0, B0 = zoh()
    A1, B1 = zoh()
    zoh_diff = max(np.abs(A1 - A0).max() / np.abs(A0).max(), np.abs(B1 - B0).max() / np.abs(B0).max())
    t_new, t_old = _pair(zoh, old(zoh), reps)
    rows = [B.row("zoh", f"exact ZOH of a {n}x{n} grid ({n * n} augmented 3x3 models; results within "
                         f"{zoh_diff:.1e} of the old, relative to each table's largest value)",
                  B.Measure("batched exponential (calib.model.expm_batch)", t_new),
                  B.Measure("scipy.linalg.expm on the stack (before)", t_old))]

    run_sweep = lambda: sweep(cfg)  # noqa: E731
    t_new, t_old = _pair(run_sweep, old(run_sweep), max(1, reps - 2))
    rows.append(B.row("sweep", f"calib.sweep.sweep of the {n}x{n} grid (design, grid and midpoint verification)",
                      B.Measure("batched exponential", t_new), B.Measure("scipy expm (before)", t_old)))

    params = spread_batch(cfg, n_veh)
    plant = lambda: HybridPlant(params, ts)  # noqa: E731
    t_new, t_old = _pair(plant, old(plant), reps)
    rows.append(B.row("plant", f"HybridPlant of {n_veh} vehicles ({2 * n_veh} 6x6 exponentials and the series check)",
                      B.Measure("batched exponential", t_new), B.Measure("scipy expm (before)", t_old)))

    dataset = map_dataset(sweep(cfg))
    with old_rendering():
        before = render_map(dataset)
    assert render_map(dataset) == before, "bulk literals changed the rendered bytes"

    def old_render():
        with old_rendering():
            render_map(dataset)

    t_new, t_old = _pair(lambda: render_map(dataset), old_render, max(1, reps - 2))
    from codegen.records import TABLE_SPECS

    count = len(TABLE_SPECS) * n * n
    rows.append(B.row("render", f"render_map of the {n}x{n} map ({count} C literals in map.c; every file "
                                "byte-identical to the old rendering)",
                      B.Measure("C literals, to_plain and DCM values in bulk", t_new),
                      B.Measure("per-value template filters, to_plain and DCM values one by one (before)", t_old)))
    return rows


def _zoh_child(which, n):
    """In a fresh process: wall and CPU seconds of the ZOH of an n x n grid (``which``: old or new)."""
    from calib.model import continuous_plant, discretize_zoh

    cfg = _grid_config(n)
    mass, gear = np.meshgrid(cfg.grid.mass_values(), cfg.grid.gear_values(), indexing="ij")
    _, A_c, B_c = continuous_plant(cfg, mass, gear)
    discretize_zoh(A_c[:1, :1], B_c[:1, :1], cfg.controller.ts)  # libraries loaded and warm, both ways
    with old_exponential():
        discretize_zoh(A_c[:1, :1], B_c[:1, :1], cfg.controller.ts)
    c0, t0 = time.process_time(), time.perf_counter()
    if which == "old":
        with old_exponential():
            discretize_zoh(A_c, B_c, cfg.controller.ts)
    else:
        discretize_zoh(A_c, B_c, cfg.controller.ts)
    print(time.perf_counter() - t0, time.process_time() - c0)


def _zoh_in_child(which, n, threads):
    env = dict(os.environ, **{v: str(threads) for v in BLAS_THREAD_VARIABLES})
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", which, str(n)], env=env,
                         check=True, capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def bench_blas_zoh(quick, B):
    cores = os.cpu_count() or 1
    n, reps = (10, 1) if quick else (100, 5)
    runs = {key: [] for key in ("old1", "oldN", "new1")}
    for _ in range(reps):
        runs["old1"].append(_zoh_in_child("old", n, 1))
        runs["oldN"].append(_zoh_in_child("old", n, cores))
        runs["new1"].append(_zoh_in_child("new", n, 1))
    wall = {k: [w for w, _ in v] for k, v in runs.items()}
    cpu = {k: [c for _, c in v] for k, v in runs.items()}
    what = f"exact ZOH of a {n}x{n} grid in a fresh process, {cores} cores"
    return [
        B.row("blas_old", what + ", scipy expm (the code before): wall time",
              B.Measure("one BLAS thread", wall["old1"]), B.Measure(f"{cores} BLAS threads (default)", wall["oldN"])),
        B.row("blas_oldc", what + ", scipy expm (the code before): CPU time",
              B.Measure("one BLAS thread", cpu["old1"], "s CPU"),
              B.Measure(f"{cores} BLAS threads (default)", cpu["oldN"], "s CPU")),
        B.row("zoh_all", what + ": now (batched, one thread) against before (scipy, default threads), wall time",
              B.Measure("batched, one BLAS thread", wall["new1"]),
              B.Measure(f"scipy expm, {cores} BLAS threads", wall["oldN"])),
    ]


def _cli(args, cwd, threads=None, src=None):
    """Wall and CPU seconds (user + sys, with child processes) of one ``calib``
    run in a fresh process: with ``threads`` BLAS threads (default: what
    ``calib`` asks for), from this checkout or (``src``) another's sources."""
    env = dict(os.environ)
    if threads is not None:
        env.update({v: str(threads) for v in BLAS_THREAD_VARIABLES})
    if src is not None:
        env["PYTHONPATH"] = os.path.abspath(src)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "calib_cli.main", *args], cwd=cwd, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def bench_blas(quick, B):
    cores = os.cpu_count() or 1
    reps = 1 if quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        args = (["--version"] if quick else
                ["verify", str(REPO / "maps" / "thesis_van.json"), "-o", str(Path(tmp) / "v")])
        one, many = [], []
        for _ in range(reps):
            one.append(_cli(args, tmp, threads=1))
            many.append(_cli(args, tmp, threads=cores))
    what = f"calib {args[0]}{' MAP' if len(args) > 1 else ''} in a fresh process, {cores} cores"
    label_one, label_many = "one BLAS thread (calib now)", f"{cores} BLAS threads (OpenBLAS default, before)"
    return [B.row("blas_wall", what + ", wall time", B.Measure(label_one, [w for w, _ in one]),
                  B.Measure(label_many, [w for w, _ in many])),
            B.row("blas_cpu", what + ", CPU time (user + sys)", B.Measure(label_one, [c for _, c in one], "s CPU"),
                  B.Measure(label_many, [c for _, c in many], "s CPU"))]


def bench_gate(quick, B, against):
    """``calib sweep`` of the default config with its whole release gate, and
    ``calib verify`` of the repository map, against another checkout's sources."""
    cores = os.cpu_count() or 1
    rows = []
    for name, args in (("gate_sweep", ["sweep", "-o", "out"]),
                       ("gate_verify", ["verify", str(REPO / "maps" / "thesis_van.json"), "-o", "v"])):
        what = f"calib {' '.join(a if a != str(REPO / 'maps' / 'thesis_van.json') else 'maps/thesis_van.json' for a in args[:2])}" \
               f" ({'default config, ' if name == 'gate_sweep' else ''}whole release gate) in a fresh process, {cores} cores"
        ours, theirs = [], []
        with tempfile.TemporaryDirectory() as tmp:
            if not quick:
                _cli(args, tmp)  # warm the file cache (and any byte-compiling) once each
                _cli(args, tmp, src=against)
            for _ in range(1 if quick else 5):
                ours.append(_cli(args, tmp))
                theirs.append(_cli(args, tmp, src=against))
        rows.append(B.row(name, what + ", wall time", B.Measure("this checkout", [w for w, _ in ours]),
                          B.Measure(f"--against {os.path.basename(os.path.abspath(against))}", [w for w, _ in theirs])))
        rows.append(B.row(name + "_cpu", what + ", CPU time (user + sys, with the gate's child process)",
                          B.Measure("this checkout", [c for _, c in ours], "s CPU"),
                          B.Measure(f"--against {os.path.basename(os.path.abspath(against))}", [c for _, c in theirs],
                                    "s CPU")))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.fast_paths", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--against", metavar="SRC", help="also time the release gate of another checkout's sources "
                                                    "(PYTHONPATH=SRC; e.g. git archive COMMIT | tar -x -C SRC)")
    p.add_argument("--only-gate", action="store_true", help="only the release-gate rows")
    p.add_argument("--child", nargs=2, metavar=("WHICH", "N"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        _zoh_child(args.child[0], int(args.child[1]))
        return 0
    B = _bench_run()
    rows = [] if args.only_gate else bench_python(args.quick, B) + bench_blas_zoh(args.quick, B) + bench_blas(args.quick, B)
    if args.against:
        rows += bench_gate(args.quick, B, args.against)
    elif args.only_gate:
        p.error("--only-gate: the release-gate rows need --against SRC (the sources to compare with)")
    load = os.getloadavg()[0]
    print(f"fast paths ({'quick' if args.quick else 'full'}; load average {load:.2f} at the end)")
    for r in rows:
        print(B.format_row(r))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
