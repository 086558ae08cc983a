"""The bench's online-QP peers of aj_step solve the eMPC's QP, to the stated accuracy.

Oracles: qpOASES through CasADi (:class:`firmware_sim.peers.impc.ImplicitMpc`, an
active-set solver built from its own forward simulation of the model) for the
condensed QP and for the constrained solutions; the float64 closed form for
the C peers' first moves. OSQP's generated C is built with gcc as the bench
builds it (the ``osqp`` package is a test dependency: under CI=true it must
be there).
"""

import importlib.util
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from calib.design import design_point
from firmware_sim.peers.impc import ImplicitMpc

from conftest import IN_CI, record_figure, require_tool

PEERS = Path(__file__).resolve().parents[1] / "bench" / "qp_peers.py"


def _peers():
    spec = importlib.util.spec_from_file_location("bench_qp_peers_t", PEERS)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def peers():
    return _peers()


@pytest.fixture(scope="module")
def sequence(default_config, peers):
    return peers.closed_loop_sequence(default_config)


@pytest.fixture(scope="module")
def setup(default_config, peers, sequence):
    d = design_point(default_config)
    qp = peers.condensed_qp(default_config, d.A, d.B, d.F0)
    cases = sequence.states.astype(np.float32).astype(float)  # what the float driver sees
    return d, qp, cases


def test_sequence_is_the_closed_loop_run(default_config, peers, sequence):
    # Consecutive samples of one run: u_prev is the previous sample's move
    # (the spec loop's u), the request follows SEQUENCE_EVENTS and reaches
    # the motor's peak torque; the states move from sample to sample but
    # little (what makes a warm start worth having).
    s, inp = sequence.states, sequence.inputs
    ts = default_config.controller.ts
    assert len(s) == round(peers.SEQUENCE_DURATION / ts) and s[0, 3] == 0.0
    assert inp[:, 2].max() == default_config.motor.torque_max and inp[0, 2] == sequence.initial_request
    assert np.all(inp[:, 3] == sequence.mass) and np.all(inp[:, 4] == sequence.gear)
    steps = np.abs(np.diff(s[:, 2]))
    assert np.median(steps) < 1.0 < steps.max()


def _impc(cfg, limits):
    c = cfg.controller
    return ImplicitMpc(c.Np, c.Nc, c.Q, c.R, limits)


def test_condensed_qp_is_the_impc_qp(default_config, setup):
    # Closed form of the condensed QP == qpOASES on the CasADi formulation.
    d, qp, cases = setup
    mpc = _impc(default_config, None)
    some = cases[::10]  # the whole run: steady stretches and every tip
    ours = np.array([qp.first_move(c[:2], c[2], c[3]) for c in some])
    theirs = np.array([mpc.first_move(d.A, d.B, d.F0, c[:2], c[2], c[3]) for c in some])
    assert np.abs(ours - theirs).max() <= 1e-9 * max(1.0, np.abs(theirs).max())
    assert np.abs(ours).max() > 1.0  # not a trivial QP


@pytest.fixture(scope="module")
def driver(tmp_path_factory, peers):
    require_tool("gcc", "the bench driver is compiled with gcc")
    try:
        import osqp  # noqa: F401
    except ImportError:
        if IN_CI:
            pytest.fail("osqp (PyPI, test extra) not installed (CI=true: it must be)")
        pytest.skip("osqp (PyPI) not installed: no OSQP code generator")
    exe, missing = peers.build_driver(tmp_path_factory.mktemp("peers"))
    assert missing == ""
    return exe


def test_aj_replay_follows_the_logged_run(default_config, peers, sequence, driver):
    # aj_step fed the logged inputs reproduces the spec loop's torque on them
    # (float vs float64: well within a N m), so the sequence is a closed loop
    # for aj_step too, not just for the QP peers.
    from calib.sweep import map_dataset, sweep
    from firmware_sim.ecu.spec_loop import SpecLoop

    n = len(sequence.inputs)
    c_torque = peers.first_moves(driver, "aj", n)
    ref = SpecLoop(map_dataset(sweep(default_config)).tables("empc"), "empc")
    st = ref.init(1, sequence.initial_request, sequence.mass, sequence.gear)
    py = np.empty(n)
    for k, (w_m, w_w, req, mass, gear) in enumerate(sequence.inputs):
        out, st = ref.step(st, [w_m], [w_w], [req], [mass], [gear])
        py[k] = out.torque[0]
    assert np.abs(c_torque - py).max() <= 0.05
    assert np.ptp(py) > 200.0


def test_c_peers_first_moves(default_config, peers, setup, driver):
    d, qp, cases = setup
    closed = np.array([qp.first_move(c[:2], c[2], c[3]) for c in cases])
    law = np.abs(peers.first_moves(driver, "law", len(cases)) - closed).max()
    chol = np.abs(peers.first_moves(driver, "chol", len(cases)) - closed).max()
    # float32 arithmetic on moves up to ~50 N m: a few ulps, far from a wrong solve.
    assert law <= 1e-4 and chol <= 1e-4
    # The first moves differ from case to case (the peers really solve them).
    assert np.ptp(peers.first_moves(driver, "chol", len(cases))) > 10.0

    constrained_mpc = _impc(default_config, (default_config.motor.torque_min, default_config.motor.torque_max))
    constrained = np.array([constrained_mpc.first_move(d.A, d.B, d.F0, c[:2], c[2], c[3]) for c in cases])
    active = np.mean(np.abs(constrained - closed) > 1e-6)
    assert active >= 0.05  # the limits bind in part of the cases
    refs = {"osqp_u": closed, "osqp_c": constrained, "osqp_u_mat": closed, "osqp_c_mat": constrained}
    eps, errors = peers.choose_eps(driver, refs, law)
    assert max(errors.values()) <= law, f"no tolerance of {peers.EPS_LADDER} reaches {law:.3g} N m: {errors}"
    record_figure("OSQP codegen tolerance for the float law's accuracy",
                  f"eps {eps:g}: first move within {max(errors.values()):.2g} N m (float law {law:.2g} N m)")


def test_osqp_build_failure_is_a_reason_not_a_crash(tmp_path, monkeypatch, default_config, setup):
    # A machine whose gcc cannot build OSQP's code still gets the other peers,
    # and the OSQP rows get the reason.
    require_tool("gcc", "the bench driver is compiled with gcc")
    pytest.importorskip("osqp")
    peers = _peers()
    monkeypatch.setattr(peers, "PEER_CFLAGS", ("-std=c99", "-fno-such-option-for-this-test"))
    exe, missing = peers.build_driver(tmp_path)
    assert missing.startswith("gcc failed on OSQP's generated code")
    _, qp, cases = setup
    closed = np.array([qp.first_move(c[:2], c[2], c[3]) for c in cases])
    assert np.abs(peers.first_moves(exe, "chol", len(cases)) - closed).max() <= 1e-4
