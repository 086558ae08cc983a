"""The optimal feedforward's law in the C loop (``AJ_FF_LAW`` builds of a ``feedforward.kind:
optimal`` map) against its spec, :class:`firmware_sim.ecu.law_loop.LawLoop` over the whole map.

Oracles: the spec loop (double bit for bit, float within 1e-3 N m), with the hybrid plant in the
loop and faults on every input; the rate-limiter build of the same tables (the law must be what
runs); the bands of ``aj_loop.h`` (``AJ_B_FF_*``) for ``aj_init``'s refusals.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import zlib
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")
pytestmark = needs_gcc

CONTROLLERS = ("ff", "lqr", "empc", "empc_lash")
FLOAT_TOL = 1e-3  # N m
#: empc_lash's command in the gap: the rate limiter's float build differs by as much on the same
#: drives (tests/test_lash.py, FLOAT_TOL_LASH: the float measurement itself moves by more there).
FLOAT_TOL_LASH = 3e-3  # N m


@pytest.fixture(scope="module")
def law_map(default_dataset, tmp_path_factory):
    """``(dataset, {"double": CLibrary, "float": CLibrary}, rate-limiter double CLibrary)``: the built-in
    map with a synthetic law that differs by point and class (tests/law_maps.py; the fitted law of
    ``calib sweep`` runs through the C loop in tests/test_feedforward_map.py)."""
    from codegen.render import render_map
    from firmware_sim.ecu.c_binding import CLibrary
    from law_maps import with_synthetic_law

    root = tmp_path_factory.mktemp("c_law")
    ds = with_synthetic_law(default_dataset)
    files = render_map(ds)
    assert b"#define AJ_FF_LAW 1" in files["aj_record.h"]
    libs = {p: CLibrary(files, ds.name, p, workdir=root) for p in ("double", "float")}
    plain = CLibrary(render_map(ds, law=False), ds.name, "double", workdir=root)
    return ds, libs, plain


def _run(ds, loop, requests, mass, gear, faults):
    """Torque and d_ff per sample of ``loop`` against the hybrid plant; ``faults`` maps a sample to
    (input index, value)."""
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams

    p = PlantParams.from_config(ds.config, mass=mass, gear_ratio=gear)
    plant = HybridPlant(p, ds.config.controller.ts, 4)
    x = plant.settled_state(float(requests[0]), 5.0 / p.r_w)
    state = loop.init(1, float(requests[0]), mass, gear)
    torque, d_ff = [], []
    for k, r in enumerate(requests):
        inputs = [x.omega_m, x.omega_w, np.array([r]), np.array([mass]), np.array([gear])]
        if k in faults:
            j, value = faults[k]
            inputs[j] = np.array([value])
        out, state = loop.step(state, *inputs)
        torque.append(float(out.torque[0]))
        d_ff.append(float(out.d_ff[0]))
        x = plant.step(x, out.torque)
    return np.array(torque), np.array(d_ff)


def _drive(seed, n=700):
    """Requests: steps of every class and reversals (and a request below d_min) every 0.1-1 s;
    faults on every input, about one sample in 60."""
    rng = np.random.default_rng(seed)
    req, r = np.empty(n), 40.0
    for k in range(n):
        if rng.random() < 0.015:
            r = float(rng.choice([-80.0, -20.0, 0.0, 0.5, 5.0, 30.0, 80.0, 150.0, 250.0]))
        req[k] = r
    faults = {int(k): (int(k) % 5, float(rng.choice([math.nan, math.inf, 1e30])))
              for k in np.flatnonzero(rng.random(n) < 1.0 / 60.0)}
    return req, faults


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("mass, gear", [(1800.0, 8.658), (1700.0, 7.9), (2300.0, 8.2)])
def test_c_law_is_the_spec_in_closed_loop(law_map, controller, mass, gear):
    """Double: every torque and d_ff bit for bit the spec's (LawLoop over the whole law map, the grid
    point chosen with the class); float within 1e-3 N m (d_ff always, the torque outside
    empc_lash's gap: FLOAT_TOL_LASH there, as for the rate limiter); and the law is what runs (the rate-limiter
    build of the same tables gives another d_ff)."""
    from firmware_sim.ecu.c_binding import CLoop
    from firmware_sim.ecu.law_loop import LawLoop

    ds, libs, plain = law_map
    req, faults = _drive(zlib.crc32(f"{controller} {mass}".encode()))
    spec = _run(ds, LawLoop(ds.tables(controller), controller, law_map=ds.feedforward_law), req, mass, gear, faults)
    double = _run(ds, CLoop(libs["double"], controller), req, mass, gear, faults)
    single = _run(ds, CLoop(libs["float"], controller), req, mass, gear, faults)
    rate = _run(ds, CLoop(plain, controller), req, mass, gear, faults)
    assert np.array_equal(_bits(double[0]), _bits(spec[0])) and np.array_equal(_bits(double[1]), _bits(spec[1]))
    assert np.abs(single[1] - spec[1]).max() <= FLOAT_TOL  # the law's d_ff
    assert np.abs(single[0] - spec[0]).max() <= (FLOAT_TOL_LASH if controller == "empc_lash" else FLOAT_TOL)
    assert np.abs(rate[1] - spec[1]).max() > 1.0  # N m: the law, not the rate limiter


def test_without_feedback_the_law_build_runs_the_rate_limiter(law_map):
    """Controller none (feedforward only, no feedback, AJ_CTRL_NONE) keeps the rate limiter in the
    AJ_FF_LAW build: torque and d_ff bit for bit the rate limiter's build of the same tables."""
    from firmware_sim.ecu.c_binding import CLoop

    ds, libs, plain = law_map
    req, faults = _drive(5)
    law = _run(ds, CLoop(libs["double"], "none"), req, 1800.0, 8.658, faults)
    rate = _run(ds, CLoop(plain, "none"), req, 1800.0, 8.658, faults)
    assert np.array_equal(_bits(law[0]), _bits(rate[0])) and np.array_equal(_bits(law[1]), _bits(rate[1]))


