"""RGB-D cameras as one sensor (``modality: rgbd``): the rig, the simulator's two streams,
the fused detection against simulator ground truth, the centres log and the calibration."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from ballcal import capture
from ballcal.detect import default_model_path, detect_frame, load_model
from ballcal.detect.rgbd import (
    RgbdConfig,
    RgbdTrack,
    detect_rgbd_frame,
    fuse_centres,
    part_of,
)
from ballcal.schemas import Modality, SchemaError, dump_rig, open_log, parse_rig, rgbd_streams
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.messages import compressed_image, decode_image
from ballcal.schemas.rig import rig_from_dict

REPO = Path(__file__).resolve().parent.parent
LAB4_RGBD = REPO / "rigs" / "lab4_rgbd.yaml"


def _doc() -> dict[str, Any]:
    data = yaml.safe_load(LAB4_RGBD.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


def _rig() -> Any:
    return rig_from_dict(_doc(), str(LAB4_RGBD))


# --------------------------------------------------------------------------- rig


def test_rig_declares_one_sensor_with_two_streams() -> None:
    rig = _rig()
    s = rig.sensor("rgbd")
    assert s.modality is Modality.RGBD and s.modality.is_camera and s.modality.has_depth
    assert (s.topics.image, s.topics.depth) == ("/rgbd/image", "/rgbd/depth")
    assert parse_rig(dump_rig(rig)) == rig  # the depth topic survives the log's copy
    colour, depth = rgbd_streams(s)
    assert (colour.modality, depth.modality) == (Modality.RGB, Modality.DEPTH)
    assert (colour.topics.image, depth.topics.image) == ("/rgbd/image", "/rgbd/depth")
    for view in (colour, depth):  # one pinhole, one frame, one pose
        assert view.name == s.name and view.frame_id == s.frame_id
        np.testing.assert_array_equal(view.camera_matrix, s.camera_matrix)
        assert view.ref_from_sensor == s.ref_from_sensor
    with pytest.raises(SchemaError, match="not an rgbd sensor"):
        rgbd_streams(rig.sensor("mono"))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["sensors"][1].update(topics={"depth": "/mono/depth"}), "unknown key"),
        (lambda d: d["sensors"][3].update(topics={"dpeth": "/x"}), "unknown key"),
        (lambda d: d["sensors"][3].update(topics={"depth": "/mono/image"}), "topic of its own"),
        (lambda d: d["sensors"][3].update(topics={"depth": "/tf_static"}), "reserved"),
        (lambda d: d["sensors"][3].update(source={"type": "device", "device": 0}), "sim for"),
        (lambda d: d["sensors"][3].update(lidar={"beams": 16}), "no lidar block"),
        (lambda d: d["sensors"][3].pop("camera_matrix"), "missing required key"),
    ],
)
def test_rig_refuses_a_bad_rgbd_sensor(edit: Any, message: str) -> None:
    doc = copy.deepcopy(_doc())
    edit(doc)
    with pytest.raises(SchemaError, match=message):
        rig_from_dict(doc, "rig.yaml")


# --------------------------------------------------------------------------- simulator


def test_simulator_writes_both_streams_from_one_pose(tmp_path: Path) -> None:
    from ballcal.replay.evaluate import ground_truth_poses

    rig = _rig()
    log = tmp_path / "sim.mcap"
    capture.simulate(rig, log, frames=8, seed=1)
    reader = open_log(log)
    colour = list(reader.messages(topics=["/rgbd/image"]))
    depth = list(reader.messages(topics=["/rgbd/depth"]))
    assert len(colour) == len(depth) == 8
    assert [m.log_time_ns for m in colour] == [m.log_time_ns for m in depth]  # stamped alike
    assert [m.publish_time_ns for m in colour] == [m.publish_time_ns for m in depth]
    c_img, d_img = decode_image(colour[0].message), decode_image(depth[0].message)
    assert c_img.shape == (480, 640, 3) and c_img.dtype == np.uint8
    assert d_img.shape == (480, 640) and d_img.dtype == np.uint16
    truth = ground_truth_poses(log)
    assert "rgbd" in truth and set(truth) == set(rig.sensor_names)  # one pose for both
    pose = rig.sensor("rgbd").ref_from_sensor
    assert pose is not None
    np.testing.assert_allclose(truth["rgbd"], pose.matrix, atol=1e-9)


def test_capture_refuses_an_rgbd_sensor_in_one_line() -> None:
    """The refusal says what to do instead, and the topics it tells the user to record
    are the ones ``ballcal import`` finds without ``--topic``."""
    from ballcal.capture.ros2 import camera_info_topic, candidate_topics, registered_depth_topics

    rig = _rig()
    with pytest.raises(capture.CaptureError) as err:
        capture.make_sources(rig)
    msg = str(err.value)
    assert "\n" not in msg and "sensor rgbd: ballcal capture records one stream" in msg
    assert "ros2 bag record" in msg and "ballcal import BAG" in msg
    recorded = msg.split("ros2 bag record ")[1].split(")")[0].split()
    sensor = rig.sensor("rgbd")
    colour = [t for t in recorded if t in candidate_topics(sensor)]
    depth = [t for t in recorded if t in registered_depth_topics(sensor)]
    assert len(colour) == 1 and len(depth) == 1, recorded
    assert camera_info_topic(colour[0]) in recorded


def test_depth_faults_apply_to_an_rgbd_sensor() -> None:
    faults = capture.FaultSpec(depth_scale={"rgbd": 1.03}, depth_bleed_px={"rgbd": 4})
    faults.check(["rgb", "rgbd"], depth_sensors=["rgbd"])  # what simulate passes
    with pytest.raises(capture.CaptureError, match="not a depth sensor"):
        capture.FaultSpec(depth_scale={"rgb": 1.03}).check(["rgb", "rgbd"], ["rgbd"])


# --------------------------------------------------------------------------- fusion


def _spd(rng: np.random.Generator, scale: float) -> Any:
    a = rng.normal(size=(3, 3)) * scale
    return a @ a.T + np.eye(3) * scale**2 * 0.1


def test_fusion_is_the_information_form_mean() -> None:
    rng = np.random.default_rng(4)
    for _ in range(5):
        truth = np.array([0.2, -0.1, 2.5]) + rng.normal(size=3) * 0.3
        ca, cb = _spd(rng, 0.002), _spd(rng, 0.002)
        a = truth + rng.multivariate_normal(np.zeros(3), ca)
        b = truth + rng.multivariate_normal(np.zeros(3), cb)
        f = fuse_centres(
            a, ca, b, cb, config=RgbdConfig(rgbd_bearing_gate_sigma=50, rgbd_range_gate_sigma=50)
        )
        ia, ib = np.linalg.inv(ca), np.linalg.inv(cb)
        cov = np.linalg.inv(ia + ib)
        assert f.part == "fused"
        np.testing.assert_allclose(f.covariance_m2, cov, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(f.centre_m, cov @ (ia @ a + ib @ b), atol=1e-12)


def test_fusion_takes_the_colour_as_a_bearing_when_the_ranges_disagree() -> None:
    """A depth range 3 % long (a depth scale fault): the fused range is the depth part's,
    the bearing the colour ray's."""
    u = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])
    colour = 3.0 * u
    side = np.cross(u, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    ray_axes = np.stack([side, np.cross(u, side), u], axis=1)
    # precise across the ray (0.1 mm), not along it (10 mm)
    cov_c = ray_axes @ np.diag([1e-4, 1e-4, 1e-2]) ** 2 @ ray_axes.T
    depth = 3.09 * u + 0.0005 * side  # 90 mm longer, 0.5 mm off the ray
    cov_d = np.eye(3) * 0.002**2  # isotropic 2 mm
    f = fuse_centres(colour, cov_c, depth, cov_d)
    assert f.part == "bearing" and "ranges differ by +90.0 mm" in f.detail
    assert f.range_sigma > 4
    assert float(f.centre_m @ u) == pytest.approx(3.09, abs=1e-9)  # the depth's range
    off = f.centre_m - float(f.centre_m @ u) * u
    # pulled onto the colour ray: 0.5 mm x (0.1 mm)² / ((0.1 mm)² + (2 mm)²)
    assert np.linalg.norm(off) == pytest.approx(0.0005 * 1e-8 / (1e-8 + 4e-6), rel=1e-6)
    assert float(u @ f.covariance_m2 @ u) == pytest.approx(0.002**2, rel=1e-6)


def test_fusion_judges_a_depth_centre_off_the_colour_ray() -> None:
    colour = np.array([0.0, 0.0, 2.0])
    cov = np.eye(3) * 0.001**2
    # 5 mm off (3.5 sigma across the ray): fused
    assert fuse_centres(colour, cov, np.array([0.005, 0.0, 2.0]), cov).part == "fused"
    # 10 mm off (7 sigma): the colour as a bearing, the depth's range on its ray
    f = fuse_centres(colour, cov, np.array([0.010, 0.0, 2.003]), cov, radius_m=0.12)
    assert f.part == "bearing" and "10.0 mm (7.1 sigma) off the colour ray" in f.detail
    assert f.centre_m[2] == pytest.approx(2.003, abs=1e-9) and abs(f.centre_m[0]) < 0.0051
    # 70 mm off, more than half the 0.12 m radius: another surface, the colour alone
    f = fuse_centres(colour, cov, np.array([0.07, 0.0, 2.0]), cov, radius_m=0.12)
    assert f.part == "colour" and "70.0 mm off the colour ray" in f.detail
    np.testing.assert_array_equal(f.centre_m, colour)


# --------------------------------------------------------------------------- detection


@pytest.fixture(scope="module")
def model() -> Any:
    path = default_model_path()
    return load_model(path) if path is not None else None


def _frames(seed: int, n: int, **depth_kw: Any) -> list[tuple[Any, Any, Any]]:
    """``n`` (true centre, colour JPEG q90, depth 16UC1) frames of lab4_rgbd's rgbd sensor,
    the ball 1-4 m away, whole in view 12 px inside the border and unhidden
    (Scene.default)."""
    rig = _rig()
    s = rig.sensor("rgbd")
    colour_view, depth_view = rgbd_streams(s)
    scene = capture.Scene.default(clutter="moderate")
    rng = np.random.default_rng([seed, 77])
    k = s.camera_matrix
    out = []
    while len(out) < n:
        ray = np.array(
            [
                (rng.uniform(0, 640) - k[0, 2]) / k[0, 0],
                (rng.uniform(0, 480) - k[1, 2]) / k[1, 1],
                1.0,
            ]
        )
        c = rng.uniform(1.0, 4.0) * ray / np.linalg.norm(ray)
        px = capture.project_points(s, capture.sphere_rim_points(c, 0.12, 48))
        inside = np.all(np.isfinite(px)) and px.min() >= 12  # 12 px inside the border
        if not inside or px[:, 0].max() > 627 or px[:, 1].max() > 467:
            continue
        lay = capture.ball_layer(s, c, 0.12)
        assert lay is not None
        z_bg = scene.background(s).z_m[
            lay.y0 : lay.y0 + lay.shape[0], lay.x0 : lay.x0 + lay.shape[1]
        ]
        if (lay.coverage[lay.z_m >= z_bg] > 0).any():
            continue
        col = capture.render_frame(
            colour_view, c, 0.12, rng=rng, scene=scene, colour_rgb=rig.ball.colour_hint_rgb
        )
        col = decode_image(compressed_image(col, s.frame_id, 0, quality=90))
        dep = capture.render_frame(depth_view, c, 0.12, rng=rng, scene=scene, **depth_kw)
        out.append((c, col, dep))
    return out


def test_fused_centre_beats_both_parts_over_seeds(model: Any) -> None:
    """Against the simulator's true centres, 1-4 m: per seed, the fused centre's median 3D
    error is below the colour detector's and within 10 % of the depth detector's (each
    alone on its image; the depth part's range-along-the-ray sphere fit is itself within
    0.5-0.7 mm); over all seeds the fused centre is the nearer on most frames against the
    colour and its median error is at least 20 % below the depth part's
    (bench/rgbd_accuracy.py measures the percentiles)."""
    rig = _rig()
    s = rig.sensor("rgbd")
    colour_view, depth_view = rgbd_streams(s)
    hint = rig.ball.colour_hint_rgb
    pooled: dict[str, list[float]] = {"colour": [], "depth": [], "fused": []}
    for seed in range(4):
        errs: dict[str, list[float]] = {"colour": [], "depth": [], "fused": []}
        for i, (c, col, dep) in enumerate(_frames(seed, 8)):
            obs = {
                "colour": detect_frame(colour_view, col, 0.12, model=model, hint_rgb=hint, seed=i),
                "depth": detect_frame(depth_view, dep, 0.12, model=model, seed=i),
                "fused": detect_rgbd_frame(
                    s, col, dep, 0.12, model=model, hint_rgb=hint, seed=i
                ).observation,
            }
            for k, o in obs.items():
                assert o.detected and o.centre_m is not None, (seed, i, k, o.detail)
                errs[k].append(float(np.linalg.norm(o.centre_m - c)))
        med = {k: float(np.median(v)) for k, v in errs.items()}
        assert med["fused"] < med["colour"] and med["fused"] < 1.1 * med["depth"], (seed, med)
        for k, v in errs.items():
            pooled[k] += v
    fused = np.array(pooled["fused"])
    assert np.mean(fused < np.array(pooled["colour"])) > 0.8
    assert float(np.median(fused)) < 0.8 * float(np.median(pooled["depth"]))
    assert float(np.median(pooled["fused"])) < 0.002  # under 2 mm at 1-4 m


def test_fused_covariance_is_calibrated(model: Any) -> None:
    """The median of eᵀΣ⁻¹e over frames of 3 seeds stays within a factor 4 of the χ²(3)
    median (2.37): the covariance the calibration weighs the centre by is neither
    ten times optimistic nor pessimistic."""
    s = _rig().sensor("rgbd")
    nees = []
    for seed in range(3):
        for i, (c, col, dep) in enumerate(_frames(10 + seed, 6)):
            o = detect_rgbd_frame(s, col, dep, 0.12, model=model, hint_rgb=(255, 110, 0), seed=i)
            assert o.observation.covariance_m2 is not None and o.observation.centre_m is not None
            e = o.observation.centre_m - c
            nees.append(float(e @ np.linalg.solve(o.observation.covariance_m2, e)))
    assert 2.37 / 4 < float(np.median(nees)) < 2.37 * 4, np.median(nees)


def test_a_depth_scale_fault_leaves_the_range_to_the_depth(model: Any) -> None:
    """Depths 4 % long: the ranges disagree, the colour enters as a bearing (where its own
    range is precise enough to tell: most frames), and on every frame the fused range is the
    (scaled) depth's — a depth measurement the calibration's depth scale models."""
    s = _rig().sensor("rgbd")
    parts = []
    for i, (c, col, dep) in enumerate(_frames(20, 6, depth_scale=1.04)):
        det = detect_rgbd_frame(s, col, dep, 0.12, model=model, hint_rgb=(255, 110, 0), seed=i)
        parts.append(det.part)
        if det.part == "bearing":
            assert "colour and depth ranges differ" in det.observation.detail
        assert det.depth is not None and det.observation.centre_m is not None
        d = float(np.linalg.norm(c))
        fused_range = float(np.linalg.norm(det.observation.centre_m))
        depth_range = float(np.linalg.norm(det.depth.centre_m))
        assert abs(fused_range - depth_range) < 0.002 * d
        assert abs(fused_range - d) > 0.02 * d  # the scale is left for the calibration
    assert parts.count("bearing") >= 4, parts
    assert set(parts) <= {"bearing", "fused"}, parts


def test_each_part_stands_in_for_the_other(model: Any) -> None:
    rig = _rig()
    s = rig.sensor("rgbd")
    hint = rig.ball.colour_hint_rgb
    c, col, dep = _frames(30, 1)[0]
    # no colour frame: the depth detector on the depth image
    det = detect_rgbd_frame(s, None, dep, 0.12, model=model, hint_rgb=hint)
    assert det.part == "depth" and det.observation.detected
    assert det.observation.detail.startswith("rgbd depth only: colour other")
    assert det.observation.centre_m is not None
    assert np.linalg.norm(det.observation.centre_m - c) < 0.01
    # a depth frame without valid pixels: the colour part
    det = detect_rgbd_frame(s, col, np.zeros_like(dep), 0.12, model=model, hint_rgb=hint)
    assert det.part == "colour" and det.observation.detected
    assert "rgbd colour only: only 0 valid depth pixels" in det.observation.detail
    # a depth frame of the wrong size: the colour part, saying why
    det = detect_rgbd_frame(s, col, dep[:100], 0.12, model=model, hint_rgb=hint)
    assert det.part == "colour" and "registered to the colour frame" in det.observation.detail
    # neither: rejected, naming the sensor and both parts' reasons
    blank = np.full_like(col, 90)
    det = detect_rgbd_frame(s, blank, np.zeros_like(dep), 0.12, model=model, hint_rgb=hint)
    assert det.part == "" and not det.observation.detected
    detail = det.observation.detail
    assert detail.startswith("sensor rgbd: colour: ") and "; depth " in detail
    # the tracker: a second frame near the first starts from the tracked circle
    track = RgbdTrack()
    detect_rgbd_frame(s, col, dep, 0.12, model=model, hint_rgb=hint, state=track)
    assert track.colour.circle is not None and track.colour.misses == 0


def test_part_of_reads_the_label_back() -> None:
    assert part_of("rgbd fused") == "fused"
    assert part_of("rgbd fused, colour bearing only: colour and depth ranges ...") == "bearing"
    assert part_of("rgbd colour only: only 3 valid depth pixels") == "colour"
    assert part_of("rgbd depth only: colour not_found: no circle found") == "depth"
    assert part_of("") == part_of("sensor rgbd: no circle found") == ""


def test_rgbd_frame_refuses_another_modality() -> None:
    from ballcal.detect import DetectError

    mono = _rig().sensor("mono")
    with pytest.raises(DetectError, match="not an rgbd sensor"):
        detect_rgbd_frame(mono, None, None, 0.12)


# --------------------------------------------------------------------------- centres log


def test_rgbd_pairs_frames_by_stamp() -> None:
    from ballcal.detect.log import _RgbdPairs

    p = _RgbdPairs()
    c, d = ("c", b""), ("d", b"")
    assert p.add(False, 10, c) == []  # waits for its depth frame
    assert p.add(True, 10, d) == [(10, c, d)]
    assert p.add(True, 20, d) == []  # depth first, colour to come
    assert p.add(False, 30, c) == [(20, None, d)]  # colour moved past 20: no partner
    assert p.add(True, 30, d) == [(30, c, d)]
    for t in range(40, 40 + 10 * (p.MAX_OPEN + 5), 10):  # a stream that never comes
        p.add(False, t, c)
    assert len(p.open) <= p.MAX_OPEN
    rest = p.flush()
    assert rest and all(x[2] is None for x in rest) and not p.open


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """10 frames of lab4_rgbd (seed 2)."""
    log = tmp_path_factory.mktemp("rgbd") / "sim.mcap"
    capture.simulate(_rig(), log, frames=10, seed=2)
    return log


def test_detect_log_gives_one_centre_per_rgbd_frame(sim_log: Path, tmp_path: Path) -> None:
    from ballcal.detect import detect_log
    from ballcal.replay.evaluate import ground_truth_poses

    log = sim_log
    summary = detect_log(log, tmp_path / "c.mcap", sensors=["rgbd", "rgb"])
    assert summary.sensors["rgbd"].frames == 10 and summary.sensors["rgbd"].detections == 10
    parts = summary.sensors["rgbd"].rgbd_parts
    assert sum(parts.values()) == 10 and set(parts) <= {"fused", "bearing"}, parts
    assert summary.to_dict()["sensors"]["rgbd"]["rgbd_parts"] == dict(sorted(parts.items()))
    assert "rgbd_parts" not in summary.to_dict()["sensors"]["rgb"]
    reader = open_log(tmp_path / "c.mcap")
    topics = set(reader.topics())
    assert "/rgbd/ball" in topics and not any("depth" in t for t in topics)
    msgs = list(reader.messages(topics=["/rgbd/ball"]))
    assert len(msgs) == 10 and all(m.message.detected for m in msgs)
    assert all(part_of(m.message.reject_detail) in ("fused", "bearing") for m in msgs)
    # against the truth: the ball's centre (reference frame) at each frame's true time
    truth = {
        m.message.stamp_ns: np.array(m.message.centre_ref_m)
        for m in open_log(log).messages(topics=["/ground_truth/ball"])
    }
    true_ns = [m.publish_time_ns for m in open_log(log).messages(topics=["/rgbd/image"])]
    ref_from = ground_truth_poses(log)["rgbd"]
    for m, t in zip(msgs, true_ns, strict=True):
        p = np.linalg.inv(ref_from) @ np.append(truth[t], 1.0)
        assert np.linalg.norm(np.array(m.message.centre_m) - p[:3]) < 0.01


def test_rgbd_sensor_calibrates_with_its_depth_scale(tmp_path: Path) -> None:
    """lab4_rgbd with the rgbd sensor's depths 2 % long (seeds 5-7): the pipeline's joint
    solve, the depth scale estimated, recovers the scale within its 4σ and the sensor's
    pose within 3.5× its reported 1σ (the 99 % point of a 3D error), with a median
    translation error under 5 mm (simulator truth)."""
    from ballcal.replay.evaluate import ground_truth_poses, pose_error
    from ballcal.replay.pipeline import RunOptions, run_pipeline

    rig = _rig()
    errors_mm = []
    for seed in (5, 6, 7):
        log = tmp_path / f"sim{seed}.mcap"
        capture.simulate(
            rig, log, frames=120, seed=seed, faults=capture.FaultSpec(depth_scale={"rgbd": 1.02})
        )
        res = run_pipeline(log, RunOptions(quiet=True, method="joint", depth_scale="estimate"))
        assert res.calibration is not None and res.calibration.joint is not None
        est = res.calibration.joint.sensors["rgbd"]
        assert est.depth_scale is not None and est.depth_scale_sigma is not None
        assert abs(est.depth_scale - 1.02) < max(4 * est.depth_scale_sigma, 0.002), seed
        err = pose_error(res.estimates["joint"]["rgbd"], ground_truth_poses(log)["rgbd"])
        sigma_mm = float(np.linalg.norm(est.t_sigma_mm))
        assert err.rot_err_deg < 0.1 and err.trans_err_mm < 3.5 * sigma_mm, (seed, err, sigma_mm)
        errors_mm.append(err.trans_err_mm)
    assert float(np.median(errors_mm)) < 5.0, errors_mm


def test_rgbd_centres_are_the_same_for_any_worker_count(sim_log: Path, tmp_path: Path) -> None:
    from ballcal.detect import detect_log
    from tests.conftest import centres_log_content

    detect_log(sim_log, tmp_path / "w1.mcap", sensors=["rgbd"], workers=1)
    detect_log(sim_log, tmp_path / "w2.mcap", sensors=["rgbd"], workers=2)
    assert centres_log_content(tmp_path / "w1.mcap") == centres_log_content(tmp_path / "w2.mcap")


# --------------------------------------------------------------------------- ROS 2


def test_ros2_bag_round_trip_keeps_both_streams(tmp_path: Path) -> None:
    """A simulated rgbd log exported to a ROS 2 bag (depth on realsense-ros's
    ``aligned_depth_to_color``) and imported back: the same frames on both topics, paired by
    stamp, and detection fuses them."""
    from ballcal.capture import import_ros2_bag
    from ballcal.detect import detect_log
    from ballcal.replay.compare import RigPoses
    from ballcal.replay.ros2export import export_ros2

    rig = _rig()
    log = tmp_path / "sim.mcap"
    capture.simulate(rig, log, frames=6, seed=3)
    poses = RigPoses(
        source="rig",
        kind="rig",
        reference="rgb",
        poses={
            s.name: np.eye(4) if s.ref_from_sensor is None else s.ref_from_sensor.matrix
            for s in rig.sensors
        },
    )
    result = export_ros2(poses, tmp_path / "out", log_path=log)
    assert result.bag is not None
    counts = result.bag_messages
    assert counts["/rgbd/image_raw/compressed"] == counts["/rgbd/aligned_depth_to_color/image_raw"]
    assert counts["/rgbd/aligned_depth_to_color/camera_info"] == 6
    imported = import_ros2_bag(result.bag, rig, tmp_path / "back.mcap")
    assert imported.topics["rgbd"] == "/rgbd/image_raw/compressed"
    assert imported.topics["rgbd.depth"] == "/rgbd/aligned_depth_to_color/image_raw"
    assert imported.frames["rgbd"] == 6
    back = open_log(tmp_path / "back.mcap")
    orig = open_log(log)
    for topic in ("/rgbd/image", "/rgbd/depth"):
        a = [decode_image(m.message) for m in orig.messages(topics=[topic])]
        b = [decode_image(m.message) for m in back.messages(topics=[topic])]
        assert len(a) == len(b) == 6
        if topic == "/rgbd/depth":  # lossless: the same millimetres
            assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    stamps = [
        [m.log_time_ns for m in back.messages(topics=[t])] for t in ("/rgbd/image", "/rgbd/depth")
    ]
    assert stamps[0] == stamps[1]
    summary = detect_log(tmp_path / "back.mcap", tmp_path / "c.mcap", sensors=["rgbd"])
    assert summary.sensors["rgbd"].detections == 6
    assert sum(summary.sensors["rgbd"].rgbd_parts.get(k, 0) for k in ("fused", "bearing")) == 6


def test_ros2_import_names_a_depth_topic_only_for_rgbd(tmp_path: Path) -> None:
    from ballcal.capture import CaptureError, Ros2BagWriter, import_ros2_bag
    from ballcal.schemas import compressed_image

    rig = _rig()
    bag = tmp_path / "bag"
    img = np.zeros((480, 640, 3), np.uint8)
    with Ros2BagWriter(bag) as w:
        w.write_image(
            "/rgbd/color/image_raw/compressed", compressed_image(img, "rgbd", 1), "rgbd", 1
        )
    with pytest.raises(CaptureError, match="only an rgbd sensor has a depth stream"):
        import_ros2_bag(bag, rig, tmp_path / "a.mcap", topics={"mono.depth": "/x"})
    with pytest.raises(CaptureError, match="depth topic /x is not an image topic"):
        import_ros2_bag(bag, rig, tmp_path / "a.mcap", topics={"rgbd.depth": "/x"})
    res = import_ros2_bag(bag, rig, tmp_path / "b.mcap")  # colour only: said so
    assert res.topics == {"rgbd": "/rgbd/color/image_raw/compressed"}
    assert any("no registered depth topic found" in w for w in res.warnings)


def test_an_undecodable_stream_is_named_and_the_other_used(model: Any) -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    from ballcal.detect.log import _init_worker, _process_rgbd_batch
    from ballcal.schemas import raw_image

    rig = _rig()
    _init_worker(dump_rig(rig), "auto", None, None)
    c, col, dep = _frames(31, 1)[0]
    bad = CompressedImage(format="jpeg", data=b"not a jpeg").SerializeToString()
    good_depth = ("foxglove.RawImage", raw_image(dep, "rgbd", 1).SerializeToString())
    good_colour = ("foxglove.CompressedImage", compressed_image(col, "rgbd", 1).SerializeToString())
    bad_colour = ("foxglove.CompressedImage", bad)
    ((_, _, obs),) = _process_rgbd_batch("rgbd", [(0, 1, bad_colour, good_depth)])
    assert obs.detected and obs.detail.startswith("rgbd depth only: colour other: colour frame 0")
    assert obs.centre_m is not None and np.linalg.norm(obs.centre_m - c) < 0.01
    ((_, _, obs),) = _process_rgbd_batch("rgbd", [(0, 1, good_colour, ("foxglove.RawImage", bad))])
    assert obs.detected and obs.detail.startswith("rgbd colour only: depth frame 0 not decoded")
    ((_, _, obs),) = _process_rgbd_batch("rgbd", [(0, 1, bad_colour, None)])
    assert not obs.detected and obs.reason == pb.REJECT_DECODE_ERROR
    assert (
        "colour frame 0 not decoded" in obs.detail and "no depth frame at this stamp" in obs.detail
    )


def test_an_rgbd_log_is_one_time_shard(tmp_path: Path) -> None:
    """Shards replay camera batches one stream at a time; an rgbd sensor pairs two, so its
    log is planned as one shard (detected whole, the same as `ballcal run`)."""
    from ballcal.capture import simulate
    from ballcal.detect import plan_shards
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    log = tmp_path / "rgbd.mcap"
    simulate(load_rig(resolve_rig("lab4_rgbd")), log, frames=40, seed=0)
    assert len(plan_shards(log, 0.3)) == 1
    plain = tmp_path / "lab4.mcap"
    simulate(load_rig(resolve_rig("lab4")), plain, frames=40, seed=0)
    assert len(plan_shards(plain, 0.3)) > 1
