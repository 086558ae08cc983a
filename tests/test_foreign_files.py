"""No command deletes or replaces a file the tool did not write (docs/cli.md, "Output directories").

Every command that writes runs in a folder pre-filled with foreign files: a
user's A2L, a C file, an object file, an unrelated CSV, files named like the
tool's outputs (not the same names), and files another command wrote. After
the run every one of them is byte-identical and nothing is missing; a file
the manifest lists for the same command, which this run does not write
again, is removed (the stale-file rule of tool-owned folders). A foreign
file of exactly a name the run writes stops the run (exit 2, nothing
written). ``a2l-epk`` and ``init FILE`` write their one file and nothing
else: no manifest appears.
"""

from __future__ import annotations

import json
import re
import stat
from pathlib import Path

import pytest

from codegen.files import MANIFEST, read_manifest, write_files_atomic
from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "maps" / "thesis_van.json"
DCM = REPO / "maps" / "thesis_van.dcm"
A2L = REPO / "maps" / "thesis_van.a2l"

SHORT = """name: short
duration: 1.5
initial_speed: 5.0
initial_request: 10.0
events:
  - {name: step, time: 0.5, request: 300.0}
"""

#: A user's folder: none of these names is one a command writes in these runs.
FOREIGN = {
    "firmware.a2l": b"ASAP2_VERSION 1 71\n/begin PROJECT fw \"the user's own A2L\"\n/end PROJECT\n",
    "main.c": b"int main(void) { return 0; }\n",
    "main.o": b"\x7fELF\x02\x01\x01\x00" + bytes(56),
    "vehicle_log.csv": b"t,speed\n0,0\n0.01,0.1\n",
    # the tool's name patterns, not its names
    "thesis_van_v1.h": b"/* an older map, kept by hand */\n",
    "thesis_van_K_theta_old.png": b"\x89PNG\r\n\x1a\n(the user's figure)",
    "lqr_run3.csv": b"time,torque\n",
    "report-2023.html": b"<!DOCTYPE html><title>an older report</title>\n",
    "verify.json.orig": b"{}\n",
    "part-000000000000-000000000002.parquet": b"not ours",
    "summary_v0.json": b"{}\n",
}


def snapshot(folder: Path) -> dict:
    """``{relative path: bytes}`` of every file under ``folder``."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def other_command(run_key: str) -> tuple[str, dict]:
    """A run of another command that wrote into the folder before."""
    if run_key == "verify":
        return "report", {"report.html": b"<!DOCTYPE html><title>another command's report</title>\n"}
    return "verify", {"verify.json": b'{"written by": "calib verify"}\n'}


def prefill(folder: Path, run_key: str, stale: dict) -> tuple[dict, str]:
    """The foreign files, another command's run, and (``stale``) files an
    earlier run of this command wrote and this run does not write again."""
    folder.mkdir(parents=True, exist_ok=True)
    other, files = other_command(run_key)
    write_files_atomic(folder, files, run=other)
    if stale:
        write_files_atomic(folder, stale, run=run_key)
    for name, data in FOREIGN.items():
        (folder / name).write_bytes(data)
    kept = {n: d for n, d in snapshot(folder).items() if n != MANIFEST and n not in stale}
    return kept, other


@pytest.fixture()
def short_scenario(tmp_path, identify_trace):
    """The SHORT scenario's file (and, for identify, where TRACE points: ``_argv``)."""
    path = tmp_path / "short.yaml"
    path.write_text(SHORT)
    _TRACE[0] = identify_trace
    return path


_TRACE = [None]


@pytest.fixture(scope="module")
def identify_trace(tmp_path_factory):
    """A trace of the identify scenario (controller off), as calib simulate's CSV holds it."""
    import numpy as np

    from calib.config import load_config
    from firmware_sim.evaluation.identify_traces import box_vehicles, synthetic_traces

    cfg = load_config(None)
    tr = synthetic_traces(cfg, box_vehicles(cfg, 1, seed=1))[0]
    path = tmp_path_factory.mktemp("trace") / "drive.csv"
    np.savetxt(path, np.column_stack([tr.t, tr.motor_torque, tr.motor_speed, tr.wheel_speed, tr.gear_ratio]),
               delimiter=",", fmt="%.10g", comments="",
               header="t [s],motor_torque [N m],motor_speed [rad/s],wheel_speed [rad/s],gear_ratio [-]")
    return path


