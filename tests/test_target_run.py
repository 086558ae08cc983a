"""The cross-built loop running on an emulated Cortex-M4F, against the x86-64 build.

The target ELF (arm-none-eabi-gcc -Os, hard-float) runs in the Unicorn
emulator (firmware_sim/ecu/arm_emulator.py); the x86-64 float build of the SAME
sources (gcc -O2, through ctypes) is the oracle. Both are IEEE-754 binary32
with round-to-nearest and no contraction, so every output must have the
same bit pattern: compared as uint32, not within a tolerance.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calib.design import design_point
from codegen.render import render_map
from conftest import record_figure, require_tool
from firmware_sim.ecu.build import c_sources
from firmware_sim.ecu.c_binding import CLoop
from firmware_sim.ecu.cross_build import cross_build
from firmware_sim.closed_loop.metrics import event_metrics
from firmware_sim.vehicle.scenario import load_scenario
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.spec_loop import FLAG_FAULT, FLAG_GEAR_CLIPPED, FLAG_MASS_CLIPPED, SpecLoop

pytest.importorskip("unicorn", reason="pip install '.[test]' installs the emulator")
from firmware_sim.ecu.arm_emulator import ArmLoop, ArmTarget  # noqa: E402

INIT = (10.0, 1800.0, 8.658)


@pytest.fixture(scope="module")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="module")
def target_build(dataset, tmp_path_factory):
    require_tool("arm-none-eabi-gcc", "the Cortex-M4F cross build (gcc-arm-none-eabi, libnewlib-arm-none-eabi)")
    return cross_build({**render_map(dataset), **c_sources()}, "thesis_van", workdir=tmp_path_factory.mktemp("arm"))


@pytest.fixture(scope="module")
def target(target_build):
    return ArmTarget(target_build)


@pytest.fixture(scope="module")
def host(request):
    require_tool("gcc", "the x86-64 build")
    return request.getfixturevalue("default_libs")["float"]  # the session's float build


#: Every NaN compares as this pattern: the payload of a NaN an operation
#: creates is not IEEE-754 semantics (x86 SSE gives 0xFFC00000, the ARM FPU
#: 0x7FC00000); that both sides are NaN at the same sample still is.
NAN_BITS = 0x7FC00000


def _replay(loop, inputs, init=INIT):
    """Outputs as float32 bit patterns, (n, 6): torque, d_ff, u, xh0, xh1, flags."""
    state = loop.init(1, *init)
    rows = np.empty((len(inputs), 6), dtype=np.uint32)
    for k, row in enumerate(inputs):
        out, state = loop.step(state, *([x] for x in row))
        vals = np.array([out.torque[0], out.d_ff[0], out.u[0], out.xh[0, 0], out.xh[0, 1]], dtype=np.float32)
        rows[k, :5] = np.where(np.isnan(vals), NAN_BITS, vals.view(np.uint32))
        rows[k, 5] = out.flags[0]
    return rows


def _assert_same_bits(arm, x86, what):
    diff = np.nonzero((arm != x86).any(axis=1))[0]
    assert diff.size == 0, (f"{what}: {diff.size} of {len(arm)} samples differ, first at {diff[0]}: "
                            f"target {arm[diff[0]]}, x86-64 {x86[diff[0]]}")


def _recorded_thesis_inputs(default_config, dataset, controller):
    """The sensor signals of the thesis scenario closed loop, sampled at ts."""
    sc = load_scenario("thesis")
    res = simulate(sc, SpecLoop(dataset.tables(controller), controller), scenario_plant(default_config, sc))
    k = np.arange(int(round(sc.duration / default_config.controller.ts))) * res.plant.substeps
    s = res.signals
    return np.column_stack([s["omega_m"][k, 0], s["omega_w"][k, 0], s["request"][k, 0],
                            np.full(k.size, INIT[1]), np.full(k.size, INIT[2])])


def _random_inputs(seed, n=1500):
    """Steps and ramps on every input, mass and gear moving across and beyond
    the axes, and faults: NaN, +/-Inf, 1e30, implausible speeds, a zero and a
    denormal gear, -0 and denormal requests, each for a few samples."""
    rng = np.random.default_rng(seed)

    def steps_and_ramps(lo, hi, n_seg):
        knots = np.sort(rng.choice(np.arange(1, n), n_seg, replace=False))
        vals = rng.uniform(lo, hi, n_seg + 2)
        out = np.empty(n)
        for j, (a, b) in enumerate(zip([0, *knots], [*knots, n])):
            out[a:b] = vals[j] if rng.random() < 0.5 else np.linspace(vals[j], vals[j + 1], b - a)
        return out

    omega_w = 20.0 + 5.0 * np.sin(np.arange(n) / 100.0)
    gear = steps_and_ramps(5.5, 13.0, 15)
    x = np.column_stack([gear * omega_w + steps_and_ramps(-2.0, 2.0, 30), omega_w,
                         steps_and_ramps(-300.0, 300.0, 25), steps_and_ramps(1400.0, 3500.0, 15), gear])
    bad = [np.nan, np.inf, -np.inf, 1e30, -1e30]
    specials = [(0, v) for v in bad + [4000.0]] + [(1, v) for v in bad + [-600.0]] + \
               [(2, v) for v in bad + [-0.0, 1e-40]] + [(3, v) for v in bad] + [(4, v) for v in bad + [0.0, 1e-40]]
    starts = np.sort(rng.choice(np.arange(50, n - 10, 12), len(specials), replace=False))
    for (col, v), k in zip(specials, starts):
        x[k:k + rng.integers(1, 4), col] = v
    return x


@pytest.mark.parametrize("controller", ["none", "ff", "lqr", "empc"])
def test_thesis_replay_is_bit_identical_to_x86(default_config, dataset, target, host, controller):
    inputs = _recorded_thesis_inputs(default_config, dataset, controller)
    arm = _replay(ArmLoop(target, controller), inputs)
    x86 = _replay(CLoop(host, controller), inputs)
    _assert_same_bits(arm, x86, f"thesis/{controller}")
    assert np.abs(arm[:, 0].view(np.float32)).max() > 150  # big requests were replayed


@pytest.mark.parametrize("controller", ["ff", "lqr", "empc"])
@pytest.mark.parametrize("seed", [1, 2])
def test_random_sequences_with_faults_are_bit_identical_to_x86(target, host, controller, seed):
    inputs = _random_inputs(seed)
    arm = _replay(ArmLoop(target, controller), inputs)
    x86 = _replay(CLoop(host, controller), inputs)
    _assert_same_bits(arm, x86, f"random {seed}/{controller}")
    flags = arm[:, 5]
    assert (flags & FLAG_FAULT).any() and (flags & FLAG_MASS_CLIPPED).any() and (flags & FLAG_GEAR_CLIPPED).any()
    assert (flags & FLAG_FAULT).sum() < len(flags) / 4  # mostly fault-free operation


#: Values at and just beside every limit the loop tests: zeros of both signs,
#: the smallest denormal and normal, the float32 extremes, non-finite values,
#: the map's axis ends, the speed plausibility limits and the motor limits.
_EDGES = [0.0, -0.0, 1e-45, -1e-45, 1.17549435e-38, 3.4028235e38, -3.4028235e38, np.nan, np.inf, -np.inf,
          1650.0, 1649.9999, 3150.0, 3150.0002, 6.5, 6.4999995, 12.0, 12.000001, 3000.0, 3000.0002, -3000.0002,
          500.0, 500.00003, -500.00003, 250.0, 250.00002, -250.00002, 1e30]
_ANY_F32 = st.one_of(st.floats(width=32), st.sampled_from(_EDGES))


def _signal(lo, hi):
    """Mostly plausible values of one input, sometimes any float32 or an edge."""
    return st.one_of(st.floats(lo, hi, width=32), st.floats(lo, hi, width=32), _ANY_F32)


_ROW = st.tuples(_signal(-3500.0, 3500.0), _signal(-600.0, 600.0), _signal(-400.0, 400.0),
                 _signal(1000.0, 4000.0), _signal(4.0, 14.0))


@pytest.fixture(scope="module")
def law_pair(dataset, tmp_path_factory):
    """(target, host library) of the map with a law (AJ_FF_LAW, tests/law_maps.py), float: the optimal
    feedforward's build on the emulated Cortex-M4F and on x86-64."""
    require_tool("arm-none-eabi-gcc", "the Cortex-M4F cross build (gcc-arm-none-eabi, libnewlib-arm-none-eabi)")
    from firmware_sim.ecu.c_binding import CLibrary
    from law_maps import with_synthetic_law

    files = render_map(with_synthetic_law(dataset))
    work = tmp_path_factory.mktemp("arm_law")
    build = cross_build({**files, **c_sources()}, "thesis_van", workdir=work)
    assert build.law_taps > 0
    return ArmTarget(build), CLibrary(files, "thesis_van", "float", workdir=work)


