"""Config rules a new user meets: overlay, every problem at once, calib init,
duplicate keys, reserved names, margins, design sanity, size limits."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from calib.config import (
    MAX_VALUE_CHARS,
    MIN_STABILITY_MARGIN,
    RESERVED_FILES,
    default_config_text,
    load_config,
    overlay,
    parse_config,
)
from calib.errors import ConfigError, DesignError
from calib.sweep_budget import MAX_BYTES, MAX_WORK, check_sweep_budget, sweep_budget

from conftest import run_cli

DEFAULT = yaml.safe_load(default_config_text())



def error_lines(err):
    lines = err.strip().splitlines()
    assert all(line.startswith("calib: ") for line in lines), err
    return lines


# --- 1. a user config is an overlay on the built-in default ------------------

def test_partial_config_is_an_overlay(capsys, write_config):
    path = write_config("vehicle: {k: 8000}\ngrid: {mass: [1700, 2000, 2600]}\n")
    code, out, err = run_cli(capsys, "design", "--json", path)
    assert code == 0, err
    rec = json.loads(out)
    assert rec["k"] == 8000.0 and rec["c"] == DEFAULT["vehicle"]["c"] and rec["Np"] == 30
    cfg = load_config(path)
    assert cfg.grid.mass_values().tolist() == [1700.0, 2000.0, 2600.0]  # a list replaces, never merges
    assert cfg.grid.gear_values().tolist() == DEFAULT["grid"]["gear_ratio"]
    # The resolved config (what the sidecar records) has every key.
    assert cfg.resolved()["vehicle"]["J_m"] == DEFAULT["vehicle"]["J_m"]


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n  # and another\n", "{}\n", "---\n"],
                         ids=["empty", "blank-lines", "comments", "empty-mapping", "empty-document"])
def test_empty_overlay_is_the_default(capsys, tmp_path, text):
    # A config holds the keys that differ from the default: none at all is the default.
    path = tmp_path / "empty.yaml"
    path.write_text(text)
    assert load_config(path) == load_config()
    code, out, err = run_cli(capsys, "design", "--json", path)
    assert code == 0 and err == "", err
    assert out == run_cli(capsys, "design", "--json")[1]


def test_sweep_of_an_empty_overlay_writes_the_default_map(capsys, tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("# nothing differs from the built-in default\n")
    assert run_cli(capsys, "sweep", "-o", tmp_path / "default")[0] == 0
    code, _, err = run_cli(capsys, "sweep", path, "-o", tmp_path / "empty")
    assert code == 0, err
    files = sorted(p.name for p in (tmp_path / "default").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "empty").iterdir())
    for name in files:
        assert (tmp_path / "empty" / name).read_bytes() == (tmp_path / "default" / name).read_bytes(), name


def test_overlay_merges_mappings_per_key_and_lists_replace():
    base = {"a": {"x": 1, "y": [1, 2, 3]}, "b": {"start": 1, "stop": 2, "count": 3}}
    assert overlay(base, {"a": {"y": [9]}, "b": {"count": 7}}) == {
        "a": {"x": 1, "y": [9]}, "b": {"start": 1, "stop": 2, "count": 7}}
    assert overlay(base, {"b": [5, 6]})["b"] == [5, 6]
    assert base["a"]["y"] == [1, 2, 3]  # inputs are not modified


def _subtrees(data):
    """Strategy: the default with an arbitrary set of keys left out."""
    if not isinstance(data, dict):
        return st.just(data)
    return st.fixed_dictionaries({}, optional={k: _subtrees(v) for k, v in data.items()})


@settings(max_examples=60, deadline=None)
@given(user=_subtrees(DEFAULT))
def test_any_part_of_the_default_resolves_to_the_default(user):
    """Invariant: overlaying any sub-tree of the default gives the default."""
    assert parse_config(user).resolved() == load_config().resolved()


# --- 2. every problem at once, short values, no library internals ------------

def test_every_problem_at_once_one_line_each(capsys, write_config):
    text = ("vehicle: {k: -1, J_m: abc}\nmotor: {torque_max: .nan}\n"
            "grid: {mass: {start: 1650, stop: 3150, count: 1}}\nobserver: {poles: [0.5, [0.1, 0.2, 0.3], x]}\n")
    path = write_config(text)
    code, out, err = run_cli(capsys, "design", path)
    assert code == 2 and out == ""
    lines = error_lines(err)
    fields = ["vehicle.k:", "vehicle.J_m:", "motor.torque_max:", "grid.mass.count:", "observer.poles"]
    for f in fields:
        assert sum(f in line for line in lines) >= 1, (f, err)
    assert len(lines) == 5, err
    for junk in ("function-after", "AxisSpec", "list[float]", "[and ", "Traceback"):
        assert junk not in err
    assert all(str(path) in line for line in lines)


def test_long_values_are_cut(capsys, write_config):
    path = write_config({"name": "x" * 1_000_000, "vehicle": {"k": "y" * 1_000_000}})
    code, _, err = run_cli(capsys, "design", path)
    assert code == 2
    lines = error_lines(err)
    assert len(lines) == 2 and all(len(line) < len(str(path)) + 300 for line in lines), [len(x) for x in lines]
    assert "'xxxx" in err and "..." in err
    assert all(len(part.rstrip(")")) <= MAX_VALUE_CHARS for line in lines for part in line.split("(got ")[1:])


def test_cross_field_rules_name_the_field(capsys, write_config):
    path = write_config("motor: {torque_min: 10, torque_max: -10}\ncontroller: {Nc: 40}\n"
                        "grid: {gear_ratio: {start: 9, stop: 8, count: 3}}\n")
    code, _, err = run_cli(capsys, "design", path)
    assert code == 2
    lines = error_lines(err)
    assert any("motor.torque_max: must be greater than motor.torque_min (10) (got -10" in x for x in lines), err
    assert any("controller.Nc: must not exceed controller.Np (30) (got 40)" in x for x in lines), err
    assert any("grid.gear_ratio.stop: must be greater than start (9) (got 8" in x for x in lines), err


# --- 3. calib init ------------------------------------------------------------

def test_init_prints_the_annotated_default(capsys):
    code, out, _ = run_cli(capsys, "init")
    assert code == 0 and out == default_config_text()
    assert "# kg m^2" in out or "kg m^2" in out
    assert parse_config(yaml.safe_load(out), overlay_default=False) == load_config()


def test_init_writes_a_file_and_never_overwrites(capsys, tmp_path):
    target = tmp_path / "van.yaml"
    assert run_cli(capsys, "init", target)[0] == 0
    assert target.read_text() == default_config_text()
    assert load_config(target) == load_config()
    target.write_text("vehicle: {k: 9000}\n")
    code, _, err = run_cli(capsys, "init", target)
    assert code == 2 and "exists" in err and "--force" in err
    assert target.read_text() == "vehicle: {k: 9000}\n"
    assert run_cli(capsys, "init", target, "--force")[0] == 0 and target.read_text() == default_config_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["van.yaml"]  # no temp file left


# --- 4. duplicate keys ---------------------------------------------------------

def test_duplicate_keys_name_both_lines(capsys, write_config):
    path = write_config("vehicle:\n  k: 10556\n  c: 90\n  k: 20000\ngrid:\n  mass: [1650, 3150]\n"
                        "vehicle:\n  J_m: 0.2\n")
    code, _, err = run_cli(capsys, "design", path)
    assert code == 2
    lines = error_lines(err)
    assert any("vehicle.k: duplicate key at line 4 (first at line 2)" in x for x in lines), err
    assert any("vehicle: duplicate key at line 7 (first at line 1)" in x for x in lines), err


def test_duplicate_keys_in_a_scenario(capsys, tmp_path):
    sc = tmp_path / "s.yaml"
    sc.write_text("name: s\nduration: 3\nduration: 4\nevents:\n  - {name: a, time: 1, request: 80}\n")
    code, _, err = run_cli(capsys, "simulate", "--scenario", sc, "-o", tmp_path / "o")
    assert code == 2 and "duration: duplicate key at line 3 (first at line 2)" in err
    assert not (tmp_path / "o").exists()


# --- 5. reserved and colliding names -------------------------------------------

@pytest.mark.parametrize("name", ["aj_map", "aj_loop", "AJ_MAP", "aj", "Aj_van", "verify", "Metrics"])
def test_reserved_names(capsys, write_config, name):
    code, _, err = run_cli(capsys, "design", write_config({"name": name}))
    assert code == 2 and "name:" in err, err
    assert len(error_lines(err)) == 1


_STEMS = sorted({f.rsplit(".", 1)[0] for f in RESERVED_FILES} | {"aj", "AJ_x", "verify", "VERIFY", "metrics"})


@settings(max_examples=80, deadline=None)
@given(name=st.one_of(st.sampled_from(_STEMS), st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,30}", fullmatch=True)))
def test_no_accepted_name_collides(name):
    """Invariant: an accepted name never writes a file another part of the
    toolchain writes, and never takes the loop's aj_ prefix."""
    try:
        parse_config({"name": name})
    except ConfigError as exc:
        assert str(exc).startswith("config: name: "), exc
        return
    own = {f"{name}{s}".lower() for s in (".h", ".c", ".json")}
    assert not own & {f.lower() for f in RESERVED_FILES}
    assert name.lower() != "aj" and not name.lower().startswith("aj_")


