"""The optimal-feedforward law over the map's grid (issue 27, item 2): what ``calib sweep`` stores.

With ``feedforward.kind: optimal`` the sweep fits the compact law of
:mod:`calib.feedforward_law` at every grid point (mass x gear ratio), for
each feedback it can run under, and stores it in the sidecar under
``feedforward_law`` (:func:`law_map`; layout in :func:`parse_law_map`).
The feedbacks (:data:`FEEDBACKS`): ``ff`` none (the feedforward alone),
``lqr`` the LQR's observer and gain, ``empc`` the eMPC's (``empc`` and
``empc_lash`` run it).

Every class of every point is checked on its held-out steps (the steps of
the class the fit did not see): where the fitted law's jerk is above the
rate limiter's on any of them, or no law is feasible, or the class has no
step, the point keeps the rate limiter for that class (slope factor 1, the
filter a unit tap): a law is stored only where it is no worse on every
held-out step (``status``, :data:`STATUS`). The held-out figures are those
of the law as fitted, before that choice.

The gain's design at a grid point is the map's own record there (the
eMPC's ``K``, ``gamma`` or the LQR's, the observer's ``A``, ``B``, ``L``,
``F0``), which is what the ECU's bilinear blend gives at a breakpoint.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from calib.map_bands import LAW_BANDS
from calib.controllers import controller_gains
from calib.feedforward_law import (CLASS_BOUNDS, START_SPEED, STEP_RESPONSE, TAPS, ClassLaw, ContactModel,
                                   class_steps, fit_law, rate_limiter_law, shuffle_period)
from calib.feedforward_ocp import Drivetrain, EcuLaw
from calib.sidecar_values import checked_array

__all__ = ["LAW_KEY", "FEEDBACKS", "STATUS", "EDITED", "RUNS_LAW", "EDITED_TAP_SUM_TOL", "tap_rule_break", "feedback_of", "nearest_grid_index", "grid_ecu_law", "box_corner_models", "point_law_set", "law_map",
           "parse_law_map", "map_point_laws", "law_map_summary", "edited_points",
           "keep_edited_points"]

#: Sidecar key of the law (present only in maps of ``feedforward.kind: optimal``).
LAW_KEY = "feedforward_law"
#: The feedbacks a law is fitted with, in sidecar order.
FEEDBACKS = ("ff", "lqr", "empc")
#: ``status`` of a class at a point: the fitted law is stored (0), or the rate limiter is, because the
#: law's jerk is above the rate limiter's on a held-out step (1), no slope factor gives a feasible law
#: or the rate limiter itself never reaches a step's demand (2), or the class holds no held-out step
#: to try a law on (3: fewer than two steps at this point), or the class's law was edited in a calibration
#: tool and taken back by ``calib import-dcm`` (4: it runs as edited; its held-out figures are those of the
#: law as fitted before the edit).
STATUS = {0: "law", 1: "worse on a held-out step", 2: "infeasible", 3: "no held-out step",
          4: "edited in a calibration tool"}
#: ``status`` of an edited class.
EDITED = 4
#: ``status`` codes whose class runs a law of its own (not the rate limiter).
RUNS_LAW = (0, EDITED)
#: How far the taps of an edited class (status 4) may sum from 1: a calibration tool writes float32, so
#: an edit that keeps the sum can only keep it to float32's precision (a fitted law sums to 1 within 1e-9).
EDITED_TAP_SUM_TOL = 1e-6
#: Per-feedback arrays and their trailing shapes after (n_mass, n_gear, classes).
_FIELDS = {"slope_factor": (), "taps": (TAPS,), "held_out_jerk_ratio_median": (), "held_out_jerk_ratio_max": (),
           "status": ()}


def feedback_of(controller: str) -> str:
    """The feedback whose law ``controller`` runs (``ff``, ``lqr``, ``empc``; ``empc_lash`` -> ``empc``).

    Raises
    ------
    ValueError
        ``controller`` has no feedforward the law replaces (``none``, ``impc``).
    """
    out = {"ff": "ff", "lqr": "lqr", "empc": "empc", "empc_lash": "empc"}.get(controller)
    if out is None:
        raise ValueError(f"controller {controller!r}: the optimal feedforward runs under ff, lqr, empc, empc_lash")
    return out


def nearest_grid_index(dataset, mass: float, gear: float):
    """``(i, j)``: the indices of the map's grid point nearest to ``(mass, gear)`` (kg, -), each axis on
    its own: where a law stored per grid point is read without blending."""
    m = np.asarray(dataset.mass_axis, dtype=float)
    g = np.asarray(dataset.gear_axis, dtype=float)
    return int(np.argmin(np.abs(m - mass))), int(np.argmin(np.abs(g - gear)))


def grid_ecu_law(dataset, feedback: str, i: int, j: int) -> Optional[EcuLaw]:
    """The map's linear feedback at grid point ``(i, j)`` (None for ``ff``)."""
    if feedback == "ff":
        return None
    gains = controller_gains(dataset, feedback)
    return EcuLaw(A=np.asarray(dataset.A[i, j], float), B=np.asarray(dataset.B[i, j], float),
                  L=np.asarray(dataset.L[i, j], float), F0=np.asarray(dataset.F0[i, j], float),
                  K=np.asarray(gains.K[i, j], float), gamma=float(gains.gamma[i, j]))


