"""ECU loop safety: the reported bad-gear reproduction (open and closed loop),
the plausibility bands from the config, the unverified-map refusal and the
non-finite-state reset, in the Python spec loop and both C builds."""

import ctypes
import dataclasses
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from calib.errors import CalibError
from calib.map_bands import GAP_TIME_MAX, LAW_BANDS, SCALAR_BANDS
from calib.map_record import FIELD, POINT_LEN
from calib.sweep import map_dataset, sweep
from codegen.render import render_map
from firmware_sim.ecu.c_binding import CLibrary, CLoop
from firmware_sim.vehicle.scenario import load_scenario
from firmware_sim.closed_loop.simulate import scenario_plant, simulate
from firmware_sim.ecu.spec_loop import FLAG_FAULT, FLAG_GEAR_CLIPPED, FLAG_STATE_RESET, SpecLoop

from conftest import config_with
from map_copy import set_record_value, writable_map

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

#: The gear ratios of the report: each gave NaN or full-scale torque for one sample.
BAD_GEARS = [0.0, -0.0, 1e-40, 1e-20, -8.658, 1e-3]


@pytest.fixture(scope="module")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="module")
def libs(default_libs):
    return default_libs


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
    assert np.all((cmd >= tables.scalars.torque_min) & (cmd <= tables.scalars.torque_max))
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


# --- aj_init's map checks, aj_reset's arguments, faults without feedback -------

def _map_copy(lib, kind="empc"):
    """A writable copy of a built map (its own axes, tables and records): ``(map, arrays)``."""
    return writable_map(lib, kind)


def _break_map(m, arrays, field, value):
    if isinstance(field, dict):  # several fields at once
        for f, v in field.items():
            _break_map(m, arrays, f, v)
    elif field == "records":  # a table value, addressed as in the packed records
        set_record_value(arrays, *value)
    elif field == "tables":  # a NULL table pointer
        m.tables[value] = None
    elif field in arrays:
        if value is None:  # the pointer itself
            setattr(m, field, None)
        else:
            index, v = value
            arrays[field][index % len(arrays[field])] = v
    else:
        setattr(m, field, value)


def _record(field, point=12):
    """Index of ``field`` of grid point ``point`` in the records array."""
    return point * POINT_LEN + FIELD[field].offset


#: The reals just outside each scalar's band, both precisions: the next
#: representable value beyond the band edge as aj_init reads it.
def _outside(precision):
    dtype = np.float32 if precision == "float" else np.float64
    out = []
    for key, (lo, hi) in SCALAR_BANDS.items():
        out += [(key, float(np.nextafter(dtype(lo), dtype(-np.inf)))),
                (key, float(np.nextafter(dtype(hi), dtype(np.inf))))]
    return out


