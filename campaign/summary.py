"""Summary of a campaign: quantiles and worst cases per event and metric.

Read column by column from the chunk files, so the memory it needs is one
column of the campaign (8 bytes per variant), whatever the number of
chunks.

Worst case of a metric: the largest magnitude over the variants that ran
(a tip-out's most negative peak torque is its worst). ``settling_time``
``time_to_demand`` and ``shaft_time_to_demand`` that never happened (null) are worse than any
value; for the other metrics null means "did not occur" (no gap traversal,
no sustained oscillation) and is never the worst. Ties go to the lowest
variant index, so the summary is deterministic.
"""

from __future__ import annotations

import json

import numpy as np

from campaign.chunk import CampaignSpec, metric_column
from campaign.distributions import PARAMETERS
from firmware_sim.closed_loop.metrics import METRIC_NAMES, METRIC_UNITS as _METRIC_UNITS

__all__ = ["METRIC_UNITS", "QUANTILES", "NULL_IS_WORST", "read_columns", "summarize", "summary_json",
           "worst_variants"]

#: Unit of each metric (the one definition, :mod:`firmware_sim.closed_loop.metrics`).
METRIC_UNITS = _METRIC_UNITS
#: Quantile levels reported, with their JSON keys.
QUANTILES = {"min": 0.0, "p01": 0.01, "p05": 0.05, "p50": 0.5, "p95": 0.95, "p99": 0.99, "max": 1.0}
NULL_IS_WORST = ("settling_time", "time_to_demand", "shaft_time_to_demand")
#: Errors listed in full in the summary (the rest are counted).
MAX_LISTED_ERRORS = 20


def read_columns(files, columns) -> dict:
    """``{column: numpy array}`` over the chunk files in order (nulls as NaN)."""
    import pyarrow.parquet as pq

    parts = {c: [] for c in columns}
    for f in files:
        t = pq.read_table(f, columns=list(columns))
        for c in columns:
            col = t.column(c)
            if col.type == "string":
                parts[c].append(np.array(col.to_pylist(), dtype=object))
            else:
                parts[c].append(col.cast("float64").to_numpy(zero_copy_only=False))
    return {c: np.concatenate(v) if v else np.array([]) for c, v in parts.items()}


def _score(metric, values):
    score = np.abs(values)
    return np.where(np.isnan(values), np.inf if metric in NULL_IS_WORST else -np.inf, score)


def _plain(x):
    return None if x is None or not np.isfinite(x) else float(x)


def summarize(spec: CampaignSpec, files, n_variants: int) -> dict:
    """Summary dict (see :func:`summary_json` for the file)."""
    base = read_columns(files, ["variant", *PARAMETERS, "error", "ecu_fault_samples"])
    if len(base["variant"]) != n_variants:
        raise RuntimeError(f"campaign files hold {len(base['variant'])} variants, expected {n_variants}")
    failed = np.array([e is not None for e in base["error"]], dtype=bool)
    ok = ~failed
    errs = [{"variant": int(base["variant"][i]), "error": base["error"][i]} for i in np.nonzero(failed)[0]]
    kinds: dict = {}
    for e in errs:
        kind = e["error"].split(":", 1)[0]
        kinds[kind] = kinds.get(kind, 0) + 1

    def params_of(i):
        return {p: float(base[p][i]) for p in PARAMETERS}

    metrics = {}
    for ev in spec.events:
        cols = read_columns(files, [metric_column(ev, m) for m in METRIC_NAMES])
        metrics[ev] = {}
        for m in METRIC_NAMES:
            vals = cols[metric_column(ev, m)]
            good = vals[ok]
            finite = good[np.isfinite(good)]
            entry = {"unit": METRIC_UNITS[m], "count": int(finite.size), "null": int(good.size - finite.size)}
            if finite.size:
                q = np.quantile(finite, list(QUANTILES.values()))
                entry["mean"] = float(np.mean(finite))
                entry["quantiles"] = {k: float(v) for k, v in zip(QUANTILES, q)}
            else:
                entry["mean"], entry["quantiles"] = None, None
            score = np.where(ok, _score(m, vals), -np.inf)
            if score.size and np.max(score) > -np.inf:
                i = int(np.argmax(score))
                entry["worst"] = {"value": _plain(vals[i]), "variant": int(base["variant"][i]),
                                  "parameters": params_of(i)}
            else:
                entry["worst"] = None
            metrics[ev][m] = entry
    return {
        "variants": {
            "total": int(n_variants), "ok": int(ok.sum()), "failed": int(failed.sum()),
            "failed_by_kind": dict(sorted(kinds.items())),
            "errors": errs[:MAX_LISTED_ERRORS],
            "with_ecu_fault": int(np.sum(np.nan_to_num(base["ecu_fault_samples"][ok]) > 0)),
        },
        "parameters": {p: ({"min": float(np.min(base[p])), "max": float(np.max(base[p])), "mean": float(np.mean(base[p]))}
                           if len(base[p]) else None) for p in PARAMETERS},
        "metrics": metrics,
    }


def worst_variants(summary: dict) -> dict:
    """``{variant: [(event, metric), ...]}`` of every worst case in ``summary``."""
    out: dict = {}
    for ev, mets in summary["metrics"].items():
        for m, entry in mets.items():
            if entry["worst"] is not None:
                out.setdefault(entry["worst"]["variant"], []).append((ev, m))
    return dict(sorted(out.items()))


def summary_json(campaign: dict, summary: dict) -> bytes:
    """``summary.json``: ``{"campaign": what was run, **summary}``, no NaN."""
    return (json.dumps({"campaign": campaign, **summary}, indent=2, allow_nan=False) + "\n").encode()
