"""Repair stage: what is tried when a candidate's fit fails, or may be an inner contour.

Each repair is named (the trace's ``repair`` events): ``lts`` and ``lts_centre`` (a
holder along the rim: the cone refitted by least trimmed squares, :func:`lts_cone`),
``trim`` (the silhouette refitted without the robust outliers, :func:`trim_cone`),
``close_gap`` (a shaded ball's dark side: weaker rim edges searched where the inliers
leave a gap, :func:`close_gap`), ``outer_circle`` and ``outer_rim`` (the fit found an
inner shading contour: a circle outside it to refine instead, :func:`outer_circle`,
:func:`outer_rim`), ``shaded`` (a ball whose dark side has the background's grey: its
circle located by the shading of a matte sphere, :func:`shaded_circle`), ``two_peak``
(texture right behind the ball: the candidate refined again on each ray's better of its
two strongest edges, :func:`two_peak_circles`). The silhouette stage's own fallbacks
(``second_edge``, ``inner_edge``, ``hint_channel``) are in :mod:`detect.silhouette`,
``inner_rim`` (a fit through texture just outside the rim: refined on each ray's
innermost edge) in :func:`detect.frame.refine_candidate`. A repair returns a
changed silhouette or a circle to refine; :func:`detect.frame.detect_frame` refines it
and every check applies again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle
from ballcal.detect.context import FrameContext, Rejection
from ballcal.detect.errors import DetectError
from ballcal.detect.geometry import (
    ConeFit,
    cone_angles,
    det3,
    fit_cone,
    pixels_to_rays,
    three_smallest,
)
from ballcal.detect.refine import Edges, fit_circle, radial_edges, ransac_circle
from ballcal.detect.silhouette import Silhouette, profile_source, refit, rim_edges
from ballcal.schemas.gen import ballcal_pb2 as pb

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RepairConfig:
    """The repair stage's options (see :class:`detect.config.DetectConfig`)."""

    trim_sigmas: float
    trim_floor_px: float
    lts_fraction: float | None
    sigma_floor_px: float
    gap_search_px: float
    min_contrast: float
    outer_rim_px: float
    inlier_px: float
    shaded_fit: float | None
    shaded_blur_px: float
    shaded_max_residual: float
    shaded_min_shading: float
    shaded_max_per_frame: int
    two_peak_retry: bool
    holder_arc: float | None
    holder_arc_max_fraction: float


def two_peak_circles(cx: float, cy: float, r: float, guess: Circle) -> list[Circle]:
    """The circles a failed tracker or model candidate is refined again round on each
    ray's strongest, second-strongest or innermost significant edge, whichever is
    nearest a circle through them all (:func:`detect.silhouette.two_peak_edges`):
    the coarse guess and, if it differs by over 10 % of the radius, the first pass's
    circle (cx, cy, r; image px). Texture right behind the ball (a checkerboard, a
    striped shirt) has edges stronger than the rim just outside it: each ray's strongest
    gradient is then often the texture's, and the first pass may fit a circle of the
    texture's edges. Tried once every other stage has failed, so frames those explain
    are unchanged; every check applies to the retried fit."""
    circles = [Circle(cx=guess.cx, cy=guess.cy, r=guess.r, score=guess.score, source=guess.source)]
    if math.hypot(cx - guess.cx, cy - guess.cy) + abs(r - guess.r) > 0.1 * guess.r:
        circles.append(Circle(cx=cx, cy=cy, r=r, score=guess.score, source=guess.source))
    return circles