#: Every check of aj_init's usability rule (aj_loop.h), each map broken in
#: exactly that field: (field, value); an axis or the records take
#: (index, value), None for a NULL pointer ("records" are the tables'
#: values addressed as in the packed records; ("tables", e) a NULL table
#: e); a dict breaks several fields.
#: The second block is the issue's list of settings that were accepted and
#: disabled or distorted the controller.
BROKEN_MAPS = [
    ("abi_version", 0), ("abi_version", 5), ("abi_version", 7), ("abi_version", 0xFFFFFFFF),
    ("points", None), ("mass_axis", None), ("gear_axis", None), ("tables", 0), ("tables", 8), ("tables", 15),
    ("n_mass", 0), ("n_mass", 1), ("n_gear", 1), ("n_mass", 10001), ("n_gear", 0xFFFFFFFF),
    ("mass_axis", (0, np.nan)), ("mass_axis", (3, np.inf)), ("gear_axis", (-1, -np.inf)),
    ("mass_axis", (1, 1650.0)), ("gear_axis", (2, 6.5)), ("gear_axis", (-1, 1.0)),  # equal / decreasing
    ("records", (0, np.nan)), ("records", (-1, np.inf)), ("records", (12 * POINT_LEN + 9, -np.inf)),
    *[(f, v) for f in SCALAR_BANDS for v in (np.nan, np.inf, -np.inf)],
    # the issue's cases
    ("K_ff", 0.0), ("K_ff", -0.0),  # the command froze at its init value
    ("records", (_record("lash_speed"), -1.0)), ("records", (_record("lash_rate"), -0.5)),
    ("lash_torque", 1e-40),  # denormal in both precisions
    ("lash_detect", 1e30), ("lash_alpha", 1e3), ("ts", 1e-30),
    ("gear_min", 1e-310), ("gear_min", 5e-324), ("gear_min", 1e-30),  # omega_m / gear became Inf
    ("records", (_record("F0"), 1e37)),  # xh and the context went non-finite
    # more of the same kind
    ("lash_torque", 0.0), ("lash_torque", -0.0),
    ("records", (_record("lash_gain"), 0.0)), ("records", (_record("lash_gain", 0), -1.0)),
    ("records", (_record("gamma"), 0.5)), ("records", (_record("gamma"), -2.5)),
    ("records", (_record("K") + 1, 1e30)),
    ("ts", 0.0), ("ts", -0.0), ("ts", -0.01), ("K_ff", -1e-3),
    ("d_min", 0.0), ("d_min", -1.0), ("gear_min", 0.0), ("gear_min", -0.0), ("gear_min", -4.0),
    # relations between scalars
    ("torque_min", 250.0), ("torque_max", -300.0),  # torque_min >= torque_max
    ("mass_min", 1e6), ("mass_max", 1.0),  # mass_min >= mass_max
    ("gear_max", 1.0),  # gear_min >= gear_max
    ("lash_alpha_min", 0.06), ("lash_alpha_max", 0.04),  # lash_alpha outside [min, max]
    ("lash_margin", 0.2),  # more than twice the plausible band's width
    ("lash_timeout", 1001.0),  # a gap phase of 10.01 s
    ("ts", 1.0),  # 349 samples of 1 s: a gap phase of 349 s
]


def _broken_id(case):
    return f"{case[0]}={case[1]}"


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("field,value", BROKEN_MAPS, ids=[_broken_id(c) for c in BROKEN_MAPS])
def test_aj_init_rejects_a_map_broken_in_one_field(libs, precision, field, value):
    """AJ_INIT_EINVAL for the broken map, also when it is unverified too (the
    usability check comes first) and with AJ_INIT_ALLOW_UNVERIFIED; the
    context is left as it was. The same copy unbroken is accepted."""
    _assert_refused(libs[precision], field, value)


@pytest.mark.parametrize("precision", ["float", "double"])
def test_aj_init_rejects_every_scalar_just_outside_its_band(libs, precision):
    """Each scalar at the next real beyond either end of its AJ_B_* band."""
    for field, value in _outside(precision):
        _assert_refused(libs[precision], field, value)


def _assert_refused(lib, field, value):
    good, keep = _map_copy(lib)
    bad, keep_bad = _map_copy(lib)
    _break_map(bad, keep_bad, field, value)
    ctx = lib.Ctx()
    for options in (0, 1):
        for verified in (1, 0):
            bad.verified = verified
            ctypes.memset(ctypes.byref(ctx), 0xA5, ctypes.sizeof(ctx))
            rc = lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(bad), 2, 50.0, 1800.0, 8.658, options)
            assert rc == -1, (field, value, options, verified)
            assert bytes(ctx) == b"\xa5" * ctypes.sizeof(ctx)
    assert lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(good), 2, 50.0, 1800.0, 8.658, 0) == 0
    assert ctx.d_ff == 50.0 and ctx.u_prev == 0.0


