"""Single pairwise (SPW) registration — Arun et al. 1987, paper section 3.1 — and Chauvenet.

``fit_pairwise(points_a_m, points_b_m)`` finds ``a_from_b`` minimising
``Σ wᵢ ‖aᵢ − (R·bᵢ + t)‖²``. Unlike the paper's eq. 6 (``R = V·Uᵀ`` alone), the
determinant is corrected so the result is never a reflection (planar or noisy
point sets otherwise can give det = −1).
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.transforms import homogeneous

Array = npt.NDArray[np.float64]

MIN_POINTS = 3
MIN_CONDITIONING = 1e-3
"""Default refusal threshold on σ₂/σ₁ of the centred points (collinear below)."""


@dataclass(frozen=True, eq=False)
class PairwiseFit:
    """Result of one SPW registration ``a_from_b`` (maps frame-b points into frame a).

    ``spread_m``: (3,) singular values of the centred, weighted frame-b points
    divided by √(Σw) (RMS extent along principal axes, metres);
    ``conditioning``: σ₂/σ₁ of the centred points, the smaller over both clouds
    (0 = collinear, 1 = isotropic in at least two axes); ``rms_m``: RMS of
    ``‖aᵢ − T bᵢ‖`` over the points with positive weight; ``scale``: the
    Umeyama similarity scale (a ≈ s·R·b + t) — a diagnostic only: ≠ 1 means
    one sensor's centres are systematically scaled (range bias from the ball
    radius or the intrinsics); the rigid fit is unchanged.
    """

    a_from_b: Array
    n_points: int
    conditioning: float
    spread_m: Array
    rms_m: float
    scale: float = 1.0


def _as_points(p: npt.ArrayLike, what: str, label: str) -> Array:
    arr = np.asarray(p, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CalibrationError(f"{label}: {what} must have shape (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise CalibrationError(f"{label}: {what}[{bad}] is NaN or inf")
    return arr


def fit_pairwise(
    points_a_m: npt.ArrayLike,
    points_b_m: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
    *,
    min_points: int = MIN_POINTS,
    min_conditioning: float = MIN_CONDITIONING,
    label: str = "SPW",
) -> PairwiseFit:
    """Weighted Arun/Kabsch fit of (N, 3) frame-a points to (N, 3) frame-b points, metres.

    Raises :class:`CalibrationError` (naming ``label``) for mismatched lengths,
    NaN/inf, fewer than ``max(3, min_points)`` points with positive weight,
    negative weights, or (nearly) collinear points (σ₂/σ₁ < ``min_conditioning``,
    reported in the message).
    """
    a = _as_points(points_a_m, "points_a_m", label)
    b = _as_points(points_b_m, "points_b_m", label)
    if a.shape[0] != b.shape[0]:
        raise CalibrationError(
            f"{label}: point sets differ in length ({a.shape[0]} vs {b.shape[0]}); "
            "expected one-to-one correspondences"
        )
    n = a.shape[0]
    if weights is None:
        w = np.ones(n)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (n,):
            raise CalibrationError(f"{label}: weights must have shape ({n},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0.0):
            raise CalibrationError(f"{label}: weights must be finite and non-negative")
    used = int(np.count_nonzero(w > 0.0))
    need = max(MIN_POINTS, min_points)
    if used < need:
        raise CalibrationError(
            f"{label}: {used} common points with positive weight; at least {need} are needed"
        )
    wsum = float(w.sum())
    ca = w @ a / wsum
    cb = w @ b / wsum
    ac = a - ca
    bc = b - cb
    sw = np.sqrt(w / wsum)[:, None]
    sv_b = np.linalg.svd(bc * sw, compute_uv=False)
    sv_a = np.linalg.svd(ac * sw, compute_uv=False)
    if sv_b[0] <= 1e-12 or sv_a[0] <= 1e-12:
        raise CalibrationError(
            f"{label}: all {used} points coincide (spread {max(sv_a[0], sv_b[0]):.3g} m); "
            "move the ball through the common view"
        )
    conditioning = float(min(sv_b[1] / sv_b[0], sv_a[1] / sv_a[0]))
    if conditioning < min_conditioning:
        raise CalibrationError(
            f"{label}: the {used} points are nearly collinear (σ2/σ1 = {conditioning:.2e} < "
            f"{min_conditioning:.0e}); rotation about the line is undetermined — move the "
            "ball off a straight line"
        )
    h = (bc * w[:, None]).T @ ac  # Σ wᵢ bᵢ aᵢᵀ, 3x3
    u, sig, vt = np.linalg.svd(h)
    d = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    var_b = float(np.sum(w[:, None] * bc**2))
    scale = float((sig[0] + sig[1] + d * sig[2]) / var_b)
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = ca - rot @ cb
    a_from_b = homogeneous(rot, t)
    resid = np.linalg.norm(a - (b @ rot.T + t), axis=1)
    rms = float(np.sqrt(np.sum(w * resid**2) / wsum))
    return PairwiseFit(
        a_from_b=a_from_b,
        n_points=used,
        conditioning=conditioning,
        spread_m=np.asarray(sv_b, dtype=np.float64),
        rms_m=rms,
        scale=scale,
    )


def fit_masked(
    a: Array,
    b: Array,
    weights: Array | None,
    mask: npt.NDArray[np.bool_],
    *,
    min_points: int,
    min_conditioning: float,
    label: str,
) -> PairwiseFit:
    """:func:`fit_pairwise` on the points (and weights) selected by ``mask``."""
    return fit_pairwise(
        a[mask],
        b[mask],
        None if weights is None else weights[mask],
        min_points=min_points,
        min_conditioning=min_conditioning,
        label=label,
    )


def point_distances_m(a_from_b: npt.ArrayLike, points_a_m: Array, points_b_m: Array) -> Array:
    """(N,) distances ``‖Pᵢ − T·Qᵢ‖`` in metres (P in frame a, Q in frame b)."""
    m = np.asarray(a_from_b, dtype=np.float64)
    return np.asarray(
        np.linalg.norm(points_a_m - (points_b_m @ m[:3, :3].T + m[:3, 3]), axis=1),
        dtype=np.float64,
    )


def relative_errors(a_from_b: npt.ArrayLike, points_a_m: Array, points_b_m: Array) -> Array:
    """Paper eq. 24: (N,) ``eᵢ = ‖Pᵢ − T·Qᵢ‖ / ‖Pᵢ‖`` (unitless; ×100 for percent)."""
    norms = np.linalg.norm(points_a_m, axis=1)
    if np.any(norms <= 0.0):
        bad = int(np.flatnonzero(norms <= 0.0)[0])
        raise CalibrationError(
            f"relative error (eq. 24): point {bad} is at the sensor origin (‖P‖ = 0)"
        )
    return np.asarray(point_distances_m(a_from_b, points_a_m, points_b_m) / norms, np.float64)


def symmetric_relative_errors(
    a_from_b: npt.ArrayLike, points_a_m: Array, points_b_m: Array
) -> Array:
    """(N,) ``‖Pᵢ − T·Qᵢ‖ / ((‖Pᵢ‖ + ‖Qᵢ‖) / 2)``: eq. 24 made independent of the pair's direction.

    Used for pairs without the reference, so that matching ``a ← b`` or
    ``b ← a`` (i.e. relabelling sensors) removes the same outliers.
    """
    norms = 0.5 * (np.linalg.norm(points_a_m, axis=1) + np.linalg.norm(points_b_m, axis=1))
    if np.any(norms <= 0.0):
        raise CalibrationError("relative error: a point pair is at both sensor origins")
    return np.asarray(point_distances_m(a_from_b, points_a_m, points_b_m) / norms, np.float64)


def chauvenet_outliers(errors: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Chauvenet's criterion on (N,) errors: True where ``N·P(|Z| ≥ z) < 1/2``.

    ``z = (eᵢ − mean) / std`` (sample std). Only errors *above* the mean are
    rejected: eq. 24 errors are non-negative and an unusually good point is not
    an outlier. Fewer than 3 samples or zero spread: nothing is rejected.
    """
    e = np.asarray(errors, dtype=np.float64)
    n = e.shape[0]
    if n < 3:
        return np.zeros(n, dtype=bool)
    std = float(np.std(e, ddof=1))
    if std <= 0.0:
        return np.zeros(n, dtype=bool)
    z_crit = NormalDist().inv_cdf(1.0 - 0.25 / n)  # two-sided P = 0.5 / N
    return np.asarray((e - float(np.mean(e))) / std > z_crit, dtype=np.bool_)