def box_corner_models(config, mass: float, gear: float, ecu: Optional[EcuLaw]) -> list:
    """The contact models of the verification box's corners at ``(mass, gear)``: the vehicle's mass,
    stiffness and damping each ``1 -/+`` its ``verification.robust_*_fraction`` (8 plants; the
    backlash does not matter in contact), each with the point's feedback ``ecu`` (the ECU is told
    the point's mass). The law must reach every training step's demand on each no later than the
    rate limiter does there (:func:`calib.feedforward_law.fit_taps`): without it the law fitted on
    the nominal plant alone was up to 0.11 s later on the stiff corners (``sim_ff_law_delay``)."""
    from dataclasses import replace

    ver, veh = config.verification, config.vehicle
    out = []
    for sm in (-1.0, 1.0):
        for sk in (-1.0, 1.0):
            for sc in (-1.0, 1.0):
                p = Drivetrain.from_config(config, mass * (1.0 + sm * ver.robust_mass_fraction), gear)
                p = replace(p, k=veh.k * (1.0 + sk * ver.robust_stiffness_fraction),
                            c=veh.c * (1.0 + sc * ver.robust_damping_fraction))
                out.append(ContactModel(p, config.controller.ts, START_SPEED / p.r_w, ecu))
    return out


def point_law_set(config, scalars, mass: float, gear: float, ecu: Optional[EcuLaw]):
    """The law of every class at ``(mass, gear)`` with the feedback ``ecu`` (None: the feedforward alone),
    after the held-out choice of the module docstring.

    Parameters
    ----------
    config : Config
        Drivetrain, motor limits, sample time and ``feedforward.tap_bound``.
    scalars : MapScalars or Feedforward
        ``K_ff`` (N m^0.5/s) and ``d_min`` (N m) of the rate limiter.
    mass, gear : float
        kg, -.
    ecu : EcuLaw or None

    Returns
    -------
    laws : list of ClassLaw
        What the point runs, one per class.
    fitted : list of (ClassLaw or None)
        The law as fitted (None: no feasible law, or no step in the class).
    status : list of int
        :data:`STATUS` per class.
    period : float
        The shuffle period the classes count in, s.
    """
    p = Drivetrain.from_config(config, mass, gear)
    period = shuffle_period(p)
    model = ContactModel(p, config.controller.ts, START_SPEED / p.r_w, ecu)
    fitted = fit_law(model, scalars.K_ff, scalars.d_min, (config.motor.torque_min, config.motor.torque_max),
                     optimum=False, tap_bound=config.feedforward.tap_bound, strict=False,
                     corners=box_corner_models(config, mass, gear, ecu))
    steps = class_steps(config.motor.torque_max, scalars.K_ff, scalars.d_min, period)
    status = [3 if not held else 2 if law is None else 1 if max(law.held_out) > 1.0 else 0
              for law, (_, held) in zip(fitted, steps)]
    laws = [law if st == 0 else rate_limiter_law() for law, st in zip(fitted, status)]
    return laws, fitted, status, period