# --- 6. marginal designs never pass --------------------------------------------

@pytest.mark.parametrize("key", ["stability_margin", "robust_stability_margin"])
@pytest.mark.parametrize("value", [0, 0.0, -0.0, 5e-324, 1e-7, 9.99e-7])
def test_margin_well_above_rounding(key, value):
    with pytest.raises(ConfigError, match=f"verification.{key}: .*greater than or equal to"):
        parse_config({"verification": {key: value}})
    assert parse_config({"verification": {key: MIN_STABILITY_MARGIN}}).verification.model_dump()[key] == 1e-6


@pytest.mark.parametrize("q00", [0.0, -0.0, -1.0, -5e-324])
def test_twist_weight_must_be_positive(capsys, write_config, q00):
    code, _, err = run_cli(capsys, "design", write_config({"controller": {"Q": [[q00, 0.0], [0.0, 1.0]]}}))
    assert code == 2
    assert "controller.Q: twist weight Q[0][0] must be positive" in err and "unit circle" in err


def test_issue_case_no_longer_sweeps(capsys, write_config, tmp_path):
    """margin 0 and Q = [[0, 0], [0, 1]] used to sweep with exit 0 at radius 1.000000."""
    path = write_config({"controller": {"Q": [[0, 0], [0, 1]]}, "verification": {"stability_margin": 0},
                         "grid": {"mass": [1800, 2400], "gear_ratio": [8, 9]}})
    code, _, err = run_cli(capsys, "sweep", path, "-o", tmp_path / "maps")
    assert code == 2 and len(error_lines(err)) == 2
    assert not (tmp_path / "maps").exists()


