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

from calibrate.errors import CalibrationError
from calibrate.transforms import (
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


def combine_euler(
    rotations: npt.ArrayLike, weights: npt.ArrayLike | None = None, *, wrap: bool = True
) -> Array:
    """Eq. 12–13: weighted mean of the paper's RPY angles ``(φ, θ, ψ)`` (eq. 11), → (..., 3, 3).

    Angles come from :func:`calibrate.transforms.rpy_angles` (gimbal-lock
    convention ψ = 0). ``wrap`` averages φ and ψ as offsets from their
    circular mean wrapped to (−π, π] (equal to eq. 12 when no sample is more
    than π away, and order-independent); θ ∈ [−π/2, π/2] needs no wrapping.
    """
    r = _check_rotations(rotations)
    w = _normalised_weights(weights, r.shape[:-2])
    angles = rpy_angles(r)  # (..., K, 3)
    if wrap:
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
        mean = np.stack([mean_pp[..., 0], mean_theta, mean_pp[..., 1]], axis=-1)
    else:
        mean = np.einsum("...k,...ka->...a", w, angles)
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