@pytest.mark.parametrize("controller", ["ff", "lqr", "empc", "empc_lash"])
def test_the_law_build_is_bit_identical_to_x86(law_pair, target, controller):
    """The optimal feedforward's build over random sequences with faults (steps and ramps of the
    request, mass and gear across and beyond the axes): every output bit the x86-64 build's, and the
    law is what runs (its d_ff is not the rate limiter's)."""
    law_target, lib = law_pair
    inputs = _random_inputs(3)
    arm = _replay(ArmLoop(law_target, controller), inputs)
    x86 = _replay(CLoop(lib, controller), inputs)
    _assert_same_bits(arm, x86, f"law/{controller}")
    rate = _replay(ArmLoop(target, controller), inputs)  # the rate limiter's build of the same map
    assert (rate[:, 1] != arm[:, 1]).mean() > 0.05


@pytest.fixture(scope="module")
def loop_pairs(target, host):
    """(target loop, host loop) per controller; loops hold no state, so they are reused."""
    return {c: (ArmLoop(target, c), CLoop(host, c)) for c in ("none", "ff", "lqr", "empc")}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(controller=st.sampled_from(["none", "ff", "lqr", "empc"]),
       init=st.tuples(_signal(-400.0, 400.0), _signal(1000.0, 4000.0), _signal(4.0, 14.0)),
       rows=st.lists(_ROW, min_size=1, max_size=30))