def test_an_overshooting_law_is_held_within_the_motor_limits(law_map, tmp_path):
    """A law whose taps overshoot (1.5 now, -0.5 eleven samples ago: gain 1) rises above a request inside the limits,
    and stays at the motor's limit, never beyond, for a request at the limit (either sign); the C
    loop's clipped output is the spec's, bit for bit."""
    from codegen.render import render_map
    from firmware_sim.ecu.c_binding import CLibrary, CLoop
    from firmware_sim.ecu.law_loop import LawLoop

    ds, _, _ = law_map
    law = {k: (dict(v) if isinstance(v, dict) else v) for k, v in ds.feedforward_law.items()}
    for fb in ("ff", "lqr", "empc"):
        taps = np.zeros_like(law[fb]["taps"])
        taps[..., 0], taps[..., -1] = 1.5, -0.5
        law[fb]["taps"] = taps
    over = replace(ds, feedforward_law=law)
    lib = CLibrary(render_map(over), over.name, "double", workdir=tmp_path)
    t_min, t_max = float(over.config.motor.torque_min), float(over.config.motor.torque_max)
    for d, bound in ((t_max - 40.0, None), (t_max, t_max), (t_min, t_min)):
        req = np.array([0.0] * 20 + [d] * 200)
        spec = _run(over, LawLoop(over.tables("ff"), "ff", law_map=law), req, 1800.0, 8.658, {})
        c = _run(over, CLoop(lib, "ff"), req, 1800.0, 8.658, {})
        assert np.array_equal(_bits(spec[1]), _bits(c[1])) and np.array_equal(_bits(spec[0]), _bits(c[0]))
        if bound is None:
            assert c[1].max() > d + 5.0  # N m: the taps overshoot the request
        else:
            assert np.abs(c[1]).max() == abs(bound) and (c[1] == bound).sum() > 3


