"""``feedforward.kind: optimal``: the optimal feedforward's law fitted at every grid point by
``calib sweep`` and stored in the sidecar (calib/feedforward_map.py), read back, run by
``calib simulate`` and refitted by ``calib import-dcm``.

Oracles: the law fitted for a run through the spec loop's own interpolation of the map
(``feedforward_front.point_laws``, the path ``calib simulate`` took before the law was in the
map), the law's definition (taps summing to 1, the rate limiter as a unit tap), and the
sidecar rules (every bad value named, nothing accepted that is not finite).
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import yaml

from calib.feedforward_law import TAPS
from calib.feedforward_map import FEEDBACKS, STATUS, parse_law_map, point_law_set
from conftest import require_tool, run_cli

#: A small grid (6 points) so the law is fitted in a few seconds; the nominal 1800 kg / 8.658 is on it.
CONFIG = {"name": "opt_van", "feedforward": {"kind": "optimal"},
          "grid": {"mass": [1650.0, 1800.0, 2400.0], "gear_ratio": [7.5, 8.658]},
          "verification": {"sample_vehicles": 8}}  # the box batch is not what is tested here


@pytest.fixture(scope="module")
def optimal_map(tmp_path_factory):
    """``(config path, map folder, sidecar data)`` of a sweep with ``feedforward.kind: optimal``."""
    import contextlib
    import io

    from calib_cli.main import main

    root = tmp_path_factory.mktemp("optimal")
    cfg = root / "opt.yaml"
    cfg.write_text(yaml.safe_dump(CONFIG))
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["sweep", str(cfg), "-o", str(root / "m")]) == 0
    return cfg, root / "m", json.loads((root / "m" / "opt_van.json").read_text()), out.getvalue()


@pytest.fixture(scope="module")
def k45_law(optimal_map):
    """The law ``law_map`` fits on the optimal map with K_ff 60 -> 45 (scalar and config, as an edited DCM
    sets them): what an import of that edit refits, computed once for the tests that need it."""
    from calib.config import parse_config
    from calib.feedforward_map import law_map
    from calib.map_dataset import MapDataset
    from codegen.serialize import to_plain

    _, _, side, _ = optimal_map
    plain = json.loads(json.dumps(side))
    plain["scalars"]["K_ff"] = plain["config"]["feedforward"]["K_ff"] = 45.0
    plain.pop("hash")
    return to_plain(law_map(MapDataset.from_dict(plain, parse_config(plain["config"], "k45"), "k45")))


def test_sweep_stores_a_law_per_point_feedback_and_class(optimal_map):
    _, _, side, printed = optimal_map
    law = side["feedforward_law"]
    assert law["class_bounds"] == [0.5, 1.0] and law["tap_bound"] is None
    assert np.asarray(law["shuffle_period"]).shape == (3, 2) and np.all(np.asarray(law["shuffle_period"]) > 0)
    for fb in FEEDBACKS:
        arr = {k: np.asarray(v) for k, v in law[fb].items()}
        assert arr["taps"].shape == (3, 2, 3, TAPS) and arr["slope_factor"].shape == (3, 2, 3)
        assert np.allclose(arr["taps"].sum(axis=-1), 1.0, rtol=0, atol=1e-12)
        kept = arr["status"] == 0
        # a law is stored only where it is no worse than the rate limiter on every held-out step ...
        assert np.all(arr["held_out_jerk_ratio_max"][kept] <= 1.0)
        assert np.all(arr["held_out_jerk_ratio_median"] <= arr["held_out_jerk_ratio_max"])
        # ... and everywhere else the rate limiter itself: slope factor 1, one unit tap
        unit = np.zeros(TAPS)
        unit[0] = 1.0
        assert np.all(arr["slope_factor"][~kept] == 1.0) and np.all(arr["taps"][~kept] == unit)
        assert np.all(arr["held_out_jerk_ratio_max"][arr["status"] == 1] > 1.0)
    # without the eMPC the law is kept in most classes and lowers the jerk (measured: median 0.77 x)
    ff = law["ff"]
    assert np.mean(np.asarray(ff["status"]) == 0) >= 0.5
    assert np.median(np.asarray(ff["held_out_jerk_ratio_median"])[np.asarray(ff["status"]) == 0]) < 0.9
    assert "feedforward law: fitted at 6 grid points" in printed and "in the C files (AJ_FF_LAW" in printed
    for fb in FEEDBACKS:
        assert f"  {fb}: law kept in " in printed


@pytest.mark.parametrize("controller", ["ff", "lqr", "empc"])
def test_the_stored_law_is_the_fit_through_the_loops_own_blend(optimal_map, controller):
    """At grid points the stored law equals the law fitted on the map as the spec loop interpolates it
    (``point_laws``: the feedback taken from SpecLoop's bilinear blend at that point)."""
    from codegen.sidecar import load_sidecar
    from firmware_sim.evaluation.feedforward_front import point_laws

    _, folder, side, _ = optimal_map
    ds = load_sidecar(folder / "opt_van.json")
    arr = ds.feedforward_law[controller]
    for i, j in ((1, 1), (2, 0)):
        laws, period = point_laws(ds.config, ds, controller, float(ds.mass_axis[i]), float(ds.gear_axis[j]))
        assert period == pytest.approx(ds.feedforward_law["shuffle_period"][i, j], rel=1e-15)
        for k, law in enumerate(laws):
            if arr["status"][i, j, k] == 0:
                np.testing.assert_allclose(arr["taps"][i, j, k], law.taps, rtol=0, atol=1e-12)
                assert arr["slope_factor"][i, j, k] == law.slope
                assert arr["held_out_jerk_ratio_max"][i, j, k] == pytest.approx(max(law.held_out), rel=1e-12)


def test_a_second_sweep_is_byte_identical(optimal_map, capsys):
    cfg, folder, _, _ = optimal_map
    code, out, err = run_cli(capsys, "sweep", cfg, "--check", "-o", folder)
    assert code == 0, err
    assert "up to date" in out


def test_a_rate_limiter_map_has_no_law(capsys, tmp_path):
    """The default kind writes no ``feedforward_law`` (the committed maps are such maps)."""
    from calib.config import load_config

    assert load_config(None).feedforward.kind == "rate_limiter"
    from pathlib import Path

    side = json.loads((Path(__file__).resolve().parents[1] / "maps" / "thesis_van.json").read_text())
    assert "feedforward_law" not in side and side["config"]["feedforward"]["kind"] == "rate_limiter"


def _corrupt(law, path, value):
    bad = copy.deepcopy(law)
    node = bad
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return bad


@pytest.mark.parametrize("path, value, named", [
    (("ff",), KeyError, "feedforward_law: missing ff"),
    (("lqr", "taps"), KeyError, "feedforward_law.lqr: missing taps"),
    (("empc", "taps"), [[0.0]], "feedforward_law.empc.taps has shape"),
    (("ff", "slope_factor", 0, 0, 0), float("nan"), "feedforward_law.ff.slope_factor holds a non-finite value"),
    (("ff", "slope_factor", 0, 0, 0), float("inf"), "feedforward_law.ff.slope_factor holds a non-finite value"),
    (("ff", "slope_factor", 0, 0, 0), 0.0, "feedforward_law.ff.slope_factor must be within [0.01, 100]"),
    (("ff", "slope_factor", 0, 0, 0), -0.0, "feedforward_law.ff.slope_factor must be within [0.01, 100]"),
    # just outside the ECU's bands (aj_init refuses them: tests/test_c_law.py)
    (("ff", "slope_factor", 0, 0, 0), 0.0099, "feedforward_law.ff.slope_factor must be within [0.01, 100]"),
    (("lqr", "slope_factor", 2, 1, 2), 100.01, "feedforward_law.lqr.slope_factor must be within [0.01, 100]"),
    (("ff", "status", 0, 0, 0), 7, "feedforward_law.ff.status must be one of"),
    (("lqr", "taps", 1, 1, 2, 0), 5.0, "feedforward_law.lqr.taps: the taps of every class must sum to 1"),
    (("ff", "taps", 0, 0, 0, 3), "x", "feedforward_law.ff.taps is not an array of numbers"),
    (("class_bounds",), [0.5, 2.0], "feedforward_law.class_bounds must be [0.5, 1.0]"),
    (("tap_bound",), -1.0, "feedforward_law.tap_bound must be null or a positive number"),
    (("tap_bound",), True, "feedforward_law.tap_bound must be null or a positive number"),
    (("shuffle_period", 0, 0), 0.0, "feedforward_law.shuffle_period must be within [0.001, 10] s"),
    (("shuffle_period", 2, 1), 10.001, "feedforward_law.shuffle_period must be within [0.001, 10] s"),
    (("shuffle_period",), [1.0], "feedforward_law.shuffle_period has shape"),
    (("ff", "taps", 1, 1, 0), [1001.0, -1000.0] + [0.0] * (TAPS - 2), "feedforward_law.ff.taps: every tap must be "
                                                                        "within [-1000, 1000]"),
    # a class that keeps the rate limiter must hold it
    (("ff", "status", 1, 1, 0), 1, "feedforward_law.ff: a class whose status is 1, 2 or 3 must hold the rate limiter"),
    # a kept law's step response within STEP_RESPONSE, and its taps within tap_bound
    (("ff", "taps", 1, 1, 0), None, "feedforward_law.ff.taps: the filter's step response"),
    (("tap_bound",), 0.2, "feedforward_law.ff.taps: a tap exceeds tap_bound 0.2"),
])
def test_a_bad_law_is_named(optimal_map, path, value, named):
    _, _, side, _ = optimal_map
    law = side["feedforward_law"]
    if value is None:  # a kept class's taps with the sum kept at 1 but the step response past its bound
        assert law["ff"]["status"][1][1][0] == 0
        value = [3.0, -2.0] + [0.0] * (TAPS - 2)
        path = ("ff", "taps", 1, 1, 0)
    with pytest.raises(ValueError, match=None) as exc:
        parse_law_map(_corrupt(law, path, value), (3, 2), "m.json")
    assert str(exc.value).startswith("m.json: ") and named in str(exc.value), str(exc.value)


def test_the_law_reads_back_as_written(optimal_map):
    from calib.map_dataset import MapDataset
    from codegen.serialize import to_plain
    from codegen.sidecar import load_sidecar

    _, folder, side, _ = optimal_map
    ds = load_sidecar(folder / "opt_van.json")
    again = MapDataset.from_dict(to_plain(ds.as_dict()), ds.config, "again")
    assert to_plain(again.as_dict()) == {k: v for k, v in side.items() if k != "hash"}


def test_a_tap_bound_below_one_over_the_taps_keeps_the_rate_limiter(default_dataset):
    """No taps summing to 1 are each below 1/12: every class is infeasible and keeps the rate limiter."""
    from calib.config import parse_config
    from calib.feedforward_map import grid_ecu_law

    data = yaml.safe_load(__import__("calib.config", fromlist=["x"]).default_config_text())
    data["feedforward"]["tap_bound"] = 0.05
    config = parse_config(data)
    ds = default_dataset
    laws, fitted, status, _ = point_law_set(config, ds.scalars, 1800.0, 8.658, grid_ecu_law(ds, "ff", 1, 2))
    assert status == [2, 2, 2] and fitted == [None, None, None]
    for law in laws:
        assert law.slope == 1.0 and law.taps[0] == 1.0 and not np.any(law.taps[1:])


@pytest.mark.parametrize("key, value, message", [
    ("kind", "fast", "feedforward.kind"),
    ("kind", None, "feedforward.kind"),
    ("tap_bound", 0.0, "feedforward.tap_bound"),
    ("tap_bound", -0.4, "feedforward.tap_bound"),
    ("tap_bound", float("nan"), "feedforward.tap_bound"),
    ("tap_bound", float("inf"), "feedforward.tap_bound"),
    ("tap_bound", "0.4x", "feedforward.tap_bound"),
])
def test_bad_feedforward_settings_exit_2(capsys, tmp_path, key, value, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"feedforward": {key: value}}))
    code, _, err = run_cli(capsys, "sweep", path, "-o", tmp_path / "m")
    assert code == 2 and message in err and "Traceback" not in err, err
    assert not (tmp_path / "m").exists()


