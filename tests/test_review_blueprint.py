"""The review layout: one blueprint builder, whose panels show only what a recording holds;
LiDAR points, scans and fitted spheres in the review.

Each case writes a capture log and a centres log for a preset rig (synthetic frames, so
the expected content is known exactly), writes the review for one set of stages, and
reads the saved blueprint and the recorded entities back from the ``.rrd`` with rerun's
own reader."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import yaml

from ballcal.replay.commands.replay_cmd import review_of_logs
from ballcal.replay.review import PointErrors, ReviewData, write_review
from ballcal.schemas import LogWriter, Rig, load_rig, topics
from ballcal.schemas.messages import (
    camera_calibration,
    compressed_image,
    laser_scan,
    point_cloud,
    raw_image,
    rig_transforms,
)
from ballcal.schemas.rig import Modality

ROOT = Path(__file__).resolve().parents[1]
T0_NS = 1_750_000_000_000_000_000
PERIOD_NS = 100_000_000
N_FRAMES = 3
RIGS = ("lab4", "figure1", "car", "ring8")
STAGES = {
    "capture": ("capture",),
    "detect": ("detect",),
    "capture+detect": ("capture", "detect"),
    "run": ("capture", "detect", "calibrate"),
    "calibrate": ("calibrate",),
    "replay --calib": ("capture", "detect", "calib-file"),
}


def _stamp(i: int, k: int) -> int:
    return T0_NS + i * PERIOD_NS + k * 1_000


def _never_detected(rig: Rig) -> str:
    """The sensor whose every observation is a miss (observed, no ball track)."""
    return rig.sensors[-1].name


def _detected(rig: Rig, i: int, k: int) -> bool:
    return rig.sensors[k].name != _never_detected(rig) and not (i == 1 and k % 2)


def _centre_m(i: int, k: int) -> list[float]:
    return [2.0 + 0.1 * i, -0.3 + 0.05 * k, 0.2 + 0.01 * i]


def _cloud_m(i: int, k: int) -> np.ndarray:
    """A sweep: a cap of returns on the ball plus a wall, with two no-return rows (NaN)."""
    rng = np.random.default_rng(100 * i + k)
    d = rng.normal(size=(80, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 0] = -np.abs(d[:, 0])  # the side facing the sensor
    cap = np.asarray(_centre_m(i, k)) + 0.25 * d
    wall = np.column_stack([np.full(40, 6.0), np.linspace(-2, 2, 40), np.linspace(-1, 1, 40)])
    return np.vstack([cap, wall, np.full((2, 3), np.nan)])


def _scan_ranges_m(rig: Rig, k: int, i: int) -> np.ndarray:
    spec = rig.sensors[k].lidar
    assert spec is not None
    r = 3.0 + 0.5 * np.sin(np.linspace(0.0, 6.0, spec.columns) + i)
    r[::7] = np.nan  # no return
    return r


def _write_capture(path: Path, rig: Rig) -> None:
    with LogWriter(path, rig, kind="capture") as log:
        for s in rig.sensors:
            if s.modality.is_camera:
                log.write(s.topics.camera_info, camera_calibration(s, T0_NS), log_time_ns=T0_NS)
        log.write(topics.GROUND_TRUTH_TF, rig_transforms(rig, T0_NS), log_time_ns=T0_NS)
        for i in range(N_FRAMES):
            for k, s in enumerate(rig.sensors):
                stamp = _stamp(i, k)
                if s.modality is Modality.LIDAR3D:
                    msg = point_cloud(_cloud_m(i, k), s.frame_id, stamp)
                elif s.modality is Modality.LIDAR2D:
                    az = s.lidar.azimuths_rad if s.lidar is not None else np.zeros(1)
                    msg = laser_scan(
                        _scan_ranges_m(rig, k, i),
                        s.frame_id,
                        stamp,
                        start_angle_rad=float(az[0]),
                        end_angle_rad=float(az[-1]),
                    )
                elif s.modality is Modality.DEPTH:
                    img = np.full((s.height_px, s.width_px), 1000 + i, dtype=np.uint16)
                    msg = raw_image(img, s.frame_id, stamp)
                else:
                    img = np.full((s.height_px, s.width_px), 30 * i, dtype=np.uint8)
                    msg = compressed_image(img, s.frame_id, stamp)
                log.write(s.topics.image, msg, log_time_ns=stamp)


def _write_centres(path: Path, rig: Rig) -> None:
    from ballcal.schemas.gen import ballcal_pb2

    with LogWriter(path, rig, kind="centres") as log:
        for i in range(N_FRAMES):
            for k, s in enumerate(rig.sensors):
                stamp = _stamp(i, k)
                obs = ballcal_pb2.BallObservation(
                    sensor=s.name, source_stamp_ns=stamp, frame_index=i, frame_id=s.frame_id
                )
                if _detected(rig, i, k):
                    obs.detected = True
                    obs.confidence = 0.9
                    obs.centre_m.extend(_centre_m(i, k))
                    obs.covariance_m2.extend(list(np.eye(3).ravel() * 1e-6))
                    if s.modality.is_lidar:
                        obs.detector = ballcal_pb2.DETECTOR_LIDAR
                        obs.fit_residual = 0.012
                        if s.modality is Modality.LIDAR2D:
                            obs.detector = ballcal_pb2.DETECTOR_LIDAR2D
                            below = _centre_m(i, k)
                            below[2] = -below[2]
                            obs.alt_centre_m.extend(below)
                    else:
                        obs.detector = ballcal_pb2.DETECTOR_HOUGH
                        obs.centre_x_px, obs.centre_y_px, obs.radius_px = 300.0, 200.0, 25.0
                else:
                    obs.reject_reason = ballcal_pb2.REJECT_POOR_FIT
                    obs.reject_detail = "all inliers on one beam"
                log.write(s.topics.ball, obs, log_time_ns=stamp)


def _calibration_review(rig: Rig) -> ReviewData:
    """A calibration of every sensor at its nominal pose, with e_i series for all but
    the sensor that was never detected."""
    poses = {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor}
    stamps = np.asarray([_stamp(i, 0) for i in range(N_FRAMES)], dtype=np.int64)
    errors = [
        PointErrors(s.name, "mpw", "raw", stamps, np.linspace(0.01, 0.03, N_FRAMES))
        for s in rig.sensors
        if s.name not in (rig.reference, _never_detected(rig))
    ]
    return ReviewData(
        rig=rig,
        calibrated={"mpw": poses},
        final_method="mpw",
        point_errors=errors,
        decisions=[f"{_never_detected(rig)}: no detections; not calibrated"],
    )


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Rig, Path, Path]]:
    out = {}
    for name in RIGS:
        rig = load_rig(ROOT / "rigs" / f"{name}.yaml")
        d = tmp_path_factory.mktemp(f"logs_{name}")
        cap, centres = d / "cap.mcap", d / "cap.centres.mcap"
        _write_capture(cap, rig)
        _write_centres(centres, rig)
        out[name] = (rig, cap, centres)
    return out


def _write(
    out: Path, rig: Rig, cap: Path, centres: Path, stages: tuple[str, ...]
) -> tuple[Path, ReviewData]:
    capture_log = cap if "capture" in stages else None
    centres_log = centres if "detect" in stages else None
    if "calibrate" in stages:
        review = _calibration_review(rig)
    elif "calib-file" in stages:  # `ballcal replay LOG --centres C --calib FILE`: no errors
        calib = out.with_suffix(".calib.yaml")
        poses = {
            s.name: {"parent_from_child": s.ref_from_sensor.matrix.tolist()}
            for s in rig.sensors
            if s.ref_from_sensor is not None
        }
        calib.write_text(yaml.safe_dump({"method": "mpw", "sensors": poses}), encoding="utf-8")
        review, calibrated = review_of_logs(rig, cap, centres_log, calib)
        assert calibrated and not review.point_errors
    else:  # as `ballcal replay` and `ballcal detect --rrd` do without a calibration
        review, calibrated = review_of_logs(rig, capture_log or centres, centres_log, None)
        assert not calibrated
    write_review(out, rig=rig, capture_log=capture_log, centres_log=centres_log, review=review)
    return out, review


def _chunks(rrd: Path, store: Any = None) -> Iterator[Any]:
    from rerun.chunk import RrdReader

    rd = RrdReader(str(rrd))
    if store == "blueprint":
        (bp,) = rd.blueprints()
        yield from rd.stream(store=bp)
    else:
        yield from rd.stream()


def _rows(rrd: Path, entity: str) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for ch in _chunks(rrd):
        if ch.entity_path != entity:
            continue
        batch = ch.to_record_batch()
        cols = {}
        for i, f in enumerate(batch.schema):
            col = batch.column(i)
            if pa.types.is_timestamp(f.type):
                col = col.cast(pa.int64())
            cols[f.name] = col.to_pylist()
        rows += [{k: v[r] for k, v in cols.items()} for r in range(batch.num_rows)]
    return rows


def _views(rrd: Path) -> dict[str, tuple[str, str, list[str]]]:
    """View id -> (name, origin, content queries), as saved in the file's blueprint."""
    fields: dict[str, dict[str, Any]] = {}
    for ch in _chunks(rrd, "blueprint"):
        parts = ch.entity_path.split("/")
        if len(parts) < 3 or parts[1] != "view":
            continue
        batch = ch.to_record_batch()
        entry = fields.setdefault(parts[2], {})
        for name in batch.schema.names:
            if name in (
                "ViewBlueprint:display_name",
                "ViewBlueprint:space_origin",
                "ViewContents:query",
            ):
                entry[name] = batch.column(name).to_pylist()[-1]
    return {
        vid: (
            f["ViewBlueprint:display_name"][0],
            f["ViewBlueprint:space_origin"][0],
            list(f.get("ViewContents:query") or ["$origin/**"]),
        )
        for vid, f in fields.items()
    }