def test_point_is_the_nearest_grid_point_at_the_class_choice(law_map):
    """A one-point LawLoop (the law read at the grid point nearest 1700 kg / 7.9: 1650 kg, 7.5)
    gives the C loop's d_ff while the mass stays nearest that point."""
    from calib.feedforward_map import map_point_laws, nearest_grid_index
    from firmware_sim.ecu.c_binding import CLoop
    from firmware_sim.ecu.law_loop import LawLoop

    ds, libs, _ = law_map
    i, j = nearest_grid_index(ds, 1700.0, 7.9)
    assert (ds.mass_axis[i], ds.gear_axis[j]) == (1650.0, 7.5)
    laws, period = map_point_laws(ds.feedforward_law, "ff", i, j)
    req, _ = _drive(3)
    one = _run(ds, LawLoop(ds.tables("ff"), "ff", laws, period), req, 1700.0, 7.9, {})
    c = _run(ds, CLoop(libs["double"], "ff"), req, 1700.0, 7.9, {})
    assert np.array_equal(_bits(one[1]), _bits(c[1]))


def _bits(x):
    """The float64 bits of ``x`` (signed zeros told apart, which ``np.array_equal`` is not)."""
    return np.asarray(x, dtype=np.float64).view(np.uint64)


@pytest.mark.parametrize("controller", ["ff", "empc"])
def test_signed_zero_requests_give_the_specs_bits(law_map, controller):
    """Found by review: a request switching between 0.0 and -0.0 while the law is settled. The C loop
    repeats its last sum (settled), and so does the spec: the same bits, signs of zero included."""
    from firmware_sim.ecu.c_binding import CLoop
    from firmware_sim.ecu.law_loop import LawLoop

    ds, libs, _ = law_map
    req = np.array([0.0] * 20 + [-0.0] * 20 + [0.0] * 20 + [-0.0, 0.0] * 10 + [30.0] * 30 + [-0.0] * 40)
    spec = _run(ds, LawLoop(ds.tables(controller), controller, law_map=ds.feedforward_law), req, 1800.0, 8.658, {})
    c = _run(ds, CLoop(libs["double"], controller), req, 1800.0, 8.658, {})
    assert np.array_equal(_bits(spec[1]), _bits(c[1])) and np.array_equal(_bits(spec[0]), _bits(c[0]))


def test_simulate_reads_the_law_where_the_ecu_does(law_map):
    """Found by review: with a mass estimate off the scenario's (a sensor model), the law the Python
    engine runs for a map (feedforward_front.fitted_law_loop) is read at the grid point nearest the
    ECU's mass, as the C loop reads it: 2300 kg (nearest 2250) while the scenario's point is 1800 kg."""
    from firmware_sim.ecu.c_binding import CLoop
    from firmware_sim.evaluation.feedforward_front import fitted_law_loop

    ds, libs, _ = law_map
    loop = fitted_law_loop(ds.config, ds, "ff", 1800.0, 8.658)
    assert loop.summary["grid_point"] == {"mass": 1800.0, "gear_ratio": 8.658}
    req, faults = _drive(11)
    spec = _run(ds, loop, req, 2300.0, 8.658, faults)
    c = _run(ds, CLoop(libs["double"], "ff"), req, 2300.0, 8.658, faults)
    assert np.array_equal(_bits(spec[1]), _bits(c[1]))


EDGE = [0.0, -0.0, 5e-324, -5e-324, 1e-310, 1e300, -1e300, math.nan, math.inf, -math.inf]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(controller=st.sampled_from(CONTROLLERS),
       inputs=st.lists(st.tuples(st.one_of(st.floats(-400.0, 400.0), st.sampled_from(EDGE)),
                                 st.one_of(st.floats(-60.0, 60.0), st.sampled_from(EDGE)),
                                 st.one_of(st.floats(-400.0, 400.0), st.sampled_from(EDGE)),
                                 st.one_of(st.floats(1000.0, 3000.0), st.sampled_from(EDGE)),
                                 st.one_of(st.floats(6.0, 10.0), st.sampled_from(EDGE))), min_size=1, max_size=60))
