"""``calib`` command line: entry point, sub-commands and error handling.

Exit codes: 0 success; 1 the result fails its check (unstable design,
failed verification); 2 bad input (config, arguments, files). Errors are
one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from calib import __version__
from calib.errors import CalibError, UnstableDesignError

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints usage + exits 2
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"calib: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered."""
    from calib_cli import design_cmd, report_cmd, simulate_cmd, sweep_cmd, verify_cmd

    parser = _Parser(prog="calib", description="Anti-jerk eMPC calibration toolchain.")
    parser.add_argument("--version", action="version", version=f"calib {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    design_cmd.register(sub)
    sweep_cmd.register(sub)
    simulate_cmd.register(sub)
    verify_cmd.register(sub)
    report_cmd.register(sub)
    return parser


def main(argv=None) -> int:
    """Run the CLI; returns the exit code (also used by the console script)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or EXIT_OK)
    except UnstableDesignError as exc:
        print(f"calib: unstable: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except CalibError as exc:
        print(f"calib: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # e.g. `calib design --json | head`: the reader left, nothing to report.
        sys.stderr.close()
        return EXIT_OK
    except KeyboardInterrupt:
        print("calib: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
