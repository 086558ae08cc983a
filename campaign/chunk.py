"""One chunk of a campaign: draw its variants, simulate them, return a table.

This is the function the Dask workers run. It is pure in the sense that
matters for a distributed run: its result depends only on the campaign
spec and the variant range, so a chunk lost with a worker is simply run
again elsewhere and gives the same rows.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from campaign.distributions import PARAMETERS, CampaignDistributions, draw_variants, physical_error
from firmware_sim.closed_loop.metrics import METRIC_NAMES

__all__ = ["CampaignSpec", "run_chunk", "simulate_variants", "simulate_variant_metrics", "variant_parameters", "metric_column",
           "chunk_schema", "INT_METRICS"]

#: Metrics that are counts (stored as int64; every other metric is float64).
INT_METRICS = ("gap_openings", "impact_count")


@dataclass(frozen=True)
class CampaignSpec:
    """Everything a worker needs to run any chunk (picklable, sent once).

    Attributes
    ----------
    config : Config
    dataset : MapDataset
        The map (tables the ECU runs); its ``hash`` identifies it.
    scenario : Scenario
    distributions : CampaignDistributions
    engine : {"python", "c"}
    precision : {"float", "double"}
        Real type of the C loop.
    shuffle_hz : float
        Design shuffle frequency at the nominal point, Hz (sets accel_p2p's span).
    controller : str
    sensors : calib.sensor_config.Sensors or None
        What the ECU reads (None: ideal); variant ``j`` draws its sensor
        noise from its own stream (key ``j``), so its metrics do not depend
        on the chunking either.

    The feedforward is the map's (:attr:`feedforward`): the optimal
    feedforward's law of a map that holds one (``feedforward.kind:
    optimal``) under every controller with a feedforward, else the rate
    limiter.
    """

    config: object
    dataset: object
    scenario: object
    distributions: CampaignDistributions
    engine: str = "python"
    precision: str = "float"
    shuffle_hz: float = 5.0
    controller: str = "empc"
    sensors: object = None

    @property
    def feedforward(self) -> str:
        """``optimal`` when the ECU runs the map's law (it holds one and the controller has a
        feedforward: ff, lqr, empc, empc_lash), else ``rate_limiter``."""
        from firmware_sim.ecu.law_loop import LAW_CONTROLLERS

        law = getattr(self.dataset, "feedforward_law", None)
        return "optimal" if law is not None and self.controller in LAW_CONTROLLERS else "rate_limiter"

    @property
    def events(self) -> list[str]:
        return [e.name for e in self.scenario.events]


def metric_column(event: str, metric: str) -> str:
    """Column name of a metric of an event, e.g. ``tip_out.settling_time``."""
    return f"{event}.{metric}"


def chunk_schema(spec: CampaignSpec):
    """The pyarrow schema of every chunk table (fixed, so chunks concatenate)."""
    import pyarrow as pa

    fields = [pa.field("variant", pa.int64(), nullable=False)]
    fields += [pa.field(p, pa.float64(), nullable=False) for p in PARAMETERS]
    fields += [pa.field("ecu_mass", pa.float64(), nullable=False), pa.field("ecu_gear_ratio", pa.float64(), nullable=False),
               pa.field("error", pa.string()), pa.field("ecu_fault_samples", pa.int64())]
    for ev in spec.events:
        for m in METRIC_NAMES:
            fields.append(pa.field(metric_column(ev, m), pa.int64() if m in INT_METRICS else pa.float64()))
    return pa.schema(fields)


def variant_parameters(spec: CampaignSpec, index) -> dict[str, np.ndarray]:
    """Parameters of the variants ``index`` plus what the ECU is told about them."""
    dists = spec.distributions
    out = draw_variants(dists, index)
    n = len(out["variant"])
    out["ecu_mass"] = out["mass"].copy() if dists.ecu_mass == "actual" else np.full(n, dists.nominal_mass)
    out["ecu_gear_ratio"] = (out["gear_ratio"].copy() if dists.ecu_gear_ratio == "actual"
                             else np.full(n, dists.nominal_gear_ratio))
    return out


# Per worker process: one compiled C loop per map and precision (a build
# takes about a second; every chunk of the campaign reuses it).
_C_LIBRARIES: dict = {}


def _loop(spec: CampaignSpec):
    """A constructed ECU loop of the spec's engine (the C build cached per process); with the map's
    optimal feedforward law where :attr:`CampaignSpec.feedforward` says so (the spec's ``LawLoop``, or
    the map's ``AJ_FF_LAW`` build: the same law, bit for bit in double)."""
    if spec.engine == "python":
        if spec.feedforward == "optimal":
            from firmware_sim.ecu.law_loop import LawLoop

            return LawLoop(spec.dataset.tables(spec.controller), spec.controller,
                           law_map=spec.dataset.feedforward_law)
        from firmware_sim.ecu.spec_loop import SpecLoop

        return SpecLoop(spec.dataset.tables(spec.controller), spec.controller)
    from codegen.render import render_map
    from firmware_sim.ecu.c_binding import CLibrary, CLoop

    law = spec.feedforward == "optimal"
    key = (spec.dataset.hash, spec.dataset.name, spec.precision, law)
    if key not in _C_LIBRARIES:
        _C_LIBRARIES[key] = CLibrary(render_map(spec.dataset, law=law), spec.dataset.name, spec.precision)
    return CLoop(_C_LIBRARIES[key], spec.controller)


def _plant(spec: CampaignSpec, params: dict, rows):
    from firmware_sim.vehicle.plant import HybridPlant, PlantParams

    sel = {k: np.asarray(v)[rows] for k, v in params.items()}
    p = PlantParams.from_config(spec.config, mass=sel["mass"], gear_ratio=sel["gear_ratio"], k=sel["k"], c=sel["c"])
    p = dataclasses.replace(p, alpha=sel["alpha"].copy(), grade=sel["grade"].copy())
    return HybridPlant(p, spec.config.controller.ts), sel


def simulate_variants(spec: CampaignSpec, params: dict, rows=None):
    """Closed-loop run of the variants ``params`` (rows ``rows``), full traces.

    Returns
    -------
    SimResult
        Vehicle ``v`` of the result is row ``rows[v]`` of ``params``.
    """
    from firmware_sim.closed_loop.simulate import simulate

    rows = np.arange(len(params["variant"])) if rows is None else np.asarray(rows)
    plant, sel = _plant(spec, params, rows)
    return simulate(spec.scenario, _loop(spec), plant, ecu_mass=sel["ecu_mass"], ecu_gear=sel["ecu_gear_ratio"],
                    sensors=spec.sensors, sensor_keys=np.asarray(params["variant"])[rows])


class _FaultCounter:
    """An ECU loop that counts, per vehicle, the samples with a fault flag."""

    def __init__(self, loop):
        self.loop = loop
        self.controller = loop.controller
        self.samples = None

    def init(self, n, request, mass, gear):
        self.samples = np.zeros(n, dtype=np.int64)
        return self.loop.init(n, request, mass, gear)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        out, state = self.loop.step(state, omega_m, omega_w, request, mass, gear)
        self.samples += np.asarray(out.flags) != 0
        return out, state


def simulate_variant_metrics(spec: CampaignSpec, params: dict, rows=None):
    """Metrics only (memory per vehicle: one event window), of the variants ``params`` (rows ``rows``).

    Returns
    -------
    metrics : list of dict
        ``{event: {metric: value}}`` per row.
    fault_samples : ndarray of int64
        Samples in which the ECU raised a fault flag, per row.
    """
    from firmware_sim.closed_loop.simulate import simulate_metrics

    rows = np.arange(len(params["variant"])) if rows is None else np.asarray(rows)
    plant, sel = _plant(spec, params, rows)
    loop = _FaultCounter(_loop(spec))
    metrics = simulate_metrics(spec.scenario, loop, plant, spec.shuffle_hz, ecu_mass=sel["ecu_mass"],
                               ecu_gear=sel["ecu_gear_ratio"], sensors=spec.sensors,
                               sensor_keys=np.asarray(params["variant"])[rows])
    return metrics, loop.samples


#: Metrics that are finite in every run whose response is finite.
_ALWAYS_FINITE = ("peak_shaft_torque", "accel_p2p", "jerk_rms")


def _finite_error(metrics: dict) -> Optional[str]:
    for ev, mets in metrics.items():
        for m in _ALWAYS_FINITE:
            if mets[m] is None or not np.isfinite(mets[m]):
                return f"simulation: non-finite response in {ev} ({m} {mets[m]})"
    return None


def _simulate_rows(spec, params, rows):
    """``{row: (metrics, faults, error)}``: one batch, or one by one if the batch fails."""
    out = {}
    if not len(rows):
        return out
    try:
        metrics, faults = simulate_variant_metrics(spec, params, rows)
    except Exception:  # noqa: BLE001 - isolate the variant that breaks the batch
        if len(rows) == 1:
            raise
        for r in rows:
            try:
                out.update(_simulate_rows(spec, params, [r]))
            except Exception as exc:  # noqa: BLE001 - recorded, the campaign goes on
                out[r] = (None, None, f"simulation: {type(exc).__name__}: {exc}".replace("\n", " "))
        return out
    for v, r in enumerate(rows):
        err = _finite_error(metrics[v])
        out[r] = (None, None, err) if err else (metrics[v], int(faults[v]), None)
    return out


def run_chunk(spec: CampaignSpec, start: int, stop: int):
    """Variants ``start .. stop-1``: parameters, metrics, error; a pyarrow Table.

    A variant with unphysical parameters or whose simulation raises or goes
    non-finite gets its ``error`` set and null metrics; the others are
    unaffected (their rows are bit-identical to a run without it).
    """
    import pyarrow as pa

    params = variant_parameters(spec, np.arange(start, stop))
    n = stop - start
    errors: list = [None] * n
    for r in range(n):
        for name in PARAMETERS:
            err = physical_error(name, float(params[name][r]))
            if err:
                errors[r] = f"parameters: {err}"
                break
    results = _simulate_rows(spec, params, [r for r in range(n) if errors[r] is None])
    faults: list = [None] * n
    columns = {}
    for ev in spec.events:
        for m in METRIC_NAMES:
            columns[metric_column(ev, m)] = [None] * n
    for r, (met, flt, err) in results.items():
        if err:
            errors[r] = err
            continue
        faults[r] = flt
        for ev in spec.events:
            for m in METRIC_NAMES:
                columns[metric_column(ev, m)][r] = met[ev][m]
    schema = chunk_schema(spec)
    data = {k: params[k] for k in ("variant", *PARAMETERS, "ecu_mass", "ecu_gear_ratio")}
    data["error"] = errors
    data["ecu_fault_samples"] = faults
    data.update(columns)
    return pa.table({f.name: pa.array(data[f.name], type=f.type) for f in schema}, schema=schema)
