"""Calibration files of the pipeline: write YAML + JSON + calibration log, read them back."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.errors import ReplayError
from ballcal.schemas.errors import BallcalError

Matrix = npt.NDArray[np.float64]


def _write_atomic(path: Path, text: str) -> None:
    from ballcal.schemas.safeio import write_text_atomic

    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise ReplayError(f"{path}: cannot write calibration: {exc.strerror}") from exc


def capture_start_ns(log_path: Path) -> int:
    """Log time (ns) of the first message of a capture or centres log: the capture's start,
    the stamp of a calibration's ``/calibration`` and ``/tf_static`` (0 for an empty log)."""
    from ballcal.schemas import open_log

    try:
        log = open_log(log_path)
        return next((m.log_time_ns for m in log.messages() if m.log_time_ns > 0), 0)
    except (OSError, BallcalError):
        return 0


def estimates_of(calib: Any) -> dict[str, dict[str, Matrix]]:
    """method -> sensor -> ``ref_from_sensor`` (4, 4) of a ``calibrate.RigCalibration``."""
    out: dict[str, dict[str, Matrix]] = {}
    for name, s in calib.sensors.items():
        for method, matrix in s.ref_from_sensor.items():
            out.setdefault(method, {calib.reference: np.eye(4)})[name] = np.asarray(matrix)
    return out


def write_calibration_files(
    calib: Any,
    rig: Any,
    yaml_path: Path,
    json_path: Path,
    *,
    source_log: Path,
    params: Mapping[str, Any],
    log_path: Path | None = None,
    provenance: Mapping[str, str] | None = None,
) -> dict[str, dict[str, Matrix]]:
    """Write ``calib`` as YAML, JSON (with every method's poses) and, if given, an MCAP log
    whose ``/calibration`` and ``/tf_static`` are stamped at the capture's start
    (:func:`capture_start_ns` of ``source_log``).

    ``provenance``: stored as the JSON's ``provenance`` (the pipeline's stage key and the
    digest of the centres log it was calibrated from, checked before reuse).

    Returns method -> sensor -> ``ref_from_sensor``.
    """
    from ballcal.calibrate.output import calibration_document, to_yaml

    estimates = estimates_of(calib)
    _write_atomic(yaml_path, to_yaml(calib, source=str(source_log)))
    doc = calibration_document(calib, source=str(source_log))
    doc["final_method"] = calib.method
    doc["pipeline_parameters"] = dict(params)
    if provenance is not None:
        doc["provenance"] = dict(provenance)
    _write_atomic(json_path, json.dumps(doc, indent=2) + "\n")
    if log_path is not None:
        from ballcal.replay.centres import calibration_message
        from ballcal.schemas import LogWriter, Pose, frame_transforms, topics

        stamp_ns = capture_start_ns(source_log)
        msg = calibration_message(calib, source_log=str(source_log), stamp_ns=stamp_ns)
        tf = frame_transforms(
            [
                (s.parent_frame, s.child_frame, Pose.from_matrix(s.final))
                for s in calib.sensors.values()
            ],
            stamp_ns,
        )
        with LogWriter(
            log_path, rig, kind="calibration", extra={"source_log": str(source_log)}, atomic=True
        ) as w:
            w.write(topics.CALIBRATION, msg, stamp_ns)
            w.write(topics.TF_STATIC, tf, stamp_ns)
    return estimates


def _matrix(node: Any, where: str) -> Matrix:
    if node is None:
        raise ReplayError(f"{where}: expected a 4x4 matrix")
    try:
        m = np.asarray(node, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"{where}: expected a 4x4 matrix of numbers") from exc
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ReplayError(f"{where}: expected a finite 4x4 matrix, got shape {m.shape}")
    return m


def load_calibration_estimates(path: Path) -> dict[str, dict[str, Matrix]]:
    """method -> sensor -> ``ref_from_sensor`` from a ballcal calibration file."""
    return load_calibration(path)[1]


def _from_calibration_log(path: Path) -> tuple[str, dict[str, dict[str, Matrix]]]:
    from ballcal.schemas import open_log, topics

    log = open_log(path)
    for m in log.messages(topics=[topics.CALIBRATION]):
        cal = m.message
        out: dict[str, dict[str, Matrix]] = {"final": {cal.reference: np.eye(4)}}
        rig = log.rig
        frame_to_name = {s.frame_id: s.name for s in rig.sensors} if rig is not None else {}
        for i, sc in enumerate(cal.sensors):
            name = frame_to_name.get(sc.child_frame, sc.child_frame)
            matrix = _matrix(
                np.reshape(list(sc.parent_from_child), (-1,)).reshape(4, 4)
                if len(sc.parent_from_child) == 16
                else None,
                f"{path}: /calibration sensors[{i}].parent_from_child",
            )
            out["final"][name] = matrix
            out.setdefault(sc.method, {cal.reference: np.eye(4)})[name] = matrix
        return str(cal.reference), out
    raise ReplayError(f"{path}: no {topics.CALIBRATION} message in this log")


