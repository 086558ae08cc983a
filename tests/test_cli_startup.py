"""``calib`` starts at once: what ``--help``, ``init`` and argument parsing import (not how long they take).

Each case runs in a fresh interpreter and lists the modules it imported:
none of the heavy libraries, and no sub-command module but the one run.
Times are measured by ``python bench/startup.py``, never asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from calib_cli.main import COMMANDS, build_parser

#: Libraries that take tens to hundreds of milliseconds to import.
HEAVY = ("numpy", "scipy", "matplotlib", "pydantic", "pydantic_core", "dask", "distributed", "asammdf", "pyarrow",
         "jinja2", "casadi", "control", "yaml", "mdfreader", "elftools", "unicorn")

_PROBE = """
import json, sys
from calib_cli.main import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
json.dump({"code": code, "modules": sorted(sys.modules)}, sys.stderr)
"""


def _imported(*argv):
    proc = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, timeout=120)
    # argparse prints its own lines first; the probe's JSON is the last thing on stderr
    report = json.loads(proc.stderr[proc.stderr.rindex('{"code"'):])
    heavy = sorted({m.split(".")[0] for m in report["modules"]} & set(HEAVY))
    commands = sorted(m for m in report["modules"] if m.startswith("calib_cli.") and m != "calib_cli.main")
    return report["code"], heavy, commands, proc.stdout


def test_help_imports_no_heavy_module_and_no_command():
    code, heavy, commands, out = _imported("--help")
    assert code == 0 and heavy == [] and commands == []
    for name, _, help_text in COMMANDS:
        assert name in out and help_text[:40] in out


def test_init_imports_no_heavy_module(tmp_path):
    code, heavy, commands, out = _imported("init")
    assert code == 0 and heavy == [] and commands == ["calib_cli.init_cmd"]
    assert out.startswith("#") and "vehicle:" in out
    code, heavy, _, _ = _imported("init", str(tmp_path / "van.yaml"))
    assert code == 0 and heavy == [] and (tmp_path / "van.yaml").is_file()


@pytest.mark.parametrize("name, module", [(n, m) for n, m, _ in COMMANDS])
def test_parsing_a_command_imports_only_that_command(name, module):
    # --help of the command, and an argument error: both are argument parsing only.
    for argv in ([name, "--help"], [name, "--no-such-flag"]):
        code, heavy, commands, _ = _imported(*argv)
        assert code == (0 if argv[-1] == "--help" else 2), argv
        assert heavy == [], (argv, heavy)
        # import-dcm's module uses the DCM verification helpers of calib verify EDITED.dcm
        assert set(commands) <= {f"calib_cli.{module}", "calib_cli.dcm_verify"} and f"calib_cli.{module}" in commands


def test_command_list_equals_the_registered_commands():
    # The lazy listing (names and helps from COMMANDS) is what registering every command gives.
    assert build_parser(set()).format_help() == build_parser().format_help()
    full = build_parser()
    sub = next(a for a in full._actions if a.__class__.__name__ == "_SubParsersAction")
    assert [(c.dest, c.help) for c in sub._choices_actions] == [(n, h) for n, _, h in COMMANDS]
