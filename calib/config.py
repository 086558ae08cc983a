"""Vehicle-family and controller-design configuration.

One YAML file describes a vehicle family (drivetrain, road load, motor
limits), the controller design (sample time, horizons, weights, observer,
feedforward) and the scheduling grid (vehicle mass x gear ratio). It is read
with ``yaml.safe_load`` and validated with pydantic; unknown keys, wrong
types, NaN/Inf and physically meaningless values are rejected with a one-line
:class:`~calib.errors.ConfigError` that names the field and the rule.
"""

from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Optional, Union

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from calib.errors import ConfigError

__all__ = [
    "Config",
    "Vehicle",
    "RoadLoad",
    "Motor",
    "Controller",
    "Observer",
    "Feedforward",
    "AxisSpec",
    "Grid",
    "Verification",
    "load_config",
    "default_config_text",
    "parse_config",
    "C_IDENTIFIER",
]

#: A C identifier that is not reserved for the implementation (no leading
#: underscore) and short enough for every linker we know of.
C_IDENTIFIER = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,30}$")

_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern "
    "float for goto if inline int long register restrict return short signed "
    "sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary".split()
)

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class _Strict(BaseModel):
    # strict: "1.5" or true is not a number; ints are still accepted for floats.
    model_config = ConfigDict(
        extra="forbid", strict=True, allow_inf_nan=False, frozen=True
    )


class Vehicle(_Strict):
    """Two-inertia drivetrain parameters (thesis Table 2 and Eqs. 6-30).

    Attributes
    ----------
    J_m : float
        Motor plus gearbox inertia on the motor side, kg m^2.
    J_w0 : float
        Wheel plus vehicle inertia at ``mass_nominal``, kg m^2.
    k : float
        Half-shaft stiffness, N m/rad.
    c : float
        Half-shaft damping, N m s/rad (zero allowed).
    alpha : float
        Half backlash gap, rad (``theta_b`` lies in ``[-alpha, alpha]``).
    gear_ratio : float
        Nominal gear ratio, -.
    wheel_radius : float
        Dynamic wheel radius, m.
    mass_nominal : float
        Vehicle mass at which ``J_w = J_w0``, kg.
    """

    J_m: Positive
    J_w0: Positive
    k: Positive
    c: NonNegative
    alpha: NonNegative
    gear_ratio: Positive
    wheel_radius: Positive
    mass_nominal: Positive


class RoadLoad(_Strict):
    """Road-load coefficients for the reference plant.

    Attributes
    ----------
    rolling_coefficient : float
        Rolling resistance coefficient, -.
    grade : float
        Road slope, rad, positive uphill (|grade| < pi/2).
    drag_area : float
        Aerodynamic drag area ``c_d * A``, m^2.
    air_density : float
        kg/m^3.
    gravity : float
        m/s^2.
    """

    rolling_coefficient: NonNegative = 0.010
    grade: Annotated[float, Field(gt=-math.pi / 2, lt=math.pi / 2)] = 0.0
    drag_area: NonNegative = 2.2
    air_density: NonNegative = 1.2
    gravity: Positive = 9.81


class Motor(_Strict):
    """Motor torque limits, N m (``torque_min < 0 < torque_max`` not required,
    but ``torque_min < torque_max`` is)."""

    torque_min: float
    torque_max: float

    @model_validator(mode="after")
    def _ordered(self) -> "Motor":
        if not self.torque_min < self.torque_max:
            raise ValueError("torque_min must be less than torque_max")
        return self


class Controller(_Strict):
    """eMPC / LQR design settings (thesis Eqs. 31-44).

    Attributes
    ----------
    ts : float
        Sample time, s.
    Np, Nc : int
        Prediction and control horizons, samples, ``1 <= Nc <= Np``.
    Q : list of list of float
        2x2 symmetric positive semi-definite weight on ``r - x``.
    R : float
        Positive weight on the change of feedback torque (eMPC) or on the
        feedback torque itself (LQR), 1/(N m)^2 relative to Q.
    """

    ts: Positive
    Np: Annotated[int, Field(ge=1, le=1000)]
    Nc: Annotated[int, Field(ge=1)]
    Q: list[list[float]]
    R: Positive

    @field_validator("Q")
    @classmethod
    def _q_psd(cls, q: list[list[float]]) -> list[list[float]]:
        if len(q) != 2 or any(len(row) != 2 for row in q):
            raise ValueError("must be a 2x2 matrix [[q11, q12], [q21, q22]]")
        m = np.asarray(q, dtype=float)
        if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(m).max())):
            raise ValueError("must be symmetric")
        if np.linalg.eigvalsh(m).min() < -1e-12 * max(1.0, np.abs(m).max()):
            raise ValueError("must be positive semi-definite")
        return q

    @model_validator(mode="after")
    def _horizons(self) -> "Controller":
        if self.Nc > self.Np:
            raise ValueError(f"Nc ({self.Nc}) must not exceed Np ({self.Np})")
        return self


