"""The rendered blocks of the docs: each a function of the results files (``bench/render.py`` places them).

A block function takes :class:`Results` and returns Markdown ending with a
newline. Every figure in it comes from a results file (or, for the
Cortex-M4F budgets, from the test that asserts them); the words around the
figures are fixed here. Numbers are formatted by the helpers below only,
so the same results give the same bytes.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


class RenderError(Exception):
    """A page or a results file the renderer cannot use (the message names it)."""


#: Results file -> how it is written (named when it is missing; docs/benchmarks.md has the sequence).
MAKERS = {
    "run": "python -m bench.run",
    "fast_paths": "python -m bench.record fast_paths -- python -m bench.fast_paths --json {json} --against {src:REV}",
    "startup": "python -m bench.record startup -- python bench/startup.py --against-commit REV --json {json}",
    "campaign_scale_python": "python -m bench.record campaign_scale_python -- python bench/campaign_scale.py "
                             "--engine python --json {json}",
    "campaign_scale_c": "python -m bench.record campaign_scale_c -- python bench/campaign_scale.py --engine c "
                        "--json {json}",
    "campaign_1e5": "python -m bench.record campaign_1e5 ... (docs/benchmarks.md)",
    "identify_accuracy": "python -m bench.record identify_accuracy -- python bench/identify_accuracy.py --json {json}",
    "identify_speed": "python -m bench.record identify_speed -- python bench/identify_speed.py --json {json}",
    "blend_layout_target": "python -m bench.record blend_layout_target -- python bench/blend_layout_target.py "
                           "--json {json}",
    "xcp_figures": "python -m bench.record xcp_figures -- python bench/xcp_figures.py --json {json}",
    "ff_law_step": "python -m bench.record ff_law_step -- python bench/ff_law_step.py --json {json}",
}


class Results:
    """The results files of one folder, each read on first use.

    Parameters
    ----------
    folder : Path
        ``bench/results`` (or a copy of it).
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._cache = {}

    def file(self, name: str) -> dict:
        """The record of ``NAME.json``."""
        if name not in self._cache:
            path = self.folder / f"{name}.json"
            try:
                self._cache[name] = json.loads(path.read_text())
            except FileNotFoundError:
                raise RenderError(f"bench/results/{name}.json is missing: write it with {MAKERS[name]}") from None
            except ValueError as exc:
                raise RenderError(f"bench/results/{name}.json: not JSON ({exc})") from None
        return self._cache[name]

    def names(self) -> list[str]:
        """Every results file of the folder (without ``.json``)."""
        return sorted(p.stem for p in self.folder.glob("*.json"))

    def section(self, bench: str) -> dict:
        """The record of one bench of ``run.json`` (``sweep``, ``plant``, ``cstep``, ``armstep``)."""
        try:
            return self.file("run")["benches"][bench]
        except KeyError:
            raise RenderError(f"bench/results/run.json has no section {bench!r}: "
                              f"run python -m bench.run --only {bench}") from None

    def row(self, name: str) -> dict:
        """The row ``name`` of ``run.json``, whichever section holds it."""
        for sec in self.file("run")["benches"].values():
            for r in sec["rows"]:
                if r["name"] == name:
                    return r
        raise RenderError(f"bench/results/run.json has no row {name!r}: run python -m bench.run")

    def records(self) -> dict[str, dict]:
        """Every record with its own machine: ``{"run.json sweep": ..., "startup.json": ...}``."""
        out = {}
        for name in self.names():
            data = self.file(name)
            if name == "run":
                out.update({f"run.json {b}": sec for b, sec in data["benches"].items()})
            else:
                out[f"{name}.json"] = data
        return out


# ----- formatting -------------------------------------------------------------------------------