def test_simulate_runs_the_maps_law_in_python_and_c(optimal_map, capsys, tmp_path):
    """On an optimal map ``calib simulate`` runs the stored law by default (``source: map``, the taps of the
    nearest grid point); ``--engine c --precision double`` runs the map's C build of it and writes the same
    time series bit for bit; ``--engine arm`` runs it on the emulated Cortex-M4F and writes the time series
    of ``--engine c --precision float`` bit for bit."""
    _, folder, side, _ = optimal_map
    code, out, err = run_cli(capsys, "simulate", folder / "opt_van.json", "--scenario", "tip_in_80",
                             "--controller", "ff", "--no-plots", "-o", tmp_path / "s")
    assert code == 0, err
    assert ("the map's law (read at the grid point nearest the ECU's mass and gear at each request change; "
            "feedforward.json shows the scenario's nearest, 1800 kg, gear 8.658)") in out
    run = json.loads((tmp_path / "s" / "feedforward.json").read_text())["runs"]["ff_optimal"]
    assert run["source"] == "map" and run["grid_point"] == {"mass": 1800.0, "gear_ratio": 8.658}
    for k, c in enumerate(run["classes"]):
        assert c["taps"] == side["feedforward_law"]["ff"]["taps"][1][1][k]
        assert c["status"] == STATUS[side["feedforward_law"]["ff"]["status"][1][1][k]]
        assert c["training_steps"] > 0 and c["held_out_steps"] > 0
    assert set(json.loads((tmp_path / "s" / "metrics.json").read_text())) == {"ff_optimal"}
    code, out, err = run_cli(capsys, "simulate", folder / "opt_van.json", "--scenario", "tip_in_80", "--controller",
                             "ff", "--engine", "c", "--precision", "double", "--no-plots", "-o", tmp_path / "c")
    assert code == 0, err
    assert "the C loop's aj_ff_law" in out
    assert (tmp_path / "c" / "ff_optimal.csv").read_bytes() == (tmp_path / "s" / "ff_optimal.csv").read_bytes()
    require_tool("arm-none-eabi-gcc", "the Cortex-M4F cross build (gcc-arm-none-eabi, libnewlib-arm-none-eabi)")
    pytest.importorskip("unicorn", reason="pip install '.[test]' installs the emulator")
    for engine in ("c", "arm"):
        code, out, err = run_cli(capsys, "simulate", folder / "opt_van.json", "--scenario", "tip_in_80",
                                 "--controller", "ff", "--engine", engine, "--precision", "float", "--no-plots",
                                 "-o", tmp_path / f"{engine}_float")
        assert code == 0, err
    assert "the C loop's aj_ff_law, the map's C build on the emulated Cortex-M4F" in out
    for name in ("ff_optimal.csv", "metrics.json"):
        assert (tmp_path / "arm_float" / name).read_bytes() == (tmp_path / "c_float" / name).read_bytes(), name
    # --controller none: nothing the law replaces, the run as it is
    code, _, err = run_cli(capsys, "simulate", folder / "opt_van.json", "--scenario", "tip_in_80",
                           "--controller", "none", "--no-plots", "-o", tmp_path / "n")
    assert code == 0, err
    assert not (tmp_path / "n" / "feedforward.json").exists()