#: command id -> (argv after the command with OUT for the output folder, run key, files that a
#: run writes, stale files an earlier run of the same run key wrote)
CASES = {
    "sweep": (["sweep", "-o", "OUT"], "sweep thesis_van", {"thesis_van.h", "thesis_van.c", "aj_loop.c"},
              {"thesis_van_K_theta.png": b"an earlier --plot"}),
    "simulate": (["simulate", "--scenario", "SHORT", "--controller", "ff", "--no-plots", "-o", "OUT"], "simulate",
                 {"ff.csv", "metrics.json"}, {"lqr.csv": b"an earlier --controller all", "tip_in_80.png": b"x"}),
    "verify": (["verify", str(MAP), "--vehicles", "1", "-o", "OUT"], "verify", {"verify.json"}, {}),
    "verify-dcm": (["verify", str(DCM), "--map", str(MAP), "--vehicles", "1", "-o", "OUT"], "verify",
                   {"verify.json"}, {}),
    "import-dcm": (["import-dcm", str(DCM), "--map", str(MAP), "--vehicles", "1", "-o", "OUT"], "sweep thesis_van",
                   {"thesis_van.json", "thesis_van.dcm", "CMakeLists.txt"},
                   {"thesis_van_gamma.png": b"an earlier sweep --plot"}),
    # the short scenario: the rule is where the command writes, not what its responses are
    "report": (["report", str(MAP), "--scenario", "SHORT", "--vehicles", "1", "-o", "OUT"], "report",
               {"report.html"}, {}),
    "identify": (["identify", "TRACE", "-o", "OUT"], "identify",
                 {"vehicle.yaml", "identify.json", "fit_01_reversal_out_2.00s.png"},
                 {"fit_03_tip_in_9.00s.png": b"an earlier run with a third event"}),
}


def _argv(argv, out, scenario):
    subst = {"OUT": str(out), "SHORT": str(scenario), "TRACE": str(_TRACE[0])}
    return [subst.get(a, a) for a in argv]


@pytest.mark.parametrize("case", list(CASES))
def test_command_leaves_foreign_files_alone(case, capsys, tmp_path, short_scenario):
    argv, key, writes, stale = CASES[case]
    out = tmp_path / "out"
    kept, other = prefill(out, key, stale)
    code, _, err = run_cli(capsys, *_argv(argv, out, short_scenario))
    assert code == 0, err
    after = snapshot(out)
    assert {n: after.get(n) for n in kept} == kept  # byte-identical, nothing deleted
    assert writes <= set(after)
    assert not set(stale) & set(after)  # the same command's stale files, and only those, are gone
    manifest = read_manifest(out)
    assert manifest[other] == sorted(other_command(key)[1])  # another command's run still recorded
    assert not set(FOREIGN) & {n for names in manifest.values() for n in names}  # foreign files never adopted


def test_second_simulate_removes_only_its_own_stale_files(capsys, tmp_path, short_scenario):
    out = tmp_path / "out"
    kept, _ = prefill(out, "simulate", {})
    common = ["simulate", "--scenario", short_scenario, "--no-plots", "-o", out]
    assert run_cli(capsys, *common, "--controller", "all")[0] == 0
    first = snapshot(out)
    assert {"none.csv", "ff.csv", "lqr.csv", "empc.csv", "impc.csv"} <= set(first)
    assert run_cli(capsys, *common, "--controller", "ff")[0] == 0
    after = snapshot(out)
    assert set(after) == set(kept) | {MANIFEST, "ff.csv", "metrics.json"}
    assert {n: after[n] for n in kept} == kept


