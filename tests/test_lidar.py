"""LiDAR: rig validation, the simulator's geometry, the sphere fit, detection and calibration.

Truths: analytic ray-sphere and ray-box intersections, noise-free points on a sphere,
the simulator's ground truth and its rig poses.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal.capture.lidar import (
    cast_static,
    column_times_s,
    ray_directions,
    simulate_sweep,
    sweep_message,
)
from ballcal.capture.scene import Scene
from ballcal.detect.lidar import (
    LidarBackground,
    LidarTrack,
    detect_sweep,
    fit_lidar_sphere,
    ransac_sphere,
    refine_sphere,
    sphere_from_three,
)
from ballcal.schemas import (
    SchemaError,
    decode_laser_scan,
    decode_point_cloud,
    dump_rig,
    parse_rig,
    rig_from_dict,
)
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, Rig

CAM = {
    "name": "cam",
    "modality": "rgb",
    "resolution": [640, 480],
    "camera_matrix": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]],
    "working_range_m": [0.5, 8.0],
}
# a level LiDAR looking where the camera looks (x_lidar = z_cam, z_lidar = -y_cam)
LEVEL_QUAT = [0.5, -0.5, 0.5, 0.5]


def _lidar3d(**lidar: Any) -> dict[str, Any]:
    block = {"beams": 64, "vertical_fov_deg": [-22.5, 22.5], "columns": 1024}
    block.update(lidar)
    return {"name": "lid", "modality": "lidar3d", "lidar": block}


def _rig(*sensors: dict[str, Any], radius: float = 0.2) -> dict[str, Any]:
    return {
        "name": "t",
        "reference": "cam",
        "ball": {"radius_m": radius},
        "sensors": [CAM, *sensors],
    }


def _error(data: Any) -> str:
    with pytest.raises(SchemaError) as info:
        rig_from_dict(data, origin="rig.yaml")
    msg = str(info.value)
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------------------- rig


def test_lidar_sensors_round_trip() -> None:
    rig = rig_from_dict(
        _rig(
            _lidar3d(range_noise_m=0.02, dropout=0.05, range_m=[0.5, 80.0]),
            {
                "name": "scan",
                "modality": "lidar2d",
                "frame_rate_hz": 25,
                "lidar": {"angle_range_deg": [-135, 135], "angular_resolution_deg": 0.5},
            },
            {
                "name": "vlp",
                "modality": "lidar3d",
                "lidar": {
                    "beams": 4,
                    "vertical_angles_deg": [-3.0, -1.0, 1.0, 3.0],
                    "horizontal_resolution_deg": 0.2,
                },
            },
        )
    )
    lid, scan, vlp = rig.sensor("lid"), rig.sensor("scan"), rig.sensor("vlp")
    assert lid.modality is Modality.LIDAR3D and lid.lidar is not None
    assert lid.lidar.beams == 64 and lid.lidar.columns == 1024
    assert lid.lidar.elevations_deg[0] == -22.5 and lid.lidar.elevations_deg[-1] == 22.5
    assert lid.topics.image == "/lid/points" and scan.topics.image == "/scan/scan"
    assert scan.lidar is not None and scan.lidar.columns == 541 and scan.lidar.beams == 1
    assert vlp.lidar is not None and vlp.lidar.columns == 1800
    assert not lid.modality.is_camera and lid.modality.is_lidar
    again = parse_rig(dump_rig(rig))
    assert again == rig
    assert again.sensor("vlp").lidar == vlp.lidar


@pytest.mark.parametrize(
    ("sensor", "fragments"),
    [
        (_lidar3d(bogus=1), ["sensors[1].lidar.bogus", "unknown key"]),
        (_lidar3d(beams=0), ["sensors[1].lidar.beams", "positive integer"]),
        (_lidar3d(beams=1000), ["sensors[1].lidar.beams", "at most 256"]),
        (_lidar3d(columns=8), ["sensors[1].lidar.columns", "at least 16"]),
        (_lidar3d(range_noise_m=-0.1), ["sensors[1].lidar.range_noise_m", ">= 0"]),
        (_lidar3d(dropout=1.5), ["sensors[1].lidar.dropout", "<= 0.9"]),
        (_lidar3d(range_m=[5.0, 1.0]), ["sensors[1].lidar.range_m", "0 < min < max"]),
        (
            _lidar3d(vertical_angles_deg=[0.0, 1.0]),
            ["sensors[1].lidar", "exactly one of vertical_fov_deg, vertical_angles_deg"],
        ),
        (
            {
                "name": "l",
                "modality": "lidar3d",
                "lidar": {"beams": 3, "vertical_angles_deg": [0, 1], "columns": 100},
            },
            ["sensors[1].lidar.vertical_angles_deg", "one elevation per beam (3)"],
        ),
        (
            _lidar3d(horizontal_resolution_deg=0.7),
            ["sensors[1].lidar", "exactly one of columns, horizontal_resolution_deg"],
        ),
        (
            {**_lidar3d(), "resolution": [640, 480]},
            ["sensors[1].resolution", "no resolution for a lidar3d sensor"],
        ),
        ({"name": "l", "modality": "lidar3d"}, ["sensors[1].lidar", "missing required key"]),
        (
            {**CAM, "name": "cam2", "lidar": {"beams": 4}},
            ["sensors[1].lidar", "no lidar block for a rgb camera"],
        ),
        (
            {"name": "s", "modality": "lidar2d", "lidar": {"angle_range_deg": [-90, 90]}},
            ["sensors[1].lidar.angular_resolution_deg", "missing required key"],
        ),
        (
            {
                "name": "s",
                "modality": "lidar2d",
                "lidar": {"angle_range_deg": [-90, 90], "angular_resolution_deg": 30},
            },
            ["sensors[1].lidar.angular_resolution_deg", "between 16 and"],
        ),
        (
            {**_lidar3d(), "source": {"type": "device", "device": 0}},
            ["sensors[1].source.type", "sim for a lidar3d sensor"],
        ),
    ],
)
def test_lidar_rig_errors_are_one_line_naming_the_key(
    sensor: dict[str, Any], fragments: list[str]
) -> None:
    msg = _error(_rig(sensor))
    assert msg.startswith("rig.yaml: ")
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"


def test_a_lidar_cannot_be_the_reference() -> None:
    data = _rig(_lidar3d())
    data["reference"] = "lid"
    assert "a camera sensor" in _error(data)


# --------------------------------------------------------------------------- simulator


def _sensor(rig_data: dict[str, Any], name: str = "lid") -> Any:
    return rig_from_dict(rig_data).sensor(name)


def _with_pose(sensor: dict[str, Any], t_m: list[float], quat: list[float]) -> dict[str, Any]:
    return {**sensor, "ref_from_sensor": {"t_m": t_m, "quat_xyzw": quat}}


def test_ray_directions_follow_the_scan_pattern() -> None:
    s = _sensor(_rig(_lidar3d(beams=3, vertical_fov_deg=[-10, 10], columns=360)))
    d = ray_directions(s.lidar)
    assert d.shape == (3, 360, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    # column 180 looks along +x (azimuth -180 + 180), the middle beam is level
    np.testing.assert_allclose(d[1, 180], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(
        d[2, 270], [0.0, np.cos(np.radians(10)), np.sin(np.radians(10))], atol=1e-12
    )
    t = column_times_s(s)
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.1 * 359 / 360)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sweep_of_a_ball_at_rest_matches_analytic_ray_sphere(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pose = [float(v) for v in rng.uniform(-0.5, 0.5, 3)]
    s = _sensor(_rig(_with_pose(_lidar3d(beams=32, columns=720), pose, LEVEL_QUAT)))
    m = s.ref_from_sensor.matrix
    centre_s = np.array([rng.uniform(2.0, 6.0), rng.uniform(-1.0, 1.0), rng.uniform(-0.5, 0.5)])
    centre_ref = m[:3, :3] @ centre_s + m[:3, 3]
    r = 0.2
    sweep = simulate_sweep(s, None, centre_ref, r, rng, noise=False)
    xyz, _, ring, _ = sweep.points()
    # every return is on the sphere (there is nothing else to hit)
    np.testing.assert_allclose(np.linalg.norm(xyz - centre_s, axis=1), r, atol=1e-9)
    # and every ray whose line passes within r of the centre, in front, returns
    d = ray_directions(s.lidar).reshape(-1, 3)
    along = d @ centre_s
    miss2 = centre_s @ centre_s - along**2
    expect = (miss2 < r * r) & (along > 0)
    assert int(expect.sum()) == xyz.shape[0] == sweep.ball_points >= 10
    # the near intersection: the range is |c|cos(a) - sqrt(r^2 - |c|^2 sin^2(a))
    rng_m = along[expect] - np.sqrt(r * r - miss2[expect])
    got = np.sort(np.linalg.norm(xyz, axis=1))
    np.testing.assert_allclose(got, np.sort(rng_m), atol=1e-9)
    assert set(ring.tolist()) <= set(range(32))


def test_moving_ball_is_skewed_by_the_column_times() -> None:
    s = _sensor(_rig(_with_pose(_lidar3d(beams=64, columns=2048), [0, 0, 0], LEVEL_QUAT)))
    m = s.ref_from_sensor.matrix
    times = column_times_s(s)
    start_s = np.array([4.0, 0.0, 0.0])
    v_s = np.array([0.0, 20.0, 0.0])  # 20 m/s sideways: millimetres of skew across the ball
    centres_s = start_s + times[:, None] * v_s
    centres_ref = centres_s @ m[:3, :3].T + m[:3, 3]
    r = 0.2
    sweep = simulate_sweep(s, None, centres_ref, r, np.random.default_rng(0), noise=False)
    ok = np.isfinite(sweep.ranges_m)
    b, c = np.nonzero(ok)
    pts = sweep.directions[b, c] * sweep.ranges_m[b, c][:, None]
    # each return lies on the ball where it was at that column's time ...
    np.testing.assert_allclose(np.linalg.norm(pts - centres_s[c], axis=1), r, atol=1e-9)
    # ... and not on a ball frozen at one instant
    frozen = np.linalg.norm(pts - centres_s[c].mean(axis=0), axis=1)
    assert np.abs(frozen - r).max() > 1e-3


def test_static_ranges_hit_the_room_walls() -> None:
    scene = Scene(
        room_lo_m=np.array([-3.0, -2.0, -4.0]), room_hi_m=np.array([5.0, 1.5, 6.0]), clutter="none"
    )
    origin = np.array([0.5, 0.0, 1.0])
    d = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0], [0.6, 0.0, 0.8]])
    t = cast_static(scene, origin, d)
    # +x wall at 5, -x at -3, floor (+y) at 1.5, -z at -4, then the diagonal to the +z wall
    np.testing.assert_allclose(t, [4.5, 3.5, 1.5, 5.0, min(4.5 / 0.6, 5.0 / 0.8)], atol=1e-12)


def test_noise_dropouts_and_mixed_pixels() -> None:
    s = _sensor(
        _rig(
            _with_pose(
                _lidar3d(range_noise_m=0.02, dropout=0.1, mixed_pixels=1.0, beam_divergence_mrad=5),
                [0, 0, 0],
                LEVEL_QUAT,
            )
        )
    )
    scene = Scene.default(clutter="none")
    centre_ref = np.array([0.0, 0.0, 3.0])  # 3 m ahead in the reference (optical) frame
    clean = simulate_sweep(s, scene, centre_ref, 0.2, np.random.default_rng(1), noise=False)
    noisy = simulate_sweep(s, scene, centre_ref, 0.2, np.random.default_rng(1))
    both = np.isfinite(clean.ranges_m) & np.isfinite(noisy.ranges_m) & ~noisy.mixed
    diff = (noisy.ranges_m - clean.ranges_m)[both]
    assert abs(float(np.std(diff)) - 0.02) < 0.002
    lost = np.isfinite(clean.ranges_m) & ~np.isfinite(noisy.ranges_m)
    assert 0.08 < lost.sum() / np.isfinite(clean.ranges_m).sum() < 0.12
    # mixed returns: at the ball's edge, between the ball and the wall behind it
    assert 3 <= int(noisy.mixed.sum()) < clean.ball_points
    assert not clean.mixed.any()


def test_sweep_messages_round_trip() -> None:
    rig = rig_from_dict(
        _rig(
            _lidar3d(beams=16, columns=256),
            {
                "name": "scan",
                "modality": "lidar2d",
                "lidar": {"angle_range_deg": [-90, 90], "angular_resolution_deg": 1.0},
            },
        )
    )
    s3, s2 = rig.sensor("lid"), rig.sensor("scan")
    scene = Scene.default(clutter="none")
    sw = simulate_sweep(s3, scene, np.array([0.0, 0.0, 3.0]), 0.2, np.random.default_rng(0))
    msg = sweep_message(s3, sw, 123_000_000_000)
    assert msg.DESCRIPTOR.full_name == "foxglove.PointCloud"
    cloud = decode_point_cloud(msg)
    xyz, _, ring, t_ns = sw.points()
    np.testing.assert_allclose(cloud.xyz_m, xyz, atol=1e-5)  # float32 on the wire
    np.testing.assert_array_equal(cloud.ring, ring)
    np.testing.assert_array_equal(cloud.t_ns, t_ns)
    assert cloud.stamp_ns == 123_000_000_000 and cloud.frame_id == "lid"
    sw2 = simulate_sweep(s2, scene, np.array([0.0, 0.0, 3.0]), 0.2, np.random.default_rng(0))
    scan = sweep_message(s2, sw2, 5)
    assert scan.DESCRIPTOR.full_name == "foxglove.LaserScan"
    angles, ranges = decode_laser_scan(scan)
    np.testing.assert_allclose(angles, np.radians(np.arange(-90, 91, 1.0)), atol=1e-12)
    np.testing.assert_array_equal(np.isnan(ranges), np.isnan(sw2.ranges_m[0]))


# --------------------------------------------------------------------------- sphere fit


def _cap(centre: np.ndarray, r: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Points on the half of the sphere facing the origin."""
    toward = -centre / np.linalg.norm(centre)
    pts = []
    while len(pts) < n:
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        if u @ toward > 0.2:
            pts.append(centre + r * u)
    return np.array(pts)


