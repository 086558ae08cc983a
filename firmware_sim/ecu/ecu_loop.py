"""The ECU-loop interface every loop implementation offers.

Three implementations run the same loop: :class:`~firmware_sim.ecu.spec_loop.SpecLoop`
(the float64 Python spec), :class:`~firmware_sim.ecu.c_binding.CLoop` (the C99
loop through ctypes) and :class:`~firmware_sim.peers.impc.ImplicitMpcLoop` (the spec
with the law replaced by the online QP). :func:`firmware_sim.closed_loop.simulate.simulate`
takes any of them, constructed.

The state is explicit and opaque to the caller: ``init`` returns it and
``step`` returns the next one without modifying its argument, so a run can
be replayed from any sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, TypeVar, runtime_checkable

import numpy as np

__all__ = ["EcuLoop", "EcuState", "EcuOutput"]

State = TypeVar("State")


@dataclass
class EcuState:
    """Loop state per vehicle (arrays of shape (n,), ``xh`` (n, 2)).

    Attributes
    ----------
    d_ff : rate-limited request of the previous sample, N m.
    u_prev : feedback torque of the previous sample, N m (after anti-windup).
    xh : observer state ``[theta_d, dtheta_d]`` estimate for this sample.
    mass, gear : last valid (clipped) scheduling inputs, kg and -.
    lash_mode : ``empc_lash``'s estimated mode (-1, 0 gap, +1, 2 side unknown), int.
    lash_q : its estimated ``theta_d`` from the gap's centre, rad.
    y_prev : relative speed ``omega_m / i - omega_w`` of the previous sample, rad/s.
    torque_prev : motor torque command of the previous sample, N m.
    lash_from : side the gap was entered from (-1 or +1; 0 before the first gap), int.
    lash_n : samples in the gap, or (side unknown) samples the side test has held, a whole number.
    lash_res : filtered shaft-torque estimate of the contact test, N m (motor side, towards the target stop).
    lash_ahat, lash_mhat : learnt half gap and approach margin, rad.
    (The ``lash_*``, ``y_prev`` and ``torque_prev`` fields are None where a loop does not expose them.)
    """

    d_ff: np.ndarray
    u_prev: np.ndarray
    xh: np.ndarray
    mass: np.ndarray
    gear: np.ndarray
    lash_mode: Optional[np.ndarray] = None
    lash_q: Optional[np.ndarray] = None
    y_prev: Optional[np.ndarray] = None
    torque_prev: Optional[np.ndarray] = None
    lash_from: Optional[np.ndarray] = None
    lash_n: Optional[np.ndarray] = None
    lash_res: Optional[np.ndarray] = None
    lash_ahat: Optional[np.ndarray] = None
    lash_mhat: Optional[np.ndarray] = None


@dataclass(frozen=True)
class EcuOutput:
    """Outputs of one sample.

    Attributes
    ----------
    torque : motor torque command, N m (within the motor limits).
    d_ff : rate-limited request, N m.
    u : feedback torque after anti-windup, N m.
    xh : observer estimate used this sample, (n, 2).
    flags : bit set of ``FLAG_*`` (:mod:`firmware_sim.ecu.spec_loop`).
    """

    torque: np.ndarray
    d_ff: np.ndarray
    u: np.ndarray
    xh: np.ndarray
    flags: np.ndarray


@runtime_checkable
class EcuLoop(Protocol[State]):
    """A batch of n ECU loops of one controller, stepped once per sample.

    Attributes
    ----------
    controller : str
        What runs on top of the torque limits (``none``, ``ff``, ``lqr``,
        ``empc``, and ``impc`` for the implicit MPC).
    """

    controller: str

    def init(self, n: int, request, mass, gear) -> State:
        """State of n loops settled at a constant request (N m), mass (kg) and gear ratio (-)."""

    def step(self, state: State, omega_m, omega_w, request, mass, gear) -> tuple[EcuOutput, State]:
        """One sample for every vehicle: inputs of shape (n,) (rad/s, rad/s, N m, kg, -).

        Returns the outputs and the next state; ``state`` is not modified.
        """
