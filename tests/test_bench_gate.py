"""Smoke test of the release-gate rows of bench/fast_paths.py (no timing asserted)."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _fast_paths():
    spec = importlib.util.spec_from_file_location("bench_fast_paths_gate", REPO / "bench" / "fast_paths.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_gate_rows_time_both_trees(tmp_path, capsys):
    """--only-gate --against SRC: calib sweep and calib verify from both trees,
    wall and CPU, as many runs on each side (here the tree against itself)."""
    out = tmp_path / "g.json"
    assert _fast_paths().main(["--only-gate", "--quick", "--against", str(REPO), "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["name"] for r in rows] == ["gate_sweep", "gate_sweep_cpu", "gate_verify", "gate_verify_cpu"]
    for r in rows:
        assert r["ours"] > 0 and r["reference"] > 0 and r["ours_runs"] == r["reference_runs"] == 1
        assert r["ratio"] == r["reference"] / r["ours"]
    assert "gate_sweep" in capsys.readouterr().out


def test_gate_rows_need_the_other_tree():
    with pytest.raises(SystemExit) as exc:
        _fast_paths().main(["--only-gate"])
    assert exc.value.code == 2
