"""Reading logged vehicle traces for ``calib identify``: MDF4 files and the CSV files of ``calib simulate``.

A trace is the motor speed, the wheel speed and the motor torque (command or
estimate) over one time base, and optionally the gear ratio and the vehicle
mass. Each of these logical signals is found in the file under one of a few
default channel names (:data:`DEFAULT_CHANNELS`, first found wins) or under
the exact name the user maps it to (``--channels NAME=CHANNEL``,
:func:`parse_channels`).

* CSV: a header row ``name [unit],...`` (``calib simulate``'s
  ``firmware_sim/outputs/run_files.py::timeseries_csv``), then one row per
  sample; the time column is ``t``, ``time`` or ``timestamps``.
* MDF4 (``.mf4``, ``.mdf``, read with asammdf): each channel over its
  group's master; channels on different time bases are interpolated onto
  the motor torque's, over the span they all cover.

Units are converted to SI (rad/s, N m, kg, s); a unit outside the accepted
ones is an error, not a guess. Every problem found in a file is one line of
one :class:`~calib.errors.ConfigError` naming the file and the channel.

NumPy and asammdf are imported inside the functions that read data: the
CLI imports this module for :data:`DEFAULT_CHANNELS` and
:func:`parse_channels` while it parses arguments, which must stay light
(``tests/test_cli_startup.py``).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Mapping, Optional

from calib.errors import ConfigError

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "Trace",
    "REQUIRED",
    "OPTIONAL",
    "SIGNALS",
    "DEFAULT_CHANNELS",
    "TIME_NAMES",
    "MIN_DURATION",
    "MIN_SAMPLES",
    "CSV_SUFFIXES",
    "MDF_SUFFIXES",
    "parse_channels",
    "read_trace",
    "read_traces",
]

#: Logical signals every trace must have.
REQUIRED = ("motor_speed", "wheel_speed", "motor_torque")
#: Logical signals a trace may have.
OPTIONAL = ("gear_ratio", "mass")
#: Every logical signal, in the order messages list them.
SIGNALS = REQUIRED + OPTIONAL

#: Channel names tried for each logical signal, in order; the first found wins.
#: ``ecu_omega_*`` (what the ECU read through the sensor model in ``calib
#: simulate``'s files) come before the plant's exact ``omega_*``: identifying
#: from the exact speeds would hide the sensors a real log has. No mass by
#: default: a logged mass estimate may be biased, so it is used only when the
#: user names it.
DEFAULT_CHANNELS = {
    "motor_speed": ("ecu_omega_m", "motor_speed", "omega_m"),
    "wheel_speed": ("ecu_omega_w", "wheel_speed", "omega_w"),
    "motor_torque": ("motor_torque", "torque"),
    "gear_ratio": ("ecu_gear", "gear_ratio"),
    "mass": (),
}

#: Names of the time column of a CSV file (case-insensitive).
TIME_NAMES = ("t", "time", "timestamps")
#: Shortest usable trace: s, and samples.
#: A step of the time this many times its median is a gap (a logger's dropout).
GAP_FACTOR = 2.5
MIN_DURATION = 2.0
MIN_SAMPLES = 50
CSV_SUFFIXES = (".csv",)
MDF_SUFFIXES = (".mf4", ".mdf")

#: How many channel names a message lists before ``... and N more``.
_LIST_MAX = 30

_RPM = 2.0 * math.pi / 60.0
# Unit -> factor to SI, per kind of signal. Speed units compare case-folded
# (``RPM``, ``U/min`` and ``u/min`` are all written); the others exactly,
# since there case carries meaning (``Nm`` is not ``nm``, ``s`` not ``S``).
_UNITS = {
    "speed": ({"rad/s": 1.0, "1/s": 1.0, "rpm": _RPM, "1/min": _RPM, "u/min": _RPM, "min^-1": _RPM}, True,
              "rad/s, 1/s, rpm, 1/min, U/min, min^-1", "rad/s"),
    "torque": ({"N m": 1.0, "Nm": 1.0, "N.m": 1.0, "N*m": 1.0, "N\u00b7m": 1.0}, False,
               "N m, Nm, N.m, N*m, N\u00b7m", "N m"),
    "mass": ({"kg": 1.0}, False, "kg", "kg"),
    "ratio": ({"-": 1.0, "1": 1.0}, False, "-, 1 or none", "-"),
    "time": ({"s": 1.0, "ms": 1e-3}, False, "s, ms", "s"),
}
_KIND = {"motor_speed": "speed", "wheel_speed": "speed", "motor_torque": "torque", "gear_ratio": "ratio",
         "mass": "mass"}
# A physical quantity that must be positive wherever it is logged.
_POSITIVE = {"gear_ratio": "a gear ratio", "mass": "a mass"}


@dataclass(frozen=True, eq=False)
class Trace:
    """One logged trace on one time base, in SI units.

    ``eq=False``: equality of arrays is element-wise, so a generated
    ``__eq__`` (and ``__hash__``) would raise; traces compare by identity.

    Attributes
    ----------
    path : str
        The file as the user named it.
    t : ndarray, (n,)
        Time, s, float64, strictly increasing.
    motor_speed : ndarray, (n,)
        Motor speed, rad/s.
    wheel_speed : ndarray, (n,)
        Wheel speed, rad/s.
    motor_torque : ndarray, (n,)
        Motor torque (command or estimate), N m.
    gear_ratio : ndarray (n,) or None
        Gear ratio, -; None when the file has no such channel.
    mass : ndarray (n,) or None
        Vehicle mass, kg; None unless the user mapped a channel to it.
    channels : dict
        Logical name -> the channel name used, for the signals present.
    """

    path: str
    t: np.ndarray
    motor_speed: np.ndarray
    wheel_speed: np.ndarray
    motor_torque: np.ndarray
    gear_ratio: Optional[np.ndarray]
    mass: Optional[np.ndarray]
    channels: dict


@dataclass
class _Channel:
    """One channel as read from a file, before units and time bases are reconciled.

    ``base`` tells time bases apart: channels with the same ``base`` share
    ``t`` (one CSV file, one MDF channel group).
    """

    name: str
    unit: Optional[str]
    values: np.ndarray
    t: np.ndarray
    t_name: str
    t_unit: Optional[str]
    base: object


# --------------------------------------------------------------------------- channel mapping

def parse_channels(text: Optional[str]) -> dict:
    """Parse ``--channels NAME=CHANNEL,NAME=CHANNEL``.

    Parameters
    ----------
    text : str or None
        The option's value; None (option not given) maps nothing.

    Returns
    -------
    dict
        Logical name (one of :data:`SIGNALS`) -> channel name. A mapped
        name replaces the default list for that signal: the channel must
        have exactly this name.

    Raises
    ------
    ConfigError
        One line per problem: an unknown NAME, an entry without ``=``, an
        empty channel, a NAME given twice.
    """
    if text is None:
        return {}
    problems, out = [], {}
    if not text.strip():
        raise ConfigError("--channels: empty; expected NAME=CHANNEL,... "
                          f"with NAME one of {', '.join(SIGNALS)}")
    for entry in text.split(","):
        if not entry.strip():
            problems.append(f"--channels {text}: an empty entry (two commas, or one at an end)")
            continue
        if "=" not in entry:
            problems.append(f"--channels {text}: {entry.strip()!r} has no '='; expected NAME=CHANNEL")
            continue
        # Split on the first '=' only: a channel name may hold one.
        name, channel = (part.strip() for part in entry.split("=", 1))
        if name not in SIGNALS:
            problems.append(f"--channels {text}: unknown name {name!r}; names: {', '.join(SIGNALS)}")
        elif not channel:
            problems.append(f"--channels {text}: {name}= names no channel")
        elif name in out:
            problems.append(f"--channels {text}: {name} is given twice ({out[name]!r} and {channel!r})")
        else:
            out[name] = channel
    if problems:
        raise ConfigError(problems)
    return out


def _check_mapping(channels: Optional[Mapping]) -> dict:
    """A mapping passed by code rather than parsed: the same rules as :func:`parse_channels`."""
    if not channels:
        return {}
    bad = [f"channels: unknown name {k!r}; names: {', '.join(SIGNALS)}" for k in channels if k not in SIGNALS]
    bad += [f"channels: {k}: {v!r} is not a channel name" for k, v in channels.items()
            if k in SIGNALS and not (isinstance(v, str) and v.strip())]
    if bad:
        raise ConfigError(bad)
    return {k: v.strip() for k, v in channels.items()}


def _listing(names: Iterable[str]) -> str:
    """Sorted, distinct names, cut after :data:`_LIST_MAX` with ``... and N more``."""
    names = sorted(set(names))
    if not names:
        return "none"
    shown = ", ".join(names[:_LIST_MAX])
    return shown + (f", ... and {len(names) - _LIST_MAX} more" if len(names) > _LIST_MAX else "")


def _matches(names: list, candidate: str) -> list:
    """Indices of the channels a default candidate matches: named it, or ``<prefix>.<candidate>``
    (``calib simulate``'s MDF4 names channels ``<controller>.<signal>``)."""
    suffix = "." + candidate
    return [k for k, n in enumerate(names) if n == candidate or n.endswith(suffix)]


def _group_choice(want: str, group_of):
    """``(name, group)`` of a mapped ``NAME@GROUP`` (an MDF4 channel group index), else ``(want, None)``."""
    if group_of is not None and "@" in want:
        name, _, g = want.rpartition("@")
        if g.isdigit() and name:
            return name, int(g)
    return want, None


def _resolve(path: str, names: list, mapping: dict, kind: str, group_of=None):
    """Which channel (index into ``names``) each logical signal uses.

    ``group_of[k]``: the MDF4 group of channel ``k`` (None for a CSV); a mapped
    ``NAME@GROUP`` then picks the channel of that name in that group.
    Returns ``(chosen, problems)``; ``chosen`` holds only the signals found.
    """
    chosen, problems = {}, []
    found = _listing(names)
    # A channel the user mapped in a group (``ff.ecu_omega_m``, or ``ecu_omega_m@2``)
    # says which group the other signals' defaults come from.
    groups = {want.rsplit(".", 1)[0] + "." for want in mapping.values() if "." in want}
    group_ids = {g for want in mapping.values() for g in [_group_choice(want, group_of)[1]] if g is not None}
    for sig in SIGNALS:
        if sig in mapping:
            want, g = _group_choice(mapping[sig], group_of)
            hits = [k for k, n in enumerate(names) if n == want and (g is None or group_of[k] == g)]
            if not hits:
                where = "" if g is None else f" in group {g}"
                problems.append(f"{path}: {sig}: no channel named {want!r}{where} (--channels {sig}={mapping[sig]}; "
                                f"the name must match exactly); channels found: {found}")
            elif len(hits) > 1:
                # Only MDF4 files can hold one name twice (in two groups): the group tells them apart.
                problems.append(f"{path}: {sig}: {len(hits)} {kind}s are named {want!r} (groups "
                                f"{', '.join(str(group_of[k]) for k in hits)}); choose one with "
                                f"--channels {sig}={want}@GROUP")
            else:
                chosen[sig] = hits[0]
            continue
        for cand in DEFAULT_CHANNELS[sig]:
            hits = _matches(names, cand)
            if len(hits) > 1 and groups:
                hits = [k for k in hits if any(names[k].startswith(g) for g in groups)] or hits
            if len(hits) > 1 and group_ids:
                hits = [k for k in hits if group_of[k] in group_ids] or hits
            if len(hits) == 1:
                chosen[sig] = hits[0]
            elif hits:
                problems.append(f"{path}: {sig}: {len(hits)} {kind}s match {cand!r}: "
                                f"{_listing(names[k] for k in hits)}; choose one with --channels {sig}=CHANNEL "
                                "(the other signals then come from its group"
                                + ("; a name repeated in several groups: CHANNEL@GROUP)" if group_of is not None
                                   else ")"))
            if hits:
                break
        else:
            if sig in REQUIRED:
                *head, last = DEFAULT_CHANNELS[sig]
                tried = f"{', '.join(head)} or {last}" if head else last
                problems.append(f"{path}: {sig}: no {kind} named {tried} (or PREFIX.NAME); "
                                f"channels found: {found}; name one with --channels {sig}=CHANNEL")
    return chosen, problems


# --------------------------------------------------------------------------- files

def _kind(path: str) -> str:
    """``"csv"`` or ``"mdf"`` from the suffix (case-insensitive: loggers write ``.MF4``)."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix in CSV_SUFFIXES:
        return "csv"
    if suffix in MDF_SUFFIXES:
        return "mdf"
    accepted = ", ".join(CSV_SUFFIXES + MDF_SUFFIXES)
    raise ConfigError(f"{path}: not a trace file by its suffix {suffix or '(none)'!r}; accepted: {accepted} "
                      "(CSV as calib simulate writes it, MDF4)")


def _check_file(path: str) -> None:
    """Missing, a directory, unreadable: the wording of :func:`calib.yaml_text.read_text_file`."""
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a CSV or MDF4 trace file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None


# --------------------------------------------------------------------------- CSV

_HEADER_CELL = re.compile(r"^(.*?)\s*\[([^\[\]]*)\]$")


def _header_cell(cell: str):
    """``name [unit]`` -> ``(name, unit)``; without brackets the unit is None (not stated)."""
    cell = cell.strip().strip('"').strip()
    m = _HEADER_CELL.match(cell)
    return (m.group(1), m.group(2).strip()) if m else (cell, None)


def _csv_text(path: str) -> str:
    try:
        # utf-8-sig: a spreadsheet's export starts with a byte-order mark.
        with open(path, encoding="utf-8-sig") as fh:
            return fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None


def _csv_rows_problems(path: str, lines: list, ncols: int) -> list:
    """Rows whose cell count differs from the header's (numpy would read a longer row silently)."""
    bad = [(k, line.count(",") + 1) for k, line in enumerate(lines[1:], start=2)
           if line.strip() and line.count(",") + 1 != ncols]
    if not bad:
        return []
    (lineno, n), more = bad[0], len(bad) - 1
    return [f"{path}: line {lineno}: {n} cells, the header has {ncols}"
            + (f" (and {more} more such lines)" if more else "")]


def _csv_cell_problems(path: str, lines: list, usecols: list, names: list) -> list:
    """The cells numpy could not read: the first per column, with the file's line number.

    Rows with the wrong number of cells are skipped: :func:`_csv_rows_problems` names them.
    """
    bad = {c: [] for c in usecols}
    for lineno, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if not line.strip() or len(cells) != len(names):
            continue
        for c in usecols:
            cell = cells[c].strip()
            try:
                float(cell)
            except ValueError:
                bad[c].append((lineno, cell))
    out = []
    for c, cells in bad.items():
        if cells:
            lineno, cell = cells[0]
            what = "empty cell" if not cell else f"{cell[:40]!r} is not a number"
            more = f" (and {len(cells) - 1} more in this column)" if len(cells) > 1 else ""
            out.append(f"{path}: column {names[c]!r}, line {lineno} (data row {lineno - 1}): {what}{more}")
    return out


def _csv_channels(path: str, mapping: dict):
    """Channels of a CSV file: ``({signal: _Channel}, problems)``.

    Raises at once when no data can be read (no time column, no channel
    found, a cell numpy cannot read); otherwise the problems found so far
    are returned with the channels, to be reported with the data's.
    """
    import warnings

    import numpy as np

    lines = _csv_text(path).splitlines()
    if not lines or not lines[0].strip():
        raise ConfigError(f"{path}: empty, expected a header row 't [s],...' and one row per sample")
    if "," not in lines[0]:
        for sep, label in ((";", "semicolons"), ("\t", "tabs")):
            if sep in lines[0]:
                raise ConfigError(f"{path}: the header is separated by {label}, not commas: calib identify reads "
                                  "comma-separated CSV (decimal point '.'); export it with commas")
    header = [_header_cell(c) for c in lines[0].split(",")]
    names = [n for n, _ in header]
    problems = []
    times = [k for k, n in enumerate(names) if n.casefold() in TIME_NAMES]
    if not times:
        problems.append(f"{path}: no time column ({', '.join(TIME_NAMES)}); columns found: {_listing(names)}")
    elif len(times) > 1:
        problems.append(f"{path}: {len(times)} time columns: {', '.join(names[k] for k in times)}; keep one")
    chosen, resolved = _resolve(path, names, mapping, "column")
    problems += resolved
    rows = _csv_rows_problems(path, lines, len(names))
    problems += rows
    if len(times) != 1 or problems and not chosen:
        raise ConfigError(problems)
    tk = times[0]
    usecols = sorted({tk, *chosen.values()})
    # Blank lines (a trailing one, say) are no samples; numpy would read
    # one holding spaces as a row of empty cells.
    data_lines = [line for line in lines[1:] if line.strip()]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": the length check says it better
            data = np.loadtxt(data_lines, delimiter=",", usecols=usecols, ndmin=2, comments=None, dtype=np.float64)
    except ValueError as exc:
        # Without the data, report what the header alone tells too (units).
        units = [_scale(path, sig, names[c], header[c][1], _KIND[sig])[1] for sig, c in chosen.items()]
        units.append(_scale(path, "time", names[tk], header[tk][1], "time")[1])
        cells = _csv_cell_problems(path, lines, usecols, names)
        if not (cells or rows):
            cells = [f"{path}: cannot read as CSV: {exc}"]
        raise ConfigError(problems + [u for u in units if u] + cells) from None
    col = {c: np.ascontiguousarray(data[:, k]) for k, c in enumerate(usecols)}

    def channel(c):
        return _Channel(names[c], header[c][1], col[c], col[tk], names[tk], header[tk][1], "csv")

    return {sig: channel(c) for sig, c in chosen.items()}, problems


# --------------------------------------------------------------------------- MDF4

def _mdf_list(mdf):
    """``(names, places)`` of every channel but the masters; ``places[k] = (group, index)``."""
    names, places = [], []
    masters = mdf.masters_db
    for g, group in enumerate(mdf.groups):
        for i, ch in enumerate(group.channels):
            if masters.get(g) != i:
                names.append(ch.name)
                places.append((g, i))
    return names, places


def _mdf_master(mdf, g: int):
    """Name and unit of group ``g``'s master channel (None, None without one)."""
    i = mdf.masters_db.get(g)
    if i is None:
        return f"(group {g} has no master channel)", None
    ch = mdf.groups[g].channels[i]
    return ch.name, ch.unit


def _mdf_samples(path: str, sig: str, name: str, signal):
    """Samples of an asammdf Signal as float64, invalidated samples as NaN; ``(values, problem)``."""
    import numpy as np

    samples = np.asarray(signal.samples)
    if samples.ndim != 1 or samples.dtype.kind not in "biuf":
        return None, (f"{path}: {sig}: channel {name!r} is not numeric "
                      f"(dtype {samples.dtype}, shape {samples.shape}); name a numeric channel")
    values = samples.astype(np.float64)
    invalid = getattr(signal, "invalidation_bits", None)
    if invalid is not None:
        # Samples the logger flagged invalid are gaps: they must fail the
        # finiteness check rather than enter the fit as values.
        values[np.asarray(invalid, dtype=bool)] = np.nan
    return values, None


def _mdf_channels(path: str, mapping: dict):
    """Channels of an MDF4 file: ``({signal: _Channel}, problems)``."""
    import numpy as np
    from asammdf import MDF

    try:
        mdf = MDF(path)
    except Exception as exc:  # asammdf raises many types on a file that is not MDF
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"{path}: not an MDF4 file asammdf can read: {first}") from None
    try:
        names, places = _mdf_list(mdf)
        chosen, problems = _resolve(path, names, mapping, "channel", [g for g, _ in places])
        out = {}
        for sig, k in chosen.items():
            g, i = places[k]
            try:
                signal = mdf.get(names[k], g, i)
            except Exception as exc:  # a damaged data block: name the channel
                problems.append(f"{path}: {sig}: cannot read channel {names[k]!r}: {exc}")
                continue
            values, problem = _mdf_samples(path, sig, names[k], signal)
            if problem:
                problems.append(problem)
                continue
            t_name, t_unit = _mdf_master(mdf, g)
            unit = signal.unit if isinstance(signal.unit, str) else None
            out[sig] = _Channel(names[k], unit, values, np.asarray(signal.timestamps, dtype=np.float64),
                                t_name, t_unit, g)
        return out, problems
    finally:
        mdf.close()


