"""``calib verify``: re-check a map for stability and robustness, write verify.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import NamedTuple

from calib.config import load_config
from calib.errors import CalibError, ConfigError, VerificationFailed
from calib.map_dataset import MapDataset
from calib.sweep import map_dataset, sweep
from calib.verify import robust_radii, robustness_box, stability_checks
from calib_cli.progress import ProgressBar
from codegen.sidecar import load_sidecar
from firmware_sim.scenario import load_scenario
from firmware_sim.sim_checks import simulation_checks

__all__ = ["register", "run", "load_map", "verification", "VerifyRun"]


def register(sub) -> None:
    p = sub.add_parser(
        "verify",
        help="re-check a map: stability, robustness box, closed-loop batch simulation",
        description="Verify a map (a sidecar MAP.json written by calib sweep, or the map a CONFIG "
        "sweeps to): closed-loop stability at grid points and cell midpoints, spectral radius over "
        "the robustness box (mass, stiffness, damping errors), and a closed-loop batch simulation of a "
        "scenario over vehicles drawn from that box. Prints a table (--json: the report as JSON) and "
        "writes nothing, or writes OUTDIR/verify.json with -o; exit 0 when every limit holds, 1 when one fails.",
    )
    p.add_argument("source", nargs="?", metavar="CONFIG|MAP.json|EDITED.dcm",
                   help="vehicle config YAML, map sidecar JSON, or a DCM file edited in a calibration tool "
                   "(with --map; default: built-in thesis van)")
    p.add_argument("--map", metavar="MAP.json", help="with EDITED.dcm: the sidecar of the map the file was exported from")
    p.add_argument("-o", "--output", metavar="OUTDIR", help="write OUTDIR/verify.json (default: write nothing)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE", help="scenario of the batch simulation")
    p.add_argument("--allow-large", action="store_true",
                   help="sweep a CONFIG even above the work/memory limits estimated from it")
    p.add_argument("--allow-extrapolation", action="store_true",
                   help="accept a scenario whose mass or gear ratio lies outside the map's grid")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="vehicles in the batch simulation (default: verification.sample_vehicles)")
    p.set_defaults(run=run)


def load_map(source, allow_large=False) -> MapDataset:
    """The map of a sidecar path, or the map a config path (or None) sweeps to."""
    if source is not None and str(source).endswith(".json"):
        return load_sidecar(source)
    return map_dataset(sweep(load_config(source), allow_large=allow_large), allow_unstable=True)


def _table(checks) -> str:
    lines = [f"{'check':<26} {'result':<6} {'worst':>12}  {'limit':<14} where"]
    for c in checks:
        where = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in c.where.items())
        lines.append(f"{c.name:<26} {'pass' if c.passed else 'FAIL':<6} {c.value:>12.6g}  {c.limit:<14} {where}")
    return "\n".join(lines)


class VerifyRun(NamedTuple):
    """What :func:`verification` found.

    Attributes
    ----------
    checks : list of Check
    report : dict
        What ``verify.json`` holds.
    batch : SimResult
        The batch simulation (one column per sampled vehicle).
    robust : RobustRadii
        :class:`calib.verify.RobustRadii` of :func:`calib.verify.robust_radii`: the box and
        the radius of every combination at every grid point.
    """

    checks: list
    report: dict
    batch: object
    robust: tuple


def verification(dataset: MapDataset, label: str, scenario, n_vehicles=None, progress=None) -> VerifyRun:
    """Every check of ``calib verify`` on a map, and the ``verify.json`` content.

    Parameters
    ----------
    dataset : MapDataset
    label : str
        Where the map came from (``source`` in ``verify.json``).
    scenario : Scenario
        Scenario of the batch simulation.
    n_vehicles : int, optional
        Vehicles in the batch simulation (default ``verification.sample_vehicles``).
    progress : callable, optional
        Progress callback of the batch simulation.

    Returns
    -------
    VerifyRun

    Raises
    ------
    CalibError
        ``n_vehicles`` below 1.
    """
    config = dataset.config
    n = n_vehicles if n_vehicles is not None else config.verification.sample_vehicles
    if n < 1:
        raise CalibError(f"--vehicles: must be at least 1 (got {n})")
    sim = simulation_checks(config, dataset, scenario, n, progress)
    robust = robust_radii(config, dataset)
    checks = stability_checks(config, dataset) + robustness_box(config, dataset, robust) + sim.checks
    ver = config.verification
    report = {
        "source": label, "name": dataset.name, "hash": dataset.hash, "tool_version": dataset.tool_version,
        "passed": all(c.passed for c in checks),
        "checks": [c.as_dict() for c in checks],
        "robustness_box": {"mass_fraction": ver.robust_mass_fraction, "stiffness_fraction": ver.robust_stiffness_fraction,
                           "damping_fraction": ver.robust_damping_fraction},
        "simulation": sim.summary,
    }
    return VerifyRun(checks, report, sim.result, robust)


def write_verify_json(outdir: Path, text: str) -> None:
    """Write the verification report ``text`` as ``outdir/verify.json`` (atomic, with the run's manifest)."""
    from codegen.files import write_files_atomic

    try:
        write_files_atomic(outdir, {"verify.json": text.encode()})
    except OSError as exc:
        raise CalibError(f"-o {outdir}: cannot write verify.json ({exc.strerror or exc})") from None


def run(args) -> int:
    from codegen.files import check_output_dir
    from firmware_sim.scenario import outside_grid

    if args.source is not None and str(args.source).lower().endswith(".dcm"):
        from calib_cli import dcm_verify

        return dcm_verify.run(args)
    if args.map is not None:
        raise CalibError("--map: only with an EDITED.dcm source")
    outdir = None if args.output is None else check_output_dir(args.output)
    if args.vehicles is not None and args.vehicles < 1:
        raise CalibError(f"--vehicles: must be at least 1 (got {args.vehicles})")
    dataset = load_map(args.source, args.allow_large)
    label = str(args.source) if args.source is not None else "built-in default"
    scenario = load_scenario(args.scenario)
    extrapolated = outside_grid(scenario, dataset.config)
    if extrapolated and not args.allow_extrapolation:
        raise ConfigError([f"--scenario {line} (--allow-extrapolation accepts it)" for line in extrapolated])
    checks, report, _, _ = verification(dataset, label, scenario, args.vehicles, ProgressBar("verify simulation"))
    text = json.dumps(report, indent=2, allow_nan=False, default=lambda o: None) + "\n"
    if outdir is not None:
        write_verify_json(outdir, text)
    if args.json:
        sys.stdout.write(text)
    else:
        print(_table(checks))
        if outdir is not None:
            print(f"\nwritten {outdir / 'verify.json'}")
    failed = [c for c in checks if not c.passed]
    if failed:
        raise VerificationFailed("verification failed: "
                                 + ", ".join(f"{c.name} ({c.value:.6g}, must be {c.limit})" for c in failed))
    return 0
