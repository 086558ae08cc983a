"""Results files of the benchmarks: the figures with the machine and the tree they were measured on.

    python -m bench.record NAME [-o FILE] [--figures FILE] [--keep KEY ...] -- COMMAND [ARG ...]

As a command it runs ``COMMAND`` (a benchmark script that writes its figures
as JSON) and writes ``bench/results/NAME.json`` (or ``-o FILE``): the
figures, the command and the machine (see :func:`finish`). In ``COMMAND``, ``{json}`` stands for a
temporary file the script writes its figures to, ``{tmp}`` for a temporary
folder (with ``--figures FILE``, the figures are read from ``{tmp}/FILE``;
``--keep`` keeps only those top-level keys of them), ``{src:REV}`` for this
repository's sources at commit ``REV`` (``git archive`` into ``{tmp}/HASH``,
the first 12 digits of the commit; the record's ``sources`` maps ``REV`` to
the full hash), e.g. for a script's ``--against SRC``; a leading ``python``
is this interpreter; it runs in the repository's root. The record's
``machine.seconds`` is the command's wall time. For example::

    python -m bench.record fast_paths -- python -m bench.fast_paths --json {json}

As a module it gives the same record to a script that writes its own
results file (``bench/run.py``): :func:`start` before measuring,
:func:`finish` after, :func:`write_json`.

``bench/render.py`` renders the documentation's tables from these files and
``tests/test_bench_tables.py`` checks that they agree.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
#: Where the committed results files live.
RESULTS = HERE / "results"
#: What a results file's ``machine`` holds (checked by tests/test_bench_tables.py).
MACHINE_FIELDS = ("cpu", "cores", "platform", "python", "gcc", "valgrind", "date", "seconds", "load_start",
                  "load_end", "commit", "dirty", "dirty_files")
#: Paths the ``dirty`` flag ignores: the benchmarks' own outputs (results files
#: and the pages rendered from them) are not code that was measured.
NOT_MEASURED = (":(exclude)bench/results", ":(exclude)*.md")


def _load() -> list:
    """1, 5 and 15 minute load averages (the machine's, all its jobs)."""
    return [round(x, 2) for x in os.getloadavg()]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _tool_version(cmd) -> str:
    """First output line of ``cmd``, or "not installed"."""
    if shutil.which(cmd[0]) is None:
        return "not installed"
    out = subprocess.run(cmd, capture_output=True, text=True)
    return (out.stdout or out.stderr).strip().splitlines()[0] if out.returncode == 0 else "unknown"


def git_state() -> dict:
    """``commit`` (HEAD, or None outside a git checkout), ``dirty`` and up to
    20 ``dirty_files``: tracked files that differ from HEAD, outside
    :data:`NOT_MEASURED`."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True)

    if shutil.which("git") is None or git("rev-parse", "--git-dir").returncode != 0:
        return {"commit": None, "dirty": None, "dirty_files": []}
    commit = git("rev-parse", "HEAD").stdout.strip()
    status = git("status", "--porcelain", "--untracked-files=no", "--", ".", *NOT_MEASURED).stdout
    files = sorted(line[3:] for line in status.splitlines() if line.strip())
    return {"commit": commit, "dirty": bool(files), "dirty_files": files[:20]}


def start(command: str) -> dict:
    """What is taken before measuring: the date (UTC), the load and a clock."""
    return {"command": command, "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "load_start": _load(), "t0": time.perf_counter()}


def finish(started: dict, **payload) -> dict:
    """The record of a run begun with :func:`start`.

    Returns
    -------
    dict
        ``command``; ``machine``: ``cpu`` (model), ``cores``, ``platform``,
        ``python``, ``gcc``, ``valgrind`` (versions), ``date`` (start, UTC),
        ``seconds`` (wall time of the run, s), ``load_start``, ``load_end``
        (1, 5, 15 min load averages), ``commit``, ``dirty``, ``dirty_files``
        (:func:`git_state`); then ``payload`` (the figures).
    """
    machine = {"cpu": _cpu_model(), "cores": os.cpu_count(), "platform": platform.platform(),
               "python": platform.python_version(), "gcc": _tool_version(["gcc", "-dumpfullversion"]),
               "valgrind": _tool_version(["valgrind", "--version"]), "date": started["date"],
               "seconds": round(time.perf_counter() - started["t0"], 1), "load_start": started["load_start"],
               "load_end": _load(), **git_state()}
    return {"command": started["command"], "machine": machine, **payload}


def write_json(path, record: dict) -> None:
    """``record`` as indented JSON with a final newline (stable bytes for git)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(record, indent=1, sort_keys=False) + "\n")


