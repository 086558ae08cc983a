"""calib campaign (Monte-Carlo, "mc") on Dask: same rows whatever the workers or chunks, a killed
worker loses nothing, an interrupted campaign resumes, a failing variant is
recorded, bad input is one line.

Oracle for every distributed run: the same variants simulated in this
process as one chunk, without Dask. The scenario is the 4 s tip-out (one
event with a gap traversal), 120 variants.
"""

from __future__ import annotations

import errno
import json
import os
import signal
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from calib.errors import CalibError, ConfigError
from campaign.spec import build_spec as _build_spec
from codegen.sidecar import load_sidecar
from firmware_sim.vehicle.scenario import load_scenario


def build_spec(map_path, scenario, distribution=None, engine="python"):
    """The spec ``calib campaign MAP --scenario S [--distribution F] [--engine E]`` builds, and its label."""
    return _build_spec(load_sidecar(map_path), load_scenario(scenario), distribution, engine), str(map_path)
from calib_cli.main import main
from campaign import chunk as chunk_mod
from campaign import runner
from campaign.chunk import run_chunk
from campaign.runner import chunk_files, plan_chunks, run_campaign
from campaign.summary import summarize

N = 120
SCENARIO = "tip_out"
MAP = str(Path(__file__).resolve().parents[1] / "maps" / "thesis_van.json")


def _read(outdir, n, chunk):
    return pa.concat_tables([pq.read_table(f) for f in chunk_files(outdir, plan_chunks(n, chunk))])


@pytest.fixture(scope="module")
def spec():
    return build_spec(MAP, SCENARIO, None)[0]


@pytest.fixture(scope="module")
def reference(spec):
    return run_chunk(spec, 0, N)


@pytest.fixture(scope="module")
def cluster():
    with runner.dask_client(None, 2) as client:
        yield client.cluster, client


def test_two_workers_two_chunk_sizes_match_one_process(spec, reference, cluster, tmp_path):
    _, client = cluster
    for chunk in (7, 32):
        run = run_campaign(spec, N, tmp_path / f"c{chunk}", client, chunk_size=chunk)
        assert run.computed == len(plan_chunks(N, chunk)) and run.skipped == 0
        assert _read(tmp_path / f"c{chunk}", N, chunk).equals(reference)
    assert reference.column("error").null_count == N
    assert len(set(reference.column("mass").to_pylist())) == N


