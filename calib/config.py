"""Vehicle-family and controller-design configuration.

One YAML file describes a vehicle family (drivetrain, road load, motor
limits), the controller design (sample time, horizons, weights, observer,
feedforward) and the scheduling grid (vehicle mass x gear ratio). It is read
with ``yaml.safe_load`` and validated with pydantic; unknown keys, wrong
types, NaN/Inf and physically meaningless values are rejected with a
:class:`~calib.errors.ConfigError` holding one line per problem (every
problem at once), each naming the field, the rule and the value.

A user file is an *overlay* on the built-in default: it holds only the keys
that differ (deep merge per key; a list, or any non-mapping value, replaces
the default's value whole). The resolved config is what the sidecar records.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from pydantic import (
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from calib.data import default_config_text
from calib.errors import ConfigError
from calib.sensor_config import Sensors
from calib.strict_model import NonNegative, Positive, StrictModel
from calib.validation_errors import MAX_VALUE_CHARS, format_validation_error
from calib.yaml_text import load_yaml_text, read_text_file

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
    "Ecu",
    "A2l",
    "PLAUSIBLE_MARGIN",
    "load_config",
    "default_config_text",
    "parse_config",
    "overlay",
    "upgrade_recorded_config",
    "load_yaml_text",
    "format_validation_error",
    "MAX_VALUE_CHARS",
    "C_IDENTIFIER",
    "C_SYMBOL_PATH",
    "RESERVED_FILES",
    "MIN_STABILITY_MARGIN",
    "MAX_SAMPLES_PER_SHUFFLE_PERIOD",
]

#: A C identifier that is not reserved for the implementation (no leading
#: underscore) and short enough for every linker we know of.
C_IDENTIFIER = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,30}$")

#: A variable of the firmware, or a member of one (``ecu_state.aj_in``): C
#: identifiers joined by ``.``, as an A2L ``SYMBOL_LINK`` names it.
C_SYMBOL_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*$")
#: Longest symbol path accepted (ASAP2 allows 1024 characters per name, and
#: each MEASUREMENT name is the path plus a member).
MAX_SYMBOL_CHARS = 200

_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern "
    "float for goto if inline int long register restrict return short signed "
    "sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary".split()
)

#: Files the tools write next to ``<name>.h``/``.c``/``.json`` (the loop
#: sources and shared header of the firmware bundle, the outputs of the other
#: commands, the output manifest). A map name whose own files would have one
#: of these names (compared case-insensitively, as on macOS and Windows) is
#: refused, as is the ``aj_`` prefix of the loop's own symbols and files.
RESERVED_FILES = ("aj_map.h", "aj_record.h", "aj_loop.h", "aj_loop.c", "aj_example.c", "aj_bundle.mk", "CMakeLists.txt",
                  "verify.json", "metrics.json", "report.html", ".calib-manifest.json")
_MAP_FILE_SUFFIXES = (".h", ".c", ".json")

#: Smallest allowed ``stability_margin`` / ``robust_stability_margin``: far
#: above the rounding of a spectral radius (~1e-15), so no verdict depends on
#: the last bits of a computation.
MIN_STABILITY_MARGIN = 1e-6

#: Above this many samples per shuffle period the discrete model is within
#: rounding of the identity (``A = I + O(ts)``) and the design is noise.
MAX_SAMPLES_PER_SHUFFLE_PERIOD = 10000


def _cross_field(field: str, rule: str, value: Any) -> PydanticCustomError:
    """An error of a rule between fields, reported at ``field`` of the model."""
    return PydanticCustomError("cross_field", "{rule}", {"rule": rule, "field": field, "value": value})


class Vehicle(StrictModel):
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


class RoadLoad(StrictModel):
    """Road-load coefficients for the hybrid plant (firmware_sim.vehicle.plant).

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


