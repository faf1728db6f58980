"""SPW (Arun), eq. 24 errors and Chauvenet against scipy and analytic truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ballcal.calibrate import (
    CalibrationError,
    CentreTrack,
    associate,
    chauvenet_outliers,
    fit_pairwise,
    relative_errors,
    spw_chauvenet,
)
from ballcal.calibrate.transforms import apply, from_xyz_rpy, rotation_angle_rad


def _cloud(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    return rng.uniform([-1, -1, 1.5], [1, 1, 4], size=(n, 3))


def test_noise_free_exact() -> None:
    rng = np.random.default_rng(0)
    a_from_b = from_xyz_rpy(0.4, -0.2, 0.3, 0.5, -0.3, 2.9)
    b = _cloud(rng)
    a = apply(a_from_b, b)
    fit = fit_pairwise(a, b)
    np.testing.assert_allclose(fit.a_from_b, a_from_b, atol=1e-12)
    assert fit.rms_m < 1e-12 and fit.n_points == 40


@pytest.mark.parametrize("seed", range(5))
def test_matches_scipy_align_vectors_on_random_data(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))  # unrelated clouds
    w = rng.uniform(0.1, 3.0, 30)
    fit = fit_pairwise(a, b, w)
    ca, cb = w @ a / w.sum(), w @ b / w.sum()
    ref, _ = Rotation.align_vectors(a - ca, b - cb, weights=w)
    np.testing.assert_allclose(fit.a_from_b[:3, :3], ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(fit.a_from_b[:3, 3], ca - ref.as_matrix() @ cb, atol=1e-9)


def test_reflection_case_returns_rotation() -> None:
    """A mirrored cloud: plain V·Uᵀ (paper eq. 6) is a reflection; SPW must not be."""
    rng = np.random.default_rng(1)
    b = _cloud(rng)
    a = b * np.array([1.0, 1.0, -1.0])
    _, _, vt = np.linalg.svd((b - b.mean(0)).T @ (a - a.mean(0)))
    u, _, _ = np.linalg.svd((b - b.mean(0)).T @ (a - a.mean(0)))
    assert np.linalg.det(vt.T @ u.T) < 0  # the paper's formula would reflect
    fit = fit_pairwise(a, b)
    assert np.linalg.det(fit.a_from_b[:3, :3]) == pytest.approx(1.0)
    ref, _ = Rotation.align_vectors(a - a.mean(0), b - b.mean(0))
    np.testing.assert_allclose(fit.a_from_b[:3, :3], ref.as_matrix(), atol=1e-9)


def test_planar_noisy_points_still_a_rotation() -> None:
    rng = np.random.default_rng(2)
    b = _cloud(rng)
    b[:, 2] = 2.0  # planar trajectory
    truth = from_xyz_rpy(0.1, 0.2, 0.3, 0.2, 0.1, -0.3)
    a = apply(truth, b) + rng.normal(scale=1e-3, size=b.shape)
    fit = fit_pairwise(a, b)
    assert np.linalg.det(fit.a_from_b[:3, :3]) == pytest.approx(1.0)
    assert np.degrees(rotation_angle_rad(fit.a_from_b[:3, :3], truth[:3, :3])) < 0.2


def test_weights_ignore_zero_weight_points() -> None:
    rng = np.random.default_rng(3)
    truth = from_xyz_rpy(0.3, 0.0, 0.1, 0.4, 0.2, 0.1)
    b = _cloud(rng)
    a = apply(truth, b)
    a[:5] += 1.0  # corrupted, but weighted out
    w = np.ones(40)
    w[:5] = 0.0
    np.testing.assert_allclose(fit_pairwise(a, b, w).a_from_b, truth, atol=1e-12)


def test_degenerate_inputs_give_clear_errors() -> None:
    rng = np.random.default_rng(4)
    b = _cloud(rng, 10)
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_pairwise(b[:2], b[:2], label="SPW ir -> rgb")
    with pytest.raises(CalibrationError, match=r"differ in length \(10 vs 9\)"):
        fit_pairwise(b, b[:9])
    bad = b.copy()
    bad[3, 1] = np.nan
    with pytest.raises(CalibrationError, match=r"points_a_m\[3\] is NaN or inf"):
        fit_pairwise(bad, b)
    bad[3, 1] = np.inf
    with pytest.raises(CalibrationError, match="NaN or inf"):
        fit_pairwise(b, bad)
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 0.5]) + rng.normal(scale=1e-7, size=(10, 3))
    with pytest.raises(CalibrationError, match=r"SPW ir -> rgb: .*nearly collinear \(σ2/σ1 = "):
        fit_pairwise(line, line, label="SPW ir -> rgb")
    with pytest.raises(CalibrationError, match="coincide"):
        fit_pairwise(np.ones((5, 3)), np.ones((5, 3)))
    with pytest.raises(CalibrationError, match="non-negative"):
        fit_pairwise(b, b, -np.ones(10))
    with pytest.raises(CalibrationError, match="shape"):
        fit_pairwise(b[:, :2], b[:, :2])
    with pytest.raises(CalibrationError, match="at least 6"):
        fit_pairwise(b[:5], b[:5], min_points=6)


def test_relative_error_is_eq24() -> None:
    p = np.array([[0.0, 0.0, 2.0], [3.0, 0.0, 4.0]])
    q = p + np.array([[0.0, 0.02, 0.0], [0.0, 0.0, 0.1]])
    np.testing.assert_allclose(relative_errors(np.eye(4), p, q), [0.01, 0.02])
    with pytest.raises(CalibrationError, match="origin"):
        relative_errors(np.eye(4), np.zeros((1, 3)), q[:1])


def test_chauvenet_criterion_threshold() -> None:
    # N = 10: reject when N·P(|Z| > z) < 0.5, i.e. z > Φ⁻¹(1 − 0.025) = 1.95996
    base = np.array([-1.0, 1.0] * 4 + [0.0])  # 9 points
    for x, expect in ((1.5, False), (40.0, True)):
        e = np.concatenate([base, [x]]) + 10.0
        z = (e[-1] - e.mean()) / e.std(ddof=1)
        out = chauvenet_outliers(e)
        assert out[-1] == expect == (z > 1.959964)
        assert not out[:-1].any()
    assert not chauvenet_outliers(np.array([0.0, 5.0])).any()  # < 3 samples
    assert not chauvenet_outliers(np.full(8, 2.0)).any()  # no spread
    low = np.concatenate([np.full(20, 10.0) + np.linspace(-0.1, 0.1, 20), [0.0]])
    assert not chauvenet_outliers(low).any()  # unusually small errors are kept


def test_spw_chauvenet_removes_gross_outliers_from_both_clouds() -> None:
    rng = np.random.default_rng(5)
    truth = from_xyz_rpy(0.5, 0.1, -0.2, 0.3, -0.2, 0.1)
    b = _cloud(rng, 80)
    a = apply(truth, b) + rng.normal(scale=2e-3, size=b.shape)
    bad = np.array([3, 17, 40, 66])
    d = rng.normal(size=(4, 3))
    a[bad] += 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True)  # 30 cm detection errors
    raw = fit_pairwise(a, b)
    res = spw_chauvenet(a, b, iterations=2)
    assert not res.inliers[bad].any()
    assert res.inliers.sum() >= 70
    err_raw = np.degrees(rotation_angle_rad(raw.a_from_b[:3, :3], truth[:3, :3]))
    err = np.degrees(rotation_angle_rad(res.fit.a_from_b[:3, :3], truth[:3, :3]))
    assert err < 0.1 < err_raw
    assert np.linalg.norm(res.fit.a_from_b[:3, 3] - truth[:3, 3]) < 3e-3
    assert spw_chauvenet(a, b, iterations=0).inliers.all()
    assert len(spw_chauvenet(a, b, iterations=1).removed_per_iteration) == 1
    with pytest.raises(CalibrationError, match="iterations"):
        spw_chauvenet(a, b, iterations=-1)


def _track(name: str, stamps: list[int], frames: list[int] | None = None) -> CentreTrack:
    n = len(stamps)
    return CentreTrack(
        sensor=name,
        stamps_ns=np.array(stamps, dtype=np.int64),
        centres_m=np.arange(3 * n, dtype=np.float64).reshape(n, 3) + 1.0,
        frame_index=None if frames is None else np.array(frames),
    )


def test_association_by_stamps_mutual_nearest_within_tolerance() -> None:
    ms = 1_000_000
    a = _track("a", [0, 33 * ms, 66 * ms, 100 * ms, 133 * ms])
    b = _track("b", [1 * ms, 40 * ms, 64 * ms, 65 * ms, 200 * ms])
    ia, ib = associate(a, b, tolerance_ns=5 * ms)
    # 0↔1 ms; 33 vs 40 is 7 ms > 5; 66 ↔ 65 (mutual nearest, not 64); 100,133: none
    assert ia.tolist() == [0, 2] and ib.tolist() == [0, 3]
    ia, ib = associate(a, b, tolerance_ns=10 * ms)
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [0, 1, 3]
    ia, _ = associate(a, b, tolerance_ns=0)
    assert ia.size == 0


def test_association_unsorted_input_and_frame_index() -> None:
    a = _track("a", [30, 10, 20], frames=[3, 1, 2])
    b = _track("b", [21, 11], frames=[2, 9])
    assert a.stamps_ns.tolist() == [10, 20, 30]  # sorted on construction
    ia, ib = associate(a, b, mode="frame-index")
    assert ia.tolist() == [1] and ib.tolist() == [1]
    with pytest.raises(CalibrationError, match="no frame_index"):
        associate(a, _track("c", [1]), mode="frame-index")
    with pytest.raises(CalibrationError, match="association mode"):
        associate(a, b, mode="nearest")


def test_track_validation() -> None:
    with pytest.raises(CalibrationError, match=r"'ir': centres_m must have shape \(2, 3\)"):
        CentreTrack("ir", np.array([1, 2]), np.zeros((3, 3)))
    with pytest.raises(CalibrationError, match="integer"):
        CentreTrack("ir", np.array([1.0, 2.0]), np.zeros((2, 3)))
    with pytest.raises(CalibrationError, match=r"centres_m\[1\] is NaN"):
        CentreTrack("ir", np.array([1, 2]), np.array([[0, 0, 1.0], [np.nan, 0, 1]]))
    with pytest.raises(CalibrationError, match="covariances_m2"):
        CentreTrack("ir", np.array([1, 2]), np.ones((2, 3)), covariances_m2=np.ones((2, 9)))


def test_associate_points_interpolates_between_bracketing_samples() -> None:
    from ballcal.calibrate.tracks import associate_points

    ms = 1_000_000
    a = CentreTrack("a", np.array([0, 10, 20, 95]) * ms, np.ones((4, 3)))
    tb = np.array([0, 16, 24, 100]) * ms
    pts = np.array([[0.0, 0, 1], [1.6, 0, 1], [2.4, 0, 1], [10.0, 0, 1]])  # x = t / 10 ms
    cov = np.repeat(np.eye(3)[None], 4, axis=0) * np.array([1.0, 1, 4, 4])[:, None, None]
    b = CentreTrack("b", tb, pts, covariances_m2=cov)
    res = associate_points(a, b, tolerance_ns=1 * ms, mode="interpolate", max_gap_ns=30 * ms)
    # t=0 exact; t=10 between 0 and 16 (gap 16); t=20 between 16 and 24; t=95 gap 76 > 30
    assert res.index_a.tolist() == [0, 1, 2]
    assert res.interpolated.tolist() == [False, True, True]
    np.testing.assert_allclose(res.points_b_m[:, 0], [0.0, 1.0, 2.0])
    np.testing.assert_allclose(res.cov_b_m2[2], np.eye(3) * (0.25 + 0.25 * 4))  # type: ignore[index]
    default_gap = associate_points(a, b, tolerance_ns=1 * ms, mode="interpolate")
    assert default_gap.index_a.tolist() == [0, 1, 2]  # 2.5 x median period 16 ms = 40 ms


def test_similarity_scale_diagnostic() -> None:
    rng = np.random.default_rng(12)
    truth = from_xyz_rpy(0.2, 0.1, 0.0, 0.3, 0.1, -0.2)
    b = _cloud(rng, 50)
    a = apply(truth, b)
    assert fit_pairwise(a, b).scale == pytest.approx(1.0, abs=1e-12)
    a_scaled = 1.02 * a  # frame-a centres 2 % farther out (range bias)
    assert fit_pairwise(a_scaled, b).scale == pytest.approx(1.02, abs=1e-9)


def test_gross_outlier_gate_beats_masked_chauvenet() -> None:
    """30 % of detections on a distractor 40-60 cm away: their spread masks Chauvenet's
    mean/std test; the RANSAC gate removes them and Chauvenet then cleans the rest."""
    from ballcal.calibrate.spw import ransac_inliers

    rng = np.random.default_rng(21)
    truth = from_xyz_rpy(0.45, 0.05, 0.1, 0.03, -0.2, 0.02)
    b = _cloud(rng, 120)
    a = apply(truth, b) + rng.normal(scale=3e-3, size=b.shape)
    bad = rng.choice(120, size=36, replace=False)
    d = rng.normal(size=(36, 3))
    a[bad] += rng.uniform(0.4, 0.6, (36, 1)) * d / np.linalg.norm(d, axis=1, keepdims=True)
    mask = ransac_inliers(a, b, threshold_rel=0.05)
    assert not mask[bad].any() and mask.sum() >= 80
    plain = spw_chauvenet(a, b, iterations=2)
    gated = spw_chauvenet(a, b, iterations=2, gross_threshold_rel=0.05)
    assert gated.gross_removed >= 36 and not gated.inliers[bad].any()

    def err_mm(t: np.ndarray) -> float:
        return float(1e3 * np.linalg.norm(t[:3, 3] - truth[:3, 3]))

    assert err_mm(gated.fit.a_from_b) < 3.0 < 20.0 < err_mm(plain.fit.a_from_b)
    # clean data: the gate removes nothing
    clean = apply(truth, b) + rng.normal(scale=3e-3, size=b.shape)
    assert spw_chauvenet(clean, b, gross_threshold_rel=0.05).gross_removed == 0
