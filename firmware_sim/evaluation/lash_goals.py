"""The goals of ``empc_lash`` against FF + eMPC in the same run (the goal table of docs/empc_lash.md).

Every goal compares the two controllers on the same scenario event, with
the same sensors (:mod:`calib.sensor_config`: ``ideal`` or ``realistic``):

``impact_speed_max``
    ``empc_lash <= ratio x empc``, the hardest gap closing of the window
    (``ratio`` :data:`IMPACT_RATIO` with ideal sensors, :data:`IMPACT_RATIO_REAL`
    with realistic ones), where eMPC closes a gap in the window;
``shaft_time_to_demand``
    ``empc_lash <= empc +`` :data:`DEMAND_SLACK` s: the wheels get the
    torque no later;
``gap_openings``
    ``empc_lash <= empc`` (no added opening);
``jerk_rms``, ``peak_shaft_torque``
    no worse than eMPC's (``|peak|`` for the shaft torque), ideal sensors;
``torque_ripple``
    no more than eMPC's plus :data:`RIPPLE_SLACK` N m, realistic sensors,
    on windows of at least :data:`RIPPLE_WINDOW` s (the metric is the
    command's spread over a window's last 0.5 s: the manoeuvre must be over),
    each the mean over :data:`RIPPLE_SEEDS` noise realisations (one
    realisation's spread varies by about 0.35 N m from seed to seed, because
    the edge-timed wheel speed's error depends on where the teeth are);
``shaft_delivered_pct``
    at least ``min(eMPC's, 100) -`` :data:`DELIVERED_SLACK` points, on
    windows shorter than 1 s (rapid reversals: does the torque arrive before
    the next one; eMPC's overshoot above 100 % is not a target).

The scenarios are :data:`GOAL_SCENARIOS`: the thesis manoeuvre, a tip-out
and a tip-in at the four corners of the built-in vehicle's grid, a slow
0.5 s ramp, a creep reversal at 0.1 m/s, reversals every 0.3 s and regen to
drive at the heaviest mass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GOAL_SCENARIOS", "IMPACT_RATIO", "IMPACT_RATIO_REAL", "DEMAND_SLACK", "RIPPLE_SLACK", "RIPPLE_WINDOW",
           "DELIVERED_SLACK", "RIPPLE_SEEDS", "TIME_TOLERANCE", "SENSOR_SETTINGS", "Goal", "goal_rows", "goal_table", "measure_goals", "window_lengths"]

GOAL_SCENARIOS = ("thesis", "lash_light_low", "lash_light_high", "lash_heavy_low", "lash_heavy_high", "lash_slow_ramp",
                  "lash_creep", "lash_reversals", "lash_regen_drive")
#: The sensor settings the goals are measured with.
SENSOR_SETTINGS = ("ideal", "realistic")
IMPACT_RATIO = 0.35
IMPACT_RATIO_REAL = 0.5
DEMAND_SLACK = 0.05  # s
RIPPLE_SLACK = 0.2   # N m, on the mean of RIPPLE_SEEDS realisations
RIPPLE_WINDOW = 1.5  # s
RIPPLE_SEEDS = 4
DELIVERED_SLACK = 10.0  # percentage points
#: Times are multiples of the plant's output step (2.5 ms); eMPC's time
#: plus DEMAND_SLACK rounds in binary, so an equal sample could miss by an
#: ulp: times are compared to within a nanosecond.
TIME_TOLERANCE = 1e-9  # s


@dataclass(frozen=True)
class Goal:
    """One goal on one event.

    Attributes
    ----------
    scenario, event, metric, sensors : str
    empc, lash : float or None
        The metric of FF + eMPC and of ``empc_lash``, in the metric's unit.
    limit : float
        The bound ``lash`` must meet (for the peak: its magnitude at most;
        for ``shaft_delivered_pct``: at least).
    passed : bool
    """

    scenario: str
    event: str
    metric: str
    sensors: str
    empc: float
    lash: float
    limit: float
    passed: bool


def _goals(empc: dict, lash: dict, sensors: str, window: float):
    """``(metric, empc value, lash value, limit, at_least)`` for one event's metrics."""
    ratio = IMPACT_RATIO if sensors == "ideal" else IMPACT_RATIO_REAL
    if empc["impact_speed_max"] is not None:
        yield "impact_speed_max", empc["impact_speed_max"], lash["impact_speed_max"], ratio * empc["impact_speed_max"], False
    if empc["shaft_time_to_demand"] is not None:
        yield ("shaft_time_to_demand", empc["shaft_time_to_demand"], lash["shaft_time_to_demand"],
               empc["shaft_time_to_demand"] + DEMAND_SLACK, False)
    yield "gap_openings", empc["gap_openings"], lash["gap_openings"], empc["gap_openings"], False
    if sensors == "ideal":
        yield "jerk_rms", empc["jerk_rms"], lash["jerk_rms"], empc["jerk_rms"], False
        yield "peak_shaft_torque", empc["peak_shaft_torque"], lash["peak_shaft_torque"], abs(empc["peak_shaft_torque"]), False
    elif window >= RIPPLE_WINDOW:
        yield "torque_ripple", empc["torque_ripple"], lash["torque_ripple"], empc["torque_ripple"] + RIPPLE_SLACK, False
    if window < 1.0 and empc["shaft_delivered_pct"] is not None:
        yield ("shaft_delivered_pct", empc["shaft_delivered_pct"], lash["shaft_delivered_pct"],
               min(empc["shaft_delivered_pct"], 100.0) - DELIVERED_SLACK, True)


