"""3D centre stage: an accepted silhouette -> the ball centre and its covariance.

Intensity cameras: the cone's centre at the ball's radius (:meth:`ConeFit.centre_m`),
with its covariance scaled for edge errors correlated along the rim
(:func:`cone_covariance_m2`); then, per modality, the silhouette relocated by the
per-ray edge model (:func:`edge_model_fit`, ``edge_model``) or its gradient peaks moved
by the limb shift (:func:`limb_corrected`, ``limb_correction``). Depth: a sphere of
known radius fitted to the depth pixels inside the silhouette, corrected for edge
bleeding and combined with the silhouette's cone (:func:`depth_fit`). Which candidate is
accepted, and every rejection but depth's, is decided before this stage.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import depth_to_m
from ballcal.detect.context import Fit, FrameContext, Profile, Rejection
from ballcal.detect.errors import DetectError
from ballcal.detect.geometry import (
    ConeFit,
    SphereFit,
    combine_estimates,
    cone_angles,
    disc_lattice,
    fit_sphere_known_radius,
    pixels_to_normalized,
    pixels_to_rays,
    refit_cone,
)
from ballcal.detect.refine import (
    LUMA_FROM_RGB,
    SHADING_RHO,
    SMOOTH_SIGMA_PX,
    Edges,
    ModelEdges,
    RimShading,
    fit_rim_shading,
    luma_model_edges,
    model_edges,
    sample_rays,
    shaded_model_edges,
)
from ballcal.detect.repair import lts_cone, trim_cone
from ballcal.detect.silhouette import edge_samples, refit
from ballcal.schemas.gen import ballcal_pb2 as pb

F64 = npt.NDArray[np.float64]

SHADING_RAYS = 48
"""At most this many rays (spread round the ball) sample the inside for the shading fit."""

EDGE_CORRELATION_PX = 2.5
"""Length along the silhouette over which edge errors are correlated (covariance scaling)."""

DEPTH_MAX_POINTS = 800
"""About this many depth pixels are fitted by the depth sphere fit at most (a regular
lattice over a larger disc, :func:`detect.geometry.disc_lattice`)."""


@dataclass(frozen=True)
class CentreConfig:
    """The 3D-centre stage's options (see :class:`detect.config.DetectConfig`)."""

    edge_model: float | None
    edge_model_window_px: float
    edge_model_search_px: float
    edge_model_ramp: bool
    edge_model_shading: float | None
    edge_model_step_px: float
    edge_model_min_rays: float
    edge_model_min_inliers: float
    edge_model_max_shift_px: float
    limb_correction: float | None
    min_edge_strength: float
    sigma_floor_px: float
    trim_sigmas: float
    trim_floor_px: float
    trim_keep: float
    depth_inlier_m: float
    depth_sigma_floor_m: float
    depth_bleed_min_px: float
    depth_max_bleed_px: float
    depth_min_curvature_sigmas: float


def refine_centre(ctx: FrameContext, fit: Fit) -> Fit:
    """The accepted intensity-camera fit with the modality's sub-pixel corrections: the
    clipped-rim model, else the shaded or the per-ray edge model (circles of at least
    ``edge_model_shading`` / ``edge_model`` px); where none of them relocated the
    silhouette, the limb shift of its gradient peaks (circles of at least
    ``limb_correction`` px). Depth fits are returned as they are."""
    if fit.detector_depth:
        return fit
    from ballcal.detect import clipped as clipped_rims

    clipped = clipped_rims.clipped_edge_fit(ctx, fit)
    relocated = clipped is not None
    if clipped is not None:
        fit = clipped
    else:
        modelled = edge_model_fit(ctx, fit)
        relocated = modelled is not fit
        fit = modelled
        if clipped_rims.rim_clipped(ctx, fit):
            fit = dataclasses.replace(fit, rim_clipped=True)
    min_r = ctx.centre.limb_correction
    if min_r is not None and fit.circle.r >= min_r and not relocated:
        fit = limb_corrected(ctx, fit)
    return fit