def test_the_gate_verifies_the_law_and_refuses_one_it_does_not_meet(optimal_map, capsys, tmp_path):
    """The sweep's gate runs the law's robust checks: the written map records them passing at the default
    limits (measured: jerk ratio 1, the rate limiter's own where a class keeps it; delay 0.0025 s); with
    stricter limits than the law meets the sweep names both checks, says what to change and writes nothing."""
    _, _, side, _ = optimal_map
    gate = {c["name"]: c for c in side["verification"]["gate"]["checks"]}
    assert gate["sim_ff_law_jerk_ratio"]["passed"] and gate["sim_ff_law_delay"]["passed"]
    assert gate["sim_ff_law_jerk_ratio"]["limit"] == "<= 1.05" and gate["sim_ff_law_delay"]["limit"] == "<= 0.05 s"
    assert 1.0 <= gate["sim_ff_law_jerk_ratio"]["value"] <= 1.05 and 0.0 < gate["sim_ff_law_delay"]["value"] <= 0.05
    # a 2 x 2 grid (the nominal point a corner): the gate's law checks run at 4 points, not 5
    strict = dict(CONFIG, grid={"mass": [1800.0, 2400.0], "gear_ratio": [7.5, 8.658]},
                  verification={"sample_vehicles": 8, "max_ff_law_jerk_ratio": 0.9, "max_ff_law_delay": 0.001})
    path = tmp_path / "strict.yaml"
    path.write_text(yaml.safe_dump(strict))
    code, _, err = run_cli(capsys, "sweep", path, "-o", tmp_path / "m")
    assert code == 1 and not (tmp_path / "m").exists()
    assert "map verification failed: sim_ff_law_" in err and "nothing written" in err
    assert "to change: sim_ff_law_jerk_ratio: set feedforward.kind: rate_limiter" in err
    assert "to change: sim_ff_law_delay: " in err


