"""Progress shown on the terminal for long CLI runs (stderr, so stdout stays data)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class TerminalProgress:
    """A one-line progress bar on a terminal, plain stage lines elsewhere.

    Call it as ``progress(stage, fraction)`` with ``fraction`` in [0, 1]: the shape of
    the planner's ``progress`` callbacks. Silent when ``quiet``.
    """

    def __init__(self, stream: TextIO | None = None, *, quiet: bool = False) -> None:
        self._stream = stream or sys.stderr
        self._tty = self._stream.isatty()
        self._quiet = quiet
        self._stage = ""
        self._started = time.monotonic()
        self._last_draw = 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        """Report that `stage` is `fraction` done."""
        if self._quiet:
            return
        now = time.monotonic()
        if stage != self._stage:
            if self._stage:
                self._finish_line()
            self._stage, self._started = stage, now
            if not self._tty:
                self._stream.write(f"{stage} ...\n")
                self._stream.flush()
        if self._tty and (now - self._last_draw > 0.1 or fraction >= 1.0):
            width = 24
            filled = round(width * min(max(fraction, 0.0), 1.0))
            bar = "#" * filled + "-" * (width - filled)
            self._stream.write(f"\r{stage:<28} [{bar}] {100 * fraction:5.1f}%")
            self._stream.flush()
            self._last_draw = now

    def _finish_line(self) -> None:
        if self._tty:
            elapsed = time.monotonic() - self._started
            self._stream.write(f"\r{self._stage:<28} done in {elapsed:.1f} s{' ' * 20}\n")
            self._stream.flush()

    def close(self) -> None:
        """End the current line."""
        if self._stage and not self._quiet:
            self._finish_line()
        self._stage = ""
