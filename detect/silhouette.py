"""Silhouette stage: a candidate circle -> the ball's sub-pixel edge points and a cone.

A working window round the guess (smoothed, depth in millimetres), a wide first pass of
48 radial profiles and a RANSAC 2D circle through their edges (when that fails: each
ray's two strongest edges for a large model candidate, then each ray's innermost
significant edge, then the colour hint's channel), a dense second pass of up to 160
profiles round that circle (optionally each ray's better of its two strongest edges,
its innermost significant one, or the best of the three), the rim-like edge points
among them, and a RANSAC +
least-squares cone through their rays. The checks on the result are
:mod:`detect.verify`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle, depth_to_m
from ballcal.detect.context import BALL_LIKE_SOURCES, FrameContext, Rejection
from ballcal.detect.errors import DetectError
from ballcal.detect.geometry import ConeFit, cone_angles, fit_cone, pixels_to_rays, ransac_cone
from ballcal.detect.refine import Edges, radial_edges, ransac_circle, smooth
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, SensorSpec

F64 = npt.NDArray[np.float64]

COARSE_BORDER_SLACK = 0.15
"""A coarse circle (a guess, the first pass's) may reach this many radii beyond the image
border before it is rejected as cut by it; the silhouette's circle may not reach it."""

BORDER_MARGIN_PX = 1.5
"""How close (px) to the image edge a silhouette may come."""

DEPTH_INLIER_PX = 1.2
"""Depth: the cone's inlier distance (px): pixel-quantised silhouettes with holes at the
rim (the sphere fit on the depth pixels dominates the depth estimate anyway)."""


@dataclass(frozen=True)
class SilhouetteConfig:
    """The silhouette stage's options (see :class:`detect.config.DetectConfig`)."""

    min_circle_rays: float
    second_edge_min_radius_px: float
    min_edge_strength: float
    max_inner_ramp: float
    inlier_px: float
    sigma_floor_px: float


@dataclass(frozen=True)
class Window:
    """The smoothed working window round a guess and its bounds in the image (px)."""

    win: npt.NDArray[np.float32]
    x0: int
    y0: int
    x1: int
    y1: int
    pad: float

    @property
    def offset(self) -> F64:
        """(2,) the window's top-left corner in the image (px)."""
        return np.array([self.x0, self.y0], dtype=np.float64)


@dataclass(frozen=True)
class Silhouette:
    """A cone fit on one pass-2 edge set: the edge points (image px), their rays, the
    cone, its inliers, and which of the pass-2 rays contributed each edge point."""

    pts_px: F64
    rays: F64
    cone: ConeFit
    inliers: npt.NDArray[np.bool_]
    ray_index: npt.NDArray[np.intp]


@dataclass(frozen=True)
class ConeResult:
    """The stage's result: the pass-2 edges, the rim-like ones used (mask over the
    rays), their count, and the silhouette."""

    edges: Edges
    use: npt.NDArray[np.bool_]
    n_use: int
    sil: Silhouette


def profile_source(sensor: SensorSpec, image: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """float32 copy (a new C-contiguous array) of (a window of) the image the radial
    profiles are read from; depth in millimetres with invalid pixels set to the far end of
    the range."""
    if sensor.modality is Modality.DEPTH:
        z = depth_to_m(image)
        far = np.float32(sensor.working_range_m[1] * 1.25)
        z = np.where(np.isfinite(z), np.minimum(z, far), far)
        return np.ascontiguousarray(z * np.float32(1000.0), dtype=np.float32)  # millimetres
    return image.astype(np.float32, order="C")  # always a copy


def sample(img: npt.NDArray[np.float32], xs: F64, ys: F64) -> npt.NDArray[np.float32]:
    """Bilinear samples (N, C) of ``img`` at the points (``xs``, ``ys``), px; the border
    replicated."""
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


def cut_by_border(cx: float, cy: float, r: float, w: int, h: int, margin: float) -> bool:
    """Whether the circle (px) comes closer than ``margin`` px to the edge of a w × h
    image (a negative margin lets it reach that far beyond)."""
    return cx - r < margin or cy - r < margin or cx + r > w - 1 - margin or cy + r > h - 1 - margin


def edge_samples(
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
        return sample(win, p[:, 0], p[:, 1])

    return at(-2.0), at(2.0), at(-4.0), u


def rim_edges(
    ctx: FrameContext,
    e: Edges,
    win: npt.NDArray[np.float32],
    cx: float,
    cy: float,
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
    cfg = ctx.silhouette
    ok = e.valid.copy()
    if np.count_nonzero(ok) < 12:
        return ok
    ref = float(np.percentile(e.strength[ok], 90.0))
    strong = e.strength >= cfg.min_edge_strength * ref
    i2, o2, i4, _u = edge_samples(e, win, cx, cy)
    step = np.linalg.norm(i2 - o2, axis=1)
    ramp = np.linalg.norm(i4 - i2, axis=1)
    plateau = ramp <= cfg.max_inner_ramp * step
    out: npt.NDArray[np.bool_] = ok & (strong | plateau) & (step >= min_step)
    return out


def hint_window(
    ctx: FrameContext, x0: int, y0: int, x1: int, y1: int
) -> npt.NDArray[np.float32] | None:
    """rgb with a colour hint: the window's hue similarity to the hint
    (:func:`detect.coarse.hint_channel`, 0-255), smoothed like the profiles' window;
    ``None`` without a hint."""
    if ctx.hint_rgb is None:
        return None
    from ballcal.detect.coarse import hint_channel

    patch = np.ascontiguousarray(ctx.image[y0:y1, x0:x1])
    return smooth(hint_channel(patch, ctx.hint_rgb).astype(np.float32))


def refit(
    ctx: FrameContext, rays: F64, inl: npt.NDArray[np.bool_], threshold: float
) -> tuple[ConeFit, npt.NDArray[np.bool_]]:
    """Least-squares cone from the inliers ``inl``, re-thresholded twice (rad)."""
    floor = ctx.silhouette.sigma_floor_px / ctx.f_px
    cone = fit_cone(rays[inl], sigma_floor_rad=floor)
    for _ in range(2):
        new = np.abs(cone_angles(rays, cone.w)[0]) < threshold
        if new.sum() < 12:
            break
        inl = new
        cone = fit_cone(rays[inl], sigma_floor_rad=floor)
    return cone, inl


def window(ctx: FrameContext, guess: Circle) -> Window | Rejection:
    """The smoothed working window (2.2 r + 8 px round the guess), or the rejection of
    a degenerate guess, one cut by the border (it may reach ``COARSE_BORDER_SLACK``
    radii past it) or one outside the image."""
    s = ctx.sensor
    h, w = s.height_px, s.width_px
    r = guess.r
    if not (r > 1.5 and math.isfinite(guess.cx) and math.isfinite(guess.cy)):
        return Rejection(pb.REJECT_NOT_FOUND, f"degenerate circle guess r={r:.2f}px", "guess")
    # a coarse guess may be ~15 % large (the model's radii, a Hough circle round the rim):
    # the silhouette's own circle is checked later
    if cut_by_border(guess.cx, guess.cy, r, w, h, -COARSE_BORDER_SLACK * r):
        return Rejection(
            pb.REJECT_BORDER,
            f"ball cut by the image border (circle {guess.cx:.0f},{guess.cy:.0f} "
            f"r={r:.1f}px in {w}x{h})",
            "guess_border",
        )
    pad = 2.2 * r + 8
    x0, y0 = max(int(guess.cx - pad), 0), max(int(guess.cy - pad), 0)
    x1, y1 = min(int(guess.cx + pad) + 1, w), min(int(guess.cy + pad) + 1, h)
    if x1 - x0 < 6 or y1 - y0 < 6:
        return Rejection(pb.REJECT_NOT_FOUND, "circle guess outside the image", "window")
    # profile_source makes a new array (uint8 or depth converted): smoothed in place
    win = smooth(profile_source(s, ctx.image[y0:y1, x0:x1]), in_place=True)
    return Window(win, x0, y0, x1, y1, pad)


def _second_edge_circle(
    ctx: FrameContext, w: Window, guess: Circle, e1: Edges
) -> tuple[tuple[float, float, float], int]:
    """The first pass's circle of a model candidate on each ray's strongest and
    second-strongest edges (:func:`detect.refine.radial_edges` ``second_px``), RANSAC
    with 400 samples: ((cx, cy, r) in window px, rays on it, each counted once).
    ((nan, nan, nan), 0) for guesses under ``second_edge_min_radius_px`` (a small ball's
    profiles are short, and their second edges are mostly the ball's own shading) and
    for Hough's and the tracker's guesses (with Hough alone it let a wrong circle
    through at 2 m)."""
    r = guess.r
    none = ((math.nan, math.nan, math.nan), 0)
    if r < ctx.silhouette.second_edge_min_radius_px or guess.source != "onnx":
        return none
    e2 = radial_edges(
        w.win, guess.cx - w.x0, guess.cy - w.y0, r, n_rays=48, r_lo=0.45, r_hi=1.6, second_px=2.0
    )
    ok1, ok2 = e1.valid, e2.valid
    pts = np.concatenate([e1.pts_px[ok1], e2.pts_px[ok2]])
    ray = np.concatenate([np.flatnonzero(ok1), np.flatnonzero(ok2)])
    if pts.shape[0] < 12:
        return none
    circle, m = ransac_circle(pts, threshold_px=max(1.0, 0.06 * r), rng=ctx.rng, iterations=400)
    return circle, int(np.unique(ray[m]).size)


def _inner_edge_circle(
    ctx: FrameContext, w: Window, guess: Circle
) -> tuple[tuple[float, float, float], int]:
    """The first pass's circle on each ray's innermost significant edge
    (:func:`detect.refine.radial_edges` ``inner_share`` :data:`INNER_EDGE_SHARE`), RANSAC
    on its own generator: ((cx, cy, r) in window px, rays on it)."""
    r = guess.r
    e = radial_edges(
        w.win,
        guess.cx - w.x0,
        guess.cy - w.y0,
        r,
        n_rays=48,
        r_lo=0.45,
        r_hi=1.6,
        inner_share=INNER_EDGE_SHARE,
    )
    pts = e.pts_px[e.valid]
    if pts.shape[0] < 12:
        return (math.nan, math.nan, math.nan), 0
    circle, m = ransac_circle(
        pts, threshold_px=max(1.0, 0.06 * r), rng=np.random.default_rng([ctx.refinements, 3])
    )
    return circle, int(m.sum())


def _hint_circle(
    ctx: FrameContext, w: Window, guess: Circle
) -> tuple[tuple[float, float, float], int] | None:
    """The first pass on the colour hint's channel (texture right behind the ball: its
    edges are stronger than the rim on most rays; in the hint's channel only the ball
    stands out), or None without a hint or enough edges."""
    hinted = hint_window(ctx, w.x0, w.y0, w.x1, w.y1)
    if hinted is None:
        return None
    r = guess.r
    eh = radial_edges(hinted, guess.cx - w.x0, guess.cy - w.y0, r, n_rays=48, r_lo=0.45, r_hi=1.6)
    ph = eh.pts_px[eh.valid]
    if ph.shape[0] < 12:
        return None
    # its own generator: the frame's stream (the later candidates' RANSAC) stays as it was
    (hx, hy, hr), mh = ransac_circle(
        ph, threshold_px=max(1.0, 0.06 * r), rng=np.random.default_rng([ctx.refinements, 1])
    )
    if math.isfinite(hr) and int(mh.sum()) >= ctx.silhouette.min_circle_rays * 48:
        return (hx, hy, hr), int(mh.sum())
    return None


@dataclass(frozen=True)
class FirstPass:
    """The first pass's circle (window px) and whether it is the circle through each
    ray's innermost significant edge (repair ``inner_edge``: texture right behind the
    ball; the dense pass then picks its edges the same way, ``narrow``)."""

    cx: float
    cy: float
    r: float
    inner: bool = False


def first_pass(ctx: FrameContext, w: Window, guess: Circle) -> FirstPass | Rejection:
    """The wide first pass: 48 rays over 0.45-1.6 r, a RANSAC circle (window px) with at
    least ``min_circle_rays`` of them on it; when none has, the second-edge circle, then
    the circle through each ray's innermost significant edge, then (tracker and model
    candidates) the colour hint's channel."""
    cfg = ctx.silhouette
    r = guess.r
    e1 = radial_edges(w.win, guess.cx - w.x0, guess.cy - w.y0, r, n_rays=48, r_lo=0.45, r_hi=1.6)
    pts1 = e1.pts_px[e1.valid]
    if pts1.shape[0] < 12:
        return Rejection(pb.REJECT_NOT_FOUND, "no silhouette edges around the guess", "first_pass")
    (cx, cy, rr), m1 = ransac_circle(pts1, threshold_px=max(1.0, 0.06 * r), rng=ctx.rng)
    on_circle = int(m1.sum())

    def failed() -> bool:
        return not math.isfinite(rr) or on_circle < cfg.min_circle_rays * 48 or rr < 2.0

    if failed():
        # clutter edges stronger than the rim on many rays (a large ball against a wall
        # of its brightness): each ray's second edge joins, a ray counts once
        (cx, cy, rr), on_circle = _second_edge_circle(ctx, w, guess, e1)
        if not failed():
            ctx.emit("repair", "second_edge", Circle(cx + w.x0, cy + w.y0, rr, guess.score))
    inner = False
    if failed():
        # texture right behind the ball: its edges are stronger than the rim on most
        # rays, but lie outside it; the rim is the first edge outwards from the smooth
        # inside of the disc
        (cx, cy, rr), on_circle = _inner_edge_circle(ctx, w, guess)
        if not failed():
            inner = True
            ctx.emit("repair", "inner_edge", Circle(cx + w.x0, cy + w.y0, rr, guess.score))
    if failed() and guess.source in BALL_LIKE_SOURCES:
        hinted = _hint_circle(ctx, w, guess)
        if hinted is not None:
            (cx, cy, rr), on_circle = hinted
            ctx.emit("repair", "hint_channel", Circle(cx + w.x0, cy + w.y0, rr, guess.score))
    if failed():
        return Rejection(
            pb.REJECT_NOT_FOUND, f"no circle on the profiles ({on_circle}/48)", "first_pass"
        )
    return FirstPass(cx, cy, rr, inner)


def place(
    ctx: FrameContext, w: Window, cx: float, cy: float, rr: float, exact_guess: bool
) -> Rejection | None:
    """The first pass's circle (window px) must lie inside the image (it is coarse, up to
    ~10 % off on a large ball: it may reach ``COARSE_BORDER_SLACK`` radii closer, unless
    the guess was a silhouette circle) and inside the search window."""
    s = ctx.sensor
    cxg, cyg = cx + w.x0, cy + w.y0
    coarse = 0.0 if exact_guess else COARSE_BORDER_SLACK * rr
    if cut_by_border(cxg, cyg, rr, s.width_px, s.height_px, BORDER_MARGIN_PX - coarse):
        return Rejection(
            pb.REJECT_BORDER,
            f"ball cut by the image border (circle {cxg:.0f},{cyg:.0f} r={rr:.1f}px in "
            f"{s.width_px}x{s.height_px})",
            "first_pass_border",
        )
    if rr > w.pad - 3:
        return Rejection(pb.REJECT_POOR_FIT, "circle grew beyond the search window", "window")
    return None


def two_peak_edges(
    ctx: FrameContext, win: npt.NDArray[np.float32], cx: float, cy: float, r: float, e2: Edges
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
        rng=np.random.default_rng([ctx.refinements, 2]),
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


INNER_EDGE_SHARE = 0.25
"""Each ray's innermost significant edge (the first pass's ``inner_edge``, the retries'
``inner_peak`` and ``inner_rim``): its innermost gradient peak of at least this share of
the median of the rays' strongest peaks (``detect.refine.radial_edges``
``inner_share``): a ball's inside is smooth (its shading's gradients are a few grey
levels per px, the rim's tens), and texture behind it lies outside its rim."""


def inner_peak_edges(
    ctx: FrameContext, win: npt.NDArray[np.float32], cx: float, cy: float, r: float, e2: Edges
) -> Edges:
    """Each ray's strongest gradient peak, its second-strongest (more than 2 px away) or
    its innermost significant one (:data:`INNER_EDGE_SHARE`), whichever is nearest the
    circle that RANSAC fits through all of them (400 samples; the rim is a circle through
    most rays, a texture's edges are lines; behind the ball's smooth inside, the rim is
    the first edge outwards, and both strongest peaks can be the texture's)."""
    kw: dict[str, Any] = dict(
        n_rays=e2.phi.size, r_lo=0.8, r_hi=1.2, step_px=0.25, measure_blur=True
    )
    sets = [
        e2,
        radial_edges(win, cx, cy, r, second_px=2.0, **kw),
        radial_edges(win, cx, cy, r, inner_share=INNER_EDGE_SHARE, **kw),
    ]
    pts = np.concatenate([e.pts_px[e.valid] for e in sets])
    if pts.shape[0] < 12:
        return e2
    (gx, gy, gr), _m = ransac_circle(
        pts,
        threshold_px=max(0.8, 0.03 * r),
        rng=np.random.default_rng([ctx.refinements, 2]),
        iterations=400,
    )
    if not math.isfinite(gr):
        return e2
    dist = np.stack(
        [
            np.where(
                e.valid, np.abs(np.hypot(e.pts_px[:, 0] - gx, e.pts_px[:, 1] - gy) - gr), np.inf
            )
            for e in sets
        ]
    )
    pick = np.argmin(dist, axis=0)  # ties: the strongest, then the second
    rows = np.arange(e2.phi.size)
    width = None
    widths = [e.width_px for e in sets]
    if all(wd is not None for wd in widths):
        width = np.stack(widths)[pick, rows]  # type: ignore[arg-type]
    return Edges(
        pts_px=np.stack([e.pts_px for e in sets])[pick, rows],
        strength=np.stack([e.strength for e in sets])[pick, rows],
        valid=np.any(np.stack([e.valid for e in sets]), axis=0),
        phi=e2.phi,
        width_px=width,
        blur_px=e2.blur_px,
    )


def profiles(
    ctx: FrameContext,
    w: Window,
    cx: float,
    cy: float,
    rr: float,
    *,
    narrow: bool,
    inner: bool = False,
) -> Edges:
    """The dense second pass round the first pass's circle (window px): 2πr / 1.2 rays
    (48-160) over 0.8-1.2 r at ¼ px steps; ``narrow``: each ray's better of its two
    strongest edges (:func:`two_peak_edges`; repair ``two_peak``); ``inner``: each
    ray's innermost significant edge instead (:data:`INNER_EDGE_SHARE`; repair
    ``inner_rim``); both: the best of its strongest, second and innermost edges
    (:func:`inner_peak_edges`; repairs ``inner_peak``, ``inner_edge``)."""
    n2 = int(np.clip(2.0 * math.pi * rr / 1.2, 48, 160))
    e2 = radial_edges(
        w.win,
        cx,
        cy,
        rr,
        n_rays=n2,
        r_lo=0.8,
        r_hi=1.2,
        step_px=0.25,
        measure_blur=not ctx.is_depth,
        inner_share=INNER_EDGE_SHARE if inner and not narrow else 0.0,
    )
    if narrow and inner:
        e2 = inner_peak_edges(ctx, w.win, cx, cy, rr, e2)
    elif narrow:
        e2 = two_peak_edges(ctx, w.win, cx, cy, rr, e2)
    return e2


def inlier_px(ctx: FrameContext) -> float:
    """The cone's inlier distance (px) for this sensor."""
    return DEPTH_INLIER_PX if ctx.is_depth else ctx.silhouette.inlier_px


def cone(
    ctx: FrameContext,
    w: Window,
    cx: float,
    cy: float,
    rr: float,
    e2: Edges,
    near_px: float,
) -> ConeResult | Rejection:
    """The rim-like pass-2 edge points (intensity cameras: :func:`rim_edges`; where the
    rim has the background's brightness the strongest gradient on a profile is the
    shading inside the ball, 1-4 px inwards), only those within ``near_px`` of the circle
    when it is > 0 (a circle located by the shading fit), and the RANSAC cone through
    their rays (inlier distance :func:`inlier_px`)."""
    cfg = ctx.silhouette
    use = e2.valid & rim_edges(ctx, e2, w.win, cx, cy) if not ctx.is_depth else e2.valid
    if near_px > 0:
        off = np.hypot(e2.pts_px[:, 0] - cx, e2.pts_px[:, 1] - cy) - rr
        use &= np.abs(off) < near_px
    n_use = int(np.count_nonzero(use))
    pts2 = e2.pts_px[use] + w.offset
    if pts2.shape[0] < 12:
        return Rejection(pb.REJECT_POOR_FIT, f"only {pts2.shape[0]} silhouette edges", "edges")
    rays = pixels_to_rays(ctx.sensor, pts2)
    try:
        fit, inl = ransac_cone(
            rays,
            threshold_rad=inlier_px(ctx) / ctx.f_px,
            rng=ctx.rng,
            sigma_floor_rad=cfg.sigma_floor_px / ctx.f_px,
        )
    except DetectError as exc:
        return Rejection(pb.REJECT_POOR_FIT, f"cone fit failed: {exc}", "cone_fit")
    return ConeResult(e2, use, n_use, Silhouette(pts2, rays, fit, inl, np.flatnonzero(use)))
