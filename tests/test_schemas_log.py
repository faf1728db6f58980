"""MCAP log helpers: round trips of every message type, filters, crash recovery."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal.schemas import (
    LogWriter,
    Pose,
    Rig,
    SchemaError,
    camera_calibration,
    compressed_image,
    decode_image,
    message_classes,
    open_log,
    pose_of,
    raw_image,
    rig_transforms,
    salvage_log,
    topics,
)
from ballcal.schemas.gen import ballcal_pb2


def _observation(i: int) -> Any:
    obs = ballcal_pb2.BallObservation(
        sensor="rgb",
        source_stamp_ns=1_000 + i,
        frame_index=i,
        detected=True,
        detector=ballcal_pb2.DETECTOR_HOUGH,
        confidence=0.9,
        centre_x_px=100.5,
        centre_y_px=50.25,
        radius_px=12.0,
    )
    obs.centre_m.extend([0.1 * i, 0.2, 3.0])
    obs.covariance_m2.extend(np.eye(3).ravel().tolist())
    return obs


@pytest.mark.parametrize("name", sorted(message_classes()))
def test_every_message_type_round_trips(tmp_path: Path, name: str, lab_rig: Rig) -> None:
    cls = message_classes()[name]
    msg = cls()
    # Fill one field of each scalar kind we can, so the round trip is not of an empty message.
    for field in msg.DESCRIPTOR.fields:
        if field.is_repeated or field.message_type is not None:
            continue
        if field.type == field.TYPE_STRING:
            setattr(msg, field.name, f"v-{field.name}")
        elif field.type in (field.TYPE_DOUBLE, field.TYPE_FLOAT):
            setattr(msg, field.name, 1.5)
        elif field.type == field.TYPE_BOOL:
            setattr(msg, field.name, True)
        elif field.type == field.TYPE_ENUM:
            setattr(msg, field.name, field.enum_type.values[-1].number)
        elif field.type == field.TYPE_BYTES:
            setattr(msg, field.name, b"\x00\x01")
        else:
            setattr(msg, field.name, 7)
    path = tmp_path / "one.mcap"
    with LogWriter(path, lab_rig) as w:
        w.write("/t", msg, 42)
    (got,) = list(open_log(path).messages())
    assert got.schema_name == name
    assert got.message == msg
    assert got.log_time_ns == 42


@pytest.mark.parametrize("enum_name", ["Detector", "RejectReason"])
def test_every_enum_value_round_trips(tmp_path: Path, enum_name: str) -> None:
    enum = ballcal_pb2.DESCRIPTOR.enum_types_by_name[enum_name]
    path = tmp_path / "e.mcap"
    field = "detector" if enum_name == "Detector" else "reject_reason"
    with LogWriter(path) as w:
        for i, value in enumerate(enum.values):
            w.write("/o", ballcal_pb2.BallObservation(**{field: value.number}), i)
    got = [getattr(m.message, field) for m in open_log(path).messages()]
    assert got == [v.number for v in enum.values]


def test_rig_is_embedded_and_read_back(tmp_path: Path, lab_rig: Rig) -> None:
    path = tmp_path / "r.mcap"
    with LogWriter(path, lab_rig, kind="capture") as w:
        w.write("/x", _observation(0), 1)
    log = open_log(path)
    assert log.rig == lab_rig
    assert log.kind == "capture"
    assert not log.truncated


def test_log_without_rig_gives_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "norig.mcap"
    with LogWriter(path) as w:
        w.write("/x", _observation(0), 1)
    with pytest.raises(SchemaError, match=r"norig\.mcap: the log carries no rig"):
        open_log(path).require_rig()


def test_topic_and_time_filters(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    with LogWriter(path) as w:
        for i in range(100):
            w.write("/a" if i % 2 else "/b", _observation(i), i * 1_000_000)
    log = open_log(path)
    assert log.topics()["/a"].message_count == 50
    a = [m.log_time_ns for m in log.messages(topics=["/a"], start_ns=10_000_000, end_ns=20_000_000)]
    assert a == [i * 1_000_000 for i in range(11, 20, 2)]
    with pytest.raises(SchemaError, match="missing topic"):
        log.require_topics(["/a", "/nope"])


def test_images_round_trip(tmp_path: Path, lab_rig: Rig) -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    mono = rng.integers(0, 255, (48, 64), dtype=np.uint8)
    depth = rng.integers(0, 9000, (48, 64), dtype=np.uint16)
    depth_m = rng.random((48, 64), dtype=np.float32)
    yy, xx = np.mgrid[0:48, 0:64]
    smooth = np.stack([xx * 4, yy * 5, (xx + yy) * 2], axis=-1).astype(np.uint8)
    path = tmp_path / "img.mcap"
    with LogWriter(path, lab_rig) as w:
        w.write("/png", compressed_image(rgb, "rgb", 5, fmt="png"), 5)
        w.write("/pngm", compressed_image(mono, "mono", 5, fmt="png"), 5)
        w.write("/jpg", compressed_image(smooth, "rgb", 6, fmt="jpeg", quality=95), 6)
        w.write("/d16", raw_image(depth, "depth", 7), 7)
        w.write("/d32", raw_image(depth_m, "depth", 7), 7)
        w.write("/raw8", raw_image(rgb, "rgb", 7), 7)
    got = {m.topic: decode_image(m.message) for m in open_log(path).messages()}
    np.testing.assert_array_equal(got["/png"], rgb)
    np.testing.assert_array_equal(got["/pngm"], mono)
    np.testing.assert_array_equal(got["/d16"], depth)
    np.testing.assert_array_equal(got["/d32"], depth_m)
    np.testing.assert_array_equal(got["/raw8"], rgb)
    assert got["/jpg"].shape == smooth.shape
    assert np.abs(got["/jpg"].astype(int) - smooth).max() <= 8  # lossy, channel order kept


def test_corrupt_compressed_image_names_frame() -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage(frame_id="rgb", format="jpeg", data=b"not a jpeg")
    with pytest.raises(SchemaError, match=r"image of rgb at 0 ns: cannot decode jpeg"):
        decode_image(msg)


def test_camera_calibration_and_transforms(tmp_path: Path, lab_rig: Rig) -> None:
    path = tmp_path / "cal.mcap"
    with LogWriter(path, lab_rig) as w:
        for s in lab_rig.sensors:
            w.write(s.topics.camera_info, camera_calibration(s, 0), 0)
        w.write(topics.GROUND_TRUTH_TF, rig_transforms(lab_rig, 0), 0)
    msgs = list(open_log(path).messages())
    cals = {m.message.frame_id: m.message for m in msgs if m.schema_name.endswith("Calibration")}
    for s in lab_rig.sensors:
        np.testing.assert_allclose(np.reshape(cals[s.frame_id].K, (3, 3)), s.camera_matrix)
        assert (cals[s.frame_id].width, cals[s.frame_id].height) == (s.width_px, s.height_px)
    (tf,) = [m.message for m in msgs if m.topic == topics.GROUND_TRUTH_TF]
    assert len(tf.transforms) == len(lab_rig.sensors) - 1
    for t in tf.transforms:
        assert t.parent_frame_id == lab_rig.reference
        pose = lab_rig.sensor(t.child_frame_id).ref_from_sensor
        assert pose is not None
        np.testing.assert_allclose(pose_of(t).matrix, pose.matrix, atol=1e-12)


def test_pose_matrix_round_trip() -> None:
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation

    for _ in range(20):
        m = np.eye(4)
        m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        m[:3, 3] = rng.normal(size=3)
        np.testing.assert_allclose(Pose.from_matrix(m).matrix, m, atol=1e-12)


def test_atomic_writer_leaves_nothing_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    with pytest.raises(RuntimeError), LogWriter(path, atomic=True) as w:
        w.write("/x", _observation(0), 1)
        raise RuntimeError("stage failed")
    assert not path.exists()
    assert not list(tmp_path.iterdir())
    with LogWriter(path, atomic=True) as w:
        w.write("/x", _observation(0), 1)
    assert path.exists() and not list(tmp_path.glob("out.mcap*.partial"))


def test_not_mcap_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(SchemaError, match=r"bad\.mcap: not an MCAP file"):
        open_log(bad)
    with pytest.raises(SchemaError, match=r"nope\.mcap: log file not found"):
        open_log(tmp_path / "nope.mcap")


def test_writer_rejects_bad_times_and_topic_schema_clash(tmp_path: Path) -> None:
    from ballcal.schemas.gen.ballcal_pb2 import BallGroundTruth

    with LogWriter(tmp_path / "w.mcap") as w:
        with pytest.raises(SchemaError, match="log_time_ns must be a non-negative int"):
            w.write("/x", _observation(0), 1.5)  # type: ignore[arg-type]
        w.write("/x", _observation(0), 1)
        with pytest.raises(SchemaError, match=r"topic /x carries ballcal.BallObservation"):
            w.write("/x", BallGroundTruth(), 2)


def _write_long_log(path: Path, rig: Rig, n: int = 600) -> list[int]:
    """A log with many small chunks (flush every 20 messages); returns the log times."""
    times = []
    with LogWriter(path, rig, chunk_size_bytes=4096, flush_interval_s=1e9) as w:
        for i in range(n):
            w.write(topics.ball_topic("rgb"), _observation(i), 1_000_000 * i)
            times.append(1_000_000 * i)
            if i % 20 == 19:
                w.flush()
    return times


def test_truncated_log_recovers_every_complete_message(tmp_path: Path, lab_rig: Rig) -> None:
    full = tmp_path / "full.mcap"
    times = _write_long_log(full, lab_rig)
    data = full.read_bytes()
    rng = np.random.default_rng(7)
    cuts = sorted({*rng.integers(200, len(data) - 1, 40).tolist(), len(data) // 2, len(data) - 1})
    previous = -1
    for cut in cuts:
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        log = open_log(part)
        assert log.truncated, cut
        assert log.recovery is not None
        got = [m.log_time_ns for m in log.messages()]
        # A prefix of the original, in order, nothing invented.
        assert got == times[: len(got)], cut
        assert len(got) >= previous  # more bytes never recover fewer messages
        previous = len(got)
        assert log.recovery.messages_recovered == len(got)
        assert 0 <= log.recovery.lost_bytes <= cut
        if got:  # the rig metadata precedes every message
            assert log.rig == lab_rig
        assert "truncated" in log.recovery.describe(part)
    # Almost the whole file: every message but possibly those of the summary-less tail.
    assert previous == len(times)


def test_cut_chunk_messages_are_salvaged(tmp_path: Path, lab_rig: Rig) -> None:
    """A cut in the middle of a chunk still yields that chunk's complete messages."""
    full = tmp_path / "full.mcap"
    with LogWriter(full, lab_rig, compression="none", flush_interval_s=1e9) as w:
        for i in range(50):
            w.write("/x", _observation(i), i)
    data = full.read_bytes()
    # The single chunk ends near the summary; cut inside it.
    cut = int(len(data) * 0.6)
    part = tmp_path / "part.mcap"
    part.write_bytes(data[:cut])
    log = open_log(part)
    got = [m.log_time_ns for m in log.messages()]
    assert log.recovery is not None and log.recovery.messages_from_cut_chunk == len(got)
    assert 0 < len(got) < 50
    assert got == list(range(len(got)))