# --------------------------------------------------------------------------- units and checks

def _scale(path: str, what: str, name: str, unit: Optional[str], kind: str):
    """Factor to SI of ``unit``; ``(factor, problem)``. No unit stated (None or empty) is SI."""
    table, fold, accepted, si = _UNITS[kind]
    if unit is None or not unit.strip():
        return 1.0, None
    key = unit.strip().casefold() if fold else unit.strip()
    if key in table:
        return table[key], None
    return None, (f"{path}: {what}: channel {name!r} has unit {unit!r}; accepted: {accepted} "
                  f"(no unit: taken as {si})")


def _time_problems(path: str, name: str, t: np.ndarray) -> list:
    """Non-finite or not strictly increasing time."""
    import numpy as np

    bad = ~np.isfinite(t)
    if bad.any():
        k = int(np.argmax(bad))
        return [f"{path}: time (channel {name!r}): {int(bad.sum())} samples are NaN or Inf, the first at "
                f"sample {k}; cut the trace to leave them out"]
    steps = np.flatnonzero(t[1:] <= t[:-1])  # not np.diff: t near +-1e308 would overflow
    if steps.size:
        k = int(steps[0]) + 1
        more = f" (and {steps.size - 1} more places)" if steps.size > 1 else ""
        return [f"{path}: time (channel {name!r}): not strictly increasing at sample {k} "
                f"(t = {t[k]:.9g} s after {t[k - 1]:.9g} s){more}"]
    if t.size > 2:
        with np.errstate(over="ignore", invalid="ignore"):
            dt = t[1:] - t[:-1]
        typical = float(np.median(dt))
        # A dropout: the fit would bridge it with the torque held and a straight line
        # through the speeds, a motion the drivetrain never made.
        gaps = np.flatnonzero(dt > GAP_FACTOR * typical) if np.isfinite(typical) and typical > 0 else []
        if len(gaps):
            k = int(gaps[0])
            more = f" (and {len(gaps) - 1} more)" if len(gaps) > 1 else ""
            return [f"{path}: time (channel {name!r}): a gap of {dt[k]:.6g} s after t = {t[k]:.9g} s (the trace is "
                    f"sampled every {typical:.6g} s){more}; cut the trace at the gap (a dropout of the logger)"]
    return []


