"""Smoke test of bench/: it runs with tiny sizes and prints ratios (no timing asserted)."""

import importlib.util
import json
import shlex
import shutil
import sys
from pathlib import Path

import pytest

from conftest import require_tool

BENCH = Path(__file__).resolve().parents[1] / "bench" / "run.py"


def _bench():
    # bench/ is not installed: load it from its file, leaving sys.path alone so
    # the rest of the suite keeps testing the installed packages.
    spec = importlib.util.spec_from_file_location("bench_run", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _bench_main():
    return _bench().main


def test_bench_quick_runs(tmp_path, capsys):
    out, results = tmp_path / "b.json", tmp_path / "results.json"
    committed = _bench().RESULTS_FILE
    before = committed.read_bytes() if committed.exists() else None
    assert _bench_main()(["--quick", "--json", str(out), "--results", str(results)]) == 0
    # A smoke run leaves the committed results alone.
    assert (committed.read_bytes() if committed.exists() else None) == before
    rows = json.loads(out.read_text())
    # The results file: the same rows, one section per bench, each with its machine, marked quick.
    record = json.loads(results.read_text())
    assert list(record["benches"]) == ["sweep", "plant", "cstep", "armstep"]
    assert [r for sec in record["benches"].values() for r in sec["rows"]] == rows
    for sec in record["benches"].values():
        assert sec["quick"] is True and sec["command"].endswith("--quick")
        assert {"cpu", "cores", "load_start", "load_end", "date", "commit", "dirty"} <= set(sec["machine"])
    assert {r["name"] for r in rows} >= {"sweep", "plant", "batch", "memory", "cstep", "law", "chol", "osqp_u",
                                         "osqp_c", "osqp_u_mat", "osqp_c_mat", "impc_u", "impc_c", "size"}
    for r in rows:
        if r.get("goal") is not None:
            # A goal is shown as a goal, never as a ratio.
            assert r["ratio"] is None and r["reference"] is None and r["goal_met"] == (r["ours"] <= r["goal"])
            continue
        if r["unavailable"]:
            # A peer that cannot be built says why, and gives no figures.
            assert r["reference"] is None and r["ratio"] is None
            continue
        # Both sides measured the same way: same repetitions, median and min.
        assert r["ours"] > 0 and r["reference"] > 0 and r["ratio"] == r["reference"] / r["ours"]
        assert r["ratio_min"] == r["reference_min"] / r["ours_min"]
        if r["ours_instr"] and r["reference_instr"]:
            assert r["instr_ratio"] == r["reference_instr"] / r["ours_instr"]
    peers = [r for r in rows if r["name"] in ("law", "chol", "osqp_u", "osqp_c", "osqp_u_mat", "osqp_c_mat",
                                              "impc_u", "impc_c")]
    # Every comparison with the C step: as many runs on each side.
    assert all(r["ours_runs"] == r["reference_runs"] for r in peers if not r["unavailable"])
    if shutil.which("valgrind"):
        # Every C timing has its instruction count beside it.
        c_rows = [r for r in peers if r["name"] in ("law", "chol") or r["name"].startswith("osqp")]
        assert all(r["ours_instr"] and r["reference_instr"] for r in c_rows if not r["unavailable"])
    batch = next(r for r in rows if r["name"] == "batch")
    # The batch is measured against as many one-vehicle runs, not extrapolated from one.
    assert batch["ours_runs"] == batch["reference_runs"] and batch["details"]["vehicles"] > 1
    osqp = next(r for r in rows if r["name"] == "osqp_u")
    if not osqp["unavailable"]:
        # The OSQP settings: the accurate pair with the fewest instructions (or the fixed fallback).
        d = osqp["details"]
        chosen = [c for c in d["candidates"] if (c["check"], c["eps"]) == (d["check_termination"], d["eps"])]
        assert len(chosen) == 1 and chosen[0]["accurate"]
        counted = [c["instructions"] for c in d["candidates"] if c["instructions"] is not None]
        if counted:
            assert chosen[0]["instructions"] == min(counted)
    assert "ratio" in capsys.readouterr().out


def test_quick_never_writes_the_committed_results():
    mod = _bench()
    assert mod.results_target(True) is None and mod.results_target(False) == mod.RESULTS_FILE
    with pytest.raises(ValueError, match="smoke test"):
        mod.results_target(True, mod.RESULTS_FILE)
    with pytest.raises(SystemExit):
        mod.main(["--quick", "--results", str(mod.RESULTS_FILE)])


def test_only_replaces_its_own_sections(tmp_path):
    mod = _bench()
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"format": 1, "benches": {"sweep": {"rows": ["old sweep"]},
                                                         "cstep": {"rows": ["old cstep"]}}}))
    merged = mod.merge_results(path, {"cstep": {"rows": ["new cstep"]}, "plant": {"rows": ["new plant"]}})
    assert merged["benches"] == {"sweep": {"rows": ["old sweep"]}, "plant": {"rows": ["new plant"]},
                                 "cstep": {"rows": ["new cstep"]}}
    path.write_text("[]")
    with pytest.raises(SystemExit, match="not a bench.run results file"):
        mod.merge_results(path, {})


def test_fast_paths_quick_runs(tmp_path, capsys):
    """bench/fast_paths.py: every row measured on both sides (the old code
    paths it keeps still run, and render the same bytes: it asserts that)."""
    spec = importlib.util.spec_from_file_location("bench_fast_paths", BENCH.parent / "fast_paths.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    out = tmp_path / "f.json"
    assert mod.main(["--quick", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["name"] for r in rows] == ["zoh", "sweep", "plant", "render", "blas_old", "blas_oldc", "zoh_all",
                                         "blas_wall", "blas_cpu"]
    assert all(r["ours"] > 0 and r["reference"] > 0 and r["ours_runs"] == r["reference_runs"] for r in rows)
    assert "ratio" in capsys.readouterr().out


def test_record_wraps_a_command_with_its_machine(tmp_path):
    """python -m bench.record: the command's figures ({json}), another commit's sources ({src:REV}) and the machine."""
    spec = importlib.util.spec_from_file_location("bench_record_t", BENCH.parent / "record.py")
    rec = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rec)
    require_tool("git", "{src:REV} extracts a commit of this repository")
    out = tmp_path / "r.json"
    script = ("import json, os, sys; json.dump({'has_calib': os.path.isdir(os.path.join(sys.argv[2], 'calib'))}, "
              "open(sys.argv[1], 'w'))")
    assert rec.main(["probe", "-o", str(out), "--", "python", "-c", script, "{json}", "{src:HEAD}"]) == 0
    record = json.loads(out.read_text())
    assert record["figures"] == {"has_calib": True}
    assert record["command"] == f"python -c {shlex.quote(script)} {{json}} {{src:HEAD}}"
    assert set(rec.MACHINE_FIELDS) <= set(record["machine"]) and list(record["sources"]) == ["HEAD"]
    assert record["sources"]["HEAD"] == record["machine"]["commit"]
    # A command that writes no figures is no results file.
    assert rec.main(["probe", "-o", str(tmp_path / "none.json"), "--", "python", "-c", "pass"]) == 2
    assert rec.main(["probe", "-o", str(tmp_path / "bad.json"), "--", "python", "-c", "import sys; sys.exit(3)",
                     "{json}"]) == 1
    assert not (tmp_path / "bad.json").exists()
