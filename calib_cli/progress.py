"""A minimal progress bar on stderr, silent when stderr is not a terminal."""

from __future__ import annotations

import sys

__all__ = ["ProgressBar"]


class ProgressBar:
    """Callable ``bar(done, total)``; draws only on a TTY and when enabled."""

    def __init__(self, label: str, enabled: bool = True, stream=None, width: int = 30):
        self.stream = stream or sys.stderr
        self.enabled = enabled and getattr(self.stream, "isatty", lambda: False)()
        self.label = label
        self.width = width

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        filled = int(self.width * done / total)
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {100 * done // total:3d}%")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()