#: ``{src:REV}`` in a command: this repository's tree at REV.
SOURCES = re.compile(r"\{src:([^}]+)\}")


def extract_sources(rev: str, folder: Path) -> tuple[str, Path]:
    """This repository's tree at ``rev`` extracted into ``folder/HASH12``; ``(full hash, that path)``."""
    import io
    import tarfile

    found = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=REPO, capture_output=True,
                           text=True)
    if found.returncode != 0:
        raise ValueError(f"{{src:{rev}}}: not a commit of this repository")
    commit = found.stdout.strip()
    tar = subprocess.run(["git", "archive", "--format=tar", commit], cwd=REPO, capture_output=True, check=True).stdout
    dest = Path(folder) / commit[:12]
    with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
        archive.extractall(dest)
    return commit, dest


def _shown(command) -> str:
    """The command as a shell line, its ``{json}`` / ``{tmp}`` placeholders unquoted."""
    return " ".join(a if re.fullmatch(r"[\w@%+=:,./{}^-]+", a) else shlex.quote(a) for a in command)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--" not in argv:
        print("python -m bench.record: usage: NAME [--figures FILE] -- COMMAND [ARG ...]", file=sys.stderr)
        return 2
    cut = argv.index("--")
    p = argparse.ArgumentParser(prog="python -m bench.record", description=__doc__.splitlines()[0])
    p.add_argument("name", help="results file bench/results/NAME.json")
    p.add_argument("--figures", metavar="FILE", help="figures file the command writes in {tmp} (default: {json})")
    p.add_argument("--keep", nargs="+", metavar="KEY", help="keep only these top-level keys of the figures")
    p.add_argument("-o", "--output", metavar="FILE", help="results file (default bench/results/NAME.json)")
    args = p.parse_args(argv[:cut])
    command = argv[cut + 1:]
    if not command or not args.name.replace("_", "").isalnum():
        print(f"python -m bench.record: need a NAME of letters, digits and _ (got {args.name!r}) and a COMMAND",
              file=sys.stderr)
        return 2
    if not args.figures and not any("{json}" in a for a in command):
        print("python -m bench.record: the COMMAND must write its figures to {json} (or give --figures FILE)",
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        figures = Path(tmp) / (args.figures or "figures.json")
        sources = {}
        try:
            for rev in dict.fromkeys(m.group(1) for a in command for m in SOURCES.finditer(a)):
                sources[rev] = extract_sources(rev, Path(tmp))
        except ValueError as exc:
            print(f"python -m bench.record: {exc}", file=sys.stderr)
            return 2
        run = [SOURCES.sub(lambda m: str(sources[m.group(1)][1]), a) for a in command]
        run = [a.replace("{json}", str(Path(tmp) / "figures.json")).replace("{tmp}", tmp) for a in run]
        if run[0] == "python":
            run[0] = sys.executable
        started = start(_shown(command))
        code = subprocess.run(run, cwd=REPO).returncode
        if code != 0:
            print(f"python -m bench.record: {_shown(command)} exited {code}; {args.name}.json not written",
                  file=sys.stderr)
            return 1
        data = json.loads(figures.read_text())
        if args.keep:
            missing = [k for k in args.keep if not isinstance(data, dict) or k not in data]
            if missing:
                print(f"python -m bench.record: the figures have no {', '.join(missing)}", file=sys.stderr)
                return 1
            data = {k: data[k] for k in args.keep}
        rec = finish(started, figures=data)
        if sources:
            rec["sources"] = {rev: commit for rev, (commit, _) in sources.items()}
    out = Path(args.output) if args.output else RESULTS / f"{args.name}.json"
    write_json(out, rec)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
