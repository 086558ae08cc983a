"""``calib simulate``: closed-loop runs of a scenario with the hybrid plant."""

from __future__ import annotations

import sys
from pathlib import Path

from calib.errors import CalibError, ConfigError, ToolError, VerificationFailed
from codegen.figure_io import PLOT_FORMATS

__all__ = ["register", "run", "run_controllers", "CHOICES"]

from firmware_sim.closed_loop.runs import (  # noqa: E402  (light: no numpy at import)
    C_CONTROLLERS, CONTROLLERS as CHOICES, FEEDFORWARDS, OPTIMAL_SUFFIX)


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="run a scenario in closed loop with the hybrid backlash plant",
        description="Simulate a scenario with the hybrid backlash plant and the ECU loop; write "
        "OUTDIR/metrics.json, a CSV time series per controller and figures (PNG, SVG or PDF).",
    )
    p.add_argument("config", nargs="?", metavar="CONFIG|MAP.json",
                   help="vehicle config YAML, swept in memory, or a map sidecar JSON, whose own tables run "
                   "(default: built-in thesis van)")
    from firmware_sim.vehicle.scenarios import BUILTIN_SCENARIOS

    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE",
                   help=f"built-in scenario ({', '.join(BUILTIN_SCENARIOS)}) or a YAML file")
    p.add_argument("--controller", default="all", choices=CHOICES + ("all",),
                   help="controller to run (default: all; with --engine c: none, ff, lqr, empc, empc_lash); empc_lash is "
                   "FF + eMPC with the mode-aware traversal of the backlash gap; impc is the "
                   "implicit MPC benchmark, the same QP solved online with the motor limits as constraints "
                   "(Python only)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument("--engine", default="python", choices=("python", "c", "arm"),
                   help="ECU loop: Python float64 spec loop (default), the C99 loop built with gcc, or "
                   "the C99 loop cross-built for a Cortex-M4F and run on an emulated one (arm-none-eabi-gcc, unicorn)")
    p.add_argument("--precision", choices=("float", "double"),
                   help="real type of the C loop, only with --engine c (default: float; --engine arm is float only)")
    p.add_argument("--allow-extrapolation", action="store_true",
                   help="run a scenario whose mass or gear ratio lies outside the map's grid (the ECU clips "
                   "it to the edge; the output says so)")
    p.add_argument("--allow-unstable", action="store_true", help="simulate a map that fails verification")
    p.add_argument("--allow-large", action="store_true",
                   help="sweep a CONFIG even above the work/memory limits estimated from it")
    p.add_argument("--sensors", metavar="ideal|realistic|FILE",
                   help="what the ECU reads: the ideal or realistic preset, or a YAML file holding a sensors "
                   "section (default: the config's sensors section, ideal unless it says otherwise)")
    p.add_argument("--feedforward", default=None, choices=FEEDFORWARDS,
                   help="feedforward of ff, lqr, empc and empc_lash: the rate limiter, the optimal "
                   "feedforward's compact law at the scenario's nearest grid point (the map's feedforward_law, "
                   f"else fitted there as calib sweep fits it; runs named <controller>{OPTIMAL_SUFFIX}; with "
                   "--engine c or arm the map's C build of the law, AJ_FF_LAW), or both side by side (default: the "
                   "config's feedforward.kind)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--mdf4", action="store_true",
                   help="also write OUTDIR/traces.mf4 (MDF4: one channel group per controller, every CSV signal)")
    p.add_argument("--plot-format", default="png", choices=PLOT_FORMATS,
                   help="file format of the figures (default: png)")
    p.set_defaults(run=run)


def run_controllers(dataset, scenario, controllers, library=None, allow_unverified=False, sensors=None):
    """:func:`firmware_sim.closed_loop.runs.run_controllers` with a progress bar per controller on stderr."""
    from calib_cli.progress import ProgressBar
    from firmware_sim.closed_loop.runs import run_controllers as run

    return run(dataset, scenario, controllers, library, allow_unverified, sensors,
               progress=lambda ctl: ProgressBar(f"simulate {ctl:>4}"))


