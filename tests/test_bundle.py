"""``calib sweep -o OUTDIR`` writes a firmware bundle that builds on its own.

Each build runs from a copy of the bundle folder and nothing else, so a file
the bundle forgot (a header of the package, a flag only the test knows)
fails the build.
"""

import ctypes
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from calib_cli.main import main
from codegen.epk import loop_abi_version
from conftest import require_tool
from firmware_sim.ecu.build import REQUIRED_CFLAGS, WARNING_CFLAGS, c_sources

BUNDLE = {"aj_loop.c", "aj_loop.h", "aj_map.h", "aj_record.h", "thesis_van.h", "thesis_van.c", "thesis_van.a2l", "thesis_van.dcm", "thesis_van.cdfx",
          "thesis_van.json",
          "aj_bundle.mk", "CMakeLists.txt", "aj_example.c"}
STRICT = [*REQUIRED_CFLAGS, *WARNING_CFLAGS]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    assert main(["sweep", "-o", str(out)]) == 0
    return out


def _alone(bundle: Path, tmp_path: Path) -> Path:
    """A copy of the bundle in a folder of its own."""
    dst = tmp_path / "alone"
    shutil.copytree(bundle, dst)
    return dst


def _run(cmd, cwd):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def test_bundle_holds_loop_sources_as_shipped(bundle):
    assert {p.name for p in bundle.iterdir()} == BUNDLE | {".calib-manifest.json"}  # + the run manifest
    for name, data in c_sources().items():
        assert (bundle / name).read_bytes() == data, name


#: One printed sample of the example: k, t (s), omega_m (rad/s), request, torque (N m), flags, flag names.
SAMPLE = re.compile(r"^aj_example: +(\d+) +([\d.]+) +([\d.]+) +([\d.-]+) +([\d.-]+)  0x([0-9a-f]{2})((?: [A-Z_]+)*)$")


def parse_example_output(text):
    """``(lines, samples)`` of the example's printout; ``samples``: {k: (t, omega_m, request, torque, flags, names)}."""
    lines = text.splitlines()
    assert lines and all(line.startswith("aj_example: ") for line in lines), text
    samples = {}
    for line in lines:
        m = SAMPLE.match(line)
        if m:
            samples[int(m.group(1))] = (*(float(m.group(i)) for i in range(2, 6)), int(m.group(6), 16),
                                        m.group(7).split())
    return lines, samples


