"""Shared fixtures: the built-in config and helpers to write variants."""

from __future__ import annotations

import contextlib
import copy
import io

import pytest
import yaml

from calib.config import default_config_text, load_config, parse_config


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


def pytest_terminal_summary(terminalreporter):
    if _FIGURES:
        terminalreporter.section("figures")
        for name, value in _FIGURES:
            terminalreporter.write_line(f"{name}: {value}")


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
