"""One frame of one sensor -> one ball observation (detected, or rejected with a reason).

Coarse to fine: a circle guess (the tracked position, then the ONNX model or Hough), a
sub-pixel silhouette on radial profiles, undistorted to rays, a RANSAC + least-squares
cone fit (intensity cameras) or a sphere-of-known-radius fit on back-projected depth
pixels (depth sensors, combined with the silhouette cone), a 3×3 covariance in the sensor
frame, and rejection with a ``ballcal.RejectReason``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle, coarse_candidates, depth_to_m, intensity_u8
from ballcal.detect.config import DetectConfig
from ballcal.detect.errors import DetectError
from ballcal.detect.geometry import (
    ConeFit,
    SphereFit,
    combine_estimates,
    cone_angles,
    fit_cone,
    fit_sphere_known_radius,
    pixels_to_normalized,
    pixels_to_rays,
    ransac_cone,
)
from ballcal.detect.refine import (
    SMOOTH_SIGMA_PX,
    Edges,
    fit_circle,
    model_edges,
    radial_edges,
    ransac_circle,
    sample_rays,
    smooth,
)
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, SensorSpec

if TYPE_CHECKING:
    from ballcal.detect.onnx_model import OnnxDetector

__all__ = [
    "BALL_LIKE_SOURCES",
    "DETECTORS",
    "CandidateFailure",
    "DetectConfig",
    "Observation",
    "TrackState",
    "detect_frame",
    "detector_name",
    "most_likely_failure",
    "reason_name",
]

F64 = npt.NDArray[np.float64]

EDGE_CORRELATION_PX = 2.5
"""Length along the silhouette over which edge errors are correlated (covariance scaling)."""

DETECTORS = ("auto", "onnx", "hough")
"""Accepted values of the ``detector`` option."""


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


@dataclass(frozen=True)
class Observation:
    """The result of :func:`detect_frame` for one frame of one sensor.

    ``centre_m``: (3,) ball centre in the sensor frame, metres (None when rejected);
    ``covariance_m2``: (3, 3) its covariance, m²; ``circle``: image circle (distorted px);
    ``reason``: a ``ballcal.RejectReason`` (``REJECT_NONE`` when detected); ``detector``: a
    ``ballcal.Detector``; ``fit_residual``: RMS silhouette residual in px (intensity) or the
    sphere-fit RMS in metres (depth); ``edge_px``: (N, 2) silhouette inlier points.
    ``elapsed_s``: wall-clock time spent (reported only; no decision depends on it);
    ``refinements``: the work done, in the unit of ``DetectConfig.max_refinements``;
    ``budget_spent``: that budget ran out before every candidate was tried.
    ``other_reasons``: a rejected frame's other candidates' rejections, as
    (``ballcal.RejectReason``, count) pairs, most frequent first (``reason`` and ``detail``
    are those of the candidate most likely to be the ball, see :func:`most_likely_failure`).
    """

    sensor: str
    detected: bool
    reason: int = pb.REJECT_NONE
    detail: str = ""
    detector: int = pb.DETECTOR_UNSPECIFIED
    confidence: float = 0.0
    circle: Circle | None = None
    centre_m: F64 | None = None
    covariance_m2: F64 | None = None
    fit_residual: float = 0.0
    edge_px: F64 = field(default_factory=lambda: np.zeros((0, 2)))
    elapsed_s: float = 0.0
    refinements: int = 0
    budget_spent: bool = False
    other_reasons: tuple[tuple[int, int], ...] = ()

    def to_proto(self, *, frame_index: int, source_stamp_ns: int, frame_id: str) -> Any:
        """The ``ballcal.BallObservation`` of this observation."""
        msg = pb.BallObservation()
        msg.sensor = self.sensor
        msg.source_stamp_ns = int(source_stamp_ns)
        msg.frame_index = int(frame_index)
        msg.detected = bool(self.detected)
        msg.reject_reason = self.reason  # type: ignore[assignment]
        msg.reject_detail = self.detail
        msg.detector = self.detector  # type: ignore[assignment]
        msg.confidence = float(self.confidence)
        msg.frame_id = frame_id
        if self.circle is not None:
            msg.centre_x_px = float(self.circle.cx)
            msg.centre_y_px = float(self.circle.cy)
            msg.radius_px = float(self.circle.r)
        if self.centre_m is not None:
            msg.centre_m.extend(float(v) for v in self.centre_m)
        if self.covariance_m2 is not None:
            msg.covariance_m2.extend(float(v) for v in self.covariance_m2.ravel())
        msg.fit_residual = float(self.fit_residual)
        return msg


def reason_name(reason: int) -> str:
    """Short lower-case name of a ``ballcal.RejectReason`` (``not_found``, ``border``...)."""
    return str(pb.RejectReason.Name(reason)).removeprefix("REJECT_").lower()


def detector_name(detector: int) -> str:
    """Short lower-case name of a ``ballcal.Detector`` (``hough``, ``onnx``, ``depth``)."""
    return str(pb.Detector.Name(detector)).removeprefix("DETECTOR_").lower()


# --------------------------------------------------------------------------- input checks


def _check_image(sensor: SensorSpec, image: Any) -> tuple[npt.NDArray[Any] | None, str]:
    """Normalise the image layout for the sensor's modality, or explain why it cannot be."""
    if not isinstance(image, np.ndarray):
        return None, f"sensor {sensor.name}: expected an image array, got {type(image).__name__}"
    h, w = image.shape[:2] if image.ndim >= 2 else (0, 0)
    if image.ndim not in (2, 3) or (h, w) != (sensor.height_px, sensor.width_px):
        return None, (
            f"sensor {sensor.name}: image is {w}x{h} ({image.dtype}, shape {image.shape}), "
            f"the rig says {sensor.width_px}x{sensor.height_px}"
        )
    if sensor.modality is Modality.DEPTH:
        if image.ndim != 2 or image.dtype not in (np.uint16, np.float32):
            return None, (
                f"sensor {sensor.name}: depth must be (H, W) uint16 mm or float32 m, "
                f"got {image.dtype} {image.shape}"
            )
        return image, ""
    if image.dtype != np.uint8:
        return None, f"sensor {sensor.name}: expected a uint8 image, got {image.dtype}"
    if image.ndim == 3 and image.shape[2] not in (1, 3):
        return None, f"sensor {sensor.name}: expected 1 or 3 channels, got {image.shape[2]}"
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if sensor.modality is not Modality.RGB and image.ndim == 3:
        import cv2

        image = np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
    return image, ""


# --------------------------------------------------------------------------- refinement


@dataclass(frozen=True)
class _Profile:
    """What :func:`_precise` needs to relocate a verified fit's silhouette: the smoothed
    window, the pass-2 centre (window px) and radius, the pass-2 edges, the rim-like ones
    used and the verified cone's inliers among those, the window's offset in the image
    (px), the cone's inlier threshold (px) and the pass-2 ray count."""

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


@dataclass
class _Fit:
    circle: Circle
    centre_m: F64
    cov_m2: F64
    rms: float
    inlier_fraction: float
    contrast: float
    edges: F64
    detector_depth: bool = False
    seen_fraction: float = 1.0
    profile: _Profile | None = None

    @property
    def quality(self) -> float:
        # inliers among the rim-like edges, lowered where under 70 % of the rays show one
        seen = min(1.0, self.seen_fraction / 0.7)
        return self.inlier_fraction * min(1.0, self.contrast / 15.0) * seen


@dataclass
class _Frame:
    """Per-frame working data shared by the candidates."""

    sensor: SensorSpec
    image: npt.NDArray[Any]
    is_depth: bool
    radius_m: float
    config: DetectConfig
    rng: np.random.Generator
    f_px: float
    hint_rgb: tuple[int, int, int] | None = None
    refinements: int = 0
    """Calls of :func:`_refine` so far (``DetectConfig.max_refinements`` bounds them)."""
    retries: list[tuple[float, float, float, Circle]] = field(default_factory=list)
    """Candidates rejected on their rays on the cone or RMS, with their first-pass circle
    (cx, cy, r, guess), for :func:`_narrow_retry` once every other stage has failed."""