Pole = Union[float, list[float]]


class Observer(_Strict):
    """Luenberger observer in predictor form (Eq. 45).

    Attributes
    ----------
    poles : list or None
        Two discrete-time poles inside the unit circle: numbers, or
        ``[re, im]`` pairs forming a conjugate pair. ``None`` derives them
        from the plant at each operating point.
    bandwidth_factor : float
        Derived poles: observer natural frequency / plant natural frequency.
    damping : float
        Derived poles: damping ratio, in (0, 1].
    """

    poles: Optional[list[Pole]] = None
    bandwidth_factor: Positive = 2.0
    damping: Annotated[float, Field(gt=0, le=1)] = 0.7

    @field_validator("poles")
    @classmethod
    def _poles(cls, poles: Optional[list[Pole]]) -> Optional[list[Pole]]:
        if poles is None:
            return None
        if len(poles) != 2:
            raise ValueError("must list exactly 2 poles")
        zs = []
        for p in poles:
            if isinstance(p, list):
                if len(p) != 2:
                    raise ValueError("a complex pole is written [re, im]")
                zs.append(complex(p[0], p[1]))
            else:
                zs.append(complex(p, 0.0))
        for z in zs:
            if not abs(z) < 1.0:
                raise ValueError(f"pole {z} lies outside the unit circle (|z| = {abs(z):.6g} >= 1)")
        if (zs[0].imag != 0 or zs[1].imag != 0) and zs[0] != zs[1].conjugate():
            raise ValueError("complex poles must form a conjugate pair")
        return poles

    def pole_values(self) -> Optional[np.ndarray]:
        """Explicit poles as a complex array of shape (2,), or None."""
        if self.poles is None:
            return None
        return np.array(
            [complex(p[0], p[1]) if isinstance(p, list) else complex(p) for p in self.poles]
        )


class Feedforward(_Strict):
    """Rate-limiting feedforward (Eq. 21): ``|rate| = K_ff sqrt(max(|d|, d_min))``.

    Attributes
    ----------
    K_ff : float
        N m^0.5 / s.
    d_min : float
        N m, floor of |d| in the rate.
    """

    K_ff: Positive
    d_min: Positive


class AxisSpec(_Strict):
    """An evenly spaced axis ``numpy.linspace(start, stop, count)``."""

    start: Positive
    stop: Positive
    count: Annotated[int, Field(ge=2, le=10000)]

    @model_validator(mode="after")
    def _increasing(self) -> "AxisSpec":
        if not self.stop > self.start:
            raise ValueError("stop must be greater than start")
        return self


Axis = Union[AxisSpec, list[float]]


def _axis_values(axis: Axis) -> np.ndarray:
    if isinstance(axis, AxisSpec):
        return np.linspace(axis.start, axis.stop, axis.count)
    return np.asarray(axis, dtype=float)


class Grid(_Strict):
    """Scheduling grid: vehicle mass (kg) x gear ratio (-).

    Each axis is a list of breakpoints or ``{start, stop, count}``; strictly
    increasing, finite, positive, at least 2 points.
    """

    mass: Axis
    gear_ratio: Axis

    @field_validator("mass", "gear_ratio")
    @classmethod
    def _breakpoints(cls, axis: Axis) -> Axis:
        if isinstance(axis, list):
            v = np.asarray(axis, dtype=float)
            if v.size < 2:
                raise ValueError("needs at least 2 breakpoints")
            if v.size > 10000:
                raise ValueError("has more than 10000 breakpoints")
            if np.any(v <= 0):
                raise ValueError("breakpoints must be positive")
            if np.any(np.diff(v) <= 0):
                i = int(np.argmax(np.diff(v) <= 0))
                raise ValueError(
                    f"breakpoints must be strictly increasing ({v[i]:g} then {v[i + 1]:g})"
                )
        return axis

    def mass_values(self) -> np.ndarray:
        """Mass breakpoints, kg."""
        return _axis_values(self.mass)

    def gear_values(self) -> np.ndarray:
        """Gear-ratio breakpoints, -."""
        return _axis_values(self.gear_ratio)


Fraction = Annotated[float, Field(ge=0, lt=1)]