@pytest.mark.parametrize("seed", range(5))
def test_known_radius_fits_are_exact_on_noise_free_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    centre = rng.uniform([-2, -2, 3], [2, 2, 8])
    r = float(rng.uniform(0.05, 0.5))
    pts = _cap(centre, r, 40, rng)
    a, b = sphere_from_three(pts[:3], r)  # type: ignore[misc]
    assert min(np.linalg.norm(a - centre), np.linalg.norm(b - centre)) < 1e-9
    c, res, _ = refine_sphere(pts, r, centre + rng.normal(0, 0.02, 3))
    np.testing.assert_allclose(c, centre, atol=1e-10)
    assert np.abs(res).max() < 1e-10
    # RANSAC with 30 % outliers in front of the ball: exact on the inliers
    outliers = centre * rng.uniform(0.5, 0.9, (17, 1)) + rng.normal(0, 0.1, (17, 3))
    mixed = np.concatenate([pts, outliers])
    found = ransac_sphere(mixed, r, rng, band_m=1e-6)
    assert found is not None
    assert found[1][:40].all() and not found[1][40:].any()
    fit = fit_lidar_sphere(mixed, r, rng, range_noise_m=1e-4)
    assert fit is not None
    np.testing.assert_allclose(fit.centre_m, centre, atol=1e-10)
    assert fit.inliers.sum() == 40