@pytest.mark.parametrize("workers", [1, 2, 3, 4, 16])
@pytest.mark.parametrize("n", [1, 2, 3, 7, 120, 200, 999, 1000, 1001, 2500, 10_000, 100_001])
def test_default_chunks_give_every_worker_work(spec, n, workers):
    # Invariant: the default plan is the fewest chunks within the memory cap rounded up to a multiple
    # of the workers (each worker gets the same number), equal sizes but the last; only below
    # workers^2 variants can equal sizes leave fewer chunks than that (5 variants, 4 workers: 2+2+1).
    cap = runner.default_chunk_size(spec)
    size = runner.default_chunk_size(spec, n, workers)
    plan = plan_chunks(n, size)
    sizes = [c.stop - c.start for c in plan]
    assert 1 <= size <= cap and sum(sizes) == n and set(sizes[:-1]) <= {size}
    wanted = -(-(-(-n // cap)) // workers) * workers
    assert len(plan) <= wanted
    if n >= workers * workers:
        assert len(plan) == wanted
    if workers <= 2 and n >= workers:
        assert len(plan) % workers == 0


def test_default_chunking_uses_both_workers_and_is_kept_on_resume(spec, reference, cluster, tmp_path):
    # 120 variants on 2 workers: 2 chunks of 60, not one chunk that leaves a worker idle; the rows
    # are the reference's. Re-run, or extended to more variants, the campaign keeps its chunks.
    _, client = cluster
    out = tmp_path / "default"
    run = run_campaign(spec, N, out, client)
    assert [(c.start, c.stop) for c in run.plan] == [(0, 60), (60, 120)] and run.computed == 2
    assert _read(out, N, 60).equals(reference)
    assert json.loads((out / "campaign.json").read_text())["key"]["chunk_size"] == 60
    run = run_campaign(spec, N, out, client)
    assert (run.skipped, run.computed) == (2, 0)
    run = run_campaign(spec, 130, out, client)  # the default for 130 would be 65: the recorded 60 is kept
    assert [(c.start, c.stop) for c in run.plan] == [(0, 60), (60, 120), (120, 130)]
    assert (run.skipped, run.computed) == (2, 1)
    assert _read(out, 130, 60).slice(0, N).equals(reference)


def test_killed_worker_loses_no_chunk(spec, reference, cluster, tmp_path):
    _, client = cluster
    killed = {}

    def kill_busy_worker(chunk):
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        assert busy, "no worker was running a chunk"
        pids = client.run(os.getpid)
        killed["pid"] = pids[busy[0]]
        os.kill(killed["pid"], signal.SIGKILL)

    run = run_campaign(spec, N, tmp_path / "kill", client, chunk_size=6, on_chunk=kill_busy_worker)
    assert killed and run.computed == N // 6
    assert _read(tmp_path / "kill", N, 6).equals(reference)
    client.wait_for_workers(2, timeout=60)
    assert killed["pid"] not in client.run(os.getpid).values()  # the nanny started a fresh process


def test_interrupted_campaign_resumes(spec, reference, cluster, tmp_path):
    _, client = cluster
    out = tmp_path / "resume"
    written = []

    def interrupt(chunk):
        written.append(chunk)
        if len(written) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(spec, N, out, client, chunk_size=10, on_chunk=interrupt)
    files = chunk_files(out, plan_chunks(N, 10))
    assert sum(f.exists() for f in files) == 3
    (out / "variants" / ".part-000000000110-000000000120.parquet.x.tmp").write_bytes(b"half")
    run = run_campaign(spec, N, out, client, chunk_size=10)
    assert (run.skipped, run.computed) == (3, len(files) - 3)
    assert _read(out, N, 10).equals(reference)
    # Fewer variants: the chunks beyond are dropped, the last one recomputed.
    run = run_campaign(spec, 55, out, client, chunk_size=10)
    assert (run.skipped, run.computed) == (5, 1)
    assert pq.read_table(out / "variants").equals(reference.slice(0, 55))
    # A different campaign in the same directory is refused, not mixed in.
    other = build_spec(MAP, "tip_in_80", None)[0]
    with pytest.raises(ConfigError, match="holds a different campaign"):
        run_campaign(other, N, out, client, chunk_size=10)


def test_failing_variants_are_recorded(spec, reference, monkeypatch):
    # Variant 5 breaks the simulation (a batch holding it raises); normals
    # reach unphysical masses. Both are recorded, the rest is untouched.
    real = chunk_mod.simulate_variant_metrics

    def flaky(spec_, params, rows=None):
        rows = np.arange(len(params["variant"])) if rows is None else np.asarray(rows)
        if 5 in params["variant"][rows]:
            raise FloatingPointError("plant diverged")
        return real(spec_, params, rows)

    monkeypatch.setattr(chunk_mod, "simulate_variant_metrics", flaky)
    t = run_chunk(spec, 0, 12)
    errors = t.column("error").to_pylist()
    assert errors[5] == "simulation: FloatingPointError: plant diverged"
    assert all(e is None for i, e in enumerate(errors) if i != 5)
    assert t.slice(5, 1).column("tip_out.overshoot_pct").null_count == 1
    keep = [i for i in range(12) if i != 5]
    assert t.take(keep).drop_columns(["error"]).equals(reference.slice(0, 12).take(keep).drop_columns(["error"]))


def test_rows_match_metrics_of_full_traces(spec, reference):
    # Oracle: event_metrics on the full trajectories of the same variants.
    from firmware_sim.closed_loop.metrics import event_metrics

    idx = np.array([0, 17, 64, 119])
    res = chunk_mod.simulate_variants(spec, chunk_mod.variant_parameters(spec, idx))
    for v, j in enumerate(idx):
        row = reference.slice(int(j), 1).to_pylist()[0]
        expect = event_metrics(res, spec.scenario, spec.shuffle_hz, vehicle=v)
        assert {m: row[f"tip_out.{m}"] for m in expect["tip_out"]} == expect["tip_out"]
        assert row["ecu_fault_samples"] == int(np.count_nonzero(res.flags[:, v]))


def test_unphysical_draws_fail_alone(tmp_path, spec):
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump({"seed": 3, "parameters": {"mass": {"dist": "normal", "mean": 400.0, "std": 400.0}}}))
    s = build_spec(MAP, SCENARIO, str(path))[0]
    t = run_chunk(s, 0, 30)
    mass = np.array(t.column("mass").to_pylist())
    errors = t.column("error").to_pylist()
    assert np.any(mass <= 0) and np.any(mass > 0)
    for m, e in zip(mass, errors):
        assert (e is not None) == (m <= 0)
        if m <= 0:
            assert e.startswith("parameters: mass:") and "is not > 0" in e


def test_summary_against_the_table(spec, reference, tmp_path):
    out = tmp_path / "s"
    (out / "variants").mkdir(parents=True)
    files = chunk_files(out, plan_chunks(N, 50))
    for f, c in zip(files, plan_chunks(N, 50)):
        pq.write_table(reference.slice(c.start, c.stop - c.start), f)
    s = summarize(spec, files, N)
    rows = reference.to_pylist()
    for metric, null_worst in (("peak_shaft_torque", False), ("settling_time", True), ("impact_speed", False)):
        col = f"tip_out.{metric}"
        vals = [(r[col], r["variant"]) for r in rows]
        finite = sorted(v for v, _ in vals if v is not None)
        entry = s["metrics"]["tip_out"][metric]
        assert entry["count"] == len(finite) and entry["null"] == N - len(finite)
        assert entry["quantiles"]["min"] == finite[0] and entry["quantiles"]["max"] == finite[-1]
        key = [(float("inf") if v is None and null_worst else (-1.0 if v is None else abs(v)), -j) for v, j in vals]
        j = -max(key)[1]
        assert entry["worst"]["variant"] == j and entry["worst"]["parameters"]["mass"] == rows[j]["mass"]
    assert s["variants"] == {"total": N, "ok": N, "failed": 0, "failed_by_kind": {}, "errors": [],
                             "with_ecu_fault": 0}


def test_cli_default_local_cluster_and_scheduler_address(reference, cluster, tmp_path, capsys):
    c, _ = cluster
    one, two = tmp_path / "one", tmp_path / "two"
    common = [MAP, "--vehicles", str(N), "--scenario", SCENARIO]
    assert main(["campaign", *common, "--workers", "1", "--chunk-size", "40", "--no-plots", "-o", str(one)]) == 0
    assert main(["campaign", *common, "--scheduler", c.scheduler_address, "--chunk-size", "40", "-o", str(two)]) == 0
    for out in (one, two):
        assert _read(out, N, 40).equals(reference)
    summary = json.loads((two / "summary.json").read_text())
    assert summary["variants"]["ok"] == N and summary["campaign"]["variants"] == N
    worst = summary["metrics"]["tip_out"]["overshoot_pct"]["worst"]
    assert (two / "worst" / f"variant-{worst['variant']}.csv").exists()
    assert {p.name for p in (two / "plots").iterdir()} >= {"metrics-tip_out.png", "worst-tip_out.png"}
    before = {p.relative_to(two): p.read_bytes() for p in two.rglob("*") if p.is_file()}
    # The same command again: nothing to simulate, byte-identical outputs.
    assert main(["campaign", *common, "--scheduler", c.scheduler_address, "--chunk-size", "40", "-o", str(two)]) == 0
    assert "0 chunk(s) simulated, 3 already written" in capsys.readouterr().out
    assert {p.relative_to(two): p.read_bytes() for p in two.rglob("*") if p.is_file()} == before
    assert not (one / "plots").exists() and (one / "summary.json").exists()


@pytest.mark.parametrize("extra, message", [
    (["--distribution", "{dist}"], "bad.yaml: parameters.mass: Input tag 'gamma'"),
    (["--distribution", "missing.yaml"], "no such distribution file"),
    (["--vehicles", "0"], "--vehicles: must be at least 1"),
    (["--chunk-size", "0"], "--chunk-size: must be at least 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers: only for the local cluster"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: cannot connect"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch, extra, message):
    monkeypatch.setattr(runner, "CONNECT_TIMEOUT", "1s")
    bad = tmp_path / "bad.yaml"
    bad.write_text("parameters:\n  mass: {dist: gamma, shape: 2}\n")
    out = tmp_path / "out"
    args = ["campaign", MAP, "--vehicles", "10", "--scenario", SCENARIO, "-o", str(out)]
    args += [str(bad) if a == "{dist}" else (str(tmp_path / a) if a == "missing.yaml" else a) for a in extra]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("calib: error: ") and message in err[0], err
    assert not out.exists()


def _must_not_run(*args, **kwargs):
    raise AssertionError("the campaign's work started before the output folder was checked")


def test_cli_unwritable_outdir_fails_before_the_work(tmp_path, capsys, monkeypatch):
    """-o under a regular file cannot be created, also for root: exit 2, one line naming the folder,
    before the map is loaded (a CONFIG is swept) and the cluster starts (both replaced by failures here)."""
    import calib_cli.inputs

    monkeypatch.setattr(calib_cli.inputs, "load_map", _must_not_run)
    monkeypatch.setattr(runner, "dask_client", _must_not_run)
    blocked = tmp_path / "file"
    blocked.write_text("x")
    out = blocked / "out"
    assert main(["campaign", MAP, "--vehicles", "10", "--scenario", SCENARIO, "-o", str(out)]) == 2
    std = capsys.readouterr()
    assert std.out == "" and "Traceback" not in std.err
    assert std.err == (f"calib: error: {out}: cannot write the campaign ({os.strerror(errno.ENOTDIR)}); "
                       "nothing written\n")
    assert [p.name for p in tmp_path.iterdir()] == ["file"] and blocked.read_text() == "x"


def test_run_campaign_that_cannot_write_leaves_nothing(spec, tmp_path, monkeypatch):
    """The late check (a folder that fails after the CLI's check): what the run created is removed,
    and the message says nothing is written."""
    blocked = tmp_path / "file"
    blocked.write_text("x")
    with pytest.raises(CalibError, match=r"cannot write the campaign \(.+\); nothing written$"):
        run_campaign(spec, 4, blocked / "out", None, chunk_size=2)
    real = runner._atomic_write

    def full_after_writing(path, data):  # campaign.json written, then the disk is full
        real(path, data)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(runner, "_atomic_write", full_after_writing)
    out = tmp_path / "a" / "b"
    with pytest.raises(CalibError) as exc:
        run_campaign(spec, 4, out, None, chunk_size=2)
    assert str(exc.value) == f"{out}: cannot write the campaign ({os.strerror(errno.ENOSPC)}); nothing written"
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


@pytest.mark.parametrize("fail_at, left, missing", [
    (1, "", "summary.json, plots/, worst/"),
    (2, ", summary.json", "plots/, worst/"),
])
def test_results_that_cannot_be_written_say_what_is_left(spec, reference, tmp_path, monkeypatch, fail_at, left,
                                                          missing):
    """The results fail after the chunks are written (the disk fills up): one line naming what is left
    (the chunks, from which the same command resumes, and the results written before) and what is not."""
    import campaign.plots
    import codegen.files
    from campaign.results import write_outputs

    out = tmp_path / "c"
    plan = plan_chunks(4, 2)
    out.mkdir()
    runner._manifest(out, runner.campaign_key(spec, 2))
    (out / "variants").mkdir()
    for f, c in zip(chunk_files(out, plan), plan):
        pq.write_table(reference.slice(c.start, c.stop - c.start), f)
    run_ = run_campaign(spec, 4, out, None, chunk_size=2)  # every chunk there: no cluster needed
    assert (run_.computed, run_.skipped) == (0, 2)
    # the figures and traces stand in for the real ones (seconds to draw and simulate)
    monkeypatch.setattr(campaign.plots, "metric_figures_png", lambda spec, files: {"plots/m.png": b"png"})
    monkeypatch.setattr(campaign.plots, "worst_case_outputs", lambda spec, summary: {"worst/w.csv": b"csv"})
    real, calls = codegen.files.write_files_atomic, []

    def fills_up(folder, files, run=None):
        calls.append(folder)
        if len(calls) == fail_at:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(folder, files, run)

    monkeypatch.setattr(codegen.files, "write_files_atomic", fills_up)
    with pytest.raises(CalibError) as exc:
        write_outputs(spec, run_, out, 4, MAP, plots=True)
    assert str(exc.value) == (f"{out}: cannot write the results ({os.strerror(errno.ENOSPC)}); left: campaign.json, "
                              f"variants/ (2 chunk files: the same command resumes from them){left}; "
                              f"not written: {missing}")
    assert (out / "summary.json").exists() == (fail_at > 1) and not (out / "plots").exists()


def test_c_engine_runs_the_shipped_loop(reference):
    # --engine c: the C99 loop (float) in the same campaign, close to the
    # float64 Python reference loop; same parameters, same error column.
    from conftest import require_tool

    require_tool("gcc", "the C engine builds the loop with gcc")
    spec_c = build_spec(MAP, SCENARIO, None, engine="c")[0]
    t = run_chunk(spec_c, 0, 6)
    ref = reference.slice(0, 6)
    for col in ("variant", "mass", "k", "c", "error", "tip_out.gap_openings"):
        assert t.column(col).equals(ref.column(col)), col
    for col in ("tip_out.peak_shaft_torque", "tip_out.overshoot_pct", "tip_out.jerk_rms"):
        np.testing.assert_allclose(t.column(col).to_pylist(), ref.column(col).to_pylist(), rtol=1e-3)


def test_realistic_sensors_give_the_same_rows_whatever_the_chunking(spec, cluster, tmp_path):
    """With the realistic sensor preset every vehicle draws its own noise stream (keyed by its
    index in the campaign): two workers and two chunk sizes give the rows of one process, and
    the noise shows (the rows differ from the ideal sensors')."""
    _, client = cluster
    noisy = _build_spec(load_sidecar(MAP), load_scenario(SCENARIO), None, "python", sensors="realistic")
    n = 24
    ref = run_chunk(noisy, 0, n)
    for chunk in (5, 11):
        run_campaign(noisy, n, tmp_path / f"s{chunk}", client, chunk_size=chunk)
        assert _read(tmp_path / f"s{chunk}", n, chunk).equals(ref)
    ideal = run_chunk(spec, 0, n)
    assert ref.column("mass").equals(ideal.column("mass"))  # the same vehicles
    assert not ref.equals(ideal)  # with other measurements
