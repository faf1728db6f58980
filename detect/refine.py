"""Sub-pixel silhouette: edge points along radial profiles, and a robust 2D circle fit.

Profiles are sampled (bilinear, ``cv2.remap``) on a lightly smoothed copy of the image
along rays from a circle guess; the edge on each profile is the gradient-magnitude peak
(summed over colour channels), located to sub-pixel precision by a parabola through the
peak and its neighbours. Smoothing with a Gaussian of σ pulls the gradient peak of a
disc of radius r inwards by σ²/(2r); that bias is added back.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ballcal.detect.geometry import median, three_smallest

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


def smooth(
    image: npt.NDArray[np.float32], sigma_px: float = SMOOTH_SIGMA_PX, *, in_place: bool = False
) -> F32:
    """Gaussian-smoothed float32 copy (any channel count); ``in_place``: ``image`` (C-
    contiguous float32) smoothed in place and returned (the same numbers, without a second
    array of its size)."""
    import cv2

    k = max(3, int(2 * math.ceil(3 * sigma_px) + 1))
    if in_place:
        cv2.GaussianBlur(image, (k, k), sigma_px, dst=image)
        return image
    return np.asarray(cv2.GaussianBlur(image, (k, k), sigma_px), dtype=np.float32)


@functools.lru_cache(maxsize=64)
def _ray_angles(n_rays: int) -> tuple[F64, F64, F64]:
    """(phi, cos phi, sin phi), each (n_rays,) read-only: ``n_rays`` angles from 0 (rad),
    evenly spaced round the circle."""
    phi = np.linspace(0.0, 2.0 * math.pi, n_rays, endpoint=False)
    out = (phi, np.cos(phi), np.sin(phi))
    for a in out:
        a.setflags(write=False)
    return out


def _channel_norm(d: F32) -> F32:
    """√(Σ_c d²) over the last axis of (R, n, C) float32: the channels added one at a
    time, in order (the same sums as ``np.sum(d * d, axis=2)``, without numpy's slow
    reduction over a short last axis)."""
    acc = d[:, :, 0] * d[:, :, 0]
    for c in range(1, d.shape[2]):
        acc += d[:, :, c] * d[:, :, c]
    out: F32 = np.sqrt(acc)
    return out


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
    second_px: float = 0.0,
    inner_share: float = 0.0,
) -> Edges:
    """Edge points on ``n_rays`` radial profiles from (cx, cy), radii r·[r_lo, r_hi].

    ``image``: (H, W) or (H, W, C) float32, already smoothed with ``sigma_px``; NaN marks
    invalid samples (depth), whose profiles are repaired by holding the last value.
    ``measure_blur``: estimate the edge's total blur σ from the width of the gradient peaks
    (log-parabola through the peak and ±1 px, median over rays) and correct the curved
    edge's inward shift with it instead of ``sigma_px`` alone (the camera's own blur and
    anti-aliasing add to the smoothing).
    ``second_px``: when > 0, each ray's second edge instead: its strongest gradient peak
    more than ``second_px`` from the strongest one.
    ``inner_share``: when > 0, each ray's innermost gradient peak (a local maximum) of at
    least this share of the median over the rays of their strongest peaks (the ray's
    strongest where none is): the occluding rim is the first edge outwards from a disc's
    smooth inside, texture behind the ball lies beyond it.
    """
    import cv2

    phi, cos, sin = _ray_angles(n_rays)
    lo = max(r * r_lo, 1.0)
    hi = max(r * r_hi, lo + 4 * step_px)
    radii = np.arange(lo, hi + step_px, step_px)
    xs = (cx + cos[:, None] * radii[None, :]).astype(np.float32)
    ys = (cy + sin[:, None] * radii[None, :]).astype(np.float32)
    vals = cv2.remap(image, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    vals = np.asarray(vals, dtype=np.float32)
    if vals.ndim == 2:
        vals = vals[:, :, None]
    d = (vals[:, 2:, :] - vals[:, :-2, :]) / np.float32(2.0 * step_px)
    mag = _channel_norm(d) if d.shape[2] > 1 else np.abs(d[:, :, 0])
    if not np.isfinite(mag).all():  # (cheaper than nan_to_num on the usual finite profiles)
        mag = np.nan_to_num(mag, nan=0.0)
    k = np.argmax(mag, axis=1)
    if second_px > 0:
        far = np.abs(np.arange(mag.shape[1])[None, :] - k[:, None]) * step_px > second_px
        mag = np.where(far, mag, 0.0).astype(mag.dtype)
        k = np.argmax(mag, axis=1)
    if inner_share > 0:
        level = inner_share * float(np.median(mag[np.arange(n_rays), k]))
        mid = mag[:, 1:-1]
        peak = (mid >= mag[:, :-2]) & (mid > mag[:, 2:]) & (mid >= level) & (mid > 0)
        has = peak.any(axis=1)
        k = np.where(has, np.argmax(peak, axis=1) + 1, k)
    rows = np.arange(n_rays)
    m0 = mag[rows, k]
    interior = (k > 0) & (k < mag.shape[1] - 1)
    kc = np.minimum(np.maximum(k, 1), mag.shape[1] - 2)  # np.clip's numbers (integers)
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
        km, kp = np.maximum(kc - h, 0), np.minimum(kc + h, mag.shape[1] - 1)  # kc in range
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
            measured = median(width[good] ** 2)
            var = float(np.clip(measured, var, 6.25))
    rad = rad + var / (2.0 * np.maximum(rad, 1.0))  # blur moves a curved edge inwards
    pts = np.empty((n_rays, 2))
    pts[:, 0] = cx + cos * rad
    pts[:, 1] = cy + sin * rad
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
        idx = three_smallest(rng.random((iterations, n)))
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


# --------------------------------------------------------------------------- edge model


def _phi(t: F64) -> F64:
    """Standard normal density."""
    out: F64 = np.exp(-0.5 * t * t) / math.sqrt(2.0 * math.pi)
    return out


def _cdf(t: F64) -> F64:
    """Standard normal cumulative distribution."""
    from scipy.special import ndtr

    out: F64 = np.asarray(ndtr(t), dtype=np.float64)
    return out


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)


def _sqrt_blur_quadrature(s: F64, ee: F64, sg: float) -> F64:
    """The blurred √ term ∫ N(s − u; σ) √(1 − u²/e²) du over 0 < u < e, by 16-point
    Gauss–Legendre quadrature over u ∈ s ± 6σ with u = e − v² (the √ singularity at the
    edge becomes a smooth integrand in v). ``s``, ``ee``: broadcastable radii and edges
    (px); returns their broadcast shape."""
    u_lo = np.clip(s - 6.0 * sg, 0.0, ee)
    u_hi = np.clip(s + 6.0 * sg, 0.0, ee)
    v_lo = np.sqrt(ee - u_hi)
    v_hi = np.sqrt(ee - u_lo)
    half = 0.5 * (v_hi - v_lo)  # zero where the window misses the inside
    v = (v_lo + half)[..., None] + half[..., None] * _GL_NODES
    v2 = v * v
    z = (s[..., None] - ee[..., None] + v2) / sg
    dens = np.exp(-0.5 * z * z) / (sg * math.sqrt(2.0 * math.pi))
    f = dens * 2.0 * v2 * np.sqrt(np.clip(2.0 * ee[..., None] - v2, 0.0, None)) / ee[..., None]
    out: F64 = half * np.sum(f * _GL_WEIGHTS, axis=-1)
    return out


# The √ term depends on (s, e, σ) only through two dimensionless numbers: with u = e − σt,
# m = (s − e)/σ and q = σ/e,
#   ∫₀ᵉ N(s − u; σ) √(1 − u²/e²) du = √(2q) · G(m, q),
#   G(m, q) = ∫₀^{1/q} φ(m + t) √t √(1 − qt/2) dt
# (u > 0 is t < 1/q). G is smooth and bounded near the edge (the √ singularity is in the
# √(2q) prefactor and the t-integral), ~ √(−m)·√(1 + mq/2) deep inside. Deep inside only
# q ≤ 1/|m| occurs (s ≥ 0), so G is tabulated on (m, w) with w = q·(1 + h(m)),
# h(m) = (√(m² + 1) − m)/2 (a smooth ramp: ≈ −m inside, → 0 outside),
# which maps that wedge onto w ≤ ~2.7 and keeps G as smooth in w as in m.
_TAB_M0, _TAB_M1, _TAB_HM = -24.0, 8.0, 0.025
_TAB_W1, _TAB_HW = 2.8, 0.005
_TAB_Q_MAX = 1.0
_TAB_NODES = 40
_TAB_WINDOW = 8.5
_tab_cache: list[tuple[F64, F64, F64]] = []


def _g_quadrature(m: F64, q: F64, nodes: int = _TAB_NODES) -> F64:
    """G(m, q) (see above) by ``nodes``-point Gauss–Legendre quadrature in v = √t over
    t ∈ [−m ± 8.5] ∩ [0, 1/q] (φ is below 1e-16 outside). ``m``, ``q``: same-shape arrays
    (q > 0); returns that shape."""
    x, wts = np.polynomial.legendre.leggauss(nodes)
    t_lo = np.maximum(0.0, -m - _TAB_WINDOW)
    t_hi = np.maximum(np.minimum(1.0 / np.maximum(q, 1e-300), -m + _TAB_WINDOW), t_lo)
    v_lo, v_hi = np.sqrt(t_lo), np.sqrt(t_hi)
    half = 0.5 * (v_hi - v_lo)
    v = (v_lo + half)[..., None] + half[..., None] * x
    v2 = v * v
    f = (
        np.exp(-0.5 * (m[..., None] + v2) ** 2)
        * (2.0 / math.sqrt(2.0 * math.pi))
        * v2
        * np.sqrt(np.clip(1.0 - 0.5 * q[..., None] * v2, 0.0, None))
    )
    out: F64 = half * np.sum(f * wts, axis=-1)
    return out


def _g_table() -> tuple[F64, F64, F64]:
    """(m grid (Nm,), w grid (Nw,), G on it (Nm, Nw)): built once per process on first use
    (~0.5 s, 5.8 MB, deterministic), a grid step or two beyond each end of the ranges."""
    if not _tab_cache:
        mg: F64 = _TAB_M0 + _TAB_HM * np.arange(
            -1, round((_TAB_M1 - _TAB_M0) / _TAB_HM) + 3, dtype=np.float64
        )
        wg: F64 = _TAB_HW * np.arange(-1, round(_TAB_W1 / _TAB_HW) + 3, dtype=np.float64)
        q = np.maximum(wg, 0.0)[None, :] / (1.0 + 0.5 * (np.hypot(mg, 1.0) - mg))[:, None]
        g: F64 = np.empty(q.shape, dtype=np.float64)
        for i in range(0, mg.size, 32):  # in blocks: the quadrature's temporaries stay small
            qi = q[i : i + 32]
            g[i : i + 32] = _g_quadrature(np.broadcast_to(mg[i : i + 32, None], qi.shape), qi)
        _tab_cache.append((mg, wg, g))
    return _tab_cache[0]


def _sqrt_blur_table(m: F64, q: F64) -> F64:
    """√(2q)·G(m, q) by bilinear interpolation in the table; ``m`` (..., n) ≥ M0 (its
    copy is modified, not it), ``q`` (..., 1) or m's shape, ≤ Q_MAX."""
    mg, wg, g = _g_table()
    m = np.minimum(m, _TAB_M1)  # m > M1: G ≈ 0 there (zeroed below)
    fw = np.sqrt(m * m + 1.0)
    fw -= m
    fw *= 0.5
    fw += 1.0
    fw *= q
    fw *= 1.0 / _TAB_HW
    fw += 1.0  # wg[0] = −HW
    fm = m - mg[0]
    fm *= 1.0 / _TAB_HM
    i = fm.astype(np.intp)  # fm, fw ≥ 0: truncation is floor
    j = fw.astype(np.intp)
    np.minimum(j, wg.size - 2, out=j)
    fm -= i
    fw -= j
    k = i * wg.size + j
    gf = g.ravel()
    g00, g01 = gf[k], gf[k + 1]
    g10, g11 = gf[k + wg.size], gf[k + wg.size + 1]
    lo = g00 + fw * (g01 - g00)
    out: F64 = lo + fm * (g10 + fw * (g11 - g10) - lo)
    out *= np.sqrt(2.0 * q)
    out[m >= _TAB_M1] = 0.0
    return out


