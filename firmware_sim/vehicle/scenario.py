"""Driving scenarios: a request profile of named events, read from YAML.

A scenario starts settled at ``initial_request`` (quasi-steady contact) and
``initial_speed``; each event sets a new torque request at its time (a
step, or a linear ramp over ``ramp`` seconds). Built-in scenarios (``thesis``,
``tip_in_80``, ``tip_out``, ``tip_in_200``) ship with the package.
"""

from __future__ import annotations

import re
from importlib import resources
from typing import Annotated, Optional

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from calib.config import format_validation_error, load_yaml_text
from calib.yaml_text import read_text_file
from calib.errors import ConfigError
from calib.strict_model import StrictModel
from firmware_sim.vehicle.scenarios import BUILTIN_SCENARIOS

__all__ = ["Scenario", "ScenarioEvent", "load_scenario", "BUILTIN_SCENARIOS", "outside_grid", "beyond_motor_limits"]

_EVENT_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")


class ScenarioEvent(StrictModel):
    """A change of torque request.

    Attributes
    ----------
    name : str
        Identifier, used as key in ``metrics.json``.
    time : float
        s, > 0.
    request : float
        New request, N m.
    ramp : float
        Duration of a linear ramp to the new request, s (0: a step).
    """

    name: str
    time: Annotated[float, Field(gt=0)]
    request: float
    ramp: Annotated[float, Field(ge=0)] = 0.0

    @field_validator("name")
    @classmethod
    def _ident(cls, v: str) -> str:
        if not _EVENT_NAME.match(v):
            raise ValueError("must be an identifier: a letter, then letters, digits or '_'")
        return v


class Scenario(StrictModel):
    """A whole scenario.

    Attributes
    ----------
    name : str
    duration : float
        s.
    initial_speed : float
        Vehicle speed at t = 0, m/s.
    initial_request : float
        N m, the plant starts settled under it.
    mass : float, optional
        Vehicle mass, kg (default: the config's nominal mass).
    gear_ratio : float, optional
        Gear ratio (default: the config's nominal ratio).
    events : list of ScenarioEvent
        Strictly increasing times inside (0, duration); unique names.
    """

    name: str
    duration: Annotated[float, Field(gt=0, le=3600)]
    initial_speed: float = 5.0
    initial_request: float = 10.0
    mass: Optional[Annotated[float, Field(gt=0)]] = None
    gear_ratio: Optional[Annotated[float, Field(gt=0)]] = None
    events: list[ScenarioEvent]

    @model_validator(mode="after")
    def _ordered(self) -> "Scenario":
        if not self.events:
            raise ValueError("events: at least one event is needed")
        names = [e.name for e in self.events]
        if len(set(names)) != len(names):
            raise ValueError("events: names must be unique")
        times = [e.time for e in self.events]
        for a, b, e in zip(times, times[1:], self.events[1:]):
            if not b > a:
                raise ValueError(f"events: times must be strictly increasing ({e.name} at {b:g} s)")
        for e in self.events:
            if not e.time + e.ramp < self.duration:
                raise ValueError(f"events: {e.name} at {e.time:g} s does not end before duration {self.duration:g} s")
        return self

    def request(self, t):
        """Torque request (N m) at times ``t`` (s); a step takes effect at its time."""
        t = np.asarray(t, dtype=float)
        d = np.full(t.shape, self.initial_request)
        prev = self.initial_request
        for e in self.events:
            # Samples land on k * ts; a hair of tolerance keeps 10.0 at 10.0.
            tt = t - e.time + 1e-9
            if e.ramp > 0:
                frac = np.clip(tt / e.ramp, 0.0, 1.0)
                d = np.where(tt >= 0, prev + frac * (e.request - prev), d)
            else:
                d = np.where(tt >= 0, e.request, d)
            prev = e.request
        return d


def outside_grid(scenario: Scenario, config) -> list[str]:
    """Scheduling inputs of ``scenario`` outside the map's grid, one line each.

    The ECU clips them to the axis (``AJ_FLAG_MASS_CLIPPED`` /
    ``AJ_FLAG_GEAR_CLIPPED``), i.e. it runs gains designed for another
    vehicle; ``calib design`` refuses the same point.
    """
    out = []
    for key, default_key, value, axis, unit in (
        ("mass", "vehicle.mass_nominal", scenario.mass, config.grid.mass_values(), " kg"),
        ("gear_ratio", "vehicle.gear_ratio", scenario.gear_ratio, config.grid.gear_values(), ""),
    ):
        field = key if value is not None else f"{key} (default {default_key})"
        if value is None:
            value = config.vehicle.mass_nominal if key == "mass" else config.vehicle.gear_ratio
        if not axis[0] <= value <= axis[-1]:
            out.append(f"scenario {scenario.name}: {field}: {value:g}{unit} is outside the map's grid "
                       f"[{axis[0]:g}, {axis[-1]:g}]{unit}; the ECU would clip it to the edge")
    return out


def beyond_motor_limits(scenario: Scenario, config) -> list[str]:
    """Requests of ``scenario`` beyond the motor limits, one line each (the
    ECU clips them and sets ``AJ_FLAG_REQUEST_CLIPPED``)."""
    lo, hi = config.motor.torque_min, config.motor.torque_max
    out = []
    for name, req in [("initial_request", scenario.initial_request)] + [(e.name, e.request) for e in scenario.events]:
        if not lo <= req <= hi:
            out.append(f"{name}: request {req:g} N m is beyond the motor limits [{lo:g}, {hi:g}] N m: "
                       f"clipped to {min(max(req, lo), hi):g} N m (AJ_FLAG_REQUEST_CLIPPED)")
    return out


def load_scenario(spec: str) -> Scenario:
    """A built-in scenario by name, or a YAML file by path.

    Raises
    ------
    ConfigError
        One line naming the file and field.
    """
    if spec in BUILTIN_SCENARIOS:
        source = f"built-in scenario {spec}"
        text = resources.files("firmware_sim.vehicle.scenarios").joinpath(f"{spec}.yaml").read_text(encoding="utf-8")
    else:
        source = spec
        text = read_text_file(spec, spec, f"no such scenario file (built-in: {', '.join(BUILTIN_SCENARIOS)})")
    data = load_yaml_text(text, source)
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys")
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
