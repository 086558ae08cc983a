"""What the ECU's speed and mass signals are made of: the ``sensors`` config section.

The ECU loop never sees the plant's state: it reads a motor speed from the
inverter's resolver, a wheel speed from the brake system's tooth wheel over
CAN and a mass estimate. The sensor model (:mod:`firmware_sim.vehicle.sensors`)
turns the plant's state into those signals; this module holds its settings
and the two presets:

``ideal``
    The plant's exact speeds and mass (the default, a test setting).
``realistic``
    The figures below, chosen from typical automotive parts (docs/sensors.md):

    * motor speed from a resolver and a resolver-to-digital converter:
      0.5 rad/s RMS white noise per sample (the speed the inverter derives
      from the angle, its tracking loop's noise at a 10 ms read-out),
      quantised to 0.024 rad/s (a 16-bit velocity word over +/-125 rev/s,
      the range of common converters), ripple of 0.1 rad/s at 1x and
      0.2 rad/s at 2x the motor angle (resolver offset and amplitude
      imbalance, about 0.1-0.2 % of the speed at 130 rad/s);
    * wheel speed from a 48-tooth wheel (ABS tone rings have 43-100 teeth),
      by edge timing in the brake ECU (speed = nominal pitch / time between
      the last two edges, held between edges, bounded by the time since the
      last edge, 0 after 0.2 s without one), tooth-pitch error 0.3 % RMS
      (a fixed pattern per wheel), 0.05 rad/s RMS white noise, sent over CAN
      every 10 ms and arriving 10 ms later (one frame), so 1-2 samples old;
    * mass: the vehicle's mass estimate 5 % high, in 10 kg steps.

The gear ratio has no sensor model: the ECU knows the engaged gear as an
index, and its ratio is a constant of the gearbox.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional

from pydantic import Field, model_validator

from calib.strict_model import StrictModel

__all__ = ["Sensors", "MotorSpeedSensor", "WheelSpeedSensor", "MassSensor", "PRESETS", "sensors_preset",
           "sensors_option", "describe_sensors"]

class MotorSpeedSensor(StrictModel):
    """Motor speed as the inverter reports it (resolver).

    Attributes
    ----------
    noise : float
        rad/s RMS, white, per sample.
    resolution : float
        rad/s, quantisation step of the reported speed (0: none).
    ripple_1x, ripple_2x : float
        rad/s, amplitude of the ripple at once and twice the motor angle.
    """

    noise: Annotated[float, Field(ge=0, le=1000)] = 0.0
    resolution: Annotated[float, Field(ge=0, le=100)] = 0.0
    ripple_1x: Annotated[float, Field(ge=0, le=1000)] = 0.0
    ripple_2x: Annotated[float, Field(ge=0, le=1000)] = 0.0


class WheelSpeedSensor(StrictModel):
    """Wheel speed as the brake system reports it over CAN.

    Attributes
    ----------
    method : {"exact", "edges", "count"}
        ``exact``: the wheel's speed; ``edges``: edge timing of a tooth wheel
        (nominal pitch over the time between the last two edges, held
        between edges, never above pitch / time since the last edge, 0 after
        ``timeout``); ``count``: edges counted over ``window``.
    teeth : int
        Teeth of the wheel, 1-1000.
    pitch_error : float
        -, RMS error of each tooth's angular pitch, a fixed pattern per wheel.
    window : float
        s, counting window of ``count`` (rounded to whole samples, at least one).
    timeout : float
        s, ``edges``: without an edge for this long the speed is 0.
    noise : float
        rad/s RMS, white, added to the reported value.
    period : float
        s, CAN frame period (rounded to whole samples, at least one).
    delay : float
        s, from the measurement to the ECU (rounded to whole samples).
    """

    method: Literal["exact", "edges", "count"] = "exact"
    teeth: Annotated[int, Field(ge=1, le=1000)] = 48
    pitch_error: Annotated[float, Field(ge=0, le=0.2)] = 0.0
    window: Annotated[float, Field(gt=0, le=10)] = 0.01
    timeout: Annotated[float, Field(gt=0, le=10)] = 0.2
    noise: Annotated[float, Field(ge=0, le=100)] = 0.0
    period: Annotated[float, Field(ge=0, le=1)] = 0.0
    delay: Annotated[float, Field(ge=0, le=1)] = 0.0


class MassSensor(StrictModel):
    """The vehicle-mass estimate the ECU schedules on.

    Attributes
    ----------
    error : float
        -, relative bias of the estimate, in (-0.5, 0.5).
    resolution : float
        kg, quantisation step (0: none).
    """

    error: Annotated[float, Field(gt=-0.5, lt=0.5)] = 0.0
    resolution: Annotated[float, Field(ge=0, le=1000)] = 0.0


#: The presets: the values each sub-section takes unless the config gives them.
PRESETS = {
    "ideal": {"motor_speed": {}, "wheel_speed": {}, "mass": {}},
    "realistic": {
        "motor_speed": {"noise": 0.5, "resolution": 0.024, "ripple_1x": 0.1, "ripple_2x": 0.2},
        "wheel_speed": {"method": "edges", "teeth": 48, "pitch_error": 0.003, "timeout": 0.2, "noise": 0.05,
                        "period": 0.01, "delay": 0.01},
        "mass": {"error": 0.05, "resolution": 10.0},
    },
}


class Sensors(StrictModel):
    """The ``sensors`` section: a preset and, per signal, the fields that differ from it.

    Attributes
    ----------
    preset : {"ideal", "realistic"}
        Values every field takes unless given (module docstring).
    seed : int
        Seed of the noise, the tooth pattern and the ripple phases; each
        vehicle of a batch draws from its own stream, so a vehicle's
        signals do not depend on the others.
    motor_speed : MotorSpeedSensor
    wheel_speed : WheelSpeedSensor
    mass : MassSensor
    """

    preset: Literal["ideal", "realistic"] = "ideal"
    seed: Annotated[int, Field(ge=0)] = 0
    motor_speed: MotorSpeedSensor = MotorSpeedSensor()
    wheel_speed: WheelSpeedSensor = WheelSpeedSensor()
    mass: MassSensor = MassSensor()

    @model_validator(mode="before")
    @classmethod
    def _from_preset(cls, data: Any) -> Any:
        # The preset's values under the user's: each sub-section merges per key.
        if not isinstance(data, dict):
            return data
        preset = data.get("preset", "ideal")
        base = PRESETS.get(preset) if isinstance(preset, str) else None
        if base is None:
            return data
        out = dict(data)
        for key, values in base.items():
            given = data.get(key, {})
            out[key] = {**values, **given} if isinstance(given, dict) else given
        return out

    @property
    def ideal(self) -> bool:
        """The signals are the plant's own (no field changes them)."""
        return (self.motor_speed == MotorSpeedSensor() and self.wheel_speed == WheelSpeedSensor()
                and self.mass == MassSensor())