def test_sphere_from_three_refuses_a_circle_wider_than_the_ball() -> None:
    pts = np.array([[1.0, 0, 5], [-1.0, 0, 5], [0, 1.0, 5]])
    assert sphere_from_three(pts, 0.5) is None
    assert sphere_from_three(np.array([[0, 0, 1.0], [0, 0, 2.0], [0, 0, 3.0]]), 5.0) is None


def test_fit_covariance_matches_the_scatter_of_range_noise() -> None:
    rng = np.random.default_rng(3)
    centre, r, sigma = np.array([0.3, -0.2, 5.0]), 0.2, 0.01
    errs, covs = [], []
    for _ in range(200):
        pts = _cap(centre, r, 60, rng)
        rays = pts / np.linalg.norm(pts, axis=1, keepdims=True)
        pts = pts + rays * rng.normal(0, sigma, (pts.shape[0], 1))  # range noise
        fit = fit_lidar_sphere(pts, r, rng, range_noise_m=sigma)
        assert fit is not None
        errs.append(fit.centre_m - centre)
        covs.append(fit.covariance_m2)
    e = np.array(errs)
    chi2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(np.array(covs)), e)
    assert 0.7 < chi2.mean() / 3 < 1.4
    assert np.linalg.norm(e.mean(axis=0)) < 3 * np.sqrt(np.trace(np.cov(e.T)) / len(e))  # no bias