def test_campaign_leaves_foreign_files_alone_and_removes_its_own_stale_ones(capsys, tmp_path, short_scenario):
    out = tmp_path / "out"
    kept, other = prefill(out, "campaign", {})
    common = ["campaign", MAP, "--scenario", short_scenario, "--workers", "1", "-o", out]
    code, _, err = run_cli(capsys, *common, "--vehicles", "2")
    assert code == 0, err
    first = snapshot(out)
    assert {n: first.get(n) for n in kept} == kept
    assert {"campaign.json", "summary.json", "variants/part-000000000000-000000000002.parquet",
            "worst/variant-1.csv"} <= set(first)
    # a foreign file inside the campaign's own variants/ folder, named like a chunk
    (out / "variants" / "part-000000000000-000000000009.parquet").write_bytes(b"the user's, not a chunk")
    kept["variants/part-000000000000-000000000009.parquet"] = b"the user's, not a chunk"
    code, _, err = run_cli(capsys, *common, "--vehicles", "1")
    assert code == 0, err
    after = snapshot(out)
    assert {n: after.get(n) for n in kept} == kept
    # its own chunk of the longer run and the worst case of variant 1 were this tool's: gone
    assert "variants/part-000000000000-000000000002.parquet" not in after and "worst/variant-1.csv" not in after
    assert "variants/part-000000000000-000000000001.parquet" in after
    assert read_manifest(out)[other] == sorted(other_command("campaign")[1])


def test_campaign_refuses_a_variants_folder_it_did_not_write(capsys, tmp_path):
    out = tmp_path / "out"
    (out / "variants").mkdir(parents=True)
    (out / "variants" / "part-000000000000-000000000002.parquet").write_bytes(b"someone else's")
    before = snapshot(out)
    code, _, err = run_cli(capsys, "campaign", MAP, "--scenario", "tip_in_80", "--workers", "1", "--vehicles", "2",
                           "-o", out)
    assert code == 2 and "variants: exists and calib campaign did not write it" in err and err.count("\n") == 1, err
    assert snapshot(out) == before and sorted(p.name for p in out.iterdir()) == ["variants"]


def test_campaign_refuses_a_foreign_summary_before_simulating(capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{\"mine\": true}\n")
    code, _, err = run_cli(capsys, "campaign", MAP, "--scenario", "tip_in_80", "--workers", "1", "--vehicles", "2",
                           "-o", out)
    assert code == 2 and "summary.json: exists and calib did not write it" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]  # no campaign.json, no variants/


@pytest.mark.parametrize("case,name", [("sweep", "CMakeLists.txt"), ("simulate", "ff.csv"), ("verify", "verify.json"),
                                       ("import-dcm", "aj_example.c"), ("identify", "vehicle.yaml")])
def test_a_foreign_file_of_an_output_name_stops_the_run(case, name, capsys, tmp_path, short_scenario):
    """The user's own CMakeLists.txt in a firmware folder is not replaced by the bundle's."""
    argv, key, _, _ = CASES[case]
    out = tmp_path / "out"
    prefill(out, key, {})
    (out / name).write_bytes(b"# the user's own file\n")
    before = snapshot(out)
    code, stdout, err = run_cli(capsys, *_argv(argv, out, short_scenario))
    assert code == 2, err
    lines = err.strip().splitlines()
    assert lines == [f"calib: error: {out / name}: exists and calib did not write it (not in {MANIFEST}); "
                     "nothing written: move it away or choose another output directory"], err
    assert snapshot(out) == before


def test_a_same_named_file_with_the_same_bytes_is_adopted(capsys, tmp_path):
    """A bundle copied without its manifest: the same sweep into the copy replaces nothing."""
    bundle, out = tmp_path / "bundle", tmp_path / "fw"
    assert run_cli(capsys, "sweep", "-o", bundle)[0] == 0
    out.mkdir()
    for p in bundle.iterdir():
        if p.name != MANIFEST:
            (out / p.name).write_bytes(p.read_bytes())
    (out / "main.c").write_bytes(FOREIGN["main.c"])
    before = snapshot(out)
    code, _, err = run_cli(capsys, "sweep", "-o", out)
    assert code == 0, err
    after = snapshot(out)
    assert after.pop(MANIFEST) and after == before
    assert "main.c" not in read_manifest(out)["sweep thesis_van"]