def test_salvage_writes_complete_log(tmp_path: Path, lab_rig: Rig) -> None:
    full = tmp_path / "full.mcap"
    times = _write_long_log(full, lab_rig, n=200)
    data = full.read_bytes()
    part = tmp_path / "part.mcap"
    part.write_bytes(data[: int(len(data) * 0.7)])
    fixed = tmp_path / "fixed.mcap"
    report = salvage_log(part, fixed)
    log = open_log(fixed)
    assert not log.truncated
    got = [m.log_time_ns for m in log.messages()]
    assert got == times[: len(got)] and len(got) == report.messages_recovered > 0
    assert log.rig == lab_rig


def test_salvage_refuses_to_overwrite_its_input(tmp_path: Path, lab_rig: Rig) -> None:
    full = tmp_path / "full.mcap"
    _write_long_log(full, lab_rig, n=50)
    before = full.read_bytes()
    with pytest.raises(SchemaError, match="the output is the input log"):
        salvage_log(full, full)
    assert full.read_bytes() == before


def _rerun_binary() -> str | None:
    candidate = Path(sys.executable).parent / "rerun"
    return str(candidate) if candidate.exists() else shutil.which("rerun")


def test_rerun_mcap_convert_gives_images_and_pinholes(tmp_path: Path, lab_rig: Rig) -> None:
    rerun = _rerun_binary()
    if rerun is None:
        pytest.fail("the rerun binary (shipped with rerun-sdk) is missing")
    path = tmp_path / "cam.mcap"
    rng = np.random.default_rng(1)
    with LogWriter(path, lab_rig) as w:
        for s in lab_rig.sensors:
            w.write(s.topics.camera_info, camera_calibration(s, 0), 0)
        for i in range(3):
            t = 1_000_000_000 + i * 33_000_000
            rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
            w.write("/rgb/image", compressed_image(rgb, "rgb", t), t)
            depth = rng.integers(500, 4000, (480, 640), dtype=np.uint16)
            w.write("/depth/depth", raw_image(depth, "depth", t), t)
    rrd = tmp_path / "cam.rrd"
    proc = subprocess.run(
        [rerun, "mcap", "convert", str(path), "-o", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    components: dict[str, set[str]] = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        components.setdefault(str(chunk.entity_path), set()).update(batch.schema.names)
    flat = {e: " ".join(sorted(c)) for e, c in components.items()}
    image_entities = [e for e, c in flat.items() if "rgb/image" in e and "EncodedImage" in c]
    depth_entities = [e for e, c in flat.items() if "depth/depth" in e and "Image" in c]
    pinholes = [e for e, c in flat.items() if "camera_info" in e and "Pinhole" in c]
    assert image_entities, flat
    assert depth_entities, flat
    assert len(pinholes) == len(lab_rig.sensors), flat


def test_reproducible_writer_reads_no_clock(
    tmp_path: Path, lab_rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a clock that jumps 2 s at every reading: a timed flush closes a chunk after each
    # message and the attachment's time changes from one file to the next
    import itertools
    import time

    ticks = itertools.count()
    monkeypatch.setattr(time, "monotonic", lambda: 2.0 * next(ticks))
    monkeypatch.setattr(time, "time_ns", lambda: 2_000_000_000 * next(ticks))

    def write(name: str, reproducible: bool) -> bytes:
        path = tmp_path / name
        with LogWriter(path, lab_rig, kind="centres", reproducible=reproducible) as w:
            for i in range(50):
                w.write(topics.ball_topic("rgb"), _observation(i), 1_000_000 * i)
        return path.read_bytes()

    a, b = write("a.mcap", True), write("b.mcap", True)
    assert a == b
    assert write("c.mcap", False) != write("d.mcap", False)  # the clock does reach the file
    assert [m.message.frame_index for m in open_log(tmp_path / "a.mcap").messages()] == list(
        range(50)
    )
