"""The README is the front door and the docs behind it cannot go stale (issue 23, item 6).

* the README stays short (at most 300 lines) with the Quick start's two
  commands, and links every page of ``docs/``;
* every relative link of the README and the docs resolves, anchors included
  (GitHub's heading slugs);
* every ``c`` block compiles against the repository's bundle (``maps/``);
* every ``sh`` block runs: the README's walkthrough command by command in
  an empty folder, each docs page's blocks in order in a folder that holds
  the repository's ``maps/`` (a copy), ``firmware_sim/`` and ``tests/``;
* every pinned name (metrics, checks, config keys, ``AJ_B_*`` bands, sensor
  fields) is documented where the README says.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_tool

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
_BLOCK = re.compile(r"^```(\w*)\n(.*?)^```\s*$", re.M | re.S)
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _blocks(text: str, lang: str) -> list[str]:
    return [body for kind, body in _BLOCK.findall(text) if kind == lang]


def _section(text: str, title: str) -> str:
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:] if end < 0 else text[start:end]


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation but - and _ dropped, spaces to -."""
    text = heading.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = _BLOCK.sub("", path.read_text(encoding="utf-8"))
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", text, re.M)}


def _env() -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("CALIB_TRACEBACK", None)
    return env


def _tool(name: str, why: str) -> str:
    """A command the blocks call: the venv's own (a2ltool, dask) or the system's."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else require_tool(name, why)


def _session(blocks: list[str]) -> str:
    """The blocks as one shell session, as a reader types them (a function or
    variable of one block is there in the next); each announces itself on
    stderr, so a failure shows which block it was in."""
    return "".join(f"echo '--- block {k + 1}' >&2\n{b}" for k, b in enumerate(blocks))


def _run(block: str, cwd: Path, what: str) -> str:
    res = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=cwd, env=_env(), capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, f"{what}: exit {res.returncode}\n--- block\n{block}\n--- stdout\n{res.stdout[-3000:]}" \
                                f"\n--- stderr\n{res.stderr[-3000:]}"
    return res.stdout


def test_readme_is_a_front_door():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 300
    quick = _section(text, "Quick start")
    assert _blocks(quick, "sh") == [
        "python3 -m venv .venv && .venv/bin/pip install . && .venv/bin/calib sweep\n",
        "python3 -m venv .venv && .venv/bin/pip install --no-compile '.[test]' && .venv/bin/pytest -q\n"]
    contents = _section(text, "Contents")
    for page in DOCS:
        assert f"(docs/{page.name})" in contents, page.name
    # .ci/run runs the README's test command verbatim
    assert ".venv/bin/pip install -q --no-compile '.[test]' && .venv/bin/pytest -q" in (ROOT / ".ci" / "run").read_text()


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_link_resolves(page):
    text = _BLOCK.sub("", page.read_text(encoding="utf-8"))
    for target in _LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue  # http(s), mailto
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        assert dest.exists(), f"{page.name}: link {target}: no such file"
        if anchor:
            assert dest.suffix == ".md" and anchor in _anchors(dest), f"{page.name}: link {target}: no such heading"


def test_every_c_block_compiles(tmp_path):
    cc = shutil.which("gcc") or pytest.skip("gcc is required")
    found = 0
    for page in PAGES:
        for k, body in enumerate(_blocks(page.read_text(encoding="utf-8"), "c")):
            src = tmp_path / f"{page.stem}_{k}.c"
            src.write_text(body)
            res = subprocess.run([cc, "-std=c99", "-ffp-contract=off", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                                  "-I", str(ROOT / "maps"), "-I", str(ROOT / "firmware_sim" / "ecu" / "c"), "-c", str(src),
                                  "-o", str(tmp_path / f"{src.stem}.o")], capture_output=True, text=True)
            assert res.returncode == 0, f"{page.name}, C block {k + 1}:\n{body}\n{res.stderr}"
            found += 1
    assert found >= 2


def test_the_walkthrough_runs_command_by_command(tmp_path):
    """README "A new vehicle, step by step": every block, in order, in an empty folder."""
    _tool("a2ltool", "the walkthrough's A2L step (pip install a2ltool, in the test extra)")
    blocks = _blocks(_section(README.read_text(encoding="utf-8"), "A new vehicle, step by step"), "sh")
    assert len(blocks) >= 5
    _run(_session(blocks), tmp_path, "the walkthrough")
    import json

    side = json.loads((tmp_path / "my_van" / "my_van.json").read_text())
    assert side["verification"]["passed"] is True and side["name"] == "my_van"
    assert json.loads((tmp_path / "my_van-verify" / "verify.json").read_text())["passed"] is True
    assert (tmp_path / "my_van-report" / "report.html").is_file()
    a2l = (tmp_path / "firmware.a2l").read_text()
    assert not re.search(r"ADDR_EPK 0x0\b", a2l) and "ADDR_EPK" in a2l
    assert (tmp_path / "my_van-imported" / "my_van.json").is_file()


#: Tools the docs pages' shell blocks need besides the venv's commands.
_PAGE_TOOLS = {"safety.md": ("clang",), "calibration-tools.md": ("a2ltool",), "campaign.md": ("dask",),
               "c-api.md": ()}
_SHELL_PAGES = [p for p in DOCS if _blocks(p.read_text(encoding="utf-8"), "sh")]


@pytest.mark.parametrize("page", _SHELL_PAGES, ids=[p.name for p in _SHELL_PAGES])
def test_every_docs_shell_block_runs(page, tmp_path):
    """Each page's blocks in order, from a folder laid out as the repository root."""
    for tool in _PAGE_TOOLS.get(page.name, ()):
        _tool(tool, f"the shell blocks of docs/{page.name}")
    shutil.copytree(ROOT / "maps", tmp_path / "maps")  # a copy: a block may write next to the map
    for name in ("firmware_sim", "tests"):
        (tmp_path / name).symlink_to(ROOT / name)
    _run(_session(_blocks(page.read_text(encoding="utf-8"), "sh")), tmp_path, f"docs/{page.name}")


