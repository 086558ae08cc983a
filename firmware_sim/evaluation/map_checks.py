"""Every check of ``calib verify`` on one map, and the ``verify.json`` content.

Stability at the grid points and cell midpoints and the robustness box
(:mod:`calib.verify`), plus the closed-loop batch simulation
(:mod:`firmware_sim.evaluation.sim_checks`), in one list of
:class:`~calib.acceptance.Check`. ``calib verify``, ``calib verify
EDITED.dcm`` and ``calib report`` all call :func:`verification`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple, Optional

import numpy as np

from calib.map_dataset import MapDataset
from calib.verify import robust_radii, robustness_box, stability_checks
from calib.lash import APPROACH_LADDER
from firmware_sim.evaluation.approach_design import resolve_approach
from firmware_sim.evaluation.sim_checks import simulation_checks

__all__ = ["VerifyRun", "verification", "release_gate", "DcmVerification", "verify_dcm", "law_edited", "GATE_SCENARIO",
           "designed_map"]

#: The scenario of the release gate's batch simulation (``calib verify``'s default).
GATE_SCENARIO = "thesis"


class VerifyRun(NamedTuple):
    """What :func:`verification` found.

    Attributes
    ----------
    checks : list of Check
    report : dict
        What ``verify.json`` holds.
    batch : SimResult or None
        The batch simulation (one column per sampled vehicle), when asked
        for (``keep_batch``).
    robust : RobustRadii
        :class:`calib.verify.RobustRadii` of :func:`calib.verify.robust_radii`: the box and
        the radius of every combination at every grid point.
    """

    checks: list
    report: dict
    batch: object
    robust: tuple


def verification(dataset: MapDataset, label: str, scenario, n_vehicles=None, progress=None,
                 keep_batch: bool = False) -> VerifyRun:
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
    keep_batch : bool
        Keep the batch simulation's whole run in ``batch`` (for figures;
        otherwise None, and the run keeps only its metrics).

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
    sim = simulation_checks(config, dataset, scenario, n, progress, keep_result=keep_batch)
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


def release_gate(result, *, allow_unstable: bool = False, progress=None, law_progress=None):
    """The one release gate of a swept map: every check of ``calib verify``.

    The map is marked verified (sidecar ``verification.passed``, the
    ``<NAME>_VERIFIED`` macro, hence what ``aj_init`` accepts) only when
    the stability checks of the sweep *and* every check of
    :func:`verification` on the map, with its default scenario
    (:data:`GATE_SCENARIO`) and vehicles, pass. ``calib verify``, ``calib
    report`` and ``calib import-dcm`` run the same function on the same
    tables, so each gives the same verdict.

    Parameters
    ----------
    result : calib.sweep.SweepResult
    allow_unstable : bool
        Record that the map is written although it failed.
    progress : callable, optional
    law_progress : callable, optional
        Progress of the optimal-feedforward fit (``feedforward.kind: optimal``: the law at
        every grid point, before the checks, which verify it too; not for a map whose
        design is unstable).

    Returns
    -------
    dataset : MapDataset
        The map, its ``verification`` record holding the gate's verdict:
        ``passed``, ``allow_unstable``, ``violations`` (the failed checks,
        worst first) and ``gate`` (scenario, vehicles and every check's
        name, verdict, value and limit), besides the sweep's stability
        record.
    run : VerifyRun
    """

    from calib.acceptance import failed
    from calib.sweep import map_dataset
    from firmware_sim.vehicle.scenario import load_scenario

    scenario = load_scenario(GATE_SCENARIO)
    dataset = map_dataset(result, allow_unstable=allow_unstable)
    # The optimal feedforward's law is part of what the gate verifies; it depends on the
    # contact tables only, which the approach choice below leaves as they are.
    law = _feedforward_law(dataset, law_progress) if result.ok else None
    dataset = replace(dataset, feedforward_law=law)
    run = verification(dataset, "calib sweep", scenario, None, progress)
    approach = None
    if result.config.lash.approach_scale == "auto" and result.ok:
        # The vehicle's own approach speed (approach_design): the gate's run
        # is the first try; a slower factor, if needed, is verified again.
        result, approach = resolve_approach(result, scenario, run.checks)
        dataset = replace(map_dataset(result, allow_unstable=allow_unstable), feedforward_law=law)
        if approach["scale"] != APPROACH_LADDER[0]:
            run = verification(dataset, "calib sweep", scenario, None, progress)
        else:  # the same tables: only the config (and so the hash) now records the factor
            run = run._replace(report={**run.report, "hash": dataset.hash})
    passed = all(c.passed for c in run.checks)
    ver = dict(dataset.verification)
    ver["passed"] = passed
    ver["allow_unstable"] = bool(allow_unstable and not passed)
    ver["violations"] = [str(c) for c in failed(run.checks)]
    ver["gate"] = {"scenario": GATE_SCENARIO, "vehicles": int(dataset.config.verification.sample_vehicles),
                   "checks": [{"name": c.name, "passed": bool(c.passed),
                               "value": float(c.value) if np.isfinite(c.value) else None, "limit": c.limit}
                              for c in run.checks]}
    if approach is not None:
        ver["lash_approach"] = approach
    return replace(dataset, verification=ver), run


def _feedforward_law(dataset, progress=None):
    """The map's optimal-feedforward law (``feedforward.kind: optimal``), else None."""
    if dataset.config.feedforward.kind != "optimal":
        return None
    from calib.feedforward_map import law_map

    return law_map(dataset, progress)


