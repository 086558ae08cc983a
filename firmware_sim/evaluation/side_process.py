"""One computation in a forked child process while the caller goes on.

The release gate's two simulations (the batch over the robustness box and
the robust check of ``empc_lash``) are independent and each takes about as
long as the other; on a machine with two cores or more the gate runs the
second in a child process, so ``calib sweep`` / ``calib verify`` wait for
the longer of the two instead of their sum. The child is forked: it starts
with the caller's memory (no re-import, nothing pickled on the way in) and
sends its result back pickled. Where ``fork`` is not available (Windows,
and macOS defaults), or with one core, the computation runs inline; the
result is the same either way (the child computes exactly what the caller
would, on the same single BLAS thread).
"""

from __future__ import annotations

import multiprocessing
import os
from typing import Callable

__all__ = ["can_fork", "start"]


def can_fork() -> bool:
    """A child process can run beside this one: ``fork`` exists, there is a
    second core, and this process may have children (a daemonic one, such as
    a worker of a process pool, may not)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores > 1 and "fork" in multiprocessing.get_all_start_methods() and not multiprocessing.current_process().daemon


def start(fn: Callable, *args, parallel: bool | None = None) -> Callable[[], object]:
    """Start ``fn(*args)``; returns ``wait()``, which gives its value (or raises its exception).

    Parameters
    ----------
    fn : callable
        Its value and any exception it raises must pickle.
    parallel : bool, optional
        Run in a forked child (default: when :func:`can_fork`); False runs
        ``fn`` inline, before this returns.
    """
    if not (can_fork() if parallel is None else parallel):
        value = fn(*args)
        return lambda: value
    ctx = multiprocessing.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)

    def child():
        try:
            outcome = (True, fn(*args))
        except BaseException as exc:  # noqa: BLE001 - handed to the parent, which raises it
            outcome = (False, exc)
        try:
            send.send(outcome)
        except Exception as exc:  # noqa: BLE001 - a value or error that does not pickle: say what it was
            send.send((False, RuntimeError(f"{getattr(fn, '__name__', 'computation')}: its "
                                           f"{'result' if outcome[0] else 'error ' + repr(outcome[1])} could not be "
                                           f"sent back ({exc})")))
        send.close()

    proc = ctx.Process(target=child, daemon=True)
    proc.start()
    send.close()

    def wait():
        try:
            ok, value = receive.recv()
        except EOFError:
            proc.join()
            raise RuntimeError(f"{getattr(fn, '__name__', 'computation')}: its process ended without a result "
                               f"(exit code {proc.exitcode})") from None
        finally:
            receive.close()
        proc.join()
        if not ok:
            raise value
        return value

    return wait
