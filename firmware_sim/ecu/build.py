"""Build the C ECU loop plus a generated map with gcc.

Every build goes to a fresh directory with a unique library file name, so a
process never asks ``dlopen`` for a path it has loaded before (a rebuilt
library at the same path would silently not be reloaded).
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

from calib.errors import ToolError

__all__ = ["CFLAGS", "COVERAGE_CFLAGS", "COVERAGE_ENV", "REQUIRED_CFLAGS", "WARNING_CFLAGS", "PRECISIONS",
           "SIM_SOURCES", "XCP_SOURCES", "c_source_path", "c_sources", "build_shared", "compile_object", "coverage_dir",
           "law_taps", "stage_sources"]

#: Flags every build of the loop needs, also in the firmware (the bundle's
#: build files list them): C99, and no contraction of a * b + c into a fused
#: multiply-add, which rounds once instead of twice, so a compiler that fuses
#: (GCC does by default outside ISO mode, on any FPU with FMA such as the
#: Cortex-M4F's) computes different bits than the verified host build.
REQUIRED_CFLAGS = ("-std=c99", "-ffp-contract=off")
#: Warnings are errors: the loop must stay clean under all of them (-Wvla
#: enforces the no-VLA rule on top of the issue's list).
WARNING_CFLAGS = (
    "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wdouble-promotion", "-Wshadow",
    "-Wfloat-equal", "-Wstrict-prototypes", "-Wmissing-prototypes", "-Wvla", "-Werror",
)
#: The host build of the tests and the ctypes binding.
CFLAGS = (*REQUIRED_CFLAGS, "-O2", "-fPIC", *WARNING_CFLAGS)
PRECISIONS = ("float", "double")
#: Simulation-only C sources built into the ctypes library beside the loop
#: (``aj_sim_step_batch``: one call steps a batch of vehicles). Not firmware:
#: not in :func:`c_sources`, so never in the bundle or the target build.
SIM_SOURCES = ("aj_sim_batch.c",)
#: The XCP slave of the SIL build (``firmware_sim/ecu/c/xcp/``): protocol layer, UDP platform layer.
XCP_SOURCES = ("aj_xcp.c", "aj_xcp_udp.c")
#: Environment variable naming a directory: when set, :func:`build_shared`
#: builds for gcov coverage there (tests/test_c_coverage.py sets it for a
#: pytest subprocess). Unset, builds are the plain host build above.
COVERAGE_ENV = "AJ_C_COVERAGE"
#: The coverage build: -O0, so that gcov's lines and branches are the
#: source's (at -O2 the optimiser merges, duplicates and drops branches), and
#: the same strict warnings. On x86-64 (SSE, no contraction) -O0 computes the
#: same bits as -O2, so the tests run in it pass as in the plain build.
#: -fprofile-update=single: the counters are plain increments (the tests call
#: the loop from one thread). AJ_NO_FORCE_INLINE: the blocks of aj_step out of
#: line (forced inlining at -O0 adds branches that are in no source decision).
COVERAGE_CFLAGS = (*REQUIRED_CFLAGS, "-O0", "-fPIC", *WARNING_CFLAGS, "--coverage", "-fprofile-update=single",
                   "-DAJ_NO_FORCE_INLINE")
_counter = itertools.count()


def c_sources() -> dict[str, bytes]:
    """The loop's C sources shipped in the package: ``aj_loop.h``, ``aj_loop.c``, ``aj_map.h``.

    They build with the files of a generated map (``aj_record.h``, the
    record layout, is one of them).
    """
    pkg = resources.files("firmware_sim.ecu.c")
    return {name: pkg.joinpath(name).read_bytes() for name in ("aj_loop.h", "aj_loop.c", "aj_map.h")}


def c_source_path(name: str) -> Path:
    """Path of one of the loop's shipped C sources (``aj_loop.c``, ``aj_loop.h``)."""
    return Path(str(resources.files("firmware_sim.ecu.c").joinpath(name)))


def coverage_dir() -> Path | None:
    """The directory of the coverage build (:data:`COVERAGE_ENV`), or None."""
    value = os.environ.get(COVERAGE_ENV, "")
    return Path(value).resolve() if value else None


