"""``calib verify EDITED.dcm --map MAP.json``: re-verify a map edited in a calibration tool.

The edited values replace the map's (:func:`codegen.dcm_edit.apply_dcm`),
then every check of ``calib verify`` runs on the result: grid and midpoint
stability, the robustness box and the closed-loop batch simulation.
"""

from __future__ import annotations

import json
import sys

from typing import TYPE_CHECKING

from calib.errors import CalibError

if TYPE_CHECKING:  # the annotations only: importing it at run time would load the whole verification
    from firmware_sim.evaluation.map_checks import DcmVerification

__all__ = ["verify_dcm", "run", "changes_text", "print_result", "check_inputs"]


def check_inputs(dcm_path, map_path, command: str) -> None:
    """Refuse a missing ``--map``, or a source or ``--map`` of the wrong kind (one line each)."""
    from calib_cli.inputs import DCM, SIDECAR, source_kind

    source_kind(dcm_path, command, (DCM,))
    if map_path is None:
        raise CalibError("--map: a map sidecar MAP.json written by calib sweep is required with a DCM or CDFX file")
    source_kind(map_path, f"{command} EDITED.dcm --map", (SIDECAR,))


def verify_dcm(dcm_path, map_path, scenario, n_vehicles=None, command="verify"):
    """:func:`firmware_sim.evaluation.map_checks.verify_dcm` with the CLI's checks of
    the inputs and ``--vehicles`` and a progress bar; returns its ``DcmVerification``."""
    from calib_cli.progress import ProgressBar
    from calib_cli.verify_common import check_vehicles
    from firmware_sim.evaluation.map_checks import verify_dcm as verify_edited

    check_inputs(dcm_path, map_path, command)
    check_vehicles(n_vehicles)  # before reading the files, as calib verify MAP.json does
    return verify_edited(dcm_path, map_path, scenario, n_vehicles, ProgressBar("verify simulation"))


def changes_text(changes) -> str:
    """Changed tables and cells, one line per table (cells listed up to 12)."""
    if not changes:
        return "no value differs from the map (as float32)"
    by_table: dict[str, list] = {}
    for ch in changes:
        by_table.setdefault(ch.table, []).append(ch)
    lines = [f"{len(changes)} changed value{'s' if len(changes) > 1 else ''} in {len(by_table)} "
             f"object{'s' if len(by_table) > 1 else ''}:"]
    for table, cells in by_table.items():
        if cells[0].index == ():
            lines.append(f"  {table}: {cells[0].old:.9g} -> {cells[0].new:.9g}")
            continue
        shown = ", ".join(f"[{c.index[0]}][{c.index[1]}] (mass {c.mass:g} kg, gear {c.gear_ratio:g}) "
                          f"{c.old:.6g} -> {c.new:.6g}" for c in cells[:12])
        more = f", and {len(cells) - 12} more" if len(cells) > 12 else ""
        lines.append(f"  {table}: {len(cells)} cell{'s' if len(cells) > 1 else ''}: {shown}{more}")
    return "\n".join(lines)


def print_result(result: DcmVerification) -> None:
    """Changed cells, the check table and the worst check, on stdout."""
    from calib.acceptance import worst_check
    from calib_cli.verify_common import check_table

    print(changes_text(result.changes))
    if result.law is not None:
        notes = {"kept as edited": " (an engineer's edit, now or in an earlier import, and no table changed: "
                                   "not refitted; the gate's law checks run every edited grid point)",
                 "refitted, edited points kept": " (the grid points holding an edited class as edited, the "
                                                 "others refitted on the edited tables; the gate's law checks "
                                                 "run every edited grid point)",
                 "refitted": " on the edited tables"}
        print(f"feedforward law: {result.law}{notes[result.law]}")
    print()
    print(check_table(result.checks))
    w = worst_check(result.checks)
    print(f"\nworst check: {w.name} {'pass' if w.passed else 'FAIL'} ({w.value:.6g}, limit {w.limit})")


def run(args) -> int:
    """``calib verify EDITED.dcm --map MAP.json [-o OUTDIR] [--json]``: exit 0 pass, 1 a check failed, 2 bad input."""
    from calib.errors import VerificationFailed
    from calib_cli.verify_common import load_checked_scenario, write_verify_json
    from codegen.files import check_output_dir
    from codegen.sidecar import load_sidecar

    from calib_cli.inputs import check_writable

    outdir = None if args.output is None else check_writable(check_output_dir(args.output), "verify.json")
    check_inputs(args.source, args.map, "verify")
    scenario = load_checked_scenario(args, load_sidecar(args.map).config)
    result = verify_dcm(args.source, args.map, scenario, args.vehicles)
    from calib_cli.verify_common import finite_report

    text = json.dumps(finite_report(result.report(args.source)), indent=2, allow_nan=False, default=lambda o: None) + "\n"
    if outdir is not None:
        write_verify_json(outdir, text)
    if args.json:
        sys.stdout.write(text)
    else:
        print_result(result)
        if outdir is not None:
            print(f"written {outdir / 'verify.json'}")
    if not result.passed:
        failed = [c for c in result.checks if not c.passed]
        raise VerificationFailed(f"verification of {args.source} failed: "
                                 + ", ".join(f"{c.name} ({c.value:.6g}, must be {c.limit})" for c in failed))
    return 0
