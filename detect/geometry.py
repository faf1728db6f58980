"""Pure geometry of a sphere seen by a camera: rays, cone fit, sphere fit, covariances.

No I/O. Sensor frames are OpenCV optical frames (x right, y down, z forward), metres.

* :func:`pixels_to_rays` undistorts pixels with the sensor's model and returns unit rays.
* :func:`fit_cone` solves rᵢ·w = 1 in least squares: the silhouette rays of a sphere form a
  right circular cone with axis a = w/|w| and half-angle α = arccos(1/|w|); the centre of a
  sphere of radius R is (R / sin α)·a. Exact on exact silhouette rays.
* :func:`fit_sphere_known_radius` fits a sphere of known radius to back-projected depth
  points (RANSAC on 3-point samples, then Gauss-Newton least squares on the inliers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.errors import DetectError
from ballcal.schemas.rig import DistortionModel, SensorSpec

F64 = npt.NDArray[np.float64]


def pixels_to_normalized(sensor: SensorSpec, pts_px: F64) -> F64:
    """(N, 2) distorted pixels -> (N, 2) undistorted normalized image coordinates (x/z, y/z).

    Uses ``cv2.undistortPoints`` iterated to convergence (plumb_bob, rational_polynomial) or
    ``cv2.fisheye.undistortPoints`` (equidistant); K⁻¹ alone for ``none``.
    """
    pts = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
    k = sensor.camera_matrix
    model = sensor.distortion_model
    d = sensor.distortion_coefficients
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if model is DistortionModel.NONE or not np.any(d):
        x = (pts[:, 0] - k[0, 2] - k[0, 1] * (pts[:, 1] - k[1, 2]) / k[1, 1]) / k[0, 0]
        y = (pts[:, 1] - k[1, 2]) / k[1, 1]
        return np.stack([x, y], axis=1)
    import cv2

    src = pts.reshape(-1, 1, 2)
    if model is DistortionModel.EQUIDISTANT:
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-12)
        out = cv2.fisheye.undistortPoints(src, k, d.reshape(4, 1), criteria=crit)
    else:
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        out = cv2.undistortPoints(src, k, d, criteria=crit)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def pixels_to_rays(sensor: SensorSpec, pts_px: F64) -> F64:
    """(N, 2) distorted pixels -> (N, 3) unit rays in the sensor frame."""
    xy = pixels_to_normalized(sensor, pts_px)
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    norms: F64 = np.linalg.norm(rays, axis=1, keepdims=True)
    return rays / norms


def project_points(sensor: SensorSpec, pts_m: F64) -> F64:
    """(N, 3) points in the sensor frame (z > 0) -> (N, 2) distorted pixels (cv2.projectPoints)."""
    import cv2

    p = np.asarray(pts_m, dtype=np.float64).reshape(-1, 1, 3)
    zero = np.zeros(3)
    d = sensor.distortion_coefficients
    if sensor.distortion_model is DistortionModel.EQUIDISTANT:
        out, _ = cv2.fisheye.projectPoints(p, zero, zero, sensor.camera_matrix, d.reshape(4, 1))
    else:
        out, _ = cv2.projectPoints(p, zero, zero, sensor.camera_matrix, d if d.size else None)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class ConeFit:
    """Result of :func:`fit_cone`.

    ``w``: (3,) solution of rᵢ·w = 1; ``axis``: unit cone axis; ``half_angle_rad``: α;
    ``residual_rad``: (N,) angular residual of each ray (angle to axis minus α), radians;
    ``cov_w``: (3, 3) covariance of w from the least-squares fit.
    """

    w: F64
    axis: F64
    half_angle_rad: float
    residual_rad: F64
    cov_w: F64

    def centre_m(self, radius_m: float) -> F64:
        """(3,) centre of a sphere of ``radius_m`` tangent to the cone, sensor frame, metres."""
        return (radius_m / math.sin(self.half_angle_rad)) * self.axis

    def centre_covariance_m2(self, radius_m: float) -> F64:
        """(3, 3) covariance of :meth:`centre_m` in m², propagated from ``cov_w``.

        c(w) = R·w / sqrt(|w|² − 1); J = R·(I/s − w·wᵀ/s³), s = sqrt(|w|² − 1). The result
        is elongated along the viewing ray (depth is far less certain than direction).
        """
        w = self.w
        s = math.sqrt(max(float(w @ w) - 1.0, 1e-300))
        jac = radius_m * (np.eye(3) / s - np.outer(w, w) / s**3)
        cov: F64 = jac @ self.cov_w @ jac.T
        return 0.5 * (cov + cov.T)


def det3(m: F64) -> F64:
    """(I,) determinants of (I, 3, 3) matrices, the triple product of their rows (what
    ``np.linalg.det`` gives to rounding, without its LU factorisation per matrix)."""
    a, b, c = m[:, 0], m[:, 1], m[:, 2]
    out: F64 = (
        a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
        - a[:, 1] * (b[:, 0] * c[:, 2] - b[:, 2] * c[:, 0])
        + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    )
    return out


def three_smallest(u: F64) -> npt.NDArray[np.intp]:
    """(I, 3) the column indices of the three smallest values of each row of (I, N)
    ``u`` (N ≥ 3; overwritten), smallest first: the set that
    ``np.argpartition(u, 3, axis=1)[:, :3]`` holds for distinct values, by three row-wise
    minima instead of a partial sort of every row (RANSAC's 3-point samples: the same
    samples; only the order of a sample's points, which changes a hypothesis by rounding,
    may differ from argpartition's)."""
    rows = np.arange(u.shape[0])
    out = np.empty((u.shape[0], 3), dtype=np.intp)
    for j in range(3):
        k = np.argmin(u, axis=1)
        out[:, j] = k
        u[rows, k] = np.inf
    return out


def solve_cone(rays: F64) -> F64:
    """(3,) least-squares w of rᵢ·w = 1 for (N, 3) unit rays (N ≥ 3)."""
    w, *_ = np.linalg.lstsq(rays, np.ones(rays.shape[0]), rcond=None)
    return np.asarray(w, dtype=np.float64)


def cone_angles(rays: F64, w: F64) -> tuple[F64, float]:
    """Angular residuals (N,) of rays to the cone of ``w`` and its half-angle α (radians)."""
    nw = float(np.linalg.norm(w))
    if nw <= 1.0:
        raise DetectError(f"degenerate cone: |w| = {nw:.6g} <= 1 (rays do not form a cone)")
    axis = w / nw
    alpha = math.acos(1.0 / nw)
    theta = np.arccos(np.clip(rays @ axis, -1.0, 1.0))
    return theta - alpha, alpha


def fit_cone(rays: F64, *, sigma_floor_rad: float = 0.0) -> ConeFit:
    """Least-squares cone fit of (N, 3) unit silhouette rays (N ≥ 3): rᵢ·w = 1.

    ``sigma_floor_rad``: lower bound on the per-ray angular noise used for ``cov_w`` (so a
    fit on perfect points still reports a usable covariance).
    """
    r = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    n = r.shape[0]
    if n < 3:
        raise DetectError(f"cone fit needs at least 3 silhouette rays, got {n}")
    w = solve_cone(r)
    res, alpha = cone_angles(r, w)
    nw = float(np.linalg.norm(w))
    # algebraic residual of r·w = 1 for an angular error δθ is ≈ |w|·sin α·δθ
    dof = max(n - 3, 1)
    sigma_ang = max(math.sqrt(float(res @ res) / dof), sigma_floor_rad)
    sigma_alg = nw * math.sin(alpha) * sigma_ang
    ata = r.T @ r
    try:
        cov_w: F64 = np.asarray(sigma_alg**2 * np.linalg.inv(ata), dtype=np.float64)
    except np.linalg.LinAlgError as exc:
        raise DetectError("degenerate cone: silhouette rays are collinear") from exc
    return ConeFit(w=w, axis=w / nw, half_angle_rad=alpha, residual_rad=res, cov_w=cov_w)


def refit_cone(
    rays: F64,
    inliers: npt.NDArray[np.bool_],
    *,
    threshold_rad: float,
    sigma_floor_rad: float,
    min_inliers: float,
) -> tuple[ConeFit, npt.NDArray[np.bool_]] | None:
    """Refit a cone from a verified cone's (N,) inliers on new (N, 3) unit rays, no RANSAC.

    The inliers are re-thresholded twice at ``threshold_rad`` (radians) about each fit; the
    last fit is on the last inlier set, which is returned with it. None when fewer than
    ``min_inliers`` rays remain or the rays do not form a cone.
    """
    inl = inliers
    try:
        for it in range(3):
            if inl.sum() < min_inliers:
                return None
            cone = fit_cone(rays[inl], sigma_floor_rad=sigma_floor_rad)
            if it < 2:
                inl = np.abs(cone_angles(rays, cone.w)[0]) < threshold_rad
    except DetectError:
        return None
    return cone, inl


def ransac_cone(
    rays: F64,
    *,
    threshold_rad: float,
    iterations: int = 64,
    rng: np.random.Generator,
    sigma_floor_rad: float = 0.0,
) -> tuple[ConeFit, npt.NDArray[np.bool_]]:
    """RANSAC (3-ray samples) then least squares on the inliers, refit twice.

    Returns the final fit and the (N,) inlier mask. ``threshold_rad``: inlier angular
    distance to the cone surface.
    """
    r = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    n = r.shape[0]
    if n < 3:
        raise DetectError(f"cone fit needs at least 3 silhouette rays, got {n}")
    best_mask = np.ones(n, dtype=bool)
    best_count = -1
    if n > 6:
        idx = three_smallest(rng.random((iterations, n)))
        samples = r[idx]  # (I, 3, 3)
        ones = np.ones((iterations, 3, 1))
        dets = det3(samples)
        ok = np.abs(dets) > 1e-12
        if np.any(ok):
            ws = np.linalg.solve(samples[ok], ones[ok])[:, :, 0]  # (I', 3)
            nws = np.linalg.norm(ws, axis=1)
            good = nws > 1.0 + 1e-12
            ws, nws = ws[good], nws[good]
            if ws.shape[0]:
                axes = ws / nws[:, None]
                alphas = np.arccos(1.0 / nws)
                theta = np.arccos(np.clip(r @ axes.T, -1.0, 1.0))  # (N, I')
                inl = np.abs(theta - alphas[None, :]) < threshold_rad
                counts = inl.sum(axis=0)
                k = int(np.argmax(counts))
                best_count = int(counts[k])
                best_mask = inl[:, k]
    if best_count < 3:
        best_mask = np.ones(n, dtype=bool)
    fit = fit_cone(r[best_mask], sigma_floor_rad=sigma_floor_rad)
    for _ in range(2):
        res, _alpha = cone_angles(r, fit.w)
        mask = np.abs(res) < threshold_rad
        if mask.sum() < 3:
            break
        best_mask = mask
        fit = fit_cone(r[mask], sigma_floor_rad=sigma_floor_rad)
    return fit, best_mask


# --------------------------------------------------------------------------- sphere


@dataclass(frozen=True)
class SphereFit:
    """Result of :func:`fit_sphere_known_radius`.

    ``centre_m``: (3,) sensor frame, metres; ``residual_m``: (N,) |pᵢ − c| − R of all points;
    ``inliers``: (N,) mask; ``cov_m2``: (3, 3) covariance of the centre, m².
    """

    centre_m: F64
    residual_m: F64
    inliers: npt.NDArray[np.bool_]
    cov_m2: F64

    @property
    def rms_m(self) -> float:
        """RMS residual of the inliers, metres."""
        r = self.residual_m[self.inliers]
        return float(np.sqrt(np.mean(r * r))) if r.size else math.inf


def _sphere_from_three(p: F64, radius_m: float) -> F64 | None:
    """Centre of the radius-R sphere through 3 points (3, 3) that lies farther from the origin."""
    a, b, c = p
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    nn = float(n @ n)
    if nn < 1e-18:
        return None
    # circumcentre of the triangle
    cc = a + (np.cross(n, ab) * float(ac @ ac) + np.cross(ac, n) * float(ab @ ab)) / (2.0 * nn)
    rho2 = float((cc - a) @ (cc - a))
    h2 = radius_m * radius_m - rho2
    if h2 < 0:
        return None
    nhat = n / math.sqrt(nn)
    h = math.sqrt(h2)
    c1, c2 = cc + h * nhat, cc - h * nhat
    out: F64 = c1 if float(c1 @ c1) > float(c2 @ c2) else c2
    return out


def _cross(a: F64, b: F64) -> F64:
    """(N, 3) row-wise cross products of (N, 3) arrays: ``np.cross``'s operations, without
    its per-call overhead."""
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _spheres_from_triples(tri: F64, radius_m: float) -> F64:
    """Vectorised :func:`_sphere_from_three` for (I, 3, 3) triples: (I', 3) valid centres."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    nrm = _cross(ab, ac)
    nn = np.einsum("ij,ij->i", nrm, nrm)
    ok = nn > 1e-18
    nn_safe = np.where(ok, nn, 1.0)
    cc = a + (
        _cross(nrm, ab) * np.einsum("ij,ij->i", ac, ac)[:, None]
        + _cross(ac, nrm) * np.einsum("ij,ij->i", ab, ab)[:, None]
    ) / (2.0 * nn_safe[:, None])
    rho2 = np.einsum("ij,ij->i", cc - a, cc - a)
    h2 = radius_m * radius_m - rho2
    ok &= h2 >= 0
    nhat = nrm / np.sqrt(nn_safe)[:, None]
    h = np.sqrt(np.where(ok, h2, 0.0))[:, None]
    c1, c2 = cc + h * nhat, cc - h * nhat
    far = np.einsum("ij,ij->i", c1, c1) > np.einsum("ij,ij->i", c2, c2)
    out: F64 = np.where(far[:, None], c1, c2)[ok]
    return out


def lattice_nodes(lo: int, hi: int, step: float) -> npt.NDArray[np.intp]:
    """The integer coordinates in [``lo``, ``hi``) nearest to the multiples of ``step``
    (≥ 1 px: distinct, increasing; every one for a step of 1)."""
    k = np.arange(math.ceil((lo - 0.5) / step), math.floor((hi - 0.5) / step) + 1)
    v = np.rint(k * step).astype(np.intp)
    out: npt.NDArray[np.intp] = np.unique(v[(v >= lo) & (v < hi)])
    return out


def lattice_step(expected_px: float, max_points: int) -> float:
    """The lattice step (px, ≥ 1) that keeps about ``max_points`` of a region of
    ``expected_px`` pixels: √(expected / max_points), 1 (every pixel) for a smaller one."""
    return max(1.0, math.sqrt(expected_px / max(max_points, 1)))


def disc_lattice(
    cx: float, cy: float, rin: float, width: int, height: int, max_points: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """The pixels (x, y), (N,) integer arrays in row-major order, of a regular lattice over
    the disc of radius ``rin`` px round (cx, cy) inside a ``width`` × ``height`` image.

    The lattice step is chosen from the disc's expected pixel count (:func:`lattice_step`
    of π rin²), so that about ``max_points`` pixels are kept however large the disc (all of
    them when it has fewer); its nodes are the pixels nearest to (i·g, j·g), anchored at the
    image origin: the same disc gives the same pixels, and the cost of a large disc is that
    of ``max_points`` pixels, not of its box."""
    step = lattice_step(math.pi * rin * rin, max_points)
    x0, y0 = max(int(cx - rin), 0), max(int(cy - rin), 0)
    x1, y1 = min(int(cx + rin) + 2, width), min(int(cy + rin) + 2, height)
    gx, gy = np.meshgrid(lattice_nodes(x0, x1, step), lattice_nodes(y0, y1, step))
    inside = (gx - cx) ** 2 + (gy - cy) ** 2 <= rin * rin
    return gx[inside], gy[inside]


def _ray_residuals(
    p: F64, s_m: F64, v: F64, centre: F64, radius_m: float
) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
    """Range residuals of (N, 3) points ``p`` (ranges ``s_m``, unit rays ``v``) against the
    near surface of the sphere (``centre``, ``radius_m``) along their own rays: (N,)
    measured − predicted range (m), (N, 3) their Jacobian in the centre, and (N,) whether
    the ray meets the sphere (residual and Jacobian 0 where it does not)."""
    ray, h, hv, ok = _ray_terms(p, s_m, v, centre, radius_m)
    jac = np.where(ok[:, None], h / np.where(ok, hv, -1.0)[:, None], 0.0)
    # d(s_hit)/dc = h / (h·v); the residual s − s_hit has the opposite sign
    return ray, -jac, ok


def _ray_terms(
    p: F64, s_m: F64, v: F64, centre: F64, radius_m: float
) -> tuple[F64, F64, F64, npt.NDArray[np.bool_]]:
    """:func:`_ray_residuals` before its Jacobian: the (N,) range residuals, the (N, 3)
    vectors ``h`` from the centre to each ray's surface point, their (N,) projections
    ``h·v`` on the rays and the (N,) mask of rays that meet the near surface; the Jacobian
    of the rows in the mask is ``h / −(h·v)`` (:func:`_ray_jacobian`)."""
    b = v @ centre
    disc = b * b - (float(centre @ centre) - radius_m * radius_m)
    hits = disc > (1e-3 * radius_m) ** 2
    s_hit = b - np.sqrt(np.maximum(disc, 0.0))
    h = s_hit[:, None] * v - centre[None, :]  # centre -> surface point, |h| = R
    hv = np.einsum("ni,ni->n", h, v)  # < 0 on the near surface
    ok = hits & (hv < -1e-3 * radius_m)
    return np.where(ok, s_m - s_hit, 0.0), h, hv, ok


def _ray_jacobian(h: F64, hv: F64, use: npt.NDArray[np.bool_]) -> F64:
    """(K, 3) the rows ``use`` of :func:`_ray_residuals`'s Jacobian from
    :func:`_ray_terms`' ``h`` and ``hv`` (the same numbers: x / −y is −(x / y))."""
    out: F64 = h[use] / -hv[use][:, None]
    return out


