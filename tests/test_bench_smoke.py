"""Smoke test of bench/: it runs with tiny sizes and prints ratios (no timing asserted)."""

import importlib.util
import json
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "run.py"


def _bench_main():
    # bench/ is not installed: load it from its file, leaving sys.path alone so
    # the rest of the suite keeps testing the installed packages.
    spec = importlib.util.spec_from_file_location("bench_run", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


def test_bench_quick_runs(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert _bench_main()(["--quick", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert {r["name"] for r in rows} >= {"sweep", "plant", "batch", "cstep", "impc", "size"}
    for r in rows:
        assert r["ours"] > 0 and r["reference"] > 0 and r["ratio"] == r["reference"] / r["ours"]
    assert "ratio" in capsys.readouterr().out