class Motor(StrictModel):
    """Motor torque limits, N m (``torque_min < 0 < torque_max`` not required,
    but ``torque_min < torque_max`` is)."""

    torque_min: float
    torque_max: float

    @model_validator(mode="after")
    def _ordered(self) -> "Motor":
        if not self.torque_min < self.torque_max:
            raise _cross_field("torque_max", f"must be greater than motor.torque_min ({self.torque_min:g})",
                               self.torque_max)
        return self


class Controller(StrictModel):
    """eMPC / LQR design settings (thesis Eqs. 31-44).

    Attributes
    ----------
    ts : float
        Sample time, s.
    Np, Nc : int
        Prediction and control horizons, samples, ``1 <= Nc <= Np``.
    Q : list of list of float
        2x2 symmetric positive semi-definite weight on ``r - x``, with a
        positive twist weight ``Q[0][0]``.
    R : float
        Positive weight on the change of feedback torque (eMPC) or on the
        feedback torque itself (LQR), 1/(N m)^2 relative to Q.
    min_samples_per_shuffle_period : int
        The sample time must give at least this many samples per period of
        the shuffle mode at every grid point (and at most
        :data:`MAX_SAMPLES_PER_SHUFFLE_PERIOD`). Lowering it below the
        default 10 is the explicit override for coarse sampling.
    """

    ts: Positive
    Np: Annotated[int, Field(ge=1, le=1000)]
    Nc: Annotated[int, Field(ge=1)]
    Q: list[list[float]]
    R: Positive
    min_samples_per_shuffle_period: Annotated[int, Field(ge=2, le=1000)] = 10

    @field_validator("Q")
    @classmethod
    def _q_psd(cls, q: list[list[float]]) -> list[list[float]]:
        if len(q) != 2 or any(len(row) != 2 for row in q):
            raise ValueError("must be a 2x2 matrix [[q11, q12], [q21, q22]]")
        m = np.asarray(q, dtype=float)
        if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(m).max())):
            raise ValueError("must be symmetric")
        if not m[0, 0] > 0:
            raise ValueError(
                "twist weight Q[0][0] must be positive: without it the eMPC's integral mode sits on "
                "the unit circle and stability is rounding noise"
            )
        if np.linalg.eigvalsh(m).min() < -1e-12 * max(1.0, np.abs(m).max()):
            raise ValueError("must be positive semi-definite")
        return q

    @model_validator(mode="after")
    def _horizons(self) -> "Controller":
        if self.Nc > self.Np:
            raise _cross_field("Nc", f"must not exceed controller.Np ({self.Np})", self.Nc)
        return self


def _pole_kind(v: Any) -> str:
    return "pair" if isinstance(v, list) else "number"


# Discriminated, so an error names the member the value was meant for, not
# one error per union member.
Pole = Annotated[
    Union[Annotated[float, Tag("number")], Annotated[list[float], Tag("pair")]], Discriminator(_pole_kind)
]


class Observer(StrictModel):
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


class Feedforward(StrictModel):
    """Rate-limiting feedforward (Eq. 21): ``|rate| = K_ff sqrt(max(|d|, d_min))``.

    Attributes
    ----------
    K_ff : float
        N m^0.5 / s.
    d_min : float
        N m, floor of |d| in the rate.
    kind : {"rate_limiter", "optimal"}
        ``rate_limiter`` (Eq. 21 alone), or ``optimal``: ``calib sweep`` also fits the
        compact optimal-feedforward law (:mod:`calib.feedforward_law`) at every grid point
        and stores it in the sidecar (``feedforward_law``) and the C files (``AJ_FF_LAW``:
        the C loop runs it in place of the rate limiter); ``calib simulate``, ``calib
        campaign`` and ``calib sil`` run it (docs/optimal_feedforward.md).
    tap_bound : float or None
        -, bound on the magnitude of every tap of the law's filter (its noise gain is at
        most ``tap_bound sqrt(12)``); None: unbounded.
    """

    K_ff: Positive
    d_min: Positive
    kind: Literal["rate_limiter", "optimal"] = "rate_limiter"
    tap_bound: Optional[Annotated[float, Field(gt=0, allow_inf_nan=False)]] = None