# --------------------------------------------------------------------------- detection


def _detect_run(seed: int, beams: int, distance_m: float) -> tuple[np.ndarray, dict[int, int]]:
    """Ball walked sideways at ``distance_m`` in a cluttered room; per-sweep 3D errors."""
    s = _sensor(
        _rig(
            _with_pose(
                _lidar3d(beams=beams, columns=1024, range_noise_m=0.02, dropout=0.02),
                [0.0, 0.0, 0.0],
                LEVEL_QUAT,
            ),
            radius=0.2,
        )
    )
    scene = Scene.default(clutter="moderate", seed=seed)
    rng = np.random.default_rng(seed)
    times = column_times_s(s)
    m_inv = np.linalg.inv(s.ref_from_sensor.matrix)
    n = 30
    clouds, truth = [], []
    y0 = rng.uniform(-0.3, 0.3)
    for k in range(n):
        t = k * 0.1 + times
        # ref (optical) frame: x right, y down, z forward; 0.5 m/s to the right
        centre_ref = np.stack(
            [-0.8 + 0.5 * t, np.full_like(t, y0), np.full_like(t, distance_m)], axis=1
        )
        sw = simulate_sweep(s, scene, centre_ref, 0.2, np.random.default_rng([seed, k]))
        clouds.append(decode_point_cloud(sweep_message(s, sw, k * 100_000_000)))
        truth.append((centre_ref, m_inv))
    bg = LidarBackground(s)
    for c in clouds:
        bg.add(c)
    track = LidarTrack()
    errs, reasons = [], {}
    for k, cloud in enumerate(clouds):
        det = detect_sweep(s, cloud, bg, 0.2, track=track, seed=k)
        obs = det.observation
        if not obs.detected:
            reasons[obs.reason] = reasons.get(obs.reason, 0) + 1
            continue
        t_s = (det.stamp_ns - cloud.stamp_ns) * 1e-9
        centre_ref = truth[k][0]
        c_ref = np.array([np.interp(t_s, times, centre_ref[:, i]) for i in range(3)])
        m = truth[k][1]
        errs.append(np.linalg.norm(obs.centre_m - (m[:3, :3] @ c_ref + m[:3, 3])))
    return np.array(errs), reasons