def test_the_law_check_of_a_rate_limiter_law_finds_the_rate_limiter(optimal_map):
    """A law that is the rate limiter in every class (slope 1, one unit tap) runs exactly as the rate limiter
    over the whole box: jerk ratio 1 and no delay, so the check compares the two runs vehicle by vehicle."""
    from dataclasses import replace

    from codegen.sidecar import load_sidecar
    from firmware_sim.evaluation.sim_checks import ff_law_checks, gate_shuffle_hz
    from firmware_sim.vehicle.scenario import load_scenario

    _, folder, _, _ = optimal_map
    ds = load_sidecar(folder / "opt_van.json")
    law = copy.deepcopy(ds.feedforward_law)
    for fb in FEEDBACKS:
        law[fb]["slope_factor"][...] = 1.0
        law[fb]["taps"][...] = 0.0
        law[fb]["taps"][..., 0] = 1.0
    sc = load_scenario("tip_out")  # one event (a reversal); the class steps are in contact
    checks, summary = ff_law_checks(ds.config, replace(ds, feedforward_law=law), sc, gate_shuffle_hz(ds.config, sc))
    by = {c.name: c for c in checks}
    assert set(by) == {"sim_ff_law_jerk_ratio", "sim_ff_law_delay"}
    assert by["sim_ff_law_jerk_ratio"].value == pytest.approx(1.0, abs=1e-9)
    assert by["sim_ff_law_delay"].value == pytest.approx(0.0, abs=1e-12)
    assert summary["box_corners"] == 16 and len(summary["points"]) == 5 and summary["events"] == ["tip_out"]
    assert summary["controllers"] == ["ff", "lqr", "empc", "empc_lash"]


@pytest.mark.parametrize("feedback", ["ff", "lqr"])
def test_the_law_is_no_later_than_the_rate_limiter_on_every_box_corner(default_dataset, feedback):
    """The fit's corner constraint, checked on the models themselves: on each of the 8 (mass, stiffness,
    damping) corners of the verification box every training step of a kept class is within its settling
    band at that corner's own rate-limiter shaft time to demand; and the nominal-only fit is not (the
    constraint is what makes sim_ff_law_delay pass: 0.11 s late before it)."""
    from calib.feedforward_law import class_steps, law_profile, step_case
    from calib.feedforward_map import box_corner_models, grid_ecu_law

    ds = default_dataset
    config, sc = ds.config, ds.scalars
    ecu = grid_ecu_law(ds, feedback, 1, 2)  # 1800 kg, gear 8.658
    laws, _, status, period = point_law_set(config, sc, 1800.0, 8.658, ecu)
    corners = box_corner_models(config, 1800.0, 8.658, ecu)
    assert len(corners) == 8
    n = 300
    for k, (train, _) in enumerate(class_steps(config.motor.torque_max, sc.K_ff, sc.d_min, period)):
        if status[k] != 0:
            continue
        for cm in corners:
            a_dem = cm.p.demand_coefficients()[0]
            for d0, d1 in train:
                ref = step_case(cm, d0, d1, sc.K_ff, sc.d_min)
                _, err, _ = cm.simulate((law_profile(laws[k], d0, d1, sc.K_ff, sc.d_min, sc.ts, n) - d0)[:, None])
                assert abs(err[ref.entry, 0] - a_dem * (d1 - d0)) <= ref.band * (1 + 1e-9), (k, d0, d1)
    # the nominal-only fit misses the band on some corner: the constraint is not idle
    from calib.feedforward_law import ContactModel, START_SPEED, fit_law
    from calib.feedforward_ocp import Drivetrain

    p = Drivetrain.from_config(config, 1800.0, 8.658)
    plain = fit_law(ContactModel(p, sc.ts, START_SPEED / p.r_w, ecu), sc.K_ff, sc.d_min,
                    (config.motor.torque_min, config.motor.torque_max), optimum=False)
    late = 0
    for k, (train, _) in enumerate(class_steps(config.motor.torque_max, sc.K_ff, sc.d_min, period)):
        for cm in corners:
            a_dem = cm.p.demand_coefficients()[0]
            for d0, d1 in train:
                ref = step_case(cm, d0, d1, sc.K_ff, sc.d_min)
                _, err, _ = cm.simulate((law_profile(plain[k], d0, d1, sc.K_ff, sc.d_min, sc.ts, n) - d0)[:, None])
                late += abs(err[ref.entry, 0] - a_dem * (d1 - d0)) > ref.band
    assert late > 0


