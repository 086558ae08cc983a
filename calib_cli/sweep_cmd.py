"""``calib sweep``: verified gain maps over mass x gear ratio as C headers."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from calib.errors import CalibError, CheckFailed, VerificationFailed
from codegen.figure_io import PLOT_FORMATS

__all__ = ["register", "run", "summary_table"]

#: Grids at least this large get a progress bar (on a TTY).
PROGRESS_MIN_POINTS = 2000


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="design, verify and write gain maps over mass x gear ratio",
        description="Sweep the config's mass x gear-ratio grid, verify every grid point and cell "
        "midpoint, and write the firmware bundle to OUTDIR: <name>.h, <name>.c, aj_record.h, <name>.json, "
        "the loop sources aj_loop.c, aj_loop.h and aj_map.h, aj_bundle.mk, CMakeLists.txt and aj_example.c.",
    )
    p.add_argument("config", nargs="?", help="vehicle config YAML (default: built-in thesis van)")
    p.add_argument("-o", "--output", default="maps", metavar="OUTDIR", help="output directory (default: maps/)")
    p.add_argument("--allow-unstable", action="store_true",
                   help="write a map that fails verification (with a warning in the header)")
    p.add_argument("--plot", action="store_true",
                   help="also write figures of every table: heatmaps and lines vs mass per gear ratio")
    p.add_argument("--plot-format", choices=PLOT_FORMATS,
                   help="file format of the --plot figures (default: png)")
    p.add_argument("--plot-dir", metavar="DIR",
                   help="where the --plot figures go (default: <OUTDIR>-figures beside OUTDIR, so the firmware "
                   "bundle holds no figures; --plot-dir OUTDIR puts them in the bundle)")
    p.add_argument("--allow-large", action="store_true",
                   help="sweep even above the work/memory limits estimated from the config")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if the files in OUTDIR differ from what the sweep generates")
    p.set_defaults(run=run)


def _range(arr) -> str:
    import numpy as np

    return f"{np.min(arr): .6g} .. {np.max(arr): .6g}"


def summary_table(result, written, gate_checks=None, approach=None) -> str:
    """Plain-text summary of a sweep: grid, gain ranges, worst radius, the
    approach factor of ``empc_lash`` (``approach``: the gate's
    ``lash_approach`` record), the release gate's checks with their margins, files."""
    from calib.acceptance import stability_limit

    d = result.design
    worst = result.worst_radius
    rows = [
        ("grid", f"{result.mass_axis.size} masses x {result.gear_axis.size} gear ratios = {d.K.shape[0] * d.K.shape[1]} points"),
        ("mass", f"{result.mass_axis[0]:g} .. {result.mass_axis[-1]:g} kg"),
        ("gear ratio", f"{result.gear_axis[0]:g} .. {result.gear_axis[-1]:g}"),
        ("eMPC K[0]", _range(d.K[..., 0]) + "  N m/rad"),
        ("eMPC K[1]", _range(d.K[..., 1]) + "  N m s/rad"),
        ("eMPC gamma", _range(d.gamma) + f"  (filter pole {_range(d.filter_pole)})"),
        ("observer L[0]", _range(d.L[..., 0]) + "  s (predictor form)"),
        ("observer L[1]", _range(d.L[..., 1]) + "  -"),
        ("LQR K[0]", _range(d.K_lqr[..., 0]) + "  N m/rad"),
        ("LQR K[1]", _range(d.K_lqr[..., 1]) + "  N m s/rad"),
        ("radius eMPC", _range(d.cl_radius_empc) + f"  (midpoints {_range(result.mid_radius_empc)})"),
        ("radius LQR", _range(d.cl_radius_lqr) + f"  (midpoints {_range(result.mid_radius_lqr)})"),
        ("worst radius", f"{worst.radius:.6f} ({worst.controller}, {worst.where} mass {worst.mass:g} kg, "
                         f"gear {worst.gear_ratio:g})"),
        ("limit", f"< {stability_limit(result.config.verification.stability_margin):g} (1 - stability_margin)"),
    ]
    if approach is not None:
        rows.append(("lash approach", approach_text(approach)))
    checks = result.checks if gate_checks is None else gate_checks
    bad = [c for c in checks if not c.passed]
    rows.append(("verification", (f"passed: all {len(checks)} checks of calib verify" if not bad else
                                  f"FAILED ({len(bad)} of {len(checks)} checks: {', '.join(c.name for c in bad)})")))
    if written:
        rows.append(("written", ", ".join(str(p) for p in written)))
    width = max(len(k) for k, _ in rows)
    text = "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
    if gate_checks is not None:
        text += "\n\n" + gate_table(gate_checks)
    return text


