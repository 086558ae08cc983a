"""Invariants of the ECU loop over the whole input space (docs/safety.md).

Hypothesis draws input sequences, init/reset arguments and the controller;
every input takes any float (NaN, +-Inf included), edge values (0, -0,
denormals, the smallest normals, +-1e-20, +-1e30, +-FLT_MAX, beyond
FLT_MAX) or values just inside and just outside its limit. For the Python
spec and both C builds, after every sample:

* every output (torque, d_ff, u, xh) is finite; torque and d_ff lie within
  the motor limits;
* AJ_FLAG_FAULT is set exactly when the rule (written independently here, in
  the build's precision) says an input is non-finite or implausible;
* no state value is non-finite, and no state reset was ever needed;
* the double build equals the spec bit for bit; the float build stays within
  1e-3 N m of the spec fed the same float32 inputs.
Recovery: after a fault burst of 1..50 samples in closed loop with the plant,
the command is back within RECOVERY_TOL of the clean run RECOVERY_TIME after
the burst.
"""

import ctypes
import math
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings, strategies as st

from calib.map_bands import GAP_TIME_MAX, SCALAR_BANDS
from calib.map_record import POINT_LEN, RECORD_FIELDS
from firmware_sim.ecu.c_binding import CLoop
from map_copy import record_values, set_record_value, writable_map
from firmware_sim.vehicle.plant import HybridPlant, PlantParams
from firmware_sim.ecu.spec_loop import FLAG_FAULT, FLAG_STATE_RESET, MAX_MOTOR_SPEED, MAX_WHEEL_SPEED, SpecLoop

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

FLT_MAX = float(np.finfo(np.float32).max)
EDGES = [0.0, -0.0, 5e-324, 1e-40, -1e-40, 1.1754943508222875e-38, 2.2250738585072014e-308, 1e-20, -1e-20,
         1e30, -1e30, FLT_MAX, -FLT_MAX, 1e39, -1e39, 1.7976931348623157e308, math.nan, math.inf, -math.inf,
         -1.0, -8.658, -1800.0]


@pytest.fixture(scope="module")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="module")
def libs(default_libs):
    return default_libs


def _around(x):
    """x and its neighbours in double and in float32."""
    with np.errstate(over="ignore"):
        f = np.float32(x)
        return [x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf),
                float(np.nextafter(f, np.float32(np.inf))), float(np.nextafter(f, np.float32(-np.inf)))]


def _value(typical, limits):
    edges = EDGES + [v for lim in limits for v in _around(lim)]
    return st.one_of(st.floats(*typical), st.floats(*typical), st.sampled_from(edges),
                     st.floats(allow_nan=True, allow_infinity=True))


def _strategies(dataset):
    s = dataset.scalars
    return {
        "omega_m": _value((-3500.0, 3500.0), [MAX_MOTOR_SPEED, -MAX_MOTOR_SPEED]),
        "omega_w": _value((-600.0, 600.0), [MAX_WHEEL_SPEED, -MAX_WHEEL_SPEED]),
        "request": _value((-300.0, 300.0), [s.torque_min, s.torque_max]),
        "mass": _value((1000.0, 5000.0), [s.mass_min, s.mass_max, 1650.0, 3150.0]),
        "gear": _value((4.0, 19.0), [s.gear_min, s.gear_max, 6.5, 12.0]),
    }


def _rule_fault(row, s, precision):
    """The input-validation rule, written out: fault unless |omega_m| <= 3000,
    |omega_w| <= 500, request finite, mass and gear within their bands."""
    with np.errstate(over="ignore"):
        cast = (lambda x: float(np.float32(x))) if precision == "float" else float
        om, ow, req, m, g = (cast(x) for x in row)
        mmin, mmax, gmin, gmax = (cast(x) for x in (s.mass_min, s.mass_max, s.gear_min, s.gear_max))
    ok = abs(om) <= 3000.0 and abs(ow) <= 500.0 and math.isfinite(req) and mmin <= m <= mmax and gmin <= g <= gmax
    return not ok


