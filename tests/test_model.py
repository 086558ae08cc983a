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