def sensors_preset(name: str, seed: Optional[int] = None) -> Sensors:
    """The ``ideal`` or ``realistic`` preset (with ``seed``, default 0)."""
    return Sensors.model_validate({"preset": name, **({} if seed is None else {"seed": seed})})


def sensors_option(value, default: Sensors) -> Sensors:
    """The sensors a ``--sensors`` option names: a preset (with ``default``'s
    seed), a YAML file holding one ``sensors`` section, or (None) ``default``.

    Raises
    ------
    ConfigError
        One line per problem, naming the file and field.
    """

    from pydantic import ValidationError

    from calib.errors import ConfigError

    if value is None:
        return default
    if value in PRESETS:
        return sensors_preset(value, default.seed)
    from calib.validation_errors import format_validation_error
    from calib.yaml_text import load_yaml_text, read_text_file

    text = read_text_file(value, f"--sensors {value}", f"no such file (or a preset: {', '.join(PRESETS)})")
    data = load_yaml_text(text, value)
    if not (isinstance(data, dict) and set(data) == {"sensors"}):
        raise ConfigError(f"--sensors {value}: must hold one mapping, sensors: {{preset: ..., motor_speed: ..., "
                          "wheel_speed: ..., mass: ...}}")
    try:
        return Sensors.model_validate(data["sensors"])
    except ValidationError as err:
        raise ConfigError([line.replace(f"{value}: ", f"{value}: sensors.", 1)
                           for line in format_validation_error(err, value)]) from None


def describe_sensors(sensors: Sensors) -> str:
    """One line: the preset, whether fields differ from it, the seed."""
    base = sensors_preset(sensors.preset, sensors.seed)
    return f"{sensors.preset}" + ("" if sensors == base else " with changes") + f", seed {sensors.seed}"
