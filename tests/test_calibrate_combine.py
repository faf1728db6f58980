"""COMBINE (section 3.3) against scipy references and analytic cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ballcal.calibrate import (
    CalibrationError,
    combine_euler,
    combine_quaternion,
    combine_svd,
    combine_transforms,
    combine_translations,
)
from ballcal.calibrate.transforms import (
    matrix_from_quat_xyzw,
    quat_xyzw_from_matrix,
    rotation_angle_rad,
    rpy_matrix,
)

COMBINES = [combine_svd, combine_euler, combine_quaternion]


def _cluster(rng: np.random.Generator, k: int, spread_rad: float) -> tuple[np.ndarray, np.ndarray]:
    centre = Rotation.random(random_state=rng)
    noise = Rotation.from_rotvec(rng.normal(scale=spread_rad, size=(k, 3)))
    return centre.as_matrix(), (centre * noise).as_matrix()


@pytest.mark.parametrize("combine", COMBINES)
def test_identical_samples_give_exact_result(combine) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    r = Rotation.random(5, random_state=rng).as_matrix()
    stacked = np.repeat(r[:, None], 7, axis=1)  # (5, 7, 3, 3)
    out = combine(stacked, np.arange(1.0, 8.0))
    assert out.shape == (5, 3, 3)
    np.testing.assert_allclose(out, r, atol=1e-12)


def test_quaternion_matches_scipy_weighted_mean() -> None:
    rng = np.random.default_rng(1)
    _, samples = _cluster(rng, 9, 0.4)
    w = rng.uniform(0.1, 2.0, 9)
    ref = Rotation.from_matrix(samples).mean(weights=w).as_matrix()
    np.testing.assert_allclose(combine_quaternion(samples, w), ref, atol=1e-12)


def test_svd_is_chordal_l2_mean() -> None:
    """SVD mean maximises tr(Rᵀ Σ μᵢRᵢ): no small perturbation does better."""
    rng = np.random.default_rng(2)
    _, samples = _cluster(rng, 6, 0.5)
    w = rng.uniform(0.1, 1.0, 6)
    best = combine_svd(samples, w)
    m = np.einsum("k,kij->ij", w, samples)
    score = np.trace(best.T @ m)
    for dv in rng.normal(scale=1e-3, size=(50, 3)):
        other = best @ Rotation.from_rotvec(dv).as_matrix()
        assert np.trace(other.T @ m) <= score + 1e-12
    assert np.linalg.det(best) == pytest.approx(1.0)


def test_svd_reflection_safe() -> None:
    """Σ Rᵢ with negative determinant: the paper's plain U·Vᵀ would be a reflection."""
    # 180° about x, y and z: Σ μᵢRᵢ = diag(-1.3, -1.1, -0.9), det < 0
    rs = np.array([np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])
    w = np.array([1.0, 1.1, 1.2])
    u, _, vt = np.linalg.svd(np.einsum("k,kij->ij", w, rs))
    assert np.linalg.det(u @ vt) < 0  # the trap is real
    # best proper rotation maximises tr(Rᵀ M) over diagonal sign patterns: diag(-1, -1, 1)
    np.testing.assert_allclose(combine_svd(rs, w), np.diag([-1.0, -1, 1]), atol=1e-12)


def test_all_methods_agree_for_small_spread_and_weights_pull() -> None:
    rng = np.random.default_rng(3)
    centre, samples = _cluster(rng, 20, 0.02)
    outs = [c(samples) for c in COMBINES]
    for o in outs:
        assert rotation_angle_rad(o, centre) < 0.02
        assert rotation_angle_rad(o, outs[0]) < 5e-4  # Euler mean is not bi-invariant
    w = np.zeros(20)
    w[4] = 1.0
    for c in COMBINES:
        np.testing.assert_allclose(c(samples, w), samples[4], atol=1e-12)


def test_euler_is_eq12_mean_of_angles() -> None:
    phis, thetas, psis = np.array([0.1, 0.3]), np.array([-0.2, 0.4]), np.array([0.5, 0.7])
    samples = rpy_matrix(phis, thetas, psis)
    w = np.array([1.0, 3.0])
    expect = rpy_matrix(*(np.sum(w * a) / 4.0 for a in (phis, thetas, psis)))
    np.testing.assert_allclose(combine_euler(samples, w), expect, atol=1e-12)
    np.testing.assert_allclose(combine_euler(samples, w, wrap=False), expect, atol=1e-12)


