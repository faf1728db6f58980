"""The frame tap: how a capture hands its frames to a live monitor beside the recording.

:func:`capture.record` and :func:`capture.simulate` take ``tap=``: an object with these
methods (``replay.livetap.LiveTap`` is the one ballcal has). ``offer`` is called for every
frame, before it is encoded (from the reader threads in :func:`record`, so it must be
thread-safe, and must not block a live source); ``poll`` by the writer between frames,
returning the live messages to write into the log; ``finish`` once at the end, returning
the last ones; ``stop_requested`` ends the capture early (``--stop-when-ready``).
"""

from __future__ import annotations

from typing import Any, Protocol

LiveMessage = tuple[str, Any, int]
"""(topic, protobuf message, log time ns) of a message the tap wants in the log."""


class FrameTap(Protocol):
    """What a capture calls on its live monitor (see the module docstring)."""

    def offer(self, sensor: str, frame_index: int, stamp_ns: int, image: Any) -> None:
        """One frame of ``sensor`` (the image array as captured; ``stamp_ns``: sync time)."""

    def poll(self) -> list[LiveMessage]:
        """Live messages ready to be written (none: an empty list)."""

    def finish(self) -> list[LiveMessage]:
        """The capture has ended: the remaining live messages."""

    @property
    def stop_requested(self) -> bool:
        """True when the tap asks the capture to stop."""
