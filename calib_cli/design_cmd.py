"""``calib design``: the design at one operating point."""

from __future__ import annotations

import json
import sys

from calib.errors import UnstableDesignError

__all__ = ["register", "run", "table_rows", "format_table", "map_note"]


def register(sub) -> None:
    p = sub.add_parser(
        "design",
        help="design eMPC, LQR and observer at one operating point",
        description="Design at one operating point (default: nominal mass and gear ratio) "
        "and print it as a table, or as one JSON object with --json.",
    )
    p.add_argument("config", nargs="?", metavar="CONFIG|MAP.json",
                   help="vehicle config YAML, or a map sidecar JSON whose recorded config is designed from "
                   "(default: built-in thesis van)")
    p.add_argument("--mass", type=float, metavar="KG", help="vehicle mass, kg (default: vehicle.mass_nominal)")
    p.add_argument("--gear", type=float, metavar="RATIO", help="gear ratio (default: vehicle.gear_ratio)")
    p.add_argument("--json", action="store_true", help="print one JSON object (float64, full precision)")
    p.set_defaults(run=run)


def _vec(v) -> str:
    import numpy as np

    return "[" + ", ".join(f"{x: .6g}" for x in np.ravel(v)) + "]"


def _eig(z) -> str:
    return ", ".join(f"{w.real:.4f}{w.imag:+.4f}j" if abs(w.imag) > 0 else f"{w.real:.4f}" for w in z)


def table_rows(rec: dict) -> list[tuple[str, str]]:
    """``(label, text)`` rows of a design record (see :func:`design_record`), as ``calib design`` prints them."""
    return [
        ("operating point", f"mass {rec['mass']:g} kg, gear ratio {rec['gear_ratio']:g}"),
        ("inertias", f"J_m {rec['J_m']:g} kg m^2, J_w {rec['J_w']:.6g} kg m^2"),
        ("shaft", f"k {rec['k']:g} N m/rad, c {rec['c']:g} N m s/rad"),
        ("shuffle mode", f"{rec['shuffle_hz']:.4f} Hz natural, damping ratio {rec['damping_ratio']:.4f}"),
        ("sample time", f"{rec['ts'] * 1e3:g} ms"),
        ("horizons", f"Np {rec['Np']} samples = {rec['Np'] * rec['ts']:g} s (Np * ts), "
                     f"Nc {rec['Nc']} samples = {rec['Nc'] * rec['ts']:g} s"),
        ("weights", f"Q {rec['Q']} on [rad, rad/s], R {rec['R']:g} on N m"),
        ("A", _vec(rec["A"]) + "  -, s; 1/s, -"),
        ("B", _vec(rec["B"]) + "  rad, rad/s per N m"),
        ("F0 = (I-A)^-1 B", _vec(rec["F0"]) + "  rad, rad/s per N m"),
        ("eMPC K", _vec(rec["K"]) + "  N m/rad, N m s/rad"),
        ("eMPC gamma", f"{rec['gamma']:.6g}  -  (filter pole 1+gamma = {rec['filter_pole']:.6g})"),
        ("eMPC alpha", f"{rec['alpha']:.6g}  -  (= K F0)"),
        ("LQR K", _vec(rec["K_lqr"]) + "  N m/rad, N m s/rad"),
        ("observer L", _vec(rec["L"]) + "  s, -  (predictor form, Eq. 45)"),
        ("observer poles", _eig(complex(a, b) for a, b in rec["observer_poles"]) + "  (z-plane, -)"),
        ("closed loop eMPC", f"radius {rec['cl_radius_empc']:.6f} -: " + _eig(complex(a, b) for a, b in rec["cl_eig_empc"])),
        ("closed loop LQR", f"radius {rec['cl_radius_lqr']:.6f} -: " + _eig(complex(a, b) for a, b in rec["cl_eig_lqr"])),
        ("verdict", ("stable" if rec["stable"] else "UNSTABLE")
         + f"  (radius < 1 - stability_margin = {1 - rec['stability_margin']:.9g})"),
    ]


def format_table(rec: dict) -> str:
    """Human-readable table of a design record (see :func:`design_record`)."""
    rows = table_rows(rec)
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def map_note(dataset, design, source) -> str:
    """One line: the design is the map's config designed afresh; how the map's own tables compare there.

    At a grid point the map's tables are compared with the design (each
    table relative to its largest magnitude over the grid, within
    :data:`calib.map_dataset.ROUNDING_TOLERANCE`); off the grid points the
    ECU interpolates the tables instead.
    """
    import numpy as np

    from calib.map_dataset import ROUNDING_TOLERANCE, TABLE_KEYS

    m, g = float(np.ravel(design.mass)[0]), float(np.ravel(design.gear_ratio)[0])
    head = f"map: designed from the config recorded in {source}"
    i = np.flatnonzero(np.isclose(dataset.mass_axis, m, rtol=1e-12, atol=0.0))
    j = np.flatnonzero(np.isclose(dataset.gear_axis, g, rtol=1e-12, atol=0.0))
    if not (i.size and j.size):
        return (f"{head}; mass {m:g} kg, gear {g:g} is not a grid point: the ECU interpolates the map's own "
                f"tables here (calib simulate {source} runs them)")
    i, j = int(i[0]), int(j[0])
    differ = []
    for key in TABLE_KEYS:
        table = np.asarray(getattr(dataset, key), dtype=float)
        mine = np.asarray(getattr(design, key), dtype=float).reshape(table.shape[2:])
        scale = float(np.max(np.abs(table))) or 1.0
        rel = float(np.max(np.abs(table[i, j] - mine))) / scale
        if rel > ROUNDING_TOLERANCE:
            differ.append(f"{key} ({rel:.3g} of its scale)")
    where = f"grid point [{i}][{j}] (mass {dataset.mass_axis[i]:g} kg, gear {dataset.gear_axis[j]:g})"
    if not differ:
        return f"{head}; the map's own tables at {where} equal this design (within {ROUNDING_TOLERANCE:g})"
    edited = dataset.verification.get("dcm_import")
    why = f"imported from an edited {edited['source']}" if isinstance(edited, dict) else "not this config's design"
    return (f"{head}; the map's own tables at {where} differ from it in {', '.join(differ)}: the map's tables are "
            f"{why}; calib simulate {source} runs the map's tables")


def run(args) -> int:
    from calib.acceptance import failed
    from calib.config import load_config
    from calib.design import design_point
    from calib.report import design_checks, design_record
    from calib_cli.inputs import SIDECAR, source_kind

    dataset = None
    if source_kind(args.config, "design") == SIDECAR:
        from codegen.sidecar import load_sidecar

        dataset = load_sidecar(args.config)
        config = dataset.config
    else:
        config = load_config(args.config)
    design = design_point(config, args.mass, args.gear)
    rec = design_record(config, design)
    note = None if dataset is None else map_note(dataset, design, args.config)
    if args.json:
        print(json.dumps(rec, indent=2))
        if note:
            print(f"calib: note: {note}", file=sys.stderr)  # stdout stays one JSON object
    else:
        print(format_table(rec))
        if note:
            print(f"\n{note}")
    sys.stdout.flush()
    problems = failed(design_checks(config, design))
    if problems:
        raise UnstableDesignError("; ".join(str(c) for c in problems))
    return 0
