"""Where the responsiveness goal of ``empc_lash`` collides with its impact goals: variants of the approach.

The goal table (``bench/lash_goals.py``) misses only ``shaft_time_to_demand <=
eMPC + 0.05 s``, on tip-outs, creep and regen/drive. The time goes in the
approach (slow from a margin before the expected stop) and after the soft
contact (docs/empc_lash.md, "Goals"). This bench runs the goal table and the
release gate's robust lash checks (``sim_lash_impact_ratio`` over the box
corners, ``sim_lash_wide_ratio`` over the plausible backlash band, ideal and
realistic sensors) for variants that shorten the approach, on the built-in
van:

* ``as built``: the spec loop as it is;
* ``slack 1/1``: the braking curve ends one floor margin before the band
  instead of three, the early zone starts one floor margin sooner instead of
  two (``LASH_BAND_SLACK``, ``LASH_EARLY_SLACK``);
* ``band at early speed``: the whole approach band is crossed at the early
  zone's speed (``lash.early_ratio`` x the approach speed) and the approach
  speed itself starts only three floor margins before the expected stop;
* ``impact_torque 125|135|145``: every approach speed 1.19, 1.29 or 1.38 x
  faster (the config's ``lash.impact_torque`` instead of 105 N m);
* ``push past the stop``: once the position estimate has passed the
  expected far stop, the law aims at the early zone's speed with up to the
  request (a contact there builds the twist with the whole request at
  once; a later stop closes at most at the early speed);
* ``gap learnt``: the loop starts with the learnt margin at its floor (as
  if many traversals had already measured the map's own gap): the goal
  table only, since the robust checks' vehicles have other gaps, which a
  margin learnt on this one would not fit.

Then, as built, sixteen creep reversals in a row (8 x 30 / -10 N m at
0.1 m/s, as ``lash_creep``): the worst closing over eMPC's once the
learning has shrunk the margin, per sensor setting.

The variants swap module constants or the traversal law of the Python spec
loop in this process only (the C loop is not involved).

    python bench/lash_band_speed.py
"""

from __future__ import annotations

import sys

import numpy as np


def _band_at_early_speed(self, P, state, d, y):
    """The traversal law with the approach band crossed at the early zone's speed (variant)."""
    import firmware_sim.ecu.spec_loop as S

    sc = self.tables.scalars
    sigma = np.where(d >= 0, 1.0, -1.0)
    gain = P[:, S._LASH_GAIN]
    mh = state.lash_mhat
    mf = S.LASH_MARGIN_FLOOR * sc.lash_margin
    dist = state.lash_ahat - sigma * state.lash_q
    v = sigma * y
    mag = np.abs(d)
    vb = np.minimum(P[:, S._LASH_RATE] * np.sqrt(np.maximum(mag, sc.lash_floor)), P[:, S._LASH_SPEED])
    h = (S.LASH_BRAKE_SHARE * sc.lash_torque) / gain
    inner = S.LASH_BAND_SLACK * mf
    rad = vb * vb + h * (2.0 * (dist - inner) / sc.ts - v) + 0.25 * h * h
    c = np.where(rad > 0, np.sqrt(np.maximum(rad, 0.0)) - 0.5 * h, vb)
    ve = sc.lash_early * vb
    de = np.minimum(2.0 * (state.lash_ahat - sc.lash_alpha_min), sc.lash_zone * mh) + S.LASH_EARLY_SLACK * mf
    rade = ve * ve + h * (2.0 * (dist - de) / sc.ts - v) + 0.25 * h * h
    ce = np.where((dist > de) & (rade > 0), np.sqrt(np.maximum(rade, 0.0)) - 0.5 * h, ve)
    c = np.minimum(c, ce)  # at most the early speed from the early zone on, towards either stop
    vn = np.where((dist > inner) & (c > vb), c, vb)
    push = np.where(dist > mh, sc.lash_torque, np.clip(np.abs(d), sc.lash_detect, sc.lash_torque))
    t = gain * (vn - v)
    t = np.where(~np.isfinite(t), 0.0, np.clip(t, -sc.lash_torque, push))
    return np.clip(sigma * t, sc.torque_min, sc.torque_max)


def _push_past_the_stop(law):
    """The traversal law ``law`` with the request pushed once the estimate passed the far stop (variant)."""
    import firmware_sim.ecu.spec_loop as S

    def variant(self, P, state, d, y):
        sc = self.tables.scalars
        sigma = np.where(d >= 0, 1.0, -1.0)
        dist = state.lash_ahat - sigma * state.lash_q
        vb = np.minimum(P[:, S._LASH_RATE] * np.sqrt(np.maximum(np.abs(d), sc.lash_floor)), P[:, S._LASH_SPEED])
        far = np.where(sigma > 0, state.lash_from < 0, state.lash_from > 0)
        t = P[:, S._LASH_GAIN] * (sc.lash_early * vb - sigma * y)
        t = np.where(~np.isfinite(t), 0.0, np.clip(t, -sc.lash_torque, np.clip(np.abs(d), sc.lash_detect,
                                                                                    sc.lash_torque)))
        return np.where(far & (dist <= 0), np.clip(sigma * t, sc.torque_min, sc.torque_max), law(self, P, state, d, y))

    return variant


