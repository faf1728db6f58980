"""The LiDAR presets' walk and the precision warning, against the simulator's truth.

The walk of a rig with LiDARs (``capture.trajectory.walk``) keeps the ball where every
3D LiDAR puts several beams on it, in the nearer part of the common view, crossing the
2D LiDARs' scan planes; the precision warning (``calibrate.coverage``) names a LiDAR
whose pose a weak walk left short of the accuracy goals, and the axis and spread why.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal.capture.trajectory import LIDAR_MIN_BEAMS, beams_on_ball, walk
from ballcal.schemas import load_rig

RIGS = Path(__file__).resolve().parents[1] / "rigs"


@pytest.mark.parametrize("seed", range(3))
def test_beams_on_ball_are_beams_the_simulated_sweep_puts_on_the_ball(seed: int) -> None:
    """Every beam :func:`beams_on_ball` counts returns from the ball in a noise-free
    simulated sweep; it counts those within 0.8 of the ball's angular radius, so about
    80 % of the rings the simulated sweep puts on the ball (one edge beam either side
    spare)."""
    from ballcal.capture.camera import ref_from_sensor_matrix
    from ballcal.capture.lidar import simulate_sweep

    rig = load_rig(RIGS / "figure1.yaml")
    rng = np.random.default_rng(seed)
    r = rig.ball.radius_m
    for s in [s for s in rig.sensors if s.modality.value == "lidar3d"]:
        m = ref_from_sensor_matrix(s)
        for _ in range(5):
            el, az = np.deg2rad(rng.uniform(-12, 12)), np.deg2rad(rng.uniform(-40, 40))
            d = rng.uniform(1.5, 6.0)
            c_s = d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            c_ref = m[:3, :3] @ c_s + m[:3, 3]
            sweep = simulate_sweep(s, None, c_ref, r, np.random.default_rng(0), noise=False)
            rings_hit = int(sweep.on_ball.any(axis=1).sum())
            n = int(beams_on_ball(s, c_ref[None], r)[0])
            assert 0.8 * rings_hit - 2 <= n <= rings_hit, (s.name, n, rings_hit)


@pytest.mark.parametrize("seed", range(3))
def test_figure1_walk_stays_where_every_lidar_sees_the_ball(seed: int) -> None:
    """Every waypoint of the figure1 walk puts at least LIDAR_MIN_BEAMS beams of each of
    its three LiDARs (64, 32 and 16 beams) on the ball, and the walk alternates sides
    of a level plane through the middle of the view (up and down strokes)."""
    from ballcal.capture.camera import ref_from_sensor_matrix

    rig = load_rig(RIGS / "figure1.yaml")
    traj = walk(rig, 13.3, seed=seed)
    for s in rig.sensors:
        if s.modality.value == "lidar3d":
            beams = beams_on_ball(s, traj.points_ref_m, rig.ball.radius_m)
            assert beams.min() >= LIDAR_MIN_BEAMS, (s.name, beams)
    up = sum(ref_from_sensor_matrix(s)[:3, 2] for s in rig.sensors if s.modality.is_lidar)
    h = traj.points_ref_m @ (up / np.linalg.norm(up))
    mid = np.median(h)
    assert np.all(np.sign(h[2:] - mid) != np.sign(h[1:-1] - mid))


def _calibrate(
    rig_name: str, tmp_path: Path, seed: int, frames: int | None = None, **walk_kw: float
) -> tuple[Any, dict[str, Any]]:
    """Simulate the preset as the demo does (its default frames unless ``frames``;
    ``walk_kw`` for a thinner walk), detect, calibrate: (calibration, true poses)."""
    from ballcal.capture import Scene, simulate
    from ballcal.detect import detect_log
    from ballcal.replay.commands.demo import default_frames
    from ballcal.replay.evaluate import ground_truth_poses
    from ballcal.replay.pipeline import RunOptions, calibrate_centres

    rig = load_rig(RIGS / f"{rig_name}.yaml")
    frames = frames or default_frames(rig)
    log, centres = tmp_path / "sim.mcap", tmp_path / "sim.centres.mcap"
    traj: Any = "walk"
    if walk_kw:
        floor = float(Scene.for_rig(rig, seed=seed).room_hi_m[1])
        traj = walk(rig, frames / 30.0, seed=seed, floor_y_m=floor, **walk_kw)
    simulate(rig, log, frames=frames, seed=seed, trajectory=traj)
    detect_log(log, centres, detector="auto", workers=1)
    return calibrate_centres(centres, rig, RunOptions(quiet=True)), ground_truth_poses(log)


@pytest.mark.parametrize("seed", range(3))
def test_car_walk_calibrates_the_roof_lidar_within_the_goal(seed: int, tmp_path: Path) -> None:
    """The car preset as ``ballcal demo --rig car`` simulates it (400 frames of the LiDAR
    rig's walk): the roof's 64-beam LiDAR and every camera within 5 mm / 0.1 deg of the
    simulator's pose, and no precision warning names the roof."""
    from ballcal.replay.evaluate import pose_error

    calib, truth = _calibrate("car", tmp_path, seed)
    for name in ("left", "right", "thermal", "roof"):
        err = pose_error(calib.sensors[name].final, truth[name])
        assert err.trans_err_mm <= 5.0 and err.rot_err_deg <= 0.1, (name, err)
    assert not [w for w in calib.warnings if w.startswith("roof: pose short of")]


@pytest.mark.parametrize("seed", range(3))
def test_a_short_walk_is_never_silently_wrong(seed: int, tmp_path: Path) -> None:
    """The car preset over 100 frames (3.3 s, 33 LiDAR sweeps): every sensor whose pose
    misses its goal against the simulator's truth (cameras and the 3D LiDAR 5 mm /
    0.1 deg, 2D LiDARs 10 mm / 0.3 deg) is marked unreliable or named in a "pose short
    of" warning, and every sensor left uncalibrated is named in a warning."""
    from ballcal.replay.evaluate import pose_error

    calib, truth = _calibrate("car", tmp_path, seed, frames=100)
    rig = load_rig(RIGS / "car.yaml")
    for s in rig.sensors:
        if s.name == rig.reference:
            continue
        named = [w for w in calib.warnings if w.startswith(f"{s.name}: ")]
        if s.name not in calib.sensors:
            assert named, (s.name, calib.warnings)
            continue
        sc = calib.sensors[s.name]
        err = pose_error(sc.final, truth[s.name])
        goal_mm, goal_deg = (10.0, 0.3) if s.modality.value == "lidar2d" else (5.0, 0.1)
        if err.trans_err_mm > goal_mm or err.rot_err_deg > goal_deg:
            short = [w for w in named if w.startswith(f"{s.name}: pose short of")]
            assert sc.unreliable is not None or short, (s.name, err, calib.warnings)


def _lidar_tracks(
    seed: int, centre_m: tuple[float, float, float], amplitude_m: tuple[float, float, float], n: int
) -> tuple[dict[str, Any], Any]:
    """A reference (2 mm noise) and a level 3D LiDAR (4 mm) seeing the ball on a
    Lissajous curve about ``centre_m`` with ``amplitude_m`` (reference frame: x right,
    y down, z forward), 10 Hz, with their covariances: (tracks, the LiDAR's true
    ref_from_sensor)."""
    from scipy.spatial.transform import Rotation

    from ballcal.calibrate import CentreTrack
    from ballcal.calibrate.synthetic import lissajous_m

    lid = np.eye(4)
    lid[:3, :3] = Rotation.from_quat([0.5, -0.5, 0.5, 0.5]).as_matrix()
    lid[:3, 3] = [0.1, -0.5, -0.4]
    rng = np.random.default_rng(seed)
    stamps = np.arange(n, dtype=np.int64) * 100_000_000 + 1_000_000_000
    ball = lissajous_m(stamps * 1e-9, centre_m, amplitude_m)
    tracks = {}
    for name, pose, sigma in (("ref", np.eye(4), 0.002), ("lid", lid, 0.004)):
        c = (ball - pose[:3, 3]) @ pose[:3, :3] + rng.normal(0.0, sigma, (n, 3))
        cov = np.broadcast_to(sigma**2 * np.eye(3), (n, 3, 3)).copy()
        tracks[name] = CentreTrack(name, stamps, c, cov)
    return tracks, lid


@pytest.mark.parametrize("seed", range(3))
def test_a_weak_walk_is_named_with_its_thin_axis(seed: int) -> None:
    """80 detections 5 m away spread 0.2-0.4 m across and 3 cm up and down: the LiDAR's
    pose is warned about (the joint solve's 1 sigma above 5 mm), naming it, its up axis
    as the thinnest spread and the axis its translation is worst along, and the error
    is within 4 sigma of that covariance; the same LiDAR over a well-spread walk 2.5 m
    away gets no such warning and is within 5 mm of the truth."""
    from ballcal.calibrate import calibrate_rig

    tracks, lid = _lidar_tracks(seed, (0.0, 0.0, 5.0), (0.5, 0.04, 0.3), 80)
    res = calibrate_rig(tracks, "ref", lidar_sensors=["lid"])
    warned = [w for w in res.warnings if w.startswith("lid: pose short of 5 mm / 0.1 deg")]
    assert len(warned) == 1, res.warnings
    assert "mm, mostly along its z (up)" in warned[0]
    assert "along its x / y / z" in warned[0] and "wider range along its z (up)" in warned[0]
    assert res.joint is not None
    err_m = res.sensors["lid"].final[:3, 3] - lid[:3, 3]
    cov = res.joint.sensors["lid"].covariance[:3, :3]
    assert float(np.sqrt(err_m @ np.linalg.solve(cov, err_m))) < 4.0

    tracks, lid = _lidar_tracks(seed, (0.0, 0.0, 2.5), (0.9, 0.6, 0.7), 150)
    res = calibrate_rig(tracks, "ref", lidar_sensors=["lid"])
    assert not [w for w in res.warnings if w.startswith("lid: pose short of")]
    assert 1e3 * np.linalg.norm(res.sensors["lid"].final[:3, 3] - lid[:3, 3]) < 5.0


def _scan_tracks(
    seed: int, centre_m: tuple[float, float], amplitude_m: tuple[float, float, float], n: int
) -> tuple[dict[str, Any], Any]:
    """A reference seeing the ball (2 mm noise) and the car preset's ``corner_left`` 2D
    LiDAR scanning it at 25 Hz, the scans simulated (``capture.lidar.simulate_sweep``,
    noise, dropouts and mixed returns) and detected (``detect.lidar2d.detect_scan``), the
    true hemisphere taken (as ``resolve_hemispheres`` chooses it): in the scanner's
    frame the ball wanders about ``centre_m`` (x, y) by ``amplitude_m`` (x, y, and the
    height z, crossing the plane every 1.4 s). Returns (tracks, the scanner's true
    ref_from_sensor)."""
    from ballcal.calibrate import CentreTrack
    from ballcal.capture.camera import ref_from_sensor_matrix
    from ballcal.capture.lidar import simulate_sweep
    from ballcal.detect.lidar2d import detect_scan

    rig = load_rig(RIGS / "car.yaml")
    sensor = rig.sensor("corner_left")
    assert sensor.lidar is not None
    pose = ref_from_sensor_matrix(sensor)
    r = rig.ball.radius_m
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, 3)
    t_s = np.arange(n) / sensor.frame_rate_hz
    path = np.c_[
        centre_m[0] + amplitude_m[0] * np.sin(0.41 * t_s + phase[0]),
        centre_m[1] + amplitude_m[1] * np.sin(0.67 * t_s + phase[1]),
        amplitude_m[2] * np.sin(2.3 * t_s + phase[2]),
    ]
    ball_ref = path @ pose[:3, :3].T + pose[:3, 3]
    stamps = np.round(t_s * 1e9).astype(np.int64) + 1_000_000_000
    none = np.full(sensor.lidar.columns, np.nan)
    cen, cov, st = [], [], []
    for i in range(n):
        sweep = simulate_sweep(sensor, None, ball_ref[i], r, rng)
        det = detect_scan(
            sensor, sensor.lidar.azimuths_rad, sweep.ranges_m[0], int(stamps[i]), none, r
        )
        o = det.observation
        if not o.detected or o.centre_m is None or det.alt_centre_m is None:
            continue
        above = path[i, 2] >= 0
        cen.append(o.centre_m if above else det.alt_centre_m)
        cov.append(o.covariance_m2 if above else det.alt_covariance_m2)
        st.append(stamps[i])
    ref = ball_ref + rng.normal(0, 0.002, ball_ref.shape)
    tracks = {
        "ref": CentreTrack("ref", stamps, ref, np.tile(np.eye(3) * 4e-6, (n, 1, 1))),
        "scan": CentreTrack("scan", np.asarray(st), np.asarray(cen), np.asarray(cov)),
    }
    return tracks, pose


