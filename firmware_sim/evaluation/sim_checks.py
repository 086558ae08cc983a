"""Closed-loop batch simulation checks of ``calib verify``.

A scenario runs with the map's eMPC loop over vehicles drawn uniformly from
the robustness box (mass, stiffness and damping errors, seeded), while the
ECU is told the nominal mass; the worst value of each limited metric over
vehicles and events is checked against its limit.

The same vehicles then run FF + eMPC and ``empc_lash`` with the true
backlash ``1 - size_tolerance`` (even vehicles) or ``1 + size_tolerance``
(odd) times what the map assumes, over every event that reverses the request
(:func:`reversal_scenarios`): ``empc_lash``'s impact speed must stay
below ``max_lash_impact_ratio`` times eMPC's on the same vehicle and event,
and its settling time within ``max_settling_time`` (nothing unstable).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np

from calib.config import Config
from calib.design import design_point
from calib.map_dataset import MapDataset
from calib.acceptance import upper_limit_check
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.plant import HybridPlant, PlantParams
from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent
from firmware_sim.closed_loop.simulate import SimResult, simulate, simulate_metrics
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.ecu.stacked_loop import StackedLoop
from firmware_sim.evaluation import side_process

__all__ = ["gate_shuffle_hz", "SimulationChecks", "simulation_checks", "lash_checks", "reversal_scenarios", "LIMITED_METRICS",
           "LASH_CHECKS", "GapWatch", "lash_points", "lash_vehicles", "wide_factors", "FF_LAW_CHECKS",
           "ff_law_checks"]

#: (check name, metric, verification limit key, limit format): what the batch run checks.
LIMITED_METRICS = (
    ("sim_settling_time", "settling_time", "max_settling_time", "<= {:g} s"),
    ("sim_gap_openings", "gap_openings", "max_gap_openings", "<= {:d}"),
    ("sim_overshoot_pct", "overshoot_pct", "max_overshoot_pct", "<= {:g} %"),
)


@dataclass(frozen=True)
class SimulationChecks:
    """Outcome of the batch simulation.

    Attributes
    ----------
    checks : list of Check
        One per :data:`LIMITED_METRICS` entry.
    summary : dict
        ``scenario``, ``controller``, ``n_vehicles``, ``seed``,
        ``assumed_mass``, ``gear_ratio`` and ``worst`` (per event and metric:
        value and vehicle), the ``simulation`` object of verify.json.
    result : SimResult or None
        The batch run itself (one column per sampled vehicle), for figures;
        None unless asked for (``keep_result``).
    """

    checks: list
    summary: dict
    result: Optional[SimResult]


def simulation_checks(config: Config, dataset: MapDataset, scenario: Scenario, n_vehicles: int,
                      progress: Optional[Callable[[int, int], None]] = None,
                      keep_result: bool = False, parallel: Optional[bool] = None) -> SimulationChecks:
    """Simulate ``scenario`` over ``n_vehicles`` drawn from the robustness box and check the limits.

    Parameters
    ----------
    config : Config
        Verification limits, box, seed and the nominal vehicle.
    dataset : MapDataset
        The map under test (its eMPC tables run in the loop).
    scenario : Scenario
    n_vehicles : int
        At least 1.
    progress : callable, optional
        ``progress(k, n_samples)``.
    keep_result : bool
        Keep the whole batch run (``result``, for figures). Without it the
        run keeps only the metrics (:func:`simulate_metrics`, the same values).
    parallel : bool, optional
        Run :func:`lash_checks` in a forked child process beside the batch
        (default: where :func:`side_process.can_fork`; the same results either way).
    """
    ver, veh = config.verification, config.vehicle
    m0, i0 = _scenario_point(config, scenario)
    rng = np.random.default_rng(ver.seed)
    dm, dk, dc = (rng.uniform(-f, f, n_vehicles) for f in (
        ver.robust_mass_fraction, ver.robust_stiffness_fraction, ver.robust_damping_fraction))
    params = PlantParams.from_config(config, mass=m0 * (1 + dm), gear_ratio=i0, k=veh.k * (1 + dk), c=veh.c * (1 + dc))
    # What the ECU reads: the config's sensors section (ideal unless it says otherwise).
    hz = gate_shuffle_hz(config, scenario)
    # The robust check of empc_lash is independent of this batch: beside it, on a second core if there is one.
    lash_result = side_process.start(lash_checks, config, dataset, scenario, n_vehicles, hz, parallel=parallel)
    loop, plant = SpecLoop(dataset.tables("empc"), "empc"), HybridPlant(params, config.controller.ts)
    if keep_result:
        res = simulate(scenario, loop, plant, progress=progress, ecu_mass=m0, ecu_gear=i0, sensors=config.sensors)
        per_vehicle = [event_metrics(res, scenario, hz, vehicle=v) for v in range(n_vehicles)]
    else:
        res = None
        per_vehicle = simulate_metrics(scenario, loop, plant, hz, progress=progress, ecu_mass=m0, ecu_gear=i0,
                                       sensors=config.sensors)
    worst = {}
    for ev in per_vehicle[0]:
        worst[ev] = {}
        for metric in per_vehicle[0][ev]:
            vals = [pv[ev][metric] for pv in per_vehicle]
            # A settling time that never came is the worst; a missing other metric the least bad.
            key = [np.inf if x is None and metric == "settling_time" else (-np.inf if x is None else abs(x))
                   for x in vals]
            v = int(np.argmax(key))
            worst[ev][metric] = {"value": vals[v], "vehicle": {
                "mass": float(params.mass[v]), "k": float(params.k[v]), "c": float(params.c[v])}}
    checks = []
    for name, metric, limit_key, fmt in LIMITED_METRICS:
        limit = getattr(ver, limit_key)
        ev, entry = max(((e, w[metric]) for e, w in worst.items()),
                        key=lambda it: np.inf if it[1]["value"] is None else abs(it[1]["value"]))
        value = np.inf if entry["value"] is None else abs(entry["value"])
        checks.append(upper_limit_check(name, value, limit, fmt.format(limit), {"event": ev, **entry["vehicle"]}))
    lash, lash_summary = lash_result()
    summary = {"scenario": scenario.name, "controller": "empc", "n_vehicles": n_vehicles, "seed": ver.seed,
               "sensors": config.sensors.preset,
               "assumed_mass": float(m0), "gear_ratio": float(i0), "worst": worst, "lash": lash_summary}
    law = []
    if dataset.feedforward_law is not None:
        law, summary["feedforward_law"] = ff_law_checks(config, dataset, scenario, hz)
    return SimulationChecks(checks + lash + law, summary, res)


def _scenario_point(config: Config, scenario: Scenario):
    """The scenario's mass and gear ratio (kg, -), else the config's nominal ones."""
    veh = config.vehicle
    return (scenario.mass if scenario.mass is not None else veh.mass_nominal,
            scenario.gear_ratio if scenario.gear_ratio is not None else veh.gear_ratio)


def gate_shuffle_hz(config: Config, scenario: Scenario) -> float:
    """The design's shuffle frequency (Hz) at the scenario's point, clipped to the grid:
    the metrics' window of :func:`simulation_checks` and :func:`lash_checks`."""
    m0, i0 = _scenario_point(config, scenario)
    return float(design_point(config, np.clip(m0, *config.grid.mass_values()[[0, -1]]),
                              np.clip(i0, *config.grid.gear_values()[[0, -1]])).shuffle_hz)


