"""What kind of file a command was given: the one place that tells a config from a map sidecar.

Every command that reads a vehicle config or a map (``design``, ``sweep``,
``simulate``, ``verify``, ``report``, ``campaign``, ``import-dcm --map``)
asks :func:`source_kind` first, so a wrong kind of file (a DCM, an A2L, a
CSV, a scenario, JSON that is neither a config nor a sidecar) gets one line
saying what it is and what the command takes, instead of a config
validator's list of unknown keys. The content decides, not only the name:

* ``sidecar``: an object with a key only a sidecar has (``hash``, ``axes``,
  ``config``, a table such as ``K``), or any ``.json`` that is not a JSON
  object (so :func:`codegen.sidecar.load_sidecar` names what is wrong with it);
* ``config``: YAML (or JSON) that is not one of the kinds below, an empty
  file included (the default); the config validator reports its keys;
* ``dcm``: ``*.dcm`` or text starting with ``KONSERVIERUNG_FORMAT``;
* recognised and refused: A2L, CSV, MDF4, C sources, HTML, Parquet,
  figures, a scenario (``events``), a campaign distribution
  (``parameters``), JSON with no config or sidecar key, binary files.

Only reading and deciding here; the loaders stay where they are
(:func:`calib.config.load_config`, :func:`codegen.sidecar.load_sidecar`).

The output side has one check here too: :func:`check_writable`, run by
``sweep``, ``simulate``, ``report`` and ``campaign`` before their work, so an
output folder that cannot be written is one line up front, not after the run.
"""

from __future__ import annotations

import os
import sys

import json
from pathlib import Path
from typing import Optional

from calib.errors import CalibError, ConfigError

__all__ = ["CONFIG", "SIDECAR", "DCM", "MAP_INPUTS", "source_kind", "load_map", "check_writable"]

CONFIG, SIDECAR, DCM = "config", "sidecar", "dcm"
#: What a command that works on a map accepts.
MAP_INPUTS = (CONFIG, SIDECAR)

#: How each accepted kind is named in the one-line refusal.
_TAKES = {
    CONFIG: "CONFIG (a vehicle config YAML)",
    SIDECAR: "MAP.json (a map sidecar written by calib sweep or calib import-dcm)",
    DCM: "EDITED.dcm or EDITED.cdfx (with --map MAP.json)",
}


#: Files recognised by their name: what they are (and where they belong).
_BY_SUFFIX = {
    ".dcm": DCM,
    ".cdfx": DCM,
    ".a2l": "an A2L description of the calibration memory (for a calibration tool; the map's sidecar "
            "<name>.json is written beside it)",
    ".csv": "a CSV table (calib simulate writes its time series as CSV)",
    ".mf4": "an MDF4 measurement file",
    ".mdf": "an MDF measurement file",
    ".h": "a C source file (the map's sidecar <name>.json is written beside it)",
    ".c": "a C source file (the map's sidecar <name>.json is written beside it)",
    ".html": "an HTML page (calib report writes one)",
    ".parquet": "a Parquet table (calib campaign writes them)",
    ".png": "an image",
    ".svg": "an image",
    ".pdf": "a PDF document",
}
_DCM_WHAT = ("a DCM or CDFX calibration data file (calib import-dcm EDITED.dcm --map MAP.json makes it a map, "
             "calib verify EDITED.dcm --map MAP.json checks it)")


def _refuse(path, what: str, command: str, accepts) -> ConfigError:
    parts = [_TAKES[k] for k in accepts]
    takes = parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " or " + parts[-1]
    return ConfigError(f"{path}: {what}; calib {command} takes {takes}")


def _config_sections() -> frozenset:
    from calib.config import Config

    return frozenset(Config.model_fields)


def _sidecar_only_keys() -> frozenset:
    """Top-level keys of a sidecar that no config has (``name`` and ``verification`` are in both)."""
    from calib.map_dataset import SIDECAR_KEYS

    return frozenset(SIDECAR_KEYS + ("hash", "tool_version")) - _config_sections()


def _classify(path: Path) -> tuple[str, Optional[str]]:
    """``(kind, what)``: an accepted kind (``what`` None) or ``"other"`` and what the file is."""
    suffix = path.suffix.lower()
    known = _BY_SUFFIX.get(suffix)
    if known == DCM:
        return DCM, None
    if known is not None:
        return "other", known
    raw = path.read_bytes()
    if raw.startswith(b"MDF "):
        return "other", "an MDF measurement file"
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = None
    if text is None or "\x00" in text:
        if suffix == ".json":
            return SIDECAR, None  # load_sidecar says what is unreadable
        return "other", "not a text file"
    head = text.lstrip("\ufeff \t\r\n")
    first = next((ln.strip() for ln in head.splitlines() if ln.strip() and not ln.lstrip().startswith("*")), "")
    if first.startswith("KONSERVIERUNG_FORMAT") or "<MSRSW" in text[:4096]:
        return DCM, None
    if "ASAP2_VERSION" in text[:4096]:
        return "other", _BY_SUFFIX[".a2l"]
    data = None
    if suffix == ".json" or head.startswith(("{", "[")):
        try:
            data = json.loads(text)
        except ValueError:
            if suffix == ".json":
                return SIDECAR, None  # load_sidecar names the syntax error
            data = None
        else:
            if not isinstance(data, dict):
                return (SIDECAR, None) if suffix == ".json" else (CONFIG, None)
            if _sidecar_only_keys() & data.keys():
                return SIDECAR, None
            if "events" in data and not ((_config_sections() - {"name"}) & data.keys()):
                return "other", "a scenario file (commands take it with --scenario FILE)"
            if data and not (_config_sections() & data.keys()):
                keys = ", ".join(sorted(map(str, data))[:5]) + (", ..." if len(data) > 5 else "")
                return "other", f"JSON that is neither a vehicle config nor a map sidecar (top-level keys: {keys})"
            return CONFIG, None
    from calib.yaml_text import load_yaml_text

    try:
        data = load_yaml_text(text, str(path))
    except ConfigError:
        return CONFIG, None  # the config loader reports the syntax error with its position
    if isinstance(data, dict):
        if _sidecar_only_keys() & data.keys():
            return SIDECAR, None
        # `name` is a key of a config and of a scenario alike; the other sections are a config's own.
        if not ((_config_sections() - {"name"}) & data.keys()):
            if "events" in data:
                return "other", "a scenario file (commands take it with --scenario FILE)"
            if "parameters" in data:
                return "other", "a parameter distribution file (calib campaign takes it with --distribution FILE)"
    return CONFIG, None


