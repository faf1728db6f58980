"""The 2D LiDAR's cut-circle model in the joint solve (calibrate/joint_scan.py).

Truths: the circle a plane cuts from a ball (analytic), a known pose, and scans
ray-cast analytically against the cut circle and fitted by the detector's own circle
fit (``detect.lidar2d.fit_circle_ranges``, with its bound ρ ≤ r), so the observations
carry the detector's real noise, correlation and clipping at the ball's equator.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ballcal.calibrate import CentreTrack
from ballcal.calibrate.joint import joint_solve
from ballcal.calibrate.joint_scan import (
    bound_shortfall,
    cut_radius,
    scan_observations,
    scan_predict,
)
from ballcal.detect.lidar2d import CircleFit, fit_circle_ranges, hemisphere_hypotheses

R = 0.3
NOISE_M = 0.012
STEP_RAD = np.radians(0.5)


def _pose(rng: np.random.Generator) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
    m[:3, 3] = rng.uniform(-1, 1, 3)
    return m


@pytest.mark.parametrize("seed", range(4))
def test_scan_observations_invert_the_detectors_hypotheses(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for rho in (0.03, 0.15, 0.29, 0.2999):
        a = rng.normal(size=(3, 3)) * 5e-3
        cov = a @ a.T
        fit = CircleFit(rng.uniform(-3, 3, 2), rho, cov, 0.0, np.zeros(3))
        above, below, cov_a, cov_b = hemisphere_hypotheses(fit, R)
        for c, cc in ((above, cov_a), (below, cov_b)):
            obs, ocov = scan_observations(c[None], cc[None], R)
            np.testing.assert_allclose(obs[0], [*fit.centre_xy_m, rho], atol=1e-12)
            np.testing.assert_allclose(ocov[0], cov, rtol=1e-6, atol=1e-14)


def test_cut_radius_is_the_circle_the_plane_cuts_and_its_derivatives() -> None:
    z = np.linspace(-0.99 * R, 0.99 * R, 41)
    rho = cut_radius(z, R)[0]
    # where the plane cuts the ball: points of the sphere at height −z below its centre
    inside = np.abs(z) <= R * np.sqrt(1 - 0.1**2)
    np.testing.assert_allclose(rho[inside] ** 2 + z[inside] ** 2, R * R, rtol=1e-12)
    e = 1e-7
    zz = np.concatenate([z, [-1.2 * R, 1.2 * R]])  # beyond the ball: the linear continuation
    _, d_z2, d_r2 = cut_radius(zz, R)
    np.testing.assert_allclose(
        (cut_radius(zz + e, R)[0] - cut_radius(zz - e, R)[0]) / (2 * e), d_z2, rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        (cut_radius(zz, R + e)[0] - cut_radius(zz, R - e)[0]) / (2 * e), d_r2, rtol=1e-5
    )
    # continuous and smooth where the linear piece takes over
    z_c = R * np.sqrt(1 - 0.1**2)
    lo, hi = cut_radius(np.array([z_c - 1e-9, z_c + 1e-9]), R)[:2]
    assert abs(lo[0] - lo[1]) < 1e-7 and abs(hi[0] - hi[1]) < 1e-5
    # scan_predict: the same ρ, scaled with the ranges, and its Jacobians (with and
    # without the bound's term)
    p = np.c_[np.full(6, 2.0), np.linspace(-1, 1, 6), [-0.29, -0.1, -0.01, 0.0, 0.05, 0.2]]
    k = np.full(6, 1.01)
    pred, m, _, _ = scan_predict(p, k, R, True)
    np.testing.assert_allclose(pred, 1.01 * np.c_[p[:, :2], cut_radius(p[:, 2], R)[0]])
    gain = np.random.default_rng(1).normal(size=(6, 3))
    gain[:, 2] = 1.0
    sig = np.full(6, 0.012)
    for extra in ((), (gain, sig)):
        _, m, d_radius, _ = scan_predict(p, k, R, True, *extra)
        for a in range(3):
            dp = np.zeros(3)
            dp[a] = e
            num = (
                scan_predict(p + dp, k, R, False, *extra)[0]
                - scan_predict(p - dp, k, R, False, *extra)[0]
            ) / (2 * e)
            np.testing.assert_allclose(m[:, :, a], num, atol=1e-6)
        num = (
            scan_predict(p, k, R + e, False, *extra)[0]
            - scan_predict(p, k, R - e, False, *extra)[0]
        ) / (2 * e)
        np.testing.assert_allclose(d_radius, num, atol=1e-6)


def test_bound_shortfall_is_the_mean_a_clipped_gaussian_gives_up() -> None:
    """m(a) = E[max(ε − a, 0)] against a Monte Carlo of Gaussian fit errors, and the
    model's mean against the mean of ρ̂ = min(ρ + ε, R) (the fit's bound)."""
    rng = np.random.default_rng(7)
    eps = rng.normal(0, 0.012, 400_000)
    for a in (0.0, 0.005, 0.012, 0.03):
        short, _ = bound_shortfall(np.array([a]), np.array([0.012]))
        assert abs(short[0] - np.mean(np.maximum(eps - a, 0.0))) < 5e-5, a
    for z in (0.0, 0.04, 0.08):
        rho = float(np.sqrt(R * R - z * z))
        pred, _, _, _ = scan_predict(
            np.array([[2.0, 0.0, z]]),
            np.ones(1),
            R,
            False,
            np.array([[0.0, 0.0, 1.0]]),
            np.array([0.012]),
        )
        assert abs(pred[0, 2] - np.mean(np.minimum(rho + eps, R))) < 1e-4, z


def _scan_of(centre_s: np.ndarray, rng: np.random.Generator, noise_m: float) -> CircleFit | None:
    """The detector's circle fit of a scan ray-cast against the circle the sensor's x-y
    plane cuts from the ball at ``centre_s`` (sensor frame), rays every 0.5°."""
    rho = np.sqrt(R * R - centre_s[2] ** 2)
    c = centre_s[:2]
    dist = float(np.linalg.norm(c))
    half = np.arcsin(min(rho / dist, 1.0))
    mid = np.arctan2(c[1], c[0])
    ang = np.arange(np.ceil((mid - half) / STEP_RAD), np.floor((mid + half) / STEP_RAD) + 1)
    u = np.c_[np.cos(ang * STEP_RAD), np.sin(ang * STEP_RAD)]
    cu = u @ c
    disc = rho * rho - dist * dist + cu * cu
    u, cu, disc = u[disc > 0], cu[disc > 0], disc[disc > 0]
    if u.shape[0] < 4:
        return None
    rng_m = cu - np.sqrt(disc) + rng.normal(0, noise_m, cu.size) if noise_m else cu - np.sqrt(disc)
    return fit_circle_ranges(u * rng_m[:, None], range_noise_m=max(noise_m, 1e-3), max_radius_m=R)


def _rig_tracks(seed: int, noise_m: float) -> tuple[dict[str, CentreTrack], np.ndarray, np.ndarray]:
    """A reference sensor seeing the ball (3D points, 2 mm) and a 2D LiDAR whose plane the
    ball crosses again and again; the LiDAR's detections the detector's circle fits, the
    side the true one (as ``resolve_hemispheres`` chooses). Returns (tracks, true
    ref_from_scan, a start 1° / 30 mm off)."""
    rng = np.random.default_rng(seed)
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_euler("xyz", rng.uniform(-20, 20, 3), degrees=True).as_matrix()
    truth[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    n = 400
    t_s = np.arange(n) / 30.0
    # in the scanner's frame: wandering 2-5 m ahead, ±2 m across, crossing its plane
    path = np.c_[
        3.5 + 1.5 * np.sin(0.31 * t_s + rng.uniform(0, 6)),
        2.0 * np.sin(0.47 * t_s + rng.uniform(0, 6)),
        0.35 * np.sin(2.1 * t_s + rng.uniform(0, 6)),
    ]
    ref_pts = path @ truth[:3, :3].T + truth[:3, 3]
    stamps = (t_s * 1e9).astype(np.int64)
    cam_noise = 0.002 if noise_m else 0.0
    cam = CentreTrack(
        sensor="cam",
        stamps_ns=stamps,
        centres_m=ref_pts + rng.normal(0, 1, ref_pts.shape) * cam_noise,
        covariances_m2=np.tile(np.eye(3) * max(cam_noise, 1e-4) ** 2, (n, 1, 1)),
    )
    cen, cov, st = [], [], []
    for i in range(n):
        if abs(path[i, 2]) >= R or i % 2:  # the scanner at 15 Hz
            continue
        fit = _scan_of(path[i], rng, noise_m)
        if fit is None:
            continue
        above, below, cov_a, cov_b = hemisphere_hypotheses(fit, R)
        up = path[i, 2] >= 0
        cen.append(above if up else below)
        cov.append(cov_a if up else cov_b)
        st.append(stamps[i])
    scan = CentreTrack(
        sensor="scan",
        stamps_ns=np.asarray(st, dtype=np.int64),
        centres_m=np.asarray(cen),
        covariances_m2=np.asarray(cov),
    )
    start = truth.copy()
    start[:3, :3] = Rotation.from_rotvec(np.radians(1.0) * np.array([0.6, 0.0, 0.8])).as_matrix()
    start[:3, :3] = start[:3, :3] @ truth[:3, :3]
    start[:3, 3] += [0.03, -0.01, 0.0]
    return {"cam": cam, "scan": scan}, truth, start


def _errors(est: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    ang = np.degrees(Rotation.from_matrix(est[:3, :3] @ truth[:3, :3].T).magnitude())
    return float(ang), float(1e3 * np.linalg.norm(est[:3, 3] - truth[:3, 3]))


def test_noise_free_scans_give_the_pose_exactly() -> None:
    tracks, truth, start = _rig_tracks(0, 0.0)
    res = joint_solve(
        tracks,
        "cam",
        detector_radius_m=R,
        lidar_sensors=["scan"],
        scan_sensors=["scan"],
        initial={"scan": start},
    )
    rot, t_mm = _errors(res.sensors["scan"].ref_from_sensor, truth)
    assert rot < 1e-4 and t_mm < 1e-3, (rot, t_mm)


@pytest.mark.parametrize("seed", range(3))
def test_cut_circle_model_against_the_true_pose(seed: int) -> None:
    """With the detector's noisy circle fits, the cut-circle model's pose is within the
    issue's 2D target, its covariance honest (the 6-dof normalised error below the
    chi-square 99.9 % point), and no worse than the chosen-side centres as 3D points."""
    tracks, truth, start = _rig_tracks(seed, NOISE_M)
    common = {"detector_radius_m": R, "lidar_sensors": ["scan"], "initial": {"scan": start}}
    res = joint_solve(tracks, "cam", scan_sensors=["scan"], **common)  # type: ignore[arg-type]
    point = joint_solve(tracks, "cam", **common)  # type: ignore[arg-type]
    js = res.sensors["scan"]
    rot, t_mm = _errors(js.ref_from_sensor, truth)
    assert rot < 0.3 and t_mm < 10.0, (rot, t_mm)
    e = np.concatenate(
        [
            js.ref_from_sensor[:3, 3] - truth[:3, 3],
            Rotation.from_matrix(js.ref_from_sensor[:3, :3] @ truth[:3, :3].T).as_rotvec(),
        ]
    )
    nees = float(e @ np.linalg.solve(js.covariance, e))
    assert nees < 22.46, nees  # chi2(6) 99.9 %
    assert 0.4 < js.noise_scale < 1.2, js.noise_scale  # the fit's covariances: not optimistic
    p_rot, p_t = _errors(point.sensors["scan"].ref_from_sensor, truth)
    assert rot <= p_rot + 0.02 and t_mm <= p_t + 1.0, ((rot, t_mm), (p_rot, p_t))


# --------------------------------------------------------------------------- end to end


def _scanner_rig() -> Any:
    """The ``car`` preset's front and left cameras (at half resolution, to keep the test
    quick) and its two corner 2D LiDARs."""
    from dataclasses import replace

    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    rig = load_rig(resolve_rig("car"))
    sensors = []
    for s in rig.sensors:
        if s.name not in ("front", "left", "corner_left", "corner_right"):
            continue
        if s.modality.is_camera:
            k = s.camera_matrix.copy()
            k[:2] *= 0.5
            k[0, 2], k[1, 2] = 319.5, 179.5
            s = replace(s, width_px=640, height_px=360, camera_matrix=k)
        sensors.append(s)
    return replace(rig, sensors=tuple(sensors))


@pytest.mark.parametrize("seed", range(3))
def test_simulated_scanners_calibrate_against_the_simulator_truth(
    seed: int, tmp_path: Path
) -> None:
    """Simulate, detect and calibrate two cameras and two 2D LiDARs: each 2D LiDAR is
    calibrated (hemisphere chosen, cut-circle model in the joint solve) within 0.6° /
    15 mm of the simulator's pose. (Two half-resolution cameras give a poorer ball
    track than the preset's four; the chosen sides as 3D points missed 15 mm on seed 0.)"""
    from ballcal.capture import simulate
    from ballcal.detect.log import detect_log
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses, pose_error

    rig = _scanner_rig()
    log, centres = tmp_path / "scan.mcap", tmp_path / "scan.centres.mcap"
    simulate(rig, log, frames=200, seed=seed)
    detect_log(log, centres, detector="hough")
    result = calibrate_with_rig(load_centres(centres), rig, "front", {})
    truth = ground_truth_poses(log)
    assert result.joint is not None
    for name in ("corner_left", "corner_right"):
        assert any(w.startswith(f"{name}: hemisphere chosen") for w in result.warnings)
        assert name in result.joint.sensors
        err = pose_error(result.sensors[name].final, truth[name])
        assert err.rot_err_deg < 0.6 and err.trans_err_mm < 15.0, (name, err)
