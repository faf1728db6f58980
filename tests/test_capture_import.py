"""ROS 2 bag import from bags written in the test by rosbags: directories (sqlite3 and
mcap storage), a bare .db3, a bare .mcap and a Humble-style .db3 (no message definitions)."""

from __future__ import annotations

import dataclasses
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from ballcal.capture import CaptureError, Scene, import_ros2_bag, render_frame
from ballcal.replay.cli import main
from ballcal.schemas import Rig, decode_image, open_log

T0 = 1_700_000_000_000_000_000
FRAMES = {"rgb": "cam_rgb_optical_frame", "mono": "mono_optical_frame", "depth": "depth_link"}


def _write_bag(
    rig: Rig,
    path: Path,
    n: int = 5,
    storage: str = "sqlite3",
    frame_ids: dict[str, str] = FRAMES,
) -> dict[str, list[np.ndarray]]:
    """A rosbag2 directory at ``path``: rgb as padded bgr8, mono as JPEG, depth as 16UC1
    plus its camera_info; header frame ids from ``frame_ids``."""
    import cv2
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Image, Compressed, Info = (
        T["sensor_msgs/msg/Image"],
        T["sensor_msgs/msg/CompressedImage"],
        T["sensor_msgs/msg/CameraInfo"],
    )

    def header(stamp_ns: int, frame: str) -> object:
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](
                sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
            ),
            frame_id=frame,
        )

    scene = Scene.default("low")
    rng = np.random.default_rng(0)
    frames: dict[str, list[np.ndarray]] = {"rgb": [], "mono": [], "depth": []}
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Writer(path, version=8, storage_plugin=plugin) as w:
        c_rgb = w.add_connection("/cam_rgb/image_raw", Image.__msgtype__, typestore=ts)
        c_mono = w.add_connection(
            "/mono/image_raw/compressed", Compressed.__msgtype__, typestore=ts
        )
        c_depth = w.add_connection("/depth/image_raw", Image.__msgtype__, typestore=ts)
        c_info = w.add_connection("/depth/camera_info", Info.__msgtype__, typestore=ts)

        def put(conn: object, msg: object, t: int) -> None:
            w.write(conn, t, ts.serialize_cdr(msg, msg.__msgtype__))  # type: ignore[attr-defined]

        for i in range(n):
            stamp = T0 + i * 33_333_333
            c = np.array([0.02 * i, 0.0, 2.4])
            for name in frames:
                frames[name].append(render_frame(rig.sensor(name), c, 0.12, rng=rng, scene=scene))
            bgr = cv2.cvtColor(frames["rgb"][-1], cv2.COLOR_RGB2BGR)
            padded = np.zeros((480, 640 * 3 + 8), np.uint8)
            padded[:, : 640 * 3] = bgr.reshape(480, -1)
            put(
                c_rgb,
                Image(
                    header=header(stamp, frame_ids["rgb"]),
                    height=480,
                    width=640,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=640 * 3 + 8,
                    data=padded.ravel(),
                ),
                stamp + 5_000_000,
            )
            ok, jpg = cv2.imencode(".jpg", frames["mono"][-1])
            assert ok
            put(
                c_mono,
                Compressed(
                    header=header(stamp, frame_ids["mono"]), format="jpeg", data=jpg.ravel()
                ),
                stamp + 6_000_000,
            )
            d = frames["depth"][-1]
            put(
                c_depth,
                Image(
                    header=header(stamp + 1_000_000, frame_ids["depth"]),
                    height=480,
                    width=640,
                    encoding="16UC1",
                    is_bigendian=0,
                    step=1280,
                    data=np.frombuffer(d.astype("<u2").tobytes(), np.uint8),
                ),
                stamp + 7_000_000,
            )
            s = rig.sensor("depth")
            roi = T["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            )
            put(
                c_info,
                Info(
                    header=header(stamp, frame_ids["depth"]),
                    height=480,
                    width=640,
                    distortion_model="plumb_bob",
                    d=np.zeros(5),
                    k=s.camera_matrix.ravel().astype(np.float64),
                    r=np.eye(3).ravel(),
                    p=np.zeros(12),
                    binning_x=0,
                    binning_y=0,
                    roi=roi,
                ),
                stamp,
            )
    return frames


def _bag_variant(rig: Rig, tmp_path: Path, variant: str, n: int = 5) -> tuple[Path, dict]:
    """The bag as ``ros2 bag record`` leaves it (``dir-sqlite3``, ``dir-mcap``) or one of its
    storage files alone (``db3``, ``mcap``, ``humble-db3``: schema 3, no message definitions)."""
    storage = "mcap" if "mcap" in variant else "sqlite3"
    bag = tmp_path / f"bag_{variant}"
    frames = _write_bag(rig, bag, n=n, storage=storage)
    if variant.startswith("dir"):
        return bag, frames
    (file,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    if variant == "humble-db3":
        with sqlite3.connect(file) as db:
            db.execute("DELETE FROM message_definitions")
            db.execute("UPDATE schema SET schema_version = 3, ros_distro = 'humble'")
    return file, frames


VARIANTS = ["dir-sqlite3", "dir-mcap", "db3", "mcap", "humble-db3"]


@pytest.mark.parametrize("variant", VARIANTS)
def test_import_bag_end_to_end(lab_rig: Rig, tmp_path: Path, variant: str) -> None:
    bag, frames = _bag_variant(lab_rig, tmp_path, variant)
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
    assert result.frame_ids == FRAMES
    log = open_log(out)
    assert log.kind == "capture"
    rig = log.require_rig()
    # the bag's header.frame_id is the log's frame for each imported sensor; ir is the rig's
    assert {s.name: s.frame_id for s in rig.sensors} == {**FRAMES, "ir": "ir"}
    assert [s.camera_matrix.tolist() for s in rig.sensors] == [
        s.camera_matrix.tolist() for s in lab_rig.sensors
    ]
    rgb = list(log.messages(topics=["/rgb/image"]))
    depth = list(log.messages(topics=["/depth/depth"]))
    mono = list(log.messages(topics=["/mono/image"]))
    for i in range(5):
        np.testing.assert_array_equal(decode_image(rgb[i].message), frames["rgb"][i])  # PNG
        np.testing.assert_array_equal(decode_image(depth[i].message), frames["depth"][i])
        assert np.abs(decode_image(mono[i].message).astype(int) - frames["mono"][i]).mean() < 3
        assert rgb[i].message.frame_id == FRAMES["rgb"]
        assert depth[i].message.frame_id == FRAMES["depth"]
        # log time = header stamp, publish time = the bag's receive time
        assert rgb[i].log_time_ns == T0 + i * 33_333_333
        assert rgb[i].publish_time_ns == T0 + i * 33_333_333 + 5_000_000
        assert depth[i].log_time_ns == T0 + i * 33_333_333 + 1_000_000
    assert log.topics()["/depth/camera_info"].message_count == 1
    info = next(iter(log.messages(topics=["/depth/camera_info"]))).message
    assert info.frame_id == FRAMES["depth"]


def test_import_finds_usual_topic_names_and_reports_missing_ones(
    lab_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, _ = _bag_variant(lab_rig, tmp_path, "dir-sqlite3", n=2)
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


def test_import_frame_id_clash_keeps_the_rigs(lab_rig: Rig, tmp_path: Path) -> None:
    """A bag frame that another sensor of the rig already has: the rig's is kept, with a
    warning naming both; an empty frame id keeps the rig's silently."""
    bag = tmp_path / "clash"
    _write_bag(lab_rig, bag, n=1, frame_ids={"rgb": "x", "mono": "ir", "depth": ""})
    result = import_ros2_bag(
        bag,
        lab_rig,
        tmp_path / "log.mcap",
        topics={"mono": "/mono/image_raw/compressed", "depth": "/depth/image_raw"},
    )
    assert result.frame_ids == {"mono": "mono", "depth": "depth"}
    assert any(
        "sensor mono: the bag's frame id 'ir' is also ir's; keeping the rig's 'mono'" in w
        for w in result.warnings
    ), result.warnings
    assert len(result.warnings) == 1
    # a rig that names its own frame: the bag's wins, with a warning naming both
    named = dataclasses.replace(
        lab_rig,
        sensors=tuple(
            dataclasses.replace(s, frame_id="mono_cam") if s.name == "mono" else s
            for s in lab_rig.sensors
        ),
    )
    bag2 = tmp_path / "named"
    _write_bag(lab_rig, bag2, n=1)
    result = import_ros2_bag(
        bag2, named, tmp_path / "log2.mcap", topics={"mono": "/mono/image_raw/compressed"}
    )
    assert result.frame_ids == {"mono": "mono_optical_frame"}
    assert result.warnings == [
        "sensor mono: the bag's frame id 'mono_optical_frame' replaces the rig's 'mono_cam'"
    ]


def test_import_bad_input(lab_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag, _ = _bag_variant(lab_rig, tmp_path, "dir-sqlite3", n=1)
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
    assert "bag not found" in capsys.readouterr().err
    # a file that is no bag, under each name a bag can have: one line, exit 1
    for name in ("junk.db3", "junk.mcap", "junk.txt"):
        (tmp_path / name).write_bytes(b"SQLite format 3\0 but not really")
        code = main(["import", str(tmp_path / name), "--rig", "lab4", "-o", str(out)])
        err = capsys.readouterr().err
        assert code == 1 and "not a" in err and "ROS 2 bag" in err, err
        assert len(err.strip().splitlines()) == 1
    # a directory without metadata.yaml and without storage files
    (tmp_path / "empty").mkdir()
    with pytest.raises(CaptureError, match=r"no metadata.yaml; no .db3 or .mcap file"):
        import_ros2_bag(tmp_path / "empty", lab_rig, out)


def test_import_bag_directory_without_metadata_reads_its_storage_file(
    lab_rig: Rig, tmp_path: Path
) -> None:
    """A recording killed before metadata.yaml was written: its one .db3 is read."""
    bag, _ = _bag_variant(lab_rig, tmp_path, "dir-sqlite3", n=2)
    (bag / "metadata.yaml").unlink()
    result = import_ros2_bag(bag, lab_rig, tmp_path / "log.mcap")
    assert result.frames == {"mono": 2, "depth": 2}