def _when(t: Optional[np.ndarray], k: int) -> str:
    """Where sample ``k`` is: its time, or its index when the time base is not valid."""
    return f"t = {t[k]:.6g} s" if t is not None and k < t.size else f"sample {k}"


def _value_problems(path: str, sig: str, ch: _Channel, t: Optional[np.ndarray]) -> list:
    """NaN or Inf anywhere; for a gear ratio or a mass, a value <= 0.

    ``t`` is the channel's valid time base in s, or None (then samples are named by index).
    """
    import numpy as np

    where = f"{path}: {sig} (channel {ch.name!r})"
    bad = ~np.isfinite(ch.values)
    if bad.any():
        k = int(np.argmax(bad))
        return [f"{where}: {int(bad.sum())} of {bad.size} samples are NaN or Inf (or flagged invalid), the first "
                f"at {_when(t, k)}; the fit cannot bridge gaps: cut the trace to leave them out"]
    if sig in _POSITIVE:
        low = ch.values <= 0
        if low.any():
            k = int(np.argmax(low))
            return [f"{where}: {int(low.sum())} samples are <= 0, the first ({ch.values[k]:g}) at {_when(t, k)}; "
                    f"{_POSITIVE[sig]} is positive"]
    return []


def _checked(path: str, channels: dict, problems: list) -> dict:
    """Units to SI and the per-channel checks; ``{base: (t in s, name)}`` of the valid time bases.

    Converts ``channels`` in place (values and time in SI); appends to ``problems``.
    """
    bases, seen = {}, set()
    for sig, ch in channels.items():
        factor, problem = _scale(path, sig, ch.name, ch.unit, _KIND[sig])
        if problem:
            problems.append(problem)
        else:
            ch.values = ch.values * factor
        if ch.base not in seen:
            seen.add(ch.base)
            t_factor, t_problem = _scale(path, "time", ch.t_name, ch.t_unit, "time")
            t = ch.t * (t_factor or 1.0)
            t_problems = ([t_problem] if t_problem else []) + _time_problems(path, ch.t_name, t)
            problems += t_problems
            if not t_problems:
                bases[ch.base] = t
        if ch.base in bases:
            ch.t = bases[ch.base]
        problems += _value_problems(path, sig, ch, bases.get(ch.base))
    return bases