@functools.lru_cache(maxsize=1)
def limb_table() -> tuple[F64, F64]:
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


def limb_shift(e: Edges, win: npt.NDArray[np.float32], cx: float, cy: float) -> F64:
    """(N, 2) px to add to the gradient-peak edge points: the shift of a gradient peak by a
    limb term inside the edge, read from the profile's ramp (4σ to 2σ inside) over its
    step (±2σ), σ the measured blur (:func:`limb_table`)."""
    i2, o2, i4, u = edge_samples(e, win, cx, cy)
    sg = e.blur_px
    step = i2 - o2
    num = np.sum((i4 - i2) * step, axis=1)
    den = np.maximum(np.sum(step * step, axis=1), 1e-9)
    ratio_tab, shift_tab = limb_table()
    rho = np.clip(num / den, ratio_tab[0], LIMB_MAX_RATIO)
    out: F64 = -np.interp(rho, ratio_tab, shift_tab)[:, None] * sg * u  # outwards
    return out


def limb_corrected(ctx: FrameContext, fit: Fit) -> Fit:
    """The verified fit with its edge points moved by :func:`limb_shift` and the cone
    refitted by least squares from the verified inliers (re-thresholded twice); which
    candidate is accepted, and every rejection, is decided on the gradient peaks. A fit
    without a pass-2 profile (its arc gap was closed by :func:`detect.repair.close_gap`) is kept."""
    p = fit.profile
    if p is None:
        return fit
    shift = limb_shift(p.edges, p.win, p.cx, p.cy)
    pts = p.edges.pts_px[p.use] + shift[p.use] + p.offset
    rays = pixels_to_rays(ctx.sensor, pts)
    # a holder's arc stays out of the refit
    sub = np.ones(rays.shape[0], dtype=bool) if p.holder is None else ~p.holder
    try:
        cone, inl_sub = refit(ctx, rays[sub], p.inliers[sub], p.inlier_px / ctx.f_px)
    except DetectError:
        return fit
    inl = np.zeros(rays.shape[0], dtype=bool)
    inl[sub] = inl_sub
    res_px = cone_angles(rays, cone.w)[0][inl] * ctx.f_px
    return dataclasses.replace(
        fit,
        centre_m=cone.centre_m(ctx.radius_m),
        cov_m2=cone_covariance_m2(cone, ctx.radius_m, p.rr, p.n_rays),
        rms=float(np.sqrt(np.mean(res_px * res_px))),
        edges=pts[inl],
    )


LIMB_MAX_RATIO = 0.22
"""Ramp/step ratios above this (the table flattens: shifts over ~0.25 σ) are clipped."""


def cone_covariance_m2(cone: ConeFit, radius_m: float, r_px: float, n_rays: int) -> F64:
    """(3, 3) centre covariance (m², sensor frame) of a cone fitted to ``n_rays`` rays
    around an ``r_px`` circle: edge errors are correlated over ~EDGE_CORRELATION_PX, so
    fewer rays are independent than were fitted."""
    spacing_px = 2.0 * math.pi * r_px / n_rays
    return cone.centre_covariance_m2(radius_m) * max(1.0, EDGE_CORRELATION_PX / spacing_px)


