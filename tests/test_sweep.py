"""``calib sweep``: grid designs, verification, outputs and bad input."""

import errno
import json
import os
import shutil
import subprocess
from pathlib import Path

import dataclasses

import numpy as np
import pytest

from calib_cli.main import main
from calib.config import load_config
from calib.design import design_point
from calib.sweep import sweep
from codegen.serialize import content_hash

from conftest import run_cli, set_dotted


REPO = Path(__file__).resolve().parents[1]



def snapshot(folder: Path):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else None


@pytest.fixture(scope="module")
def default_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("maps")
    assert main(["sweep", "-o", str(out)]) == 0
    return out


def test_every_grid_point_equals_single_point_design(default_config):
    res = sweep(default_config)
    d = res.design
    for a, m in enumerate(res.mass_axis):
        for b, i in enumerate(res.gear_axis):
            p = design_point(default_config, m, i)
            for f in ("A", "B", "F0", "K", "gamma", "L", "K_lqr", "cl_radius_empc", "cl_radius_lqr"):
                np.testing.assert_allclose(getattr(d, f)[a, b], getattr(p, f), rtol=1e-12, atol=0, err_msg=f)


def test_sidecar_point_equals_calib_design_json(capsys, default_sweep):
    """The pinned CLI path: `calib design --json --mass M --gear I` at a sweep point."""
    side = json.loads((default_sweep / "thesis_van.json").read_text())
    a, b = 3, 4
    m, i = side["axes"]["mass"][a], side["axes"]["gear_ratio"][b]
    code, out, _ = run_cli(capsys, "design", "--json", "--mass", repr(m), "--gear", repr(i))
    assert code == 0
    rec = json.loads(out)
    for key in ("A", "B", "F0", "K", "L", "K_lqr"):
        np.testing.assert_allclose(side[key][a][b], rec[key], rtol=1e-12, atol=0, err_msg=key)
    for key in ("gamma", "cl_radius_empc", "cl_radius_lqr"):
        assert side[key][a][b] == pytest.approx(rec[key], rel=1e-12), key


def test_default_grid_has_thesis_point_and_passes(default_config):
    res = sweep(default_config)
    assert 8.658 in res.gear_axis.tolist()
    assert default_config.vehicle.mass_nominal in res.mass_axis.tolist()
    assert 8 <= res.mass_axis.size <= 16
    assert res.ok and res.violations == []


def test_midpoint_check_uses_interpolated_gains(default_config):
    """At a cell midpoint, rebuild the loop by hand from the four corners."""
    from calib.loop_matrix import closed_loop_matrix, spectral_radius

    res = sweep(default_config)
    d = res.design
    a, b = 3, 2
    m = 0.5 * (res.mass_axis[a] + res.mass_axis[a + 1])
    i = 0.5 * (res.gear_axis[b] + res.gear_axis[b + 1])
    exact = design_point(default_config, m, i)

    def corners(x):
        return 0.25 * (x[a, b] + x[a + 1, b] + x[a, b + 1] + x[a + 1, b + 1])

    M = closed_loop_matrix(exact.A, exact.B, corners(d.K), 1 + corners(d.gamma), corners(d.L), corners(d.A), corners(d.B))
    assert res.mid_radius_empc[a, b] == pytest.approx(float(spectral_radius(M)), rel=1e-12)


def test_sidecar_content_and_hash(default_sweep, default_config):
    side = json.loads((default_sweep / "thesis_van.json").read_text())
    assert side["hash"] == content_hash(side)
    header = (default_sweep / "thesis_van.h").read_text()
    assert side["hash"] in header and side["hash"] in (default_sweep / "thesis_van.c").read_text()
    n_m, n_g = len(side["axes"]["mass"]), len(side["axes"]["gear_ratio"])
    assert np.asarray(side["A"]).shape == (n_m, n_g, 2, 2)
    for key in ("B", "F0", "K", "L", "K_lqr"):
        assert np.asarray(side[key]).shape == (n_m, n_g, 2), key
    for key in ("gamma", "cl_radius_empc", "cl_radius_lqr"):
        assert np.asarray(side[key]).shape == (n_m, n_g), key
    assert side["config"]["name"] == "thesis_van" and side["config"]["controller"]["Np"] == 30
    p = design_point(default_config, side["axes"]["mass"][1], side["axes"]["gear_ratio"][2])
    assert side["K"][1][2] == p.K.tolist()  # float64, exact


def test_two_runs_are_byte_identical(default_sweep, tmp_path, capsys):
    code, _, _ = run_cli(capsys, "sweep", "-o", tmp_path)
    assert code == 0
    assert snapshot(tmp_path) == snapshot(default_sweep)
    # No timestamps or paths of this machine in the outputs.
    for name, data in snapshot(tmp_path).items():
        assert str(tmp_path).encode() not in data, name