def source_kind(path, command: str, accepts=MAP_INPUTS) -> str:
    """The kind of the input file ``path`` of ``calib COMMAND``, one of ``accepts``.

    Parameters
    ----------
    path : path or None
        None is the built-in default config.
    command : str
        The sub-command, for the message.
    accepts : sequence of str
        Kinds the command takes (:data:`CONFIG`, :data:`SIDECAR`, :data:`DCM`).

    Raises
    ------
    ConfigError
        One line naming the file, what it is, and what the command takes: a
        missing file, a directory, or any other kind of file.
    """
    if path is None:
        if CONFIG not in accepts:
            raise ConfigError(f"calib {command}: needs " + " or ".join(_TAKES[k] for k in accepts))  # pragma: no cover
        return CONFIG
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{path}: no such file")
    if p.is_dir():
        raise _refuse(path, "is a directory", command, accepts)
    try:
        kind, what = _classify(p)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if kind in accepts:
        return kind
    if what is None:
        what = {CONFIG: "a vehicle config", SIDECAR: "a map sidecar", DCM: _DCM_WHAT}[kind]
    raise _refuse(path, what, command, accepts)


def load_map(path, command: str, allow_large: bool = False, law: bool = True):
    """The map of a sidecar, or the map a config (or None, the default) sweeps to
    (``law``: with the optimal feedforward's law of ``feedforward.kind: optimal``, as the
    sweep writes it; False for a command that runs the rate limiter only).

    Returns
    -------
    MapDataset
        From a config: swept in this process (``hash`` None), recorded as
        verified or not, never refused (the caller decides).
    """
    if source_kind(path, command) == SIDECAR:
        from codegen.sidecar import load_sidecar

        return load_sidecar(path)
    from calib.config import load_config
    from firmware_sim.evaluation.map_checks import designed_map

    # The tables calib sweep writes (lash.approach_scale resolved as its gate does).
    return designed_map(load_config(path), allow_large=allow_large, allow_unstable=True, law=law)[1]


def no_law_note(dataset, subject: str) -> None:
    """On stderr, for a map of ``feedforward.kind: optimal`` that holds no law (written with
    ``--allow-unstable`` from a design that failed, so none was fitted): ``subject`` (e.g. ``"calib sil
    runs"``) the rate limiter. The law is never replaced unannounced."""
    if dataset.config.feedforward.kind == "optimal" and dataset.feedforward_law is None:
        print(f"calib: note: feedforward.kind optimal: {subject} the rate limiter (the map holds no law: its "
              "design failed the stability checks, so none was fitted)", file=sys.stderr)


def check_writable(outdir, what: str) -> Path:
    """Check, before any work, that the output folder ``outdir`` can be created and written.

    The folders of ``outdir`` that do not exist are created (as the command
    creates them when it writes), a temporary file is created and removed in
    ``outdir``, and the folders created for the check are removed again: the
    file system is left as it was, so an error found after this check (bad
    input, a failed verification) still leaves nothing behind, and the
    command creates the folder when it writes its files.

    Parameters
    ----------
    outdir : path-like
        The output folder (``-o OUTDIR``; already checked not to be a file,
        :func:`codegen.files.check_output_dir`).
    what : str
        What the command writes there, for the message (``"the map"``,
        ``"report.html"``).

    Returns
    -------
    Path
        ``outdir``.

    Raises
    ------
    CalibError
        ``"<outdir>: cannot write <what> (<strerror>); nothing written"``: a
        folder on the way cannot be created (a regular file, no permission,
        a read-only file system) or ``outdir`` cannot be written (exit 2).
    """
    import tempfile

    from codegen.files import missing_folders

    outdir = Path(outdir)
    missing = missing_folders(outdir)
    created = []
    try:
        for folder in reversed(missing):
            folder.mkdir()
            created.append(folder)
        fd, probe = tempfile.mkstemp(prefix=".calib-probe.", suffix=".tmp", dir=outdir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CalibError(f"{outdir}: cannot write {what} ({exc.strerror or exc}); nothing written") from None
    finally:
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:  # pragma: no cover - another process wrote into it meanwhile: it stays
                pass
    return outdir