#: Maps with one scalar (or a few, where a relation ties them) at an end of
#: its band, and a record value at an end of its band: all usable.
JUST_INSIDE = [
    {"ts": 1e-4}, {"ts": 1.0, "lash_timeout": 10.0}, {"torque_min": -1e5}, {"torque_max": 1e5},
    {"torque_min": 249.99}, {"K_ff": 1e-3}, {"K_ff": 1e6}, {"d_min": 1e-3}, {"d_min": 1e5},
    {"mass_min": 1.0}, {"mass_max": 1e6}, {"gear_min": 1e-2}, {"gear_max": 1e3},
    {"lash_alpha": 1e-4, "lash_alpha_min": 1e-4}, {"lash_alpha": 1.0, "lash_alpha_max": 1.0},
    {"lash_margin": 1e-5}, {"lash_margin": 0.149}, {"lash_torque": 0.1}, {"lash_torque": 1e5},
    {"lash_detect": 1e-3}, {"lash_detect": 1e4}, {"lash_early": 1.0}, {"lash_early": 100.0},
    {"lash_zone": 0.0}, {"lash_zone": -0.0}, {"lash_zone": 1e3}, {"lash_filter": 1e-3}, {"lash_filter": 1.0},
    {"lash_learn": 0.0}, {"lash_learn": 1.0}, {"lash_side": 0.0}, {"lash_side": 1e4},
    {"lash_floor": 1e-3}, {"lash_floor": 1e4}, {"lash_confirm": 1.0}, {"lash_confirm": 1e4},
    {"lash_timeout": 1.0}, {"lash_timeout": 999.0}, {"lash_timeout": 1e4, "ts": 1e-3},
    {"mass_axis": (1, 1650.0001)}, {"records": (_record("F0"), 1.0)}, {"records": (_record("lash_speed"), 1e-3)},
    {"records": (_record("gamma"), -2.0)}, {"records": (_record("gamma"), 0.0)},
]


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("fields", JUST_INSIDE, ids=[",".join(f"{k}={v}" for k, v in c.items()) for c in JUST_INSIDE])
def test_aj_init_accepts_a_map_just_inside_each_limit(libs, precision, fields):
    lib = libs[precision]
    m, keep = _map_copy(lib)
    _break_map(m, keep, fields, None)
    ctx = lib.Ctx()
    assert lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(m), 2, 50.0, 1800.0, 8.658, 0) == 0


def _header_bands():
    """The AJ_B_*_MIN / _MAX pairs of aj_loop.h as {NAME: (min, max)}."""
    text = (Path(__file__).parents[1] / "firmware_sim" / "ecu" / "c" / "aj_loop.h").read_text()
    found = dict(re.findall(r"#define AJ_B_(\w+) \(?([-+0-9.e]+)\)?", text))
    names = {k[:-4] for k in found if k.endswith("_MIN") and k[:-4] + "_MAX" in found}
    return {n: (float(found[n + "_MIN"]), float(found[n + "_MAX"])) for n in names}


def test_the_python_bands_are_the_c_header_bands():
    """calib.map_bands (the sweep's map_bands check) states the same bands as aj_loop.h."""
    header = _header_bands()
    macro = {"torque_min": "TORQUE", "torque_max": "TORQUE", "mass_min": "MASS", "mass_max": "MASS",
             "gear_min": "GEAR", "gear_max": "GEAR", "lash_alpha_min": "LASH_ALPHA", "lash_alpha_max": "LASH_ALPHA"}
    for key, band in SCALAR_BANDS.items():
        assert header[macro.get(key, key.upper())] == band, key
    for key, band in LAW_BANDS.items():
        assert header[key.upper()] == band, key
    assert set(header) == {macro.get(k, k.upper()) for k in SCALAR_BANDS} | {k.upper() for k in LAW_BANDS}
    text = (Path(__file__).parents[1] / "firmware_sim" / "ecu" / "c" / "aj_loop.h").read_text()
    assert float(re.search(r"#define AJ_B_LASH_GAP_MAX_S ([0-9.e]+)", text).group(1)) == GAP_TIME_MAX


#: aj_reset arguments -> the settled state: (request, mass, gear) in, and the
#: expected d_ff (N m) and scheduling point: "axis0" is the axis' first
#: breakpoint (what an implausible value falls back to), "last" its last one.
RESETS = [
    ((np.nan, np.nan, np.nan), (0.0, "axis0", "axis0")),
    ((np.inf, 1e30, -0.0), (0.0, "axis0", "axis0")),
    ((-np.inf, -1800.0, np.inf), (0.0, "axis0", "axis0")),
    ((1e6, np.nan, 12.0), (250.0, "axis0", "last")),  # finite: clipped to the motor limit
    ((-1e30, 3500.0, -np.inf), (-250.0, "last", "axis0")),  # 3500 kg: plausible, clipped to the axis
    ((120.0, 1e-40, 1e-20), (120.0, "axis0", "axis0")),
]