def _profile_source(sensor: SensorSpec, image: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """float32 copy of (a window of) the image the radial profiles are read from; depth in
    millimetres with invalid pixels set to the far end of the range."""
    if sensor.modality is Modality.DEPTH:
        z = depth_to_m(image)
        far = np.float32(sensor.working_range_m[1] * 1.25)
        z = np.where(np.isfinite(z), np.minimum(z, far), far)
        return np.asarray(z * np.float32(1000.0), dtype=np.float32)  # millimetres
    return np.ascontiguousarray(image, dtype=np.float32)


def _reject(reason: int, detail: str) -> tuple[int, str]:
    return reason, detail


BALL_LIKE_SOURCES = ("track", "onnx")
"""Candidate sources whose ``score`` says how likely the circle is the ball (the tracker's
prediction carries the score of the circle it follows, the model's is its confidence);
the other sources' scores (Hough, the disc filter, depth discs) are filter responses."""


@dataclass(frozen=True)
class CandidateFailure:
    """One rejection of a frame: ``reason`` (a ``ballcal.RejectReason``) and ``detail``;
    ``circle``: the candidate that was rejected (None: no candidate, e.g. "no circle
    found"); ``order``: its position among the frame's tries (0 first)."""

    reason: int
    detail: str
    circle: Circle | None = None
    order: int = 0


def _likelihood(f: CandidateFailure) -> tuple[int, float, int]:
    if f.circle is None:
        return (0, 0.0, -f.order)
    rank = 2 if f.circle.source in BALL_LIKE_SOURCES else 1
    return (rank, float(f.circle.score), -f.order)


def most_likely_failure(failures: list[CandidateFailure]) -> CandidateFailure:
    """The rejection that explains a frame: that of the candidate most likely to be the
    ball. Tracker and model candidates (:data:`BALL_LIKE_SOURCES`) come before the
    others; within each group the highest ``score`` wins, and equal scores go to the
    candidate tried first (the tracker's, then the model's in its order, then Hough's).
    Rejections without a candidate count only when no candidate was rejected."""
    if not failures:
        raise ValueError("no failures")
    return max(failures, key=_likelihood)


def _reason_counts(failures: list[CandidateFailure]) -> tuple[tuple[int, int], ...]:
    counts: dict[int, int] = {}
    for f in failures:
        counts[f.reason] = counts.get(f.reason, 0) + 1
    return tuple(sorted(counts.items(), key=lambda kv: (-kv[1], reason_name(kv[0]))))


def _explain(failures: list[CandidateFailure]) -> tuple[int, str, tuple[tuple[int, int], ...]]:
    """A rejected frame's reason, detail and the other candidates' reason counts."""
    top = most_likely_failure(failures)
    others = [f for f in failures if f is not top and f.circle is not None]
    counts = _reason_counts(others)
    detail = top.detail
    c = top.circle
    if c is not None:
        detail += (
            f" [most likely candidate: {c.source} score {c.score:.2f}, circle "
            f"{c.cx:.0f},{c.cy:.0f} r={c.r:.1f}px"
        )
        if counts:
            detail += "; other candidates: " + ", ".join(f"{n} {reason_name(r)}" for r, n in counts)
        detail += "]"
    return int(top.reason), detail, counts


def _outer_circle(
    win: npt.NDArray[np.float32], cx: float, cy: float, rr: float, rng: np.random.Generator
) -> tuple[float, float, float] | None:
    """A concentric circle of strong edges outside (cx, cy, rr), or None.

    A shaded ball's lit cap (or its dark side) has an inner contour of strong gradient
    that is itself nearly a circle; the silhouette is the outermost such circle. Probes
    rays over 1.1-1.75 rr; a circle with most rays on it, roughly concentric, wins.
    """
    h, w = win.shape[:2]
    reach = min(cx, cy, w - 1 - cx, h - 1 - cy)
    if reach < 1.25 * rr:
        return None
    hi = min(1.75, (reach - 1.0) / rr)
    e = radial_edges(win, cx, cy, rr, n_rays=48, r_lo=1.1, r_hi=hi)
    pts = e.pts_px[e.valid]
    if pts.shape[0] < 24:
        return None
    (ox, oy, orr), m = ransac_circle(pts, threshold_px=max(1.0, 0.06 * rr), rng=rng)
    if not math.isfinite(orr) or m.sum() < _GROW_MIN_RAYS:
        return None
    if not (1.08 * rr < orr < 1.8 * rr) or math.hypot(ox - cx, oy - cy) > 0.5 * rr:
        return None
    return ox, oy, orr


_GROW_MIN_RAYS = 20
"""Rays (of 48) that must lie on an outer concentric circle for the silhouette to grow."""


def _edge_samples(
    e: Edges, win: npt.NDArray[np.float32], cx: float, cy: float
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32], F64]:
    """The smoothed window sampled 2σ inside, 2σ outside and 4σ inside each edge point
    along its ray from (cx, cy) (σ the measured edge blur), each (N, C), and the (N, 2)
    unit ray directions."""
    d = e.pts_px - np.array([cx, cy])
    rad = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
    u: F64 = d / rad[:, None]

    def at(k: float) -> npt.NDArray[np.float32]:
        p = e.pts_px + k * e.blur_px * u
        return _sample(win, p[:, 0], p[:, 1])

    return at(-2.0), at(2.0), at(-4.0), u


def _rim_edges(
    e: Edges,
    win: npt.NDArray[np.float32],
    cx: float,
    cy: float,
    cfg: DetectConfig,
    *,
    min_step: float = 0.0,
) -> npt.NDArray[np.bool_]:
    """Edge points that look like the ball's rim, not shading inside it.

    A point is rim-like when its gradient peak is at least ``min_edge_strength`` × the
    90th percentile of the rays, or when the profile is flat just inside it (a step off
    a plateau): the change from 4σ to 2σ inside the edge is at most ``max_inner_ramp`` ×
    the step across it (±2σ), σ being the measured edge blur. A shading peak inside the
    ball keeps changing inwards. ``min_step``: the step across the edge (±2σ, grey levels)
    must also be at least this.
    """
    ok = e.valid.copy()
    if np.count_nonzero(ok) < 12:
        return ok
    ref = float(np.percentile(e.strength[ok], 90.0))
    strong = e.strength >= cfg.min_edge_strength * ref
    i2, o2, i4, _u = _edge_samples(e, win, cx, cy)
    step = np.linalg.norm(i2 - o2, axis=1)
    ramp = np.linalg.norm(i4 - i2, axis=1)
    plateau = ramp <= cfg.max_inner_ramp * step
    out: npt.NDArray[np.bool_] = ok & (strong | plateau) & (step >= min_step)
    return out


@dataclass(frozen=True)
class _Silhouette:
    """A cone fit on one pass-2 edge set: the edge points (image px), their rays, the
    cone, its inliers, and which of the ``n2`` rays contributed an edge point."""

    pts_px: F64
    rays: F64
    cone: ConeFit
    inliers: npt.NDArray[np.bool_]
    ray_index: npt.NDArray[np.intp]


def _arc_gap_deg(phi: F64) -> float:
    """Largest angular gap (degrees) between the ray angles ``phi`` (rad), wrapping round."""
    if phi.size == 0:
        return 360.0
    ph = np.sort(phi)
    gaps = np.diff(np.concatenate([ph, ph[:1] + 2.0 * math.pi]))
    return math.degrees(float(np.max(gaps)))


def _refit(
    fr: _Frame, rays: F64, inl: npt.NDArray[np.bool_], threshold: float
) -> tuple[ConeFit, npt.NDArray[np.bool_]]:
    """Least-squares cone from the inliers ``inl``, re-thresholded twice (rad)."""
    floor = fr.config.sigma_floor_px / fr.f_px
    cone = fit_cone(rays[inl], sigma_floor_rad=floor)
    for _ in range(2):
        new = np.abs(cone_angles(rays, cone.w)[0]) < threshold
        if new.sum() < 12:
            break
        inl = new
        cone = fit_cone(rays[inl], sigma_floor_rad=floor)
    return cone, inl


GAP_INWARD = 0.4
"""The gap search reaches this fraction of ``gap_search_px`` inside the fitted circle (the
shading that hides a weak rim lies inside it; the rim may lie outside a fit that is
slightly small)."""


def _second_edge_circle(
    fr: _Frame, win: npt.NDArray[np.float32], guess: Circle, x0: int, y0: int, e1: Edges
) -> tuple[tuple[float, float, float], int]:
    """The first pass's circle of a model candidate on each ray's strongest and
    second-strongest edges
    (:func:`detect.refine.radial_edges` ``second_px``), RANSAC with 400 samples: ((cx, cy,
    r) in window px, rays on it, each counted once). ((nan, nan, nan), 0) for guesses
    under ``DetectConfig.second_edge_min_radius_px`` (a small ball's profiles are short,
    and their second edges are mostly the ball's own shading) and for Hough's and the
    trackers' guesses (with Hough alone it let a wrong circle through at 2 m)."""
    r = guess.r
    none = ((math.nan, math.nan, math.nan), 0)
    if r < fr.config.second_edge_min_radius_px or guess.source != "onnx":
        return none
    e2 = radial_edges(
        win, guess.cx - x0, guess.cy - y0, r, n_rays=48, r_lo=0.45, r_hi=1.6, second_px=2.0
    )
    ok1, ok2 = e1.valid, e2.valid
    pts = np.concatenate([e1.pts_px[ok1], e2.pts_px[ok2]])
    ray = np.concatenate([np.flatnonzero(ok1), np.flatnonzero(ok2)])
    if pts.shape[0] < 12:
        return none
    circle, m = ransac_circle(pts, threshold_px=max(1.0, 0.06 * r), rng=fr.rng, iterations=400)
    return circle, int(np.unique(ray[m]).size)


def _close_gap(
    fr: _Frame,
    win: npt.NDArray[np.float32],
    offset: F64,
    e2: Edges,
    sil: _Silhouette,
    threshold: float,
) -> _Silhouette | None:
    """The silhouette with weaker rim edges added where the inliers leave a gap, or None.

    A shaded ball's dark side against a background of nearly its grey has a rim step of
    ~10-20 grey levels, while the terminator's shading gradient just inside it is
    stronger: each profile's strongest peak is then the shading (not rim-like, dropped),
    and the inliers cover the lit side only. Those rays are profiled again within
    ± ``gap_search_px`` of the fitted circle; a gradient peak there that is rim-like
    (:func:`_rim_edges`, with a step of at least ``min_contrast`` across it) and on the
    cone (within the inlier threshold) joins the fit, which is then refitted. A fit to
    the lit cap's contour instead of the rim (a smaller circle) finds no rim within the
    search window on its dark side and keeps its gap.
    """
    cfg = fr.config
    n2 = e2.phi.size
    on = np.zeros(n2, dtype=bool)
    on[sil.ray_index[sil.inliers]] = True
    if on.all():
        return None
    gx, gy, gr = fit_circle(sil.pts_px[sil.inliers] - offset)
    if not (math.isfinite(gr) and gr > 2.0 * cfg.gap_search_px):
        return None
    band = cfg.gap_search_px / gr
    g = radial_edges(
        win,
        gx,
        gy,
        gr,
        n_rays=n2,
        r_lo=1.0 - GAP_INWARD * band,
        r_hi=1.0 + band,
        step_px=0.25,
        measure_blur=True,
    )
    take = ~on & g.valid & _rim_edges(g, win, gx, gy, cfg, min_step=cfg.min_contrast)
    if not take.any():
        return None
    g_pts = g.pts_px[take] + offset
    g_rays = pixels_to_rays(fr.sensor, g_pts)
    near = np.abs(cone_angles(g_rays, sil.cone.w)[0]) < threshold
    if not near.any():
        return None
    # rays with an added edge drop their old (off-cone) one
    added = np.flatnonzero(take)[near]
    keep = ~np.isin(sil.ray_index, added)
    pts = np.concatenate([sil.pts_px[keep], g_pts[near]])
    rays = np.concatenate([sil.rays[keep], g_rays[near]])
    idx = np.concatenate([sil.ray_index[keep], added])
    inl0 = np.concatenate([sil.inliers[keep], np.ones(added.size, dtype=bool)])
    try:
        cone, inl = _refit(fr, rays, inl0, threshold)
    except DetectError:
        return None
    return _Silhouette(pts, rays, cone, inl, idx)


OUTER_RIM_MIN_STEP = 4.0
"""Grey levels across a rim edge searched outside a fit (:func:`_outer_rim`)."""
OUTER_RIM_SAME = 0.0025
"""A refinement from the outer circle whose ball centre is within this fraction of the
range of the fit's found the same silhouette: the fit is kept."""
OUTER_RIM_MIN_UNCOVERED = 0.15
"""Fraction of the rays without an inlier below which :func:`_outer_rim` is skipped."""
OUTER_RIM_MIN_RAYS = 6
"""Outer rim edges that must lie on the larger circle (:func:`_outer_rim`)."""


