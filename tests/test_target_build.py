"""The firmware bundle cross-compiled for a Cortex-M4F: clean, small, single precision.

arm-none-eabi-gcc, ``-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16
-mfloat-abi=hard -Os`` plus the required flags and the strict warnings as
errors (a warning fails the build). Budgets of the float build: no
double-precision soft-float helper (``__aeabi_d*``: a double operation that
slipped in would run in software, about 10x slower), loop ``.text`` at most
6144 B, ``aj_step`` stack at most 256 B (``-fstack-usage``, static).
"""

import pytest

from calib_cli.main import main
from conftest import record_figure, require_tool
from firmware_sim.ecu.cross_build import cross_build

# Until empc_lash the budgets were 2048 B and 160 B (measured 2020 B, 160 B);
# its first mode estimator and traversal law added 880 B of code and 16 B of
# aj_step frame (2900 B, 176 B, budgets 3072 B / 192 B); the contact test,
# time bound, learnt gap, hand-over and the plausible bands of every map
# value in aj_init (issue 22) bring it to 5048 B and 208 B: a few kB of the
# 256 kB-1 MB of flash of a Cortex-M4F ECU (docs/safety.md).
TEXT_BUDGET = 6144  # B, .text of aj_loop.o
STACK_BUDGET = 256  # B, aj_step


@pytest.fixture(scope="module")
def bundle_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    assert main(["sweep", "-o", str(out)]) == 0
    return {p.name: p.read_bytes() for p in out.iterdir()}


@pytest.fixture(scope="module")
def builds(bundle_files, tmp_path_factory):
    require_tool("arm-none-eabi-gcc", "the Cortex-M4F cross build (gcc-arm-none-eabi, libnewlib-arm-none-eabi)")
    work = tmp_path_factory.mktemp("arm")
    return {p: cross_build(bundle_files, "thesis_van", p, workdir=work) for p in ("float", "double")}


def test_every_bundle_source_cross_compiles_under_strict_warnings(builds):
    """aj_loop.c, the map and the example, float and double, -Werror."""
    for build in builds.values():
        assert set(build.objects) == {"aj_loop.c", "thesis_van.c", "aj_example.c"}
        assert "-Werror" in build.flags and "-ffp-contract=off" in build.flags
        syms = build.symbols()
        for name in ("aj_init", "aj_step", "thesis_van_empc_map", "thesis_van_lqr_map", "thesis_van_epk"):
            assert syms.get(name) == "defined", name


def test_float_build_has_no_double_precision_soft_float(builds):
    assert builds["float"].double_helpers() == []
    # The check sees them where they are: the double build runs in software.
    assert {"__aeabi_dadd", "__aeabi_dmul", "__aeabi_ddiv"} <= set(builds["double"].double_helpers())


def test_loop_text_and_step_stack_within_budget(builds):
    b = builds["float"]
    loop, data = b.section_sizes("aj_loop.c"), b.section_sizes("thesis_van.c")
    stack, qualifier = b.stack["aj_step"]
    record_figure("Cortex-M4F -Os aj_loop.o .text [B]", loop[".text"])
    record_figure("Cortex-M4F -Os aj_loop.o .rodata [B]", loop[".rodata"])
    record_figure("Cortex-M4F -Os thesis_van.o .rodata [B]", data[".rodata"])
    record_figure("Cortex-M4F -Os aj_step stack [B]", f"{stack} ({qualifier})")
    assert loop[".text"] <= TEXT_BUDGET
    assert loop[".data"] == 0 and loop[".bss"] == 0  # all state is in the caller's aj_ctx_t
    assert data[".text"] == 0 and data[".data"] == 0 and data[".rodata"] > 0  # the map is const data only
    assert qualifier == "static" and stack <= STACK_BUDGET


#: The optimal feedforward's build (AJ_FF_LAW, issue 27) adds the law (grid point and class choice,
#: the class's slope, the FIR of AJ_FF_TAPS taps, its restarts and aj_init's bands of its tables):
#: measured 6832 B of .text and the same 224 B aj_step frame.
LAW_TEXT_BUDGET = 7168  # B, .text of aj_loop.o with AJ_FF_LAW


def test_the_optimal_feedforwards_build_within_budget(bundle_files, tmp_path):
    """The bundle's loop with a map that holds a law (tests/law_maps.py): clean under -Werror, no double
    soft-float, its .text within LAW_TEXT_BUDGET and the aj_step stack within STACK_BUDGET."""
    require_tool("arm-none-eabi-gcc", "the Cortex-M4F cross build (gcc-arm-none-eabi, libnewlib-arm-none-eabi)")
    from codegen.render import render_map
    from codegen.sidecar import load_sidecar
    from law_maps import with_synthetic_law

    (tmp_path / "thesis_van.json").write_bytes(bundle_files["thesis_van.json"])
    law = render_map(with_synthetic_law(load_sidecar(tmp_path / "thesis_van.json")))
    assert b"#define AJ_FF_LAW 1" in law["aj_record.h"]
    b = cross_build({**bundle_files, **law}, "thesis_van", "float", workdir=tmp_path)
    assert b.law_taps > 0 and b.double_helpers() == []
    loop = b.section_sizes("aj_loop.c")
    stack, qualifier = b.stack["aj_step"]
    record_figure("Cortex-M4F -Os aj_loop.o .text with AJ_FF_LAW [B]", loop[".text"])
    record_figure("Cortex-M4F -Os aj_step stack with AJ_FF_LAW [B]", f"{stack} ({qualifier})")
    assert loop[".text"] <= LAW_TEXT_BUDGET and loop[".data"] == 0 and loop[".bss"] == 0
    assert qualifier == "static" and stack <= STACK_BUDGET
