"""The spread vehicle batch of the bench and its tests: mass, shaft stiffness and damping varied.

One definition, so the bench's timing and memory rows and the tests of the
metrics-only batch simulate the same vehicles.
"""

from __future__ import annotations

import numpy as np

from firmware_sim.vehicle.plant import PlantParams

__all__ = ["MASS_RANGE", "SHAFT_SPREAD", "spread_batch"]

#: Vehicle mass range, kg: the default config's map axis (empty van to full load).
MASS_RANGE = (1650.0, 3150.0)
#: Relative spread of the half-shaft stiffness k and damping c about the config's values.
SHAFT_SPREAD = (0.8, 1.2)


def spread_batch(config, n: int, seed: int = 0) -> PlantParams:
    """``n`` vehicles: mass uniform in :data:`MASS_RANGE` (kg), k and c
    (N m/rad, N m s/rad) the config's times a factor uniform in
    :data:`SHAFT_SPREAD`, drawn in that order from ``default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    return PlantParams.from_config(config, mass=rng.uniform(*MASS_RANGE, n),
                                   k=config.vehicle.k * rng.uniform(*SHAFT_SPREAD, n),
                                   c=config.vehicle.c * rng.uniform(*SHAFT_SPREAD, n))