def _outer_rim(
    fr: _Frame,
    win: npt.NDArray[np.float32],
    offset: F64,
    e2: Edges,
    sil: _Silhouette,
    guess: Circle,
) -> Circle | None:
    """A larger circle through the fit's inliers on one side and rim edges found outside
    the fitted circle on the rays it does not cover, or None.

    A shaded ball lit from one side, its dark side about the background's grey: the lit
    cap's contour (the silhouette on the lit side, the terminator on the other) is nearly
    a circle, smaller than the silhouette and off-centre towards the light; its dark-side
    part is strong shading and can pass as the rim. The real rim there is a weak step
    further out. When at least ``OUTER_RIM_MIN_UNCOVERED`` of the rays have no inlier,
    those rays are profiled from 0.5 px outside the fitted circle to ``outer_rim_px``
    beyond it; rim-like steps there (:func:`_rim_edges`, at least ``OUTER_RIM_MIN_STEP``
    grey levels across) and the inliers are tried against 96 circles, each through two
    inliers and one outer edge. The circle with the most points on it (within
    ``inlier_px``) among those larger by over 0.5 px with ≥ ``OUTER_RIM_MIN_RAYS`` outer
    edges and ≥ 60 % of the inliers on them is refitted on its points and returned
    (image px) for a refinement from it.
    """
    cfg = fr.config
    n2 = e2.phi.size
    on = np.zeros(n2, dtype=bool)
    on[sil.ray_index[sil.inliers]] = True
    # an inner contour leaves the dark side uncovered (20-60 % of the rays when this
    # test moved a fit on the benchmarks, 11 % at least); most good fits leave < 15 %
    if np.count_nonzero(~on) < max(8, OUTER_RIM_MIN_UNCOVERED * n2):
        return None
    inner = sil.pts_px[sil.inliers] - offset
    gx, gy, gr = fit_circle(inner)
    if not (math.isfinite(gr) and gr > 4.0):
        return None
    h, w = win.shape[:2]
    reach = min(gx, gy, w - 1 - gx, h - 1 - gy) - 1.0
    hi = min(gr + cfg.outer_rim_px, reach)
    lo = gr + 0.5
    if hi - lo < 1.5:
        return None
    g = radial_edges(
        win, gx, gy, gr, n_rays=n2, r_lo=lo / gr, r_hi=hi / gr, step_px=0.25, measure_blur=True
    )
    take = ~on & g.valid & _rim_edges(g, win, gx, gy, cfg, min_step=OUTER_RIM_MIN_STEP)
    if np.count_nonzero(take) < OUTER_RIM_MIN_RAYS:
        return None
    outer = g.pts_px[take]
    thr = cfg.inlier_px
    # hypotheses through two inliers and one outer edge: the inliers alone would just
    # give the fitted circle back (its own generator: whether this runs must not change
    # the frame's other RANSACs)
    n_h = 96
    rng = np.random.default_rng(n2 * 1000 + inner.shape[0])
    i_in = rng.integers(0, inner.shape[0], size=(n_h, 2))
    a, b = inner[i_in[:, 0]], inner[i_in[:, 1]]
    c = outer[rng.integers(0, outer.shape[0], size=n_h)]
    # circumcircles, closed form
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]))
    d += 2.0 * c[:, 0] * (a[:, 1] - b[:, 1])
    ok = np.abs(d) > 1e-9
    d = np.where(ok, d, 1.0)
    a2, b2, c2 = (np.einsum("ij,ij->i", v, v) for v in (a, b, c))
    ux = (a2 * (b[:, 1] - c[:, 1]) + b2 * (c[:, 1] - a[:, 1]) + c2 * (a[:, 1] - b[:, 1])) / d
    uy = (a2 * (c[:, 0] - b[:, 0]) + b2 * (a[:, 0] - c[:, 0]) + c2 * (b[:, 0] - a[:, 0])) / d
    ur = np.hypot(a[:, 0] - ux, a[:, 1] - uy)
    ok &= (ur > gr + 0.5) & (ur < 1.5 * gr)
    if not ok.any():
        return None
    ux, uy, ur = ux[ok], uy[ok], ur[ok]
    on_in = np.abs(np.hypot(inner[:, None, 0] - ux, inner[:, None, 1] - uy) - ur) < thr
    on_out = np.abs(np.hypot(outer[:, None, 0] - ux, outer[:, None, 1] - uy) - ur) < thr
    n_in, n_out = on_in.sum(axis=0), on_out.sum(axis=0)
    good = (n_out >= OUTER_RIM_MIN_RAYS) & (n_in >= 0.6 * inner.shape[0])
    if not good.any():
        return None
    k = int(np.argmax(np.where(good, n_in + n_out, -1)))
    cx, cy, rr = fit_circle(np.concatenate([inner[on_in[:, k]], outer[on_out[:, k]]]))
    if not (math.isfinite(rr) and gr + 0.5 < rr < 1.5 * gr):
        return None
    return Circle(
        cx=cx + offset[0], cy=cy + offset[1], r=rr, score=guess.score, source=guess.source
    )


@functools.lru_cache(maxsize=1)
def _limb_table() -> tuple[F64, F64]:
    """(ramp/step ratio, gradient-peak shift in σ) of a blurred edge whose inside goes as
    H + K·√(u/σ) (u: px inside the edge), for K from -0.5 to 1.2, both increasing in K.

    The blur is a Gaussian truncated at 4σ on a 0.01σ grid with reflected ends (what
    ``scipy.ndimage.gaussian_filter1d`` computes), done by FFT: ~10 ms, where importing
    scipy.ndimage alone cost ~0.4 s per process."""
    ds = 0.01
    s = np.arange(-30.0, 30.0, ds)
    near = np.abs(s) < 5.0
    rad = int(4.0 / ds + 0.5)
    x = np.arange(-rad, rad + 1) * ds
    ker = np.exp(-0.5 * x * x)
    ker /= ker.sum()
    nfft = 1 << int(np.ceil(np.log2(s.size + 2 * rad + ker.size - 1)))
    ker_f = np.fft.rfft(ker, nfft)
    ratio, shift = [], []
    for k in np.linspace(-0.5, 1.2, 35):
        p = np.where(s < 0, 1.0 + k * np.sqrt(np.maximum(-s, 0.0)), 0.0)
        padded = np.concatenate([p[rad - 1 :: -1], p, p[: -rad - 1 : -1]])
        q = np.fft.irfft(np.fft.rfft(padded, nfft) * ker_f, nfft)[2 * rad : 2 * rad + s.size]
        g = -np.gradient(q, ds)
        i = int(np.argmax(np.where(near, g, -np.inf)))
        a, b, c = g[i - 1], g[i], g[i + 1]
        peak = s[i] + 0.5 * (a - c) / (a - 2 * b + c) * ds
        q4, q2, qo = np.interp([peak - 4.0, peak - 2.0, peak + 2.0], s, q)
        ratio.append(float((q4 - q2) / (q2 - qo)))
        shift.append(float(peak))
    return np.asarray(ratio), np.asarray(shift)


def _limb_shift(e: Edges, win: npt.NDArray[np.float32], cx: float, cy: float) -> F64:
    """(N, 2) px to add to the gradient-peak edge points: the shift of a gradient peak by a
    limb term inside the edge, read from the profile's ramp (4σ to 2σ inside) over its
    step (±2σ), σ the measured blur (:func:`_limb_table`)."""
    i2, o2, i4, u = _edge_samples(e, win, cx, cy)
    sg = e.blur_px
    step = i2 - o2
    num = np.sum((i4 - i2) * step, axis=1)
    den = np.maximum(np.sum(step * step, axis=1), 1e-9)
    ratio_tab, shift_tab = _limb_table()
    rho = np.clip(num / den, ratio_tab[0], LIMB_MAX_RATIO)
    out: F64 = -np.interp(rho, ratio_tab, shift_tab)[:, None] * sg * u  # outwards
    return out


def _limb_corrected(fr: _Frame, fit: _Fit) -> _Fit:
    """The verified fit with its edge points moved by :func:`_limb_shift` and the cone
    refitted by least squares from the verified inliers (re-thresholded twice); which
    candidate is accepted, and every rejection, is decided on the gradient peaks. A fit
    without a pass-2 profile (its arc gap was closed by :func:`_close_gap`) is kept."""
    p = fit.profile
    if p is None:
        return fit
    shift = _limb_shift(p.edges, p.win, p.cx, p.cy)
    pts = p.edges.pts_px[p.use] + shift[p.use] + p.offset
    rays = pixels_to_rays(fr.sensor, pts)
    try:
        cone, inl = _refit(fr, rays, p.inliers, p.inlier_px / fr.f_px)
    except DetectError:
        return fit
    res_px = cone_angles(rays, cone.w)[0][inl] * fr.f_px
    return dataclasses.replace(
        fit,
        centre_m=cone.centre_m(fr.radius_m),
        cov_m2=_cone_covariance_m2(cone, fr.radius_m, p.rr, p.n_rays),
        rms=float(np.sqrt(np.mean(res_px * res_px))),
        edges=pts[inl],
    )


LIMB_MAX_RATIO = 0.22
"""Ramp/step ratios above this (the table flattens: shifts over ~0.25 σ) are clipped."""


def _cone_covariance_m2(cone: ConeFit, radius_m: float, r_px: float, n_rays: int) -> F64:
    """(3, 3) centre covariance (m², sensor frame) of a cone fitted to ``n_rays`` rays
    around an ``r_px`` circle: edge errors are correlated over ~EDGE_CORRELATION_PX, so
    fewer rays are independent than were fitted."""
    spacing_px = 2.0 * math.pi * r_px / n_rays
    return cone.centre_covariance_m2(radius_m) * max(1.0, EDGE_CORRELATION_PX / spacing_px)


