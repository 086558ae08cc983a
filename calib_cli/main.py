"""``calib`` command line: entry point, sub-commands and error handling.

Exit codes of every command, mapped here and only here (the exception
classes in :mod:`calib.errors` carry them):

* 0 success;
* 1 the result fails its check (unstable design, failed verification, stale
  files under ``--check``): :class:`~calib.errors.CheckFailed`;
* 2 bad input (config, scenario, sidecar, arguments, output directory):
  :class:`~calib.errors.CalibError` and its subclasses, argparse errors,
  and ``OSError`` on a path the user gave;
* 3 a tool the command needs is missing or failed (C compiler, emulator):
  :class:`~calib.errors.ToolError`;
* 4 an internal error (a bug): one line naming the exception.

Errors are one line per problem on stderr, never a traceback (set
``CALIB_TRACEBACK=1`` to see one for an internal error).
"""

from __future__ import annotations

import argparse
import os
import sys

from calib import __version__
from calib.errors import EXIT_BAD_INPUT, EXIT_CHECK_FAILED, EXIT_OK, EXIT_TOOL_FAILED, CalibError

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_TOOL_FAILED",
           "EXIT_INTERNAL"]

EXIT_FAILED = EXIT_CHECK_FAILED
EXIT_INTERNAL = 4


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints usage + exits 2
        # One line per problem, like every other error; the usage is one --help away.
        self.exit(EXIT_BAD_INPUT, f"calib: error: {' '.join(message.split())} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered."""
    from calib_cli import (a2l_epk_cmd, campaign_cmd, design_cmd, import_dcm_cmd, init_cmd, report_cmd,
                           simulate_cmd, sweep_cmd, verify_cmd)

    parser = _Parser(prog="calib", description="Anti-jerk eMPC calibration toolchain.")
    parser.add_argument("--version", action="version", version=f"calib {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    init_cmd.register(sub)
    design_cmd.register(sub)
    sweep_cmd.register(sub)
    simulate_cmd.register(sub)
    verify_cmd.register(sub)
    report_cmd.register(sub)
    import_dcm_cmd.register(sub)
    a2l_epk_cmd.register(sub)
    campaign_cmd.register(sub)
    return parser


def report(exc: CalibError, stream=None) -> int:
    """Print ``exc`` as ``calib: <label>: <problem>`` lines; return its exit code."""
    stream = stream or sys.stderr
    for line in exc.problems:
        print(f"calib: {exc.label}: {line}", file=stream)
    return exc.exit_code


def main(argv=None) -> int:
    """Run the CLI; returns the exit code (also used by the console script).

    Asks for one BLAS thread first, before any sub-command imports NumPy
    (:func:`calib.blas_threads.one_blas_thread`: every matrix is tiny).
    """
    from calib.blas_threads import one_blas_thread

    one_blas_thread()
    from codegen.files import producer

    parser = build_parser()
    args = parser.parse_args(argv)
    # Every file a command writes belongs to that command's run (manifest).
    token = producer.set(args.command)
    try:
        return int(args.run(args) or EXIT_OK)
    except CalibError as exc:
        sys.stdout.flush()
        return report(exc)
    except BrokenPipeError:
        # e.g. `calib design --json | head`: the reader left, nothing to report.
        sys.stderr.close()
        return EXIT_OK
    except KeyboardInterrupt:
        print("calib: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        # A path the user gave (unreadable config, unwritable OUTDIR, ...).
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"calib: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # noqa: BLE001 - the one place that turns a bug into one line
        if os.environ.get("CALIB_TRACEBACK"):
            raise
        msg = " ".join(str(exc).split())[:200]
        print(f"calib: internal error (a bug; CALIB_TRACEBACK=1 shows where): {type(exc).__name__}: {msg}",
              file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        producer.reset(token)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