@pytest.mark.parametrize("seed", range(4))
def test_detection_against_simulator_ground_truth(seed: int) -> None:
    errs, reasons = _detect_run(seed, beams=64, distance_m=4.0)
    assert errs.size >= 28, reasons
    assert np.median(errs) < 0.006 and errs.max() < 0.02


def test_no_ball_gives_not_found() -> None:
    s = _sensor(_rig(_with_pose(_lidar3d(beams=16, columns=512), [0, 0, 0], LEVEL_QUAT)))
    scene = Scene.default(clutter="moderate")
    far = np.array([0.0, -50.0, 0.0])  # far outside the room: nothing but the walls
    clouds = [
        decode_point_cloud(
            sweep_message(
                s, simulate_sweep(s, scene, far, 0.2, np.random.default_rng(k)), k * 10**8
            )
        )
        for k in range(5)
    ]
    bg = LidarBackground(s)
    for c in clouds:
        bg.add(c)
    det = detect_sweep(s, clouds[0], bg, 0.2)
    assert not det.observation.detected
    assert det.observation.reason == pb.REJECT_NOT_FOUND


# --------------------------------------------------------------------------- end to end


def _small_rig() -> Rig:
    text = (Path(__file__).resolve().parents[1] / "rigs" / "figure1.yaml").read_text()
    rig = parse_rig(text)
    from dataclasses import replace

    sensors = []
    for s in rig.sensors:
        if s.lidar is not None:  # lighter sweeps keep the test quick
            s = replace(s, lidar=replace(s.lidar, columns=512, azimuth_step_deg=360 / 512))
        sensors.append(s)
    # and a 2D LiDAR scanning a level plane through the camera (the ball crosses it)
    scan = rig_from_dict(
        _rig(_with_pose(_scanner(angular_resolution_deg=0.5), [0.3, -0.4, 0.1], LEVEL_QUAT))
    ).sensor("scan")
    return replace(rig, sensors=(*sensors, scan))


