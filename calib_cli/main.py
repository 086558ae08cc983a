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

Start-up: only the module of the sub-command being run is imported (and it
imports numpy, scipy, pydantic, matplotlib, Dask only where it uses them),
so ``calib --help``, ``calib init`` and the argument errors of every command
start at once (``tests/test_cli_startup.py``; ``python bench/startup.py``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from calib import __version__
from calib.errors import EXIT_BAD_INPUT, EXIT_CHECK_FAILED, EXIT_OK, EXIT_TOOL_FAILED, CalibError

__all__ = ["main", "build_parser", "COMMANDS", "EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_TOOL_FAILED",
           "EXIT_INTERNAL"]

EXIT_FAILED = EXIT_CHECK_FAILED
EXIT_INTERNAL = 4

#: Every sub-command, in the order of ``calib --help``: (name, module in
#: ``calib_cli``, one-line help). The help is the one the module's
#: ``register`` gives (``tests/test_cli_startup.py`` checks they agree); it
#: is repeated here so listing the commands imports none of them.
COMMANDS = (
    ("init", "init_cmd", "write the annotated default config (to stdout without FILE)"),
    ("design", "design_cmd", "design eMPC, LQR and observer at one operating point"),
    ("sweep", "sweep_cmd", "design, verify and write gain maps over mass x gear ratio"),
    ("simulate", "simulate_cmd", "run a scenario in closed loop with the hybrid backlash plant"),
    ("verify", "verify_cmd", "re-check a map: stability, robustness box, closed-loop batch simulation"),
    ("report", "report_cmd", "write the release report of a map: one self-contained HTML page"),
    ("import-dcm", "import_dcm_cmd", "re-verify a DCM file edited in a calibration tool and write a new map bundle"),
    ("a2l-epk", "a2l_epk_cmd", "copy the address of <name>_epk into ADDR_EPK of an A2L updated from the ELF"),
    ("identify", "identify_cmd", "estimate k, c, backlash, inertia and road load from tip-in / tip-out traces"),
    ("sil", "sil_cmd", "run the C loop with the plant as an XCP slave (UDP, loopback) for a calibration tool"),
    ("campaign", "campaign_cmd", "Monte-Carlo campaign: many vehicle variants in closed loop, on a Dask cluster"),
)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints usage + exits 2
        # One line per problem, like every other error; the usage is one --help away.
        self.exit(EXIT_BAD_INPUT, f"calib: error: {' '.join(message.split())} (see: {self.prog} --help)\n")


def build_parser(commands=None) -> argparse.ArgumentParser:
    """The argument parser.

    Parameters
    ----------
    commands : collection of str, optional
        Sub-commands whose modules are imported and whose arguments are
        registered in full; the others are listed by name and help only.
        Default: every sub-command.
    """
    parser = _Parser(prog="calib", description="Anti-jerk eMPC calibration toolchain.")
    parser.add_argument("--version", action="version", version=f"calib {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, module, help_text in COMMANDS:
        if commands is None or name in commands:
            importlib.import_module(f"calib_cli.{module}").register(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def _command_of(argv) -> str | None:
    """The sub-command named in ``argv`` (its first word that is not an option), if any."""
    for word in argv:
        if not word.startswith("-"):
            return word
        if word == "--":
            return None
    return None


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
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser({_command_of(argv)})
    args, extra = parser.parse_known_args(argv)
    if extra:
        # Unknown words belong to the sub-command: its --help lists the flags it takes.
        parser.exit(EXIT_BAD_INPUT, f"calib: error: unrecognized arguments: {' '.join(extra)} "
                                    f"(see: calib {args.command} --help)\n")
    from codegen.files import producer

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