def test_any_input_sequence_is_finite_within_limits_and_the_spec(law_map, controller, inputs):
    """Any inputs (edge values too: 0, -0, denormals, huge, NaN, Inf; masses and gears outside the
    bands): every torque and d_ff finite and within the motor limits, and the double build's the
    spec's bit for bit."""
    from firmware_sim.ecu.c_binding import CLoop
    from firmware_sim.ecu.law_loop import LawLoop

    ds, libs, _ = law_map
    sc = ds.scalars
    loops = [LawLoop(ds.tables(controller), controller, law_map=ds.feedforward_law), CLoop(libs["double"], controller)]
    states = [loop.init(1, 20.0, 1800.0, 8.658) for loop in loops]
    for row in inputs:
        outs = []
        for k, loop in enumerate(loops):
            out, states[k] = loop.step(states[k], *(np.array([v]) for v in row))
            outs.append(out)
        for out in outs:
            assert np.isfinite(out.torque).all() and np.isfinite(out.d_ff).all()
            assert sc.torque_min <= out.torque[0] <= sc.torque_max and sc.torque_min <= out.d_ff[0] <= sc.torque_max
        assert np.array_equal(_bits(outs[0].torque), _bits(outs[1].torque)), row
        assert np.array_equal(_bits(outs[0].d_ff), _bits(outs[1].d_ff)), row


@pytest.mark.parametrize("where, index, value", [
    ("period", 0, 0.0), ("period", 3, math.nan), ("period", 5, 11.0),
    ("slope0", 0, 0.0), ("slope1", 17, math.inf), ("slope0", 4, 1e3),
    ("taps0", 0, math.nan), ("taps1", 100, 2e3), ("taps1", 215, -math.inf),
    ("null", 0, 0.0), ("null_taps", 0, 0.0), ("null_period", 0, 0.0), ("null_slope", 0, 0.0)])
def test_aj_init_refuses_a_law_outside_its_bands(law_map, where, index, value):
    """aj_init refuses (AJ_INIT_EINVAL) a law table value outside AJ_B_FF_* (period 1e-3-10 s, slope
    factor 1e-2-1e2, |tap| <= 1e3; NaN and Inf outside every band) or a missing table; the
    unedited copy is accepted."""
    from calib.map_record import POINT_LEN
    from firmware_sim.ecu.c_binding import FfLaw

    ds, libs, _ = law_map
    lib = libs["double"]
    real = lib.real
    n = ds.mass_axis.size * ds.gear_axis.size
    orig = FfLaw.from_address(lib.maps["empc"].ff_law)
    period = (real * n).from_address(orig.period)
    arrays = {"period": (real * n)(*period)}
    for s in (0, 1):
        arrays[f"slope{s}"] = (real * (3 * n))(*(real * (3 * n)).from_address(orig.slope[s]))
        arrays[f"taps{s}"] = (real * (36 * n))(*(real * (36 * n)).from_address(orig.taps[s]))

    def accepted(edit):
        law = FfLaw(ctypes.addressof(arrays["period"]),
                   (ctypes.c_void_p * 2)(ctypes.addressof(arrays["slope0"]), ctypes.addressof(arrays["slope1"])),
                   (ctypes.c_void_p * 2)(ctypes.addressof(arrays["taps0"]), ctypes.addressof(arrays["taps1"])))
        m = lib.Map.from_buffer_copy(lib.maps["empc"])
        arrays["points"] = (real * (m.n_mass * m.n_gear * POINT_LEN))()  # its own RAM records (aj_init packs them)
        m.points = ctypes.cast(arrays["points"], ctypes.POINTER(real))
        if edit:
            if where == "null":
                m.ff_law = None
            elif where == "null_taps":
                law.taps[1] = None
            elif where == "null_period":
                law.period = None
            elif where == "null_slope":
                law.slope[0] = None
            else:
                arrays[where][index] = value
        m.ff_law = None if (edit and where == "null") else ctypes.addressof(law)
        ctx = lib.Ctx()
        return lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(m), 2, 0.0, 1800.0, 8.658, 0)

    assert accepted(False) == 0
    assert accepted(True) == -1
