"""Files of a simulation run: metrics JSON, CSV time series, PNG figures."""

from __future__ import annotations

import io
import json

import numpy as np

from firmware_sim.simulate import SIGNALS

__all__ = ["metrics_json", "timeseries_csv", "event_figures_png", "comparison_table"]

_STYLE = {"none": ("tab:gray", "-"), "ff": ("tab:blue", "-"), "lqr": ("tab:green", "--"),
          "empc": ("tab:red", "-"), "impc": ("tab:purple", ":")}


def metrics_json(metrics: dict) -> bytes:
    """``{controller: {event: {metric: value}}}`` as JSON (``null`` for n/a)."""
    return (json.dumps(metrics, indent=2, allow_nan=False) + "\n").encode()


def timeseries_csv(result, vehicle: int = 0) -> bytes:
    """CSV with a header row ``t [s], request [N m], ...`` and one row per sub-interval."""
    cols = [result.t] + [result.signals[k][:, vehicle] for k in SIGNALS]
    header = ",".join(["t [s]"] + [f"{k} [{u}]" for k, u in SIGNALS.items()])
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), delimiter=",", fmt="%.10g", header=header, comments="")
    return buf.getvalue().encode()


def event_figures_png(results: dict, scenario, pre: float = 0.25, post: float = 2.0) -> dict:
    """One PNG per event like the thesis figures, controllers overlaid.

    Panels: request vs motor torque; shaft torque; theta_d and theta_b;
    motor speed (on the wheel side, omega_m / i) and wheel speed; vehicle
    acceleration. Files ``<event>.png`` and ``overview.png``.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out = {}
    spans = [(e.name, e.time - pre, e.time + post) for e in scenario.events]
    spans.append(("overview", 0.0, scenario.duration))
    for name, t0, t1 in spans:
        fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True, dpi=90)
        for ctl, res in results.items():
            color, ls = _STYLE.get(ctl, ("black", "-"))
            w = (res.t >= t0) & (res.t <= t1)
            t, s = res.t[w], {k: v[w, 0] for k, v in res.signals.items()}
            i = float(res.plant.p.i[0])
            axes[0].step(t, s["motor_torque"], where="post", color=color, ls=ls, label=f"{ctl} motor torque")
            axes[1].plot(t, s["shaft_torque"], color=color, ls=ls, label=ctl)
            axes[2].plot(t, s["theta_d"], color=color, ls=ls, label=f"{ctl} theta_d")
            axes[2].plot(t, s["theta_b"], color=color, ls=":", lw=0.8)
            axes[3].plot(t, s["omega_m"] / i, color=color, ls=ls, label=f"{ctl} omega_m / i")
            axes[3].plot(t, s["omega_w"], color=color, ls=":", lw=0.8)
            axes[4].plot(t, s["accel"], color=color, ls=ls, label=ctl)
        first = next(iter(results.values()))
        w = (first.t >= t0) & (first.t <= t1)
        axes[0].step(first.t[w], first.signals["request"][w, 0], where="post", color="k", lw=0.8, label="request")
        labels = ["torque, N m", "shaft torque, N m", "rad\ntheta_d solid, theta_b dotted",
                  "rad/s\nomega_m/i solid, omega_w dotted", "acceleration, m/s^2"]
        for ax, lab in zip(axes, labels):
            ax.set_ylabel(lab, fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[0].legend(fontsize=7, ncol=3)
        axes[1].legend(fontsize=7, ncol=5)
        axes[-1].set_xlabel("time, s")
        fig.suptitle(f"{scenario.name}: {name}")
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        plt.close(fig)
        out[f"{name}.png"] = buf.getvalue()
    return out


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


def comparison_table(metrics: dict) -> str:
    """Plain-text table: one row per event and metric, one column per controller."""
    ctls = list(metrics)
    events = list(next(iter(metrics.values())))
    names = list(next(iter(next(iter(metrics.values())).values())))
    head = f"{'event':<12} {'metric':<18} " + " ".join(f"{c:>10}" for c in ctls)
    lines = [head, "-" * len(head)]
    for ev in events:
        for m in names:
            lines.append(f"{ev:<12} {m:<18} " + " ".join(f"{_fmt(metrics[c][ev][m]):>10}" for c in ctls))
    return "\n".join(lines)