def _a2l_with_addresses(address: int) -> bytes:
    """The repository's A2L as a2ltool --update leaves it (here: only the EPK's address)."""
    text = A2L.read_text()
    text = re.sub(r"(CHARACTERISTIC thesis_van_epk \"[^\"]*\" VAL_BLK )0x0", rf"\g<1>0x{address:X}", text)
    return text.encode()


def test_a2l_epk_writes_one_file_and_deletes_nothing(capsys, tmp_path):
    """The reproduced bug: a2l-epk B.a2l deleted the A.a2l of an earlier a2l-epk run in the same
    folder (a firmware build folder) and left a manifest there."""
    fw = tmp_path / "build"
    fw.mkdir()
    for name, data in FOREIGN.items():
        (fw / name).write_bytes(data)
    write_files_atomic(fw, {"verify.json": b"{}\n"}, run="verify")  # another command's file and manifest
    (fw / "A.a2l").write_bytes(_a2l_with_addresses(0x8001000))
    (fw / "B.a2l").write_bytes(_a2l_with_addresses(0x8002000))
    (fw / "B.a2l").chmod(0o640)
    assert run_cli(capsys, "a2l-epk", fw / "A.a2l")[0] == 0
    before = snapshot(fw)
    code, out, err = run_cli(capsys, "a2l-epk", fw / "B.a2l")
    assert code == 0, err
    assert out == f"{fw / 'B.a2l'}: ADDR_EPK 0x8002000\n"
    after = snapshot(fw)
    assert set(after) == set(before)  # A.a2l is still there, no manifest appeared beside it
    assert {n: d for n, d in after.items() if n != "B.a2l"} == {n: d for n, d in before.items() if n != "B.a2l"}
    assert b"ADDR_EPK 0x8002000" in after["B.a2l"] and b"ADDR_EPK 0x8001000" in after["A.a2l"]
    assert stat.S_IMODE((fw / "B.a2l").stat().st_mode) == 0o640  # an edit in place keeps the file's mode
    # -o OUT.a2l: the source and everything else stay as they were
    code, _, err = run_cli(capsys, "a2l-epk", fw / "B.a2l", "-o", fw / "C.a2l")
    assert code == 0, err
    final = snapshot(fw)
    assert final.pop("C.a2l") == after["B.a2l"] and final == after
    assert not list(fw.glob(".*.tmp"))


def test_a2l_epk_in_a_folder_without_manifest_leaves_none(capsys, tmp_path):
    fw = tmp_path / "build"
    fw.mkdir()
    (fw / "fw.a2l").write_bytes(_a2l_with_addresses(0x20000000))
    assert run_cli(capsys, "a2l-epk", fw / "fw.a2l")[0] == 0
    assert sorted(p.name for p in fw.iterdir()) == ["fw.a2l"]


def test_init_file_writes_one_file_and_deletes_nothing(capsys, tmp_path):
    folder = tmp_path / "configs"
    folder.mkdir()
    for name, data in FOREIGN.items():
        (folder / name).write_bytes(data)
    write_files_atomic(folder, {"verify.json": b"{}\n"}, run="verify")
    before = snapshot(folder)
    code, _, err = run_cli(capsys, "init", folder / "van.yaml")
    assert code == 0, err
    after = snapshot(folder)
    assert after.pop("van.yaml").startswith(b"#") and after == before  # the manifest of verify unchanged too
    (folder / "van.yaml").write_text("name: mine\n")
    code, _, err = run_cli(capsys, "init", folder / "van.yaml")
    assert code == 2 and (folder / "van.yaml").read_text() == "name: mine\n"


def test_manifest_of_another_run_lists_every_file_it_wrote(tmp_path):
    """The foreign-file check reads every run of the manifest: a file another
    calib run wrote may be taken over (the bundle's shared aj_* files of two maps)."""
    out = tmp_path / "o"
    write_files_atomic(out, {"aj_loop.c": b"1"}, run="sweep a")
    write_files_atomic(out, {"aj_loop.c": b"2", "b.c": b"b"}, run="sweep b")
    assert read_manifest(out) == {"sweep b": ["aj_loop.c", "b.c"]}
    assert (out / "aj_loop.c").read_bytes() == b"2"
    assert json.loads((out / MANIFEST).read_text())["runs"] == {"sweep b": ["aj_loop.c", "b.c"]}
