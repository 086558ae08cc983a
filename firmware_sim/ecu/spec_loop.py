"""Python float64 spec of the ECU anti-jerk loop (what the C loop does).

One call per sample with explicit state; arrays carry a leading batch
dimension so many vehicles run at once. The blocks of the thesis' Fig. 14,
in signal order, each a method named as in ``aj_loop.c``:

1. ``_validate``: the input-validation rule. Speeds within
   ``MAX_MOTOR_SPEED``/``MAX_WHEEL_SPEED``, a finite request, mass and gear
   ratio within the map's plausible bands; anything else sets ``FLAG_FAULT``
   and is replaced by the last valid value;
2. ``_limit_request``: the request clipped to the motor limits (flagged);
3. ``_feedforward``: rate limiter (Eq. 21), ``|rate| = K_ff sqrt(max(|d|, d_min))``;
4. ``_interpolate``: mass and gear ratio clipped to the axes (flagged),
   prelookup and bilinear interpolation of every table;
5. ``_control_law``: ``r = F0 d_ff``, ``u = K (r - xh) + (1 + gamma) u(k-1)``
   (Eqs. 36-44);
6. ``_saturate``: ``T = d_ff + u`` within the motor limits, NaN-safe (NaN
   gives ``d_ff``); anti-windup: the stored ``u(k-1)`` is ``T - d_ff``;
   ``empc_lash`` first runs ``_lash_mode`` (mode and position in the backlash
   gap from the measured speeds) and, in the gap, ``_lash_law`` (the
   minimum-time traversal) instead of the control law and ``_saturate``;
7. ``_observer``: predictor form (Eq. 45), ``xh+ = A xh + B T + L (y - xh_2)``,
   ``y = omega_m / i - omega_w`` with the validated gear ratio;
8. ``_fault_handling``: every fault reaction in one place. A faulty input
   gives the rate-limited request alone and resets observer and filter
   (``xh = F0 d_ff``, ``u(k-1) = 0``); a non-finite state gets the same reset
   and ``FLAG_STATE_RESET``.

Controllers: ``none`` (request passed through, clipped to the motor limits),
``ff`` (feedforward only), ``lqr`` (FF + LQR table, ``1 + gamma = 0``),
``empc`` (FF + eMPC), ``empc_lash`` (FF + eMPC in contact, the traversal law
in the gap; docs/empc_lash.md).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calib.map_dataset import MapTables
from calib.map_record import FIELD, pack_records
from firmware_sim.ecu.ecu_loop import EcuOutput, EcuState

__all__ = [
    "MapTables", "EcuState", "EcuOutput", "SpecLoop", "CONTROLLERS",
    "FLAG_FAULT", "FLAG_MASS_CLIPPED", "FLAG_GEAR_CLIPPED", "FLAG_REQUEST_CLIPPED", "FLAG_SATURATED",
    "FLAG_STATE_RESET",
    "MAX_MOTOR_SPEED", "MAX_WHEEL_SPEED", "prelookup",
]

CONTROLLERS = ("none", "ff", "lqr", "empc", "empc_lash")

FLAG_FAULT = 1 << 0            # an input was non-finite or implausible: safe output
FLAG_MASS_CLIPPED = 1 << 1     # vehicle mass outside the map's axis
FLAG_GEAR_CLIPPED = 1 << 2     # gear ratio outside the map's axis
FLAG_REQUEST_CLIPPED = 1 << 3  # torque request beyond the motor limits
FLAG_SATURATED = 1 << 4        # d_ff + u beyond the motor limits (anti-windup active)
FLAG_STATE_RESET = 1 << 5      # the loop state was non-finite: reset as for a fault

#: ``empc_lash``'s mode while the contact side is unknown (``AJ_LASH_UNKNOWN``).
LASH_UNKNOWN = 2
#: Smallest learnt approach margin, as a share of the map's ``lash_margin``
#: (``AJ_LASH_MARGIN_FLOOR``): the position estimate is never trusted closer.
#: It is also the unit of the estimate's error allowances: the contact
#: test's start at the smallest plausible gap, the end of the braking curve
#: (three before the approach band), and the early zone, which begins two
#: of it sooner (the position at the opening can be that far off with real
#: sensors and a stiffness off by 20 %).
LASH_MARGIN_FLOOR = 0.25
LASH_EARLY_SLACK = 2.0
LASH_BAND_SLACK = 3.0

#: Share of the traversal torque ``empc_lash``'s switching curve brakes with
#: (``AJ_LASH_BRAKE_SHARE``): the rest is margin for the road load and the
#: position estimate, so the law can follow the curve to its end.
LASH_BRAKE_SHARE = 0.8

#: Share of the step between the feedforward restarted at a hand-over and
#: where it already is that the hand-over takes at once
#: (``AJ_LASH_RESTART_SHARE``). 0 is bumpless but slow (a tip-in to 200 N m
#: reaches the shaft demand up to 0.085 s after eMPC + 0.05 s); 1 is fast
#: but its jerk and peak shaft torque exceed eMPC's at gear 12 (6.34 against
#: 6.09 m/s^3, 2234 against 2177 N m); a half step keeps both below eMPC's
#: (docs/empc_lash.md, "Hand-over").
LASH_RESTART_SHARE = 0.5

#: Share of the least torque the traversal law pushes a stalled motor with
#: (``min(push, lash_gain v_b)``: the law aims at ``v_b`` or faster) that,
#: held back from the motor's speed (the contact test's residual above it),
#: is a contact anywhere in the gap (``AJ_LASH_STALL_SHARE``): a free motor
#: follows the law's torque, so half of it not followed is a stop where the
#: estimate put none (a side taken wrongly from corrupted speeds, a gap far
#: smaller or larger than the map's). Nothing is learnt from it and the
#: margin doubles.
LASH_STALL_SHARE = 0.5

#: Plausibility limits, rad/s: beyond them a speed signal is treated as faulty.
MAX_MOTOR_SPEED = 3000.0
MAX_WHEEL_SPEED = 500.0


def _in_band(x, lo, hi):
    """``lo <= x <= hi``; False for NaN."""
    return (x >= lo) & (x <= hi)


def _clip_band(x, lo, hi):
    """``x`` within ``[lo, hi]`` (``aj_clip``: below ``lo`` gives ``lo``, above ``hi`` gives ``hi``)."""
    return np.where(x < lo, lo, np.where(x > hi, hi, x))


def _clip_to_axis(axis: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` clipped to ``[axis[0], axis[-1]]``, NaN to ``axis[0]`` (as the C prelookup)."""
    return np.where(x > axis[0], np.where(x < axis[-1], x, axis[-1]), axis[0])