def _aligned(path: str, channels: dict):
    """Every channel on the motor torque's time base, over the span all of them cover.

    Returns ``(t, {signal: values})``. Speeds, gear ratio and mass are
    interpolated linearly; channels already on the torque's base are taken
    as they are (bit for bit).
    """
    import numpy as np

    base = channels["motor_torque"]
    if any(ch.base != base.base for ch in channels.values()):
        if min(ch.t.size for ch in channels.values()) == 0:
            keep = np.zeros(base.t.shape, dtype=bool)  # a group without samples: nothing overlaps
        else:
            lo = max(float(ch.t[0]) for ch in channels.values())
            hi = min(float(ch.t[-1]) for ch in channels.values())
            keep = (base.t >= lo) & (base.t <= hi)
    else:
        keep = np.ones(base.t.shape, dtype=bool)
    t = base.t[keep]
    out = {}
    for sig, ch in channels.items():
        if ch.base == base.base:
            out[sig] = ch.values[keep]
        else:
            with np.errstate(over="ignore", invalid="ignore"):  # overflow near +-1.8e308: checked after
                out[sig] = np.interp(t, ch.t, ch.values)
    return t, out


def _length_problems(path: str, t: np.ndarray, channels: dict) -> list:
    """Fewer than :data:`MIN_DURATION` s or :data:`MIN_SAMPLES` samples."""
    duration = float(t[-1]) - float(t[0]) if t.size else 0.0  # Python floats: inf, never a warning
    if duration >= MIN_DURATION and t.size >= MIN_SAMPLES:
        return []
    span = " where all channels overlap" if len({ch.base for ch in channels.values()}) > 1 else ""
    return [f"{path}: too short: {duration:.6g} s and {t.size} samples{span} "
            f"(at least {MIN_DURATION:g} s and {MIN_SAMPLES} samples are needed)"]