def _matches(expr: str, entity: str) -> bool:
    if expr.endswith("/**"):
        base = expr[:-3] or "/"
        return base == "/" or entity == base or entity.startswith(base + "/")
    return entity == expr


def _data_entities(rrd: Path) -> set[str]:
    """Entities with data (not only clears or the blueprint)."""
    out = set()
    for ch in _chunks(rrd):
        names = ch.to_record_batch().schema.names
        if any(":" in n and not n.startswith("Clear:") for n in names):
            out.add(ch.entity_path)
    return out


@pytest.mark.parametrize("stage_set", list(STAGES))
@pytest.mark.parametrize("rig_name", RIGS)
def test_every_panel_shows_logged_data_and_only_existing_data_has_panels(
    rig_name: str,
    stage_set: str,
    logs: dict[str, tuple[Rig, Path, Path]],
    tmp_path: Path,
) -> None:
    rig, cap, centres = logs[rig_name]
    stages = STAGES[stage_set]
    rrd, review = _write(tmp_path / "r.rrd", rig, cap, centres, stages)
    entities = _data_entities(rrd)
    views = _views(rrd)
    assert views
    for name, origin, queries in views.values():
        assert any(_matches(origin + "/**", e) for e in entities), (name, origin)
        for q in queries:
            assert q.startswith(("+ ", "$origin")), q
            expr = q.removeprefix("+ ").replace("$origin", origin.rstrip("/") or "")
            expr = expr or "/**"
            assert any(_matches(expr, e) for e in entities), (name, q, sorted(entities))

    # the panels are exactly those of the data written
    origins = sorted(o for _, o, _ in views.values())
    want = ["/", "/review/log"]
    if "capture" in stages:
        want += [s.topics.image for s in rig.sensors]
    elif "detect" in stages:
        want += [s.topics.ball for s in rig.sensors]
    if "detect" in stages:
        want.append("/confidence")
    if "calibrate" in stages:
        want += [f"/review/errors/{pe.sensor}" for pe in review.point_errors]
    if "calibrate" in stages or "calib-file" in stages:
        want.append("/review/summary")
    assert origins == sorted(want)
    names = " ".join(n for n, _, _ in views.values())
    has_depth = any(s.modality is Modality.DEPTH for s in rig.sensors)
    has_lidar = any(s.modality.is_lidar for s in rig.sensors)
    sensor_panels = stages != ("calibrate",)
    assert ("(depth)" in names) == (has_depth and sensor_panels)
    assert ("lidar" in names) == (has_lidar and sensor_panels)

    # every sensor's data and detections are in its own panel
    per_sensor = [q for _, o, qs in views.values() if o != "/" for q in qs]
    for s in rig.sensors:
        mine = [e for e in entities if e == s.topics.image or e.startswith(s.topics.ball + "/")]
        if s.modality.is_lidar:  # a camera's 3D centres are in the 3D view only
            mine += [e for e in entities if e.startswith(f"/centres_3d/{s.name}/")]
        for e in mine:
            assert any(_matches(q.removeprefix("+ "), e) for q in per_sensor), e
    # a sensor that was never detected has no ball track, and no panel asks for one
    never = _never_detected(rig)
    assert not any(e.startswith(f"/centres_3d/{never}/") for e in entities)


