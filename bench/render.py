"""Render the docs' benchmark tables and figure sentences from the committed results files.

    python -m bench.render [--check]

Every figure a page quotes from a benchmark sits between two markers::

    <!-- bench:NAME:begin -->
    ...
    <!-- bench:NAME:end -->

and the text between them is what block ``NAME`` of
:mod:`bench.render_blocks` makes of ``bench/results/*.json``. The pages are
README.md and docs/*.md. Rendering reads nothing but those files, so the
same results give the same bytes on any machine. ``--check`` writes
nothing and exits 1 naming every stale block (a page that differs from its
results file); a marker without a renderer, a renderer placed on no page or
a missing results file is an error (exit 2). ``tests/test_bench_tables.py``
runs the check.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
#: A rendered block: its name and body (the body ends with a newline, or is empty).
BLOCK = re.compile(r"<!-- bench:([a-z0-9-]+):begin -->\n(.*?)<!-- bench:([a-z0-9-]+):end -->", re.S)
#: Any marker, to catch one whose partner is missing or misspelt.
MARKER = re.compile(r"<!-- bench:([^ ]*?):(begin|end) -->")


def _blocks_module():
    """bench/render_blocks.py, loaded from its file (bench/ is not an installed package)."""
    key = "bench_render_blocks"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, HERE / "render_blocks.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[key] = mod
        spec.loader.exec_module(mod)
    return sys.modules[key]


#: A page or a results file the renderer cannot use (the message names it).
RenderError = _blocks_module().RenderError


def pages(root: Path = REPO) -> list[Path]:
    """The pages that may hold rendered blocks: README.md and docs/*.md under ``root``."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def render_page(text: str, blocks: dict, where: str) -> tuple[str, list[str]]:
    """``text`` with every block re-rendered, and the names of the blocks it holds.

    Parameters
    ----------
    text : str
        The page.
    blocks : dict
        Block name -> rendered body (a str ending with a newline).
    where : str
        The page's name for messages.
    """
    found = []
    for m in MARKER.finditer(text):
        if not re.fullmatch(r"[a-z0-9-]+", m.group(1)):
            raise RenderError(f"{where}: marker {m.group(0)!r}: a block name is lower-case letters, digits and -")

    def body(m):
        name, end = m.group(1), m.group(3)
        if end != name:
            raise RenderError(f"{where}: block bench:{name} ends with bench:{end}")
        if name not in blocks:
            raise RenderError(f"{where}: block bench:{name} has no renderer in bench/render_blocks.py")
        found.append(name)
        return f"<!-- bench:{name}:begin -->\n{blocks[name]}<!-- bench:{name}:end -->"

    out = BLOCK.sub(body, text)
    begins = len(re.findall(r"<!-- bench:[a-z0-9-]+:begin -->", text))
    if begins != len(found) or len(re.findall(r"<!-- bench:[a-z0-9-]+:end -->", text)) != len(found):
        raise RenderError(f"{where}: a bench:...:begin marker without its end (or the reverse)")
    return out, found


def render_all(root: Path = REPO, results: Path | None = None) -> dict[Path, tuple[str, str, list[str]]]:
    """Every page under ``root``: ``{path: (current text, rendered text, block names)}``.

    Raises
    ------
    RenderError
        A marker without a renderer, a block placed twice or on no page, or
        a results file missing or unreadable.
    """
    mod = _blocks_module()
    blocks = mod.render_blocks(mod.Results(results or root / "bench" / "results"))
    out, placed = {}, {}
    for page in pages(root):
        if not page.exists():
            continue
        text = page.read_text(encoding="utf-8")
        new, names = render_page(text, blocks, str(page.relative_to(root)))
        for name in names:
            if name in placed:
                raise RenderError(f"block bench:{name} is on {placed[name]} and on {page.relative_to(root)}")
            placed[name] = page.relative_to(root)
        out[page] = (text, new, names)
    unplaced = sorted(set(blocks) - set(placed))
    if unplaced:
        raise RenderError(f"rendered but on no page: {', '.join('bench:' + n for n in unplaced)}")
    return out


def stale_blocks(root: Path = REPO, results: Path | None = None) -> list[str]:
    """``"PAGE: bench:NAME"`` for every block whose committed text differs from its rendering."""
    stale = []
    for page, (text, new, names) in render_all(root, results).items():
        if text == new:
            continue
        old = {m.group(1): m.group(2) for m in BLOCK.finditer(text)}
        fresh = {m.group(1): m.group(2) for m in BLOCK.finditer(new)}
        stale += [f"{page.relative_to(root)}: bench:{n}" for n in names if old[n] != fresh[n]]
    return stale


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.render", description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 naming every stale block")
    args = p.parse_args(argv)
    try:
        if args.check:
            stale = stale_blocks()
            for line in stale:
                print(f"stale: {line} (differs from bench/results; run python -m bench.render)", file=sys.stderr)
            return 1 if stale else 0
        for page, (text, new, names) in render_all().items():
            if new != text:
                page.write_text(new, encoding="utf-8")
                print(f"rendered {page.relative_to(REPO)} ({len(names)} blocks)")
    except RenderError as exc:
        print(f"python -m bench.render: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
