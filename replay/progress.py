"""A small progress bar on stderr: done/total, rate, ETA. Silent when ``quiet``."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Call ``update(done, total)`` as work advances; ``close()`` prints the final line.

    Redraws at most every ``interval_s`` seconds. On a non-terminal stream it
    prints one line per redraw instead of rewriting the line.
    """

    def __init__(
        self,
        label: str,
        *,
        quiet: bool = False,
        stream: TextIO | None = None,
        unit: str = "frames",
        interval_s: float = 0.5,
    ) -> None:
        self.label = label
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.unit = unit
        self.interval_s = interval_s
        self._start = time.monotonic()
        self._last = 0.0
        self._done = 0
        self._total: int | None = None
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, done: int, total: int | None = None) -> None:
        self.update(done, total)

    def update(self, done: int, total: int | None = None) -> None:
        """Record progress; redraw if the interval has passed."""
        self._done = done
        if total is not None:
            self._total = total
        now = time.monotonic()
        if not self.quiet and now - self._last >= self.interval_s:
            self._last = now
            self._draw(final=False)

    def line(self) -> str:
        """The current status line."""
        elapsed = max(time.monotonic() - self._start, 1e-9)
        rate = self._done / elapsed
        if self._total:
            frac = min(self._done / self._total, 1.0)
            width = 24
            bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
            eta = (self._total - self._done) / rate if rate > 0 else float("inf")
            eta_s = f"ETA {eta:4.0f}s" if eta != float("inf") else "ETA   ?s"
            return (
                f"{self.label}: [{bar}] {self._done}/{self._total} {self.unit} "
                f"{rate:6.1f}/s {eta_s}"
            )
        return f"{self.label}: {self._done} {self.unit} {rate:6.1f}/s {elapsed:5.1f}s"

    def _draw(self, *, final: bool) -> None:
        text = self.line()
        if self._tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Print the final line (unless quiet)."""
        if not self.quiet:
            self._draw(final=True)