def prelookup(axis: np.ndarray, x: np.ndarray):
    """Index and fraction of ``x`` on a strictly increasing axis, clipped.

    Returns
    -------
    j : ndarray of int
        Lower breakpoint, ``0 <= j <= len(axis) - 2``.
    f : ndarray
        Fraction in [0, 1] between ``axis[j]`` and ``axis[j + 1]``.
    clipped : ndarray of bool
        ``x`` was outside ``[axis[0], axis[-1]]``.
    """
    j, f, clipped, _ = _lookup(axis, x)
    return j, f, clipped


def _lookup(axis, x):
    """:func:`prelookup` and the clipped ``x`` it looked up."""
    clipped = (x < axis[0]) | (x > axis[-1])
    xc = _clip_to_axis(axis, x)
    j = np.minimum(np.maximum(np.searchsorted(axis, xc, side="right") - 1, 0), axis.size - 2)
    lo = axis.take(j)
    f = (xc - lo) / (axis.take(j + 1) - lo)
    return j, f, clipped, xc


def _bilinear(table, jm, fm, jg, fg):
    """``(w00 t00 + w10 t10) + (w01 t01 + w11 t11)``, the C loop's order of operations."""
    w = lambda f: f.reshape(f.shape + (1,) * (table.ndim - 2))  # noqa: E731
    fm_, fg_ = w(fm), w(fg)
    w00, w10 = (1.0 - fm_) * (1.0 - fg_), fm_ * (1.0 - fg_)
    w01, w11 = (1.0 - fm_) * fg_, fm_ * fg_
    # The four corners by one flat index each (a take is cheaper than a 2-D gather).
    ng = table.shape[1]
    flat = table.reshape((-1,) + table.shape[2:])
    i00 = jm * ng + jg
    t00, t10 = flat.take(i00, axis=0), flat.take(i00 + ng, axis=0)
    t01, t11 = flat.take(i00 + 1, axis=0), flat.take(i00 + ng + 1, axis=0)
    return (w00 * t00 + w10 * t10) + (w01 * t01 + w11 * t11)