#: Settled time before each reversal in :func:`reversal_scenarios`, s.
REVERSAL_LEAD = 0.5


def event_parts(scenario: Scenario, reversals_only: bool = False) -> list:
    """Every event of ``scenario`` (or only those that reverse the sign of
    the request) as a short scenario of its own: settled at the request
    before it, ``REVERSAL_LEAD`` s before the event, over the event's metric
    window (at most ``WINDOW_MAX``). Named ``<scenario>_<event>``, the event
    keeping its name."""
    from firmware_sim.closed_loop.metrics import WINDOW_MAX

    out = []
    prev = scenario.initial_request
    times = [e.time for e in scenario.events] + [scenario.duration]
    for ev, t_next in zip(scenario.events, times[1:]):
        if not reversals_only or (prev >= 0.0) != (ev.request >= 0.0):
            out.append(Scenario(name=f"{scenario.name}_{ev.name}", duration=REVERSAL_LEAD + min(t_next - ev.time, WINDOW_MAX),
                                initial_speed=scenario.initial_speed, initial_request=prev, mass=scenario.mass,
                                gear_ratio=scenario.gear_ratio,
                                events=[ScenarioEvent(name=ev.name, time=REVERSAL_LEAD, request=ev.request, ramp=ev.ramp)]))
        prev = ev.request
    return out


