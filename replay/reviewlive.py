"""The live capture's data in the review recording: how coverage and readiness grew.

A capture made with ``--live`` holds, per live update, ``/live/status`` (the status as
JSON, :meth:`replay.live.LiveStatus.to_dict`) and ``/<sensor>/live_coverage`` (each
camera's coverage map, ``foxglove.RawImage`` mono8). :func:`log_live` logs them on the
``message_log_time`` timeline (the update's stamp) under ``/live``; :func:`live_contents`
says which of those entities a log gives (for the blueprint). ``rerun`` is imported inside
the functions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.errors import ReplayError
from ballcal.replay.live import (
    LIVE_STATUS_TOPIC,
    LiveStatus,
    PairLink,
    SensorReadiness,
    coverage_topic,
)
from ballcal.schemas.errors import SchemaError
from ballcal.schemas.rig import Rig

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr

LOG_TIME_TIMELINE = "message_log_time"
LIVE_ROOT = "/live"
LIVE_SERIES = {
    "sigma_mm": "pose 1σ, translation (mm)",
    "sigma_deg": "pose 1σ, rotation (°)",
    "detections": "detections",
    "ready": "ready (1) / not (0)",
}
"""Scalar series under ``/live/<name>/<sensor>``, with their panel names."""


def coverage_entity(sensor: str) -> str:
    """The review entity of a sensor's live coverage map."""
    return f"{LIVE_ROOT}/coverage/{sensor}"


def series_entity(name: str, sensor: str) -> str:
    """The review entity of one live scalar series (``name`` in :data:`LIVE_SERIES`)."""
    return f"{LIVE_ROOT}/{name}/{sensor}"


@dataclass(frozen=True)
class LiveContents:
    """What :func:`log_live` records: ``coverage``: sensors with coverage maps;
    ``status``: any live status (readiness text, update log, ``detections`` and ``ready``
    series); ``series``: the scalar series names with at least one value."""

    coverage: frozenset[str] = frozenset()
    status: bool = False
    series: frozenset[str] = frozenset()

    @property
    def empty(self) -> bool:
        return not (self.coverage or self.status)


def status_from_dict(doc: dict[str, Any]) -> LiveStatus:
    """A :class:`LiveStatus` from its JSON form (:meth:`LiveStatus.to_dict`); a
    ``ReplayError`` naming the missing or malformed field otherwise."""
    try:
        sensors = {
            name: SensorReadiness(
                sensor=str(s["sensor"]),
                ready=bool(s["ready"]),
                detections=int(s["detections"]),
                span=(float(s["span"][0]), float(s["span"][1])),
                thirds=(
                    (int(s["thirds"][0][0]), int(s["thirds"][0][1]), int(s["thirds"][0][2])),
                    (int(s["thirds"][1][0]), int(s["thirds"][1][1]), int(s["thirds"][1][2])),
                ),
                t_sigma_mm=None if s["t_sigma_mm"] is None else float(s["t_sigma_mm"]),
                rot_sigma_deg=None if s["rot_sigma_deg"] is None else float(s["rot_sigma_deg"]),
                clock_offset_ms=(
                    None if s["clock_offset_ms"] is None else float(s["clock_offset_ms"])
                ),
                reasons=tuple(str(r) for r in s["reasons"]),
                hints=tuple(str(h) for h in s.get("hints", [])),
            )
            for name, s in doc["sensors"].items()
        }
        pairs = [
            PairLink(
                a=str(p["a"]),
                b=str(p["b"]),
                shared=int(p["shared"]),
                spread_m=(
                    float(p["spread_m"][0]),
                    float(p["spread_m"][1]),
                    float(p["spread_m"][2]),
                ),
                conditioning=float(p["conditioning"]),
            )
            for p in doc.get("pairs", [])
        ]
        return LiveStatus(
            stamp_ns=int(doc["stamp_ns"]),
            frame=int(doc["frame"]),
            frames_seen=int(doc["frames_seen"]),
            solved_at_frame=int(doc["solved_at_frame"]),
            sensors=sensors,
            pairs=pairs,
            calibration_error=str(doc.get("calibration_error", "")),
            target_mm=float(doc.get("target_mm", 2.0)),
            target_deg=float(doc.get("target_deg", 0.05)),
        )
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise ReplayError(f"{LIVE_STATUS_TOPIC}: malformed status ({exc!r})") from exc


def _statuses(log: Any, max_frames: int | None) -> list[tuple[int, LiveStatus]]:
    """(log time ns, status) of every live status with ``frame < max_frames``."""
    out = []
    for m in log.messages(topics=[LIVE_STATUS_TOPIC]):
        try:
            doc = json.loads(m.message.message)
        except (json.JSONDecodeError, AttributeError) as exc:
            raise ReplayError(f"{LIVE_STATUS_TOPIC}: not JSON at {m.log_time_ns} ns") from exc
        status = status_from_dict(doc)
        if max_frames is None or status.frame < max_frames:
            out.append((int(m.log_time_ns), status))
    return out


def _series_values(status: LiveStatus) -> dict[str, dict[str, float]]:
    """Series name -> sensor -> value of one status (sigma only once calibrated)."""
    out: dict[str, dict[str, float]] = {name: {} for name in LIVE_SERIES}
    for name, s in status.sensors.items():
        out["detections"][name] = float(s.detections)
        out["ready"][name] = 1.0 if s.ready else 0.0
        if s.t_sigma_mm is not None:
            out["sigma_mm"][name] = s.t_sigma_mm
        if s.rot_sigma_deg is not None:
            out["sigma_deg"][name] = s.rot_sigma_deg
    return out