def test_a_law_in_a_rate_limiter_map_is_refused(optimal_map):
    """A sidecar whose config says rate_limiter holds no law (a law there would be run by simulate but
    never fitted or verified for that config)."""
    from calib.config import parse_config
    from calib.map_dataset import MapDataset

    _, _, side, _ = optimal_map
    data = copy.deepcopy(side)
    data["config"]["feedforward"]["kind"] = "rate_limiter"
    with pytest.raises(ValueError) as exc:
        MapDataset.from_dict(data, parse_config(data["config"]), "m.json")
    assert "feedforward_law: present, but the map's config says feedforward.kind rate_limiter" in str(exc.value)


def test_statuses_for_classes_without_steps_and_an_unreachable_demand(default_dataset):
    """A fast rate limiter leaves classes 1 and 2 without steps (status 3, not 'infeasible'); a slow one
    never reaches some steps' demand within the window: those classes are infeasible (status 2), no error."""
    from dataclasses import replace

    from calib.feedforward_map import grid_ecu_law

    ds = default_dataset
    fast = replace(ds.scalars, K_ff=600.0)
    _, _, status, _ = point_law_set(ds.config, fast, 1800.0, 8.658, grid_ecu_law(ds, "ff", 1, 2))
    assert status[1:] == [3, 3] and status[0] in (0, 1)
    slow = replace(ds.scalars, K_ff=8.0)
    laws, _, status, _ = point_law_set(ds.config, slow, 1800.0, 8.658, grid_ecu_law(ds, "ff", 1, 2))
    assert 2 in status
    for law, st in zip(laws, status):
        if st:
            assert law.slope == 1.0 and law.taps[0] == 1.0 and not np.any(law.taps[1:])


def test_an_edited_dcm_is_imported_with_a_refitted_law(optimal_map, k45_law, capsys, tmp_path):
    """K_ff 60 -> 45 in the DCM: the import verifies and writes the law fitted on the edited map (not the
    parent's), which is what the sweep's fit gives on the imported tables. The parent here is the optimal
    map without its law (what --allow-unstable writes when the design fails): found by a review, such a
    map was imported without a law; a parent with a law takes the same path (no law cell edited)."""
    from codegen.dcm import dcm_text
    from codegen.serialize import content_hash, to_plain
    from codegen.sidecar import load_sidecar

    _, folder, side, _ = optimal_map
    parent = {k: v for k, v in side.items() if k not in ("feedforward_law", "hash")}
    parent["hash"] = content_hash(parent)
    (tmp_path / "nolaw").mkdir()
    (tmp_path / "nolaw" / "opt_van.json").write_text(json.dumps(parent, indent=1))
    assert load_sidecar(tmp_path / "nolaw" / "opt_van.json").feedforward_law is None
    text = dcm_text(parent, parent["hash"])
    block = text.index("FESTWERT opt_van_K_ff")
    edited = text[:block] + text[block:].replace("WERT 60", "WERT 45", 1)
    assert edited != text and "ff_law" not in edited
    dcm = tmp_path / "edited.dcm"
    dcm.write_text(edited)
    code, out, err = run_cli(capsys, "import-dcm", dcm, "--map", tmp_path / "nolaw" / "opt_van.json",
                             "--vehicles", "2", "-o", tmp_path / "imp")
    assert code == 0, err
    assert "feedforward law: refitted on the edited tables" in out, out
    imp = load_sidecar(tmp_path / "imp" / "opt_van.json")
    assert imp.scalars.K_ff == 45.0
    got = to_plain(imp.feedforward_law)
    assert got != side["feedforward_law"]
    assert got == k45_law  # what law_map fits on the edited tables
    gate = set(json.loads((tmp_path / "imp" / "opt_van.json").read_text())["verification"]["dcm_import"]["checks"])
    assert {"sim_ff_law_jerk_ratio", "sim_ff_law_delay"} <= gate


