"""Reading YAML text strictly: safe types only, no duplicate keys.

``yaml.safe_load`` silently keeps the last of two equal keys in a mapping
(``k: 10556`` then ``k: 20000`` gives 20000). A config where the same key is
written twice is almost always an edit gone wrong, so here it is an error
naming the key's path and both lines.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from calib.errors import ConfigError

__all__ = ["load_yaml_text", "read_text_file"]


def _duplicates(node, path, out):
    """Collect ``(dotted path, first line, second line)`` of repeated keys."""
    if isinstance(node, yaml.MappingNode):
        seen: dict = {}
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            if key is not None and key != "<<":
                where = f"{path}.{key}" if path else str(key)
                if key in seen:
                    out.append((where, seen[key], key_node.start_mark.line + 1))
                else:
                    seen[key] = key_node.start_mark.line + 1
                _duplicates(value_node, where, out)
            else:
                _duplicates(value_node, path, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _duplicates(item, f"{path}[{i}]", out)


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML like ``yaml.safe_load``, refusing duplicate keys.

    Parameters
    ----------
    text : str
    source : str
        Name used in messages (usually the file path).

    Returns
    -------
    Any
        The parsed document (``None`` for an empty one).

    Raises
    ------
    ConfigError
        A syntax error (one line with its position), or one line per
        duplicated key naming its path and both lines.
    """
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        dups: list = []
        _duplicates(node, "", dups)
        if dups:
            raise ConfigError(
                f"{source}: {where}: duplicate key at line {second} (first at line {first}); "
                "write each key once" for where, first, second in dups
            )
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: YAML syntax error{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply to be a config") from None
    finally:
        loader.dispose()


def read_text_file(path, name: str, missing: str = "no such file") -> str:
    """The text of a UTF-8 file the user named (a config, scenario, sensors or distribution file).

    Parameters
    ----------
    path : path-like
    name : str
        How messages name it (the path, or the option and the path).
    missing : str
        What a missing file is called (the message after ``name:``).

    Raises
    ------
    ConfigError
        One line: missing, a directory, or unreadable (not UTF-8, no permission).
    """
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{name}: {missing}") from None
    except IsADirectoryError:
        raise ConfigError(f"{name}: is a directory, expected a YAML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{name}: cannot read: {exc}") from None