class AxisSpec(StrictModel):
    """An evenly spaced axis ``numpy.linspace(start, stop, count)``."""

    start: Positive
    stop: Positive
    count: Annotated[int, Field(ge=2, le=10000)]

    @model_validator(mode="after")
    def _increasing(self) -> "AxisSpec":
        if not self.stop > self.start:
            raise _cross_field("stop", f"must be greater than start ({self.start:g})", self.stop)
        return self


def _axis_kind(v: Any) -> str:
    return "range" if isinstance(v, (dict, AxisSpec)) else "list"


Axis = Annotated[
    Union[Annotated[AxisSpec, Tag("range")], Annotated[list[float], Tag("list")]], Discriminator(_axis_kind)
]


def _axis_values(axis: Axis) -> np.ndarray:
    if isinstance(axis, AxisSpec):
        return np.linspace(axis.start, axis.stop, axis.count)
    return np.asarray(axis, dtype=float)


class Grid(StrictModel):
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
Margin = Annotated[float, Field(ge=MIN_STABILITY_MARGIN, lt=1)]


class Verification(StrictModel):
    """Acceptance limits for designs and maps (``calib sweep``, ``calib verify``).

    Attributes
    ----------
    stability_margin : float
        A closed loop passes when its spectral radius is below
        ``1 - stability_margin``; in [1e-6, 1) (:data:`MIN_STABILITY_MARGIN`).
    robust_mass_fraction, robust_stiffness_fraction, robust_damping_fraction : float
        Half-widths of the robustness box: the plant's mass, shaft stiffness
        and damping off by up to these fractions from what the map assumes.
    robust_stability_margin : float
        Over the box the spectral radius must stay below ``1 - this``; in
        [1e-6, 1).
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
    max_lash_impact_ratio : float
        -, worst ratio of ``empc_lash``'s hardest gap closing to FF + eMPC's
        on the same vehicle and sensors, over the box corners (mass,
        stiffness, damping and the backlash ``1 -/+ lash.size_tolerance``
        times what the map assumes) at the grid's corners and nominal point.
    max_lash_wide_ratio : float
        -, the same ratio over the whole plausible backlash band
        ``lash.plausible`` (1: never harder than FF + eMPC).
    max_lash_impact_torque : float
        N m, the shaft-torque spike of ``empc_lash``'s hardest gap closing
        over the box, ``v sqrt(k J_eq)``: an absolute limit beside the ratio.
    max_ff_law_jerk_ratio : float
        -, maps with the optimal feedforward's law (``feedforward.kind:
        optimal``): the worst ratio of the law's jerk RMS to the rate
        limiter's on the same vehicle and event, over the box corners at the
        grid's corners and nominal point, under ff, lqr and empc.
    max_ff_law_delay : float
        s, the same runs: the law's shaft time to demand at most this much
        later than the rate limiter's.
    """

    stability_margin: Margin = 0.001
    robust_mass_fraction: Fraction = 0.2
    robust_stiffness_fraction: Fraction = 0.2
    robust_damping_fraction: Fraction = 0.3
    robust_stability_margin: Margin = MIN_STABILITY_MARGIN
    sample_vehicles: Annotated[int, Field(ge=1, le=100000)] = 32
    seed: Annotated[int, Field(ge=0)] = 0
    max_settling_time: Positive = 1.0
    max_gap_openings: Annotated[int, Field(ge=0)] = 2
    max_overshoot_pct: Positive = 60.0
    max_lash_impact_ratio: Positive = 0.6
    max_lash_wide_ratio: Positive = 1.0
    max_lash_impact_torque: Positive = 600.0
    max_ff_law_jerk_ratio: Positive = 1.05
    max_ff_law_delay: Positive = 0.05