def reversal_scenarios(scenario: Scenario) -> list:
    """One short scenario per event that reverses the sign of the request
    (the events with a gap traversal), each starting settled at the request
    before it, ``REVERSAL_LEAD`` s before the event, and running over the
    event's metric window: the robust check of ``empc_lash`` simulates only
    these (the thesis scenario's 30 s become twice 3.5 s).

    Returns
    -------
    list of Scenario
        Named ``<scenario>_<event>``, the event keeping its name (:func:`event_parts`).
    """
    return event_parts(scenario, reversals_only=True)


class GapWatch:
    """An :class:`~firmware_sim.ecu.ecu_loop.EcuLoop` that records, per vehicle,
    the longest run of consecutive samples ``empc_lash`` spent in gap mode
    (``longest``, samples), around another loop whose state has ``lash_mode``."""

    def __init__(self, loop):
        self.loop = loop
        self.controller = loop.controller
        self.longest = None
        self._run = None

    def init(self, n, request, mass, gear):
        self._run = np.zeros(n, dtype=np.int64)
        self.longest = np.zeros(n, dtype=np.int64)
        return self.loop.init(n, request, mass, gear)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        out, new = self.loop.step(state, omega_m, omega_w, request, mass, gear)
        self._run = np.where(np.asarray(new.lash_mode) == 0, self._run + 1, 0)
        self.longest = np.maximum(self.longest, self._run)
        return out, new


def lash_points(config):
    """The grid points the robust check of ``empc_lash`` runs at: the grid's
    four corners and the nominal point (clipped into the grid), ``[(mass, gear)]``."""
    m, g = config.grid.mass_values(), config.grid.gear_values()
    nominal = (float(np.clip(config.vehicle.mass_nominal, m[0], m[-1])),
               float(np.clip(config.vehicle.gear_ratio, g[0], g[-1])))
    corners = [(float(a), float(b)) for a in (m[0], m[-1]) for b in (g[0], g[-1])]
    return corners + ([nominal] if nominal not in corners else [])


def wide_factors(config):
    """Backlash factors of the no-worse-than-eMPC rule, over the plausible
    band ``lash.plausible = [lo, hi]``: ``lo``, ``lo + 0.4 (1 - lo)``,
    ``1 + 0.5 (hi - 1)``, ``hi`` (0.5, 0.7, 1.5, 2 for the default)."""
    lo, hi = config.lash.plausible
    return (lo, lo + 0.4 * (1.0 - lo), 1.0 + 0.5 * (hi - 1.0), hi)


def box_corner_factors(config):
    """The 16 corners of the verification box as factors ``(mass, k, c, backlash)``
    on the nominal vehicle: ``1 -/+`` the robust mass, stiffness and damping
    fractions and ``lash.size_tolerance``, in that nesting order."""
    ver, tol = config.verification, config.lash.size_tolerance
    signs = (-1.0, 1.0)
    return [(1 + sm * ver.robust_mass_fraction, 1 + sk * ver.robust_stiffness_fraction,
             1 + sc * ver.robust_damping_fraction, 1 + sa * tol)
            for sm in signs for sk in signs for sc in signs for sa in signs]


