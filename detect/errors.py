"""The one exception class of the ``detect`` package."""

from __future__ import annotations

from ballcal.schemas.errors import BallcalError


class DetectError(BallcalError):
    """Detection cannot go on: a bad model file, an unreadable log, a degenerate fit.

    Per-frame problems (a corrupt image, no ball) are not raised: the frame's
    observation is marked with a ``RejectReason`` instead.
    """
