"""The Rerun review recording: capture images, detections, 3D centres and calibration results.

Pure data in, rerun out. Every function takes the recording stream it logs to
(``rec``); nothing here touches rerun's global recording. ``rerun`` is imported
inside the functions so that importing this module costs nothing.

Frames (named transform frames, the names ``rerun mcap convert`` uses for
foxglove data):

* ``<frame_id>``: a sensor's frame (a camera's OpenCV optical frame, a LiDAR's
  x forward, y left, z up) at its calibrated pose (the final method; for a
  replay without a calibration, the rig's nominal pose); the reference sensor's
  frame is connected to the 3D view root ``tf#/``. LiDAR points, scans and
  fitted spheres live there.
* ``<frame_id>_image_plane``: a camera's image plane (``Pinhole`` on
  ``/<sensor>/camera_info``); images and 2D overlays live there.
* ``<frame_id>_ground_truth`` (+ ``_image_plane``): the ground-truth pose.
* ``<frame_id>_<method>``: the pose of every other calibration method.

Timelines: ``message_log_time`` (timestamp, the source frame's device stamp,
as in the converted capture log) and ``frame`` (the frame index in that
sensor's stream). Entity paths of raw data are the topic names
(``/rgb/image``, ``/rgb/camera_info``, ``/roof/points``, ``/rgb/ball/...``);
the layout is ``replay.blueprint``'s. Derived data lives
under ``/centres_3d``, ``/confidence``, ``/calibration``, ``/ground_truth``
and ``/review``. See ``docs/review.md``.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ballcal.replay.blueprint import (
    has_calibration,
    review_blueprint,
    review_contents,
    review_is_empty,
)
from ballcal.replay.errors import ReplayError
from ballcal.schemas.errors import SchemaError
from ballcal.schemas.rig import Modality, Rig, SensorSpec
from ballcal.schemas.topics import image_plane_frame

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr

APPLICATION_ID = "ballcal"
FRAME_TIMELINE = "frame"
LOG_TIME_TIMELINE = "message_log_time"
DECISION_TIMELINE = "decision"
ROOT_FRAME = "tf#/"
"""The implicit frame of the root entity, which a 3D view with origin ``/`` shows."""

GROUND_TRUTH_SUFFIX = "_ground_truth"
REMOVED_KINDS = ("chauvenet", "mpw-refine")

LIDAR_POINT_RADIUS = -1.5
"""LiDAR returns are drawn 1.5 UI points wide (a negative radius is in UI points)."""

GROUND_TRUTH_RGB = (255, 0, 255)
NO_DETECTION_RGB = (255, 40, 40)
REMOVED_RGB = {"chauvenet": (255, 0, 0), "mpw-refine": (255, 170, 0)}
_SENSOR_PALETTE = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (23, 190, 207),
    (140, 86, 75),
    (188, 189, 34),
    (127, 127, 127),
    (214, 39, 40),
)
_METHOD_RGB = {
    "spw": (31, 119, 180),
    "mpw": (44, 160, 44),
    "mpw-refine": (255, 127, 14),
    "joint": (148, 103, 189),
}
_STAGE_SHADE = {"raw": 0.55, "chauvenet": 0.8, "refined": 1.0}
_AXIS_RGB = ((230, 30, 30), (30, 200, 30), (40, 80, 255))


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class PointErrors:
    """One series of per-point relative errors e_i (paper eq. 24).

    ``method``: ``spw`` | ``mpw`` | ``mpw-refine``; ``stage``: ``raw`` |
    ``chauvenet`` | ``refined`` (before / after outlier removal);
    ``stamps_ns``: (N,) source stamps of the points; ``errors``: (N,) e_i, unitless.
    """

    sensor: str
    method: str
    stage: str
    stamps_ns: NDArray[np.int64]
    errors: NDArray[np.float64]


@dataclass(frozen=True)
class ReviewData:
    """Everything a calibration run decided, for review.

    ``calibrated``: method -> sensor -> ``ref_from_sensor`` (4, 4) (maps sensor
    points into the reference frame); ``final_method``: the method whose poses
    place the sensor frames; ``ground_truth``: sensor -> ``ref_from_sensor``
    (4, 4) or ``None``; ``removed``: sensor -> {``chauvenet``: stamps_ns,
    ``mpw-refine``: stamps_ns}; ``decisions``: text log lines.
    """

    rig: Rig
    calibrated: Mapping[str, Mapping[str, NDArray[np.float64]]]
    final_method: str
    ground_truth: Mapping[str, NDArray[np.float64]] | None = None
    removed: Mapping[str, Mapping[str, NDArray[np.int64]]] = field(default_factory=dict)
    point_errors: Sequence[PointErrors] = ()
    decisions: Sequence[str] = ()


# --------------------------------------------------------------------------- helpers


def _sensor_rgb(rig: Rig, sensor: str) -> tuple[int, int, int]:
    names = rig.sensor_names
    i = names.index(sensor) if sensor in names else len(names)
    return _SENSOR_PALETTE[i % len(_SENSOR_PALETTE)]


def _series_rgb(method: str, stage: str) -> tuple[int, int, int]:
    base = _METHOD_RGB.get(method, (127, 127, 127))
    shade = _STAGE_SHADE.get(stage, 1.0)
    return (
        round(255 - (255 - base[0]) * shade),
        round(255 - (255 - base[1]) * shade),
        round(255 - (255 - base[2]) * shade),
    )


def _as_pose(matrix: Any, what: str) -> NDArray[np.float64]:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ReplayError(f"{what}: expected a finite (4, 4) ref_from_sensor matrix, got {m.shape}")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) <= 0:
        raise ReplayError(f"{what}: rotation part is not a proper rotation")
    return m


def _quat_xyzw(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(matrix[:3, :3]).as_quat(), dtype=np.float64)


def _is_identity(matrix: NDArray[np.float64]) -> bool:
    return bool(np.allclose(matrix, np.eye(4), atol=1e-12))


def _ref_frame(rig: Rig) -> str:
    return rig.sensor(rig.reference).frame_id


def _ns(stamp_ns: int) -> np.datetime64:
    return np.datetime64(int(stamp_ns), "ns")


def _set_time(rec: rr.RecordingStream, stamp_ns: int, frame: int | None) -> None:
    rec.set_time(LOG_TIME_TIMELINE, timestamp=_ns(stamp_ns))
    if frame is not None:
        rec.set_time(FRAME_TIMELINE, sequence=int(frame))


def _log_root(rec: rr.RecordingStream, rig: Rig) -> None:
    """Connect the reference frame to the root frame of the 3D view (static, idempotent)."""
    import rerun as rr

    rec.log("/", rr.ViewCoordinates.RDF, static=True)
    rec.log(
        "/world",
        rr.Transform3D(parent_frame=ROOT_FRAME, child_frame=_ref_frame(rig)),
        static=True,
    )


def _log_pinhole(
    rec: rr.RecordingStream,
    entity: str,
    frame_id: str,
    camera_matrix: NDArray[np.float64],
    width_px: int,
    height_px: int,
    colour: tuple[int, int, int] | None = None,
) -> None:
    import rerun as rr

    rec.log(
        entity,
        rr.Pinhole(
            image_from_camera=np.asarray(camera_matrix, dtype=np.float64),
            resolution=[width_px, height_px],
            parent_frame=frame_id,
            child_frame=image_plane_frame(frame_id),
            image_plane_distance=0.3,
            color=colour,
        ),
        static=True,
    )


def _log_pinholes_from_rig(rec: rr.RecordingStream, rig: Rig) -> None:
    for s in _cameras(rig):
        _log_pinhole(
            rec, s.topics.camera_info, s.frame_id, s.camera_matrix, s.width_px, s.height_px
        )


def _axes(
    rec: rr.RecordingStream,
    entity: str,
    frame: str,
    length_m: float,
    colour: tuple[int, int, int] | None,
    label: str,
) -> None:
    import rerun as rr

    colours = list(_AXIS_RGB) if colour is None else [colour, colour, colour]
    rec.log(
        entity,
        rr.Arrows3D(
            vectors=np.eye(3) * length_m,
            origins=np.zeros((3, 3)),
            colors=colours,
            labels=[label, "", ""],
            radii=0.004,
        ),
        rr.CoordinateFrame(frame),
        static=True,
    )


def _log_pose(
    rec: rr.RecordingStream,
    entity: str,
    parent: str,
    child: str,
    ref_from_sensor: NDArray[np.float64],
    method: str,
) -> None:
    """Static transform ``parent`` <- ``child``; the exact float64 matrix rides along."""
    import rerun as rr

    rec.log(
        entity,
        rr.Transform3D(
            translation=ref_from_sensor[:3, 3],
            quaternion=rr.Quaternion(xyzw=_quat_xyzw(ref_from_sensor)),
            parent_frame=parent,
            child_frame=child,
        ),
        rr.AnyValues(
            parent_from_child=np.ascontiguousarray(ref_from_sensor, dtype=np.float64).ravel(),
            method=method,
        ),
        static=True,
    )


_LIDAR_BALL = ("sphere", "sphere_below")
"""Children of a LiDAR's ball entity: the fitted sphere (a 2D LiDAR's hypothesis above
its scan plane) and a 2D LiDAR's hypothesis below it."""