@settings(max_examples=25, deadline=None)
@given(q00=st.one_of(st.sampled_from([5e-324, 1e-300, 1e-12, 1e-9, 1e-6]), st.floats(1e-12, 1e4)),
       margin=st.sampled_from([1e-6, 1e-4, 1e-3, 0.05]))
def test_verdict_does_not_depend_on_the_last_bits(q00, margin):
    """Invariant: moving every input by an ulp never flips the verdict, and a
    radius within rounding of the limit never passes."""
    from calib.design import design_point
    from calib.report import design_checks

    verdicts = []
    for k in (10556.0, np.nextafter(10556.0, np.inf)):
        cfg = parse_config({"vehicle": {"k": float(k)}, "controller": {"Q": [[q00, 0.0], [0.0, 1.0]]},
                            "verification": {"stability_margin": margin}})
        d = design_point(cfg)
        verdicts.append(all(c.passed for c in design_checks(cfg, d)))
        if verdicts[-1]:
            assert float(d.cl_radius_empc) < 1 - margin and 1 - float(d.cl_radius_empc) > 1e-9
    assert verdicts[0] == verdicts[1]


# --- 7. design sanity -------------------------------------------------------------

@pytest.mark.parametrize("ts,what", [(0.5, "samples per shuffle period"), (0.02, "at least"),
                                     (1e-300, "within rounding of the identity"), (1e-6, "more than 10000")])
