"""ROS 2 bag import, with a bag written in the test by mcap-ros2-support."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ballcal.capture import CaptureError, Scene, import_ros2_bag, render_frame
from ballcal.capture.ros2 import CAMERA_INFO_MSGDEF, COMPRESSED_IMAGE_MSGDEF, IMAGE_MSGDEF
from ballcal.replay.cli import main
from ballcal.schemas import Rig, decode_image, open_log

T0 = 1_700_000_000_000_000_000


def _header(stamp_ns: int, frame: str) -> dict[str, object]:
    return {
        "stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
        "frame_id": frame,
    }


def _write_bag(rig: Rig, path: Path, n: int = 5) -> dict[str, list[np.ndarray]]:
    import cv2
    from mcap_ros2.writer import Writer

    scene = Scene.default("low")
    rng = np.random.default_rng(0)
    frames: dict[str, list[np.ndarray]] = {"rgb": [], "mono": [], "depth": []}
    with open(path, "wb") as f:
        w = Writer(f)
        img_schema = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_MSGDEF)
        cmp_schema = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE_MSGDEF)
        info_schema = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_MSGDEF)
        for i in range(n):
            stamp = T0 + i * 33_333_333
            c = np.array([0.02 * i, 0.0, 2.4])
            for name in frames:
                frames[name].append(render_frame(rig.sensor(name), c, 0.12, rng=rng, scene=scene))
            rgb = frames["rgb"][-1]
            # colour as raw bgr8 with row padding, mono as JPEG, depth as raw 16UC1
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            padded = np.zeros((480, 640 * 3 + 8), np.uint8)
            padded[:, : 640 * 3] = bgr.reshape(480, -1)
            w.write_message(
                "/cam_rgb/image_raw",
                img_schema,
                {
                    "header": _header(stamp, "rgb_optical"),
                    "height": 480,
                    "width": 640,
                    "encoding": "bgr8",
                    "is_bigendian": 0,
                    "step": 640 * 3 + 8,
                    "data": padded.tobytes(),
                },
                log_time=stamp + 5_000_000,
            )
            ok, jpg = cv2.imencode(".jpg", frames["mono"][-1])
            assert ok
            w.write_message(
                "/mono/image_raw/compressed",
                cmp_schema,
                {"header": _header(stamp, "mono"), "format": "jpeg", "data": jpg.tobytes()},
                log_time=stamp + 6_000_000,
            )
            d = frames["depth"][-1]
            w.write_message(
                "/depth/image_raw",
                img_schema,
                {
                    "header": _header(stamp + 1_000_000, "depth"),
                    "height": 480,
                    "width": 640,
                    "encoding": "16UC1",
                    "is_bigendian": 0,
                    "step": 1280,
                    "data": d.astype("<u2").tobytes(),
                },
                log_time=stamp + 7_000_000,
            )
            s = rig.sensor("depth")
            w.write_message(
                "/depth/camera_info",
                info_schema,
                {
                    "header": _header(stamp, "depth"),
                    "height": 480,
                    "width": 640,
                    "distortion_model": "plumb_bob",
                    "d": [0.0] * 5,
                    "k": [float(v) for v in s.camera_matrix.ravel()],
                    "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                    "p": [0.0] * 12,
                    "binning_x": 0,
                    "binning_y": 0,
                    "roi": {
                        "x_offset": 0,
                        "y_offset": 0,
                        "height": 0,
                        "width": 0,
                        "do_rectify": False,
                    },
                },
                log_time=stamp,
            )
        w.finish()
    return frames


def test_import_bag_end_to_end(lab_rig: Rig, tmp_path: Path) -> None:
    bag = tmp_path / "bag.mcap"
    frames = _write_bag(lab_rig, bag)
    out = tmp_path / "log.mcap"
    result = import_ros2_bag(
        bag,
        lab_rig,
        out,
        topics={
            "rgb": "/cam_rgb/image_raw",
            "mono": "/mono/image_raw/compressed",
            "depth": "/depth/image_raw",
        },
        image_format="png",
    )
    assert result.frames == {"rgb": 5, "mono": 5, "depth": 5}
    assert result.passed_through == 5  # the mono JPEGs went through untouched
    log = open_log(out)
    assert log.rig == lab_rig and log.kind == "capture"
    rgb = list(log.messages(topics=["/rgb/image"]))
    depth = list(log.messages(topics=["/depth/depth"]))
    mono = list(log.messages(topics=["/mono/image"]))
    for i in range(5):
        np.testing.assert_array_equal(decode_image(rgb[i].message), frames["rgb"][i])  # PNG
        np.testing.assert_array_equal(decode_image(depth[i].message), frames["depth"][i])
        assert np.abs(decode_image(mono[i].message).astype(int) - frames["mono"][i]).mean() < 3
        # log time = header stamp, publish time = the bag's receive time
        assert rgb[i].log_time_ns == T0 + i * 33_333_333
        assert rgb[i].publish_time_ns == T0 + i * 33_333_333 + 5_000_000
        assert depth[i].log_time_ns == T0 + i * 33_333_333 + 1_000_000
    assert log.topics()["/depth/camera_info"].message_count == 1


def test_import_finds_usual_topic_names_and_reports_missing_ones(
    lab_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "bag.mcap"
    _write_bag(lab_rig, bag, n=2)
    out = tmp_path / "auto.mcap"
    code = main(["import", str(bag), "--rig", "lab4", "-o", str(out), "-q"])
    assert code == 0
    log = open_log(out)
    # /mono/image_raw/compressed and /depth/image_raw are found; /cam_rgb/... is not usual
    assert log.topics()["/mono/image"].message_count == 2
    assert log.topics()["/depth/depth"].message_count == 2
    assert "/rgb/image" not in log.topics()
    result = import_ros2_bag(bag, lab_rig, tmp_path / "again.mcap")
    assert any("sensor rgb: no image topic found" in w for w in result.warnings)


def test_import_bad_input(lab_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "bag.mcap"
    _write_bag(lab_rig, bag, n=1)
    out = tmp_path / "bad.mcap"
    with pytest.raises(CaptureError, match=r"sensor rgb: topic /nope is not in the bag; bag has"):
        import_ros2_bag(bag, lab_rig, out, topics={"rgb": "/nope"})
    with pytest.raises(
        CaptureError,
        match=r"sensor rgb: topic /depth/camera_info carries sensor_msgs/msg/CameraInfo",
    ):
        import_ros2_bag(bag, lab_rig, out, topics={"rgb": "/depth/camera_info"})
    # wrong size for the rig: the IR camera is 320x256, the bag's colour frames 640x480
    with pytest.raises(CaptureError, match=r"sensor ir .*image is 640x480, the rig says 320x256"):
        import_ros2_bag(bag, lab_rig, out, topics={"ir": "/cam_rgb/image_raw"})
    assert not out.exists()  # atomic: a failed import leaves no log
    assert not list(tmp_path.glob("bad.mcap*.partial"))
    code = main(["import", str(tmp_path / "missing.mcap"), "--rig", "lab4", "-o", str(out)])
    assert code == 1
    assert "bag file not found" in capsys.readouterr().err
