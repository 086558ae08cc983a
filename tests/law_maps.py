"""A map with an optimal feedforward law without fitting one (seconds instead of a sweep): for the
tests that check the ``AJ_FF_LAW`` build's code (C against the spec, static analysis, sanitizers,
the A2L), not the law's values. ``calib sweep``'s own fitted law is run through the C loop by
tests/test_feedforward_map.py."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calib.feedforward_law import CLASS_BOUNDS, TAPS

#: Low-pass FIRs summing to 1 (step responses within [0, 1]), one per class, and a slope factor per class.
KERNELS = ((0.25, 0.2, 0.15, 0.12, 0.1, 0.08, 0.05, 0.03, 0.02),
           (0.1, 0.1, 0.15, 0.2, 0.15, 0.1, 0.1, 0.05, 0.03, 0.02),
           (0.5, 0.3, 0.1, 0.05, 0.03, 0.02))
SLOPES = (1.4, 1.0, 0.7)


def with_synthetic_law(dataset):
    """``dataset`` (a MapDataset) with a ``feedforward_law``: at grid point (i, j) each class's taps are
    ``w KERNELS[class] + (1 - w)`` times a unit tap, ``w`` from 0.4 to 1 over the grid (so the nearest
    point matters), slope factors :data:`SLOPES` scaled by ``w`` per feedback set, the shuffle period
    0.15-0.25 s; status 0 everywhere."""
    nm, ng, nc = dataset.mass_axis.size, dataset.gear_axis.size, len(CLASS_BOUNDS) + 1
    w = 0.4 + 0.6 * (np.arange(nm)[:, None] * ng + np.arange(ng)[None, :]) / max(nm * ng - 1, 1)
    kernels = np.zeros((nc, TAPS))
    for k, kern in enumerate(KERNELS):
        kernels[k, :len(kern)] = kern
    unit = np.zeros(TAPS)
    unit[0] = 1.0
    taps = w[:, :, None, None] * kernels[None, None] + (1.0 - w)[:, :, None, None] * unit
    law = {"class_bounds": list(CLASS_BOUNDS), "tap_bound": None, "shuffle_period": 0.15 + 0.1 * w}
    for n, fb in enumerate(("ff", "lqr", "empc")):
        shape = (nm, ng, nc)
        law[fb] = {"slope_factor": np.asarray(SLOPES)[None, None, :] * (0.8 + 0.2 * n + 0.2 * w[:, :, None]),
                   "taps": taps.copy(), "status": np.zeros(shape, dtype=np.int64),
                   "held_out_jerk_ratio_median": np.ones(shape), "held_out_jerk_ratio_max": np.ones(shape)}
    return replace(dataset, feedforward_law=law)
