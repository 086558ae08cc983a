"""Smoke test of bench/: it runs with tiny sizes and prints ratios (no timing asserted)."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.run import main  # noqa: E402


def test_bench_quick_runs(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["--quick", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert {r["name"] for r in rows} >= {"sweep", "plant", "batch"}
    for r in rows:
        assert r["ours"] > 0 and r["reference"] > 0 and r["ratio"] == r["reference"] / r["ours"]
    assert "ratio" in capsys.readouterr().out