def _run(loop, lib, init, rows, reset_at, reset_args):
    """Outputs (n, 5), flags (n,) and state (n, 4) after every sample."""
    state = loop.init(1, *init)
    outs, flags, states = [], [], []
    for k, row in enumerate(rows):
        if k == reset_at:
            if lib is None:
                state = loop.init(1, *reset_args)
            else:
                lib.lib.aj_reset(ctypes.byref(state[0]), *reset_args)
        out, state = loop.step(state, *([v] for v in row))
        snap = state if lib is None else loop.snapshot(state)
        outs.append([out.torque[0], out.d_ff[0], out.u[0], out.xh[0, 0], out.xh[0, 1]])
        flags.append(int(out.flags[0]))
        states.append([snap.d_ff[0], snap.u_prev[0], snap.xh[0, 0], snap.xh[0, 1], snap.mass[0], snap.gear[0],
                       snap.lash_mode[0], snap.lash_q[0], snap.y_prev[0], snap.torque_prev[0], snap.lash_from[0],
                       snap.lash_n[0], snap.lash_res[0], snap.lash_ahat[0], snap.lash_mhat[0]])
    return np.array(outs), np.array(flags), np.array(states)


def _f32(x):
    with np.errstate(over="ignore"):
        return float(np.float32(x))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(data=st.data())
def test_invariants_over_the_input_space(dataset, libs, data):
    strat = _strategies(dataset)
    s = dataset.scalars
    controller = data.draw(st.sampled_from(["none", "ff", "lqr", "empc", "empc_lash"]), "controller")
    arg = st.tuples(strat["request"], strat["mass"], strat["gear"])
    init = data.draw(arg, "init")
    rows = data.draw(st.lists(st.tuples(*strat.values()), min_size=1, max_size=25), "rows")
    reset_at = data.draw(st.integers(-1, len(rows) - 1), "reset_at")
    reset_args = data.draw(arg, "reset")
    tables = dataset.tables(controller)
    runs = {"python": _run(SpecLoop(tables, controller), None, init, rows, reset_at, reset_args)}
    for p in ("double", "float"):
        runs[p] = _run(CLoop(libs[p], controller), libs[p], init, rows, reset_at, reset_args)
    f32 = lambda seq: tuple(_f32(v) for v in seq)  # noqa: E731
    runs["python_f32"] = _run(SpecLoop(tables, controller), None, f32(init), [f32(r) for r in rows], reset_at,
                              f32(reset_args))
    for name in ("python", "double", "float"):
        outs, flags, states = runs[name]
        assert np.all(np.isfinite(outs)), name
        assert np.all(np.isfinite(states)), name
        for col in (0, 1):
            assert np.all((outs[:, col] >= s.torque_min) & (outs[:, col] <= s.torque_max)), name
        expected = [_rule_fault(r, s, "float" if name == "float" else "double") for r in rows]
        assert [bool(f & FLAG_FAULT) for f in flags] == expected, name
        assert not any(f & FLAG_STATE_RESET for f in flags), name
        mode, q, side, n_count, ahat, mhat = (states[:, j] for j in (6, 7, 10, 11, 13, 14))
        # Modes: -1 / +1 in contact on that side, 0 in the gap, 2 side unknown.
        assert np.all(np.isin(mode, (-1, 0, 1, 2))) and np.all(np.isin(side, (-1, 0, 1))), name
        # The learnt gap stays in the plausible band; the learnt margin is >= 0.
        assert np.all((ahat >= s.lash_alpha_min) & (ahat <= s.lash_alpha_max)) and np.all(mhat >= 0), name
        # In the gap the estimate lies within the reach bound (beyond it the
        # gap has closed) and the phase is shorter than the time-out; an
        # unknown side is decided within lash_confirm samples of evidence.
        gap = mode == 0
        assert np.all(np.abs(q[gap]) < 2 * s.lash_alpha_max - ahat[gap] + mhat[gap] + 1e-6), name
        assert np.all(n_count[gap] < s.lash_timeout) and np.all(n_count[mode == 2] < s.lash_confirm), name
    for a, b in zip(runs["python"], runs["double"]):
        np.testing.assert_array_equal(a, b)  # bit for bit (-0 == +0)
    ref, got = runs["python_f32"], runs["float"]
    # Same decisions (a band limit rounds differently in float32; so may a mode switch of empc_lash).
    if np.array_equal(ref[1], got[1]) and np.array_equal(ref[2][:, 6], got[2][:, 6]):
        tol = 1e-3
        if controller == "empc_lash":
            # The traversal law's deadbeat gain (< 200 N m s/rad) times a few
            # float32 ulps of the measured speed terms.
            with np.errstate(all="ignore"):
                terms = np.abs(np.array([r[0] for r in rows]) / np.array([r[4] for r in rows]))
                terms += np.abs(np.array([r[1] for r in rows]))
            speed = float(np.max(np.where(np.isfinite(terms), terms, 0.0)))
            tol += 200.0 * 8 * 2.0 ** -24 * speed
        assert np.abs(ref[0][:, :3] - got[0][:, :3]).max() <= tol


