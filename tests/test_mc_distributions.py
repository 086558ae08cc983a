"""Campaign distributions: the YAML loader, the draw, and bad files (no cluster needed).

Invariants (over the whole input space):
* a distribution file either loads, and then every bounded distribution's
  support is physical, or it is a ConfigError of one line per problem, each
  naming the file (a file with one problem: one line);
* a variant's parameters depend only on (seed, index) and its own
  parameter's distribution: any split of the index range into chunks gives
  the same values, and changing another parameter's distribution does not
  change them;
* every draw lies in its distribution's support, and the inverse CDFs agree
  with scipy.stats (independent implementation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from calib.errors import ConfigError
from campaign.distributions import (PARAMETERS, Fixed, Normal, Truncated, Uniform, draw_variants, load_distributions,
                                    physical_error)
from firmware_sim.vehicle.scenario import load_scenario

SCENARIO = load_scenario("tip_out")

EDGE = [0.0, -0.0, 5e-324, -5e-324, 1e-300, 1.0, -1.0, 1e300, -1e300, math.nan, math.inf, -math.inf,
        math.pi / 2, -math.pi / 2, 1800.0, 0.05]
numbers = st.one_of(st.sampled_from(EDGE), st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10**6))
values = st.one_of(numbers, st.text(max_size=3), st.booleans(), st.none(), st.lists(st.integers(), max_size=2))


def _entry():
    return st.one_of(
        st.fixed_dictionaries({"dist": st.just("uniform"), "low": values, "high": values}),
        st.fixed_dictionaries({"dist": st.just("normal"), "mean": values, "std": values}),
        st.fixed_dictionaries({"dist": st.just("truncated"), "mean": values, "std": values, "low": values,
                               "high": values}),
        st.fixed_dictionaries({"dist": st.just("fixed"), "value": values}),
        st.fixed_dictionaries({"dist": st.sampled_from(["gauss", "Uniform", ""]), "value": values}),
        values,
    )


documents = st.fixed_dictionaries({}, optional={
    "seed": st.one_of(st.integers(-5, 2**64), values),
    "ecu_mass": st.sampled_from(["nominal", "actual", "estimated", 1]),
    "ecu_gear_ratio": st.sampled_from(["nominal", "actual", None]),
    "parameters": st.one_of(values, st.dictionaries(st.sampled_from(list(PARAMETERS) + ["mas", "J_m"]), _entry(),
                                                    max_size=4)),
    "extra": values,
})


def _dump(tmp_path, data, name="dist.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, allow_unicode=True))
    return path


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=documents)
def test_file_loads_physical_or_one_line_error(tmp_path, default_config, doc):
    path = _dump(tmp_path, doc)
    try:
        d = load_distributions(path, default_config, SCENARIO)
    except ConfigError as exc:
        assert exc.problems and all("\n" not in p and p.startswith(f"{path}:") for p in exc.problems), exc.problems
        return
    assert set(d.parameters) == set(PARAMETERS)
    for name, dist in d.parameters.items():
        low, high = dist.support()
        for x in (low, high):
            assert not math.isfinite(x) or physical_error(name, x) is None, (name, dist)
        if isinstance(dist, (Uniform, Truncated)):
            assert low < high
    draws = draw_variants(d, np.arange(20))
    for name, dist in d.parameters.items():
        low, high = dist.support()
        assert np.all((draws[name] >= low) & (draws[name] <= high)), name
        if not isinstance(dist, Normal):
            assert all(physical_error(name, float(x)) is None for x in draws[name]), name


@pytest.mark.parametrize("text, where", [
    ("parameters: {mass: {dist: uniform, low: 2000, high: 1000}}", "parameters.mass"),
    ("parameters: {mass: {dist: uniform, low: -10, high: 1000}}", "mass: uniform reaches -10 kg"),
    ("parameters: {k: {dist: normal, mean: 10556.0, std: 0}}", "parameters.k"),
    ("parameters: {c: {dist: truncated, mean: 90, std: 1, low: 900, high: 1000}}", "tail"),
    ("parameters: {grade: {dist: fixed, value: 2.0}}", "grade: fixed reaches 2 rad"),
    ("parameters: {alpha: {dist: beta, a: 1}}", "parameters.alpha"),
    ("parameters: {mass_kg: {dist: fixed, value: 1}}", "parameters.mass_kg: unknown key"),
    ("parameters: {mass: {dist: uniform, low: .nan, high: 1000}}", "parameters.mass"),
    ("seed: -1", "seed"),
    ("ecu_mass: estimated", "ecu_mass"),
    ("parameters: [1, 2]", "parameters"),
    ("[1, 2]", "top level"),
    ("parameters: {mass: {dist: uniform, low: 1, high: 2}", "YAML syntax error"),
])
def test_bad_file_names_the_field(tmp_path, default_config, text, where):
    path = _dump(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_distributions(path, default_config, SCENARIO)
    (msg,) = exc.value.problems  # one problem, one line
    assert "\n" not in msg and msg.startswith(f"{path}:") and where in msg, msg


def test_missing_file(tmp_path, default_config):
    with pytest.raises(ConfigError, match="no such distribution file"):
        load_distributions(tmp_path / "nope.yaml", default_config, SCENARIO)


def test_defaults_are_the_verification_box(default_config):
    d = load_distributions(None, default_config, SCENARIO)
    ver, veh = default_config.verification, default_config.vehicle
    m0 = veh.mass_nominal
    assert d.seed == ver.seed
    assert d.parameters["mass"] == Uniform(dist="uniform", low=m0 * (1 - ver.robust_mass_fraction),
                                           high=m0 * (1 + ver.robust_mass_fraction))
    assert d.parameters["k"].low == veh.k * (1 - ver.robust_stiffness_fraction)
    assert d.parameters["c"].high == veh.c * (1 + ver.robust_damping_fraction)
    for p, value in (("alpha", veh.alpha), ("gear_ratio", veh.gear_ratio), ("grade", default_config.road_load.grade)):
        assert d.parameters[p] == Fixed(dist="fixed", value=value)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**63 - 1), n=st.integers(1, 40), cut=st.data())
def test_draw_independent_of_chunking(default_config, seed, n, cut):
    d = load_distributions(None, default_config, SCENARIO).model_copy(update={"seed": seed})
    whole = draw_variants(d, np.arange(n))
    s = cut.draw(st.integers(0, n))
    parts = [draw_variants(d, np.arange(0, s)), draw_variants(d, np.arange(s, n))]
    rev = draw_variants(d, np.arange(n)[::-1])
    for p in PARAMETERS:
        assert np.array_equal(whole[p], np.concatenate([parts[0][p], parts[1][p]]))
        assert np.array_equal(whole[p], rev[p][::-1])


def test_other_parameters_do_not_move_a_draw(tmp_path, default_config):
    base = load_distributions(None, default_config, SCENARIO)
    path = _dump(tmp_path, {"parameters": {"grade": {"dist": "normal", "mean": 0.0, "std": 0.01},
                                           "alpha": {"dist": "uniform", "low": 0.03, "high": 0.07}}})
    other = load_distributions(path, default_config, SCENARIO)
    a, b = draw_variants(base, np.arange(50)), draw_variants(other, np.arange(50))
    for p in ("mass", "k", "c", "gear_ratio"):
        assert np.array_equal(a[p], b[p])
    assert not np.array_equal(a["grade"], b["grade"])


@settings(max_examples=200, deadline=None)
@given(mean=st.floats(-1e3, 1e3), std=st.floats(1e-3, 1e3), za=st.floats(-8, 8), width=st.floats(1e-3, 10),
       u=st.floats(1e-9, 1 - 1e-9))
def test_truncated_normal_matches_scipy(mean, std, za, width, u):
    low, high = mean + za * std, mean + (za + width) * std
    if not high > low:
        return
    d = Truncated(dist="truncated", mean=mean, std=std, low=low, high=high)
    ref = stats.truncnorm.ppf(u, (low - mean) / std, (high - mean) / std, loc=mean, scale=std)
    assert float(d.ppf(np.array([u]))[0]) == pytest.approx(ref, rel=1e-6, abs=1e-6 * std)


@settings(max_examples=100, deadline=None)
@given(mean=st.floats(-1e6, 1e6), std=st.floats(1e-6, 1e6), u=st.floats(1e-12, 1 - 1e-12))
def test_normal_matches_scipy(mean, std, u):
    d = Normal(dist="normal", mean=mean, std=std)
    assert float(d.ppf(np.array([u]))[0]) == pytest.approx(stats.norm.ppf(u, mean, std), rel=1e-9, abs=1e-9 * std)


def test_draws_follow_the_distribution(default_config):
    # Kolmogorov-Smirnov against scipy's CDF over 4000 draws (fixed seed: not flaky).
    d = load_distributions(None, default_config, SCENARIO)
    low, high = d.parameters["mass"].low, d.parameters["mass"].high
    x = draw_variants(d, np.arange(4000))["mass"]
    assert stats.kstest(x, stats.uniform(low, high - low).cdf).pvalue > 1e-3