def _precise(fr: _Frame, fit: _Fit) -> _Fit:
    """The verified fit with its silhouette relocated by the edge model.

    Verification (which candidate, rejection) uses the gradient-peak edges; the accepted
    fit's rim-like edges are then located by :func:`detect.refine.model_edges` and the
    cone refitted on them (least squares from the verified inliers, re-thresholded).
    The gradient-peak fit is kept where the circle is below the modality's radius in
    ``edge_model``, fewer than ``edge_model_min_rays`` of the rays are located, the
    fitted blur is below the smoothing's, the edges move by more than
    ``edge_model_max_shift_px`` (median) or the refitted cone keeps fewer inliers than
    ``edge_model_min_inliers`` × the verified one's.
    """
    p, cfg, s = fit.profile, fr.config, fr.sensor
    min_r = cfg.edge_model.get(s.modality)
    if p is None or min_r is None or p.rr < min_r:
        return fit
    w = cfg.edge_model_window_px
    radii = np.arange(max(p.rr - w, 1.0), p.rr + w + 1e-9, cfg.edge_model_step_px)
    phi = p.edges.phi[p.use]
    prof = sample_rays(p.win, p.cx, p.cy, phi, radii)
    m = model_edges(
        prof,
        radii,
        p.rr,
        sigma0_px=p.edges.blur_px,
        search_px=cfg.edge_model_search_px,
        ramp=cfg.edge_model_ramp,
    )
    ok = m.ok & np.isfinite(m.radius_px)
    if np.count_nonzero(ok) < max(12, cfg.edge_model_min_rays * phi.size):
        return fit
    # the profiles were smoothed with SMOOTH_SIGMA_PX: a narrower fitted blur is no edge
    if m.sigma_px < SMOOTH_SIGMA_PX:
        return fit
    d = p.edges.pts_px[p.use] - np.array([p.cx, p.cy])
    moved = m.radius_px - np.hypot(d[:, 0], d[:, 1])
    shift = float(np.median(moved[ok]))
    if abs(shift) > cfg.edge_model_max_shift_px:
        return fit
    if cfg.trim_sigmas > 0:
        # rays the model does not explain (a holder or clutter next to the rim: no flat
        # outside) are outliers of the per-ray residual and of the per-ray move
        rms_ok = m.rms[ok]
        med_rms = float(np.median(rms_ok))
        sig_rms = 1.4826 * float(np.median(np.abs(rms_ok - med_rms)))
        sig_mv = max(1.4826 * float(np.median(np.abs(moved[ok] - shift))), cfg.trim_floor_px)
        ok &= (m.rms <= med_rms + cfg.trim_sigmas * max(sig_rms, 1e-9)) & (
            np.abs(moved - shift) <= cfg.trim_sigmas * sig_mv
        )
        # a weak step (the rim against a holder of nearly the ball's brightness): the
        # model's flat outside is the holder's edge a pixel further out
        inside = prof[:, (radii >= p.rr - 3.0) & (radii <= p.rr - 1.5)].mean(axis=1)
        outside = prof[:, (radii >= p.rr + 1.5) & (radii <= p.rr + 3.0)].mean(axis=1)
        step = np.linalg.norm(inside - outside, axis=-1)
        ok &= step >= cfg.min_edge_strength * float(np.median(step[ok]))
        if np.count_nonzero(ok) < max(12, cfg.edge_model_min_rays * phi.size):
            return fit
    u = np.stack([np.cos(phi[ok]), np.sin(phi[ok])], axis=1)
    pts = np.array([p.cx, p.cy]) + u * m.radius_px[ok][:, None] + p.offset
    rays = pixels_to_rays(s, pts)
    # no new RANSAC: start from the verified cone's inliers, re-threshold twice; the
    # last fit is on the last inlier set
    inl = p.inliers[ok]
    threshold, floor = p.inlier_px / fr.f_px, cfg.sigma_floor_px / fr.f_px
    min_inliers = max(12.0, cfg.edge_model_min_inliers * fit.edges.shape[0])
    try:
        for it in range(3):
            if inl.sum() < min_inliers:
                return fit
            cone = fit_cone(rays[inl], sigma_floor_rad=floor)
            if it < 2:
                inl = np.abs(cone_angles(rays, cone.w)[0]) < threshold
    except DetectError:
        return fit
    if cfg.trim_sigmas > 0:
        # edges next to a holder or clutter sit up to the inlier distance outside the
        # rim: outliers of the robust scale of the model edges
        trimmed = _trim_cone(rays, cone, inl, fr)
        if trimmed is not None and trimmed[1].sum() >= cfg.trim_keep * inl.sum():
            cone, inl = trimmed[0], trimmed[1]
    res_all, _alpha = cone_angles(rays, cone.w)
    res_px = res_all[inl] * fr.f_px
    cov = _cone_covariance_m2(cone, fr.radius_m, p.rr, p.n_rays)
    return dataclasses.replace(
        fit,
        centre_m=cone.centre_m(fr.radius_m),
        cov_m2=cov,
        rms=float(np.sqrt(np.mean(res_px * res_px))),
        edges=pts[inl],
    )


SHADED_FIT_RADIUS_PX = 16.0
"""Guesses larger than this are fitted by :func:`_shaded_candidate` on a downscaled copy."""
SHADED_GUESS_SHARE = 0.75
"""A coarse guess of at least this share of ``DetectConfig.shaded_fit``'s radius is tried
(the model's radii are up to ~25 % small); the located circle must reach the radius."""


COARSE_BORDER_SLACK = 0.15
"""A coarse circle (a guess, the first pass's) may reach this many radii beyond the image
border before it is rejected as cut by it; the silhouette's circle may not reach it."""


def _near_px(fr: _Frame, located: Circle) -> float:
    """How far from a circle located by the shading fit its edge points may lie: the
    inlier threshold, scaled by the fit's downscaling of a large ball."""
    return fr.config.inlier_px * max(1.0, located.r / SHADED_FIT_RADIUS_PX)


BORDER_OVAL_PX = 1.0
"""How much closer to the border than the edge points' margin a fitted circle may come
(see :func:`_refine`: a distorted large ball is not a circle)."""


def _points_near_border(pts: F64, w: int, h: int, margin: float) -> bool:
    """Whether any of the (N, 2) px points lies within ``margin`` of the image edge."""
    if pts.size == 0:
        return True
    return bool(
        pts[:, 0].min() < margin
        or pts[:, 1].min() < margin
        or pts[:, 0].max() > w - 1 - margin
        or pts[:, 1].max() > h - 1 - margin
    )


def _cut_by_border(cx: float, cy: float, r: float, w: int, h: int, margin: float) -> bool:
    """Whether the circle (px) comes closer than ``margin`` px to the edge of a w × h
    image (a negative margin lets it reach that far beyond)."""
    return cx - r < margin or cy - r < margin or cx + r > w - 1 - margin or cy + r > h - 1 - margin


