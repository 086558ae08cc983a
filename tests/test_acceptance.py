"""The acceptance engine against the rule written out point by point."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from calib.acceptance import Check, failed, filter_pole_check, radius_check, worst_check

MARGIN = 0.001
BOUND = 1.0 - MARGIN
EDGE = st.sampled_from([0.0, -0.0, 5e-324, BOUND, math.nextafter(BOUND, 0.0), math.nextafter(BOUND, 2.0), 1.0,
                        -1.0, math.nextafter(-1.0, 0.0), math.nextafter(1.0, 0.0), 1e308, np.inf, -np.inf, np.nan])
VALUES = st.one_of(EDGE, st.floats(-2.0, 2.0))


def _where(idx):
    return {"index": list(map(int, idx))}


@given(arrays(float, st.tuples(st.integers(1, 4), st.integers(1, 4)), elements=VALUES))
def test_radius_rule_holds_at_every_point(r):
    check = radius_check("grid_stability_empc", r, MARGIN, _where)
    assert check.passed == all(x < BOUND for x in r.ravel())  # NaN is never below the bound
    worst = r[tuple(check.where["index"])]
    if np.isnan(r).any():
        assert (np.isnan(worst) or worst == np.inf) and not check.passed
    else:
        assert worst == r.max() == check.value
    assert check.passed == (check.excess < 0)


@given(arrays(float, st.tuples(st.integers(1, 4), st.integers(1, 4)), elements=VALUES))
def test_filter_pole_rule_holds_at_every_point(pole):
    check = filter_pole_check(pole, _where)
    assert check.passed == all(-1.0 < x < 1.0 for x in pole.ravel())
    if not np.isnan(pole).any():
        assert abs(check.value) == np.abs(pole).max()
    assert check.passed == (check.excess < 0)


def test_failures_worst_first():
    checks = [radius_check(n, [[r]], MARGIN, _where) for n, r in (("a", 0.5), ("b", 1.2), ("c", 1.0), ("d", np.nan))]
    assert [c.name for c in failed(checks)] == ["d", "b", "c"]


def test_worst_check_ranks_failures_first_then_closeness_to_the_limit():
    """The worst check of a DCM verification: a failed check before any passed
    one, then the largest |value| / limit; a non-finite value is the worst."""
    def check(name, passed, value, limit):
        return Check(name=name, passed=passed, value=value, limit=limit, where={}, excess=0.0)

    near = check("grid_radius_empc", True, 0.97, "< 0.98")
    far = check("filter_pole", True, -0.5, "in (-1, 1)")
    assert worst_check([far, near]) is near
    over = check("robust_radius", False, 1.2, "< 0.98")
    assert worst_check([near, far, over]) is over
    nan = check("sim_settling", True, math.nan, "< 2")
    assert worst_check([near, nan]) is nan
