"""Several ECU loops side by side in one batch: one closed-loop run for many.

A robustness check compares controllers (and sensor settings) on the same
vehicles. Run one after the other, each run pays the per-sample overhead of
the plant, the sensors and the metrics again; stacked, the vehicles of every
loop step in one plant batch. Each loop sees only its own slice of the
batch, and neither the loops nor the plant's step mix vehicles, so every
vehicle's result is the one it has in a run of its own loop, given the same
plant sub-steps (a batch's sub-step count is the finest any of its vehicles
needs: stack copies of the same vehicles, as the checks do). It runs under
:func:`~firmware_sim.closed_loop.simulate.simulate_metrics` (it keeps no
``snapshot`` of the scheduling inputs for a whole log).
"""

from __future__ import annotations

import numpy as np

from firmware_sim.ecu.ecu_loop import EcuOutput

__all__ = ["StackedLoop"]


class StackedLoop:
    """Loops over consecutive slices of one batch (implements :class:`~firmware_sim.ecu.ecu_loop.EcuLoop`).

    Parameters
    ----------
    parts : sequence of (EcuLoop, int)
        Each loop and how many vehicles it runs, in batch order (vehicles
        ``0 .. n_0 - 1`` run the first loop, and so on).

    Attributes
    ----------
    controller : str
        The parts' controllers joined by ``+``.
    slices : list of slice
        Each part's vehicles.
    """

    def __init__(self, parts):
        parts = list(parts)
        if not parts:
            raise ValueError("parts: at least one (loop, n) pair")
        self.loops = [loop for loop, _ in parts]
        counts = [int(n) for _, n in parts]
        if min(counts) < 1:
            raise ValueError(f"parts: every loop needs at least one vehicle (got {counts})")
        edges = np.concatenate([[0], np.cumsum(counts)])
        self.slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
        self.n = int(edges[-1])
        self.controller = "+".join(loop.controller for loop in self.loops)

    def _check(self, n):
        if n != self.n:
            raise ValueError(f"n: the stacked loops run {self.n} vehicles (got {n})")

    def init(self, n, request, mass, gear):
        """Every part's state (a tuple, in part order)."""
        self._check(n)
        req, m, g = (np.broadcast_to(np.asarray(a, dtype=float), (n,)) for a in (request, mass, gear))
        return tuple(loop.init(s.stop - s.start, req[s], m[s], g[s]) for loop, s in zip(self.loops, self.slices))

    def step(self, state, omega_m, omega_w, request, mass, gear):
        """One sample of every part; the outputs joined in batch order."""
        inputs = [np.broadcast_to(np.asarray(a, dtype=float), (self.n,)) for a in (omega_m, omega_w, request, mass,
                                                                                 gear)]
        outs, states = [], []
        for loop, s, st in zip(self.loops, self.slices, state):
            out, new = loop.step(st, *(a[s] for a in inputs))
            outs.append(out)
            states.append(new)
        joined = EcuOutput(torque=np.concatenate([o.torque for o in outs]), d_ff=np.concatenate([o.d_ff for o in outs]),
                           u=np.concatenate([o.u for o in outs]), xh=np.concatenate([np.asarray(o.xh) for o in outs]),
                           flags=np.concatenate([np.asarray(o.flags) for o in outs]))
        return joined, tuple(states)
