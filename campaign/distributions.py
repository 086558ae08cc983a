"""Parameter distributions of a campaign, read from a small YAML file.

A campaign varies the vehicle around what the map assumes. Six parameters
can vary, each with its SI unit:

=============  ==========  ==========================================
``mass``       kg          vehicle mass (load inertia follows it)
``k``          N m/rad     half-shaft stiffness
``c``          N m s/rad   half-shaft damping
``alpha``      rad         HALF backlash gap
``gear_ratio`` -           fixed reduction ratio
``grade``      rad         road slope (positive uphill)
=============  ==========  ==========================================

Each is one of ``{dist: uniform, low, high}``, ``{dist: normal, mean, std}``,
``{dist: truncated, mean, std, low, high}`` (a normal cut to
``[low, high]``) or ``{dist: fixed, value}``. A parameter the file does not
name keeps its default: mass, stiffness and damping are uniform over the
config's verification box (``verification.robust_*_fraction`` around the
scenario's mass and the config's ``k``, ``c``, as ``calib verify`` draws
them); the others are fixed at the config's (or scenario's) values.

Drawing (the invariant the whole campaign rests on): variant ``j`` of seed
``s`` takes six uniforms from its own generator
``default_rng(SeedSequence(s, spawn_key=(j,)))``, always six and always in
the order of :data:`PARAMETERS`, and maps each through the inverse CDF of
its parameter's distribution. Its values therefore depend only on
``(s, j)`` and its own parameter's distribution: not on chunk size, worker
count, execution order, or the distributions of the other parameters.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import Field, ValidationError, model_validator
from scipy.special import ndtr, ndtri

from calib.config import format_validation_error, load_yaml_text
from calib.yaml_text import read_text_file
from calib.errors import ConfigError
from calib.strict_model import StrictModel

__all__ = ["PARAMETERS", "UNITS", "Distribution", "CampaignDistributions", "load_distributions",
           "default_distributions", "draw_variants", "physical_error"]

#: Parameters in drawing order (never reorder: it would change every variant).
PARAMETERS = ("mass", "k", "c", "alpha", "gear_ratio", "grade")
UNITS = {"mass": "kg", "k": "N m/rad", "c": "N m s/rad", "alpha": "rad", "gear_ratio": "-", "grade": "rad"}

# Physical domain of each parameter: (lower bound, lower bound included, upper bound).
_DOMAIN = {
    "mass": (0.0, False, math.inf),
    "k": (0.0, False, math.inf),
    "c": (0.0, True, math.inf),
    "alpha": (0.0, False, math.inf),
    "gear_ratio": (0.0, False, math.inf),
    "grade": (-math.pi / 2, False, math.pi / 2),
}

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Uniform(StrictModel):
    """Uniform on ``[low, high)``, in the parameter's unit."""

    dist: Literal["uniform"]
    low: Finite
    high: Finite

    @model_validator(mode="after")
    def _order(self):
        if not self.high > self.low:
            raise ValueError(f"high must be greater than low ({self.low:g})")
        return self

    def ppf(self, u):
        return self.low + u * (self.high - self.low)

    def support(self):
        return self.low, self.high


class Normal(StrictModel):
    """Normal with ``mean`` and standard deviation ``std`` (unbounded: a draw
    outside the physical domain is a failed variant, recorded as such)."""

    dist: Literal["normal"]
    mean: Finite
    std: Positive

    def ppf(self, u):
        return self.mean + self.std * ndtri(u)

    def support(self):
        return -math.inf, math.inf


class Truncated(StrictModel):
    """Normal ``(mean, std)`` conditioned on ``[low, high]``."""

    dist: Literal["truncated"]
    mean: Finite
    std: Positive
    low: Finite
    high: Finite

    @model_validator(mode="after")
    def _order(self):
        if not self.high > self.low:
            raise ValueError(f"high must be greater than low ({self.low:g})")
        p0, p1, _ = self._cdf_window()
        # The inverse CDF interpolates between p0 and p1: it loses all
        # precision when the window holds no probability in float64 (the
        # window lies more than ~37 std from the mean).
        if not (p1 > p0 and (p1 - p0) > 1e-9 * p1):
            a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
            raise ValueError(f"[low, high] lies too far in the tail of the normal (z from {a:.3g} to {b:.3g})")
        return self

    def _cdf_window(self):
        """``(p0, p1, sign)``: the window's CDF values in the tail where they are accurate."""
        a, b = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        if a > 0:  # upper tail: mirror it, so the CDF values are small and exact
            return float(ndtr(-b)), float(ndtr(-a)), -1.0
        return float(ndtr(a)), float(ndtr(b)), 1.0

    def ppf(self, u):
        p0, p1, sign = self._cdf_window()
        # Mirrored: u = 0 must still map to low, so interpolate from p1 down.
        z = ndtri(p0 + u * (p1 - p0)) if sign > 0 else -ndtri(p1 - u * (p1 - p0))
        return np.clip(self.mean + self.std * z, self.low, self.high)

    def support(self):
        return self.low, self.high


class Fixed(StrictModel):
    """Every variant has ``value``."""

    dist: Literal["fixed"]
    value: Finite

    def ppf(self, u):
        return np.full(np.shape(u), self.value)

    def support(self):
        return self.value, self.value


Distribution = Annotated[Union[Uniform, Normal, Truncated, Fixed], Field(discriminator="dist")]