def check_example_output(text, bundle):
    """The example says what it did: EPK, its check, the start-up result, the samples, the summary."""
    lines, samples = parse_example_output(text)
    epk = re.search(r'^#define THESIS_VAN_EPK "([^"]*)"$', (bundle / "thesis_van.h").read_text(), re.M).group(1)
    assert lines[0] == f"aj_example: map thesis_van, EPK {epk}"
    assert lines[1] == "aj_example: EPK check: match"
    assert lines[2] == "aj_example: init at 10 N m, mass 1800 kg, gear ratio 8.658: 0 (ok, the loop runs)"
    # every 25th sample, the flagged one (the implausible motor speed at k = 150) and the one after it
    assert sorted(samples) == [0, 25, 50, 75, 100, 125, 150, 151, 175]
    for k, (t, omega_m, request, torque, flags, names) in samples.items():
        assert t == pytest.approx(0.01 * k, abs=1e-9) and request == (10.0 if k < 50 else 80.0)
        assert -250.0 <= torque <= 250.0
        assert (flags, names) == ((0x01, ["FAULT"]) if k == 150 else (0, [])), k
        assert omega_m == (1e6 if k == 150 else pytest.approx(173.16, abs=5e-3))
    assert samples[0][3] == 10.0 and 10.0 < samples[50][3] < 80.0  # settled, then rate-limited after the tip-in
    assert lines[-1] == "aj_example: 200 samples, 1 with AJ_FLAG_FAULT, every torque within [-250, 250] N m: yes"
    return samples


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_bundle_compiles_and_example_runs_on_its_own(bundle, tmp_path, cc, precision):
    """`CC <strict flags> *.c` in a copy of the folder: the example's main prints what it did and exits 0."""
    exe = require_tool(cc, "the bundle must build with gcc and clang")
    folder = _alone(bundle, tmp_path)
    defines = ["-DAJ_REAL_IS_DOUBLE"] if precision == "double" else []
    sources = sorted(p.name for p in folder.glob("*.c"))
    _run([exe, *STRICT, "-O2", *defines, *sources, "-o", "example", "-lm"], folder)
    proc = subprocess.run([str(folder / "example")], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stdout + proc.stderr
    check_example_output(proc.stdout, bundle)


def test_example_prints_the_torque_the_loop_commands(bundle, tmp_path):
    """Oracle: the Python reference loop (float64) on the example's inputs gives the printed torques
    (3 decimals; the C build is float) and flags."""
    import numpy as np

    from codegen.sidecar import load_sidecar
    from firmware_sim.ecu.spec_loop import SpecLoop

    exe = require_tool("gcc", "builds the example")
    folder = _alone(bundle, tmp_path)
    _run([exe, *STRICT, "-O2", *sorted(p.name for p in folder.glob("*.c")), "-o", "example", "-lm"], folder)
    samples = check_example_output(_run([str(folder / "example")], folder).stdout, bundle)
    dataset = load_sidecar(bundle / "thesis_van.json")
    loop = SpecLoop(dataset.tables("empc"), "empc")
    mass, gear = float(np.float32(1800.0)), float(np.float32(8.658))
    omega_m = float(np.float32(np.float32(gear) * np.float32(20.0)))
    state = loop.init(1, 10.0, mass, gear)
    for k in range(200):
        out, state = loop.step(state, [1e6 if k == 150 else omega_m], [20.0], [10.0 if k < 50 else 80.0], [mass],
                               [gear])
        if k in samples:
            assert samples[k][3] == pytest.approx(float(out.torque[0]), abs=5e-3), k
            assert samples[k][4] == int(out.flags[0]), k


def test_make_fragment_builds_the_example_from_elsewhere(bundle, tmp_path):
    require_tool("make", "aj_bundle.mk is a make fragment")
    folder = _alone(bundle, tmp_path)
    app = tmp_path / "app"
    app.mkdir()
    (app / "Makefile").write_text(
        "include ../alone/aj_bundle.mk\n"
        "example: $(AJ_SOURCES) $(AJ_EXAMPLE) $(AJ_HEADERS)\n"
        "\t$(CC) $(AJ_CFLAGS) $(AJ_WARNFLAGS) -O2 $(AJ_CPPFLAGS) -o $@ $(AJ_SOURCES) $(AJ_EXAMPLE) $(AJ_LDLIBS)\n")
    out = _run(["make", "CC=gcc", "example"], app).stdout
    assert "-ffp-contract=off" in out and str(folder) not in out  # relative to the fragment, no machine path
    assert subprocess.run([str(app / "example")]).returncode == 0


def test_cmake_builds_the_library_with_the_required_flags(bundle, tmp_path):
    require_tool("cmake", "the bundle's CMakeLists.txt")
    folder = _alone(bundle, tmp_path)
    build = tmp_path / "build"
    _run(["cmake", "-S", str(folder), "-B", str(build), "-DCMAKE_C_COMPILER=gcc", "-DAJ_STRICT_WARNINGS=ON",
          "-DCMAKE_EXPORT_COMPILE_COMMANDS=ON"], tmp_path)
    commands = {Path(c["file"]).name: c["command"] for c in json.loads((build / "compile_commands.json").read_text())}
    for src in ("aj_loop.c", "thesis_van.c"):
        assert "-ffp-contract=off" in commands[src] and "-std=c99" in commands[src] and "-Werror" in commands[src]
    _run(["cmake", "--build", str(build)], tmp_path)
    assert (build / "libantijerk.a").is_file()
    assert subprocess.run([str(build / "aj_example")]).returncode == 0


def test_epk_names_map_hash_tool_and_abi(bundle):
    side = json.loads((bundle / "thesis_van.json").read_text())
    header = (bundle / "thesis_van.h").read_text()
    epk = re.search(r'^#define THESIS_VAN_EPK "([^"]*)"$', header, re.MULTILINE).group(1)
    assert epk == f"thesis_van;sha256={side['hash']};calib={side['tool_version']};abi={loop_abi_version()}"
    assert f"#define THESIS_VAN_ABI_VERSION {loop_abi_version()}u" in header
    loop_h = (bundle / "aj_loop.h").read_text()
    assert f"#define AJ_ABI_VERSION {loop_abi_version()}u" in loop_h


def test_example_refuses_calibration_data_of_another_sweep(bundle, tmp_path, default_data, write_config):
    """Code built against one sweep, linked with the map object of another
    (same name, other weights): the EPK check at start-up refuses it."""
    folder = _alone(bundle, tmp_path)
    default_data["controller"]["R"] = 0.02
    other = tmp_path / "other"
    assert main(["sweep", str(write_config(default_data)), "-o", str(other)]) == 0
    assert (other / "thesis_van.h").read_text() != (folder / "thesis_van.h").read_text()
    _run(["gcc", *STRICT, "-c", "thesis_van.c", "-o", str(tmp_path / "other_map.o")], other)
    _run(["gcc", *STRICT, "aj_example.c", "aj_loop.c", str(tmp_path / "other_map.o"), "-o", "mixed", "-lm"], folder)
    mixed = subprocess.run([str(folder / "mixed")], capture_output=True, text=True)
    assert mixed.returncode == 1
    lines = mixed.stdout.splitlines()
    other_epk = re.search(r'^#define THESIS_VAN_EPK "([^"]*)"$', (other / "thesis_van.h").read_text(), re.M).group(1)
    assert lines == [f"aj_example: map thesis_van, EPK {other_epk}",  # what is in memory: the other sweep's
                     "aj_example: EPK check: MISMATCH (the calibration data is not the map this code was compiled "
                     "against)",
                     "aj_example: init at 10 N m, mass 1800 kg, gear ratio 8.658: -100 (EPK mismatch: calibration "
                     "data of another sweep, tool or ABI version)"], mixed.stdout
    # The same link with its own map object starts.
    _run(["gcc", *STRICT, "aj_example.c", "aj_loop.c", "thesis_van.c", "-o", "own", "-lm"], folder)
    own = subprocess.run([str(folder / "own")], capture_output=True, text=True)
    assert own.returncode == 0
    check_example_output(own.stdout, bundle)


def test_init_refuses_a_map_of_another_abi_version(tmp_path):
    """aj_init reads map->abi_version first and refuses any other value."""
    require_tool("gcc", "builds the loop")
    from calib.config import load_config
    from calib.sweep import map_dataset, sweep
    from codegen.render import render_map
    from firmware_sim.ecu.c_binding import CLibrary

    lib = CLibrary(render_map(map_dataset(sweep(load_config()))), "thesis_van", "float", workdir=tmp_path)
    epk = lib.maps["empc"].epk.decode()
    in_memory = (ctypes.c_char * (len(epk) + 1)).in_dll(lib.lib, "thesis_van_epk")
    assert in_memory.raw == epk.encode() + b"\0"  # the map points at <name>_epk
    assert epk.startswith("thesis_van;sha256=") and epk.endswith(f";abi={loop_abi_version()}")
    ctx = lib.Ctx()
    for version, rc in [(loop_abi_version(), 0), (loop_abi_version() - 1, -1), (loop_abi_version() + 1, -1),
                        (0, -1), (0xFFFFFFFF, -1)]:
        m = lib.Map.from_buffer_copy(lib.maps["empc"])
        m.abi_version = version
        assert lib.lib.aj_init(ctypes.byref(ctx), ctypes.byref(m), 2, 0.0, 1800.0, 8.658, 0) == rc, version
