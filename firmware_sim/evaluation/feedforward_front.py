"""The optimal feedforward against the rate limiter's whole trade-off curve (issue 27, items 1 and 4).

For one event (a scenario event started settled ``LEAD`` s before it, as
the robust checks run them) and one controller (``ff``: the feedforward
alone, ``empc``: FF + eMPC):

* the rate limiter's front: the event simulated with ``K_ff`` scaled by
  each of :data:`K_FF_FACTORS` (every other table of the map unchanged);
* the optimal point: :func:`calib.feedforward_ocp.solve_step` held to the
  shaft time to demand the config's own ``K_ff`` reaches, started from the
  plant state and the request at the event, and the profile it returns
  played by :class:`ProfileLoop` in place of the rate limiter on the
  exact hybrid plant (the smoothed model is only the solver's).

Every figure is from the exact plant through ``event_metrics`` (jerk RMS,
shaft time to demand, peak shaft torque, gap openings, hardest impact)
and ``jerk_peak``, the largest |jerk| of the same filtered signal.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from calib.feedforward_law import CLASS_BOUNDS, START_SPEED, ContactModel, class_steps, fit_law, shuffle_period
from calib.feedforward_map import (STATUS, box_corner_models, feedback_of, grid_ecu_law, map_point_laws,
                                   nearest_grid_index, point_law_set)
from calib.feedforward_ocp import SUBSTEPS, Drivetrain, EcuLaw, Profile, solve_step
from calib.map_record import FIELD
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.closed_loop.simulate import simulate
from firmware_sim.ecu.law_loop import LAW_CONTROLLERS, LawLoop
from firmware_sim.ecu.spec_loop import SpecLoop
from firmware_sim.vehicle.plant import HybridPlant, PlantParams
from firmware_sim.evaluation.sim_checks import REVERSAL_LEAD as LEAD, box_corner_factors, event_parts  # noqa: F401
from firmware_sim.vehicle.scenario import Scenario

#: ``K_ff`` factors of the rate limiter's front (1 is the config's own).
K_FF_FACTORS = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0)
#: Horizon of each optimal profile after the step, s.
HORIZON = 1.5
#: Metrics each point carries.
POINT_METRICS = ("jerk_rms", "jerk_peak", "shaft_time_to_demand", "peak_shaft_torque", "gap_openings",
                 "impact_speed_max")


@dataclass
class FrontPoint:
    """One point of the trade-off: ``label`` ("rate_limiter" or "optimal"), the
    ``K_ff`` factor (rate limiter only) and the :data:`POINT_METRICS`."""

    label: str
    factor: Optional[float]
    metrics: dict
    profile: Optional[Profile] = field(default=None, repr=False)


class ProfileLoop(SpecLoop):
    """The spec loop with the rate limiter replaced, from sample ``start`` on,
    by a stored feedforward profile (N m per sample; the request after it)."""

    def __init__(self, tables, controller, start: int, profile):
        super().__init__(tables, controller)
        self._k, self._start, self._profile = 0, int(start), np.asarray(profile, dtype=float)

    def init(self, n, request, mass, gear):
        self._k = 0
        return super().init(n, request, mass, gear)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        # Counted per sample, not per call: empc_lash's hand-over calls the feedforward again.
        out = super().step(state, omega_m, omega_w, request, mass, gear)
        self._k += 1
        return out

    def _feedforward(self, state, d):
        j = self._k - self._start
        if j < 0:
            return super()._feedforward(state, d)
        return np.full_like(d, self._profile[j]) if j < self._profile.size else d


def _point(result, part, hz, vehicle=0) -> dict:
    name = part.events[0].name
    m = event_metrics(result, part, hz, vehicle)[name]
    return {key: m[key] for key in POINT_METRICS}


def scaled_rate_limiter(tables, factor: float):
    """``tables`` with ``K_ff`` times ``factor``."""
    return replace(tables, scalars=replace(tables.scalars, K_ff=tables.scalars.K_ff * factor))


def part_point(part: Scenario, config):
    """``(mass, gear)`` of a part: its own, else the config's nominal vehicle."""
    return (part.mass if part.mass is not None else config.vehicle.mass_nominal,
            part.gear_ratio if part.gear_ratio is not None else config.vehicle.gear_ratio)


