"""``calib verify``: re-check a map for stability and robustness, write verify.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from calib_cli.progress import ProgressBar
from calib.config import load_config, parse_config
from calib.design import design_point
from calib.errors import CalibError, ConfigError
from calib.sweep import map_dataset, sweep
from calib.verify import Check, robustness_box, stability_checks, tables_from_sidecar

__all__ = ["register", "run", "load_map"]


def register(sub) -> None:
    p = sub.add_parser(
        "verify",
        help="re-check a map: stability, robustness box, closed-loop batch simulation",
        description="Verify a map (a sidecar MAP.json written by calib sweep, or the map a CONFIG "
        "sweeps to): closed-loop stability at grid points and cell midpoints, spectral radius over "
        "the robustness box (mass, stiffness, damping errors), and a closed-loop batch simulation of a "
        "scenario over vehicles drawn from that box. Writes OUTDIR/verify.json; exit 0 when every "
        "limit holds, 1 when one fails.",
    )
    p.add_argument("source", nargs="?", metavar="CONFIG|MAP.json",
                   help="vehicle config YAML or map sidecar JSON (default: built-in thesis van)")
    p.add_argument("-o", "--output", default=".", metavar="OUTDIR", help="where verify.json goes (default: .)")
    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE", help="scenario of the batch simulation")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="vehicles in the batch simulation (default: verification.sample_vehicles)")
    p.set_defaults(run=run)


def load_map(source):
    """``(config, sidecar dict, label)`` from a sidecar path, a config path or None."""
    from codegen.serialize import content_hash

    if source is not None and str(source).endswith(".json"):
        try:
            side = json.loads(Path(source).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{source}: no such file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{source}: not a readable map sidecar: {exc}") from None
        if not isinstance(side, dict):
            raise ConfigError(f"{source}: not a map sidecar (top level is not an object)")
        missing = [k for k in ("config", "axes", "A", "B", "F0", "K", "gamma", "L", "K_lqr", "scalars", "hash")
                   if k not in side]
        if missing:
            raise ConfigError(f"{source}: not a map sidecar: missing {', '.join(missing)}")
        if content_hash(side) != side["hash"]:
            raise ConfigError(f"{source}: content hash mismatch: the file was changed after calib sweep wrote it")
        config = parse_config(side["config"], f"{source}: config")
        return config, side, str(source)
    config = load_config(source)
    result = sweep(config)
    from codegen.serialize import to_plain

    return config, to_plain(map_dataset(result, allow_unstable=True)), source or "built-in default"


def _simulation_checks(config, side, scenario_spec, n_vehicles, progress):
    from firmware_sim.simulate import simulate
    from firmware_sim.spec_loop import MapTables
    from firmware_sim.metrics import event_metrics
    from firmware_sim.plant import PlantParams
    from firmware_sim.scenario import load_scenario

    ver, veh = config.verification, config.vehicle
    scenario = load_scenario(scenario_spec)
    m0 = scenario.mass if scenario.mass is not None else veh.mass_nominal
    i0 = scenario.gear_ratio if scenario.gear_ratio is not None else veh.gear_ratio
    rng = np.random.default_rng(ver.seed)
    dm, dk, dc = (rng.uniform(-f, f, n_vehicles) for f in (
        ver.robust_mass_fraction, ver.robust_stiffness_fraction, ver.robust_damping_fraction))
    params = PlantParams.from_config(config, mass=m0 * (1 + dm), gear_ratio=i0, k=veh.k * (1 + dk), c=veh.c * (1 + dc))
    res = simulate(config, scenario, "empc", MapTables.from_dataset(side), params=params, progress=progress,
                   ecu_mass=m0, ecu_gear=i0)
    hz = float(design_point(config, np.clip(m0, *config.grid.mass_values()[[0, -1]]),
                            np.clip(i0, *config.grid.gear_values()[[0, -1]])).shuffle_hz)
    per_vehicle = [event_metrics(res, scenario, hz, vehicle=v) for v in range(n_vehicles)]
    worst = {}
    for ev in per_vehicle[0]:
        worst[ev] = {}
        for metric in per_vehicle[0][ev]:
            vals = [pv[ev][metric] for pv in per_vehicle]
            key = [np.inf if x is None and metric == "settling_time" else (-np.inf if x is None else abs(x))
                   for x in vals]
            v = int(np.argmax(key))
            worst[ev][metric] = {"value": vals[v], "vehicle": {
                "mass": float(params.mass[v]), "k": float(params.k[v]), "c": float(params.c[v])}}
    checks = []
    for name, metric, limit, fmt in (
        ("sim_settling_time", "settling_time", ver.max_settling_time, "<= {:g} s"),
        ("sim_gap_openings", "gap_openings", ver.max_gap_openings, "<= {:d}"),
        ("sim_overshoot_pct", "overshoot_pct", ver.max_overshoot_pct, "<= {:g} %"),
    ):
        ev, entry = max(((e, w[metric]) for e, w in worst.items()),
                        key=lambda it: np.inf if it[1]["value"] is None else abs(it[1]["value"]))
        value = np.inf if entry["value"] is None else abs(entry["value"])
        checks.append(Check(name, bool(value <= limit), float(value), fmt.format(limit),
                            {"event": ev, **entry["vehicle"]}))
    summary = {"scenario": scenario.name, "controller": "empc", "n_vehicles": n_vehicles, "seed": ver.seed,
               "assumed_mass": float(m0), "gear_ratio": float(i0), "worst": worst}
    return checks, summary


def _table(checks) -> str:
    lines = [f"{'check':<26} {'result':<6} {'worst':>12}  {'limit':<14} where"]
    for c in checks:
        where = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in c.where.items())
        lines.append(f"{c.name:<26} {'pass' if c.passed else 'FAIL':<6} {c.value:>12.6g}  {c.limit:<14} {where}")
    return "\n".join(lines)


def run(args) -> int:
    from codegen.files import write_files_atomic

    config, side, label = load_map(args.source)
    n = args.vehicles if args.vehicles is not None else config.verification.sample_vehicles
    if n < 1:
        raise CalibError(f"--vehicles: must be at least 1 (got {n})")
    outdir = Path(args.output)
    if outdir.exists() and not outdir.is_dir():
        raise CalibError(f"{outdir}: exists and is not a directory")
    mass_axis = np.asarray(side["axes"]["mass"], dtype=float)
    gear_axis = np.asarray(side["axes"]["gear_ratio"], dtype=float)
    tables = tables_from_sidecar(side)
    checks = stability_checks(config, mass_axis, gear_axis, tables) + robustness_box(config, mass_axis, gear_axis, tables)
    sim_checks, summary = _simulation_checks(config, side, args.scenario, n, ProgressBar("verify simulation"))
    checks += sim_checks
    ver = config.verification
    report = {
        "source": label, "name": side["name"], "hash": side.get("hash"), "tool_version": side.get("tool_version"),
        "passed": all(c.passed for c in checks),
        "checks": [c.as_dict() for c in checks],
        "robustness_box": {"mass_fraction": ver.robust_mass_fraction, "stiffness_fraction": ver.robust_stiffness_fraction,
                           "damping_fraction": ver.robust_damping_fraction},
        "simulation": summary,
    }
    text = json.dumps(report, indent=2, allow_nan=False, default=lambda o: None) + "\n"
    try:
        write_files_atomic(outdir, {"verify.json": text.encode()})
    except OSError as exc:
        raise CalibError(f"{outdir}: cannot write verify.json ({exc.strerror or exc})") from None
    print(_table(checks))
    print(f"\nwritten {outdir / 'verify.json'}")
    failed = [c for c in checks if not c.passed]
    if failed:
        sys.stdout.flush()
        print(f"calib: verification failed: {', '.join(f'{c.name} ({c.value:.6g}, must be {c.limit})' for c in failed)}",
              file=sys.stderr)
        return 1
    return 0