def test_repository_maps_are_fresh(capsys):
    """maps/ must hold what `calib sweep` generates for the built-in default:
    byte for byte on the machine that swept it, and on another CPU or
    numerical-library build within the rounding tolerance of ``--check``
    (tested on both sides in test_check_accepts_rounding_differences_only)."""
    code, _, err = run_cli(capsys, "sweep", "--check", "-o", REPO / "maps")
    assert code == 0, f"maps/ is stale; regenerate with `calib sweep`: {err}"


def test_stale_detection_notices_a_changed_file(default_sweep, tmp_path, capsys):
    shutil.copytree(default_sweep, tmp_path / "m")
    assert run_cli(capsys, "sweep", "--check", "-o", tmp_path / "m")[0] == 0
    c = tmp_path / "m" / "thesis_van.c"
    c.write_text(c.read_text().replace("AJ_R(6.5f, 6.5)", "AJ_R(6.6f, 6.6)"))
    code, _, err = run_cli(capsys, "sweep", "--check", "-o", tmp_path / "m")
    assert code == 1 and "thesis_van.c" in err and "stale" in err


def _write_map(dataset, outdir):
    """Every file ``calib sweep`` writes for ``dataset``, rendered into ``outdir`` by the sweep's own renderer."""
    from calib_cli.sweep_cmd import _outputs

    for name, data in _outputs(dataset, outdir)[outdir].items():
        (outdir / name).write_bytes(data)


@pytest.mark.parametrize("rel,fresh", [(3e-15, True), (5e-13, True), (1e-9, False)])
def test_check_accepts_rounding_differences_only(default_sweep, tmp_path, capsys, rel, fresh):
    """A map swept on another CPU or numerical-library build differs in the
    last bits: --check calls it fresh when every value is within
    ROUNDING_TOLERANCE of this sweep (relative to its table's scale) and every
    file is what that map renders to; a real change (1e-9) is stale."""
    from codegen.sidecar import load_sidecar

    out = tmp_path / "m"
    shutil.copytree(default_sweep, out)
    ours = load_sidecar(out / "thesis_van.json")
    K = ours.K.copy()
    K[2, 3, 1] += rel * np.abs(ours.K).max()
    _write_map(dataclasses.replace(ours, K=K, hash=None), out)
    code, text, err = run_cli(capsys, "sweep", "--check", "-o", out)
    if fresh:
        assert code == 0 and "up to date" in text and "rounding" in text, err
        # ... but only if the files are what the committed values render to.
        c = out / "thesis_van.c"
        c.write_text(c.read_text().replace("AJ_R(6.5f, 6.5)", "AJ_R(6.6f, 6.6)"))
        code, _, err = run_cli(capsys, "sweep", "--check", "-o", out)
        assert code == 1 and "thesis_van.c: stale" in err
    else:
        assert code == 1 and "thesis_van.json: stale" in err and "thesis_van.c: stale" in err


def test_rounding_difference_is_relative_to_each_table(default_sweep):
    """Hand-made differences: on the table's scale (a near-zero entry moved by
    1e-13 of the table's largest value counts 1e-13), exact inputs, shapes."""
    from calib.map_dataset import rounding_difference
    from codegen.sidecar import load_sidecar

    ours = load_sidecar(default_sweep / "thesis_van.json")
    F0 = ours.F0.copy()
    scale = np.abs(F0).max()
    small = np.unravel_index(np.argmin(np.abs(F0)), F0.shape)
    F0[small] += 1e-13 * scale
    assert rounding_difference(ours, dataclasses.replace(ours, F0=F0)) == pytest.approx(1e-13, rel=1e-3)
    assert rounding_difference(ours, ours) == 0.0
    assert rounding_difference(ours, dataclasses.replace(ours, name="other")) == np.inf
    assert rounding_difference(ours, dataclasses.replace(ours, gamma=ours.gamma[:-1])) == np.inf
    ver = {**ours.verification, "passed": not ours.verification["passed"]}
    assert rounding_difference(ours, dataclasses.replace(ours, verification=ver)) == np.inf


def test_summary_table(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "sweep", "-o", tmp_path)
    assert code == 0
    assert "66 points" in out and "worst radius" in out and "verification   passed" in out