#: The record's band per value, in v[] order (calib.map_record's field table).
_POINT_BANDS = [f.bounds for f in RECORD_FIELDS for _ in range(f.length)]
#: Band edges and their neighbours in both precisions, for every scalar.
_BAND_EDGES = sorted({v for lo_hi in SCALAR_BANDS.values() for lim in lo_hi for v in _around(lim)})


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(map_field=st.sampled_from([*SCALAR_BANDS, "mass_axis", "gear_axis", "tables"]),
       value=st.sampled_from(EDGES + _BAND_EDGES + [250.0, -250.0, 8.658, 1800.0, 6.5, 12.0, 1e-3, 0.06, 1e37]),
       index=st.integers(0, 10), ctrl=st.integers(0, 4), options=st.integers(0, 3),
       request=st.sampled_from(EDGES), mass=st.sampled_from(EDGES + [1800.0]), gear=st.sampled_from(EDGES + [8.0]))
def test_aj_init_accepts_exactly_the_usable_maps(libs, map_field, value, index, ctrl, options, request, mass, gear):
    """aj_init against the usability rule written out here (every scalar in
    its band, the relations, the axes, every table value in its band);
    accepted, the state is finite and the tables are packed into the map's
    RAM records."""
    lib = libs["double"]
    m, arrays = writable_map(lib)
    n_m, n_g = m.n_mass, m.n_gear
    mass_axis, gear_axis = arrays["mass_axis"], arrays["gear_axis"]
    if map_field in ("mass_axis", "gear_axis"):
        arr = mass_axis if map_field == "mass_axis" else gear_axis
        arr[index % len(arr)] = value
    elif map_field == "tables":
        set_record_value(arrays, (index * 37) % (n_m * n_g * POINT_LEN), value)
    else:
        setattr(m, map_field, value)
    values = record_values(arrays)

    def axis_ok(a, lo, hi):
        return all(lo <= v <= hi for v in a) and all(y > x for x, y in zip(a, a[1:]))

    usable = (all(lo <= getattr(m, key) <= hi for key, (lo, hi) in SCALAR_BANDS.items())
              and m.torque_min < m.torque_max and m.mass_min < m.mass_max and m.gear_min < m.gear_max
              and m.lash_alpha_min <= m.lash_alpha <= m.lash_alpha_max
              and m.lash_margin <= 2 * (m.lash_alpha_max - m.lash_alpha_min)
              and m.lash_timeout * m.ts <= GAP_TIME_MAX
              and axis_ok(list(mass_axis), m.mass_min, m.mass_max) and axis_ok(list(gear_axis), m.gear_min, m.gear_max)
              and all(_POINT_BANDS[k % POINT_LEN][0] <= v <= _POINT_BANDS[k % POINT_LEN][1]
                      for k, v in enumerate(values)))
    expected = 0 if usable and ctrl <= 3 and options <= 1 else -1
    ctx = lib.Ctx()
    rc = lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(m), ctrl, request, mass, gear, options)
    assert rc == expected
    # Accepted, the RAM records are the tables packed bit for bit (padding 0);
    # refused, they are untouched (the copy starts as zeros).
    packed = np.array(values if rc == 0 else [0.0] * len(values), dtype=np.float64).tobytes()
    assert bytes(arrays["points"]) == packed
    if rc == 0:
        state = [ctx.d_ff, ctx.u_prev, ctx.xh[0], ctx.xh[1], ctx.mass, ctx.gear]
        assert all(math.isfinite(v) for v in state) and m.torque_min <= ctx.d_ff <= m.torque_max
        lib.lib.aj_reset(ctypes.byref(ctx), request, mass, gear)
        assert all(math.isfinite(v) for v in [ctx.d_ff, ctx.u_prev, ctx.xh[0], ctx.xh[1], ctx.mass, ctx.gear])
    lib.lib.aj_reset(None, request, mass, gear)  # ignored


