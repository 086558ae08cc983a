"""Start-up time of the ``calib`` command line, as ratios against bare Python, in one run.

    python bench/startup.py [--repeat N] [--against SRC | --against-commit REV] [--json FILE]

Every case runs in a fresh interpreter (this one's ``sys.executable``, so the
installed packages), ``N`` times (default 7), the cases interleaved so a
change of the machine's load hits all of them alike; it prints the median
and the minimum wall time and both over bare ``python -c pass``. ``calib``
is run as the console script runs it (``from calib_cli.main import main``).

``--against SRC`` also runs every case with ``PYTHONPATH=SRC``: another
checkout's sources (e.g. ``git archive COMMIT | tar -x -C SRC``), measured
in the same run, and gives its times over ours; ``--against-commit REV``
does the same with this repository's sources at ``REV`` (``git archive``),
and records the commit. Each tree's import time of ``calib --help``
(``python -X importtime``, the sum of every module's own time) is measured
once per run as well. ``--json FILE`` writes the figures
(``python -m bench.record startup -- python bench/startup.py ... --json
{json}`` adds the machine: bench/results/startup.json). What is imported
(not how long it takes) is asserted by ``tests/test_cli_startup.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CALIB = "import sys; from calib_cli.main import main; sys.exit(main(sys.argv[1:]))"
#: (label, interpreter arguments)
CASES = (
    ("python -c pass", ["-c", "pass"]),
    ("calib --help", ["-c", CALIB, "--help"]),
    ("calib init > /dev/null", ["-c", CALIB, "init"]),
    ("calib sweep --help", ["-c", CALIB, "sweep", "--help"]),
    ("calib design (a whole command)", ["-c", CALIB, "design"]),
    # What the metrics' jerk filter used to import: why it is a closed form now.
    ("import scipy.signal", ["-c", "import scipy.signal"]),
)


def _env(src):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if src is not None:
        env["PYTHONPATH"] = src
    return env


def _time(args, env, cwd) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True, cwd=cwd)
    return time.perf_counter() - t0


def measure(repeat: int, against=None, cwd=None) -> dict:
    """``{(tree, label): [seconds, ...]}`` for tree ``ours`` (and ``theirs`` with ``against``).

    ``cwd`` should be an empty folder: ``python -c`` puts its working folder
    first on sys.path, so a checkout's sources there would shadow both the
    installed packages and ``PYTHONPATH``.
    """
    trees = {"ours": _env(None)}
    if against is not None:
        trees["theirs"] = _env(os.path.abspath(against))
    runs = {(tree, label): [] for tree in trees for label, _ in CASES}
    for tree, env in trees.items():  # warm the file cache once
        for _, args in CASES:
            _time(args, env, cwd)
    for _ in range(repeat):
        for tree, env in trees.items():
            for label, args in CASES:
                runs[tree, label].append(_time(args, env, cwd))
    return runs


def import_ms(env, cwd=None) -> float:
    """Milliseconds of imports of ``calib --help`` (``-X importtime``: the sum of every module's self time)."""
    err = subprocess.run([sys.executable, "-X", "importtime", "-c", CALIB, "--help"], env=env, cwd=cwd,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=True).stderr
    # Lines: "import time: SELF_US | CUMULATIVE_US | NAME"; the first is the header.
    return sum(int(line.split(":", 1)[1].split("|")[0]) for line in err.splitlines()
               if line.startswith("import time:") and line.split(":", 1)[1].split("|")[0].strip().isdigit()) / 1e3


def _archive(rev: str, folder: str) -> str:
    """Extract this repository's tree at ``rev`` into ``folder``; return the full commit hash."""
    commit = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=REPO, capture_output=True,
                            text=True)
    if commit.returncode != 0:
        raise SystemExit(f"bench/startup.py: --against-commit {rev}: not a commit of this repository")
    tar = subprocess.run(["git", "archive", "--format=tar", commit.stdout.strip()], cwd=REPO, capture_output=True,
                         check=True).stdout
    with tempfile.TemporaryFile() as fh:
        fh.write(tar)
        fh.seek(0)
        with tarfile.open(fileobj=fh) as archive:
            archive.extractall(folder)
    return commit.stdout.strip()


def figures(runs: dict, repeat: int, against_label, against_commit, imports: dict) -> dict:
    """The run as JSON: per tree and case the runs (s), median, min and both over ``python -c pass``."""
    out = {"repeat": repeat, "against": against_label, "against_commit": against_commit, "cases": [],
           "import_ms": imports}
    for label, args in CASES:
        case = {"case": label, "args": args[2:] if args[:2] == ["-c", CALIB] else args}
        for tree in imports:
            t, base = runs[tree, label], runs[tree, CASES[0][0]]
            case[tree] = {"runs": t, "median": statistics.median(t), "min": min(t),
                          "over_python_median": statistics.median(t) / statistics.median(base),
                          "over_python_min": min(t) / min(base)}
        out["cases"].append(case)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7, help="runs of every case (default 7)")
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--against", metavar="SRC", help="also run another checkout's sources (PYTHONPATH=SRC)")
    which.add_argument("--against-commit", metavar="REV", help="also run this repository's sources at REV")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1 (got {args.repeat})")
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as empty:
        commit = None
        if args.against_commit:
            commit = _archive(args.against_commit, tmp)
            args.against = tmp
        # The results name a commit, never a folder of this machine.
        against = f"commit {commit}" if commit else ("the sources given by --against" if args.against else None)
        runs = measure(args.repeat, args.against, empty)
        imports = {"ours": import_ms(_env(None), empty)}
        if args.against:
            imports["theirs"] = import_ms(_env(os.path.abspath(args.against)), empty)
        fig = figures(runs, args.repeat, against, commit, imports)
        shown = against if commit else args.against
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=1) + "\n")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"start-up, {args.repeat} runs each, interleaved; load average {load:.1f}")
    trees = ["ours"] + (["theirs"] if args.against else [])
    for tree in trees:
        base = runs[tree, CASES[0][0]]
        b_med, b_min = statistics.median(base), min(base)
        print(f"\n{tree}{' (' + shown + ')' if tree == 'theirs' else ''}: imports of calib --help "
              f"{imports[tree]:.0f} ms")
        print(f"{'case':<32} {'median s':>9} {'min s':>7} {'/ python: median':>17} {'min':>6}")
        for label, _ in CASES:
            t = runs[tree, label]
            print(f"{label:<32} {statistics.median(t):9.3f} {min(t):7.3f} {statistics.median(t) / b_med:17.1f} "
                  f"{min(t) / b_min:6.1f}")
    if args.against:
        print(f"\n{'case':<32} {'theirs / ours: median':>22} {'min':>6}")
        for label, _ in CASES[1:]:
            ours, theirs = runs["ours", label], runs["theirs", label]
            print(f"{label:<32} {statistics.median(theirs) / statistics.median(ours):22.1f} "
                  f"{min(theirs) / min(ours):6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