def test_sample_time_must_resolve_the_shuffle_mode(capsys, write_config, ts, what):
    code, out, err = run_cli(capsys, "design", write_config({"controller": {"ts": ts}}))
    assert code == 2 and out == ""
    (line,) = error_lines(err)
    assert "controller.ts:" in line and what in line and "mass 1650 kg, gear ratio 6.5" in line or \
        "mass 3150 kg, gear ratio 12" in line, line


def test_coarse_sampling_needs_the_explicit_override(capsys, write_config):
    cfg = {"controller": {"ts": 0.02, "min_samples_per_shuffle_period": 5}}
    assert run_cli(capsys, "design", write_config(cfg))[0] == 0


def test_design_prints_the_horizon_in_seconds(capsys, write_config):
    code, out, _ = run_cli(capsys, "design", write_config({"controller": {"ts": 0.005, "Np": 40, "Nc": 8}}))
    assert code == 0
    assert "Np 40 samples = 0.2 s (Np * ts)" in out and "Nc 8 samples = 0.04 s" in out


def test_non_positive_inertia_names_fields_and_mass(capsys, write_config):
    code, _, err = run_cli(capsys, "design", write_config({"grid": {"mass": [100, 3000]},
                                                               "vehicle": {"wheel_radius": 0.5}}))
    assert code == 2
    assert "grid.mass:" in err and "100 kg" in err and "vehicle.J_w0" in err and "vehicle.wheel_radius" in err


def test_design_failures_name_fields_and_point(monkeypatch, default_config):
    """A failing design step names the config fields and the grid point it failed at."""
    import calib.design as design
    from calib.lqr import dlqr_gain

    def picky(A, B, Q, R):
        if np.any(np.asarray(A)[..., 0, 0] < 0.94):  # fails at the lighter, lower-ratio points only
            raise DesignError("LQR: Riccati iteration did not converge (is (A, B) stabilisable?)")
        return dlqr_gain(A, B, Q, R)

    monkeypatch.setattr(design, "dlqr_gain", picky)
    with pytest.raises(DesignError) as exc:
        design.design_batch(default_config, default_config.grid.mass_values()[:, None],
                            default_config.grid.gear_values()[None, :])
    msg = str(exc.value)
    assert "controller.ts" in msg and "controller.Q" in msg and "controller.R" in msg
    assert "at mass 1650 kg, gear ratio 6.5" in msg, msg


# --- 8. size limits up front ------------------------------------------------------

@pytest.mark.parametrize("change,what", [
    ({"grid": {"mass": {"start": 1650, "stop": 3150, "count": 10000},
               "gear_ratio": {"start": 6.5, "stop": 12, "count": 10000}}}, "10000 x 10000 grid"),
    ({"controller": {"Np": 1000, "Nc": 1000}}, "controller.Np 1000"),
])
def test_too_large_is_refused_up_front(capsys, write_config, tmp_path, change, what):
    code, _, err = run_cli(capsys, "sweep", write_config(change), "-o", tmp_path / "o")
    assert code == 2 and what in err and "--allow-large" in err and "grid.mass" in err
    assert not (tmp_path / "o").exists()


def test_budget_model(default_config):
    b = sweep_budget(default_config)
    assert b.points == 66 and b.work < MAX_WORK / 1000 and b.bytes < MAX_BYTES / 10
    big = parse_config({"grid": {"mass": {"start": 1650, "stop": 3150, "count": 1000},
                                 "gear_ratio": {"start": 6.5, "stop": 12, "count": 1000}}})
    with pytest.raises(ConfigError):
        check_sweep_budget(big)
    assert check_sweep_budget(big, allow_large=True).points == 10**6
    # Long horizons design fewer points at a time, so the temporaries stay bounded.
    long = parse_config({"controller": {"Np": 1000, "Nc": 500}})
    assert sweep_budget(long).chunk_rows * 6 * 16 * (6 * 1000 * 500) < 2 * 256 * 2**20
