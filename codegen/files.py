"""Writing outputs without touching a file the tool did not write.

The rule, for every command:

* **A command removes a file only if its own earlier run wrote it there**
  (the folder's manifest lists it for that command) and this run does not
  write it again. It never removes, and never replaces, a file the tool did
  not write: a same-named file that no run in the manifest wrote (yours, or
  one written before the folder had a manifest) stops the run, one line per
  file, nothing written, unless it already holds exactly the bytes the run
  would write.
* **A set of files in an output folder** (``sweep``, ``import-dcm``,
  ``simulate``, ``verify -o``, ``report``, ``campaign``'s results) goes
  through :func:`write_files_atomic`. ``OUTDIR/.calib-manifest.json`` lists
  per run (per command; for ``sweep`` and ``import-dcm`` per map name, so
  several maps share a folder) the files it wrote there. A run

  1. refuses foreign same-named files (above);
  2. writes every file (and the new manifest) to a temporary file in
     OUTDIR; if any of that fails, OUTDIR is left exactly as it was;
  3. renames them into place (each rename is atomic);
  4. removes the files the same run key wrote last time and did not write
     again (stale CSVs of controllers no longer run, PNGs of an earlier
     ``--plot``), and only those. A file written by this run belongs to
     this run from now on (the bundle's shared ``aj_*`` files of two maps).
* **One file the user names** (``a2l-epk FW.a2l [-o OUT.a2l]``, ``init
  FILE``) goes through :func:`write_file_atomic`: a temporary file in the
  same folder renamed over it, no manifest, nothing else touched. Such a
  file usually sits in a folder of another kind (a firmware build, the
  user's A2L files), which must not gain a manifest nor lose a file.

The run key comes from :data:`producer` (the ``calib`` CLI sets it to the
sub-command), so a new writer gets the rule without doing anything. The
manifest is deterministic (sorted, no timestamps), like every output.
(``campaign``'s chunk files are its resumable state, written one by one:
:mod:`campaign.runner` keeps them in ``OUTDIR/variants/``, which it owns.)
"""

from __future__ import annotations

import contextvars
import json
import os
import stat
import tempfile
from pathlib import Path

from calib.errors import ConfigError

__all__ = ["write_files_atomic", "write_file_atomic", "foreign_files", "read_manifest", "check_output_dir",
           "missing_folders", "MANIFEST", "producer", "OutputDirError"]

#: File name of the manifest in an output directory.
MANIFEST = ".calib-manifest.json"

#: Name of the command whose run is being written (set by the CLI).
producer: contextvars.ContextVar[str] = contextvars.ContextVar("calib_producer", default="calib")


class OutputDirError(ConfigError):
    """OUTDIR exists and is not a directory, or holds a file of the same name
    the tool did not write (the CLI reports it as bad input, exit 2)."""


def missing_folders(path) -> list:
    """The folders ``mkdir(parents=True)`` of ``path`` would create, ``path`` first: what to remove
    again to leave the file system as it was."""
    out = []
    for folder in (Path(path), *Path(path).parents):
        if folder.exists() or folder.is_symlink():
            break
        out.append(folder)
    return out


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


def _same_bytes(path: Path, data: bytes) -> bool:
    try:
        return path.is_file() and not path.is_symlink() and path.stat().st_size == len(data) \
            and path.read_bytes() == data
    except OSError:
        return False


def foreign_files(outdir, files: dict[str, bytes | None]) -> list[str]:
    """One problem line per file of ``files`` that would replace a file the tool did not write.

    A name is the tool's when any run of OUTDIR's manifest lists it. Any
    other existing entry of that name (a file, a link, a folder) is foreign,
    unless it is a plain file that already holds exactly ``files[name]``
    (replacing it loses nothing; ``None``: content not known yet, a check
    before the run computes it).
    """
    outdir = Path(outdir)
    if not outdir.is_dir():
        return []
    owned = {n for names in read_manifest(outdir).values() for n in names}
    out = []
    for name in sorted(files):
        path = outdir / name
        if name in owned or not (path.exists() or path.is_symlink()) or (
                files[name] is not None and _same_bytes(path, files[name])):
            continue
        out.append(f"{path}: exists and calib did not write it (not in {MANIFEST}); nothing written: "
                   "move it away or choose another output directory")
    return out


def write_files_atomic(outdir, files: dict[str, bytes], run: str | None = None) -> list[Path]:
    """Write one run's files: every file or none, then drop the run's stale files.

    Parameters
    ----------
    outdir : path
        Created if missing.
    files : dict
        File name (no directory part) -> content.
    run : str, optional
        Run key the files belong to; default :data:`producer`.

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
        ``outdir`` exists and is not a directory, or a file of ``files``
        would replace a file the tool did not write (:func:`foreign_files`);
        nothing is written.
    """
    outdir = check_output_dir(outdir)
    run = run or producer.get()
    for name in files:
        if not _plain_name(name):
            raise ValueError(f"output file name {name!r} is not a plain file name")
    foreign = foreign_files(outdir, files)
    if foreign:
        raise OutputDirError(foreign)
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


def write_file_atomic(path, data: bytes) -> Path:
    """Write (or replace) the one file ``path`` the user named; touch nothing else.

    The bytes go to a temporary file in the same folder, which is then
    renamed over ``path`` (atomic: ``path`` is always either the old or the
    complete new file). No manifest, nothing removed. A symbolic link is
    followed (its target is replaced, as an editor saving the file would);
    a replaced file keeps its permission bits, a new one gets 0644.

    Returns
    -------
    Path
        The path written (the link's target for a link).

    Raises
    ------
    OSError
        The folder does not exist or cannot be written, or ``path`` is a
        folder; ``path`` is then unchanged and no temp file is left.
    """
    path = Path(path)
    target = path.resolve() if path.is_symlink() else path
    if target.is_dir():
        raise IsADirectoryError(21, "is a directory", str(path))
    mode = stat.S_IMODE(target.stat().st_mode) if target.is_file() else 0o644
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target