class Parameters(StrictModel):
    mass: Optional[Distribution] = None
    k: Optional[Distribution] = None
    c: Optional[Distribution] = None
    alpha: Optional[Distribution] = None
    gear_ratio: Optional[Distribution] = None
    grade: Optional[Distribution] = None

    @model_validator(mode="after")
    def _physical(self):
        # A bounded distribution must stay physical over its whole support;
        # a normal's draws are checked one by one (a bad draw is a failed variant).
        for name in PARAMETERS:
            d = getattr(self, name)
            if d is None:
                continue
            low, high = d.support()
            bad = [x for x in (low, high) if math.isfinite(x) and physical_error(name, x)]
            if bad:
                raise ValueError(f"{name}: {d.dist} reaches {bad[0]:.9g} {UNITS[name]}, outside the physical "
                                 f"range ({_rule(name)})")
        return self


class DistributionFile(StrictModel):
    """Top level of a distribution YAML.

    Attributes
    ----------
    seed : int, optional
        Seed of the draw (default: the config's ``verification.seed``).
    ecu_mass : {"nominal", "actual"}
        Mass the ECU is told: the map's assumed mass (default; a payload the
        ECU does not know, as ``calib verify`` runs it) or the variant's own.
    ecu_gear_ratio : {"actual", "nominal"}
        Gear ratio the ECU is told: the variant's own (default; a vehicle's
        reduction is part of its software configuration) or the nominal one.
    parameters : mapping
        Distribution per parameter (see the module docstring).
    """

    seed: Optional[Annotated[int, Field(ge=0, lt=2**63)]] = None
    ecu_mass: Literal["nominal", "actual"] = "nominal"
    ecu_gear_ratio: Literal["actual", "nominal"] = "actual"
    parameters: Parameters = Parameters()



class CampaignDistributions(StrictModel):
    """Resolved distributions: every parameter set, plus seed and ECU inputs."""

    seed: int
    ecu_mass: Literal["nominal", "actual"]
    ecu_gear_ratio: Literal["actual", "nominal"]
    nominal_mass: float
    nominal_gear_ratio: float
    parameters: dict[str, Distribution]

    def as_plain(self) -> dict:
        """JSON-ready dict (the resolved file, as written to the summary)."""
        return self.model_dump(mode="json")


def physical_error(name: str, value: float) -> Optional[str]:
    """``None`` if ``value`` is a physical value of parameter ``name``, else a
    one-line reason, e.g. ``"mass: -3 kg is not > 0"``."""
    lo, closed, hi = _DOMAIN[name]
    ok = (value >= lo if closed else value > lo) and value < hi
    if ok and math.isfinite(value):
        return None
    return f"{name}: {value:.9g} {UNITS[name]} is not {_rule(name)}"


def _rule(name: str) -> str:
    lo, closed, hi = _DOMAIN[name]
    rule = f">= {lo:g}" if closed else f"> {lo:g}"
    return rule + (f" and < {hi:.9g}" if math.isfinite(hi) else "")


def default_distributions(config, scenario) -> dict:
    """Default distribution per parameter from the config's verification box."""
    ver, veh = config.verification, config.vehicle
    m0 = scenario.mass if scenario.mass is not None else veh.mass_nominal
    i0 = scenario.gear_ratio if scenario.gear_ratio is not None else veh.gear_ratio

    def box(x0, f):
        return Fixed(dist="fixed", value=x0) if f == 0 else Uniform(dist="uniform", low=x0 * (1 - f), high=x0 * (1 + f))

    return {
        "mass": box(m0, ver.robust_mass_fraction),
        "k": box(veh.k, ver.robust_stiffness_fraction),
        "c": box(veh.c, ver.robust_damping_fraction),
        "alpha": Fixed(dist="fixed", value=veh.alpha),
        "gear_ratio": Fixed(dist="fixed", value=i0),
        "grade": Fixed(dist="fixed", value=config.road_load.grade),
    }


def load_distributions(path, config, scenario) -> CampaignDistributions:
    """Distributions from a YAML file (``None``: all defaults).

    Raises
    ------
    ConfigError
        One line naming the file and the field.
    """
    data = {}
    source = str(path)
    if path is not None:
        text = read_text_file(path, str(path), "no such distribution file")
        data = load_yaml_text(text, source)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: the top level must be a mapping of keys")
    try:
        parsed = DistributionFile.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
    params = default_distributions(config, scenario)
    params.update({k: v for k, v in parsed.parameters if v is not None})
    m0 = scenario.mass if scenario.mass is not None else config.vehicle.mass_nominal
    i0 = scenario.gear_ratio if scenario.gear_ratio is not None else config.vehicle.gear_ratio
    return CampaignDistributions(
        seed=config.verification.seed if parsed.seed is None else parsed.seed,
        ecu_mass=parsed.ecu_mass, ecu_gear_ratio=parsed.ecu_gear_ratio,
        nominal_mass=float(m0), nominal_gear_ratio=float(i0), parameters=params)


def variant_uniforms(seed: int, index: np.ndarray) -> np.ndarray:
    """Six uniforms in (0, 1) per variant, shape (n, 6), from ``(seed, index)`` only."""
    out = np.empty((len(index), len(PARAMETERS)))
    for row, j in enumerate(index):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(j),)))
        # random() is k 2^-53 with k in [0, 2^53): the half-step shift makes
        # it open at both ends, so no inverse CDF sees 0 or 1.
        out[row] = rng.random(len(PARAMETERS)) + 2.0 ** -54
    return out


def draw_variants(dists: CampaignDistributions, index) -> dict[str, np.ndarray]:
    """Parameters of the variants ``index``: ``{"variant": int64, name: float64}``."""
    index = np.asarray(index, dtype=np.int64)
    u = variant_uniforms(dists.seed, index)
    out = {"variant": index}
    for col, name in enumerate(PARAMETERS):
        out[name] = np.asarray(dists.parameters[name].ppf(u[:, col]), dtype=float)
    return out