def test_any_input_sequence_gives_the_same_bits_on_target_and_host(loop_pairs, controller, init, rows):
    """Invariant over the whole input space (every float32 on every input,
    at init too): the target build's outputs are the x86-64 build's, bit for bit."""
    inputs = np.array(rows, dtype=float)
    init = tuple(float(x) for x in init)
    arm, x86 = loop_pairs[controller]
    _assert_same_bits(_replay(arm, inputs, init), _replay(x86, inputs, init), f"{controller} init {init}")


def test_fused_multiply_add_breaks_bit_identity(dataset, host, tmp_path):
    """Why -ffp-contract=off is required: the same sources with contraction
    (vfma.f32 on the M4F) no longer match the host bit for bit."""
    fused = ArmTarget(cross_build({**render_map(dataset), **c_sources()}, "thesis_van", workdir=tmp_path,
                                  extra_flags=("-ffp-contract=fast",)))
    inputs = _random_inputs(3, n=600)
    arm = _replay(ArmLoop(fused, "empc"), inputs)
    x86 = _replay(CLoop(host, "empc"), inputs)
    same = int((arm == x86).all(axis=1).sum())
    record_figure("samples bit-identical with -ffp-contract=fast (of 600)", same)
    assert same < len(inputs) // 2


def test_instructions_per_step_counted_on_the_target(default_config, dataset, target):
    """Thesis scenario inputs with mass and gear moving every sample (the
    interpolation runs in full). Each fault-free feedback step executes
    exactly 4 VDIV/VSQRT: two prelookup fractions, the rate limit's sqrt
    and y = omega_m / i."""
    inputs = _recorded_thesis_inputs(default_config, dataset, "empc")[::10].copy()
    k = np.arange(len(inputs))
    inputs[:, 3] = 2400.0 + 600.0 * np.sin(k / 7.0)  # inside the axes: both fractions are divisions
    inputs[:, 4] = 8.658 + 2.0 * np.sin(k / 5.0)
    loop = ArmLoop(target, "empc", count=True)
    _replay(loop, inputs)
    ins = np.array([c.instructions for c in loop.counts])
    cyc = np.array([c.cycles for c in loop.counts])
    assert all(c.divide_sqrt == 4 for c in loop.counts)
    record_figure("Cortex-M4F instructions per aj_step (emulated; mean, max)", f"{ins.mean():.0f}, {ins.max()}")
    record_figure("Cortex-M4F cycles per aj_step (estimate; mean, max)", f"{cyc.mean():.0f}, {cyc.max()}")
    assert (cyc > ins).all() and (ins > 100).all()


