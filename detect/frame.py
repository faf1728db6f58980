"""One frame of one sensor -> one ball observation (detected, or rejected with a reason).

The orchestrator of the detection stages: :mod:`detect.candidates` (the circles to try:
tracker, model, Hough) → per candidate :mod:`detect.silhouette` (edge points and a
cone) → :mod:`detect.verify` (named checks) with :mod:`detect.repair` (what is tried
when a check fails or the fit may be an inner contour) → :mod:`detect.centre` (3D
centre and covariance). Each stage reads its own typed options
(:func:`detect.config.stage_config`); ``detect_frame(..., trace=callback)`` receives
every stage's :class:`~detect.context.StageEvent`. See ``docs/detection.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ballcal.detect import candidates as cand
from ballcal.detect import centre, repair, silhouette, verify
from ballcal.detect.candidates import CandidatesConfig, TrackState
from ballcal.detect.coarse import Circle
from ballcal.detect.config import DetectConfig, sensor_config, stage_config
from ballcal.detect.context import (
    BALL_LIKE_SOURCES,
    Fit,
    FrameContext,
    Rejection,
    StageEvent,
    Trace,
)
from ballcal.detect.errors import DetectError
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
    "StageEvent",
    "Trace",
    "TrackState",
    "detect_frame",
    "detector_name",
    "frame_context",
    "most_likely_failure",
    "reason_name",
    "refine_candidate",
]

F64 = npt.NDArray[np.float64]

DETECTORS = ("auto", "onnx", "hough")
"""Accepted values of the ``detector`` option."""

OUTER_RIM_SAME = 0.0025
"""A refinement from the outer rim whose ball centre is within this fraction of the
range of the fit's found the same silhouette: the fit is kept."""

OUTER_CIRCLE_SAME = 0.03
"""An outer circle (repair ``outer_circle``) whose first pass comes back to within this
fraction of the radius of the circle it was found outside (centre distance plus radius
difference) is clutter round the ball (a floor's or a wall's edges round a large ball):
the refinement goes on with the circle it had instead of starting again from the outer
one (which found the same silhouette and the clutter again, at two more refinements'
cost). The first pass is probed on the window at hand (:func:`_probe_first_pass`), else
run by the refinement from the outer circle, which then ends (step
``outer_circle_same``). A real outer rim is at least 8 % larger
(:func:`detect.repair.outer_circle`)."""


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
    ``rim_clipped``: a detection whose rim is clipped (an overexposed ball) without the
    camera's blur given (``DetectConfig.clip_blur_px``): located with a blur estimated
    from the rim itself, or on the gradient peaks, its range is uncertain by a few %.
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
    rim_clipped: bool = False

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


# --------------------------------------------------------------------------- rejections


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


# --------------------------------------------------------------------------- one candidate


def refine_candidate(
    ctx: FrameContext,
    guess: Circle,
    *,
    grow: int = 2,
    exact_guess: bool = False,
    near_px: float = 0.0,
    narrow: bool = False,
    outside_of: tuple[float, float, float] | None = None,
    inner: bool = False,
) -> Fit | Rejection:
    """One refinement of one candidate: silhouette → verify (with repairs) → depth fit,
    round ``guess``; counts as one of the frame's ``max_refinements``.

    ``grow``: how many times the silhouette may still move out to a circle found outside
    it (repairs ``outer_circle``, ``outer_rim``). ``exact_guess``: the guess is already a
    silhouette circle: the first, wide pass is skipped. ``near_px`` > 0: only edge points
    within this distance of the guess circle are fitted (a circle located by the shading
    fit). ``narrow``: each dense profile's edge is the one of its two strongest gradient
    peaks nearer a circle through them all (the two-peak retry). ``outside_of``: the
    first-pass circle (cx, cy, r; image px) whose outer circle ``guess`` is (repair
    ``outer_circle``): a first pass that comes back to it (:data:`OUTER_CIRCLE_SAME`)
    ends the refinement with the rejection step ``outer_circle_same``. ``inner``: each
    dense profile's edge is its innermost significant one (repair ``inner_rim``; with
    ``narrow``: the best of its strongest, second and innermost, repair ``inner_peak``);
    no retries follow either.
    """
    ctx.refinements += 1
    ctx.emit("silhouette", "refine", guess)
    res = _silhouette_and_checks(ctx, guess, grow, exact_guess, near_px, narrow, outside_of, inner)
    if isinstance(res, Rejection) and res.step not in _VERIFY_STEPS and ctx.trace is not None:
        ctx.emit(_stage_of(res.step), res.step, guess, res)
    return res