def _runs(args, config, dataset, scenario, controllers, library, sensors, law_library=None):
    """The runs of ``--feedforward``: ``(results, metrics, note, fitted)``, ``fitted`` the law of each
    optimal run (:func:`~firmware_sim.evaluation.feedforward_front.law_summary`); those runs are named
    ``<controller>_optimal``, after the rate limiter's (``both``) or after the controllers without a
    feedforward (``optimal``: ``none`` and ``impc`` run as they are)."""
    from firmware_sim.closed_loop.runs import run_loops
    from firmware_sim.ecu.law_loop import LAW_CONTROLLERS

    plain = [c for c in controllers if args.feedforward != "optimal" or c not in LAW_CONTROLLERS]
    results, metrics = run_controllers(dataset, scenario, plain, library, allow_unverified=args.allow_unstable,
                                       sensors=sensors)
    if args.feedforward == "rate_limiter":
        return results, metrics, None, None
    from calib_cli.progress import ProgressBar
    from firmware_sim.evaluation.feedforward_front import law_loops

    try:
        loops = law_loops(config, dataset, scenario, controllers)
    except ValueError as exc:  # no feasible law at that point
        raise CalibError(f"--feedforward {args.feedforward}: {exc}") from None
    if not loops:  # feedforward.kind optimal with --controller none or impc: nothing the law replaces
        return results, metrics, None, None
    run = loops
    if law_library is not None:
        # The map's C build of the law (AJ_FF_LAW), on the host or the emulated target: the spec loops
        # above give feedforward.json.
        from firmware_sim.closed_loop.runs import ecu_loop

        run = {name: ecu_loop(config, dataset, name.removesuffix(OPTIMAL_SUFFIX), law_library, args.allow_unstable)
               for name in loops}
    more, more_metrics = run_loops(dataset, scenario, run, sensors,
                                   progress=lambda name: ProgressBar(f"simulate {name:>4}"))
    results.update(more)
    metrics.update(more_metrics)
    summary = next(iter(loops.values())).summary
    point = summary["grid_point"]
    at = f"{point['mass']:g} kg, gear {point['gear_ratio']:g}"
    # feedforward.json shows the law at the scenario's nearest point; the map's law is read where the
    # ECU's own mass and gear are nearest, which a sensor model can move to another point.
    where = (f"the map's law (read at the grid point nearest the ECU's mass and gear at each request change; "
             f"feedforward.json shows the scenario's nearest, {at})" if summary["source"] == "map"
             else f"fitted at the scenario's nearest grid point {at} for the run (used whatever the ECU's mass "
                  "estimate: the map's law and the C engine read the point nearest it)")
    engine = ("Python engine" if law_library is None else "the C loop's aj_ff_law, the map's C build"
              + (" on the emulated Cortex-M4F" if args.engine == "arm" else ""))
    note = (f"feedforward: {'the rate limiter and ' if args.feedforward == 'both' else ''}the optimal feedforward's "
            f"compact law (runs *{OPTIMAL_SUFFIX}), {where} "
            f"(docs/optimal_feedforward.md; {engine})")
    return results, metrics, note, {name: loop.summary for name, loop in loops.items()}


def _arm_target(dataset, name, precision, law=False):
    """The float build cross-compiled for the Cortex-M4F, loaded in the emulator (``law``: the map's
    build with its optimal feedforward law, ``AJ_FF_LAW``; else the rate limiter's)."""
    import tempfile

    if precision != "float":
        raise CalibError("--engine arm runs the float build (the Cortex-M4F FPU is single precision); "
                         "use --precision float")
    try:
        import elftools  # noqa: F401
        import unicorn  # noqa: F401
    except ImportError as exc:
        raise ToolError(f"--engine arm needs the emulator ({exc.name} missing): "
                        "pip install 'antijerk-calib[arm]'") from None
    from codegen.render import render_map
    from firmware_sim.ecu.arm_emulator import ArmTarget
    from firmware_sim.ecu.build import c_sources
    from firmware_sim.ecu.cross_build import cross_build

    with tempfile.TemporaryDirectory(prefix="aj_arm_") as tmp:
        return ArmTarget(cross_build({**render_map(dataset, law=law), **c_sources()}, name, "float", workdir=tmp))