def test_plot_writes_heatmaps_beside_the_bundle(capsys, tmp_path):
    # --plot: the figures go to <OUTDIR>-figures, so the firmware bundle in OUTDIR holds none;
    # a file of the user's in that folder stays.
    out, figs = tmp_path / "maps", tmp_path / "maps-figures"
    figs.mkdir()
    (figs / "notes.txt").write_text("mine")
    code, stdout, err = run_cli(capsys, "sweep", "--plot", "-o", out)
    assert code == 0, err
    assert not list(out.glob("*.png")) and not (out / "figures").exists()
    pngs = sorted(p.name for p in figs.glob("*.png"))
    assert "thesis_van_K_theta.png" in pngs and "thesis_van_gamma.png" in pngs and len(pngs) == 18
    assert "thesis_van_radius_lqr.png" in pngs and "thesis_van_K_theta_vs_mass.png" in pngs
    assert (figs / "thesis_van_gamma.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (figs / "notes.txt").read_text() == "mine" and str(figs / "thesis_van_gamma.png") in stdout
    # the bundle is what a sweep without --plot writes, byte for byte
    assert run_cli(capsys, "sweep", "-o", tmp_path / "plain")[0] == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {p.name: p.read_bytes() for p in (tmp_path / "plain").iterdir()}
    # --check covers both folders: a figure changed is stale, the bundle alone is up to date
    (figs / "thesis_van_gamma.png").write_bytes(b"x")
    code, _, err = run_cli(capsys, "sweep", "--plot", "--check", "-o", out)
    assert code == 1 and f"{figs / 'thesis_van_gamma.png'}: stale" in err and err.count("stale") == 1, err
    assert run_cli(capsys, "sweep", "--check", "-o", out)[0] == 0


def test_plot_dir_chooses_the_figure_folder(capsys, tmp_path):
    code, _, err = run_cli(capsys, "sweep", "--plot", "--plot-dir", tmp_path / "figs", "-o", tmp_path / "m")
    assert code == 0, err
    assert len(list((tmp_path / "figs").glob("*.png"))) == 18 and not list((tmp_path / "m").glob("*.png"))
    assert not (tmp_path / "m-figures").exists()
    # asked for: the figures in the bundle folder, one run in one manifest (nothing of the bundle removed)
    code, _, err = run_cli(capsys, "sweep", "--plot", "--plot-dir", tmp_path / "m", "-o", tmp_path / "m")
    assert code == 0, err
    names = {p.name for p in (tmp_path / "m").iterdir()}
    assert len([n for n in names if n.endswith(".png")]) == 18 and {"thesis_van.h", "thesis_van.json"} <= names
    assert run_cli(capsys, "sweep", "--plot", "--plot-dir", tmp_path / "m", "--check", "-o", tmp_path / "m")[0] == 0


def test_plot_dir_needs_plot_and_a_folder(capsys, tmp_path):
    code, _, err = run_cli(capsys, "sweep", "--plot-dir", tmp_path / "f", "-o", tmp_path / "m")
    assert code == 2 and "--plot-dir: only applies with --plot" in err and not (tmp_path / "m").exists()
    (tmp_path / "file").write_text("x")
    code, _, err = run_cli(capsys, "sweep", "--plot", "--plot-dir", tmp_path / "file", "-o", tmp_path / "m")
    assert code == 2 and f"--plot-dir {tmp_path / 'file'}: exists and is not a directory" in err
    assert not (tmp_path / "m").exists()


# ---- bad input: clear error, exit 2, OUTDIR as it was -----------------------------------

@pytest.fixture()
def populated(tmp_path):
    """An OUTDIR holding an older sweep's header (in its manifest) and a file of the user's."""
    from codegen.files import write_files_atomic

    out = tmp_path / "out"
    write_files_atomic(out, {"thesis_van.h": b"/* an older map */\n"}, run="sweep thesis_van")
    (out / "keep.txt").write_text("unrelated\n")
    return out


@pytest.mark.parametrize(
    "dotted,value,msg",
    [
        ("grid.mass", [1650.0, 2000.0, 1900.0], "grid.mass: breakpoints must be strictly increasing"),
        ("grid.mass", [1650.0], "grid.mass: needs at least 2 breakpoints"),
        ("grid.gear_ratio", [8.0, 8.0], "grid.gear_ratio: breakpoints must be strictly increasing"),
        ("grid.gear_ratio", {"start": 9.0, "stop": 8.0, "count": 3}, "grid.gear_ratio.stop: must be greater than start"),
        ("grid.gear_ratio", {"start": 8.0, "stop": 9.0, "count": 1}, "count"),
        ("grid.mass", [-1.0, 2000.0], "grid.mass: breakpoints must be positive"),
        ("name", "van\";int main(void){return 0;}//", "name: must be a C identifier"),
        ("name", "2van", "name: must be a C identifier"),
        ("name", "int", "name: must be a C identifier"),
        ("name", "_van", "name: must be a C identifier"),
    ],
)
def test_bad_grid_or_name(capsys, default_data, write_config, populated, dotted, value, msg):
    set_dotted(default_data, dotted, value)
    before = snapshot(populated)
    code, out, err = run_cli(capsys, "sweep", write_config(default_data), "-o", populated)
    assert code == 2
    assert msg in err and err.count("\n") == 1, err
    assert snapshot(populated) == before


def test_unstable_weights_name_the_worst_point(capsys, default_data, write_config, populated):
    default_data["controller"]["Q"] = [[1e-9, 0.0], [0.0, 10.0]]  # (almost) only the torsion rate
    before = snapshot(populated)
    code, _, err = run_cli(capsys, "sweep", write_config(default_data), "-o", populated)
    assert code == 1  # the result fails its check: not bad input
    lines = err.strip().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("calib: failed: "))
    last = lines[first]
    assert last.startswith("calib: failed: map verification failed: grid_stability_empc ")
    assert "mass" in last and "gear ratio" in last and "nothing written" in last
    # then what to change for each failed check, and nothing else
    assert lines[first + 1:] and all(line.startswith("calib: failed: to change: ") for line in lines[first + 1:])
    assert any("grid_stability_empc: " in line for line in lines[first + 1:])
    assert snapshot(populated) == before


