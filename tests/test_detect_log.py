"""detect_log and ``ballcal detect`` on a small simulated capture: one observation per frame
and sensor, accuracy against the simulator's ground truth, bad frames marked (corrupt
JPEG, wrong image size) while the run continues, deterministic output with workers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import DetectError, detect_log
from ballcal.replay.cli import main
from ballcal.schemas import LogWriter, Rig, compressed_image, open_log, topics
from ballcal.schemas.gen import ballcal_pb2 as pb

FRAMES = 36  # > one batch of 32 frames, so batching is exercised


@pytest.fixture(scope="module")
def capture_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """lab4 capture with two bad frames: rgb frame 5 a corrupt JPEG, mono frame 7 too small."""
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    rig = load_rig(RIGS / "lab4.yaml")
    d = tmp_path_factory.mktemp("detect_log")
    clean = d / "clean.mcap"
    capture.simulate(rig, clean, frames=FRAMES, seed=3)
    out = d / "capture.mcap"
    counts: dict[str, int] = {}
    log = open_log(clean)
    by_topic = {s.topics.image: s for s in rig.sensors}
    with LogWriter(out, rig, kind="capture") as w:
        for m in log.messages():
            msg = m.message
            s = by_topic.get(m.topic)
            if s is not None:
                i = counts.get(s.name, 0)
                counts[s.name] = i + 1
                if s.name == "rgb" and i == 5:
                    msg.data = msg.data[: len(msg.data) // 3] + b"\x00garbage"
                    msg.data = b"\xff\xd8" + b"\x13" * 100  # not decodable at all
                if s.name == "mono" and i == 7:
                    msg = compressed_image(np.zeros((120, 160), np.uint8), s.frame_id, 0)
            w.write(m.topic, msg, m.log_time_ns, m.publish_time_ns)
    return out


def _observations(path: Path) -> list[tuple[str, int, bytes]]:
    return [
        (m.topic, m.log_time_ns, m.message.SerializeToString())
        for m in open_log(path).messages()
        if m.topic.endswith("/ball")
    ]


def test_detect_log_end_to_end(capture_log: Path, tmp_path: Path, lab_rig: Rig) -> None:
    out = tmp_path / "c.centres.mcap"
    seen: list[tuple[int, int]] = []
    summary = detect_log(
        capture_log, out, detector="hough", progress=lambda d, t: seen.append((d, t))
    )
    log = open_log(out)
    assert log.kind == "centres"
    assert log.metadata["ballcal.log"]["source_log"] == str(capture_log)
    assert log.rig == lab_rig
    cap = open_log(capture_log)
    ctopics = cap.topics()
    gt = {
        m.log_time_ns: np.array(m.message.centre_ref_m)
        for m in cap.messages(topics=[topics.GROUND_TRUTH_BALL])
    }
    stamps = np.array(sorted(gt))
    log_topics = log.topics()
    total = 0
    for s in lab_rig.sensors:
        n_img = ctopics[s.topics.image].message_count
        total += n_img
        assert log_topics[s.topics.ball].message_count == n_img
        assert log_topics[topics.annotations_topic(s.name)].message_count == n_img
        image_times = [m.log_time_ns for m in cap.messages(topics=[s.topics.image])]
        obs = [m.message for m in log.messages(topics=[s.topics.ball])]
        assert [o.frame_index for o in obs] == list(range(n_img))
        assert [o.source_stamp_ns for o in obs] == image_times
        errs = []
        assert s.ref_from_sensor is not None
        sensor_from_ref = np.linalg.inv(s.ref_from_sensor.matrix)
        for o in obs:
            assert o.sensor == s.name and o.frame_id == s.frame_id
            if not o.detected:
                assert o.reject_reason != pb.REJECT_NONE and o.reject_detail
                continue
            k = stamps[np.argmin(np.abs(stamps - o.source_stamp_ns))]
            truth = sensor_from_ref[:3, :3] @ gt[int(k)] + sensor_from_ref[:3, 3]
            errs.append(np.linalg.norm(np.array(o.centre_m) - truth) / np.linalg.norm(truth))
        limit = 0.015 if s.name == "ir" else 0.003
        assert np.median(errs) < limit, (s.name, np.median(errs))
        ss = summary.sensors[s.name]
        assert ss.frames == n_img and ss.detections == len(errs)
        assert ss.detections >= n_img - 3, (s.name, ss.rejections)
    assert summary.frames == total
    assert seen[-1] == (total, total)
    # the two bad frames are marked with their reasons
    rgb5 = [m.message for m in log.messages(topics=["/rgb/ball"])][5]
    assert not rgb5.detected and rgb5.reject_reason == pb.REJECT_DECODE_ERROR
    assert "rgb" in rgb5.reject_detail
    mono7 = [m.message for m in log.messages(topics=["/mono/ball"])][7]
    assert not mono7.detected and mono7.reject_reason == pb.REJECT_OTHER
    assert "160x120" in mono7.reject_detail and "752x480" in mono7.reject_detail
    assert summary.sensors["rgb"].rejections.get("decode_error") == 1


def test_workers_give_identical_output(capture_log: Path, tmp_path: Path) -> None:
    one = tmp_path / "one.mcap"
    two = tmp_path / "two.mcap"
    detect_log(capture_log, one, detector="hough", workers=1, sensors=["rgb", "depth"])
    detect_log(capture_log, two, detector="hough", workers=2, sensors=["rgb", "depth"])
    a, b = _observations(one), _observations(two)
    assert len(a) > 0 and a == b


def test_cli_detect(capture_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.centres.mcap"
    code = main(
        ["detect", str(capture_log), "-o", str(out), "--detector", "hough", "--sensor", "ir"]
    )
    assert code == 0 and out.is_file()
    captured = capsys.readouterr()
    assert "frames/s" in captured.err  # progress on stderr
    assert "ir" in captured.out and "frames in" in captured.out
    assert set(open_log(out).topics()) == {"/ir/ball", "/ir/ball/annotations"}
    # --quiet: nothing on stderr
    code = main(
        [
            "detect",
            str(capture_log),
            "-o",
            str(out),
            "--detector",
            "hough",
            "--sensor",
            "ir",
            "--quiet",
        ]
    )
    assert code == 0 and capsys.readouterr().err == ""


def test_cli_bad_model_is_a_one_line_error(
    capture_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_text("not onnx")
    out = tmp_path / "x.mcap"
    code = main(["detect", str(capture_log), "--model", str(bad), "-o", str(out), "--quiet"])
    assert code == 1
    err = capsys.readouterr().err
    assert "bad.onnx: not a loadable ONNX model" in err and err.count("\n") == 1
    assert not out.exists() and not list(out.parent.glob(out.name + "*.partial"))


def test_bad_options(capture_log: Path, tmp_path: Path) -> None:
    with pytest.raises(DetectError, match="expected one of auto, onnx, hough"):
        detect_log(capture_log, tmp_path / "o.mcap", detector="yolo")
    with pytest.raises(DetectError, match="no sensor"):
        detect_log(capture_log, tmp_path / "o.mcap", sensors=["lidar9"])
    with pytest.raises(DetectError, match="overwrite the input"):
        detect_log(capture_log, capture_log)


def test_detect_rrd_is_the_review_layout(capture_log: Path, tmp_path: Path) -> None:
    """``detect --rrd`` writes the review of ``ballcal replay LOG --centres CENTRES``: the
    images with their detections, 3D centres at the nominal poses, a saved blueprint,
    and no calibration panels (no e_i series, no summary)."""
    from rerun.chunk import RrdReader

    rrd = tmp_path / "d.rrd"
    out = tmp_path / "r.mcap"
    args = ["detect", str(capture_log), "-o", str(out), "--sensor", "rgb", "--rrd", str(rrd)]
    assert main([*args, "--detector", "hough", "-q"]) == 0
    rd = RrdReader(str(rrd))
    paths = {str(p) for p in rd.store().schema().entity_paths()}
    assert {"/rgb/image", "/rgb/ball/circle", "/centres_3d/rgb/track", "/confidence/rgb"} <= paths
    assert not any(p.startswith(("/review/errors", "/review/summary")) for p in paths)
    (bp,) = rd.blueprints()
    origins = set()
    for ch in rd.stream(store=bp):
        batch = ch.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins.add(batch.column("ViewBlueprint:space_origin").to_pylist()[-1][0])
    assert {"/", "/rgb/image", "/confidence", "/review/log"} <= origins
    assert not any(o.startswith("/review/errors") or o == "/review/summary" for o in origins)
    track = next(
        ch.to_record_batch() for ch in rd.stream() if ch.entity_path == "/centres_3d/rgb/track"
    )
    n_detected = sum(1 for m in open_log(out).messages(topics=["/rgb/ball"]) if m.message.detected)
    assert len(track.column("Points3D:positions").to_pylist()[0]) == n_detected > 0


def test_truncated_input_is_read_in_recovery_mode(capture_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = capture_log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "cut.centres.mcap"
    summary = detect_log(cut, out, detector="hough", sensors=["ir"])
    assert "truncated" in summary.input_warning and summary.describe().startswith("WARNING")
    recovered = sum(1 for _ in open_log(cut).messages(topics=["/ir/image"]))
    assert 0 < recovered == summary.frames == open_log(out).topics()["/ir/ball"].message_count


def test_radius_override_scales_the_size_based_ranges(
    capture_log: Path, tmp_path: Path, lab_rig: Rig
) -> None:
    """A camera's range comes from the ball's image size: R / sin(half-angle of the cone),
    so assuming a 10 % larger ball puts every centre 10 % further along the same ray."""
    cams = ["rgb", "mono", "ir"]
    true_r = lab_rig.ball.radius_m
    base, big = tmp_path / "base.centres.mcap", tmp_path / "big.centres.mcap"
    first = detect_log(capture_log, base, sensors=cams)
    assert (first.radius_m, first.radius_source) == (true_r, "rig")
    summary = detect_log(capture_log, big, sensors=cams, radius_m=1.1 * true_r)
    assert (summary.radius_m, summary.radius_source) == (1.1 * true_r, "override")
    log = open_log(big)
    assert log.rig is not None and log.rig.ball.radius_m == 1.1 * true_r
    assert log.metadata["ballcal.log"]["ball_radius_m"] == repr(1.1 * true_r)
    assert log.metadata["ballcal.log"]["ball_radius_source"] == "override"
    assert open_log(base).metadata["ballcal.log"]["ball_radius_source"] == "rig"
    for name in cams:
        a = [m.message for m in open_log(base).messages(topics=[f"/{name}/ball"])]
        b = [m.message for m in log.messages(topics=[f"/{name}/ball"])]
        ratios = []
        for x, y in zip(a, b, strict=True):
            if x.detected and y.detected:
                ca, cb = np.array(x.centre_m), np.array(y.centre_m)
                ratios.append(np.linalg.norm(cb) / np.linalg.norm(ca))
                # the same bearing
                assert np.dot(ca, cb) / np.linalg.norm(ca) / np.linalg.norm(cb) > 1 - 1e-6
        assert len(ratios) >= FRAMES * 0.7, name
        assert np.median(ratios) == pytest.approx(1.1, abs=0.002), name
        assert np.min(ratios) > 1.09 and np.max(ratios) < 1.11, name


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("0", "--radius 0: expected a ball radius in metres between 0.005 and 1"),
        ("-0.1", "--radius -0.1: expected a ball radius in metres between 0.005 and 1"),
        ("nan", "--radius nan: expected a ball radius in metres between 0.005 and 1"),
        ("inf", "--radius inf: expected a ball radius in metres between 0.005 and 1"),
        ("12", "--radius 12: expected a ball radius in metres between 0.005 and 1"),
        ("big", "--radius 'big': expected a ball radius in metres (e.g. --radius 0.12)"),
    ],
)
def test_cli_bad_radius_is_a_one_line_error(
    capture_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, message: str
) -> None:
    out = tmp_path / "x.centres.mcap"
    code = main(["detect", str(capture_log), "--radius", value, "-o", str(out), "--quiet"])
    assert code == 1
    err = capsys.readouterr().err
    assert err == f"ballcal detect: error: {message}\n"
    assert not out.exists()
    with pytest.raises(DetectError, match="expected a ball radius"):
        detect_log(capture_log, out, radius_m=float(value) if value != "big" else 0.0)


def test_cli_detect_radius(capture_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.centres.mcap"
    argv = ["detect", str(capture_log), "--radius", "0.13", "--sensor", "ir", "-o", str(out)]
    assert main([*argv, "--quiet"]) == 0
    log = open_log(out)
    assert log.rig is not None and log.rig.ball.radius_m == 0.13
    assert json.loads(log.metadata["ballcal.detect"]["summary_json"])["ball_radius_m"] == 0.13