def run(args) -> int:
    from calib.config import load_config
    from firmware_sim.evaluation.map_checks import designed_map
    from calib_cli.inputs import SIDECAR, check_writable, source_kind
    from codegen.files import write_files_atomic
    from codegen.sidecar import load_sidecar
    from firmware_sim.outputs.run_files import (comparison_table, event_figures, feedforward_json, metrics_json,
                                                timeseries_csv)
    from firmware_sim.vehicle.scenario import beyond_motor_limits, load_scenario, outside_grid
    from codegen.files import check_output_dir

    outdir = check_writable(check_output_dir(args.output), "the results")  # before the sweep and the runs
    if args.engine == "python" and args.precision is not None:
        raise ConfigError(f"--precision {args.precision}: only applies with --engine c (the Python loop is float64)")
    if args.engine == "arm" and args.precision == "double":
        raise ConfigError("--precision double: --engine arm runs the float build (the Cortex-M4F FPU is single "
                          "precision)")
    if args.feedforward not in (None, "rate_limiter") and args.controller in ("none", "impc"):
        raise ConfigError(f"--feedforward {args.feedforward}: controller {args.controller} has no feedforward the "
                          "optimal law replaces (ff, lqr, empc, empc_lash have)")
    if args.engine != "python" and args.controller == "impc":
        raise ConfigError(f"--controller impc: the implicit MPC runs in Python only; it has no --engine {args.engine}")
    from_map = source_kind(args.config, "simulate") == SIDECAR
    if from_map and args.allow_large:
        raise ConfigError("--allow-large: only applies to a CONFIG (the map of a MAP.json is not swept)")
    if from_map:
        dataset = load_sidecar(args.config)  # its own tables, e.g. a map imported from an edited DCM
        config = dataset.config
    else:
        config = load_config(args.config)
    if args.feedforward is None:
        # The config's kind; an optimal map asked for on the C loop is refused rather than run with
        # the rate limiter unannounced.
        args.feedforward = config.feedforward.kind
    if args.engine != "python" and args.feedforward != "rate_limiter" and config.feedforward.kind != "optimal":
        raise ConfigError(f"--feedforward {args.feedforward} --engine {args.engine}: the C loop runs the law of a "
                          "map whose "
                          "feedforward.kind is optimal (this one's is rate_limiter): set feedforward: {kind: "
                          "optimal} and sweep, or use --engine python (it fits the law for the run)")
    from firmware_sim.ecu.law_loop import LAW_CONTROLLERS

    uses_law = args.controller == "all" or args.controller in LAW_CONTROLLERS  # a run the law can replace
    # The map's C build of the law runs (--engine c|arm): it needs the law at every grid point.
    law_build = args.engine != "python" and args.feedforward != "rate_limiter" and uses_law
    scenario = load_scenario(args.scenario)
    extrapolated = outside_grid(scenario, config)
    if extrapolated and not args.allow_extrapolation:
        raise ConfigError([f"{line} (--allow-extrapolation runs it anyway, flagged)" for line in extrapolated])
    if from_map:
        if not dataset.passed and not args.allow_unstable:
            raise VerificationFailed(f"{args.config}: the map was written although it failed verification "
                                     "(verification.passed is false); nothing simulated (--allow-unstable runs anyway)")
    else:
        # The tables calib sweep writes (lash.approach_scale resolved as its gate does).
        # Without the law over the whole grid (about a minute on the built-in one): an optimal run fits
        # it at its own grid point, with the function the sweep fits every point with (the same law).
        # --engine c|arm runs the map's C build of the law, so it needs the law at every grid point: fitted
        # as the sweep fits it (about a minute on the built-in grid).
        result, dataset = designed_map(config, allow_large=args.allow_large, allow_unstable=args.allow_unstable,
                                       law=law_build)
        if not result.ok and not args.allow_unstable:
            raise VerificationFailed(f"map verification failed: {result.violations[0]}; nothing simulated (--allow-unstable runs anyway)")
    if law_build and dataset.feedforward_law is None:
        # A map of kind optimal written with --allow-unstable: no law was fitted on a design that failed.
        raise ConfigError(f"--engine {args.engine}: feedforward.kind optimal, but the map holds no law (its design "
                          "failed the stability checks, so none was fitted); use --feedforward rate_limiter, or "
                          "--engine python (it fits the law for the run)")
    library = law_library = None
    if args.engine == "c":
        from codegen.render import render_map
        from firmware_sim.ecu.c_binding import CLibrary

        # The rate limiter's runs: the build without the law; the optimal runs: the map's C build of it.
        library = CLibrary(render_map(dataset, law=False), config.name, args.precision or "float")
        if law_build:
            law_library = CLibrary(render_map(dataset), config.name, args.precision or "float")
    elif args.engine == "arm":
        library = _arm_target(dataset, config.name, args.precision or "float")
        if law_build:
            law_library = _arm_target(dataset, config.name, "float", law=True)
    every = C_CONTROLLERS if args.engine != "python" else CHOICES
    controllers = every if args.controller == "all" else (args.controller,)
    from calib.sensor_config import describe_sensors, sensors_option

    sensors = sensors_option(args.sensors, config.sensors)
    results, metrics, law_note, fitted = _runs(args, config, dataset, scenario, controllers, library, sensors,
                                               law_library)
    files = {"metrics.json": metrics_json(metrics)}
    if fitted:
        files["feedforward.json"] = feedforward_json(fitted)
    for ctl, res in results.items():
        files[f"{ctl}.csv"] = timeseries_csv(res)
    if args.mdf4:
        from codegen.serialize import content_hash, to_plain
        from firmware_sim.outputs.mdf4 import traces_mf4

        files["traces.mf4"] = traces_mf4(results, scenario.name, dataset.name,
                                         content_hash(to_plain(dataset.as_dict())), dataset.tool_version)
    if not args.no_plots:
        files.update(event_figures(results, scenario, args.plot_format))
    try:
        write_files_atomic(outdir, files)
    except OSError as exc:
        raise CalibError(f"{outdir}: cannot write the results ({exc.strerror or exc}); nothing written") from None
    print(comparison_table(metrics))
    notes = [f"map: {args.config}, its own tables (hash {dataset.hash[:16]}...)" if from_map
             else f"map: swept from {args.config or 'the built-in default'} in memory"]
    notes += [f"engine: {args.engine}" + (f" ({args.precision or 'float'})" if args.engine != "python" else "")
             + f"; runs: {', '.join(results)}"
             + (f"; impc has no {args.engine} engine, not run" if args.engine != "python" and args.controller == "all"
                else "")]
    notes += [f"sensors: {describe_sensors(sensors)}"]
    notes += [law_note] if law_note else []
    notes += [f"EXTRAPOLATED: {line}" for line in extrapolated]
    notes += [f"clipped: {line}" for line in beyond_motor_limits(scenario, config)]
    print("\n" + "\n".join(notes))
    print(f"\nwritten to {outdir}: {', '.join(sorted(files))}")
    sys.stdout.flush()
    return 0