def lash_vehicles(config, n_random: int):
    """The vehicles of the robust check of ``empc_lash``.

    Returns
    -------
    dict
        ``mass``, ``k``, ``c``, ``alpha_factor`` (plant, arrays), ``ecu_mass``,
        ``gear`` (what the ECU is told and the ratio), ``kind`` (``"corner"``,
        ``"random"``, ``"wide"``): at every point of :func:`lash_points`, the
        16 corners of the box (mass, stiffness, damping and backlash
        ``1 -/+ size_tolerance``) and the nominal vehicle with the backlash
        at every :func:`wide_factors`; at the nominal point also ``n_random``
        vehicles drawn uniformly from the box (seeded by ``verification.seed``).
    """
    ver, veh, tol = config.verification, config.vehicle, config.lash.size_tolerance
    rows = []
    points = lash_points(config)
    for mass, gear in points:
        for fm, fk, fc, fa in box_corner_factors(config):
            rows.append((mass * fm, veh.k * fk, veh.c * fc, fa, mass, gear, "corner"))
        for f in wide_factors(config):
            rows.append((mass, veh.k, veh.c, f, mass, gear, "wide"))
    rng = np.random.default_rng(ver.seed)
    mass, gear = points[-1]
    for dm, dk, dc, da in zip(*(rng.uniform(-f, f, n_random) for f in (
            ver.robust_mass_fraction, ver.robust_stiffness_fraction, ver.robust_damping_fraction, tol))):
        rows.append((mass * (1 + dm), veh.k * (1 + dk), veh.c * (1 + dc), 1 + da, mass, gear, "random"))
    cols = list(zip(*rows))
    out = {key: np.array(col, dtype=float) for key, col in zip(("mass", "k", "c", "alpha_factor", "ecu_mass", "gear"),
                                                                cols[:6])}
    out["kind"] = np.array(cols[6])
    return out


#: Checks of the robust ``empc_lash`` check (pinned names), in report order.
LASH_CHECKS = ("sim_lash_impact_ratio", "sim_lash_wide_ratio", "sim_lash_impact_torque", "sim_lash_settling_time",
               "sim_lash_gap_time")


