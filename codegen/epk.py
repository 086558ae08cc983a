"""The EPK version string of a map and the loop ABI version it is built for.

Calibration tools compare an EPK string in ECU memory with the one in the
A2L file before they touch any parameter; the firmware compares it at
start-up with the one it was compiled against (docs/c-api.md). Each map's ``.c`` holds it as ``const unsigned char <name>_epk[]``.
"""

from __future__ import annotations

import re
from importlib import resources

__all__ = ["epk_string", "loop_abi_version"]


def loop_abi_version() -> int:
    """``AJ_ABI_VERSION`` of the loop header shipped in ``firmware_sim/ecu/c``.

    The header is the one definition of the number; it is read as package
    data (no code of ``firmware_sim`` is imported), so the maps always carry
    the version of the loop sources they are bundled with.
    """
    text = resources.files("firmware_sim.ecu.c").joinpath("aj_loop.h").read_text(encoding="utf-8")
    found = re.search(r"^#define AJ_ABI_VERSION (\d+)u\b", text, re.MULTILINE)
    if found is None:
        raise RuntimeError("aj_loop.h defines no AJ_ABI_VERSION")
    return int(found.group(1))


def epk_string(name: str, content_hash: str, tool_version: str, abi_version: int) -> str:
    """``<name>;sha256=<content hash>;calib=<tool version>;abi=<ABI version>``.

    Parameters
    ----------
    name : str
        Map name (a C identifier, so it holds no ``;``).
    content_hash : str
        SHA-256 hex digest of the sidecar content (``<name>.json`` ``hash``).
    tool_version : str
        Version of the ``calib`` package that generated the map.
    abi_version : int
        ``AJ_ABI_VERSION`` of the loop the map is laid out for.

    Returns
    -------
    str
        Printable ASCII; the same map always gives the same string.
    """
    return f"{name};sha256={content_hash};calib={tool_version};abi={abi_version}"
