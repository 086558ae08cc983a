"""Line and branch coverage of ``aj_loop.c`` by the C-loop tests (gcov, gcovr).

A library loaded with ctypes writes its gcov counters (``.gcda``) only when
the process exits, so this test runs the C-loop test modules in a pytest
subprocess with ``AJ_C_COVERAGE=DIR``: :func:`firmware_sim.ecu.build.build_shared`
then builds every library of that run for coverage into DIR
(:data:`firmware_sim.ecu.build.COVERAGE_CFLAGS`: ``-O0 --coverage``, the blocks
out of line) from the shipped ``aj_loop.c`` itself, so the counters of every
build (both precisions, every map) are counts of one file. After the
subprocess has exited, gcovr adds them up. The subprocess runs hypothesis
derandomized (the ``aj_coverage`` profile of conftest.py), so the figure is the same on every run of the
same code, with or without ``CI=true``;
every branch counted is reached by a deterministic test as well.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import record_figure, require_tool
from firmware_sim.ecu.build import COVERAGE_ENV, c_source_path

REPO = Path(__file__).resolve().parent.parent
#: The tests whose coverage of aj_loop.c is measured: every module that runs the C loop through ctypes
#: (test_c_law.py: the optimal feedforward's build, AJ_FF_LAW, counted in the same file).
MODULES = ("tests/test_c_loop.py", "tests/test_loop_properties.py", "tests/test_loop_safety.py", "tests/test_c_law.py")
#: Branch coverage CI asserts (issue 9), percent.
BRANCH_MIN = 95.0


def _uncovered(report: dict, source: list[str]) -> list[str]:
    """Lines never run and lines with a branch never taken, with their text."""
    rows = []
    for f in report["files"]:
        for line in f["lines"]:
            counts = [b["count"] for b in line.get("branches", [])]
            if line["count"] == 0 or 0 in counts:
                text = source[line["line_number"] - 1].strip()
                rows.append(f"  line {line['line_number']} run {line['count']}x, branches taken {counts}: {text}")
    return rows


@pytest.mark.skipif(os.environ.get(COVERAGE_ENV), reason="already inside the coverage run")
def test_branch_coverage_of_the_loop(tmp_path):
    require_tool("gcc", "the coverage build of the loop")
    require_tool("gcov", "reads the coverage counters (part of gcc)")
    counters = tmp_path / "gcov"
    counters.mkdir()
    # Not an xdist worker itself (this test may run in one): the subprocess gets
    # none of the worker's variables, and runs its tests in one process (-n 0),
    # beside the other worker of this run rather than on top of it.
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    env[COVERAGE_ENV] = str(counters)
    # Run from an empty directory: `python -m` puts the working directory first
    # on sys.path, and from the checkout the subprocess would import the
    # source tree while this process imports the installed package (a
    # `pip install .`), so the counters would belong to another aj_loop.c
    # than the one looked up below.
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider",
                          "--hypothesis-profile=aj_coverage", "--rootdir", str(REPO), *(str(REPO / m) for m in MODULES)],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, "the C-loop tests failed in the coverage build:\n" + run.stdout[-4000:]
    gcda = sorted(p.name for p in counters.rglob("*.gcda"))
    assert any("_float_" in n for n in gcda) and any("_double_" in n for n in gcda), gcda

    src = c_source_path("aj_loop.c")
    full, summary = tmp_path / "coverage.json", tmp_path / "summary.json"
    subprocess.run([sys.executable, "-m", "gcovr", "--root", str(src.parent), "--filter", re.escape(str(src)) + "$",
                    "--json", str(full), "--json-summary", str(summary), str(counters)],
                   check=True, capture_output=True, text=True)
    s = json.loads(summary.read_text())
    assert [f["filename"] for f in s["files"]] == ["aj_loop.c"], f"no counters of {src} in {gcda}"
    record_figure("aj_loop.c line coverage [%]", f"{s['line_percent']} ({s['line_covered']}/{s['line_total']})")
    record_figure("aj_loop.c branch coverage [%]",
                  f"{s['branch_percent']} ({s['branch_covered']}/{s['branch_total']}, goal >= {BRANCH_MIN})")
    report = json.loads(full.read_text())
    # The law build's counters are in the sum (its code is compiled under AJ_FF_LAW only): the law's
    # FIR is run, its bands in aj_init checked.
    lines = src.read_text().splitlines()
    counts = {ln["line_number"]: ln["count"] for f in report["files"] for ln in f["lines"]}
    for needle in ("out = out + (taps[k] * win[k]);", "ok = (aj_ff_law_usable(m) != 0u) ? 1 : 0;"):
        at = [k + 1 for k, text in enumerate(lines) if needle in text]
        assert at and all(counts.get(k, 0) > 0 for k in at), f"the law build's line {needle!r} was not counted"
    missing = _uncovered(report, lines)
    assert s["branch_total"] > 100 and s["branch_percent"] >= BRANCH_MIN, (
        f"branch coverage {s['branch_percent']} % < {BRANCH_MIN} %; not covered:\n" + "\n".join(missing))
