"""Implicit MPC benchmark: the eMPC's QP solved online every sample (CasADi).

Same model, horizons and weights as the explicit MPC (thesis Eqs. 35-39),
built by forward simulation of ``x(j+1) = A x(j) + B (u(j) + d)`` with the
interpolated model of the current operating point, and optionally the motor
limits as constraints on the total torque ``d_ff + u(j)`` over the control
horizon. Solved with qpOASES through ``casadi.qpsol``. It runs inside the
Python spec loop (same feedforward, observer, saturation and
anti-windup), as controller ``impc``; it is a benchmark, not ECU code.
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from calib.map_record import FIELD
from firmware_sim.ecu.spec_loop import CONTROLLERS, MapTables, SpecLoop

__all__ = ["ImplicitMpc", "ImplicitMpcLoop"]

# The model's fields in the interpolated record (calib.map_record).
_A, _B, _F0 = (FIELD[name].index for name in ("A", "B", "F0"))


def _param_layout(*pieces):
    """Slice of each named piece of the QP's parameter vector, and its length."""
    out, at = {}, 0
    for name, n in pieces:
        out[name], at = slice(at, at + n), at + n
    return out, at


#: The QP's parameters: the model as the record holds it (A row-major, B, F0),
#: then the estimate x (2), the request d and u(k-1).
_QP, _QP_LEN = _param_layout(*((n, FIELD[n].length) for n in ("A", "B", "F0")), ("x", 2), ("d", 1), ("u_prev", 1))


@contextlib.contextmanager
def _quiet_stdout():
    """qpOASES prints a licence banner on first use, through CasADi's output
    hook (Python's sys.stdout) or C stdio: keep it off our stdout."""
    import ctypes
    import io

    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    yield
            finally:
                libc.fflush(None)  # C stdio buffers the banner when stdout is not a terminal
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class ImplicitMpc:
    """Parametric QP of Eq. 39 with optional input constraints.

    Parameters
    ----------
    Np, Nc : int
        Horizons, samples.
    Q : array_like (2, 2)
    R : float
    torque_limits : (float, float), optional
        ``(T_min, T_max)`` on ``d + u(j)``, N m; ``None`` solves the
        unconstrained QP (whose first move is the eMPC's).
    """

    def __init__(self, Np, Nc, Q, R, torque_limits=None):
        import casadi as ca

        self.Nc = Nc
        self.limits = torque_limits
        dU = ca.SX.sym("dU", Nc)
        p = ca.SX.sym("p", _QP_LEN)
        A = ca.reshape(p[_QP["A"]], 2, 2).T
        B, F0, x0 = p[_QP["B"]], p[_QP["F0"]], p[_QP["x"]]
        d, up = p[_QP["d"].start], p[_QP["u_prev"].start]
        Qm = ca.DM(np.asarray(Q, dtype=float))
        r = F0 * d
        x, u, J, g = x0, up, 0, []
        for j in range(Np):
            if j < Nc:
                u = u + dU[j]
                g.append(d + u)
            x = ca.mtimes(A, x) + B * (u + d)
            e = r - x
            J += 0.5 * ca.mtimes([e.T, Qm, e])
        J += 0.5 * float(R) * ca.sumsqr(dU)
        qp = {"x": dU, "p": p, "f": J}
        if torque_limits is not None:
            qp["g"] = ca.vertcat(*g)
        opts = {"printLevel": "none", "error_on_fail": False}
        with _quiet_stdout():
            self.solver = ca.qpsol("impc", "qpoases", qp, opts)
            self.first_move(np.eye(2), np.zeros(2), np.zeros(2), np.zeros(2), 0.0, 0.0)

    def first_move(self, A, B, F0, x, d, u_prev):
        """Optimal ``du(0)``, N m, at one operating point and state."""
        values = {"A": np.ravel(A), "B": B, "F0": F0, "x": x, "d": d, "u_prev": u_prev}
        p = np.empty(_QP_LEN)
        for name, where in _QP.items():
            p[where] = values[name]
        args = {"p": p}
        if self.limits is not None:
            args["lbg"], args["ubg"] = self.limits[0], self.limits[1]
        return float(self.solver(**args)["x"][0])


class ImplicitMpcLoop(SpecLoop):
    """The spec loop with the control law replaced by the online QP.

    Parameters
    ----------
    tables : MapTables
        For the model (A, B, F0) and the observer; the gains are not used.
    controller : {"impc"} or a plain loop controller
    Np, Nc, Q, R : design settings (the config's).
    constrained : bool
        Motor limits as QP constraints (default True).
    """

    ACCEPTS = CONTROLLERS + ("impc",)
    FEEDBACK = ("lqr", "empc", "impc")

    def __init__(self, tables: MapTables, controller, Np, Nc, Q, R, constrained=True):
        super().__init__(tables, controller)
        limits = (tables.scalars.torque_min, tables.scalars.torque_max) if constrained else None
        self.mpc = ImplicitMpc(Np, Nc, Q, R, limits)

    def _control_law(self, P, d_ff, state, valid):
        if self.controller != "impc":
            return super()._control_law(P, d_ff, state, valid)
        u = np.zeros(d_ff.shape)
        for v in np.nonzero(valid)[0]:
            du = self.mpc.first_move(P[v, _A], P[v, _B], P[v, _F0], state.xh[v], d_ff[v], state.u_prev[v])
            u[v] = state.u_prev[v] + du
        return u