@pytest.mark.parametrize("engine", ["python", "float", "double"])
@pytest.mark.parametrize("args,expected", RESETS, ids=[str(a) for a, _ in RESETS])
def test_aj_reset_with_non_finite_or_implausible_arguments(dataset, libs, engine, args, expected):
    """A non-finite request settles at 0 N m, a finite one clipped to the
    limits; an implausible mass or gear at the axis' first breakpoint, a
    plausible one off the axis at its end. The state is then exactly the
    settled one, xh = F0 d_ff at that grid point (F0 from the sidecar arrays,
    in the build's precision), and the next valid sample is no fault."""
    d_ff, mass_at, gear_at = expected
    cast = (lambda x: float(np.float32(x))) if engine == "float" else float
    mass_axis, gear_axis = np.asarray(dataset.mass_axis), np.asarray(dataset.gear_axis)
    jm = 0 if mass_at == "axis0" else mass_axis.size - 1
    jg = 0 if gear_at == "axis0" else (gear_axis.size - 1 if gear_at == "last" else None)
    F0 = np.asarray(dataset.F0, dtype=float)[jm, jg]
    xh = [cast(cast(F0[0]) * cast(d_ff)), cast(cast(F0[1]) * cast(d_ff))]
    loop = _loops(dataset, libs)[engine]
    state = loop.init(1, 10.0, 2400.0, 9.5)
    for k in range(20):  # move the state away from the settled one
        _, state = loop.step(state, [9.5 * 21.0 + k], [20.0], [150.0], [2400.0], [9.5])
    if engine == "python":
        state = loop.init(1, *args)  # SpecLoop.init is its aj_init / aj_reset
        snap = state
    else:
        libs[engine].lib.aj_reset(ctypes.byref(state[0]), *args)
        snap = loop.snapshot(state)
    assert snap.d_ff[0] == d_ff and snap.u_prev[0] == 0.0
    assert snap.mass[0] == cast(mass_axis[jm]) and snap.gear[0] == cast(gear_axis[jg])
    assert list(snap.xh[0]) == xh
    gear = float(snap.gear[0])
    out, _ = loop.step(state, [gear * 20.0], [20.0], [d_ff], [float(snap.mass[0])], [gear])
    assert out.flags[0] & (FLAG_FAULT | FLAG_STATE_RESET) == 0 and out.torque[0] == pytest.approx(d_ff, abs=1e-3)


def test_aj_reset_ignores_a_context_without_a_map(libs):
    lib = libs["float"]
    ctx = lib.Ctx()  # zeroed: map NULL, never initialised
    lib.lib.aj_reset(ctypes.byref(ctx), 10.0, 1800.0, 8.658)
    assert bytes(ctx) == bytes(ctypes.sizeof(ctx))


@pytest.mark.parametrize("engine", ["python", "float", "double"])
@pytest.mark.parametrize("controller", ["none", "ff"])
@pytest.mark.parametrize("field", range(5), ids=["omega_m", "omega_w", "request", "mass", "gear"])
def test_input_faults_without_feedback_give_the_safe_output(dataset, default_config, libs, engine, controller, field):
    """AJ_CTRL_NONE and AJ_CTRL_FF: a faulty input gives the documented safe
    output, the rate-limited request alone (u = 0), computed here from Eq. 21
    (none: the limited request itself); a faulty request holds the previous
    d_ff. The fault flag is on exactly the bad samples, and the double build
    equals the spec bit for bit."""
    loops = _loops(dataset, libs, controller)
    t = dataset.tables(controller)
    ts, K_ff, d_min = default_config.controller.ts, t.scalars.K_ff, t.scalars.d_min
    good = [8.658 * 20.0, 20.0, 150.0, 1800.0, 8.658]
    # Faulty values of each input (the rule of "ECU loop safety").
    bad = {0: [np.nan, np.inf, -np.inf, 1e30, 3000.5, -3001.0], 1: [np.nan, np.inf, -np.inf, 1e30, 500.01, -600.0],
           2: [np.nan, np.inf, -np.inf, np.nan, -np.inf, np.inf], 3: [np.nan, np.inf, -np.inf, 0.0, -1e-40, 1e5],
           4: [np.nan, np.inf, -np.inf, 0.0, -1e-40, -8.658]}[field]
    rows = []
    for k in range(40):
        row = list(good)
        if 5 <= k < 10 or k == 20:
            row[field] = bad[k % 6]
        rows.append(row)
    results = {}
    for name in ("python", engine):
        loop = loops[name]
        state = loop.init(1, 50.0, 1800.0, 8.658)
        got = []
        for row in rows:
            out, state = loop.step(state, *([v] for v in row))
            got.append([out.torque[0], out.d_ff[0], out.u[0], *out.xh[0], out.flags[0]])
        results[name] = np.array(got)
    got = results[engine]
    flags = got[:, 5].astype(int)
    assert [k for k in range(40) if flags[k] & FLAG_FAULT] == [5, 6, 7, 8, 9, 20]
    assert not (flags & FLAG_STATE_RESET).any()
    assert np.all(np.isfinite(got[:, :5])) and np.all(got[:, 2] == 0.0) and np.all(got[:, 0] == got[:, 1])
    d_prev = 50.0
    for k, row in enumerate(rows):
        bad_request = bool(flags[k] & FLAG_FAULT) and field == 2
        d = d_prev if bad_request else min(max(row[2], t.scalars.torque_min), t.scalars.torque_max)
        if controller == "none":
            expected = d
        else:  # Eq. 21: towards d by at most K_ff sqrt(max(|d|, d_min)) ts
            step = K_ff * np.sqrt(max(abs(d), d_min)) * ts
            expected = d_prev + min(max(d - d_prev, -step), step)
        assert got[k, 0] == pytest.approx(expected, abs=1e-3 if engine == "float" else 1e-12), k
        d_prev = got[k, 1]
    if engine == "double":
        np.testing.assert_array_equal(got, results["python"])