#: Default plausibility bands: the grid's axis widened by this factor at each
#: end (``[first / (1 + m), last * (1 + m)]``): a value a little off the grid
#: is plausible (it is clipped to the axis and flagged), a gear ratio of 0 or
#: a mass of 1e30 kg is a faulty signal.
PLAUSIBLE_MARGIN = 0.5

Band = list[Positive]


class Ecu(StrictModel):
    """Input plausibility of the ECU loop (``AJ_FLAG_FAULT`` outside a band).

    Attributes
    ----------
    mass_plausible : [float, float] or None
        kg, ``[min, max]`` of a plausible mass estimate; ``None``: the mass
        axis widened by :data:`PLAUSIBLE_MARGIN`.
    gear_plausible : [float, float] or None
        -, ``[min, max]`` of a plausible gear ratio (``min > 0``: the loop
        divides by it); ``None``: the gear axis widened likewise.
    """

    mass_plausible: Optional[Band] = None
    gear_plausible: Optional[Band] = None

    @field_validator("mass_plausible", "gear_plausible")
    @classmethod
    def _ordered(cls, band: Optional[Band]) -> Optional[Band]:
        if band is not None and not (len(band) == 2 and band[0] < band[1]):
            raise ValueError("must be [min, max] with 0 < min < max")
        return band


class Lash(StrictModel):
    """Backlash traversal of ``empc_lash`` (docs/empc_lash.md).

    Attributes
    ----------
    impact_torque : float
        N m, shaft-torque spike of the impact that closes the gap at a request
        of ``impact_request`` (``v sqrt(k J_eq)``); the approach speed grows
        as ``sqrt(|request|)``: it sets the approach speed at every grid point.
    impact_request : float
        N m, the request at which the spike is ``impact_torque``.
    impact_torque_max : float
        N m, the spike is never allowed above this (large requests).
    impact_request_min : float
        N m, a smaller request approaches as fast as this one (it also sets
        the longest gap phase).
    traversal_torque : float
        N m, most motor torque the traversal uses to accelerate and brake.
    size_tolerance : float
        -, relative uncertainty of the backlash size ``alpha`` before any
        contact has been measured: the approach reaches its final speed
        ``2 size_tolerance alpha`` before the stop the map assumes and keeps
        it until contact, at most as far beyond.
    plausible : [float, float]
        -, the smallest and largest backlash the vehicle may have, as
        factors of ``vehicle.alpha`` (wear, another part, temperature):
        contact is looked for over the whole band, the learnt size stays in
        it, and beyond its far end the gap is taken as closed.
    early_ratio : float
        -, where a gap smaller than expected would put the stop (the
        plausible band's near part), the approach is at most this many times
        the approach speed: an early contact is at most this much harder.
    contact_torque : float
        N m, contact is detected when the filtered shaft-torque estimate (the
        motor torque the measured relative speed does not follow) exceeds
        this, or half the request, whichever is smaller.
    detection_filter : float
        -, gain of the first-order filter of that estimate per sample, in
        (0, 1]: lower rejects more sensor noise and detects later.
    learning_gain : float
        -, weight of each measured gap on the learnt size (exponential
        forgetting), in [0, 1]; 0 turns learning off.
    side_torque : float
        N m, after start-up or a fault the contact side is unknown until the
        observer's twist has stood beyond what this motor torque gives for
        ``side_time``; until then the eMPC runs alone.
    side_time : float
        s, see ``side_torque``.
    approach_scale : "auto" or float
        -, factor on the approach speeds that ``impact_torque`` and
        ``impact_torque_max`` give (the ``lash_rate`` and ``lash_speed``
        tables), in (0, 1]. ``auto``: the release gate of ``calib sweep``
        takes the first factor of :data:`calib.lash.APPROACH_LADDER` whose
        robust checks (``sim_lash_impact_ratio``, ``sim_lash_wide_ratio``)
        pass with ``approach_margin`` to spare, so every vehicle gets the
        fastest approach its own box allows; the map records the factor.
    approach_margin : float
        -, what ``auto`` keeps below ``verification.max_lash_impact_ratio``
        and ``verification.max_lash_wide_ratio``, in [0, 1).
    """

    impact_torque: Positive = 105.0
    impact_request: Positive = 20.0
    impact_torque_max: Positive = 250.0
    impact_request_min: Positive = 5.0
    traversal_torque: Positive = 150.0
    size_tolerance: Annotated[float, Field(gt=0, lt=1)] = 0.2
    plausible: list[Positive] = [0.5, 2.0]
    early_ratio: Annotated[float, Field(ge=1, le=100)] = 1.75
    contact_torque: Positive = 10.0
    detection_filter: Annotated[float, Field(gt=0, le=1)] = 0.15
    learning_gain: Annotated[float, Field(ge=0, le=1)] = 0.5
    side_torque: NonNegative = 5.0
    side_time: Positive = 0.1
    approach_scale: Any = "auto"
    approach_margin: Annotated[float, Field(ge=0, lt=1)] = 0.05

    @field_validator("approach_scale", mode="before")
    @classmethod
    def _scale(cls, value):
        # One rule, one message: "auto" or a real factor in (0, 1] (a bool is not a number here).
        if value == "auto" and isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and 0 < value <= 1:
            return float(value)
        raise ValueError("must be 'auto' or a number in (0, 1]")

    @field_validator("plausible")
    @classmethod
    def _band(cls, band: list[float]) -> list[float]:
        if not (len(band) == 2 and band[0] <= 1.0 <= band[1] and band[0] < band[1]):
            raise ValueError("must be [low, high] factors of vehicle.alpha with low <= 1 <= high, low < high")
        return band

    @model_validator(mode="after")
    def _tolerance_inside(self) -> "Lash":
        lo, hi = self.plausible
        if not (lo <= 1.0 - self.size_tolerance and 1.0 + self.size_tolerance <= hi):
            raise _cross_field("size_tolerance", f"1 -/+ size_tolerance must lie inside lash.plausible "
                               f"[{lo:g}, {hi:g}]", self.size_tolerance)
        return self


