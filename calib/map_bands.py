"""The plausible band of every map scalar and table value (what ``aj_init`` accepts).

The ECU loop refuses a map with any value outside its band (``aj_init``
returns ``AJ_INIT_EINVAL``): a value there is a broken or foreign
calibration, not a vehicle (a sample time of 1e-30 s, a feedforward gain of
0, a denormal gear ratio, a steady twist of 1e37 rad per N m). The scalar
bands are the ``AJ_B_*`` macros of ``firmware_sim/ecu/c/aj_loop.h`` (a test
compares the two); the table bands are the record field table's
``bounds`` (:mod:`calib.map_record`, rendered into ``aj_record.h``). The
check :func:`band_check` (``map_bands``) applies the same rule before a map
is written, so the sweep never writes a map the ECU would refuse.
"""

from __future__ import annotations

import numpy as np

from calib.acceptance import Check
from calib.map_record import RECORD_FIELDS

__all__ = ["SCALAR_BANDS", "GAP_TIME_MAX", "LAW_BANDS", "band_problems", "band_check"]

#: ``{scalar: (low, high)}`` in the map's units (``aj_map.h``); the AJ_B_*
#: macros of ``aj_loop.h``.
SCALAR_BANDS = {
    "ts": (1e-4, 1.0),
    "torque_min": (-1e5, 1e5),
    "torque_max": (-1e5, 1e5),
    "K_ff": (1e-3, 1e6),
    "d_min": (1e-3, 1e5),
    "mass_min": (1.0, 1e6),
    "mass_max": (1.0, 1e6),
    "gear_min": (1e-2, 1e3),
    "gear_max": (1e-2, 1e3),
    "lash_alpha": (1e-4, 1.0),
    "lash_margin": (1e-5, 1.0),
    "lash_torque": (0.1, 1e5),
    "lash_detect": (1e-3, 1e4),
    "lash_alpha_min": (1e-4, 1.0),
    "lash_alpha_max": (1e-4, 1.0),
    "lash_early": (1.0, 100.0),
    "lash_zone": (0.0, 1e3),
    "lash_filter": (1e-3, 1.0),
    "lash_learn": (0.0, 1.0),
    "lash_side": (0.0, 1e4),
    "lash_floor": (1e-3, 1e4),
    "lash_confirm": (1.0, 1e4),
    "lash_timeout": (1.0, 1e4),
}

#: Longest gap phase a map may allow, s (``AJ_B_LASH_GAP_MAX_S``): ``lash_timeout ts`` at most.
GAP_TIME_MAX = 10.0

#: The optimal feedforward's law (``feedforward_law``), ``{value: (low, high)}``: the shuffle period
#: per grid point (s), the slope factor per class (-) and every FIR tap (-); ``AJ_B_FF_PERIOD_*``,
#: ``AJ_B_FF_SLOPE_*``, ``AJ_B_FF_TAP_*``.
LAW_BANDS = {"ff_period": (1e-3, 10.0), "ff_slope": (1e-2, 1e2), "ff_tap": (-1e3, 1e3)}


def band_problems(scalars: dict, tables) -> list[str]:
    """Every value of a map outside its band, and every broken relation, one line each.

    Parameters
    ----------
    scalars : dict
        The map scalars (``asdict(MapScalars)``).
    tables : MapTables
        The tables of one record set (``MapDataset.tables(controller)``).
    """
    out = []
    for key, (lo, hi) in SCALAR_BANDS.items():
        v = float(scalars[key])
        if not lo <= v <= hi:
            out.append(f"scalar {key} = {v:.6g} outside [{lo:g}, {hi:g}]")
    s = scalars
    for rule, ok in (("torque_min < torque_max", s["torque_min"] < s["torque_max"]),
                     ("mass_min < mass_max", s["mass_min"] < s["mass_max"]),
                     ("gear_min < gear_max", s["gear_min"] < s["gear_max"]),
                     ("lash_alpha_min <= lash_alpha <= lash_alpha_max",
                      s["lash_alpha_min"] <= s["lash_alpha"] <= s["lash_alpha_max"]),
                     ("lash_margin <= 2 (lash_alpha_max - lash_alpha_min)",
                      s["lash_margin"] <= 2.0 * (s["lash_alpha_max"] - s["lash_alpha_min"])),
                     (f"lash_timeout ts <= {GAP_TIME_MAX:g} s", s["lash_timeout"] * s["ts"] <= GAP_TIME_MAX)):
        if not ok:
            out.append(f"scalars: {rule} does not hold")
    for f in RECORD_FIELDS:
        lo, hi = f.bounds
        values = np.asarray(getattr(tables, f.table), dtype=float)
        bad = ~((values >= lo) & (values <= hi))
        if bad.any():
            idx = np.argwhere(bad)[0]
            out.append(f"table {f.table}{list(map(int, idx))} = {float(values[tuple(idx)]):.6g} outside "
                       f"[{lo:g}, {hi:g}] ({bad.sum()} values)")
    return out


def band_check(scalars: dict, record_sets: dict) -> Check:
    """``map_bands``: no value of the map outside its band (``aj_init`` would refuse the map).

    Parameters
    ----------
    scalars : dict
    record_sets : dict
        ``{kind: MapTables}`` of every record set the map carries.
    """
    problems = []
    for kind, tables in record_sets.items():
        problems += [f"{kind}: {p}" for p in band_problems(scalars, tables)]
    return Check("map_bands", not problems, float(len(problems)), "<= 0 values outside their band",
                 {"first": problems[0]} if problems else {}, float(len(problems)))
