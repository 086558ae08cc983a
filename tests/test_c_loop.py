"""C99 ECU loop back-to-back against the Python float64 spec loop (SpecLoop).

Tolerances: the double build runs the same operations in the same order as
the reference, so outputs agree to rounding; 1e-9 N m leaves room for
``sqrt`` and the libm. The float build stores the tables as float32 and
computes in float32 (eps 6e-8): on torques of a few hundred N m, with gains
of order 10-300 applied to estimates of order 0.1, rounding stays near
1e-4 N m; 1e-3 N m is the bound asserted.
"""

import shutil

import numpy as np
import pytest

from calib.design import design_point
from codegen.render import render_map
from firmware_sim.ecu.build import c_sources, compile_object, stage_sources
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.c_binding import CLoop, _structs
from firmware_sim.ecu.ecu_loop import EcuLoop
from firmware_sim.ecu.spec_loop import (FLAG_FAULT, FLAG_GEAR_CLIPPED, FLAG_MASS_CLIPPED, FLAG_REQUEST_CLIPPED,
                                  SpecLoop)
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.scenario import load_scenario

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")
TOL = {"float": 1e-3, "double": 1e-9}


@pytest.fixture(scope="module")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="module")
def libs(default_libs):
    return default_libs


@pytest.mark.parametrize("precision", ["float", "double"])
def test_sources_compile_as_plain_objects(dataset, tmp_path, precision):
    folder = stage_sources(render_map(dataset), tmp_path)
    for src in ("aj_loop.c", "thesis_van.c"):
        assert compile_object(src, folder, precision).stat().st_size > 0


def test_only_allowed_headers_and_no_heap():
    text = c_sources()["aj_loop.c"].decode() + c_sources()["aj_loop.h"].decode()
    includes = {line.split()[1] for line in text.splitlines() if line.startswith("#include")}
    assert includes <= {"<stddef.h>", "<stdint.h>", "<math.h>", '"aj_map.h"', '"aj_loop.h"'}
    for banned in ("malloc", "calloc", "free(", "alloca", "printf"):
        assert banned not in text


def test_struct_layout_is_checked(libs):
    import ctypes

    lib = libs["float"]
    with pytest.raises(RuntimeError, match="struct layout mismatch"):
        lib._check_abi(_structs(ctypes.c_double), ctypes.c_double)  # a binding for the double build
    lib._check_abi(_structs(ctypes.c_float), ctypes.c_float)


def test_abi_info_beyond_the_table_is_zero(libs):
    """aj_abi_info(k) for k >= aj_abi_count() returns 0 (no read past the table)."""
    for lib in libs.values():
        n = lib.lib.aj_abi_count()
        assert n == 47 and lib.lib.aj_abi_info(0) == 6 and lib.lib.aj_abi_info(n - 1) != 0
        assert [lib.lib.aj_abi_info(k) for k in (n, n + 1, 1000, 0x7FFFFFFF, 0xFFFFFFFF)] == [0] * 5


def _replay(loop, inputs, init):
    state = loop.init(1, *init)
    rows = []
    for omega_m, omega_w, request, mass, gear in inputs:
        out, state = loop.step(state, [omega_m], [omega_w], [request], [mass], [gear])
        rows.append([out.torque[0], out.d_ff[0], out.u[0], out.xh[0, 0], out.xh[0, 1], out.flags[0]])
    return np.array(rows)


def _compare(ref, got, tol, what):
    for col, name in enumerate(("torque", "d_ff", "u")):
        err = np.abs(ref[:, col] - got[:, col])
        assert err.max() <= tol, f"{what}: {name} differs by {err.max():.3g} N m at step {err.argmax()}"
    np.testing.assert_array_equal(ref[:, 5], got[:, 5], err_msg=f"{what}: flags")


def _recorded_inputs(default_config, dataset, controller):
    sc = load_scenario("thesis")
    res = simulate(sc, SpecLoop(dataset.tables(controller), controller), scenario_plant(default_config, sc))
    sub = res.plant.substeps
    k = np.arange(int(round(sc.duration / default_config.controller.ts))) * sub
    s = res.signals
    return np.column_stack([s["omega_m"][k, 0], s["omega_w"][k, 0], s["request"][k, 0],
                            np.full(k.size, 1800.0), np.full(k.size, 8.658)])


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("controller", ["none", "ff", "lqr", "empc", "empc_lash"])
def test_replay_of_thesis_scenario(default_config, dataset, libs, precision, controller):
    inputs = _recorded_inputs(default_config, dataset, controller)
    init = (10.0, 1800.0, 8.658)
    ref = _replay(SpecLoop(dataset.tables(controller), controller), inputs, init)
    got = _replay(CLoop(libs[precision], controller), inputs, init)
    # empc_lash's traversal law multiplies the float rounding of the speeds by
    # its deadbeat gain i J_m / ts (95-175 N m s/rad), and an open-loop replay
    # integrates it without feedback (closed loop: tests/test_lash.py).
    tol = 1e-2 if (controller, precision) == ("empc_lash", "float") else TOL[precision]
    _compare(ref, got, tol, f"{controller}/{precision}")
    assert np.abs(ref[:, 0]).max() > 150  # the replay did exercise big requests


