"""Re-verification of a map: stability on the grid, between breakpoints and
under model error.

Works from the map's own tables (as written, e.g. read back from an older
sidecar), not from a fresh design: the plant is rebuilt exactly from the
config at every checked point, the controller and observer come from the
tables, so what is checked is what the ECU would run. The checks and their
names are those of :mod:`calib.acceptance`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from calib.acceptance import Check, map_stability_checks, radius_check
from calib.config import Config
from calib.controllers import MAP_KINDS, controller_gains
from calib.loop_matrix import closed_loop_matrix, spectral_radius
from calib.map_dataset import MapDataset
from calib.model import discrete_plant
from calib.sweep import midpoint_radii

__all__ = ["stability_checks", "grid_radii", "RobustRadii", "robust_radii", "robustness_box"]


def stability_checks(config: Config, t: MapDataset) -> list[Check]:
    """Grid points and cell midpoints, eMPC and LQR, plus the filter pole.

    Parameters
    ----------
    config : Config
        The plant and the stability margin.
    t : MapDataset
        The map's tables.
    """
    from dataclasses import asdict

    from calib.map_bands import band_check

    mid = midpoint_radii(config, t.mass_axis, t.gear_axis, t)
    return map_stability_checks(config.verification.stability_margin, t.mass_axis, t.gear_axis,
                                grid_radii(config, t), controller_gains(t, "empc").filter_pole, mid) + [
        band_check(asdict(t.scalars), {kind: t.tables(kind) for kind in MAP_KINDS})]


def grid_radii(config: Config, t: MapDataset) -> dict:
    """Closed-loop radii at the grid points: exact plant, the map's controller and observer.

    Returns
    -------
    dict
        :data:`~calib.controllers.MAP_KINDS` -> radius array (n_mass, n_gear), -.
    """
    mm, gg = np.meshgrid(t.mass_axis, t.gear_axis, indexing="ij")
    A, B = discrete_plant(config, mm, gg)
    grid = {}
    for kind in MAP_KINDS:
        gains = controller_gains(t, kind)
        grid[kind] = spectral_radius(closed_loop_matrix(A, B, gains.K, gains.filter_pole, t.L, t.A, t.B))
    return grid


@dataclass(frozen=True)
class RobustRadii:
    """Spectral radii over the robustness box.

    Attributes
    ----------
    combos : ndarray, (27, 3)
        The ``(dm, dk, dc)`` fractions of mass, stiffness and damping, -.
    radii : dict
        :data:`~calib.controllers.MAP_KINDS` -> radius array (27, n_mass, n_gear), -.
    """

    combos: np.ndarray
    radii: dict


def robust_radii(config: Config, t: MapDataset) -> RobustRadii:
    """Spectral radii when the plant's mass, stiffness and damping differ from the map's.

    At every grid point the controller and observer are the table entries
    for the nominal point, the plant has mass ``m (1 + dm)``, stiffness
    ``k (1 + dk)`` and damping ``c (1 + dc)`` for every corner, face centre
    and the centre of the box (3^3 combinations).
    """
    ver = config.verification
    fr = (ver.robust_mass_fraction, ver.robust_stiffness_fraction, ver.robust_damping_fraction)
    combos = np.array(list(itertools.product(*[(-f, 0.0, f) for f in fr])))  # (27, 3)
    mm, gg = np.meshgrid(t.mass_axis, t.gear_axis, indexing="ij")
    dm, dk, dc = (combos[:, j][:, None, None] for j in range(3))
    A, B = discrete_plant(config, mm[None] * (1.0 + dm), gg[None], 1.0 + dk, 1.0 + dc)
    radii = {}
    for kind in MAP_KINDS:
        gains = controller_gains(t, kind)
        radii[kind] = spectral_radius(closed_loop_matrix(A, B, gains.K[None], gains.filter_pole[None], t.L[None],
                                                         t.A[None], t.B[None]))
    return RobustRadii(combos, radii)


def robustness_box(config: Config, t: MapDataset, robust=None) -> list[Check]:
    """Worst spectral radius over the robustness box (:func:`robust_radii`), eMPC and LQR,
    ``< 1 - robust_stability_margin``.

    Parameters
    ----------
    robust : RobustRadii, optional
        What :func:`robust_radii` returned for ``config`` and ``t``, when the
        caller needs the radii too (computed here otherwise).
    """
    box = robust if robust is not None else robust_radii(config, t)

    def where(idx):
        c, a, b = idx
        return {"mass": float(t.mass_axis[a]), "gear_ratio": float(t.gear_axis[b]),
                "mass_error": float(box.combos[c, 0]), "stiffness_error": float(box.combos[c, 1]),
                "damping_error": float(box.combos[c, 2])}

    return [radius_check(f"robust_stability_{kind}", r, config.verification.robust_stability_margin, where)
            for kind, r in box.radii.items()]