_VERIFY_STEPS = frozenset(
    [c.name for c in verify.DISC_CHECKS] + [c.name for c in verify.FIT_CHECKS]
)
_CENTRE_STEPS = frozenset(("depth_pixels", "depth_sphere", "depth_range"))


def _stage_of(step: str) -> str:
    if step in _CENTRE_STEPS:
        return "centre"
    return "repair" if step in ("outer_rim", "outer_circle_same") else "silhouette"


INNER_RIM_SHARE = 0.2
"""An accepted intensity-camera fit with at least this share of its inliers having an
edge as strong just inside them (:func:`detect.verify.inner_step_share`) is refined again
on each ray's innermost significant edge (repair ``inner_rim``); a smaller circle that
passes every check with :data:`INNER_RIM_GAIN` × the fit's inliers replaces it."""
INNER_RIM_GAIN = 1.25
"""The inner-rim refit replaces a fit only with at least this many times its inliers:
where the fit took texture edges outside the rim on part of it, the rim's circle is on
many more rays (1.8-2.5× on the textured class's such fits); where a hand's fingers lie
in front of the rim, the innermost edges follow them and the refit is on no more rays
(0.84-1.07×) and would read the ball 1-3 % far."""

PROBE_MARGIN_PX = 6.0
"""What the first pass reads beyond 1.6 radii of its guess (px): the last profile sample
(0.5), the bilinear neighbour (1) and the smoothing kernel's half-width (3), rounded up."""


def _probe_first_pass(
    ctx: FrameContext, w: silhouette.Window, guess: Circle
) -> tuple[float, float, float] | None:
    """The first pass round ``guess`` (an outer circle) on the window ``w`` at hand, when
    every pixel it reads is one the window smoothed as a window of its own would (1.6
    radii plus :data:`PROBE_MARGIN_PX` from each window side that is not the image's):
    its circle (cx, cy, r; image px), or None (it reaches too far, or found no circle).
    On a copy of the frame's generator and without the trace: the frame goes on as if it
    had not run."""
    s = ctx.sensor
    reach = 1.6 * guess.r + PROBE_MARGIN_PX
    if (
        (w.x0 > 0 and guess.cx - reach < w.x0)
        or (w.y0 > 0 and guess.cy - reach < w.y0)
        or (w.x1 < s.width_px and guess.cx + reach > w.x1 - 1)
        or (w.y1 < s.height_px and guess.cy + reach > w.y1 - 1)
    ):
        return None
    probe = dataclasses.replace(ctx, rng=copy.deepcopy(ctx.rng), trace=None)
    first = silhouette.first_pass(probe, w, guess)
    if isinstance(first, Rejection):
        return None
    return first.cx + w.x0, first.cy + w.y0, first.r