def goal_rows(scenario, metrics: dict, sensors: str = "ideal", windows: dict | None = None,
              ripple: dict | None = None) -> list:
    """The goals of every event where FF + eMPC's gap opens.

    Parameters
    ----------
    scenario : str
    metrics : dict
        ``{controller: {event: {metric: value}}}`` with ``empc`` and
        ``empc_lash`` (``calib simulate``'s ``metrics.json``).
    sensors : {"ideal", "realistic"}
    windows : dict, optional
        ``{event: window length, s}``; default 3 s each.
    ripple : dict, optional
        ``{controller: {event: torque_ripple}}`` to compare instead of
        ``metrics``' own (the mean over noise realisations).

    Returns
    -------
    list of Goal
    """
    empc, lash = metrics["empc"], metrics["empc_lash"]
    if ripple is not None:
        empc = {e: {**m, "torque_ripple": ripple["empc"][e]} for e, m in empc.items()}
        lash = {e: {**m, "torque_ripple": ripple["empc_lash"][e]} for e, m in lash.items()}
    rows = []
    for ev in [e for e, m in empc.items() if m["gap_openings"] > 0]:
        window = 3.0 if windows is None else windows[ev]
        for metric, a, b, limit, at_least in _goals(empc[ev], lash[ev], sensors, window):
            value = None if b is None else (abs(b) if metric == "peak_shaft_torque" else b)
            tol = TIME_TOLERANCE if metric == "shaft_time_to_demand" else 0.0
            ok = value is not None and (value >= limit if at_least else value <= limit + tol)
            rows.append(Goal(scenario, ev, metric, sensors, a, b, limit, ok))
    return rows


_UNITS = {"impact_speed_max": "rad/s", "shaft_time_to_demand": "s", "gap_openings": "-", "jerk_rms": "m/s^3",
          "peak_shaft_torque": "N m", "torque_ripple": "N m", "shaft_delivered_pct": "%"}


def _bound(r: Goal) -> str:
    return {"impact_speed_max": f"<= {IMPACT_RATIO if r.sensors == 'ideal' else IMPACT_RATIO_REAL:g} x empc",
            "shaft_time_to_demand": f"<= empc + {DEMAND_SLACK:g} s", "gap_openings": "<= empc",
            "jerk_rms": "<= empc", "peak_shaft_torque": "abs <= abs(empc)",
            "torque_ripple": f"mean of {RIPPLE_SEEDS} seeds <= empc + {RIPPLE_SLACK:g} N m",
            "shaft_delivered_pct": f">= min(empc, 100) - {DELIVERED_SLACK:g}"}[r.metric]


