"""Figures and traces of a campaign: distributions per metric, worst cases.

* ``plots/metrics-<event>.png``: per metric of that event, a histogram and
  the empirical CDF over the variants that ran;
* ``plots/worst-<event>.png``: the variants that are the worst case of some
  metric of that event, re-simulated with full traces, next to the nominal
  vehicle (the one the map assumes);
* ``worst/variant-<index>.csv`` and ``worst/nominal.csv``: those full traces
  (the columns of ``calib simulate``'s CSV).

PNGs are rendered with Agg and without metadata, so the same campaign gives
the same bytes.
"""

from __future__ import annotations

import io

import numpy as np

from campaign.chunk import INT_METRICS, CampaignSpec, metric_column, simulate_variants, variant_parameters
from campaign.distributions import PARAMETERS
from campaign.summary import METRIC_UNITS, read_columns, worst_variants
from firmware_sim.closed_loop.metrics import METRIC_NAMES

__all__ = ["metric_figures_png", "worst_case_outputs", "nominal_parameters"]


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def metric_figures_png(spec: CampaignSpec, files) -> dict[str, bytes]:
    """``{"plots/metrics-<event>.png": png}``: per metric a histogram and its CDF.

    One figure per event, one panel per metric: bars are the histogram
    (left axis, variants), the line the empirical CDF (right axis).
    """
    plt = _pyplot()
    ok = np.array([e is None for e in read_columns(files, ["error"])["error"]], dtype=bool)
    out = {}
    for ev in spec.events:
        cols = read_columns(files, [metric_column(ev, m) for m in METRIC_NAMES])
        rows = -(-len(METRIC_NAMES) // 5)
        fig, axes = plt.subplots(rows, 5, figsize=(16, 3.2 * rows), dpi=80)
        for ax, m in zip(axes.ravel(), METRIC_NAMES):
            v = cols[metric_column(ev, m)][ok]
            v = v[np.isfinite(v)]
            ax.set_title(f"{m} (n = {v.size})", fontsize=8)
            ax.set_xlabel(METRIC_UNITS[m], fontsize=7)
            ax.tick_params(labelsize=6)
            ax.grid(True, alpha=0.3)
            if not v.size:
                ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes, fontsize=8)
                continue
            if m in INT_METRICS:
                bins = np.arange(v.min() - 0.5, v.max() + 1.5)
            else:
                bins = 40 if np.ptp(v) > 0 else 1
            ax.hist(v, bins=bins, color="tab:blue", alpha=0.7)
            cdf = ax.twinx()
            s = np.sort(v)
            cdf.step(s, np.arange(1, s.size + 1) / s.size, where="post", color="tab:red", lw=1.0)
            cdf.set_ylim(0, 1.02)
            cdf.tick_params(labelsize=6, colors="tab:red")
        axes[0, 0].set_ylabel("variants (bars)", fontsize=7)
        fig.suptitle(f"{spec.scenario.name}: {ev}, distribution per metric (red: CDF, fraction <= x)", fontsize=10)
        fig.subplots_adjust(left=0.04, right=0.97, top=0.9, bottom=0.08, wspace=0.45, hspace=0.45)
        out[f"plots/metrics-{ev}.png"] = _png(fig)
    return out


def nominal_parameters(spec: CampaignSpec) -> dict[str, np.ndarray]:
    """The vehicle the map assumes, in the layout of :func:`variant_parameters` (variant -1)."""
    d = spec.distributions
    cfg = spec.config
    nominal = {"mass": d.nominal_mass, "k": cfg.vehicle.k, "c": cfg.vehicle.c, "alpha": cfg.vehicle.alpha,
               "gear_ratio": d.nominal_gear_ratio, "grade": cfg.road_load.grade}
    out = {"variant": np.array([-1], dtype=np.int64)}
    out.update({p: np.array([float(nominal[p])]) for p in PARAMETERS})
    out["ecu_mass"], out["ecu_gear_ratio"] = np.array([d.nominal_mass]), np.array([d.nominal_gear_ratio])
    return out


def worst_case_outputs(spec: CampaignSpec, summary: dict, pre: float = 0.25, post: float = 2.0) -> dict[str, bytes]:
    """Re-simulate every worst-case variant (one batch) and draw it per event."""
    from firmware_sim.outputs.run_files import timeseries_csv

    plt = _pyplot()
    worst = worst_variants(summary)
    ids = list(worst)
    params = variant_parameters(spec, np.array(ids, dtype=np.int64))
    nominal = nominal_parameters(spec)
    params = {k: np.concatenate([params[k], nominal[k]]) for k in params}
    res = simulate_variants(spec, params)
    out = {}
    for v, j in enumerate(ids):
        out[f"worst/variant-{j}.csv"] = timeseries_csv(res, vehicle=v)
    out["worst/nominal.csv"] = timeseries_csv(res, vehicle=len(ids))
    colors = plt.get_cmap("tab10").colors
    for ev in spec.scenario.events:
        mine = [(v, j, [m for e, m in worst[j] if e == ev.name]) for v, j in enumerate(ids)]
        mine = [x for x in mine if x[2]]
        t0, t1 = ev.time - pre, ev.time + post
        w = (res.t >= t0) & (res.t <= t1)
        fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True, dpi=90)
        curves = [(len(ids), "nominal", "0.4", 2.0)] + [
            (v, f"variant {j}: {', '.join(ms)}", colors[n % len(colors)], 1.0) for n, (v, j, ms) in enumerate(mine)]
        for v, label, color, lw in curves:
            axes[0].step(res.t[w], res.signals["motor_torque"][w, v], where="post", color=color, lw=lw)
            axes[1].plot(res.t[w], res.signals["shaft_torque"][w, v], color=color, lw=lw, label=label)
            axes[2].plot(res.t[w], res.signals["accel"][w, v], color=color, lw=lw)
        axes[0].step(res.t[w], res.signals["request"][w, len(ids)], where="post", color="k", lw=0.8, ls="--")
        for ax, lab in zip(axes, ("motor torque, N m\n(request dashed)", "shaft torque, N m", "acceleration, m/s^2")):
            ax.set_ylabel(lab, fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[1].legend(fontsize=6)
        axes[-1].set_xlabel("time, s")
        fig.suptitle(f"{spec.scenario.name}: worst cases of {ev.name}")
        fig.subplots_adjust(left=0.12, right=0.97, top=0.94, bottom=0.07, hspace=0.12)
        out[f"plots/worst-{ev.name}.png"] = _png(fig)
    return out
