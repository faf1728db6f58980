"""The review recording's layout: one blueprint builder for every command that writes one.

``ballcal run --rrd``, ``ballcal replay`` (``--rrd``, ``--spawn``, ``--serve-web``),
``ballcal detect --rrd`` and ``ballcal demo`` all describe what their recording holds as
:class:`ReviewContents` (:func:`review_contents` reads it off the inputs) and lay it out
with :func:`review_blueprint`. A panel is made only for data the recording holds: a rig
without depth has no depth panel, a review without a calibration no error or summary
panel, a camera-only rig no LiDAR panel. Entity paths are those of ``replay.review``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ballcal.schemas.rig import Modality, Rig, SensorSpec
from ballcal.schemas.topics import GROUND_TRUTH_BALL, image_plane_frame

if TYPE_CHECKING:  # pragma: no cover
    from ballcal.replay.review import ReviewData

NOMINAL_METHOD = "nominal"
"""The method name of the rig's nominal poses (a review without a calibration)."""

LOG_TIME_TIMELINE = "message_log_time"


@dataclass(frozen=True)
class ReviewContents:
    """What a review recording holds, per sensor (names) and per stage.

    ``data``: sensors whose images, depth images, point clouds (``lidar3d``) or scans
    (``lidar2d``) are logged; ``observed``: sensors with at least one observation from
    the detect stage (a detection or a miss with its reason); ``detected``: sensors with
    at least one detected 3D centre (a ball track); ``errors``: sensors with per-point
    error series (calibrate stage); ``ball_truth``: the simulator's ball positions;
    ``poses``: sensor frames placed at calibrated, nominal or ground-truth poses;
    ``decisions``: a text log of decisions and warnings; ``summary``: a calibration
    summary (a calibration was given, not only the rig's nominal poses).
    """

    rig: Rig
    data: frozenset[str] = frozenset()
    observed: frozenset[str] = frozenset()
    detected: frozenset[str] = frozenset()
    errors: frozenset[str] = frozenset()
    ball_truth: bool = False
    poses: bool = False
    decisions: bool = False
    summary: bool = False

    @property
    def empty(self) -> bool:
        """True when nothing but the blueprint would be recorded."""
        return not (self.data or self.observed or self.ball_truth or self.poses or self.errors)

    def sensors(self) -> list[SensorSpec]:
        """The rig's sensors with data or observations, in rig order."""
        return [s for s in self.rig.sensors if s.name in self.data | self.observed]


def _topic_counts(path: Path) -> dict[str, int]:
    from ballcal.schemas import open_log

    return {t: int(info.message_count) for t, info in open_log(path).topics().items()}


def _observations(centres_log: Path, rig: Rig, max_frames: int | None) -> tuple[set[str], set[str]]:
    """(observed, detected) sensor names of a centres log, frames ``< max_frames``."""
    import numpy as np

    from ballcal.schemas import open_log

    log = open_log(centres_log)
    present = log.topics()
    by_topic = {s.topics.ball: s.name for s in rig.sensors if s.topics.ball in present}
    observed: set[str] = set()
    detected: set[str] = set()
    for m in log.messages(topics=list(by_topic)):
        obs = m.message
        if max_frames is not None and int(obs.frame_index) >= max_frames:
            continue
        name = by_topic[m.topic]
        observed.add(name)
        if obs.detected and len(obs.centre_m) == 3 and np.all(np.isfinite(obs.centre_m)):
            detected.add(name)
    return observed, detected


def review_contents(
    rig: Rig,
    *,
    capture_log: Path | None = None,
    centres_log: Path | None = None,
    review: ReviewData | None = None,
    max_frames: int | None = None,
) -> ReviewContents:
    """What ``replay.review.stream_review`` records from these inputs.

    Reads the capture log's topic counts and the centres log's observations (not the
    images); ``max_frames`` as given to ``stream_review``.
    """
    data: set[str] = set()
    ball_truth = False
    if capture_log is not None:
        counts = _topic_counts(Path(capture_log))
        data = {s.name for s in rig.sensors if counts.get(s.topics.image, 0) > 0}
        ball_truth = counts.get(GROUND_TRUTH_BALL, 0) > 0
    observed: set[str] = set()
    detected: set[str] = set()
    if centres_log is not None:
        observed, detected = _observations(Path(centres_log), rig, max_frames)
    errors: set[str] = set()
    poses = decisions = summary = False
    if review is not None and not review_is_empty(review):
        errors = {pe.sensor for pe in review.point_errors if len(pe.stamps_ns)}
        poses = True  # the reference frame's axes at least
        decisions = bool(review.decisions)
        summary = has_calibration(review)
    return ReviewContents(
        rig=rig,
        data=frozenset(data),
        observed=frozenset(observed),
        detected=frozenset(detected),
        errors=frozenset(errors),
        ball_truth=ball_truth,
        poses=poses,
        decisions=decisions,
        summary=summary,
    )


