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
from firmware_sim.metrics import event_metrics
from firmware_sim.plant import HybridPlant, PlantParams
from firmware_sim.scenario import Scenario, ScenarioEvent
from firmware_sim.simulate import SimResult, simulate, simulate_metrics
from firmware_sim.spec_loop import SpecLoop

__all__ = ["SimulationChecks", "simulation_checks", "lash_checks", "reversal_scenarios", "LIMITED_METRICS"]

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
    result : SimResult
        The batch run itself (one column per sampled vehicle), for figures.
    """

    checks: list
    summary: dict
    result: SimResult


def simulation_checks(config: Config, dataset: MapDataset, scenario: Scenario, n_vehicles: int,
                      progress: Optional[Callable[[int, int], None]] = None) -> SimulationChecks:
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
    """
    ver, veh = config.verification, config.vehicle
    m0 = scenario.mass if scenario.mass is not None else veh.mass_nominal
    i0 = scenario.gear_ratio if scenario.gear_ratio is not None else veh.gear_ratio
    rng = np.random.default_rng(ver.seed)
    dm, dk, dc = (rng.uniform(-f, f, n_vehicles) for f in (
        ver.robust_mass_fraction, ver.robust_stiffness_fraction, ver.robust_damping_fraction))
    params = PlantParams.from_config(config, mass=m0 * (1 + dm), gear_ratio=i0, k=veh.k * (1 + dk), c=veh.c * (1 + dc))
    res = simulate(scenario, SpecLoop(dataset.tables("empc"), "empc"), HybridPlant(params, config.controller.ts),
                   progress=progress, ecu_mass=m0, ecu_gear=i0)
    hz = float(design_point(config, np.clip(m0, *config.grid.mass_values()[[0, -1]]),
                            np.clip(i0, *config.grid.gear_values()[[0, -1]])).shuffle_hz)
    per_vehicle = [event_metrics(res, scenario, hz, vehicle=v) for v in range(n_vehicles)]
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
    lash, lash_summary = lash_checks(config, dataset, scenario, params, m0, i0, hz)
    summary = {"scenario": scenario.name, "controller": "empc", "n_vehicles": n_vehicles, "seed": ver.seed,
               "assumed_mass": float(m0), "gear_ratio": float(i0), "worst": worst, "lash": lash_summary}
    return SimulationChecks(checks + lash, summary, res)


#: Settled time before each reversal in :func:`reversal_scenarios`, s.
REVERSAL_LEAD = 0.5


def reversal_scenarios(scenario: Scenario) -> list:
    """One short scenario per event that reverses the sign of the request
    (the events with a gap traversal), each starting settled at the request
    before it, ``REVERSAL_LEAD`` s before the event, and running over the
    event's metric window: the robust check of ``empc_lash`` simulates only
    these (the thesis scenario's 30 s become twice 3.5 s).

    Returns
    -------
    list of Scenario
        Named ``<scenario>_<event>``, the event keeping its name.
    """
    from firmware_sim.metrics import WINDOW_MAX

    out = []
    prev = scenario.initial_request
    times = [e.time for e in scenario.events] + [scenario.duration]
    for ev, t_next in zip(scenario.events, times[1:]):
        if (prev >= 0.0) != (ev.request >= 0.0):
            out.append(Scenario(name=f"{scenario.name}_{ev.name}", duration=REVERSAL_LEAD + min(t_next - ev.time, WINDOW_MAX),
                                initial_speed=scenario.initial_speed, initial_request=prev, mass=scenario.mass,
                                gear_ratio=scenario.gear_ratio,
                                events=[ScenarioEvent(name=ev.name, time=REVERSAL_LEAD, request=ev.request, ramp=ev.ramp)]))
        prev = ev.request
    return out


def lash_checks(config: Config, dataset: MapDataset, scenario: Scenario, params: PlantParams, m0: float, i0: float,
                hz: float):
    """The robust checks of ``empc_lash`` (module docstring) on the box vehicles ``params``.

    Returns
    -------
    checks : list of Check
        ``sim_lash_impact_ratio`` and ``sim_lash_settling_time``; none when
        no event of the scenario reverses the request.
    summary : dict
        ``alpha_factors`` and the worst ratio and settling time with event and vehicle.
    """
    ver, tol = config.verification, config.lash.size_tolerance
    n = params.n
    factors = np.where(np.arange(n) % 2 == 0, 1.0 - tol, 1.0 + tol)
    lashed = replace(params, alpha=params.alpha * factors)
    parts = reversal_scenarios(scenario)
    if not parts:
        # No event reverses the request: no traversal to check.
        return [], {"controller": "empc_lash", "alpha_factors": [1.0 - tol, 1.0 + tol], "events": []}
    runs = {"empc": [dict() for _ in range(n)], "empc_lash": [dict() for _ in range(n)]}
    for part in parts:
        for ctl in runs:
            got = simulate_metrics(part, SpecLoop(dataset.tables(ctl), ctl), HybridPlant(lashed, config.controller.ts),
                                   hz, ecu_mass=m0, ecu_gear=i0)
            for v in range(n):
                runs[ctl][v].update(got[v])
    ratio, settle = (-np.inf, None, None), (-np.inf, None, None)
    for v in range(n):
        for ev, m in runs["empc_lash"][v].items():
            ref = runs["empc"][v][ev]["impact_speed"]
            if ref:
                r = (m["impact_speed"] or 0.0) / ref
                ratio = max(ratio, (r, ev, v), key=lambda it: it[0])
            st = np.inf if m["settling_time"] is None else m["settling_time"]
            settle = max(settle, (st, ev, v), key=lambda it: it[0])

    def where(v, ev):
        return {"event": ev, "mass": float(params.mass[v]), "k": float(params.k[v]), "c": float(params.c[v]),
                "alpha": float(lashed.alpha[v])}

    checks = []
    if ratio[1] is not None:
        checks.append(upper_limit_check("sim_lash_impact_ratio", ratio[0], ver.max_lash_impact_ratio,
                                        f"<= {ver.max_lash_impact_ratio:g}", where(ratio[2], ratio[1])))
    checks.append(upper_limit_check("sim_lash_settling_time", settle[0], ver.max_settling_time,
                                    f"<= {ver.max_settling_time:g} s", where(settle[2], settle[1])))
    summary = {"controller": "empc_lash", "alpha_factors": [1.0 - tol, 1.0 + tol], "events": [p.events[0].name for p in parts],
               "worst_impact_ratio": None if ratio[1] is None else {"value": float(ratio[0]), **where(ratio[2], ratio[1])},
               "worst_settling_time": {"value": None if not np.isfinite(settle[0]) else float(settle[0]),
                                       **where(settle[2], settle[1])}}
    return checks, summary
