"""What ``calib identify`` writes: the config overlay, ``identify.json`` and the fit figures.

All deterministic (same traces, same bytes): estimates rounded to 6
significant digits in the overlay, JSON in a fixed key order,
figures through :func:`codegen.figure_io.figure_bytes`.
"""

from __future__ import annotations

import json

import numpy as np

__all__ = ["UNITS", "KEPT", "verdict_problems", "overlay_data", "overlay_yaml", "identify_json", "figure_files",
           "figure_name"]

#: Unit of each parameter in the outputs.
UNITS = {"k": "N m/rad", "c": "N m s/rad", "alpha": "rad", "J_w0": "kg m^2", "J_m": "kg m^2", "rolling_coefficient": "-",
         "delay_motor_speed": "s", "delay_wheel_speed": "s"}
#: Config keys the fit never moves, and why (written into identify.json).
KEPT = {
    "vehicle.wheel_radius": "a tyre dimension, not a dynamic parameter",
    "vehicle.mass_nominal": "the mass J_w0 refers to; the traces' mass is a channel or this value",
    "road_load.drag_area": "the traces' speed range is too narrow to tell aerodynamic drag from rolling resistance",
    "road_load.grade": "a constant grade shows as rolling resistance (in road_load.rolling_coefficient)",
}


def _sig(x: float) -> float:
    """``x`` to 6 significant digits (the estimates are good to about 0.1 %)."""
    return float(f"{x:.6g}")


def _limits():
    """``(INTERVAL_LIMITS, MIN_FIT_SHARE, BANDS)`` of :mod:`firmware_sim.identification.fit`."""
    from firmware_sim.identification.fit import BANDS, INTERVAL_LIMITS, MIN_FIT_SHARE

    return INTERVAL_LIMITS, MIN_FIT_SHARE, BANDS


def verdict_problems(result) -> list[str]:
    """One line per reason the fit is too poor to write (empty: accepted), by the limits of
    :mod:`firmware_sim.identification.fit` (``INTERVAL_LIMITS``, ``MIN_FIT_SHARE``, ``BANDS``).

    Parameters
    ----------
    result : firmware_sim.identification.fit.FitResult
    """
    interval_limits, min_share, bands = _limits()
    out = []
    for name, share in result.fit_share.items():
        if not share >= min_share:
            out.append(f"event {name}: the fit explains {100 * share:.1f} % of the relative speed's variance "
                       f"(at least {100 * min_share:g} %): the model does not match this event (check the "
                       "channels, their units and the gear ratio)")
    for name, est in result.estimates.items():
        if name.startswith("delay_") and est.identified and est.value >= 0.999 * bands[name][1]:
            out.append(f"{name}: {1000 * est.value:.1f} ms, at the edge of its band (0 - {1000 * bands[name][1]:g} ms): "
                       "the speed signal lags the torque more than sensors do (check the time bases of the channels)")
            continue
        if not est.identified or name not in interval_limits:
            continue
        limit = interval_limits[name]
        lo_b, hi_b, kind = bands[name]
        lo_b, hi_b = (lo_b * est.base, hi_b * est.base) if kind != "abs" else (lo_b, hi_b)
        half = 0.5 * (est.high - est.low)
        rel = name != "rolling_coefficient"
        width = half / abs(est.value) if rel else half
        if not np.isfinite(width) or width > limit:
            out.append(f"{name}: 95 % interval [{est.low:.6g}, {est.high:.6g}] is +/-"
                       + (f"{100 * width:.3g} % of the estimate (limit {100 * limit:g} %)" if rel
                          else f"{width:.3g} (limit {limit:g})")
                       + ": the traces do not pin it down (more or larger steps)")
        elif not (lo_b * 1.001 < est.value < hi_b * 0.999 if lo_b > 0 else lo_b < est.value < hi_b):
            out.append(f"{name}: estimate {est.value:.6g} at the edge of the plausible band [{lo_b:.6g}, {hi_b:.6g}] "
                       "(from the base config): check the base config, the channels and their units")
    return out


def overlay_data(base_overlay: dict | None, result, gear_ratio: float | None = None) -> dict:
    """The base config's own overlay with the identified values put in (what ``vehicle.yaml`` holds);
    ``gear_ratio``: the traces' gear ratio, written as ``vehicle.gear_ratio`` when given."""
    from calib.config import overlay
    from firmware_sim.identification.fit import IDENTIFIED

    new: dict = {} if gear_ratio is None else {"vehicle": {"gear_ratio": _sig(gear_ratio)}}
    for name, key in IDENTIFIED.items():
        est = result.estimates[name]
        if est.identified:
            section, field = key.split(".")
            new.setdefault(section, {})[field] = _sig(est.value)
    return overlay(base_overlay or {}, new)


def overlay_yaml(data: dict, base_label: str, result, notes=()) -> bytes:
    """``vehicle.yaml``: a header saying where each value came from, then the overlay."""
    import yaml

    from firmware_sim.identification.fit import IDENTIFIED

    lines = [f"# Written by calib identify: the base config ({base_label}) with the drivetrain",
             "# parameters estimated from the traces (95 % intervals in identify.json).",
             "# An overlay on the built-in default, as every config: calib sweep takes it as it is."]
    for name, key in IDENTIFIED.items():
        est = result.estimates[name]
        if est.identified:
            lines.append(f"#   {key}: {_sig(est.value):.6g} {UNITS[name]} (95 %: {est.low:.6g} .. {est.high:.6g}; "
                         f"base {est.base:.6g})")
        else:
            lines.append(f"#   {key}: kept from the base config ({est.reason})")
    lines += [f"#   {note}" for note in notes]
    text = "\n".join(lines) + "\n" + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    return text.encode()