def approach_text(approach: dict) -> str:
    """One line on the approach factor the gate chose (``lash.approach_scale: auto``)."""
    chosen = next(t for t in approach["tried"] if t["scale"] == approach["scale"])
    spare = ", ".join(f"{name} margin {chosen[name]['margin']:.3g}" for name in sorted(chosen) if name.startswith("sim_"))
    tried = len(approach["tried"])
    return (f"x {approach['scale']:g} of the configured speeds (lash.approach_scale: auto, {tried} "
            f"factor{'s' if tried > 1 else ''} tried; {spare}; wanted >= {approach['margin']:g})")


def gate_table(checks) -> str:
    """The release gate's checks: result, worst value, limit and the margin left (limit - worst)."""
    lines = [f"{'check':<26} {'result':<6} {'worst':>12}  {'limit':<24} {'margin':>10}"]
    for c in checks:
        margin = 0.0 - c.excess  # 0.0 - 0.0 is +0: no "-0" for a check at its limit
        lines.append(f"{c.name:<26} {'pass' if c.passed else 'FAIL':<6} {c.value:>12.6g}  {c.limit:<24} "
                     f"{margin:>10.4g}")
    return "\n".join(lines)


def figure_dir(outdir, plot_dir=None) -> Path:
    """Where ``--plot`` writes: ``--plot-dir``, else ``<OUTDIR>-figures`` beside OUTDIR.

    The default is a folder of its own, so a firmware bundle copied from
    OUTDIR carries no figures (``maps`` -> ``maps-figures``, ``out/van`` ->
    ``out/van-figures``; an OUTDIR of ``.`` or ``..`` is named by its absolute path).
    """
    if plot_dir is not None:
        return Path(plot_dir)
    out = Path(outdir)
    if out.name in ("", ".", ".."):
        out = Path(os.path.abspath(out))
    if not out.name:
        raise CalibError(f"-o {outdir}: has no name to derive the figure folder from; give --plot-dir DIR")
    return out.with_name(out.name + "-figures")


