"""Start-up time of the ``calib`` command line, as ratios against bare Python, in one run.

    python bench/startup.py [--repeat N] [--against SRC]

Every case runs in a fresh interpreter (this one's ``sys.executable``, so the
installed packages), ``N`` times (default 7), the cases interleaved so a
change of the machine's load hits all of them alike; it prints the median
and the minimum wall time and both over bare ``python -c pass``. ``calib``
is run as the console script runs it (``from calib_cli.main import main``).

``--against SRC`` also runs every case with ``PYTHONPATH=SRC``: another
checkout's sources (e.g. ``git archive COMMIT | tar -x -C SRC``), measured
in the same run, and gives its times over ours. What is imported (not how
long it takes) is asserted by ``tests/test_cli_startup.py``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

CALIB = "import sys; from calib_cli.main import main; sys.exit(main(sys.argv[1:]))"
#: (label, interpreter arguments)
CASES = (
    ("python -c pass", ["-c", "pass"]),
    ("calib --help", ["-c", CALIB, "--help"]),
    ("calib init > /dev/null", ["-c", CALIB, "init"]),
    ("calib sweep --help", ["-c", CALIB, "sweep", "--help"]),
    ("calib design (a whole command)", ["-c", CALIB, "design"]),
)


def _env(src):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if src is not None:
        env["PYTHONPATH"] = src
    return env


def _time(args, env) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True)
    return time.perf_counter() - t0


def measure(repeat: int, against=None) -> dict:
    """``{(tree, label): [seconds, ...]}`` for tree ``ours`` (and ``theirs`` with ``against``)."""
    trees = {"ours": _env(None)}
    if against is not None:
        trees["theirs"] = _env(os.path.abspath(against))
    runs = {(tree, label): [] for tree in trees for label, _ in CASES}
    for tree, env in trees.items():  # warm the file cache once
        for _, args in CASES:
            _time(args, env)
    for _ in range(repeat):
        for tree, env in trees.items():
            for label, args in CASES:
                runs[tree, label].append(_time(args, env))
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7, help="runs of every case (default 7)")
    ap.add_argument("--against", metavar="SRC", help="also run another checkout's sources (PYTHONPATH=SRC)")
    args = ap.parse_args(argv)
    runs = measure(args.repeat, args.against)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"start-up, {args.repeat} runs each, interleaved; load average {load:.1f}")
    trees = ["ours"] + (["theirs"] if args.against else [])
    for tree in trees:
        base = runs[tree, CASES[0][0]]
        b_med, b_min = statistics.median(base), min(base)
        print(f"\n{tree}{' (' + args.against + ')' if tree == 'theirs' else ''}:")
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