def sqrt_blur(s: F64, ee: F64, sg: F64 | float) -> F64:
    """The blurred √ term ∫ N(s − u; σ) √(1 − u²/e²) du over 0 < u < e (unit C).

    ``s``: radii (px), ``ee``: edges (px, > 0), ``sg``: blur σ (px, > 0), broadcastable;
    returns their broadcast shape. Bilinear interpolation of the tabulated G(m, w)
    (within ~1e-4 of the exact integral, well below what moves a fitted edge); outside
    the table (q = σ/e > 1, m = (s − e)/σ < −24) 16-point quadrature; 0 for m > 8
    (beyond the blur's reach).
    """
    s = np.asarray(s, dtype=np.float64)
    ee = np.asarray(ee, dtype=np.float64)
    sg_a = np.asarray(sg, dtype=np.float64)
    m = (s - ee) / sg_a
    q = sg_a / ee
    if float(np.min(m)) < _TAB_M0 or float(np.max(q)) > _TAB_Q_MAX:
        # rare (tiny discs, huge blur): the exact integral, one σ at a time
        s_b, e_b, g_b = np.broadcast_arrays(s, ee, sg_a)
        out = np.empty(m.shape)
        for sv in np.unique(g_b):
            k = g_b == sv
            out[k] = _sqrt_blur_quadrature(s_b[k], e_b[k], float(sv))
        return out
    return _sqrt_blur_table(m, q)


