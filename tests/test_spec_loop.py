"""Python spec of the ECU loop (SpecLoop): each block against its equation, faults, anti-windup."""

import numpy as np
import pytest

from calib.design import design_point
from calib.sweep import map_dataset, sweep
from firmware_sim.ecu.spec_loop import (FLAG_FAULT, FLAG_GEAR_CLIPPED, FLAG_MASS_CLIPPED, FLAG_REQUEST_CLIPPED,
                                  FLAG_SATURATED, MapTables, SpecLoop, prelookup)


@pytest.fixture(scope="module")
def tables(default_config):
    ds = map_dataset(sweep(default_config))
    return {c: ds.tables(c) for c in ("empc", "lqr")}


def test_prelookup_clips_and_interpolates():
    axis = np.array([1.0, 2.0, 4.0])
    j, f, c = prelookup(axis, np.array([0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 9.0]))
    np.testing.assert_array_equal(j, [0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(f, [0.0, 0.0, 0.5, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_array_equal(c, [True, False, False, False, False, False, True])


def test_rate_limiter_follows_eq_21(tables):
    t = tables["empc"]
    loop = SpecLoop(t, "ff")
    s = loop.init(1, 10.0, 1800.0, 8.658)
    seq = []
    for _ in range(30):
        out, s = loop.step(s, [600.0], [69.3], [200.0], [1800.0], [8.658])
        seq.append(out.d_ff[0])
    step = t.scalars.K_ff * np.sqrt(200.0) * t.scalars.ts
    expected = np.minimum(10.0 + step * np.arange(1, 31), 200.0)
    np.testing.assert_allclose(seq, expected, rtol=1e-14)
    # A small request: the rate uses d_min (Eq. 21's lower limit).
    s = loop.init(1, 0.0, 1800.0, 8.658)
    out, _ = loop.step(s, [0.0], [0.0], [-30.0], [1800.0], [8.658])
    assert out.d_ff[0] == pytest.approx(-t.scalars.K_ff * np.sqrt(t.scalars.d_min) * t.scalars.ts, rel=1e-14)


def test_control_law_and_observer_at_a_grid_point(default_config, tables):
    """At a grid point the loop is exactly u = K(F0 d - xh) + (1+gamma) u_prev and Eq. 45."""
    d = design_point(default_config)
    loop = SpecLoop(tables["empc"], "empc")
    s = loop.init(1, 50.0, 1800.0, 8.658)
    s.xh[:] = [[0.03, 0.2]]
    s.u_prev[:] = [4.0]
    out, s2 = loop.step(s, [8.658 * 30.0 + 8.658 * 0.1], [30.0], [50.0], [1800.0], [8.658])
    u = d.K @ (d.F0 * 50.0 - np.array([0.03, 0.2])) + (1 + d.gamma) * 4.0
    assert out.u[0] == pytest.approx(u, rel=1e-12)
    assert out.torque[0] == pytest.approx(50.0 + u, rel=1e-12)
    y = 0.1
    xh = d.A @ [0.03, 0.2] + d.B * (50.0 + u) + d.L * (y - 0.2)
    np.testing.assert_allclose(s2.xh[0], xh, rtol=1e-10)


def test_lqr_table_has_no_filter(default_config, tables):
    d = design_point(default_config)
    loop = SpecLoop(tables["lqr"], "lqr")
    s = loop.init(1, 50.0, 1800.0, 8.658)
    s.u_prev[:] = [7.0]  # must have no effect: 1 + gamma = 0
    out, _ = loop.step(s, [8.658 * 30.0], [30.0], [50.0], [1800.0], [8.658])
    assert out.u[0] == pytest.approx(d.K_lqr @ (d.F0 * 50.0 - s.xh[0]), rel=1e-12)


def test_saturation_with_anti_windup(default_config, tables):
    t = tables["empc"]
    d = design_point(default_config)
    loop = SpecLoop(t, "empc")
    s = loop.init(1, t.scalars.torque_max, 1800.0, 8.658)
    # An estimate whose error asks for 500 N m more than the motor can give.
    s.xh[:] = d.F0 * t.scalars.torque_max - 500.0 * d.K / (d.K @ d.K)
    out, s2 = loop.step(s, [8.658 * 30.0], [30.0], [t.scalars.torque_max], [1800.0], [8.658])
    assert out.torque[0] == t.scalars.torque_max
    assert out.flags[0] & FLAG_SATURATED
    assert s2.u_prev[0] == pytest.approx(t.scalars.torque_max - out.d_ff[0], abs=1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e30])
@pytest.mark.parametrize("field", ["omega_m", "omega_w", "request", "mass", "gear"])
def test_faulty_input_gives_safe_output_and_recovers(tables, field, bad):
    t = tables["empc"]
    loop = SpecLoop(t, "empc")
    good = dict(omega_m=[8.658 * 30.0], omega_w=[30.0], request=[80.0], mass=[1800.0], gear=[8.658])
    s = loop.init(1, 80.0, 1800.0, 8.658)
    out, s = loop.step(s, **good)
    inputs = dict(good, **{field: [bad]})
    out, s = loop.step(s, **inputs)
    assert np.isfinite(out.torque[0]) and t.scalars.torque_min <= out.torque[0] <= t.scalars.torque_max
    if field == "request" and np.isfinite(bad):
        assert out.flags[0] & FLAG_REQUEST_CLIPPED
    else:
        assert out.flags[0] & FLAG_FAULT
        assert out.torque[0] == out.d_ff[0]  # the rate-limited request alone
        assert s.u_prev[0] == 0.0 and np.all(np.isfinite(s.xh))
    out, s = loop.step(s, **good)
    assert not out.flags[0] & FLAG_FAULT and np.isfinite(out.torque[0])


@pytest.mark.parametrize("mass,gear", [(1687.5, 7.25), (2222.0, 8.1), (3100.0, 11.9), (2400.0, 8.658)])
def test_interpolation_matches_scipy_regular_grid(tables, mass, gear):
    """Bilinear interpolation off the cell centre against scipy's linear
    RegularGridInterpolator on the same tables (via xh = F0(m, i) d at init)."""
    from scipy.interpolate import RegularGridInterpolator

    t = tables["empc"]
    ref = RegularGridInterpolator((t.mass_axis, t.gear_axis), t.F0, method="linear")([[mass, gear]])[0]
    st = SpecLoop(t, "empc").init(1, 100.0, mass, gear)
    np.testing.assert_allclose(st.xh[0], 100.0 * ref, rtol=1e-12)
