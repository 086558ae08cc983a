"""ECU loop safety: the reported bad-gear reproduction (open and closed loop),
the plausibility bands from the config, the unverified-map refusal and the
non-finite-state reset, in the Python spec loop and both C builds."""

import ctypes
import dataclasses
import shutil

import numpy as np
import pytest

from calib.errors import CalibError
from calib.sweep import map_dataset, sweep
from codegen.render import render_map
from firmware_sim.c_binding import CLibrary, CLoop
from firmware_sim.scenario import load_scenario
from firmware_sim.simulate import scenario_plant, simulate
from firmware_sim.spec_loop import FLAG_FAULT, FLAG_GEAR_CLIPPED, FLAG_STATE_RESET, SpecLoop

from conftest import config_with

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

#: The gear ratios of the report: each gave NaN or full-scale torque for one sample.
BAD_GEARS = [0.0, -0.0, 1e-40, 1e-20, -8.658, 1e-3]


@pytest.fixture(scope="module")
def dataset(default_config):
    return map_dataset(sweep(default_config))


@pytest.fixture(scope="module")
def libs(dataset, tmp_path_factory):
    work = tmp_path_factory.mktemp("safety")
    return {p: CLibrary(render_map(dataset), "thesis_van", p, workdir=work) for p in ("float", "double")}


def _loops(dataset, libs, controller="empc"):
    tables = dataset.tables(controller)
    return {"python": SpecLoop(tables, controller), "float": CLoop(libs["float"], controller),
            "double": CLoop(libs["double"], controller)}


@pytest.mark.parametrize("engine", ["python", "float", "double"])
@pytest.mark.parametrize("gear", BAD_GEARS)
def test_one_bad_gear_sample_open_loop(dataset, libs, engine, gear):
    """The report: settled at 50 N m, one sample of a bad gear ratio. Now: the
    fault flag on that sample only, the rate-limited request (50 N m) as the
    command, and afterwards exactly the clean run's settled command."""
    loop = _loops(dataset, libs)[engine]
    state = loop.init(1, 50.0, 1800.0, 8.658)
    good = ([8.658 * 20.0], [20.0], [50.0], [1800.0], [8.658])
    rows = []
    for k in range(60):
        inputs = list(good)
        if k == 10:
            inputs[4] = [gear]
        out, state = loop.step(state, *inputs)
        rows.append((out.torque[0], out.d_ff[0], out.u[0], out.flags[0]))
    rows = np.array(rows)
    assert np.all(np.isfinite(rows[:, :3]))
    flags = rows[:, 3].astype(int)
    assert [k for k in range(60) if flags[k] & FLAG_FAULT] == [10]
    assert rows[10, 0] == rows[10, 1] == 50.0 and rows[10, 2] == 0.0
    # Settled: every sample, before and after, commands the request.
    np.testing.assert_allclose(rows[:, 0], 50.0, atol=1e-3)


class _GearDropout:
    """A loop whose gear-ratio input reads ``gear`` for samples [k0, k0 + n)."""

    def __init__(self, loop, k0, n, gear):
        self.loop, self.k0, self.n, self.gear, self.k = loop, k0, n, gear, 0
        self.controller = loop.controller

    def init(self, n, request, mass, gear):
        return self.loop.init(n, request, mass, gear)

    def snapshot(self, state):
        return self.loop.snapshot(state)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        gear = np.array(gear, dtype=float)
        if self.k0 <= self.k < self.k0 + self.n:
            gear[:] = self.gear
        self.k += 1
        return self.loop.step(state, omega_m, omega_w, request, mass, gear)


#: Recovery bound measured on this run: the command is back within 1e-3 N m of
#: the clean run 0.5 s after the dropout (measured: < 3e-4 N m at any time).
RECOVERY_TOL, RECOVERY_TIME = 1e-3, 0.5


@pytest.mark.parametrize("engine", ["python", "float"])
def test_gear_dropout_in_closed_loop(default_config, dataset, libs, engine):
    """The report's closed loop: gear 0 for 5 samples at t = 12 s, with the plant.
    It gave 80 -> -250 -> NaN and a NaN vehicle state."""
    sc = load_scenario("thesis")
    tables = dataset.tables("empc")
    make = (lambda: SpecLoop(tables, "empc")) if engine == "python" else (lambda: CLoop(libs[engine], "empc"))
    ts = default_config.controller.ts
    k0 = int(round(12.0 / ts))
    clean = simulate(sc, make(), scenario_plant(default_config, sc))
    bad = simulate(sc, _GearDropout(make(), k0, 5, 0.0), scenario_plant(default_config, sc))
    for key in ("motor_torque", "d_ff", "omega_m", "omega_w", "theta_d", "shaft_torque"):
        assert np.all(np.isfinite(bad.signals[key])), key
    cmd, ref = bad.signals["motor_torque"][::bad.plant.substeps, 0], clean.signals["motor_torque"][::bad.plant.substeps, 0]
    assert np.all((cmd >= tables.torque_min) & (cmd <= tables.torque_max))
    faulty = np.nonzero(bad.flags[:, 0] & FLAG_FAULT)[0]
    np.testing.assert_array_equal(faulty, np.arange(k0, k0 + 5))
    assert np.all(cmd[k0:k0 + 5] == bad.signals["d_ff"][::bad.plant.substeps, 0][k0:k0 + 5])
    after = k0 + 5 + int(round(RECOVERY_TIME / ts))
    assert np.abs(cmd[after:] - ref[after:]).max() <= RECOVERY_TOL