def test_the_dcm_and_the_cdfx_carry_the_law_and_take_an_edited_one_back(optimal_map, k45_law, capsys, tmp_path):
    """An optimal map's DCM and CDFX hold the law as [mass][gear] maps over the shared axes (the shuffle
    period, each set's slope factor per class and each tap per class: 118 objects), the law's float32.
    An edit that breaks a class's tap sum, or leaves the ECU's band, is refused (exit 2, one line naming
    the object, the cell and the rule, nothing written); an edit of two taps that keeps the sum is
    verified as edited (not refitted; the gate runs the edited interior point's law) and, imported with
    K_ff edited too, kept at its point while every other point is refitted on the imported tables; a
    later import keeps the edit."""
    from codegen.cdfx import parse_cdfx
    from codegen.dcm import law_tables, parse_dcm

    _, folder, side, _ = optimal_map
    tables = law_tables(side)
    assert len(tables) == 1 + 3 * (3 + 3 * TAPS)
    law = side["feedforward_law"]
    t5, t6 = (float(np.float32(law["lqr"]["taps"][0][0][2][j])) for j in (5, 6))

    def edit(text, name, value):
        """``text`` with the first value of the table ``name`` (mass 1650 kg, gear 7.5) set to ``value``."""
        j = int(name[-2:]) if "_tap_" in name else None
        old = f"{np.float32(law['lqr']['taps'][0][0][2][j] if j is not None else law['lqr']['slope_factor'][0][0][2]):.9g}"
        start = text.index(name)
        start = text.index("WERT" if "GRUPPENKENNFELD" in text else "SW-VALUES-PHYS", start)  # past the axes
        at = text.index(old, start)
        return text[:at] + value + text[at + len(old):]

    for ext, parse in (("dcm", parse_dcm), ("cdfx", parse_cdfx)):
        text = (folder / f"opt_van.{ext}").read_text()
        blocks = parse(text)
        for suffix, values, _, _ in tables:
            got = np.asarray(blocks[f"opt_van_{suffix}"].values, dtype=float).T
            assert got.astype(np.float32).tobytes() == values.astype(np.float32).tobytes(), (ext, suffix)
        tap5, slope = "opt_van_ff_law_lqr_tap_c2_05", "opt_van_ff_law_lqr_slope_c2"
        for edited, named in ((edit(text, tap5, f"{t5 + 0.25:.9g}"), ("opt_van_ff_law_lqr_tap_c2_*", "sum to")),
                              (edit(text, slope, "1000"), (slope, "AJ_B_FF_SLOPE")),
                              (edit(text, tap5, "2000"), (tap5, "AJ_B_FF_TAP"))):
            path = tmp_path / f"bad.{ext}"
            path.write_text(edited)
            code, out, err = run_cli(capsys, "import-dcm", path, "--map", folder / "opt_van.json", "-o", tmp_path / ext)
            assert code == 2 and all(n in err for n in named) and "mass 1650 kg, gear 7.5" in err, err
            assert err.count("\n") == 1 and not (tmp_path / ext).exists()
    # Two taps of the lqr set, class 2, at grid point (1, 0) (1800 kg, 7.5: not one the gate runs unless
    # edited, it is neither a corner nor the nominal point) moved by 0.125 with the sum kept
    # (the file a tool exports with the two cells changed): verified and imported as edited.
    from codegen.dcm import dcm_text
    from firmware_sim.evaluation.map_checks import law_edited

    edited_side = json.loads(json.dumps(side))
    taps = edited_side["feedforward_law"]["lqr"]["taps"][1][0][2]
    new5, new6 = (float(np.float32(np.float32(taps[j]) + dv)) for j, dv in ((5, 0.125), (6, -0.125)))
    taps[5], taps[6] = new5, new6
    path = tmp_path / "edited.dcm"
    path.write_text(dcm_text(edited_side, side["hash"]))
    code, out, err = run_cli(capsys, "verify", path, "--map", folder / "opt_van.json", "--vehicles", "2",
                             "-o", tmp_path / "v")
    assert code == 0, err
    rep = json.loads((tmp_path / "v" / "verify.json").read_text())
    assert rep["feedforward_law"] == "kept as edited"
    assert {c["table"] for c in rep["changes"]} == {"opt_van_ff_law_lqr_tap_c2_05", "opt_van_ff_law_lqr_tap_c2_06"}
    point = [side["axes"]["mass"][1], side["axes"]["gear_ratio"][0]]
    assert point in rep["simulation"]["feedforward_law"]["points"]  # the gate ran the edited point's law
    assert "feedforward law: kept as edited" in out, out
    # Imported with K_ff 60 -> 45 as well: the edited point stays as edited, every other point is the
    # law fitted on the imported tables.
    text = path.read_text()
    block = text.index("FESTWERT opt_van_K_ff")
    path.write_text(text[:block] + text[block:].replace("WERT 60", "WERT 45", 1))
    code, out, err = run_cli(capsys, "import-dcm", path, "--map", folder / "opt_van.json", "--vehicles", "2",
                             "-o", tmp_path / "imp")
    assert code == 0, err
    assert "feedforward law: refitted, edited points kept" in out, out
    got = json.loads((tmp_path / "imp" / "opt_van.json").read_text())
    want = json.loads(json.dumps(k45_law))  # the fit on the imported tables (K_ff 45)
    assert want != law  # K_ff moved the fit
    fitted_at = json.loads(json.dumps(want))
    want["shuffle_period"][1][0] = law["shuffle_period"][1][0]
    for fb in ("ff", "lqr", "empc"):
        for key in want[fb]:
            want[fb][key][1][0] = json.loads(json.dumps(law[fb][key][1][0]))  # a copy: side is the fixture's
    # the cells as the file says them (its float32 text, read as float64)
    want["lqr"]["taps"][1][0][2][5], want["lqr"]["taps"][1][0][2][6] = (float(f"{np.float32(v):.9g}") for v in (new5, new6))
    want["lqr"]["status"][1][0][2] = 4
    assert got["feedforward_law"] == want and want != fitted_at
    # Imported again from its own DCM, with nothing changed (or a gain edited): the edit stays, not refitted.
    assert law_edited([], got) and not law_edited([], side)


