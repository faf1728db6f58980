"""The one exception class of the ``capture`` package."""

from __future__ import annotations

from ballcal.schemas.errors import BallcalError


class CaptureError(BallcalError):
    """Simulation or capture cannot go on: a bad option, a source that does not
    open, frames that do not match the rig. The message names the sensor and the
    source (file, device, topic) and what was expected."""