def _random_inputs(seed, n=3000):
    """Steps and ramps on every input; mass and gear wander across and beyond the axes."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)

    def steps_and_ramps(lo, hi, n_seg):
        knots = np.sort(rng.choice(n, n_seg, replace=False))
        vals = rng.uniform(lo, hi, n_seg + 2)
        out = np.empty(n)
        prev = 0
        for j, kk in enumerate(list(knots) + [n]):
            if rng.random() < 0.5:
                out[prev:kk] = vals[j]
            else:
                out[prev:kk] = np.linspace(vals[j], vals[j + 1], kk - prev)
            prev = kk
        return out

    omega_w = 20.0 + 5.0 * np.sin(t / 300.0)
    gear = steps_and_ramps(5.5, 13.0, 12)
    omega_m = gear * omega_w + steps_and_ramps(-2.0, 2.0, 40)
    request = steps_and_ramps(-300.0, 300.0, 30)
    mass = steps_and_ramps(1400.0, 3500.0, 12)
    # Exact breakpoints and axis ends too.
    mass[100:150], gear[100:150] = 1650.0, 6.5
    mass[150:200], gear[150:200] = 3150.0, 12.0
    mass[200:250], gear[200:250] = 2400.0, 8.658
    return np.column_stack([omega_m, omega_w, request, mass, gear])


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("controller", ["ff", "lqr", "empc", "empc_lash"])
@pytest.mark.parametrize("seed", [1, 2])
def test_replay_of_random_sequences(dataset, libs, precision, controller, seed):
    inputs = _random_inputs(seed)
    init = (0.0, 2000.0, 8.0)
    ref = _replay(SpecLoop(dataset.tables(controller), controller), inputs, init)
    got = _replay(CLoop(libs[precision], controller), inputs, init)
    # In the gap empc_lash's law multiplies the speed error by its deadbeat
    # gain i J_m / ts (95-175 N m per rad/s): the float32 rounding of the
    # measured speeds (ulp ~1.5e-5 rad/s at 160 rad/s), integrated open loop
    # over these replays, gives up to 7.4e-3 N m. In closed loop it stays
    # below 1e-3 (tests/test_lash.py).
    tol = 1e-2 if (controller, precision) == ("empc_lash", "float") else TOL[precision]
    _compare(ref, got, tol, f"random {seed} {controller}/{precision}")
    flags = ref[:, 5].astype(int)
    assert (flags & FLAG_MASS_CLIPPED).any() and (flags & FLAG_GEAR_CLIPPED).any()
    assert (flags & FLAG_REQUEST_CLIPPED).any() and not (flags & FLAG_FAULT).any()


@pytest.mark.parametrize("a,b", [(0, 0), (3, 2), (9, 4)])
def test_cell_centre_uses_the_mean_of_the_four_corners(dataset, libs, a, b):
    """At a cell centre bilinear interpolation is the corner mean: check the
    double build's control law and observer update against gains averaged
    here from the sidecar arrays, independently of either loop's code."""
    mass = 0.5 * (dataset.mass_axis[a] + dataset.mass_axis[a + 1])
    gear = 0.5 * (dataset.gear_axis[b] + dataset.gear_axis[b + 1])

    def mean(key):
        t = np.asarray(getattr(dataset, key), dtype=float)
        return 0.25 * (t[a, b] + t[a + 1, b] + t[a, b + 1] + t[a + 1, b + 1])

    K, F0, g, A, B, L = mean("K"), mean("F0"), 1 + mean("gamma"), mean("A"), mean("B"), mean("L")
    loop = CLoop(libs["double"], "empc")
    state = loop.init(1, 50.0, mass, gear)
    d_ff, xh0 = 50.0, F0 * 50.0  # settled: xh = F0 d
    # Tolerances relative to the vector's size: the twist-rate component of a
    # settled state is a rounding residue (~1e-19), so an elementwise rtol
    # would compare noise with noise.
    np.testing.assert_allclose(loop.snapshot(state).xh[0], xh0, rtol=0, atol=1e-12 * np.abs(xh0).max())
    y = 0.3
    out, state = loop.step(state, [gear * (20.0 + y)], [20.0], [50.0], [mass], [gear])
    assert out.d_ff[0] == d_ff and out.u[0] == pytest.approx(0.0, abs=1e-9)  # zero error, zero history
    xh1 = A @ xh0 + B * out.torque[0] + L * (y - xh0[1])
    np.testing.assert_allclose(loop.snapshot(state).xh[0], xh1, rtol=0, atol=1e-10 * np.abs(xh1).max())
    out, _ = loop.step(state, [gear * 20.0], [20.0], [50.0], [mass], [gear])
    u = K @ (F0 * d_ff - xh1) + g * 0.0
    assert out.u[0] == pytest.approx(u, rel=1e-9, abs=1e-9) and abs(u) > 1e-3