def _trace(path: str, channels: dict, problems: list) -> Trace:
    """Checks, alignment and the Trace; raises one ConfigError with every problem."""
    import numpy as np

    _checked(path, channels, problems)
    if problems:
        raise ConfigError(problems)
    t, values = _aligned(path, channels)
    problems += _length_problems(path, t, channels)
    for sig, v in values.items():
        # Interpolating between values near +-1.8e308 overflows; nothing
        # else can make a checked channel non-finite, but the fit must
        # never see one.
        if not np.isfinite(v).all():
            problems.append(f"{path}: {sig} (channel {channels[sig].name!r}): values too large "
                            "to interpolate onto the motor torque's time base")
    if problems:
        raise ConfigError(problems)

    def arr(x):
        return np.ascontiguousarray(x, dtype=np.float64)

    return Trace(path=path, t=arr(t), motor_speed=arr(values["motor_speed"]),
                 wheel_speed=arr(values["wheel_speed"]), motor_torque=arr(values["motor_torque"]),
                 gear_ratio=arr(values["gear_ratio"]) if "gear_ratio" in values else None,
                 mass=arr(values["mass"]) if "mass" in values else None,
                 channels={sig: channels[sig].name for sig in SIGNALS if sig in channels})


# --------------------------------------------------------------------------- public readers