def lash_checks(config: Config, dataset: MapDataset, scenario: Scenario, n_random: int, hz: float):
    """The robust checks of ``empc_lash`` (module docstring).

    Every event of ``scenario`` that reverses the request
    (:func:`reversal_scenarios`) runs FF + eMPC and ``empc_lash`` on the
    vehicles of :func:`lash_vehicles`, once with ideal sensors and once with
    the ``realistic`` preset (:mod:`calib.sensor_config`), the ECU told the
    grid point's mass and gear ratio. Checks:

    ``sim_lash_impact_ratio``
        Box corners and random vehicles: ``empc_lash``'s hardest gap
        closing (``impact_speed_max``) at most ``max_lash_impact_ratio``
        times FF + eMPC's on the same vehicle, event and sensors (where FF +
        eMPC closes a gap).
    ``sim_lash_wide_ratio``
        The same over the whole plausible backlash band (:func:`wide_factors`),
        at most ``max_lash_wide_ratio`` (1: never worse than FF + eMPC).
    ``sim_lash_impact_torque``
        Box corners and random vehicles: the shaft-torque spike of that
        closing, ``v sqrt(k J_eq)``, at most ``max_lash_impact_torque``.
    ``sim_lash_settling_time``
        Box corners and random vehicles: ``empc_lash`` settles within
        ``max_settling_time``.
    ``sim_lash_gap_time``
        Every vehicle: the longest gap phase is shorter than the map's bound
        ``lash_timeout ts`` (the time-out never had to end one).

    Returns
    -------
    checks : list of Check
        In :data:`LASH_CHECKS` order; none when no event reverses the request.
    summary : dict
        The vehicles' description, and per check its worst case with event,
        sensors and vehicle.
    """
    from calib.lash import impact_inertia
    from calib.sensor_config import sensors_preset

    ver = config.verification
    parts = reversal_scenarios(scenario)
    veh = lash_vehicles(config, n_random)
    n = veh["mass"].size
    described = {"controller": "empc_lash", "compared_with": "empc", "points": [list(p) for p in lash_points(config)],
                 "box_corners": 16, "random": int(n_random), "wide_factors": list(wide_factors(config)),
                 "alpha_factors": [1.0 - config.lash.size_tolerance, 1.0 + config.lash.size_tolerance],
                 "sensors": ["ideal", "realistic"], "events": [p.events[0].name for p in parts]}
    if not parts:
        return [], described
    params = PlantParams.from_config(config, mass=veh["mass"], gear_ratio=veh["gear"], k=veh["k"], c=veh["c"])
    params = replace(params, alpha=params.alpha * veh["alpha_factor"])
    stiff = np.sqrt(params.k * impact_inertia(params.J_m, params.J_w, params.i))
    box = veh["kind"] != "wide"
    settings = ("ideal", "realistic")
    worst = {(name, sensors): (-np.inf, None) for name in LASH_CHECKS for sensors in settings}

    def consider(name, value, where):
        key = (name, where["sensors"])
        if value > worst[key][0]:
            worst[key] = (value, where)

    ts = config.controller.ts
    bound = dataset.scalars.lash_timeout * ts
    # The reversals of one duration run in one batch: every (controller,
    # reversal, sensors) triple on its own copy of the vehicles, ordered so
    # that each controller's vehicles are one block (StackedLoop, one loop
    # per controller), with scenario and sensor segments. The results are
    # those of a run per triple, at a fraction of the per-sample overhead.
    specs = {sensors: sensors_preset(sensors, config.sensors.seed) for sensors in settings}
    ctls = ("empc", "empc_lash")
    groups = {}
    for part in parts:
        groups.setdefault(part.duration, []).append(part)
    for group in groups.values():
        copies = len(ctls) * len(group) * len(settings)
        tiled = params.tiled(copies)
        block = n * len(group) * len(settings)  # one controller's vehicles
        watch = GapWatch(SpecLoop(dataset.tables("empc_lash"), "empc_lash"))
        loop = StackedLoop([(SpecLoop(dataset.tables("empc"), "empc"), block), (watch, block)])
        stacked = simulate_metrics([(part, n * len(settings)) for _ in ctls for part in group], loop,
                                   HybridPlant(tiled, ts), hz, ecu_mass=np.tile(veh["ecu_mass"], copies),
                                   ecu_gear=np.tile(veh["gear"], copies),
                                   sensors=[(specs[s], n) for _ in ctls for _ in group for s in settings])

        def rows(c, g, j):
            """The vehicles of controller c, reversal g, sensor setting j, in the stacked batch."""
            first = ((c * len(group) + g) * len(settings) + j) * n
            return slice(first, first + n)

        for g, part in enumerate(group):
            ev = part.events[0].name
            for j, sensors in enumerate(settings):
                a_runs, b_runs = stacked[rows(0, g, j)], stacked[rows(1, g, j)]
                gaps = watch.longest[rows(0, g, j)]  # the watch numbers the lash block from 0
                for v in range(n):
                    where = {"event": ev, "sensors": sensors, "kind": str(veh["kind"][v]),
                             "mass": float(params.mass[v]), "gear_ratio": float(params.i[v]), "k": float(params.k[v]),
                             "c": float(params.c[v]), "alpha": float(params.alpha[v]),
                             "alpha_factor": float(veh["alpha_factor"][v])}
                    a, b = a_runs[v][ev], b_runs[v][ev]
                    lash_imp = b["impact_speed_max"] or 0.0
                    if a["impact_speed_max"]:
                        consider("sim_lash_impact_ratio" if box[v] else "sim_lash_wide_ratio",
                                 lash_imp / a["impact_speed_max"], where)
                    if box[v]:
                        consider("sim_lash_impact_torque", lash_imp * float(stiff[v]), where)
                    if box[v]:
                        consider("sim_lash_settling_time",
                                 np.inf if b["settling_time"] is None else b["settling_time"], where)
                    consider("sim_lash_gap_time", float(gaps[v]) * ts, where)
    limits = {"sim_lash_impact_ratio": (ver.max_lash_impact_ratio, f"<= {ver.max_lash_impact_ratio:g}"),
              "sim_lash_wide_ratio": (ver.max_lash_wide_ratio, f"<= {ver.max_lash_wide_ratio:g}"),
              "sim_lash_impact_torque": (ver.max_lash_impact_torque, f"<= {ver.max_lash_impact_torque:g} N m"),
              "sim_lash_settling_time": (ver.max_settling_time, f"<= {ver.max_settling_time:g} s"),
              "sim_lash_gap_time": (bound, f"< {bound:g} s (lash_timeout)")}
    checks, summary = [], dict(described)
    for name in LASH_CHECKS:
        value, where = max((worst[(name, s)] for s in settings), key=lambda vw: vw[0])
        if where is None:
            continue  # FF + eMPC closes no gap on this scenario: nothing to compare with
        limit, text = limits[name]
        check = upper_limit_check(name, value, limit, text, where)
        if name == "sim_lash_gap_time":
            check = replace(check, passed=bool(value < limit))
        checks.append(check)
        summary[name] = {"value": None if not np.isfinite(value) else float(value), "limit": float(limit), **where,
                         "by_sensors": {s: (None if worst[(name, s)][1] is None else
                                            {"value": float(worst[(name, s)][0]), **worst[(name, s)][1]})
                                        for s in settings}}
    return checks, summary


