"""COMBINE of section 3.3: averaging rotations and translations, vectorised.

Every function takes samples along axis ``-3`` (rotations, (..., K, 3, 3)) or
``-2`` (translations, (..., K, 3)) and reduces over K, carrying any leading
dimensions (e.g. 10⁵ Monte Carlo trials at once). ``weights`` are the paper's
confidences μᵢ: shape (K,) or anything broadcastable to (..., K); they need not
sum to one (they are normalised), must be finite and non-negative with a
positive sum.

Differences from the paper, on purpose:

* eq. 15 prints ``R̂ = V·Uᵀ`` for ``[U Σ V] = SVD(Σ Rᵢ)``; that is the transpose
  of the mean (eq. 20 has the correct ``U·Vᵀ``). :func:`combine_svd` returns
  the rotation nearest to ``Σ μᵢRᵢ`` and corrects a reflection (det = −1).
* eq. 13 writes ``(1/K) Σ μᵢφᵢ`` with ``Σ μᵢ = 1``, which would shrink the
  angles by 1/K; the weighted mean ``Σ μᵢφᵢ / Σ μᵢ`` is meant and used.
* :func:`combine_euler` with ``wrap=True`` (default) averages φ and ψ as
  offsets from their circular mean, so samples straddling ±180° do not
  average to ~0°; ``wrap=False`` is eq. 12–13 verbatim.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.transforms import (
    homogeneous,
    matrix_from_quat_xyzw,
    project_to_rotation,
    quat_xyzw_from_matrix,
    rpy_angles,
    rpy_matrix,
)

Array = npt.NDArray[np.float64]

COMBINE_METHODS = ("svd", "euler", "quaternion")


def _normalised_weights(weights: npt.ArrayLike | None, batch_shape: tuple[int, ...]) -> Array:
    """(..., K) weights summing to 1 over K, broadcast to ``batch_shape`` = (..., K)."""
    k = batch_shape[-1]
    if k == 0:
        raise CalibrationError("COMBINE: expected at least one sample, got K = 0")
    if weights is None:
        return np.full(batch_shape, 1.0 / k)
    w = np.asarray(weights, dtype=np.float64)
    try:
        w = np.broadcast_to(w, batch_shape)
    except ValueError:
        raise CalibrationError(
            f"COMBINE: weights of shape {w.shape} do not match samples of shape {batch_shape}"
        ) from None
    if not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise CalibrationError("COMBINE: weights must be finite and non-negative")
    total = w.sum(axis=-1, keepdims=True)
    if np.any(total <= 0.0):
        raise CalibrationError("COMBINE: weights sum to zero")
    return np.asarray(w / total, dtype=np.float64)


def _check_rotations(rotations: npt.ArrayLike) -> Array:
    r = np.asarray(rotations, dtype=np.float64)
    if r.ndim < 3 or r.shape[-2:] != (3, 3):
        raise CalibrationError(
            f"COMBINE: expected rotations of shape (..., K, 3, 3), got {r.shape}"
        )
    if not np.all(np.isfinite(r)):
        raise CalibrationError("COMBINE: rotations contain NaN or inf")
    return r


def combine_svd(rotations: npt.ArrayLike, weights: npt.ArrayLike | None = None) -> Array:
    """Eq. 14–16: (..., K, 3, 3) rotations → (..., 3, 3) rotation nearest to ``Σ μᵢRᵢ``.

    Reflection-safe (always det = +1).
    """
    r = _check_rotations(rotations)
    w = _normalised_weights(weights, r.shape[:-2])
    summed = np.einsum("...k,...kij->...ij", w, r)
    return project_to_rotation(summed)


POLAR_MAX_ITER = 30
POLAR_TOL = 1e-7
"""Newton step size below which the polar iteration has converged (it is quadratic:
the next error is ~step²/2, far below float64 resolution)."""
POLAR_MIN_DET = 1e-6
"""det(M)/‖M‖³ below which :func:`combine_svd_polar` hands a sum to the SVD."""

_NEXT = [1, 2, 0]
_PREV = [2, 0, 1]


def _cofactor(x: Array, out: Array) -> Array:
    """Cofactor matrices of SoA (3, 3, n) ``x`` into ``out``: row i = row i+1 × row i+2."""
    for i in range(3):
        u, v = x[(i + 1) % 3], x[(i + 2) % 3]
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            np.multiply(u[j1], v[j2], out=out[i, j])
            out[i, j] -= u[j2] * v[j1]
    return out


def _polar_newton(x: Array) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Orthogonal polar factor of SoA (3, 3, n) matrices by scaled Newton iteration.

    ``X ← (ζX + X⁻ᵀ/ζ)/2`` with Higham's Frobenius scaling ζ = (‖X⁻¹‖/‖X‖)^½
    while any step is large, then unscaled (quadratic convergence), all
    columns together until every step is below ``POLAR_TOL``; every array is
    preallocated (no per-iteration temporaries). Returns the factors and a
    mask of the columns that converged within ``POLAR_MAX_ITER``.
    """
    x = x.copy()
    if x.shape[-1] == 0:
        return x, np.ones(0, dtype=bool)
    nxt = np.empty_like(x)
    det = np.empty(x.shape[-1])
    zeta = np.empty_like(det)
    step = np.full_like(det, np.inf)
    scale = True
    for _ in range(POLAR_MAX_ITER):
        _cofactor(x, nxt)
        np.einsum("jn,jn->n", x[0], nxt[0], out=det)
        nxt /= det  # X⁻ᵀ = cof(X) / det(X)
        if scale:
            np.einsum("ijn,ijn->n", nxt, nxt, out=zeta)
            zeta /= np.einsum("ijn,ijn->n", x, x, out=det)
            np.sqrt(zeta, out=zeta)
            np.sqrt(zeta, out=zeta)
            nxt /= zeta
            x *= zeta
        nxt += x
        nxt *= 0.5
        if scale:
            x /= zeta
        x -= nxt
        np.sqrt(np.einsum("ijn,ijn->n", x, x, out=step), out=step)
        x, nxt = nxt, x
        if not scale and step.max() < POLAR_TOL:
            break
        scale = scale and step.max() >= 1e-2
    return x, step < POLAR_TOL