def test_lidar_points_scans_and_fitted_spheres(
    logs: dict[str, tuple[Rig, Path, Path]], tmp_path: Path
) -> None:
    rig, cap, centres = logs["car"]
    rrd, _ = _write(tmp_path / "car.rrd", rig, cap, centres, STAGES["run"])
    r = rig.ball.radius_m
    lidars = [(k, s) for k, s in enumerate(rig.sensors) if s.modality.is_lidar]
    assert {s.modality for _, s in lidars} == {Modality.LIDAR3D, Modality.LIDAR2D}
    detected_2d = [s for k, s in lidars if s.modality is Modality.LIDAR2D and _detected(rig, 0, k)]
    assert detected_2d and _never_detected(rig) in [s.name for _, s in lidars]
    entities = _data_entities(rrd)
    for k, s in lidars:
        assert s.topics.camera_info not in entities  # no pinhole for a LiDAR
        rows = sorted(_rows(rrd, s.topics.image), key=lambda row: row["frame"])
        assert [row["frame"] for row in rows] == list(range(N_FRAMES))
        for i, row in enumerate(rows):
            assert row["CoordinateFrame:frame"] == [s.frame_id]
            assert row["message_log_time"] == _stamp(i, k)
            got = np.asarray(row["Points3D:positions"], dtype=np.float64)
            if s.modality is Modality.LIDAR3D:
                want = _cloud_m(i, k)
                want = want[np.all(np.isfinite(want), axis=1)]
                np.testing.assert_allclose(got, want, atol=1e-6)
            else:
                assert s.lidar is not None
                ranges = _scan_ranges_m(rig, k, i)
                ok = np.isfinite(ranges)
                np.testing.assert_allclose(got[:, 2], 0.0, atol=1e-7)
                np.testing.assert_allclose(np.hypot(got[:, 0], got[:, 1]), ranges[ok], rtol=1e-6)
                az = np.arctan2(got[:, 1], got[:, 0])
                want_az = np.angle(np.exp(1j * s.lidar.azimuths_rad[ok]))
                np.testing.assert_allclose(az, want_az, atol=1e-5)
        spheres = [
            row for row in _rows(rrd, f"{s.topics.ball}/sphere") if row.get("Ellipsoids3D:centers")
        ]
        detected = [i for i in range(N_FRAMES) if _detected(rig, i, k)]
        assert sorted(row["frame"] for row in spheres) == detected
        for row in spheres:
            i = row["frame"]
            np.testing.assert_allclose(row["Ellipsoids3D:centers"][0], _centre_m(i, k), atol=1e-6)
            np.testing.assert_allclose(row["Ellipsoids3D:half_sizes"][0], [r, r, r], atol=1e-7)
            assert row["CoordinateFrame:frame"] == [s.frame_id]
            assert "fit rms 12.0 mm" in row["Ellipsoids3D:labels"][0]
        below = [
            row
            for row in _rows(rrd, f"{s.topics.ball}/sphere_below")
            if row.get("Ellipsoids3D:centers")
        ]
        if s.modality is Modality.LIDAR2D:
            assert sorted(row["frame"] for row in below) == detected
            for row in below:
                c = np.asarray(_centre_m(row["frame"], k)) * [1.0, 1.0, -1.0]
                np.testing.assert_allclose(row["Ellipsoids3D:centers"][0], c, atol=1e-6)
                assert "below the scan plane" in row["Ellipsoids3D:labels"][0]
            assert all("above the scan plane" in row["Ellipsoids3D:labels"][0] for row in spheres)
            if detected:
                track_below = _rows(rrd, f"/centres_3d/{s.name}/track_below")
                assert len(track_below[0]["Points3D:positions"]) == len(detected)
        else:
            assert not below
        misses = [
            row for row in _rows(rrd, f"{s.topics.ball}/no_detection") if row.get("Points3D:labels")
        ]
        assert sorted(row["frame"] for row in misses) == sorted(
            set(range(N_FRAMES)) - set(detected)
        )
        for row in misses:
            assert row["Points3D:labels"] == [
                f"{s.name}: no detection: POOR_FIT (all inliers on one beam)"
            ]
            assert row["CoordinateFrame:frame"] == [s.frame_id]
        # the sensor frame hangs under its calibrated pose
        (pose,) = [row for row in _rows(rrd, f"/calibration/{s.name}") if row.get("method")]
        assert pose["Transform3D:parent_frame"] == [rig.sensor(rig.reference).frame_id]
        assert pose["Transform3D:child_frame"] == [s.frame_id]
        assert s.ref_from_sensor is not None
        np.testing.assert_allclose(
            np.asarray(pose["parent_from_child"]).reshape(4, 4), s.ref_from_sensor.matrix
        )
    # a sensor's miss clears the sphere it showed before
    k, s = next((k, s) for k, s in lidars if _detected(rig, 0, k) and not _detected(rig, 1, k))
    cleared = [row for row in _rows(rrd, f"{s.topics.ball}/sphere") if row["frame"] == 1]
    assert cleared and not cleared[0].get("Ellipsoids3D:centers")


