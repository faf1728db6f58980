"""Centre logs ↔ the calibration engine's pure data types.

``load_centres(path)`` reads the detection stage's ``ballcal.BallObservation``
messages (``detected == True`` only) into one :class:`calibrate.CentreTrack`
per sensor; ``calibration_message(result)`` builds the ``ballcal.Calibration``
message stored in calibration logs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ballcal.calibrate import CentreTrack, RigCalibration
from ballcal.replay.errors import ReplayError
from ballcal.schemas.errors import SchemaError

BALL_SCHEMA = "ballcal.BallObservation"


def detect_summary(log: Any) -> dict[str, Any]:
    """The detection summary a centres log records (``DetectSummary.to_dict``), or {} when
    it has none (or an unreadable one)."""
    import json

    from ballcal.detect.log import SUMMARY_METADATA

    raw = log.metadata.get(SUMMARY_METADATA, {}).get("summary_json", "")
    try:
        doc = json.loads(raw) if raw else {}
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}


def centres_input_warnings(path: str | Path) -> list[str]:
    """Warnings a calibration from this centres log must carry about its inputs: the capture
    log it was detected from was truncated (recorded by the detection stage), or the centres
    log itself is. Each line says what was recovered and how much was lost."""
    from ballcal.schemas import open_log

    log = open_log(path)
    out: list[str] = []
    upstream = str(detect_summary(log).get("input_warning", ""))
    if upstream:
        what = "truncated" if "truncated" in upstream else "damaged"
        out.append(
            f"calibrated from a {what} capture log (the detections cover only what was "
            f"recovered): {upstream}"
        )
    if log.recovery is not None:
        out.append(f"calibrated from a truncated centres log: {log.recovery.describe(Path(path))}")
    return out


def load_centres(
    path: str | Path,
    *,
    progress: Callable[[int, int | None], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> dict[str, CentreTrack]:
    """Per-sensor tracks of detected ball centres from a centres log, in the rig's sensor order.

    Sensors of the rig with no detection get no track. Raises ``SchemaError``
    for a log of another kind or with malformed observations, and
    ``ReplayError`` when the log has no detected observation at all.
    ``progress(done, total)`` is called as messages are read.

    A damaged chunk (bad CRC or compression) is skipped and ``warn`` is told what was
    lost. A track carries covariances only if every one of its detections has one
    (calibration weights a pair by them). When some do and some do not, the
    track is loaded without covariances and ``warn`` is told how many lacked
    one, naming the sensor — the sensor is then calibrated unweighted.
    """
    from ballcal.schemas import open_log

    log = open_log(path)
    if log.kind not in ("centres", ""):
        raise SchemaError(
            f"{path}: a {log.kind!r} log; expected a centres log (kind 'centres') — "
            "run `ballcal detect` on it first"
        )
    rig = log.require_rig()
    topic_of = {s.topics.ball: s.name for s in rig.sensors}
    present = log.topics()
    wanted = [t for t in topic_of if t in present]
    if not wanted:
        raise ReplayError(
            f"{path}: no ball-observation topics ({', '.join(topic_of)}); "
            f"the log has {', '.join(sorted(present)) or 'no topics'}"
        )
    for t in wanted:
        if present[t].schema_name != BALL_SCHEMA:
            raise SchemaError(
                f"{path}: topic {t} carries {present[t].schema_name}, expected {BALL_SCHEMA}"
            )
    total = sum(present[t].message_count for t in wanted)
    rows: dict[str, dict[str, list[Any]]] = {
        topic_of[t]: {"stamp": [], "centre": [], "cov": [], "frame": [], "alt": [], "alt_cov": []}
        for t in wanted
    }
    missing_cov: dict[str, int] = {name: 0 for name in rows}
    done = 0
    for msg in log.messages(topics=wanted):
        done += 1
        if progress is not None and done % 500 == 0:
            progress(done, total)
        obs = msg.message
        if not obs.detected:
            continue
        name = topic_of[msg.topic]
        if len(obs.centre_m) != 3:
            raise SchemaError(
                f"{path}: {msg.topic} frame {obs.frame_index}: centre_m has "
                f"{len(obs.centre_m)} values, expected 3"
            )
        r = rows[name]
        r["stamp"].append(int(obs.source_stamp_ns))
        r["centre"].append(list(obs.centre_m))
        r["frame"].append(int(obs.frame_index))
        if len(obs.alt_centre_m) == 3 and len(obs.alt_covariance_m2) == 9:  # 2D LiDAR
            r["alt"].append(list(obs.alt_centre_m))
            r["alt_cov"].append(list(obs.alt_covariance_m2))
        if len(obs.covariance_m2) == 9:
            r["cov"].append(list(obs.covariance_m2))
        else:
            missing_cov[name] += 1
    if progress is not None:
        progress(done, total)
    tracks: dict[str, CentreTrack] = {}
    for name, r in rows.items():
        if not r["stamp"]:
            continue
        n = len(r["stamp"])
        has_cov = missing_cov[name] == 0
        if 0 < missing_cov[name] < n and warn is not None:
            warn(
                f"{path}: {name}: {missing_cov[name]} of {n} detections carry no covariance; "
                f"{name} is calibrated without per-point weights"
            )
        tracks[name] = CentreTrack(
            sensor=name,
            stamps_ns=np.array(r["stamp"], dtype=np.int64),
            centres_m=np.array(r["centre"], dtype=np.float64).reshape(n, 3),
            covariances_m2=(
                np.array(r["cov"], dtype=np.float64).reshape(n, 3, 3) if has_cov else None
            ),
            frame_index=np.array(r["frame"], dtype=np.int64),
            # both hemisphere hypotheses of a 2D LiDAR (every detection has them)
            alt_centres_m=(
                np.array(r["alt"], dtype=np.float64).reshape(n, 3)
                if len(r["alt"]) == n and has_cov
                else None
            ),
            alt_covariances_m2=(
                np.array(r["alt_cov"], dtype=np.float64).reshape(n, 3, 3)
                if len(r["alt"]) == n and has_cov
                else None
            ),
        )
    if warn is not None:
        for line in log.damage:  # chunks skipped while reading: their detections are lost
            warn(line)
    if not tracks:
        raise ReplayError(
            f"{path}: no detected ball observations on {', '.join(wanted)} "
            f"({total} messages, none with detected = true)"
        )
    return tracks


def calibration_message(
    result: RigCalibration,
    *,
    source_log: str = "",
    parameters_json: str = "",
    stamp_ns: int | None = None,
) -> Any:
    """The ``ballcal.Calibration`` message of a result (one ``SensorCalibration`` per sensor)."""
    import json

    from ballcal.calibrate.transforms import quat_xyzw_from_matrix
    from ballcal.schemas.gen import ballcal_pb2 as pb

    msg = pb.Calibration()
    msg.stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
    msg.reference = result.reference
    msg.source_log = source_log
    msg.parameters_json = parameters_json or json.dumps(result.parameters, sort_keys=True)
    for s in result.sensors.values():
        m = s.final
        sc = msg.sensors.add()
        sc.parent_frame = s.parent_frame
        sc.child_frame = s.child_frame
        sc.parent_from_child.extend(float(v) for v in m.reshape(-1))
        sc.t_m.extend(float(v) for v in m[:3, 3])
        sc.quat_xyzw.extend(float(v) for v in quat_xyzw_from_matrix(m[:3, :3]))
        sc.method = s.method
        sc.points_used = s.points_used.get(s.method, 0)
        stats = s.residuals.get(s.method)
        if stats is not None:
            sc.residual_mean = stats.mean_rel
            sc.residual_std = stats.std_rel
            sc.residual_rms_m = stats.rms_m
    return msg