#: Recovery bound: within RECOVERY_TOL of the clean run RECOVERY_TIME after the
#: burst, and from then on. Measured by `python bench/recovery_bound.py` (6000
#: random bursts of 1..50 samples per controller, half of the requests near
#: 0 N m): worst eMPC difference 1.34 N m after 2 s (7 cases, every one with the
#: request ending within 1 N m of zero, where the drivetrain floats in the
#: backlash gap and the two runs cross it at different times), 0.88 N m after
#: 2.5 s, 0.62 N m after 3 s; LQR 0.39 N m after 2 s; FF 0.
RECOVERY_TOL, RECOVERY_TIME = 1.0, 3.0
#: How long after RECOVERY_TIME the test keeps checking, s.
RECOVERY_HOLD = 1.0


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.filter_too_much])
# Found by hypothesis at a 2 s bound: 1.15 N m 2.0 s after the burst (0.001 N m at 2.5 s).
@example(controller="empc", engine="python", r0=-54.0, r1=0.0, k_step=0, k0=7, length=30, field=0, bad=math.nan)
@given(controller=st.sampled_from(["ff", "lqr", "empc", "empc_lash"]), engine=st.sampled_from(["python", "float"]),
       r0=st.floats(-100.0, 200.0), r1=st.floats(-100.0, 200.0), k_step=st.integers(0, 100),
       k0=st.integers(0, 100), length=st.integers(1, 50), field=st.integers(0, 4),
       bad=st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-40, 1e30, -5.0]))
def test_recovery_after_fault_bursts(default_config, dataset, libs, controller, engine, r0, r1, k_step, k0, length,
                                     field, bad):
    row = [8.658 * 20.0, 20.0, 50.0, 1800.0, 8.658]
    row[field] = bad
    assume(_rule_fault(row, dataset.scalars, "double"))  # a fault burst, not just another valid input
    params = PlantParams.from_config(default_config, mass=1800.0, gear_ratio=8.658)
    ts = default_config.controller.ts
    n = k0 + length + int(round((RECOVERY_TIME + RECOVERY_HOLD) / ts))

    def run(burst):
        loop = SpecLoop(dataset.tables(controller), controller) if engine == "python" else CLoop(libs[engine],
                                                                                                 controller)
        plant = HybridPlant(params, ts, 4)
        x = plant.settled_state(r0, 5.0 / params.r_w)
        e = loop.init(1, r0, 1800.0, 8.658)
        cmd, flags = [], []
        for k in range(n):
            inputs = [x.omega_m, x.omega_w, np.array([r0 if k < k_step else r1]), np.array([1800.0]),
                      np.array([8.658])]
            if burst and k0 <= k < k0 + length:
                inputs[field] = np.array([bad])
            out, e = loop.step(e, *inputs)
            cmd.append(out.torque[0])
            flags.append(int(out.flags[0]))
            x = plant.step(x, out.torque)
        return np.array(cmd), np.array(flags)

    clean, _ = run(False)
    cmd, flags = run(True)
    assert np.all(np.isfinite(cmd))
    after = k0 + length + int(round(RECOVERY_TIME / ts))
    assert np.abs(cmd[after:] - clean[after:]).max() <= RECOVERY_TOL
    assert not (flags[k0 + length:] & FLAG_FAULT).any()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), precision=st.sampled_from(["float", "double"]),
       controller=st.sampled_from(["none", "ff", "lqr", "empc", "empc_lash"]))
def test_batch_step_equals_single_steps(dataset, libs, data, precision, controller):
    """``CLoop.step`` steps n vehicles in one C call (``aj_sim_step_batch``);
    every output bit and every context byte equals n calls of ``aj_step``
    through ctypes, on any inputs (each vehicle its own row of any values)."""
    strat = _strategies(dataset)
    n = data.draw(st.integers(1, 6), "n")
    init = data.draw(st.tuples(strat["request"], strat["mass"], strat["gear"]), "init")
    rows = data.draw(st.lists(st.lists(st.tuples(*strat.values()), min_size=n, max_size=n), min_size=1,
                              max_size=8), "rows")
    lib = libs[precision]
    loop = CLoop(lib, controller)
    batch, single = loop.init(n, *init), loop.init(n, *init)
    inp, out = lib.Inputs(), lib.Outputs()
    for sample in rows:
        result, batch = loop.step(batch, *(np.array(col) for col in zip(*sample)))
        for v, row in enumerate(sample):
            inp.omega_m, inp.omega_w, inp.request, inp.mass, inp.gear = row
            lib.lib.aj_step(ctypes.byref(single[v]), ctypes.byref(inp), ctypes.byref(out))
            got = [result.torque[v], result.d_ff[v], result.u[v], result.xh[v, 0], result.xh[v, 1]]
            want = [out.torque, out.d_ff, out.u, out.xh[0], out.xh[1]]
            assert np.array_equal(np.array(got).view(np.int64), np.array(want, dtype=float).view(np.int64))
            assert int(result.flags[v]) == out.flags
        assert bytes(batch) == bytes(single)
