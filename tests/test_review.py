"""The Rerun review recording: values read back from the .rrd with rerun's own reader."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from ballcal.replay.errors import ReplayError
from ballcal.replay.review import PointErrors, ReviewData, write_review
from ballcal.schemas import LogWriter, Rig, load_rig, topics
from ballcal.schemas.messages import camera_calibration, compressed_image, raw_image, rig_transforms

ROOT = Path(__file__).resolve().parents[1]
RERUN = Path(sys.executable).with_name("rerun")
T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333
N_FRAMES = 6


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig(ROOT / "rigs" / "lab4.yaml")


def _stamp(i: int, k: int) -> int:
    return T0_NS + i * PERIOD_NS + k * 1_000  # sensors a microsecond apart


def _write_capture(path: Path, rig: Rig) -> None:
    from ballcal.schemas.gen import ballcal_pb2

    with LogWriter(path, rig, kind="capture") as log:
        for s in rig.sensors:
            log.write(s.topics.camera_info, camera_calibration(s, T0_NS), log_time_ns=T0_NS)
        log.write(topics.GROUND_TRUTH_TF, rig_transforms(rig, T0_NS), log_time_ns=T0_NS)
        for i in range(N_FRAMES):
            for k, s in enumerate(rig.sensors):
                stamp = _stamp(i, k)
                if s.name == "depth":
                    img = np.full((s.height_px, s.width_px), 1000 + i, dtype=np.uint16)
                    msg = raw_image(img, s.frame_id, stamp)
                elif s.name == "rgb":
                    img3 = np.zeros((s.height_px, s.width_px, 3), dtype=np.uint8)
                    img3[:, :, 0] = 40 * i
                    msg = compressed_image(img3, s.frame_id, stamp)
                else:
                    img2 = np.full((s.height_px, s.width_px), 20 * i, dtype=np.uint8)
                    msg = compressed_image(img2, s.frame_id, stamp)
                log.write(s.topics.image, msg, log_time_ns=stamp)
            gt = ballcal_pb2.BallGroundTruth(
                stamp_ns=_stamp(i, 0), centre_ref_m=[0.1 * i, 0.0, 2.5], radius_m=0.12
            )
            log.write(topics.GROUND_TRUTH_BALL, gt, log_time_ns=_stamp(i, 0))


def _centre_m(i: int, k: int) -> list[float]:
    return [0.1 * i - 0.2 * k + 0.0123456789, 0.05 * k - 0.01 * i, 2.0 + 0.1 * i + 0.3 * k]


def _detected(i: int, k: int) -> bool:
    return not (k == 2 and i in (1, 2))  # ir misses two frames


def _write_centres(path: Path, rig: Rig) -> None:
    from ballcal.schemas.gen import ballcal_pb2

    with LogWriter(path, rig, kind="centres") as log:
        for i in range(N_FRAMES):
            for k, s in enumerate(rig.sensors):
                stamp = _stamp(i, k)
                obs = ballcal_pb2.BallObservation(
                    sensor=s.name, source_stamp_ns=stamp, frame_index=i, frame_id=s.frame_id
                )
                if _detected(i, k):
                    obs.detected = True
                    obs.detector = ballcal_pb2.DETECTOR_HOUGH
                    obs.confidence = 0.5 + 0.05 * i
                    obs.centre_x_px, obs.centre_y_px, obs.radius_px = 100.0 + i, 80.0, 20.0
                    obs.centre_m.extend(_centre_m(i, k))
                    obs.covariance_m2.extend(list(np.eye(3).ravel() * 1e-6))
                else:
                    obs.reject_reason = ballcal_pb2.REJECT_NOT_FOUND
                    obs.reject_detail = "no orange blob"
                log.write(s.topics.ball, obs, log_time_ns=stamp + 5_000_000)


def _calibration(rig: Rig, noise: float) -> dict[str, np.ndarray]:
    from scipy.spatial.transform import Rotation

    out: dict[str, np.ndarray] = {}
    for k, s in enumerate(rig.sensors):
        assert s.ref_from_sensor is not None
        m = s.ref_from_sensor.matrix.copy()
        if k:
            rot = Rotation.from_rotvec([noise * k, -noise, 0.5 * noise]).as_matrix()
            m[:3, :3] = rot @ m[:3, :3]
            m[:3, 3] += np.array([noise, 2 * noise, -noise]) * k + 1.234567891e-5
        out[s.name] = m
    return out


def _review(rig: Rig) -> ReviewData:
    cal_spw = _calibration(rig, 0.01)
    cal_mpw = _calibration(rig, 0.002)
    gt = {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor}
    stamps_mono = np.array([_stamp(i, 1) for i in range(N_FRAMES)], dtype=np.int64)
    errors = np.linspace(0.01, 0.06, N_FRAMES)
    keep = [0, 1, 2, 4, 5]
    return ReviewData(
        rig=rig,
        calibrated={"spw": cal_spw, "mpw": cal_mpw},
        final_method="mpw",
        ground_truth=gt,
        removed={"mono": {"chauvenet": stamps_mono[[3]], "mpw-refine": stamps_mono[[5]]}},
        point_errors=[
            PointErrors("mono", "spw", "raw", stamps_mono, errors),
            PointErrors("mono", "mpw", "raw", stamps_mono, errors / 2),
            PointErrors(
                "mono",
                "mpw",
                "chauvenet",
                stamps_mono[keep],
                errors[keep] / 2,
            ),
        ],
        decisions=[
            "mono: removed 1 point by Chauvenet (e_i=0.040 > limit)",
            "warning: pair ir-depth skipped: 3 common points < 5",
        ],
    )


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory, rig: Rig) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("review_logs")
    capture, centres = d / "cap.mcap", d / "cap.centres.mcap"
    _write_capture(capture, rig)
    _write_centres(centres, rig)
    return capture, centres


@pytest.fixture(scope="module")
def full_rrd(tmp_path_factory: pytest.TempPathFactory, rig: Rig, logs: tuple[Path, Path]) -> Path:
    out = tmp_path_factory.mktemp("review_rrd") / "review.rrd"
    write_review(out, rig=rig, capture_log=logs[0], centres_log=logs[1], review=_review(rig))
    return out


def _chunks(rrd: Path) -> Iterator[Any]:
    from rerun.chunk import RrdReader

    yield from RrdReader(str(rrd)).stream()


def _rows(rrd: Path, entity: str) -> list[dict[str, Any]]:
    """All rows logged on one entity (static and temporal), columns as python values."""
    rows: list[dict[str, Any]] = []
    for ch in _chunks(rrd):
        if ch.entity_path != entity:
            continue
        batch = ch.to_record_batch()
        cols: dict[str, list[Any]] = {}
        for i, f in enumerate(batch.schema):
            col = batch.column(i)
            if pa.types.is_timestamp(f.type):  # nanoseconds as int
                col = col.cast(pa.int64())
            cols[f.name] = col.to_pylist()
        for r in range(batch.num_rows):
            rows.append({k: v[r] for k, v in cols.items()} | {"_static": ch.is_static})
    return rows


def _entities(rrd: Path) -> set[str]:
    return {ch.entity_path for ch in _chunks(rrd)}


def _timelines(rrd: Path) -> set[str]:
    return {t for ch in _chunks(rrd) for t in ch.timeline_names}


def _verify(rrd: Path) -> None:
    res = subprocess.run(
        [str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stderr + res.stdout


def test_rrd_verifies_and_has_entities_and_timelines(full_rrd: Path, rig: Rig) -> None:
    _verify(full_rrd)
    ents = _entities(full_rrd)
    for s in rig.sensors:
        assert s.topics.image in ents
        assert s.topics.camera_info in ents
        assert f"{s.topics.ball}/circle" in ents
        assert f"/centres_3d/{s.name}/track" in ents
        assert f"/confidence/{s.name}" in ents
    assert "/ir/ball/no_detection" in ents
    assert "/world" in ents
    assert "/ground_truth/ball" in ents
    assert "/review/errors/mono/mpw/chauvenet" in ents
    assert "/review/errors/mono/removed/chauvenet" in ents
    assert "/review/outliers/chauvenet/mono" in ents
    assert "/review/outliers/mpw-refine/mono" in ents
    assert "/review/log" in ents
    assert {"message_log_time", "frame"} <= _timelines(full_rrd)


def test_images_and_pinholes(full_rrd: Path, rig: Rig) -> None:
    rgb = _rows(full_rrd, "/rgb/image")
    assert len(rgb) == N_FRAMES
    assert rgb[0]["CoordinateFrame:frame"] == ["rgb_image_plane"]
    assert rgb[0]["EncodedImage:media_type"] == ["image/jpeg"]
    assert sorted(r["frame"] for r in rgb) == list(range(N_FRAMES))
    times = sorted(r["message_log_time"] for r in rgb)
    assert times == [_stamp(i, 0) for i in range(N_FRAMES)]
    depth = _rows(full_rrd, "/depth/depth")
    assert len(depth) == N_FRAMES and "DepthImage:buffer" in depth[0]
    pin = [r for r in _rows(full_rrd, "/mono/camera_info") if r.get("Pinhole:image_from_camera")]
    assert pin and pin[-1]["_static"]
    assert pin[-1]["Pinhole:parent_frame"] == ["mono"]
    assert pin[-1]["Pinhole:child_frame"] == ["mono_image_plane"]
    k = np.asarray(pin[-1]["Pinhole:image_from_camera"][0]).reshape(3, 3).T  # column-major
    np.testing.assert_allclose(k, rig.sensor("mono").camera_matrix, atol=1e-4)
    root = _rows(full_rrd, "/world")[0]
    assert root["Transform3D:parent_frame"] == ["tf#/"]
    assert root["Transform3D:child_frame"] == ["rgb"]


def test_centres_transformed_into_reference(full_rrd: Path, rig: Rig) -> None:
    poses = _review(rig).calibrated["mpw"]
    for k, s in enumerate(rig.sensors):
        track = _rows(full_rrd, f"/centres_3d/{s.name}/track")
        assert len(track) == 1 and track[0]["_static"]
        assert track[0]["CoordinateFrame:frame"] == ["rgb"]
        got = np.asarray(track[0]["Points3D:positions"], dtype=np.float64)
        frames = [i for i in range(N_FRAMES) if _detected(i, k)]
        p = np.asarray([_centre_m(i, k) for i in frames])
        m = poses[s.name] if s.name != rig.reference else np.eye(4)
        want = p @ m[:3, :3].T + m[:3, 3]
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)
        stamps = track[0]["source_stamp_ns"]
        assert stamps == [_stamp(i, k) for i in frames]
    cur = [r for r in _rows(full_rrd, "/centres_3d/mono/current") if r.get("Points3D:positions")]
    assert len(cur) == N_FRAMES
    by_frame = {r["frame"]: r for r in cur}
    m = poses["mono"]
    want3 = m[:3, :3] @ np.asarray(_centre_m(4, 1)) + m[:3, 3]
    np.testing.assert_allclose(by_frame[4]["Points3D:positions"][0], want3, atol=1e-6, rtol=0)
    assert by_frame[4]["message_log_time"] == _stamp(4, 1)
    out = _rows(full_rrd, "/review/outliers/chauvenet/mono")[0]
    want_out = m[:3, :3] @ np.asarray(_centre_m(3, 1)) + m[:3, 3]
    np.testing.assert_allclose(out["Points3D:positions"][0], want_out, atol=1e-6, rtol=0)
    assert (
        out["Points3D:colors"]
        != _rows(full_rrd, "/review/outliers/mpw-refine/mono")[0]["Points3D:colors"]
    )


def test_detections_and_no_detection(full_rrd: Path) -> None:
    circles = [r for r in _rows(full_rrd, "/mono/ball/circle") if r.get("Ellipses2D:centers")]
    assert len(circles) == N_FRAMES
    c = {r["frame"]: r for r in circles}[2]
    assert c["Ellipses2D:centers"] == [[102.0, 80.0]]
    assert c["Ellipses2D:half_sizes"] == [[20.0, 20.0]]
    assert c["Ellipses2D:labels"] == ["HOUGH 0.60"]
    assert c["detector"] == ["HOUGH"]
    assert c["CoordinateFrame:frame"] == ["mono_image_plane"]
    nd = [r for r in _rows(full_rrd, "/ir/ball/no_detection") if r.get("Boxes2D:half_sizes")]
    assert sorted(r["frame"] for r in nd) == [1, 2]
    assert nd[0]["Boxes2D:labels"] == ["no detection: NOT_FOUND (no orange blob)"]
    # the ir circle is cleared while the ball is not detected
    ir_circle = _rows(full_rrd, "/ir/ball/circle")
    assert any(r["frame"] == 1 and not r.get("Ellipses2D:centers") for r in ir_circle)
    conf = _rows(full_rrd, "/confidence/ir")
    temporal = [r for r in conf if not r["_static"]]
    assert [r["frame"] for r in temporal] == list(range(N_FRAMES))
    assert temporal[3]["Scalars:scalars"] == [pytest.approx(0.65)]
    assert temporal[1]["Scalars:scalars"] == [0.0]


def test_calibrated_and_ground_truth_transforms(full_rrd: Path, rig: Rig) -> None:
    review = _review(rig)
    for s in rig.sensors:
        if s.name == rig.reference:
            assert f"/calibration/{s.name}" not in _entities(full_rrd) or not any(
                r.get("Transform3D:child_frame") for r in _rows(full_rrd, f"/calibration/{s.name}")
            )
            continue
        for method, entity, child in (
            ("mpw", f"/calibration/{s.name}", s.frame_id),
            ("spw", f"/calibration/spw/{s.name}", f"{s.frame_id}_spw"),
        ):
            row = _rows(full_rrd, entity)[0]
            assert row["Transform3D:parent_frame"] == ["rgb"]
            assert row["Transform3D:child_frame"] == [child]
            want = review.calibrated[method][s.name]
            got = np.asarray(row["parent_from_child"], dtype=np.float64).reshape(4, 4)
            np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)
            np.testing.assert_allclose(row["Transform3D:translation"][0], want[:3, 3], atol=1e-6)
            from scipy.spatial.transform import Rotation

            q = np.asarray(row["Transform3D:quaternion"][0], dtype=np.float64)
            np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), want[:3, :3], atol=1e-6)
        gt = _rows(full_rrd, f"/ground_truth/poses/{s.name}")[0]
        assert gt["Transform3D:child_frame"] == [f"{s.frame_id}_ground_truth"]
        assert s.ref_from_sensor is not None
        np.testing.assert_allclose(
            np.asarray(gt["parent_from_child"]).reshape(4, 4), s.ref_from_sensor.matrix, atol=1e-9
        )
        pin = _rows(full_rrd, f"/ground_truth/poses/{s.name}/camera")[0]
        assert pin["Pinhole:child_frame"] == [f"{s.frame_id}_ground_truth_image_plane"]


def test_error_series_and_text_log(full_rrd: Path) -> None:
    rows = [r for r in _rows(full_rrd, "/review/errors/mono/mpw/chauvenet") if not r["_static"]]
    assert [r["message_log_time"] for r in rows] == [_stamp(i, 1) for i in (0, 1, 2, 4, 5)]
    np.testing.assert_allclose(
        [r["Scalars:scalars"][0] for r in rows],
        np.linspace(0.01, 0.06, N_FRAMES)[[0, 1, 2, 4, 5]] / 2,
    )
    assert [r["frame"] for r in rows] == [0, 1, 2, 4, 5]  # frame indexes from the centres log
    removed = [
        r for r in _rows(full_rrd, "/review/errors/mono/removed/chauvenet") if not r["_static"]
    ]
    assert [r["message_log_time"] for r in removed] == [_stamp(3, 1)]
    assert [r["Scalars:scalars"] for r in removed] == [[pytest.approx(0.04)]]
    log = _rows(full_rrd, "/review/log")
    assert [r["TextLog:text"] for r in log] == [
        ["mono: removed 1 point by Chauvenet (e_i=0.040 > limit)"],
        ["warning: pair ir-depth skipped: 3 common points < 5"],
    ]
    assert [r["TextLog:level"] for r in log] == [["INFO"], ["WARN"]]
    # on every timeline: decision order, frame 0 and the first point stamp
    assert [r["decision"] for r in log] == [0, 1]
    assert [r["frame"] for r in log] == [0, 0]
    assert [r["message_log_time"] for r in log] == [_stamp(0, 1)] * 2
    summary = _rows(full_rrd, "/review/summary")[0]["TextDocument:text"][0]
    assert "final method **mpw**" in summary


def test_max_frames_and_no_poses(tmp_path: Path, rig: Rig, logs: tuple[Path, Path]) -> None:
    out = tmp_path / "short.rrd"
    write_review(out, rig=rig, capture_log=logs[0], centres_log=logs[1], max_frames=2)
    _verify(out)
    assert len(_rows(out, "/rgb/image")) == 2
    track = _rows(out, "/centres_3d/mono/track")[0]
    assert track["CoordinateFrame:frame"] == ["mono"]  # sensor frame without poses
    np.testing.assert_allclose(
        track["Points3D:positions"], [_centre_m(0, 1), _centre_m(1, 1)], atol=1e-6, rtol=0
    )


def test_nothing_to_log_costs_nothing(tmp_path: Path, rig: Rig) -> None:
    empty = tmp_path / "empty.mcap"
    with LogWriter(empty, rig, kind="capture"):
        pass
    out = tmp_path / "empty.rrd"
    write_review(
        out,
        rig=rig,
        capture_log=empty,
        centres_log=empty,
        review=ReviewData(rig=rig, calibrated={}, final_method="mpw"),
    )
    _verify(out)
    with pytest.raises(ValueError, match="No recording store"):  # only the blueprint
        _entities(out)
    from rerun.chunk import RrdReader

    rd = RrdReader(str(out))
    (bp,) = rd.blueprints()
    assert not [ch for ch in rd.stream(store=bp) if ch.entity_path.startswith("/view/")]


def test_deterministic(tmp_path: Path, rig: Rig, logs: tuple[Path, Path]) -> None:
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    for p in (a, b):
        write_review(p, rig=rig, centres_log=logs[1], review=_review(rig))
    res = subprocess.run(
        [str(RERUN), "rrd", "compare", "--unordered", str(a), str(b)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr + res.stdout


def test_bad_input_errors(tmp_path: Path, rig: Rig) -> None:
    with pytest.raises(ReplayError, match="no such log"):
        write_review(tmp_path / "x.rrd", rig=rig, capture_log=tmp_path / "missing.mcap")
    bad = ReviewData(rig=rig, calibrated={"mpw": {"lidar": np.eye(4)}}, final_method="mpw")
    with pytest.raises(ReplayError, match="lidar"):
        write_review(tmp_path / "y.rrd", rig=rig, review=bad)
    assert not (tmp_path / "y.rrd").exists()
    assert not list(tmp_path.glob("y.rrd*.partial"))
    nonrot = ReviewData(rig=rig, calibrated={"mpw": {"mono": np.ones((4, 4))}}, final_method="mpw")
    with pytest.raises(ReplayError, match="mono"):
        write_review(tmp_path / "z.rrd", rig=rig, review=nonrot)


def test_blueprint_saved(full_rrd: Path, rig: Rig) -> None:
    from rerun.chunk import RrdReader

    rd = RrdReader(str(full_rrd))
    (bp,) = rd.blueprints()
    (recording,) = rd.recordings()
    assert bp.application_id == recording.application_id == "ballcal"
    ents = {ch.entity_path for ch in rd.stream(store=bp)}
    views = {e for e in ents if e.startswith("/view/") and e.count("/") == 2}
    # 3D + a 2D view per camera + e_i of the one sensor with errors (mono) + confidence +
    # log + summary
    assert len(views) == 1 + len(rig.sensors) + 1 + 3
    spatial = [e for e in ents if e.endswith("/SpatialInformation")]
    assert len(spatial) == 1 + len(rig.sensors)


def test_transform_graph_connected(full_rrd: Path) -> None:
    """Every frame an entity lives in reaches the 3D view root ``tf#/`` through logged
    relations, and every child frame is set by one entity only."""
    parent_of: dict[str, str] = {}
    owner: dict[str, str] = {}
    used: set[str] = set()
    for ch in _chunks(full_rrd):
        batch = ch.to_record_batch()
        names = batch.schema.names
        for arch in ("Transform3D", "Pinhole"):
            if f"{arch}:child_frame" not in names:
                continue
            children = batch.column(f"{arch}:child_frame").to_pylist()
            parents = batch.column(f"{arch}:parent_frame").to_pylist()
            for c, p in zip(children, parents, strict=True):
                if not c:
                    continue
                assert owner.setdefault(c[0], ch.entity_path) == ch.entity_path, c[0]
                assert parent_of.setdefault(c[0], p[0]) == p[0], c[0]
        if "CoordinateFrame:frame" in names:
            used |= {f[0] for f in batch.column("CoordinateFrame:frame").to_pylist() if f}
    assert {"rgb_image_plane", "mono", "ir_ground_truth", "rgb"} <= used
    for frame in used:
        seen = [frame]
        while seen[-1] != "tf#/":
            assert seen[-1] in parent_of, f"{frame} is not connected to tf#/: {seen}"
            seen.append(parent_of[seen[-1]])
            assert len(seen) < 10


def test_importing_costs_no_rerun() -> None:
    code = (
        "import sys, ballcal.replay.review, ballcal.replay.commands.replay_cmd\n"
        "import ballcal.replay.cli\n"
        "ballcal.replay.cli.build_parser()\n"
        "assert 'rerun' not in sys.modules, 'rerun imported at module level'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr


def test_corrupt_frame_is_skipped_and_reported(tmp_path: Path, rig: Rig) -> None:
    s = rig.sensor("depth")
    cap = tmp_path / "bad.mcap"
    with LogWriter(cap, rig, kind="capture") as log:
        for i in range(3):
            msg = raw_image(np.full((s.height_px, s.width_px), 900, np.uint16), s.frame_id, i)
            if i == 1:
                msg.data = msg.data[:100]  # cut short
            log.write(s.topics.image, msg, log_time_ns=T0_NS + i)
    out = tmp_path / "bad.rrd"
    write_review(out, rig=rig, capture_log=cap)
    _verify(out)
    assert sorted(r["frame"] for r in _rows(out, "/depth/depth")) == [0, 2]
    (warn,) = _rows(out, "/capture/log")
    assert warn["TextLog:level"] == ["WARN"]
    assert warn["TextLog:text"][0].startswith("depth frame 1: raw image of depth")
