"""Read a map sidecar (``<name>.json``) back into a :class:`~calib.map_dataset.MapDataset`.

The one reader of the format :func:`codegen.serialize.sidecar_text` writes.
A sidecar is accepted only when its content hash matches (it was not edited
after ``calib sweep`` wrote it), its config validates and every array has
the grid's shape.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from calib.config import parse_config, upgrade_recorded_config
from calib.errors import ConfigError
from calib.map_dataset import SIDECAR_KEYS, MapDataset
from codegen.serialize import content_hash

__all__ = ["load_sidecar"]


def _refuse_constant(name):
    # json.loads accepts NaN/Infinity by default; a sidecar never holds them.
    raise ValueError(f"{name} is not a number a sidecar can hold")


def load_sidecar(path) -> MapDataset:
    """The map dataset of a sidecar file.

    Parameters
    ----------
    path : path
        A ``<name>.json`` written by ``calib sweep``.

    Returns
    -------
    MapDataset
        With ``hash`` set to the verified content hash.

    Raises
    ------
    ConfigError
        One line naming the file and the problem: unreadable, not a sidecar
        (missing key, wrong shape), content hash mismatch, invalid config.
    """
    source = str(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    except FileNotFoundError:
        raise ConfigError(f"{source}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{source}: not a readable map sidecar: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: not a map sidecar (top level is not an object)")
    missing = [k for k in SIDECAR_KEYS + ("hash",) if k not in data]
    if missing:
        raise ConfigError(f"{source}: not a map sidecar: missing {', '.join(missing)}")
    if content_hash(data) != data["hash"]:
        raise ConfigError(f"{source}: content hash mismatch: the file was changed after calib sweep wrote it")
    recorded, notes = upgrade_recorded_config(data.get("config"))
    for note in notes:
        print(f"calib: warning: {source}: config: {note}", file=sys.stderr)
    config = parse_config(recorded, f"{source}: config")
    try:
        return MapDataset.from_dict(data, config, source)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
