"""libFuzzer over the XCP slave's packet handling (``tests/c/aj_xcp_fuzz.c``), ASan + UBSan, clang.

Run for ``AJ_XCP_FUZZ_SECONDS`` (default 12 under CI=true, 5 otherwise) from a seed corpus of the
command sequences a master sends (connect, EPK, uploads, downloads, page switches, a whole DAQ setup):
0 crashes, 0 invariant violations (the harness's list), no sanitizer report. The harness is shown to
bite: with a guard byte sabotaged after a download it reports the violation.
"""

from __future__ import annotations

import os
import re
import struct
import subprocess
from pathlib import Path

import pytest

from conftest import IN_CI, record_figure, require_tool
from firmware_sim.ecu.build import REQUIRED_CFLAGS, WARNING_CFLAGS

ROOT = Path(__file__).resolve().parent.parent
XCP = ROOT / "firmware_sim" / "ecu" / "c" / "xcp"
HARNESS = ROOT / "tests" / "c" / "aj_xcp_fuzz.c"
SECONDS = int(os.environ.get("AJ_XCP_FUZZ_SECONDS", "12" if IN_CI else "5"))
SANITIZERS = "fuzzer,address,undefined"
SANITIZER_REPORT = re.compile(r"AddressSanitizer|LeakSanitizer|UndefinedBehaviorSanitizer|runtime error:")
ENV = {"ASAN_OPTIONS": "halt_on_error=1:detect_leaks=1", "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}


def _p(*b) -> bytes:
    return bytes([len(b), *b])


def _addr(a):
    return list(struct.pack("<I", a))


def seed_corpus() -> dict:
    connect = _p(0xFF, 0)
    epk = connect + _p(0xFA, 5) + _p(0xF5, 39)
    calib = (connect + _p(0xF6, 0, 0, 0, *_addr(0x2000 + 4)) + _p(0xF0, 4, 1, 2, 3, 4)
             + _p(0xED, 2, 0, 0, *_addr(0x2000 + 298), 9, 9) + _p(0xEB, 0x03, 0, 1) + _p(0xEA, 0x01, 0)
             + _p(0xF4, 8, 0, 0, *_addr(0x3000)) + _p(0xEB, 0x83, 0, 0) + _p(0xFD) + _p(0xFC) + _p(0xFB))
    daq = (connect + _p(0xDA) + _p(0xD9) + _p(0xD6) + _p(0xD5, 0, 2, 0) + _p(0xD4, 0, 0, 0, 2) + _p(0xD4, 0, 1, 0, 1)
           + _p(0xD3, 0, 0, 0, 0, 2) + _p(0xD3, 0, 0, 0, 1, 1) + _p(0xD3, 0, 1, 0, 0, 3)
           + _p(0xE2, 0, 0, 0, 0, 0) + _p(0xE1, 0xFF, 4, 0, *_addr(0x2000)) + _p(0xE1, 0xFF, 200, 0, *_addr(0x2000))
           + _p(0xE2, 0, 1, 0, 0, 0) + _p(0xE1, 0xFF, 4, 0, *_addr(0xFFFFFF00 + 252))
           + _p(0xE0, 0x10, 0, 0, 0, 0, 1, 0) + _p(0xE0, 0, 1, 0, 0, 0, 2, 0) + _p(0xDE, 2, 0, 0) + _p(0xDE, 2, 1, 0)
           + _p(0xDD, 1) + _p(0xFD) + _p(0xDD, 0) + _p(0xFE))
    truncated = connect + bytes([9, 0xED, 4, 0, 0])
    return {"connect": connect, "epk": epk, "calib": calib, "daq": daq, "truncated": truncated}


@pytest.fixture(scope="module")
def fuzzer(tmp_path_factory):
    require_tool("clang", "the XCP libFuzzer harness (clang -fsanitize=fuzzer, libclang-rt-14-dev)")
    out = tmp_path_factory.mktemp("xcp_fuzz") / "aj_xcp_fuzz"
    # The library build's required and warning flags (as tests/test_c_sanitizers.py compiles the loop).
    cmd = ["clang", *REQUIRED_CFLAGS, *WARNING_CFLAGS, "-O1", "-g", "-fno-omit-frame-pointer",
           f"-fsanitize={SANITIZERS}", "-fno-sanitize-recover=all", f"-I{XCP}", str(HARNESS), str(XCP / "aj_xcp.c"),
           "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    return out


def _fuzz(exe, tmp_path, seconds, env=None, runs=None):
    corpus, artifacts = tmp_path / "corpus", tmp_path / "artifacts"
    corpus.mkdir()
    artifacts.mkdir()
    for name, data in seed_corpus().items():
        (corpus / name).write_bytes(data)
    cmd = [str(exe), f"-max_total_time={seconds}", "-seed=1", "-print_final_stats=1", "-timeout=20",
           f"-artifact_prefix={artifacts}/", str(corpus)]
    if runs is not None:
        cmd.insert(1, f"-runs={runs}")
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **ENV, **(env or {})},
                          timeout=seconds + 120)
    return proc, artifacts


def test_the_xcp_fuzzer_finds_nothing(fuzzer, tmp_path):
    proc, artifacts = _fuzz(fuzzer, tmp_path, SECONDS)
    log = proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert not SANITIZER_REPORT.search(log) and "invariant violated" not in log, log[-4000:]
    assert list(artifacts.iterdir()) == []
    runs = int(re.search(r"stat::number_of_executed_units:\s*(\d+)", log).group(1))
    done = re.search(r"DONE\s+cov: (\d+) ft: (\d+) corp: (\d+)", log)
    assert runs > 1000 and done, log[-2000:]
    record_figure(f"XCP libFuzzer ({SECONDS} s, -seed=1): executions, cov, ft, corpus, crashes",
                  f"{runs}, {done.group(1)}, {done.group(2)}, {done.group(3)}, 0")


def test_the_xcp_fuzzer_reports_a_sabotaged_guard(fuzzer, tmp_path):
    proc, artifacts = _fuzz(fuzzer, tmp_path, 60, env={"AJ_XCP_FUZZ_SABOTAGE": "1"}, runs=100_000)
    assert proc.returncode != 0 and "invariant violated" in proc.stderr, proc.stderr[-2000:]
    assert any(p.name.startswith("crash-") for p in artifacts.iterdir())
