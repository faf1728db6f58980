"""``ballcal replay``: show any log and any stage output in Rerun, recomputing nothing.

``LOG`` may be a capture log (images), a centres log (detections), or a
calibration log (``/calibration``); ``--centres`` and ``--calib`` add stage
outputs. Poses come from ``--calib`` (or the log's ``/calibration``); without
one the sensor frames sit at the rig's nominal poses (method ``nominal``).
Ground truth comes from ``/ground_truth/tf_static`` when the log has it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_rrd
from ballcal.replay.errors import ReplayError
from ballcal.schemas.rig import Rig

Poses = dict[str, NDArray[np.float64]]

_MATRIX_KEYS = ("parent_from_child", "ref_from_sensor", "matrix")


def _matrix(node: Any, where: str) -> NDArray[np.float64]:
    try:
        m = np.asarray(node, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"{where}: expected a 4x4 matrix of numbers ({exc})") from exc
    if m.shape == (16,):
        m = m.reshape(4, 4)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ReplayError(
            f"{where}: expected a finite 4x4 matrix (4 rows or 16 values), got {m.shape}"
        )
    return m


def _sensor_poses(node: Any, where: str, rig: Rig) -> tuple[Poses, dict[str, str]]:
    """``{sensor: {parent_from_child|ref_from_sensor|matrix: 4x4, method?}}`` -> poses."""
    if not isinstance(node, Mapping):
        raise ReplayError(f"{where}: expected a mapping of sensor name to pose")
    poses: Poses = {}
    methods: dict[str, str] = {}
    for name, entry in node.items():
        w = f"{where}.{name}"
        if name not in rig.sensor_names:
            raise ReplayError(
                f"{w}: rig {rig.name!r} has no sensor {name!r} ({', '.join(rig.sensor_names)})"
            )
        if isinstance(entry, Mapping):
            key = next((k for k in _MATRIX_KEYS if k in entry), None)
            if key is None:
                raise ReplayError(f"{w}: no pose; expected one of {', '.join(_MATRIX_KEYS)}")
            poses[str(name)] = _matrix(entry[key], f"{w}.{key}")
            if isinstance(entry.get("method"), str):
                methods[str(name)] = entry["method"]
        else:
            poses[str(name)] = _matrix(entry, w)
    return poses, methods


@dataclass
class LoadedCalibration:
    """Poses read from a calibration file: method -> sensor -> ``ref_from_sensor``."""

    calibrated: dict[str, Poses]
    final_method: str
    notes: list[str] = field(default_factory=list)


def _check_parent(entry: Mapping[str, Any], where: str, rig: Rig) -> None:
    ref_frame = rig.sensor(rig.reference).frame_id
    parent = entry.get("parent_frame")
    if isinstance(parent, str) and parent not in (ref_frame, rig.reference):
        raise ReplayError(
            f"{where}: parent_frame {parent!r} is not the reference frame {ref_frame!r}"
        )


def _sensor_list(
    items: Any, where: str, rig: Rig, final: str | None
) -> tuple[dict[str, Poses], str | None]:
    """``calibrate/output.py`` documents: ``sensors: [{sensor, method, parent_from_child,
    methods: {m: {parent_from_child}}}]``."""
    by_frame = {s.frame_id: s.name for s in rig.sensors}
    calibrated: dict[str, Poses] = {}
    for i, entry in enumerate(items):
        w = f"{where}[{i}]"
        if not isinstance(entry, Mapping):
            raise ReplayError(f"{w}: expected a mapping with 'sensor' and 'parent_from_child'")
        name = entry.get("sensor") or by_frame.get(str(entry.get("child_frame", "")))
        if not isinstance(name, str) or name not in rig.sensor_names:
            raise ReplayError(
                f"{w}: unknown sensor {name or entry.get('child_frame')!r}; rig "
                f"{rig.name!r} has {', '.join(rig.sensor_names)}"
            )
        w = f"{where}.{name}"
        _check_parent(entry, w, rig)
        method = entry.get("method") if isinstance(entry.get("method"), str) else final
        key = next((k for k in _MATRIX_KEYS if k in entry), None)
        if key is not None:
            calibrated.setdefault(method or "calibrated", {})[name] = _matrix(
                entry[key], f"{w}.{key}"
            )
            final = final or method
        methods = entry.get("methods") or {}
        if not isinstance(methods, Mapping):
            raise ReplayError(f"{w}.methods: expected a mapping of method name to pose")
        for m, node in methods.items():
            mkey = next((k for k in _MATRIX_KEYS if isinstance(node, Mapping) and k in node), None)
            if mkey is None:
                raise ReplayError(f"{w}.methods.{m}: no parent_from_child")
            calibrated.setdefault(str(m), {})[name] = _matrix(node[mkey], f"{w}.methods.{m}.{mkey}")
    return calibrated, final


def _notes(data: Mapping[str, Any]) -> list[str]:
    notes: list[str] = []
    for p in data.get("skipped_pairs") or []:
        if isinstance(p, Mapping):
            notes.append(
                f"warning: pair {p.get('parent')}-{p.get('child')} skipped "
                f"({p.get('common_samples')} common samples): {p.get('reason')}"
            )
    uncal = data.get("uncalibrated") or []
    if uncal:
        notes.append(
            f"warning: not calibrated (no path to the reference): {', '.join(map(str, uncal))}"
        )
    notes += [f"warning: {w}" for w in data.get("warnings") or []]
    return notes


def load_calibration_file(path: Path, rig: Rig) -> LoadedCalibration:
    """Poses from a calibration YAML/JSON file or a calibration MCAP log.

    Accepted: the ``calibrate/output.py`` document (``sensors:`` a list of
    ``{sensor, parent_frame, child_frame, method, parent_from_child, methods:
    {m: {parent_from_child}}}``, top-level ``method``, ``skipped_pairs``,
    ``uncalibrated``, ``warnings`` become text-log lines), or the short form
    ``sensors: {name: {parent_from_child | ref_from_sensor | matrix: 4x4 rows,
    method?}}`` with optional ``methods: {method: {sensors: {...}}}``, or an
    MCAP log with ``/calibration``.
    """
    if not path.is_file():
        raise ReplayError(f"{path}: no such calibration file")
    if path.suffix == ".mcap":
        out = _calibration_from_log(path, rig)
        if out is None:
            raise ReplayError(f"{path}: no /calibration message in this log")
        return out
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # yaml.YAMLError, json.JSONDecodeError
        raise ReplayError(f"{path}: cannot parse calibration: {exc}") from exc
    if not isinstance(data, Mapping):
        raise ReplayError(f"{path}: expected a mapping at the top level")
    ref = data.get("reference")
    if isinstance(ref, str) and ref != rig.reference:
        raise ReplayError(
            f"{path}: reference {ref!r} differs from rig {rig.name!r}'s reference {rig.reference!r}"
        )
    final = data.get("final_method", data.get("method"))
    final = final if isinstance(final, str) else None
    calibrated: dict[str, Poses] = {}
    sensors = data.get("sensors")
    if isinstance(sensors, list):
        calibrated, final = _sensor_list(sensors, f"{path}: sensors", rig, final)
    elif sensors is not None:
        poses, per_sensor = _sensor_poses(sensors, f"{path}: sensors", rig)
        if final is None:
            found = set(per_sensor.values())
            final = found.pop() if len(found) == 1 else "calibrated"
        calibrated[final] = poses
    methods = data.get("methods") or {}
    if not isinstance(methods, Mapping):
        raise ReplayError(f"{path}: methods: expected a mapping of method name to sensors")
    for method, node in methods.items():
        inner = node.get("sensors", node) if isinstance(node, Mapping) else node
        poses, _ = _sensor_poses(inner, f"{path}: methods.{method}", rig)
        calibrated.setdefault(str(method), {}).update(poses)
    if not calibrated:
        raise ReplayError(f"{path}: no poses; expected 'sensors:' or 'methods:'")
    if final is None or final not in calibrated:
        final = next(iter(calibrated))
    return LoadedCalibration(calibrated, final, _notes(data))


def _calibration_from_log(path: Path, rig: Rig) -> LoadedCalibration | None:
    from ballcal.schemas import open_log, topics

    log = open_log(path)
    if topics.CALIBRATION not in log.topics():
        return None
    by_frame = {s.frame_id: s.name for s in rig.sensors}
    calibrated: dict[str, Poses] = {}
    final = ""
    for m in log.messages(topics=[topics.CALIBRATION]):
        for sc in m.message.sensors:
            name = by_frame.get(sc.child_frame, sc.child_frame)
            if name not in rig.sensor_names:
                raise ReplayError(f"{path}: /calibration names unknown frame {sc.child_frame!r}")
            method = sc.method or "calibrated"
            mat = _matrix(list(sc.parent_from_child), f"{path}: /calibration {name}")
            calibrated.setdefault(method, {})[name] = mat
            final = method  # the last message's methods win
    if not calibrated:
        return None
    return LoadedCalibration(calibrated, final)


def _ground_truth(path: Path, rig: Rig) -> Poses | None:
    from ballcal.schemas import open_log, topics
    from ballcal.schemas.messages import pose_of

    log = open_log(path)
    if topics.GROUND_TRUTH_TF not in log.topics():
        return None
    by_frame = {s.frame_id: s.name for s in rig.sensors}
    ref_frame = rig.sensor(rig.reference).frame_id
    poses: Poses = {}
    for m in log.messages(topics=[topics.GROUND_TRUTH_TF]):
        for tf in m.message.transforms:
            name = by_frame.get(tf.child_frame_id)
            if name is None or tf.parent_frame_id != ref_frame:
                continue
            poses[name] = pose_of(tf).matrix
    return poses or None


def _nominal(rig: Rig) -> Poses:
    return {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor is not None}


def _check_centres_match(centres_log: Path, log_path: Path, rig: Rig) -> None:
    """A ``--centres`` log must be a centres log made from ``log_path`` for this rig."""
    from ballcal.schemas import open_log
    from ballcal.schemas.topics import LOG_METADATA

    clog = open_log(centres_log)
    if clog.kind != "centres":
        raise ReplayError(
            f"--centres {centres_log}: expected a centres log (written by `ballcal detect`), "
            f"got a {clog.kind or 'non-ballcal'} log"
        )
    source = clog.metadata.get(LOG_METADATA, {}).get("source_log", "")
    if source and Path(source).name != log_path.name:
        raise ReplayError(
            f"--centres {centres_log}: made from {Path(source).name}, not from {log_path.name}"
        )
    crig = clog.rig
    if crig is not None and set(crig.sensor_names) != set(rig.sensor_names):
        raise ReplayError(
            f"--centres {centres_log}: sensors {', '.join(crig.sensor_names)} do not match "
            f"the rig's {', '.join(rig.sensor_names)}"
        )


def review_of_logs(
    rig: Rig, log_path: Path, centres_log: Path | None, calib: Path | None
) -> tuple[Any, bool]:
    """``(ReviewData, calibrated)`` of a log and its stage outputs, recomputing nothing:
    poses from ``calib`` (a calibration file or log), else the log's ``/calibration``,
    else the rig's nominal poses (method ``nominal``, a decision line saying so); ground
    truth from ``/ground_truth/tf_static`` of the log (or of the centres log)."""
    from ballcal.replay.blueprint import NOMINAL_METHOD
    from ballcal.replay.review import ReviewData

    decisions: list[str] = []
    loaded = (
        load_calibration_file(calib, rig)
        if calib is not None
        else _calibration_from_log(log_path, rig)
    )
    if loaded is not None:
        calibrated, final = loaded.calibrated, loaded.final_method
        source = calib if calib is not None else f"{log_path} /calibration"
        decisions.append(f"calibration from {source}: final method {final}")
        decisions += loaded.notes
    else:
        calibrated, final = {NOMINAL_METHOD: _nominal(rig)}, NOMINAL_METHOD
        decisions.append("no calibration given: sensor frames at the rig's nominal poses")
    ground_truth = _ground_truth(log_path, rig)
    if ground_truth is None and centres_log is not None and centres_log != log_path:
        ground_truth = _ground_truth(centres_log, rig)
    review = ReviewData(
        rig=rig,
        calibrated=calibrated,
        final_method=final,
        ground_truth=ground_truth,
        decisions=decisions,
    )
    return review, loaded is not None


def _replay(args: argparse.Namespace) -> int:
    from ballcal.replay.paths import check_output
    from ballcal.replay.review import write_review
    from ballcal.schemas import load_rig, open_log, topics

    log_path = Path(args.log)
    if not log_path.is_file():
        raise ReplayError(f"{log_path}: no such log")
    if args.spawn:
        check_can_spawn()  # fail before the work
    if args.rrd is not None:
        check_output(args.rrd, log_path, args.centres, args.calib, option="--rrd")
    log = open_log(log_path)
    if log.recovery is not None:
        print(f"WARNING {log.recovery.describe(log_path)}", file=sys.stderr)
    rig = load_rig(args.rig) if args.rig is not None else log.require_rig()
    present = log.topics()
    has_images = any(s.topics.image in present for s in rig.sensors)
    has_centres = any(s.topics.ball in present for s in rig.sensors)
    capture_log = log_path if has_images or topics.GROUND_TRUTH_BALL in present else None
    centres_log: Path | None = None
    if args.centres is not None:
        centres_log = Path(args.centres)
        if not centres_log.is_file():
            raise ReplayError(f"{centres_log}: no such centres log")
        _check_centres_match(centres_log, log_path, rig)
    elif has_centres:
        centres_log = log_path
    calib = Path(args.calib) if args.calib is not None else None
    review, calibrated = review_of_logs(rig, log_path, centres_log, calib)
    if capture_log is None and centres_log is None and not calibrated:
        print(f"ballcal replay: {log_path} has no images or detections", file=sys.stderr)

    started = time.perf_counter()
    if args.rrd is not None:
        write_review(
            Path(args.rrd),
            rig=rig,
            capture_log=capture_log,
            centres_log=centres_log,
            review=review,
            max_frames=args.max_frames,
            stride=args.stride,
        )
        size = Path(args.rrd).stat().st_size
        print(
            f"wrote {args.rrd}: {size / 1e6:.1f} MB in {time.perf_counter() - started:.1f} s "
            f"(view with: rerun {args.rrd})"
        )
        return EXIT_OK
    return _view(args, rig, capture_log, centres_log, review)


def find_viewer() -> Path | None:
    """The ``rerun`` viewer to spawn: the one beside this Python (a venv's ``bin/``, where
    ``pip install rerun-sdk`` puts it, even when that folder is not on PATH), else the
    first on PATH; None when there is none."""
    import os
    import shutil

    name = "rerun.exe" if os.name == "nt" else "rerun"
    beside = Path(sys.executable).parent / name  # not resolved: a venv's python is a link
    if beside.is_file() and os.access(beside, os.X_OK):
        return beside
    found = shutil.which("rerun")
    return Path(found) if found else None


def _has_display() -> bool:
    """False on Linux/BSD with neither X11 (DISPLAY) nor Wayland (WAYLAND_DISPLAY)."""
    import os

    if sys.platform.startswith(("win", "darwin")):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_can_spawn() -> Path:
    """The viewer for ``--spawn``; a one-line ``ReplayError`` (suggesting ``--serve-web``)
    when there is no display or no viewer, before any work."""
    alternatives = "use --serve-web (a web viewer on this machine's port) or --rrd FILE"
    if not _has_display():
        raise ReplayError(
            f"--spawn needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); {alternatives}"
        )
    viewer = find_viewer()
    if viewer is None:
        raise ReplayError(
            f"--spawn: no Rerun viewer found beside {sys.executable} or on PATH (pip install "
            f"rerun-sdk provides it); {alternatives}"
        )
    return viewer


def _view(
    args: argparse.Namespace,
    rig: Rig,
    capture_log: Path | None,
    centres_log: Path | None,
    review: Any,
) -> int:
    """``--spawn`` / ``--serve-web``: stream to a viewer instead of a file."""
    import rerun as rr

    from ballcal.replay.blueprint import review_blueprint, review_contents
    from ballcal.replay.review import open_recording, stream_review

    rec = open_recording()
    blueprint = review_blueprint(
        review_contents(
            rig,
            capture_log=capture_log,
            centres_log=centres_log,
            review=review,
            max_frames=args.max_frames,
        )
    )
    try:
        if args.spawn:
            rr.spawn(
                port=args.port,
                executable_path=str(check_can_spawn()),
                default_blueprint=blueprint,
                recording=rec,
            )
        else:
            uri = rec.serve_grpc(grpc_port=args.port, default_blueprint=blueprint)
            rr.serve_web_viewer(connect_to=uri, open_browser=False, web_port=args.web_port)
            print(f"serving {uri}; web viewer on http://localhost:{args.web_port or 9090}")
    except ReplayError:
        rec.disconnect()
        raise
    except Exception as exc:  # the viewer failed to start, port in use, ...
        rec.disconnect()
        hint = "; on a machine without a screen use --serve-web" if args.spawn else ""
        raise ReplayError(f"cannot start the Rerun viewer: {exc}{hint}") from exc
    try:
        stream_review(
            rec,
            rig=rig,
            capture_log=capture_log,
            centres_log=centres_log,
            review=review,
            max_frames=args.max_frames,
            stride=args.stride,
        )
        rec.flush()
        if args.serve_web:
            print("serving until Ctrl-C", file=sys.stderr)
            try:
                while True:  # the server lives as long as the recording stream
                    time.sleep(3600)
            except KeyboardInterrupt:
                print("stopped serving", file=sys.stderr)
    finally:
        rec.disconnect()
    return EXIT_OK


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def register(sub: Any) -> None:
    """Add ``replay``."""
    p = sub.add_parser(
        "replay",
        help="show a log and stage outputs in Rerun (images, detections, poses)",
        description="Show any ballcal log and any stage output in Rerun without "
        "recomputing: images and pinholes of a capture log, detections of a centres "
        "log, sensor frames at calibrated (or nominal) and ground-truth poses. "
        "Timelines message_log_time and frame match `rerun mcap convert` of the log.",
    )
    p.add_argument("log", help="capture, centres or calibration MCAP log")
    p.add_argument("--centres", default=None, help="centres log (ballcal detect output)")
    p.add_argument(
        "--calib",
        default=None,
        help="calibration (YAML/JSON with sensors: {name: {parent_from_child: 4x4}}, "
        "or a calibration MCAP log)",
    )
    p.add_argument("--rig", default=None, help="rig YAML (default: the one embedded in LOG)")
    p.add_argument("--max-frames", type=_positive, default=None, help="first N frames per sensor")
    p.add_argument("--stride", type=_positive, default=1, help="every Nth image (default 1)")
    out = p.add_mutually_exclusive_group(required=True)
    add_rrd(out, "write the review to a Rerun recording (.rrd)")
    out.add_argument(
        "--spawn",
        action="store_true",
        help="spawn a native Rerun viewer (the rerun beside this Python, else on PATH; needs a "
        "display)",
    )
    out.add_argument("--serve-web", action="store_true", help="serve a web viewer (until Ctrl-C)")
    p.add_argument(
        "--port", type=int, default=9876, help="gRPC port of the viewer / server (default 9876)"
    )
    p.add_argument(
        "--web-port",
        type=int,
        default=None,
        help="web viewer port of --serve-web (default: Rerun's, 9090)",
    )
    p.set_defaults(handler=_replay)