def same_circle(a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    """Whether circles ``a`` and ``b`` (cx, cy, r; px) are one within
    :data:`OUTER_CIRCLE_SAME` of ``b``'s radius (centre distance plus radius difference)."""
    return math.hypot(a[0] - b[0], a[1] - b[1]) + abs(a[2] - b[2]) <= OUTER_CIRCLE_SAME * b[2]


def _silhouette_and_checks(
    ctx: FrameContext,
    guess: Circle,
    grow: int,
    exact_guess: bool,
    near_px: float,
    narrow: bool,
    outside_of: tuple[float, float, float] | None = None,
    inner: bool = False,
) -> Fit | Rejection:
    w = silhouette.window(ctx, guess)
    if isinstance(w, Rejection):
        return w
    if exact_guess:
        cx, cy, rr = guess.cx - w.x0, guess.cy - w.y0, guess.r
    else:
        first = silhouette.first_pass(ctx, w, guess)
        if isinstance(first, Rejection):
            return first
        cx, cy, rr = first.cx, first.cy, first.r
        if first.inner:
            # the first pass needed each ray's innermost edge (texture behind the ball):
            # the dense pass picks each ray's edge as the inner-peak retry does, no circle
            # outside it is the rim; on a copy of the frame's generator, so that a
            # candidate it does not make a fit leaves the frame's other fits as they were
            circle = Circle(cx + w.x0, cy + w.y0, rr, guess.score, guess.source)
            sub = dataclasses.replace(ctx, rng=copy.deepcopy(ctx.rng))
            res = _silhouette_and_checks(sub, circle, 0, True, near_px, True, None, True)
            ctx.refinements = sub.refinements
            if isinstance(res, Fit):
                ctx.rng = sub.rng
            return res
        if outside_of is not None and same_circle((cx + w.x0, cy + w.y0, rr), outside_of):
            return Rejection(
                pb.REJECT_POOR_FIT,
                f"the outer circle's first pass came back to r={rr:.1f}px",
                "outer_circle_same",
            )
        if grow > 0 and not ctx.is_depth:
            ring = repair.outer_circle(w.win, cx, cy, rr, ctx.rng)
            if ring is not None:  # the profiles found an inner (shading) contour
                bigger = Circle(ring[0] + w.x0, ring[1] + w.y0, ring[2], guess.score, guess.source)
                ctx.emit("repair", "outer_circle", bigger)
                here = (cx + w.x0, cy + w.y0, rr)
                probe = _probe_first_pass(ctx, w, bigger)
                if probe is not None and same_circle(probe, here):
                    ctx.emit("repair", "outer_circle_same", bigger)
                    grown: Fit | Rejection | None = None
                else:
                    grown = refine_candidate(ctx, bigger, grow=grow - 1, outside_of=here)
                if isinstance(grown, Fit):
                    return grown
                # the outer circle was clutter round the ball (a box edge, the floor's
                # pattern; its first pass came back to this circle): go on with this one
                # (the outer-rim repair still applies)
                grow = min(grow, 1)
    placed = silhouette.place(ctx, w, cx, cy, rr, exact_guess)
    if placed is not None:
        return placed
    e2 = silhouette.profiles(ctx, w, cx, cy, rr, narrow=narrow, inner=inner)
    disc = verify.measure_disc(ctx, w, cx, cy, rr, e2)
    rej = verify.run_checks(ctx, verify.DISC_CHECKS, disc, guess)
    if rej is not None:
        return rej
    cone = silhouette.cone(ctx, w, cx, cy, rr, e2, near_px)
    if isinstance(cone, Rejection):
        return cone
    st = verify.start_fit(
        ctx, w, guess, cx, cy, rr, disc, cone, near_px=near_px, narrow=narrow or inner
    )
    rej = verify.run_checks(ctx, verify.FIT_CHECKS, st, guess)
    if rej is not None:
        if rej.retry and st.may_retry:
            ctx.retries.append((cx + w.x0, cy + w.y0, rr, guess, ctx.candidate))
        return rej
    fit = verify.accepted_fit(ctx, st)
    if ctx.is_depth:
        return centre.depth_fit(ctx, fit)
    if not (narrow or inner) and verify.inner_step_share(st) >= INNER_RIM_SHARE:
        # edges as strong as the fitted ones just inside it: the fit may be texture right
        # outside the rim; the rim is the first edge outwards from the ball's smooth inside
        # (on a copy of the frame's generator: a fit it does not replace goes on as if
        # it had not run)
        ctx.emit("repair", "inner_rim", fit.circle)
        sub = dataclasses.replace(ctx, rng=copy.deepcopy(ctx.rng))
        res = refine_candidate(sub, fit.circle, grow=0, exact_guess=True, inner=True)
        ctx.refinements = sub.refinements
        if (
            isinstance(res, Fit)
            and res.circle.r < fit.circle.r
            and res.edges.shape[0] >= INNER_RIM_GAIN * fit.edges.shape[0]
        ):
            ctx.rng = sub.rng
            return res
    if grow > 0 and ctx.repair.outer_rim_px > 0:
        rim = repair.outer_rim(ctx, w.win, w.offset, st.e2, st.silhouette(), guess)
        if rim is not None:  # the fit is an inner (shading) contour: the rim is outside
            ctx.emit("repair", "outer_rim", rim)
            res = refine_candidate(ctx, rim, grow=grow - 1, exact_guess=True)
            if isinstance(res, Fit):
                # the same ball centre again: the outer edges were clutter, keep this fit
                dist = float(np.linalg.norm(fit.centre_m))
                moved_m = float(np.linalg.norm(res.centre_m - fit.centre_m))
                return fit if moved_m < OUTER_RIM_SAME * dist else res
            return Rejection(
                res.reason,
                f"a rim outside the fitted circle (r={rr:.1f}px); there: {res.detail}",
                "outer_rim",
            )
    ctx.emit("verify", "accepted", fit.circle, centre_m=fit.centre_m)
    return fit


def _refine_shaded(
    ctx: FrameContext, guess: Circle, failed: Rejection
) -> tuple[Fit | Rejection | None, bool]:
    """The silhouette round the circle the shading fit locates for a failed candidate
    (:func:`detect.repair.shaded_circle`): the fit, or the checks' rejection, or None when
    no circle was located; and whether the shading fit was tried."""
    located, tried = repair.shaded_circle(ctx, guess, failed)
    if located is None:
        return None, tried
    ctx.emit("repair", "shaded", located)
    near = repair.shaded_near_px(ctx, located)
    return refine_candidate(ctx, located, grow=0, exact_guess=True, near_px=near), tried


# --------------------------------------------------------------------------- entry point


_DEFAULT_CONFIG = DetectConfig()


def frame_context(
    sensor: SensorSpec,
    image: npt.NDArray[Any],
    ball_radius_m: float,
    cfg: DetectConfig,
    seed: int,
    hint_rgb: tuple[int, int, int] | None,
    trace: Trace | None,
) -> FrameContext:
    """The context the stages share for one frame of ``sensor`` (``image`` already
    checked: :func:`detect_frame` does that), each stage's options resolved for its
    modality, the RANSAC generator seeded by ``seed``."""
    m = sensor.modality
    return FrameContext(
        sensor=sensor,
        image=image,
        is_depth=m is Modality.DEPTH,
        radius_m=ball_radius_m,
        config=cfg,
        rng=np.random.default_rng(seed),
        f_px=0.5 * float(sensor.camera_matrix[0, 0] + sensor.camera_matrix[1, 1]),
        silhouette=stage_config(silhouette.SilhouetteConfig, cfg, m),
        verify=stage_config(verify.VerifyConfig, cfg, m),
        repair=stage_config(repair.RepairConfig, cfg, m),
        centre=stage_config(centre.CentreConfig, cfg, m),
        hint_rgb=hint_rgb if m is Modality.RGB and image.ndim == 3 else None,
        trace=trace,
    )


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
    trace: Trace | None = None,
) -> Observation:
    """Detect the ball in one frame of ``sensor``; never raises for a bad frame.

    ``image``: rgb (H, W, 3) uint8, mono/ir (H, W) uint8, depth (H, W) uint16 mm or float32
    m. ``detector``: ``auto`` (the model when given — e.g. ``detect.shipped_model()`` —,
    Hough when not or on low confidence),
    ``onnx`` (the model only; needs ``model``) or ``hough``. ``state``: per-sensor tracking
    state, updated in place (the last position is searched first). ``hint_rgb``: ball
    colour for rgb sensors. ``seed``: RANSAC seed (pass the frame index for reproducible
    per-frame results). ``trace``: a callback receiving every stage's
    :class:`~detect.context.StageEvent` (diagnostics; it changes no result). A frame that
    cannot be used returns ``detected=False`` with a ``ballcal.RejectReason`` and a
    detail naming the sensor and the problem.
    """
    t0 = time.perf_counter()
    cfg = sensor_config(config, sensor) or _DEFAULT_CONFIG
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
    ctx = frame_context(sensor, img, ball_radius_m, cfg, seed, hint_rgb, trace)
    ccfg = stage_config(CandidatesConfig, cfg, sensor.modality)
    run = _FrameRun(ctx, ccfg)
    pred = state.predicted(ccfg.track_max_misses) if state is not None else None
    # 1. the tracked position
    if pred is not None and state is not None:
        run.consider([pred], state.detector)
    # 2. the coarse detectors
    if run.searching() and model is not None and detector in ("auto", "onnx"):
        cands = cand.model_candidates(sensor, img, model, detector, ccfg)
        run.consider(cands, pb.DETECTOR_ONNX)
        run.try_shaded()  # before Hough's candidates, which are mostly clutter here
        if run.best is None and detector == "onnx" and not cands:
            run.fail(Rejection(pb.REJECT_NOT_FOUND, "the model found no ball"))
    if run.searching() and detector in ("auto", "hough"):
        channel = cand.hough_channel(sensor, img, hint_rgb)
        if pred is not None:
            run.consider(
                cand.hough_candidates(sensor, channel, ball_radius_m, around=pred),
                pb.DETECTOR_HOUGH,
            )
        if run.searching():
            cands = cand.hough_candidates(sensor, channel, ball_radius_m)
            if not run.consider(cands, pb.DETECTOR_HOUGH) and not cands:
                run.fail(Rejection(pb.REJECT_NOT_FOUND, "no circle found"))
    run.try_shaded()
    run.two_peak_retries(state)
    return run.observation(state, t0)