def _dim(colour: tuple[int, int, int]) -> tuple[int, int, int]:
    """The colour halfway to white (a 2D LiDAR's second hemisphere hypothesis)."""
    return (
        (colour[0] + 255) // 2,
        (colour[1] + 255) // 2,
        (colour[2] + 255) // 2,
    )


def _log_spheres(
    rec: rr.RecordingStream,
    base: str,
    sensor: SensorSpec,
    obs: Any,
    detector: str,
    colour: tuple[int, int, int],
    radius_m: float,
) -> None:
    """A LiDAR detection's fitted ball (wire sphere of the known radius) in the sensor's
    frame: ``<ball>/sphere`` and, for a 2D LiDAR, ``<ball>/sphere_below`` (the hypothesis
    mirrored below the scan plane; ``sphere`` is the one above it)."""
    import rerun as rr

    centre = np.asarray(obs.centre_m, dtype=np.float64)
    alt = np.asarray(obs.alt_centre_m, dtype=np.float64)
    label = f"{detector} {obs.confidence:.2f}" + (
        f", fit rms {1e3 * obs.fit_residual:.1f} mm" if obs.fit_residual else ""
    )
    two = alt.shape == (3,)
    frame = rr.CoordinateFrame(sensor.frame_id)
    for child, c, rgb, text in (
        (_LIDAR_BALL[0], centre, colour, label + (" (above the scan plane)" if two else "")),
        (_LIDAR_BALL[1], alt, _dim(colour), label + " (below the scan plane)"),
    ):
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            continue
        rec.log(
            f"{base}/{child}",
            rr.Ellipsoids3D(
                centers=[c],
                half_sizes=[[radius_m, radius_m, radius_m]],
                colors=[rgb],
                labels=[text],
                line_radii=-1.0,
                fill_mode="MajorWireframe",
            ),
            rr.AnyValues(detector=detector, confidence=float(obs.confidence), radius_m=radius_m),
            frame,
        )