# First index of each field in the record (the C loop's AJ_P_*), from the one field table.
_A, _B, _F0, _K, _L, _GAMMA = (FIELD[name].offset for name in ("A", "B", "F0", "K", "L", "gamma"))
_LASH_GAIN, _LASH_SPEED, _LASH_RATE = (FIELD[name].offset for name in ("lash_gain", "lash_speed", "lash_rate"))
_F0_BOTH = FIELD["F0"].index


class SpecLoop:
    """The ECU loop in float64 for a batch of vehicles.

    Parameters
    ----------
    tables : MapTables
        ``MapDataset.tables(controller)``.
    controller : {"none", "ff", "lqr", "empc", "empc_lash"}

    Implements :class:`~firmware_sim.ecu.ecu_loop.EcuLoop`.
    """

    #: Controllers this class runs, and those of them with feedback.
    ACCEPTS = CONTROLLERS
    FEEDBACK = ("lqr", "empc", "empc_lash")

    def __init__(self, tables: MapTables, controller: str = "empc"):
        if controller not in self.ACCEPTS:
            raise ValueError(f"controller must be one of {', '.join(self.ACCEPTS)} (got {controller!r})")
        self.tables = tables
        self.controller = controller
        # Every table in one record per point, as the C map stores it (without
        # the padding), so one bilinear interpolation serves them all.
        self._packed = pack_records(tables, pad=False)

    def init(self, n: int, request, mass, gear) -> EcuState:
        """State settled at a constant request (N m): ``xh = F0 d``, ``u(k-1) = 0``
        (``aj_init``/``aj_reset``: a non-finite request counts as 0 N m, an
        implausible mass or gear ratio as the axis' first breakpoint;
        ``empc_lash``'s contact side unknown, its learnt gap the map's)."""
        t, sc = self.tables, self.tables.scalars
        mass, gear, request = (np.broadcast_to(np.asarray(a, dtype=float), (n,)).copy() for a in (mass, gear, request))
        mass = np.where(_in_band(mass, sc.mass_min, sc.mass_max), mass, t.mass_axis[0])
        gear = np.where(_in_band(gear, sc.gear_min, sc.gear_max), gear, t.gear_axis[0])
        d = np.clip(np.where(np.isfinite(request), request, 0.0), sc.torque_min, sc.torque_max)
        mass, gear = _clip_to_axis(t.mass_axis, mass), _clip_to_axis(t.gear_axis, gear)
        jm, fm, _ = prelookup(t.mass_axis, mass)
        jg, fg, _ = prelookup(t.gear_axis, gear)
        F0 = _bilinear(t.F0, jm, fm, jg, fg)
        xh = F0 * d[:, None]
        zeros = np.zeros(n)
        return EcuState(d_ff=d, u_prev=zeros.copy(), xh=xh, mass=mass, gear=gear,
                        lash_mode=np.full(n, LASH_UNKNOWN), lash_q=zeros.copy(), y_prev=zeros.copy(),
                        torque_prev=d.copy(), lash_from=np.zeros(n, dtype=np.int64), lash_n=zeros.copy(),
                        lash_res=zeros.copy(), lash_ahat=np.full(n, sc.lash_alpha), lash_mhat=np.full(n, sc.lash_margin))

    def _lash_learnt(self, ahat, mhat):
        """The learnt gap and margin a reset keeps: each if within its band, else the map's."""
        sc = self.tables.scalars
        ok_a = _in_band(ahat, sc.lash_alpha_min, sc.lash_alpha_max)
        ok_m = _in_band(mhat, LASH_MARGIN_FLOOR * sc.lash_margin, 2.0 * (sc.lash_alpha_max - sc.lash_alpha_min))
        return np.where(ok_a, ahat, sc.lash_alpha), np.where(ok_m, mhat, sc.lash_margin)

    # --- the blocks of Fig. 14 -------------------------------------------------

    def _validate(self, state, omega_m, omega_w, request, mass, gear):
        """Validated request, mass, gear (the last valid value where faulty) and the fault mask."""
        sc = self.tables.scalars
        speeds_ok = (np.abs(omega_m) <= MAX_MOTOR_SPEED) & (np.abs(omega_w) <= MAX_WHEEL_SPEED)
        request_ok = np.isfinite(request)
        mass_ok = _in_band(mass, sc.mass_min, sc.mass_max)
        gear_ok = _in_band(gear, sc.gear_min, sc.gear_max)
        fault = ~(speeds_ok & request_ok & mass_ok & gear_ok)
        return (np.where(request_ok, request, state.d_ff), np.where(mass_ok, mass, state.mass),
                np.where(gear_ok, gear, state.gear), fault)

    def _limit_request(self, request, flags):
        sc = self.tables.scalars
        flags |= np.where((request < sc.torque_min) | (request > sc.torque_max), FLAG_REQUEST_CLIPPED, 0)
        return np.clip(request, sc.torque_min, sc.torque_max)

    def _feedforward(self, state, d):
        """Rate limiter (Eq. 21); ``none`` passes ``d`` through."""
        sc = self.tables.scalars
        if self.controller == "none":
            return d
        step_max = sc.K_ff * np.sqrt(np.maximum(np.abs(d), sc.d_min)) * sc.ts
        # d clipped to the window around d_ff, as aj_feedforward: d_ff + (d -
        # d_ff) can round one ulp beyond d, beyond the motor limit. Negated
        # tests: a non-finite d_ff gives a non-finite result (then reset).
        lo, hi = state.d_ff - step_max, state.d_ff + step_max
        return np.where(~(d >= lo), lo, np.where(~(d <= hi), hi, d))

    def _interpolate(self, mass, gear, flags):
        """Record ``P`` (n, RECORD_USED) at the clipped point, and the clipped mass and gear."""
        t = self.tables
        jm, fm, cm, m_used = _lookup(t.mass_axis, mass)
        jg, fg, cg, g_used = _lookup(t.gear_axis, gear)
        flags |= np.where(cm, FLAG_MASS_CLIPPED, 0) | np.where(cg, FLAG_GEAR_CLIPPED, 0)
        return _bilinear(self._packed, jm, fm, jg, fg), m_used, g_used

    def _control_law(self, P, d_ff, state, valid):
        """``u = K (F0 d_ff - xh) + (1 + gamma) u(k-1)`` (Eqs. 36-44), N m. ``valid``
        marks the vehicles without an input fault (the others' u is discarded)."""
        e0 = P[:, _F0] * d_ff - state.xh[:, 0]
        e1 = P[:, _F0 + 1] * d_ff - state.xh[:, 1]
        return (P[:, _K] * e0 + P[:, _K + 1] * e1) + (1.0 + P[:, _GAMMA]) * state.u_prev

    def _saturate(self, d_ff, u, flags):
        """``T = d_ff + u`` within the motor limits; a non-finite total gives
        ``d_ff`` and ``FLAG_STATE_RESET`` (never a limit)."""
        sc = self.tables.scalars
        total = d_ff + u
        finite = np.isfinite(total)
        flags |= np.where(finite & ((total < sc.torque_min) | (total > sc.torque_max)), FLAG_SATURATED, 0)
        flags |= np.where(finite, 0, FLAG_STATE_RESET)
        return np.where(finite, np.clip(total, sc.torque_min, sc.torque_max), d_ff)

    def _lash_vb(self, P, mag):
        """Approach speed ``v_b`` for a request of magnitude ``mag`` (``aj_lash_vb``), rad/s."""
        sc = self.tables.scalars
        vb = P[:, _LASH_RATE] * np.sqrt(np.where(mag > sc.lash_floor, mag, sc.lash_floor))
        return np.where(vb > P[:, _LASH_SPEED], P[:, _LASH_SPEED], vb)

    def _lash_push(self, mag, outside):
        """Most torque the law pushes towards the stop with (``aj_lash_push``), N m:
        ``lash_torque`` outside the band, in it the request (at least
        ``lash_detect``), within ``lash_torque``."""
        sc = self.tables.scalars
        push = np.where(mag < sc.lash_detect, sc.lash_detect, mag)
        push = np.where(push > sc.lash_torque, sc.lash_torque, push)
        return np.where(outside, sc.lash_torque, push)

    def _lash_mode(self, P, state, d, y):
        """Mode estimator (``aj_lash_mode``).

        Returns
        -------
        dict
            ``mode``, ``q``, ``n``, ``res``, ``from_``, ``ahat``, ``mhat``:
            the next ``lash_*`` state; ``xh``: the observer state this sample
            uses (replaced where a contact was found or the side became
            unknown: the twist beyond the stop and the measured rate).
        """
        sc = self.tables.scalars
        mode, xh0 = state.lash_mode, state.xh[:, 0]
        sigma = np.where(d >= 0, 1.0, -1.0)
        ahat, mhat = state.lash_ahat, state.lash_mhat
        F00 = P[:, _F0]
        # Side unknown: known once |xh_1| stood beyond |F0_0| lash_side for lash_confirm samples.
        n_unknown = np.where(np.abs(xh0) >= np.abs(F00) * sc.lash_side, state.lash_n + 1.0, 0.0)
        known = n_unknown >= sc.lash_confirm
        m_unknown = np.where(known, np.where(xh0 > 0, 1, -1), LASH_UNKNOWN)
        n_unknown = np.where(known, 0.0, n_unknown)
        # In contact: q from the twist; the gap opens when the twist changes sign
        # while the request asks for the other side.
        side = np.where(mode > 0, 1.0, -1.0)
        anchor = side * ahat + xh0
        m_floor = LASH_MARGIN_FLOOR * sc.lash_margin
        # Clearly twisted: at the stop plus the twist. Near zero twist the
        # drivetrain may be leaving the stop before the twist estimate shows
        # it: follow the measured speed, within mhat of the anchor.
        loose = np.abs(xh0) < np.abs(F00) * sc.lash_side
        q_int = _clip_band(state.lash_q + (0.5 * sc.ts) * (state.y_prev + y), anchor - mhat, anchor + mhat)
        q_contact = np.where(loose, q_int, anchor)
        # Left the stop: the twist predicted for the next sample has changed
        # sign, or the position has moved m_floor into the gap.
        ahead = xh0 + sc.ts * state.xh[:, 1]
        left = (side * ahead < 0) | (side * q_contact < ahat - m_floor)
        opened = left & (side * sigma < 0)
        # In the gap: the position integral, the sample count, the filtered residual.
        q_gap = state.lash_q + (0.5 * sc.ts) * (state.y_prev + y)
        res_gap = state.lash_res + sc.lash_filter * (
            sigma * (state.torque_prev - P[:, _LASH_GAIN] * (y - state.y_prev)) - state.lash_res)
        unknown, gap = mode == LASH_UNKNOWN, mode == 0
        contact = ~unknown & ~gap
        new_mode = np.where(unknown, m_unknown, np.where(contact, np.where(opened, 0, mode), 0))
        q = np.where(unknown, state.lash_q, np.where(contact, q_contact, q_gap))
        n = np.where(unknown, n_unknown, np.where(contact, np.where(opened, 0.0, state.lash_n), state.lash_n + 1.0))
        res = np.where(gap, res_gap, np.where(contact & opened, 0.0, state.lash_res))
        from_ = np.where(contact & opened, mode, state.lash_from)
        # Where the gap is now: does it close?
        in_gap = new_mode == 0
        reach = (2.0 * sc.lash_alpha_max - ahat) + mhat
        det = 0.5 * np.abs(d)
        det = np.where(det > sc.lash_detect, sc.lash_detect, det)
        beyond_pos, beyond_neg = q >= reach, q <= -reach
        beyond = beyond_pos | beyond_neg
        # A contact counts where a stop can be: towards the far stop not
        # before the smallest plausible gap, back towards the start stop not
        # before its margin (elsewhere a small residual is noise; a stall, below, is not).
        frm = np.where(from_ > 0, 1.0, -1.0)
        travelled = ahat - frm * q
        plausible = np.where(sigma * frm < 0, travelled >= 2.0 * sc.lash_alpha_min - m_floor, travelled <= mhat)
        # Anywhere, a stall: LASH_STALL_SHARE of the least torque the law pushes a
        # stalled motor with held back (min(push, lash_gain v_b): it aims at v_b or faster).
        mag = np.abs(d)
        stall = P[:, _LASH_GAIN] * self._lash_vb(P, mag)
        push = self._lash_push(mag, (ahat - sigma * q) > mhat)
        stall = LASH_STALL_SHARE * np.where(push < stall, push, stall)
        found = ~beyond & (res > det) & (plausible | (res > stall))
        timeout = ~beyond & ~found & (n >= sc.lash_timeout)
        hit = np.where(beyond_pos, 1, np.where(beyond_neg, -1, np.where(sigma > 0, 1, -1)))
        close = in_gap & (beyond | found)
        lost = in_gap & timeout
        # Learning from a detected contact at the far stop.
        # The twist beyond the stop: the filtered shaft-torque estimate times
        # F0_0, plus what the drivetrain moved during the filter's lag
        # ((1 - filter) / filter samples at the measured speed).
        lag = ((1.0 - sc.lash_filter) / sc.lash_filter) * sc.ts
        twist = F00 * np.where(res > 0, res, 0.0) + lag * np.where(sigma * y > 0, sigma * y, 0.0)
        err = -0.5 * ((ahat + frm * q) + twist)
        learn = in_gap & found & plausible & (sigma * frm < 0)
        m_max = 2.0 * (sc.lash_alpha_max - sc.lash_alpha_min)
        a_new = _clip_band(ahat + sc.lash_learn * err, sc.lash_alpha_min, sc.lash_alpha_max)
        m_new = _clip_band((1.0 - sc.lash_learn) * mhat + sc.lash_learn * (4.0 * np.abs(err)), m_floor, m_max)
        m_fail = np.where(2.0 * mhat > m_max, m_max, 2.0 * mhat)
        ahat_out = np.where(learn, a_new, ahat)
        mhat_out = np.where(learn, m_new, np.where((close & beyond) | lost | (close & found & ~plausible), m_fail, mhat))
        new_mode = np.where(close, hit, np.where(lost, LASH_UNKNOWN, new_mode))
        n = np.where(lost, 0.0, n)
        # Hand-over: the twist beyond the stop from the shaft-torque estimate, the measured rate.
        twist_hand = np.where(close & found, hit * twist, 0.0)
        handed = close | lost
        xh = np.where(handed[:, None], np.stack([twist_hand, y], axis=1), state.xh)
        return {"mode": new_mode, "q": q, "n": n, "res": res, "from_": from_, "ahat": ahat_out, "mhat": mhat_out,
                "xh": xh, "handed": handed}

    def _lash_law(self, P, state, d, y):
        """Traversal law in the gap (``aj_lash_law``): motor torque, N m; ``state``
        holds this sample's ``lash_q``, ``lash_ahat``, ``lash_mhat``, ``lash_from``."""
        sc = self.tables.scalars
        sigma = np.where(d >= 0, 1.0, -1.0)
        gain = P[:, _LASH_GAIN]
        mh = state.lash_mhat
        dist = state.lash_ahat - sigma * state.lash_q
        v = sigma * y
        mag = np.abs(d)
        vb = self._lash_vb(P, mag)
        h = (LASH_BRAKE_SHARE * sc.lash_torque) / gain
        hh = (0.25 * h) * h
        # The curve ends at v_b LASH_BAND_SLACK floor margins before the band: the
        # braking is over before the earliest expected contact, even with the
        # estimate's error (a stiffness 20 % off biases the twist estimate).
        rad = (vb * vb + h * ((2.0 * (dist - (mh + LASH_BAND_SLACK * (LASH_MARGIN_FLOOR * sc.lash_margin)))) / sc.ts
                              - v)) + hh
        c = np.where(rad > 0, np.sqrt(np.where(rad > 0, rad, 0.0)) - 0.5 * h, vb)
        # Towards the far stop: at most lash_early vb in the early zone, which
        # starts where the smallest plausible gap (or lash_zone margins, as the
        # learnt size tightens) would put the stop, less the estimate's slack.
        far = np.where(sigma > 0, state.lash_from < 0, state.lash_from > 0)
        ve = sc.lash_early * vb
        de = 2.0 * (state.lash_ahat - sc.lash_alpha_min)
        dz = sc.lash_zone * mh
        de = np.where(dz < de, dz, de) + LASH_EARLY_SLACK * (LASH_MARGIN_FLOOR * sc.lash_margin)
        rade = (ve * ve + h * ((2.0 * (dist - de)) / sc.ts - v)) + hh
        ce = np.where((dist > de) & (rade > 0), np.sqrt(np.where(rade > 0, rade, 0.0)) - 0.5 * h, ve)
        c = np.where(far & (ce < c), ce, c)
        outside = dist > mh
        vn = np.where(outside & (c > vb), c, vb)
        push = self._lash_push(mag, outside)
        t = gain * (vn - v)
        t = np.where(~np.isfinite(t), 0.0, np.where(t > push, push, np.where(t < -sc.lash_torque, -sc.lash_torque, t)))
        return np.clip(sigma * t, sc.torque_min, sc.torque_max)

    def _lash_restart(self, P, state, twist, d, d_ff):
        """The feedforward at a hand-over (``aj_lash_restart``): restarted from
        the torque the law just applied, or from the torque whose steady
        twist the drivetrain already has (``xh_1 / F0_0``, when ``F0_0 > 0``)
        if that is further on; never beyond where the feedforward already
        is. The command then takes ``LASH_RESTART_SHARE`` of the step left
        to the feedforward at once."""
        sc = self.tables.scalars
        sigma = np.where(d >= 0, 1.0, -1.0)
        F00 = P[:, _F0]
        base = state.torque_prev
        t_eq = np.where(F00 > 0, twist / np.where(F00 > 0, F00, 1.0), base)
        base = np.where(np.isfinite(t_eq) & (sigma * t_eq > sigma * base), t_eq, base)
        base = np.where(base < sc.torque_min, sc.torque_min, np.where(base > sc.torque_max, sc.torque_max, base))
        restarted = self._feedforward(replace(state, d_ff=base), d)
        restarted = np.where(sigma * restarted > sigma * d_ff, d_ff, restarted)
        return restarted + LASH_RESTART_SHARE * (d_ff - restarted)

    @staticmethod
    def _observer(P, xh, torque, y):
        """Predictor form (Eq. 45): ``A xh + B T + L (y - xh_2)``."""
        innov = y - xh[:, 1]
        x0 = ((P[:, _A] * xh[:, 0] + P[:, _A + 1] * xh[:, 1]) + P[:, _B] * torque) + P[:, _L] * innov
        x1 = ((P[:, _A + 2] * xh[:, 0] + P[:, _A + 3] * xh[:, 1]) + P[:, _B + 1] * torque) + P[:, _L + 1] * innov
        return np.stack([x0, x1], axis=1)

    def _fault_handling(self, P, d, xh_used, new, out):
        """Every fault reaction (``aj_fault_handling``): ``(state, outputs)`` to keep."""
        sc = self.tables.scalars
        fault = (out.flags & FLAG_FAULT) != 0
        finite = np.isfinite(new.d_ff) & np.isfinite(new.xh).all(axis=1)
        if self.controller == "empc_lash":
            finite &= (np.isfinite(new.lash_q) & np.isfinite(new.y_prev) & np.isfinite(new.lash_res)
                       & np.isfinite(new.lash_ahat) & np.isfinite(new.lash_mhat))
        state_bad = ~finite | ((out.flags & FLAG_STATE_RESET) != 0)
        act = fault | state_bad
        if not act.any():
            return new, out
        # With a faulty input the computed next state is discarded anyway; then
        # only a non-finite d_ff or estimate that the reset would keep is a bad state.
        d_ff_ok = np.isfinite(new.d_ff)
        reset = np.where(fault, ~d_ff_ok | ~np.isfinite(xh_used).all(axis=1), True)
        safe0 = min(max(0.0, sc.torque_min), sc.torque_max)
        # d is the limited request: within the limits, or NaN when a faulty
        # request fell back on a non-finite d_ff (the band test sends NaN to safe0).
        d_ff = np.where(act, np.where(d_ff_ok, new.d_ff, np.where(_in_band(d, sc.torque_min, sc.torque_max), d, safe0)),
                        new.d_ff)
        xh_safe = P[:, _F0_BOTH] * d_ff[:, None]
        flags = np.where(act, (out.flags | np.where(reset, FLAG_STATE_RESET, 0)) & ~FLAG_SATURATED, out.flags)
        # The safe state: side unknown (the request says nothing about it), the learnt gap kept when plausible.
        ahat, mhat = self._lash_learnt(new.lash_ahat, new.lash_mhat)
        kept = EcuState(d_ff=d_ff, u_prev=np.where(act, 0.0, new.u_prev),
                        xh=np.where(act[:, None], xh_safe, new.xh), mass=new.mass, gear=new.gear,
                        lash_mode=np.where(act, LASH_UNKNOWN, new.lash_mode), lash_q=np.where(act, 0.0, new.lash_q),
                        y_prev=np.where(act, 0.0, new.y_prev), torque_prev=np.where(act, d_ff, new.torque_prev),
                        lash_from=np.where(act, 0, new.lash_from), lash_n=np.where(act, 0.0, new.lash_n),
                        lash_res=np.where(act, 0.0, new.lash_res), lash_ahat=np.where(act, ahat, new.lash_ahat),
                        lash_mhat=np.where(act, mhat, new.lash_mhat))
        shown = EcuOutput(torque=np.where(act, d_ff, out.torque), d_ff=d_ff, u=np.where(act, 0.0, out.u),
                          xh=np.where((act & reset)[:, None], xh_safe, out.xh), flags=flags)
        return kept, shown

    def step(self, state: EcuState, omega_m, omega_w, request, mass, gear):
        """One sample. Returns ``(EcuOutput, new EcuState)``; ``state`` is not modified."""
        omega_m, omega_w, request, mass, gear = (np.asarray(a, dtype=float) for a in (omega_m, omega_w, request, mass, gear))
        with np.errstate(invalid="ignore", over="ignore"):
            request, mass, gear, fault = self._validate(state, omega_m, omega_w, request, mass, gear)
            flags = np.where(fault, FLAG_FAULT, 0).astype(np.int64)
            d = self._limit_request(request, flags)
            d_ff = self._feedforward(state, d)
            P, m_used, g_used = self._interpolate(mass, gear, flags)
            lash = {"mode": state.lash_mode, "q": state.lash_q, "n": state.lash_n, "res": state.lash_res,
                    "from_": state.lash_from, "ahat": state.lash_ahat, "mhat": state.lash_mhat}
            xh_used, y_prev, torque_prev = state.xh, state.y_prev, state.torque_prev
            if self.controller in self.FEEDBACK:
                y = omega_m / gear - omega_w
                gap = np.zeros(y.shape, dtype=bool)
                if self.controller == "empc_lash":
                    # Skipped with a faulty input, as in C (the fault handling resets it).
                    found = self._lash_mode(P, state, d, y)
                    ok = ~fault
                    lash = {k: np.where(ok, found[k], v) for k, v in lash.items()}
                    xh_used = np.where(ok[:, None], found["xh"], state.xh)
                    gap = ok & (lash["mode"] == 0)
                    # Hand-over: the eMPC starts from the estimate with its filter emptied.
                    handed = ok & found["handed"]
                    u_prev_used = np.where(handed, 0.0, state.u_prev)
                    if handed.any():
                        d_ff = np.where(handed, self._lash_restart(P, state, found["xh"][:, 0], d, d_ff), d_ff)
                else:
                    u_prev_used = state.u_prev
                used = EcuState(d_ff=state.d_ff, u_prev=u_prev_used, xh=xh_used, mass=state.mass, gear=state.gear)
                u = self._control_law(P, d_ff, used, ~fault)
                law_flags = np.zeros_like(flags)
                torque = self._saturate(d_ff, u, law_flags)
                flags |= np.where(gap, 0, law_flags)
                if gap.any():
                    now = EcuState(d_ff=d_ff, u_prev=u, xh=xh_used, mass=m_used, gear=g_used, lash_q=lash["q"],
                                   lash_from=lash["from_"], lash_ahat=lash["ahat"], lash_mhat=lash["mhat"])
                    torque = np.where(gap, self._lash_law(P, now, d, y), torque)
                u = torque - d_ff
                xh_next = self._observer(P, xh_used, torque, y)
                y_prev = y  # every feedback controller, as in C (only empc_lash reads it)
            else:
                u, torque, xh_next = np.zeros_like(d_ff), d_ff, state.xh
            new = EcuState(d_ff=d_ff, u_prev=u, xh=xh_next, mass=m_used, gear=g_used, lash_mode=lash["mode"],
                           lash_q=lash["q"], y_prev=y_prev, torque_prev=torque_prev, lash_from=lash["from_"],
                           lash_n=lash["n"], lash_res=lash["res"], lash_ahat=lash["ahat"], lash_mhat=lash["mhat"])
            out = EcuOutput(torque=torque, d_ff=d_ff, u=u, xh=xh_used, flags=flags)
            new, out = self._fault_handling(P, d, xh_used, new, out)
            new.torque_prev = out.torque
        return out, new
