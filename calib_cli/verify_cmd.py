"""``calib verify``: re-check a map for stability and robustness, write verify.json."""

from __future__ import annotations

import json
import sys

from calib.errors import CalibError, VerificationFailed

__all__ = ["register", "run"]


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
    p.add_argument("source", nargs="?", metavar="CONFIG|MAP.json|EDITED.dcm|EDITED.cdfx",
                   help="vehicle config YAML, map sidecar JSON, or a DCM or CDFX file edited in a calibration tool "
                   "(with --map; default: built-in thesis van)")
    p.add_argument("--map", metavar="MAP.json",
                   help="with EDITED.dcm or EDITED.cdfx: the sidecar of the map the file was exported from")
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


def run(args) -> int:
    from calib_cli.inputs import DCM, MAP_INPUTS, load_map, source_kind
    from calib_cli.progress import ProgressBar
    from calib_cli.verify_common import check_table, check_vehicles, load_checked_scenario, write_verify_json
    from codegen.files import check_output_dir
    from firmware_sim.evaluation.map_checks import verification

    if source_kind(args.source, "verify", MAP_INPUTS + (DCM,)) == DCM:
        from calib_cli import dcm_verify

        return dcm_verify.run(args)
    if args.map is not None:
        raise CalibError("--map: only with an EDITED.dcm or EDITED.cdfx source")
    from calib_cli.inputs import check_writable

    # before the checks run (a verification takes its time): an unwritable -o is one line up front
    outdir = None if args.output is None else check_writable(check_output_dir(args.output), "verify.json")
    check_vehicles(args.vehicles)
    dataset = load_map(args.source, "verify", args.allow_large)
    label = str(args.source) if args.source is not None else "built-in default"
    scenario = load_checked_scenario(args, dataset.config)
    checks, report, _, _ = verification(dataset, label, scenario, args.vehicles, ProgressBar("verify simulation"))
    from calib_cli.verify_common import finite_report

    text = json.dumps(finite_report(report), indent=2, allow_nan=False, default=lambda o: None) + "\n"
    if outdir is not None:
        write_verify_json(outdir, text)
    if args.json:
        sys.stdout.write(text)
    else:
        print(check_table(checks))
        if outdir is not None:
            print(f"\nwritten {outdir / 'verify.json'}")
    failed = [c for c in checks if not c.passed]
    if failed:
        raise VerificationFailed("verification failed: "
                                 + ", ".join(f"{c.name} ({c.value:.6g}, must be {c.limit})" for c in failed))
    return 0
