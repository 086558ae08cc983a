"""What ``calib verify``, its DCM form, ``import-dcm`` and ``report`` share: the
check table, the ``--vehicles`` and ``--scenario`` rules, writing verify.json."""

from __future__ import annotations

from pathlib import Path

from calib.errors import CalibError, ConfigError

__all__ = ["check_table", "check_vehicles", "load_checked_scenario", "write_verify_json", "finite_report"]


def check_table(checks) -> str:
    """One line per check: name, pass/FAIL, worst value, limit, where."""
    lines = [f"{'check':<26} {'result':<6} {'worst':>12}  {'limit':<14} where"]
    for c in checks:
        where = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in c.where.items())
        lines.append(f"{c.name:<26} {'pass' if c.passed else 'FAIL':<6} {c.value:>12.6g}  {c.limit:<14} {where}")
    return "\n".join(lines)


def check_vehicles(n_vehicles) -> None:
    """Refuse ``--vehicles`` below 1 (one line naming the flag)."""
    if n_vehicles is not None and n_vehicles < 1:
        raise CalibError(f"--vehicles: must be at least 1 (got {n_vehicles})")


def load_checked_scenario(args, config):
    """The batch-simulation scenario ``args.scenario``, refused outside the
    map's grid unless ``args.allow_extrapolation``."""
    from firmware_sim.vehicle.scenario import load_scenario, outside_grid

    scenario = load_scenario(args.scenario)
    extrapolated = outside_grid(scenario, config)
    if extrapolated and not getattr(args, "allow_extrapolation", False):
        raise ConfigError([f"--scenario {line} (--allow-extrapolation accepts it)" for line in extrapolated])
    return scenario


def write_verify_json(outdir: Path, text: str) -> None:
    """Write the verification report ``text`` as ``outdir/verify.json`` (atomic, with the run's manifest)."""
    from codegen.files import write_files_atomic

    try:
        write_files_atomic(outdir, {"verify.json": text.encode()})
    except OSError as exc:
        raise CalibError(f"-o {outdir}: cannot write verify.json ({exc.strerror or exc})") from None


def finite_report(obj):
    """``obj`` with every non-finite float as None (a check value can be inf: an impact ratio over a
    closing FF + eMPC never makes; JSON has no inf)."""
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {k: finite_report(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_report(v) for v in obj]
    return obj
