"""The controller encoding: which gains a map record holds for each controller.

Both feedback controllers run through one control law (thesis Eq. 44),
``u(k) = K (r(k) - xh(k)) + (1 + gamma) u(k-1)``. The eMPC record holds its
gain ``K`` and filter constant ``gamma``; the LQR record holds ``K_lqr`` and
``gamma = -1`` (filter pole ``1 + gamma = 0``), which reduces the law to
``u = K_lqr (r - xh)``. This module is the one place that says so: the
design, the verification, the generated C maps and the loops all ask it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LQR_GAMMA", "MAP_KINDS", "RECORD_SOURCES", "FeedbackGains", "map_kind", "record_source", "lqr_gains",
           "controller_gains"]

#: Filter constant of an LQR record: the pole ``1 + gamma`` is 0.
LQR_GAMMA = -1.0

#: The record sets a map holds, one per feedback law ("empc" also serves
#: the controllers without feedback, which read only F0 and the observer).
MAP_KINDS = ("empc", "lqr")

#: What each record set holds in its feedback fields ``K`` and ``gamma``: the
#: name of a design table, or a constant. Every other field of a record is
#: the design table of its own name (``calib.map_record``).
RECORD_SOURCES = {"empc": {"K": "K", "gamma": "gamma"}, "lqr": {"K": "K_lqr", "gamma": LQR_GAMMA}}


@dataclass(frozen=True)
class FeedbackGains:
    """The two gains of the control law at every point.

    Attributes
    ----------
    K : ndarray, (..., 2)
        Feedback gain on ``r - xh``, N m/rad and N m s/rad.
    gamma : ndarray, (...)
        Filter constant, -.
    """

    K: np.ndarray
    gamma: np.ndarray

    @property
    def filter_pole(self) -> np.ndarray:
        """``1 + gamma``, the weight of ``u(k-1)`` in the law."""
        return 1.0 + self.gamma


def map_kind(controller: str) -> str:
    """The record set (:data:`MAP_KINDS`) a loop running ``controller`` reads."""
    return "lqr" if controller == "lqr" else "empc"


def record_source(kind: str, table: str):
    """What a ``kind`` record holds where an eMPC record holds design table ``table``.

    Returns
    -------
    str or float
        A design table name, or a constant (``gamma`` of an LQR record).
    """
    return RECORD_SOURCES[kind].get(table, table)


def lqr_gains(K_lqr, shape) -> FeedbackGains:
    """The LQR law in the record's form: ``K_lqr`` with ``gamma = -1`` of ``shape``."""
    return FeedbackGains(K=np.asarray(K_lqr, dtype=float), gamma=np.full(shape, LQR_GAMMA))


def controller_gains(tables, controller: str) -> FeedbackGains:
    """The gains a record of ``controller`` holds.

    Parameters
    ----------
    tables : object with ``K``, ``gamma`` and ``K_lqr`` arrays
        A :class:`~calib.design.Design` or a :class:`~calib.map_dataset.MapDataset`.
    controller : str
        ``"lqr"``, or any controller reading the eMPC records (see :func:`map_kind`).
    """
    kind = map_kind(controller)
    K, gamma = (record_source(kind, key) for key in ("K", "gamma"))
    return FeedbackGains(K=np.asarray(getattr(tables, K), dtype=float),
                         gamma=np.asarray(getattr(tables, gamma), dtype=float) if isinstance(gamma, str)
                         else np.full(np.shape(tables.gamma), gamma))
