"""Verification stage: the named checks a candidate's silhouette must pass.

Two lists, run in order, each check returning a :class:`~detect.context.Rejection` or
None: :data:`DISC_CHECKS` on the second pass's profiles (is there a filled disc?), then
:data:`FIT_CHECKS` on the fitted cone. A check may first try its named repair
(:mod:`detect.repair`: ``rms`` the robust trim, ``arc_gap`` the gap search) and records
what it measured on the :class:`FitState` (``border`` the reported circle). The first
rejection ends the candidate; the trace gets a ``verify`` event named after the check.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt

from ballcal.detect.centre import cone_covariance_m2
from ballcal.detect.coarse import Circle
from ballcal.detect.context import BALL_LIKE_SOURCES, Fit, FrameContext, Profile, Rejection
from ballcal.detect.geometry import ConeFit, cone_angles, median
from ballcal.detect.refine import Edges, fit_circle
from ballcal.detect.repair import close_gap, holder_cone, lts_cone, trim_cone
from ballcal.detect.silhouette import (
    BORDER_MARGIN_PX,
    ConeResult,
    Silhouette,
    Window,
    cut_by_border,
    hint_window,
    inlier_px,
    sample,
)
from ballcal.schemas.gen import ballcal_pb2 as pb

F64 = npt.NDArray[np.float64]
_S = TypeVar("_S")

DEPTH_MIN_INLIER_FRACTION = 0.45
"""Depth: the fraction of all pass-2 rays on the cone (``min_inlier_fraction`` for the
intensity cameras' rim-like edges)."""
DEPTH_MAX_RMS_PX = 1.0
"""Depth: the silhouette RMS bound (px)."""
BORDER_OVAL_PX = 1.0
"""How much closer to the border than the edge points' margin a fitted circle may come
(a distorted large ball near a border is an oval, not a circle)."""


@dataclass(frozen=True)
class VerifyConfig:
    """The verification stage's options (see :class:`detect.config.DetectConfig`)."""

    min_contrast: float
    min_contrasted_rays: float
    min_inlier_fraction: float
    max_rms_px: float
    large_ball_px: float
    large_max_rms_px: float | None
    max_arc_gap_deg: float
    large_max_arc_gap_deg: float
    min_rim_fraction: float
    min_rim_fraction_round: float
    round_gap_deg: float
    shaded_min_rim_fraction: float
    max_tangential_gradient: float | None
    shaded_max_tangential_gradient: float
    min_hint_similarity: float
    trim_sigmas: float
    trim_keep: float
    gap_search_px: float
    two_peak_retry: bool


@dataclass(frozen=True)
class Check(Generic[_S]):
    """A named check: ``test(ctx, state)`` returns a rejection or None."""

    name: str
    test: Callable[[FrameContext, _S], Rejection | None]


def run_checks(
    ctx: FrameContext, checks: tuple[Check[_S], ...], state: _S, guess: Circle
) -> Rejection | None:
    """The first rejection of ``checks`` in order (its ``step`` the check's name,
    reported to the trace), or None when every check passes."""
    for check in checks:
        rej = check.test(ctx, state)
        if rej is not None:
            rej = dataclasses.replace(rej, step=check.name)
            ctx.emit("verify", check.name, guess, rej)
            return rej
    return None


def arc_gap_deg(phi: F64) -> float:
    """Largest angular gap (degrees) between the ray angles ``phi`` (rad), wrapping round."""
    if phi.size == 0:
        return 360.0
    ph = np.sort(phi)
    gaps = np.diff(np.concatenate([ph, ph[:1] + 2.0 * math.pi]))
    return math.degrees(float(np.max(gaps)))


def points_near_border(pts: F64, w: int, h: int, margin: float) -> bool:
    """Whether any of the (N, 2) px points lies within ``margin`` of the image edge."""
    if pts.size == 0:
        return True
    return bool(
        pts[:, 0].min() < margin
        or pts[:, 1].min() < margin
        or pts[:, 0].max() > w - 1 - margin
        or pts[:, 1].max() > h - 1 - margin
    )


# --------------------------------------------------------------------------- disc checks


@dataclass(frozen=True)
class Disc:
    """The second pass's inside/outside comparison: the median per-ray contrast
    (grey levels, depth mm) and the fraction of rays contrasted by over
    ``min_contrast``, over the rays not clipped on both sides."""

    contrast: float
    contrasted: float


def measure_disc(ctx: FrameContext, w: Window, cx: float, cy: float, rr: float, e2: Edges) -> Disc:
    """Each pass-2 ray sampled at 0.55 r and 1.35 r (window px). Per-ray magnitudes: a
    shaded ball can be brighter than the background on its lit side and darker on the
    other, so a signed median can vanish on a perfectly visible disc; rays clipped on
    both sides (an overexposed ball against a wall clipped white) count neither way."""
    phi = e2.phi
    inner = sample(w.win, cx + 0.55 * rr * np.cos(phi), cy + 0.55 * rr * np.sin(phi))
    outer = sample(w.win, cx + 1.35 * rr * np.cos(phi), cy + 1.35 * rr * np.sin(phi))
    per_ray = np.linalg.norm(inner - outer, axis=1)
    blind = (inner.min(axis=1) >= CLIP_LEVEL) & (outer.min(axis=1) >= CLIP_LEVEL)
    seen = ~blind if not ctx.is_depth and blind.any() and not blind.all() else np.ones_like(blind)
    contrast = median(per_ray[seen])
    contrasted = float(np.mean(per_ray[seen] > ctx.verify.min_contrast))
    return Disc(contrast, contrasted)


def _contrast(ctx: FrameContext, d: Disc) -> Rejection | None:
    if d.contrast < ctx.verify.min_contrast:
        return Rejection(pb.REJECT_LOW_CONFIDENCE, f"no filled disc (contrast {d.contrast:.1f})")
    return None


def _contrasted_rays(ctx: FrameContext, d: Disc) -> Rejection | None:
    if d.contrasted < ctx.verify.min_contrasted_rays:  # e.g. a circle on a poster's corner
        return Rejection(
            pb.REJECT_LOW_CONFIDENCE, f"inside differs from outside on {d.contrasted:.0%} of rays"
        )
    return None


DISC_CHECKS: tuple[Check[Disc], ...] = (
    Check("contrast", _contrast),
    Check("contrasted_rays", _contrasted_rays),
)
"""``contrast``: the median inside/outside contrast is at least ``min_contrast`` (a
filled disc, not a ring; ``low_confidence``); ``contrasted_rays``: at least
``min_contrasted_rays`` of the rays differ by more than that (``low_confidence``)."""


# --------------------------------------------------------------------------- fit checks


@dataclass
class FitState:
    """A candidate's silhouette under verification: the window and the first pass's
    circle (window px), the pass-2 edges and the rim-like ones used, the silhouette
    (edge points, rays, cone, inliers), the limits that apply to it, and what the
    checks measured. Repairs replace the silhouette's fields."""

    w: Window
    guess: Circle
    cx: float
    cy: float
    rr: float
    e2: Edges
    use: npt.NDArray[np.bool_]
    contrast: float
    n_use: int
    pts_px: F64
    rays: F64
    cone: ConeFit
    inl: npt.NDArray[np.bool_]
    ray_index: npt.NDArray[np.intp]
    near_px: float
    narrow: bool
    inlier_px: float
    min_frac: float
    max_rms: float
    max_gap: float
    min_rim: float
    frac_all: float
    frac: float
    rms: float
    max_gap_deg: float = 360.0
    gap_closed: bool = False
    circle: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    robust: bool = False
    holder: npt.NDArray[np.bool_] | None = None

    @property
    def n2(self) -> int:
        """Pass-2 ray count."""
        return int(self.e2.phi.size)

    @property
    def may_retry(self) -> bool:
        """Whether a rejection marked ``retry`` queues the two-peak retry."""
        return self.guess.source in BALL_LIKE_SOURCES

    def silhouette(self) -> Silhouette:
        """The current silhouette."""
        return Silhouette(self.pts_px, self.rays, self.cone, self.inl, self.ray_index)


def start_fit(
    ctx: FrameContext,
    w: Window,
    guess: Circle,
    cx: float,
    cy: float,
    rr: float,
    disc: Disc,
    res: ConeResult,
    *,
    near_px: float,
    narrow: bool,
) -> FitState:
    """The state the fit checks start from: the limits for this circle and sensor
    (larger balls show more of the shading and texture near the rim: ×sqrt(r / 30 px)
    on the RMS; circles of at least ``large_ball_px`` a longer gap and, per modality,
    ``large_max_rms_px``; depth silhouettes are pixel-quantised with holes at the rim:
    looser fixed limits) and the cone's inlier fractions and RMS."""
    cfg = ctx.verify
    is_depth = ctx.is_depth
    min_frac = DEPTH_MIN_INLIER_FRACTION if is_depth else cfg.min_inlier_fraction
    large = not is_depth and rr >= cfg.large_ball_px
    max_rms_px = cfg.max_rms_px
    if large and cfg.large_max_rms_px is not None:
        max_rms_px = cfg.large_max_rms_px
    max_rms = DEPTH_MAX_RMS_PX if is_depth else max_rms_px * max(1.0, math.sqrt(rr / 30.0))
    max_gap = cfg.large_max_arc_gap_deg if large else cfg.max_arc_gap_deg
    sil, e2, n2 = res.sil, res.edges, int(res.edges.phi.size)
    inl = sil.inliers
    frac_all = float(inl.sum()) / float(n2)
    frac = frac_all if is_depth else float(inl.sum()) / float(max(res.n_use, 1))
    res_all, _alpha = cone_angles(sil.rays, sil.cone.w)
    res_px = res_all[inl] * ctx.f_px
    rms = float(np.sqrt(np.mean(res_px * res_px))) if res_px.size else math.inf
    # a circle located by the shading: its rim is partly not in the image by definition
    min_rim = cfg.shaded_min_rim_fraction if near_px > 0 else cfg.min_rim_fraction
    # inliers all round the ball (no gap over round_gap_deg): the rest of the rim has the
    # background's grey there (a lit top against a bright wall)
    if (
        not is_depth
        and frac_all < min_rim
        and inl.any()
        and arc_gap_deg(e2.phi[res.use][inl]) <= cfg.round_gap_deg
    ):
        min_rim = min(min_rim, cfg.min_rim_fraction_round)
    return FitState(
        w,
        guess,
        cx,
        cy,
        rr,
        e2,
        res.use,
        disc.contrast,
        res.n_use,
        sil.pts_px,
        sil.rays,
        sil.cone,
        inl,
        sil.ray_index,
        near_px,
        narrow,
        inlier_px(ctx),
        min_frac,
        max_rms,
        max_gap,
        min_rim,
        frac_all,
        frac,
        rms,
    )


def retry_allowed(ctx: FrameContext, st: FitState) -> bool:
    """Whether a fit rejected on its rays on the cone or its RMS is queued for the
    two-peak retry (not a retry itself, depth, a shading-located circle, or off)."""
    return not (st.narrow or ctx.is_depth or st.near_px > 0 or not ctx.verify.two_peak_retry)


def _rim_fraction(ctx: FrameContext, st: FitState) -> Rejection | None:
    if st.frac < st.min_frac or (not ctx.is_depth and st.frac_all < st.min_rim):
        return Rejection(
            pb.REJECT_POOR_FIT,
            f"{st.frac_all:.0%} of silhouette rays on the cone ({st.frac:.0%} of the rim-like "
            "edges)",
            retry=retry_allowed(ctx, st),
        )
    return None


def _rms(ctx: FrameContext, st: FitState) -> Rejection | None:
    cfg = ctx.verify
    ball_like = st.guess.source in BALL_LIKE_SOURCES
    if st.rms > st.max_rms and not ctx.is_depth and ball_like and st.near_px <= 0:
        # a holder's arc (stick, fingers, palm): its rays left out of the cone
        holder_fit(ctx, st, "holder_arc", rms_passes=False)
    if st.rms > st.max_rms and not ctx.is_depth and ball_like and st.near_px <= 0:
        # a holder (stick, fingers) along the rim moves the edges of the rays it touches
        # by up to a pixel, all one way: the least-trimmed-squares cone is the rim's.
        # Tracker and model circles only (on clutter circles and circles located by the
        # shading fit, whose edges are already chosen near it, it let wrong ones through)
        robust_fit(ctx, st, "lts")
    # (tracker and model candidates only: on Hough's clutter circles it let one through
    # in 50 ball-less mono frames)
    if st.rms > st.max_rms and not ctx.is_depth and cfg.trim_sigmas > 0 and ball_like:
        trimmed = trim_cone(st.rays, st.cone, st.inl, ctx)
        if trimmed is not None and _keeps(st, *trimmed, cfg.trim_keep):
            t_cone, t_inl, t_rms = trimmed
            st.cone, st.inl, st.rms = t_cone, t_inl, t_rms
            st.frac = float(t_inl.sum()) / float(max(st.n_use, 1))
            ctx.emit("repair", "trim", st.guess)
    if st.rms > st.max_rms:
        return Rejection(
            pb.REJECT_POOR_FIT,
            f"silhouette residual {st.rms:.2f}px rms",
            retry=retry_allowed(ctx, st),
        )
    return None


def robust_fit(ctx: FrameContext, st: FitState, name: str) -> bool:
    """Replace the silhouette's cone by its least-trimmed-squares refit
    (:func:`detect.repair.lts_cone`) when that passes the RMS and ray fractions, keeps
    ``trim_keep`` of the inliers and opens no arc gap the arc check would search or
    reject; reported to the trace as repair ``name``. Returns whether it did."""
    if st.robust:
        return False
    robust = lts_cone(st.rays, st.cone, st.inl, ctx)
    if (
        robust is None
        or not _keeps(st, *robust, ctx.verify.trim_keep)
        or arc_gap_deg(st.e2.phi[st.use][robust[1]])
        > max(ctx.verify.max_arc_gap_deg, arc_gap_deg(st.e2.phi[st.use][st.inl]))
    ):
        return False
    st.cone, st.inl, st.rms = robust[0], robust[1], robust[2]
    st.frac = float(robust[1].sum()) / float(max(st.n_use, 1))
    st.robust = True
    ctx.emit("repair", name, st.guess)
    return True


def holder_fit(ctx: FrameContext, st: FitState, name: str, *, rms_passes: bool) -> bool:
    """Replace the silhouette's cone by its refit without a holder's arcs
    (:func:`detect.repair.holder_cone`) when that passes the ray fractions (and the RMS
    bound, ``rms_passes``) and opens no arc gap the arc check would search or reject;
    the arcs' points are kept on ``st.holder`` (the centre stage leaves them out too);
    reported to the trace as repair ``name``. Returns whether it did."""
    if ctx.is_depth or st.holder is not None or ctx.repair.holder_arc is None:
        return False
    phi = st.e2.phi[st.ray_index]
    spacing_px = 2.0 * math.pi * st.rr / max(st.n2, 1)
    found = holder_cone(st.rays, phi, st.cone, st.inl, spacing_px, ctx)
    if (
        found is None
        or not _keeps(
            st,
            found[0],
            found[1],
            found[2] if rms_passes else 0.0,
            1.0 - ctx.repair.holder_arc_max_fraction,
        )
        or arc_gap_deg(phi[found[1]]) > max(ctx.verify.max_arc_gap_deg, arc_gap_deg(phi[st.inl]))
    ):
        return False
    st.cone, st.inl, st.rms, st.holder = found[0], found[1], found[2], found[3]
    st.frac = float(found[1].sum()) / float(max(st.n_use, 1))
    ctx.emit("repair", name, st.guess)
    return True


def _keeps(
    st: FitState, cone: ConeFit, inl: npt.NDArray[np.bool_], rms: float, keep: float
) -> bool:
    """Whether a refitted silhouette (``cone``, ``inl``, ``rms`` px) of ``st`` passes its
    RMS and ray fractions and keeps ``keep`` of its inliers."""
    del cone
    return (
        rms <= st.max_rms
        and float(inl.sum()) / float(max(st.n_use, 1)) >= st.min_frac
        and float(inl.sum()) / float(st.n2) >= st.min_rim
        and inl.sum() >= keep * st.inl.sum()
    )


def _arc_gap(ctx: FrameContext, st: FitState) -> Rejection | None:
    cfg = ctx.verify
    st.max_gap_deg = arc_gap_deg(st.e2.phi[st.use][st.inl])
    # a gap over the small-circle limit is searched for a weak rim even where the large
    # limit would pass it: the dark side's edges condition the fit (measured: skipping
    # the search for 150-210 degree gaps moved mono's seed-2 calibration 10 -> 19 mm)
    if st.max_gap_deg > cfg.max_arc_gap_deg and not ctx.is_depth and cfg.gap_search_px > 0:
        closed = close_gap(
            ctx, st.w.win, st.w.offset, st.e2, st.silhouette(), st.inlier_px / ctx.f_px
        )
        if closed is not None:
            c_inl = closed.inliers
            c_use = int(np.unique(closed.ray_index).size)
            c_res = cone_angles(closed.rays, closed.cone.w)[0][c_inl] * ctx.f_px
            c_rms = float(np.sqrt(np.mean(c_res * c_res))) if c_res.size else math.inf
            c_frac = float(c_inl.sum()) / float(max(c_use, 1))
            c_gap = arc_gap_deg(st.e2.phi[closed.ray_index[c_inl]])
            if (
                c_gap <= st.max_gap
                and c_gap < st.max_gap_deg
                and c_rms <= st.max_rms
                and c_frac >= st.min_frac
                and float(c_inl.sum()) / float(st.n2) >= st.min_rim
            ):
                # the edge model (IR) relocates pass-2 gradient peaks: not these
                st.pts_px, st.rays, st.cone, st.inl = (
                    closed.pts_px,
                    closed.rays,
                    closed.cone,
                    c_inl,
                )
                st.ray_index, st.gap_closed = closed.ray_index, True
                st.rms, st.frac, st.n_use, st.max_gap_deg = c_rms, c_frac, c_use, c_gap
                ctx.emit("repair", "close_gap", st.guess)
    if st.max_gap_deg > st.max_gap:
        return Rejection(
            pb.REJECT_POOR_FIT,
            f"silhouette seen over too short an arc (gap {st.max_gap_deg:.0f} deg)",
        )
    return None


def _border(ctx: FrameContext, st: FitState) -> Rejection | None:
    s = ctx.sensor
    w, h = s.width_px, s.height_px
    cxg, cyg = st.cx + st.w.x0, st.cy + st.w.y0
    # the reported circle (overlays, tracking) of an intensity camera: through the
    # silhouette inliers, not the first pass's coarser circle (up to ~5 px off for a 75 px
    # ball found without tracking). Depth keeps the first pass's: its pixel-quantised
    # silhouette edges come out ~0.6 px small, and the depth fit takes its disc from it
    inl_pts = st.pts_px[st.inl]
    ex, ey, er = fit_circle(inl_pts) if not ctx.is_depth else (cxg, cyg, st.rr)
    if not (math.isfinite(er) and abs(er - st.rr) < 0.2 * st.rr):
        ex, ey, er = cxg, cyg, st.rr
    st.circle = (ex, ey, er)
    # a large ball near a border, through the lens distortion, is an oval: its fitted
    # circle can reach past the edge points by a pixel; the edge points must keep the
    # margin, the circle may reach BORDER_OVAL_PX closer
    margin = BORDER_MARGIN_PX
    if cut_by_border(ex, ey, er, w, h, margin) and (
        cut_by_border(ex, ey, er, w, h, margin - BORDER_OVAL_PX)
        or points_near_border(inl_pts, w, h, margin)
    ):
        return Rejection(
            pb.REJECT_BORDER,
            f"ball cut by the image border (circle {ex:.0f},{ey:.0f} r={er:.1f}px in {w}x{h})",
        )
    return None


def _radial_gradient(ctx: FrameContext, st: FitState) -> Rejection | None:
    cfg = ctx.verify
    max_tan = cfg.max_tangential_gradient
    if max_tan is not None and st.near_px > 0:
        max_tan = max(max_tan, cfg.shaded_max_tangential_gradient)
    if max_tan is None:
        return None
    x0, y0 = st.w.x0, st.w.y0
    ex, ey, _er = st.circle
    pts = st.pts_px[st.inl] - st.w.offset
    tan = tangential_gradient(st.w.win, pts, ex - x0, ey - y0)
    if tan > max_tan and st.guess.source in BALL_LIKE_SOURCES:
        # texture edges next to the rim turn its gradients; the colour hint's channel
        # sees the ball's outline alone (a box of the ball's colour stays straight)
        hinted = hint_window(ctx, x0, y0, st.w.x1, st.w.y1)
        if hinted is not None:
            tan = min(tan, tangential_gradient(hinted, pts, ex - x0, ey - y0))
    if tan > max_tan:
        return Rejection(
            pb.REJECT_POOR_FIT,
            f"image gradients along the silhouette are not radial (median sin "
            f"{tan:.2f} > {max_tan:g}: straight edges or a corner, not a ball)",
        )
    return None


def _colour(ctx: FrameContext, st: FitState) -> Rejection | None:
    if ctx.hint_rgb is not None and not colour_matches(
        ctx, st.w.x0 + st.cx, st.w.y0 + st.cy, st.rr
    ):
        return Rejection(pb.REJECT_LOW_CONFIDENCE, "inside of the circle is not the ball's colour")
    return None


HINT_RIM_STEP = 30.0
"""``colour_rim``: a ray's hue similarity to the colour hint (0-255) must drop by more
than this from 0.55 r inside the circle to 1.35 r outside it."""
HINT_RIM_MIN_RAYS = 0.9
"""``colour_rim``: the fraction of rays that must show that drop (balls in front of
textured, plain, overexposed and hand-held scenes: 0.97-1.0; the end of an elongated
blob of the ball's colour, its outline a circle over 230 degrees: 0.77)."""
HINT_RIM_RAYS = 96
"""``colour_rim``: rays sampled round the circle."""


def _colour_rim(ctx: FrameContext, st: FitState) -> Rejection | None:
    # Hough and disc-filter circles only: their outline is all the evidence there is;
    # a tracker or model circle can be the ball in front of a poster of its colour
    if ctx.hint_rgb is None or st.guess.source in BALL_LIKE_SOURCES:
        return None
    from ballcal.detect.coarse import hint_channel

    phi = np.linspace(0.0, 2.0 * math.pi, HINT_RIM_RAYS, endpoint=False)
    cos, sin = np.cos(phi), np.sin(phi)
    ex, ey, er = st.circle
    cx, cy = ex - st.w.x0, ey - st.w.y0
    xs = np.concatenate([cx + 0.55 * er * cos, cx + 1.35 * er * cos])
    ys = np.concatenate([cy + 0.55 * er * sin, cy + 1.35 * er * sin])
    rgb = np.clip(np.round(sample(st.w.win, xs, ys)), 0, 255).astype(np.uint8)
    sim = hint_channel(rgb.reshape(1, -1, 3), ctx.hint_rgb).astype(np.float64).ravel()
    drop = sim[:HINT_RIM_RAYS] - sim[HINT_RIM_RAYS:]
    share = float(np.mean(drop > HINT_RIM_STEP))
    if share < HINT_RIM_MIN_RAYS:
        return Rejection(
            pb.REJECT_LOW_CONFIDENCE,
            f"the ball's colour does not end at the silhouette on {1.0 - share:.0%} of "
            "the rays (an object of its colour continues beyond it)",
        )
    return None


def _working_range(ctx: FrameContext, st: FitState) -> Rejection | None:
    dist = float(np.linalg.norm(st.cone.centre_m(ctx.radius_m)))
    near, far = ctx.sensor.working_range_m
    if not (0.5 * near <= dist <= 1.5 * far):
        return Rejection(
            pb.REJECT_RADIUS_INCONSISTENT,
            f"ball of radius {ctx.radius_m:.3f} m would be at {dist:.2f} m, outside the "
            f"working range {near:g}-{far:g} m",
        )
    return None


FIT_CHECKS: tuple[Check[FitState], ...] = (
    Check("rim_fraction", _rim_fraction),
    Check("rms", _rms),
    Check("arc_gap", _arc_gap),
    Check("border", _border),
    Check("radial_gradient", _radial_gradient),
    Check("colour", _colour),
    Check("colour_rim", _colour_rim),
    Check("working_range", _working_range),
)
"""In order (each ``poor_fit`` unless said otherwise):

* ``rim_fraction``: at least ``min_inlier_fraction`` of the rim-like edges on the cone,
  and ``min_rim_fraction`` of all rays (``min_rim_fraction_round`` when the inliers
  leave no gap over ``round_gap_deg``, ``shaded_min_rim_fraction`` for a circle located
  by the shading fit);
* ``rms``: the RMS residual at most ``max_rms_px`` (``large_max_rms_px`` for large
  circles), ×sqrt(r / 30 px) above 30 px; a tracker or model candidate failing it is
  first refitted by least trimmed squares (repair ``lts``, modalities in
  ``lts_fraction``, not a circle located by the shading fit), then trimmed (repair
  ``trim``);
* ``arc_gap``: the largest gap between inliers at most ``max_arc_gap_deg``
  (``large_max_arc_gap_deg`` for large circles); a gap over ``max_arc_gap_deg`` is first
  searched for weaker rim edges (repair ``close_gap``);
* ``border``: the reported circle (through the inliers) inside the image by 1.5 px
  (``border``);
* ``radial_gradient``: the image gradients at the inliers radial, median |sin| at most
  ``max_tangential_gradient`` (in the colour hint's channel too, for tracker and model
  candidates);
* ``colour``: rgb with a colour hint: the disc has the ball's hue, overexposure-aware
  (``low_confidence``);
* ``colour_rim``: rgb with a colour hint, Hough and disc-filter candidates (a tracker
  or model circle can be the ball in front of a poster of its colour): the hue
  similarity drops from inside the circle (0.55 r) to outside it (1.35 r) on at least
  :data:`HINT_RIM_MIN_RAYS` of the rays: a ball's colour ends at its silhouette all
  round, on its dark side too (hue does not depend on brightness); a circle fitted to
  part of the outline of a larger object of the ball's colour (an ellipse's end) has
  that colour beyond its rim
  (``low_confidence``);
* ``working_range``: the cone's centre within 0.5 × near to 1.5 × far of the sensor's
  working range (``radius_inconsistent``).

``rim_fraction`` and ``rms`` failures of tracker and model candidates are queued for
the two-peak retry (``two_peak_retry``)."""


def accepted_fit(ctx: FrameContext, st: FitState) -> Fit:
    """The fit of a silhouette that passed every check: the cone's centre and
    covariance, the reported circle, and the profile the edge model relocates (none
    when the gap search replaced the pass-2 edges)."""
    radius = ctx.radius_m
    if not ctx.is_depth and not st.gap_closed:
        # the centre from the rim alone (a holder's rays left out), on a copy: the checks
        # and the outer-rim repair judge the whole silhouette
        st = dataclasses.replace(st)
        holder_fit(ctx, st, "holder_centre", rms_passes=True)
        robust_fit(ctx, st, "lts_centre")
    prof = (
        None
        if st.gap_closed
        else Profile(
            st.w.win,
            st.cx,
            st.cy,
            st.rr,
            st.e2,
            st.use,
            st.inl,
            st.w.offset,
            st.inlier_px,
            st.n2,
            st.holder,
        )
    )
    ex, ey, er = st.circle
    return Fit(
        Circle(cx=ex, cy=ey, r=er, score=st.guess.score, source=st.guess.source),
        st.cone.centre_m(radius),
        # neighbouring rays share pixels (smoothing, interpolation, JPEG blocks)
        cone_covariance_m2(st.cone, radius, st.rr, st.n2),
        st.rms,
        st.frac,
        st.contrast,
        st.pts_px[st.inl],
        seen_fraction=st.n_use / st.n2,
        profile=prof,
    )


CLIP_LEVEL = 250
"""A channel at or above this (uint8) is taken as clipped by overexposure."""


@functools.lru_cache(maxsize=16)
def clipped_path_hues(hint_rgb: tuple[int, int, int]) -> npt.NDArray[np.int16]:
    """Hues (OpenCV ``HSV_FULL``, 0-255) of the hint colour overexposed: clip(k · hint)
    for k from 1 to 16 (the red channel of an orange ball clips first, then green: its
    hue walks to yellow)."""
    import cv2

    k = np.geomspace(1.0, 16.0, 48)[:, None]
    path = np.clip(np.round(k * np.asarray(hint_rgb, dtype=np.float64)), 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(path.reshape(1, -1, 3), cv2.COLOR_RGB2HSV_FULL)[0]
    return np.asarray(np.unique(hsv[:, 0]), dtype=np.int16)


def hint_similarity(
    patch: npt.NDArray[np.uint8], hint_rgb: tuple[int, int, int]
) -> npt.NDArray[np.float64]:
    """Per-pixel similarity (0-255) of ``patch`` (h, w, 3) to the ball's colour, aware of
    overexposure: a pixel with a clipped channel (>= :data:`CLIP_LEVEL`) is compared
    with the hint's overexposed hues (:func:`clipped_path_hues`) and keeps the better
    of the two; a pixel with all three channels clipped carries no colour and is NaN."""
    return _hint_similarity(patch, hint_rgb, _channel_max(patch))


def _channel_max(patch: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """(h, w) the largest of the 3 channels of ``patch`` (``patch.max(axis=2)``, without
    numpy's slow reduction over a short last axis)."""
    out: npt.NDArray[np.uint8] = np.maximum(np.maximum(patch[..., 0], patch[..., 1]), patch[..., 2])
    return out


def _hint_similarity(
    patch: npt.NDArray[np.uint8], hint_rgb: tuple[int, int, int], top: npt.NDArray[np.uint8]
) -> npt.NDArray[np.float64]:
    """:func:`hint_similarity` given ``top``, the patch's :func:`_channel_max`."""
    import cv2

    from ballcal.detect.coarse import hint_channel

    sim = hint_channel(patch, hint_rgb).astype(np.float64)
    clipped = top >= CLIP_LEVEL
    if not clipped.any():
        return sim
    hsv = cv2.cvtColor(patch, cv2.COLOR_RGB2HSV_FULL)
    hues = clipped_path_hues(hint_rgb)
    h = hsv[..., 0][clipped].astype(np.int16)
    dh = np.abs(h[:, None] - hues[None, :])
    dh = np.minimum(dh, 256 - dh).min(axis=1).astype(np.float64)
    sat = hsv[..., 1][clipped].astype(np.float64) / 255.0
    sim[clipped] = np.maximum(sim[clipped], np.clip(255.0 - 4.0 * dh, 0, 255) * sat)
    low = np.minimum(np.minimum(patch[..., 0], patch[..., 1]), patch[..., 2])
    sim[low >= CLIP_LEVEL] = np.nan
    return sim


def colour_matches(ctx: FrameContext, cx: float, cy: float, r: float) -> bool:
    """True when most of the disc's inside has the hue of the ball's colour hint.

    Overexposure: pixels with a clipped channel are compared with the hint's
    overexposed hues, white (all channels clipped) pixels are left out; when over
    three quarters of the disc is white there is no colour left to check and the disc
    is not the ball's colour. Where at least :data:`UNCLIPPED_MIN` of the disc is
    unclipped, those pixels alone must have the hint's hue (the dim side of an
    overexposed ball keeps its true colour; a yellow object's does not)."""
    if ctx.hint_rgb is None:
        return True
    a = max(int(0.6 * r), 1)
    x0, y0 = max(int(cx) - a, 0), max(int(cy) - a, 0)
    patch = ctx.image[y0 : int(cy) + a + 1, x0 : int(cx) + a + 1]
    if patch.size == 0:
        return False
    patch = np.ascontiguousarray(patch)
    top = _channel_max(patch)
    sim = _hint_similarity(patch, ctx.hint_rgb, top)
    informative = np.isfinite(sim)
    if informative.mean() < 0.25:
        return False
    unclipped = top < CLIP_LEVEL
    if unclipped.mean() >= UNCLIPPED_MIN:
        return median(sim[unclipped]) >= ctx.verify.min_hint_similarity
    return median(sim[informative]) >= ctx.verify.min_hint_similarity


UNCLIPPED_MIN = 0.2
"""Fraction of unclipped disc pixels above which :func:`colour_matches` checks those
alone."""


def tangential_gradient(win: npt.NDArray[np.float32], pts: F64, cx: float, cy: float) -> float:
    """Median over the silhouette points ``pts`` ((N, 2), px in the smoothed window
    ``win``) of |sin| of the angle between the image gradient and the radial direction
    from (cx, cy): the tangential share √(Eₜ / (Eᵣ + Eₜ)) of the gradient energy, summed
    over the colour channels. ~0.02-0.15 on a ball's rim (0 on an exact disc; shading
    rotates the gradient near a weak rim), 0.13-0.4 on a circle fitted to straight edges
    or a box's corner, whose gradients keep the edges' directions."""
    d = pts - np.array([cx, cy])
    u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    x, y = pts[:, 0], pts[:, 1]
    gx = sample(win, x + 0.5, y) - sample(win, x - 0.5, y)  # (N, C)
    gy = sample(win, x, y + 0.5) - sample(win, x, y - 0.5)
    ux, uy = u[:, :1], u[:, 1:]
    e_rad = np.sum((gx * ux + gy * uy) ** 2, axis=1)
    e_tan = np.sum((gy * ux - gx * uy) ** 2, axis=1)
    return median(np.sqrt(e_tan / np.maximum(e_rad + e_tan, 1e-12)))


INNER_STEP_FROM_PX = 1.25
""":func:`inner_step_share`: a gradient peak inside an inlier edge counts from this far
inside it (px; nearer, it would be the edge's own blurred flank) ..."""
INNER_STEP_TO_PX = 5.0
"""... up to this far inside it (px): texture right behind the ball reaches 1-8 px
beyond its rim."""
INNER_STEP_SHARE = 0.5
""":func:`inner_step_share`: a peak of at least this share of the edge's own gradient is
an edge inside the silhouette."""


def inner_step_share(st: FitState) -> float:
    """The fraction of the silhouette's inliers with a separate gradient peak (a local
    maximum of the gradient magnitude along the ray, summed over channels) of at least
    :data:`INNER_STEP_SHARE` of the edge's own, :data:`INNER_STEP_FROM_PX` to
    :data:`INNER_STEP_TO_PX` inside it. A ball's inside is smooth, so on its rim there
    is rarely one (0-0.19 of the inliers of the correct fits of the plain, stick,
    textured and large-border classes; up to 0.27 where a hand's fingers lie in front of
    the rim); a circle through texture edges just outside the rim has the rim inside it
    (0.25-0.36)."""
    pts = st.pts_px[st.inl] - st.w.offset
    if pts.shape[0] == 0:
        return 0.0
    ex, ey, _er = st.circle
    d = pts - np.array([ex - st.w.x0, ey - st.w.y0])
    u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    step = 0.25
    offs = np.arange(-INNER_STEP_TO_PX - step, 0.5 + step, step)  # along the ray, px
    xs = pts[:, :1] + u[:, :1] * offs[None, :]
    ys = pts[:, 1:] + u[:, 1:] * offs[None, :]
    v = sample(st.w.win, xs.ravel(), ys.ravel()).reshape(xs.shape[0], offs.size, -1)
    g = np.sqrt(np.sum((v[:, 2:] - v[:, :-2]) ** 2, axis=2)) / (2.0 * step)
    o = offs[1:-1]
    own = g[:, int(np.argmin(np.abs(o)))]
    mid = g[:, 1:-1]
    peak = (mid >= g[:, :-2]) & (mid > g[:, 2:])
    band = (o[1:-1] <= -INNER_STEP_FROM_PX) & (o[1:-1] >= -INNER_STEP_TO_PX)
    strong = peak & band[None, :] & (mid >= INNER_STEP_SHARE * own[:, None])
    return float(np.mean(strong.any(axis=1)))