class A2l(StrictModel):
    """Firmware symbols the A2L's MEASUREMENTs read (``a2ltool --update`` resolves them in the ELF).

    Each is a variable of the firmware, or a member path into one
    (``ecu_state.aj_in``), of the loop's type. The defaults are the
    variables of the bundle's ``aj_example.c``.

    Attributes
    ----------
    inputs : str
        The ``aj_inputs_t`` passed to ``aj_step``.
    outputs : str
        The ``aj_outputs_t`` it fills (its ``flags`` also give one bit
        MEASUREMENT per ``AJ_FLAG_*``).
    context : str
        The ``aj_ctx_t`` of the loop.
    """

    inputs: str = "aj_example_in"
    outputs: str = "aj_example_out"
    context: str = "aj_example_ctx"

    @field_validator("inputs", "outputs", "context")
    @classmethod
    def _symbol(cls, path: str) -> str:
        if (len(path) > MAX_SYMBOL_CHARS or not C_SYMBOL_PATH.match(path)
                or any(part in _C_KEYWORDS for part in path.split("."))):
            raise ValueError(f"must be a C variable or a member path into one (C identifiers joined by '.', "
                             f"no C keyword, at most {MAX_SYMBOL_CHARS} characters)")
        return path

    @model_validator(mode="after")
    def _distinct(self) -> "A2l":
        seen: dict[str, str] = {}
        for key in ("inputs", "outputs", "context"):
            path = getattr(self, key)
            if path in seen:
                raise _cross_field(key, f"must differ from a2l.{seen[path]} (both {path!r})", path)
            seen[path] = key
        return self


