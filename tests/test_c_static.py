"""Static analysis of the ECU loop and the generated map: MISRA C:2012 (cppcheck) and clang -Weverything.

MISRA: cppcheck from PyPI (cppcheck-py, which ships the MISRA addon; the
addon prints only with ``--enable=style``) over every C source and header
of ``firmware_sim/ecu/c/`` and the generated default map (``maps/thesis_van.c``,
``thesis_van.h``, ``aj_record.h``), copied into one folder as the bundle
has them, once per precision. Every message must be a documented deviation
of ``firmware_sim/ecu/c/misra_deviations.yaml`` (rule, file, symbol), and every
deviation must still match exactly as many messages as it says.

clang: ``-Weverything -Werror`` on the same sources, both precisions,
minus two warnings: ``-Wpadded`` (it reports the padding the compiler puts
into the public structs, aj_map_t, aj_ctx_t, aj_outputs_t, whose layout is
pinned by the ABI version and checked by the bindings: padding there is
expected, not a defect) and ``-Wdeclaration-after-statement`` (a C89
portability warning; the loop is C99, which allows mixed declarations).
"""

import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from conftest import record_figure, require_tool
from firmware_sim.ecu.build import PRECISIONS, REQUIRED_CFLAGS

REPO = Path(__file__).resolve().parent.parent


def _analysed_files():
    """``{file name: repository path}`` of what is analysed, as one folder the
    way the firmware bundle has it: every C source and header of
    firmware_sim/ecu/c/ (the loop, its map type, and the simulation-only batch
    entry point of the ctypes binding), the XCP slave's protocol layer
    (firmware_sim/ecu/c/xcp/aj_xcp.c, .h) and the generated default map (its
    source, header and record layout) from maps/."""
    loop = sorted(p for p in (REPO / "firmware_sim" / "ecu" / "c").iterdir() if p.suffix in (".c", ".h"))
    # The XCP slave's protocol layer (reusable in an ECU); its POSIX UDP platform layer is host-only.
    xcp = [REPO / "firmware_sim" / "ecu" / "c" / "xcp" / name for name in ("aj_xcp.c", "aj_xcp.h")]
    generated = [REPO / "maps" / name for name in ("thesis_van.c", "thesis_van.h", "aj_record.h")]
    files = {p.name: p.relative_to(REPO).as_posix() for p in loop + xcp + generated}
    assert len(files) == len(loop) + len(xcp) + len(generated), "two analysed files of one name"
    return files


FILES = _analysed_files()
SOURCES = tuple(name for name in FILES if name.endswith(".c"))
DEVIATIONS = REPO / "firmware_sim" / "ecu" / "c" / "misra_deviations.yaml"
#: clang -Weverything minus these (module docstring says why).
CLANG_EXCLUDED = ("-Wno-padded", "-Wno-declaration-after-statement")


@dataclass(frozen=True)
class Message:
    rule: str    # MISRA C:2012 rule ("8.7"), or a cppcheck check id
    file: str    # repository path
    line: int
    column: int
    symbol: str  # function the line is in, else the macro or object declared on it
    text: str


def _function_spans(lines):
    """``(first, last, name)`` line numbers of every function definition, in
    the loop's style: the header from column 0, the body up to a ``}`` at
    column 0 (a header that reaches ``;`` before ``{`` is a declaration)."""
    spans = []
    k = 0
    while k < len(lines):
        m = re.match(r"[A-Za-z_][\w\s\*]*?\b([A-Za-z_]\w*)\s*\(", lines[k])
        if m and not lines[k].startswith(("typedef", "#")):
            j = k
            while j < len(lines) and not lines[j].rstrip().endswith((";", "{")):
                j += 1
            if j < len(lines) and lines[j].rstrip().endswith("{"):
                end = j
                while end < len(lines) and lines[end].rstrip() != "}":
                    end += 1
                spans.append((k + 1, end + 1, m.group(1)))
                k = end
        k += 1
    return spans