def edge_model_basis(
    radii: F64, e: F64, sigma_px: float | F64, *, ramp: bool = False, exact: bool = False
) -> F64:
    """Blurred edge-model basis on the sample radii for each candidate edge radius.

    The unblurred radial profile of a ball's image near its rim is, with s the radius
    (px) and e the edge: ``B`` outside (s > e) and ``A + C·√(1 − (s/e)²)`` inside
    (``+ D·(s − e)`` with ``ramp``) — exact for a limb-darkened emitter (radiance
    a + b·cos θ, cos θ = √(1 − (s/e)²) in the orthographic limit) and, to first order in
    the perspective, for a Lambertian sphere (the ramp is the in-image component of the
    light; ambient and a terminator outside the window); a flat disc has C = D = 0 (a
    blurred step). Convolved with a 1-D Gaussian of ``sigma_px`` the profile is linear in
    (A, B, C, D). Columns: 1, the blurred step Φ((s − e)/σ), the blurred √ term and (with
    ``ramp``) the blurred inside ramp (closed form).

    The √ term (:func:`sqrt_blur`) is interpolated in a table of its dimensionless form;
    ``exact``: integrate it instead (16-point Gauss–Legendre in u = e − v² over s ± 6σ,
    the reference the table is tested against).

    ``radii``: (n,) sample radii, px; ``e``: (E,) candidate edges, px (> 0);
    ``sigma_px``: the blur σ (px), a float or (E,) (one per candidate: several σ in one
    call). Returns (E, n, 3) or (E, n, 4) with ``ramp``.
    """
    s = np.asarray(radii, dtype=np.float64)[None, :]
    ee = np.asarray(e, dtype=np.float64)[:, None]
    sg = np.asarray(sigma_px, dtype=np.float64).reshape(-1, 1)  # (1, 1) or (E, 1)
    m = (s - ee) / sg  # (E, n), in σ units
    step = _cdf(m)
    if exact:
        if sg.size == 1:
            sq = _sqrt_blur_quadrature(s, ee, float(sg[0, 0]))
        else:
            sq = np.concatenate(
                [
                    _sqrt_blur_quadrature(s, ee[i : i + 1], float(sg[i, 0]))
                    for i in range(ee.shape[0])
                ]
            )
    else:
        sq = sqrt_blur(s, ee, sg)
    cols = [np.ones_like(step), step, sq]
    if ramp:
        cols.append(sg * (m * _cdf(-m) - _phi(m)))  # ∫ N(s − u; σ) (u − e) 1[u<e] du
    out: F64 = np.stack(cols, axis=2)
    return out


