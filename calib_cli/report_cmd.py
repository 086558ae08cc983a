"""``calib report``: the release report of a map, one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path

from calib.errors import CalibError, VerificationFailed
from firmware_sim.closed_loop.runs import CONTROLLERS

__all__ = ["register", "run", "REPORT_CONTROLLERS"]

#: Controllers whose responses the report compares: every one ``calib simulate`` runs on a map.
REPORT_CONTROLLERS = CONTROLLERS


def register(sub) -> None:
    p = sub.add_parser(
        "report",
        help="write the release report of a map: one self-contained HTML page",
        description="Write OUTDIR/report.html for a map sidecar: identity (name, hash, tool version, EPK), "
        "the resolved config against the built-in default, the design at the nominal point, gain figures, "
        "every check of calib verify, the robustness box and the scenario responses of every controller. "
        "Images are embedded; the page needs no network and no script. Exit 0 when every check passes, "
        "1 when one fails (the page is written either way), 2 for bad input.",
    )
    p.add_argument("map", metavar="MAP.json", help="map sidecar written by calib sweep")
    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE",
                   help="scenario of the responses and of the verification batch simulation (default: thesis)")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="vehicles in the verification batch simulation (default: verification.sample_vehicles)")
    p.add_argument("--allow-extrapolation", action="store_true",
                   help="accept a scenario whose mass or gear ratio lies off the map's grid (as calib verify)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="where report.html goes")
    p.set_defaults(run=run)


def _gain_figures(dataset):
    from codegen.figure_io import figure_bytes, style
    from codegen.plots import GAIN_PANELS, heatmap_figure, lines_figure
    from codegen.report_html import Figure

    out = []
    with style() as plt:
        for p in GAIN_PANELS:
            heat = Figure(f"{p.title}: heatmap over gear ratio and mass ({p.label.split(', ')[-1]})",
                          figure_bytes(heatmap_figure(plt, dataset, p)))
            lines = Figure(f"{p.title} against mass, one line per gear ratio",
                           figure_bytes(lines_figure(plt, dataset, p)))
            out.append((p.title, heat, lines))
    return out


def _robust_figures(dataset, scenario, verified):
    from calib.acceptance import stability_limit
    from codegen.figure_io import figure_bytes, style
    from codegen.plots import radius_heatmaps
    from codegen.report_html import Figure
    from firmware_sim.outputs.run_files import batch_figure

    config = dataset.config
    batch, summary = verified.batch, verified.report["simulation"]
    worst = {kind: r.max(axis=0) for kind, r in verified.robust.radii.items()}
    limit = stability_limit(config.verification.robust_stability_margin)
    files = radius_heatmaps(dataset.name, dataset.mass_axis, dataset.gear_axis, worst, limit, "robust_radius",
                            "worst radius over the robustness box")
    figures = [Figure(f"{'eMPC' if kind == 'empc' else 'LQR'}: worst closed-loop spectral radius over the box "
                      f"at each grid point (limit < {limit:g})", files[f"{dataset.name}_robust_radius_{kind}.png"])
               for kind in worst]
    with style() as plt:
        fig = batch_figure(plt, batch, scenario, f"{dataset.name}: FF + eMPC, {summary['n_vehicles']} vehicles drawn "
                           f"from the box, ECU told {summary['assumed_mass']:g} kg")
        figures.append(Figure(f"Batch simulation of {scenario.name}: every sampled vehicle (the runs behind the "
                              f"sim_* checks), coloured by its mass", figure_bytes(fig)))
    return figures


def _responses(dataset, scenario):
    """Metrics, response figures (per event and of the whole run) and backlash-traversal figures
    (per event after which the gap opens) of every controller of :data:`REPORT_CONTROLLERS`; a map with
    the optimal feedforward's law also runs each controller the law replaces with it, as ``calib
    simulate --feedforward both`` does (runs ``<controller>_optimal``, the law read as the ECU reads it)."""
    from firmware_sim.closed_loop.runs import run_controllers, run_loops
    from codegen.figure_io import figure_bytes, style
    from codegen.report_html import Figure
    from firmware_sim.outputs.run_files import response_figure, traversal_figures

    results, metrics = run_controllers(dataset, scenario, REPORT_CONTROLLERS)
    if dataset.feedforward_law is not None:
        from firmware_sim.evaluation.feedforward_front import law_loops

        more, more_metrics = run_loops(dataset, scenario, law_loops(dataset.config, dataset, scenario,
                                                                    REPORT_CONTROLLERS))
        results.update(more)
        metrics.update(more_metrics)
    names = ", ".join(results)
    spans = [(f"event {e.name} at {e.time:g} s", e.time - 0.25, e.time + 2.0) for e in scenario.events]
    spans.append(("whole scenario", 0.0, scenario.duration))
    figures = []
    with style() as plt:
        for caption, t0, t1 in spans:
            fig = response_figure(plt, results, f"{scenario.name}: {caption}", t0, t1)
            figures.append(Figure(f"{scenario.name}, {caption}: {names}", figure_bytes(fig)))
    traversals = [Figure(f"{scenario.name}, event {file.rsplit('_traversal.', 1)[0]}: backlash traversal of {names} "
                         f"(backlash position, relative speed with each gap closing at its impact speed, motor "
                         f"and shaft torque)", data)
                  for file, data in traversal_figures(results, scenario).items()]
    return metrics, figures, traversals


def run(args) -> int:
    from calib.config import load_config
    from calib.design import design_point
    from calib.report import design_record
    from calib_cli.design_cmd import table_rows
    from calib_cli.progress import ProgressBar
    from calib_cli.inputs import SIDECAR, check_writable, source_kind
    from calib_cli.verify_common import check_vehicles, load_checked_scenario
    from codegen.sidecar import load_sidecar
    from codegen.epk import epk_string, loop_abi_version
    from codegen.files import check_output_dir, write_files_atomic
    from codegen.report_html import ReportInputs, render_report
    from firmware_sim.evaluation.map_checks import verification
    from firmware_sim.closed_loop.metrics import METRIC_UNITS

    source_kind(args.map, "report", (SIDECAR,))
    outdir = check_writable(check_output_dir(args.output), "report.html")  # before the simulations
    dataset = load_sidecar(args.map)
    config = dataset.config
    from calib_cli.inputs import no_law_note

    no_law_note(dataset, "calib report's responses run")
    abi = loop_abi_version()
    scenario = load_checked_scenario(args, config)
    source = Path(args.map).name
    check_vehicles(args.vehicles)
    verified = verification(dataset, source, scenario, args.vehicles, ProgressBar("verify simulation"), keep_batch=True)
    checks, verify = verified.checks, verified.report
    metrics, response_figures, traversal_figures = _responses(dataset, scenario)
    inputs = ReportInputs(
        dataset=dataset,
        source=source,
        reference_config=load_config().resolved(),
        design_rows=table_rows(design_record(config, design_point(config))),
        verify=verify,
        gain_figures=_gain_figures(dataset),
        robust_figures=_robust_figures(dataset, scenario, verified),
        scenario=scenario.name,
        events=[{"name": e.name, "time": e.time, "request": e.request} for e in scenario.events],
        metrics=metrics,
        metric_units=METRIC_UNITS,
        response_figures=response_figures,
        traversal_figures=traversal_figures,
        epk=epk_string(dataset.name, dataset.hash, dataset.tool_version, abi),
        abi_version=abi,
    )
    try:
        write_files_atomic(outdir, {"report.html": render_report(inputs)})
    except OSError as exc:
        raise CalibError(f"{outdir}: cannot write report.html ({exc.strerror or exc}); nothing written") from None
    failed = [c for c in checks if not c.passed]
    print(f"written {outdir / 'report.html'}: {len(checks)} checks, "
          f"{'all pass' if not failed else str(len(failed)) + ' FAILED'}")
    if failed:
        raise VerificationFailed("verification failed (report written): "
                                 + ", ".join(f"{c.name} ({c.value:.6g}, must be {c.limit})" for c in failed))
    return 0
