"""The docs' benchmark figures have one source: the committed results files (issue 28, item 5).

Nothing is measured here: the blocks are rendered from ``bench/results/*.json``
(``bench/render.py``) and compared with the pages, and every results file
must name the commit it was measured on and the machine.
"""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_tool

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}_t", ROOT / "bench" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def render():
    return _load("render")


def _records():
    """Every record with its own machine: run.json's sections and the other files."""
    out = {}
    for path in sorted(RESULTS.glob("*.json")):
        data = json.loads(path.read_text())
        if path.name == "run.json":
            out.update({f"run.json {bench}": sec for bench, sec in data["benches"].items()})
        else:
            out[path.name] = data
    return out


def test_every_committed_block_equals_its_rendering(render):
    stale = render.stale_blocks()
    assert stale == [], f"stale benchmark blocks (run python -m bench.render): {stale}"


def test_results_name_their_commit_and_machine():
    require_tool("git", "the results files name a commit of this repository")
    machine_fields = _load("record").MACHINE_FIELDS
    records = _records()
    assert {"run.json sweep", "run.json plant", "run.json cstep", "run.json armstep", "fast_paths.json",
            "startup.json"} <= set(records)
    for name, rec in records.items():
        m = rec["machine"]
        assert set(machine_fields) <= set(m), f"{name}: machine lacks {set(machine_fields) - set(m)}"
        assert m["cores"] >= 1 and m["cpu"] and len(m["load_start"]) == 3 and len(m["load_end"]) == 3, name
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", m["date"]), name
        # Measured on committed code, and that commit is in this repository's history.
        assert m["dirty"] is False, f"{name} was measured with uncommitted changes: {m['dirty_files']}"
        assert re.fullmatch(r"[0-9a-f]{40}", m["commit"] or ""), name
        known = subprocess.run(["git", "merge-base", "--is-ancestor", m["commit"], "HEAD"], cwd=ROOT,
                               capture_output=True)
        assert known.returncode == 0, f"{name}: commit {m['commit']} is not in the history of HEAD"
        # Full runs only: a smoke run's figures are not results.
        assert not rec.get("quick") and "--quick" not in rec["command"], name


def test_check_names_the_stale_block(render, tmp_path):
    # A copy of the pages with one figure of one block changed by hand.
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    for page in (ROOT / "docs").glob("*.md"):
        shutil.copy(page, tmp_path / "docs" / page.name)
    page = tmp_path / "docs" / "cli.md"
    text = page.read_text()
    start = text.index("<!-- bench:cli-sweep-speed:begin -->")
    digit = re.compile(r"\d").search(text, start).start()
    page.write_text(text[:digit] + ("1" if text[digit] != "1" else "2") + text[digit + 1:])
    assert render.stale_blocks(tmp_path, RESULTS) == ["docs/cli.md: bench:cli-sweep-speed"]
    # Rendering puts it back, byte for byte.
    fresh = render.render_all(tmp_path, RESULTS)[page][1]
    assert fresh == text


def test_a_marker_without_a_renderer_is_an_error(render, tmp_path):
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    for page in (ROOT / "docs").glob("*.md"):
        shutil.copy(page, tmp_path / "docs" / page.name)
    with (tmp_path / "docs" / "safety.md").open("a") as fh:
        fh.write("\n<!-- bench:no-such-block:begin -->\n<!-- bench:no-such-block:end -->\n")
    with pytest.raises(render.RenderError, match="no-such-block has no renderer"):
        render.stale_blocks(tmp_path, RESULTS)


def test_the_command_line_check_passes():
    res = subprocess.run([sys.executable, "-m", "bench.render", "--check"], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


#: How a benchmark figure reads when typed into a page (outside a rendered block).
HAND_FIGURES = re.compile(
    r"\b\d[\d.,]*\s?(?:ns|us)\b"                 # a time per step
    r"|\b\d[\d.,]*k? instructions\b"               # an instruction count
    r"|\b\d[\d.,]* variant-runs/s\b"               # a campaign rate
    r"|\b\d[\d.,]* MiB (?:per|for|with)\b"          # a memory figure
    r"|\bload average (?:of )?(?:about )?\d"        # the load of a run
    r"|\b\d[\d.,]*x (?:faster|slower)\b"            # a speed-up
)


def test_no_benchmark_figure_is_typed_by_hand(render):
    blocks = render.BLOCK
    code = re.compile(r"^```.*?^```", re.S | re.M)
    found = []
    for page in render.pages():
        text = code.sub("", blocks.sub("", page.read_text(encoding="utf-8")))
        found += [f"{page.name}: {m.group(0)!r}" for m in HAND_FIGURES.finditer(text)]
    assert found == [], "benchmark figures outside rendered blocks (put them in bench/render_blocks.py): " \
                        f"{found}"