@dataclass(frozen=True)
class ModelEdges:
    """Per-ray edge radii from :func:`model_edges`.

    ``radius_px``: (R,) edge radius along each ray from the profile centre, with the 2-D
    blur's curvature shift added back (NaN where not located); ``ok``: (R,) located with
    the minimum inside the searched range; ``rms``: (R,) RMS model residual (profile
    units); ``sigma_px``: the blur σ used (fitted over all rays).
    """

    radius_px: F64
    ok: npt.NDArray[np.bool_]
    rms: F64
    sigma_px: float


_GEMM_SINGLE_THREAD_MNK = 200_000
"""Size (M·N·K) under which OpenBLAS multiplies on the calling thread: products are
split to stay below it (its worker threads cost far more than these small products on a
busy machine)."""


def _matmul(a: F64, b: F64) -> F64:
    """a (M, K) @ b (K, N), in column blocks small enough for a single-threaded GEMM."""
    m, k = a.shape
    n = b.shape[1]
    cols = max(1, int(_GEMM_SINGLE_THREAD_MNK // max(m * k, 1)))
    if cols >= n:
        return np.asarray(a @ b, dtype=np.float64)
    if cols < 8:  # a tall a: split its rows instead
        rows = max(1, int(_GEMM_SINGLE_THREAD_MNK // max(k * n, 1)))
        return np.concatenate([a[i : i + rows] @ b for i in range(0, m, rows)], axis=0)
    return np.concatenate([a @ b[:, j : j + cols] for j in range(0, n, cols)], axis=1)


def _orthonormal(basis: F64) -> F64:
    """Orthonormal columns spanning each (n, k) basis of (E, n, k): modified Gram–Schmidt,
    elementwise (no LAPACK / BLAS calls: their threads cost more than these small
    products on a busy machine). Returns (E, n, k)."""
    q = np.array(basis, dtype=np.float64, copy=True)
    for j in range(q.shape[2]):
        for i in range(j):
            q[:, :, j] -= np.sum(q[:, :, i] * q[:, :, j], axis=1)[:, None] * q[:, :, i]
        norm = np.sqrt(np.sum(q[:, :, j] ** 2, axis=1))
        q[:, :, j] /= np.maximum(norm, 1e-12)[:, None]
    return q


def _residuals(y: F64, basis: F64) -> F64:
    """‖(I − P_e) y‖² for every profile and candidate: y (R, C, n), basis (E, n, k) ->
    (R, E), summed over the C channels."""
    q = _orthonormal(basis)
    e_n, n, k = q.shape
    flat = y.reshape(-1, n)  # (R·C, n)
    proj = _matmul(flat, q.transpose(1, 0, 2).reshape(n, e_n * k))  # (R·C, E·k)
    p2 = np.sum(proj.reshape(flat.shape[0], e_n, k) ** 2, axis=2)
    res = np.sum(flat * flat, axis=1)[:, None] - p2
    out: F64 = res.reshape(y.shape[0], y.shape[1], e_n).sum(axis=1)
    return out


def _residuals_rim(y: F64, s: F64, e: F64, sg: F64) -> F64:
    """‖(I − P) y‖² on the basis (1, Φ((s − e)/σ), √ term) of every candidate (e, σ) pair:
    y (R, n) profiles at radii s (n,) px, e and sg (K,) px -> (R, K).

    The same numbers as :func:`_residuals` on :func:`edge_model_basis` (Gram–Schmidt
    written out for these three columns, the first constant), in a few whole-array
    operations and one product.
    """
    ee, gg = e[:, None], sg[:, None]
    m = (s[None, :] - ee) / gg  # (K, n)
    q = gg / ee
    c1 = _cdf(m)
    if float(np.min(m)) < _TAB_M0 or float(np.max(q)) > _TAB_Q_MAX:
        c2 = sqrt_blur(s[None, :], ee, gg)
    else:
        c2 = _sqrt_blur_table(m, q)
    c1 -= c1.mean(axis=1)[:, None]
    c1 /= np.maximum(np.sqrt(np.einsum("ij,ij->i", c1, c1)), 1e-12)[:, None]
    c2 -= c2.mean(axis=1)[:, None]
    c2 -= np.einsum("ij,ij->i", c1, c2)[:, None] * c1
    c2 /= np.maximum(np.sqrt(np.einsum("ij,ij->i", c2, c2)), 1e-12)[:, None]
    yc = y - y.mean(axis=1)[:, None]  # the constant column's projection
    k = e.size
    proj = _matmul(yc, np.concatenate([c1, c2], axis=0).T)  # (R, 2K)
    proj *= proj
    out: F64 = np.einsum("ij,ij->i", yc, yc)[:, None] - proj[:, :k] - proj[:, k:]
    return out


def parabola_min(res: F64, e: F64) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
    """Per-row minimum of res (R, E) over the grid e (E,), refined by a parabola:
    (location (R,), value (R,), interior (R,))."""
    rows = np.arange(res.shape[0])
    k = np.argmin(res, axis=1)
    interior = (k > 0) & (k < e.size - 1)
    kc = np.clip(k, 1, e.size - 2)
    a, b, c = res[rows, kc - 1], res[rows, kc], res[rows, kc + 1]
    den = a - 2 * b + c
    delta = np.where(den > 1e-12, 0.5 * (a - c) / np.where(den > 1e-12, den, 1.0), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    step = e[1] - e[0]
    loc = e[kc] + delta * step
    val = np.maximum(b - 0.25 * (a - c) * delta, 0.0)
    return loc, val, interior


def sample_rays(image: F32, cx: float, cy: float, phi: F64, radii: F64) -> F64:
    """Bilinear samples of ``image`` ((H, W) or (H, W, C) float32) along rays from (cx, cy)
    at angles ``phi`` (R,) rad and ``radii`` (n,) px: (R, n, C) float64."""
    import cv2

    xs = (cx + np.cos(phi)[:, None] * radii[None, :]).astype(np.float32)
    ys = (cy + np.sin(phi)[:, None] * radii[None, :]).astype(np.float32)
    vals = np.asarray(
        cv2.remap(image, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
        dtype=np.float64,
    )
    if vals.ndim == 2:
        vals = vals[:, :, None]
    return vals


def model_edges(
    profiles: F64,
    radii: F64,
    r0: float,
    *,
    sigma0_px: float = 1.0,
    sigma_widths: tuple[float, ...] = (0.15, 0.03),
    search_px: float = 1.5,
    e_step_px: float = 0.1,
    fine_step_px: float = 0.05,
    curvature: bool = True,
    ramp: bool = False,
    sigma_rays: int = 40,
    exact: bool = False,
) -> ModelEdges:
    """Locate the edge on each radial profile by fitting the blurred edge model.

    ``profiles``: (R, n) or (R, n, C) samples (grey levels) at ``radii`` (n,) px from the
    centre, all rays sampled at the same radii; ``r0``: the expected edge radius (px).
    Candidate edges e ∈ r0 ± ``search_px`` share one basis per σ (:func:`edge_model_basis`,
    with the inside ramp when ``ramp``); each ray's residual ‖(I − P_e) y‖² is computed
    for every e at once. The blur σ (px, shared by all rays) minimises the sum, over the
    best 80 % of ``sigma_rays`` rays spread round the ball, of each ray's best residual
    (e in steps of ``e_step_px``): for each w of ``sigma_widths``, a parabola through
    σ(1 − w), σ, σ(1 + w) from σ = σ0 (moved to the lower end while an end is lowest, at
    most 4 times), its vertex the next σ.
    With that σ the edges are located in steps of ``fine_step_px`` (over the span of the
    σ rays' coarse minima ± 3 coarse steps; a ray whose minimum falls outside is not
    located), each minimum refined by a parabola. Colour profiles (C > 1) are
    first projected, per ray, on the colour step across the edge (outside − inside
    mean): the model is linear, so the projection is the same model with the full
    contrast in one channel.
    ``curvature``: add back the inward shift σ²/(2e) of a curved edge under a 2-D blur
    (the model is 1-D; to first order, the 2-D blur of a radial profile is the 1-D blur
    read σ²/(2s) further out).
    ``exact``: integrate the √ term by quadrature for every basis (the reference the
    tabulated one is tested against; several times slower).
    """
    y = np.asarray(profiles, dtype=np.float64)
    s = np.asarray(radii, dtype=np.float64)
    if y.ndim == 3 and y.shape[2] > 1:
        # colour: each ray's profile projected on its own colour step (outside − inside),
        # which keeps the model (it is linear) and the full contrast in one channel
        n_side = max(2, int(np.count_nonzero(s < r0 - 2.0 * sigma0_px)))
        inside = y[:, :n_side].mean(axis=1)
        outside = y[:, -n_side:].mean(axis=1)
        d = outside - inside
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        y = np.sum(y * d[:, None, :], axis=2)
    y = y.reshape(y.shape[0], 1, -1)  # (R, 1, n)
    n_rays = y.shape[0]
    e = r0 + np.arange(-search_px, search_px + 0.5 * e_step_px, e_step_px)
    e = e[e > 1.0]
    # σ is found on at most ``sigma_rays`` rays spread round the ball (it is shared)
    sub = np.unique(np.linspace(0, n_rays - 1, min(n_rays, sigma_rays)).round().astype(int))
    keep = max(1, int(0.8 * sub.size))
    cache: dict[float, tuple[float, F64]] = {}
    y_sub = y[sub]

    def residuals(yy: F64, ev: F64, sv: list[float]) -> F64:
        """(R, len(sv)·E) residuals of profiles yy (R, 1, n) for every σ of sv × e of ev."""
        if exact or ramp:
            return np.concatenate(
                [
                    _residuals(yy, edge_model_basis(s, ev[i : i + 24], v, ramp=ramp, exact=exact))
                    for v in sv
                    for i in range(0, ev.size, 24)  # in blocks: small temporaries stay in cache
                ],
                axis=1,
            )
        return _residuals_rim(yy[:, 0], s, np.tile(ev, len(sv)), np.repeat(sv, ev.size))

    def totals(sv: list[float]) -> list[float]:
        new = [v for v in dict.fromkeys(sv) if v not in cache]
        if new:  # the σ of a bracket in one go
            res_all = residuals(y_sub, e, new).reshape(y_sub.shape[0], len(new), e.size)
            best = np.sort(np.min(res_all, axis=2), axis=0)[:keep]  # (keep, len(new))
            tot = np.sum(best, axis=0)
            for i, v in enumerate(new):
                cache[v] = (float(tot[i]), res_all[:, i])
        return [cache[v][0] for v in sv]

    # σ: parabolas through (v(1 − w), v, v(1 + w)); walk downhill while an end is lowest,
    # then narrow w (the total is not quite a parabola in σ over a wide bracket)
    sg = float(sigma0_px)
    sig = [sg]
    for w in sigma_widths:
        for _ in range(4):
            sig = [sg * (1.0 - w), sg, sg * (1.0 + w)]
            t = totals(sig)
            j = int(np.argmin(t))
            if j == 1 or sig[0] < 0.3:
                break
            sg = sig[j]
        if j == 1:
            # the parabola through the three (equally spaced) points, in units of sg
            c2 = (t[0] - 2.0 * t[1] + t[2]) / (2.0 * w * w)
            if c2 > 0:
                c1 = (t[2] - t[0]) / (2.0 * w) - 2.0 * c2
                sg = float(np.clip(-c1 / (2 * c2), 1.0 - w, 1.0 + w)) * sg
    # the fine grid (the residual is not quite a parabola in e over a coarse step) spans
    # the coarse minima of the σ rays, which go round the ball, with a margin
    near = min(sig, key=lambda v: abs(v - sg))
    loc_s, _v, ok_s = parabola_min(cache[near][1], e)
    if np.any(ok_s):
        lo = max(float(np.min(loc_s[ok_s])) - 3 * e_step_px, float(e[0]))
        hi = min(float(np.max(loc_s[ok_s])) + 3 * e_step_px, float(e[-1]))
    else:
        lo, hi = float(e[0]), float(e[-1])
    ef = np.arange(lo, hi + 0.5 * fine_step_px, fine_step_px)
    res_f = residuals(y, ef, [sg])
    loc, val, ok = parabola_min(res_f, ef)
    rad = loc
    if curvature:
        rad = rad + sg * sg / (2.0 * np.maximum(rad, 1.0))
    rad = np.where(ok, rad, np.nan)
    rms = np.sqrt(val / s.size)
    return ModelEdges(radius_px=rad, ok=ok, rms=rms, sigma_px=sg)


LUMA_FROM_RGB = np.array([0.299, 0.587, 0.114])
"""The luma row of the JPEG (JFIF) colour transform, Y = 0.299 R + 0.587 G + 0.114 B."""


def luma_model_edges(profiles: F64, radii: F64, r0: float, **kwargs: float | bool) -> ModelEdges:
    """:func:`model_edges` on the luma of colour profiles ((R, n, 3) RGB samples at
    ``radii`` (n,) px; the other arguments are :func:`model_edges`').

    JPEG and video codecs store colour as luma at full resolution and chroma at half
    (4:2:0: 2×2 blocks averaged, interpolated back on decoding). The chroma edge is then
    blurred about twice as much as the luma edge and displaced by a fraction of a pixel
    that depends on where the edge falls in the 2×2 grid and on the codec's chroma
    siting (OpenCV's q90 round trip moves a chroma step by −0.12 … +0.04 px, more along
    y; the luma step by at most 0.02 px): a model with one blur for all channels, or chroma fitted
    alone, reads the rim 0.04-0.07 px out on average. Luma carries the edge exactly; a
    ray whose luma step is too weak to be located (an orange ball on a grey of its
    luma) is left out."""
    y = np.asarray(profiles, dtype=np.float64) @ LUMA_FROM_RGB
    return model_edges(y, np.asarray(radii, dtype=np.float64), r0, **kwargs)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- shaded rim


@dataclass(frozen=True)
class RimShading:
    """The shading of a matte sphere lit by one distant light, fitted over the whole ball.

    In the orthographic limit a point of the disc at radius ρ (in units of the rim's) and
    angle φ has the normal (ρ cos φ, ρ sin φ, √(1 − ρ²)) (image x, y; towards the camera),
    so its brightness is

        I(ρ, φ) = ambient + gain · max(0, ρ·(lx cos φ + ly sin φ) + lz·√(1 − ρ²))

    with ``light`` = (lx, ly, lz) the unit direction towards the light (image x, y, towards
    the camera). One light and one albedo for every ray: a limb-darkened emitter is the
    light at the camera (lz = 1), a flat disc ``gain`` 0. ``rms``: RMS residual of the fit
    (grey levels).
    """

    ambient: float
    gain: float
    light: tuple[float, float, float]
    rms: float

    def lambert(self, rho: F64, phi: F64) -> F64:
        """max(0, n · L) at radii ``rho`` (rim = 1) and angles ``phi`` (rad), broadcast."""
        lx, ly, lz = self.light
        a = lx * np.cos(phi) + ly * np.sin(phi)
        out: F64 = np.maximum(0.0, rho * a + lz * np.sqrt(np.clip(1.0 - rho * rho, 0.0, None)))
        return out


SHADING_RHO = (0.5, 0.92)
"""Radii (in rim radii) inside the ball whose samples fit :class:`RimShading` (inside the
specular highlight of a light near the camera's side, outside the blurred rim)."""


def fit_rim_shading(samples: F64, rho: F64, phi: F64) -> RimShading | None:
    """:class:`RimShading` fitted to ``samples`` (R, m) grey levels at radii ``rho`` (m,)
    (rim = 1) on rays at angles ``phi`` (R,) rad.

    (ambient, gain) are linear, the light's azimuth and elevation are searched on a grid
    (20°, elevations −30° … 90°), then refined by five rounds of a 3 × 3 grid of halving
    steps from 10°, the fit reweighted (Huber, 1.345 robust σ) after the first: a
    highlight or an occluder's pixels weigh less. ``None`` with fewer than 24 finite
    samples.
    """
    y = np.asarray(samples, dtype=np.float64)
    rr = np.broadcast_to(np.asarray(rho, dtype=np.float64)[None, :], y.shape)
    pp = np.broadcast_to(np.asarray(phi, dtype=np.float64)[:, None], y.shape)
    ok = np.isfinite(y)
    if np.count_nonzero(ok) < 24:
        return None
    yv, rv, pv = y[ok], rr[ok], pp[ok]
    cos_p, sin_p = np.cos(pv), np.sin(pv)
    sq = np.sqrt(np.clip(1.0 - rv * rv, 0.0, None))
    w = np.ones_like(yv)

    def solve(az: F64, el: F64) -> tuple[F64, F64, F64]:
        """(cost, ambient, gain) for each (az, el) pair (K,), gain ≥ 0."""
        ce = np.cos(el)[:, None]
        lam = np.maximum(
            0.0,
            rv[None, :] * ce * (np.cos(az)[:, None] * cos_p + np.sin(az)[:, None] * sin_p)
            + np.sin(el)[:, None] * sq[None, :],
        )
        sw = w.sum()
        m_l = (lam * w).sum(axis=1) / sw
        m_y = float((yv * w).sum() / sw)
        dl = lam - m_l[:, None]
        var_l = (dl * dl * w).sum(axis=1)
        cov = (dl * (yv - m_y) * w).sum(axis=1)
        gain = np.where(var_l > 1e-12, cov / np.maximum(var_l, 1e-12), 0.0)
        gain = np.maximum(gain, 0.0)
        amb = m_y - gain * m_l
        res = yv[None, :] - amb[:, None] - gain[:, None] * lam
        cost: F64 = (res * res * w).sum(axis=1)
        return cost, amb, gain

    az_g, el_g = np.meshgrid(
        np.deg2rad(np.arange(-180.0, 180.0, 20.0)), np.deg2rad(np.arange(-30.0, 90.1, 20.0))
    )
    az_v, el_v = az_g.ravel(), el_g.ravel()
    cost, _amb, _gain = solve(az_v, el_v)
    k = int(np.argmin(cost))
    az, el = float(az_v[k]), float(el_v[k])
    step = math.radians(10.0)
    for it in range(5):
        if it == 1:  # Huber weights from the first fit's residuals
            _c, a1, g1 = solve(np.array([az]), np.array([el]))
            lx = math.cos(el) * math.cos(az)
            ly = math.cos(el) * math.sin(az)
            res = (
                yv
                - a1[0]
                - g1[0] * np.maximum(0.0, rv * (lx * cos_p + ly * sin_p) + math.sin(el) * sq)
            )
            scale = max(1.4826 * float(np.median(np.abs(res - np.median(res)))), 1e-6)
            ar = np.abs(res) / (1.345 * scale)
            w = np.where(ar > 1.0, 1.0 / np.maximum(ar, 1e-12), 1.0)
        da, de = np.meshgrid(np.arange(-1, 2) * step, np.arange(-1, 2) * step)
        az_c = az + da.ravel()
        el_c = np.clip(el + de.ravel(), -0.5 * math.pi, 0.5 * math.pi)
        cost, _amb, _gain = solve(az_c, el_c)
        k = int(np.argmin(cost))
        az, el = float(az_c[k]), float(el_c[k])
        step *= 0.5
    cost, amb, gain = solve(np.array([az]), np.array([el]))
    ce = math.cos(el)
    return RimShading(
        ambient=float(amb[0]),
        gain=float(gain[0]),
        light=(ce * math.cos(az), ce * math.sin(az), math.sin(el)),
        rms=float(math.sqrt(cost[0] / max(float(w.sum()), 1.0))),
    )


_SHADE_STEP_PX = 0.08
"""Step (px) of the fine grid on which a ray's shading inside the rim is blurred."""


def shaded_model_edges(
    profiles: F64,
    radii: F64,
    r0: float,
    phi: F64,
    shading: RimShading,
    *,
    sigma0_px: float = 1.0,
    sigma_widths: tuple[float, ...] = (0.15, 0.03),
    search_px: float = 1.5,
    e_step_px: float = 0.1,
    fine_step_px: float = 0.05,
    curvature: bool = True,
    sigma_rays: int = 40,
) -> ModelEdges:
    """Locate the edge on each radial profile with the whole ball's shading known.

    ``profiles``: (R, n) grey levels at ``radii`` (n,) px from the circle's centre on rays
    at angles ``phi`` (R,) rad; ``r0``: the expected edge radius (px); ``shading``: the
    ball's :class:`RimShading` (:func:`fit_rim_shading`). The unblurred profile of ray φ
    with its edge at e is the background level B outside (s > e) and, inside,
    A + S(s), S(s) = gain·(λ(s/e, φ) − λ(1, φ)), λ = max(0, n · L) (the shading relative
    to its value at the rim, so S is continuous at e): A and B are each ray's own, the
    shape S is the one fitted over all rays. Blurred by a Gaussian of σ (S on a fine grid
    of ``_SHADE_STEP_PX``, the step Φ((s − e)/σ) exact), ‖(I − P_e)(y − blur S)‖² with P_e
    the projection on (1, Φ) is each candidate's residual. σ (shared), the candidate grid,
    the fine search, the parabolic refinement and ``curvature`` are :func:`model_edges`'.
    """
    y = np.asarray(profiles, dtype=np.float64)
    s = np.asarray(radii, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    n_rays = y.shape[0]
    e = r0 + np.arange(-search_px, search_px + 0.5 * e_step_px, e_step_px)
    e = e[e > 1.0]
    h = _SHADE_STEP_PX
    lx, ly, lz = shading.light
    a_ray = lx * np.cos(phi) + ly * np.sin(phi)  # (R,) the light's component along each ray
    lam_rim = np.maximum(a_ray, 0.0)  # λ at the rim

    # the fine grid: from 6 σ0 inside the first sample (the blur's reach over the σ the
    # search can reach) to the outermost candidate edge (S is 0 outside the edge)
    u = np.arange(float(s[0]) - 6.0 * sigma0_px, float(e[-1]) + h, h)

    def shapes(rows: npt.NDArray[np.intp], ev: F64) -> F64:
        """(len(rows), E, F) the unblurred S of the rays ``rows`` for each candidate
        edge of ``ev`` on the fine grid (0 outside the edge)."""
        rho = u[None, :] / ev[:, None]  # (E, F)
        inside = rho < 1.0
        sq = lz * np.sqrt(np.where(inside, 1.0 - rho * rho, 0.0))
        shape = a_ray[rows][:, None, None] * rho[None, :, :]
        shape += sq[None, :, :]
        np.maximum(shape, 0.0, out=shape)
        shape -= lam_rim[rows][:, None, None]
        shape *= np.where(inside, shading.gain, 0.0)[None, :, :]
        return shape

    def residuals(rows: npt.NDArray[np.intp], shape: F64, ev: F64, sg: float) -> F64:
        """(len(rows), E) residuals of the profiles ``rows`` (their ``shapes``) for the
        candidate edges ``ev`` at blur σ = ``sg``."""
        ker = np.exp(-0.5 * ((s[:, None] - u[None, :]) / sg) ** 2)
        ker *= h / (sg * math.sqrt(2 * math.pi))
        ker[:, 0] *= 0.5  # trapezoid ends
        ker[:, -1] *= 0.5
        t = _matmul(shape.reshape(-1, u.size), ker.T).reshape(rows.size, ev.size, s.size)
        z = y[rows][:, None, :] - t  # (R', E, n)
        step = _cdf((s[None, :] - ev[:, None]) / sg)  # (E, n)
        step = step - step.mean(axis=1)[:, None]
        step /= np.maximum(np.linalg.norm(step, axis=1), 1e-12)[:, None]
        zc = z - z.mean(axis=2)[:, :, None]
        proj = np.einsum("ren,en->re", zc, step)
        out: F64 = np.einsum("ren,ren->re", zc, zc) - proj * proj
        return out

    sub = np.unique(np.linspace(0, n_rays - 1, min(n_rays, sigma_rays)).round().astype(int))
    keep = max(1, int(0.8 * sub.size))
    cache: dict[float, tuple[float, F64]] = {}
    sub_shape = shapes(sub, e)

    def total(v: float) -> float:
        """The total residual of the best 80 % of the σ rays at blur σ = v."""
        if v not in cache:
            res = residuals(sub, sub_shape, e, v)
            cache[v] = (float(np.sum(np.sort(np.min(res, axis=1))[:keep])), res)
        return cache[v][0]

    sg = float(sigma0_px)
    sig = [sg]
    j = 1
    t: list[float] = []
    for w in sigma_widths:
        for _ in range(4):
            sig = [sg * (1.0 - w), sg, sg * (1.0 + w)]
            t = [total(v) for v in sig]
            j = int(np.argmin(t))
            if j == 1 or sig[0] < 0.3:
                break
            sg = sig[j]
        if j == 1:
            c2 = (t[0] - 2.0 * t[1] + t[2]) / (2.0 * w * w)
            if c2 > 0:
                c1 = (t[2] - t[0]) / (2.0 * w) - 2.0 * c2
                sg = float(np.clip(-c1 / (2 * c2), 1.0 - w, 1.0 + w)) * sg
    near = min(sig, key=lambda v: abs(v - sg))
    total(near)  # (no σ search: the start's)
    loc_s, _v, ok_s = parabola_min(cache[near][1], e)
    if np.any(ok_s):
        lo = max(float(np.min(loc_s[ok_s])) - 3 * e_step_px, float(e[0]))
        hi = min(float(np.max(loc_s[ok_s])) + 3 * e_step_px, float(e[-1]))
    else:
        lo, hi = float(e[0]), float(e[-1])
    ef = np.arange(lo, hi + 0.5 * fine_step_px, fine_step_px)
    every = np.arange(n_rays)
    res_f = residuals(every, shapes(every, ef), ef, sg)
    loc, val, ok = parabola_min(res_f, ef)
    rad = loc
    if curvature:
        rad = rad + sg * sg / (2.0 * np.maximum(rad, 1.0))
    rad = np.where(ok, rad, np.nan)
    rms = np.sqrt(val / s.size)
    return ModelEdges(radius_px=rad, ok=ok, rms=rms, sigma_px=sg)