def test_plausibility_bands_come_from_the_config(default_data, libs):
    """``ecu.gear_plausible`` reaches the map (sidecar, C struct) and moves the fault limit."""
    cfg = config_with(default_data, **{"ecu.gear_plausible": [6.0, 13.0], "ecu.mass_plausible": [1600.0, 3200.0]})
    ds = map_dataset(sweep(cfg))
    assert (ds.scalars.mass_min, ds.scalars.mass_max, ds.scalars.gear_min, ds.scalars.gear_max) == (1600, 3200, 6, 13)
    lib = CLibrary(render_map(ds), "thesis_van", "double")
    m = lib.maps["empc"]
    assert (m.mass_min, m.mass_max, m.gear_min, m.gear_max) == (1600.0, 3200.0, 6.0, 13.0)
    default = libs["double"].maps["empc"]
    assert (default.gear_min, default.gear_max) == (6.5 / 1.5, 12.0 * 1.5)  # the grid widened by 50 %
    for loop in (CLoop(lib, "empc"), SpecLoop(ds.tables("empc"), "empc")):
        state = loop.init(1, 20.0, 1800.0, 8.658)
        for gear, fault in ((13.0, False), (13.000001, True), (5.99, True), (6.0, False), (12.5, False)):
            out, state = loop.step(state, [gear * 20.0], [20.0], [20.0], [1800.0], [gear])
            assert bool(out.flags[0] & FLAG_FAULT) == fault, gear
            if not fault and gear > 12.0:
                assert out.flags[0] & FLAG_GEAR_CLIPPED  # plausible, off the grid: clipped


@pytest.mark.parametrize("band,message", [
    ([7.0, 20.0], "must contain the grid axis"),
    ([0.0, 20.0], "greater than 0"),
    ([9.0, 3.0], "min < max"),
    ([1.0, 2.0, 3.0], "min < max"),
])
def test_bad_plausibility_band_is_a_clear_error(default_data, band, message):
    with pytest.raises(CalibError, match="ecu.gear_plausible") as err:
        config_with(default_data, **{"ecu.gear_plausible": band})
    assert message in str(err.value)


def test_aj_init_refuses_an_unverified_map_unless_asked(dataset, tmp_path):
    unverified = dataclasses.replace(dataset, verification=dict(dataset.verification, passed=False))
    lib = CLibrary(render_map(unverified), "thesis_van", "float", workdir=tmp_path)
    assert lib.maps["empc"].verified == 0
    ctx = lib.Ctx()
    args = (ctypes.byref(ctx), ctypes.byref(lib.maps["empc"]), 2, 0.0, 1800.0, 8.658)
    assert lib.lib.aj_init(*args, 0) == -2
    assert lib.lib.aj_init(*args, 0x02) == -1  # unknown option
    assert lib.lib.aj_init(*args, 0x01) == 0
    with pytest.raises(CalibError, match="failed verification"):
        CLoop(lib, "empc").init(1, 0.0, 1800.0, 8.658)
    CLoop(lib, "empc", allow_unverified=True).init(1, 0.0, 1800.0, 8.658)


@pytest.mark.parametrize("field", ["d_ff", "u_prev", "xh0", "xh1"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_state_is_reset_and_flagged(dataset, libs, field, value):
    """A non-finite state (here written into it) is found in the next sample:
    finite outputs within the limits, FLAG_STATE_RESET, the reset state, the
    double build bit for bit as the spec."""
    results = {}
    for engine, loop in _loops(dataset, libs).items():
        state = loop.init(1, 60.0, 2000.0, 9.0)
        good = ([9.0 * 20.0 + 0.2], [20.0], [60.0], [2000.0], [9.0])
        out, state = loop.step(state, *good)
        if engine == "python":
            if field.startswith("xh"):
                state.xh[0, int(field[-1])] = value
            else:
                getattr(state, field)[0] = value
        elif field.startswith("xh"):
            state[0].xh[int(field[-1])] = value
        else:
            setattr(state[0], field, value)
        out, state = loop.step(state, *good)
        snap = state if engine == "python" else loop.snapshot(state)
        assert out.flags[0] & FLAG_STATE_RESET and not out.flags[0] & FLAG_FAULT
        row = [out.torque[0], out.d_ff[0], out.u[0], *out.xh[0]]
        assert np.all(np.isfinite(row)) and -250.0 <= out.torque[0] <= 250.0
        assert snap.u_prev[0] == 0.0 and np.all(np.isfinite(snap.xh)) and np.isfinite(snap.d_ff[0])
        out, state = loop.step(state, *good)
        assert not out.flags[0] & FLAG_STATE_RESET
        results[engine] = row + [*(snap.xh[0]), snap.d_ff[0]]
    assert results["double"] == results["python"]
    np.testing.assert_allclose(results["float"], results["python"], atol=1e-3)
