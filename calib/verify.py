"""Re-verification of a map: stability on the grid, between breakpoints and
under model error.

Works from the map's own tables (as written, e.g. read back from an older
sidecar), not from a fresh design: the plant is rebuilt exactly from the
config at every checked point, the controller and observer come from the
tables, so what is checked is what the ECU would run.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from calib.loop_matrix import closed_loop_matrix, spectral_radius
from calib.config import Config
from calib.map_dataset import MapDataset
from calib.model import discrete_plant
from calib.sweep import midpoint_radii

__all__ = ["Check", "stability_checks", "robust_radii", "robustness_box"]


@dataclass
class Check:
    """One verification result.

    Attributes
    ----------
    name : str
        Pinned identifier, e.g. ``grid_stability_empc``.
    passed : bool
    value : float
        The measured worst case.
    limit : str
        The rule, e.g. ``"< 0.999"``.
    where : dict
        Operating point / perturbation / vehicle of the worst case.
    """

    name: str
    passed: bool
    value: float
    limit: str
    where: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        value = float(self.value)
        return {"name": self.name, "passed": bool(self.passed), "value": value if np.isfinite(value) else None,
                "limit": self.limit, "where": self.where}


def _argmax(arr):
    return np.unravel_index(int(np.argmax(arr)), arr.shape)


def stability_checks(config: Config, t: MapDataset) -> list[Check]:
    """Grid points and cell midpoints, eMPC and LQR, plus the filter pole.

    Parameters
    ----------
    config : Config
        The plant and the stability margin.
    t : MapDataset
        The map's tables.
    """
    mass_axis, gear_axis = t.mass_axis, t.gear_axis
    limit = 1.0 - config.verification.stability_margin
    mm, gg = np.meshgrid(mass_axis, gear_axis, indexing="ij")
    A, B = discrete_plant(config, mm, gg)
    grid = {
        "empc": spectral_radius(closed_loop_matrix(A, B, t.K, 1.0 + t.gamma, t.L, t.A, t.B)),
        "lqr": spectral_radius(closed_loop_matrix(A, B, t.K_lqr, np.zeros(t.gamma.shape), t.L, t.A, t.B)),
    }
    mid = dict(zip(("empc", "lqr"), midpoint_radii(config, mass_axis, gear_axis, t)))
    mmid, gmid = 0.5 * (mass_axis[:-1] + mass_axis[1:]), 0.5 * (gear_axis[:-1] + gear_axis[1:])
    out = []
    for kind in ("empc", "lqr"):
        a, b = _argmax(grid[kind])
        out.append(Check(f"grid_stability_{kind}", bool(np.all(grid[kind] < limit)), float(grid[kind][a, b]),
                         f"< {limit:.9g}", {"mass": float(mass_axis[a]), "gear_ratio": float(gear_axis[b])}))
        a, b = _argmax(mid[kind])
        out.append(Check(f"midpoint_stability_{kind}", bool(np.all(mid[kind] < limit)), float(mid[kind][a, b]),
                         f"< {limit:.9g}", {"mass": float(mmid[a]), "gear_ratio": float(gmid[b])}))
    pole = np.abs(1.0 + t.gamma)
    a, b = _argmax(pole)
    out.append(Check("filter_pole", bool(np.all(pole < 1.0)), float(1.0 + t.gamma[a, b]), "in (-1, 1)",
                     {"mass": float(mass_axis[a]), "gear_ratio": float(gear_axis[b])}))
    return out


def robust_radii(config: Config, t: MapDataset):
    """Spectral radii when the plant's mass, stiffness and damping differ from the map's.

    At every grid point the controller and observer are the table entries
    for the nominal point, the plant has mass ``m (1 + dm)``, stiffness
    ``k (1 + dk)`` and damping ``c (1 + dc)`` for every corner, face centre
    and the centre of the box (3^3 combinations).

    Returns
    -------
    combos : ndarray, (27, 3)
        The ``(dm, dk, dc)`` fractions, -.
    radii : dict
        ``"empc"``, ``"lqr"`` -> radius array (27, n_mass, n_gear), -.
    """
    ver = config.verification
    fr = (ver.robust_mass_fraction, ver.robust_stiffness_fraction, ver.robust_damping_fraction)
    combos = np.array(list(itertools.product(*[(-f, 0.0, f) for f in fr])))  # (27, 3)
    mm, gg = np.meshgrid(t.mass_axis, t.gear_axis, indexing="ij")
    dm, dk, dc = (combos[:, j][:, None, None] for j in range(3))
    A, B = discrete_plant(config, mm[None] * (1.0 + dm), gg[None], 1.0 + dk, 1.0 + dc)
    radii = {}
    for kind, K, g in (("empc", t.K, 1.0 + t.gamma), ("lqr", t.K_lqr, np.zeros(t.gamma.shape))):
        radii[kind] = spectral_radius(closed_loop_matrix(A, B, K[None], g[None], t.L[None], t.A[None], t.B[None]))
    return combos, radii


def robustness_box(config: Config, t: MapDataset, robust=None) -> list[Check]:
    """Worst spectral radius over the robustness box (:func:`robust_radii`), eMPC and LQR,
    ``< 1 - robust_stability_margin``.

    Parameters
    ----------
    robust : tuple, optional
        What :func:`robust_radii` returned for ``config`` and ``t``, when the
        caller needs the radii too (computed here otherwise).
    """
    mass_axis, gear_axis = t.mass_axis, t.gear_axis
    limit = 1.0 - config.verification.robust_stability_margin
    combos, radii = robust if robust is not None else robust_radii(config, t)
    out = []
    for kind, r in radii.items():
        c, a, b = _argmax(r)
        out.append(Check(f"robust_stability_{kind}", bool(np.all(r < limit)), float(r[c, a, b]), f"< {limit:.9g}", {
            "mass": float(mass_axis[a]), "gear_ratio": float(gear_axis[b]),
            "mass_error": float(combos[c, 0]), "stiffness_error": float(combos[c, 1]),
            "damping_error": float(combos[c, 2])}))
    return out
