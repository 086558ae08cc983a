"""One BLAS thread (calib/blas_threads.py): set before NumPy loads, by the CLI and the test session."""

import os
import subprocess
import sys

from calib.blas_threads import BLAS_THREAD_VARIABLES, one_blas_thread


def test_sets_what_is_unset_and_keeps_what_was_chosen():
    env = {"OMP_NUM_THREADS": "4"}
    assert one_blas_thread(env) is False  # this process has NumPy loaded already
    assert env == {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "4", "MKL_NUM_THREADS": "1"}


def test_the_test_session_runs_with_one_blas_thread():
    # conftest.py asked before importing NumPy; an explicit setting of the caller is kept.
    assert all(os.environ.get(v) for v in BLAS_THREAD_VARIABLES)


def test_the_cli_asks_before_numpy_is_loaded():
    """Importing the entry point loads no NumPy, and main() sets the variables
    first: a fresh `calib` process starts its BLAS with one thread."""
    code = ("import os, sys\n"
            "import calib_cli.main as m\n"
            "before = 'numpy' in sys.modules\n"
            "rc = m.main(['design'])\n"
            f"print(before, [os.environ.get(v) for v in {BLAS_THREAD_VARIABLES!r}], 'numpy' in sys.modules, rc)\n")
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split("\n")[-2] == "False ['1', '1', '1'] True 0"  # NumPy came with the design, after the call
