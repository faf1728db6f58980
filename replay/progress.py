"""Progress on stderr for the long stages, through ``tqdm``.

On a terminal a ``tqdm`` bar redraws in place (done/total, rate, ETA). On anything
else (a pipe, a log file, a test's captured stream) nothing is redrawn and no
carriage return is written: :meth:`Progress.close` prints one plain summary line
(``detect: 300/300 frames in 4.2 s (71.4 frames/s)``). ``quiet`` prints nothing.
"""

from __future__ import annotations

import os
import sys
import time
from types import TracebackType
from typing import Any, TextIO


def is_terminal(stream: Any) -> bool:
    """True when ``stream`` is an interactive terminal (``isatty()``)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


FALLBACK_COLUMNS = 80
FALLBACK_ROWS = 24
"""Bar size on a terminal that reports no size (0 x 0: some serial consoles and ptys),
where tqdm would otherwise draw nothing."""


def _columns(stream: Any) -> int | None:
    """The terminal's width in columns, None when it reports none."""
    try:
        return os.get_terminal_size(stream.fileno()).columns or None
    except (AttributeError, OSError, ValueError):
        return None


class Progress:
    """Call ``update(done, total)`` (or the object itself) as work advances, ``status(text)``
    for a free-form status (e.g. capture's per-sensor rates), ``close()`` at the end.

    ``unit`` names what is counted (``frames``, ``messages``). Use as a context manager
    or call :meth:`close`; closing twice is harmless.
    """

    def __init__(
        self,
        label: str,
        *,
        quiet: bool = False,
        stream: TextIO | None = None,
        unit: str = "frames",
        total: int | None = None,
    ) -> None:
        self.label = label
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.unit = unit
        self.done = 0
        self.total = total
        self.text = ""
        self._start = time.monotonic()
        self._closed = False
        self._bar: Any = None
        if not quiet and is_terminal(self.stream):
            from tqdm import tqdm

            width = _columns(self.stream)  # None: a terminal that reports no size
            self._bar = tqdm(
                total=total,
                desc=label,
                unit=f" {unit}",
                file=self.stream,
                mininterval=0.25,
                ncols=None if width else FALLBACK_COLUMNS,
                nrows=None if width else FALLBACK_ROWS,
                dynamic_ncols=bool(width),
                leave=True,
            )

    def __call__(self, done: int, total: int | None = None) -> None:
        self.update(done, total)

    def update(self, done: int, total: int | None = None) -> None:
        """Record that ``done`` of ``total`` (None: unknown or unchanged) units are finished."""
        if total is not None and total != self.total:
            self.total = total
            if self._bar is not None:
                self._bar.total = total
                self._bar.refresh()
        step = done - self.done
        self.done = done
        if self._bar is not None and step:
            self._bar.update(step)

    def status(self, text: str) -> None:
        """Show ``text`` after the counts (terminal) or in the final line (otherwise)."""
        self.text = text.strip()
        if self._bar is not None:
            self._bar.set_postfix_str(self.text)

    def line(self) -> str:
        """The plain summary line written by :meth:`close` off a terminal."""
        elapsed = max(time.monotonic() - self._start, 1e-9)
        count = f"{self.done}/{self.total}" if self.total else f"{self.done}"
        text = (
            f"{self.label}: {count} {self.unit} in {elapsed:.1f} s "
            f"({self.done / elapsed:.1f} {self.unit}/s)"
        )
        return f"{text}; {self.text}" if self.text else text

    def close(self, *, ok: bool = True) -> None:
        """Finish the bar (terminal) or print :meth:`line` (otherwise); nothing when quiet.
        ``ok=False`` (the work failed; the context manager's exit on an exception): no
        summary line, so that the error stays the only line."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif not self.quiet and ok:
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(ok=exc_type is None)