def test_pinned_names_are_documented():
    from calib.config_units import CONFIG_UNITS
    from calib.map_bands import SCALAR_BANDS
    from calib.sensor_config import MassSensor, MotorSpeedSensor, WheelSpeedSensor
    from firmware_sim.closed_loop.metrics import METRIC_NAMES
    from firmware_sim.evaluation.sim_checks import LASH_CHECKS, LIMITED_METRICS

    readme = README.read_text(encoding="utf-8")
    cli = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    checks = ["grid_stability_empc", "midpoint_stability_empc", "grid_stability_lqr", "midpoint_stability_lqr",
              "filter_pole", "map_bands", "robust_stability_empc", "robust_stability_lqr",
              *(name for name, *_ in LIMITED_METRICS), *LASH_CHECKS]
    for name in (*METRIC_NAMES, *checks):
        assert f"`{name}`" in cli, name
        assert f"`{name}`" in readme, name
    config = (ROOT / "docs" / "config.md").read_text(encoding="utf-8")
    for key in CONFIG_UNITS:
        assert f"`{key}`" in config or f"`{key.split('.')[-1]}`" in config, key
    safety = (ROOT / "docs" / "safety.md").read_text(encoding="utf-8")
    header = (ROOT / "firmware_sim" / "ecu" / "c" / "aj_loop.h").read_text()
    for macro in sorted(set(re.findall(r"#define (AJ_B_\w+?)_(?:MIN|MAX) ", header))):
        assert f"`{macro}_MIN`" in safety, macro
    for key in SCALAR_BANDS:
        assert f"`{key}`" in safety, key
    sensors = (ROOT / "docs" / "sensors.md").read_text(encoding="utf-8")
    for model in (MotorSpeedSensor, WheelSpeedSensor, MassSensor):
        for field in model.model_fields:
            assert f"`{field}`" in sensors, field
