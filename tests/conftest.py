"""Shared fixtures: the built-in config and helpers to write variants."""

from __future__ import annotations

import contextlib
import copy
import io

# One BLAS thread for the whole session (its workers and subprocesses too),
# set before anything imports NumPy: see calib/blas_threads.py.
from calib.blas_threads import one_blas_thread

one_blas_thread()

import pytest  # noqa: E402
import yaml  # noqa: E402

from calib.config import default_config_text, load_config, parse_config  # noqa: E402


@pytest.fixture(scope="session")
def default_config():
    return load_config()


@pytest.fixture()
def default_data():
    """The built-in default as a mutable dict (fresh per test)."""
    return copy.deepcopy(yaml.safe_load(default_config_text()))


@pytest.fixture()
def write_config(tmp_path):
    """Write a config dict (or raw text) to a temp YAML file, return its path."""

    def _write(data, name="vehicle.yaml"):
        path = tmp_path / name
        path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
        return path

    return _write


def set_path(data, path, value, create=False):
    """Set the value at ``path`` (dict keys and list indices) in place; returns ``data``.

    ``create=True`` (fuzzed overlays): missing dicts on the way are created, and
    a path that cannot exist (through a scalar, a list index out of range)
    leaves ``data`` as it is. Otherwise a missing key raises (a typo in a test).
    """
    node = data
    *head, last = path
    for key in head:
        if not create:
            node = node[key]
        elif isinstance(node, dict):
            node = node.setdefault(key, {})
        elif isinstance(node, list) and isinstance(key, int) and key < len(node):
            node = node[key]
        else:
            return data
    if create and not (isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int) and last < len(node))):
        return data
    node[last] = value
    return data


def set_dotted(data, dotted, value):
    """Set ``data[a][b][c] = value`` for ``dotted = "a.b.c"`` in place; returns ``data``."""
    return set_path(data, dotted.split("."), value)


def config_with(data, **changes):
    """Copy of config data with dotted-path changes, e.g. {'controller.R': 2}, parsed."""
    data = copy.deepcopy(data)
    for dotted, value in changes.items():
        set_dotted(data, dotted, value)
    return parse_config(data)


def run_cli(capsys, *argv):
    """Run ``calib`` in-process: ``(exit code, stdout, stderr)``; arguments are str()-ed.

    An argparse error (``SystemExit``) gives its exit code, as the console script would.
    """
    from calib_cli.main import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


# --- tools that CI must have -------------------------------------------------
# A test that needs an external tool (clang, an emulator, a browser) skips with
# the reason on a developer machine that lacks it, but fails under CI=true,
# where .ci/run installs everything: a green CI must never hide a skipped check.

import os
import shutil

IN_CI = os.environ.get("CI", "").lower() == "true"


def require_tool(name, why=""):
    """Path of executable `name`; skip (locally) or fail (CI=true) without it."""
    path = shutil.which(name)
    if path is None:
        reason = f"{name} not found{': ' + why if why else ''}"
        if IN_CI:
            pytest.fail(f"{reason} (CI=true: .ci/run must install it)")
        pytest.skip(reason)
    return path


# --- figures printed at the end of the run -------------------------------------
# Checks that measure something (coverage, instruction counts, sizes) record the
# figure here; it is printed in the terminal summary, so CI's log shows it.

_FIGURES: list[tuple[str, str]] = []


def record_figure(name, value):
    """Print `name: value` in the summary at the end of the pytest run."""
    _FIGURES.append((str(name), str(value)))


def pytest_sessionfinish(session):
    # An xdist worker hands its figures to the controller, which prints them.
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:
        workeroutput["aj_figures"] = list(_FIGURES)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    _FIGURES.extend(tuple(f) for f in getattr(node, "workeroutput", {}).get("aj_figures", []))


def pytest_terminal_summary(terminalreporter):
    if _FIGURES:
        terminalreporter.section("figures")
        for name, value in sorted(_FIGURES):  # the workers' figures arrive in any order
            terminalreporter.write_line(f"{name}: {value}")