def _measure(config, robust=True):
    from calib.sweep import map_dataset, sweep
    from firmware_sim.evaluation.lash_goals import measure_goals
    from firmware_sim.evaluation.sim_checks import gate_shuffle_hz, lash_checks
    from firmware_sim.vehicle.scenario import load_scenario

    dataset = map_dataset(sweep(config))
    rows, _ = measure_goals(dataset)
    ratios = {"sim_lash_impact_ratio": None, "sim_lash_wide_ratio": None}
    if robust:
        scenario = load_scenario("thesis")
        checks, _ = lash_checks(config, dataset, scenario, config.verification.sample_vehicles,
                                gate_shuffle_hz(config, scenario))
        ratios = {c.name: c.value for c in checks if c.name in ratios}
    late = [r.lash - r.limit for r in rows if r.metric == "shaft_time_to_demand" and not r.passed]
    other = [r for r in rows if not r.passed and r.metric != "shaft_time_to_demand"]
    impact = max(r.lash / r.empc for r in rows if r.metric == "impact_speed_max")
    return {"met": sum(r.passed for r in rows), "rows": len(rows), "late": late, "other": other,
            "impact": impact, **ratios}


def _ratio(x):
    return "-" if x is None else f"{x:.3f}"


def main(argv=None) -> int:
    import firmware_sim.ecu.spec_loop as S
    import yaml

    from calib.config import default_config_text, load_config, parse_config

    base = load_config(None)

    def faster(torque):
        data = yaml.safe_load(default_config_text())
        data["lash"]["impact_torque"] = torque
        return parse_config(data)

    law, band, early = S.SpecLoop._lash_law, S.LASH_BAND_SLACK, S.LASH_EARLY_SLACK
    variants = [("as built", base, None), ("slack 1/1", base, "slack"), ("band at early speed", base, "band"),
                ("push past the stop", base, "push")]
    variants += [(f"impact_torque {t:g}", faster(t), None) for t in (125.0, 135.0, 145.0)]
    variants += [("gap learnt", base, "learnt")]
    init = S.SpecLoop.init

    def learnt(self, n, request, mass, gear):
        state = init(self, n, request, mass, gear)
        state.lash_mhat = np.full(n, S.LASH_MARGIN_FLOOR * self.tables.scalars.lash_margin)
        return state

    print("| variant | goals met | time misses | latest miss [s] | other misses | worst impact ratio over eMPC, "
          "either sensors (goals 0.35 ideal, 0.5 realistic) | sim_lash_impact_ratio (<= 0.6) | sim_lash_wide_ratio (<= 1) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, config, patch in variants:
        try:
            if patch == "slack":
                S.LASH_BAND_SLACK, S.LASH_EARLY_SLACK = 1.0, 1.0
            elif patch == "band":
                S.SpecLoop._lash_law = _band_at_early_speed
            elif patch == "push":
                S.SpecLoop._lash_law = _push_past_the_stop(law)
            elif patch == "learnt":
                S.SpecLoop.init = learnt
            m = _measure(config, robust=patch != "learnt")
        finally:
            S.SpecLoop._lash_law, S.LASH_BAND_SLACK, S.LASH_EARLY_SLACK = law, band, early
            S.SpecLoop.init = init
        counts = {}
        for r in m["other"]:
            key = f"{r.metric} ({r.sensors})"
            counts[key] = counts.get(key, 0) + 1
        other = ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "-"
        print(f"| {name} | {m['met']} of {m['rows']} | {len(m['late'])} | "
              f"{max(m['late']) if m['late'] else 0.0:+.4f} | {other} | {m['impact']:.3f} | "
              f"{_ratio(m['sim_lash_impact_ratio'])} | {_ratio(m['sim_lash_wide_ratio'])} |", flush=True)
    _creep_learning(base)
    return 0


def _creep_learning(config):
    """The worst impact ratio over 16 creep reversals, ideal and realistic sensors (as built)."""
    from calib.sensor_config import sensors_preset
    from calib.sweep import map_dataset, sweep
    from firmware_sim.closed_loop.runs import run_controllers
    from firmware_sim.vehicle.scenario import Scenario, ScenarioEvent

    events = []
    for k in range(8):
        events += [ScenarioEvent(name=f"out{k}", time=1.0 + 3.0 * k, request=-10.0),
                   ScenarioEvent(name=f"in{k}", time=2.5 + 3.0 * k, request=30.0)]
    scenario = Scenario(name="creep_learning", duration=25.0, initial_speed=0.1, initial_request=30.0, events=events)
    dataset = map_dataset(sweep(config))
    for setting in ("ideal", "realistic"):
        _, m = run_controllers(dataset, scenario, ("empc", "empc_lash"), sensors=sensors_preset(setting))
        ratios = [m["empc_lash"][e.name]["impact_speed_max"] / m["empc"][e.name]["impact_speed_max"] for e in events
                  if m["empc"][e.name]["impact_speed_max"] and m["empc_lash"][e.name]["impact_speed_max"]]
        print(f"16 creep reversals, {setting} sensors: worst closing {max(ratios):.3f} x eMPC's "
              f"(last four: {', '.join(f'{r:.2f}' for r in ratios[-4:])})", flush=True)


if __name__ == "__main__":
    sys.exit(main())