#: Checks of the optimal feedforward's law (pinned names), in report order: only in maps that hold one.
FF_LAW_CHECKS = ("sim_ff_law_jerk_ratio", "sim_ff_law_delay")
#: The controllers whose law the check runs (empc_lash runs the eMPC's law outside the gap).
FF_LAW_CONTROLLERS = ("ff", "lqr", "empc", "empc_lash")


def class_parts(config, dataset, scenario: Scenario, i: int, j: int) -> list:
    """In-contact steps of every request class of the law at grid point ``(i, j)``: of each class's
    held-out steps (:func:`calib.feedforward_law.class_steps`) the shortest and the longest ramp, each a
    short scenario like :func:`event_parts` (settled at the step's start, ``REVERSAL_LEAD`` s before
    it, over the metric window), at ``scenario``'s start speed. Named ``class<k>_<d0>_<d1>``."""
    from calib.feedforward_law import class_steps
    from firmware_sim.closed_loop.metrics import WINDOW_MAX

    law, sc = dataset.feedforward_law, dataset.scalars
    out = []
    steps = [held[:1] + held[-1:] for _, held in class_steps(config.motor.torque_max, sc.K_ff, sc.d_min,
                                                               float(law["shuffle_period"][i, j]))]
    for k, pairs in enumerate(steps):
        for d0, d1 in dict.fromkeys(pairs):
            name = f"class{k}_{d0:g}_{d1:g}"
            out.append(Scenario(name=name, duration=REVERSAL_LEAD + WINDOW_MAX, initial_speed=scenario.initial_speed,
                                initial_request=float(d0), mass=None, gear_ratio=None,
                                events=[ScenarioEvent(name=name, time=REVERSAL_LEAD, request=float(d1))]))
    return out