def _enum_name(enum: Any, value: int, prefix: str) -> str:
    """``HOUGH`` for ``DETECTOR_HOUGH``; the number for a value this build does not know."""
    try:
        return str(enum.Name(value)).removeprefix(prefix)
    except ValueError:
        return str(value)


def _sensor_of_topic(rig: Rig) -> dict[str, SensorSpec]:
    return {s.topics.ball: s for s in rig.sensors}


def _cameras(rig: Rig) -> list[SensorSpec]:
    return [s for s in rig.sensors if s.modality.is_camera]


def _lidar_points_m(sensor: SensorSpec, message: Any) -> NDArray[np.float32]:
    """(N, 3) float32 returns of a sweep (``foxglove.PointCloud``) or a scan
    (``foxglove.LaserScan``, in its x-y plane) in the sensor frame, metres; no-return
    samples (NaN, or a non-positive range) dropped. Raises ``SchemaError`` if malformed."""
    from ballcal.schemas.messages import decode_laser_scan, decode_point_cloud

    if sensor.modality is Modality.LIDAR3D:
        xyz = decode_point_cloud(message).xyz_m
    else:
        angles, ranges = decode_laser_scan(message)
        ok = np.isfinite(ranges) & (ranges > 0)
        a, r = angles[ok], ranges[ok]
        xyz = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    return np.ascontiguousarray(xyz, dtype=np.float32)


# --------------------------------------------------------------------------- public API


def open_recording(
    application_id: str = APPLICATION_ID, recording_id: str | None = None
) -> rr.RecordingStream:
    """A new, deterministic recording stream (no log time, no log tick, no start time).

    ``recording_id``: pass the same id as a ``rerun mcap convert`` of the raw
    log to view both as one recording; a random UUID when ``None``.
    """
    import rerun as rr

    rec = rr.RecordingStream(
        application_id,
        recording_id=recording_id if recording_id is not None else str(uuid.uuid4()),
        send_properties=False,
    )
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def log_capture(
    rec: rr.RecordingStream,
    capture_log: Path,
    rig: Rig,
    *,
    max_frames: int | None = None,
    stride: int = 1,
) -> None:
    """Log a capture log's images, LiDAR sweeps and scans (on their topic paths) and
    the cameras' pinholes.

    Each sensor's frame ``i`` (its ``i``-th image, sweep or scan, ``frame``
    timeline) is logged if ``i % stride == 0`` and ``i < max_frames``. JPEG/PNG
    frames are passed through undecoded; ``16UC1``/``32FC1`` become depth images.
    A 3D LiDAR's ``foxglove.PointCloud`` and a 2D LiDAR's ``foxglove.LaserScan``
    (in its x-y plane) become ``Points3D`` in the sensor's frame ``F``. The pinhole
    is taken from the camera's first ``camera_info`` (the rig's intrinsics when
    the log has none). ``/ground_truth/ball`` is logged as points in the reference
    frame. A log without any of these logs nothing.
    """
    import rerun as rr

    from ballcal.schemas import open_log, topics
    from ballcal.schemas.messages import decode_image

    if stride < 1:
        raise ReplayError(f"{capture_log}: stride must be >= 1, got {stride}")
    if max_frames is not None and max_frames < 0:
        raise ReplayError(f"{capture_log}: max_frames must be >= 0, got {max_frames}")
    log = open_log(capture_log)
    present = log.topics()
    by_image = {s.topics.image: s for s in rig.sensors if s.topics.image in present}
    by_info = {s.topics.camera_info: s for s in _cameras(rig) if s.topics.camera_info in present}
    want_gt = topics.GROUND_TRUTH_BALL in present
    if not by_image and not by_info and not want_gt:
        return
    _log_root(rec, rig)
    for s in _cameras(rig):
        if s.topics.camera_info not in by_info:
            _log_pinhole(
                rec, s.topics.camera_info, s.frame_id, s.camera_matrix, s.width_px, s.height_px
            )
    wanted = [*by_image, *by_info] + ([topics.GROUND_TRUTH_BALL] if want_gt else [])
    counts = {t: 0 for t in by_image}
    infos_done: set[str] = set()
    gt_index = 0
    ref_frame = _ref_frame(rig)
    limit = max_frames
    done_images: set[str] = set()
    for m in log.messages(topics=wanted):
        if m.topic in by_info:
            if m.topic in infos_done:
                continue
            s = by_info[m.topic]
            msg = m.message
            k = np.asarray(msg.K, dtype=np.float64).reshape(3, 3) if len(msg.K) == 9 else None
            _log_pinhole(
                rec,
                m.topic,
                msg.frame_id or s.frame_id,
                s.camera_matrix if k is None else k,
                int(msg.width) or s.width_px,
                int(msg.height) or s.height_px,
            )
            infos_done.add(m.topic)
            continue
        if m.topic == topics.GROUND_TRUTH_BALL:
            if limit is not None and (
                len(done_images) == len(by_image) if by_image else gt_index >= limit
            ):
                continue
            gt_index += 1
            c = np.asarray(m.message.centre_ref_m, dtype=np.float64)
            if c.shape == (3,):
                rec.reset_time()  # not a sensor frame: no `frame` index
                rec.set_time(LOG_TIME_TIMELINE, timestamp=_ns(m.log_time_ns))
                rec.log(
                    m.topic,
                    rr.Points3D(
                        [c],
                        radii=float(m.message.radius_m or rig.ball.radius_m),
                        colors=[GROUND_TRUTH_RGB],
                        labels=["ball (ground truth)"],
                    ),
                    rr.CoordinateFrame(m.message.frame_id or ref_frame),
                )
            continue
        s = by_image[m.topic]
        i = counts[m.topic]
        counts[m.topic] = i + 1
        if limit is not None and i >= limit:
            done_images.add(m.topic)
            if len(done_images) == len(by_image):
                break
            continue
        if i % stride:
            continue
        _set_time(rec, m.log_time_ns, i)
        if s.modality.is_lidar:
            try:
                xyz = _lidar_points_m(s, m.message)
            except SchemaError as exc:
                rec.log("/capture/log", rr.TextLog(f"{s.name} frame {i}: {exc}", level="WARN"))
                continue
            rec.log(
                m.topic,
                rr.Points3D(xyz, colors=[_sensor_rgb(rig, s.name)], radii=LIDAR_POINT_RADIUS),
                rr.CoordinateFrame(m.message.frame_id or s.frame_id),
            )
            continue
        plane = rr.CoordinateFrame(image_plane_frame(m.message.frame_id or s.frame_id))
        name = m.message.DESCRIPTOR.full_name
        if name == "foxglove.CompressedImage":
            fmt = (m.message.format or "jpeg").lower()
            media = "image/png" if "png" in fmt else "image/jpeg"
            rec.log(m.topic, rr.EncodedImage(contents=m.message.data, media_type=media), plane)
            continue
        try:
            img = decode_image(m.message)
        except SchemaError as exc:  # one bad frame must not hide the rest of the log
            rec.log("/capture/log", rr.TextLog(f"{s.name} frame {i}: {exc}", level="WARN"))
            continue
        if s.modality is Modality.DEPTH or m.message.encoding in ("16UC1", "32FC1"):
            meter = 1.0 if img.dtype == np.float32 else 1000.0
            rec.log(m.topic, rr.DepthImage(img, meter=meter), plane)
        else:
            rec.log(m.topic, rr.Image(img), plane)
    rec.reset_time()


