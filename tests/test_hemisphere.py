"""The 2D LiDAR hemisphere: the side-free pose fit, the refusal of ambiguous data, and a
walk that crosses the scan planes.

Truths: a known pose and analytic scan-plane geometry (noise-free detections are exact),
the mirror symmetry of in-plane-collinear data, the rig's scan planes.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ballcal.calibrate import CalibrationError, CentreTrack
from ballcal.calibrate.hemisphere import fit_scan_pose, resolve_hemispheres


def _pose(rng: np.random.Generator) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
    m[:3, 3] = rng.uniform(-1, 1, 3)
    return m


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _track(
    centre_s: np.ndarray,
    noise_m: float,
    rng: np.random.Generator,
    dt_ns: int = 40_000_000,
    stamps_ns: np.ndarray | None = None,
    sd_floor_m: float = 1e-3,
) -> CentreTrack:
    """Detections ``dt_ns`` apart (1 s: independent positions, any side may follow any),
    or at ``stamps_ns``; covariances of 1σ ``max(noise_m, sd_floor_m)``."""
    n = centre_s.shape[0]
    h = np.abs(centre_s[:, 2])
    above = np.c_[centre_s[:, :2], h] + rng.normal(0, noise_m, (n, 3))
    above[:, 2] = np.abs(above[:, 2])
    cov = np.tile(np.eye(3) * max(noise_m, sd_floor_m) ** 2, (n, 1, 1))
    return CentreTrack(
        sensor="scan",
        stamps_ns=np.arange(n, dtype=np.int64) * dt_ns if stamps_ns is None else stamps_ns,
        centres_m=above,
        covariances_m2=cov,
        alt_centres_m=above * [1, 1, -1],
        alt_covariances_m2=cov,
    )


RADII = (None, 0.3)
"""The ``|h|`` model and the cut-circle model (ball radius 0.3 m) of ``fit_scan_pose``."""


@pytest.mark.parametrize("radius_m", RADII)
@pytest.mark.parametrize("seed", range(5))
def test_side_free_pose_fit_is_exact_on_noise_free_detections(
    seed: int, radius_m: float | None
) -> None:
    rng = np.random.default_rng(seed)
    truth = _pose(rng)
    n = 60
    centre_s = np.c_[rng.uniform(2, 6, n), rng.uniform(-2, 2, n), rng.uniform(-0.28, 0.28, n)]
    q = centre_s @ truth[:3, :3].T + truth[:3, 3]
    # the cut-circle model's mean includes the fit's bound, exact as the noise vanishes
    floor = 1e-3 if radius_m is None else 1e-6
    track = _track(centre_s, 0.0, rng, dt_ns=1_000_000_000, sd_floor_m=floor)
    assert track.covariances_m2 is not None
    start = truth.copy()  # 4 deg and 10 cm off
    start[:3, :3] = Rotation.from_rotvec(rng.normal(0, 1, 3) * 0.04).as_matrix() @ truth[:3, :3]
    start[:3, 3] += rng.normal(0, 0.06, 3)
    pose, _cost, p_z = fit_scan_pose(
        track.centres_m, track.covariances_m2, q, start, track_sd_m=0.0, radius_m=radius_m
    )
    assert _angle_deg(pose, truth) < 1e-5
    np.testing.assert_allclose(pose[:3, 3], truth[:3, 3], atol=1e-7)
    np.testing.assert_allclose(p_z, centre_s[:, 2], atol=1e-7)  # the sides, signed
    # and resolve_hemispheres finds it without a start, every side right
    chosen, report, found = resolve_hemispheres(track, q, np.ones(n, dtype=bool), radius_m=radius_m)
    assert _angle_deg(found, truth) < 1e-4
    off = np.abs(centre_s[:, 2]) >= 0.02
    assert np.all(np.sign(chosen.centres_m[off, 2]) == np.sign(centre_s[off, 2]))
    assert report.above + report.below == n


@pytest.mark.parametrize("radius_m", RADII)
@pytest.mark.parametrize("seed", range(5))
def test_noisy_crossings_spread_over_the_plane_are_resolved(
    seed: int, radius_m: float | None
) -> None:
    """The ball carried through the plane at well-spread places, 1 cm detection noise,
    3 mm track noise: >= 99 % of the sides >= 2 cm off the plane right, pose within
    0.5 deg / 20 mm."""
    rng = np.random.default_rng(seed + 10)
    truth = _pose(rng)
    parts, stamps = [], []
    for k in range(8):  # eight crossings 3 s apart, each a straight 1 s pass (25 scans)
        x0, y0 = rng.uniform(2, 6), rng.uniform(-2, 2)
        direction = rng.normal(0, 1, 2) * 0.2
        s = np.linspace(-1, 1, 25)
        sign = 1.0 if k % 2 else -1.0
        parts.append(np.c_[x0 + direction[0] * s, y0 + direction[1] * s, sign * 0.28 * s])
        stamps.append(k * 3_000_000_000 + np.arange(25) * 40_000_000)
    centre_s = np.concatenate(parts)
    q = centre_s @ truth[:3, :3].T + truth[:3, 3] + rng.normal(0, 0.003, centre_s.shape)
    track = _track(centre_s, 0.01, rng, stamps_ns=np.concatenate(stamps).astype(np.int64))
    chosen, _report, pose = resolve_hemispheres(
        track, q, np.ones(len(track), dtype=bool), radius_m=radius_m
    )
    off = np.abs(centre_s[:, 2]) >= 0.02
    right = np.sign(chosen.centres_m[:, 2]) == np.sign(centre_s[:, 2])
    assert right[off].mean() >= 0.99
    assert _angle_deg(pose, truth) < 0.5
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.02


@pytest.mark.parametrize("radius_m", RADII)
def test_crossings_along_one_line_are_refused_as_ambiguous(radius_m: float | None) -> None:
    """Every crossing on the sensor's x axis (y = 0): turning the sensor 180 deg about x
    maps (x, 0, h) to (x, 0, -h), the same (x, y, |h|) with every side flipped. The
    choice must be refused, not guessed."""
    rng = np.random.default_rng(3)
    truth = _pose(rng)
    n = 80
    centre_s = np.c_[rng.uniform(2, 6, n), np.zeros(n), rng.uniform(-0.28, 0.28, n)]
    q = centre_s @ truth[:3, :3].T + truth[:3, 3]
    track = _track(centre_s, 0.002, rng, dt_ns=1_000_000_000)
    with pytest.raises(CalibrationError, match=r"scan: the hemisphere is ambiguous") as e:
        resolve_hemispheres(track, q, np.ones(n, dtype=bool), radius_m=radius_m)
    assert "\n" not in str(e.value)


def test_a_walk_crosses_every_scan_plane() -> None:
    """The car walk's waypoints alternate sides of the scan planes within
    WALK_SCAN_BAND radii; the ball is within one radius of the plane (seen by the
    scanners) at least 75 % of the time, and 0.5-1 radius off it (where a cut circle's
    radius tells the height) at least 35 %."""
    from pathlib import Path

    from ballcal.capture.trajectory import WALK_SCAN_BAND, scan_planes, walk
    from ballcal.schemas import load_rig

    rig = load_rig(Path(__file__).resolve().parents[1] / "rigs" / "car.yaml")
    planes = scan_planes(rig)
    assert len(planes) == 2
    for normal, offset in planes:  # both corner scanners are level: normal along -y
        assert abs(abs(normal[1]) - 1.0) < 1e-6
        assert np.isfinite(offset)
    r = rig.ball.radius_m
    for seed in range(3):
        traj = walk(rig, 6.7, seed=seed)
        normal, offset = planes[0]
        h = traj.points_ref_m @ normal - offset
        # every waypoint after the first is on the other side of a plane, near it
        assert np.all(np.sign(h[1:]) != np.sign(h[:-1]))
        assert np.all((np.abs(h[1:]) > 0.5 * r) & (np.abs(h[1:]) < WALK_SCAN_BAND * r))
        t = np.linspace(0, 6.7, 400)
        a = np.abs(traj.position(t) @ normal - offset) / r
        assert (a < 1).mean() > 0.75, (a < 1).mean()
        assert ((a > 0.5) & (a < 1)).mean() > 0.35, ((a > 0.5) & (a < 1)).mean()


def test_a_refused_2d_lidar_gets_one_warning_naming_it_and_why() -> None:
    """The car rig's front and left cameras see the ball; corner_left's detections all
    lie on its x axis (ambiguous, as above) and corner_right has none: calibrating with
    the rig leaves both out, corner_left with one warning that names it and the
    ambiguity (not also "without detections"), corner_right with its own."""
    from dataclasses import replace
    from pathlib import Path

    from ballcal.capture.camera import ref_from_sensor_matrix
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.schemas import load_rig

    rig = load_rig(Path(__file__).resolve().parents[1] / "rigs" / "car.yaml")
    rng = np.random.default_rng(5)
    n = 60
    scan_pose = ref_from_sensor_matrix(rig.sensor("corner_left"))
    centre_s = np.c_[rng.uniform(2, 5, n), np.zeros(n), rng.uniform(-0.28, 0.28, n)]
    ball_ref = centre_s @ scan_pose[:3, :3].T + scan_pose[:3, 3]
    stamps = np.arange(n, dtype=np.int64) * 1_000_000_000 + 1_000_000_000
    scan = _track(centre_s, 0.002, rng, stamps_ns=stamps)
    tracks = {"corner_left": replace(scan, sensor="corner_left")}
    for name in ("front", "left"):  # the ball held still around each scan
        pose = ref_from_sensor_matrix(rig.sensor(name))
        c = (np.repeat(ball_ref, 2, axis=0) - pose[:3, 3]) @ pose[:3, :3]
        cam_stamps = np.repeat(stamps, 2) + np.tile([-20_000_000, 20_000_000], n)
        tracks[name] = CentreTrack(
            name,
            cam_stamps,
            c + rng.normal(0, 0.001, c.shape),
            np.tile(np.eye(3) * 1e-6, (2 * n, 1, 1)),
        )
    calib = calibrate_with_rig(tracks, rig, "front", {})
    assert "corner_left" in calib.uncalibrated and "corner_right" in calib.uncalibrated
    left = [w for w in calib.warnings if "corner_left" in w]
    assert len(left) == 1, left
    assert left[0].startswith("corner_left: a 2D LiDAR, not calibrated: the hemisphere is ambig")
    assert "\n" not in left[0]
    right = [w for w in calib.warnings if "corner_right" in w]
    assert len(right) == 1 and "without detections in the centres log" in right[0], right
    assert "left" in calib.sensors
