"""Property tests over physically plausible random drivetrains."""

import numpy as np
from hypothesis import assume, given, settings, strategies as st

import yaml

from calib.loop_matrix import closed_loop_matrix
from calib.config import default_config_text
from calib.design import design_batch
from calib.errors import ConfigError

from conftest import config_with

params = st.fixed_dictionaries(
    {
        "vehicle.J_m": st.floats(0.02, 0.5),
        "vehicle.J_w0": st.floats(60.0, 600.0),
        "vehicle.k": st.floats(2000.0, 40000.0),
        "vehicle.c": st.floats(0.0, 300.0),
        "vehicle.gear_ratio": st.floats(4.0, 14.0),
        "controller.ts": st.sampled_from([0.002, 0.005, 0.01, 0.02]),
        "controller.Np": st.integers(5, 40),
        "controller.R": st.floats(1e-5, 1.0),
    }
)


@settings(max_examples=40, deadline=None)
@given(p=params, nc_frac=st.floats(0.05, 1.0), q1=st.floats(1.0, 1e4), q2=st.floats(0.0, 100.0))
def test_design_is_finite_and_eigen_report_matches_matrices(p, nc_frac, q1, q2):
    p = dict(p)
    p["controller.Nc"] = max(1, int(round(nc_frac * p["controller.Np"])))
    p["controller.Q"] = [[q1, 0.0], [0.0, q2]]
    p["vehicle.mass_nominal"] = 1800.0
    p["vehicle.wheel_radius"] = 0.3
    try:
        cfg = config_with(yaml.safe_load(default_config_text()), **p)
    except ConfigError as exc:
        # The only rule such a drivetrain can break: ts must resolve its shuffle mode.
        assert "samples per shuffle period" in str(exc), exc
        assume(False)
    d = design_batch(cfg, 1800.0, p["vehicle.gear_ratio"])
    for f in ("A", "B", "F0", "K", "alpha", "gamma", "L", "K_lqr", "cl_eig_empc", "cl_eig_lqr"):
        assert np.all(np.isfinite(getattr(d, f))), f
    # The reported eigenvalues are those of the loop built from the reported gains.
    for K, g, eig in ((d.K, 1 + d.gamma, d.cl_eig_empc), (d.K_lqr, 0.0, d.cl_eig_lqr)):
        M = closed_loop_matrix(d.A, d.B, K, np.asarray(g), d.L)
        ref = np.sort_complex(np.linalg.eigvals(M))
        scale = max(1.0, np.abs(ref).max())
        np.testing.assert_allclose(np.sort_complex(eig), ref, atol=1e-8 * scale)
    assert float(d.cl_radius_empc) == np.abs(d.cl_eig_empc).max()
    # The LQR loop with its observer is always stable (separation principle).
    assert float(d.cl_radius_lqr) < 1.0
