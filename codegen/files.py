"""Writing the output set of one run: atomic files plus a manifest.

Every command writes its files through :func:`write_files_atomic`, so each
output directory follows one rule: **it holds at most one run of each
command** (of each map name, for ``calib sweep``, so several maps can share
a directory). ``OUTDIR/.calib-manifest.json`` lists, per run, the files it
wrote there. A new run

1. writes every file (and the new manifest) to a temporary file in OUTDIR;
   if any of that fails, OUTDIR is left exactly as it was;
2. renames them into place (each rename is atomic);
3. removes the files the same command wrote last time and did not write
   again (stale CSVs of controllers no longer run, PNGs of an earlier
   ``--plot``), and only those: files the tool did not write, or another
   command wrote, are never touched. A file written by this run belongs to
   this run from now on (the bundle's shared ``aj_*`` files of two maps).

The command's name comes from :data:`producer` (the ``calib`` CLI sets it
to the sub-command), so a new writer gets the rule without doing anything.
The manifest is deterministic (sorted, no timestamps), like every output.
"""

from __future__ import annotations

import contextvars
import json
import os
import tempfile
from pathlib import Path

from calib.errors import ConfigError

__all__ = ["write_files_atomic", "read_manifest", "check_output_dir", "MANIFEST", "producer"]

#: File name of the manifest in an output directory.
MANIFEST = ".calib-manifest.json"

#: Name of the command whose run is being written (set by the CLI).
producer: contextvars.ContextVar[str] = contextvars.ContextVar("calib_producer", default="calib")


class OutputDirError(ConfigError):
    """OUTDIR exists and is not a directory (the CLI reports it as bad input)."""


def check_output_dir(outdir, flag: str = "-o") -> Path:
    """Refuse an OUTDIR that exists and is not a directory (same words in every command).

    Raises
    ------
    OutputDirError
        ``"-o OUTDIR: exists and is not a directory"``.
    """
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise OutputDirError(f"{flag} {outdir}: exists and is not a directory")
    return outdir


def _plain_name(name) -> bool:
    # A tampered manifest must not make us delete anything outside OUTDIR.
    return isinstance(name, str) and name not in ("", ".", "..", MANIFEST) and "/" not in name and "\\" not in name


def read_manifest(outdir) -> dict[str, list[str]]:
    """``{command: [file names]}`` from OUTDIR's manifest; empty when absent or unreadable."""
    try:
        data = json.loads((Path(outdir) / MANIFEST).read_text(encoding="utf-8"))
        runs = data["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    if not isinstance(runs, dict):
        return {}
    return {str(k): sorted(n for n in v if _plain_name(n)) for k, v in runs.items() if isinstance(v, list)}


def _manifest_text(runs: dict[str, list[str]]) -> bytes:
    body = {"tool": "calib", "format": 1, "runs": {k: sorted(v) for k, v in sorted(runs.items()) if v}}
    return (json.dumps(body, indent=1, sort_keys=True) + "\n").encode()


def write_files_atomic(outdir, files: dict[str, bytes], run: str | None = None) -> list[Path]:
    """Write one run's files: every file or none, then drop the run's stale files.

    Parameters
    ----------
    outdir : path
        Created if missing.
    files : dict
        File name (no directory part) -> content.
    run : str, optional
        Command name the files belong to; default :data:`producer`.

    Returns
    -------
    list of Path
        The written paths (not the manifest).

    Raises
    ------
    OSError
        If any temp file cannot be created or written; files already in
        ``outdir`` are then untouched and no temp file is left behind.
    OutputDirError
        ``outdir`` exists and is not a directory.
    """
    outdir = check_output_dir(outdir)
    run = run or producer.get()
    for name in files:
        if not _plain_name(name):
            raise ValueError(f"output file name {name!r} is not a plain file name")
    outdir.mkdir(parents=True, exist_ok=True)
    runs = read_manifest(outdir)
    previous = set(runs.get(run, []))
    for other in runs:  # a file now written by this run belongs to it alone
        runs[other] = [n for n in runs[other] if n not in files]
    runs[run] = sorted(files)
    stale = sorted(previous - set(files))
    temps: list[tuple[str, Path]] = []
    try:
        for name, data in [*files.items(), (MANIFEST, _manifest_text(runs))]:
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
            if name != MANIFEST:
                written.append(outdir / name)
    finally:
        for _, tmp in temps:
            if tmp.exists():
                tmp.unlink()
    for name in stale:
        path = outdir / name
        if path.is_file() and not path.is_symlink():
            path.unlink()
    return written