def test_closed_loop_metrics_agree(default_config, dataset, libs):
    """C loop (float build) + Python plant vs Python loop + plant: every metric within 1 %."""
    sc = load_scenario("thesis")
    hz = float(design_point(default_config).shuffle_hz)
    for controller in ("lqr", "empc", "empc_lash"):
        tables = dataset.tables(controller)
        py = event_metrics(simulate(sc, SpecLoop(tables, controller), scenario_plant(default_config, sc)), sc, hz)
        c = event_metrics(simulate(sc, CLoop(libs["float"], controller), scenario_plant(default_config, sc)), sc, hz)
        for ev in py:
            for name, ref in py[ev].items():
                got = c[ev][name]
                assert (ref is None) == (got is None), (controller, ev, name)
                if ref is not None:
                    # 1 % relative; sampled times may move by one 2.5 ms log step; the
                    # settled torque's spread is float rounding (1e-6 N m) against 0.
                    absolute = 0.0026 if "time" in name else (1e-3 if name == "torque_ripple" else 1e-6)
                    assert got == pytest.approx(ref, rel=0.01, abs=absolute), (controller, ev, name, ref, got)


BAD = [np.nan, np.inf, -np.inf, 1e30, -1e30]


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("controller", ["empc", "empc_lash"])
@pytest.mark.parametrize("field", range(5), ids=["omega_m", "omega_w", "request", "mass", "gear"])
def test_faults_give_finite_limited_torque_and_recover(dataset, libs, precision, controller, field):
    t = dataset.tables(controller)
    good = np.array([8.658 * 20.0, 20.0, 120.0, 1800.0, 8.658])
    seq = [good] * 20
    for bad in BAD:
        row = good.copy()
        row[field] = bad
        seq += [row] * 3 + [good] * 30
    seq = np.array(seq)
    init = (120.0, 1800.0, 8.658)
    got = _replay(CLoop(libs[precision], controller), seq, init)
    ref = _replay(SpecLoop(t, controller), seq, init)
    assert np.all(np.isfinite(got[:, :5]))
    assert np.all((got[:, 0] >= t.scalars.torque_min) & (got[:, 0] <= t.scalars.torque_max))
    flags = got[:, 5].astype(int)
    faulty = ~np.all(seq == good, axis=1)
    expected = FLAG_FAULT  # a non-finite or implausible value on any input
    for k in np.nonzero(faulty)[0]:
        v = seq[k, field]
        if np.isfinite(v) and field == 2:
            assert flags[k] & FLAG_REQUEST_CLIPPED and not flags[k] & FLAG_FAULT
        else:  # +-1e30 kg or gear ratio is implausible, not a value to clip
            assert flags[k] & expected
            assert got[k, 0] == pytest.approx(got[k, 1], abs=1e-6)  # the rate-limited request alone
    # Recovered: after each fault the loop is back to fault-free operation.
    assert flags[-1] == 0 and not (flags[~faulty] & FLAG_FAULT).any()
    np.testing.assert_array_equal(flags, ref[:, 5].astype(int))
    assert np.abs(got[:, 0] - ref[:, 0]).max() <= TOL[precision]


def test_init_rejects_bad_arguments(libs):
    import ctypes

    lib = libs["float"]
    ctx = lib.Ctx()
    assert lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(lib.maps["empc"]), 7, 0.0, 1800.0, 8.658, 0) == -1
    assert lib.lib.aj_init(None, ctypes.byref(lib.maps["empc"]), 2, 0.0, 1800.0, 8.658, 0) == -1
    assert lib.lib.aj_init(ctypes.byref(ctx), None, 2, 0.0, 1800.0, 8.658, 0) == -1


def test_reset_resettles_like_init(libs):
    import ctypes

    lib = libs["double"]
    loop = CLoop(lib, "empc")
    state = loop.init(1, 40.0, 2400.0, 9.5)
    fresh = loop.snapshot(state)
    assert isinstance(loop, EcuLoop)
    loop.step(state, [9.5 * 21.0], [20.0], [150.0], [2400.0], [9.5])  # returns the next state ...
    for f in ("d_ff", "u_prev", "xh"):  # ... and leaves its argument as it was
        np.testing.assert_array_equal(getattr(loop.snapshot(state), f), getattr(fresh, f), err_msg=f)
    for k in range(50):
        _, state = loop.step(state, [9.5 * 20.0 + 0.3 * np.sin(k)], [20.0], [150.0], [2400.0], [9.5])
    moved = loop.snapshot(state)
    assert not np.allclose(moved.xh, fresh.xh)
    lib.lib.aj_reset(ctypes.byref(state[0]), 40.0, 2400.0, 9.5)
    again = loop.snapshot(state)
    for f in ("d_ff", "u_prev", "xh", "mass", "gear"):
        np.testing.assert_array_equal(getattr(again, f), getattr(fresh, f), err_msg=f)