# --- running in parallel: pytest-xdist (addopts: -n auto --dist loadgroup) ------------
# Each worker process collects every test and runs the ones it is sent; tmp_path and
# tmp_path_factory are per worker. What the workers would otherwise share or build twice:
#
# * the hypothesis example database (.hypothesis/ in the working directory): one per
#   process, in a temporary directory removed at the end (CI's fresh clone never had one
#   to replay from; a failure prints its example and seed either way); no deadlines;
# * fixtures that take seconds to build: the tests that use them run on one worker (an
#   xdist group), so each is built once per run, not once per worker;
# * the order: groups and the longest tests are sent first, so no worker is left with a
#   long test at the end while the other idles.

#: Session fixtures that run ``calib report``: every test using one goes to one worker.
ONE_WORKER_FIXTURES = ("default_report", "discrepant_report")
#: Modules whose module-scoped fixtures cost seconds or hold processes: one worker each.
ONE_WORKER_MODULES = {
    "test_a2l.py": "the firmware ELF of each target (gcc, arm-none-eabi-gcc) and its a2ltool update",
    "test_c_sanitizers.py": "sanitized stress drivers (clang and gcc) and the libFuzzer builds",
    "test_c_static.py": "cppcheck's MISRA run over both precisions",
    "test_feedforward_map.py": "a sweep that fits the optimal feedforward's law at every grid point",
    "test_lash.py": "the goal scenarios' closed-loop runs",
    "test_mc_campaign.py": "a Dask LocalCluster with two worker processes",
    "test_qp_peers.py": "the bench's C driver with OSQP's generated code",
    "test_target_run.py": "the Cortex-M4F cross build and its emulator",
    "test_thesis_claims.py": "the thesis scenario's closed-loop runs",
}
#: Sent first (longest first): modules with a test of 15 s or more on this machine.
FIRST = ("test_c_coverage.py", "test_identify.py", "test_report.py", "test_c_sanitizers.py", "test_target_run.py",
         "test_bench_smoke.py", "test_metrics_stream.py", "test_verify.py", "test_thesis_claims.py")


def _coverage_profile():
    """``aj_coverage``: what tests/test_c_coverage.py's subprocess runs with. Derandomized
    (one fixed sequence of examples per test), so the coverage figure is the same with or
    without ``CI=true`` (hypothesis derandomizes by default on CI; a seed alone does not
    make a developer's run see the examples CI sees)."""
    from hypothesis import settings

    settings.register_profile("aj_coverage", derandomize=True, database=None, deadline=None)


_coverage_profile()


def pytest_configure(config):
    import shutil
    import tempfile

    from hypothesis import settings
    from hypothesis.database import DirectoryBasedExampleDatabase

    if config.getoption("hypothesis_profile", None) is None:
        folder = tempfile.mkdtemp(prefix="aj_hypothesis_")
        config.add_cleanup(lambda: shutil.rmtree(folder, ignore_errors=True))
        # deadline=None: no timed assertions (DESIGN.md), and a test process shares the
        # cores with the other workers: a pause is load, not a slow example.
        settings.register_profile("aj_per_process", database=DirectoryBasedExampleDatabase(folder), deadline=None)
        settings.load_profile("aj_per_process")


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = next((f for f in ONE_WORKER_FIXTURES if f in getattr(item, "fixturenames", ())), None)
        if group is None and item.path.name in ONE_WORKER_MODULES:
            group = item.path.stem
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    rank = {name: k for k, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))  # stable: each module keeps its order


# --- the built-in map and its C builds, once per test process --------------------

@pytest.fixture(scope="session")
def default_dataset(default_config):
    """The map dataset of the built-in default (``calib sweep``'s): read it, never change it."""
    from calib.sweep import map_dataset, sweep

    return map_dataset(sweep(default_config))


@pytest.fixture(scope="session")
def default_libs(default_dataset, tmp_path_factory):
    """``{"float": CLibrary, "double": CLibrary}``: the loop built with the default map.

    Shared by every test of the process: a test that breaks a map works on a copy
    (``lib.Map.from_buffer_copy``), never on ``lib.maps``.
    """
    from codegen.render import render_map
    from firmware_sim.ecu.c_binding import CLibrary

    files, work = render_map(default_dataset), tmp_path_factory.mktemp("default_libs")
    return {p: CLibrary(files, default_dataset.name, p, workdir=work) for p in ("float", "double")}