def _transform_points(
    ref_from_sensor: NDArray[np.float64], points_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    return np.asarray(points_m @ ref_from_sensor[:3, :3].T + ref_from_sensor[:3, 3], np.float64)


def _frame_and_time_columns(frames: Any, stamps: Any) -> list[Any]:
    """Index columns on the ``frame`` and ``message_log_time`` timelines (stamps in ns)."""
    import rerun as rr

    return [
        rr.TimeColumn(FRAME_TIMELINE, sequence=np.asarray(frames, dtype=np.int64)),
        rr.TimeColumn(LOG_TIME_TIMELINE, timestamp=np.asarray(stamps, dtype="datetime64[ns]")),
    ]


def log_centres(
    rec: rr.RecordingStream,
    centres_log: Path,
    rig: Rig,
    ref_from_sensor: Mapping[str, NDArray[np.float64]] | None = None,
    *,
    removed: Mapping[str, Mapping[str, NDArray[np.int64]]] | None = None,
    max_frames: int | None = None,
) -> None:
    """Log a centres log's detections (those with ``frame_index < max_frames``).

    Per observation (``frame`` = its ``frame_index``, ``message_log_time`` = its
    ``source_stamp_ns``, so it lines up with the image): for a camera, the circle
    and centre in the image plane (``<ball topic>/circle``, ``/centre_px``,
    labelled with detector and confidence), or a red "no detection" box with the
    reject reason (``<ball topic>/no_detection``); for a LiDAR, the fitted ball as
    a wire sphere of the ball's radius in the sensor frame (``<ball topic>/sphere``;
    a 2D LiDAR's second hemisphere hypothesis, below its scan plane, as
    ``<ball topic>/sphere_below``), or a red point at the sensor's origin labelled
    with the reject reason (``<ball topic>/no_detection``); the 3D centre
    (``/centres_3d/<sensor>/current``, both hypotheses for a 2D LiDAR) and, static,
    every detected centre (``/centres_3d/<sensor>/track``; a 2D LiDAR's other
    hypotheses in ``/centres_3d/<sensor>/track_below``). With ``ref_from_sensor`` for a sensor its
    centres are transformed into the reference frame (misalignment between
    sensors is then visible); otherwise they stay in the sensor frame. The
    confidence series (``/confidence/<sensor>``) is sent in bulk. ``removed``
    (sensor -> {"chauvenet" | "mpw-refine": stamps_ns}) marks removed points
    in 3D (``/review/outliers/<kind>/<sensor>``).
    """
    import rerun as rr

    from ballcal.schemas import open_log
    from ballcal.schemas.gen import ballcal_pb2

    log = open_log(centres_log)
    present = log.topics()
    by_topic = {t: s for t, s in _sensor_of_topic(rig).items() if t in present}
    if not by_topic:
        return
    poses: dict[str, NDArray[np.float64]] = {}
    for name, matrix in (ref_from_sensor or {}).items():
        if name in rig.sensor_names:
            poses[name] = _as_pose(matrix, f"{centres_log}: pose of sensor {name!r}")
    ref_frame = _ref_frame(rig)
    _log_root(rec, rig)

    confidence: dict[str, tuple[list[int], list[int], list[float]]] = {}
    rejected: dict[str, tuple[list[int], list[int]]] = {}
    track: dict[str, tuple[list[int], list[NDArray[np.float64]]]] = {}
    track_below: dict[str, tuple[list[int], list[NDArray[np.float64]]]] = {}
    shown: dict[str, bool | None] = {}  # last state logged per sensor: detected?
    reasons = ballcal_pb2.RejectReason
    detectors = ballcal_pb2.Detector
    for m in log.messages(topics=list(by_topic)):
        s = by_topic[m.topic]
        obs = m.message
        stamp_ns = int(obs.source_stamp_ns) or m.log_time_ns
        frame = int(obs.frame_index)
        if max_frames is not None and frame >= max_frames:
            continue
        _set_time(rec, stamp_ns, frame)
        plane = rr.CoordinateFrame(image_plane_frame(s.frame_id))
        conf = confidence.setdefault(s.name, ([], [], []))
        conf[0].append(frame)
        conf[1].append(stamp_ns)
        conf[2].append(float(obs.confidence))
        base = m.topic
        centre = np.asarray(obs.centre_m, dtype=np.float64)
        prev = shown.get(s.name)
        lidar = s.modality.is_lidar
        if obs.detected:
            detector = _enum_name(detectors, obs.detector, "DETECTOR_")
            label = f"{detector} {obs.confidence:.2f}"
            colour = _sensor_rgb(rig, s.name)
            if lidar:
                _log_spheres(rec, base, s, obs, detector, colour, rig.ball.radius_m)
            else:
                rec.log(
                    f"{base}/circle",
                    rr.Ellipses2D(
                        centers=[[obs.centre_x_px, obs.centre_y_px]],
                        half_sizes=[[obs.radius_px, obs.radius_px]],
                        colors=[colour],
                        labels=[label],
                        line_radii=1.5,
                    ),
                    rr.AnyValues(detector=detector, confidence=float(obs.confidence)),
                    plane,
                )
                rec.log(
                    f"{base}/centre_px",
                    rr.Points2D([[obs.centre_x_px, obs.centre_y_px]], colors=[colour], radii=3.0),
                    plane,
                )
            if prev is False:
                rec.log(f"{base}/no_detection", rr.Clear(recursive=False))
            if centre.shape == (3,) and np.all(np.isfinite(centre)):
                pose = poses.get(s.name)
                alt = np.asarray(obs.alt_centre_m, dtype=np.float64)
                both = np.stack([centre, alt]) if lidar and alt.shape == (3,) else centre[None]
                pts = both if pose is None else _transform_points(pose, both)
                rec.log(
                    f"/centres_3d/{s.name}/current",
                    rr.Points3D(
                        pts,
                        colors=[colour, _dim(colour)][: len(pts)],
                        radii=0.02,
                        labels=[s.name, f"{s.name} (below the scan plane)"][: len(pts)],
                        show_labels=False,
                    ),
                    rr.CoordinateFrame(ref_frame if pose is not None else s.frame_id),
                )
                tr = track.setdefault(s.name, ([], []))
                tr[0].append(stamp_ns)
                tr[1].append(pts[0])
                if len(pts) == 2:
                    below = track_below.setdefault(s.name, ([], []))
                    below[0].append(stamp_ns)
                    below[1].append(pts[1])
            shown[s.name] = True
        else:
            reason = _enum_name(reasons, obs.reject_reason, "REJECT_")
            text = f"no detection: {reason}" + (
                f" ({obs.reject_detail})" if obs.reject_detail else ""
            )
            if lidar:  # the reason, written at the sensor's origin
                rec.log(
                    f"{base}/no_detection",
                    rr.Points3D(
                        [[0.0, 0.0, 0.0]],
                        colors=[NO_DETECTION_RGB],
                        radii=-4.0,
                        labels=[f"{s.name}: {text}"],
                        show_labels=True,
                    ),
                    rr.CoordinateFrame(s.frame_id),
                )
            else:
                rec.log(
                    f"{base}/no_detection",
                    rr.Boxes2D(
                        mins=[[0.0, 0.0]],
                        sizes=[[s.width_px, s.height_px]],
                        colors=[NO_DETECTION_RGB],
                        labels=[text],
                        radii=3.0,
                    ),
                    plane,
                )
            rej = rejected.setdefault(s.name, ([], []))
            rej[0].append(frame)
            rej[1].append(stamp_ns)
            if prev is True:
                for child in _LIDAR_BALL if lidar else ("circle", "centre_px"):
                    rec.log(f"{base}/{child}", rr.Clear(recursive=False))
                rec.log(f"/centres_3d/{s.name}/current", rr.Clear(recursive=False))
            shown[s.name] = False
    rec.reset_time()

    for name, (frames, stamps, values) in confidence.items():
        rec.log(
            f"/confidence/{name}",
            rr.SeriesLines(colors=[_sensor_rgb(rig, name)], names=[f"{name} confidence"]),
            static=True,
        )
        rec.send_columns(
            f"/confidence/{name}",
            indexes=_frame_and_time_columns(frames, stamps),
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        )
    for name, (frames, stamps) in rejected.items():
        rec.log(
            f"/confidence/{name}/no_detection",
            rr.SeriesPoints(
                colors=[NO_DETECTION_RGB], markers=["Cross"], names=[f"{name} no detection"]
            ),
            static=True,
        )
        rec.send_columns(
            f"/confidence/{name}/no_detection",
            indexes=_frame_and_time_columns(frames, stamps),
            columns=rr.Scalars.columns(scalars=np.zeros(len(frames))),
        )
    for name, (stamps, points) in track.items():
        in_ref = name in poses
        rec.log(
            f"/centres_3d/{name}/track",
            rr.Points3D(np.asarray(points), colors=[_sensor_rgb(rig, name)], radii=0.008),
            rr.AnyValues(source_stamp_ns=np.asarray(stamps, dtype=np.int64)),
            rr.CoordinateFrame(ref_frame if in_ref else rig.sensor(name).frame_id),
            static=True,
        )
    for name, (stamps, points) in track_below.items():
        rec.log(
            f"/centres_3d/{name}/track_below",
            rr.Points3D(np.asarray(points), colors=[_dim(_sensor_rgb(rig, name))], radii=0.008),
            rr.AnyValues(source_stamp_ns=np.asarray(stamps, dtype=np.int64)),
            rr.CoordinateFrame(ref_frame if name in poses else rig.sensor(name).frame_id),
            static=True,
        )
    for name, kinds in (removed or {}).items():
        if name not in track:
            continue
        stamps_all = np.asarray(track[name][0], dtype=np.int64)
        points_all = np.asarray(track[name][1])
        frame_of = ref_frame if name in poses else rig.sensor(name).frame_id
        for kind, removed_ns in kinds.items():
            sel = np.isin(stamps_all, np.asarray(removed_ns, dtype=np.int64))
            if not np.any(sel):
                continue
            rec.log(
                f"/review/outliers/{kind}/{name}",
                rr.Points3D(
                    points_all[sel],
                    colors=[REMOVED_RGB.get(kind, NO_DETECTION_RGB)],
                    radii=0.025,
                    labels=[f"{name}: removed by {kind}"],
                    show_labels=False,
                ),
                rr.AnyValues(source_stamp_ns=stamps_all[sel]),
                rr.CoordinateFrame(frame_of),
                static=True,
            )


def _level(line: str) -> str:
    low = line.lower()
    if low.startswith("error") or " error" in low:
        return "ERROR"
    if low.startswith("warn") or "warning" in low:
        return "WARN"
    return "INFO"


def _pose_error(est: NDArray[np.float64], gt: NDArray[np.float64]) -> tuple[float, float]:
    """(translation error m, rotation error deg) of ``est`` against ``gt``."""
    d = np.linalg.inv(gt) @ est
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(est[:3, 3] - gt[:3, 3])), float(np.degrees(np.arccos(cos)))


