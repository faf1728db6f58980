"""Candidates stage: the circles a frame's detection tries, in order.

The tracked circle of the previous frame (:class:`TrackState`, constant-velocity
prediction, lost after ``track_max_misses`` misses); the ONNX model's (``auto``:
those of at least ``onnx_min_confidence``); Hough + the filled-disc filter
(:func:`detect.coarse.coarse_candidates`) in a window round the lost track, then on the
whole frame. :func:`detect.frame.detect_frame` refines them in this order, stopping at
the first fit of ``good_quality``, within the work budget ``max_refinements``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle, coarse_candidates, intensity_u8
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, SensorSpec

if TYPE_CHECKING:
    from ballcal.detect.onnx_model import OnnxDetector


@dataclass(frozen=True)
class CandidatesConfig:
    """The candidates stage's options (see :class:`detect.config.DetectConfig`)."""

    max_candidates: int
    onnx_min_confidence: float
    track_max_misses: int
    max_refinements: int
    good_quality: float


@dataclass
class TrackState:
    """Per-sensor tracking state, carried from frame to frame by the caller.

    ``circle``: last accepted circle (distorted px); ``velocity_px``: its last motion per
    frame; ``misses``: frames since it was last seen; ``detector``: which coarse detector
    started the track (``ballcal.Detector``).
    """

    circle: Circle | None = None
    velocity_px: tuple[float, float] = (0.0, 0.0)
    misses: int = 0
    detector: int = pb.DETECTOR_HOUGH

    def predicted(self, max_misses: int) -> Circle | None:
        """The expected circle of the next frame, or None when the track is lost."""
        if self.circle is None or self.misses > max_misses:
            return None
        k = self.misses + 1
        return Circle(
            cx=self.circle.cx + k * self.velocity_px[0],
            cy=self.circle.cy + k * self.velocity_px[1],
            r=self.circle.r,
            score=self.circle.score,
            source="track",
        )

    def update(self, circle: Circle | None, detector: int) -> None:
        """Record this frame's accepted circle (None: not seen)."""
        if circle is None:
            self.misses += 1
            return
        if self.circle is not None and self.misses == 0:
            self.velocity_px = (circle.cx - self.circle.cx, circle.cy - self.circle.cy)
        else:
            self.velocity_px = (0.0, 0.0)
        self.circle = circle
        self.misses = 0
        self.detector = detector


def model_candidates(
    sensor: SensorSpec,
    image: npt.NDArray[Any],
    model: OnnxDetector,
    detector: str,
    cfg: CandidatesConfig,
) -> list[Circle]:
    """The model's circles of positive score (``auto``: at least ``onnx_min_confidence``),
    best first."""
    u8 = intensity_u8(sensor, image, None)
    cands = [c for c in model.detect(u8, image) if c.score > 0.0]
    if detector == "auto":
        cands = [c for c in cands if c.score >= cfg.onnx_min_confidence]
    return cands


def hough_channel(
    sensor: SensorSpec, image: npt.NDArray[Any], hint_rgb: tuple[int, int, int] | None
) -> tuple[npt.NDArray[np.uint8], int]:
    """The channel Hough searches (rgb with a colour hint: the hue similarity, bright
    discs only: polarity 1; otherwise grey, either polarity: 0)."""
    rgb = sensor.modality is Modality.RGB
    gray = intensity_u8(sensor, image, hint_rgb if rgb else None)
    return gray, 1 if (rgb and hint_rgb is not None) else 0


def hough_candidates(
    sensor: SensorSpec,
    channel: tuple[npt.NDArray[np.uint8], int],
    radius_m: float,
    around: Circle | None = None,
) -> list[Circle]:
    """Hough and the filled-disc filter's circles on the :func:`hough_channel`, in a
    window of 3 r + 20 px round ``around`` (the lost track's prediction) or on the whole
    frame."""
    gray, polarity = channel
    roi = None
    if around is not None:
        pad = int(3 * around.r + 20)
        roi = (
            max(int(around.cx) - pad, 0),
            max(int(around.cy) - pad, 0),
            min(int(around.cx) + pad, sensor.width_px),
            min(int(around.cy) + pad, sensor.height_px),
        )
    return coarse_candidates(sensor, gray, radius_m, roi=roi, polarity=polarity)
