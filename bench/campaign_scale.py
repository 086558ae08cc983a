"""Scale figures of ``calib campaign``: throughput for 1 and 2 workers, peak memory per worker.

    python bench/campaign_scale.py [--quick] [--engine python|c] [--json FILE]

Every figure comes from this one run on this machine:

* variant-runs per second of the thesis scenario on a LocalCluster of 1 and
  of 2 worker processes (campaign wall time after the workers are up and
  have run one warm-up chunk), and their ratio (goal: >= 1.6);
* peak RSS of each worker process (``ru_maxrss``, fresh cluster per run) for
  a campaign of N and of 3 N variants at the same chunk size (goal: flat in N);
* a paper estimate of a 10^7 variant-run campaign: worker-hours at the
  measured per-worker rate, and workers needed to finish in one hour.

``--quick`` runs a tiny campaign of the 4 s tip-out (a smoke test, not a figure).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _campaign(spec, n, workers, chunk):
    """``(variants/s, [peak RSS MiB per worker])`` of one campaign on a fresh LocalCluster."""
    from campaign.runner import dask_client, run_campaign, worker_peak_rss_mib

    with dask_client(None, workers) as client, tempfile.TemporaryDirectory() as tmp:
        # Warm-up: imports and the first batch on every worker, outside the timing.
        run_campaign(spec, 2 * workers, Path(tmp) / "warm", client, chunk_size=1)
        t0 = time.perf_counter()
        run = run_campaign(spec, n, Path(tmp) / "run", client, chunk_size=chunk)
        seconds = time.perf_counter() - t0
        assert run.computed == len(run.plan)
        rss = worker_peak_rss_mib(client)
    return n / seconds, rss


def main(argv=None) -> int:
    
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--engine", default="python", choices=("python", "c"),
                    help="ECU loop of the campaign: the Python spec or the float C loop (default: python)")
    args = ap.parse_args(argv)
    scenario = "tip_out" if args.quick else "thesis"
    from campaign.spec import build_spec
    from codegen.sidecar import load_sidecar
    from firmware_sim.vehicle.scenario import load_scenario

    spec = build_spec(load_sidecar(ROOT / "maps" / "thesis_van.json"), load_scenario(scenario), None, args.engine)
    from campaign.runner import default_chunk_size

    chunk = 10 if args.quick else default_chunk_size(spec)
    n = 2 * chunk if args.quick else 3 * chunk  # per worker count: whole chunks, balanced on 2 workers
    n_one, n_two = n, 2 * n
    rate1, rss1 = _campaign(spec, n_one, 1, chunk)
    rate2, rss2_small = _campaign(spec, n_two, 2, chunk)
    _, rss2_large = _campaign(spec, 3 * n_two, 2, chunk)
    target = 10**7
    worker_hours = target / (rate2 / 2) / 3600.0
    fig = {
        "scenario": scenario, "engine": args.engine, "chunk_size": chunk,
        "one_worker": {"variants": n_one, "variant_runs_per_s": rate1, "peak_rss_mib": rss1},
        "two_workers": {"variants": n_two, "variant_runs_per_s": rate2, "peak_rss_mib": rss2_small},
        "speedup_2_over_1": rate2 / rate1,
        "memory_flat_in_n": {"variants": [n_two, 3 * n_two], "peak_rss_mib_per_worker": [rss2_small, rss2_large],
                             "max_ratio_large_over_small": max(b / a for a, b in zip(rss2_small, rss2_large))},
        "estimate_1e7": {"worker_hours": worker_hours, "workers_for_one_hour": math.ceil(worker_hours)},
    }
    print(f"campaign scale, scenario {scenario}, engine {args.engine}, chunk {chunk} variants (this machine, one run)")
    print(f"  1 worker : {rate1:8.1f} variant-runs/s ({n_one} variants), peak RSS {rss1[0]:.0f} MiB")
    print(f"  2 workers: {rate2:8.1f} variant-runs/s ({n_two} variants), ratio {rate2 / rate1:.2f}x (goal >= 1.6x)")
    print(f"  peak RSS per worker, 2 workers: {n_two} variants {', '.join(f'{x:.0f}' for x in rss2_small)} MiB; "
          f"{3 * n_two} variants {', '.join(f'{x:.0f}' for x in rss2_large)} MiB")
    print(f"  10^7 variant-runs at {rate2 / 2:.1f} /s per worker: {worker_hours:.0f} worker-hours, "
          f"{math.ceil(worker_hours)} workers for one hour")
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2) + "\n")
    return 0


if __name__ == "__main__":  # the Dask worker processes re-import this file: keep the guard
    sys.exit(main())
