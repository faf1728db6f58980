"""What the detection stages share for one frame: the frame context, a rejection, the
fit a candidate produces, and the trace hook.

The stages (:mod:`detect.candidates` → :mod:`detect.silhouette` → :mod:`detect.verify`
→ :mod:`detect.repair` → :mod:`detect.centre`, run by :func:`detect.frame.detect_frame`)
read the frame from a :class:`FrameContext`, return a :class:`Rejection` or their
result, and report what they did to the context's :data:`Trace` callback, if any, as
:class:`StageEvent` s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle
from ballcal.detect.config import DetectConfig
from ballcal.detect.refine import Edges
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import SensorSpec

if TYPE_CHECKING:
    from ballcal.detect.centre import CentreConfig
    from ballcal.detect.repair import RepairConfig
    from ballcal.detect.silhouette import SilhouetteConfig
    from ballcal.detect.verify import VerifyConfig

F64 = npt.NDArray[np.float64]

STAGES = ("candidates", "silhouette", "verify", "repair", "centre", "frame")
"""The stage names a :class:`StageEvent` carries."""

BALL_LIKE_SOURCES = ("track", "onnx")
"""Candidate sources whose ``score`` says how likely the circle is the ball (the tracker's
prediction carries the score of the circle it follows, the model's is its confidence);
the other sources' scores (Hough, the disc filter, depth discs) are filter responses."""


@dataclass(frozen=True)
class StageEvent:
    """One thing a detection stage did, for a :data:`Trace` callback.

    ``stage``: one of :data:`STAGES`; ``name``: what happened — ``candidates``: the
    candidate's source (``track``, ``onnx``, ``hough``); ``silhouette``: ``refine`` (a
    refinement started round ``circle``) or the step that rejected it; ``verify``: the
    check that rejected (see :data:`detect.verify.FIT_CHECKS`) or ``accepted``;
    ``repair``: the repair that changed the fit or produced ``circle`` to refine
    (``lts``, ``trim``, ``close_gap``, ``outer_circle``, ``outer_rim``, ``shaded``,
    ``two_peak``, ``second_edge``, ``inner_edge``, ``hint_channel``, ``inner_rim``;
    ``lts_centre``: the accepted fit's
    centre refitted); ``centre``: ``edge_model``, ``limb``,
    ``depth_bleed``, ``depth``, or the rejection's step; ``frame``: ``detected`` or
    ``rejected``. ``candidate``: index of the frame's top-level candidate this belongs
    to (-1: none); ``circle``: the circle concerned (image px); ``reason``/``detail``:
    the rejection (``REJECT_NONE``/"" otherwise); ``centre_m``: the 3D centre (sensor
    frame, m) of an accepted fit; ``refinements``: work done so far in the frame."""

    stage: str
    name: str
    candidate: int = -1
    circle: Circle | None = None
    reason: int = pb.REJECT_NONE
    detail: str = ""
    centre_m: F64 | None = None
    refinements: int = 0


Trace = Callable[[StageEvent], None]
"""A callback receiving every :class:`StageEvent` of a frame, in order."""


@dataclass(frozen=True)
class Rejection:
    """Why a stage rejected a candidate: ``reason`` (a ``ballcal.RejectReason``),
    ``detail`` (for the user), ``step``: the named check or step; ``retry``: the fit may
    pass on each ray's two strongest edges (:func:`detect.repair.two_peak_circles`)."""

    reason: int
    detail: str
    step: str = ""
    retry: bool = False


@dataclass(frozen=True)
class Profile:
    """What :func:`detect.centre.edge_model_fit` needs to relocate a verified fit's
    silhouette: the smoothed window, the pass-2 centre (window px) and radius, the pass-2
    edges, the rim-like ones used and the verified cone's inliers among those, the
    window's offset in the image (px), the cone's inlier threshold (px), the pass-2
    ray count and the points on a holder's arc (:func:`detect.repair.holder_cone`; left
    out of every refit), if one was found."""

    win: npt.NDArray[np.float32]
    cx: float
    cy: float
    rr: float
    edges: Edges
    use: npt.NDArray[np.bool_]
    inliers: npt.NDArray[np.bool_]
    offset: F64
    inlier_px: float
    n_rays: int
    holder: npt.NDArray[np.bool_] | None = None


@dataclass
class Fit:
    """A candidate's accepted fit: the reported circle, the 3D centre (m, sensor frame)
    and its (3, 3) covariance (m²), the silhouette RMS (px; depth: the sphere's, m), the
    inlier fraction (depth: of the depth pixels on the sphere), the disc contrast, the
    (N, 2) inlier edge points (px)."""

    circle: Circle
    centre_m: F64
    cov_m2: F64
    rms: float
    inlier_fraction: float
    contrast: float
    edges: F64
    detector_depth: bool = False
    seen_fraction: float = 1.0
    rim_clipped: bool = False
    """The rim is clipped (an overexposed ball) and was not relocated by the clipped-edge
    model (:mod:`detect.clipped`): its circle reads the disc too large."""
    profile: Profile | None = None

    @property
    def quality(self) -> float:
        """Inliers among the rim-like edges, lowered by low contrast and where under
        70 % of the rays show an edge."""
        seen = min(1.0, self.seen_fraction / 0.7)
        return self.inlier_fraction * min(1.0, self.contrast / 15.0) * seen


@dataclass
class FrameContext:
    """Per-frame working data shared by the stages: the sensor, its checked image, the
    ball radius (m), the options and each stage's view of them, the frame's RANSAC
    generator, the focal length (px), the rgb colour hint, the work done and the
    two-peak retries queued, the trace callback and the top-level candidate being
    refined."""

    sensor: SensorSpec
    image: npt.NDArray[Any]
    is_depth: bool
    radius_m: float
    config: DetectConfig
    rng: np.random.Generator
    f_px: float
    silhouette: SilhouetteConfig
    verify: VerifyConfig
    repair: RepairConfig
    centre: CentreConfig
    hint_rgb: tuple[int, int, int] | None = None
    refinements: int = 0
    """Refinements so far (``DetectConfig.max_refinements`` bounds them)."""
    retries: list[tuple[float, float, float, Circle, int]] = field(default_factory=list)
    """Candidates rejected on their rays on the cone or RMS, with their first-pass circle
    (cx, cy, r, guess) and the candidate index, for the two-peak retry once every other
    stage has failed."""
    trace: Trace | None = None
    candidate: int = -1

    def emit(
        self,
        stage: str,
        name: str,
        circle: Circle | None = None,
        rejection: Rejection | None = None,
        centre_m: F64 | None = None,
    ) -> None:
        """Report a :class:`StageEvent` to the trace callback (nothing without one)."""
        if self.trace is None:
            return
        self.trace(
            StageEvent(
                stage,
                name,
                self.candidate,
                circle,
                rejection.reason if rejection is not None else pb.REJECT_NONE,
                rejection.detail if rejection is not None else "",
                centre_m,
                self.refinements,
            )
        )