@pytest.mark.parametrize("controller", ["none", "ff", "empc"])
@pytest.mark.parametrize("field", ["d_ff", "u_prev", "xh0", "xh1"])
@pytest.mark.parametrize("req", [60.0, np.nan], ids=["valid", "request-nan"])
def test_non_finite_state_in_every_mode(dataset, libs, controller, field, req):
    """A NaN written into the state, with a valid or a faulty (NaN) request:
    finite outputs within the limits every sample. AJ_FLAG_STATE_RESET exactly
    where the value would persist: xh in every mode (only feedback updates it),
    d_ff where the rate limiter carries it (ff, empc; with a faulty request
    also none, which then falls back on it), u_prev where feedback uses it.
    A faulty request on a NaN d_ff commands 0 N m (the safe value). The double
    build equals the spec bit for bit; the sample after is clean again."""
    persists = {"xh0": True, "xh1": True, "d_ff": controller != "none" or req != req,
                "u_prev": controller == "empc"}[field]
    results = {}
    for engine, loop in _loops(dataset, libs, controller).items():
        state = loop.init(1, 60.0, 2000.0, 9.0)
        good = [[9.0 * 20.0 + 0.2], [20.0], [60.0], [2000.0], [9.0]]
        out, state = loop.step(state, *good)
        if engine == "python":
            target = state.xh[0] if field.startswith("xh") else getattr(state, field)
            target[int(field[-1]) if field.startswith("xh") else 0] = np.nan
        elif field.startswith("xh"):
            state[0].xh[int(field[-1])] = np.nan
        else:
            setattr(state[0], field, np.nan)
        out, state = loop.step(state, good[0], good[1], [req], good[3], good[4])
        row = [out.torque[0], out.d_ff[0], out.u[0], *out.xh[0]]
        assert np.all(np.isfinite(row)) and -250.0 <= out.torque[0] <= 250.0, engine
        assert bool(out.flags[0] & FLAG_STATE_RESET) == persists, engine
        assert bool(out.flags[0] & FLAG_FAULT) == (req != req), engine
        if persists and field == "d_ff" and req != req:
            assert out.torque[0] == 0.0 and out.d_ff[0] == 0.0
        snap = state if engine == "python" else loop.snapshot(state)
        assert np.all(np.isfinite([snap.d_ff[0], snap.u_prev[0], *snap.xh[0]])), engine
        out2, _ = loop.step(state, *good)
        assert not out2.flags[0] & (FLAG_STATE_RESET | FLAG_FAULT), engine
        results[engine] = row + [out.flags[0], *snap.xh[0], snap.d_ff[0], out2.torque[0]]
    assert results["double"] == results["python"]
    np.testing.assert_allclose(results["float"], results["python"], atol=1e-3)