def ransac_inliers(
    points_a_m: Array,
    points_b_m: Array,
    *,
    threshold_rel: float,
    iterations: int = 96,
    symmetric: bool = False,
    seed: int = 0,
) -> npt.NDArray[np.bool_]:
    """(N,) consensus mask of a seeded RANSAC over minimal 3-point SPW fits.

    A point is an inlier when its relative error (eq. 24, or the symmetric
    variant) under the hypothesis is below ``threshold_rel``. First tries
    trim-and-refit from the plain fit (enough when few points are gross
    outliers: converged with >= 80 % kept); otherwise RANSAC. The best
    hypothesis (most inliers, then smallest summed error) is refitted on its
    inliers and the mask recomputed once. Used to drop gross outliers
    (distractors, wrong detections) before Chauvenet, whose mean/std test is
    masked when many gross outliers inflate the standard deviation.
    """
    a = np.asarray(points_a_m, dtype=np.float64)
    b = np.asarray(points_b_m, dtype=np.float64)
    n = a.shape[0]
    if n < 4:
        return np.ones(n, dtype=bool)
    norm = np.linalg.norm(a, axis=1)
    if symmetric:
        norm = 0.5 * (norm + np.linalg.norm(b, axis=1))
    norm = np.maximum(norm, 1e-12)
    # Cheap path: few gross outliers barely pull the plain fit, so trimming
    # and refitting converges; RANSAC only when that keeps < 80 % of the points.
    mask = np.ones(n, dtype=bool)
    for _ in range(4):
        try:
            fit = fit_pairwise(a[mask], b[mask], min_conditioning=0.0, label="RANSAC")
        except CalibrationError:
            break
        m = fit.a_from_b
        new_mask = np.linalg.norm(a - (b @ m[:3, :3].T + m[:3, 3]), axis=1) / norm < threshold_rel
        if np.array_equal(new_mask, mask):
            if mask.sum() >= 0.8 * n:
                return mask
            break
        mask = new_mask
        if mask.sum() < 3:
            break
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(2 * iterations, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
    idx = idx[:iterations]
    sa, sb = a[idx], b[idx]  # (I, 3, 3)
    ca, cb = sa.mean(axis=1, keepdims=True), sb.mean(axis=1, keepdims=True)
    h = np.swapaxes(sb - cb, -1, -2) @ (sa - ca)
    u, _, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, -1, -2)
    det = np.linalg.det(v @ np.swapaxes(u, -1, -2))
    v[..., :, 2] *= np.where(det < 0, -1.0, 1.0)[:, None]
    rot = v @ np.swapaxes(u, -1, -2)  # (I, 3, 3)
    t = ca - cb @ np.swapaxes(rot, -1, -2)  # (I, 1, 3)
    n_hyp = rot.shape[0]
    # all hypotheses in one BLAS product: (N, 3) @ (3, I·3) -> (N, I, 3)
    pred = (b @ rot.transpose(2, 0, 1).reshape(3, n_hyp * 3)).reshape(n, n_hyp, 3)
    diff = a[:, None, :] - pred - t[:, 0, :][None]
    rel = (np.sqrt(np.einsum("nik,nik->in", diff, diff)) / norm).astype(np.float64)  # (I, N)
    inl = rel < threshold_rel
    count = inl.sum(axis=1)
    score = np.where(inl, rel, threshold_rel).sum(axis=1)
    best = int(np.lexsort((score, -count))[0])
    mask = inl[best]
    if mask.sum() >= 3:
        try:
            fit = fit_pairwise(a[mask], b[mask], min_conditioning=0.0, label="RANSAC")
        except CalibrationError:
            return np.asarray(mask, dtype=np.bool_)
        errs = symmetric_relative_errors if symmetric else relative_errors
        mask = errs(fit.a_from_b, a, b) < threshold_rel
    return np.asarray(mask, dtype=np.bool_)