def goal_table(rows: list) -> str:
    """Markdown table of goal rows (the goal table of docs/empc_lash.md)."""
    lines = ["| sensors | scenario | event | metric | empc | empc_lash | goal | limit | met |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        fmt = (lambda v: "-" if v is None else (str(v) if isinstance(v, int) else f"{v:.5g}"))
        lines.append(f"| {r.sensors} | {r.scenario} | {r.event} | {r.metric} [{_UNITS[r.metric]}] | {fmt(r.empc)} | "
                     f"{fmt(r.lash)} | {_bound(r)} | {fmt(r.limit)} | {'yes' if r.passed else 'NO'} |")
    return "\n".join(lines)


def window_lengths(scenario) -> dict:
    """``{event: metric window length, s}`` (to the next event, at most ``WINDOW_MAX``)."""
    from firmware_sim.closed_loop.metrics import WINDOW_MAX

    times = [e.time for e in scenario.events] + [scenario.duration]
    return {e.name: min(t - e.time, WINDOW_MAX) for e, t in zip(scenario.events, times[1:])}


def measure_goals(dataset, scenarios=GOAL_SCENARIOS, settings=SENSOR_SETTINGS, library=None):
    """Run FF + eMPC and ``empc_lash`` on every goal scenario and sensor setting.

    Parameters
    ----------
    dataset : MapDataset
    scenarios : sequence of str
        Built-in scenario names.
    settings : sequence of str
        Sensor presets (:mod:`calib.sensor_config`).
    library : CLibrary, optional
        Run the C loop of this build instead of the Python spec.

    Returns
    -------
    rows : list of Goal
    metrics : dict
        ``{(sensors, scenario): {controller: {event: {metric: value}}}}``.
    """
    from calib.design import design_point
    from calib.sensor_config import sensors_preset
    from firmware_sim.closed_loop.runs import ecu_loop
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate_metrics
    from firmware_sim.ecu.stacked_loop import StackedLoop
    from firmware_sim.vehicle.plant import HybridPlant
    from firmware_sim.vehicle.scenario import load_scenario

    config = dataset.config
    seed = config.sensors.seed
    hz = float(design_point(config).shuffle_hz)
    ctls = ("empc", "empc_lash")
    rows, metrics = [], {}
    for name in scenarios:
        scenario = load_scenario(name)
        windows = window_lengths(scenario)
        # Every run of this scenario in one batch, one vehicle each (what
        # `calib simulate --scenario S --controller all` runs, vehicle by
        # vehicle: the stacked batch gives each the result of its own run):
        # per controller, each sensor setting with its seed, and where the
        # ripple goal applies the realistic setting's further seeds.
        runs = []
        for sensors in settings:
            extra = RIPPLE_SEEDS if sensors != "ideal" and max(windows.values()) >= RIPPLE_WINDOW else 1
            runs += [(sensors, seed + j) for j in range(extra)]
        one = scenario_plant(config, scenario)
        tiled = one.params.tiled(len(ctls) * len(runs))
        loop = StackedLoop([(ecu_loop(config, dataset, ctl, library), len(runs)) for ctl in ctls])
        per_vehicle = simulate_metrics(scenario, loop, HybridPlant(tiled, config.controller.ts, one.substeps), hz,
                                       sensors=[(sensors_preset(s, k), 1) for _ in ctls for s, k in runs])
        got = {(ctl, run): per_vehicle[c * len(runs) + r] for c, ctl in enumerate(ctls) for r, run in enumerate(runs)}
        for sensors in settings:
            m = {ctl: got[(ctl, (sensors, seed))] for ctl in ctls}
            metrics[(sensors, name)] = m
            seeds = [run for run in runs if run[0] == sensors]
            ripple = None
            if len(seeds) > 1:
                ripple = {c: {e: float(np.mean([got[(c, run)][e]["torque_ripple"] for run in seeds])) for e in m[c]}
                          for c in ctls}
            rows += goal_rows(name, m, sensors, windows, ripple)
    rows.sort(key=lambda r: settings.index(r.sensors))  # setting by setting, as the table lists them
    return rows, metrics