def _same_dir(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _outputs(dataset, outdir: Path, plot_dir=None, plot_format="png") -> dict:
    """Every file a sweep writes for ``dataset``: ``{folder: {name: bytes}}``.

    The bundle goes to ``outdir``; with ``plot_dir`` the figures go there
    (into the bundle when it is ``outdir`` itself).
    """
    from codegen.bundle import render_bundle
    from codegen.render import render_map
    from firmware_sim.ecu.build import REQUIRED_CFLAGS, WARNING_CFLAGS, c_sources

    try:
        map_files = render_map(dataset)
        files = {outdir: render_bundle(map_files, c_sources(), dataset.config.resolved(), dataset.tool_version,
                                       REQUIRED_CFLAGS, WARNING_CFLAGS)}
        if plot_dir is not None:
            from codegen.plots import gain_figures

            figures = gain_figures(dataset, plot_format)
            if Path(plot_dir) == outdir or _same_dir(Path(plot_dir), outdir):
                files[outdir].update(figures)
            else:
                files[Path(plot_dir)] = figures
    except ValueError as exc:
        raise CalibError(f"cannot write the map: {exc}") from None
    return files


def _committed_dataset(outdir: Path, name: str):
    """The map dataset of ``outdir/<name>.json``, or None when it is absent or unreadable."""
    from codegen.sidecar import load_sidecar

    path = outdir / f"{name}.json"
    if not path.is_file():
        return None
    try:
        return load_sidecar(path)
    except CalibError:
        return None


def run_name(config) -> str:
    """Manifest key of a sweep: one run per map name, so several maps can
    share one OUTDIR (and link into one image)."""
    return f"sweep {config.name}"


def freshness_problems(outdir: Path, files: dict, command: str) -> list[str]:
    """``--check``: one line per file that is missing, stale, or left over.

    *missing*: a fresh run writes it and OUTDIR lacks it; *stale*: OUTDIR has
    it with other bytes; *left over*: the last run of ``command`` wrote it
    (manifest) and a fresh run would not, so it would be removed.
    """
    from codegen.files import read_manifest

    out = []
    for name, data in files.items():
        path = outdir / name
        if not path.is_file():
            out.append(f"{path}: missing (a fresh {command} writes it)")
        elif path.read_bytes() != data:
            out.append(f"{path}: stale (differs from a fresh {command})")
    for name in read_manifest(outdir).get(command, []):
        if name not in files and (outdir / name).is_file():
            out.append(f"{outdir / name}: left over (written by an earlier {command}, not by a fresh one)")
    return out


def run(args) -> int:
    from calib.config import load_config
    from calib.acceptance import check_hint, failed
    from calib.map_dataset import ROUNDING_TOLERANCE, rounding_difference
    from calib.sweep import sweep
    from firmware_sim.evaluation.map_checks import release_gate
    from calib_cli.inputs import CONFIG, source_kind
    from calib_cli.progress import ProgressBar
    from codegen.files import check_output_dir, write_files_atomic

    outdir = check_output_dir(args.output)
    if args.plot_format is not None and not args.plot:
        raise CalibError("--plot-format: only applies with --plot")
    if args.plot_dir is not None and not args.plot:
        raise CalibError("--plot-dir: only applies with --plot")
    plot_dir = check_output_dir(figure_dir(outdir, args.plot_dir), "--plot-dir") if args.plot else None
    if not args.check:  # --check writes nothing
        from calib_cli.inputs import check_writable

        # Before the sweep and its gate: an output folder that cannot be written is found now, not after.
        check_writable(outdir, "the map")
        if plot_dir is not None and not (plot_dir == outdir or _same_dir(plot_dir, outdir)):
            check_writable(plot_dir, "the figures")
    source_kind(args.config, "sweep", (CONFIG,))
    config = load_config(args.config)
    n_points = config.grid.mass_values().size * config.grid.gear_values().size
    bar = ProgressBar("sweep", enabled=n_points >= PROGRESS_MIN_POINTS)
    result = sweep(config, progress=bar, allow_large=args.allow_large)
    # The one release gate: every check of calib verify, simulations included.
    dataset, gate = release_gate(result, allow_unstable=args.allow_unstable,
                                 progress=ProgressBar("sweep gate simulation"),
                                 law_progress=ProgressBar("sweep feedforward law"))
    # The design's own stability checks first: when one fails, the
    # simulation checks fail because of it, and it is what to change.
    design = {c.name for c in result.checks}
    failed_checks = failed([c for c in gate.checks if c.name in design])
    failed_checks += [c for c in failed(gate.checks) if c.name not in design]
    if failed_checks:
        worst = failed_checks[0]
        more = len(failed_checks) - 1
        detail = f"{worst}" + (f" [and {more} more failed check{'s' if more > 1 else ''}]" if more else "")
        searched = dataset.verification.get("lash_approach") is not None  # auto ran its search
        hints = [f"{c.name}: {check_hint(c.name, config, searched)}" for c in failed_checks
                 if check_hint(c.name, config, searched)]
        if not args.allow_unstable:
            print(summary_table(result, [], gate.checks, dataset.verification.get("lash_approach")), file=sys.stderr)
            raise VerificationFailed([f"map verification failed: {detail}; nothing written "
                                      "(--allow-unstable writes it, marked unverified)"]
                                     + [f"to change: {h}" for h in hints])
        print(f"calib: warning: writing a map that failed verification (marked unverified, {config.name.upper()}"
              f"_VERIFIED 0u): {detail}", file=sys.stderr)
    files = _outputs(dataset, outdir, plot_dir, args.plot_format or "png")
    if args.check:
        problems = [p for d, f in files.items() for p in freshness_problems(d, f, run_name(config))]
        note = ""
        committed = _committed_dataset(outdir, config.name) if problems else None
        if committed is not None:
            # Another build of the numerical libraries or another CPU rounds
            # the design in the last bits: fresh if the committed values are
            # within rounding and every file is what they render to.
            diff = rounding_difference(committed, dataset)
            if diff <= ROUNDING_TOLERANCE:
                files = _outputs(committed, outdir, plot_dir, args.plot_format or "png")
                problems = [p for d, f in files.items() for p in freshness_problems(d, f, run_name(config))]
                note = (f"; its design values are within {diff:.1e} of this machine's sweep (relative to each "
                        f"table's scale, tolerance {ROUNDING_TOLERANCE:g}: rounding of the numerical libraries)")
        if problems:
            raise CheckFailed(problems + [f"{outdir}: not up to date; regenerate with: calib sweep"
                                          f"{' ' + args.config if args.config else ''} -o {outdir}"])
        print(f"{' and '.join(map(str, files))}: up to date ({sum(map(len, files.values()))} files){note}")
        return 0
    written = []
    # The figures first: if they cannot be written, the bundle is left as it was.
    for folder, group in sorted(files.items(), key=lambda kv: kv[0] == outdir):
        try:
            written += write_files_atomic(folder, group, run=run_name(config))
        except OSError as exc:
            what = "the map" if folder == outdir else "the figures"
            raise CalibError(f"{folder}: cannot write {what} ({exc.strerror or exc}); "
                             f"{'nothing' if not written else 'the map was not'} written") from None
    print(summary_table(result, written, gate.checks, dataset.verification.get("lash_approach")))
    if dataset.feedforward_law is not None:
        print(law_lines(dataset))
    elif config.feedforward.kind == "optimal":
        print("feedforward law: not fitted (feedforward.kind optimal, but the design failed its stability checks); "
              "the map runs the rate limiter")
    return 0


def law_lines(dataset) -> str:
    """What ``feedforward.kind: optimal`` added to the map: the law per feedback, and what runs it."""
    from calib.feedforward_map import law_map_summary

    n = dataset.mass_axis.size * dataset.gear_axis.size
    lines = [f"feedforward law: fitted at {n} grid points x 3 request classes, in the sidecar's feedforward_law "
             "and in the C files (AJ_FF_LAW: the loop runs it in place of the rate limiter; editable in the A2L, "
             "DCM and CDFX)"]
    return "\n".join(lines + [f"  {line}" for line in law_map_summary(dataset.feedforward_law)])
