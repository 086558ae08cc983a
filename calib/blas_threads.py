"""One BLAS thread for a process whose matrices are tiny.

Every matrix of the design, the verification and the plant is 2x2 to 6x6,
stacked by the thousand: a BLAS or LAPACK call on one of them is far too
small to share between threads, but OpenBLAS (numpy and scipy each load
their own copy) starts a thread per core anyway and lets it spin waiting
for work. On a 2-core machine that spinning thread doubles the CPU time of
``calib verify`` and makes its wall time depend on the machine's load
(measured: ``python -m bench.fast_paths``, row ``blas``).

:func:`one_blas_thread` sets the thread count through the environment
variables the BLAS libraries read **when they are loaded**, so it must run
before NumPy is imported: the ``calib`` command calls it first thing
(:func:`calib_cli.main.main`), and so does the test session
(``tests/conftest.py``). Child processes inherit it (Dask's workers set the
same variables themselves). A variable already set is left alone: whoever
set it chose.

Why not ``threadpoolctl``: it changes the limit at run time, after the
libraries are loaded, but only of those loaded at the moment of the call;
the command line imports NumPy lazily, inside each sub-command, so a call at
the entry point would find nothing to limit, and a call at every place that
uses tiny matrices would cost a library scan each time.
"""

from __future__ import annotations

import os
import sys

__all__ = ["BLAS_THREAD_VARIABLES", "one_blas_thread"]

#: Read at load time by OpenBLAS (pthreads and OpenMP builds), MKL and any OpenMP runtime.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread(environ=None) -> bool:
    """Ask for one BLAS thread (each variable of :data:`BLAS_THREAD_VARIABLES` not yet set).

    Parameters
    ----------
    environ : mapping, optional
        The environment to change (default ``os.environ``).

    Returns
    -------
    bool
        True when NumPy was not imported yet, so this process gets one
        thread; False when it was (the BLAS already runs with the count it
        had; the variables still reach child processes).
    """
    env = os.environ if environ is None else environ
    for name in BLAS_THREAD_VARIABLES:
        env.setdefault(name, "1")
    return "numpy" not in sys.modules