def designed_map(config, *, allow_large: bool = False, allow_unstable: bool = False, law: bool = True):
    """The map ``calib sweep`` would write for ``config``, without the rest of its gate.

    The sweep, with ``lash.approach_scale: auto`` resolved exactly as
    :func:`release_gate` resolves it (the same tries, the same choice), so
    ``calib verify CONFIG``, ``calib simulate CONFIG`` and the other
    commands that take a config run the tables the sweep writes.

    ``law``: with ``feedforward.kind: optimal``, fit the law as the sweep does
    (False: leave it out, for a caller that runs the rate limiter only).

    Returns
    -------
    result : calib.sweep.SweepResult
    dataset : MapDataset
        Its ``verification`` the sweep's stability record (plus
        ``lash_approach`` where ``auto`` was resolved).
    """

    from calib.sweep import map_dataset, sweep
    from firmware_sim.vehicle.scenario import load_scenario

    result = sweep(config, allow_large=allow_large)
    # An unstable design fails the gate whatever its approach: nothing to choose.
    if config.lash.approach_scale != "auto" or not result.ok:
        dataset = map_dataset(result, allow_unstable=allow_unstable)
        return result, replace(dataset, feedforward_law=_feedforward_law(dataset) if result.ok and law else None)
    result, approach = resolve_approach(result, load_scenario(GATE_SCENARIO))
    dataset = map_dataset(result, allow_unstable=allow_unstable)
    return result, replace(dataset, verification={**dataset.verification, "lash_approach": approach},
                           feedforward_law=_feedforward_law(dataset) if law else None)


@dataclass
class DcmVerification:
    """Result of verifying an edited DCM file against its map.

    Attributes
    ----------
    config : Config
        The map's config with the file's scalar edits.
    edited : dict
        The map (plain sidecar data) with the file's values; radii, verification
        and hash still those of the original.
    original : dict
        The map as loaded.
    changes : list of CellChange
    checks : list of Check
    simulation : dict
        Summary of the batch simulation (as in ``verify.json``).
    law : str or None
        What happened to the optimal feedforward's law (a map of kind optimal): ``"refitted"`` on the
        edited tables (no law cell edited, now or in a parent import); ``"kept as edited"`` (the law
        holds an edit and no table or scalar changed); ``"refitted, edited points kept"`` (both: the
        grid points holding an edited class stay as edited, the others are refitted); None without a
        law.
    """

    config: object
    edited: dict
    original: dict
    changes: list
    checks: list
    simulation: dict
    law: Optional[str] = None

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def report(self, source) -> dict:
        """The ``verify.json`` of this verification; ``source`` names the DCM file."""
        from calib.acceptance import worst_check

        ver = self.config.verification
        return {
            "source": str(source), "name": self.original["name"], "map_hash": self.original["hash"],
            "passed": self.passed,
            "changes": [c.as_dict() for c in self.changes],
            **({"feedforward_law": self.law} if self.law is not None else {}),
            "worst_check": worst_check(self.checks).name,
            "checks": [c.as_dict() for c in self.checks],
            "robustness_box": {"mass_fraction": ver.robust_mass_fraction,
                               "stiffness_fraction": ver.robust_stiffness_fraction,
                               "damping_fraction": ver.robust_damping_fraction},
            "simulation": self.simulation,
        }