@dataclass(frozen=True, eq=False)
class ChauvenetResult:
    """SPW after Chauvenet: the final fit, the inlier mask over the input points,
    the number of points removed in each iteration, and the number removed
    beforehand as gross outliers (RANSAC gate; 0 when off)."""

    fit: PairwiseFit
    inliers: npt.NDArray[np.bool_]
    removed_per_iteration: tuple[int, ...]
    gross_removed: int = 0
    gross_inliers: npt.NDArray[np.bool_] | None = None
    """(N,) False where the gross-outlier gate removed the point (None: gate off)."""


def spw_chauvenet(
    points_a_m: npt.ArrayLike,
    points_b_m: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
    *,
    iterations: int = 2,
    min_points: int = MIN_POINTS,
    min_conditioning: float = MIN_CONDITIONING,
    symmetric: bool = False,
    gross_threshold_rel: float | None = None,
    label: str = "SPW",
) -> ChauvenetResult:
    """SPW, then ``iterations`` rounds of: eq. 24 errors → Chauvenet → drop from both → refit.

    Stops early when a round removes nothing, or when removing would leave
    fewer than ``min_points`` points (that round's removal is then skipped).
    ``symmetric`` uses :func:`symmetric_relative_errors` instead of eq. 24.
    ``gross_threshold_rel``: first drop gross outliers with :func:`ransac_inliers`
    at this relative error (e.g. 0.05); skipped when it would leave a degenerate
    or too small set. ``None`` (default) is the paper's procedure.
    """
    if iterations < 0:
        raise CalibrationError(f"{label}: chauvenet iterations must be >= 0, got {iterations}")
    a = _as_points(points_a_m, "points_a_m", label)
    b = _as_points(points_b_m, "points_b_m", label)
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    fit = fit_pairwise(
        a, b, w, min_points=min_points, min_conditioning=min_conditioning, label=label
    )
    inliers = np.ones(a.shape[0], dtype=bool)
    gross = 0
    gross_mask: npt.NDArray[np.bool_] | None = None
    if gross_threshold_rel is not None:
        gross_mask = np.ones(a.shape[0], dtype=bool)
        mask = ransac_inliers(a, b, threshold_rel=gross_threshold_rel, symmetric=symmetric)
        if not mask.all() and mask.sum() >= max(MIN_POINTS, min_points):
            try:
                fit = fit_masked(
                    a,
                    b,
                    w,
                    mask,
                    min_points=min_points,
                    min_conditioning=min_conditioning,
                    label=label,
                )
                inliers, gross, gross_mask = mask, int((~mask).sum()), mask.copy()
            except CalibrationError:
                pass  # the gate would leave a degenerate set: Chauvenet on everything
    removed: list[int] = []
    for _ in range(iterations):
        idx = np.flatnonzero(inliers)
        errs = symmetric_relative_errors if symmetric else relative_errors
        out = chauvenet_outliers(errs(fit.a_from_b, a[idx], b[idx]))
        if not out.any() or idx.size - int(out.sum()) < max(MIN_POINTS, min_points):
            break
        trial = inliers.copy()
        trial[idx[out]] = False
        try:
            new_fit = fit_masked(
                a,
                b,
                w,
                trial,
                min_points=min_points,
                min_conditioning=min_conditioning,
                label=label,
            )
        except CalibrationError:
            break  # removal would make the set degenerate: keep the previous one
        inliers, fit = trial, new_fit
        removed.append(int(out.sum()))
    return ChauvenetResult(
        fit=fit,
        inliers=inliers,
        removed_per_iteration=tuple(removed),
        gross_removed=gross,
        gross_inliers=gross_mask,
    )