def law_map(dataset, progress: Optional[Callable[[int, int], None]] = None) -> dict:
    """The law at every grid point and feedback of ``dataset`` (a MapDataset), in the sidecar layout.

    ``progress(done, total)`` is called after each point and feedback.
    """
    config = dataset.config
    nm, ng, nc = dataset.mass_axis.size, dataset.gear_axis.size, len(CLASS_BOUNDS) + 1
    out = {"class_bounds": [float(b) for b in CLASS_BOUNDS], "tap_bound": config.feedforward.tap_bound,
           "shuffle_period": np.zeros((nm, ng))}
    for fb in FEEDBACKS:
        out[fb] = {key: np.zeros((nm, ng, nc) + shape, dtype=np.int64 if key == "status" else float)
                   for key, shape in _FIELDS.items()}
    total, done = nm * ng * len(FEEDBACKS), 0
    for i, mass in enumerate(dataset.mass_axis):
        for j, gear in enumerate(dataset.gear_axis):
            for fb in FEEDBACKS:
                laws, fitted, status, period = point_law_set(config, dataset.scalars, float(mass), float(gear),
                                                              grid_ecu_law(dataset, fb, i, j))
                out["shuffle_period"][i, j] = period
                arr = out[fb]
                for k, (law, fit, st) in enumerate(zip(laws, fitted, status)):
                    held = np.asarray(fit.held_out if fit is not None and fit.held_out else [1.0], float)
                    arr["slope_factor"][i, j, k] = law.slope
                    arr["taps"][i, j, k] = law.taps
                    arr["held_out_jerk_ratio_median"][i, j, k] = float(np.median(held))
                    arr["held_out_jerk_ratio_max"][i, j, k] = float(held.max())
                    arr["status"][i, j, k] = st
                done += 1
                if progress is not None:
                    progress(done, total)
    return out