def _summary_markdown(review: ReviewData) -> str:
    rig = review.rig
    lines = [
        f"# ballcal review: rig `{rig.name}`",
        "",
        f"Reference sensor `{rig.reference}` (frame `{_ref_frame(rig)}`); "
        f"final method **{review.final_method}**.",
        "",
    ]
    gt = review.ground_truth or {}
    header = "| method | sensor | t_m | err vs GT (mm) | err vs GT (deg) |"
    lines += [header, "|---|---|---|---|---|"]
    for method, poses in review.calibrated.items():
        for name, m in poses.items():
            if name == rig.reference:
                continue
            t = ", ".join(f"{v:.4f}" for v in np.asarray(m)[:3, 3])
            if name in gt:
                et, er = _pose_error(np.asarray(m, np.float64), np.asarray(gt[name], np.float64))
                e_mm, e_deg = f"{et * 1000:.2f}", f"{er:.3f}"
            else:
                e_mm = e_deg = "-"
            lines.append(f"| {method} | {name} | [{t}] | {e_mm} | {e_deg} |")
    if review.removed:
        lines += ["", "## Removed points", ""]
        for name, kinds in review.removed.items():
            parts = ", ".join(f"{k}: {len(v)}" for k, v in kinds.items())
            lines.append(f"* {name}: {parts}")
    if review.decisions:
        lines += ["", "## Decisions", ""]
        lines += [f"* {d}" for d in review.decisions]
    return "\n".join(lines) + "\n"


