"""Real capture: image folders, video files, counting, Ctrl-C, kill -9, bad input."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from ballcal.capture import (
    FRAME_SETS_TOPIC,
    ArraySource,
    CaptureError,
    DeviceSource,
    ImageFolderSource,
    Scene,
    make_sources,
    record,
    render_frame,
)
from ballcal.schemas import Rig, decode_image, load_rig, open_log, rig_to_dict, topics
from tests.conftest import REPO


def _frames(rig: Rig, name: str, n: int, seed: int = 0) -> list[np.ndarray]:
    s = rig.sensor(name)
    scene = Scene.default("low")
    rng = np.random.default_rng(seed)
    return [
        render_frame(s, np.array([0.3 * i / n - 0.15, 0.0, 2.5]), 0.12, rng=rng, scene=scene)
        for i in range(n)
    ]


def _write_folder(folder: Path, images: list[np.ndarray]) -> None:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        out = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        assert cv2.imwrite(str(folder / f"{i:04d}.png"), out)


def _rig_with_sources(rig: Rig, tmp: Path, sources: dict[str, dict[str, Any]]) -> Path:
    d = rig_to_dict(rig)
    d["sensors"] = [s for s in d["sensors"] if s["name"] in sources]
    for s in d["sensors"]:
        s["source"] = sources[s["name"]]
    if d["reference"] not in sources:
        d["reference"] = d["sensors"][0]["name"]
    path = tmp / "rig.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def _last_summary(path: Path) -> dict[str, Any]:
    log = open_log(path)
    msgs = [m.message for m in log.messages(topics=[topics.CAPTURE_SUMMARY])]
    assert msgs, "no capture summary in the log"
    return {s.sensor: s for s in msgs[-1].sensors}


def test_capture_from_image_folders_and_a_video_end_to_end(lab_rig: Rig, tmp_path: Path) -> None:
    import cv2

    rgb = _frames(lab_rig, "rgb", 12)
    depth = _frames(lab_rig, "depth", 12)
    mono = _frames(lab_rig, "mono", 12)
    _write_folder(tmp_path / "rgb", rgb)
    _write_folder(tmp_path / "depth", depth)
    s = lab_rig.sensor("mono")
    vw = cv2.VideoWriter(
        str(tmp_path / "mono.avi"),
        cv2.VideoWriter.fourcc(*"MJPG"),
        30,
        (s.width_px, s.height_px),
        False,
    )
    assert vw.isOpened()
    for img in mono:
        vw.write(img)
    vw.release()
    rig_path = _rig_with_sources(
        lab_rig,
        tmp_path,
        {
            "rgb": {"type": "images", "path": "rgb"},
            "mono": {"type": "video", "path": "mono.avi"},
            "depth": {"type": "images", "path": "depth"},
        },
    )
    rig = load_rig(rig_path)
    out = tmp_path / "field.mcap"
    result = record(rig, out, make_sources(rig), image_format="png")
    assert result.sync == "hardware"
    log = open_log(out)
    assert not log.truncated
    assert log.rig == rig
    got = {
        n: [m for m in log.messages(topics=[rig.sensor(n).topics.image])] for n in rig.sensor_names
    }
    for n in rig.sensor_names:
        assert len(got[n]) == 12
        assert result.sensors[n].received == result.sensors[n].written == 12
    # lossless: PNG colour and 16UC1 depth decode to exactly the source frames, in order
    for i, m in enumerate(got["rgb"]):
        np.testing.assert_array_equal(decode_image(m.message), rgb[i])
    for i, m in enumerate(got["depth"]):
        np.testing.assert_array_equal(decode_image(m.message), depth[i])
    # the video went through MJPG: close, not exact
    for i, m in enumerate(got["mono"]):
        diff = np.abs(decode_image(m.message).astype(int) - mono[i].astype(int))
        assert diff.mean() < 3.0
    # shared 30 Hz stamps: 12 frame sets of all three sensors, 33.3 ms apart
    sets = [m.message for m in log.messages(topics=[FRAME_SETS_TOPIC])]
    assert len(sets) == 12 and all(sorted(fs.sensors) == ["depth", "mono", "rgb"] for fs in sets)
    gaps = np.diff([fs.stamp_ns for fs in sets])
    np.testing.assert_allclose(gaps, 1e9 / 30, atol=1e5)
    summary = _last_summary(out)
    assert {n: summary[n].frames_written for n in summary} == {"rgb": 12, "mono": 12, "depth": 12}


class _LiveArray(ArraySource):
    live = True


def test_every_dropped_frame_is_counted(lab_rig: Rig, tmp_path: Path) -> None:
    """A live source faster than the writer: drops happen and are all accounted for."""
    rig = dataclasses.replace(lab_rig, sensors=(lab_rig.sensor("rgb"), lab_rig.sensor("ir")))
    imgs = _frames(lab_rig, "rgb", 2)
    irs = _frames(lab_rig, "ir", 2)
    sources = {
        "rgb": _LiveArray(rig.sensor("rgb"), imgs, frames=150),
        "ir": ArraySource(rig.sensor("ir"), irs, frames=40),
    }

    def slow(_snap: Any) -> None:
        time.sleep(0.004)  # a writer that falls behind

    out = tmp_path / "drops.mcap"
    result = record(
        rig, out, sources, queue_frames=2, status=slow, status_interval_s=0.0, sync="software"
    )
    st = result.sensors["rgb"]
    assert st.received == 150
    assert st.dropped > 0
    assert st.written + st.dropped == st.received
    assert "queue full" in st.drop_detail
    log = open_log(out)
    assert log.topics()["/rgb/image"].message_count == st.written
    # the file source is never dropped: it waits for the writer
    assert result.sensors["ir"].written == 40 and result.sensors["ir"].dropped == 0
    summary = _last_summary(out)
    assert summary["rgb"].frames_dropped == st.dropped
    assert summary["rgb"].frames_received == 150


def test_bad_sources_are_clear_errors_and_write_nothing(lab_rig: Rig, tmp_path: Path) -> None:
    rig = dataclasses.replace(lab_rig, sensors=(lab_rig.sensor("rgb"),))
    out = tmp_path / "never.mcap"
    with pytest.raises(
        CaptureError,
        match=r"sensor rgb \(device /dev/nonexistent-video9\): the device does not open",
    ):
        record(rig, out, {"rgb": DeviceSource(rig.sensor("rgb"), "/dev/nonexistent-video9")})
    assert not out.exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(CaptureError, match=r"sensor rgb \(image folder .*empty\): no images"):
        record(rig, out, {"rgb": ImageFolderSource(rig.sensor("rgb"), tmp_path / "empty")})
    assert not out.exists()
    with pytest.raises(CaptureError, match="folder not found"):
        record(rig, out, {"rgb": ImageFolderSource(rig.sensor("rgb"), tmp_path / "missing")})
    rig_path = _rig_with_sources(lab_rig, tmp_path, {"rgb": {"type": "video", "path": "x.avi"}})
    with pytest.raises(CaptureError, match=r"sensor rgb \(video file .*x.avi\): file not found"):
        make_sources(load_rig(rig_path))["rgb"].open()


def test_wrong_size_images_stop_the_capture_and_keep_what_was_written(
    lab_rig: Rig, tmp_path: Path
) -> None:
    rig = dataclasses.replace(lab_rig, sensors=(lab_rig.sensor("rgb"), lab_rig.sensor("ir")))
    good = _frames(lab_rig, "rgb", 5)
    _write_folder(tmp_path / "rgb", [*good, np.zeros((100, 120, 3), np.uint8)])
    _write_folder(tmp_path / "ir", _frames(lab_rig, "ir", 6))
    out = tmp_path / "partial.mcap"
    with pytest.raises(
        CaptureError,
        match=r"sensor rgb \(image folder .*\): 0005.png: image is 120x100, the rig says 640x480",
    ):
        record(
            rig,
            out,
            {
                "rgb": ImageFolderSource(rig.sensor("rgb"), tmp_path / "rgb"),
                "ir": ImageFolderSource(rig.sensor("ir"), tmp_path / "ir"),
            },
        )
    log = open_log(out)
    assert not log.truncated  # closed cleanly
    assert log.topics()["/rgb/image"].message_count == 5
    frames = [decode_image(m.message) for m in log.messages(topics=["/rgb/image"])]
    for a, b in zip(frames, good, strict=True):
        assert np.abs(a.astype(int) - b.astype(int)).mean() < 3  # JPEG of the same frame


def test_stop_event_finishes_cleanly(lab_rig: Rig, tmp_path: Path) -> None:
    rig = dataclasses.replace(lab_rig, sensors=(lab_rig.sensor("ir"),))
    src = ArraySource(rig.sensor("ir"), _frames(lab_rig, "ir", 1), frames=10_000, realtime=True)
    stop = threading.Event()
    threading.Timer(0.6, stop.set).start()
    out = tmp_path / "stop.mcap"
    result = record(rig, out, {"ir": src}, stop_event=stop)
    n = result.sensors["ir"].written
    assert 8 <= n <= 25  # ~0.6 s at 25 Hz
    assert open_log(out).topics()["/ir/image"].message_count == n


def _sim_rig(lab_rig: Rig, tmp_path: Path) -> Path:
    return _rig_with_sources(lab_rig, tmp_path, {"rgb": {"type": "sim"}, "ir": {"type": "sim"}})


def _start_capture(rig_path: Path, out: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "ballcal.replay", "capture", str(rig_path), "-o", str(out), "-q"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_for_growth(proc: subprocess.Popen[bytes], out: Path, min_bytes: int) -> None:
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"capture exited early: {proc.stderr.read().decode()}")  # type: ignore[union-attr]
        if out.exists() and out.stat().st_size > min_bytes:
            return
        time.sleep(0.1)
    raise AssertionError("capture wrote nothing in 40 s")


def test_kill_9_leaves_a_recoverable_log(lab_rig: Rig, tmp_path: Path) -> None:
    rig_path = _sim_rig(lab_rig, tmp_path)
    out = tmp_path / "killed.mcap"
    proc = _start_capture(rig_path, out)
    try:
        # ~1 MB flushed: at least a dozen rgb frames whatever the machine's load (a
        # fixed sleep would make the count depend on it)
        _wait_for_growth(proc, out, 1_000_000)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    log = open_log(out)
    assert log.truncated
    assert log.recovery is not None and log.recovery.messages_recovered > 0
    assert log.rig is not None and log.rig.sensor_names == ["rgb", "ir"]
    imgs = list(log.messages(topics=["/rgb/image"]))
    assert len(imgs) >= 10
    for m in imgs[:3] + imgs[-3:]:
        assert decode_image(m.message).shape == (480, 640, 3)


def test_sigint_finishes_the_file_cleanly(lab_rig: Rig, tmp_path: Path) -> None:
    rig_path = _sim_rig(lab_rig, tmp_path)
    out = tmp_path / "ctrlc.mcap"
    proc = _start_capture(rig_path, out)
    try:
        _wait_for_growth(proc, out, 100_000)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
    assert proc.returncode == 0, proc.stderr.read().decode()  # type: ignore[union-attr]
    log = open_log(out)
    assert not log.truncated
    summary = _last_summary(out)
    for name in ("rgb", "ir"):
        c = summary[name]
        assert c.frames_written == log.topics()[f"/{name}/image"].message_count > 0
        assert c.frames_received == c.frames_written + c.frames_dropped


def test_software_sync_groups_frames_within_the_tolerance() -> None:
    """Three sensors at 30 Hz with +-3 ms receive jitter form one set per instant; a
    fourth sensor half a period (16.7 ms) out of phase, beyond the 8 ms tolerance of
    every set, joins none."""
    from ballcal.capture.recorder import _FrameSets

    rng = np.random.default_rng(0)
    sets = _FrameSets(8_000_000, "software")
    msgs = []
    for i in range(30):
        t = 1_000_000_000 + round(i * 1e9 / 30)
        for name in ("a", "b", "c"):
            sets.add(name, t + round(rng.uniform(-3e6, 3e6)), i)
        sets.add("late", t + round(1e9 / 60), i)
        msgs += sets.close_before(t - 100_000_000)
    msgs += sets.close_before(None)
    assert len(msgs) == 30
    assert all(sorted(m.sensors) == ["a", "b", "c"] for m in msgs)
    assert [list(m.frame_indices) for m in msgs] == [[i, i, i] for i in range(30)]
    assert all(m.sync == "software" for m in msgs)
    spread = [max(m.frame_stamps_ns) - min(m.frame_stamps_ns) for m in msgs]
    assert max(spread) <= 6_000_000


def _write_jpegs(folder: Path, images: list[np.ndarray], names: list[str]) -> list[bytes]:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for img, name in zip(images, names, strict=True):
        bgr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 85])
        assert ok
        (folder / name).write_bytes(buf.tobytes())
        out.append(buf.tobytes())
    return out


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_jpeg_folder_is_passed_through_byte_for_byte(
    lab_rig: Rig, tmp_path: Path, fmt: str
) -> None:
    """JPEG files are stored as they are (no decode/re-encode generation loss) when the
    capture format is JPEG; asked for PNG, they are decoded and stored losslessly."""
    import cv2

    files = _write_jpegs(
        tmp_path / "rgb", _frames(lab_rig, "rgb", 6), [f"{i}.jpg" for i in range(6)]
    )
    rig = load_rig(_rig_with_sources(lab_rig, tmp_path, {"rgb": {"type": "images", "path": "rgb"}}))
    out = tmp_path / "c.mcap"
    record(rig, out, make_sources(rig), image_format=fmt)
    stored = [m.message for m in open_log(out).messages(topics=["/rgb/image"])]
    assert len(stored) == 6
    for msg, data in zip(stored, files, strict=True):
        assert msg.format == fmt
        if fmt == "jpeg":
            assert msg.data == data
        else:
            want = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            got = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
            assert np.array_equal(want, got)  # the JPEG's pixels, losslessly


def test_source_start_and_offset_line_the_clocks_up(lab_rig: Rig, tmp_path: Path) -> None:
    """One folder with file-name stamps (ns) and one without (stamped from the capture's
    start on the host clock): the second joins no frame set and the capture says so, naming
    it; with its ``start_ns`` (and an ``offset_ns``) in the rig it lines up."""
    t0 = 1_700_000_000_000_000_000
    period = round(1e9 / 30)
    _write_jpegs(
        tmp_path / "rgb", _frames(lab_rig, "rgb", 8), [f"{t0 + i * period}.jpg" for i in range(8)]
    )
    _write_jpegs(tmp_path / "mono", _frames(lab_rig, "mono", 8), [f"{i:04d}.jpg" for i in range(8)])
    plain = {"rgb": {"type": "images", "path": "rgb"}, "mono": {"type": "images", "path": "mono"}}
    rig = load_rig(_rig_with_sources(lab_rig, tmp_path, plain))
    res = record(rig, tmp_path / "a.mcap", make_sources(rig))
    assert len(res.warnings) == 2 and res.frame_sets == 0
    assert any(w.startswith("mono joined no frame set") for w in res.warnings)
    assert "offset_ns or start_ns" in res.describe()
    aligned = {
        "rgb": {"type": "images", "path": "rgb"},
        "mono": {"type": "images", "path": "mono", "start_ns": t0 - 5_000, "offset_ns": 5_000},
    }
    rig = load_rig(_rig_with_sources(lab_rig, tmp_path, aligned))
    res = record(rig, tmp_path / "b.mcap", make_sources(rig))
    assert res.warnings == [] and res.frame_sets == 8
    stamps = [m.log_time_ns for m in open_log(tmp_path / "b.mcap").messages(topics=["/mono/image"])]
    assert stamps == [t0 + round(i * 1e9 / 30) for i in range(8)]


def test_capture_strict_fails_on_a_sensor_outside_every_frame_set(
    lab_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ballcal.replay.cli import main

    t0 = 1_700_000_000_000_000_000
    _write_jpegs(tmp_path / "rgb", _frames(lab_rig, "rgb", 4), [f"{t0 + i}.jpg" for i in range(4)])
    _write_jpegs(tmp_path / "mono", _frames(lab_rig, "mono", 4), [f"{i}.jpg" for i in range(4)])
    plain = {"rgb": {"type": "images", "path": "rgb"}, "mono": {"type": "images", "path": "mono"}}
    rig_path = _rig_with_sources(lab_rig, tmp_path, plain)
    assert main(["capture", str(rig_path), "-o", str(tmp_path / "s.mcap"), "--strict", "-q"]) == 1
    assert "mono joined no frame set" in capsys.readouterr().err


def test_source_clock_keys_are_validated(lab_rig: Rig, tmp_path: Path) -> None:
    from ballcal.schemas import SchemaError

    for bad, match in (
        ({"type": "images", "path": "x", "start_ns": "soon"}, "start_ns: expected int"),
        ({"type": "images", "path": "x", "offset_ns": 1 << 70}, "offset_ns: expected nano"),
        ({"type": "sim", "offset_ns": 5}, "offset_ns"),
    ):
        with pytest.raises(SchemaError, match=match):
            load_rig(_rig_with_sources(lab_rig, tmp_path, {"rgb": bad}))


def test_capture_log_carries_nominal_tf_static_and_plumb_bob_depth_info(
    lab_rig: Rig, tmp_path: Path
) -> None:
    """The rig's nominal poses on /tf_static with the camera_info (viewers place the
    sensors before any calibration), and the depth camera's camera_info as plumb_bob with
    five zero coefficients (what ROS consumers expect of an undistorted image)."""
    from ballcal.schemas import pose_of

    imgs = {n: _frames(lab_rig, n, 3) for n in ("rgb", "depth")}
    rig = load_rig(
        _rig_with_sources(lab_rig, tmp_path, {n: {"type": "sim"} for n in ("rgb", "depth")})
    )
    sources = {n: ArraySource(rig.sensor(n), imgs[n], frames=3) for n in imgs}
    out = tmp_path / "c.mcap"
    record(rig, out, sources)
    log = open_log(out)
    (tf,) = [m for m in log.messages(topics=[topics.TF_STATIC])]
    (info_msg,) = [m for m in log.messages(topics=[rig.sensor("depth").topics.camera_info])]
    assert tf.log_time_ns == info_msg.log_time_ns  # both at the capture's start
    (t,) = tf.message.transforms
    assert (t.parent_frame_id, t.child_frame_id) == ("rgb", "depth")
    want = rig.sensor("depth").ref_from_sensor
    assert want is not None
    np.testing.assert_allclose(pose_of(t).matrix, want.matrix, atol=1e-12)
    info = info_msg.message
    assert info.distortion_model == "plumb_bob" and list(info.D) == [0.0] * 5