def test_simulate_detect_calibrate_a_lidar_rig(tmp_path: Path) -> None:
    from ballcal.capture import simulate
    from ballcal.detect.log import detect_log
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses, pose_error
    from ballcal.schemas import open_log

    rig = _small_rig()
    log = tmp_path / "f1.mcap"
    simulate(rig, log, frames=240, seed=3)
    reader = open_log(log)
    topics = reader.topics()
    for name in ("roof", "left", "right"):
        assert topics[f"/{name}/points"].schema_name == "foxglove.PointCloud"
    centres = tmp_path / "f1.centres.mcap"
    summary = detect_log(log, centres, detector="hough")
    assert summary.sensors["roof"].detectors == {"lidar": summary.sensors["roof"].detections}
    assert summary.sensors["roof"].detections >= 70
    tracks = load_centres(centres)
    result = calibrate_with_rig(tracks, rig, "cam", {})
    truth = ground_truth_poses(log)
    for name in ("roof", "left", "right"):
        err = pose_error(result.sensors[name].final, truth[name])
        assert err.trans_err_mm < 10.0 and err.rot_err_deg < 0.2, (name, err)
    # the 2D LiDAR: both hypotheses in the centres log, the side chosen by the calibration
    assert tracks["scan"].alt_centres_m is not None
    assert any(w.startswith("scan: hemisphere chosen") for w in result.warnings)
    err = pose_error(result.sensors["scan"].final, truth["scan"])
    assert err.trans_err_mm < 30.0 and err.rot_err_deg < 1.2, err  # 2D: h is noisy near the plane


# --------------------------------------------------------------------------- 2D LiDAR


def _scanner(**lidar: Any) -> dict[str, Any]:
    block = {"angle_range_deg": [-135, 135], "angular_resolution_deg": 0.25}
    block.update(lidar)
    return {"name": "scan", "modality": "lidar2d", "frame_rate_hz": 25, "lidar": block}


@pytest.mark.parametrize("seed", range(4))
def test_circle_fit_and_hypotheses_are_exact_on_noise_free_scans(seed: int) -> None:
    from ballcal.detect.lidar2d import detect_scan

    rng = np.random.default_rng(seed)
    s = _sensor(_rig(_with_pose(_scanner(), [0, 0, 0], LEVEL_QUAT), radius=0.3), "scan")
    centre_s = np.array([rng.uniform(2, 6), rng.uniform(-1, 1), rng.uniform(-0.25, 0.25)])
    m = s.ref_from_sensor.matrix
    sweep = simulate_sweep(s, None, m[:3, :3] @ centre_s + m[:3, 3], 0.3, rng, noise=False)
    angles, ranges = decode_laser_scan(sweep_message(s, sweep, 0))
    det = detect_scan(s, angles, ranges, 0, np.full(ranges.size, np.nan), 0.3)
    assert det.observation.detected and det.alt_centre_m is not None
    above, below = det.observation.centre_m, det.alt_centre_m
    assert above is not None
    mirrored = centre_s * [1, 1, -1]
    # one hypothesis is the truth, the other its mirror image across the scan plane
    truth_first = centre_s[2] >= 0
    np.testing.assert_allclose(above, centre_s if truth_first else mirrored, atol=1e-6)
    np.testing.assert_allclose(below, mirrored if truth_first else centre_s, atol=1e-6)