def law_edited(changes, plain: dict) -> bool:
    """The map's optimal feedforward law holds an engineer's edit: a change
    (:class:`codegen.dcm_edit.CellChange`) is to a law cell (``<name>_ff_law_*``), or the map
    ``plain`` (the parent) already holds an edited class (status 4, from an earlier import)."""
    from calib.feedforward_map import edited_points

    law = plain.get("feedforward_law")
    if law is None:
        return False
    return any(c.table.startswith(f"{plain['name']}_ff_law_") for c in changes) or bool(edited_points(law))


def verify_dcm(dcm_path, map_path, scenario, n_vehicles=None, progress=None) -> DcmVerification:
    """Apply ``dcm_path`` to the map sidecar ``map_path`` and run every verify check.

    Parameters
    ----------
    dcm_path, map_path : path
    scenario : Scenario
        Scenario of the batch simulation.
    n_vehicles : int, optional
        Vehicles in the batch simulation (default ``verification.sample_vehicles``).
    progress : callable, optional
        Passed to :func:`verification`.

    Raises
    ------
    CalibError
        Bad input (the sidecar or the DCM file), one line.
    """
    from calib.config import parse_config
    from calib.errors import CalibError
    from codegen.dcm_edit import read_dcm_edits
    from codegen.serialize import to_plain
    from codegen.sidecar import load_sidecar

    loaded = load_sidecar(map_path)
    original = to_plain(loaded.as_dict())
    original["hash"] = loaded.hash
    edited, changes = read_dcm_edits(dcm_path, original)
    config = parse_config(edited["config"], f"{dcm_path}: edited scalars")
    try:
        dataset = MapDataset.from_dict(edited, config, str(dcm_path))
    except ValueError as exc:
        raise CalibError(str(exc)) from None
    # The law is fitted on the tables it runs with (an edited gain, observer or K_ff moves it): the
    # edited map is verified, and imported, with its own. A law that holds an engineer's edit (now or
    # from an earlier import: codegen.dcm_edit) is never refitted over: its edited grid points stay as
    # edited, and only when a table or scalar changed too are the other points refitted.
    name = original["name"]
    tables_changed = any(not c.table.startswith(f"{name}_ff_law_") for c in changes)
    law = None
    if law_edited(changes, original):
        law = "kept as edited"
        if tables_changed:
            from calib.feedforward_map import keep_edited_points

            fitted = _feedforward_law(dataset)
            if fitted is not None:
                dataset = replace(dataset, feedforward_law=keep_edited_points(fitted, dataset.feedforward_law))
                law = "refitted, edited points kept"
    else:  # also a kind-optimal map that holds no law (written with --allow-unstable) gets one fitted
        dataset = replace(dataset, feedforward_law=_feedforward_law(dataset))
        law = None if dataset.feedforward_law is None else "refitted"
    if dataset.feedforward_law is not None and law != "kept as edited":
        edited = {**edited, "feedforward_law": to_plain(dataset.feedforward_law)}
    run = verification(dataset, str(dcm_path), scenario, n_vehicles, progress)
    return DcmVerification(config, edited, original, changes, run.checks, run.report["simulation"], law)
