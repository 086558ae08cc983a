"""Cross-build of the firmware bundle for a Cortex-M4F with arm-none-eabi-gcc.

The same sources and required flags as the host build, for the target the
users flash (hard-float, single-precision FPU, ``-Os``), with the strict
warnings as errors. The result gives what the firmware budget is checked
against: section sizes, the stack of every function (``-fstack-usage``),
the double-precision soft-float helpers referenced, and an ELF of the loop
and the map that the emulator (:mod:`firmware_sim.ecu.arm_emulator`) runs.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from calib.errors import ToolError
from firmware_sim.ecu.build import REQUIRED_CFLAGS, WARNING_CFLAGS, law_taps

__all__ = ["CORTEX_M4F", "TARGET_CFLAGS", "TargetBuild", "arm_gcc", "cross_build", "section_sizes"]

#: Cortex-M4 with the FPv4-SP FPU, floats passed in FPU registers.
CORTEX_M4F = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
#: The firmware build: target, size optimisation, required flags, warnings as errors.
TARGET_CFLAGS = (*CORTEX_M4F, "-Os", *REQUIRED_CFLAGS, *WARNING_CFLAGS)


def section_sizes(path) -> dict[str, int]:
    """Bytes per allocated section kind of an object file: ``.text``, ``.rodata``, ``.data``, ``.bss``
    (``-ffunction-sections`` parts such as ``.text.aj_step`` counted with their kind)."""
    from elftools.elf.elffile import ELFFile

    sizes = {".text": 0, ".rodata": 0, ".data": 0, ".bss": 0}
    with open(path, "rb") as fh:
        for sec in ELFFile(fh).iter_sections():
            for kind in sizes:
                if sec.name == kind or sec.name.startswith(kind + "."):
                    sizes[kind] += sec["sh_size"]
    return sizes


def arm_gcc() -> str:
    """The cross compiler (``$ARM_CC`` or ``arm-none-eabi-gcc``)."""
    cc = os.environ.get("ARM_CC", "arm-none-eabi-gcc")
    if shutil.which(cc) is None:
        raise ToolError(f"cross compiler {cc!r} not found (install gcc-arm-none-eabi and "
                         "libnewlib-arm-none-eabi, or set ARM_CC)")
    return cc


@dataclass
class TargetBuild:
    """A cross-build of the loop and one map.

    Attributes
    ----------
    folder : Path
        Sources, objects, ``.su`` stack files and the ELF.
    map_name : str
    objects : dict
        Source file name -> object path (``aj_loop.c``, ``<name>.c``, ``aj_example.c``).
    elf : Path
        Loop + map + newlib's libm, linked without start-up code; entry
        points ``aj_init``, ``aj_reset``, ``aj_step``, ``aj_abi_count``,
        ``aj_abi_info``, data ``<name>_empc_map``, ``<name>_lqr_map``,
        ``<name>_epk``.
    stack : dict
        Function -> (bytes, qualifier) from ``-fstack-usage`` over every
        object; qualifier ``static`` means the figure is exact.
    flags : tuple of str
        The compiler flags used.
    law_taps : int
        ``AJ_FF_TAPS`` of a map built with ``AJ_FF_LAW`` (the optimal
        feedforward's law), 0 for the rate limiter's build.
    """

    folder: Path
    map_name: str
    objects: dict
    elf: Path
    stack: dict = field(default_factory=dict)
    flags: tuple = ()
    law_taps: int = 0

    def section_sizes(self, source: str) -> dict[str, int]:
        """Bytes per allocated section kind of one object: ``.text``, ``.rodata``, ``.data``, ``.bss``."""
        return section_sizes(self.objects[source])

    def symbols(self, path=None) -> dict[str, str]:
        """Symbol name -> ``"defined"`` or ``"undefined"`` of an object or (default) the ELF."""
        from elftools.elf.elffile import ELFFile

        out = {}
        with open(path or self.elf, "rb") as fh:
            for sym in ELFFile(fh).get_section_by_name(".symtab").iter_symbols():
                if sym.name:
                    out[sym.name] = "undefined" if sym["st_shndx"] == "SHN_UNDEF" else "defined"
        return out

    def double_helpers(self) -> list[str]:
        """Double-precision soft-float helpers (``__aeabi_d*``) referenced by any object or the ELF."""
        found = set()
        for path in [*self.objects.values(), self.elf]:
            found.update(s for s in self.symbols(path) if s.startswith("__aeabi_d"))
        return sorted(found)


def _run(cmd, folder):
    proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["no message"])[0]
        raise ToolError(f"{Path(cmd[0]).name} failed ({' '.join(cmd[1:4])} ...): {first}")


def _stack_usage(folder: Path) -> dict:
    out = {}
    for su in sorted(folder.glob("*.su")):
        for line in su.read_text().splitlines():
            where, size, qualifier = line.split("\t")
            out[where.rsplit(":", 1)[-1]] = (int(size), qualifier)
    return out


def cross_build(files: dict[str, bytes], map_name: str, precision: str = "float", workdir=None,
                extra_flags=()) -> TargetBuild:
    """Compile the bundle's C files for the Cortex-M4F and link the loop ELF.

    Parameters
    ----------
    files : dict
        File name -> bytes: at least ``aj_loop.c``, ``aj_loop.h``,
        ``aj_map.h``, ``aj_record.h``, ``<map_name>.h``, ``<map_name>.c`` (the output of
        ``calib sweep``; ``aj_example.c`` is compiled too when present, with
        ``-DAJ_EXAMPLE_NO_MAIN``).
    map_name : str
    precision : {"float", "double"}
    workdir : path, optional
        Parent of the build folder (default: the system temp directory).
    extra_flags : sequence of str
        Appended after :data:`TARGET_CFLAGS` (later flags win).

    Returns
    -------
    TargetBuild

    Raises
    ------
    CalibError
        No cross compiler, or a compile or link error (warnings are errors).
    """
    if precision not in ("float", "double"):
        raise ValueError(f"precision must be float or double (got {precision!r})")
    cc = arm_gcc()
    folder = Path(tempfile.mkdtemp(prefix="aj_arm_", dir=workdir))
    for name, data in files.items():
        if name.endswith((".c", ".h")):
            (folder / name).write_bytes(data)
    flags = (*TARGET_CFLAGS, *(("-DAJ_REAL_IS_DOUBLE",) if precision == "double" else ()), *extra_flags)
    sources = ["aj_loop.c", f"{map_name}.c"] + (["aj_example.c"] if "aj_example.c" in files else [])
    objects = {}
    for src in sources:
        obj = folder / (Path(src).stem + ".o")
        extra = ["-DAJ_EXAMPLE_NO_MAIN"] if src == "aj_example.c" else []
        _run([cc, *flags, *extra, "-fstack-usage", "-c", src, "-o", obj.name], folder)
        objects[src] = obj
    elf = folder / f"aj_{map_name}_{precision}.elf"
    keep = ["aj_init", "aj_reset", "aj_step", "aj_abi_count", "aj_abi_info",
            f"{map_name}_empc_map", f"{map_name}_lqr_map", f"{map_name}_epk"]
    # No start-up code: the emulator calls the functions directly. newlib's
    # libm gives sqrtf (its error path), as in a firmware image.
    _run([cc, *CORTEX_M4F, "-nostartfiles", "-Wl,--gc-sections", "-Wl,-e,aj_step",
          *(f"-Wl,--undefined={s}" for s in keep), objects["aj_loop.c"].name, objects[f"{map_name}.c"].name,
          "-lm", "-o", elf.name], folder)
    return TargetBuild(folder=folder, map_name=map_name, objects=objects, elf=elf, stack=_stack_usage(folder),
                       flags=tuple(flags), law_taps=law_taps(files))
