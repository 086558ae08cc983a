"""Files of a simulation run: metrics JSON, CSV time series, response and backlash-traversal figures."""

from __future__ import annotations

import io
import json

import numpy as np

from firmware_sim.vehicle.plant import GAP
from firmware_sim.closed_loop.simulate import SIGNALS

__all__ = ["CONTROLLER_COLORS", "metrics_json", "feedforward_json", "timeseries_csv", "response_figure",
           "traversal_figure", "batch_figure", "event_figures", "traversal_figures", "comparison_table"]


def _json_bytes(doc: dict) -> bytes:
    return (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode()


def metrics_json(metrics: dict) -> bytes:
    """``{controller: {event: {metric: value}}}`` as JSON (``null`` for n/a)."""
    return _json_bytes(metrics)


def feedforward_json(fitted: dict) -> bytes:
    """``feedforward.json``: ``{"runs": {run: law}}``, each law as
    :func:`firmware_sim.evaluation.feedforward_front.law_summary` gives it (docs/cli.md)."""
    return _json_bytes({"runs": fitted})


def timeseries_csv(result, vehicle: int = 0) -> bytes:
    """CSV with a header row ``t [s], request [N m], ...`` and one row per sub-interval."""
    cols = [result.t] + [result.signals[k][:, vehicle] for k in SIGNALS]
    header = ",".join(["t [s]"] + [f"{k} [{u}]" for k, u in SIGNALS.items()])
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(cols), delimiter=",", fmt="%.10g", header=header, comments="")
    return buf.getvalue().encode()


#: Colour of each controller (the same in every panel and figure).
CONTROLLER_COLORS = {"none": "tab:gray", "ff": "tab:blue", "lqr": "tab:green", "empc": "tab:red",
                     "empc_lash": "tab:orange", "impc": "tab:purple",
                     # calib simulate --feedforward optimal|both: the optimal feedforward's runs
                     "ff_optimal": "tab:cyan", "lqr_optimal": "tab:olive", "empc_optimal": "tab:pink",
                     "empc_lash_optimal": "tab:brown"}

#: Controllers drawn as a wide translucent band under the others: the
#: implicit MPC equals the eMPC wherever no constraint binds, and a thin line
#: would be hidden exactly under it.
_UNDERLAY = {"impc"}

# (panel, signal, line style, legend text of the signal); panels with two
# signals tell them apart by line style, the controllers by colour.
_SIGNAL_STYLE = {
    "motor_torque": ("-", "motor torque"),
    "theta_d": ("-", r"$\theta_d$ shaft twist"),
    "theta_b": ("--", r"$\theta_b$ backlash position"),
    "omega_mi": ("-", r"$\omega_m / i$ motor (wheel side)"),
    "omega_w": ("--", r"$\omega_w$ wheel"),
    "shaft_torque_i": ("-", "shaft torque / i (motor side)"),
}

_YLABELS = ("torque, N m", "shaft torque, N m", "angle, rad", "speed, rad/s", r"acceleration, m/s$^2$")


def _draw(ax, t, y, ctl, ls, step=False):
    color = CONTROLLER_COLORS.get(ctl, "black")
    kw = dict(color=color, ls=ls)
    if ctl in _UNDERLAY:
        kw.update(lw=4.5, alpha=0.35, zorder=1, solid_capstyle="butt")
    else:
        kw.update(lw=1.4, zorder=2)
    if step:
        ax.step(t, y, where="post", **kw)
    else:
        ax.plot(t, y, **kw)


def _style_legend(ax, keys, extra=()):
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="black", ls=_SIGNAL_STYLE[k][0], lw=1.4, label=_SIGNAL_STYLE[k][1]) for k in keys]
    handles += list(extra)
    ax.legend(handles=handles, loc="best", framealpha=0.85)


