"""``calib import-dcm EDITED.dcm --map MAP.json -o OUTDIR``: verify an edited map, then write its bundle.

Nothing is written unless every ``calib verify`` check passes on the edited
map. The new sidecar records where its values came from
(``verification.dcm_import``: the DCM file name, the parent map's hash and
every changed cell), so its content hash differs from the parent's.
"""

from __future__ import annotations

import json
from pathlib import Path


from calib.errors import CalibError
from calib_cli import dcm_verify

__all__ = ["register", "run", "imported_map"]


def register(sub) -> None:
    p = sub.add_parser(
        "import-dcm",
        help="re-verify a DCM file edited in a calibration tool and write a new map bundle",
        description="Apply EDITED.dcm (or EDITED.cdfx) to the map MAP.json, run every calib verify check (grid, midpoints, "
        "robustness box, batch simulation) and, only if all pass, write the new map (C, A2L, DCM, CDFX, sidecar) to "
        "OUTDIR (the same firmware bundle calib sweep writes). Exit 0 written, 1 a check failed (nothing written), 2 bad input.",
    )
    p.add_argument("source", metavar="EDITED.dcm|EDITED.cdfx", help="the edited DCM or CDFX (ASAM CDF 2.0) file")
    p.add_argument("--map", required=True, metavar="MAP.json", help="sidecar of the map the file was exported from")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="where the new bundle goes")
    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE", help="scenario of the batch simulation")
    p.add_argument("--allow-extrapolation", action="store_true",
                   help="accept a scenario whose mass or gear ratio lies outside the map's grid")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="vehicles in the batch simulation (default: verification.sample_vehicles)")
    p.set_defaults(run=run)


def imported_map(result, dcm_name: str):
    """The edited map as a :class:`~calib.map_dataset.MapDataset`: radii and verification of the edited tables.

    Parameters
    ----------
    result : firmware_sim.evaluation.map_checks.DcmVerification
        A passed verification.
    dcm_name : str
        File name recorded in ``verification.dcm_import.source``.
    """
    from calib.map_dataset import MapDataset
    from calib.sweep import midpoint_radii, worst_radius
    from calib.verify import grid_radii

    side = dict(result.edited)
    side.pop("hash", None)
    config = result.config
    t = MapDataset.from_dict(side, config, dcm_name)
    grid = grid_radii(config, t)
    mid = midpoint_radii(config, t.mass_axis, t.gear_axis, t)
    worst = worst_radius(t.mass_axis, t.gear_axis, grid, mid)
    side["cl_radius_empc"], side["cl_radius_lqr"] = grid["empc"], grid["lqr"]
    side["verification"] = {
        "passed": True,
        "allow_unstable": False,
        "stability_margin": config.verification.stability_margin,
        "worst_radius": worst.radius, "worst_controller": worst.controller, "worst_mass": worst.mass,
        "worst_gear_ratio": worst.gear_ratio, "worst_where": worst.where,
        "mid_radius_empc": mid["empc"], "mid_radius_lqr": mid["lqr"],
        "violations": [],
        "dcm_import": {
            "source": dcm_name,
            "parent_hash": result.original["hash"],
            "checks": {c.name: float(c.value) for c in result.checks},
            "changes": [c.as_dict() for c in result.changes],
        },
    }
    # result.edited holds the law its checks verified (verify_dcm): refitted on the edited tables, or
    # kept as the engineer edited it.
    return MapDataset.from_dict(side, config, dcm_name)


def run(args) -> int:
    from calib.errors import VerificationFailed
    from calib_cli.sweep_cmd import run_name
    from calib_cli.verify_common import load_checked_scenario
    from codegen.bundle import render_bundle
    from codegen.files import check_output_dir, write_files_atomic
    from codegen.render import render_map
    from codegen.sidecar import load_sidecar
    from firmware_sim.ecu.build import REQUIRED_CFLAGS, WARNING_CFLAGS, c_sources

    from calib_cli.inputs import check_writable

    outdir = check_writable(check_output_dir(args.output), "the map")  # before the verification
    dcm_verify.check_inputs(args.source, args.map, "import-dcm")
    scenario = load_checked_scenario(args, load_sidecar(args.map).config)
    result = dcm_verify.verify_dcm(args.source, args.map, scenario, args.vehicles, "import-dcm")
    dcm_verify.print_result(result)
    if not result.passed:
        failed = [c for c in result.checks if not c.passed]
        raise VerificationFailed(f"{args.source} not imported, nothing written: verification failed: "
                                 + ", ".join(f"{c.name} ({c.value:.6g}, must be {c.limit})" for c in failed))
    try:
        dataset = imported_map(result, Path(args.source).name)
        files = render_bundle(render_map(dataset), c_sources(), dataset.config.resolved(), dataset.tool_version,
                              REQUIRED_CFLAGS, WARNING_CFLAGS)
    except ValueError as exc:
        raise CalibError(f"cannot write the map: {exc}") from None
    try:
        written = write_files_atomic(outdir, files, run=run_name(result.config))
    except OSError as exc:
        raise CalibError(f"-o {outdir}: cannot write the map ({exc.strerror or exc}); nothing written") from None
    name = result.original["name"]
    new_hash = json.loads(files[f"{name}.json"])["hash"]
    print(f"\nimported: new map hash {new_hash} (parent {result.original['hash']})")
    print(f"written {', '.join(str(p) for p in written)}")
    return 0