def _rank(fit: Fit) -> tuple[bool, float]:
    """How an accepted fit ranks against the frame's fits of other objects: a tracker or
    model circle that passed every check before a Hough or disc-filter one (a filter
    response, e.g. a circle in a texture behind the ball), then the better fit."""
    return fit.circle.source in BALL_LIKE_SOURCES, fit.quality


def better_fit(new: Fit, best: Fit) -> bool:
    """Whether the accepted fit ``new`` replaces the frame's ``best``: of the same object
    (each circle's centre inside the other) the better fit (:attr:`Fit.quality`), of
    another the higher :func:`_rank`."""
    a, b = new.circle, best.circle
    if math.hypot(a.cx - b.cx, a.cy - b.cy) < min(a.r, b.r):
        return new.quality > best.quality
    return _rank(new) > _rank(best)


class _FrameRun:
    """One frame's search over its candidates: the best fit so far, the rejections, the
    shading fit's queue, the budget."""

    def __init__(self, ctx: FrameContext, cfg: CandidatesConfig) -> None:
        self.ctx, self.cfg = ctx, cfg
        self.best: Fit | None = None
        self.best_det: int = pb.DETECTOR_UNSPECIFIED
        self.failures: list[CandidateFailure] = []
        self.budget_spent = False
        # the shading fit tries the model's and the tracker's failed candidates, best
        # score first, once no candidate has passed (each try costs ~10 ms); not Hough's:
        # with Hough alone it made 1-2 false detections in 40 ball-less high-clutter frames
        self.shaded_queue: list[tuple[Circle, int, int, int]] = []  # + detector, failure, index
        self.shaded_tries = 0
        self.n_candidates = 0

    def fail(self, rej: Rejection, circle: Circle | None = None) -> int:
        self.failures.append(
            CandidateFailure(int(rej.reason), rej.detail, circle, len(self.failures))
        )
        return len(self.failures) - 1

    def out_of_budget(self) -> bool:
        if self.ctx.refinements >= self.cfg.max_refinements:
            self.budget_spent = True
            return True
        return False

    def searching(self) -> bool:
        return (
            self.best is None or self.best.quality < self.cfg.good_quality
        ) and not self.budget_spent

    def consider(self, cands: list[Circle], det: int) -> bool:
        """Refine candidates; True when one was accepted."""
        ctx = self.ctx
        found = False
        for c in cands[: self.cfg.max_candidates]:
            if self.out_of_budget():
                break
            ctx.candidate = self.n_candidates
            self.n_candidates += 1
            ctx.emit("candidates", c.source, c)
            res = refine_candidate(ctx, c)
            if isinstance(res, Fit):
                if self.best is None or better_fit(res, self.best):
                    self.best, self.best_det = res, det
                found = True
                if res.quality > 0.9:
                    break
            else:
                k = self.fail(res, c)
                if det != pb.DETECTOR_HOUGH:
                    self.shaded_queue.append((c, det, k, ctx.candidate))
        return found

    def try_shaded(self) -> None:
        ctx = self.ctx
        queue = sorted(self.shaded_queue, key=lambda q: -q[0].score)
        self.shaded_queue.clear()
        for c, det, k, index in queue:
            if self.best is not None or self.shaded_tries >= ctx.repair.shaded_max_per_frame:
                return
            if self.out_of_budget():
                return
            ctx.candidate = index
            failed = self.failures[k]
            res, tried = _refine_shaded(ctx, c, Rejection(failed.reason, failed.detail))
            self.shaded_tries += int(tried)
            if res is None:
                continue
            if isinstance(res, Fit):
                self.best, self.best_det = res, det
            else:  # the same candidate: its rejection stays, the shading's is added
                self.failures[k] = dataclasses.replace(
                    failed, detail=f"{failed.detail}; circle located by its shading: {res.detail}"
                )

    def two_peak_retries(self, state: TrackState | None) -> None:
        """Texture behind the ball: the model's and tracker's candidates that failed on
        their rays on the cone or RMS, refined on each ray's better of its two strongest
        edges (repair ``two_peak``), then, when none of them passes, each again on the
        best of its strongest, second and innermost significant edges (repair
        ``inner_peak``: both strongest edges can be the texture's)."""
        ctx = self.ctx
        retries = sorted(ctx.retries, key=lambda q: -q[3].score)[: self.cfg.max_candidates]
        for inner in (False, True):
            for cx, cy, r, guess, index in retries:
                if self.best is not None or self.out_of_budget():
                    return
                ctx.candidate = index
                for c in repair.two_peak_circles(cx, cy, r, guess):
                    if ctx.refinements >= self.cfg.max_refinements:
                        break
                    ctx.emit("repair", "inner_peak" if inner else "two_peak", c)
                    res = refine_candidate(
                        ctx, c, grow=1, exact_guess=True, narrow=True, inner=inner
                    )
                    if isinstance(res, Fit):
                        self.best = res
                        self.best_det = (
                            pb.DETECTOR_ONNX
                            if guess.source == "onnx"
                            else (state.detector if state is not None else pb.DETECTOR_ONNX)
                        )
                        break

    def observation(self, state: TrackState | None, t0: float) -> Observation:
        ctx, cfg, best = self.ctx, self.cfg, self.best
        name = ctx.sensor.name
        ctx.candidate = -1
        if best is None:
            if state is not None:
                state.update(None, state.detector)
            others: tuple[tuple[int, int], ...] = ()
            if self.budget_spent and not self.failures:
                reason, detail = (
                    int(pb.REJECT_TIME_BUDGET),
                    f"work budget of {cfg.max_refinements} refinements spent",
                )
            elif self.failures:
                # the candidate most likely to be the ball explains the frame, not the last
                reason, detail, others = _explain(self.failures)
            else:
                reason, detail = int(pb.REJECT_NOT_FOUND), "no circle found"
            ctx.emit("frame", "rejected", rejection=Rejection(reason, detail))
            return Observation(
                name,
                False,
                reason,
                f"sensor {name}: {detail}",
                elapsed_s=time.perf_counter() - t0,
                refinements=ctx.refinements,
                budget_spent=self.budget_spent,
                other_reasons=others,
            )
        if state is not None:
            state.update(best.circle, self.best_det)
        best = centre.refine_centre(ctx, best)
        ctx.emit("frame", "detected", best.circle, centre_m=best.centre_m)
        return Observation(
            sensor=name,
            detected=True,
            reason=pb.REJECT_NONE,
            detail="",
            detector=pb.DETECTOR_DEPTH if best.detector_depth else self.best_det,
            confidence=float(np.clip(best.quality, 0.0, 1.0)),
            circle=best.circle,
            centre_m=best.centre_m,
            covariance_m2=best.cov_m2,
            fit_residual=best.rms,
            edge_px=best.edges,
            elapsed_s=time.perf_counter() - t0,
            refinements=ctx.refinements,
            budget_spent=self.budget_spent,
            rim_clipped=best.rim_clipped,
        )
