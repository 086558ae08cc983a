"""Implicit MPC benchmark: its online QP against the closed form, and its constraints."""

import numpy as np
import pytest

from calib.design import design_point
from firmware_sim.peers.impc import ImplicitMpc


@pytest.fixture(scope="module")
def point(default_config):
    return design_point(default_config)


def test_unconstrained_qp_first_move_is_the_empc_law(default_config, point):
    c = default_config.controller
    mpc = ImplicitMpc(c.Np, c.Nc, c.Q, c.R)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x, d, up = rng.normal(size=2) * [0.05, 1.0], rng.uniform(-200, 200), rng.normal() * 20
        du = mpc.first_move(point.A, point.B, point.F0, x, d, up)
        closed = point.alpha * d - point.K @ x + point.gamma * up
        assert du == pytest.approx(closed, rel=1e-8, abs=1e-8)


def test_constraints_keep_the_planned_torque_within_limits(default_config, point):
    c, m = default_config.controller, default_config.motor
    free = ImplicitMpc(c.Np, c.Nc, c.Q, c.R)
    limited = ImplicitMpc(c.Np, c.Nc, c.Q, c.R, (m.torque_min, m.torque_max))
    # Request near the limit and an estimate far below the reference: the
    # unconstrained law asks for more than the motor has.
    d, up = 240.0, 0.0
    x = point.F0 * d - 200.0 * point.K / (point.K @ point.K)
    du_free = free.first_move(point.A, point.B, point.F0, x, d, up)
    du_lim = limited.first_move(point.A, point.B, point.F0, x, d, up)
    assert d + up + du_free > m.torque_max
    assert d + up + du_lim <= m.torque_max + 1e-6
    assert du_lim < du_free