def median(x: npt.NDArray[Any]) -> float:
    """``float(np.median(x))`` of a 1-D array, the same number (the middle order statistic,
    or the mean of the two middle ones in the array's dtype; NaN when it holds one), without
    that call's per-call overhead (~15 µs: the detector takes ~10 medians a frame)."""
    n = x.shape[0]
    if n == 0:
        return float(np.median(x))  # NaN, with numpy's warning
    k = n // 2
    part = np.partition(x, (k, n - 1) if n % 2 else (k - 1, k, n - 1))
    if np.isnan(part[-1]):  # NaN sorts last
        return math.nan
    return float(part[k]) if n % 2 else float((part[k - 1] + part[k]) / 2.0)


def _mad(x: F64) -> float:
    """The median absolute deviation of an (N,) array from its median."""
    return median(np.abs(x - median(x)))


def fit_sphere_known_radius(
    points_m: F64,
    radius_m: float,
    *,
    rng: np.random.Generator,
    threshold_m: float = 0.01,
    iterations: int = 48,
    sigma_floor_m: float = 0.0,
) -> SphereFit:
    """Robust fit of a sphere of known radius to (N, 3) surface points seen from the origin.

    RANSAC over 3-point samples (the centre behind the visible surface, i.e. farther from
    the camera, is chosen: this resolves the two-solution ambiguity), then Gauss-Newton
    least squares of Σ(|pᵢ − c| − R)² on the inliers. Raises ``DetectError`` when fewer
    than 6 points are given.
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    if n < 6:
        raise DetectError(f"sphere fit needs at least 6 depth points, got {n}")
    # first guess: the median point pushed back by R along its ray
    med = np.array([median(p[:, 0]), median(p[:, 1]), median(p[:, 2])])
    best = med + radius_m * med / max(float(np.linalg.norm(med)), 1e-9)
    # |‖p − c‖ − R| < t  ⇔  (R − t)² < ‖p − c‖² < (R + t)², with ‖p − c‖² = ‖p‖² + ‖c‖² − 2 p·c:
    # the hypotheses are scored by one (I, 3) × (3, N) product, no (I, N, 3) differences
    lo2 = (radius_m - threshold_m) ** 2 if radius_m > threshold_m else -1.0
    hi2 = (radius_m + threshold_m) ** 2
    pp = np.einsum("ij,ij->i", p, p)

    def counts(c: F64) -> npt.NDArray[np.int64]:
        d2 = pp[None, :] + np.einsum("ij,ij->i", c, c)[:, None] - 2.0 * (c @ p.T)
        out: npt.NDArray[np.int64] = np.count_nonzero((d2 > lo2) & (d2 < hi2), axis=1)
        return out

    best_count = int(counts(best[None, :])[0])
    cands = _spheres_from_triples(p[rng.integers(0, n, size=(iterations, 3))], radius_m)
    if cands.shape[0]:
        cnt = counts(cands)
        k = int(np.argmax(cnt))
        if cnt[k] > best_count:
            best = cands[k]
    centre = best.copy()
    res0 = np.linalg.norm(p - centre, axis=1) - radius_m
    mask = np.abs(res0) < threshold_m
    # adapt the inlier band to the measured noise (depth noise grows as z²)
    if np.count_nonzero(mask) >= 6:
        band = max(threshold_m, 3.5 * 1.4826 * _mad(res0[mask]))
        mask = np.abs(res0) < band
    # Gauss-Newton on the range along each pixel's ray (the direction of depth noise):
    # the surface distance |p - c| - R of a point displaced along a ray tilted by θ from
    # the surface normal grows as ε² sin²θ / 2R, so minimising it (errors in the
    # variables) pulls the centre towards the camera by ~0.2 σ²/R: -1.3 mm at 4 m for a
    # 0.12 m ball under Kinect-like noise (σ ≈ 23 mm), a range scale of -0.1 % that the
    # range residual does not have
    s_m = np.linalg.norm(p, axis=1)
    v = p / np.maximum(s_m, 1e-12)[:, None]
    jtj = np.eye(3)
    # the residuals at the current centre (each is evaluated once: the last round's, at
    # the centre the fit ends on, are the final ones)
    terms = _ray_terms(p, s_m, v, centre, radius_m)
    for _round in range(4):  # refit, then re-derive the inlier band about the new centre
        for _ in range(10):
            ray, h, hv, hits = terms
            use = mask & hits
            if np.count_nonzero(use) < 4:
                break
            # the Jacobian's rows twice, as two arrays: a product of one array with its own
            # transpose takes another BLAS kernel (syrk), whose sums may differ in the last bit
            jtj = _ray_jacobian(h, hv, use).T @ _ray_jacobian(h, hv, use)
            try:
                step = np.linalg.solve(jtj, -(_ray_jacobian(h, hv, use).T @ ray[use]))
            except np.linalg.LinAlgError:
                break
            centre = centre + step
            terms = _ray_terms(p, s_m, v, centre, radius_m)
            if float(np.linalg.norm(step)) < 1e-9:
                break
        ray, h, hv, hits = terms
        use = mask & hits
        if np.count_nonzero(use) < 6:
            break
        new_mask = hits & (np.abs(ray) < max(threshold_m, 3.5 * 1.4826 * _mad(ray[use])))
        if np.count_nonzero(new_mask) < 6 or np.array_equal(new_mask, mask):
            break
        mask = new_mask
    ray, h, hv, hits = terms
    use = mask & hits
    n_use = int(np.count_nonzero(use))
    if n_use >= 4:
        jtj = _ray_jacobian(h, hv, use).T @ _ray_jacobian(h, hv, use)
    res = np.linalg.norm(p - centre, axis=1) - radius_m
    ri = ray[use] if n_use >= 4 else res
    # the reported inliers: within the band of the surface distance (as RANSAC's), which a
    # wrong radius does not inflate near the rim as the range along a grazing ray does
    inl = mask if np.count_nonzero(mask) >= 4 else np.ones(n, dtype=bool)
    if np.count_nonzero(inl) >= 6:
        inl = np.abs(res) < max(threshold_m, 3.5 * 1.4826 * _mad(res[inl]))
    dof = max(int(ri.size) - 3, 1)
    sigma = max(math.sqrt(float(ri @ ri) / dof), sigma_floor_m)
    try:
        cov = sigma**2 * np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        cov = np.eye(3) * radius_m**2
    return SphereFit(centre_m=centre, residual_m=res, inliers=inl, cov_m2=0.5 * (cov + cov.T))


def combine_estimates(a_m: F64, cov_a_m2: F64, b_m: F64, cov_b_m2: F64) -> tuple[F64, F64]:
    """Information-weighted mean of two (3,) estimates with (3, 3) covariances (m²)."""
    ia = np.linalg.inv(cov_a_m2)
    ib = np.linalg.inv(cov_b_m2)
    cov = np.linalg.inv(ia + ib)
    mean = cov @ (ia @ a_m + ib @ b_m)
    return mean, 0.5 * (cov + cov.T)


def sphere_image_radius_px(sensor: SensorSpec, radius_m: float, distance_m: float) -> float:
    """Approximate image radius (px) of a sphere at ``distance_m`` on the optical axis."""
    f = 0.5 * float(sensor.camera_matrix[0, 0] + sensor.camera_matrix[1, 1])
    d = max(distance_m, radius_m * 1.0001)
    return f * radius_m / math.sqrt(d * d - radius_m * radius_m)


def radius_range_px(sensor: SensorSpec, radius_m: float) -> tuple[float, float]:
    """(min, max) image radius in px over the sensor's working range, with margins for
    off-axis elongation and lens distortion."""
    near, far = sensor.working_range_m
    r_max = sphere_image_radius_px(sensor, radius_m, near) * 1.35
    r_min = sphere_image_radius_px(sensor, radius_m, far) * 0.8
    return r_min, r_max