class Verification(_Strict):
    """Acceptance limits for designs and maps (``calib sweep``, ``calib verify``).

    Attributes
    ----------
    stability_margin : float
        A closed loop passes when its spectral radius is below
        ``1 - stability_margin``; in [0, 1).
    robust_mass_fraction, robust_stiffness_fraction, robust_damping_fraction : float
        Half-widths of the robustness box: the plant's mass, shaft stiffness
        and damping off by up to these fractions from what the map assumes.
    robust_stability_margin : float
        Over the box the spectral radius must stay below ``1 - this``.
    sample_vehicles : int
        Vehicles drawn from the box for the closed-loop batch simulation.
    seed : int
        Seed of that draw (the same seed gives the same vehicles).
    max_settling_time : float
        s, worst case over the sampled vehicles and the scenario's events.
    max_gap_openings : int
        Worst case, per event.
    max_overshoot_pct : float
        %, worst case of the shaft-torque overshoot.
    """

    stability_margin: Fraction = 0.001
    robust_mass_fraction: Fraction = 0.2
    robust_stiffness_fraction: Fraction = 0.2
    robust_damping_fraction: Fraction = 0.3
    robust_stability_margin: Fraction = 0.0
    sample_vehicles: Annotated[int, Field(ge=1, le=100000)] = 32
    seed: Annotated[int, Field(ge=0)] = 0
    max_settling_time: Positive = 1.0
    max_gap_openings: Annotated[int, Field(ge=0)] = 2
    max_overshoot_pct: Positive = 60.0


class Config(_Strict):
    """A whole configuration; see ``calib/data/default.yaml``."""

    name: str
    vehicle: Vehicle
    road_load: RoadLoad = RoadLoad()
    motor: Motor
    controller: Controller
    observer: Observer = Observer()
    feedforward: Feedforward
    grid: Grid
    verification: Verification = Verification()

    @field_validator("name")
    @classmethod
    def _c_name(cls, name: str) -> str:
        if not C_IDENTIFIER.match(name) or name in _C_KEYWORDS:
            raise ValueError(
                "must be a C identifier: a letter, then letters, digits or '_', "
                "at most 31 characters, not a C keyword"
            )
        return name

    def resolved(self) -> dict[str, Any]:
        """The configuration with every default filled in, as plain data."""
        return self.model_dump(mode="python")


def _format_loc(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in ("AxisSpec", "list[float]", "float"):
            # pydantic names the union member it tried; that is noise to a user.
            continue
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "<top level>"


def format_validation_error(err: ValidationError, source: str) -> str:
    errors = err.errors(include_url=False)
    # A union reports one error per member; the most specific is the deepest.
    first = max(errors, key=lambda e: len(e["loc"])) if errors else None
    if first is None:
        return f"{source}: invalid configuration"
    loc = _format_loc(first["loc"])
    msg = first["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "required key is missing"
    inp = first.get("input")
    got = ""
    if first["type"] not in ("missing", "extra_forbidden") and not isinstance(inp, (dict, list)):
        got = f" (got {inp!r})"
    more = len({_format_loc(e["loc"]) for e in errors}) - 1
    tail = f" [and {more} more problem{'s' if more > 1 else ''}]" if more > 0 else ""
    return f"{source}: {loc}: {msg}{got}{tail}".replace("\n", " ")


def parse_config(data: Any, source: str = "config") -> Config:
    """Validate already-parsed YAML data.

    Parameters
    ----------
    data : Any
        Result of ``yaml.safe_load``.
    source : str
        Name used in error messages (usually the file path).

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        One line naming the field and the rule.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys, got {type(data).__name__}")
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def default_config_text() -> str:
    """Text of the built-in default configuration (the thesis van)."""
    return resources.files("calib.data").joinpath("default.yaml").read_text(encoding="utf-8")


def load_config(path: Optional[Union[str, Path]] = None) -> Config:
    """Load and validate a configuration file.

    Parameters
    ----------
    path : str or Path, optional
        YAML file. ``None`` loads the built-in default.

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        Missing or unreadable file, YAML syntax error, or invalid content.
    """
    if path is None:
        text, source = default_config_text(), "built-in default"
    else:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConfigError(f"{source}: no such file") from None
        except IsADirectoryError:
            raise ConfigError(f"{source}: is a directory, expected a YAML file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{source}: cannot read: {exc}") from None
    return parse_config(load_yaml_text(text, source), source)


def load_yaml_text(text: str, source: str) -> Any:
    """``yaml.safe_load`` with syntax errors turned into one-line ConfigErrors."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: YAML syntax error{where}: {problem}") from None
