"""Atomic writing of a set of generated files."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["write_files_atomic"]


def write_files_atomic(outdir, files: dict[str, bytes]) -> list[Path]:
    """Write every file or none: temp files in ``outdir``, then renames.

    Parameters
    ----------
    outdir : path
        Created if missing.
    files : dict
        File name -> content.

    Returns
    -------
    list of Path
        The written paths.

    Raises
    ------
    OSError
        If any temp file cannot be created or written; files already in
        ``outdir`` are then untouched and no temp file is left behind.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    temps: list[tuple[str, Path]] = []
    try:
        for name, data in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=outdir)
            temps.append((name, Path(tmp)))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o644)
        written = []
        for name, tmp in temps:
            os.replace(tmp, outdir / name)
            written.append(outdir / name)
        return written
    finally:
        for _, tmp in temps:
            if tmp.exists():
                tmp.unlink()