@pytest.mark.parametrize("seed", range(3))
def test_a_2d_lidar_short_of_its_goal_is_named_with_its_heights(seed: int) -> None:
    """A 2D LiDAR crossed by the ball 3.5 m ahead for 6 s (150 scans): the joint solve's
    1 sigma is below the 2D goal (10 mm / 0.3 deg) but 2 sigma above it, and one
    warning names it, its out-of-plane weakness and how many of its detections were off
    the ball's equator; its error is within 4 sigma of that covariance. The same scanner
    crossed 3 m ahead for 12 s with the crossings spread over 2 m: no warning, and
    within the goal."""
    from ballcal.calibrate import calibrate_rig
    from ballcal.calibrate.coverage import SCAN_PRECISION_GOAL, SCAN_PRECISION_SIGMAS

    common: dict[str, Any] = {
        "lidar_sensors": ["scan"],
        "scan_sensors": ["scan"],
        "detector_radius_m": 0.3,
    }
    tracks, pose = _scan_tracks(seed, (3.5, 0.0), (0.6, 0.8, 0.27), 150)
    res = calibrate_rig(tracks, "ref", **common)
    assert res.joint is not None
    js = res.joint.sensors["scan"]
    cov_t = pose[:3, :3].T @ js.covariance[:3, :3] @ pose[:3, :3]
    sd_t = float(np.sqrt(np.linalg.eigvalsh(cov_t)[-1]))
    sd_r = float(np.degrees(np.sqrt(np.linalg.eigvalsh(js.covariance[3:, 3:])[-1])))
    assert sd_t < SCAN_PRECISION_GOAL[0] and sd_r < SCAN_PRECISION_GOAL[1], (sd_t, sd_r)
    assert SCAN_PRECISION_SIGMAS * sd_t > SCAN_PRECISION_GOAL[0] or (
        SCAN_PRECISION_SIGMAS * sd_r > SCAN_PRECISION_GOAL[1]
    ), (sd_t, sd_r)
    warned = [w for w in res.warnings if w.startswith("scan: pose short of 10 mm / 0.3 deg")]
    assert len(warned) == 1, res.warnings
    assert "at 2 sigma" in warned[0] and "in its scan plane" in warned[0]
    n_off = int(np.sum(np.abs(tracks["scan"].centres_m[:, 2]) > 0.15))
    assert f", {n_off} of them more than 0.5 ball radius off its plane" in warned[0]
    assert "turning within one radius above and below it" in warned[0]
    err_m = res.sensors["scan"].final[:3, 3] - pose[:3, 3]
    cov = js.covariance[:3, :3]
    assert float(np.sqrt(err_m @ np.linalg.solve(cov, err_m))) < 4.0

    tracks, pose = _scan_tracks(seed, (3.0, 0.0), (0.8, 1.0, 0.27), 300)
    res = calibrate_rig(tracks, "ref", **common)
    assert res.joint is not None and "scan" in res.joint.sensors
    assert not [w for w in res.warnings if w.startswith("scan: pose short of")], res.warnings
    from ballcal.replay.evaluate import pose_error

    err = pose_error(res.sensors["scan"].final, pose)
    assert err.trans_err_mm <= 10.0 and err.rot_err_deg <= 0.3, err