def identify_json(result, traces, skipped, base_label: str, tool_version: str) -> bytes:
    """``identify.json``: estimates with intervals and the base values, events used and skipped, residuals."""
    from firmware_sim.identification.fit import IDENTIFIED

    interval_limits, min_share, bands = _limits()
    est = {}
    for name, e in result.estimates.items():
        est[name] = {"value": e.value, "low": e.low, "high": e.high, "unit": UNITS[name], "base": e.base,
                     "identified": e.identified, "config_key": IDENTIFIED.get(name),
                     **({"reason": e.reason} if e.reason else {})}
    doc = {
        "tool_version": tool_version,
        "base_config": base_label,
        "traces": [{"file": str(tr.path), "channels": dict(tr.channels), "samples": int(np.size(tr.t)),
                    "duration": float(tr.t[-1] - tr.t[0])} for tr in traces],
        "events_used": [{"name": w.name, "file": w.source, "kind": w.kind, "time": w.t_step,
                         "gear_ratio": w.gear, "mass": w.mass} for w in result.windows],
        "events_skipped": list(skipped),
        "estimates": est,
        "not_identified": [{"name": n, "config_key": IDENTIFIED[n], "reason": e.reason}
                           for n, e in result.estimates.items() if not e.identified and n in IDENTIFIED],
        "kept_from_base": dict(KEPT),
        "residuals": {w.name: {"motor_speed_rms": result.residual_rms[w.name]["motor_speed"],
                               "wheel_speed_rms": result.residual_rms[w.name]["wheel_speed"],
                               "fit_share": result.fit_share[w.name]} for w in result.windows},
        "noise": dict(result.noise),
        "autocorrelation": result.autocorrelation,  # lag one, as measured (the widening takes max(0, .))
        "limits": {"interval_half_width": dict(interval_limits), "min_fit_share": min_share,
                   "plausible_bands": {k: {"low": v[0], "high": v[1], "kind": v[2]} for k, v in bands.items()}},
        "sample_period": result.windows[0].h,
    }
    return (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode()


def figure_name(index: int, window, fmt: str = "png") -> str:
    """File name of a window's figure: ``fit_01_reversal_out_2.00s.png``."""
    return f"fit_{index + 1:02d}_{window.kind}_{window.t_step:.2f}s.{fmt}"


def figure_files(result, fmt: str = "png") -> dict[str, bytes]:
    """One figure per event: measured against fitted speeds, the relative speed, shaft torque and residuals."""
    from codegen.figure_io import figure_bytes, style

    files = {}
    with style() as plt:
        for j, w in enumerate(result.windows):
            p = result.predicted[w.name]
            t = w.t0 + np.arange(w.samples + 1) * w.h
            i = w.gear
            fig, ax = plt.subplots(4, 1, figsize=(8.5, 10), sharex=True)
            ax[0].plot(t, w.motor_speed / i, color="tab:blue", lw=1.0, label=r"$\omega_m / i$ measured")
            ax[0].plot(t, p["motor_speed"] / i, color="tab:blue", ls="--", lw=1.4, label=r"$\omega_m / i$ fitted")
            ax[0].plot(t, w.wheel_speed, color="tab:red", lw=1.0, label=r"$\omega_w$ measured")
            ax[0].plot(t, p["wheel_speed"], color="tab:red", ls="--", lw=1.4, label=r"$\omega_w$ fitted")
            ax[0].set_ylabel("speed, rad/s")
            rel_m = w.motor_speed / i - w.wheel_speed
            ax[1].plot(t, rel_m, color="black", lw=1.0, label="measured")
            ax[1].plot(t, p["motor_speed"] / i - p["wheel_speed"], color="tab:orange", ls="--", lw=1.4,
                       label="fitted")
            ax[1].set_ylabel("relative speed\n" + r"$\omega_m / i - \omega_w$, rad/s")
            ax[2].plot(t, p["shaft_torque"], color="tab:green", lw=1.4, label="shaft torque (fitted model)")
            ax[2].step(t[:-1], i * w.torque, where="post", color="black", ls=":", lw=1.2, label="i x motor torque")
            ax[2].set_ylabel("torque, N m")
            ax[3].plot(t, (w.motor_speed - p["motor_speed"]) / i, color="tab:blue", lw=1.0,
                       label=r"$\omega_m / i$ measured - fitted")
            ax[3].plot(t, w.wheel_speed - p["wheel_speed"], color="tab:red", lw=1.0,
                       label=r"$\omega_w$ measured - fitted")
            ax[3].set_ylabel("residual, rad/s")
            ax[3].set_xlabel("time in the trace, s")
            for a in ax:
                a.grid(alpha=0.3)
                a.legend(loc="best", framealpha=0.85)
            fig.suptitle(f"{w.source}: {w.name} (fit explains {100 * result.fit_share[w.name]:.1f} % "
                         "of the relative speed's variance)")
            fig.tight_layout()
            files[figure_name(j, w, fmt)] = figure_bytes(fig, fmt)
    return files
