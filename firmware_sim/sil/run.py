"""One ``calib sil`` run: build, write the A2L, serve, simulate, write the results."""

from __future__ import annotations

import json

from calib.sensor_config import describe_sensors
from calib.errors import ConfigError, ToolError
from codegen.files import write_files_atomic
from codegen.render import render_map
from codegen.serialize import content_hash, to_plain
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.c_binding import CLibrary, CLoop
from firmware_sim.outputs.run_files import timeseries_csv
from firmware_sim.sil.server import XcpLoop, XcpServer
from firmware_sim.sil.xcp_memory import sil_a2l

__all__ = ["run_sil", "csv_name"]


def run_sil(dataset, scenario, outdir, *, host: str, port: int, controller: str = "empc", precision: str = "float",
            realtime: bool = False, wait: float = 10.0, linger: float = 2.0, start: str = "connect",
            sensors=None, announce=None) -> dict:
    """Serve the C loop over XCP while it runs ``scenario`` with the plant.

    Parameters
    ----------
    dataset : MapDataset
    scenario : Scenario
    outdir : path
        Gets ``<name>_sil.a2l`` before the server answers, ``sil.json`` (the page requests with the sample
        each was applied at, and the loop's outputs of every sample, exact) and ``<controller>.csv`` after
        the run.
    host, port : str, int
        Loopback address and UDP port (0: a free one).
    controller : {"ff", "lqr", "empc", "empc_lash"}
    precision : {"float", "double"}
    realtime : bool
        Pace the samples at the sample time.
    wait : float
        s to wait for a master before the run (then it runs without one).
    linger : float
        s to keep answering a connected master after the run, or until it disconnects.
    start : {"connect", "daq"}
        The run's first sample: right after the master's CONNECT, or when it starts a DAQ list (to record
        the whole run; within ``wait`` s of the CONNECT, else it starts then).
    sensors : calib.sensor_config.Sensors, optional
        What the loop reads (:mod:`firmware_sim.vehicle.sensors`); default ideal.
    announce : callable, optional
        ``announce(port, a2l_path)`` once the A2L is written and the port bound.

    Returns
    -------
    dict
        The content of ``sil.json``.
    """
    plain = to_plain(dataset.as_dict())
    digest = content_hash(plain)
    library = CLibrary(render_map(dataset), dataset.name, precision, xcp=True)  # with the map's law if it has one
    # The EPK the built map holds: what the slave serves and the A2L names are the binary's.
    epk = library.maps["empc"].epk.decode("ascii")
    # The loop must take the map before anything is served (a sidecar that says "passed" may still fail
    # aj_init's bands): a bad map is refused here, not after a master connected.
    try:
        CLoop(library, controller).init(1, scenario.initial_request, dataset.mass_axis[0], dataset.gear_axis[0])
    except ToolError as exc:
        raise ConfigError(f"{dataset.name}: {exc}; nothing served") from None
    server = XcpServer(library, epk, host, port)
    try:
        a2l_name = f"{dataset.name}_sil.a2l"
        a2l = sil_a2l(plain, digest, epk, server.layout, server.structs, host, server.port, precision,
                      server.law_offsets, server.law_size)
        write_files_atomic(outdir, {a2l_name: a2l.encode("utf-8")}, run="sil-a2l")
        if announce is not None:
            announce(server.port, outdir / a2l_name)
        connected = server.wait_for_master(wait)
        if connected and start == "daq":
            server.wait_for_daq(wait)
        loop = XcpLoop(CLoop(library, controller), server, realtime=realtime)
        result = simulate(scenario, loop, scenario_plant(dataset.config, scenario), sensors=sensors)
        server.linger(linger)
    finally:
        server.close()
    law = library.law_taps > 0 and controller != "none"
    summary = {"map": dataset.name, "hash": digest, "epk": epk, "controller": controller, "precision": precision,
               "feedforward": "optimal" if law else "rate_limiter",
               "scenario": scenario.name, "start": start,
               "sensors": "ideal" if sensors is None else describe_sensors(sensors), "duration_s": scenario.duration,
               "samples": loop.k, "xcp": f"{host}:{server.port}",
               "connected": connected, "activations": [a.as_dict() for a in loop.activations],
               "trace": _trace(result)}
    write_files_atomic(outdir, {"sil.json": (json.dumps(summary, indent=1) + "\n").encode("utf-8"),
                                csv_name(dataset, controller): timeseries_csv(result)}, run="sil")
    return summary


def csv_name(dataset, controller: str) -> str:
    """The run's time-series file: ``<controller>.csv``, or ``<controller>_optimal.csv`` when the map
    holds the optimal feedforward's law (the loop runs it in place of the rate limiter: the name
    ``calib simulate --feedforward optimal`` gives the same run)."""
    return f"{controller}_optimal.csv" if dataset.feedforward_law is not None else f"{controller}.csv"


def _trace(result) -> dict:
    """The loop's outputs of every sample from the run's log (held over each sample's sub-steps;
    the float64 of the build's reals, exact)."""
    sub, log = result.plant.substeps, result.signals
    per_sample = {key: log[signal][:-1:sub, 0] for key, signal in (("torque", "motor_torque"), ("d_ff", "d_ff"),
                                                                    ("u", "u"))}
    return {**{key: [float(v) for v in values] for key, values in per_sample.items()},
            "flags": [int(f) for f in result.flags[:, 0]]}