@pytest.mark.parametrize("precision", ["float", "double"])
def test_a_corrupt_search_hint_is_not_trusted(dataset, libs, precision):
    """The prelookup's search hints (mass_idx, gear_idx) out of range, as a
    memory fault could leave them: no out-of-bounds read, the same outputs as
    with valid hints, and valid hints afterwards."""
    loop = CLoop(libs[precision], "empc")
    ref = loop.init(1, 40.0, 2400.0, 9.5)
    bad = loop.init(1, 40.0, 2400.0, 9.5)
    n_m, n_g = len(dataset.mass_axis), len(dataset.gear_axis)
    for mass_idx, gear_idx in ((0xFFFFFFFF, 0xFFFFFFFF), (n_m - 1, n_g - 1), (n_m, 2), (3, 0x80000000)):
        bad[0].mass_idx, bad[0].gear_idx = mass_idx, gear_idx
        inputs = ([9.5 * 20.0 + 0.1], [20.0], [90.0], [2400.0], [9.5])
        out_ref, ref = loop.step(ref, *inputs)
        out_bad, bad = loop.step(bad, *inputs)
        assert bytes(bad) == bytes(ref)
        assert (out_bad.torque[0], out_bad.u[0], out_bad.flags[0]) == (out_ref.torque[0], out_ref.u[0],
                                                                        out_ref.flags[0])
        assert bad[0].mass_idx <= n_m - 2 and bad[0].gear_idx <= n_g - 2


@pytest.mark.parametrize("controller", ["ff", "empc"])
def test_fast_feedforward_never_rounds_beyond_the_motor_limit(default_data, controller):
    """Regression (found by tests/c/aj_stress.c): with a feedforward rate that
    reaches the limit in one sample (``feedforward.K_ff`` has no upper bound),
    ``d_ff + (d - d_ff)`` rounded one ulp beyond the limit for about a quarter
    of the previous values (e.g. from 6.000713 N m to -250.00000000000003 N m),
    and the FF-only command with it. Now the request is clipped to the rate
    window: exactly the limit, in every engine, double bit for bit as the spec."""
    cfg = config_with(default_data, **{"feedforward.K_ff": 5000.0})
    ds = map_dataset(sweep(cfg))
    tables = ds.tables(controller)
    libs = {p: CLibrary(render_map(ds), "thesis_van", p) for p in ("float", "double")}
    loops = {"python": SpecLoop(tables, controller), "float": CLoop(libs["float"], controller),
             "double": CLoop(libs["double"], controller)}
    start = np.concatenate([np.linspace(6.0, 20.0, 400), -np.linspace(6.0, 20.0, 400)])
    request = np.where(start > 0, -300.0, 300.0)  # beyond the opposite limit
    limit = np.where(start > 0, tables.scalars.torque_min, tables.scalars.torque_max)
    rows = {}
    for engine, loop in loops.items():
        state = loop.init(start.size, start, 1800.0, 8.658)
        out, state = loop.step(state, 0.0, 0.0, request, 1800.0, 8.658)
        assert np.all(out.flags & FLAG_FAULT == 0), engine
        np.testing.assert_array_equal(out.d_ff, limit, err_msg=engine)
        assert np.all((out.torque >= tables.scalars.torque_min) & (out.torque <= tables.scalars.torque_max)), engine
        rows[engine] = np.column_stack([out.torque, out.d_ff, out.u])
    np.testing.assert_array_equal(rows["double"], rows["python"])


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("axis,end,value", [
    ("gear_axis", 0, 0.0), ("gear_axis", 0, -1.0), ("gear_axis", 0, "below"), ("gear_axis", -1, "above"),
    ("mass_axis", 0, "below"), ("mass_axis", -1, "above")])