def parse_law_map(data, grid: tuple, source: str) -> dict:
    """The ``feedforward_law`` of a sidecar, every array checked (shape, finite, status codes).

    Parameters
    ----------
    data : dict
        As written (JSON-decoded).
    grid : (int, int)
        ``(n_mass, n_gear)`` of the map.
    source : str
        Named in error messages.

    Raises
    ------
    ValueError
        Naming the first missing key or bad value (``feedforward_law.<feedback>.<key>``).
    """
    where = LAW_KEY
    if not isinstance(data, dict):
        raise ValueError(f"{source}: {where} is not a mapping")
    missing = [k for k in ("class_bounds", "tap_bound", "shuffle_period", *FEEDBACKS) if k not in data]
    if missing:
        raise ValueError(f"{source}: {where}: missing {', '.join(missing)}")

    def array(value, name, shape):
        return checked_array(value, f"{where}.{name}", shape, source)

    bounds = array(data["class_bounds"], "class_bounds", (len(CLASS_BOUNDS),))
    if not np.array_equal(bounds, np.asarray(CLASS_BOUNDS, float)):
        raise ValueError(f"{source}: {where}.class_bounds must be {list(CLASS_BOUNDS)} (this tool's classes), "
                         f"got {bounds.tolist()}")
    tb = data["tap_bound"]
    if tb is not None and not (isinstance(tb, (int, float)) and not isinstance(tb, bool) and np.isfinite(tb) and tb > 0):
        raise ValueError(f"{source}: {where}.tap_bound must be null or a positive number")
    nc = len(CLASS_BOUNDS) + 1
    out = {"class_bounds": bounds.tolist(), "tap_bound": None if tb is None else float(tb),
           "shuffle_period": array(data["shuffle_period"], "shuffle_period", grid)}
    plo, phi = LAW_BANDS["ff_period"]
    if not np.all((out["shuffle_period"] >= plo) & (out["shuffle_period"] <= phi)):
        raise ValueError(f"{source}: {where}.shuffle_period must be within [{plo:g}, {phi:g}] s (the ECU's band, "
                         "AJ_B_FF_PERIOD)")
    for fb in FEEDBACKS:
        part = data[fb]
        if not isinstance(part, dict):
            raise ValueError(f"{source}: {where}.{fb} is not a mapping")
        lost = [k for k in _FIELDS if k not in part]
        if lost:
            raise ValueError(f"{source}: {where}.{fb}: missing {', '.join(lost)}")
        arrs = {k: array(part[k], f"{fb}.{k}", grid + (nc,) + shape) for k, shape in _FIELDS.items()}
        slo, shi = LAW_BANDS["ff_slope"]
        if not np.all((arrs["slope_factor"] >= slo) & (arrs["slope_factor"] <= shi)):
            raise ValueError(f"{source}: {where}.{fb}.slope_factor must be within [{slo:g}, {shi:g}] (the ECU's "
                             "band, AJ_B_FF_SLOPE)")
        tlo, thi = LAW_BANDS["ff_tap"]
        if not np.all((arrs["taps"] >= tlo) & (arrs["taps"] <= thi)):
            raise ValueError(f"{source}: {where}.{fb}.taps: every tap must be within [{tlo:g}, {thi:g}] (the ECU's "
                             "band, AJ_B_FF_TAP)")
        if not np.all(np.isin(arrs["status"], list(STATUS))):
            raise ValueError(f"{source}: {where}.{fb}.status must be one of {sorted(STATUS)}")
        arrs["status"] = arrs["status"].astype(np.int64)
        # A rate-limiter class (status 1-3, checked below to be [1, 0, ...]) passes the tap rule too.
        broken = tap_rule_break(arrs["taps"], np.where(arrs["status"] == EDITED, EDITED_TAP_SUM_TOL, 1e-9))
        if broken is not None and broken[1] == TAPS - 1:
            raise ValueError(f"{source}: {where}.{fb}.taps: the taps of every class must sum to 1")
        kept = np.isin(arrs["status"], RUNS_LAW)
        rl = rate_limiter_law()
        if not (np.all(arrs["slope_factor"][~kept] == rl.slope) and np.all(arrs["taps"][~kept] == rl.taps)):
            raise ValueError(f"{source}: {where}.{fb}: a class whose status is 1, 2 or 3 must hold the rate "
                             "limiter (slope_factor 1, taps [1, 0, ...])")
        if broken is not None:
            lo, hi = STEP_RESPONSE
            raise ValueError(f"{source}: {where}.{fb}.taps: the filter's step response (the taps' partial sums) "
                             f"must stay within [{lo:g}, {hi:g}]")
        if tb is not None and not np.all(np.abs(arrs["taps"][kept]) <= tb * (1 + 1e-9)):
            raise ValueError(f"{source}: {where}.{fb}.taps: a tap exceeds tap_bound {tb:g}")
        out[fb] = arrs
    return out


