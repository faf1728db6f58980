"""Whole simulated logs: topics, ground truth, determinism, faults, trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ballcal.capture import (
    CaptureError,
    FaultSpec,
    Scene,
    make_trajectory,
    render_frame,
    simulate,
    sphere_rim_points,
)
from ballcal.replay.cli import main
from ballcal.schemas import Rig, decode_image, open_log, pose_of, topics


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    log = open_log(path)
    return [
        (m.topic, m.log_time_ns, m.publish_time_ns, m.message.SerializeToString())
        for m in log.messages()
    ]


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    rig = load_rig(RIGS / "lab4.yaml")
    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    summary = simulate(rig, path, frames=15, seed=4, clutter="none")
    return path, summary


def test_log_has_every_topic_and_the_rig(sim_log: tuple[Path, object], lab_rig: Rig) -> None:
    path, summary = sim_log
    log = open_log(path)
    assert log.kind == "capture"
    assert log.rig == lab_rig
    t = log.topics()
    for s in lab_rig.sensors:
        assert t[s.topics.camera_info].schema_name == "foxglove.CameraCalibration"
        want = "foxglove.RawImage" if s.modality.value == "depth" else "foxglove.CompressedImage"
        assert t[s.topics.image].schema_name == want
        # 15 frames of the 30 Hz sensors = 0.5 s; the 25 Hz IR gives 12
        n = int(np.floor(0.5 * s.frame_rate_hz + 1e-9))
        assert t[s.topics.image].message_count == n
        assert summary.sensors[s.name].frames_written == n  # type: ignore[attr-defined]
    assert t[topics.GROUND_TRUTH_TF].schema_name == "foxglove.FrameTransforms"
    assert t[topics.GROUND_TRUTH_BALL].schema_name == "ballcal.BallGroundTruth"
    # the scene is recorded, so the ground truth (what hides the ball) can be rebuilt
    meta = log.metadata["ballcal.log"]
    assert (meta["seed"], meta["clutter"], meta["distractors"], meta["occluders"]) == (
        "4",
        "none",
        "0",
        "0",
    )


def test_ground_truth_poses_are_the_rig_poses(sim_log: tuple[Path, object], lab_rig: Rig) -> None:
    path, _ = sim_log
    log = open_log(path)
    (msg,) = [m.message for m in log.messages(topics=[topics.GROUND_TRUTH_TF])]
    got = {tf.child_frame_id: (tf.parent_frame_id, pose_of(tf)) for tf in msg.transforms}
    assert set(got) == {s.frame_id for s in lab_rig.sensors if s.name != lab_rig.reference}
    for s in lab_rig.sensors:
        if s.name == lab_rig.reference:
            continue
        parent, pose = got[s.frame_id]
        assert parent == lab_rig.sensor(lab_rig.reference).frame_id
        np.testing.assert_allclose(pose.matrix, s.ref_from_sensor.matrix, atol=1e-12)  # type: ignore[union-attr]


def test_ground_truth_ball_agrees_with_the_images(
    sim_log: tuple[Path, object], lab_rig: Rig
) -> None:
    """Project the logged true centre with OpenCV and find the ball in the decoded frames."""
    import cv2

    path, _ = sim_log
    log = open_log(path)
    gt = {
        m.message.stamp_ns: np.array(m.message.centre_ref_m)
        for m in log.messages(topics=[topics.GROUND_TRUTH_BALL])
    }
    r = lab_rig.ball.radius_m
    scene = Scene.for_rig(lab_rig, clutter="none", seed=4)
    rng = np.random.default_rng(0)
    checked = 0
    # mono is left out: a Lambertian ball crosses the grey of the wall at its terminator,
    # so a threshold mask is biased there (the renderer itself is tested in test_sim_render)
    for name in ("rgb", "ir", "depth"):
        s = lab_rig.sensor(name)
        ref_from_s = s.ref_from_sensor.matrix  # type: ignore[union-attr]
        s_from_ref = np.linalg.inv(ref_from_s)
        for m in log.messages(topics=[s.topics.image]):
            assert m.log_time_ns == m.message.timestamp.ToNanoseconds()
            c = s_from_ref[:3, :3] @ gt[m.publish_time_ns] + s_from_ref[:3, 3]
            img = decode_image(m.message)
            if name == "depth":
                uv, _ = cv2.projectPoints(c[None], np.zeros(3), np.zeros(3), s.camera_matrix, None)
                u, v = np.round(uv.ravel()).astype(int)
                win = img[v - 2 : v + 3, u - 2 : u + 3].astype(float)
                front = np.median(win[win > 0]) / 1000.0
                # the surface point on the ray through the centre's pixel is ~ |c| - r away
                assert front == pytest.approx(c[2] * (1 - r / np.linalg.norm(c)), abs=0.01)
            else:
                # the same room without the ball: what differs is the ball
                empty = render_frame(s, c, r, rng=rng, scene=scene, noise=False, visible=False)
                diff = np.abs(img.astype(int) - empty.astype(int))
                mask = (diff.max(axis=2) if diff.ndim == 3 else diff) > (50 if name == "ir" else 40)
                v, u = np.nonzero(mask)
                rim = sphere_rim_points(c, r, 720)
                puv, _ = cv2.projectPoints(
                    rim, np.zeros(3), np.zeros(3), s.camera_matrix, s.distortion_coefficients
                )
                puv = puv.reshape(-1, 2)
                x, y = puv[:, 0], puv[:, 1]
                xs, ys = np.roll(x, -1), np.roll(y, -1)
                cr = x * ys - xs * y
                area = cr.sum() / 2
                cx = ((x + xs) * cr).sum() / (6 * area)
                cy = ((y + ys) * cr).sum() / (6 * area)
                assert abs(u.mean() - cx) < 0.5 and abs(v.mean() - cy) < 0.5
                # equivalent radius within 0.6 px (JPEG ringing, threshold)
                assert np.sqrt(mask.sum() / np.pi) == pytest.approx(
                    np.sqrt(abs(area) / np.pi), abs=0.6
                )
            checked += 1
    assert checked >= 30


def test_same_seed_same_log_other_seed_other_log(lab_rig: Rig, tmp_path: Path) -> None:
    import dataclasses

    rig = dataclasses.replace(lab_rig, sensors=(lab_rig.sensor("rgb"), lab_rig.sensor("ir")))
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    faults = FaultSpec.parse("drop=0.1,jitter_ms=2,offset_ms.ir=5")
    simulate(rig, a, frames=6, seed=11, faults=faults, clutter="low")
    simulate(rig, b, frames=6, seed=11, faults=faults, clutter="low")
    simulate(rig, c, frames=6, seed=12, faults=faults, clutter="low")
    ma, mb, mc = _messages(a), _messages(b), _messages(c)
    assert ma == mb
    assert ma != mc


def test_faults_offset_jitter_drop_rate_and_bursts(lab_rig: Rig, tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    faults = FaultSpec.parse(
        "drop.mono=0.3,jitter_ms.rgb=2,offset_ms.ir=12.5,offset_ms.depth=-7,rate.depth=0.5,"
        "bursts=1,burst_s=0.3,burst_sensors=mono"
    )
    summary = simulate(lab_rig, path, frames=60, seed=2, faults=faults, clutter="none", noise=False)
    log = open_log(path)
    dt = {s.name: [] for s in lab_rig.sensors}  # type: dict[str, list[int]]
    for s in lab_rig.sensors:
        for m in log.messages(topics=[s.topics.image]):
            dt[s.name].append(m.log_time_ns - m.publish_time_ns)
    assert set(dt["ir"]) == {12_500_000}
    assert set(dt["depth"]) == {-7_000_000}
    jit = np.array(dt["rgb"]) / 1e6
    assert jit.std() == pytest.approx(2.0, rel=0.35)
    assert abs(jit.mean()) < 1.0
    mono = summary.sensors["mono"]
    assert mono.frames_written + mono.frames_dropped == mono.frames_captured == 60
    assert 8 <= mono.frames_dropped <= 32  # Binomial(60, 0.3): mean 18
    assert len(dt["mono"]) == mono.frames_written
    # rate factor 0.5: 2 s at 15 Hz instead of 30 Hz
    assert summary.sensors["depth"].frames_written == 30
    assert summary.sensors["mono"].frames_ball_whole < mono.frames_written


def test_burst_hides_the_ball(lab_rig: Rig, tmp_path: Path) -> None:
    path = tmp_path / "b.mcap"
    faults = FaultSpec(bursts=1, burst_s=10.0, burst_sensors=("rgb",))
    simulate(lab_rig, path, frames=4, seed=0, faults=faults, clutter="none", noise=False)
    log = open_log(path)
    for m in log.messages(topics=["/rgb/image"]):
        img = decode_image(m.message)
        orange = (img[..., 0] > 150) & (img[..., 2] < 60) & (img[..., 0] > img[..., 1] + 60)
        assert orange.sum() < 20


def test_walk_covers_the_lab_common_volume(lab_rig: Rig) -> None:
    """Independent check with cv2.projectPoints: the default walk gives >= 100 of 300
    frames where >= 3 sensors see the whole ball, spread over a volume."""
    import cv2

    traj = make_trajectory(lab_rig, "walk", 10.0, seed=0, floor_y_m=1.35)
    pos = traj.position(np.arange(300) / 30.0)
    r = lab_rig.ball.radius_m
    seen = np.zeros(300, dtype=int)
    for s in lab_rig.sensors:
        m = np.linalg.inv(s.ref_from_sensor.matrix)  # type: ignore[union-attr]
        c = pos @ m[:3, :3].T + m[:3, 3]
        for i in range(300):
            rim = sphere_rim_points(c[i], r, 24)
            d = s.distortion_coefficients if s.distortion_coefficients.size else None
            uv, _ = cv2.projectPoints(rim, np.zeros(3), np.zeros(3), s.camera_matrix, d)
            uv = uv.reshape(-1, 2)
            inside = (
                (uv[:, 0] >= 0).all()
                and (uv[:, 0] <= s.width_px - 1).all()
                and (uv[:, 1] >= 0).all()
                and (uv[:, 1] <= s.height_px - 1).all()
            )
            seen[i] += int(inside and c[i, 2] > 0)
    assert (seen >= 3).sum() >= 100
    sv = np.linalg.svd(pos - pos.mean(axis=0), compute_uv=False) / np.sqrt(len(pos))
    assert sv[2] > 0.08  # metres of spread in the thinnest direction: not planar/collinear
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1) * 30
    assert step.max() < 1.5  # m/s: a person walking, no jumps


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_rig_with_a_sensor_facing_away_still_simulates(lab_rig: Rig, seed: int) -> None:
    """mono turned to face backwards shares no view with the others: the walk falls back to
    the sweep over the views of two or more cameras, whose picks can repeat a point; the
    trajectory must still be a valid spline (strictly increasing knot times)."""
    import dataclasses

    from ballcal.schemas.rig import Pose

    mono = lab_rig.sensor("mono")
    assert mono.ref_from_sensor is not None
    back = Pose.from_rpy(mono.ref_from_sensor.t_m, np.radians([2.0, 170.0, 1.5]))
    rig = dataclasses.replace(
        lab_rig,
        sensors=tuple(
            dataclasses.replace(s, ref_from_sensor=back) if s.name == "mono" else s
            for s in lab_rig.sensors
        ),
    )
    traj = make_trajectory(rig, "walk", 10.0, seed=seed)
    assert np.all(np.diff(traj.times_s) > 0)
    pos = traj.position(np.arange(int(traj.duration_s * 30)) / 30.0)
    assert np.all(np.isfinite(pos))
    from ballcal.capture.trajectory import whole_ball_visible

    seen = whole_ball_visible(rig.sensor("rgb"), pos, rig.ball.radius_m)
    assert seen.mean() > 0.3  # the sweep stays where >= 2 cameras see the ball


def test_grid_trajectory_holds_still_at_stops(lab_rig: Rig) -> None:
    traj = make_trajectory(lab_rig, "grid", 30.0, seed=0)
    assert traj.duration_s == pytest.approx(30.0, abs=0.5)
    pos = traj.position(np.arange(0, 30.0, 1 / 30))
    moving = np.linalg.norm(np.diff(pos, axis=0), axis=1) > 1e-9
    stops = np.unique(np.round(pos[1:][~moving], 6), axis=0)
    assert len(stops) >= 30  # of the 4 x 3 x 3 = 36 nodes
    # the stops lie on a grid: 4 x 3 x 3 distinct coordinates at most
    assert len(np.unique(np.round(stops[:, 0], 6))) <= 4


def test_waypoint_file_and_bad_input(lab_rig: Rig, tmp_path: Path) -> None:
    f = tmp_path / "w.txt"
    f.write_text("# x y z\n0 0 2\n1 0 2\n1 1 2\n")
    traj = make_trajectory(lab_rig, str(f), 5.0, speed_m_s=0.5)
    assert traj.duration_s == pytest.approx(4.0)
    np.testing.assert_allclose(traj.position(2.0)[0], [1, 0, 2])
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0 2\n1 0\n")
    with pytest.raises(CaptureError, match=r"bad.txt:2"):
        make_trajectory(lab_rig, str(bad), 5.0)
    with pytest.raises(CaptureError, match="walk, grid or a waypoint file"):
        make_trajectory(lab_rig, "spiral", 5.0)


def test_fault_spec_parsing_and_errors(lab_rig: Rig) -> None:
    f = FaultSpec.parse("drop=0.1,drop.ir=0.2,jitter_ms=1,offset_ms.depth=3,rate.ir=0.98,bursts=2")
    assert f.drop_prob("rgb") == 0.1 and f.drop_prob("ir") == 0.2
    assert f.clock_offset_ns("depth") == 3_000_000 and f.rate_factor("ir") == 0.98
    assert f.bursts == 2
    with pytest.raises(CaptureError, match="no sensor 'cam9'"):
        FaultSpec.parse("offset_ms.cam9=1").check(lab_rig.sensor_names)
    with pytest.raises(CaptureError, match="unknown fault key"):
        FaultSpec.parse("wobble=1")
    with pytest.raises(CaptureError, match="expected a number"):
        FaultSpec.parse("drop=lots")


def test_cli_simulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.mcap"
    code = main(["simulate", "lab4", "-o", str(out), "--frames", "3", "--clutter", "none"])
    assert code == 0
    err = capsys.readouterr().err
    assert "simulate:" in err and "frames/s" in err
    assert open_log(out).topics()["/rgb/image"].message_count == 3
    code = main(["simulate", "lab4", "-o", str(out), "--frames", "2", "--clutter", "none", "-q"])
    assert code == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out == ""
    code = main(["simulate", "lab4", "-o", str(out), "--faults", "offset_ms.nope=1", "-q"])
    assert code == 1
    assert "no sensor 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("preset", ["atlascar2", "ring8"])
def test_other_presets_simulate(preset: str, tmp_path: Path) -> None:
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    rig = load_rig(RIGS / f"{preset}.yaml")
    out = tmp_path / f"{preset}.mcap"
    summary = simulate(rig, out, frames=2, seed=0, clutter="none")
    t = open_log(out).topics()
    for s in rig.sensors:
        assert t[s.topics.image].message_count == 2
    assert summary.instants_3plus == 2  # the default walk starts inside the common view
