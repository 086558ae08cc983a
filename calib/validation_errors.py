"""One readable line per problem of a pydantic validation: ``source: field: rule (got value)``.

Shared by the config (:mod:`calib.config`), the sensor section
(:mod:`calib.sensor_config`) and the campaign distributions, so that a
wrong key reads the same wherever it is.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ValidationError

__all__ = ["MAX_VALUE_CHARS", "format_validation_error"]

#: The tags of the config's discriminated unions (``grid.*`` axes, observer
#: poles): pydantic puts them into an error's path, a user's YAML has no such key.
_UNION_TAGS = frozenset({"range", "list", "number", "pair"})

#: Longest value echoed in a message (a 10 MB value is cut, not printed).
MAX_VALUE_CHARS = 60


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= MAX_VALUE_CHARS else text[: MAX_VALUE_CHARS - 3] + "..."


def _format_loc(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in _UNION_TAGS or any(ch in str(item) for ch in "[(,"):
            # pydantic names the union member or validator it ran; that is
            # noise to a user.
            continue
        else:
            key = str(item)
            if not key.isprintable() or len(key) > MAX_VALUE_CHARS or not key or " " in key:
                key = _short(key)  # a key the user typed by accident: show it quoted and cut
            parts.append(("." if parts else "") + key)
    return "".join(parts)


_NO_VALUE = object()


def format_validation_error(err: ValidationError, source: str) -> list[str]:
    """One line per problem: ``source: field: rule (got value)``.

    Field paths are the YAML keys (``grid.mass.count``, ``observer.poles[1]``),
    values are cut to :data:`MAX_VALUE_CHARS` characters.
    """
    lines: list[str] = []
    for e in err.errors(include_url=False):
        loc = tuple(e["loc"])
        msg, value = e["msg"], e.get("input", _NO_VALUE)
        ctx = e.get("ctx") or {}
        if e["type"] == "cross_field":
            loc, value = loc + (ctx["field"],), ctx["value"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if e["type"] == "extra_forbidden":
            msg, value = "unknown key", _NO_VALUE
        elif e["type"] == "missing":
            msg, value = "required key is missing", _NO_VALUE
        where = _format_loc(loc)
        got = "" if value is _NO_VALUE or isinstance(value, (dict, BaseModel)) else f" (got {_short(value)})"
        line = f"{source}: {where + ': ' if where else ''}{msg}{got}".replace("\n", " ")
        if line not in lines:
            lines.append(line)
    return lines or [f"{source}: invalid"]
