"""A map with an optimal feedforward law without fitting one (seconds instead of a sweep): for the
tests that check the ``AJ_FF_LAW`` build's code (static analysis, sanitizers), not the law's values."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calib.feedforward_law import CLASS_BOUNDS, TAPS

#: A low-pass FIR summing to 1 (its step response within [0, 1]), and a slope factor per class.
KERNEL = (0.25, 0.2, 0.15, 0.12, 0.1, 0.08, 0.05, 0.03, 0.02)
SLOPES = (1.4, 1.0, 0.7)


def with_synthetic_law(dataset, period: float = 0.2):
    """``dataset`` (a MapDataset) with a ``feedforward_law`` of :data:`KERNEL` and :data:`SLOPES` at
    every grid point, class and feedback (status 0), shuffle period ``period`` s."""
    shape = (dataset.mass_axis.size, dataset.gear_axis.size, len(CLASS_BOUNDS) + 1)
    taps = np.zeros(shape + (TAPS,))
    taps[..., :len(KERNEL)] = KERNEL
    one = {"slope_factor": np.broadcast_to(np.array(SLOPES), shape).copy(), "taps": taps,
           "status": np.zeros(shape, dtype=np.int64), "held_out_jerk_ratio_median": np.ones(shape),
           "held_out_jerk_ratio_max": np.ones(shape)}
    law = {"class_bounds": list(CLASS_BOUNDS), "tap_bound": None, "shuffle_period": np.full(shape[:2], period),
           **{fb: {k: v.copy() for k, v in one.items()} for fb in ("ff", "lqr", "empc")}}
    return replace(dataset, feedforward_law=law)
