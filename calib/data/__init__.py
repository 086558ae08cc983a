"""Package data of :mod:`calib`: the built-in default config ``default.yaml`` (the thesis van).

Read without importing the config validation (pydantic, numpy), so ``calib
init`` starts at once; :mod:`calib.config` re-exports :func:`default_config_text`.
"""

from importlib import resources

__all__ = ["default_config_text"]


def default_config_text() -> str:
    """Text of the built-in default configuration (the thesis van)."""
    return resources.files(__name__).joinpath("default.yaml").read_text(encoding="utf-8")