def ecu_law(tables, mass: float, gear: float) -> EcuLaw:
    """The map's linear feedback (observer, gain, filter: the eMPC's or the LQR's) at ``(mass, gear)``, as the loop interpolates it."""
    P = SpecLoop(tables, "empc")._interpolate(np.array([mass]), np.array([gear]), np.zeros(1, dtype=np.int64))[0][0]

    def f(name):
        spec = FIELD[name]
        return np.asarray(P[spec.offset:spec.offset + int(np.prod(spec.shape or (1,)))], dtype=float)

    return EcuLaw(A=f("A").reshape(2, 2), B=f("B"), L=f("L"), F0=f("F0"), K=f("K"), gamma=float(f("gamma")[0]))


def plant_for(config, mass, gear, k_scale=1.0, c_scale=1.0, alpha_scale=1.0, mass_scale=1.0) -> PlantParams:
    p = PlantParams.from_config(config, mass=mass * mass_scale, gear_ratio=gear, k=config.vehicle.k * k_scale,
                                c=config.vehicle.c * c_scale)
    return replace(p, alpha=p.alpha * alpha_scale)


def rate_limiter_front(config, dataset, part: Scenario, controller: str, hz: float, factors=K_FF_FACTORS):
    """The rate limiter's points, one per ``K_ff`` factor (nominal plant)."""
    mass, gear = part_point(part, config)
    plant = HybridPlant(plant_for(config, mass, gear), config.controller.ts)
    out = []
    for f in factors:
        loop = SpecLoop(scaled_rate_limiter(dataset.tables("empc"), f), controller)
        out.append(FrontPoint("rate_limiter", float(f), _point(simulate(part, loop, plant), part, hz)))
    return out


def optimal_point(config, dataset, part: Scenario, controller: str, hz: float, t_d: float,
                  plants: Optional[list] = None, horizon: float = HORIZON, plant_times: Optional[list] = None,
                  guess=None, max_iter: int = 800) -> FrontPoint:
    """The optimal profile held to shaft time to demand ``t_d`` (s), played on the exact nominal plant
    (the model is held to one sub-step less).

    ``plants``: optional extra :class:`Drivetrain` the profile must also serve
    (a robust profile over them); the nominal one is always the first.
    ``horizon``: s after the step (the profile rests at the request after it).
    ``plant_times``: the shaft time to demand each extra plant is held to (s;
    default ``t_d``). ``guess``: the initial profile (default the rate limiter's).
    """
    ts = config.controller.ts
    mass, gear = part_point(part, config)
    tables = dataset.tables("empc")
    plant = HybridPlant(plant_for(config, mass, gear), ts)
    # The state at the event: the rate limiter's run is the settled lead (identical before the event).
    ref = simulate(part, SpecLoop(tables, controller), plant)
    k0 = int(round(part.events[0].time / ts))
    sub = plant.substeps
    x0 = np.array([ref.signals[key][k0 * sub, 0] for key in ("theta_d", "omega_m", "omega_w")])
    guess = ref.signals["d_ff"][k0 * sub::sub, 0] if guess is None else np.asarray(guess, dtype=float)
    d0, d1 = part.initial_request, part.events[0].request
    nominal = Drivetrain.from_config(config, mass, gear)
    group = [nominal] + list(plants or [])
    law = None if controller == "ff" else ecu_law(tables, mass, gear)
    # One sub-step of margin: the model's smoothed stops let the shaft torque in a little earlier.
    times = [t_d] + list(plant_times if plant_times is not None else [t_d] * (len(group) - 1))
    if any(t is None or not np.isfinite(t) for t in times):
        raise ValueError("every plant needs a finite shaft time to demand (a run that never reaches the demand has none)")
    t_model = [max(t - ts / SUBSTEPS, ts / SUBSTEPS) for t in times]
    prof = solve_step(group, ts, d0, d1, t_model, horizon, float(x0[2]), (config.motor.torque_min, config.motor.torque_max),
                      ecu=law, guess=guess, x0=[x0] + [None] * (len(group) - 1), max_iter=max_iter)
    run = simulate(part, ProfileLoop(tables, controller, k0, prof.d_ff), plant)
    return FrontPoint("optimal", None, _point(run, part, hz), prof)


def box_corners(config, mass: float, gear: float):
    """The 16 corners of the verification box at ``(mass, gear)``: ``(label, PlantParams)``."""
    out = []
    for fm, fk, fc, fa in box_corner_factors(config):
        scales = dict(mass_scale=fm, k_scale=fk, c_scale=fc, alpha_scale=fa)
        out.append((scales, plant_for(config, mass, gear, **scales)))
    return out


