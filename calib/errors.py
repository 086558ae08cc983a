"""Exception types of the calibration toolchain, each with its CLI exit code.

They subclass builtins (as python-control does) so callers can catch them
generically. The ``calib`` command maps them to exit codes through the
``exit_code`` attribute, in one place (``calib_cli/main.py``), and never
prints a traceback:

==========================  ====  ==========================================
class                       exit  meaning
==========================  ====  ==========================================
:class:`CheckFailed`        1     the result fails its check (unstable
                                  design, failed verification, stale files)
:class:`CalibError`,        2     bad input: config, scenario, sidecar,
:class:`ConfigError`,             arguments, output directory; a design that
:class:`DesignError`              cannot be computed from the config
:class:`ToolError`          3     a tool the command needs is missing or
                                  failed (C compiler, emulator, a built
                                  library that does not load)
==========================  ====  ==========================================
"""

from __future__ import annotations

from typing import Iterable, Union

__all__ = [
    "EXIT_OK",
    "EXIT_CHECK_FAILED",
    "EXIT_BAD_INPUT",
    "EXIT_TOOL_FAILED",
    "CalibError",
    "ConfigError",
    "DesignError",
    "CheckFailed",
    "UnstableDesignError",
    "VerificationFailed",
    "ToolError",
]

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_TOOL_FAILED = 3


class CalibError(ValueError):
    """Base class of every error the toolchain reports to a user (bad input).

    Parameters
    ----------
    problems : str or iterable of str
        One problem per line; each names the file or flag, the field and the
        rule. ``str(err)`` joins them with newlines.
    """

    exit_code = EXIT_BAD_INPUT
    #: Word after ``calib:`` on each stderr line.
    label = "error"

    def __init__(self, problems: Union[str, Iterable[str]] = ""):
        lines = [problems] if isinstance(problems, str) else [str(p) for p in problems]
        # A problem is one line: newlines inside one (e.g. from a tool's
        # message) would read as several problems.
        # (splitlines: every character Python treats as a line break.)
        self.problems = [" ".join(line.splitlines()) for line in lines] or [""]
        super().__init__("\n".join(self.problems))


class ConfigError(CalibError):
    """An input file (config, scenario, map) or argument is missing or invalid."""


class DesignError(CalibError):
    """A design cannot be computed (e.g. a singular or unobservable model).

    The message names the config fields involved and the operating point.
    """


class CheckFailed(CalibError):
    """The command ran, and its result fails the check it applies (exit 1)."""

    exit_code = EXIT_CHECK_FAILED
    label = "failed"


class UnstableDesignError(DesignError, CheckFailed):
    """A design was computed but its closed loop is not stable enough."""

    exit_code = EXIT_CHECK_FAILED
    label = "unstable"


class VerificationFailed(CheckFailed):
    """A map fails its verification (sweep, simulate, verify)."""


class ToolError(CalibError, RuntimeError):
    """A tool the command needs is missing or failed (exit 3, not bad input)."""

    exit_code = EXIT_TOOL_FAILED
    label = "tool failed"