@pytest.fixture(scope="module")
def figure1_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Rig, Path]:
    """``ballcal run --rrd`` on a simulated figure1 log (three 3D LiDARs and a camera)."""
    from ballcal.capture import simulate
    from ballcal.replay.cli import main

    rig = load_rig(ROOT / "rigs" / "figure1.yaml")
    d = tmp_path_factory.mktemp("figure1")
    log = d / "fig.mcap"
    simulate(rig, log, frames=60, seed=0)
    assert main(["run", str(log), "-q", "--rrd", str(d / "fig.rrd")]) == 0
    return rig, d / "fig.rrd"


def _matrix(rrd: Path, entity: str) -> np.ndarray:
    (row,) = [r for r in _rows(rrd, entity) if r.get("parent_from_child")]
    return np.asarray(row["parent_from_child"], dtype=np.float64).reshape(4, 4)


def test_simulated_lidar_review_places_spheres_on_the_ball(
    figure1_run: tuple[Rig, Path],
) -> None:
    """Each fitted sphere, taken through its sensor frame's logged pose (ground truth, and
    the calibration), lands on the simulator's ball; the sweep's returns lie on it."""
    rig, rrd = figure1_run
    truth = [r for r in _rows(rrd, "/ground_truth/ball") if r.get("Points3D:positions")]
    t_ns = np.asarray([r["message_log_time"] for r in truth])
    ball = np.asarray([r["Points3D:positions"][0] for r in truth], dtype=np.float64)
    r_m = rig.ball.radius_m
    for s in rig.sensors:
        if not s.modality.is_lidar:
            continue
        spheres = [
            r for r in _rows(rrd, f"{s.topics.ball}/sphere") if r.get("Ellipsoids3D:centers")
        ]
        clouds = {r["frame"]: r for r in _rows(rrd, s.topics.image)}
        assert len(spheres) >= 5, s.name
        for pose, bound_mm in (
            (_matrix(rrd, f"/ground_truth/poses/{s.name}"), 10.0),
            (_matrix(rrd, f"/calibration/{s.name}"), 25.0),
        ):
            err = []
            for row in spheres:
                c = np.asarray(row["Ellipsoids3D:centers"][0], dtype=np.float64)
                j = int(np.argmin(np.abs(t_ns - row["message_log_time"])))
                err.append(np.linalg.norm(pose[:3, :3] @ c + pose[:3, 3] - ball[j]))
            assert 1e3 * np.median(err) < bound_mm, (s.name, np.median(err))
            assert 1e3 * np.max(err) < 3 * bound_mm, (s.name, np.max(err))
        for row in spheres:
            c = np.asarray(row["Ellipsoids3D:centers"][0])
            pts = np.asarray(clouds[row["frame"]]["Points3D:positions"])
            on_ball = np.abs(np.linalg.norm(pts - c, axis=1) - r_m) < 0.05
            assert on_ball.sum() >= 6, (s.name, row["frame"])
