"""eMPC, LQR and observer against python-control and CasADi."""

import casadi as ca
import control
import numpy as np
import pytest

from calib.design import design_batch, design_point
from calib.empc import empc_gains, reference_gain
from calib.lqr import dlqr_gain
from calib.observer import place_observer

from conftest import config_with


@pytest.fixture(scope="module")
def plant(default_config):
    d = design_point(default_config)
    return d.A, d.B


@pytest.mark.parametrize("Q,R", [([[1000, 0], [0, 10]], 1e-3), ([[1e4, 0], [0, 1]], 0.1), ([[50, 3], [3, 2]], 1e-4)])
def test_lqr_matches_python_control_dlqr(plant, Q, R):
    A, B = plant
    K_ref, S_ref, _ = control.dlqr(A, B[:, None], np.array(Q, float), np.array([[R]]))
    K, X = dlqr_gain(A, B, Q, R)
    np.testing.assert_allclose(K, K_ref[0], rtol=1e-9)
    np.testing.assert_allclose(X, S_ref, rtol=1e-9)


@pytest.mark.parametrize("poles", [[0.5, 0.3], [0.6 + 0.2j, 0.6 - 0.2j], [0.0, 0.1], [-0.4, 0.9]])
def test_observer_matches_python_control_place(plant, poles):
    A, _ = plant
    C = np.array([[0.0, 1.0]])
    L_ref = control.place(A.T, C.T, poles).T[:, 0]
    L = place_observer(A, np.array(poles, dtype=complex))
    np.testing.assert_allclose(L, L_ref, rtol=1e-9, atol=1e-12)
    eig = np.sort_complex(np.linalg.eigvals(A - np.outer(L, C[0])))
    np.testing.assert_allclose(eig, np.sort_complex(np.array(poles, dtype=complex)), atol=1e-10)


def test_default_observer_eigenvalues_are_the_requested_poles(default_config):
    d = design_point(default_config)
    eig = np.sort_complex(np.linalg.eigvals(d.A - np.outer(d.L, [0.0, 1.0])))
    np.testing.assert_allclose(eig, np.sort_complex(d.observer_poles), atol=1e-12)


def test_configured_observer_poles_are_used(default_data):
    cfg = config_with(default_data, **{"observer.poles": [[0.4, 0.1], [0.4, -0.1]]})
    d = design_point(cfg)
    eig = np.sort_complex(np.linalg.eigvals(d.A - np.outer(d.L, [0.0, 1.0])))
    np.testing.assert_allclose(eig, np.sort_complex([0.4 + 0.1j, 0.4 - 0.1j]), atol=1e-12)


def _casadi_first_move(A, B, Np, Nc, Q, R, F0):
    """The QP of Eq. 39 built by forward simulation in CasADi, solved by qpOASES."""
    dU = ca.SX.sym("dU", Nc)
    x0, d, up = ca.SX.sym("x", 2), ca.SX.sym("d"), ca.SX.sym("up")
    r = ca.DM(F0) * d
    x, u, J = x0, up, 0
    for j in range(Np):
        if j < Nc:
            u = u + dU[j]
        x = ca.mtimes(ca.DM(A), x) + ca.DM(B) * (u + d)
        e = r - x
        J += 0.5 * ca.mtimes([e.T, ca.DM(np.asarray(Q, float)), e])
    J += 0.5 * R * ca.sumsqr(dU)
    solver = ca.qpsol("S", "qpoases", {"x": dU, "p": ca.vertcat(x0, d, up), "f": J}, {"printLevel": "none"})
    return lambda xv, dv, uv: float(solver(p=np.r_[xv, dv, uv])["x"][0])


