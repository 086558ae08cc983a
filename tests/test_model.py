"""Reduced model against python-control and the thesis' Table 2."""

import control
import numpy as np
import pytest

from calib.design import design_point
from calib.model import continuous_matrices, discretize_zoh, load_inertia, modal


def test_load_inertia_is_thesis_value_at_nominal_mass(default_config):
    v = default_config.vehicle
    assert load_inertia(v.mass_nominal, v.J_w0, v.mass_nominal, v.wheel_radius) == pytest.approx(203.48, rel=0, abs=0)
    # 100 kg more adds m r^2.
    assert load_inertia(v.mass_nominal + 100, v.J_w0, v.mass_nominal, v.wheel_radius) == pytest.approx(
        203.48 + 100 * v.wheel_radius**2, rel=1e-15
    )


@pytest.mark.parametrize("ts", [0.001, 0.01, 0.02])
def test_zoh_matches_python_control(ts):
    A_c, B_c = continuous_matrices(0.1462, 203.48, 10556.0, 90.0, 8.658)
    sysd = control.c2d(control.ss(A_c, B_c[:, None], [[0.0, 1.0]], [[0.0]]), ts, method="zoh")
    A, B = discretize_zoh(A_c, B_c, ts)
    np.testing.assert_allclose(A, sysd.A, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(B, sysd.B[:, 0], rtol=1e-12, atol=1e-18)


def test_zoh_batch_equals_single():
    masses = np.array([0.1, 1.0, 10.0]) * 200
    A_c, B_c = continuous_matrices(0.1462, masses, 10556.0, 90.0, 8.658)
    A, B = discretize_zoh(A_c, B_c, 0.01)
    for j in range(3):
        A1, B1 = discretize_zoh(A_c[j], B_c[j], 0.01)
        np.testing.assert_allclose(A[j], A1, rtol=1e-14, atol=0)
        np.testing.assert_allclose(B[j], B1, rtol=1e-14, atol=0)


def test_shuffle_mode_is_5_07_hz_for_table_2():
    A_c, _ = continuous_matrices(0.1462, 203.48, 10556.0, 90.0, 8.658)
    hz, zeta = modal(A_c)
    assert hz == pytest.approx(5.07, abs=0.005)
    s = np.linalg.eigvals(A_c)  # independent: eigenvalues of the matrix
    assert hz == pytest.approx(np.abs(s[0]) / (2 * np.pi), rel=1e-12)
    assert zeta == pytest.approx(-s[0].real / np.abs(s[0]), rel=1e-12)


def test_default_design_is_the_table_2_plant(default_config):
    """The design's continuous model is the two-inertia model of Table 2 written
    out: x = [theta_d, dtheta_d], dtheta_d' = -(k/J_eq) theta_d - (c/J_eq) dtheta_d + T_m / (i J_m)
    with 1/J_eq = 1/(i^2 J_m) + 1/J_w (the road load is a disturbance)."""
    d = design_point(default_config)
    J_m, J_w, k, c, i = 0.1462, 203.48, 10556.0, 90.0, 8.658
    inv_J = 1.0 / (i * i * J_m) + 1.0 / J_w
    np.testing.assert_allclose(d.A_c, [[0.0, 1.0], [-k * inv_J, -c * inv_J]], rtol=1e-12)
    np.testing.assert_allclose(d.B_c, [0.0, 1.0 / (i * J_m)], rtol=1e-12)


# --- the batched matrix exponential (calib.model.expm_batch) against scipy.linalg.expm -----------

def _scipy_expm(M):
    from scipy.linalg import expm

    return np.array([expm(m) for m in M.reshape((-1,) + M.shape[-2:])]).reshape(M.shape)


@pytest.mark.parametrize("n", [2, 3, 6])
def test_expm_batch_against_40_digit_mpmath(n):
    """Random matrices, 1-norms from 1e-6 to 40 (every Pade degree, scaling up
    to 2^4): normwise within 20 unit roundoffs times max(1, ||M||_1) of
    mpmath's 40-digit expm, an independent oracle (scipy's expm, checked the
    same way, reaches 1100 on these)."""
    import mpmath

    from calib.model import expm_batch

    mpmath.mp.dps = 40
    rng = np.random.default_rng(n)
    M = rng.normal(size=(60, n, n)) * 10.0 ** rng.uniform(-6, 1.3, size=(60, 1, 1)) / np.sqrt(n)
    exact = np.array([np.array(mpmath.expm(mpmath.matrix(m.tolist())).tolist(), dtype=float) for m in M])
    err = np.abs(expm_batch(M) - exact).max(axis=(-2, -1)) / np.abs(exact).max(axis=(-2, -1))
    bound = 20 * 2.0**-53 * np.maximum(1.0, np.abs(M).sum(axis=-2).max(axis=-1))
    assert np.all(err <= bound), (err / bound).max()


def test_expm_batch_of_the_design_models_equals_scipy_entry_by_entry(default_config):
    """The augmented ZOH matrices of a 40 x 40 sweep over the default grid's
    ranges (entries 0.01 and 17 in one matrix): every entry, the small B[0]
    too, within 1e-14 of its own largest value over the grid."""
    from calib.model import continuous_plant, expm_batch

    mass = np.linspace(default_config.grid.mass_values()[0], default_config.grid.mass_values()[-1], 40)
    gear = np.linspace(default_config.grid.gear_values()[0], default_config.grid.gear_values()[-1], 40)
    _, A_c, B_c = continuous_plant(default_config, mass[:, None], gear[None, :])
    ts = default_config.controller.ts
    M = np.zeros(A_c.shape[:-2] + (3, 3))
    M[..., :2, :2], M[..., :2, 2] = A_c * ts, B_c * ts
    ours, ref = expm_batch(M), _scipy_expm(M)  # today's discretisation: scipy, one matrix at a time
    scale = np.abs(ref).max(axis=(0, 1))
    scale[scale == 0] = 1.0
    assert (np.abs(ours - ref) / scale).max() <= 1e-14


def test_expm_batch_special_matrices():
    from calib.model import expm_batch

    np.testing.assert_array_equal(expm_batch(np.zeros((3, 2, 2))), np.broadcast_to(np.eye(2), (3, 2, 2)))
    np.testing.assert_array_equal(expm_batch(np.diag([1.0, -2.0, 0.0])), np.diag(np.exp([1.0, -2.0, 0.0])))
    out = expm_batch(np.array([[[np.nan, 0.0], [0.0, 1.0]], [[0.0, 1.0], [-1.0, 0.0]]]))
    assert np.isnan(out[0]).all()  # a non-finite matrix gives NaN, its neighbours are unaffected
    np.testing.assert_allclose(out[1], [[np.cos(1), np.sin(1)], [-np.sin(1), np.cos(1)]], rtol=1e-15, atol=1e-16)
    assert expm_batch(np.ones((0, 4, 3, 3))).shape == (0, 4, 3, 3)
    with pytest.raises(ValueError, match="square"):
        expm_batch(np.ones((2, 3)))