def log_review(
    rec: rr.RecordingStream,
    review: ReviewData,
    *,
    frame_of_stamp: Mapping[str, Mapping[int, int]] | None = None,
) -> None:
    """Log a calibration result.

    Static: each sensor's frame at its ``final_method`` pose
    (``/calibration/<sensor>``, axes + frustum), every other method's pose
    (``/calibration/<method>/<sensor>``, frame ``<frame_id>_<method>``), the
    ground-truth pose in magenta (``/ground_truth/poses/<sensor>``, frame
    ``<frame_id>_ground_truth``, with its own frustum for a camera), a markdown
    summary (``/review/summary``) when ``review`` holds a calibration (a method other
    than the rig's ``nominal`` poses). Series (bulk, ``message_log_time`` = point stamp):
    e_i per sensor, method and stage (``/review/errors/<sensor>/<method>/<stage>``)
    and the removed points marked on them
    (``/review/errors/<sensor>/removed/<kind>``). Text log: one row per
    decision (``/review/log``, timeline ``decision``; also at the first point
    stamp on ``message_log_time`` and frame 0, so it shows on every timeline).
    ``frame_of_stamp`` (sensor -> source stamp -> frame index, see
    :func:`frames_by_stamp`) adds the ``frame`` timeline to the series.
    """
    import rerun as rr

    rig = review.rig
    known = set(rig.sensor_names)
    for method, poses in review.calibrated.items():
        for name in poses:
            if name not in known:
                raise ReplayError(
                    f"review: calibration {method!r} names sensor {name!r}, which rig "
                    f"{rig.name!r} does not have ({', '.join(rig.sensor_names)})"
                )
    if review.calibrated and review.final_method not in review.calibrated:
        raise ReplayError(
            f"review: final method {review.final_method!r} is not among the calibrated "
            f"methods ({', '.join(review.calibrated)})"
        )
    if review_is_empty(review):
        return
    ref = rig.sensor(rig.reference)
    ref_frame = ref.frame_id
    _log_root(rec, rig)
    _log_pinholes_from_rig(rec, rig)
    _axes(rec, f"/calibration/{rig.reference}/axes", ref_frame, 0.15, None, rig.reference)

    for method, poses in review.calibrated.items():
        final = method == review.final_method
        for name, matrix in poses.items():
            s = rig.sensor(name)
            m = _as_pose(matrix, f"review: {method} pose of sensor {name!r}")
            if name == rig.reference:
                continue
            child = s.frame_id if final else f"{s.frame_id}_{method}"
            entity = f"/calibration/{name}" if final else f"/calibration/{method}/{name}"
            _log_pose(rec, entity, ref_frame, child, m, method)
            if final:
                _axes(rec, f"{entity}/axes", child, 0.15, None, name)
            else:
                _axes(
                    rec,
                    f"{entity}/axes",
                    child,
                    0.08,
                    _METHOD_RGB.get(method, (127, 127, 127)),
                    f"{name} ({method})",
                )

    for name, matrix in (review.ground_truth or {}).items():
        if name not in known:
            raise ReplayError(
                f"review: ground truth names sensor {name!r}, which rig {rig.name!r} does not have"
            )
        s = rig.sensor(name)
        m = _as_pose(matrix, f"review: ground-truth pose of sensor {name!r}")
        if name == rig.reference and _is_identity(m):
            continue
        child = s.frame_id + GROUND_TRUTH_SUFFIX
        entity = f"/ground_truth/poses/{name}"
        _log_pose(rec, entity, ref_frame, child, m, "ground_truth")
        _axes(rec, f"{entity}/axes", child, 0.12, GROUND_TRUTH_RGB, f"{name} (GT)")
        if s.modality.is_lidar:
            continue
        _log_pinhole(
            rec,
            f"{entity}/camera",
            child,
            s.camera_matrix,
            s.width_px,
            s.height_px,
            colour=GROUND_TRUTH_RGB,
        )

    frames = frame_of_stamp or {}

    def indexes(sensor: str, stamps_ns: NDArray[np.int64]) -> list[Any]:
        cols = [rr.TimeColumn(LOG_TIME_TIMELINE, timestamp=stamps_ns.astype("datetime64[ns]"))]
        for table in (frames.get(sensor), frames.get(rig.reference)):
            if table and all(int(st) in table for st in stamps_ns.tolist()):
                seq = np.asarray([table[int(st)] for st in stamps_ns.tolist()], dtype=np.int64)
                cols.append(rr.TimeColumn(FRAME_TIMELINE, sequence=seq))
                break
        return cols

    first_ns: list[int] = []
    raw_lookup: dict[str, dict[int, float]] = {}
    for pe in review.point_errors:
        stamps = np.asarray(pe.stamps_ns, dtype=np.int64)
        errors = np.asarray(pe.errors, dtype=np.float64)
        if stamps.shape != errors.shape or stamps.ndim != 1:
            raise ReplayError(
                f"review: errors of {pe.sensor} {pe.method} {pe.stage}: stamps {stamps.shape} "
                f"and errors {errors.shape} differ"
            )
        if stamps.size == 0:
            continue
        order = np.argsort(stamps, kind="stable")
        entity = f"/review/errors/{pe.sensor}/{pe.method}/{pe.stage}"
        rec.log(
            entity,
            rr.SeriesLines(
                colors=[_series_rgb(pe.method, pe.stage)], names=[f"{pe.method} {pe.stage}"]
            ),
            static=True,
        )
        rec.send_columns(
            entity,
            indexes=indexes(pe.sensor, stamps[order]),
            columns=rr.Scalars.columns(scalars=errors[order]),
        )
        first_ns.append(int(stamps.min()))
        lookup = raw_lookup.setdefault(pe.sensor, {})
        if pe.stage == "raw" or not lookup:
            for st, e in zip(stamps.tolist(), errors.tolist(), strict=True):
                lookup.setdefault(int(st), float(e))

    for name, kinds in review.removed.items():
        lookup = raw_lookup.get(name, {})
        for kind, stamps_any in kinds.items():
            removed_ns = np.sort(np.asarray(stamps_any, dtype=np.int64))
            hit = [int(st) for st in removed_ns.tolist() if int(st) in lookup]
            if not hit:
                continue
            entity = f"/review/errors/{name}/removed/{kind}"
            rec.log(
                entity,
                rr.SeriesPoints(
                    colors=[REMOVED_RGB.get(kind, NO_DETECTION_RGB)],
                    markers=["Cross"],
                    marker_sizes=[6.0],
                    names=[f"removed by {kind}"],
                ),
                static=True,
            )
            rec.send_columns(
                entity,
                indexes=indexes(name, np.asarray(hit, dtype=np.int64)),
                columns=rr.Scalars.columns(scalars=np.asarray([lookup[h] for h in hit])),
            )

    if review.decisions:
        n = len(review.decisions)
        log_indexes = [
            rr.TimeColumn(DECISION_TIMELINE, sequence=np.arange(n)),
            rr.TimeColumn(FRAME_TIMELINE, sequence=np.zeros(n, dtype=np.int64)),
        ]
        if first_ns:
            log_indexes.append(
                rr.TimeColumn(
                    LOG_TIME_TIMELINE,
                    timestamp=np.full(n, min(first_ns), dtype=np.int64).astype("datetime64[ns]"),
                )
            )
        rec.send_columns(
            "/review/log",
            indexes=log_indexes,
            columns=rr.TextLog.columns(
                text=list(review.decisions), level=[_level(d) for d in review.decisions]
            ),
        )
    if has_calibration(review):
        rec.log(
            "/review/summary",
            rr.TextDocument(_summary_markdown(review), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )


def _default_recording_id(parts: Iterable[str]) -> str:
    return str(uuid.uuid5(uuid.NAMESPACE_URL, "ballcal:" + "|".join(parts)))


def write_review(
    rrd_path: Path,
    *,
    rig: Rig,
    capture_log: Path | None = None,
    centres_log: Path | None = None,
    review: ReviewData | None = None,
    max_frames: int | None = None,
    recording_id: str | None = None,
    stride: int = 1,
) -> None:
    """Write capture, centres and review into one ``.rrd`` with its blueprint
    (:func:`replay.blueprint.review_blueprint` of what these inputs hold).

    The centres are placed with the final method's poses when ``review`` has
    them. The file is written to a temporary name and renamed when complete.
    ``recording_id``: defaults to one derived from the input file names, so the
    same inputs give the same file.
    """
    rrd_path = Path(rrd_path)
    if not rrd_path.parent.is_dir():
        raise ReplayError(f"{rrd_path}: directory {rrd_path.parent} does not exist")
    for p in (capture_log, centres_log):
        if p is not None and not Path(p).is_file():
            raise ReplayError(f"{p}: no such log")
    rid = recording_id or _default_recording_id(
        [rig.name, *(Path(p).name for p in (capture_log, centres_log) if p is not None)]
    )
    rec = open_recording(APPLICATION_ID, rid)
    from ballcal.schemas.safeio import create_temp

    try:
        fd, tmp = create_temp(rrd_path)  # a new file of our own, never a planted one
    except OSError as exc:
        raise ReplayError(f"{rrd_path}: cannot write: {exc.strerror}") from exc
    os.close(fd)
    try:
        blueprint = review_blueprint(
            review_contents(
                rig,
                capture_log=capture_log,
                centres_log=centres_log,
                review=review,
                max_frames=max_frames,
            )
        )
        rec.save(tmp, default_blueprint=blueprint)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        stream_review(
            rec,
            rig=rig,
            capture_log=capture_log,
            centres_log=centres_log,
            review=review,
            max_frames=max_frames,
            stride=stride,
        )
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    rec.disconnect()
    tmp.replace(rrd_path)


def frames_by_stamp(centres_log: Path, rig: Rig) -> dict[str, dict[int, int]]:
    """Sensor -> source stamp (ns) -> frame index, from a centres log's observations."""
    from ballcal.schemas import open_log

    log = open_log(centres_log)
    by_topic = {t: s for t, s in _sensor_of_topic(rig).items() if t in log.topics()}
    out: dict[str, dict[int, int]] = {}
    for m in log.messages(topics=list(by_topic)):
        stamp_ns = int(m.message.source_stamp_ns) or m.log_time_ns
        out.setdefault(by_topic[m.topic].name, {})[stamp_ns] = int(m.message.frame_index)
    return out


def stream_review(
    rec: rr.RecordingStream,
    *,
    rig: Rig,
    capture_log: Path | None = None,
    centres_log: Path | None = None,
    review: ReviewData | None = None,
    max_frames: int | None = None,
    stride: int = 1,
) -> None:
    """Log everything given to an already connected stream (file, viewer or server)."""
    poses = None
    removed = None
    if review is not None:
        poses = dict(review.calibrated.get(review.final_method, {}))
        if poses:
            poses.setdefault(rig.reference, np.eye(4))
        removed = review.removed
    if capture_log is not None:
        log_capture(rec, Path(capture_log), rig, max_frames=max_frames, stride=stride)
    if centres_log is not None:
        log_centres(rec, Path(centres_log), rig, poses, removed=removed, max_frames=max_frames)
    if review is not None:
        frames = frames_by_stamp(Path(centres_log), rig) if centres_log is not None else None
        log_review(rec, review, frame_of_stamp=frames)
