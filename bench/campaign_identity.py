"""The Done-when demonstration of ``calib campaign``, at full size.

    python bench/campaign_identity.py [--vehicles N] [--scenario thesis] [-o OUTDIR]

Runs one campaign three times on LocalClusters of this machine and compares
the rows:

1. 1 worker, the default chunk size;
2. 2 workers, the same chunk size, one worker process killed (SIGKILL)
   while it runs a chunk, after the first chunk is written;
3. 2 workers, a different chunk size (0.64 x, so the chunk boundaries move).

Prints whether the per-variant tables are identical (``pyarrow.Table.equals``:
every parameter, metric and error of every variant), then writes the
summary, the plots and the worst-case traces of run 2 into OUTDIR.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(spec, n, outdir, workers, chunk, kill=False):
    from campaign.runner import dask_client, run_campaign, worker_peak_rss_mib

    killed = {}

    def kill_busy_worker(_chunk):
        if not kill or killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            killed["pid"] = client.run(os.getpid)[busy[0]]
            os.kill(killed["pid"], signal.SIGKILL)

    with dask_client(None, workers) as client:
        t0 = time.perf_counter()
        run = run_campaign(spec, n, outdir, client, chunk_size=chunk, on_chunk=kill_busy_worker)
        seconds = time.perf_counter() - t0
        rss = worker_peak_rss_mib(client)
    return run, seconds, killed.get("pid"), rss


def main(argv=None) -> int:
    import pyarrow.parquet as pq

    from campaign.results import write_outputs
    from campaign.runner import default_chunk_size
    from campaign.spec import build_spec
    from codegen.sidecar import load_sidecar
    from firmware_sim.vehicle.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=10**4)
    ap.add_argument("--scenario", default="thesis")
    ap.add_argument("-o", "--output", default="campaign-identity", metavar="OUTDIR")
    args = ap.parse_args(argv)
    source = str(ROOT / "maps" / "thesis_van.json")
    spec, label = build_spec(load_sidecar(source), load_scenario(args.scenario)), source
    out = Path(args.output)
    chunk = default_chunk_size(spec)
    other = max(1, int(chunk * 0.64))
    runs = [("1 worker", 1, chunk, False), ("2 workers, one killed", 2, chunk, True), ("2 workers", 2, other, False)]
    tables = []
    for i, (name, workers, c, kill) in enumerate(runs):
        run, seconds, pid, rss = _run(spec, args.vehicles, out / f"run{i + 1}", workers, c, kill)
        tables.append(pq.read_table(out / f"run{i + 1}" / "variants"))
        note = f", killed worker pid {pid} mid-run" if pid else ""
        print(f"run {i + 1}: {name}, chunk {c}: {args.vehicles} variants in {seconds:.1f} s "
              f"({args.vehicles / seconds:.1f} variant-runs/s){note}; peak RSS per worker "
              f"{', '.join(f'{x:.0f}' for x in rss)} MiB", flush=True)
    same = all(t.equals(tables[0]) for t in tables[1:])
    ok = sum(e is None for e in tables[0].column("error").to_pylist())
    print(f"identical per-variant tables (1 worker / 2 workers with a kill / another chunk size): {same}; "
          f"{ok} of {args.vehicles} variants ran")
    run2 = out / "run2"
    from campaign.runner import chunk_files, plan_chunks
    from campaign.runner import CampaignRun

    plan = plan_chunks(args.vehicles, chunk)
    write_outputs(spec, CampaignRun(plan, 0, len(plan), 0.0, chunk_files(run2, plan)), run2, args.vehicles, label)
    print(f"summary, plots and worst-case traces in {run2}")
    return 0 if same else 1


if __name__ == "__main__":  # the Dask worker processes re-import this file: keep the guard
    sys.exit(main())
