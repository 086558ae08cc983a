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

__all__ = ["CFLAGS", "REQUIRED_CFLAGS", "WARNING_CFLAGS", "PRECISIONS", "SIM_SOURCES", "c_sources",
           "build_shared", "compile_object", "stage_sources"]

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
_counter = itertools.count()


def c_sources() -> dict[str, bytes]:
    """The loop's C sources shipped in the package: ``aj_loop.h``, ``aj_loop.c``, ``aj_map.h``.

    They build with the files of a generated map (``aj_record.h``, the
    record layout, is one of them).
    """
    pkg = resources.files("firmware_sim.c")
    return {name: pkg.joinpath(name).read_bytes() for name in ("aj_loop.h", "aj_loop.c", "aj_map.h")}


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


def build_shared(map_files: dict[str, bytes], map_name: str, precision: str = "float", workdir=None) -> Path:
    """Compile ``aj_loop.c`` and ``<map_name>.c`` into a uniquely named shared library.

    Parameters
    ----------
    map_files : dict
        Output of :func:`codegen.render.render_map` (``aj_record.h``, ``<name>.h``, ``<name>.c``).
    map_name : str
    precision : {"float", "double"}
    workdir : path, optional
        Parent of the build directory (default: the system temp directory).

    Returns
    -------
    Path of the ``.so``.
    """
    folder = stage_sources(map_files, workdir)
    pkg = resources.files("firmware_sim.c")
    for name in SIM_SOURCES:
        (folder / name).write_bytes(pkg.joinpath(name).read_bytes())
    lib = folder / f"libaj_{map_name}_{precision}_{os.getpid()}_{next(_counter)}.so"
    _run([_gcc(), *CFLAGS, *_defines(precision), "-shared", "-o", lib.name, "aj_loop.c", f"{map_name}.c",
          *SIM_SOURCES, "-lm"], folder)
    return lib


def compile_object(source: str, folder: Path, precision: str = "float") -> Path:
    """Compile one staged source to a plain object file (no -shared)."""
    obj = folder / (Path(source).stem + f"_{precision}.o")
    _run([_gcc(), *CFLAGS, *_defines(precision), "-c", source, "-o", obj.name], folder)
    return obj