def ff_law_checks(config: Config, dataset: MapDataset, scenario: Scenario, hz: float):
    """The robust checks of the map's optimal-feedforward law (``feedforward_law``).

    At every point of :func:`lash_points` (the grid's corners and the nominal
    point) and every grid point holding an edited class (status 4: an engineer's
    edit, :func:`calib.feedforward_map.edited_points`), on the 16 corners of the verification box there
    (:func:`box_corner_factors`: mass, stiffness, damping, backlash), every
    event of ``scenario`` (:func:`event_parts`) and two in-contact steps of
    every request class of that point's law (:func:`class_parts`) run under
    each controller of :data:`FF_LAW_CONTROLLERS` twice: with the rate
    limiter (the spec loop) and with the map's law at that grid point
    (:class:`~firmware_sim.ecu.law_loop.LawLoop`), the ECU told the point's
    mass and gear ratio, with the config's sensors. The other grid points'
    laws are held to their held-out steps on the model and to the box's
    corners by the fit (:mod:`calib.feedforward_map`), not run here (unless edited). Checks,
    over every controller, point, corner and step:

    ``sim_ff_law_jerk_ratio``
        The law's jerk RMS over the rate limiter's on the same vehicle and
        step, at most ``verification.max_ff_law_jerk_ratio``.
    ``sim_ff_law_delay``
        The law's shaft time to demand minus the rate limiter's (s; a
        demand the rate limiter reaches and the law does not counts as
        infinite), at most ``verification.max_ff_law_delay``.

    Returns
    -------
    checks : list of Check
        In :data:`FF_LAW_CHECKS` order.
    summary : dict
        The runs' description, and per check its worst case with controller,
        step and vehicle.
    """
    from calib.feedforward_map import edited_points, map_point_laws, nearest_grid_index
    from firmware_sim.ecu.law_loop import LawLoop

    ver, veh = config.verification, config.vehicle
    points = lash_points(config)
    corners = box_corner_factors(config)
    nc = len(corners)
    index = [nearest_grid_index(dataset, m, g) for m, g in points]
    # A point whose law an engineer edited is not held by the fit: it runs here too.
    for i, j in edited_points(dataset.feedforward_law):
        if (i, j) not in index:
            index.append((i, j))
            points.append((float(dataset.mass_axis[i]), float(dataset.gear_axis[j])))
    events = event_parts(scenario)
    cases = [(p, part) for p, (i, j) in enumerate(index) for part in events + class_parts(config, dataset, scenario, i, j)]
    worst = {name: (-np.inf, None) for name in FF_LAW_CHECKS}
    ts = config.controller.ts
    groups = {}
    for case in cases:  # point by point within each group: a point's law loop is one block
        groups.setdefault(case[1].duration, []).append(case)
    for group in groups.values():
        per_point = [sum(1 for p, _ in group if p == q) for q in range(len(points))]
        # Batch order: controller; its rate-limiter block, then its law blocks (one per point); the
        # group's (point, step) cases; the box corners.
        rows, loops = [], []
        for ctl in FF_LAW_CONTROLLERS:
            tables = dataset.tables(ctl)
            loops.append((SpecLoop(tables, ctl), len(group) * nc))
            for q, (i, j) in enumerate(index):
                if per_point[q]:
                    laws, period = map_point_laws(dataset.feedforward_law, ctl, i, j)
                    loops.append((LawLoop(tables, ctl, laws, period), per_point[q] * nc))
            for kind in ("rate_limiter", "law"):
                for p, part in group:
                    mass, gear = points[p]
                    for fm, fk, fc, fa in corners:
                        rows.append((ctl, kind, p, part, mass * fm, veh.k * fk, veh.c * fc, fa, mass, gear))
        cols = list(zip(*rows))
        params = PlantParams.from_config(config, mass=np.array(cols[4]), gear_ratio=np.array(cols[9]),
                                         k=np.array(cols[5]), c=np.array(cols[6]))
        params = replace(params, alpha=params.alpha * np.array(cols[7]))
        segments = [(part, nc) for _ in FF_LAW_CONTROLLERS for _ in (0, 1) for _, part in group]
        runs = simulate_metrics(segments, StackedLoop(loops), HybridPlant(params, ts), hz,
                                ecu_mass=np.array(cols[8]), ecu_gear=np.array(cols[9]), sensors=config.sensors)
        half = len(group) * nc  # one controller's rate-limiter (or law) vehicles
        for c, ctl in enumerate(FF_LAW_CONTROLLERS):
            for r in range(half):
                a_row, b_row = 2 * c * half + r, (2 * c + 1) * half + r
                _, _, p, part, mass, k, cc, fa, _, gear = rows[a_row]
                ev = part.events[0].name
                a, b = runs[a_row][ev], runs[b_row][ev]
                where = {"controller": ctl, "event": ev, "point": list(points[p]), "mass": float(mass),
                         "gear_ratio": float(gear), "k": float(k), "c": float(cc), "alpha_factor": float(fa)}
                if a["jerk_rms"]:
                    ratio = b["jerk_rms"] / a["jerk_rms"]
                    if ratio > worst["sim_ff_law_jerk_ratio"][0]:
                        worst["sim_ff_law_jerk_ratio"] = (ratio, where)
                ta, tb = a["shaft_time_to_demand"], b["shaft_time_to_demand"]
                if ta is not None:
                    delay = np.inf if tb is None else tb - ta
                    if delay > worst["sim_ff_law_delay"][0]:
                        worst["sim_ff_law_delay"] = (delay, where)
    limits = {"sim_ff_law_jerk_ratio": (ver.max_ff_law_jerk_ratio, f"<= {ver.max_ff_law_jerk_ratio:g}"),
              "sim_ff_law_delay": (ver.max_ff_law_delay, f"<= {ver.max_ff_law_delay:g} s")}
    summary = {"controllers": list(FF_LAW_CONTROLLERS), "compared_with": "rate_limiter",
               "points": [list(p) for p in points], "box_corners": nc, "sensors": config.sensors.preset,
               "events": [part.events[0].name for part in events], "class_steps": 2}
    checks = []
    for name in FF_LAW_CHECKS:
        value, where = worst[name]
        if where is None:
            continue
        limit, text = limits[name]
        checks.append(upper_limit_check(name, value, limit, text, where))
        summary[name] = {"value": None if not np.isfinite(value) else float(value), "limit": float(limit), **where}
    return checks, summary