def rim_shading(ctx: FrameContext, p: Profile, phi: F64) -> RimShading | None:
    """The ball's :class:`detect.refine.RimShading` fitted to the smoothed window inside
    the pass-2 circle (radii ``SHADING_RHO`` of it, at most 2.5 blur σ inside the rim;
    colour on its luma) on the rays ``phi`` (R,) rad, or None where that leaves less than
    0.15 radii (a small ball: its rim profiles reach the centre)."""
    rho_hi = min(SHADING_RHO[1], 1.0 - 2.5 * p.edges.blur_px / max(p.rr, 1.0))
    if rho_hi - SHADING_RHO[0] < 0.15:
        return None
    rho = np.linspace(SHADING_RHO[0], rho_hi, 8)
    # at most SHADING_RAYS rays spread round the ball: the shading is smooth in φ
    sub = np.unique(np.linspace(0, phi.size - 1, min(phi.size, SHADING_RAYS)).round().astype(int))
    vals = sample_rays(p.win, p.cx, p.cy, phi[sub], rho * p.rr)
    grey = vals @ LUMA_FROM_RGB if vals.shape[-1] == 3 else vals[:, :, 0]
    return fit_rim_shading(grey, rho, phi[sub])


def _locate_edges(
    ctx: FrameContext, p: Profile, phi: F64, prof: F64, radii: F64
) -> ModelEdges | None:
    """Per-ray edges of the rim profiles ``prof`` (R, n, C) at ``radii`` (n,) px on the
    rays ``phi`` (R,): for circles of at least ``edge_model_shading`` px the shaded model
    (:func:`detect.refine.shaded_model_edges`, the shading from :func:`rim_shading`),
    else (no shading fit, or a smaller circle) for those of at least ``edge_model`` px
    :func:`detect.refine.model_edges` (colour on its luma); None when neither applies."""
    cfg = ctx.centre
    if cfg.edge_model_shading is not None and p.rr >= cfg.edge_model_shading:
        shading = rim_shading(ctx, p, phi)
        if shading is not None:
            grey = prof @ LUMA_FROM_RGB if prof.shape[-1] == 3 else prof[:, :, 0]
            return shaded_model_edges(
                grey,
                radii,
                p.rr,
                phi,
                shading,
                sigma0_px=p.edges.blur_px,
                search_px=cfg.edge_model_search_px,
            )
    if cfg.edge_model is None or p.rr < cfg.edge_model:
        return None
    locate = luma_model_edges if prof.shape[-1] == 3 else model_edges
    return locate(
        prof,
        radii,
        p.rr,
        sigma0_px=p.edges.blur_px,
        search_px=cfg.edge_model_search_px,
        ramp=cfg.edge_model_ramp,
    )


def edge_model_fit(ctx: FrameContext, fit: Fit) -> Fit:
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
    p, cfg, s = fit.profile, ctx.centre, ctx.sensor
    if p is None or not any(
        r is not None and p.rr >= r for r in (cfg.edge_model, cfg.edge_model_shading)
    ):
        return fit
    w = cfg.edge_model_window_px
    radii = np.arange(max(p.rr - w, 1.0), p.rr + w + 1e-9, cfg.edge_model_step_px)
    phi = p.edges.phi[p.use]
    prof = sample_rays(p.win, p.cx, p.cy, phi, radii)
    m = _locate_edges(ctx, p, phi, prof, radii)
    if m is None:
        return fit
    ok = m.ok & np.isfinite(m.radius_px)
    n_rim = phi.size
    if p.holder is not None:  # a holder's arcs stay out of the refit
        ok &= ~p.holder
        n_rim -= int(np.count_nonzero(p.holder))
    if np.count_nonzero(ok) < max(12, cfg.edge_model_min_rays * n_rim):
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
        if np.count_nonzero(ok) < max(12, cfg.edge_model_min_rays * n_rim):
            return fit
    u = np.stack([np.cos(phi[ok]), np.sin(phi[ok])], axis=1)
    pts = np.array([p.cx, p.cy]) + u * m.radius_px[ok][:, None] + p.offset
    rays = pixels_to_rays(s, pts)
    # no new RANSAC: start from the verified cone's inliers, re-threshold twice; the
    # last fit is on the last inlier set
    refit = refit_cone(
        rays,
        p.inliers[ok],
        threshold_rad=p.inlier_px / ctx.f_px,
        sigma_floor_rad=cfg.sigma_floor_px / ctx.f_px,
        min_inliers=max(12.0, cfg.edge_model_min_inliers * fit.edges.shape[0]),
    )
    if refit is None:
        return fit
    cone, inl = refit
    if cfg.trim_sigmas > 0:
        # edges next to a holder or clutter sit up to the inlier distance outside the
        # rim: outliers of the robust scale of the model edges
        # (least trimmed squares: a holder's edges all lie one way, up to a third of them)
        trimmed = lts_cone(rays, cone, inl, ctx) or trim_cone(rays, cone, inl, ctx)
        if trimmed is not None and trimmed[1].sum() >= cfg.trim_keep * inl.sum():
            cone, inl = trimmed[0], trimmed[1]
    res_all, _alpha = cone_angles(rays, cone.w)
    res_px = res_all[inl] * ctx.f_px
    cov = cone_covariance_m2(cone, ctx.radius_m, p.rr, p.n_rays)
    return dataclasses.replace(
        fit,
        centre_m=cone.centre_m(ctx.radius_m),
        cov_m2=cov,
        rms=float(np.sqrt(np.mean(res_px * res_px))),
        edges=pts[inl],
    )


