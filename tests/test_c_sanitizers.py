"""Sanitizers and fuzzing of the C ECU loop (docs/safety.md, "Sanitizers and fuzzing").

The loop (``firmware_sim/ecu/c/aj_loop.c``) and the committed default map
(``maps/thesis_van.c``, eMPC and LQR) are built with AddressSanitizer and
UBSan (``SANITIZE``), float and double, together with

* the stress driver ``tests/c/aj_stress.c``: ``STEPS`` random samples from a
  seeded generator (special values on every input, bursts, random
  ``aj_reset``/``aj_init``, invalid controllers and options, corrupted maps,
  every controller), checked after every operation by the invariants of
  ``tests/c/aj_invariants.h``; with clang and with gcc, which must print the
  same summary;
* the libFuzzer harness ``tests/c/aj_fuzz.c`` (clang only), run for
  ``AJ_FUZZ_SECONDS`` in total (default 24 under CI=true, 8 otherwise),
  split between the precisions and the two builds (the rate limiter's and the
  optimal feedforward's, ``AJ_FF_LAW``), with a fixed seed and a generated seed
  corpus.

Every run must end with 0 violations and no sanitizer report. The checks are
shown to bite: sabotaged outputs and states, a wrong fault rule, an
out-of-bounds read and a float division by zero are each reported.
"""

from __future__ import annotations

import os
import re
import struct
import subprocess
from pathlib import Path

import pytest

from conftest import IN_CI, record_figure, require_tool
from firmware_sim.ecu.build import REQUIRED_CFLAGS, WARNING_CFLAGS

ROOT = Path(__file__).resolve().parent.parent
HARNESS = ROOT / "tests" / "c"
LOOP = ROOT / "firmware_sim" / "ecu" / "c"
MAPS = ROOT / "maps"
MAP_SOURCE = MAPS / "thesis_van.c"

SANITIZERS = "address,undefined,float-divide-by-zero,float-cast-overflow"
SANITIZE = (f"-fsanitize={SANITIZERS}", "-fno-sanitize-recover=all")
DEBUG = ("-O1", "-g", "-fno-omit-frame-pointer")
STEPS = 1_000_000
SEED = 1
FUZZ_SECONDS = int(os.environ.get("AJ_FUZZ_SECONDS", "24" if IN_CI else "8"))
#: What a sanitizer prints when it finds something.
SANITIZER_REPORT = re.compile(r"AddressSanitizer|LeakSanitizer|UndefinedBehaviorSanitizer|runtime error:")
#: Sanitizer runtime options: stop at the first report, leaks count.
RUNTIME_ENV = {"ASAN_OPTIONS": "halt_on_error=1:detect_leaks=1:abort_on_error=0",
               "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}
PRECISIONS = ("float", "double")


def _defines(precision):
    return ["-DAJ_REAL_IS_DOUBLE"] if precision == "double" else []


def _compile(cc, out, main_source, precision, extra=(), maps=MAPS):
    """cc with the loop's required and warning flags (firmware_sim/ecu/build.py),
    the sanitizers and ``extra``; the harness, the loop and the map (of the folder ``maps``)."""
    cmd = [cc, *REQUIRED_CFLAGS, *WARNING_CFLAGS, *DEBUG, *extra, *_defines(precision),
           f"-I{maps}", f"-I{LOOP}", str(main_source), str(LOOP / "aj_loop.c"), str(Path(maps) / MAP_SOURCE.name),
           "-lm", "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    return out


def _run(cmd, **kw):
    env = {**os.environ, **RUNTIME_ENV, **kw.pop("env", {})}
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env, **kw)


def _summary(stdout):
    """The driver's summary line as a dict of counts."""
    line = [ln for ln in stdout.splitlines() if ln.startswith("aj_stress ")]
    assert len(line) == 1, stdout
    return line[0], {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line[0])}


CLASSES = ("out_nonfinite", "torque_range", "dff_range", "fault_rule", "state_nonfinite", "state_reset",
           "safe_output", "clip_flags", "ctx", "init")


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("sanitizers")


_BUILDS: dict = {}