def sig(x: float, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits, never in exponent form (8703 -> "8700", 0.0661 -> "0.0661")."""
    if x == 0 or not math.isfinite(x):
        return "0" if x == 0 else str(x)
    exp = math.floor(math.log10(abs(x)))
    decimals = digits - 1 - exp
    value = round(x, decimals)
    if value != 0 and math.floor(math.log10(abs(value))) > exp:  # 9.996 -> 10.0: one digit fewer
        decimals -= 1
        value = round(x, decimals)
    return f"{value:.{max(decimals, 0)}f}"


def sci(x: float, digits: int = 2) -> str:
    """``x`` in exponent form without padding ("3.8e-6", "1e-8")."""
    mantissa, exp = f"{x:.{digits - 1}e}".split("e")
    return f"{mantissa}e{int(exp)}"


def ratio(x: float) -> str:
    """A ratio as the tables give it: 2 significant digits, 3 between 100 and 1000 ("6.4x", "110x", "8700x")."""
    return (f"{x:.0f}" if 100 <= x < 1000 else sig(x, 2)) + "x"


def instr(x: float) -> str:
    """Instructions per step: whole above 1000 with thousands separators, else to 0.1 ("298", "372.4", "22,676")."""
    if x >= 1000:
        return f"{round(x):,}"
    return f"{round(x)}" if abs(x - round(x)) < 0.05 else f"{x:.1f}"


def kilo(x: float) -> str:
    """Instructions in thousands ("22.7k", "135k")."""
    return f"{x / 1e3:.1f}k" if x < 1e5 else f"{x / 1e3:.0f}k"


_TIME_UNITS = (("s", 1.0), ("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9))


def _time_unit(seconds: float) -> tuple[str, float]:
    for name, scale in _TIME_UNITS:
        if abs(seconds) >= scale:
            return name, scale
    return _TIME_UNITS[-1]


def _seconds(x: float, unit: str) -> float:
    return x * 1e-9 if unit.startswith("ns") else x


def pair(median: float, minimum: float, unit: str) -> str:
    """"median / min unit" of one side, times in one scaled unit ("38.5 / 31.7 ns", "7.38 / 4.35 s")."""
    if unit.startswith(("s", "ns")):
        name, scale = _time_unit(_seconds(median, unit))
        cpu = " CPU" if unit.endswith("CPU") else ""
        return f"{sig(_seconds(median, unit) / scale)} / {sig(_seconds(minimum, unit) / scale)} {name}{cpu}"
    return f"{sig(median)} / {sig(minimum)} {unit}"


def when(rec: dict) -> str:
    """"measured DATE at commit C, load average A at the start, B at the end" of a record."""
    m = rec["machine"]
    dirty = " (with uncommitted changes)" if m["dirty"] else ""
    return (f"measured {m['date'][:10]} at commit {(m['commit'] or 'unknown')[:10]}{dirty}, "
            f"load average {m['load_start'][0]:.1f} at the start, {m['load_end'][0]:.1f} at the end")


def when_short(rec: dict) -> str:
    """"DATE, load A / B" (1 min load average at the start / the end) of a record."""
    m = rec["machine"]
    dirty = ", uncommitted changes" if m["dirty"] else ""
    return f"{m['date'][:10]}, load {m['load_start'][0]:.1f} / {m['load_end'][0]:.1f}{dirty}"


def _ratios(r: dict) -> str:
    return f"{ratio(r['ratio'])} / {ratio(r['ratio_min'])}"


def _budget(name: str) -> int:
    """A Cortex-M4F budget (B) of tests/test_target_build.py (``TEXT_BUDGET``, ``STACK_BUDGET``)."""
    m = re.search(rf"^{name} = (\d+)", (REPO / "tests" / "test_target_build.py").read_text(), re.M)
    if not m:
        raise RenderError(f"tests/test_target_build.py defines no {name}")
    return int(m.group(1))


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


# ----- docs/benchmarks.md -----------------------------------------------------------------------

def run_conditions(res: Results) -> str:
    """When, where and under what load each part of run.json was measured."""
    benches = res.file("run")["benches"]
    rows = []
    for name, sec in benches.items():
        m = sec["machine"]
        rows.append([f"`{sec['command']}`", ", ".join(r["name"] for r in sec["rows"]), m["date"].replace("T", " "),
                     f"`{(m['commit'] or 'unknown')[:10]}`" + (" (uncommitted changes)" if m["dirty"] else ""),
                     f"{m['load_start'][0]:.2f} / {m['load_end'][0]:.2f}", f"{m['seconds']:.0f} s"])
    return _table(["command", "rows", "measured (UTC)", "commit", "load average, 1 min, start / end", "took"],
                  rows) + "\n" + machines(res, ["run"]) + "\n"


def machines(res: Results, names: list[str]) -> str:
    """One line per distinct machine of these results files."""
    seen = []
    for key, rec in res.records().items():
        if key.split(".json")[0] not in names:
            continue
        m = rec["machine"]
        line = (f"{m['cpu']}, {m['cores']} cores, {m['platform']}, Python {m['python']}, gcc {m['gcc']}, "
                f"{m['valgrind']}")
        if line not in seen:
            seen.append(line)
    return "Machine: " + "; ".join(seen) + "."


def _c_cell(r: dict, side: str) -> str:
    """A C side: "median / min ns (instructions)"."""
    unit = r["unit"] if side == "ours" else r["reference_unit"]
    cell = pair(r[side], r[f"{side}_min"], unit)
    if r[f"{side}_instr"] is not None:
        cell += f" ({instr(r[f'{side}_instr'])})"
    return cell


def run_table(res: Results) -> str:
    """The main table: every row of run.json."""
    row = res.row
    aj = row("cstep")
    aj_ref = f"`aj_step` ({instr(aj['ours_instr'])})" if aj["ours_instr"] is not None else "`aj_step`"
    out = []

    sw = row("sweep")
    d = sw["details"]
    out.append([f"sweep, {d['grid']} x {d['grid']} grid (Np {d['Np']}, Nc {d['Nc']}, observer, LQR, grid + "
                "midpoint verification)", f"vectorised sweep {pair(sw['ours'], sw['ours_min'], 's')}",
                f"per-point design loop (no midpoint check) {pair(sw['reference'], sw['reference_min'], 's')}",
                _ratios(sw), ""])
    pl = row("plant")
    out.append([f"plant, {pl['details']['scenario']} scenario closed loop, one vehicle",
                f"exact-step plant {pair(pl['ours'], pl['ours_min'], 's')}",
                f"`solve_ivp` DOP853 rtol 1e-10 with events {pair(pl['reference'], pl['reference_min'], 's')}",
                _ratios(pl), ""])
    b = row("batch")
    n = b["details"]["vehicles"]
    out.append([f"plant batch, {n} vehicles (mass, k, c spread), {b['details']['scenario']} scenario",
                f"one batch {pair(b['ours'], b['ours_min'], 's')}",
                f"the same {n} vehicles run one at a time {pair(b['reference'], b['reference_min'], 's')}",
                _ratios(b), ""])
    mem = row("memory")
    d = mem["details"]
    out.append([f"memory: peak RSS per vehicle, {d['scenario']} scenario (`python bench/batch_memory.py metrics "
                f"{d['metrics_vehicles']}`, `... full {d['full_vehicles']}`)",
                f"metrics-only batch of {d['metrics_vehicles']}: **{sig(mem['ours'])} MiB** (goal {d['goal_mib']:g})",
                f"whole trajectories, batch of {d['full_vehicles']}: {sig(mem['reference'])} MiB",
                ratio(mem["ratio"]), ""])
    out.append(["one ECU step, C float -O2", f"`aj_step` {_c_cell(aj, 'ours')}",
                f"Python float64 reference loop {pair(aj['reference'], aj['reference_min'], 'ns/step')}",
                _ratios(aj), ""])
    law = row("law")
    out.append([f"explicit first move alone: 4 gains, no map interpolation, observer or limits (float, within "
                f"{sci(law['details']['error_nm'])} N m of the float64 closed form)", aj_ref,
                _c_cell(law, "reference"), _ratios(law), ratio(law["instr_ratio"]) if law["instr_ratio"] else ""])
    ch = row("chol")
    out.append([f"unconstrained QP (Nc {ch['details']['Nc']}) solved online in C, cached Cholesky factor (float, "
                f"within {sci(ch['details']['error_nm'])} N m)", aj_ref, _c_cell(ch, "reference"), _ratios(ch),
                ratio(ch["instr_ratio"]) if ch["instr_ratio"] else ""])
    labels = {"osqp_u": "unconstrained", "osqp_c": "motor limits (active in {active} % of the states)",
              "osqp_u_mat": "unconstrained, P re-sent every step (gain scheduling)",
              "osqp_c_mat": "motor limits, P and A re-sent every step"}
    for name, label in labels.items():
        r = row(name)
        if r["unavailable"]:
            out.append([f"OSQP generated C, {label.split(' (')[0]}", aj_ref, f"not built: {r['unavailable']}", "", ""])
            continue
        d = r["details"]
        text = label.format(active=f"{d['active_pct']:.1f}" if d["active_pct"] is not None else "")
        out.append([f"OSQP {d['osqp']} generated C, {text}; {sig(d['iterations_mean'], 2)} iterations per solve on "
                    f"average, {d['iterations_max']} at most", aj_ref, _c_cell(r, "reference"), _ratios(r),
                    ratio(r["instr_ratio"]) if r["instr_ratio"] else ""])
    for name, label in (("impc_u", "qpOASES through CasADi, **called from Python**, unconstrained"),
                        ("impc_c", "the same, motor limits")):
        r = row(name)
        out.append([label, aj_ref, pair(r["reference"], r["reference_min"], "ns/step"), _ratios(r), ""])
    for name, label in (("callgrind", "instructions per `aj_step` (callgrind)"),
                        ("callgrind_lash", "instructions per `aj_step` with `AJ_CTRL_LASH` (callgrind)")):
        r = row(name)
        if r["unavailable"] or r["ours"] is None:
            continue
        out.append([label, instr(r["ours"]),
                    f"goal <= {r['goal']:g}: {'met' if r['goal_met'] else 'NOT met'} (a goal, not a measurement)",
                    "", ""])
    arm = row("armstep")
    if not arm["unavailable"]:
        d = arm["details"]
        out.append(["instructions per `aj_step`, Cortex-M4F `-Os` emulated (`--only armstep`)",
                    f"{instr(arm['ours'])} (est. {d['cycles']:.0f} cycles, {d['us']:.1f} us at {d['mhz']:g} MHz)",
                    f"{instr(arm['reference'])} x86-64 `-O2` callgrind, same inputs", "", ratio(arm["ratio"])])
    sz = row("size")["details"]
    out.append(["sizes, x86-64 `-O2`", f"`aj_loop.o` {sz['loop_text_b']} B `.text`, {sz['loop_rodata_b']} B "
                f"`.rodata`; map {sz['map_rodata_b']} B `.rodata`; `aj_ctx_t` {sz['ctx_b']} B RAM", "", "", ""])
    bl = row("blend")
    if not bl["unavailable"]:
        out.append(["corner blend of `aj_step` per call (`bench/blend_layout.c`, callgrind)",
                    f"records of 16 floats (the C layout): {instr(bl['ours'])}",
                    f"one table per field (a `CHARACTERISTIC MAP`): {instr(bl['reference'])}", "",
                    ratio(bl["ratio"])])
    return _table(["row", "ours: median / min (instr/step)", "comparison: median / min (instr/step)",
                   "ratio, median / min", "instructions ratio"], out)


def osqp_choice(res: Results) -> str:
    """The OSQP settings the criterion chose, and the evidence: every pair tried."""
    r = res.row("osqp_u")
    if r["unavailable"]:
        return f"Without OSQP on the machine of this run there are no OSQP rows ({r['unavailable']}).\n"
    d = r["details"]
    errors = [res.row(n)["details"]["error_nm"] for n in ("osqp_u", "osqp_c", "osqp_u_mat", "osqp_c_mat")]
    cands = d["candidates"]
    eps_all = sorted({c["eps"] for c in cands}, reverse=True)
    checks = sorted({c["check"] for c in cands})
    cell = {(c["check"], c["eps"]): c for c in cands}

    def show(c):
        if c is None:
            return ""
        if c["instructions"] is not None:
            text = f"{instr(c['instructions'])}"
            return f"**{text}**" if (c["check"], c["eps"]) == (d["check_termination"], d["eps"]) else text
        return f"({sci(c['max_error'])} N m)" if not c["accurate"] else "accurate, not counted"

    table = _table(["check_termination", *(f"eps {sci(e, 1)}" for e in eps_all)],
                   [[str(k), *(show(cell.get((k, e))) for e in eps_all)] for k in checks])
    return (f"This run's choice ({d['criterion']}): **eps {sci(d['eps'], 1)} with check_termination "
            f"{d['check_termination']}**, worst first-move error {sci(max(errors))} N m against the float law's "
            f"{sci(d['law_error_nm'])} N m. Every pair tried, as callgrind instructions per step summed over "
            "the four OSQP rows where all their first moves are accurate, else (in parentheses) the worst "
            f"first-move error:\n\n{table}")


def startup(res: Results) -> str:
    """The start-up table of bench/startup.py."""
    rec = res.file("startup")
    f = rec["figures"]
    theirs = f["against_commit"]
    rows = []
    for case in f["cases"]:
        o = case["ours"]
        label = "`calib design` (the whole command)" if case["case"].startswith("calib design") else \
            f"`{case['case']}`"
        cells = [label, f"{sig(o['median'], 2)} s ({sig(o['min'], 2)})", ratio(o["over_python_median"])]
        if "theirs" in case:
            t = case["theirs"]
            cells.append(f"{sig(t['median'], 2)} s, {ratio(t['median'] / o['median'])} slower"
                         if case["case"] != "python -c pass" else f"{sig(t['median'], 2)} s")
        rows.append(cells)
    head = ["case", "median (min)", "/ `python -c pass`"]
    if theirs:
        head.append(f"before (`--against-commit {theirs[:10]}`, same run)")
    imports = f["import_ms"]
    before = f" ({imports['theirs']:.0f} ms before)" if "theirs" in imports else ""
    return (f"One run of `{rec['command']}` ({f['repeat']} runs of each case; {when(rec)}):\n\n"
            + _table(head, rows)
            + f"\n`python -X importtime` of `calib --help`: {imports['ours']:.0f} ms of imports{before}.\n")


def fast_paths(res: Results) -> str:
    """The fast paths' table of bench/fast_paths.py."""
    rec = res.file("fast_paths")
    rows = []
    for r in rec["figures"]:
        rows.append([f"`{r['name']}`: {r['what']}", f"{r['ours_label']}: {pair(r['ours'], r['ours_min'], r['unit'])}",
                     f"{r['reference_label']}: {pair(r['reference'], r['reference_min'], r['reference_unit'])}",
                     _ratios(r)])
    return (f"One run of `{rec['command']}` ({when(rec)}):\n\n"
            + _table(["row", "now: median / min", "before: median / min", "ratio, median / min"], rows))


def explicit_vs_implicit(res: Results) -> str:
    """What the explicit law saves against the same QP solved online (benchmarks.md, thesis section)."""
    row = res.row
    aj, law, ch = row("cstep"), row("law"), row("chol")
    o = {n: row(n) for n in ("osqp_u", "osqp_c", "osqp_u_mat", "osqp_c_mat")}
    if any(r["unavailable"] for r in o.values()) or aj["ours_instr"] is None:
        return ("What it saves per control step needs the OSQP rows with instruction counts, which the run of "
                "bench/results/run.json could not measure.\n")
    a = aj["ours_instr"]
    d = o["osqp_u"]["details"]
    means = sorted(r["details"]["iterations_mean"] for r in o.values())

    def q(n):
        return o[n]["reference_instr"]

    return (
        "What it saves per control step on x86-64 (`python -m bench.run --only cstep`; instruction counts, which "
        "do not move with load, and time ratios from the same run; see above): the whole `aj_step` (map "
        f"interpolation, feedforward, observer, law, limits) is {instr(a)} instructions; the same QP solved online "
        "by OSQP's generated C, fed a closed-loop sequence so it warm-starts from the previous sample as on an ECU "
        f"({sig(means[0], 2)}-{sig(means[-1], 2)} iterations per solve on average, "
        f"{o['osqp_u']['details']['iterations_max']} / {o['osqp_c']['details']['iterations_max']} at most), "
        f"at check_termination {d['check_termination']} and eps {sci(d['eps'], 1)} (the accurate setting with the fewest "
        f"instructions, above), is {kilo(q('osqp_u'))} instructions unconstrained and {kilo(q('osqp_c'))} with the "
        f"motor limits ({ratio(q('osqp_u') / a)} and {ratio(q('osqp_c') / a)}; {ratio(o['osqp_u']['ratio'])} and "
        f"{ratio(o['osqp_c']['ratio'])} in wall time, same run), and {kilo(q('osqp_u_mat'))} / "
        f"{kilo(q('osqp_c_mat'))} ({ratio(q('osqp_u_mat') / a)} / {ratio(q('osqp_c_mat') / a)}; "
        f"{ratio(o['osqp_u_mat']['ratio'])} / {ratio(o['osqp_c_mat']['ratio'])} in time) with the scheduled "
        "matrices re-sent every step, as gain scheduling over mass and gear needs. The cheapest online "
        f"alternative, the unconstrained QP with a cached Cholesky factor, is {instr(ch['reference_instr'])} "
        f"instructions ({ratio(ch['reference_instr'] / a)} the whole step, "
        f"{ratio(ch['reference_instr'] / law['reference_instr'])} the {instr(law['reference_instr'])}-instruction "
        "law it replaces), and only for one fixed operating point. qpOASES through CasADi is a call from Python, "
        "where the Python call dominates; its rows are kept and labelled as such.\n")


# ----- docs/c-api.md ----------------------------------------------------------------------------

def c_api_cost(res: Results) -> str:
    """Instructions, sizes and time of aj_step on x86-64."""
    sec = res.section("cstep")
    aj, goal, lash, sz = res.row("cstep"), res.row("callgrind"), res.row("callgrind_lash"), res.row("size")["details"]
    return (
        f"Cost and size (`python -m bench.run --only cstep`, gcc {sec['machine']['gcc']} `-O2`, x86-64): "
        f"{instr(goal['ours'])} instructions per `aj_step` with `AJ_CTRL_FEEDBACK` and {instr(lash['ours'])} with "
        f"`AJ_CTRL_LASH` (callgrind, inclusive, replaying {goal['details']['samples']} consecutive samples of a "
        f"closed-loop run, see [benchmarks.md](benchmarks.md); goals {goal['goal']:g} and {lash['goal']:g}). "
        f"`aj_loop.o`: {sz['loop_text_b']} B `.text`, {sz['loop_rodata_b']} B `.rodata` (the band tables of "
        "`aj_init` and the mode estimator, learning and hand-over of `empc_lash`). Default map `thesis_van.o`: "
        f"{sz['map_rodata_b']} B `.rodata` (the calibration tables of both maps, axes, EPK string, the map "
        f"scalars) and {sz['map_bss_b']} B `.bss` (the RAM records `aj_init` packs the tables into, both maps). "
        f"RAM: `aj_ctx_t` {sz['ctx_b']} B. `aj_step` takes {pair(aj['ours'], aj['ours_min'], aj['unit'])} (median / min "
        f"of {aj['ours_runs']} runs) per step in a tight loop ({when(sec)}). Against online QP solvers compiled "
        "to C, see [benchmarks.md](benchmarks.md).\n")


def _arm(res: Results) -> dict:
    r = res.row("armstep")
    if r["unavailable"]:
        raise RenderError(f"bench/results/run.json: armstep was not measured ({r['unavailable']}); "
                          "run python -m bench.run --only armstep where arm-none-eabi-gcc and valgrind are")
    return r


def c_api_target_size(res: Results) -> str:
    """Sizes and stack of the Cortex-M4F build."""
    r = _arm(res)
    d = r["details"]
    return (
        "Sizes of that build (`python -m bench.run --only armstep`, loop and default map, "
        f"{when(res.section('armstep'))}): `aj_loop.o` {d['loop_text_b']} B `.text` and {d['loop_rodata_b']} B "
        f"`.rodata` (budget {_budget('TEXT_BUDGET')} B `.text`), {d['loop_data_b']} B `.data`/`.bss` (all state is "
        f"the caller's `aj_ctx_t`); `aj_step` stack {d['stack_b']} B, {d['stack_kind']} (`-fstack-usage`; budget "
        f"{_budget('STACK_BUDGET')} B); default map `thesis_van.o` {d['map_rodata_b']} B `.rodata` (the tables) and "
        f"{d['map_bss_b']} B `.bss` (the RAM records of both maps).\n")


def c_api_armstep(res: Results) -> str:
    """The emulated target's instruction count and cycle estimate (a bullet of c-api.md)."""
    r = _arm(res)
    d = r["details"]
    model = d["cycle_model"]
    worst = f"{d['cycles_max'] / d['mhz']:.1f}"
    peak = f" ({worst} us at the maximum)" if worst != f"{d['us']:.1f}" else ""
    return (
        f"* instructions per `aj_step` counted on the target: {instr(r['ours'])} mean, {d['instructions_max']} max "
        f"on the {d['samples']} samples of the closed-loop sequence of `bench/c_step.c` (`python -m bench.run "
        f"--only armstep`, next to {instr(r['reference'])} on x86-64 by callgrind; {when(res.section('armstep'))}). "
        f"Estimated cycles (same command) {d['cycles']:.0f} mean, {d['cycles_max']} max: 1 cycle per instruction, "
        f"+{model['divide_sqrt']} for each `vdiv.f32`/`vsqrt.f32`, +{model['load_store']} per load or store "
        f"(pipelining of back-to-back accesses ignored), +{model['per_register']} per register of a "
        f"push/pop/multiple transfer, +{model['taken_branch']} per taken branch (pipeline refill), zero-wait-state "
        f"memory. At {d['mhz']:g} MHz that is {d['us']:.1f} us{peak}, {sig(d['sample_pct'], 2)} % of the "
        f"{d['ts_s'] * 1e3:g} ms sample. `tests/test_target_run.py` "
        "counts the thesis inputs with mass and gear sweeping every sample and records its figures in CI's "
        "output.\n")


# ----- other pages ------------------------------------------------------------------------------

def blend_layout(res: Results) -> str:
    """The two map layouts' blends (docs/calibration-tools.md)."""
    b, goal = res.row("blend"), res.row("callgrind")
    if b["unavailable"]:
        raise RenderError(f"bench/results/run.json: the blend row was not measured ({b['unavailable']})")
    return (
        "Reading the contiguous tables (one array per table) in `aj_step` would replace the 16-wide blend of the "
        f"packed records by one 4-corner gather per table: the blend alone goes from {instr(b['ours'])} to {instr(b['reference'])} instructions "
        "per call (`python -m bench.run --only cstep` runs `bench/blend_layout.c`, the two blends side by side, "
        f"under callgrind, gcc -O2 x86-64; {when(res.section('cstep'))}), in an `aj_step` that already uses "
        f"{instr(goal['ours'])} of its {goal['goal']:g}.\n")


def blend_layout_target(res: Results) -> str:
    """The two map layouts on the Cortex-M4F, and aj_step with each (docs/calibration-tools.md)."""
    rec = res.file("blend_layout_target")
    f = rec["figures"]
    tb, xb, st, cs = f["target_blend"], f["x86_blend"], f["target_step"], f["contiguous_step"]
    rows = [["corner blend, Cortex-M4F -Os (emulated), instructions per call",
             f"{instr(tb['blend_aos']['instructions_mean'])}", f"{instr(tb['blend_soa']['instructions_mean'])}"],
            ["the same, estimated cycles", f"{instr(tb['blend_aos']['cycles_mean'])}",
             f"{instr(tb['blend_soa']['cycles_mean'])}"],
            ["corner blend, x86-64 -O2 (callgrind), instructions per call", f"{instr(xb['blend_aos'])}",
             f"{instr(xb['blend_soa'])}"]]
    for ctl, label in (("empc", "FF + eMPC"), ("empc_lash", "`empc_lash`")):
        rows.append([f"`aj_step` {label} on the Cortex-M4F, mean / max instructions",
                     f"{instr(st[ctl]['instructions_mean'])} / {st[ctl]['instructions_max']}",
                     f"{instr(cs[ctl]['instructions_mean'])} / {cs[ctl]['instructions_max']} "
                     f"({cs[ctl]['increase_pct']:+.1f} %)"])
    goal = res.row("callgrind")
    extra = tb["blend_soa"]["instructions_mean"] - tb["blend_aos"]["instructions_mean"]
    cycles = tb["blend_soa"]["cycles_mean"] - tb["blend_aos"]["cycles_mean"]
    host = goal["ours"] + xb["blend_soa"] - xb["blend_aos"]
    return (f"`{rec['command']}` ({when(rec)}; the contiguous `aj_step` is the packed one measured, less the "
            "packed blend, plus the contiguous one: the blend is the only code of `aj_step` that reads the "
            "layout):\n\n" + _table(["", "packed `aj_point_t` records", "one contiguous table per quantity"], rows)
            + f"\nOn the target, contiguous tables cost {instr(extra)} instructions per step "
            f"({cs['empc']['increase_pct']:.1f} % of FF + eMPC's `aj_step`, about {cycles / 168.0:.2f} us at 168 MHz). "
            f"On x86-64 the vectorised packed blend is what keeps FF + eMPC at {instr(goal['ours'])} of its "
            f"{goal['goal']:g} instructions (`python -m bench.run --only cstep`); reading contiguous tables it would be "
            f"about {instr(host)}.\n")


def cli_sweep_speed(res: Results) -> str:
    """The sweep's speed (docs/cli.md, calib sweep)."""
    r = res.row("sweep")
    d = r["details"]
    return (
        "Speed (`python -m bench.run --only sweep`, see [benchmarks.md](benchmarks.md)): "
        f"{d['grid']} x {d['grid']} grid ({d['grid'] ** 2:,} points, Np {d['Np']}, Nc {d['Nc']}, observer, LQR, "
        "grid and midpoint verification) against a per-point loop of `design_point` without the midpoint check, "
        f"{r['ours_runs']} interleaved runs of each: {ratio(r['ratio'])} median over median, "
        f"{ratio(r['ratio_min'])} min over min ({when(res.section('sweep'))}); the ratio moves with the "
        "machine's load.\n")


def cli_plant_speed(res: Results) -> str:
    """The plant's speed (docs/cli.md, calib simulate)."""
    p, b = res.row("plant"), res.row("batch")
    n = b["details"]["vehicles"]
    return (
        "Speed (`python -m bench.run --only plant`, see [benchmarks.md](benchmarks.md)): the "
        f"{p['details']['scenario']} scenario closed loop (Python plant + Python loop) is {ratio(p['ratio'])} "
        f"(median over median of {p['ours_runs']} interleaved runs; {ratio(p['ratio_min'])} min over min) faster "
        f"than with the solve_ivp plant; {n} vehicles (mass, k, c spread) in one batch {ratio(b['ratio'])} faster "
        f"than the same {n} run one at a time ({when(res.section('plant'))}). A batch that needs only the metrics "
        "holds no trajectories (see [campaign.md](campaign.md#metrics-only-batch-simulation)).\n")


def identify_accuracy(res: Results) -> str:
    """The accuracy table of bench/identify_accuracy.py (docs/identify.md)."""
    rec = res.file("identify_accuracy")
    f = rec["figures"]
    rows = []
    for setting, s in f["settings"].items():
        for p, r in s["parameters"].items():
            tol = f"{r['tolerance_pct']:g} %" + (" or 0.005 rad" if p == "alpha" else "")
            rows.append([setting, f"`{p}`", f"{r['median_pct']:.2f} %", f"{r['p90_pct']:.2f} %", f"{r['p95_pct']:.2f} %",
                         f"{r['max_pct']:.2f} %", f"{r['within_pct']:.0f} % ({tol})", f"{r['coverage_pct']:.0f} %"])
    times = "; ".join(f"{k}: median {s['fit_time_median_s']:.2f} s, worst {s['fit_time_max_s']:.2f} s"
                      for k, s in f["settings"].items())
    return (f"`{rec['command']}` ({f['vehicles']} vehicles, seed {f['seed']}; {when(rec)}). |error| of each "
            "estimate against the truth:\n\n"
            + _table(["sensors", "parameter", "median", "90 %", "95 %", "worst", "within tolerance",
                      "95 % interval covers the truth"], rows)
            + f"\nFit time per trace ({times}).\n")


def identify_speed(res: Results) -> str:
    """The speed sentence of bench/identify_speed.py (docs/identify.md)."""
    rec = res.file("identify_speed")
    f = rec["figures"]
    s = f["seconds"]
    return (f"`{rec['command']}` (median (min) of {f['repeat']} interleaved runs; {when(rec)}): a {f['duration_s']:g} s "
            f"trace at 100 Hz ({f['rows']} rows) takes {sig(s['cli']['median'])} s ({sig(s['cli']['min'])}) with "
            f"`calib identify` as a user runs it (start-up, figures and files included; goal 30 s), of which the fit "
            f"is {sig(s['fit']['median'])} s ({sig(s['fit']['min'])}): {ratio(f['fit_over_plant'])} one simulation "
            f"of the same trace by the plant it fits ({sig(s['plant']['median'])} s), the whole command "
            f"{ratio(f['cli_over_plant'])}. The fit ran {f['simulations']} batched simulations.\n")


def empc_lash_cost(res: Results) -> str:
    """Instructions and target figures of empc_lash (docs/empc_lash.md, two bullets)."""
    goal, lash, arm = res.row("callgrind"), res.row("callgrind_lash"), _arm(res)
    d = arm["details"]
    return (
        "- **Instructions** per `aj_step` (callgrind, x86-64 `-O2`, float, the closed-loop sequence; "
        f"`python -m bench.run --only cstep`): {instr(lash['ours'])} with `AJ_CTRL_LASH` (goal {lash['goal']:g}), "
        f"{instr(goal['ours'])} with `AJ_CTRL_FEEDBACK` (goal {goal['goal']:g}).\n"
        "- **Cortex-M4F** (`python -m bench.run --only armstep`; the budgets asserted by "
        f"`tests/test_target_build.py`): `aj_loop.o` `.text` {d['loop_text_b']} B and the `aj_step` stack "
        f"{d['stack_b']} B (budgets {_budget('TEXT_BUDGET')} B / {_budget('STACK_BUDGET')} B); {instr(arm['ours'])} "
        f"mean / {d['instructions_max']} max instructions per `aj_step` on the emulated target with FF + eMPC on "
        "the closed-loop sequence.\n")


def safety_cost(res: Results) -> str:
    """What the checks cost (docs/safety.md)."""
    goal, lash, arm = res.row("callgrind"), res.row("callgrind_lash"), _arm(res)
    d = arm["details"]
    return (
        f"Cost of the checks: {instr(goal['ours'])} instructions per `aj_step` with FF + eMPC and "
        f"{instr(lash['ours'])} with `empc_lash` (callgrind, `python -m bench.run --only cstep`). The band checks "
        f"run in `aj_init` only. Cortex-M4F `-Os` `aj_loop.o`: {d['loop_text_b']} B `.text` and `aj_step` stack "
        f"{d['stack_b']} B (budgets {_budget('TEXT_BUDGET')} B and {_budget('STACK_BUDGET')} B; "
        "`python -m bench.run --only armstep`, the budgets asserted by `pytest tests/test_target_build.py`).\n")


def campaign_memory(res: Results) -> str:
    """The metrics-only batch's memory (docs/campaign.md)."""
    r = res.row("memory")
    d = r["details"]
    return (
        f"Peak RSS per vehicle over the pre-run RSS, {d['scenario']} scenario (`python bench/batch_memory.py "
        f"metrics {d['metrics_vehicles']}` / `... full {d['full_vehicles']}`, run by `python -m bench.run --only "
        f"plant`; {when(res.section('plant'))}): {sig(r['ours'])} MiB for {d['metrics_vehicles']} vehicles "
        f"(goal {d['goal_mib']:g} MiB), against {sig(r['reference'])} MiB with whole trajectories.\n")


def _scale(res: Results, engine: str) -> tuple[dict, dict]:
    rec = res.file(f"campaign_scale_{engine}")
    return rec, rec["figures"]


def campaign_scale(res: Results) -> str:
    """Throughput and memory of calib campaign for both engines (docs/campaign.md)."""
    labels = {"python": "`python` (default, the float64 spec loop)",
              "c": "`c` (the shipped float loop, one C call per sample for the chunk)"}
    rows, intro = [], None
    for engine, label in labels.items():
        rec, f = _scale(res, engine)
        mem = f["memory_flat_in_n"]
        rss = " / ".join(", ".join(f"{x:.0f}" for x in group) for group in mem["peak_rss_mib_per_worker"])
        rows.append([label, f"{sig(f['one_worker']['variant_runs_per_s'], 4)} variant-runs/s",
                     f"{sig(f['two_workers']['variant_runs_per_s'], 4)} variant-runs/s",
                     f"{f['speedup_2_over_1']:.2f}x", f"{rss} MiB", when_short(rec)])
        intro = intro or (
            f"**Scale** (this machine, {f['scenario']} scenario, chunks of {f['chunk_size']} variants; each row one "
            f"run of `python bench/campaign_scale.py --engine python|c`: {f['one_worker']['variants']} variants on "
            f"1 worker, {f['two_workers']['variants']} on 2, memory from {mem['variants'][0]} and "
            f"{mem['variants'][1]} variants on 2 workers, fresh LocalCluster per run, timing after a warm-up "
            "chunk; the machine's load during each run is in the last column):")
    mem_n = _scale(res, "python")[1]["memory_flat_in_n"]["variants"]
    table = _table(["engine", "1 worker", "2 workers", "speed-up (goal >= 1.6x)",
                    f"peak RSS per worker, N = {mem_n[0]} / {mem_n[1]}", "measured, load average start / end"],
                   rows)
    growth = [100 * (_scale(res, e)[1]["memory_flat_in_n"]["max_ratio_large_over_small"] - 1) for e in labels]
    loaded = []
    for engine in labels:
        rec, f = _scale(res, engine)
        m = rec["machine"]
        # The load at the start is the other jobs' (the run's own workers add to the load at the end).
        if f["speedup_2_over_1"] < 1.6 and m["load_start"][0] > m["cores"] - 1:
            loaded.append((engine, m))
    if loaded:
        # A missed goal next to its cause as measured: the other jobs' load on the same cores.
        loads = ", ".join(f"{m['load_start'][0]:.1f} (`{e}`)" for e, m in loaded)
        table += (f"\nThe speed-up goal is missed in this run, which started at a load average of {loads} on "
                  f"{loaded[0][1]['cores']} cores (the machine's other jobs and the runs just before it): with "
                  "more runnable processes than cores the second worker had no core of its own. Rerun the row on "
                  "an idle machine to test the goal.\n")
    per_worker = (_scale(res, "c")[1]["one_worker"]["variant_runs_per_s"]
                  / _scale(res, "python")[1]["one_worker"]["variant_runs_per_s"])
    return (f"{intro}\n\n{table}\nMemory is flat in N: the worker's peak RSS is set by the chunk (the metrics-only "
            f"simulation holds one event window per vehicle); {mem_n[1] // mem_n[0]}x the variants cost at most "
            f"{max(growth):.1f} % more. The C engine is {ratio(per_worker)} faster on one worker because the plant "
            "then dominates a step (with the Python engine the loop costs about as much as the plant); use it for "
            "large campaigns, it also exercises the code that ships.\n")


def campaign_1e5(res: Results) -> str:
    """The 10^5 variant-run campaign end to end (docs/campaign.md)."""
    rec = res.file("campaign_1e5")
    v = rec["figures"]["variants"]
    seconds = rec["machine"]["seconds"]
    command = rec["command"].replace("python -m calib_cli.main", "calib").replace("{tmp}/out", "OUTDIR")
    py = _scale(res, "python")[1]["two_workers"]["variant_runs_per_s"]
    est = v["total"] / py / 60.0
    return (
        f"**{v['total']:,} variant-runs of the {rec['figures']['campaign']['scenario']['name']} scenario** on this "
        f"machine (2 workers): `{command}` took {int(seconds // 60)} min {seconds % 60:.0f} s wall clock in all "
        "(goal 15 min): the chunks, then the summary, the plots and the re-simulated worst cases; "
        f"{v['ok']:,} ran, {v['failed']} failed ({when(rec)}). With the default `--engine python` the chunks alone "
        f"would take about {est:.0f} min at its 2-worker rate above ({v['total']:,} / {sig(py, 4)} s).\n")


def campaign_1e7(res: Results) -> str:
    """The paper estimate for 10^7 variant-runs (docs/campaign.md)."""
    n = 10 ** 7
    c, p = _scale(res, "c")[1], _scale(res, "python")[1]
    rate_c, rate_p = c["two_workers"]["variant_runs_per_s"] / 2, p["two_workers"]["variant_runs_per_s"] / 2
    wh_c, wh_p = n / rate_c / 3600, n / rate_p / 3600
    return (
        f"**Paper estimate for 10^7 variant-runs** of the {c['scenario']} scenario: at the measured 2-worker rate "
        f"per worker, {sig(rate_c, 4)} variant-runs/s with `--engine c`, 10^7 / {sig(rate_c, 4)} s = {wh_c:.1f} "
        f"worker-hours, so {math.ceil(wh_c)} single-threaded workers finish in one hour (with `--engine python`, "
        f"{sig(rate_p, 4)}/s per worker: {wh_p:.0f} worker-hours, {math.ceil(wh_p)} workers); that is "
        f"{n // c['chunk_size']:,} chunks of {c['chunk_size']}, a small task count for the Dask scheduler, and as "
        "many Parquet files written by the client.\n")


def xcp_figures(res: Results) -> str:
    """Round trip, DAQ throughput and target size of the XCP slave (docs/xcp.md)."""
    rec = res.file("xcp_figures")
    f = rec["figures"]
    rows = [[label, f"{sig(f[k]['median_us'])} us", f"{sig(f[k]['min_us'])} us", f"{sig(f[k]['p99_us'])} us"]
            for k, label in (("rtt_pyxcp", "pyxcp `shortUpload(4)`"),
                             ("rtt_bare", "the same packet from a bare UDP socket"))]
    d, t = f["daq"], f["target"]
    return (f"`{MAKERS['xcp_figures']}` ({when(rec)}; {f['rtt_pyxcp']['n']} requests each, the server polling "
            f"every {f['server_poll_while_waiting_s'] * 1e3:g} ms while it waits for the DAQ start):\n\n"
            + _table(["SHORT_UPLOAD round trip on loopback", "median", "min", "99th percentile"], rows)
            + f"\nDAQ: one list of {d['entries']} measurements ({d['payload_bytes']} B per sample) at the loop's "
            f"event while the thesis scenario runs unpaced: {sig(d['samples_per_s'])} samples/s, "
            f"{sig(d['bytes_per_s'] / 1e3)} kB/s of payload received by pyxcp, {d['samples_received']} of "
            f"{d['samples_run']} samples ({d['lost']} lost). On the Cortex-M4F (`{t['flags']}`): `aj_xcp.o` "
            f"{t['text_b']} B `.text`, {t['rodata_b']} B `.rodata`, {t['data_b']} B `.data`/`.bss`; the caller's "
            f"`aj_xcp_t` {t['ctx_b']} B of RAM with every DAQ pool.\n")


#: Block name -> function. The pages place them with <!-- bench:NAME:begin/end -->.
def ff_law_step(res: Results) -> str:
    """The optimal feedforward's instructions per step against the rate limiter (docs/optimal_feedforward.md)."""
    rec = res.file("ff_law_step")
    rows = rec["figures"]["rows"]
    table = _table(["scenario", "controller", "samples (busy)", "rate limiter [instr/step]", "optimal law [instr/step]",
                    "more", "busy samples: rate limiter / law / more"],
                   [[r["scenario"], r["controller"], f"{r['samples']} ({r['busy']})", instr(r["rate_limiter"]),
                     instr(r["law"]), f"{r['more']:+.1f}",
                     f"{instr(r['rate_limiter_busy'])} / {instr(r['law_busy'])} / {r['more_busy']:+.1f}"]
                    for r in rows])
    more = [r["more"] for r in rows]
    busy = [r["more_busy"] for r in rows]
    empc = next((r for r in rows if r["controller"] == "empc" and r["scenario"] == rows[0]["scenario"]), None)
    tail = (f" FF + eMPC with the law is {instr(empc['law'])} instructions per step on {empc['scenario']} (the rate "
            f"limiter's build: {instr(empc['rate_limiter'])}, its budget 300)." if empc else "")
    text = (f"`{rec['command']}` ({when(rec)}):\n\n{table}\n"
            f"The goal (at most 60 more than the rate limiter) is "
            f"{'met' if max(more) <= 60 else 'not met'} on the mean over each run "
            f"({min(more):+.1f} to {max(more):+.1f}) and {'met' if max(busy) <= 60 else 'not met'} in the busy "
            f"samples ({min(busy):+.1f} to {max(busy):+.1f}).{tail}\n")
    target = [r for r in rows if "cortex_m4f" in r]
    if not target:
        return text
    m4 = [(r, r["cortex_m4f"]["rate_limiter"], r["cortex_m4f"]["law"]) for r in target]
    table = _table(["scenario", "controller", "rate limiter [instr/step]", "optimal law [instr/step]", "more",
                    "busy samples: rate limiter / law / more", "cycles (estimate): rate limiter / law"],
                   [[r["scenario"], r["controller"], instr(a["instructions"]), instr(b["instructions"]),
                     f"{b['instructions'] - a['instructions']:+.1f}",
                     f"{instr(a['instructions_busy'])} / {instr(b['instructions_busy'])} / "
                     f"{b['instructions_busy'] - a['instructions_busy']:+.1f}",
                     f"{instr(a['cycles'])} / {instr(b['cycles'])}"] for r, a, b in m4])
    more = [b["instructions"] - a["instructions"] for _, a, b in m4]
    busy = [b["instructions_busy"] - a["instructions_busy"] for _, a, b in m4]
    return (text + f"\nOn the emulated Cortex-M4F (the same inputs; both builds cross-compiled with "
            f"arm-none-eabi-gcc -Os, every executed instruction of `aj_step` counted, cycles by the "
            f"emulator's estimate):\n\n{table}\nThere the law adds {min(more):+.1f} to {max(more):+.1f} "
            f"instructions per step on the mean and {min(busy):+.1f} to {max(busy):+.1f} in the busy "
            f"samples.\n")


BLOCKS = {
    "run-conditions": run_conditions,
    "run-table": run_table,
    "osqp-choice": osqp_choice,
    "startup": startup,
    "fast-paths": fast_paths,
    "explicit-vs-implicit": explicit_vs_implicit,
    "c-api-cost": c_api_cost,
    "c-api-target-size": c_api_target_size,
    "c-api-armstep": c_api_armstep,
    "blend-layout": blend_layout,
    "cli-sweep-speed": cli_sweep_speed,
    "cli-plant-speed": cli_plant_speed,
    "empc-lash-cost": empc_lash_cost,
    "identify-accuracy": identify_accuracy,
    "blend-layout-target": blend_layout_target,
    "identify-speed": identify_speed,
    "safety-cost": safety_cost,
    "campaign-memory": campaign_memory,
    "campaign-scale": campaign_scale,
    "campaign-1e5": campaign_1e5,
    "campaign-1e7": campaign_1e7,
    "xcp-figures": xcp_figures,
    "ff-law-step": ff_law_step,
}


#: Prose lines of a block are wrapped to this width (the pages' own); table rows never are.
WIDTH = 78


def wrap(markdown: str) -> str:
    """``markdown`` with every prose line wrapped at :data:`WIDTH` (a bullet's
    continuation indented under its text); table rows and blank lines kept."""
    import textwrap

    out = []
    for line in markdown.split("\n"):
        if not line or line.startswith("|"):
            out.append(line)
            continue
        bullet = re.match(r"[-*] ", line)
        lines = textwrap.wrap(line, WIDTH, subsequent_indent="  " if bullet else "", break_long_words=False,
                              break_on_hyphens=False)
        # A continuation that Markdown would read as a list item, heading, quote or table row stays on
        # the line before (a little past the width).
        kept = [lines[0]]
        for more in lines[1:]:
            if re.match(r"\s*(?:[-*+] |\d+[.)] |#|>|\|)", more):
                kept[-1] += " " + more.strip()
            else:
                kept.append(more)
        out.append("\n".join(kept))
    return "\n".join(out)


def render_blocks(res: Results) -> dict[str, str]:
    """Every block's Markdown."""
    out = {}
    for name, fn in BLOCKS.items():
        try:
            out[name] = wrap(fn(res))
        except (KeyError, TypeError, IndexError) as exc:
            raise RenderError(f"block bench:{name}: the results files lack a figure it needs ({exc!r}); "
                              "regenerate them (docs/benchmarks.md)") from None
    return out
