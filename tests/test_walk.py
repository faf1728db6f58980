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
    assert not [w for w in calib.warnings if w.startswith("roof: pose may miss")]


def test_a_thin_walk_is_not_silent(tmp_path: Path) -> None:
    """A short (200-frame) car walk kept within 0.3 m of the scan plane (the ball
    0.15-0.3 m above or below it at every waypoint): the roof's pose is warned about,
    naming it, its height (z, up) as the worst-determined axis and the ball's spread
    along its axes."""
    calib, _ = _calibrate("car", tmp_path, 0, frames=200, max_height_m=0.3)
    roof = [w for w in calib.warnings if w.startswith("roof: pose may miss 5 mm / 0.1 deg")]
    assert len(roof) == 1, calib.warnings
    assert "mostly along its z (up)" in roof[0]
    assert "along its x / y / z" in roof[0] and "wider range along its z (up)" in roof[0]