def test_hemisphere_heights_follow_the_cut_circle() -> None:
    from ballcal.detect.lidar2d import CircleFit, hemisphere_hypotheses

    fit = CircleFit(np.array([3.0, 1.0]), 0.24, np.diag([1e-6, 1e-6, 1e-6]), 0.0, np.zeros(3))
    above, below, cov_a, cov_b = hemisphere_hypotheses(fit, 0.3)
    np.testing.assert_allclose(above, [3.0, 1.0, 0.18], atol=1e-12)  # 0.3² = 0.24² + 0.18²
    np.testing.assert_allclose(below, [3.0, 1.0, -0.18], atol=1e-12)
    assert cov_a[2, 2] == cov_b[2, 2] > 0
    # a circle as wide as the ball: the centre is on the plane, h's variance stays finite
    wide = CircleFit(np.array([3.0, 1.0]), 0.3, np.diag([1e-6, 1e-6, 1e-6]), 0.0, np.zeros(3))
    a2, b2, c2, _ = hemisphere_hypotheses(wide, 0.3)
    assert a2[2] == b2[2] == 0.0 and np.isfinite(c2).all()


def test_ball_track_at_interpolates_between_samples() -> None:
    from ballcal.calibrate.hemisphere import ball_track_at

    ts = np.arange(0, 10, dtype=np.int64) * 10_000_000
    pts = np.stack([ts * 1e-9, 2 * ts * 1e-9, np.ones(ts.size)], axis=1)
    q, found = ball_track_at(np.array([5_000_000, 95_000_000, 200_000_000]), [(ts, pts, 1.0)])
    np.testing.assert_allclose(q[0], [0.005, 0.01, 1.0], atol=1e-12)
    assert found.tolist() == [True, False, False]


@pytest.mark.parametrize("seed", range(5))
def test_hemisphere_resolution_against_the_ball_track(seed: int) -> None:
    from scipy.spatial.transform import Rotation

    from ballcal.calibrate import CentreTrack
    from ballcal.calibrate.hemisphere import resolve_hemispheres

    rng = np.random.default_rng(seed)
    ref_from_s = np.eye(4)
    ref_from_s[:3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
    ref_from_s[:3, 3] = rng.uniform(-1, 1, 3)
    # the ball wanders through the scan plane: heights within the ball's radius
    n = 120
    t = np.linspace(0, 12, n)
    centre_s = np.stack(
        [3 + 1.5 * np.sin(0.4 * t), 1.5 * np.cos(0.3 * t), 0.27 * np.sin(0.9 * t + seed)], axis=1
    )
    q = centre_s @ ref_from_s[:3, :3].T + ref_from_s[:3, 3] + rng.normal(0, 0.003, (n, 3))
    h = np.abs(centre_s[:, 2])
    noisy = centre_s[:, :2] + rng.normal(0, 0.01, (n, 2))
    above = np.c_[noisy, h + rng.normal(0, 0.01, n)]
    below = above * [1, 1, -1]
    cov = np.tile(np.diag([1e-4, 1e-4, 1e-4]), (n, 1, 1))
    track = CentreTrack(
        sensor="scan",
        stamps_ns=(t * 1e9).astype(np.int64),
        centres_m=above,
        covariances_m2=cov,
        alt_centres_m=below,
        alt_covariances_m2=cov,
    )
    chosen, report, pose = resolve_hemispheres(track, q, np.ones(n, dtype=bool))
    off_plane = h >= 0.02
    right = np.sign(chosen.centres_m[:, 2]) == np.sign(centre_s[:, 2])
    assert right[off_plane].mean() >= 0.99
    assert report.above + report.below == n and report.dropped == 0
    assert report.above == int(np.all(chosen.centres_m == above, axis=1).sum())
    assert (
        np.degrees(
            np.arccos(np.clip((np.trace(pose[:3, :3].T @ ref_from_s[:3, :3]) - 1) / 2, -1, 1))
        )
        < 2.0
    )