def _stress(build_dir, cc, precision, extra=(), tag="", maps=MAPS):
    """The sanitized stress driver built with cc (cached per module run)."""
    key = (cc, precision, tuple(extra), str(maps))
    if key not in _BUILDS:
        out = build_dir / f"aj_stress_{cc}_{precision}{tag}"
        _BUILDS[key] = _compile(cc, out, HARNESS / "aj_stress.c", precision, (*SANITIZE, *extra), maps=maps)
    return _BUILDS[key]


@pytest.fixture(scope="module")
def law_maps(tmp_path_factory):
    """The default map's C files with an optimal feedforward law (``AJ_FF_LAW``), as a folder."""
    from codegen.render import render_map
    from codegen.sidecar import load_sidecar
    from law_maps import with_synthetic_law

    folder = tmp_path_factory.mktemp("law_maps")
    for name, data in render_map(with_synthetic_law(load_sidecar(MAPS / "thesis_van.json"))).items():
        (folder / name).write_bytes(data)
    assert b"#define AJ_FF_LAW 1" in (folder / "aj_record.h").read_bytes()
    return folder


@pytest.mark.parametrize("build", ["rate_limiter", "optimal"])
@pytest.mark.parametrize("precision", PRECISIONS)
def test_stress_driver_under_sanitizers(request, build_dir, precision, build):
    """10^6 steps, clang and gcc: exit 0, 0 violations in every class, every
    controller and map, faults, inits, refusals, resets and corrupted maps all
    exercised; no sanitizer report; both compilers print the same summary. Both
    builds: the rate limiter's (the default map) and the optimal feedforward's
    (AJ_FF_LAW, the law in place of the rate limiter in every mode but none)."""
    require_tool("clang", "the sanitizer stress run (ASan/UBSan runtimes: libclang-rt-14-dev)")
    maps = MAPS if build == "rate_limiter" else request.getfixturevalue("law_maps")
    lines = {}
    for cc in ("clang", "gcc"):
        require_tool(cc, "the sanitizer stress run")
        proc = _run([_stress(build_dir, cc, precision, tag=f"_{build}", maps=maps), STEPS, SEED])
        assert not SANITIZER_REPORT.search(proc.stderr), proc.stderr[-4000:]
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert proc.stderr == ""
        line, c = _summary(proc.stdout)
        assert c["steps"] == STEPS and c["violations"] == 0, line
        assert all(c[k] == 0 for k in CLASSES), line
        assert c["state_resets"] == 0, line
        # Every mode and every kind of operation was exercised, not just some.
        assert min(c["none"], c["ff"], c["empc"], c["lqr"], c["lash"]) > STEPS // 20, line
        assert c["none"] + c["ff"] + c["empc"] + c["lqr"] + c["lash"] == STEPS
        # The traversal law ran, not only its contact mode. The drive has no plant: the motor never follows
        # the law's torque, so each gap phase ends at the stall test within a few samples.
        assert c["lash_gap"] > STEPS // 2000, line
        assert c["faults"] > STEPS // 50 and c["saturated"] > 0, line
        assert c["inits"] > 100 and c["refused"] > 10 and c["resets"] > 100 and c["null_calls"] > 10, line
        assert c["corrupt_accepted"] > 0 and c["corrupt_inits"] > c["corrupt_accepted"], line
        lines[cc] = line
        record_figure(f"sanitizer stress {cc} {precision} {build} (seed {SEED}): steps, violations, sanitizer reports; "
                      "steps none/ff/empc/lqr/empc_lash (in the gap); faults; inits, refused, resets; corrupted maps accepted",
                      f"{c['steps']}, {c['violations']}, 0; {c['none']}/{c['ff']}/{c['empc']}/{c['lqr']}/{c['lash']} "
                      f"({c['lash_gap']}); "
                      f"{c['faults']}; {c['inits'] + c['corrupt_inits']}, {c['refused']}, {c['resets']}; "
                      f"{c['corrupt_accepted']} of {c['corrupt_inits']}")
    # The same random sequence and the same decisions with both compilers.
    assert lines["clang"] == lines["gcc"]


@pytest.mark.parametrize("sabotage,cls", [(1, "out_nonfinite"), (2, "dff_range"), (3, "fault_rule"),
                                          (4, "state_nonfinite"), (5, "state_reset")])
