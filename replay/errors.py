"""The one exception class of the ``replay`` package."""

from __future__ import annotations

from ballcal.schemas.errors import BallcalError


class ReplayError(BallcalError):
    """A pipeline stage or CLI command cannot go on (bad arguments, stale outputs, ...)."""