def on_box(config, dataset, part: Scenario, controller: str, hz: float, profile: Optional[np.ndarray]):
    """The metrics on the 16 box corners: the rate limiter (``profile`` None) or a stored profile."""
    ts = config.controller.ts
    mass, gear = part_point(part, config)
    corners = box_corners(config, mass, gear)
    params = PlantParams(**{f: np.concatenate([getattr(p, f) for _, p in corners]) for f in PlantParams.__dataclass_fields__})
    plant = HybridPlant(params, ts)
    tables = dataset.tables("empc")
    k0 = int(round(part.events[0].time / ts))
    loop = SpecLoop(tables, controller) if profile is None else ProfileLoop(tables, controller, k0, profile)
    run = simulate(part, loop, plant, ecu_mass=np.full(len(corners), mass), ecu_gear=np.full(len(corners), gear))
    return [(scales, _point(run, part, hz, v)) for v, (scales, _) in enumerate(corners)]


def nearest_grid_point(dataset, mass: float, gear: float):
    """The map's grid point nearest to ``(mass, gear)`` (kg, -), as
    :func:`calib.feedforward_map.nearest_grid_index` finds it."""
    i, j = nearest_grid_index(dataset, mass, gear)
    return float(dataset.mass_axis[i]), float(dataset.gear_axis[j])


def law_loops(config, dataset, scenario: Scenario, controllers) -> dict:
    """``{"<controller>_optimal": LawLoop}`` for each of ``controllers`` the law replaces
    (:data:`~firmware_sim.ecu.law_loop.LAW_CONTROLLERS`), by :func:`fitted_law_loop` at the scenario's
    point (:func:`part_point`): the runs ``calib simulate --feedforward optimal|both`` and ``calib
    report`` add.

    Raises
    ------
    ValueError
        No feasible law at that point (a config without the law's map).
    """
    from firmware_sim.closed_loop.runs import OPTIMAL_SUFFIX

    mass, gear = part_point(scenario, config)
    return {f"{c}{OPTIMAL_SUFFIX}": fitted_law_loop(config, dataset, c, mass, gear)
            for c in controllers if c in LAW_CONTROLLERS}


def fitted_law_loop(config, dataset, controller: str, mass: float, gear: float) -> LawLoop:
    """:class:`~firmware_sim.ecu.law_loop.LawLoop` of ``controller`` with the compact law: the map's own
    (``feedforward_law``, written by ``calib sweep`` with ``feedforward.kind: optimal``), read as the
    ECU reads it (at the grid point nearest the validated mass and gear whenever the request changes;
    ``loop.summary`` describes the point nearest to ``(mass, gear)``), else fitted at the grid point
    nearest to ``(mass, gear)`` for the run exactly as the sweep fits it
    (:func:`calib.feedforward_map.point_law_set`: the map's record there as the feedback, the LQR's
    for ``lqr``, the eMPC's for ``empc`` and ``empc_lash``, none for ``ff``; a class whose law is worse
    than the rate limiter on a held-out step keeps the rate limiter). ``loop.summary`` is what
    ``feedforward.json`` holds of it (:func:`law_summary`).

    Raises
    ------
    ValueError
        ``controller`` has no feedforward the law replaces.
    """
    if controller not in LAW_CONTROLLERS:
        raise ValueError(f"controller {controller!r}: the optimal feedforward runs under "
                         f"{', '.join(LAW_CONTROLLERS)}")
    i, j = nearest_grid_index(dataset, mass, gear)
    mg, gg = float(dataset.mass_axis[i]), float(dataset.gear_axis[j])
    fb = feedback_of(controller)
    if dataset.feedforward_law is not None:
        laws, period = map_point_laws(dataset.feedforward_law, controller, i, j)
        arr = dataset.feedforward_law[fb]
        status = [int(st) for st in arr["status"][i, j]]
        # Status 2 and 3: no law was fitted or none was tried on a held-out step (the map holds 1 there);
        # 4: edited in a calibration tool, the map's figures are of a fit that no longer runs.
        figures = [{"status": st, "held_out_jerk_ratio": None if st in (2, 3, 4) else
                    {"median": float(arr["held_out_jerk_ratio_median"][i, j, k]),
                     "max": float(arr["held_out_jerk_ratio_max"][i, j, k])}}
                   for k, st in enumerate(status)]
        source = "map"
    else:
        laws, fitted, status, period = point_law_set(config, dataset.scalars, mg, gg, grid_ecu_law(dataset, fb, i, j))
        figures = [{"status": st, "held_out_jerk_ratio": _held_out(fit)} for fit, st in zip(fitted, status)]
        source = "fitted for the run"
    if source == "map":
        # The map's law as the ECU reads it (the C loop's aj_ff_law): at the grid point nearest the
        # validated mass and gear whenever the request changes, which with a sensor model can be another
        # point than the scenario's (the summary describes the scenario's).
        loop = LawLoop(dataset.tables(controller), controller, law_map=dataset.feedforward_law)
    else:
        loop = LawLoop(dataset.tables(controller), controller, laws, period)
    loop.summary = law_summary(laws, figures, config, dataset.scalars, mg, gg, period, source)
    return loop