# --- the release report of the built-in map, built once per run -----------------

@pytest.fixture(scope="session")
def default_report(tmp_path_factory):
    """``(report.html path, verify.json dict)`` for ``maps/thesis_van.json`` with the defaults.

    verify.json comes from ``calib verify`` on the same map: the oracle of the
    report's verification section.
    """
    import json
    from pathlib import Path

    from calib_cli.main import main

    sidecar = Path(__file__).resolve().parent.parent / "maps" / "thesis_van.json"
    out = tmp_path_factory.mktemp("report")
    assert main(["report", str(sidecar), "-o", str(out / "r")]) == 0
    assert main(["verify", str(sidecar), "-o", str(out / "v")]) == 0
    return out / "r" / "report.html", json.loads((out / "v" / "verify.json").read_text())


#: What the record of :func:`discrepant_report` holds under ``checks``: a value
#: as ``calib import-dcm`` writes it, a dict with its own limit and result, a
#: check that today's verification does not have.
DISCREPANT_IMPORT_CHECKS = {"grid_stability_empc": 0.91, "filter_pole": -0.5, "sim_lash_impact_ratio": 0.45,
                            "sim_settling_time": {"value": 0.5, "limit": "<= 1 s", "passed": True},
                            "sim_retired_check": 1.0}


@pytest.fixture(scope="session")
def discrepant_report(tmp_path_factory):
    """The report of a map recorded as verified that fails today's checks, built once per run.

    The built-in van on a 3 x 3 grid with ``verification.max_lash_impact_ratio``
    0.05 (the robust check of ``empc_lash`` fails on any vehicle), written as
    ``calib import-dcm`` writes an edited map: ``verification.passed`` true,
    the cell K[1, 2, 0] (negative) times 1.5 in float32, and a
    ``dcm_import`` record of that change with :data:`DISCREPANT_IMPORT_CHECKS`.
    ``calib report --scenario tip_out --vehicles 1``.

    Returns
    -------
    dict
        ``path`` (report.html), ``code`` and ``err`` of the report command,
        ``verified_macro`` (the ``<NAME>_VERIFIED`` line of the map's header),
        ``old`` and ``new`` of the edited cell.
    """
    import dataclasses
    import re

    import numpy as np

    from calib.sweep import map_dataset, sweep
    from calib_cli.main import main
    from codegen.render import render_map

    data = yaml.safe_load(default_config_text())
    data["grid"]["mass"] = [1650.0, 2400.0, 3150.0]
    data["grid"]["gear_ratio"] = [6.5, 8.658, 12.0]
    data["verification"]["max_lash_impact_ratio"] = 0.05
    ds = map_dataset(sweep(parse_config(data)))
    K = ds.K.copy()
    old = float(np.float32(K[1, 2, 0]))
    assert old < 0, "the edit under test is x1.5 of a negative gain"
    K[1, 2, 0] = new = float(np.float32(old * 1.5))
    record = {"source": "edited.dcm", "parent_hash": "ab" * 32, "checks": DISCREPANT_IMPORT_CHECKS,
              "changes": [{"table": "thesis_van_K0", "mass": 2400.0, "gear_ratio": 12.0, "index": [1, 2],
                           "old": old, "new": new}]}
    ds = dataclasses.replace(ds, K=K, verification={**ds.verification, "passed": True, "allow_unstable": False,
                                                    "dcm_import": record})
    files = render_map(ds)
    out = tmp_path_factory.mktemp("discrepant")
    (out / "m").mkdir()
    (out / "m" / "thesis_van.json").write_bytes(files["thesis_van.json"])
    macro = re.search(r"#define (THESIS_VAN_VERIFIED \w+)", files["thesis_van.h"].decode()).group(1)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["report", str(out / "m" / "thesis_van.json"), "--scenario", "tip_out", "--vehicles", "1",
                     "-o", str(out / "r")])
    return {"path": out / "r" / "report.html", "code": code, "err": err.getvalue(), "verified_macro": macro,
            "old": old, "new": new}
