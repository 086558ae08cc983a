"""Every check of ``calib verify`` on one map, and the ``verify.json`` content.

Stability at the grid points and cell midpoints and the robustness box
(:mod:`calib.verify`), plus the closed-loop batch simulation
(:mod:`firmware_sim.sim_checks`), in one list of
:class:`~calib.acceptance.Check`. ``calib verify``, ``calib verify
EDITED.dcm`` and ``calib report`` all call :func:`verification`.
"""

from __future__ import annotations

from typing import NamedTuple

from calib.map_dataset import MapDataset
from calib.verify import robust_radii, robustness_box, stability_checks
from firmware_sim.sim_checks import simulation_checks

__all__ = ["VerifyRun", "verification"]


class VerifyRun(NamedTuple):
    """What :func:`verification` found.

    Attributes
    ----------
    checks : list of Check
    report : dict
        What ``verify.json`` holds.
    batch : SimResult
        The batch simulation (one column per sampled vehicle).
    robust : RobustRadii
        :class:`calib.verify.RobustRadii` of :func:`calib.verify.robust_radii`: the box and
        the radius of every combination at every grid point.
    """

    checks: list
    report: dict
    batch: object
    robust: tuple


def verification(dataset: MapDataset, label: str, scenario, n_vehicles=None, progress=None) -> VerifyRun:
    """Every check of ``calib verify`` on a map, and the ``verify.json`` content.

    Parameters
    ----------
    dataset : MapDataset
    label : str
        Where the map came from (``source`` in ``verify.json``).
    scenario : Scenario
        Scenario of the batch simulation.
    n_vehicles : int, optional
        Vehicles in the batch simulation (default ``verification.sample_vehicles``).
    progress : callable, optional
        Progress callback of the batch simulation.

    Returns
    -------
    VerifyRun

    Raises
    ------
    ValueError
        ``n_vehicles`` below 1 (the CLI refuses it first, naming its flag).
    """
    config = dataset.config
    n = n_vehicles if n_vehicles is not None else config.verification.sample_vehicles
    if n < 1:
        raise ValueError(f"n_vehicles must be at least 1 (got {n})")
    sim = simulation_checks(config, dataset, scenario, n, progress)
    robust = robust_radii(config, dataset)
    checks = stability_checks(config, dataset) + robustness_box(config, dataset, robust) + sim.checks
    ver = config.verification
    report = {
        "source": label, "name": dataset.name, "hash": dataset.hash, "tool_version": dataset.tool_version,
        "passed": all(c.passed for c in checks),
        "checks": [c.as_dict() for c in checks],
        "robustness_box": {"mass_fraction": ver.robust_mass_fraction, "stiffness_fraction": ver.robust_stiffness_fraction,
                           "damping_fraction": ver.robust_damping_fraction},
        "simulation": sim.summary,
    }
    return VerifyRun(checks, report, sim.result, robust)
