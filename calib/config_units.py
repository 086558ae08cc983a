"""Units of every configuration key, and the config as a flat key -> value list.

One table for whatever shows a config to a reader (the release report, the
docs/config.md states the same). Units are written in
plain ASCII with ``^`` for exponents (``kg m^2``); ``-`` is dimensionless.
"""

from __future__ import annotations

from typing import Any

__all__ = ["CONFIG_UNITS", "flat_config", "config_differences"]

#: Dotted key -> unit. A key whose value is a list or mapping (``controller.Q``,
#: ``grid.mass``) is one entry: its unit applies to every element.
CONFIG_UNITS = {
    "name": "-",
    "vehicle.J_m": "kg m^2",
    "vehicle.J_w0": "kg m^2",
    "vehicle.k": "N m/rad",
    "vehicle.c": "N m s/rad",
    "vehicle.alpha": "rad",
    "vehicle.gear_ratio": "-",
    "vehicle.wheel_radius": "m",
    "vehicle.mass_nominal": "kg",
    "road_load.rolling_coefficient": "-",
    "road_load.grade": "rad",
    "road_load.drag_area": "m^2",
    "road_load.air_density": "kg/m^3",
    "road_load.gravity": "m/s^2",
    "motor.torque_min": "N m",
    "motor.torque_max": "N m",
    "controller.ts": "s",
    "controller.Np": "samples",
    "controller.Nc": "samples",
    "controller.Q": "- (on rad, rad/s)",
    "controller.R": "- (on N m)",
    "controller.min_samples_per_shuffle_period": "samples",
    "observer.poles": "-",
    "observer.bandwidth_factor": "-",
    "observer.damping": "-",
    "feedforward.K_ff": "N m^0.5/s",
    "feedforward.d_min": "N m",
    "feedforward.kind": "-",
    "feedforward.tap_bound": "-",
    "grid.mass": "kg",
    "grid.gear_ratio": "-",
    "verification.stability_margin": "-",
    "verification.robust_mass_fraction": "-",
    "verification.robust_stiffness_fraction": "-",
    "verification.robust_damping_fraction": "-",
    "verification.robust_stability_margin": "-",
    "verification.sample_vehicles": "-",
    "verification.seed": "-",
    "verification.max_settling_time": "s",
    "verification.max_gap_openings": "-",
    "verification.max_overshoot_pct": "%",
    "verification.max_lash_impact_ratio": "-",
    "verification.max_lash_wide_ratio": "-",
    "verification.max_lash_impact_torque": "N m",
    "verification.max_ff_law_jerk_ratio": "-",
    "verification.max_ff_law_delay": "s",
    "ecu.mass_plausible": "kg",
    "ecu.gear_plausible": "-",
    "lash.impact_torque": "N m",
    "lash.impact_request": "N m",
    "lash.impact_torque_max": "N m",
    "lash.impact_request_min": "N m",
    "lash.traversal_torque": "N m",
    "lash.size_tolerance": "-",
    "lash.plausible": "- (of vehicle.alpha)",
    "lash.early_ratio": "-",
    "lash.contact_torque": "N m",
    "lash.detection_filter": "-",
    "lash.learning_gain": "-",
    "lash.side_torque": "N m",
    "lash.side_time": "s",
    "lash.approach_scale": "- (auto or x the speeds)",
    "lash.approach_margin": "-",
    "sensors.preset": "-",
    "sensors.seed": "-",
    "sensors.motor_speed": "rad/s",
    "sensors.wheel_speed": "- (method, teeth), rad/s, s",
    "sensors.mass": "-, kg",
    "a2l.inputs": "-",
    "a2l.outputs": "-",
    "a2l.context": "-",
}


def flat_config(resolved: dict) -> dict[str, Any]:
    """A resolved config (``Config.resolved()``) as ``{dotted key: value}``.

    Top-level scalars keep their name; every section contributes
    ``section.key``. Values that are lists or mappings stay whole.
    """
    flat = {}
    for key, value in resolved.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                flat[f"{key}.{sub}"] = v
        else:
            flat[key] = value
    return flat


def config_differences(resolved: dict, reference: dict) -> set[str]:
    """Dotted keys whose value in ``resolved`` differs from ``reference`` (both resolved configs).

    Numbers compare by value (``1`` equals ``1.0``); a key missing on one side differs.
    """
    a, b = flat_config(resolved), flat_config(reference)
    missing = object()
    return {k for k in a.keys() | b.keys() if a.get(k, missing) != b.get(k, missing)}