def test_allow_unstable_writes_with_warning(capsys, default_data, write_config, tmp_path):
    default_data["controller"]["Q"] = [[1e-9, 0.0], [0.0, 10.0]]
    code, _, err = run_cli(capsys, "sweep", write_config(default_data), "-o", tmp_path, "--allow-unstable")
    assert code == 0 and "warning" in err
    header = (tmp_path / "thesis_van.h").read_text()
    assert "WARNING: THIS MAP FAILED VERIFICATION" in header and "THESIS_VAN_VERIFIED 0u" in header
    assert json.loads((tmp_path / "thesis_van.json").read_text())["verification"]["passed"] is False


def _make_read_only(folder: Path):
    """A directory nobody can write to, also for root (immutable attribute)."""
    if os.geteuid() != 0:
        folder.chmod(0o555)
        return lambda: folder.chmod(0o755)
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0:
        return lambda: subprocess.run(["chattr", "-i", str(folder)], check=True)
    pytest.skip("cannot make a read-only directory as root here (no chattr support)")


def test_read_only_output_directory(capsys, populated):
    before = snapshot(populated)
    undo = _make_read_only(populated)
    try:
        code, _, err = run_cli(capsys, "sweep", "-o", populated)
    finally:
        undo()
    assert code == 2
    assert str(populated) in err and "cannot write the map" in err and err.count("\n") == 1
    assert snapshot(populated) == before


def _must_not_run(*args, **kwargs):
    raise AssertionError("the work ran before the output folder was checked")


def test_unwritable_output_folder_fails_before_the_sweep(capsys, monkeypatch, tmp_path):
    """An -o (or --plot-dir) under a regular file cannot be created, also for root: exit 2, one line
    naming the folder, before the sweep runs (it is replaced by a failure here), nothing left behind."""
    import calib.sweep

    monkeypatch.setattr(calib.sweep, "sweep", _must_not_run)
    blocked = tmp_path / "file"
    blocked.write_text("x")
    why = os.strerror(errno.ENOTDIR)
    for argv, folder, what in [
        (["-o", blocked / "maps"], blocked / "maps", "the map"),
        (["-o", tmp_path / "new" / "maps", "--plot", "--plot-dir", blocked / "figs"], blocked / "figs", "the figures"),
    ]:
        code, out, err = run_cli(capsys, "sweep", *argv)
        assert code == 2 and out == "" and "Traceback" not in err
        assert err == f"calib: error: {folder}: cannot write {what} ({why}); nothing written\n"
    # new/ (created for the check of -o) is gone again, the file is as it was
    assert [p.name for p in tmp_path.iterdir()] == ["file"] and blocked.read_text() == "x"


def test_failure_midway_leaves_no_partial_files(monkeypatch, capsys, populated):
    """A write that fails after some temp files exist removes them all."""
    import codegen.files as files

    real = files.os.fdopen
    calls = {"n": 0}

    def flaky(fd, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            os.close(fd)
            raise OSError(28, "No space left on device")
        return real(fd, *a, **k)

    monkeypatch.setattr(files.os, "fdopen", flaky)
    before = snapshot(populated)
    code, _, err = run_cli(capsys, "sweep", "-o", populated)
    assert code == 2 and "No space left" in err
    assert snapshot(populated) == before


def test_nan_is_never_written():
    from codegen.literals import c_float
    from codegen.render import render_map

    with pytest.raises(ValueError, match="cannot be written"):
        c_float(float("nan"))
    res = sweep(load_config())
    from calib.sweep import map_dataset

    ds = map_dataset(res)
    K = ds.K.copy()
    K[2, 3, 1] = np.inf
    ds = dataclasses.replace(ds, K=K)
    with pytest.raises(ValueError, match=r"K\[2\]\[3\]\[1\] is inf"):
        render_map(ds)
