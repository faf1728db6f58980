"""Overexposed rims: the silhouette of a ball brighter than the sensor's clip level.

A sensor blurs the scene (lens and pixel aperture) before it clips: the image of a ball
whose unclipped brightness L exceeds the clip level C is, across the rim, the blurred step
``B + (L − B)·Φ((e − s)/σ)`` cut at C. The clip-level crossing lies σ·Φ⁻¹((C − B)/(L − B))
outside the rim e, further out the brighter the ball: a gradient peak or a plain edge
model there reads the disc too large (an IR ball of 12–18 px 2–4 % too near). What is
left below the clip — the lower part of the blurred step, between the background and C —
still carries e given σ: with the blur known, its width and shape say how far above the
clip the step would have reached. :func:`clipped_rim` fits that model to the pixels round
the verified circle (each pixel at its own distance from the centre: round the rim the
pixel grid samples the edge at every sub-pixel offset), the clipped pixels as censored
samples (the model must reach C there, nothing more), one L for the whole ball and a
background and an edge per ray. :func:`clipped_edge_fit` refits the cone on those edges.

The blur σ cannot be taken from the clipped rim itself (against a bright background the
visible ramp spans a pixel or two, and σ and L trade off): it is the camera's lens blur,
``clip_blur_px`` per modality, measured on unclipped edges of the same camera. Without it
(the default) a clipped fit keeps the gradient-peak or edge-model silhouette.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.config import DetectConfig, stage_config
from ballcal.detect.context import Fit, FrameContext
from ballcal.detect.geometry import cone_angles, pixels_to_rays, refit_cone
from ballcal.detect.refine import parabola_min
from ballcal.schemas.rig import SensorSpec

F64 = npt.NDArray[np.float64]

CLIP_LEVEL = 255.0
"""The clip level of an 8-bit image (grey levels)."""

PIXEL_APERTURE_VAR_PX2 = 1.0 / 12.0
"""Variance (px²) a square pixel's aperture adds to the lens blur."""


@dataclass(frozen=True)
class ClipConfig:
    """The clipped-rim options (see :class:`detect.config.DetectConfig`)."""

    clip_blur_px: float | None
    clip_estimate_blur: bool
    clip_blur_estimated: bool
    clip_margin: float
    clip_min_rays: float
    edge_model_min_inliers: float
    sigma_floor_px: float


@dataclass(frozen=True)
class ClippedRim:
    """Per-ray rims from :func:`clipped_rim`: ``radius_px`` (R,) from the centre (NaN
    where not located), ``ok`` (R,) located, ``level`` the fitted unclipped brightness L
    (grey levels), ``clipped`` (R,) rays whose inside is clipped, ``sigma_px`` the total
    blur σ used (given or estimated, px; NaN where no ray is clipped)."""

    radius_px: F64
    ok: npt.NDArray[np.bool_]
    level: float
    clipped: npt.NDArray[np.bool_]
    sigma_px: float


def _cdf(t: F64) -> F64:
    from scipy.special import ndtr

    out: F64 = np.asarray(ndtr(t), dtype=np.float64)
    return out


@dataclass(frozen=True)
class _RimSamples:
    """The pixels round a circle, grouped by ray (see :func:`clipped_rim`): ``s`` (R, M)
    distances from the centre (px, NaN-padded), ``y`` (R, M) grey levels, ``have`` /
    ``cens`` / ``free`` (R, M) a pixel / a clipped one / an unclipped one, ``clipped``
    (R,) rays whose inside is clipped, ``e`` (E,) candidate edges (px), ``levels`` (K,)
    candidate unclipped levels L (grey levels), ``keep`` rays summed."""

    s: F64
    y: F64
    have: npt.NDArray[np.bool_]
    cens: npt.NDArray[np.bool_]
    free: npt.NDArray[np.bool_]
    clipped: npt.NDArray[np.bool_]
    e: F64
    levels: F64
    keep: int
    clip_at: float


