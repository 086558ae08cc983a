"""Exception types of the calibration toolchain.

They subclass builtins (as python-control does) so callers can catch them
generically, and the CLI maps them to exit codes without tracebacks.
"""

__all__ = ["CalibError", "ConfigError", "DesignError", "UnstableDesignError"]


class CalibError(ValueError):
    """Base class of every error the toolchain reports to a user."""


class ConfigError(CalibError):
    """An input file (config, scenario, map) is missing or invalid.

    The message is one line and names the file, the field and the rule.
    """


class DesignError(CalibError):
    """A design cannot be computed (e.g. a singular or unobservable model)."""


class UnstableDesignError(DesignError):
    """A design was computed but its closed loop is not stable enough."""