def test_euler_wraps_across_pi() -> None:
    samples = rpy_matrix(np.array([np.pi - 0.1, -np.pi + 0.1]), 0.0, 0.0)
    np.testing.assert_allclose(combine_euler(samples), rpy_matrix(np.pi, 0, 0), atol=1e-12)
    naive = combine_euler(samples, wrap=False)  # eq. 12 verbatim: averages to phi = 0
    np.testing.assert_allclose(naive, np.eye(3), atol=1e-12)


def test_vectorised_over_monte_carlo_batch() -> None:
    rng = np.random.default_rng(4)
    _, samples = _cluster(rng, 5, 0.3)
    batch = np.stack([samples, samples[::-1]])  # (2, 5, 3, 3)
    w = np.arange(1.0, 6.0)
    for c in COMBINES:
        out = c(batch, w)
        np.testing.assert_allclose(out[0], c(samples, w), atol=1e-12)
        np.testing.assert_allclose(out[1], c(samples[::-1], w), atol=1e-12)
    t = rng.normal(size=(3, 5, 3))
    np.testing.assert_allclose(combine_translations(t, w), (t * w[:, None]).sum(1) / w.sum())
    tr = np.zeros((5, 4, 4))
    tr[:, :3, :3] = samples
    tr[:, :3, 3] = t[0]
    tr[:, 3, 3] = 1
    out_t = combine_transforms(tr, w, "quaternion")
    np.testing.assert_allclose(out_t[:3, 3], combine_translations(t[0], w))


def test_quaternion_round_trip_and_sign() -> None:
    rng = np.random.default_rng(5)
    r = Rotation.random(200, random_state=rng).as_matrix()
    r[0] = rpy_matrix(np.pi, 0, 0)  # 180° rotations: w = 0 branch
    q = quat_xyzw_from_matrix(r)
    np.testing.assert_allclose(matrix_from_quat_xyzw(q), r, atol=1e-12)
    ref = Rotation.from_matrix(r).as_quat()
    assert np.all(np.minimum(np.abs(q - ref).max(1), np.abs(q + ref).max(1)) < 1e-12)


def test_bad_inputs() -> None:
    r = np.repeat(np.eye(3)[None], 3, axis=0)
    with pytest.raises(CalibrationError, match="non-negative"):
        combine_svd(r, [1.0, -1.0, 1.0])
    with pytest.raises(CalibrationError, match="sum to zero"):
        combine_svd(r, [0.0, 0.0, 0.0])
    with pytest.raises(CalibrationError, match="do not match"):
        combine_svd(r, [1.0, 1.0])
    with pytest.raises(CalibrationError, match="K = 0"):
        combine_svd(np.zeros((0, 3, 3)))
    with pytest.raises(CalibrationError, match="NaN"):
        combine_euler(np.full((2, 3, 3), np.nan))
    with pytest.raises(CalibrationError, match="shape"):
        combine_quaternion(np.eye(3))
    with pytest.raises(CalibrationError, match="NaN"):
        combine_translations([[np.inf, 0, 0]])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), k=st.integers(1, 12))
def test_bi_invariance_of_svd_and_quaternion_means(seed: int, k: int) -> None:
    """mean(G·Rᵢ·H) = G·mean(Rᵢ)·H for the chordal (SVD) and Markley means; permutation-free."""
    rng = np.random.default_rng(seed)
    _, samples = _cluster(rng, k, 0.6)
    w = rng.uniform(0.1, 2.0, k)
    g, h = Rotation.random(2, random_state=rng).as_matrix()
    perm = rng.permutation(k)
    for c in (combine_svd, combine_quaternion):
        base = c(samples, w)
        np.testing.assert_allclose(c(g @ samples @ h, w), g @ base @ h, atol=1e-9)
        np.testing.assert_allclose(c(samples[perm], w[perm]), base, atol=1e-9)
    np.testing.assert_allclose(
        combine_euler(samples[perm], w[perm]), combine_euler(samples, w), atol=1e-9
    )