class Config(StrictModel):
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
    ecu: Ecu = Ecu()
    lash: Lash = Lash()
    sensors: Sensors = Sensors()
    a2l: A2l = A2l()

    @model_validator(mode="after")
    def _bands_cover_grid(self) -> "Config":
        # A band inside the grid would make breakpoints unreachable: every value
        # on the grid must be plausible.
        for key, axis in (("mass_plausible", self.grid.mass_values()), ("gear_plausible", self.grid.gear_values())):
            band = getattr(self.ecu, key)
            if band is not None and not (band[0] <= axis[0] and axis[-1] <= band[1]):
                raise ValueError(f"ecu.{key} [{band[0]:g}, {band[1]:g}] must contain the grid axis "
                                 f"[{axis[0]:g}, {axis[-1]:g}]")
        return self

    def plausible_bands(self) -> dict[str, tuple[float, float]]:
        """``{"mass": (min, max), "gear_ratio": (min, max)}``: the ``ecu`` bands,
        defaults filled in from the grid (kg and -)."""
        out = {}
        for key, axis, band in (("mass", self.grid.mass_values(), self.ecu.mass_plausible),
                                ("gear_ratio", self.grid.gear_values(), self.ecu.gear_plausible)):
            if band is None:
                band = (float(axis[0]) / (1.0 + PLAUSIBLE_MARGIN), float(axis[-1]) * (1.0 + PLAUSIBLE_MARGIN))
            out[key] = (float(band[0]), float(band[1]))
        return out

    @field_validator("name")
    @classmethod
    def _c_name(cls, name: str) -> str:
        if not C_IDENTIFIER.match(name) or name in _C_KEYWORDS:
            raise ValueError(
                "must be a C identifier: a letter, then letters, digits or '_', "
                "at most 31 characters, not a C keyword"
            )
        low = name.lower()
        if low == "aj" or low.startswith("aj_"):
            raise ValueError("must not start with 'aj_': that prefix belongs to the ECU loop's files and symbols")
        clash = [f for f in RESERVED_FILES for s in _MAP_FILE_SUFFIXES if (low + s) == f.lower()]
        if clash:
            raise ValueError(f"would write {clash[0]}, a file another part of the toolchain writes")
        return name

    def resolved(self) -> dict[str, Any]:
        """The configuration with every default filled in, as plain data."""
        return self.model_dump(mode="python")


def overlay(base: Any, user: Any) -> Any:
    """Deep merge of ``user`` over ``base``: mappings merge per key, anything
    else (lists included) in ``user`` replaces ``base``'s value whole."""
    if isinstance(base, dict) and isinstance(user, dict):
        out = dict(base)
        for key, value in user.items():
            out[key] = overlay(base[key], value) if key in base else value
        return out
    return user


def _default_data() -> dict:
    return load_yaml_text(default_config_text(), "built-in default")


