"""``calib init``: the annotated built-in default config, to start a vehicle from."""

from __future__ import annotations

import sys
from pathlib import Path

from calib.data import default_config_text
from calib.errors import ConfigError

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser(
        "init",
        help="write the annotated default config (to stdout without FILE)",
        description="Write the annotated built-in default config (the thesis van) to FILE, or to stdout. "
        "A config needs only the keys that differ from it: every other key takes the default.",
    )
    p.add_argument("file", nargs="?", metavar="FILE", help="where to write it (default: stdout)")
    p.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    p.set_defaults(run=run)


def run(args) -> int:
    from codegen.files import write_file_atomic

    text = default_config_text()
    if args.file is None:
        sys.stdout.write(text)
        sys.stdout.flush()
        return 0
    path = Path(args.file)
    if path.is_dir():
        raise ConfigError(f"FILE {path}: is a directory, expected a file name")
    if path.exists() and not args.force:
        raise ConfigError(f"FILE {path}: exists; nothing written (--force overwrites it)")
    if not path.parent.is_dir():
        raise ConfigError(f"FILE {path}: the directory {path.parent} does not exist")
    # One file the user named: temp file + rename beside it, no manifest.
    write_file_atomic(path, text.encode("utf-8"))
    print(f"written {path} (the built-in default; edit it, or keep only the keys you change)", file=sys.stderr)
    return 0
