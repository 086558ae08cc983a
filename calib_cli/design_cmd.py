"""``calib design``: the design at one operating point."""

from __future__ import annotations

import json
import sys

import numpy as np

from calib.config import load_config
from calib.design import design_point
from calib.errors import UnstableDesignError
from calib.acceptance import failed
from calib.report import design_checks, design_record

__all__ = ["register", "run", "table_rows", "format_table"]


def register(sub) -> None:
    p = sub.add_parser(
        "design",
        help="design eMPC, LQR and observer at one operating point",
        description="Design at one operating point (default: nominal mass and gear ratio) "
        "and print it as a table, or as one JSON object with --json.",
    )
    p.add_argument("config", nargs="?", help="vehicle config YAML (default: built-in thesis van)")
    p.add_argument("--mass", type=float, metavar="KG", help="vehicle mass, kg (default: vehicle.mass_nominal)")
    p.add_argument("--gear", type=float, metavar="RATIO", help="gear ratio (default: vehicle.gear_ratio)")
    p.add_argument("--json", action="store_true", help="print one JSON object (float64, full precision)")
    p.set_defaults(run=run)


def _vec(v) -> str:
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


def run(args) -> int:
    config = load_config(args.config)
    design = design_point(config, args.mass, args.gear)
    rec = design_record(config, design)
    if args.json:
        print(json.dumps(rec, indent=2))
    else:
        print(format_table(rec))
    sys.stdout.flush()
    problems = failed(design_checks(config, design))
    if problems:
        raise UnstableDesignError("; ".join(str(c) for c in problems))
    return 0