def symbol_at(lines, lineno):
    """The function line ``lineno`` (1-based) is in, else what is declared on it."""
    for first, last, name in _function_spans(lines):
        if first <= lineno <= last:
            return name
    text = lines[lineno - 1]
    for pattern in (r"#\s*define\s+([A-Za-z_]\w*)", r"([A-Za-z_]\w*)\s*(?:\[|=|;|\()", r"([A-Za-z_]\w*)\s*\{"):
        m = re.search(pattern, text)
        if m:
            return m.group(1)
    return text.strip()


@pytest.fixture(scope="module")
def staged(tmp_path_factory):
    """The analysed files copied into one folder (names as in :data:`FILES`)."""
    folder = tmp_path_factory.mktemp("c_static")
    for name, path in FILES.items():
        shutil.copyfile(REPO / path, folder / name)
    return folder


def cppcheck_messages(precision, folder, build_dir, law=False, sources=SOURCES):
    """Messages of cppcheck with the MISRA addon for one precision over the
    staged ``folder`` (its dump files go to ``build_dir``), with repository paths
    (the symbol read from the staged file). ``law``: the folder holds an
    optimal map (its aj_record.h defines AJ_FF_LAW); else the configuration
    without it is the one analysed (the law's build is analysed on its own)."""
    from cppcheck import get_executable  # cppcheck-py

    define = "-DAJ_REAL_IS_DOUBLE" if precision == "double" else "-UAJ_REAL_IS_DOUBLE"
    law_define = [] if law else ["-UAJ_FF_LAW"]
    run = subprocess.run([str(get_executable("cppcheck")), "--addon=misra", f"--addon-python={sys.executable}",
                          "--enable=style", "--std=c99", "--language=c", "-q", f"--cppcheck-build-dir={build_dir}",
                          define, *law_define, "--template={file}\t{line}\t{column}\t{id}\t{message}", *sources],
                         cwd=folder, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    out, cache = [], {}
    for row in run.stderr.splitlines():
        parts = row.split("\t")
        if len(parts) != 5:
            continue  # a code excerpt or caret line
        name, line, column, check, text = parts
        file = FILES[name]
        if file not in cache:
            cache[file] = (Path(folder) / name).read_text().splitlines()
        out.append(Message(check.removeprefix("misra-c2012-"), file, int(line), int(column),
                           symbol_at(cache[file], int(line)), text))
    return out


@pytest.fixture(scope="module")
def staged_law(tmp_path_factory):
    """The analysed files with the default map's C files rendered with an optimal feedforward law
    (``AJ_FF_LAW``; a synthetic law at every point and class: the code is analysed, not the values),
    as one folder."""
    from codegen.render import render_map
    from codegen.sidecar import load_sidecar
    from law_maps import with_synthetic_law

    files = render_map(with_synthetic_law(load_sidecar(REPO / "maps" / "thesis_van.json")))
    assert b"#define AJ_FF_LAW 1" in files["aj_record.h"]
    folder = tmp_path_factory.mktemp("c_static_law")
    for name, path in FILES.items():
        if name in files:
            (folder / name).write_bytes(files[name])
        else:
            shutil.copyfile(REPO / path, folder / name)
    return folder


@pytest.fixture(scope="module")
def misra(staged, tmp_path_factory):
    """Every message of both precisions (one per place), and the deviations table."""
    found = {m for p in PRECISIONS for m in cppcheck_messages(p, staged, tmp_path_factory.mktemp(f"cppcheck_{p}"))}
    messages = sorted(found, key=lambda m: (m.file, m.line, m.rule))
    table = yaml.safe_load(DEVIATIONS.read_text())["deviations"]
    return messages, table


def _covers(entry, m):
    return entry["rule"] == m.rule and entry["file"] == m.file and re.fullmatch(entry["symbol"], m.symbol)


def test_every_misra_message_is_a_documented_deviation(misra):
    messages, table = misra
    record_figure("MISRA C:2012 messages (cppcheck misra addon, firmware_sim/ecu/c/ + thesis_van map, float + double)",
                  f"{len(messages)}, all in {len(table)} documented deviations")
    undocumented = [m for m in messages if not any(_covers(e, m) for e in table)]
    assert not undocumented, "MISRA messages without a deviation (fix the code or document it in " \
        f"{DEVIATIONS.relative_to(REPO)}):\n" + "\n".join(
            f"  rule {m.rule} {m.file}:{m.line}:{m.column} in {m.symbol}: {m.text}" for m in undocumented)
    for e in table:
        if e.get("build") == "optimal":
            continue  # counted in the AJ_FF_LAW build (test_the_optimal_feedforwards_build_adds_no_misra_message)
        n = sum(1 for m in messages if _covers(e, m))
        assert n == e["count"], (f"stale deviation (rule {e['rule']}, {e['file']}, {e['symbol']}): "
                                 f"it says {e['count']} messages, cppcheck gives {n}")


#: The sources AJ_FF_LAW changes: the loop and the map (the XCP slave and the batch entry point do not
#: read it).
LAW_SOURCES = ("aj_loop.c", "thesis_van.c")


@pytest.mark.parametrize("precision", PRECISIONS)
def test_the_optimal_feedforwards_build_adds_no_misra_message(misra, staged_law, tmp_path_factory, precision):
    """The AJ_FF_LAW build (aj_ff_law and its tables; the loop and the map, each precision): every
    message a documented deviation, and the loop's sources give no message the rate limiter's build
    does not give (rule, file, symbol): the law's code adds none."""
    messages, table = misra
    law = set(cppcheck_messages(precision, staged_law, tmp_path_factory.mktemp(f"cppcheck_law_{precision}"),
                                law=True, sources=LAW_SOURCES))
    undocumented = [m for m in law if not any(_covers(e, m) for e in table)]
    assert not undocumented, "\n".join(f"  rule {m.rule} {m.file}:{m.line} in {m.symbol}" for m in undocumented)
    for e in table:
        if e.get("build") == "optimal":
            n = sum(1 for m in law if _covers(e, m))
            assert n == e["count"], f"stale deviation ({e['rule']}, {e['symbol']}): says {e['count']}, gives {n}"

    def loop_keys(found):
        return {(m.rule, m.file, m.symbol) for m in found if not m.file.startswith("maps/")}

    assert loop_keys(law) <= loop_keys(messages), loop_keys(law) - loop_keys(messages)


def test_deviations_table_is_complete():
    """Each entry names an existing file, a rule, a symbol and a reason."""
    for e in yaml.safe_load(DEVIATIONS.read_text())["deviations"]:
        assert set(e) - {"build"} == {"rule", "file", "symbol", "count", "reason"} and e.get("build", "optimal") == \
            "optimal", e
        assert (REPO / e["file"]).is_file() and re.fullmatch(r"\d+\.\d+|[A-Za-z]\w*", e["rule"]), e
        assert e["count"] >= 1 and len(e["reason"].split()) >= 8, e


def test_symbol_of_a_message_is_stable_against_line_shifts():
    lines = ["/* x */", "#define AJ_X 1u", "static int f(int a,", "             int b)", "{",
             "    return a + b;", "}", "const int t[2] = { 1, 2 };"]
    assert [symbol_at(lines, k) for k in (2, 3, 4, 6, 7, 8)] == ["AJ_X", "f", "f", "f", "f", "t"]
    shifted = ["", ""] + lines
    assert symbol_at(shifted, 8) == "f" and symbol_at(shifted, 10) == "t"


@pytest.mark.parametrize("build", ["rate_limiter", "optimal"])
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("source", SOURCES)
def test_clang_weverything_is_clean(request, precision, source, build):
    """Both builds: the rate limiter's (the default map) and the optimal feedforward's (AJ_FF_LAW)."""
    clang = require_tool("clang", "clang -Weverything over the loop and the map")
    staged = request.getfixturevalue("staged" if build == "rate_limiter" else "staged_law")
    define = ["-DAJ_REAL_IS_DOUBLE"] if precision == "double" else []
    cmd = [clang, *REQUIRED_CFLAGS, "-Weverything", "-Werror", *CLANG_EXCLUDED, *define, "-fsyntax-only", source]
    run = subprocess.run(cmd, cwd=staged, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    if precision == PRECISIONS[-1] and source == SOURCES[-1]:
        record_figure("clang -Weverything -Werror (minus -Wpadded, -Wdeclaration-after-statement)",
                      f"0 warnings, {', '.join(SOURCES)}, float and double")