def _gcc() -> str:
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise ToolError(f"C compiler {cc!r} not found (install gcc or set CC)")
    return cc


def stage_sources(map_files: dict[str, bytes], workdir=None) -> Path:
    """Write the loop sources and the map files into a fresh directory."""
    folder = Path(tempfile.mkdtemp(prefix="aj_build_", dir=workdir))
    for name, data in {**c_sources(), **map_files}.items():
        (folder / name).write_bytes(data)
    return folder


def _run(cmd, folder):
    try:
        proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    except OSError as exc:
        raise ToolError(f"{cmd[0]}: cannot run: {exc.strerror or exc}") from None
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["no message"])[0]
        raise ToolError(f"{cmd[0]} failed ({' '.join(cmd[:3])} ...): {first}")


def _defines(precision):
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS} (got {precision!r})")
    return ["-DAJ_REAL_IS_DOUBLE"] if precision == "double" else []


def build_shared(map_files: dict[str, bytes], map_name: str, precision: str = "float", workdir=None,
                 xcp: bool = False) -> Path:
    """Compile ``aj_loop.c`` and ``<map_name>.c`` into a uniquely named shared library.

    Parameters
    ----------
    map_files : dict
        Output of :func:`codegen.render.render_map` (``aj_record.h``, ``<name>.h``, ``<name>.c``).
    map_name : str
    precision : {"float", "double"}
    workdir : path, optional
        Parent of the build directory (default: the system temp directory;
        in a coverage build, see :data:`COVERAGE_ENV`, always that directory).
    xcp : bool
        Also the XCP slave (:data:`XCP_SOURCES`: the protocol layer and its
        UDP platform layer), for ``calib sil``.

    Returns
    -------
    Path of the ``.so``.
    """
    cov = coverage_dir()
    folder = stage_sources(map_files, cov if cov is not None else workdir)
    pkg = resources.files("firmware_sim.ecu.c")
    for name in SIM_SOURCES:
        (folder / name).write_bytes(pkg.joinpath(name).read_bytes())
    extra = []
    if xcp:
        for name in XCP_SOURCES + ("aj_xcp.h",):
            (folder / name).write_bytes(pkg.joinpath("xcp", name).read_bytes())
        extra = list(XCP_SOURCES)
    lib = folder / f"libaj_{map_name}_{precision}_{os.getpid()}_{next(_counter)}.so"
    if cov is None:
        flags, loop_c = CFLAGS, "aj_loop.c"
    else:
        # The shipped aj_loop.c itself (not the staged copy, whose path is new
        # in every build), so that the counters of every build in the run are
        # counts of one file and gcovr adds them up; its includes resolve to
        # the same loop header and, through -I, the staged map header.
        flags, loop_c = (*COVERAGE_CFLAGS, "-I", "."), str(c_source_path("aj_loop.c"))
    _run([_gcc(), *flags, *_defines(precision), "-shared", "-o", lib.name, loop_c, f"{map_name}.c", *SIM_SOURCES,
          *extra, "-lm"], folder)
    return lib


def compile_object(source: str, folder: Path, precision: str = "float") -> Path:
    """Compile one staged source to a plain object file (no -shared)."""
    obj = folder / (Path(source).stem + f"_{precision}.o")
    _run([_gcc(), *CFLAGS, *_defines(precision), "-c", source, "-o", obj.name], folder)
    return obj


def law_taps(map_files: dict) -> int:
    """``AJ_FF_TAPS`` of a map's ``aj_record.h`` (0 without ``AJ_FF_LAW``: the rate limiter's build).

    Parameters
    ----------
    map_files : dict
        File name -> bytes, as :func:`codegen.render.render_map` returns.
    """
    import re

    text = map_files.get("aj_record.h", b"").decode("utf-8")
    if not re.search(r"^#define AJ_FF_LAW\b", text, re.MULTILINE):
        return 0
    return int(re.search(r"^#define AJ_FF_TAPS (\d+)u", text, re.MULTILINE).group(1))