def tap_rule_break(taps, tol):
    """The first class of ``taps`` (shape ``[..., TAPS]``) that breaks the law's tap rule, or None: the
    taps sum to 1 (every steady state is the request) and their partial sums, the filter's step
    response, stay within :data:`calib.feedforward_law.STEP_RESPONSE`, each within ``tol`` (a number,
    or one per class: shape ``[...]``).

    Returns
    -------
    tuple or None
        ``(index, n, value)``: the class's index into ``taps[..., 0]``; ``n = TAPS - 1`` and the sum when
        the sum is off (checked first), else the first partial sum out of the band, of taps 0 .. ``n``.
    """
    taps = np.asarray(taps, dtype=float)
    tol = np.broadcast_to(np.asarray(tol, dtype=float), taps.shape[:-1])
    partial = np.cumsum(taps, axis=-1)
    lo, hi = STEP_RESPONSE
    off_sum = np.abs(partial[..., -1] - 1.0) > tol
    off_band = (partial[..., :-1] < (lo - tol)[..., None]) | (partial[..., :-1] > (hi + tol)[..., None])
    bad = off_sum | np.any(off_band, axis=-1)
    if not bad.any():
        return None
    index = tuple(int(v) for v in np.unravel_index(int(np.argmax(bad)), bad.shape))  # the first, C order
    n = taps.shape[-1] - 1 if off_sum[index] else int(np.argmax(off_band[index]))
    return index, n, float(partial[index + (n,)])


def edited_points(law: dict) -> list:
    """Grid points ``(i, j)`` where a class of any feedback holds an edited law (status 4), in order."""
    st = np.zeros(np.asarray(law["shuffle_period"]).shape, dtype=bool)
    for fb in FEEDBACKS:
        st |= np.any(np.asarray(law[fb]["status"]) == EDITED, axis=-1)
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(st))]


def keep_edited_points(fitted: dict, edited: dict) -> dict:
    """``fitted`` (a law over the grid, as :func:`parse_law_map` gives it) with every grid point where
    ``edited`` holds an edited class (status 4, :func:`edited_points`) taken whole from ``edited``: the
    shuffle period and every class of every feedback there. A point is one law (its period sets the
    bounds of its classes), so an edited point stays as the engineer left it and the others follow the
    fit."""
    import copy

    out = copy.deepcopy(fitted)
    for i, j in edited_points(edited):
        out["shuffle_period"][i, j] = edited["shuffle_period"][i, j]
        for fb in FEEDBACKS:
            for key in _FIELDS:
                out[fb][key][i, j] = edited[fb][key][i, j]
    return out


def map_point_laws(law: dict, controller: str, i: int, j: int):
    """``(laws, period)``: the stored law of ``controller``'s feedback at grid point ``(i, j)``, as
    :class:`~calib.feedforward_law.ClassLaw` per class (no figures), and the shuffle period, s."""
    arr = law[feedback_of(controller)]
    laws = [ClassLaw(float(arr["slope_factor"][i, j, k]), np.array(arr["taps"][i, j, k], float), [], [], [])
            for k in range(arr["slope_factor"].shape[2])]
    return laws, float(law["shuffle_period"][i, j])


def law_map_summary(law: dict) -> list[str]:
    """One line per feedback: classes keeping a law, and the held-out jerk ratio of the stored laws."""
    lines = []
    for fb in FEEDBACKS:
        arr = law[fb]
        st = np.asarray(arr["status"])
        kept = st == 0
        counts = ", ".join(f"{int(np.sum(st == code))} {name}" for code, name in STATUS.items()
                           if code not in RUNS_LAW and np.any(st == code))
        edited = int(np.sum(st == EDITED))
        if kept.any():
            med, worst = arr["held_out_jerk_ratio_median"][kept], arr["held_out_jerk_ratio_max"][kept]
            fig = (f"held-out jerk RMS / rate limiter's: median of medians {np.median(med):.3f}, "
                   f"worst {worst.max():.3f}")
        else:
            fig = "every class keeps the rate limiter"
        if edited and not kept.any():
            fig = "no fitted law left (the edited ones are the gate's to verify)"
        lines.append(f"{fb}: law kept in {int(kept.sum())} of {st.size} classes"
                     + (f", edited in {edited}" if edited else "")
                     + (f" (rate limiter: {counts})" if counts else "") + f"; {fig}")
    return lines