def _shaded_candidate(
    fr: _Frame, guess: Circle, failed: tuple[int, str]
) -> tuple[Circle | None, bool]:
    """The circle of a shaded ball located by its shading (:mod:`detect.shading`), for a
    candidate whose edge refinement failed, or None; and whether the fit was tried.

    For the modalities of ``DetectConfig.shaded_fit`` (with their minimum radius), after
    a ``poor_fit`` or ``not_found``: a ball whose dark side has the background's grey
    shows no rim there, and its profiles find the lit cap's contour (too small) or no
    circle. The Lambertian disc fitted to the window must explain it:

    * strong shading: a diffuse gain of at least 3 × ``min_contrast`` and at least
      ``shaded_min_shading`` × the ambient level (the case this is for), the ambient
      level non-negative;
    * the light on the camera's side of the silhouette's plane (a ball lit from behind
      is a dark disc with a lit crescent, which fits any ringed blob);
    * a robust residual of at most ``shaded_max_residual`` × the background ring's own
      (texture and noise);
    * a circle of at least the modality's radius, within half a guess radius of the
      guess and 0.7-1.5 times its size.
    """
    cfg = fr.config
    min_r = cfg.shaded_fit.get(fr.sensor.modality)
    if min_r is None or fr.is_depth or guess.r < SHADED_GUESS_SHARE * min_r:
        return None, False
    if failed[0] not in (pb.REJECT_POOR_FIT, pb.REJECT_NOT_FOUND):
        return None, False
    import cv2

    from ballcal.detect.shading import RING, fit_shaded_disc

    s = fr.sensor
    pad = 1.5 * RING[1] * guess.r + 4.0
    x0, y0 = max(int(guess.cx - pad), 0), max(int(guess.cy - pad), 0)
    x1, y1 = min(int(guess.cx + pad) + 2, s.width_px), min(int(guess.cy + pad) + 2, s.height_px)
    win = _profile_source(s, fr.image[y0:y1, x0:x1])
    grey = np.ascontiguousarray(win.mean(axis=2) if win.ndim == 3 else win, dtype=np.float32)
    # a large ball is fitted on a copy downscaled to ~SHADED_FIT_RADIUS_PX (the fit's cost
    # grows with its area; its shading has no finer detail)
    scale = max(1.0, guess.r / SHADED_FIT_RADIUS_PX)
    if scale > 1.0:
        size = (
            max(round(grey.shape[1] / scale), 1),
            max(round(grey.shape[0] / scale), 1),
        )
        grey = np.asarray(cv2.resize(grey, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
    sx, sy = (x1 - x0) / grey.shape[1], (y1 - y0) / grey.shape[0]
    sf = fit_shaded_disc(
        grey,
        (guess.cx - x0 + 0.5) / sx - 0.5,
        (guess.cy - y0 + 0.5) / sy - 0.5,
        guess.r / sx,
        blur_px=max(cfg.shaded_blur_px / scale, 0.5),
    )
    if sf is None:
        return None, True
    fcx, fcy = (sf.cx + 0.5) * sx - 0.5 + x0, (sf.cy + 0.5) * sy - 0.5 + y0
    fr_px = sf.r * sx
    moved = math.hypot(fcx - guess.cx, fcy - guess.cy)
    if (
        sf.diffuse < 3.0 * cfg.min_contrast
        or sf.diffuse < cfg.shaded_min_shading * sf.ambient
        or sf.ambient < 0.0
        or sf.light[2] > 0.0
        or sf.residual_mad > cfg.shaded_max_residual * max(sf.noise_mad, 1.0)
        or moved > 0.5 * guess.r
        or not (0.7 * guess.r <= fr_px <= 1.5 * guess.r)
        or fr_px < min_r
    ):
        return None, True
    located = Circle(cx=fcx, cy=fcy, r=fr_px, score=guess.score, source=guess.source)
    return located, True


def _refine_shaded(
    fr: _Frame, guess: Circle, failed: tuple[int, str]
) -> tuple[_Fit | tuple[int, str] | None, bool]:
    """The silhouette round the circle the shading fit locates for a failed candidate
    (:func:`_shaded_candidate`): the fit, or the edge checks' rejection, or None when no
    circle was located; and whether the shading fit was tried."""
    located, tried = _shaded_candidate(fr, guess, failed)
    if located is None:
        return None, tried
    res = _refine(fr, located, grow=0, exact_guess=True, near_px=_near_px(fr, located))
    return res, tried


def _refine(
    fr: _Frame,
    guess: Circle,
    *,
    grow: int = 2,
    exact_guess: bool = False,
    near_px: float = 0.0,
    narrow: bool = False,
) -> _Fit | tuple[int, str]:
    """Sub-pixel silhouette + 3D fit around one circle guess.

    ``grow``: how many times the silhouette may still move out to a circle found outside
    it (:func:`_outer_circle`, :func:`_outer_rim`). ``exact_guess``: the guess is already
    a silhouette circle: the first, wide pass is skipped. ``near_px`` > 0: only edge
    points within this distance of the guess circle are fitted (a circle located by the
    shading model, :func:`_shaded_candidate`: the rest of the profiles' peaks are the
    shading inside the ball). ``narrow``: each dense profile's edge is the one of its two
    strongest gradient peaks nearer a circle through them all (:func:`_two_peak_edges`,
    :func:`_narrow_retry`).
    """
    s, cfg = fr.sensor, fr.config
    fr.refinements += 1
    h, w = s.height_px, s.width_px
    r = guess.r
    if not (r > 1.5 and math.isfinite(guess.cx) and math.isfinite(guess.cy)):
        return _reject(pb.REJECT_NOT_FOUND, f"degenerate circle guess r={r:.2f}px")
    # a coarse guess may be ~15 % large (the model's radii, a Hough circle round the rim):
    # the silhouette's own circle is checked below
    if _cut_by_border(guess.cx, guess.cy, r, w, h, -COARSE_BORDER_SLACK * r):
        return _reject(
            pb.REJECT_BORDER,
            f"ball cut by the image border (circle {guess.cx:.0f},{guess.cy:.0f} "
            f"r={r:.1f}px in {w}x{h})",
        )
    # working window, smoothed locally
    pad = 2.2 * r + 8
    x0, y0 = max(int(guess.cx - pad), 0), max(int(guess.cy - pad), 0)
    x1, y1 = min(int(guess.cx + pad) + 1, w), min(int(guess.cy + pad) + 1, h)
    if x1 - x0 < 6 or y1 - y0 < 6:
        return _reject(pb.REJECT_NOT_FOUND, "circle guess outside the image")
    win = smooth(_profile_source(s, fr.image[y0:y1, x0:x1]))
    if exact_guess:
        cx, cy, rr = guess.cx - x0, guess.cy - y0, r
    else:
        # pass 1: wide search around the guess, 2D circle
        e1 = radial_edges(win, guess.cx - x0, guess.cy - y0, r, n_rays=48, r_lo=0.45, r_hi=1.6)
        pts1 = e1.pts_px[e1.valid]
        if pts1.shape[0] < 12:
            return _reject(pb.REJECT_NOT_FOUND, "no silhouette edges around the guess")
        (cx, cy, rr), m1 = ransac_circle(pts1, threshold_px=max(1.0, 0.06 * r), rng=fr.rng)
        on_circle = int(m1.sum())
        if not math.isfinite(rr) or on_circle < cfg.min_circle_rays * 48 or rr < 2.0:
            # clutter edges stronger than the rim on many rays (a large ball against a wall
            # of its brightness): each ray's second edge joins, a ray counts once
            (cx, cy, rr), on_circle = _second_edge_circle(fr, win, guess, x0, y0, e1)
        if (
            not math.isfinite(rr) or on_circle < cfg.min_circle_rays * 48 or rr < 2.0
        ) and guess.source in BALL_LIKE_SOURCES:
            # texture right behind the ball: its edges are stronger than the rim on most
            # rays; in the colour hint's channel only the ball stands out
            hinted = _hint_window(fr, x0, y0, x1, y1)
            if hinted is not None:
                eh = radial_edges(
                    hinted, guess.cx - x0, guess.cy - y0, r, n_rays=48, r_lo=0.45, r_hi=1.6
                )
                ph = eh.pts_px[eh.valid]
                if ph.shape[0] >= 12:
                    # its own generator: the frame's stream (the later candidates'
                    # RANSAC) stays as it was
                    (hx, hy, hr), mh = ransac_circle(
                        ph,
                        threshold_px=max(1.0, 0.06 * r),
                        rng=np.random.default_rng([fr.refinements, 1]),
                    )
                    if math.isfinite(hr) and int(mh.sum()) >= cfg.min_circle_rays * 48:
                        (cx, cy, rr), on_circle = (hx, hy, hr), int(mh.sum())
        if not math.isfinite(rr) or on_circle < cfg.min_circle_rays * 48 or rr < 2.0:
            return _reject(pb.REJECT_NOT_FOUND, f"no circle on the profiles ({on_circle}/48)")
    if grow > 0 and not fr.is_depth and not exact_guess:
        ring = _outer_circle(win, cx, cy, rr, fr.rng)
        if ring is not None:  # the profiles found an inner (shading) contour
            bigger = Circle(
                cx=ring[0] + x0,
                cy=ring[1] + y0,
                r=ring[2],
                score=guess.score,
                source=guess.source,
            )
            grown = _refine(fr, bigger, grow=grow - 1)
            if isinstance(grown, _Fit):
                return grown
            # the outer circle was clutter round the ball (a box edge, the floor's
            # pattern): go on with this one (the outer-rim test below still applies)
            grow = min(grow, 1)
    cxg, cyg = cx + x0, cy + y0
    # border: the silhouette must lie inside the image; the first pass's circle is
    # coarse (up to ~10 % off on a large ball), the reported one is checked again below
    margin = 1.5
    coarse = 0.0 if exact_guess else COARSE_BORDER_SLACK * rr
    if _cut_by_border(cxg, cyg, rr, w, h, margin - coarse):
        return _reject(
            pb.REJECT_BORDER,
            f"ball cut by the image border (circle {cxg:.0f},{cyg:.0f} r={rr:.1f}px in {w}x{h})",
        )
    if rr > pad - 3:
        win_fail = "circle grew beyond the search window"
        return _reject(pb.REJECT_POOR_FIT, win_fail)
    # pass 2: narrow, dense profiles around the 2D circle
    n2 = int(np.clip(2.0 * math.pi * rr / 1.2, 48, 160))
    e2 = radial_edges(
        win,
        cx,
        cy,
        rr,
        n_rays=n2,
        r_lo=0.8,
        r_hi=1.2,
        step_px=0.25,
        measure_blur=not fr.is_depth,
    )
    if narrow:
        e2 = _two_peak_edges(fr, win, cx, cy, rr, e2)
    # inside / outside contrast (a filled disc, not a ring)
    phi = e2.phi
    inner = _sample(win, cx + 0.55 * rr * np.cos(phi), cy + 0.55 * rr * np.sin(phi))
    outer = _sample(win, cx + 1.35 * rr * np.cos(phi), cy + 1.35 * rr * np.sin(phi))
    diff = inner - outer
    # per-ray magnitude: a shaded ball can be brighter than the background on its lit side
    # and darker on the other, so a signed median can vanish on a perfectly visible disc
    per_ray = np.linalg.norm(diff, axis=1)
    # rays clipped on both sides (an overexposed ball against a wall clipped white) can
    # show no contrast: they count neither way
    blind = (inner.min(axis=1) >= CLIP_LEVEL) & (outer.min(axis=1) >= CLIP_LEVEL)
    seen = ~blind if not fr.is_depth and blind.any() and not blind.all() else np.ones_like(blind)
    contrast = float(np.median(per_ray[seen]))
    if contrast < cfg.min_contrast:
        return _reject(pb.REJECT_LOW_CONFIDENCE, f"no filled disc (contrast {contrast:.1f})")
    contrasted = float(np.mean(per_ray[seen] > cfg.min_contrast))
    if contrasted < cfg.min_contrasted_rays:  # e.g. a circle centred on a poster's corner
        return _reject(
            pb.REJECT_LOW_CONFIDENCE, f"inside differs from outside on {contrasted:.0%} of rays"
        )
    # depth silhouettes are pixel-quantised and have holes at the rim: looser thresholds
    # (the sphere fit on the depth pixels dominates the depth estimate anyway)
    is_depth = fr.is_depth
    inlier_px = 1.2 if is_depth else cfg.inlier_px
    min_frac = 0.45 if is_depth else cfg.min_inlier_fraction
    # larger balls show more of the shading and texture near the rim: allow sqrt(r / 30 px)
    # circles of at least large_ball_px: a longer gap (a half-hidden rim), and for the
    # modalities in large_max_rms_px a larger RMS
    large = not is_depth and rr >= cfg.large_ball_px
    max_rms_px = cfg.max_rms_px
    large_rms = cfg.large_max_rms_px.get(s.modality) if large else None
    if large_rms is not None:
        max_rms_px = large_rms
    max_rms = 1.0 if is_depth else max_rms_px * max(1.0, math.sqrt(rr / 30.0))
    max_gap = cfg.large_max_arc_gap_deg if large else cfg.max_arc_gap_deg

    offset = np.array([x0, y0], dtype=np.float64)
    # where the rim has the background's brightness, the strongest gradient on a profile
    # is the shading inside the ball, 1-4 px inwards: only rim-like edges are used
    use = e2.valid & _rim_edges(e2, win, cx, cy, cfg) if not is_depth else e2.valid
    if near_px > 0:
        off = np.hypot(e2.pts_px[:, 0] - cx, e2.pts_px[:, 1] - cy) - rr
        use &= np.abs(off) < near_px
    n_use = int(np.count_nonzero(use))
    pts2 = e2.pts_px[use] + offset
    if pts2.shape[0] < 12:
        return _reject(pb.REJECT_POOR_FIT, f"only {pts2.shape[0]} silhouette edges")
    rays = pixels_to_rays(s, pts2)
    try:
        cone, inl = ransac_cone(
            rays,
            threshold_rad=inlier_px / fr.f_px,
            rng=fr.rng,
            sigma_floor_rad=cfg.sigma_floor_px / fr.f_px,
        )
    except DetectError as exc:
        return _reject(pb.REJECT_POOR_FIT, f"cone fit failed: {exc}")
    frac_all = float(inl.sum()) / float(n2)
    frac = frac_all if is_depth else float(inl.sum()) / float(max(n_use, 1))
    res_all, _alpha = cone_angles(rays, cone.w)
    res_px = res_all[inl] * fr.f_px
    rms = float(np.sqrt(np.mean(res_px * res_px))) if res_px.size else math.inf
    # a circle located by the shading: its rim is partly not in the image by definition
    min_rim = cfg.shaded_min_rim_fraction if near_px > 0 else cfg.min_rim_fraction
    # inliers all round the ball (no gap over round_gap_deg): the rest of the rim has the
    # background's grey there (a lit top against a bright wall)
    if (
        not is_depth
        and frac_all < min_rim
        and inl.any()
        and _arc_gap_deg(e2.phi[use][inl]) <= cfg.round_gap_deg
    ):
        min_rim = min(min_rim, cfg.min_rim_fraction_round)
    retry = not (narrow or is_depth or near_px > 0 or not cfg.two_peak_retry)
    if frac < min_frac or (not is_depth and frac_all < min_rim):
        if retry and guess.source in BALL_LIKE_SOURCES:
            fr.retries.append((cxg, cyg, rr, guess))
        return _reject(
            pb.REJECT_POOR_FIT,
            f"{frac_all:.0%} of silhouette rays on the cone ({frac:.0%} of the rim-like edges)",
        )
    # (tracker and model candidates only: on Hough's clutter circles it let one through
    # in 50 ball-less mono frames)
    if rms > max_rms and not is_depth and cfg.trim_sigmas > 0 and guess.source in BALL_LIKE_SOURCES:
        # a holder (stick, fingers) crossing the rim: the rays it touches are off the
        # cone by a fraction of a pixel; trimmed as outliers of the robust scale
        trimmed = _trim_cone(rays, cone, inl, fr)
        if trimmed is not None:
            t_cone, t_inl, t_rms = trimmed
            t_frac = float(t_inl.sum()) / float(max(n_use, 1))
            if (
                t_rms <= max_rms
                and t_frac >= min_frac
                and float(t_inl.sum()) / float(n2) >= min_rim
                and t_inl.sum() >= cfg.trim_keep * inl.sum()
            ):
                cone, inl, rms, frac = t_cone, t_inl, t_rms, t_frac
    if rms > max_rms:
        if retry and guess.source in BALL_LIKE_SOURCES:
            fr.retries.append((cxg, cyg, rr, guess))
        return _reject(pb.REJECT_POOR_FIT, f"silhouette residual {rms:.2f}px rms")
    # the inliers must go round the ball, not sit on one corner or one straight edge
    max_gap_deg = _arc_gap_deg(e2.phi[use][inl])
    prof: _Profile | None = _Profile(win, cx, cy, rr, e2, use, inl, offset, inlier_px, n2)
    ray_idx = np.flatnonzero(use)
    # a gap over the small-circle limit is searched for a weak rim even where the large
    # limit would pass it: the dark side's edges condition the fit (measured: skipping
    # the search for 150-210 degree gaps moved mono's seed-2 calibration 10 -> 19 mm)
    if max_gap_deg > cfg.max_arc_gap_deg and not is_depth and cfg.gap_search_px > 0:
        sil = _Silhouette(pts2, rays, cone, inl, ray_idx)
        closed = _close_gap(fr, win, offset, e2, sil, inlier_px / fr.f_px)
        if closed is not None:
            c_inl = closed.inliers
            c_use = int(np.unique(closed.ray_index).size)
            c_res = cone_angles(closed.rays, closed.cone.w)[0][c_inl] * fr.f_px
            c_rms = float(np.sqrt(np.mean(c_res * c_res))) if c_res.size else math.inf
            c_frac = float(c_inl.sum()) / float(max(c_use, 1))
            c_gap = _arc_gap_deg(e2.phi[closed.ray_index[c_inl]])
            if (
                c_gap <= max_gap
                and c_gap < max_gap_deg
                and c_rms <= max_rms
                and c_frac >= min_frac
                and float(c_inl.sum()) / float(n2) >= min_rim
            ):
                # the edge model (IR) relocates pass-2 gradient peaks: not these
                pts2, rays, cone, inl, prof = closed.pts_px, closed.rays, closed.cone, c_inl, None
                ray_idx = closed.ray_index
                rms, frac, n_use, max_gap_deg = c_rms, c_frac, c_use, c_gap
    if max_gap_deg > max_gap:
        return _reject(
            pb.REJECT_POOR_FIT, f"silhouette seen over too short an arc (gap {max_gap_deg:.0f} deg)"
        )
    # the reported circle (overlays, tracking) of an intensity camera: through the
    # silhouette inliers, not the first pass's coarser circle (up to ~5 px off for a 75 px
    # ball found without tracking). Depth keeps the first pass's: its pixel-quantised
    # silhouette edges come out ~0.6 px small, and the depth fit takes its disc from it
    ex, ey, er = fit_circle(pts2[inl]) if not is_depth else (cxg, cyg, rr)
    if not (math.isfinite(er) and abs(er - rr) < 0.2 * rr):
        ex, ey, er = cxg, cyg, rr
    # a large ball near a border, through the lens distortion, is an oval: its fitted
    # circle can reach past the edge points by a pixel; the edge points must keep the
    # margin, the circle may reach BORDER_OVAL_PX closer
    inl_pts = pts2[inl]
    if _cut_by_border(ex, ey, er, w, h, margin) and (
        _cut_by_border(ex, ey, er, w, h, margin - BORDER_OVAL_PX)
        or _points_near_border(inl_pts, w, h, margin)
    ):
        return _reject(
            pb.REJECT_BORDER,
            f"ball cut by the image border (circle {ex:.0f},{ey:.0f} r={er:.1f}px in {w}x{h})",
        )
    max_tan = cfg.max_tangential_gradient.get(s.modality)
    if max_tan is not None and near_px > 0:
        max_tan = max(max_tan, cfg.shaded_max_tangential_gradient)
    if max_tan is not None:
        tan = _tangential_gradient(win, pts2[inl] - offset, ex - x0, ey - y0)
        if tan > max_tan and guess.source in BALL_LIKE_SOURCES:
            # texture edges next to the rim turn its gradients; the colour hint's channel
            # sees the ball's outline alone (a box of the ball's colour stays straight)
            hinted = _hint_window(fr, x0, y0, x1, y1)
            if hinted is not None:
                tan = min(tan, _tangential_gradient(hinted, pts2[inl] - offset, ex - x0, ey - y0))
        if tan > max_tan:
            return _reject(
                pb.REJECT_POOR_FIT,
                f"image gradients along the silhouette are not radial (median sin "
                f"{tan:.2f} > {max_tan:g}: straight edges or a corner, not a ball)",
            )
    if fr.hint_rgb is not None and not _colour_matches(fr, x0 + cx, y0 + cy, rr):
        return _reject(pb.REJECT_LOW_CONFIDENCE, "inside of the circle is not the ball's colour")
    centre = cone.centre_m(fr.radius_m)
    # neighbouring rays share pixels (smoothing, interpolation, JPEG blocks)
    cov = _cone_covariance_m2(cone, fr.radius_m, rr, n2)
    dist = float(np.linalg.norm(centre))
    near, far = s.working_range_m
    if not (0.5 * near <= dist <= 1.5 * far):
        return _reject(
            pb.REJECT_RADIUS_INCONSISTENT,
            f"ball of radius {fr.radius_m:.3f} m would be at {dist:.2f} m, outside the "
            f"working range {near:g}-{far:g} m",
        )
    circle = Circle(cx=ex, cy=ey, r=er, score=guess.score, source=guess.source)
    fit = _Fit(
        circle,
        centre,
        cov,
        rms,
        frac,
        contrast,
        pts2[inl],
        seen_fraction=n_use / n2,
        profile=prof,
    )
    if fr.is_depth:
        return _depth_fit(fr, fit)
    if grow > 0 and cfg.outer_rim_px > 0:
        sil = _Silhouette(pts2, rays, cone, inl, ray_idx)
        rim = _outer_rim(fr, win, offset, e2, sil, guess)
        if rim is not None:  # the fit is an inner (shading) contour: the rim is outside
            res = _refine(fr, rim, grow=grow - 1, exact_guess=True)
            if isinstance(res, _Fit):
                # the same ball centre again: the outer edges were clutter, keep this fit
                moved_m = float(np.linalg.norm(res.centre_m - centre))
                return fit if moved_m < OUTER_RIM_SAME * dist else res
            return _reject(
                res[0], f"a rim outside the fitted circle (r={rr:.1f}px); there: {res[1]}"
            )
    return fit


CLIP_LEVEL = 250
"""A channel at or above this (uint8) is taken as clipped by overexposure."""


@functools.lru_cache(maxsize=16)
def _clipped_path_hues(hint_rgb: tuple[int, int, int]) -> npt.NDArray[np.int16]:
    """Hues (OpenCV ``HSV_FULL``, 0-255) of the hint colour overexposed: clip(k · hint)
    for k from 1 to 16 (the red channel of an orange ball clips first, then green: its
    hue walks to yellow)."""
    import cv2

    k = np.geomspace(1.0, 16.0, 48)[:, None]
    path = np.clip(np.round(k * np.asarray(hint_rgb, dtype=np.float64)), 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(path.reshape(1, -1, 3), cv2.COLOR_RGB2HSV_FULL)[0]
    return np.asarray(np.unique(hsv[:, 0]), dtype=np.int16)


def _hint_similarity(
    patch: npt.NDArray[np.uint8], hint_rgb: tuple[int, int, int]
) -> npt.NDArray[np.float64]:
    """Per-pixel similarity (0-255) of ``patch`` (h, w, 3) to the ball's colour, aware of
    overexposure: a pixel with a clipped channel (>= :data:`CLIP_LEVEL`) is compared
    with the hint's overexposed hues (:func:`_clipped_path_hues`) and keeps the better
    of the two; a pixel with all three channels clipped carries no colour and is NaN."""
    import cv2

    from ballcal.detect.coarse import hint_channel

    sim = hint_channel(patch, hint_rgb).astype(np.float64)
    top = patch.max(axis=2)
    clipped = top >= CLIP_LEVEL
    if not clipped.any():
        return sim
    hsv = cv2.cvtColor(patch, cv2.COLOR_RGB2HSV_FULL)
    hues = _clipped_path_hues(hint_rgb)
    h = hsv[..., 0][clipped].astype(np.int16)
    dh = np.abs(h[:, None] - hues[None, :])
    dh = np.minimum(dh, 256 - dh).min(axis=1).astype(np.float64)
    sat = hsv[..., 1][clipped].astype(np.float64) / 255.0
    sim[clipped] = np.maximum(sim[clipped], np.clip(255.0 - 4.0 * dh, 0, 255) * sat)
    sim[patch.min(axis=2) >= CLIP_LEVEL] = np.nan
    return sim


def _hint_window(fr: _Frame, x0: int, y0: int, x1: int, y1: int) -> npt.NDArray[np.float32] | None:
    """rgb with a colour hint: the window's hue similarity to the hint
    (:func:`detect.coarse.hint_channel`, 0-255), smoothed like the profiles' window;
    ``None`` without a hint."""
    if fr.hint_rgb is None:
        return None
    from ballcal.detect.coarse import hint_channel

    patch = np.ascontiguousarray(fr.image[y0:y1, x0:x1])
    return smooth(hint_channel(patch, fr.hint_rgb).astype(np.float32))


def _two_peak_edges(
    fr: _Frame, win: npt.NDArray[np.float32], cx: float, cy: float, r: float, e2: Edges
) -> Edges:
    """Each ray's strongest or second-strongest gradient peak (more than 2 px apart),
    whichever is nearer the circle that RANSAC fits through all of them (400 samples;
    the rim is a circle through most rays, a texture's edges are lines)."""
    e2b = radial_edges(
        win,
        cx,
        cy,
        r,
        n_rays=e2.phi.size,
        r_lo=0.8,
        r_hi=1.2,
        step_px=0.25,
        measure_blur=True,
        second_px=2.0,
    )
    ok1, ok2 = e2.valid, e2b.valid
    pts = np.concatenate([e2.pts_px[ok1], e2b.pts_px[ok2]])
    if pts.shape[0] < 12:
        return e2
    (gx, gy, gr), _m = ransac_circle(
        pts,
        threshold_px=max(0.8, 0.03 * r),
        rng=np.random.default_rng([fr.refinements, 2]),
        iterations=400,
    )
    if not math.isfinite(gr):
        return e2
    d1 = np.abs(np.hypot(e2.pts_px[:, 0] - gx, e2.pts_px[:, 1] - gy) - gr)
    d2 = np.abs(np.hypot(e2b.pts_px[:, 0] - gx, e2b.pts_px[:, 1] - gy) - gr)
    second = ok2 & (~ok1 | (d2 < d1))
    width = None
    if e2.width_px is not None and e2b.width_px is not None:
        width = np.where(second, e2b.width_px, e2.width_px)
    return Edges(
        pts_px=np.where(second[:, None], e2b.pts_px, e2.pts_px),
        strength=np.where(second, e2b.strength, e2.strength),
        valid=ok1 | ok2,
        phi=e2.phi,
        width_px=width,
        blur_px=e2.blur_px,
    )


def _narrow_retry(fr: _Frame, cx: float, cy: float, r: float, guess: Circle) -> _Fit | None:
    """A tracker or model candidate that failed on the fraction of rays on the cone or
    its RMS, tried again on each ray's better of its two strongest edges
    (:func:`_two_peak_edges`), around the coarse guess and, if it differs by over 10 %
    of the radius, around the first pass's circle (cx, cy, r; image px). Texture right
    behind the ball (a checkerboard, a striped shirt) has edges stronger than the rim
    just outside it: each ray's strongest gradient is then often the texture's, and the
    first pass may fit a circle of the texture's edges. Run once every other stage has
    failed (:func:`detect_frame`), so frames those explain are unchanged; every check
    applies to the retried fit, and when it fails too the first rejection stands."""
    circles = [Circle(cx=guess.cx, cy=guess.cy, r=guess.r, score=guess.score, source=guess.source)]
    if math.hypot(cx - guess.cx, cy - guess.cy) + abs(r - guess.r) > 0.1 * guess.r:
        circles.append(Circle(cx=cx, cy=cy, r=r, score=guess.score, source=guess.source))
    for c in circles:
        if fr.refinements >= fr.config.max_refinements:
            break
        res = _refine(fr, c, grow=1, exact_guess=True, narrow=True)
        if isinstance(res, _Fit):
            return res
    return None


def _trim_cone(
    rays: F64, cone: ConeFit, inl: npt.NDArray[np.bool_], fr: _Frame
) -> tuple[ConeFit, npt.NDArray[np.bool_], float] | None:
    """Robust refit of a silhouette cone: inliers further than ``trim_sigmas`` robust σ
    (1.4826 × MAD of the inliers' residuals, at least ``trim_floor_px``) from their
    median residual are dropped and the cone is refitted by least squares, twice.
    Returns (cone, inliers, RMS px) or ``None``."""
    cfg = fr.config
    for _ in range(2):
        res_px = cone_angles(rays, cone.w)[0] * fr.f_px
        r_in = res_px[inl]
        if r_in.size < 12:
            return None
        med = float(np.median(r_in))
        sigma = max(1.4826 * float(np.median(np.abs(r_in - med))), cfg.trim_floor_px)
        keep = inl & (np.abs(res_px - med) <= cfg.trim_sigmas * sigma)
        if keep.sum() < 12:
            return None
        try:
            cone = fit_cone(rays[keep], sigma_floor_rad=cfg.sigma_floor_px / fr.f_px)
        except DetectError:
            return None
        inl = keep
    res_px = cone_angles(rays, cone.w)[0][inl] * fr.f_px
    return cone, inl, float(np.sqrt(np.mean(res_px * res_px)))


def _colour_matches(fr: _Frame, cx: float, cy: float, r: float) -> bool:
    """True when most of the disc's inside has the hue of the ball's colour hint.

    Overexposure: pixels with a clipped channel are compared with the hint's
    overexposed hues, white (all channels clipped) pixels are left out; when over
    three quarters of the disc is white there is no colour left to check and the disc
    is not the ball's colour. Where at least :data:`UNCLIPPED_MIN` of the disc is
    unclipped, those pixels alone must have the hint's hue (the dim side of an
    overexposed ball keeps its true colour; a yellow object's does not)."""
    if fr.hint_rgb is None:
        return True
    a = max(int(0.6 * r), 1)
    x0, y0 = max(int(cx) - a, 0), max(int(cy) - a, 0)
    patch = fr.image[y0 : int(cy) + a + 1, x0 : int(cx) + a + 1]
    if patch.size == 0:
        return False
    patch = np.ascontiguousarray(patch)
    sim = _hint_similarity(patch, fr.hint_rgb)
    informative = np.isfinite(sim)
    if informative.mean() < 0.25:
        return False
    unclipped = patch.max(axis=2) < CLIP_LEVEL
    if unclipped.mean() >= UNCLIPPED_MIN:
        return float(np.median(sim[unclipped])) >= fr.config.min_hint_similarity
    return float(np.median(sim[informative])) >= fr.config.min_hint_similarity


UNCLIPPED_MIN = 0.2
"""Fraction of unclipped disc pixels above which :func:`_colour_matches` checks those
alone."""


def _tangential_gradient(win: npt.NDArray[np.float32], pts: F64, cx: float, cy: float) -> float:
    """Median over the silhouette points ``pts`` ((N, 2), px in the smoothed window
    ``win``) of |sin| of the angle between the image gradient and the radial direction
    from (cx, cy): the tangential share √(Eₜ / (Eᵣ + Eₜ)) of the gradient energy, summed
    over the colour channels. ~0.02-0.15 on a ball's rim (0 on an exact disc; shading
    rotates the gradient near a weak rim), 0.13-0.4 on a circle fitted to straight edges
    or a box's corner, whose gradients keep the edges' directions."""
    d = pts - np.array([cx, cy])
    u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    x, y = pts[:, 0], pts[:, 1]
    gx = _sample(win, x + 0.5, y) - _sample(win, x - 0.5, y)  # (N, C)
    gy = _sample(win, x, y + 0.5) - _sample(win, x, y - 0.5)
    ux, uy = u[:, :1], u[:, 1:]
    e_rad = np.sum((gx * ux + gy * uy) ** 2, axis=1)
    e_tan = np.sum((gy * ux - gx * uy) ** 2, axis=1)
    return float(np.median(np.sqrt(e_tan / np.maximum(e_rad + e_tan, 1e-12))))


def _sample(img: npt.NDArray[np.float32], xs: F64, ys: F64) -> npt.NDArray[np.float32]:
    import cv2

    v = cv2.remap(
        img,
        xs.astype(np.float32).reshape(1, -1),
        ys.astype(np.float32).reshape(1, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    out = np.asarray(v, dtype=np.float32).reshape(xs.size, -1)
    return out


def _depth_sphere(fr: _Frame, cx: float, cy: float, rin: float) -> SphereFit | tuple[int, str]:
    """Sphere of known radius on the depth pixels within ``rin`` px of (cx, cy)."""
    s, cfg = fr.sensor, fr.config
    x0, y0 = max(int(cx - rin), 0), max(int(cy - rin), 0)
    x1, y1 = min(int(cx + rin) + 2, s.width_px), min(int(cy + rin) + 2, s.height_px)
    gx, gy = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
    inside = (gx - cx) ** 2 + (gy - cy) ** 2 <= rin * rin
    z = depth_to_m(fr.image[y0:y1, x0:x1]).astype(np.float64)
    ok = inside & np.isfinite(z)
    if ok.sum() < 8:
        return _reject(pb.REJECT_POOR_FIT, f"only {int(ok.sum())} valid depth pixels on the ball")
    # thin out large balls (bounded cost): at most ~800 points, on a regular stride
    idx = np.flatnonzero(ok)
    if idx.size > 800:
        idx = idx[:: math.ceil(idx.size / 800)]
    px = np.stack([gx.ravel()[idx], gy.ravel()[idx]], axis=1)
    xy = pixels_to_normalized(s, px)
    zz = z.ravel()[idx]
    pts = np.concatenate([xy * zz[:, None], zz[:, None]], axis=1)
    sph = fit_sphere_known_radius(
        pts,
        fr.radius_m,
        rng=fr.rng,
        threshold_m=cfg.depth_inlier_m,
        sigma_floor_m=cfg.depth_sigma_floor_m,
    )
    frac = float(sph.inliers.mean())
    if frac < 0.6:
        return _reject(pb.REJECT_POOR_FIT, f"{frac:.0%} of depth pixels on the sphere")
    return sph


def _bleed_px(fr: _Frame, d_sil_m: float, d_depth_m: float) -> float:
    """How much wider (px) the depth silhouette is than the sphere fitted to the depth
    pixels: f · (asin(R / d_silhouette) − asin(R / d_depth)), the half-angles of the
    two cones."""
    r = fr.radius_m
    return fr.f_px * (
        math.asin(min(r / max(d_sil_m, r), 1.0)) - math.asin(min(r / max(d_depth_m, r), 1.0))
    )


def _depth_fit(fr: _Frame, sil: _Fit) -> _Fit | tuple[int, str]:
    """Sphere of known radius on the depth pixels inside the silhouette, combined with it.

    Structured-light cameras bleed the nearer side of a depth edge outwards: the disc is
    a few px fatter than the sphere's silhouette, which puts the silhouette's range too
    near and the disc's outer ring off the sphere. The bleed is estimated from the two
    cones (:func:`_bleed_px`); between ``depth_bleed_min_px`` and
    ``depth_max_bleed_px`` the sphere is refitted on the disc shrunk by it and the
    centre is the sphere fit's alone (the silhouette's range is biased by the bleed)."""
    if not fr.is_depth:
        return sil
    cfg = fr.config
    c = sil.circle
    sph = _depth_sphere(fr, c.cx, c.cy, 0.85 * c.r)
    if not isinstance(sph, SphereFit):
        return sph
    d_depth = float(np.linalg.norm(sph.centre_m))
    d_sil = float(np.linalg.norm(sil.centre_m))
    bleed = _bleed_px(fr, d_sil, d_depth)
    if cfg.depth_bleed_min_px <= bleed <= cfg.depth_max_bleed_px:
        shrunk = _depth_sphere(fr, c.cx, c.cy, 0.85 * (c.r - bleed))
        if isinstance(shrunk, SphereFit):
            d_shrunk = float(np.linalg.norm(shrunk.centre_m))
            again = _bleed_px(fr, d_sil, d_shrunk)
            if cfg.depth_bleed_min_px <= again <= cfg.depth_max_bleed_px:
                circle = dataclasses.replace(c, r=c.r - again)
                return _Fit(
                    circle,
                    shrunk.centre_m,
                    shrunk.cov_m2,
                    shrunk.rms_m,
                    min(float(shrunk.inliers.mean()), sil.inlier_fraction),
                    sil.contrast,
                    sil.edges,
                    detector_depth=True,
                )
    sd = math.sqrt(max(float(np.trace(sil.cov_m2)), 0.0))
    if abs(d_depth - d_sil) > max(0.08 * d_depth, 6.0 * sd, 0.03):
        return _reject(
            pb.REJECT_RADIUS_INCONSISTENT,
            f"silhouette radius {sil.circle.r:.1f}px puts the ball at {d_sil:.3f} m, "
            f"depth at {d_depth:.3f} m (silhouette {bleed:+.1f}px wider than the depth "
            "sphere's)",
        )
    frac = float(sph.inliers.mean())
    centre, cov = combine_estimates(sph.centre_m, sph.cov_m2, sil.centre_m, sil.cov_m2)
    return _Fit(
        sil.circle,
        centre,
        cov,
        sph.rms_m,
        min(frac, sil.inlier_fraction),
        sil.contrast,
        sil.edges,
        detector_depth=True,
    )


# --------------------------------------------------------------------------- entry point


_DEFAULT_CONFIG = DetectConfig()


def detect_frame(
    sensor: SensorSpec,
    image: npt.NDArray[Any],
    ball_radius_m: float,
    *,
    detector: str = "auto",
    state: TrackState | None = None,
    model: OnnxDetector | None = None,
    hint_rgb: tuple[int, int, int] | None = None,
    config: DetectConfig | None = None,
    seed: int = 0,
) -> Observation:
    """Detect the ball in one frame of ``sensor``; never raises for a bad frame.

    ``image``: rgb (H, W, 3) uint8, mono/ir (H, W) uint8, depth (H, W) uint16 mm or float32
    m. ``detector``: ``auto`` (the model when given — e.g. ``detect.shipped_model()`` —,
    Hough when not or on low confidence),
    ``onnx`` (the model only; needs ``model``) or ``hough``. ``state``: per-sensor tracking
    state, updated in place (the last position is searched first). ``hint_rgb``: ball
    colour for rgb sensors. ``seed``: RANSAC seed (pass the frame index for reproducible
    per-frame results). A frame that cannot be used returns ``detected=False`` with a
    ``ballcal.RejectReason`` and a detail naming the sensor and the problem.
    """
    t0 = time.perf_counter()
    cfg = config or _DEFAULT_CONFIG
    if detector not in DETECTORS:
        raise DetectError(f"detector {detector!r}: expected one of {', '.join(DETECTORS)}")
    if detector == "onnx" and model is None:
        raise DetectError("detector 'onnx' needs a model (pass model= / --model PATH)")
    if not sensor.modality.is_camera:
        return Observation(sensor.name, False, pb.REJECT_OTHER, f"{sensor.modality} unsupported")
    img, problem = _check_image(sensor, image)
    if img is None:
        if state is not None:
            state.update(None, state.detector)
        return Observation(
            sensor.name, False, pb.REJECT_OTHER, problem, elapsed_s=time.perf_counter() - t0
        )
    rng = np.random.default_rng(seed)
    is_depth = sensor.modality is Modality.DEPTH
    fr = _Frame(
        sensor=sensor,
        image=img,
        is_depth=is_depth,
        radius_m=ball_radius_m,
        config=cfg,
        rng=rng,
        f_px=0.5 * float(sensor.camera_matrix[0, 0] + sensor.camera_matrix[1, 1]),
        hint_rgb=hint_rgb if sensor.modality is Modality.RGB and img.ndim == 3 else None,
    )
    best: _Fit | None = None
    best_det: int = pb.DETECTOR_UNSPECIFIED
    failures: list[CandidateFailure] = []
    budget_spent = False
    # the shading fit tries the model's and the tracker's failed candidates, best score
    # first, once no candidate has passed (each try costs ~10 ms); not Hough's: with Hough
    # alone it made 1-2 false detections in 40 ball-less high-clutter frames
    shaded_queue: list[tuple[Circle, int, int]] = []  # candidate, detector, its failure

    def fail(reason: int, detail: str, circle: Circle | None = None) -> int:
        failures.append(CandidateFailure(int(reason), detail, circle, len(failures)))
        return len(failures) - 1

    shaded_tries = 0
    use_model = model is not None and detector in ("auto", "onnx")

    def try_shaded() -> None:
        nonlocal best, best_det, shaded_tries, budget_spent
        queue = sorted(shaded_queue, key=lambda q: -q[0].score)
        shaded_queue.clear()
        for c, det, k in queue:
            if best is not None or shaded_tries >= cfg.shaded_max_per_frame:
                return
            if fr.refinements >= cfg.max_refinements:
                budget_spent = True
                return
            failed = failures[k]
            res, tried = _refine_shaded(fr, c, (failed.reason, failed.detail))
            shaded_tries += int(tried)
            if res is None:
                continue
            if isinstance(res, _Fit):
                best, best_det = res, det
            else:  # the same candidate: its rejection stays, the shading's is added
                failures[k] = dataclasses.replace(
                    failed, detail=f"{failed.detail}; circle located by its shading: {res[1]}"
                )

    def consider(cands: list[Circle], det: int) -> bool:
        """Refine candidates; True when one was accepted."""
        nonlocal best, best_det, budget_spent
        found = False
        for c in cands[: cfg.max_candidates]:
            if fr.refinements >= cfg.max_refinements:
                budget_spent = True
                break
            res = _refine(fr, c)
            if isinstance(res, _Fit):
                if best is None or res.quality > best.quality:
                    best, best_det = res, det
                found = True
                if res.quality > 0.9:
                    break
            else:
                k = fail(res[0], res[1], c)
                if det != pb.DETECTOR_HOUGH:
                    shaded_queue.append((c, det, k))
        return found

    # 1. the tracked position
    pred = state.predicted(cfg.track_max_misses) if state is not None else None
    if pred is not None and state is not None:
        consider([pred], state.detector)
    # 2. the coarse detectors
    coarse_u8: npt.NDArray[np.uint8] | None = None

    def searching() -> bool:
        return (best is None or best.quality < cfg.good_quality) and not budget_spent

    if searching():
        if use_model and model is not None:
            coarse_u8 = intensity_u8(sensor, img, None)
            cands = [c for c in model.detect(coarse_u8, img) if c.score > 0.0]
            if detector == "auto":
                cands = [c for c in cands if c.score >= cfg.onnx_min_confidence]
            consider(cands, pb.DETECTOR_ONNX)
            try_shaded()  # before Hough's candidates, which are mostly clutter here
            if best is None and detector == "onnx" and not cands:
                fail(pb.REJECT_NOT_FOUND, "the model found no ball")
        if searching() and detector in ("auto", "hough"):
            gray = intensity_u8(sensor, img, hint_rgb if sensor.modality is Modality.RGB else None)
            polarity = 1 if (sensor.modality is Modality.RGB and hint_rgb is not None) else 0
            if pred is not None:
                pad = int(3 * pred.r + 20)
                roi = (
                    max(int(pred.cx) - pad, 0),
                    max(int(pred.cy) - pad, 0),
                    min(int(pred.cx) + pad, sensor.width_px),
                    min(int(pred.cy) + pad, sensor.height_px),
                )
                consider(
                    coarse_candidates(sensor, gray, ball_radius_m, roi=roi, polarity=polarity),
                    pb.DETECTOR_HOUGH,
                )
            if searching():
                cands = coarse_candidates(sensor, gray, ball_radius_m, polarity=polarity)
                if not consider(cands, pb.DETECTOR_HOUGH) and not cands:
                    fail(pb.REJECT_NOT_FOUND, "no circle found")
    try_shaded()
    # texture behind the ball: the model's failed candidates on their two strongest edges
    retries = sorted(fr.retries, key=lambda q: -q[3].score)[: cfg.max_candidates]
    for cx_, cy_, r_, guess_ in retries:
        if best is not None:
            break
        if fr.refinements >= cfg.max_refinements:
            budget_spent = True
            break
        again = _narrow_retry(fr, cx_, cy_, r_, guess_)
        if again is not None:
            best = again
            best_det = (
                pb.DETECTOR_ONNX
                if guess_.source == "onnx"
                else (state.detector if state is not None else pb.DETECTOR_ONNX)
            )
    elapsed = time.perf_counter() - t0
    if best is None:
        if state is not None:
            state.update(None, state.detector)
        others: tuple[tuple[int, int], ...] = ()
        if budget_spent and not failures:
            reason, detail = (
                int(pb.REJECT_TIME_BUDGET),
                f"work budget of {cfg.max_refinements} refinements spent",
            )
        elif failures:
            # the candidate most likely to be the ball explains the frame, not the last
            reason, detail, others = _explain(failures)
        else:
            reason, detail = int(pb.REJECT_NOT_FOUND), "no circle found"
        return Observation(
            sensor.name,
            False,
            reason,
            f"sensor {sensor.name}: {detail}",
            elapsed_s=elapsed,
            refinements=fr.refinements,
            budget_spent=budget_spent,
            other_reasons=others,
        )
    if state is not None:
        state.update(best.circle, best_det)
    if not best.detector_depth:
        best = _precise(fr, best)
        min_r = cfg.limb_correction.get(sensor.modality)
        if min_r is not None and best.circle.r >= min_r:
            best = _limb_corrected(fr, best)
        elapsed = time.perf_counter() - t0
    return Observation(
        sensor=sensor.name,
        detected=True,
        reason=pb.REJECT_NONE,
        detail="",
        detector=pb.DETECTOR_DEPTH if best.detector_depth else best_det,
        confidence=float(np.clip(best.quality, 0.0, 1.0)),
        circle=best.circle,
        centre_m=best.centre_m,
        covariance_m2=best.cov_m2,
        fit_residual=best.rms,
        edge_px=best.edges,
        elapsed_s=elapsed,
        refinements=fr.refinements,
        budget_spent=budget_spent,
    )
