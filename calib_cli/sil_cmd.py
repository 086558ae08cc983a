"""``calib sil``: the C loop with the plant, served as an XCP-on-UDP slave on the loopback interface."""

from __future__ import annotations

import sys
from pathlib import Path

from calib.errors import CalibError, ConfigError, VerificationFailed

__all__ = ["register", "run"]

CONTROLLERS = ("ff", "lqr", "empc", "empc_lash")


def register(sub) -> None:
    p = sub.add_parser(
        "sil",
        help="run the C loop with the plant as an XCP slave (UDP, loopback) for a calibration tool",
        description="Run a scenario with the C loop and the hybrid plant, the loop an XCP-on-UDP slave on a "
        "loopback address: a master (INCA, CANape, pyxcp) reads the EPK, uploads and downloads calibration "
        "data and switches between the RAM working page and the reference page while it runs. Writes "
        "OUTDIR/<name>_sil.a2l (this build's XCP addresses, IF_DATA XCP) before serving, and OUTDIR/sil.json "
        "and OUTDIR/<controller>.csv at the end (<controller>_optimal.csv for a map with the optimal "
        "feedforward's law, which the loop then runs).",
    )
    p.add_argument("map", metavar="MAP.json", help="map sidecar written by calib sweep or calib import-dcm")
    p.add_argument("--xcp", required=True, metavar="127.0.0.1:PORT",
                   help="loopback address and UDP port to serve on (port 0: a free one, printed and in the A2L)")
    from firmware_sim.vehicle.scenarios import BUILTIN_SCENARIOS

    p.add_argument("--scenario", default="thesis", metavar="thesis|FILE",
                   help=f"built-in scenario ({', '.join(BUILTIN_SCENARIOS)}) or a YAML file (default: thesis)")
    p.add_argument("--duration", type=float, metavar="T", help="run only the first T s of the scenario")
    p.add_argument("--realtime", action="store_true",
                   help="pace the samples at the map's sample time (wall clock); default: as fast as it runs")
    p.add_argument("--controller", default="empc", choices=CONTROLLERS, help="controller (default: empc)")
    p.add_argument("--precision", default="float", choices=("float", "double"),
                   help="real type of the C loop (default: float, what an ECU runs; the A2L says FLOAT64 for double)")
    p.add_argument("--sensors", metavar="ideal|realistic|FILE",
                   help="what the loop reads: the ideal or realistic preset, or a YAML file holding a sensors "
                   "section (default: the map's config's sensors section)")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="seconds to wait for a master to connect before the run starts (default: 10; the run "
                   "starts without one after that)")
    p.add_argument("--start", default="connect", choices=("connect", "daq"),
                   help="when the run starts: at the master's CONNECT (default) or when it starts a DAQ list "
                   "(to record the whole run; at most --wait s after the CONNECT)")
    p.add_argument("--linger", type=float, default=2.0, metavar="S",
                   help="seconds to keep answering a connected master after the run (default: 2; ends at DISCONNECT)")
    p.add_argument("-o", "--output", metavar="OUTDIR", help="output directory (default: ./<name>_sil)")
    p.set_defaults(run=run)


def _endpoint(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not (port.isascii() and port.isdigit()) or not 0 <= int(port) <= 65535:
        raise ConfigError(f"--xcp {text}: expected HOST:PORT with a port 0-65535, e.g. 127.0.0.1:5555")
    return host, int(port)


def run(args) -> int:
    host, port = _endpoint(args.xcp)
    for flag, value in (("--wait", args.wait), ("--linger", args.linger)):
        if not 0.0 <= value <= 3600.0:
            raise ConfigError(f"{flag} {value:g}: expected 0 to 3600 seconds")
    from calib_cli.inputs import SIDECAR, source_kind

    if source_kind(args.map, "sil") != SIDECAR:
        raise ConfigError(f"{args.map}: calib sil runs a map sidecar (MAP.json written by calib sweep)")
    from codegen.sidecar import load_sidecar
    from firmware_sim.vehicle.scenario import load_scenario

    dataset = load_sidecar(args.map)
    if not dataset.passed:
        raise VerificationFailed(f"{args.map}: the map failed verification (verification.passed is false); "
                                 "calib sil serves verified maps only")
    from calib_cli.inputs import no_law_note

    no_law_note(dataset, "calib sil runs")
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        if not 0.0 < args.duration <= scenario.duration:
            raise ConfigError(f"--duration {args.duration:g}: expected more than 0 and at most the scenario's "
                              f"{scenario.duration:g} s")
        events = [e for e in scenario.events if e.time + e.ramp < args.duration]
        if not events:
            raise ConfigError(f"--duration {args.duration:g}: no event of scenario {scenario.name} ends before it "
                              f"(the first is at {scenario.events[0].time:g} s)")
        scenario = type(scenario)(**{**scenario.model_dump(), "duration": args.duration,
                                     "events": [e.model_dump() for e in events]})
    from calib.sensor_config import sensors_option

    sensors = sensors_option(args.sensors, dataset.config.sensors)
    outdir = Path(args.output) if args.output else Path(f"{dataset.name}_sil")
    from codegen.files import check_output_dir, foreign_files

    # Every file the run will write, checked before the A2L is written or the port bound: a file of the
    # user's of one of these names stops the run with nothing written (not after the scenario ran).
    from calib_cli.inputs import check_writable

    outdir = check_writable(check_output_dir(outdir), "the SIL run's files")  # before the port is bound
    from firmware_sim.sil.run import csv_name, run_sil

    foreign = foreign_files(outdir, {f"{dataset.name}_sil.a2l": None, "sil.json": None,
                                     csv_name(dataset, args.controller): None})
    if foreign:
        raise CalibError(foreign)

    def announce(port_, a2l_path):
        print(f"calib sil: serving XCP on UDP {host}:{port_}; A2L {a2l_path}", flush=True)

    try:
        summary = run_sil(dataset, scenario, outdir, host=host, port=port, controller=args.controller,
                          precision=args.precision, realtime=args.realtime, wait=args.wait, linger=args.linger,
                          start=args.start, sensors=sensors,
                          announce=announce)
    except OSError as exc:
        raise CalibError(f"{outdir}: cannot write the results ({exc.strerror or exc})") from None
    accepted = sum(a["accepted"] for a in summary["activations"])
    print(f"calib sil: {summary['samples']} samples, master {'connected' if summary['connected'] else 'absent'}, "
          f"{len(summary['activations'])} page requests ({accepted} activated); wrote {outdir / 'sil.json'}",
          file=sys.stderr)
    return 0