def test_aj_init_refuses_an_axis_outside_its_band(libs, precision, axis, end, value):
    """Regression (found by tests/c/aj_fuzz.c under UBSan): a map whose gear
    axis started at 0 (still strictly increasing, gear band > 0) was accepted,
    and a faulty sample then divided the measurement by the fallback
    scheduling gear 0. aj_init now requires each axis within its band (as
    the config does), so the fallback gear is >= gear_min > 0."""
    lib = libs[precision]
    m = lib.Map.from_buffer_copy(lib.maps["empc"])
    n = m.n_mass if axis == "mass_axis" else m.n_gear
    arr = (lib.real * n)(*getattr(m, axis)[:n])
    band = (m.mass_min, m.mass_max) if axis == "mass_axis" else (m.gear_min, m.gear_max)
    k = end % n
    inside = arr[k]
    if value == "below":
        value = float(np.nextafter(lib.real(band[0]).value, -np.inf, dtype=np.float32 if precision == "float"
                                   else np.float64))
    elif value == "above":
        value = float(np.nextafter(lib.real(band[1]).value, np.inf, dtype=np.float32 if precision == "float"
                                   else np.float64))
    ctx = lib.Ctx()
    setattr(m, axis, ctypes.cast(arr, type(getattr(m, axis))))
    args = (ctypes.byref(ctx), ctypes.byref(m), 2, 0.0, 1800.0, 8.658, 0)
    for v, rc in ((band[0] if end == 0 else band[1], 0), (value, -1), (inside, 0)):
        arr[k] = v
        assert lib.lib.aj_init(*args) == rc, (v, rc)


# --- aj_set_map: the calibration page switch ------------------------------------

@pytest.mark.parametrize("precision", ["float", "double"])
def test_aj_set_map_switches_only_to_a_usable_map_and_keeps_the_state(libs, precision):
    """Refused (a NaN table value, an unverified map without the option, an uninitialised ctx): the
    context and the map's records untouched. Accepted: ctx runs on the new map with its state; the
    learnt backlash restarts from the new map's only when its backlash scalars differ."""
    lib = libs[precision]
    ctx = lib.Ctx()
    assert lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(lib.maps["empc"]), 3, 50.0, 1800.0, 8.658, 0) == 0
    for _ in range(3):
        lib.lib.aj_step(ctypes.byref(ctx), ctypes.byref(lib.Inputs(300.0, 30.0, 60.0, 1800.0, 8.658)),
                        ctypes.byref(lib.Outputs()))
    ctx.lash_ahat = ctx.lash_ahat * 0.9  # as if learnt
    broken, keep_b = _map_copy(lib)
    set_record_value(keep_b, 5 * POINT_LEN + 3, np.nan)
    unverified, keep_u = _map_copy(lib)
    unverified.verified = 0
    uninit = lib.Ctx()
    for target, options, rc_want, context in ((broken, 0, -1, ctx), (broken, 1, -1, ctx), (unverified, 0, -2, ctx),
                                              (lib.maps["lqr"], 0, -1, uninit)):
        before = bytes(context)
        records = bytes(keep_b["points"]) if target is broken else None
        assert lib.lib.aj_set_map(ctypes.byref(context), ctypes.byref(target), options) == rc_want
        assert bytes(context) == before
        if records is not None:
            assert bytes(keep_b["points"]) == records
    assert lib.lib.aj_set_map(None, ctypes.byref(lib.maps["lqr"]), 0) == -1
    state = (ctx.d_ff, ctx.u_prev, ctx.xh[0], ctx.xh[1], ctx.lash_mode, ctx.lash_ahat, ctx.lash_mhat, ctx.ctrl)
    assert lib.lib.aj_set_map(ctypes.byref(ctx), ctypes.byref(unverified), 1) == 0
    assert ctypes.addressof(ctx.map.contents) == ctypes.addressof(unverified)
    assert (ctx.d_ff, ctx.u_prev, ctx.xh[0], ctx.xh[1], ctx.lash_mode, ctx.lash_ahat, ctx.lash_mhat,
            ctx.ctrl) == state  # same backlash scalars: the learnt gap stays
    for factor in (1.1, 0.95):  # a larger and a smaller backlash: the learnt gap restarts from it
        other, keep_o = _map_copy(lib)
        other.lash_alpha = other.lash_alpha * factor
        ctx.lash_ahat = ctx.lash_ahat * 0.9
        assert lib.lib.aj_set_map(ctypes.byref(ctx), ctypes.byref(other), 0) == 0
        assert ctx.lash_ahat == other.lash_alpha and ctx.lash_mhat == other.lash_margin
        assert ctx.d_ff == state[0] and ctx.xh[1] == state[3]