def live_contents(capture_log: Path, rig: Rig, max_frames: int | None = None) -> LiveContents:
    """What :func:`log_live` records from ``capture_log`` (reads the statuses' JSON,
    not the maps)."""
    from ballcal.schemas import open_log

    log = open_log(capture_log)
    present = log.topics()
    coverage = {
        s.name
        for s in rig.sensors
        if present.get(coverage_topic(s)) is not None
        and int(present[coverage_topic(s)].message_count) > 0
    }
    statuses = _statuses(log, max_frames) if LIVE_STATUS_TOPIC in present else []
    if max_frames is not None and not statuses:
        coverage = set()  # no update below max_frames: no map either (as log_live)
    series = {name for _, st in statuses for name, values in _series_values(st).items() if values}
    return LiveContents(
        coverage=frozenset(coverage), status=bool(statuses), series=frozenset(series)
    )


def coverage_heat(coverage: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """(rows, cols, 3) RGB of a coverage map (the live view's colours): unseen cells dark
    red (90, 0, 0); a seen cell of value v (64..255) red 255 - v // 2, green v."""
    cov = np.asarray(coverage, dtype=np.uint8)
    heat = np.zeros((*cov.shape, 3), dtype=np.uint8)
    heat[..., 0] = np.where(cov > 0, 255 - cov // 2, 90)
    heat[..., 1] = cov
    return heat


def log_live(
    rec: rr.RecordingStream, capture_log: Path, rig: Rig, *, max_frames: int | None = None
) -> None:
    """Log a capture log's live topics, on ``message_log_time`` (the update's stamp).

    ``/live/coverage/<s>``: each coverage map as an RGB ``Image`` (:func:`coverage_heat`;
    the mono8 map itself rides along as the ``coverage`` component, one value per cell).
    ``/live/readiness``: the live view's readiness table (markdown) at each update.
    ``/live/log``: the update's status line (INFO when every sensor is ready, else WARN),
    and at the first update where a sensor turns ready, ``<s> ready at frame N``; at the
    first all-ready update, ``EVERY SENSOR READY at frame N``. Scalar series
    ``/live/<series>/<s>`` (:data:`LIVE_SERIES`): pose 1σ (mm, degrees; from the first
    quick calibration on), detections, ready. ``max_frames``: updates with ``frame`` below
    it (maps: those stamped no later than the last such update; ``frame`` counts frames
    of the rig's fastest camera, as the live status line does). A map that does not
    decode as mono8 is skipped with a WARN on ``/capture/log``; a status that is not the
    live status JSON is a ``ReplayError``. A log without live topics logs nothing.
    """
    import rerun as rr

    from ballcal.replay.livetap import readiness_markdown
    from ballcal.schemas import open_log
    from ballcal.schemas.messages import decode_image

    log = open_log(capture_log)
    present = log.topics()
    by_topic = {coverage_topic(s): s for s in rig.sensors if coverage_topic(s) in present}
    statuses = _statuses(log, max_frames) if LIVE_STATUS_TOPIC in present else []
    if not by_topic and not statuses:
        return
    last_ns = statuses[-1][0] if statuses else None
    if max_frames is not None and last_ns is None:
        return  # no update below max_frames: no map either
    rec.reset_time()
    for m in log.messages(topics=list(by_topic)):
        if last_ns is not None and max_frames is not None and m.log_time_ns > last_ns:
            continue
        s = by_topic[m.topic]
        rec.set_time(LOG_TIME_TIMELINE, timestamp=np.datetime64(m.log_time_ns, "ns"))
        try:
            cov = decode_image(m.message)
        except SchemaError as exc:  # one bad map must not hide the rest
            rec.log("/capture/log", rr.TextLog(f"{s.name} live coverage: {exc}", level="WARN"))
            continue
        if cov.dtype != np.uint8 or cov.ndim != 2:
            what = f"not a mono8 map ({cov.dtype}, shape {cov.shape}); skipped"
            rec.log("/capture/log", rr.TextLog(f"{s.name} live coverage: {what}", level="WARN"))
            continue
        rec.log(
            coverage_entity(s.name),
            rr.Image(coverage_heat(cov)),
            rr.AnyValues(coverage=cov.ravel().astype(np.uint8)),
        )
    ready_seen: set[str] = set()
    all_ready_seen = False
    columns: dict[tuple[str, str], tuple[list[int], list[float]]] = {}
    for t_ns, status in statuses:
        rec.set_time(LOG_TIME_TIMELINE, timestamp=np.datetime64(t_ns, "ns"))
        rec.log(
            f"{LIVE_ROOT}/readiness",
            rr.TextDocument(readiness_markdown(status), media_type="text/markdown"),
        )
        rec.log(
            f"{LIVE_ROOT}/log",
            rr.TextLog(status.line(), level="INFO" if status.all_ready else "WARN"),
        )
        for name, verdict in status.sensors.items():
            if verdict.ready and name not in ready_seen:
                ready_seen.add(name)
                rec.log(
                    f"{LIVE_ROOT}/log",
                    rr.TextLog(f"{name} ready at frame {status.frame}", level="INFO"),
                )
        if status.all_ready and not all_ready_seen:
            all_ready_seen = True
            rec.log(
                f"{LIVE_ROOT}/log",
                rr.TextLog(f"EVERY SENSOR READY at frame {status.frame}", level="INFO"),
            )
        for series, values in _series_values(status).items():
            for name, v in values.items():
                times, vals = columns.setdefault((series, name), ([], []))
                times.append(t_ns)
                vals.append(v)
    for (series, name), (times, vals) in columns.items():
        rec.send_columns(
            series_entity(series, name),
            indexes=[
                rr.TimeColumn(LOG_TIME_TIMELINE, timestamp=np.asarray(times, "datetime64[ns]"))
            ],
            columns=rr.Scalars.columns(scalars=np.asarray(vals, dtype=np.float64)),
        )
    rec.reset_time()
