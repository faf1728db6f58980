"""The calibration engine's one exception class."""

from __future__ import annotations

from ballcal.schemas.errors import BallcalError


class CalibrationError(BallcalError):
    """Input the calibration engine cannot work with, or a result it cannot produce.

    Messages name the sensor, pair or argument and what was expected, e.g.
    ``SPW ir -> rgb: points are nearly collinear (σ2/σ1 = 2.1e-05 < 1e-03)``.
    ``sensors``: the sensors the error is about, where it is about particular ones (a
    caller can then leave them out and go on).
    """

    def __init__(self, message: str, *, sensors: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.sensors = sensors
