"""The optimal feedforward's law as C tables (``map.c.j2``, ``aj_record.h.j2``).

A map whose config says ``feedforward.kind: optimal`` carries the law fitted
by ``calib sweep`` (:mod:`calib.feedforward_map`, sidecar key
``feedforward_law``). The C loop runs it in place of the rate limiter when
``aj_record.h`` defines ``AJ_FF_LAW``; the tables are the sidecar's values,
each set (``ff`` and the map's feedback) as ``[mass][gear][class]`` slope
factors and ``[mass][gear][class][tap]`` FIR taps.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from calib.controllers import MAP_KINDS
from calib.feedforward_law import CLASS_BOUNDS, TAPS
from calib.map_dataset import MapDataset
from codegen.literals import c_real, c_real_array

__all__ = ["law_context"]

#: Literals per line in the generated tables.
_PER_LINE = 4


def _lines(values) -> str:
    """``values`` (2 or 3 dimensions: ``[mass][gear]`` or ``[mass][gear][...]``) as the body of a C
    initialiser with a brace per row (no brace elision: -Wmissing-braces), ``AJ_R`` literals."""
    arr = np.asarray(values, dtype=float)
    lits = np.array(c_real_array(arr.ravel()), dtype=object).reshape(arr.shape)

    def row(x):
        flat = list(x)
        return ",\n      ".join(", ".join(flat[k:k + _PER_LINE]) for k in range(0, len(flat), _PER_LINE))

    if arr.ndim == 2:
        return ",\n    ".join("{ " + row(r) + " }" for r in lits)
    return ",\n    ".join("{ " + ", ".join("{ " + row(c) + " }" for c in r) + " }" for r in lits)


def law_context(dataset: MapDataset) -> Optional[dict]:
    """The law's tables for the templates (their ``ff_law``), or None for a rate-limiter map.

    Returns
    -------
    dict or None
        ``classes``, ``taps`` (counts), ``bounds`` (the class bounds as
        ``AJ_R`` literals, shuffle periods), ``period`` (literals of the
        ``[mass][gear]`` shuffle periods, s), ``sets``: per feedback ``{"fb",
        "slope", "taps"}`` (literals), and ``maps``: per record set (map
        kind) the two sets it reads, ``ff`` first.
    """
    law = dataset.feedforward_law
    if law is None:
        return None
    # aj_ff_law counts a ramp against two bounds (short, medium, long); another count is another loop.
    assert len(CLASS_BOUNDS) == 2, CLASS_BOUNDS
    fbs = ["ff", *MAP_KINDS]  # the ff set, then each map kind's (the order of the tables in <name>.c)
    shape = np.asarray(law["shuffle_period"]).shape
    sets = [{"fb": fb, "slope": _lines(law[fb]["slope_factor"]),
             "taps": _lines(np.asarray(law[fb]["taps"], dtype=float).reshape(shape + (-1,)))} for fb in fbs]
    return {"classes": len(CLASS_BOUNDS) + 1, "taps": TAPS, "bounds": [c_real(float(b)) for b in CLASS_BOUNDS],
            "period": _lines(law["shuffle_period"]), "sets": sets,
            "maps": [{"kind": k, "sets": ["ff", k]} for k in MAP_KINDS]}