def depth_sphere(ctx: FrameContext, cx: float, cy: float, rin: float) -> SphereFit | Rejection:
    """Sphere of known radius on the depth pixels within ``rin`` px of (cx, cy): all of
    them, or for a large disc about ``DEPTH_MAX_POINTS`` on a regular lattice
    (:func:`detect.geometry.disc_lattice`: bounded cost, the same pixels for the same
    disc)."""
    s, cfg = ctx.sensor, ctx.centre
    xs, ys = disc_lattice(cx, cy, rin, s.width_px, s.height_px, DEPTH_MAX_POINTS)
    z_all = depth_to_m(ctx.image[ys, xs]).astype(np.float64)
    ok = np.isfinite(z_all)
    if ok.sum() < 8:
        return Rejection(
            pb.REJECT_POOR_FIT,
            f"only {int(ok.sum())} valid depth pixels on the ball",
            "depth_pixels",
        )
    px = np.stack([xs[ok], ys[ok]], axis=1).astype(np.float64)
    xy = pixels_to_normalized(s, px)
    zz = z_all[ok]
    pts = np.concatenate([xy * zz[:, None], zz[:, None]], axis=1)
    sph = fit_sphere_known_radius(
        pts,
        ctx.radius_m,
        rng=ctx.rng,
        threshold_m=cfg.depth_inlier_m,
        sigma_floor_m=cfg.depth_sigma_floor_m,
    )
    frac = float(sph.inliers.mean())
    if frac < 0.6:
        return Rejection(
            pb.REJECT_POOR_FIT, f"{frac:.0%} of depth pixels on the sphere", "depth_sphere"
        )
    flat = flat_depth(pts[sph.inliers], sph, cfg.depth_min_curvature_sigmas)
    if flat is not None:
        return flat
    return sph


def flat_depth(pts: F64, sph: SphereFit, min_sigmas: float) -> Rejection | None:
    """The rejection of a sphere fit that does not explain the depth pixels better than
    a plane: where the depth noise exceeds the ball's relief (a wall far away, 15 cm of
    noise at 9 m against a 12 cm ball), any disc of pixels fits a sphere of the right
    radius as well as a flat patch, so the sphere's centre says nothing. ``pts``: (N, 3)
    the sphere's inlier pixels (m); the sum of squared distances to their least-squares
    plane must exceed the sphere's by ``min_sigmas`` × √(2 / N) of it (the spread of a
    ratio of two such sums under equal fits, to first order); ``min_sigmas`` ≤ 0 turns
    the test off. None when it passes."""
    n = pts.shape[0]
    if min_sigmas <= 0 or n < 8:
        return None
    centred = pts - pts.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    sse_plane = float(np.sum((centred @ normal) ** 2))
    r = sph.residual_m[sph.inliers]
    sse_sphere = float(np.sum(r * r))
    need = 1.0 + min_sigmas * math.sqrt(2.0 / n)
    if sse_plane > need * sse_sphere:
        return None
    return Rejection(
        pb.REJECT_LOW_CONFIDENCE,
        f"the depth pixels are as flat as a plane (RMS {math.sqrt(sse_plane / n) * 1e3:.1f} mm "
        f"from a plane, {math.sqrt(sse_sphere / n) * 1e3:.1f} mm from the sphere): no ball's "
        "curvature above the depth noise",
        "depth_curvature",
    )