def _held_out(fit):
    if fit is None or not fit.held_out:
        return None
    held = np.asarray(fit.held_out, dtype=float)
    return {"median": float(np.median(held)), "max": float(held.max())}


def point_laws(config, dataset, controller: str, mass: float, gear: float, step_response=None, tap_bound=None,
               robust: bool = True):
    """The compact law of every class at ``(mass, gear)`` (:func:`calib.feedforward_law.fit_law`, no
    per-step optima) on the contact model with the map's observer, gain and filter there as the spec
    loop blends them (the LQR's for ``lqr``, the eMPC's otherwise; none for ``ff``), and the shuffle
    period its classes count in (s). ``robust``: no later than the rate limiter on the verification
    box's corners too, as ``calib sweep`` fits it (:func:`calib.feedforward_map.box_corner_models`).
    ``step_response`` and ``tap_bound``: as :func:`calib.feedforward_law.fit_taps`."""
    tables = dataset.tables("lqr" if controller == "lqr" else "empc")
    p = Drivetrain.from_config(config, mass, gear)
    ecu = None if controller == "ff" else ecu_law(tables, mass, gear)
    model = ContactModel(p, config.controller.ts, START_SPEED / p.r_w, ecu)
    laws = fit_law(model, tables.scalars.K_ff, tables.scalars.d_min, (config.motor.torque_min, config.motor.torque_max),
                   optimum=False, step_response=step_response, tap_bound=tap_bound,
                   corners=box_corner_models(config, mass, gear, ecu) if robust else ())
    return laws, shuffle_period(p)


def law_summary(laws, figures, config, scalars, mass: float, gear: float, period: float, source: str) -> dict:
    """What a run's law is, as ``calib simulate`` writes it (``feedforward.json``; pinned keys): its
    ``source`` (``map``: the sidecar's ``feedforward_law``; ``fitted for the run``), the grid point
    (``mass`` kg, ``gear_ratio``), the ``shuffle_period`` (s) the classes are counted in, and per class
    its ``ramp_periods`` range (the rate limiter's ramp in shuffle periods, ``null``: no upper end),
    ``slope_factor`` and ``taps`` (what runs), ``status`` (:data:`calib.feedforward_map.STATUS`: ``law``,
    or why the class keeps the rate limiter), the number of ``training_steps`` and ``held_out_steps``,
    and ``held_out_jerk_ratio`` of the law as fitted (``median``, ``max``: jerk RMS over the rate
    limiter's on the contact model; ``null`` where no law was fitted)."""
    edges = [0.0, *CLASS_BOUNDS, None]
    counts = class_steps(config.motor.torque_max, scalars.K_ff, scalars.d_min, period)
    classes = []
    for k, (law, fig) in enumerate(zip(laws, figures)):
        train, held = counts[k]
        classes.append({"class": k, "ramp_periods": [edges[k], edges[k + 1]], "slope_factor": float(law.slope),
                        "taps": [float(w) for w in law.taps], "status": STATUS[fig["status"]],
                        "training_steps": len(train), "held_out_steps": len(held),
                        "held_out_jerk_ratio": fig["held_out_jerk_ratio"]})
    return {"source": source, "grid_point": {"mass": float(mass), "gear_ratio": float(gear)},
            "shuffle_period": float(period), "classes": classes}


def law_point(config, dataset, part: Scenario, controller: str, hz: float, step_response=None) -> FrontPoint:
    """The compact law fitted at the part's grid point (:func:`calib.feedforward_law.fit_law`), run by
    :class:`LawLoop` on the exact nominal plant."""
    mass, gear = part_point(part, config)
    laws, period = point_laws(config, dataset, controller, mass, gear, step_response)
    plant = HybridPlant(plant_for(config, mass, gear), config.controller.ts)
    run = simulate(part, LawLoop(dataset.tables("empc"), controller, laws, period), plant)
    return FrontPoint("law", None, _point(run, part, hz))