def outer_circle(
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
    if not math.isfinite(orr) or m.sum() < GROW_MIN_RAYS:
        return None
    if not (1.08 * rr < orr < 1.8 * rr) or math.hypot(ox - cx, oy - cy) > 0.5 * rr:
        return None
    return ox, oy, orr


GROW_MIN_RAYS = 20
"""Rays (of 48) that must lie on an outer concentric circle for the silhouette to grow."""


GAP_INWARD = 0.4
"""The gap search reaches this fraction of ``gap_search_px`` inside the fitted circle (the
shading that hides a weak rim lies inside it; the rim may lie outside a fit that is
slightly small)."""


def close_gap(
    ctx: FrameContext,
    win: npt.NDArray[np.float32],
    offset: F64,
    e2: Edges,
    sil: Silhouette,
    threshold: float,
) -> Silhouette | None:
    """The silhouette with weaker rim edges added where the inliers leave a gap, or None.

    A shaded ball's dark side against a background of nearly its grey has a rim step of
    ~10-20 grey levels, while the terminator's shading gradient just inside it is
    stronger: each profile's strongest peak is then the shading (not rim-like, dropped),
    and the inliers cover the lit side only. Those rays are profiled again within
    ± ``gap_search_px`` of the fitted circle; a gradient peak there that is rim-like
    (:func:`detect.silhouette.rim_edges`, with a step of at least ``min_contrast`` across
    it) and on the cone (within the inlier threshold) joins the fit, which is then
    refitted. A fit to the lit cap's contour instead of the rim (a smaller circle)
    finds no rim within the search window on its dark side and keeps its gap.
    """
    cfg = ctx.repair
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
    take = ~on & g.valid & rim_edges(ctx, g, win, gx, gy, min_step=cfg.min_contrast)
    if not take.any():
        return None
    g_pts = g.pts_px[take] + offset
    g_rays = pixels_to_rays(ctx.sensor, g_pts)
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
        cone, inl = refit(ctx, rays, inl0, threshold)
    except DetectError:
        return None
    return Silhouette(pts, rays, cone, inl, idx)


OUTER_RIM_MIN_STEP = 4.0
"""Grey levels across a rim edge searched outside a fit (:func:`outer_rim`)."""
OUTER_RIM_SAME = 0.0025
"""A refinement from the outer circle whose ball centre is within this fraction of the
range of the fit's found the same silhouette: the fit is kept."""
OUTER_RIM_MIN_UNCOVERED = 0.15
"""Fraction of the rays without an inlier below which :func:`outer_rim` is skipped."""
OUTER_RIM_MIN_RAYS = 6
"""Outer rim edges that must lie on the larger circle (:func:`outer_rim`)."""


def outer_rim(
    ctx: FrameContext,
    win: npt.NDArray[np.float32],
    offset: F64,
    e2: Edges,
    sil: Silhouette,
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
    beyond it; rim-like steps there (:func:`detect.silhouette.rim_edges`, at least
    ``OUTER_RIM_MIN_STEP`` grey levels across) and the inliers are tried against 96
    circles, each through two inliers and one outer edge. The circle with the most
    points on it (within ``inlier_px``) among those larger by over 0.5 px with
    ≥ ``OUTER_RIM_MIN_RAYS`` outer edges and ≥ 60 % of the inliers on them is refitted
    on its points and returned (image px) for a refinement from it.
    """
    cfg = ctx.repair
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
    take = ~on & g.valid & rim_edges(ctx, g, win, gx, gy, min_step=OUTER_RIM_MIN_STEP)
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


SHADED_FIT_RADIUS_PX = 16.0
"""Guesses larger than this are fitted by :func:`shaded_circle` on a downscaled copy."""
SHADED_GUESS_SHARE = 0.75
"""A coarse guess of at least this share of ``DetectConfig.shaded_fit``'s radius is tried
(the model's radii are up to ~25 % small); the located circle must reach the radius."""


def shaded_near_px(ctx: FrameContext, located: Circle) -> float:
    """How far from a circle located by the shading fit its edge points may lie: the
    inlier threshold, scaled by the fit's downscaling of a large ball."""
    return ctx.repair.inlier_px * max(1.0, located.r / SHADED_FIT_RADIUS_PX)


def shaded_circle(
    ctx: FrameContext, guess: Circle, failed: Rejection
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
    cfg = ctx.repair
    min_r = cfg.shaded_fit
    if min_r is None or ctx.is_depth or guess.r < SHADED_GUESS_SHARE * min_r:
        return None, False
    if failed.reason not in (pb.REJECT_POOR_FIT, pb.REJECT_NOT_FOUND):
        return None, False
    import cv2

    from ballcal.detect.shading import RING, fit_shaded_disc

    s = ctx.sensor
    pad = 1.5 * RING[1] * guess.r + 4.0
    x0, y0 = max(int(guess.cx - pad), 0), max(int(guess.cy - pad), 0)
    x1, y1 = min(int(guess.cx + pad) + 2, s.width_px), min(int(guess.cy + pad) + 2, s.height_px)
    win = profile_source(s, ctx.image[y0:y1, x0:x1])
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


def trim_cone(
    rays: F64, cone: ConeFit, inl: npt.NDArray[np.bool_], ctx: FrameContext
) -> tuple[ConeFit, npt.NDArray[np.bool_], float] | None:
    """Robust refit of a silhouette cone: inliers further than ``trim_sigmas`` robust σ
    (1.4826 × MAD of the inliers' residuals, at least ``trim_floor_px``) from their
    median residual are dropped and the cone is refitted by least squares, twice.
    Returns (cone, inliers, RMS px) or ``None``."""
    cfg = ctx.repair
    for _ in range(2):
        res_px = cone_angles(rays, cone.w)[0] * ctx.f_px
        r_in = res_px[inl]
        if r_in.size < 12:
            return None
        med = float(np.median(r_in))
        sigma = max(1.4826 * float(np.median(np.abs(r_in - med))), cfg.trim_floor_px)
        keep = inl & (np.abs(res_px - med) <= cfg.trim_sigmas * sigma)
        if keep.sum() < 12:
            return None
        try:
            cone = fit_cone(rays[keep], sigma_floor_rad=cfg.sigma_floor_px / ctx.f_px)
        except DetectError:
            return None
        inl = keep
    res_px = cone_angles(rays, cone.w)[0][inl] * ctx.f_px
    return cone, inl, float(np.sqrt(np.mean(res_px * res_px)))


LTS_SAMPLES = 64
"""Random 3-ray cones :func:`lts_cone` starts its concentration steps from (besides the
least-squares fit of all inliers)."""
LTS_MIN_RAYS = 24
"""Fewest inliers :func:`lts_cone` refits: on fewer, the trimmed subset no longer tells a
holder's arc from the rim's noise (measured: a 6 px clutter circle of 27 inliers passed
in a ball-less mono frame)."""
LTS_MAX_STEPS = 10
"""Concentration steps at most."""
LTS_FIRST_STEPS = 2
"""Concentration steps every start takes; then only the :data:`LTS_KEEP` starts with the
lowest sums go on (FAST-LTS: the best starts after two steps are the ones that end best)."""
LTS_KEEP = 10
"""Starts that go on after :data:`LTS_FIRST_STEPS` steps."""


def _lts_consistency(h_frac: float) -> float:
    """Factor turning the RMS of the ``h_frac`` smallest |residuals| of a normal sample
    into its σ: the variance of a normal truncated to ±q, q = Φ⁻¹((1 + h) / 2), is
    σ²·(1 − 2qφ(q)/h)."""
    from statistics import NormalDist

    nd = NormalDist()
    q = nd.inv_cdf(0.5 + 0.5 * min(max(h_frac, 0.05), 0.999))
    return 1.0 / math.sqrt(max(1.0 - 2.0 * q * nd.pdf(q) / h_frac, 1e-6))


def _cone_residuals(r: F64, ws: F64) -> F64:
    """(K, N) angular residuals (rad) of the (N, 3) rays to K cones ``ws`` (K, 3); +inf
    for a degenerate cone (|w| <= 1)."""
    nw = np.linalg.norm(ws, axis=1)
    good = nw > 1.0 + 1e-12
    safe = np.where(good, nw, 2.0)
    axes = ws / safe[:, None]
    res = np.arccos(np.clip(axes @ r.T, -1.0, 1.0)) - np.arccos(1.0 / safe)[:, None]
    res[~good] = np.inf
    out: F64 = res
    return out


def _smallest(sq: F64, h: int) -> npt.NDArray[np.bool_]:
    """(K, N) mask of the ``h`` smallest values of each row of ``sq`` (K, N): those up to
    the row's h-th smallest (one ``np.partition``); rows with ties there, whose mask would
    hold more than ``h``, by ``np.argpartition``."""
    kth = np.partition(sq, h - 1, axis=1)[:, h - 1 : h]
    sub = sq <= kth
    # every row keeps at least h: exactly h each unless the total says otherwise
    if np.count_nonzero(sub) != h * sq.shape[0]:
        tied = np.flatnonzero(np.count_nonzero(sub, axis=1) != h)
        part = np.argpartition(sq[tied], h - 1, axis=1)[:, :h]
        fix = np.zeros((tied.size, sq.shape[1]), dtype=bool)
        np.put_along_axis(fix, part, True, axis=1)
        sub[tied] = fix
    return sub


def lts_cone(
    rays: F64, cone: ConeFit, inl: npt.NDArray[np.bool_], ctx: FrameContext
) -> tuple[ConeFit, npt.NDArray[np.bool_], float] | None:
    """Least-trimmed-squares refit of a silhouette cone (FAST-LTS, Rousseeuw & Van
    Driessen 2006), for a holder crossing the rim.

    A stick or fingers lying along the silhouette move the edges of the rays they touch
    by a fraction of a pixel to a pixel, all of one sign, on a contiguous arc: up to a
    third of the rays, inside the cone's inlier band. Least squares over all inliers
    then splits the difference (the range comes out up to 3 % short), and a residual
    trim round that fit cannot tell them apart (their residuals are about the rim's
    own). LTS fits the cone that minimises the sum of the h = ``lts_fraction`` × N
    smallest squared residuals, so up to 1 − ``lts_fraction`` of the rays cannot move
    it: from the least-squares fit and :data:`LTS_SAMPLES` 3-ray cones (``ctx.rng``),
    each refitted on its h smallest residuals (the concentration step, all starts at
    once): :data:`LTS_FIRST_STEPS` steps for every start, then up to
    :data:`LTS_MAX_STEPS` in all for the :data:`LTS_KEEP` lowest sums, each until its
    sum stops decreasing; the lowest sum wins; then the reweighting
    step: σ from the winning subset (corrected for the trimming, at least
    ``trim_floor_px``), the cone refitted on the inliers within ``trim_sigmas`` σ.
    A holder adds to the ball's silhouette: the edges it moves lie outside the rim. The
    refit is refused when the inliers it drops lie mostly inside it (their median
    residual ≤ 0): those are an inner contour's (a shaded ball's lit cap or
    terminator), and the trimmed fit would be that contour. ``rays``: (N, 3) unit rays,
    ``inl``: the (N,) current inliers. Returns (cone, inliers, RMS px) or None (too few
    rays, a degenerate fit, inward outliers)."""
    cfg = ctx.repair
    idx = np.flatnonzero(inl)
    n = idx.size
    if cfg.lts_fraction is None or n < LTS_MIN_RAYS or cfg.trim_sigmas <= 0:
        return None
    h = max(math.ceil(min(cfg.lts_fraction, 1.0) * n), 6)
    r = rays[idx]
    pick = three_smallest(ctx.rng.random((LTS_SAMPLES, n)))
    samples = r[pick]  # (K, 3, 3)
    ok = np.abs(det3(samples)) > 1e-12
    ws = np.linalg.solve(samples[ok], np.ones((int(ok.sum()), 3, 1)))[:, :, 0]
    ws = np.concatenate([cone.w[None, :], ws])
    outer = np.einsum("ni,nj->nij", r, r)  # (N, 3, 3)
    score = np.full(ws.shape[0], np.inf)
    best_w = ws.copy()
    # the starts still improving: a start whose sum did not decrease (or whose subset's
    # normal matrix is singular) keeps its cone, so its next sum would be the same; each
    # step works on the improving starts only
    act = np.arange(ws.shape[0])
    for step in range(LTS_MAX_STEPS):
        if step == LTS_FIRST_STEPS and act.size > LTS_KEEP:
            # the lowest sums so far (ties: the earlier start), in start order
            act = np.sort(act[np.argsort(score[act], kind="stable")[:LTS_KEEP]])
        wa: F64 = np.asarray(ws[act], dtype=np.float64)
        res = _cone_residuals(r, wa)
        sq = res * res
        sub = _smallest(sq, h)  # (K, N): each start's h smallest squared residuals
        new_score = np.where(sub, sq, 0.0).sum(axis=1)
        live = np.isfinite(new_score) & (new_score < score[act] - 1e-18)
        if not live.any():
            break
        act, sub = act[live], sub[live]
        score[act] = new_score[live]
        best_w[act] = wa[live]
        ata = np.einsum("kn,nij->kij", sub.astype(np.float64), outer)
        atb = sub.astype(np.float64) @ r
        solvable = np.abs(det3(ata)) > 1e-18
        if not solvable.any():
            break
        act = act[solvable]
        ws[act] = np.linalg.solve(ata[solvable], atb[solvable][:, :, None])[:, :, 0]
    if not np.isfinite(score).any():
        return None
    k = int(np.argmin(score))
    w = best_w[k]
    sigma_px = max(
        math.sqrt(float(score[k]) / h) * _lts_consistency(h / n) * ctx.f_px, cfg.trim_floor_px
    )
    try:
        res_px = cone_angles(rays, w)[0] * ctx.f_px
        keep = inl & (np.abs(res_px) <= cfg.trim_sigmas * sigma_px)
        if keep.sum() < 12:
            return None
        fit = fit_cone(rays[keep], sigma_floor_rad=cfg.sigma_floor_px / ctx.f_px)
        res_px = cone_angles(rays, fit.w)[0] * ctx.f_px
    except DetectError:
        return None
    dropped = res_px[inl & ~keep]
    if dropped.size and float(np.median(dropped)) <= 0.0:
        return None  # not a holder's edges: an inner contour (the lit cap, the terminator)
    kept = res_px[keep]
    return fit, keep, float(np.sqrt(np.mean(kept * kept)))


# --------------------------------------------------------------------------- holder arc

HOLDER_ARC_WIDTHS = (1.0 / 12.0, 1.0 / 8.0, 1.0 / 6.0, 0.25, 1.0 / 3.0, 0.45)
"""Arc widths, as fractions of the inliers, :func:`holder_arc` tests."""
HOLDER_MIN_RAYS = 4
"""Fewest rays in a tested arc."""
HOLDER_MAX_ARCS = 2
"""Holder arcs :func:`holder_cone` leaves out at most (a palm and fingers on either side)."""
HOLDER_INWARD_MIN_PX = 0.5
"""An arc inside the cone fitted to the rest (a holder in front of the rim, its edge
inside the ball's outline) is left out only when its mean residual is further inside
than this (px): a lit Lambertian rim's gradient peaks lie up to 0.2-0.3 px inside it on
its lit side (the limb shift, ``detect.centre.limb_table``), an arc a holder's
test cannot tell from one."""
HOLDER_CORRELATION_PX = 2.5
"""Length along the rim (px) over which neighbouring rays' edge errors are correlated
(the smoothing, the profiles' interpolation, JPEG blocks share pixels): a mean over
rays spaced s px apart has the variance of one over s / this as many."""


def _inv3(m: F64) -> tuple[F64, F64]:
    """Inverses (K, 3, 3) and determinants (K,) of K 3×3 matrices by their adjugates
    (a zero determinant gives a zero inverse)."""
    c00 = m[:, 1, 1] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 1]
    c01 = m[:, 1, 2] * m[:, 2, 0] - m[:, 1, 0] * m[:, 2, 2]
    c02 = m[:, 1, 0] * m[:, 2, 1] - m[:, 1, 1] * m[:, 2, 0]
    c10 = m[:, 0, 2] * m[:, 2, 1] - m[:, 0, 1] * m[:, 2, 2]
    c11 = m[:, 0, 0] * m[:, 2, 2] - m[:, 0, 2] * m[:, 2, 0]
    c12 = m[:, 0, 1] * m[:, 2, 0] - m[:, 0, 0] * m[:, 2, 1]
    c20 = m[:, 0, 1] * m[:, 1, 2] - m[:, 0, 2] * m[:, 1, 1]
    c21 = m[:, 0, 2] * m[:, 1, 0] - m[:, 0, 0] * m[:, 1, 2]
    c22 = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    det = m[:, 0, 0] * c00 + m[:, 0, 1] * c01 + m[:, 0, 2] * c02
    adj = np.stack(
        [
            np.stack([c00, c10, c20], axis=1),
            np.stack([c01, c11, c21], axis=1),
            np.stack([c02, c12, c22], axis=1),
        ],
        axis=1,
    )
    safe = np.where(np.abs(det) > 1e-300, det, np.inf)
    inv: F64 = adj / safe[:, None, None]
    return inv, det


def holder_arc(
    rays: F64,
    phi: F64,
    inl: npt.NDArray[np.bool_],
    spacing_px: float,
    ctx: FrameContext,
) -> tuple[npt.NDArray[np.bool_], float, float] | None:
    """The inliers' arc furthest off the cone fitted to the rest of them (a
    leave-arc-out test): (mask over the points, its z, its mean residual in px) or
    None.

    A holder attached to the ball (a stick, fingers, the palm) moves the edges of a
    contiguous arc of the rim, outwards where it lies beside the rim, inwards where it
    hides the rim from in front. A least-squares cone through every ray absorbs most of
    such a displacement into its centre and radius, so the arc's residuals against it
    are a fraction of the displacement. Here every arc of consecutive inliers (in angle,
    wrapping round; widths :data:`HOLDER_ARC_WIDTHS` of them, at least
    :data:`HOLDER_MIN_RAYS`) is compared with the cone fitted by least squares to the
    other inliers (all at once: the complement's normal equations are the total's minus
    the arc's, from cumulative sums, and so are the arc's mean and the complement's sum
    of squares of the algebraic residuals rᵢ·w − 1, ≈ −|w| sin α × the angular one): its
    mean residual m over its standard error,
    z = m / (σ·sqrt(ρ/k + ρ·ḡᵀ(A_cᵀA_c)⁻¹ḡ)) — σ the complement's RMS residual (px), k
    the arc's rays, ρ = max(1, :data:`HOLDER_CORRELATION_PX` / ``spacing_px``) the
    rays' correlation, ḡ the arc's mean ray and A_c the complement's rays (the second
    term: how well the complement's cone predicts the arc). The arc of the largest |z|
    is returned."""
    idx = np.flatnonzero(inl)
    idx = idx[np.argsort(phi[idx], kind="stable")]
    n = idx.size
    if n < 24:
        return None
    r = rays[idx]
    outer = np.einsum("ni,nj->nij", r, r)
    zeros33 = np.zeros((1, 3, 3))
    c_a = np.concatenate([zeros33, np.cumsum(np.concatenate([outer, outer]), axis=0)])
    c_b = np.concatenate([np.zeros((1, 3)), np.cumsum(np.concatenate([r, r]), axis=0)])
    tot_a, tot_b = outer.sum(axis=0), r.sum(axis=0)
    widths = sorted({max(HOLDER_MIN_RAYS, round(f * n)) for f in HOLDER_ARC_WIDTHS})
    widths = [k for k in widths if k <= n - 12]
    if not widths:
        return None
    st = np.tile(np.arange(n), len(widths))
    wd = np.repeat(np.array(widths), n)
    arc_a = c_a[st + wd] - c_a[st]
    arc_b = c_b[st + wd] - c_b[st]
    ata = tot_a[None] - arc_a
    atb = tot_b[None] - arc_b
    inv, det = _inv3(ata)
    ok = np.abs(det) > 1e-18
    ws = (inv * atb[:, None, :]).sum(axis=2)
    # in the algebraic residuals e = r·w - 1 of each complement's cone (closed form from
    # the sums: no per-ray work): a ray δ outside the cone has e ≈ -δ·sqrt(|w|² - 1)
    scale = np.sqrt(np.maximum(np.einsum("ki,ki->k", ws, ws) - 1.0, 0.0))
    ok &= scale > 1e-12
    scale = np.where(ok, scale, 1.0)
    n_c = n - wd
    sse = np.maximum(n_c - np.einsum("ki,ki->k", ws, atb), 0.0)  # at the LS solution
    mean_arc = -(np.einsum("ki,ki->k", ws, arc_b) - wd) / wd / scale * ctx.f_px
    sigma = np.sqrt(sse / np.maximum(n_c - 3, 1)) / scale * ctx.f_px
    sigma = np.maximum(sigma, ctx.repair.trim_floor_px)
    rho = max(1.0, HOLDER_CORRELATION_PX / max(spacing_px, 1e-9))
    g = arc_b / wd[:, None]
    pred = ((g[:, :, None] * inv).sum(axis=1) * g).sum(axis=1)
    se = sigma * np.sqrt(rho / wd + rho * np.maximum(pred, 0.0))
    z = np.where(ok, mean_arc / se, 0.0)
    best = int(np.argmax(np.abs(z)))
    if not ok[best]:
        return None
    in_arc = ((np.arange(n) - st[best]) % n) < wd[best]
    mask = np.zeros(rays.shape[0], dtype=bool)
    mask[idx[in_arc]] = True
    return mask, float(z[best]), float(mean_arc[best])


def holder_cone(
    rays: F64,
    phi: F64,
    cone: ConeFit,
    inl: npt.NDArray[np.bool_],
    spacing_px: float,
    ctx: FrameContext,
) -> tuple[ConeFit, npt.NDArray[np.bool_], float, npt.NDArray[np.bool_]] | None:
    """The silhouette cone without a holder's arcs (:func:`holder_arc`), or None.

    The arc of the largest |z| is left out while |z| exceeds the modality's
    ``holder_arc`` threshold (up to :data:`HOLDER_MAX_ARCS` arcs, each tested on the
    inliers left), then the cone is refitted by least squares on the rest: outward arcs
    (a holder beside the rim) and inward ones (a holder in front of it, its edge inside
    the ball's outline) alike. Refused (None) when no arc passes the
    threshold or the arcs would leave out more than ``holder_arc_max_fraction`` of the
    inliers. ``rays``: (N, 3) unit rays, ``phi``: (N,) their angles round the circle
    (rad), ``inl``: the current inliers, ``spacing_px``: the rays' spacing along the
    rim. Returns (cone, inliers, RMS px, the arcs' points)."""
    del cone
    cfg = ctx.repair
    z0 = cfg.holder_arc
    if z0 is None or inl.sum() < 24:
        return None
    arc = np.zeros(phi.size, dtype=bool)
    for _ in range(HOLDER_MAX_ARCS):
        found = holder_arc(rays, phi, inl & ~arc, spacing_px, ctx)
        if found is None or abs(found[1]) < z0:
            break
        if found[2] < 0.0 and -found[2] < HOLDER_INWARD_MIN_PX:
            break  # as far inside as a lit rim's gradient peaks: no evidence of a holder
        arc |= found[0]
    keep = inl & ~arc
    if not arc.any() or keep.sum() < (1.0 - cfg.holder_arc_max_fraction) * inl.sum():
        return None
    try:
        fit = fit_cone(rays[keep], sigma_floor_rad=cfg.sigma_floor_px / ctx.f_px)
    except DetectError:
        return None
    kept = cone_angles(rays, fit.w)[0][keep] * ctx.f_px
    return fit, keep, float(np.sqrt(np.mean(kept * kept))), arc
