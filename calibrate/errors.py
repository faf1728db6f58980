"""The calibration engine's one exception class."""

from __future__ import annotations

from schemas.errors import BallcalError


class CalibrationError(BallcalError):
    """Input the calibration engine cannot work with, or a result it cannot produce.

    Messages name the sensor, pair or argument and what was expected, e.g.
    ``SPW ir -> rgb: points are nearly collinear (σ2/σ1 = 2.1e-05 < 1e-03)``.
    """
