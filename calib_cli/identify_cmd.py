"""``calib identify``: drivetrain parameters from measured traces, written as a config overlay."""

from __future__ import annotations

from calib.errors import CalibError, CheckFailed
from codegen.figure_io import PLOT_FORMATS

__all__ = ["register", "run", "MAX_SAMPLE_PERIOD", "GEAR_TOLERANCE"]

#: s, coarsest sample period accepted (50 Hz: about ten samples per shuffle period at 5 Hz).
MAX_SAMPLE_PERIOD = 0.02
#: -, relative spread within which the traces' gear ratio counts as one (it is then written to the overlay).
GEAR_TOLERANCE = 0.005


def register(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="estimate k, c, backlash, inertia and road load from tip-in / tip-out traces",
        description="Fit the hybrid drivetrain model to logged tip-ins, tip-outs and reversals (controller off): "
        "reads MDF4 or the CSV calib simulate writes, finds the usable events, estimates shaft stiffness and "
        "damping, backlash, wheel-side and motor-side inertia and rolling resistance with 95 % intervals, and "
        "writes OUTDIR/vehicle.yaml (an overlay calib sweep takes as it is), OUTDIR/identify.json and a figure "
        "per event. Exit 1, nothing written, when the fit is poor; exit 2 on bad input.",
    )
    p.add_argument("traces", nargs="+", metavar="TRACE", help="MDF4 (.mf4, .mdf) or CSV files, one or more")
    p.add_argument("--config", metavar="BASE.yaml",
                   help="base config: the parameters the traces cannot tell, the start values and the plausible "
                   "bands (default: built-in thesis van)")
    p.add_argument("--channels", metavar="NAME=CHANNEL,...",
                   help="channel of each signal (motor_speed, wheel_speed, motor_torque, gear_ratio, mass); "
                   "default: ecu_omega_m / motor_speed / omega_m, ecu_omega_w / wheel_speed / omega_w, "
                   "motor_torque / torque, ecu_gear / gear_ratio; no mass channel")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--plot-format", default="png", choices=PLOT_FORMATS, help="file format of the figures")
    p.set_defaults(run=run)


def _check_rates(traces) -> None:
    import numpy as np

    problems = []
    for tr in traces:
        dt = float(np.median(np.diff(tr.t)))
        if dt > MAX_SAMPLE_PERIOD * 1.01:
            problems.append(f"{tr.path}: sampled every {dt:.4g} s ({1 / dt:.3g} Hz); calib identify needs "
                            f"{1 / MAX_SAMPLE_PERIOD:g} Hz or faster (the shuffle needs about ten samples per "
                            "period); a time column in ms needs its unit: 't [ms]'")
    if problems:
        raise CalibError(problems)


def _prefixes(traces) -> list[str]:
    """Event-name prefix of each trace: none for one file, else its name (its position too when names repeat)."""
    from pathlib import Path

    if len(traces) == 1:
        return [""]
    names = [Path(str(tr.path)).name for tr in traces]
    return [f"{n}:" if names.count(n) == 1 else f"{j + 1}-{n}:" for j, n in enumerate(names)]


def _trace_gear(windows, config):
    """The gear ratio the traces' channels show, if one (within :data:`GEAR_TOLERANCE`) and not the base's."""
    import numpy as np

    if not windows or any(w.gear_from_channel is False for w in windows):
        return None
    gears = np.array([w.gear for w in windows])
    gear = float(np.median(gears))
    if np.ptp(gears) > GEAR_TOLERANCE * gear or abs(gear / config.vehicle.gear_ratio - 1) <= 1e-3:
        return None
    return gear


def run(args) -> int:
    from calib import __version__
    from calib.config import load_config, parse_config
    from calib.identify.events import traces_windows
    from calib.identify.traces import parse_channels, read_traces
    from calib.yaml_text import load_yaml_text, read_text_file
    from calib_cli.inputs import CONFIG, source_kind
    from codegen.files import OutputDirError, check_output_dir, foreign_files, write_files_atomic
    from firmware_sim.identification.files import (figure_files, identify_json, overlay_data, overlay_yaml,
                                                   verdict_problems)
    from firmware_sim.identification.fit import fit_windows

    from calib_cli.inputs import check_writable

    outdir = check_writable(check_output_dir(args.output), "the identification")  # before the fit
    # A user's vehicle.yaml or identify.json in OUTDIR stops the run before the fit, not after it.
    foreign = foreign_files(outdir, {"vehicle.yaml": None, "identify.json": None})
    if foreign:
        raise OutputDirError(foreign)
    if args.config is not None:
        source_kind(args.config, "identify --config", (CONFIG,))
    config = load_config(args.config)
    base_label = str(args.config) if args.config is not None else "built-in default"
    base_overlay = {} if args.config is None else (load_yaml_text(read_text_file(args.config, args.config),
                                                                  args.config) or {})
    traces = read_traces(args.traces, parse_channels(args.channels))
    _check_rates(traces)
    windows, skipped = traces_windows(traces, config.vehicle.gear_ratio, _prefixes(traces))
    if not windows:
        raise CalibError([f"no usable event in {', '.join(map(str, args.traces))}: a step of the motor torque of at "
                          "least 15 N m after 0.3 s of steady torque, with 1 s of trace after it"] + skipped)
    for tr in traces:
        print(f"identify: {tr.path}: " + ", ".join(f"{k} = {v}" for k, v in tr.channels.items()))
    print(f"identify: {len(windows)} event(s): " + ", ".join(w.name for w in windows))
    for line in skipped:
        print(f"identify: skipped {line}")
    result = fit_windows(windows, config)
    for name, est in result.estimates.items():
        if est.identified:
            print(f"  {name:22s} {est.value:12.6g}   95 %: [{est.low:.6g}, {est.high:.6g}]   base {est.base:.6g}")
        else:
            print(f"  {name:22s} {est.value:12.6g}   kept from the base config: {est.reason}")
    problems = verdict_problems(result)
    if problems:
        raise CheckFailed(["the fit is too poor to write a config (nothing written):"] + problems)
    gear = _trace_gear(windows, config)
    notes = [] if gear is None else [f"vehicle.gear_ratio: {gear:.6g} from the traces' gear channel "
                                     f"(base {config.vehicle.gear_ratio:g})"]
    for note in notes:
        print(f"identify: {note}")
    data = overlay_data(base_overlay, result, gear)
    try:
        parse_config(data, "the identified config")  # what sweep will read must be a valid config
    except CalibError as exc:
        raise CheckFailed(["the estimates make no valid config with the base config's other settings "
                           "(nothing written):"] + list(exc.problems)) from None
    files = {"vehicle.yaml": overlay_yaml(data, base_label, result, notes),
             "identify.json": identify_json(result, traces, skipped, base_label, __version__)}
    if not args.no_plots:
        files.update(figure_files(result, args.plot_format))
    write_files_atomic(outdir, files)
    print(f"written {outdir / 'vehicle.yaml'}, {outdir / 'identify.json'}"
          + ("" if args.no_plots else f" and {len(files) - 2} figure(s)"))
    return 0