def _rim_samples(
    image: F64,
    cx: float,
    cy: float,
    r0: float,
    n_rays: int,
    *,
    clip_at: float,
    inside_px: float,
    outside_px: float,
    e_step_px: float,
    n_levels: int = 48,
) -> _RimSamples:
    h, w = image.shape
    lo, hi = r0 - inside_px, r0 + outside_px
    x0, x1 = max(math.floor(cx - hi), 0), min(math.ceil(cx + hi) + 1, w)
    y0, y1 = max(math.floor(cy - hi), 0), min(math.ceil(cy + hi) + 1, h)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dx, dy = xx - cx, yy - cy
    dist = np.hypot(dx, dy)
    inside = (dist >= lo) & (dist <= hi)
    s = dist[inside].astype(np.float64)
    y = image[y0:y1, x0:x1][inside].astype(np.float64)
    ang = np.arctan2(dy[inside], dx[inside]) % (2.0 * math.pi)
    k = np.rint(ang / (2.0 * math.pi / n_rays)).astype(np.intp) % n_rays
    order = np.argsort(k, kind="stable")
    k, s, y = k[order], s[order], y[order]
    counts = np.bincount(k, minlength=n_rays)
    m = max(int(counts.max()) if counts.size else 0, 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    col = np.arange(k.size) - start[k]
    ss = np.full((n_rays, m), np.nan)
    yv = np.full((n_rays, m), np.nan)
    ss[k, col] = s
    yv[k, col] = y
    have = np.isfinite(ss)
    cens = have & (yv >= clip_at)
    free = have & ~cens
    clipped = np.any(cens & (ss < r0 - 0.5), axis=1) & (np.count_nonzero(free, axis=1) >= 3)
    e = np.arange(lo + 0.5, r0 + 0.5 + 0.5 * e_step_px, e_step_px)
    bg = np.where(free & (ss > r0 + 1.5), yv, np.nan)
    b_med = float(np.nanmedian(bg)) if np.any(np.isfinite(bg)) else 0.0
    span = max(clip_at - b_med, 1.0)
    levels = b_med + span * np.geomspace(1.02, 40.0, n_levels)  # L − B over C − B: 1.02-40
    keep = max(1, int(0.8 * np.count_nonzero(clipped)))
    return _RimSamples(ss, yv, have, cens, free, clipped, e, levels, keep, clip_at)


def _fit_level(smp: _RimSamples, sg: float) -> tuple[float, float, F64]:
    """(summed residual of the best ``keep`` clipped rays, the level L, per-ray residuals
    (R, E)) of the clipped-step model at total blur ``sg`` (px), L the grid's best."""
    s3 = np.where(smp.have, smp.s, 0.0)[:, :, None]
    phi = _cdf((smp.e[None, None, :] - s3) / sg)  # (R, M, E)
    q = 1.0 - phi
    fr = smp.free[:, :, None]
    ce = smp.cens[:, :, None]
    y3 = np.where(smp.have, smp.y, 0.0)[:, :, None]
    sqq = np.sum(np.where(fr, q * q, 0.0), axis=1)  # (R, E)
    best_tot, best_lv, best_res = math.inf, math.nan, np.full((smp.s.shape[0], smp.e.size), np.inf)
    for lv in smp.levels:
        resid_y = y3 - lv * phi
        b = np.sum(np.where(fr, q * resid_y, 0.0), axis=1) / np.maximum(sqq, 1e-9)
        pred = b[:, None, :] * q + lv * phi
        r_free = np.sum(np.where(fr, (y3 - pred) ** 2, 0.0), axis=1)
        r_cens = np.sum(np.where(ce, np.minimum(pred - smp.clip_at, 0.0) ** 2, 0.0), axis=1)
        res = r_free + r_cens  # (R, E)
        tot = float(np.sum(np.sort(np.min(res[smp.clipped], axis=1))[: smp.keep]))
        if tot < best_tot:
            best_tot, best_lv, best_res = tot, float(lv), res
    return best_tot, best_lv, best_res


BLUR_GRID_PX = np.geomspace(0.3, 1.6, 13)
"""Total blur σ (lens and pixel aperture, px) tried by the joint estimate of
:func:`clipped_rim` (the best refined by a parabola in log σ)."""


def clipped_rim(
    image: npt.NDArray[np.float64],
    cx: float,
    cy: float,
    r0: float,
    n_rays: int,
    blur_px: float | None,
    *,
    clip_at: float = CLIP_LEVEL - 6.0,
    inside_px: float = 3.0,
    outside_px: float = 4.0,
    e_step_px: float = 0.05,
    min_clipped: float = 0.0,
) -> ClippedRim:
    """Locate the rim of a clipped disc round the circle (cx, cy, r0) (image px).

    ``image``: (H, W) grey levels (not smoothed); ``n_rays``: rays at angles 2πk/n_rays,
    each taking the pixels nearest its angle within r0 − ``inside_px`` … r0 +
    ``outside_px``; ``blur_px``: the lens blur σ (the pixel aperture's 1/12 px² is
    added), or None: estimated jointly (the total σ of :data:`BLUR_GRID_PX` minimising
    the summed residual, refined by a parabola); pixels at or above ``clip_at`` are
    censored; with fewer than ``min_clipped`` × ``n_rays`` rays clipped inside nothing
    is located. Model per pixel at distance s from the centre on ray k: ``B_k + (L −
    B_k)·Φ((e_k − s)/σ)``; L (one for the ball) on a geometric grid, B_k in closed form,
    e_k on a grid over r0 − ``inside_px`` + 0.5 … r0 + 0.5 refined by a parabola, then
    the 2-D blur's σ²/(2e) added back. A ray is located when its inside is clipped and
    its minimum is interior.
    """
    smp = _rim_samples(
        np.asarray(image, dtype=np.float64),
        cx,
        cy,
        r0,
        n_rays,
        clip_at=clip_at,
        inside_px=inside_px,
        outside_px=outside_px,
        e_step_px=e_step_px,
    )
    nan = np.full(n_rays, np.nan)
    if np.count_nonzero(smp.clipped) < max(1.0, min_clipped * n_rays):
        return ClippedRim(nan, np.zeros(n_rays, bool), math.nan, smp.clipped, math.nan)
    if blur_px is not None:
        sg = math.sqrt(blur_px * blur_px + PIXEL_APERTURE_VAR_PX2)
    else:  # searched on a coarser grid of edges and levels (a quarter of the work)
        coarse = _rim_samples(
            np.asarray(image, dtype=np.float64),
            cx,
            cy,
            r0,
            n_rays,
            clip_at=clip_at,
            inside_px=inside_px,
            outside_px=outside_px,
            e_step_px=2.0 * e_step_px,
            n_levels=24,
        )
        sg = _estimate_sigma(coarse)
    _tot, level, res = _fit_level(smp, sg)
    if not math.isfinite(level):
        return ClippedRim(nan, np.zeros(n_rays, bool), math.nan, smp.clipped, sg)
    rad, _value, interior = parabola_min(res, smp.e)
    rad = rad + sg * sg / (2.0 * np.maximum(rad, 1.0))
    ok = smp.clipped & interior & (level < smp.levels[-1])
    return ClippedRim(np.where(ok, rad, np.nan), ok, level, smp.clipped, sg)


def _estimate_sigma(smp: _RimSamples) -> float:
    """The total blur σ (px) of the grid :data:`BLUR_GRID_PX` whose clipped-step fit has
    the least summed residual, refined by a parabola in log σ through it and its
    neighbours."""
    tots = np.array([_fit_level(smp, float(sg))[0] for sg in BLUR_GRID_PX])
    i = int(np.argmin(tots))
    x = np.log(BLUR_GRID_PX)
    if 0 < i < tots.size - 1:
        a, b, c = tots[i - 1], tots[i], tots[i + 1]
        den = a - 2.0 * b + c
        step = x[i + 1] - x[i]
        d = 0.5 * (a - c) / den if den > 0 else 0.0
        return float(math.exp(x[i] + float(np.clip(d, -0.5, 0.5)) * step))
    return float(BLUR_GRID_PX[i])


def blur_residuals(
    image: npt.NDArray[Any], cx: float, cy: float, r0: float, *, clip_margin: float = 6.0
) -> F64 | None:
    """The clipped-step fit's summed residual (grey levels²) at each total blur of
    :data:`BLUR_GRID_PX` for the clipped disc round (cx, cy, r0) (image px) of a grey
    ``image``, or None where under half its rays (2πr0/1.2, 48-160) are clipped inside
    (or fewer than 12). The curves of several frames of one camera add up to the joint
    fit of one blur for all of them (:func:`estimate_clip_blur_px`)."""
    n_rays = int(np.clip(round(2.0 * math.pi * r0 / 1.2), 48, 160))
    smp = _rim_samples(
        np.asarray(image, dtype=np.float64),
        cx,
        cy,
        r0,
        n_rays,
        clip_at=CLIP_LEVEL - clip_margin,
        inside_px=3.0,
        outside_px=4.0,
        e_step_px=0.05,
    )
    n_clip = int(np.count_nonzero(smp.clipped))
    if n_clip < max(12, n_rays // 2):
        return None
    return np.array([_fit_level(smp, float(sg))[0] for sg in BLUR_GRID_PX])


def estimate_clip_blur_px(curves: Sequence[F64]) -> float | None:
    """The camera's lens blur σ (px, the pixel aperture taken out) from the
    :func:`blur_residuals` curves of several clipped balls: the grid blur of their
    least summed residual, refined by a parabola in log σ; None without a curve or with
    the least at an end of the grid (no interior minimum: not identified)."""
    if not curves:
        return None
    tots = np.sum(np.stack(curves), axis=0)
    i = int(np.argmin(tots))
    if i == 0 or i == tots.size - 1:
        return None
    x = np.log(BLUR_GRID_PX)
    a, b, c = tots[i - 1], tots[i], tots[i + 1]
    den = a - 2.0 * b + c
    d = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 0 else 0.0
    sg = math.exp(x[i] + d * (x[i + 1] - x[i]))
    return math.sqrt(max(sg * sg - PIXEL_APERTURE_VAR_PX2, 0.0))


PREPASS_FRAMES = 16
"""The first pass of :func:`sensor_clip_blur_px` stops after this many clipped balls."""


def sensor_clip_blur_px(
    sensor: SensorSpec,
    images: Iterable[tuple[int, npt.NDArray[Any]]],
    radius_m: float,
    *,
    detector: str = "auto",
    model: Any = None,
    config: DetectConfig | None = None,
    max_balls: int = PREPASS_FRAMES,
) -> tuple[float | None, int]:
    """A grey camera's lens blur σ (px) from a first pass over ``images`` ((frame index,
    image) pairs, in order; detected with ``seed`` = the index, no tracking): the joint
    clipped-step fit of one blur over the first ``max_balls`` detections whose rim is
    clipped (:func:`estimate_clip_blur_px`). Frames without a pixel within
    ``clip_margin`` of 255 are skipped undetected. Returns (σ or None, balls used); the
    same images give the same σ (no state outside them)."""
    from ballcal.detect.frame import detect_frame

    cfg = config or DetectConfig()
    margin = cfg.clip_margin
    curves: list[F64] = []
    for index, image in images:
        if len(curves) >= max_balls:
            break
        img = np.asarray(image)
        if img.ndim != 2 or not np.any(img >= CLIP_LEVEL - margin):
            continue
        obs = detect_frame(
            sensor, img, radius_m, detector=detector, model=model, config=cfg, seed=index
        )
        if not obs.detected or obs.circle is None:
            continue
        c = obs.circle
        curve = blur_residuals(img, c.cx, c.cy, c.r, clip_margin=margin)
        if curve is not None:
            curves.append(curve)
    return estimate_clip_blur_px(curves), len(curves)


def rim_clipped(ctx: FrameContext, fit: Fit) -> bool:
    """Whether ``fit``'s rim is clipped: at least ``clip_min_rays`` of its rim rays read
    within ``clip_margin`` of 255 (any channel) 1 px inside the circle. Intensity cameras
    only."""
    p = fit.profile
    if p is None or ctx.is_depth:
        return False
    import cv2

    cfg = stage_config(ClipConfig, ctx.config, ctx.sensor.modality)
    phi = p.edges.phi[p.use]
    if phi.size == 0:
        return False
    cx, cy = p.cx + float(p.offset[0]), p.cy + float(p.offset[1])
    rr = max(p.rr - 1.0, 1.0)
    xs = (cx + rr * np.cos(phi)).astype(np.float32).reshape(1, -1)
    ys = (cy + rr * np.sin(phi)).astype(np.float32).reshape(1, -1)
    img = np.ascontiguousarray(ctx.image)
    vals = np.asarray(
        cv2.remap(img, xs, ys, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    ).reshape(phi.size, -1)
    hit = np.any(vals >= CLIP_LEVEL - cfg.clip_margin, axis=1)
    return bool(np.count_nonzero(hit) >= cfg.clip_min_rays * phi.size)


def clipped_edge_fit(ctx: FrameContext, fit: Fit) -> Fit | None:
    """The verified fit with its silhouette relocated by :func:`clipped_rim`, or None
    where it does not apply: no ``clip_blur_px`` for the modality, a colour image, or
    fewer than ``clip_min_rays`` of the rim rays clipped inside. Its cone is refitted
    from the verified inliers (re-thresholded twice); None too when fewer than 12 rays
    are located or the cone keeps fewer than ``edge_model_min_inliers`` × the verified
    inliers."""
    p = fit.profile
    cfg = stage_config(ClipConfig, ctx.config, ctx.sensor.modality)
    if p is None or ctx.image.ndim != 2 or ctx.is_depth:
        return None
    if cfg.clip_blur_px is None and not cfg.clip_estimate_blur:
        return None
    if not rim_clipped(ctx, fit):  # the cheap test first: most fits are not clipped
        return None
    n_all = p.edges.phi.size
    cx, cy = p.cx + float(p.offset[0]), p.cy + float(p.offset[1])
    rim = clipped_rim(
        np.asarray(ctx.image, dtype=np.float64),
        cx,
        cy,
        p.rr,
        n_all,
        cfg.clip_blur_px,
        clip_at=CLIP_LEVEL - cfg.clip_margin,
        min_clipped=cfg.clip_min_rays * np.count_nonzero(p.use) / max(n_all, 1),
    )
    use = p.use
    if np.count_nonzero(rim.clipped[use]) < cfg.clip_min_rays * np.count_nonzero(use):
        return None
    ok = rim.ok[use]
    if np.count_nonzero(ok) < 12:
        return None
    phi = p.edges.phi[use]
    u = np.stack([np.cos(phi[ok]), np.sin(phi[ok])], axis=1)
    pts = np.array([cx, cy]) + u * rim.radius_px[use][ok][:, None]
    rays = pixels_to_rays(ctx.sensor, pts)
    refit = refit_cone(
        rays,
        p.inliers[ok],
        threshold_rad=p.inlier_px / ctx.f_px,
        sigma_floor_rad=cfg.sigma_floor_px / ctx.f_px,
        min_inliers=max(12.0, cfg.edge_model_min_inliers * fit.edges.shape[0]),
    )
    if refit is None:
        return None
    cone, inl = refit
    from ballcal.detect.centre import cone_covariance_m2

    res_px = cone_angles(rays, cone.w)[0][inl] * ctx.f_px
    return dataclasses.replace(
        fit,
        centre_m=cone.centre_m(ctx.radius_m),
        cov_m2=cone_covariance_m2(cone, ctx.radius_m, p.rr, p.n_rays),
        rms=float(np.sqrt(np.mean(res_px * res_px))),
        edges=pts[inl],
        rim_clipped=cfg.clip_blur_px is None or cfg.clip_blur_estimated,
    )
