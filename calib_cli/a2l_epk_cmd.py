"""``calib a2l-epk FW.a2l``: set ``ADDR_EPK`` after ``a2ltool --update`` filled the addresses.

a2ltool updates every object that has a ``SYMBOL_LINK`` but not ``MOD_PAR
ADDR_EPK``; the A2L describes the EPK string as the CHARACTERISTIC
``<name>_epk`` too, so its (updated) address is copied into ``ADDR_EPK``.

It writes exactly one file, ``FW.a2l`` in place or ``OUT.a2l``, through a
temporary file renamed over it in the same folder
(:func:`codegen.files.write_file_atomic`): no manifest, nothing else in
that folder (a firmware build, the user's other A2L files) is touched.
"""

from __future__ import annotations

import re
from pathlib import Path

from calib.errors import CalibError

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "a2l-epk",
        help="copy the address of <name>_epk into ADDR_EPK of an A2L updated from the ELF",
        description="After a2ltool --update ADDRESSES filled the addresses from the firmware ELF, set MOD_PAR "
        "ADDR_EPK to the address of the CHARACTERISTIC <name>_epk (a2ltool leaves ADDR_EPK alone).",
    )
    p.add_argument("a2l", metavar="FW.a2l", help="A2L written by calib sweep, addresses updated by a2ltool")
    p.add_argument("-o", "--output", metavar="OUT.a2l", help="write here instead of in place")
    p.set_defaults(run=run)


def run(args) -> int:
    from codegen.a2l import set_addr_epk
    from codegen.files import write_file_atomic

    src = Path(args.a2l)
    try:
        text = src.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibError(f"{src}: cannot read the A2L file ({getattr(exc, 'strerror', None) or exc})") from None
    module = re.search(r"/begin MODULE (\w+)", text)
    if module is None:
        raise CalibError(f"{src}: no /begin MODULE: not an A2L file")
    try:
        out = set_addr_epk(text, module.group(1))
    except ValueError as exc:
        raise CalibError(f"{src}: {exc}") from None
    if re.search(r"ADDR_EPK\s+0x0\b", out):
        raise CalibError(f"{src}: {module.group(1)}_epk has address 0x0: run a2ltool --update ADDRESSES first")
    dst = Path(args.output) if args.output else src
    try:
        write_file_atomic(dst, out.encode("utf-8"))
    except OSError as exc:
        raise CalibError(f"{dst}: cannot write ({exc.strerror or exc})") from None
    address = re.search(r"ADDR_EPK\s+(0x[0-9A-Fa-f]+)", out).group(1)
    print(f"{dst}: ADDR_EPK {address}")
    return 0