def test_a_campaign_on_an_optimal_map_runs_its_law(optimal_map, capsys, tmp_path):
    """``calib campaign`` of an optimal map runs the map's law (the spec's LawLoop, or the map's AJ_FF_LAW
    build with ``--engine c``): the Python and C double rows are the same, bit for bit; with a law that
    is not the rate limiter under empc (the fitted one keeps the rate limiter in most empc classes, and
    this grid's point 1800 kg / 8.658 in all: docs/optimal_feedforward.md) they differ from the rate
    limiter's run of the same variants; the campaign key and stderr say ``optimal``."""
    import dataclasses

    import pyarrow.parquet as pq

    from campaign.chunk import run_chunk
    from campaign.spec import build_spec
    from codegen.sidecar import load_sidecar
    from firmware_sim.vehicle.scenario import load_scenario
    from law_maps import with_synthetic_law

    _, folder, _, _ = optimal_map
    ds, sc = load_sidecar(folder / "opt_van.json"), load_scenario("tip_in_80")
    jerk = "tip_in_80.jerk_rms"
    plain = build_spec(dataclasses.replace(ds, feedforward_law=None), sc)
    assert build_spec(ds, sc).feedforward == "optimal" and plain.feedforward == "rate_limiter"
    synthetic = dataclasses.replace(with_synthetic_law(ds), hash=None)  # its own hash: its own C build
    for law_ds in (ds, synthetic):
        rows = {e: run_chunk(build_spec(law_ds, sc, engine=e, precision="double"), 0, 6) for e in ("python", "c")}
        assert rows["python"].equals(rows["c"])
    assert rows["python"].column(jerk).to_pylist() != run_chunk(plain, 0, 6).column(jerk).to_pylist()
    # The command on the synthetic law's map (written as the sweep writes a map): its rows are the law's.
    from codegen.render import render_map

    (tmp_path / "syn").mkdir()
    for name, data in render_map(synthetic).items():
        (tmp_path / "syn" / name).write_bytes(data)
    code, _, err = run_cli(capsys, "campaign", tmp_path / "syn" / "opt_van.json", "--vehicles", "4", "--scenario",
                           "tip_in_80", "--workers", "1", "--no-plots", "-o", tmp_path / "camp")
    assert code == 0, err
    assert "campaign: feedforward: the map's optimal feedforward law (empc" in err and "rate limiter" not in err
    key = json.loads((tmp_path / "camp" / "campaign.json").read_text())["key"]
    assert key["feedforward"] == "optimal"
    assert pq.read_table(tmp_path / "camp" / "variants").column(jerk).to_pylist() == \
        rows["python"].column(jerk).to_pylist()[:4]


def test_an_optimal_map_without_a_law_is_refused_by_the_c_loop_and_noted_by_campaign(optimal_map, capsys, tmp_path):
    """A map of kind optimal that holds no law (``calib sweep --allow-unstable`` writes one when the design
    fails: no law is fitted on it): ``--engine c`` refuses its optimal runs (exit 2, one line, nothing
    written) rather than run another feedforward unannounced, ``--controller none`` (nothing the law
    replaces) runs; ``calib campaign`` and ``calib report`` run the rate limiter and say why."""
    import dataclasses

    from codegen.render import render_map
    from codegen.sidecar import load_sidecar

    _, folder, _, _ = optimal_map
    (tmp_path / "m").mkdir()
    for name, data in render_map(dataclasses.replace(load_sidecar(folder / "opt_van.json"), feedforward_law=None,
                                                     hash=None)).items():
        (tmp_path / "m" / name).write_bytes(data)
    path = tmp_path / "m" / "opt_van.json"
    common = ["--scenario", "tip_in_80", "--no-plots"]
    code, _, err = run_cli(capsys, "simulate", path, "--engine", "c", "--controller", "ff", *common, "-o", tmp_path / "s")
    assert code == 2 and "feedforward.kind optimal, but the map holds no law" in err and err.count("\n") == 1, err
    assert not (tmp_path / "s").exists()
    code, _, err = run_cli(capsys, "simulate", path, "--engine", "c", "--controller", "none", *common, "-o", tmp_path / "n")
    assert code == 0, err
    code, _, err = run_cli(capsys, "campaign", path, "--vehicles", "2", "--workers", "1", *common, "-o", tmp_path / "c")
    assert code == 0, err
    assert "calib campaign runs the rate limiter (the map holds no law" in err
    assert "feedforward" not in json.loads((tmp_path / "c" / "campaign.json").read_text())["key"]
    code, _, err = run_cli(capsys, "report", path, "--vehicles", "0", "-o", tmp_path / "r")  # stops at --vehicles
    assert code == 2 and "calib report's responses run the rate limiter (the map holds no law" in err, err


