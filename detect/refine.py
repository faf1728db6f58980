"""Sub-pixel silhouette: edge points along radial profiles, and a robust 2D circle fit.

Profiles are sampled (bilinear, ``cv2.remap``) on a lightly smoothed copy of the image
along rays from a circle guess; the edge on each profile is the gradient-magnitude peak
(summed over colour channels), located to sub-pixel precision by a parabola through the
peak and its neighbours. Smoothing with a Gaussian of σ pulls the gradient peak of a
disc of radius r inwards by σ²/(2r); that bias is added back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

SMOOTH_SIGMA_PX = 0.8
"""Standard deviation of the Gaussian applied before profiling (px)."""


@dataclass(frozen=True)
class Edges:
    """Edge points of one profiling pass.

    ``pts_px``: (N, 2) distorted pixel positions; ``strength``: (N,) gradient magnitude at
    each (grey levels per px, or metres per px for depth); ``valid``: (N,) peaks that are
    interior to the profile and strong enough; ``phi``: (N,) ray angles (rad);
    ``width_px``: (N,) Gaussian σ of each gradient peak (inf where it is flat or cut by
    the profile's end; None unless the blur was measured); ``blur_px``: the edge blur σ
    used for the curvature correction (the median of the widths, at least the smoothing).
    """

    pts_px: F64
    strength: F64
    valid: npt.NDArray[np.bool_]
    phi: F64
    width_px: F64 | None = None
    blur_px: float = SMOOTH_SIGMA_PX


def smooth(image: npt.NDArray[np.float32], sigma_px: float = SMOOTH_SIGMA_PX) -> F32:
    """Gaussian-smoothed float32 copy (any channel count)."""
    import cv2

    k = max(3, int(2 * math.ceil(3 * sigma_px) + 1))
    return np.asarray(cv2.GaussianBlur(image, (k, k), sigma_px), dtype=np.float32)


def radial_edges(
    image: F32,
    cx: float,
    cy: float,
    r: float,
    *,
    n_rays: int = 64,
    r_lo: float = 0.6,
    r_hi: float = 1.5,
    step_px: float = 0.5,
    sigma_px: float = SMOOTH_SIGMA_PX,
    min_strength: float = 0.0,
    measure_blur: bool = False,
) -> Edges:
    """Edge points on ``n_rays`` radial profiles from (cx, cy), radii r·[r_lo, r_hi].

    ``image``: (H, W) or (H, W, C) float32, already smoothed with ``sigma_px``; NaN marks
    invalid samples (depth), whose profiles are repaired by holding the last value.
    ``measure_blur``: estimate the edge's total blur σ from the width of the gradient peaks
    (log-parabola through the peak and ±1 px, median over rays) and correct the curved
    edge's inward shift with it instead of ``sigma_px`` alone (the camera's own blur and
    anti-aliasing add to the smoothing).
    """
    import cv2

    phi = np.linspace(0.0, 2.0 * math.pi, n_rays, endpoint=False)
    lo = max(r * r_lo, 1.0)
    hi = max(r * r_hi, lo + 4 * step_px)
    radii = np.arange(lo, hi + step_px, step_px)
    cos, sin = np.cos(phi), np.sin(phi)
    xs = (cx + cos[:, None] * radii[None, :]).astype(np.float32)
    ys = (cy + sin[:, None] * radii[None, :]).astype(np.float32)
    vals = cv2.remap(image, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    vals = np.asarray(vals, dtype=np.float32)
    if vals.ndim == 2:
        vals = vals[:, :, None]
    d = (vals[:, 2:, :] - vals[:, :-2, :]) / np.float32(2.0 * step_px)
    mag = np.sqrt(np.sum(d * d, axis=2)) if d.shape[2] > 1 else np.abs(d[:, :, 0])
    mag = np.nan_to_num(mag, nan=0.0)
    k = np.argmax(mag, axis=1)
    rows = np.arange(n_rays)
    m0 = mag[rows, k]
    interior = (k > 0) & (k < mag.shape[1] - 1)
    kc = np.clip(k, 1, mag.shape[1] - 2)
    a = mag[rows, kc - 1].astype(np.float64)
    b = mag[rows, kc].astype(np.float64)
    c = mag[rows, kc + 1].astype(np.float64)
    den = a - 2 * b + c
    delta = np.where(np.abs(den) > 1e-12, 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    rad = radii[kc + 1] + delta * step_px
    var = sigma_px * sigma_px
    width: F64 | None = None
    if measure_blur:
        # per-ray width of the gradient peak (Gaussian σ from a log-parabola through the
        # peak and ±1 px): a silhouette step is about as wide as the blur, shading is wider
        h = max(round(1.0 / step_px), 1)
        km, kp = np.clip(kc - h, 0, mag.shape[1] - 1), np.clip(kc + h, 0, mag.shape[1] - 1)
        ok = interior & (kc - h >= 0) & (kc + h < mag.shape[1])
        m_c = mag[rows, kc].astype(np.float64)
        m_m = mag[rows, km].astype(np.float64)
        m_p = mag[rows, kp].astype(np.float64)
        good = ok & (m_m > 0) & (m_p > 0) & (m_c > 0)
        curv = (
            2.0 * np.log(np.where(good, m_c, 1.0))
            - np.log(np.where(good, m_m, 1.0))
            - np.log(np.where(good, m_p, 1.0))
        )
        good &= curv > 1e-6
        width = np.full(n_rays, np.inf)
        width[good] = np.sqrt((h * step_px) ** 2 / curv[good])
        if np.count_nonzero(good) >= 8:
            measured = float(np.median(width[good] ** 2))
            var = float(np.clip(measured, var, 6.25))
    rad = rad + var / (2.0 * np.maximum(rad, 1.0))  # blur moves a curved edge inwards
    pts = np.stack([cx + cos * rad, cy + sin * rad], axis=1)
    valid = interior & (m0 > min_strength)
    return Edges(
        pts_px=pts,
        strength=m0.astype(np.float64),
        valid=valid,
        phi=phi,
        width_px=width,
        blur_px=math.sqrt(var),
    )


def fit_circle(pts: F64) -> tuple[float, float, float]:
    """Algebraic (Kåsa) least-squares circle through (N, 2) points: (cx, cy, r)."""
    x, y = pts[:, 0], pts[:, 1]
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = 0.5 * sol[0], 0.5 * sol[1]
    r2 = sol[2] + cx * cx + cy * cy
    return float(cx), float(cy), float(math.sqrt(max(r2, 0.0)))


def ransac_circle(
    pts: F64,
    *,
    threshold_px: float,
    rng: np.random.Generator,
    iterations: int = 48,
) -> tuple[tuple[float, float, float], npt.NDArray[np.bool_]]:
    """RANSAC (3-point circles) then least squares on the inliers: ((cx, cy, r), inlier mask)."""
    n = pts.shape[0]
    if n < 3:
        return (math.nan, math.nan, math.nan), np.zeros(n, dtype=bool)
    best_mask = np.ones(n, dtype=bool)
    if n > 5:
        idx = np.argpartition(rng.random((iterations, n)), 3, axis=1)[:, :3]
        p = pts[idx]  # (I, 3, 2)
        ax, ay = p[:, 0, 0], p[:, 0, 1]
        bx, by = p[:, 1, 0], p[:, 1, 1]
        qx, qy = p[:, 2, 0], p[:, 2, 1]
        d = 2 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
        ok = np.abs(d) > 1e-9
        d = np.where(ok, d, 1.0)
        a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, qx * qx + qy * qy
        ux = (a2 * (by - qy) + b2 * (qy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (qx - bx) + b2 * (ax - qx) + c2 * (bx - ax)) / d
        rr = np.hypot(ax - ux, ay - uy)
        dist = np.abs(
            np.hypot(pts[:, None, 0] - ux[None, :], pts[:, None, 1] - uy[None, :]) - rr[None, :]
        )
        inl = (dist < threshold_px) & ok[None, :]
        counts = inl.sum(axis=0)
        k = int(np.argmax(counts))
        if counts[k] >= 3:
            best_mask = inl[:, k]
    circle = fit_circle(pts[best_mask])
    for _ in range(2):
        dist = np.abs(np.hypot(pts[:, 0] - circle[0], pts[:, 1] - circle[1]) - circle[2])
        mask = dist < threshold_px
        if mask.sum() < 3:
            break
        best_mask = mask
        circle = fit_circle(pts[mask])
    return circle, best_mask