def review_is_empty(review: ReviewData) -> bool:
    """True when ``log_review`` logs nothing for ``review``."""
    return (
        not review.calibrated
        and not review.ground_truth
        and not review.point_errors
        and not review.decisions
        and not any(len(v) for kinds in review.removed.values() for v in kinds.values())
    )


def has_calibration(review: ReviewData) -> bool:
    """True when ``review`` holds a calibration (any method but the nominal poses)."""
    return any(m != NOMINAL_METHOD and poses for m, poses in review.calibrated.items())


def _camera_view(s: SensorSpec, c: ReviewContents) -> Any:
    import rerun.blueprint as rrb

    contents = []
    if s.name in c.data:
        contents.append(f"+ {s.topics.image}")
    if s.name in c.observed:
        contents.append(f"+ {s.topics.ball}/**")
    return rrb.Spatial2DView(
        origin=s.topics.image if s.name in c.data else s.topics.ball,
        contents=contents,
        name=f"{s.name} ({s.modality.value})",
        spatial_information=rrb.SpatialInformation(target_frame=image_plane_frame(s.frame_id)),
    )


def _lidar_view(s: SensorSpec, c: ReviewContents) -> Any:
    import rerun.blueprint as rrb

    contents = []
    if s.name in c.data:
        contents.append(f"+ {s.topics.image}")
    if s.name in c.observed:
        contents.append(f"+ {s.topics.ball}/**")
    if s.name in c.detected:
        contents.append(f"+ /centres_3d/{s.name}/**")
    what = "points" if s.modality is Modality.LIDAR3D else "scan"
    return rrb.Spatial3DView(
        origin=s.topics.image if s.name in c.data else s.topics.ball,
        contents=contents,
        name=f"{s.name} ({s.modality.value} {what}, fitted ball)",
        spatial_information=rrb.SpatialInformation(target_frame=s.frame_id, show_axes=True),
    )


def review_blueprint(contents: ReviewContents) -> Any:
    """The review layout (a ``rerun.blueprint.Blueprint``) for what ``contents`` holds.

    Left: the 3D view in the reference frame (every 3D entity: sensor frames, centres,
    point clouds, fitted spheres, ground truth) over a grid with one panel per sensor
    with data or observations: a 2D view per camera (its image and detection overlays,
    in ``F_image_plane``) and a 3D view per LiDAR (its points or scan, fitted spheres,
    misses labelled with their reason and its ball track, in its own frame ``F``).
    Right: tabs of e_i per sensor with error series and the detection confidence (when
    observed), over tabs of the decisions log and the calibration summary (when
    present). The time panel starts on ``message_log_time``. A recording of nothing
    has no panel.
    """
    import rerun.blueprint as rrb

    time_panel = rrb.TimePanel(timeline=LOG_TIME_TIMELINE)
    if contents.empty:
        return rrb.Blueprint(time_panel, collapse_panels=False)
    rig = contents.rig
    ref_frame = rig.sensor(rig.reference).frame_id
    left: list[Any] = [
        rrb.Spatial3DView(
            origin="/",
            name=f"3D (reference frame {ref_frame})",
            spatial_information=rrb.SpatialInformation(target_frame=ref_frame, show_axes=True),
        )
    ]
    per_sensor = [
        _camera_view(s, contents) if s.modality.is_camera else _lidar_view(s, contents)
        for s in contents.sensors()
    ]
    if per_sensor:
        left.append(rrb.Grid(*per_sensor))
    series: list[Any] = [
        rrb.TimeSeriesView(origin=f"/review/errors/{s.name}", name=f"e_i {s.name}")
        for s in rig.sensors
        if s.name in contents.errors
    ]
    if contents.observed:
        series.append(rrb.TimeSeriesView(origin="/confidence", name="detection confidence"))
    text: list[Any] = []
    if contents.decisions:
        text.append(rrb.TextLogView(origin="/review/log", name="decisions"))
    if contents.summary:
        text.append(rrb.TextDocumentView(origin="/review/summary", name="summary"))
    right = [rrb.Tabs(*group) for group in (series, text) if group]
    main = _stack(rrb.Vertical, left, [3, 2])
    if right:
        main = rrb.Horizontal(main, _stack(rrb.Vertical, right, [3, 2]), column_shares=[3, 2])
    return rrb.Blueprint(main, time_panel, collapse_panels=False)


def _stack(kind: Any, parts: list[Any], shares: list[int]) -> Any:
    return parts[0] if len(parts) == 1 else kind(*parts, row_shares=shares)