@pytest.mark.parametrize("controller", ["lqr"])
def test_closed_loop_on_the_target_equals_x86_float(default_config, dataset, target, host, controller):
    """Processor in the loop: the emulated target build against the plant
    gives the same trajectory and metrics as the x86-64 float build."""
    sc = load_scenario("thesis")
    hz = float(design_point(default_config).shuffle_hz)
    runs = {name: simulate(sc, loop, scenario_plant(default_config, sc))
            for name, loop in [("arm", ArmLoop(target, controller)), ("x86", CLoop(host, controller))]}
    np.testing.assert_array_equal(runs["arm"].signals["motor_torque"], runs["x86"].signals["motor_torque"])
    assert event_metrics(runs["arm"], sc, hz) == event_metrics(runs["x86"], sc, hz)


def test_simulate_engine_arm_equals_engine_c_float(target_build, tmp_path, capsys):
    """`calib simulate --engine arm` on the thesis scenario: metrics.json and
    the time series are byte-identical to `--engine c --precision float`."""
    from calib_cli.main import main

    outs = {}
    for engine in ("arm", "c"):
        outs[engine] = tmp_path / engine
        argv = ["simulate", "--engine", engine, "--precision", "float", "--controller", "empc", "--no-plots",
                "-o", str(outs[engine])]
        assert main(argv) == 0
    capsys.readouterr()
    for name in ("metrics.json", "empc.csv"):
        assert (outs["arm"] / name).read_bytes() == (outs["c"] / name).read_bytes(), name
    assert main(["simulate", "--engine", "arm", "--precision", "double", "-o", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "single precision" in err and not (tmp_path / "d").exists()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(controller=st.sampled_from(["ff", "lqr", "empc", "empc_lash"]),
       init=st.tuples(_signal(-400.0, 400.0), _signal(1000.0, 4000.0), _signal(4.0, 14.0)),
       rows=st.lists(_ROW, min_size=1, max_size=40))
def test_any_input_sequence_gives_the_same_law_bits_on_target_and_host(law_pair, controller, init, rows):
    """The same invariant for the optimal feedforward's build (its choice of point and class, the FIR,
    the restarts on non-finite requests): target and host agree bit for bit on any float32 inputs."""
    law_target, lib = law_pair
    inputs = np.array(rows, dtype=float)
    init = tuple(float(x) for x in init)
    _assert_same_bits(_replay(ArmLoop(law_target, controller), inputs, init), _replay(CLoop(lib, controller), inputs, init),
                      f"law {controller} init {init}")


def test_closed_loop_with_the_law_on_the_target_equals_x86_float(default_config, law_pair):
    """Processor in the loop with the law: the thesis scenario against the plant under empc_lash, the
    motor torque of the emulated target's run the x86-64 float build's, sample for sample."""
    law_target, lib = law_pair
    sc = load_scenario("thesis")
    runs = [simulate(sc, loop, scenario_plant(default_config, sc))
            for loop in (ArmLoop(law_target, "empc_lash"), CLoop(lib, "empc_lash"))]
    np.testing.assert_array_equal(runs[0].signals["motor_torque"], runs[1].signals["motor_torque"])