def bleed_px(ctx: FrameContext, d_sil_m: float, d_depth_m: float) -> float:
    """How much wider (px) the depth silhouette is than the sphere fitted to the depth
    pixels: f · (asin(R / d_silhouette) − asin(R / d_depth)), the half-angles of the
    two cones."""
    r = ctx.radius_m
    return ctx.f_px * (
        math.asin(min(r / max(d_sil_m, r), 1.0)) - math.asin(min(r / max(d_depth_m, r), 1.0))
    )


def depth_fit(ctx: FrameContext, sil: Fit) -> Fit | Rejection:
    """Sphere of known radius on the depth pixels inside the silhouette, combined with it.

    Structured-light cameras bleed the nearer side of a depth edge outwards: the disc is
    a few px fatter than the sphere's silhouette, which puts the silhouette's range too
    near and the disc's outer ring off the sphere. The bleed is estimated from the two
    cones (:func:`bleed_px`); between ``depth_bleed_min_px`` and
    ``depth_max_bleed_px`` the sphere is refitted on the disc shrunk by it and the
    centre is the sphere fit's alone (the silhouette's range is biased by the bleed)."""
    if not ctx.is_depth:
        return sil
    cfg = ctx.centre
    c = sil.circle
    sph = depth_sphere(ctx, c.cx, c.cy, 0.85 * c.r)
    if not isinstance(sph, SphereFit):
        return sph
    d_depth = float(np.linalg.norm(sph.centre_m))
    d_sil = float(np.linalg.norm(sil.centre_m))
    bleed = bleed_px(ctx, d_sil, d_depth)
    if cfg.depth_bleed_min_px <= bleed <= cfg.depth_max_bleed_px:
        shrunk = depth_sphere(ctx, c.cx, c.cy, 0.85 * (c.r - bleed))
        if isinstance(shrunk, SphereFit):
            d_shrunk = float(np.linalg.norm(shrunk.centre_m))
            again = bleed_px(ctx, d_sil, d_shrunk)
            if cfg.depth_bleed_min_px <= again <= cfg.depth_max_bleed_px:
                circle = dataclasses.replace(c, r=c.r - again)
                return Fit(
                    circle,
                    shrunk.centre_m,
                    shrunk.cov_m2,
                    shrunk.rms_m,
                    float(shrunk.inliers.mean()),
                    sil.contrast,
                    sil.edges,
                    detector_depth=True,
                )
    sd = math.sqrt(max(float(np.trace(sil.cov_m2)), 0.0))
    if abs(d_depth - d_sil) > max(0.08 * d_depth, 6.0 * sd, 0.03):
        return Rejection(
            pb.REJECT_RADIUS_INCONSISTENT,
            f"silhouette radius {sil.circle.r:.1f}px puts the ball at {d_sil:.3f} m, "
            f"depth at {d_depth:.3f} m (silhouette {bleed:+.1f}px wider than the depth "
            "sphere's)",
            "depth_range",
        )
    frac = float(sph.inliers.mean())
    centre, cov = combine_estimates(sph.centre_m, sph.cov_m2, sil.centre_m, sil.cov_m2)
    return Fit(
        sil.circle,
        centre,
        cov,
        sph.rms_m,
        frac,
        sil.contrast,
        sil.edges,
        detector_depth=True,
    )