def combine_svd_polar(rotations: npt.ArrayLike, weights: npt.ArrayLike | None = None) -> Array:
    """:func:`combine_svd` by Newton iteration instead of a batched SVD (same result to ~1e-13).

    For ``det(Σ μᵢRᵢ) > 0`` the nearest rotation is the orthogonal polar
    factor, found by :func:`_polar_newton` (a handful of element-wise
    iterations on all samples at once, much faster than ``np.linalg.svd`` on
    many 3×3 matrices). Sums that are reflections, nearly singular
    (det/‖M‖³ < ``POLAR_MIN_DET``) or not converged go to :func:`combine_svd`'s
    SVD, so the result is combine_svd's everywhere. (..., K, 3, 3) → (..., 3, 3).
    """
    r = _check_rotations(rotations)
    w = _normalised_weights(weights, r.shape[:-2])
    batch = r.shape[:-3]
    m = np.einsum("...k,...kij->ij...", w, r).reshape(3, 3, -1)  # SoA (3, 3, n)
    det = np.einsum("jn,jn->n", m[0], _cofactor(m, np.empty_like(m))[0])
    norm = np.sqrt(np.einsum("ijn,ijn->n", m, m))
    good = det > POLAR_MIN_DET * norm**3
    if good.all():
        out, converged = _polar_newton(m)
        good = converged
    else:
        out = np.empty_like(m)
        polar, converged = _polar_newton(m[:, :, good])
        out[:, :, good] = polar
        good[np.flatnonzero(good)[~converged]] = False
    result = np.moveaxis(out, -1, 0)  # (n, 3, 3) view
    if not good.all():
        result[~good] = project_to_rotation(np.moveaxis(m[:, :, ~good], -1, 0))
    return result.reshape(*batch, 3, 3)


def euler_mean_angles(
    angles_rad: npt.ArrayLike, weights: npt.ArrayLike | None = None, *, wrap: bool = True
) -> Array:
    """Eq. 12–13 on angles: weighted mean of (..., K, 3) RPY angles ``(φ, θ, ψ)`` → (..., 3).

    What :func:`combine_euler` averages, for callers that already hold the
    angles (radians, from :func:`calibrate.transforms.rpy_angles`); ``wrap``
    as there. The result is not wrapped: φ, ψ may lie outside (−π, π].
    """
    angles = np.asarray(angles_rad, dtype=np.float64)
    if angles.ndim < 2 or angles.shape[-1] != 3:
        raise CalibrationError(f"COMBINE: expected angles of shape (..., K, 3), got {angles.shape}")
    w = _normalised_weights(weights, angles.shape[:-1])
    if not wrap:
        return np.asarray(np.einsum("...k,...ka->...a", w, angles), dtype=np.float64)
    # φ, ψ: offsets from their circular mean, wrapped to (−π, π] — the arithmetic
    # mean whenever the samples lie within ±π of it, and independent of order.
    # θ ∈ [−π/2, π/2] needs no wrapping.
    pp = angles[..., ::2]  # (..., K, 2): φ, ψ
    ref = np.arctan2(
        np.einsum("...k,...ka->...a", w, np.sin(pp)),
        np.einsum("...k,...ka->...a", w, np.cos(pp)),
    )
    delta = np.remainder(pp - ref[..., None, :] + np.pi, 2.0 * np.pi) - np.pi
    mean_pp = ref + np.einsum("...k,...ka->...a", w, delta)
    mean_theta = np.einsum("...k,...k->...", w, angles[..., 1])
    return np.stack([mean_pp[..., 0], mean_theta, mean_pp[..., 1]], axis=-1)