def read_trace(path, channels: Optional[Mapping] = None) -> Trace:
    """Read one trace file (CSV or MDF4).

    Parameters
    ----------
    path : str or path-like
        ``.csv``, ``.mf4`` or ``.mdf`` (case-insensitive).
    channels : dict, optional
        Logical name -> exact channel name (:func:`parse_channels`); the
        other signals use :data:`DEFAULT_CHANNELS`.

    Returns
    -------
    Trace
        Arrays in SI units (rad/s, N m, kg, s) on the motor torque's time base.

    Raises
    ------
    ConfigError
        Every problem of the file, one line each naming the file and the
        channel: missing / unreadable file, missing or ambiguous channel,
        unit, unreadable cell, time not strictly increasing, NaN or Inf,
        gear ratio or mass <= 0, too short.
    """
    mapping = _check_mapping(channels)
    name = os.fspath(path)
    name = name.decode(errors="replace") if isinstance(name, bytes) else name
    _check_file(name)
    kind = _kind(name)
    read = _csv_channels if kind == "csv" else _mdf_channels
    found, problems = read(name, mapping)
    return _trace(name, found, problems)


def read_traces(paths, channels: Optional[Mapping] = None) -> list:
    """Read several trace files with the same channel mapping.

    Parameters
    ----------
    paths : iterable of str or path-like
    channels : dict, optional
        As for :func:`read_trace`, applied to every file.

    Returns
    -------
    list of Trace
        In the order given.

    Raises
    ------
    ConfigError
        No paths, a file named twice, or the problems of every file that
        fails (all files are read, so one run reports them all).
    """
    paths = list(paths)
    if not paths:
        raise ConfigError("no trace files given: name at least one CSV or MDF4 file")
    mapping = _check_mapping(channels)
    problems, traces, seen = [], [], {}
    for p in paths:
        key = os.path.realpath(p)
        if key in seen:
            problems.append(f"{os.fspath(p)}: named twice (also as {seen[key]}); name each trace once")
            continue
        seen[key] = os.fspath(p)
        try:
            traces.append(read_trace(p, mapping))
        except ConfigError as err:
            problems += err.problems
    if problems:
        raise ConfigError(problems)
    return traces