def _controller_legend(fig, results, title):
    """Title and the controller colours (one line each, as drawn) on top of ``fig``; returns the
    figure fraction the panels may use up to (``tight_layout``'s top)."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=CONTROLLER_COLORS.get(c, "black"), lw=4.5 if c in _UNDERLAY else 2.0,
                      alpha=0.35 if c in _UNDERLAY else 1.0, label=f"{c} (wide band)" if c in _UNDERLAY else c)
               for c in results]
    fig.suptitle(title, y=0.995)
    # One row for the six controllers; more runs (calib simulate --feedforward both) take two rows,
    # and the panels start lower so the second row stays clear of them.
    rows = 1 if len(handles) <= 6 else 2
    fig.legend(handles=handles, loc="upper center", ncol=-(-len(handles) // rows), bbox_to_anchor=(0.5, 0.975),
               frameon=False, fontsize=None if rows == 1 else 8.0)
    return 0.955 if rows == 1 else 0.955 - 0.32 / fig.get_figheight()


def response_figure(plt, results: dict, title: str, t0: float, t1: float):
    """Responses of several controllers over ``[t0, t1]`` (s), like the thesis figures.

    Panels: request vs motor torque; shaft torque; ``theta_d`` and
    ``theta_b``; motor speed on the wheel side (``omega_m / i``) and wheel
    speed; vehicle acceleration. Each controller has one colour
    (:data:`CONTROLLER_COLORS`, legend on top, ``impc`` as a wide band under
    the others); within a panel the signals differ by line style (legend in
    the panel). Vehicle 0 of each result is drawn. Returns the Figure.

    Parameters
    ----------
    plt : module
        ``matplotlib.pyplot``.
    results : dict
        Controller -> :class:`~firmware_sim.closed_loop.simulate.SimResult`.
    """
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(5, 1, figsize=(8.5, 12), sharex=True)
    for ctl, res in results.items():
        w = (res.t >= t0) & (res.t <= t1)
        t, s = res.t[w], {k: v[w, 0] for k, v in res.signals.items()}
        i = float(res.plant.params.i[0])
        _draw(axes[0], t, s["motor_torque"], ctl, _SIGNAL_STYLE["motor_torque"][0], step=True)
        _draw(axes[1], t, s["shaft_torque"], ctl, "-")
        _draw(axes[2], t, s["theta_d"], ctl, _SIGNAL_STYLE["theta_d"][0])
        _draw(axes[2], t, s["theta_b"], ctl, _SIGNAL_STYLE["theta_b"][0])
        _draw(axes[3], t, s["omega_m"] / i, ctl, _SIGNAL_STYLE["omega_mi"][0])
        _draw(axes[3], t, s["omega_w"], ctl, _SIGNAL_STYLE["omega_w"][0])
        _draw(axes[4], t, s["accel"], ctl, "-")
    first = next(iter(results.values()))
    w = (first.t >= t0) & (first.t <= t1)
    axes[0].step(first.t[w], first.signals["request"][w, 0], where="post", color="black", ls=":", lw=1.6, zorder=3)
    req = Line2D([], [], color="black", ls=":", lw=1.6, label="request (driver)")
    _style_legend(axes[0], ["motor_torque"], [req])
    _style_legend(axes[2], ["theta_d", "theta_b"])
    _style_legend(axes[3], ["omega_mi", "omega_w"])
    for ax, lab in zip(axes, _YLABELS):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time, s")
    top = _controller_legend(fig, results, title)
    fig.tight_layout(rect=(0, 0, 1, top))
    return fig


def traversal_figure(plt, results: dict, title: str, t0: float, t1: float):
    """Zoom on a backlash traversal over ``[t0, t1]`` (s): how each controller crosses the gap.

    Panels sharing the time axis: (a) backlash position ``theta_b`` (rad)
    with the gap edges ``+-alpha`` dashed; (b) relative speed
    ``omega_m / i - omega_w`` (rad/s), each gap closing marked at its
    impact speed (the plant's located switch, not a logged sample);
    (c) motor torque (N m, solid) and shaft torque divided by the gear ratio
    (N m on the motor side, thin), so the two share one scale. One colour
    per controller (:data:`CONTROLLER_COLORS`); vehicle 0 of each result is
    drawn. Returns the Figure.

    Parameters
    ----------
    plt : module
        ``matplotlib.pyplot``.
    results : dict
        Controller -> :class:`~firmware_sim.closed_loop.simulate.SimResult`.
    title : str
    t0, t1 : float
        Time window, s.
    """
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(3, 1, figsize=(8.5, 8.0), sharex=True)
    for ctl, res in results.items():
        w = (res.t >= t0) & (res.t <= t1)
        t, s = res.t[w], {k: v[w, 0] for k, v in res.signals.items()}
        i = float(res.plant.params.i[0])
        color = CONTROLLER_COLORS.get(ctl, "black")
        _draw(axes[0], t, s["theta_b"], ctl, "-")
        _draw(axes[1], t, s["omega_m"] / i - s["omega_w"], ctl, "-")
        _draw(axes[2], t, s["motor_torque"], ctl, "-", step=True)
        axes[2].plot(t, s["shaft_torque"] / i, color=color, lw=0.7, zorder=2)
        closings = [(e.t, e.rel_speed) for e in res.events if e.vehicle == 0 and e.old == GAP and t0 <= e.t <= t1]
        if closings:
            axes[1].plot(*zip(*closings), ls="none", marker="o", ms=6, mfc=color, mec="black", mew=0.6, zorder=4)
    alpha = float(next(iter(results.values())).plant.params.alpha[0])
    for a in (alpha, -alpha):
        axes[0].axhline(a, color="black", ls="--", lw=0.9)
    axes[1].axhline(0.0, color="black", lw=0.6)
    edge = Line2D([], [], color="black", ls="--", lw=0.9, label=rf"$\pm\alpha$ = $\pm${alpha:g} rad gap edges")
    axes[0].legend(handles=[edge], loc="best", framealpha=0.85)
    hit = Line2D([], [], ls="none", marker="o", ms=6, mfc="white", mec="black", label="gap closes (impact speed)")
    axes[1].legend(handles=[hit], loc="best", framealpha=0.85)
    thin = Line2D([], [], color="black", lw=0.7, label=_SIGNAL_STYLE["shaft_torque_i"][1])
    _style_legend(axes[2], ["motor_torque"], [thin])
    labels = (r"$\theta_b$ backlash position, rad", r"$\omega_m / i - \omega_w$, rad/s", "torque, N m")
    for ax, lab in zip(axes, labels):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time, s")
    axes[-1].set_xlim(t0, t1)
    top = _controller_legend(fig, results, title)
    fig.tight_layout(rect=(0, 0, 1, top))
    return fig


def batch_figure(plt, result, scenario, title: str, pre: float = 0.25, post: float = 2.0):
    """Every vehicle of a batch run around each event: shaft torque and acceleration.

    One column per event (window ``[time - pre, time + post]``, s), rows
    shaft torque (N m) and vehicle acceleration (m/s^2); one line per vehicle,
    coloured by the plant's mass (colorbar), so the spread over a robustness
    box is seen at a glance. Returns the Figure.

    Parameters
    ----------
    plt : module
        ``matplotlib.pyplot``.
    result : SimResult
        A batch run (one column per vehicle).
    scenario : Scenario
    title : str
    """
    mass = np.asarray(result.plant.params.mass, dtype=float)
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(float(mass.min()), float(mass.max()) if mass.max() > mass.min() else float(mass.min()) + 1.0)
    events = list(scenario.events)
    fig, axes = plt.subplots(2, len(events), figsize=(4.2 * len(events) + 1.4, 6.4), squeeze=False, sharey="row",
                             layout="constrained")
    for col, ev in enumerate(events):
        w = (result.t >= ev.time - pre) & (result.t <= ev.time + post)
        t = result.t[w]
        for v in range(mass.size):
            color = cmap(norm(mass[v]))
            axes[0, col].plot(t, result.signals["shaft_torque"][w, v], color=color, lw=0.9)
            axes[1, col].plot(t, result.signals["accel"][w, v], color=color, lw=0.9)
        axes[0, col].set_title(f"{ev.name} at {ev.time:g} s")
        axes[1, col].set_xlabel("time, s")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("shaft torque, N m")
    axes[1, 0].set_ylabel(r"acceleration, m/s$^2$")
    fig.suptitle(title)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=axes, label="plant mass, kg", fraction=0.03)
    return fig


def event_figures(results: dict, scenario, fmt: str = "png", pre: float = 0.25, post: float = 2.0) -> dict:
    """One :func:`response_figure` per event and the whole run: ``<event>.<fmt>``, ``overview.<fmt>``.

    Parameters
    ----------
    results : dict
        Controller -> :class:`~firmware_sim.closed_loop.simulate.SimResult`.
    scenario : Scenario
    fmt : {"png", "svg", "pdf"}
    pre, post : float
        Window around each event, s.
    """
    from codegen.figure_io import figure_bytes, style

    spans = [(e.name, e.time - pre, e.time + post) for e in scenario.events]
    spans.append(("overview", 0.0, scenario.duration))
    with style() as plt:
        figs = {f"{name}.{fmt}": figure_bytes(response_figure(plt, results, f"{scenario.name}: {name}", t0, t1), fmt)
                for name, t0, t1 in spans}
    figs.update(traversal_figures(results, scenario, fmt))
    return figs


def traversal_figures(results: dict, scenario, fmt: str = "png", pre: float = 0.05, post: float = 0.6) -> dict:
    """One :func:`traversal_figure` per event after which the gap opens: ``<event>_traversal.<fmt>``.

    An event gets a figure when, in any controller's run, vehicle 0 enters
    the gap between the event's time and the next event (or the end of the
    scenario); events without a traversal get none. The window is fixed,
    ``[time - pre, time + post]``, so the figure does not move with the
    controllers' timing.

    Parameters
    ----------
    results : dict
        Controller -> :class:`~firmware_sim.closed_loop.simulate.SimResult`.
    scenario : Scenario
    fmt : {"png", "svg", "pdf"}
    pre, post : float
        Window before and after the event, s.

    Returns
    -------
    dict
        File name -> figure bytes.
    """
    from codegen.figure_io import figure_bytes, style

    events = list(scenario.events)
    ends = [e.time for e in events[1:]] + [scenario.duration]
    opened = [e for e, end in zip(events, ends)
              if any(x.vehicle == 0 and x.new == GAP and e.time <= x.t < end for r in results.values() for x in r.events)]
    with style() as plt:
        return {f"{e.name}_traversal.{fmt}":
                figure_bytes(traversal_figure(plt, results, f"{scenario.name}: {e.name}, backlash traversal",
                                              e.time - pre, e.time + post), fmt)
                for e in opened}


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
    from firmware_sim.closed_loop.metrics import METRIC_UNITS

    labels = {m: f"{m} [{METRIC_UNITS.get(m, '-')}]" for m in names}
    width = max([18] + [len(x) for x in labels.values()])
    cols = {c: max(10, len(c)) for c in ctls}  # run names such as empc_lash_optimal are wider than a value
    head = f"{'event':<12} {'metric [unit]':<{width}} " + " ".join(f"{c:>{cols[c]}}" for c in ctls)
    lines = [head, "-" * len(head)]
    for ev in events:
        for m in names:
            lines.append(f"{ev:<12} {labels[m]:<{width}} "
                         + " ".join(f"{_fmt(metrics[c][ev][m]):>{cols[c]}}" for c in ctls))
    return "\n".join(lines)
