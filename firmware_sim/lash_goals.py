"""The goals of ``empc_lash`` against FF + eMPC in the same run (README goal table).

Every goal compares the two controllers on the same scenario event:

``impact_speed``
    ``empc_lash <= IMPACT_RATIO x empc`` (when eMPC's gap closes in the window);
``time_to_demand``
    ``empc_lash <= empc + DEMAND_SLACK`` (s);
``gap_openings``
    ``empc_lash <= empc`` (a traversal closes once, no rebound);
``jerk_rms``, ``peak_shaft_torque``
    no worse than eMPC's (``|peak|`` for the shaft torque).

The scenarios are the thesis manoeuvre and a tip-out plus a tip-in at the
four corners of the built-in vehicle's grid (:data:`GOAL_SCENARIOS`).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["GOAL_SCENARIOS", "IMPACT_RATIO", "DEMAND_SLACK", "Goal", "goal_rows", "goal_table"]

GOAL_SCENARIOS = ("thesis", "lash_light_low", "lash_light_high", "lash_heavy_low", "lash_heavy_high")
IMPACT_RATIO = 0.4
DEMAND_SLACK = 0.05  # s


@dataclass(frozen=True)
class Goal:
    """One goal on one event.

    Attributes
    ----------
    scenario, event, metric : str
    empc, lash : float
        The metric of FF + eMPC and of ``empc_lash``, in the metric's unit.
    limit : float
        What ``lash`` may be at most (for the peak: its magnitude).
    passed : bool
    """

    scenario: str
    event: str
    metric: str
    empc: float
    lash: float
    limit: float
    passed: bool


def _goals(empc: dict, lash: dict):
    """``(metric, empc value, lash value, limit)`` for one event's metrics."""
    if empc["impact_speed"] is not None:
        yield "impact_speed", empc["impact_speed"], lash["impact_speed"], IMPACT_RATIO * empc["impact_speed"]
    if empc["time_to_demand"] is not None:
        yield "time_to_demand", empc["time_to_demand"], lash["time_to_demand"], empc["time_to_demand"] + DEMAND_SLACK
    yield "gap_openings", empc["gap_openings"], lash["gap_openings"], empc["gap_openings"]
    yield "jerk_rms", empc["jerk_rms"], lash["jerk_rms"], empc["jerk_rms"]
    yield "peak_shaft_torque", empc["peak_shaft_torque"], lash["peak_shaft_torque"], abs(empc["peak_shaft_torque"])


def goal_rows(scenario: str, metrics: dict, events=None) -> list:
    """The goals of every event with a gap traversal (or of ``events``).

    Parameters
    ----------
    scenario : str
    metrics : dict
        ``{controller: {event: {metric: value}}}`` with ``empc`` and
        ``empc_lash`` (``calib simulate``'s ``metrics.json``).
    events : sequence of str, optional
        Default: the events where eMPC's gap opens.

    Returns
    -------
    list of Goal
    """
    empc, lash = metrics["empc"], metrics["empc_lash"]
    names = events if events is not None else [e for e, m in empc.items() if m["gap_openings"] > 0]
    rows = []
    for ev in names:
        for metric, a, b, limit in _goals(empc[ev], lash[ev]):
            value = None if b is None else (abs(b) if metric == "peak_shaft_torque" else b)
            rows.append(Goal(scenario, ev, metric, a, b, limit, value is not None and value <= limit))
    return rows


def goal_table(rows: list) -> str:
    """Markdown table of goal rows (the README's goal table)."""
    unit = {"impact_speed": "rad/s", "time_to_demand": "s", "gap_openings": "-", "jerk_rms": "m/s^3",
            "peak_shaft_torque": "N m"}
    bound = {"impact_speed": f"<= {IMPACT_RATIO:g} x empc", "time_to_demand": f"<= empc + {DEMAND_SLACK:g} s",
             "gap_openings": "<= empc", "jerk_rms": "<= empc", "peak_shaft_torque": "abs <= abs(empc)"}
    lines = ["| scenario | event | metric | empc | empc_lash | goal | limit | met |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        fmt = (lambda v: "-" if v is None else (str(v) if isinstance(v, int) else f"{v:.5g}"))
        lines.append(f"| {r.scenario} | {r.event} | {r.metric} [{unit[r.metric]}] | {fmt(r.empc)} | {fmt(r.lash)} | "
                     f"{bound[r.metric]} | {fmt(r.limit)} | {'yes' if r.passed else 'NO'} |")
    return "\n".join(lines)