def unreliable_sensors(path: Path) -> dict[str, str]:
    """sensor -> reason, for the sensors a calibration YAML/JSON marks ``unreliable``
    (none for an MCAP calibration log, whose message carries no status). Call after
    :func:`load_calibration` has validated the file."""
    import yaml

    if path.suffix == ".mcap":
        return {}
    text = path.read_text(encoding="utf-8")
    doc = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    return {
        str(s["sensor"]): str(s.get("unreliable_reason") or "unreliable")
        for s in doc.get("sensors", [])
        if isinstance(s, dict) and s.get("status") == "unreliable" and "sensor" in s
    }


def load_calibration(path: Path) -> tuple[str, dict[str, dict[str, Matrix]]]:
    """(reference sensor, method -> sensor -> ``ref_from_sensor``) of a calibration file.

    Reads the YAML or JSON written by ``ballcal calibrate`` / ``ballcal run``, or an MCAP
    calibration log (``/calibration``). The final method's poses are also listed under
    the key ``final``.
    """
    import yaml

    if path.suffix == ".mcap":
        return _from_calibration_log(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ReplayError(f"{path}: calibration file not found") from exc
    except UnicodeDecodeError as exc:
        raise ReplayError(f"{path}: not a calibration YAML/JSON file (not UTF-8 text)") from exc
    try:
        doc = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as exc:
        raise ReplayError(f"{path}: not a valid calibration file: {exc}") from exc
    if not isinstance(doc, dict) or "sensors" not in doc or "reference" not in doc:
        raise ReplayError(
            f"{path}: not a ballcal calibration (expected keys 'reference' and 'sensors')"
        )
    reference = str(doc["reference"])
    out: dict[str, dict[str, Matrix]] = {}
    sensors = doc["sensors"]
    if not isinstance(sensors, list):
        raise ReplayError(f"{path}: sensors: expected a list")
    for i, entry in enumerate(sensors):
        where = f"{path}: sensors[{i}]"
        if not isinstance(entry, dict) or "sensor" not in entry or "parent_from_child" not in entry:
            raise ReplayError(f"{where}: expected 'sensor' and 'parent_from_child'")
        name = str(entry["sensor"])
        out.setdefault("final", {reference: np.eye(4)})[name] = _matrix(
            entry["parent_from_child"], f"{where}.parent_from_child"
        )
        for method, fields in (entry.get("methods") or {}).items():
            m = _matrix(fields.get("parent_from_child"), f"{where}.methods.{method}")
            out.setdefault(method, {reference: np.eye(4)})[name] = m
    return reference, out


def _refusal(name: str, reason: str) -> str:
    """The one warning of a 2D LiDAR left out: its name, then the reason (without the
    sensor's name a ``CalibrationError`` about it starts with)."""
    prefix = f"{name}: "
    reason = reason[len(prefix) :] if reason.startswith(prefix) else reason
    return f"{name}: a 2D LiDAR, not calibrated: {reason}"


def _resolve_hemispheres(
    tracks: Mapping[str, Any],
    reference: str,
    kwargs: Mapping[str, Any],
    common: Mapping[str, Any],
) -> tuple[dict[str, Any], list[str], list[str]]:
    """2D LiDAR tracks (both hemisphere hypotheses) → one hypothesis per detection, chosen
    against the ball track of the other sensors calibrated first
    (:func:`calibrate.hemisphere.resolve_hemispheres`); a 2D LiDAR that cannot be
    resolved is left out, with one note naming it and why. Returns ``(tracks, notes,
    the 2D LiDARs left out)``."""
    from ballcal.calibrate import CalibrationError, calibrate_rig
    from ballcal.calibrate.hemisphere import ball_track_at, resolve_hemispheres

    ambiguous = [n for n, t in tracks.items() if t.alt_centres_m is not None and n != reference]
    if not ambiguous:
        return dict(tracks), [], []
    others = {n: t for n, t in tracks.items() if n not in ambiguous}
    out = dict(others)
    notes: list[str] = []
    refused: list[str] = []
    try:
        base = calibrate_rig(others, reference, **kwargs, **common)
    except CalibrationError as exc:
        why = f"the other sensors, whose ball track chooses its hemisphere, failed ({exc})"
        return out, [_refusal(n, why) for n in ambiguous], list(ambiguous)
    series = []
    for name, t in others.items():
        pose = np.eye(4) if name == reference else base.sensors[name].final
        pts = t.centres_m @ pose[:3, :3].T + pose[:3, 3]
        cov = t.covariances_m2
        var = 1e-4 if cov is None else float(np.median(np.trace(cov, axis1=1, axis2=2)))
        series.append((t.stamps_ns, pts, 1.0 / max(var, 1e-10)))
    for name in ambiguous:
        t = tracks[name]
        q, found = ball_track_at(t.stamps_ns, series)
        try:
            chosen, report, _ = resolve_hemispheres(
                t, q, found, radius_m=common.get("detector_radius_m")
            )
        except CalibrationError as exc:
            notes.append(_refusal(name, str(exc)))
            refused.append(name)
            continue
        out[name] = chosen
        notes.append(report.describe())
    return out, notes, refused


def _rgbd_cap_gains(rig: Any) -> dict[str, float]:
    """The joint depth model's cap gain of each RGB-D sensor: its depth part is fitted on
    the disc of ``rgbd_disc_fraction`` of the colour cone (``detect.rgbd``; the default, or
    the sensor's ``detect:`` block in the rig), not the depth detector's 0.85
    (``calibrate.joint.DEPTH_CAP_GAIN``)."""
    from ballcal.calibrate.joint import cap_gain
    from ballcal.detect import rgbd_options, sensor_config

    return {
        s.name: cap_gain(rgbd_options(sensor_config(None, s)).rgbd_disc_fraction)
        for s in rig.sensors
        if s.modality.value == "rgbd"
    }


def calibrate_with_rig(
    tracks: Mapping[str, Any],
    rig: Any,
    reference: str,
    params: Mapping[str, Any],
    *,
    input_warnings: Sequence[str] = (),
) -> Any:
    """``calibrate.calibrate_rig`` with what the rig knows: depth sensors, focal lengths,
    the radius the detector assumed, and the joint options of ``params``.

    ``input_warnings`` (e.g. ``replay.centres.centres_input_warnings``: a truncated input
    log) are added to the result's warnings, first.

    ``params``: the keyword arguments of ``calibrate_rig`` (as from
    ``replay.commands.calib.calibration_kwargs`` or ``RunOptions.calibrate_params``)
    plus ``radius`` ("rig" | "estimate" | a radius in metres as text) and
    ``depth_scale`` ("fixed" | "estimate"), which become its ``joint`` options.
    Raises ``calibrate.CalibrationError``.
    """
    from ballcal.calibrate import CalibrationError, JointOptions, calibrate_rig
    from ballcal.calibrate.options import DEFAULTS

    kwargs = dict(params)
    radius = str(kwargs.pop("radius", "rig"))
    depth_scale = str(kwargs.pop("depth_scale", "fixed"))
    radius_m: float | None = None
    if radius not in ("rig", "estimate"):
        try:
            radius_m = float(radius)
        except ValueError as exc:
            raise CalibrationError(
                f"radius {radius!r}: expected 'rig', 'estimate' or a radius in metres"
            ) from exc
    if kwargs.get("method", DEFAULTS.method) != "joint" and (
        radius != "rig" or depth_scale != "fixed"
    ):
        raise CalibrationError(
            "--radius and --depth-scale need --method joint (the other methods take the "
            "centres as they are)"
        )
    joint = JointOptions(
        estimate_radius=radius == "estimate",
        radius_m=radius_m,
        estimate_depth_scale=depth_scale == "estimate",
        depth_cap_gains=_rgbd_cap_gains(rig),
    )
    depth = [s.name for s in rig.sensors if s.modality.has_depth]
    focal = {
        s.name: float(np.sqrt(s.camera_matrix[0, 0] * s.camera_matrix[1, 1]))
        for s in rig.sensors
        if s.modality.is_camera
    }
    common: dict[str, Any] = {
        "frame_ids": {s.name: s.frame_id for s in rig.sensors},
        "joint": joint,
        "depth_sensors": depth,
        "detector_radius_m": float(rig.ball.radius_m),
        "focal_px": focal,
        "lidar_sensors": [s.name for s in rig.sensors if s.modality.is_lidar],
        "scan_sensors": [s.name for s in rig.sensors if s.modality.value == "lidar2d"],
    }
    detected = set(tracks)
    tracks, notes, refused = _resolve_hemispheres(tracks, reference, kwargs, common)
    result = calibrate_rig(tracks, reference, **kwargs, **common)
    if notes:
        from dataclasses import replace

        result = replace(result, warnings=[*result.warnings, *notes])
    # a rig sensor without a single detection is named, not silently absent (a 2D LiDAR
    # left out above has its note already)
    missing = [s.name for s in rig.sensors if s.name not in detected and s.name != reference]
    if not missing and not refused and not input_warnings:
        return result
    from dataclasses import replace

    return replace(
        result,
        uncalibrated=[*result.uncalibrated, *refused, *missing],
        warnings=[
            *input_warnings,
            *result.warnings,
            *(
                f"{n}: a 2D LiDAR without detections in the centres log (the ball never "
                "crossed its scan plane?); not calibrated"
                if rig.sensor(n).modality.value == "lidar2d"
                else f"{n}: no detections in the centres log; not calibrated"
                for n in missing
            ),
        ],
    )