def test_stress_driver_reports_a_sabotaged_output_or_state(build_dir, sabotage, cls):
    """The checks can fail: every 1000th step one output or state value is
    corrupted after aj_step; the driver counts it in its class and exits 1."""
    require_tool("clang", "the sanitizer stress run")
    proc = _run([_stress(build_dir, "clang", "float"), 20000, SEED, sabotage])
    line, c = _summary(proc.stdout)
    assert proc.returncode == 1, line
    assert c[cls] >= 20 and c["violations"] >= 20, line
    assert "violation at step 999 " in proc.stderr


@pytest.mark.parametrize("precision", PRECISIONS)
def test_stress_driver_reports_a_wrong_fault_rule(build_dir, precision):
    """A checker whose fault rule forgets the gear band's upper end
    (-DAJ_INV_MUTANT_GEAR_RULE) disagrees with the loop: fault_rule violations."""
    require_tool("clang", "the sanitizer stress run")
    exe = _stress(build_dir, "clang", precision, ("-DAJ_INV_MUTANT_GEAR_RULE",), "_mutant")
    proc = _run([exe, 200000, SEED])
    line, c = _summary(proc.stdout)
    assert proc.returncode == 1 and c["fault_rule"] > 0, line


@pytest.mark.parametrize("sabotage,report", [(6, "AddressSanitizer: global-buffer-overflow"),
                                             (7, "runtime error: division by zero")])
def test_sanitizers_are_active(build_dir, sabotage, report):
    """A read one past the map's mass axis and a float division by zero in
    the driver are reported and stop the run (-fno-sanitize-recover=all)."""
    require_tool("clang", "the sanitizer stress run")
    for cc in ("clang", "gcc"):
        proc = _run([_stress(build_dir, cc, "float"), 5000, SEED, sabotage])
        assert proc.returncode != 0 and report in proc.stderr, (cc, proc.stderr[-2000:])
        assert "aj_stress " not in proc.stdout  # stopped at the report


# --- libFuzzer ----------------------------------------------------------------

def _real(precision, x):
    return struct.pack("<d" if precision == "double" else "<f", x)