def combine_euler(
    rotations: npt.ArrayLike, weights: npt.ArrayLike | None = None, *, wrap: bool = True
) -> Array:
    """Eq. 12–13: weighted mean of the paper's RPY angles ``(φ, θ, ψ)`` (eq. 11), → (..., 3, 3).

    Angles come from :func:`calibrate.transforms.rpy_angles` (gimbal-lock
    convention ψ = 0). ``wrap`` averages φ and ψ as offsets from their
    circular mean wrapped to (−π, π] (equal to eq. 12 when no sample is more
    than π away, and order-independent); θ ∈ [−π/2, π/2] needs no wrapping.
    The mean itself is :func:`euler_mean_angles`.
    """
    r = _check_rotations(rotations)
    mean = euler_mean_angles(rpy_angles(r), weights, wrap=wrap)
    return rpy_matrix(mean[..., 0], mean[..., 1], mean[..., 2])


def combine_quaternion(rotations: npt.ArrayLike, weights: npt.ArrayLike | None = None) -> Array:
    """Markley et al. (2007) mean: eigenvector of ``Σ μᵢ qᵢqᵢᵀ`` with the largest eigenvalue.

    Sign-invariant (q and −q give the same result); (..., K, 3, 3) → (..., 3, 3).
    """
    r = _check_rotations(rotations)
    w = _normalised_weights(weights, r.shape[:-2])
    q = quat_xyzw_from_matrix(r)  # (..., K, 4)
    m = np.einsum("...k,...ki,...kj->...ij", w, q, q)
    _, vecs = np.linalg.eigh(m)
    return matrix_from_quat_xyzw(vecs[..., :, 3])


def combine_rotations(
    rotations: npt.ArrayLike, weights: npt.ArrayLike | None = None, method: str = "svd"
) -> Array:
    """Dispatch to :func:`combine_svd`, :func:`combine_euler` or :func:`combine_quaternion`."""
    if method == "svd":
        return combine_svd(rotations, weights)
    if method == "euler":
        return combine_euler(rotations, weights)
    if method == "quaternion":
        return combine_quaternion(rotations, weights)
    raise CalibrationError(
        f"unknown combine method {method!r}: expected one of {', '.join(COMBINE_METHODS)}"
    )


def combine_translations(t_m: npt.ArrayLike, weights: npt.ArrayLike | None = None) -> Array:
    """Weighted mean ``Σ μᵢtᵢ / Σ μᵢ`` of (..., K, 3) translations (metres) → (..., 3)."""
    t = np.asarray(t_m, dtype=np.float64)
    if t.ndim < 2 or t.shape[-1] != 3:
        raise CalibrationError(
            f"COMBINE: expected translations of shape (..., K, 3), got {t.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise CalibrationError("COMBINE: translations contain NaN or inf")
    w = _normalised_weights(weights, t.shape[:-1])
    return np.asarray(np.einsum("...k,...ka->...a", w, t), dtype=np.float64)


def combine_transforms(
    transforms: npt.ArrayLike, weights: npt.ArrayLike | None = None, method: str = "svd"
) -> Array:
    """(..., K, 4, 4) rigid transforms → (..., 4, 4): rotations by ``method``, t averaged."""
    tr = np.asarray(transforms, dtype=np.float64)
    if tr.ndim < 3 or tr.shape[-2:] != (4, 4):
        raise CalibrationError(
            f"COMBINE: expected transforms of shape (..., K, 4, 4), got {tr.shape}"
        )
    rot = combine_rotations(tr[..., :3, :3], weights, method)
    return homogeneous(rot, combine_translations(tr[..., :3, 3], weights))