def test_report_runs_the_maps_law_beside_the_rate_limiter(optimal_map, capsys, tmp_path):
    """``calib report`` of an optimal map shows each controller the law replaces with it too (runs
    ``<controller>_optimal``, as ``calib simulate --feedforward both``): its metrics are those of
    ``calib simulate``'s run of the map's law, and no rate-limiter note is printed."""
    from calib_cli.report_cmd import _responses
    from codegen.sidecar import load_sidecar
    from firmware_sim.vehicle.scenario import load_scenario

    _, folder, _, _ = optimal_map
    metrics, figures, _ = _responses(load_sidecar(folder / "opt_van.json"), load_scenario("tip_in_80"))
    assert {"ff_optimal", "lqr_optimal", "empc_optimal", "empc_lash_optimal", "ff", "empc"} <= set(metrics)
    assert all("ff_optimal" in f.caption for f in figures)
    code, _, err = run_cli(capsys, "simulate", folder / "opt_van.json", "--scenario", "tip_in_80", "--controller",
                           "ff", "--no-plots", "-o", tmp_path / "s")
    assert code == 0, err
    ran = json.loads((tmp_path / "s" / "metrics.json").read_text())["ff_optimal"]
    assert json.loads(json.dumps(metrics["ff_optimal"])) == ran
    code, _, err = run_cli(capsys, "report", folder / "opt_van.json", "--vehicles", "0", "-o", tmp_path / "r")
    assert code == 2 and "calib: note:" not in err, err


def test_edits_within_float32_precision_of_the_law_rules_and_a_period_edit(optimal_map, tmp_path):
    """Found by a user check: the fitted laws have partial sums exactly on the step-response band's edge,
    so two taps moved by a float32 tool (the sum kept to its precision) left the band by 1e-8 and were
    refused; the band now has the same float32 slack as the sum. An edited period moves the class bounds
    of its point: every class there that runs a law, of every feedback, gets status 4, and no other."""
    from calib.feedforward_law import STEP_RESPONSE
    from codegen.dcm import dcm_text
    from codegen.dcm_edit import read_dcm_edits

    _, folder, side, _ = optimal_map
    law = side["feedforward_law"]
    found = None
    for fb in ("ff", "lqr", "empc"):
        for (i, j, k), st in np.ndenumerate(np.asarray(law[fb]["status"])):
            partial = np.cumsum(law[fb]["taps"][i][j][k])[:-1]
            edge = np.nonzero(np.isclose(partial, STEP_RESPONSE[0], rtol=0, atol=1e-12)
                              | np.isclose(partial, STEP_RESPONSE[1], rtol=0, atol=1e-12))[0]
            room = [n for n in range(int(edge[-1]) if edge.size else 0)
                    if STEP_RESPONSE[0] + 0.1 < partial[n] < STEP_RESPONSE[1] - 0.1]
            if st == 0 and room:
                found = (fb, i, j, k, room[0], int(edge[-1]))
                break
        if found:
            break
    assert found, "no fitted class with a partial sum on the band's edge and room before it"
    fb, i, j, k, n, e = found
    edited = json.loads(json.dumps(side))
    taps = edited["feedforward_law"][fb]["taps"][i][j][k]
    outward = -1.0 if np.isclose(np.cumsum(taps)[e], STEP_RESPONSE[0], rtol=0, atol=1e-12) else 1.0

    def text(v):  # a value in a tool's float32 cell, as the DCM then says it
        return float(f"{np.float32(v):.9g}")

    # two taps moved by 0.02, the sum kept to what an engineer types (2e-7 off, outwards: the partial sum
    # on the edge leaves the band by about that, within float32's precision of the sum: the user check's case)
    for delta in np.linspace(0.02, 0.03, 200):
        a = text(taps[n] + delta)
        b = text(taps[n] + taps[n + 1] - a + outward * 2e-7)
        if 2e-9 < outward * ((a + b) - (taps[n] + taps[n + 1])) < 5e-7:
            break
    else:
        raise AssertionError("no float32 pair moves the edge outwards")
    taps[n], taps[n + 1] = a, b
    assert outward * (np.cumsum(taps)[e] - STEP_RESPONSE[(outward > 0) * 1]) > 0  # outside by float32 rounding
    dcm = tmp_path / "taps.dcm"
    dcm.write_text(dcm_text(edited, side["hash"]))
    got, changes = read_dcm_edits(dcm, side)
    assert len(changes) == 2 and got["feedforward_law"][fb]["status"][i][j][k] == 4
    # the period at (1, 0): every class there edited, nothing else
    edited = json.loads(json.dumps(side))
    edited["feedforward_law"]["shuffle_period"][1][0] = 0.25
    dcm.write_text(dcm_text(edited, side["hash"]))
    got, changes = read_dcm_edits(dcm, side)
    assert [c.table for c in changes] == ["opt_van_ff_law_period"]
    for f in ("ff", "lqr", "empc"):
        st, before = np.asarray(got["feedforward_law"][f]["status"]), np.asarray(law[f]["status"])
        want = before.copy()
        want[1, 0][np.isin(before[1, 0], (0, 4))] = 4  # the classes there that run a law, no other
        assert (st == want).all(), (f, st[1, 0], before[1, 0])