def seed_corpus(precision):
    """A few programs for aj_fuzz.c (its opcode table): a realistic drive, a
    bad gear burst, special values, a reset, a corrupted-map init, NULL calls."""
    R = lambda *xs: b"".join(_real(precision, x) for x in xs)  # noqa: E731
    nan, inf = float("nan"), float("inf")
    drive = b"\x04" + b"".join(bytes([3, 128 + k, 128 + k // 8, 200, 60, 110]) for k in range(0, 120, 8))
    bursts = (b"\x05" + bytes([0]) + R(173.16, 20.0, 50.0, 1800.0, 8.658) + bytes([4, 100])
              + b"".join(bytes([1]) + R(173.16, 20.0, 50.0, 1800.0, g) for g in (0.0, -0.0, 1e-40, 1e-20, -8.658))
              + bytes([4, 50]))
    specials = b"\x02" + b"".join(bytes([0]) + R(*v) for v in [
        (nan, 0.0, 0.0, 1800.0, 8.658), (3000.0, 500.0, 250.0, 4725.0, 18.0), (-inf, inf, 1e30, -1.0, nan),
        (1e-45, -1e-45, -250.0, 1100.0, 4.333333333333333)]) + bytes([4, 20])
    reset = b"\x04" + bytes([5]) + R(nan, 1e30, 0.0) + bytes([4, 10, 5]) + R(120.0, 2000.0, 9.0) + bytes([4, 30])
    corrupt = (b"\x02" + bytes([6, 3, 1, 0]) + R(10.0, 1800.0, 8.658) + bytes([3, 0]) + R(1e4) + bytes([4, 40])
               + bytes([6, 2, 241, 230]) + R(0.0, 1800.0, 8.658) + bytes([7, 4]) + R(0.0))
    null = b"\x00" + bytes([7]) + R(0.0, 1800.0, 8.658) + bytes([6, 0, 250, 0]) + R(0.0, 1800.0, 8.658)
    return {"drive": drive, "bursts": bursts, "specials": specials, "reset": reset, "corrupt": corrupt, "null": null}


#: The builds libFuzzer runs: the default map's (the rate limiter) and the same map with a law (AJ_FF_LAW).
FUZZ_BUILDS = ("rate_limiter", "optimal")
_FUZZ_FLAGS = (f"-fsanitize=fuzzer,{SANITIZERS}", "-fno-sanitize-recover=all")


@pytest.fixture(scope="module")
def fuzzers(build_dir):
    require_tool("clang", "the libFuzzer harness (clang -fsanitize=fuzzer, libclang-rt-14-dev)")
    return {p: _compile("clang", build_dir / f"aj_fuzz_{p}", HARNESS / "aj_fuzz.c", p, _FUZZ_FLAGS) for p in PRECISIONS}


def _fuzzer(request, build, precision):
    """The libFuzzer executable of ``build`` and ``precision`` (the law's compiled when first asked for)."""
    if build == "rate_limiter":
        return request.getfixturevalue("fuzzers")[precision]
    require_tool("clang", "the libFuzzer harness (clang -fsanitize=fuzzer, libclang-rt-14-dev)")
    key = ("fuzz", precision, "optimal")
    if key not in _BUILDS:
        _BUILDS[key] = _compile("clang", request.getfixturevalue("build_dir") / f"aj_fuzz_{precision}_optimal",
                                HARNESS / "aj_fuzz.c", precision, _FUZZ_FLAGS, maps=request.getfixturevalue("law_maps"))
    return _BUILDS[key]


def _fuzz(exe, corpus, seconds, artifacts, env=None, runs=None):
    cmd = [exe, f"-max_total_time={seconds}", "-seed=1", "-print_final_stats=1", "-timeout=20",
           f"-artifact_prefix={artifacts}/", str(corpus)]
    if runs is not None:
        cmd.insert(1, f"-runs={runs}")
    return _run(cmd, env=env or {}, timeout=seconds + 120)


@pytest.mark.parametrize("build", FUZZ_BUILDS)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_fuzzer_finds_nothing(request, tmp_path, precision, build):
    """libFuzzer for a quarter of AJ_FUZZ_SECONDS per precision and build (the rate limiter's, the
    optimal feedforward's law): executions > 0, exit 0, no crash artifact, no sanitizer report."""
    seconds = max(1, FUZZ_SECONDS // (len(PRECISIONS) * len(FUZZ_BUILDS)))
    corpus, artifacts = tmp_path / "corpus", tmp_path / "artifacts"
    corpus.mkdir()
    artifacts.mkdir()
    for name, data in seed_corpus(precision).items():
        (corpus / name).write_bytes(data)
    proc = _fuzz(_fuzzer(request, build, precision), corpus, seconds, artifacts)
    log = proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert not SANITIZER_REPORT.search(log) and "aj_fuzz: invariant violated" not in log, log[-4000:]
    assert list(artifacts.iterdir()) == []
    runs = int(re.search(r"stat::number_of_executed_units:\s*(\d+)", log).group(1))
    rate = int(re.search(r"stat::average_exec_per_sec:\s*(\d+)", log).group(1))
    done = re.search(r"DONE\s+cov: (\d+) ft: (\d+) corp: (\d+)", log)
    assert runs > 0 and done, log[-2000:]
    record_figure(f"libFuzzer {precision} {build} ({seconds} s, -seed=1): executions, exec/s, cov, ft, corpus, crashes",
                  f"{runs}, {rate}, {done.group(1)}, {done.group(2)}, {done.group(3)}, 0")


def test_fuzzer_finds_a_sabotaged_fault_flag(fuzzers, tmp_path):
    """The harness can fail: with AJ_FUZZ_SABOTAGE=3 (the fault flag flipped
    every 1000th step) libFuzzer stops with the invariant's report and a crash
    artifact."""
    corpus, artifacts = tmp_path / "corpus", tmp_path / "artifacts"
    corpus.mkdir()
    artifacts.mkdir()
    for name, data in seed_corpus("float").items():
        (corpus / name).write_bytes(data)
    proc = _fuzz(fuzzers["float"], corpus, 60, artifacts, env={"AJ_FUZZ_SABOTAGE": "3"}, runs=1_000_000)
    assert proc.returncode != 0
    assert "aj_fuzz: invariant violated in step" in proc.stderr and "fault_rule" in proc.stderr, proc.stderr[-2000:]
    assert any(p.name.startswith("crash-") for p in artifacts.iterdir())