@pytest.mark.parametrize(
    "Np,Nc,Q,R",
    [
        (30, 10, [[1000, 0], [0, 10]], 1e-3),
        (30, 30, [[1000, 0], [0, 10]], 1e-3),
        (10, 1, [[1e4, 0], [0, 1]], 1e-2),
        (25, 5, [[200, 10], [10, 5]], 1e-4),
    ],
)
def test_empc_first_move_equals_casadi_qp(plant, Np, Nc, Q, R):
    A, B = plant
    g = empc_gains(A, B, Np, Nc, Q, R)
    qp = _casadi_first_move(A, B, Np, Nc, Q, R, g.F0)
    rng = np.random.default_rng(Np * 100 + Nc)
    for _ in range(5):
        x = rng.normal(size=2) * [0.05, 2.0]
        d = rng.normal() * 100.0
        u_prev = rng.normal() * 30.0
        u = g.alpha * d + g.beta @ x + (1 + g.gamma) * u_prev
        du_qp = qp(x, d, u_prev)
        assert u - u_prev == pytest.approx(du_qp, rel=1e-8, abs=1e-9 * (abs(d) + abs(u_prev)))


@pytest.mark.parametrize("Np,Nc", [(30, 10), (5, 5), (40, 3)])
def test_alpha_equals_K_times_reference_gain(plant, Np, Nc):
    A, B = plant
    g = empc_gains(A, B, Np, Nc, [[1000, 0], [0, 10]], 1e-3)
    F0 = np.linalg.lstsq(np.eye(2) - A, B, rcond=None)[0]
    assert g.alpha == pytest.approx(g.K @ F0, rel=1e-10)
    np.testing.assert_allclose(g.F0, reference_gain(A, B), rtol=1e-14)


def test_closed_loop_radius_matches_explicit_simulation(default_config):
    """Simulate plant + observer + eMPC as separate equations; the decay rate
    of the state norm approaches the reported spectral radius."""
    d = design_point(default_config)
    A, B, K, g, L = d.A, d.B, d.K, 1 + d.gamma, d.L
    x, xh, up = np.array([0.01, 0.5]), np.zeros(2), 0.0
    norms = []
    for _ in range(400):
        u = K @ (0 - xh) + g * up
        y = x[1]
        x, xh, up = A @ x + B * u, A @ xh + B * u + L * (y - xh[1]), u
        norms.append(np.linalg.norm(np.r_[x, xh, up]))
    rate = (norms[-1] / norms[-101]) ** (1 / 100)
    assert rate == pytest.approx(float(d.cl_radius_empc), rel=1e-3)


def _loop_step(A, B, K, g, L, z):
    """One sample of plant + predictor observer + law, written out (r = 0, d = 0).

    ``z = [x_1, x_2, xh_1, xh_2, u(k-1)]``; ``u = K (0 - xh) + g u(k-1)``,
    ``x+ = A x + B u``, ``xh+ = A xh + B u + L (y - xh_2)`` with ``y = x_2``.
    """
    x, xh, u_prev = z[0:2], z[2:4], z[4]
    u = K @ (-xh) + g * u_prev
    return np.r_[A @ x + B * u, A @ xh + B * u + L * (x[1] - xh[1]), u]


@pytest.mark.parametrize("controller", ["lqr", "empc"])
def test_loop_matrix_equals_the_loop_written_out(default_config, controller):
    """Oracle: the 5x5 matrix assembled column by column from one step of the
    loop equations on the unit vectors; the LQR record (gamma = -1) must drop
    u(k-1) from the law entirely."""
    from calib.controllers import controller_gains
    from calib.loop_matrix import closed_loop_matrix

    d = design_point(default_config)
    gains = controller_gains(d, controller)
    g = float(gains.filter_pole)
    hand = np.column_stack([_loop_step(d.A, d.B, gains.K, g, d.L, e) for e in np.eye(5)])
    np.testing.assert_allclose(closed_loop_matrix(d.A, d.B, gains.K, g, d.L), hand, rtol=1e-13, atol=1e-13)
    if controller == "lqr":
        assert g == 0.0 and np.all(hand[:, 4] == 0.0)
    eig = d.cl_eig_lqr if controller == "lqr" else d.cl_eig_empc
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(hand)), np.sort_complex(eig), rtol=1e-9, atol=1e-12)
