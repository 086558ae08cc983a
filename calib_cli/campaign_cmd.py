"""``calib campaign``: Monte-Carlo robustness campaign of a map on Dask."""

from __future__ import annotations

import os
import sys
import time

from calib.errors import CalibError

__all__ = ["register", "run", "StderrProgress"]


def register(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="Monte-Carlo campaign: many vehicle variants in closed loop, on a Dask cluster",
        description="Simulate a scenario in closed loop for N vehicle variants drawn from parameter "
        "distributions (default: the config's verification box), on a Dask LocalCluster with K worker "
        "processes or on the cluster of a running scheduler. Writes OUTDIR/variants/*.parquet (one row "
        "per variant: parameters, metrics per event, error), OUTDIR/summary.json (quantiles and worst "
        "cases), plots and the worst cases' traces. Re-running the same command continues an "
        "interrupted campaign from the chunks already written.",
    )
    p.add_argument("source", metavar="MAP.json|CONFIG", help="map sidecar JSON or vehicle config YAML")
    p.add_argument("--vehicles", type=int, required=True, metavar="N", help="number of variants")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE", help="scenario (default: thesis)")
    p.add_argument("--distribution", metavar="FILE", help="parameter distributions YAML (default: verification box)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a LocalCluster)")
    p.add_argument("--workers", type=int, metavar="K",
                   help="worker processes of the LocalCluster (default: the number of CPUs)")
    p.add_argument("--chunk-size", type=int, metavar="C",
                   help="variants per task (default: N split evenly into a multiple of the worker count of chunks, "
                   "each within 256 MiB of simulation and at most 1000; a resumed campaign keeps its chunk size)")
    p.add_argument("--engine", default="python", choices=("python", "c"),
                   help="ECU loop: Python float64 reference (default) or the C99 loop built with gcc on each worker")
    p.add_argument("--precision", default="float", choices=("float", "double"),
                   help="real type of the C loop with --engine c (default: float)")
    p.add_argument("--sensors", metavar="ideal|realistic|FILE",
                   help="what the ECU reads, as calib simulate --sensors (default: the config's sensors section)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures and the worst-case traces")
    p.set_defaults(run=run)


class StderrProgress:
    """``progress(done, total, elapsed)``: a bar on a terminal, else a line per 10 %."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.last_decile = -1

    def __call__(self, done: int, total: int, elapsed: float) -> None:
        text = f"campaign: {done}/{total} variants ({100 * done // total}%)"
        if elapsed > 0:
            text += f", {elapsed:.0f} s"
        if self.tty:
            self.stream.write(f"\r{text}   " + ("\n" if done >= total else ""))
        else:
            decile = 10 * done // total
            if decile == self.last_decile and done < total:
                return
            self.last_decile = decile
            self.stream.write(text + "\n")
        self.stream.flush()



def _table(summary) -> str:
    lines = [f"{'event':<14} {'metric':<18} {'p50':>10} {'p99':>10} {'worst':>10}  variant"]
    for ev, mets in summary["metrics"].items():
        for m, e in mets.items():
            q = e["quantiles"] or {}
            w = e["worst"] or {}
            fmt = lambda x: "-" if x is None else f"{x:.4g}"  # noqa: E731
            lines.append(f"{ev:<14} {m:<18} {fmt(q.get('p50')):>10} {fmt(q.get('p99')):>10} "
                         f"{fmt(w.get('value')):>10}  {w.get('variant', '-')}")
    return "\n".join(lines)


def run(args) -> int:
    from campaign.runner import check_campaign_dir, dask_client, run_campaign, worker_peak_rss_mib
    from codegen.files import check_output_dir, foreign_files

    if args.vehicles < 1:
        raise CalibError(f"--vehicles: must be at least 1 (got {args.vehicles})")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise CalibError(f"--chunk-size: must be at least 1 (got {args.chunk_size})")
    if args.scheduler is not None and args.workers is not None:
        raise CalibError("--workers: only for the local cluster; the scheduler at --scheduler has its own workers")
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise CalibError(f"--workers: must be at least 1 (got {workers})")
    outdir = check_output_dir(args.output)
    foreign = foreign_files(outdir, {"summary.json": None})  # before anything is simulated or written
    if foreign:
        raise CalibError(foreign)
    check_campaign_dir(outdir)
    from calib_cli.inputs import check_writable, load_map

    check_writable(outdir, "the campaign")  # before the map is loaded (a CONFIG is swept) and the cluster starts
    from campaign.spec import build_spec
    from firmware_sim.vehicle.scenario import load_scenario

    label = str(args.source) if args.source is not None else "built-in default"
    dataset = load_map(args.source, "campaign")  # a config of kind optimal: its law fitted as the sweep does
    spec = build_spec(dataset, load_scenario(args.scenario), args.distribution, args.engine,
                      args.precision, args.sensors)
    if spec.feedforward == "optimal":
        print(f"campaign: feedforward: the map's optimal feedforward law ({spec.controller}, read at the grid "
              "point nearest each ECU's mass and gear)", file=sys.stderr)
    else:
        from calib_cli.inputs import no_law_note

        no_law_note(dataset, "calib campaign runs")
    t0 = time.perf_counter()
    with dask_client(args.scheduler, workers) as client:
        n_workers = len(client.scheduler_info().get("workers", {}))
        print(f"campaign: {args.vehicles} variants of {spec.scenario.name} on {n_workers} Dask worker(s) "
              f"({args.scheduler or 'LocalCluster'})", file=sys.stderr)
        run_ = run_campaign(spec, args.vehicles, outdir, client, args.chunk_size, progress=StderrProgress())
        rss = worker_peak_rss_mib(client)
        print(f"campaign: {run_.computed} chunk(s) in {run_.seconds:.1f} s; peak RSS per worker "
              f"{', '.join(f'{x:.0f}' for x in rss)} MiB", file=sys.stderr)
    from campaign.results import write_outputs

    summary = write_outputs(spec, run_, outdir, args.vehicles, label, plots=not args.no_plots)
    v = summary["variants"]
    print(_table(summary))
    print(f"\n{v['total']} variants: {v['ok']} ran, {v['failed']} failed (errors in summary.json); "
          f"{run_.computed} chunk(s) simulated, {run_.skipped} already written; {time.perf_counter() - t0:.1f} s")
    print(f"written to {outdir}: campaign.json, summary.json, variants/ ({len(run_.plan)} Parquet files)"
          + ("" if args.no_plots else ", plots/, worst/"))
    sys.stdout.flush()
    return 0