def _grid_problems(cfg: "Config") -> list[tuple[str, str]]:
    """Rules that need the drivetrain model over the grid: ``(field, rule)``."""
    from calib.model import continuous_plant, load_inertia, modal

    veh, ctl = cfg.vehicle, cfg.controller
    m, g = cfg.grid.mass_values(), cfg.grid.gear_values()
    J_w = load_inertia(m[0], veh.J_w0, veh.mass_nominal, veh.wheel_radius)
    if not J_w > 0:
        return [("grid.mass", f"at the lightest mass {m[0]:g} kg the load inertia J_w = J_w0 + (m - mass_nominal) "
                 f"r_w^2 = {J_w:.6g} kg m^2 is not positive: raise grid.mass or check vehicle.J_w0, "
                 "vehicle.mass_nominal, vehicle.wheel_radius")]
    # The shuffle frequency falls with mass and with gear ratio, so the grid's
    # corners bound it over the whole grid.
    corners_m, corners_g = np.meshgrid(m[[0, -1]], g[[0, -1]], indexing="ij")
    _, A_c, _ = continuous_plant(cfg, corners_m, corners_g)
    hz, _ = modal(A_c)
    per = 1.0 / (hz * ctl.ts)
    out = []
    lo = np.unravel_index(int(np.argmin(per)), per.shape)
    if not per[lo] >= ctl.min_samples_per_shuffle_period:
        out.append(("controller.ts", f"{ctl.ts:g} s gives {per[lo]:.3g} samples per shuffle period at mass "
                    f"{corners_m[lo]:g} kg, gear ratio {corners_g[lo]:g} ({hz[lo]:.3g} Hz): the sample time must "
                    f"resolve the shuffle mode with at least controller.min_samples_per_shuffle_period = "
                    f"{ctl.min_samples_per_shuffle_period} samples per period over the whole grid"))
    hi = np.unravel_index(int(np.argmax(per)), per.shape)
    if not per[hi] <= MAX_SAMPLES_PER_SHUFFLE_PERIOD:
        out.append(("controller.ts", f"{ctl.ts:g} s gives {per[hi]:.3g} samples per shuffle period at mass "
                    f"{corners_m[hi]:g} kg, gear ratio {corners_g[hi]:g} ({hz[hi]:.3g} Hz): more than "
                    f"{MAX_SAMPLES_PER_SHUFFLE_PERIOD} leaves the discrete model within rounding of the identity"))
    return out


def upgrade_recorded_config(data: Any) -> tuple[Any, list[str]]:
    """A config recorded by an earlier version (a sidecar's), made valid now.

    Earlier versions allowed stability margins down to 0, where a verdict is
    rounding noise; such a map is verified with :data:`MIN_STABILITY_MARGIN`.

    Returns
    -------
    data : Any
        A copy with the changes (``data`` itself when nothing changed).
    notes : list of str
        One line per change, for a warning.
    """
    ver = data.get("verification") if isinstance(data, dict) else None
    if not isinstance(ver, dict):
        return data, []
    ver, notes = dict(ver), []
    for key in ("stability_margin", "robust_stability_margin"):
        v = ver.get(key)
        if type(v) in (int, float) and 0 <= v < MIN_STABILITY_MARGIN:
            notes.append(f"verification.{key} {v:g} (allowed by earlier versions) is below "
                         f"{MIN_STABILITY_MARGIN:g}: verifying with {MIN_STABILITY_MARGIN:g}")
            ver[key] = MIN_STABILITY_MARGIN
    return ({**data, "verification": ver}, notes) if notes else (data, [])


def parse_config(data: Any, source: str = "config", *, overlay_default: bool = True) -> Config:
    """Validate already-parsed YAML data.

    Parameters
    ----------
    data : Any
        Result of :func:`load_yaml_text`.
    source : str
        Name used in error messages (usually the file path).
    overlay_default : bool
        Merge ``data`` over the built-in default first (see :func:`overlay`),
        so it needs only the keys that differ.

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        One line per problem, each naming the field, the rule and the value.
    """
    if not isinstance(data, dict):
        got = "an empty document" if data is None else type(data).__name__
        raise ConfigError(f"{source}: the top level must be a mapping of keys, got {got}")
    if overlay_default:
        data = overlay(_default_data(), data)
    try:
        cfg = Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
    problems = _grid_problems(cfg)
    if problems:
        raise ConfigError(f"{source}: {field}: {rule}" for field, rule in problems)
    return cfg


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
        Missing or unreadable file, YAML syntax error, duplicate keys, or
        invalid content (one line per problem).

    Notes
    -----
    A file is an overlay holding the keys that differ from the default, so
    an empty one (no text, only comments, or ``{}``) is the default itself.
    """
    if path is None:
        text, source = default_config_text(), "built-in default"
    else:
        source = str(path)
        text = read_text_file(path, source)
    data = load_yaml_text(text, source)
    # An empty overlay (no text, only comments) differs from the default in no key.
    return parse_config({} if data is None else data, source)
