"""The stage-by-stage pipeline: detect → calibrate, with reuse of unchanged stages.

``run_pipeline(LOG.mcap)`` writes beside the log (or into ``out_dir``):

* ``LOG.centres.mcap`` — the detection stage's centre log,
* ``LOG.calib.yaml`` — the calibration (and ``LOG.calib.json``),
* ``LOG.run.json`` — the run report: each stage's key, parameters, output, time.

A stage is keyed by the content digests (SHA-256) of its inputs and its parameters
(:mod:`replay.stages`). Each output also carries its provenance: the centres log's
``ballcal.log`` metadata and the calibration JSON's ``provenance`` hold the stage,
its key and the digest of the input it was made from. A stage is reused only when
the key is unchanged, its outputs have the digests the run report recorded, and
their provenance names this key and this input; anything else (a foreign or edited
output) is recomputed. So changing a calibration parameter re-runs calibration
only, and changing the detector re-runs detection and everything after it.

One run at a time per output folder and log: ``run_pipeline`` holds an advisory
lock (``LOG.run.lock`` beside the run report) for the whole run, so a second run
on the same log waits for the first and then reuses its outputs.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.options import CalibrationOptions
from ballcal.replay.errors import ReplayError
from ballcal.replay.stages import RunReport, StageRecord, content_digest, stage_key

if TYPE_CHECKING:
    from ballcal.detect import DetectConfig

STAGES = ["detect", "calibrate"]
"""Stage names in order; ``--force STAGE`` re-runs that stage and the ones after it."""

Matrix = npt.NDArray[np.float64]
Log = Callable[[str], None]
DetectFn = Callable[[Path, Path, "RunOptions", dict[str, str]], None]
"""Runs the detection stage: (capture log, centres log to write, options, provenance to
record in it). ``run_pipeline(detect=...)``; the default is :func:`detect_log`."""


_CAL = CalibrationOptions()


@dataclass(frozen=True)
class RunOptions:
    """Parameters of a pipeline run (each stage is keyed by the ones it uses)."""

    detector: str = "auto"
    model_path: Path | None = None
    workers: int = 1
    radius_m: float | None = None
    """Ball radius (m) for detection instead of the rig's (``--radius``); None: the rig's."""
    detect_config: DetectConfig | None = None
    """Detection tunables (``--detect-config``); None: the defaults."""
    # calibration: the defaults of calibrate.CalibrationOptions (their one source)
    method: str = _CAL.method
    paths: str = _CAL.paths
    combine: str = _CAL.combine
    tolerance_ns: int = _CAL.tolerance_ns
    chauvenet_iterations: int = _CAL.chauvenet_iterations
    association: str = _CAL.association
    refine_rule: str = _CAL.refine_rule
    pairwise: str = _CAL.pairwise
    point_weights: str = _CAL.point_weights
    length_weights: str | None = None
    min_pair_points: int = _CAL.min_pair_points
    gross_outlier_rel: float | None = _CAL.gross_outlier_rel
    time_offsets: str = _CAL.time_offsets
    max_time_offset_ns: int = _CAL.max_time_offset_ns
    radius: str = "rig"
    depth_scale: str = "fixed"
    out_dir: Path | None = None
    force: frozenset[str] = frozenset()
    quiet: bool = False

    def detect_params(self) -> dict[str, Any]:
        """The parameters the detection stage depends on.

        Besides the options: the model actually used (the shipped one by default), the
        ball radius override (None: the rig's, which the log's fingerprint covers) and a
        digest of the detector's code, so an upgrade, a new model or another radius
        re-runs detection; and the detection options that differ from the defaults
        (``config``), so a changed ``--detect-config`` re-runs it and an equal one does not.
        """
        from ballcal.detect import config_overrides, default_model_path

        model_file = self.model_path
        if model_file is None and self.detector in ("auto", "onnx"):
            model_file = default_model_path()
        model = None
        if model_file is not None:
            model = {"path": str(model_file), "sha256": content_digest(Path(model_file))}
        return {
            "detector": self.detector,
            "model": model,
            "radius_m": self.radius_m,
            "config": config_overrides(self.detect_config),
            "code": _detect_code_digest(),
        }

    def calibrate_params(self) -> dict[str, Any]:
        """The parameters the calibration stage depends on."""
        return {
            "method": self.method,
            "paths": self.paths,
            "combine": self.combine,
            "tolerance_ns": self.tolerance_ns,
            "chauvenet_iterations": self.chauvenet_iterations,
            "association": self.association,
            "refine_rule": self.refine_rule,
            "pairwise": self.pairwise,
            "point_weights": self.point_weights,
            "length_weights": self.length_weights,
            "min_pair_points": self.min_pair_points,
            "gross_outlier_rel": self.gross_outlier_rel,
            "time_offsets": self.time_offsets,
            "max_time_offset_ns": self.max_time_offset_ns,
            "radius": self.radius,
            "depth_scale": self.depth_scale,
        }


def _detect_code_digest() -> str:
    """SHA-256 (first 16 hex) of the ``ballcal.detect`` package's Python sources."""
    return _code_digest("detect")


def _code_digest(package: str) -> str:
    """SHA-256 (first 16 hex) of a ballcal package's Python sources (``detect``, ``calibrate``)."""
    import hashlib
    import importlib

    mod = importlib.import_module(f"ballcal.{package}")
    h = hashlib.sha256()
    for f in sorted(Path(str(mod.__file__)).resolve().parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


@dataclass
class StageOutcome:
    """What happened to one stage in a run."""

    name: str
    ran: bool
    output: Path
    seconds: float
    reason: str = ""


@dataclass
class RunResult:
    """Outputs of :func:`run_pipeline`."""

    log: Path
    centres: Path
    calib_yaml: Path
    calib_json: Path
    report: Path
    stages: list[StageOutcome] = field(default_factory=list)
    estimates: dict[str, dict[str, Matrix]] = field(default_factory=dict)
    """method -> sensor -> ``ref_from_sensor`` (4, 4)."""
    final_method: str = ""
    calibration: Any = None
    """The ``calibrate.RigCalibration`` when calibration ran in this process, else None."""


def output_paths(log: Path, out_dir: Path | None) -> tuple[Path, Path, Path, Path]:
    """(centres, calib.yaml, calib.json, run.json) for a log."""
    base = (out_dir or log.parent) / log.name.removesuffix(".mcap")
    return (
        base.with_name(base.name + ".centres.mcap"),
        base.with_name(base.name + ".calib.yaml"),
        base.with_name(base.name + ".calib.json"),
        base.with_name(base.name + ".run.json"),
    )


def _check_force(force: Collection[str]) -> None:
    unknown = sorted(set(force) - set(STAGES) - {"all"})
    if unknown:
        raise ReplayError(
            f"--force {', '.join(unknown)}: unknown stage; expected one of {', '.join(STAGES)}, all"
        )


def run_pipeline(
    log_path: Path,
    options: RunOptions,
    *,
    say: Log | None = None,
    detect: DetectFn | None = None,
) -> RunResult:
    """Run detect → calibrate over a recorded log, reusing unchanged stages.

    ``say`` receives one line per decision (which stages ran or were reused). The
    review recording is written from the stage outputs afterwards
    (``ballcal run --rrd``: ``replay.review.write_review``). ``detect``: runs the
    detection stage when it is stale instead of :func:`detect_log` in this process
    (``ballcal batch`` detects a long log's time shards on several workers and merges
    them into the same file); it must write the same centres log.
    """
    from ballcal.schemas import open_log

    log_path = Path(log_path)
    _check_force(options.force)
    log = open_log(log_path)
    if log.kind == "centres":
        raise ReplayError(
            f"{log_path}: this is a centres log (a detection output); "
            "give the capture log to `ballcal run`, or the centres log to `ballcal calibrate`"
        )
    rig = log.require_rig()
    missing = [
        f"{s.topics.image} ({s.name})" for s in rig.sensors if s.topics.image not in log.topics()
    ]
    if missing:
        raise ReplayError(
            f"{log_path}: missing image topic(s) {', '.join(missing)}; "
            f"the log has {', '.join(sorted(log.topics())) or 'no topics'}"
        )
    if log.recovery is not None and say is not None:
        say(f"warning: {log.recovery.describe(log_path)}")
    out_dir = options.out_dir
    if out_dir is not None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ReplayError(
                f"-o {out_dir}: cannot create the output folder: {exc.strerror}"
            ) from exc
    centres, calib_yaml, calib_json, report_path = output_paths(log_path, out_dir)
    emit = say or (lambda _line: None)
    from ballcal.schemas.safeio import exclusive_lock, lock_path

    def waiting(lock: Path) -> None:
        emit(f"waiting for another run on {log_path} to finish (lock {lock})")

    with exclusive_lock(lock_path(report_path.with_suffix("")), on_wait=waiting):
        return _run_locked(
            log_path, options, centres, calib_yaml, calib_json, report_path, emit, detect
        )


def _provenance(stage: str, key: str, input_digest: str) -> dict[str, str]:
    """What a stage output records about how it was made (checked before reuse)."""
    return {"stage": stage, "stage_key": key, "input_sha256": input_digest}


def _centres_provenance_mismatch(centres: Path, expected: dict[str, str]) -> str:
    """'' if the centres log records ``expected`` provenance, else why not."""
    from ballcal.schemas import open_log
    from ballcal.schemas.topics import LOG_METADATA

    try:
        meta = open_log(centres).metadata.get(LOG_METADATA, {})
    except Exception:  # any damage means: not vouched for, recompute
        return "unreadable"
    if any(meta.get(k) != v for k, v in expected.items()):
        return "it records another input or parameters"
    return ""


def _calib_provenance_mismatch(calib_json: Path, expected: dict[str, str]) -> str:
    """'' if the calibration JSON records ``expected`` provenance, else why not."""
    try:
        doc = json.loads(calib_json.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "unreadable"
    prov = doc.get("provenance") if isinstance(doc, dict) else None
    if not isinstance(prov, dict) or any(prov.get(k) != v for k, v in expected.items()):
        return "it records another input or parameters"
    return ""


def _run_locked(
    log_path: Path,
    options: RunOptions,
    centres: Path,
    calib_yaml: Path,
    calib_json: Path,
    report_path: Path,
    emit: Log,
    detect: DetectFn | None = None,
) -> RunResult:
    report = RunReport.load(report_path)
    report.source_log = str(log_path)
    result = RunResult(
        log=log_path,
        centres=centres,
        calib_yaml=calib_yaml,
        calib_json=calib_json,
        report=report_path,
    )
    force = set(STAGES) if "all" in options.force else set(options.force)

    # ---- detect
    d_params = options.detect_params()
    log_digest = report.digest(log_path)
    d_key = stage_key("detect", {"log": log_digest}, d_params)
    d_prov = _provenance("detect", d_key, log_digest)
    stale = "forced" if "detect" in force else report.stale_reason("detect", d_key)
    if not stale:
        mismatch = _centres_provenance_mismatch(centres, d_prov)
        stale = f"{centres}: {mismatch}" if mismatch else ""
    if not stale:
        result.stages.append(StageOutcome("detect", False, centres, 0.0, "inputs unchanged"))
        emit(f"detect     reused  {centres}")
    else:
        if "detect" not in force and "detect" in report.stages:
            emit(f"detect     stale   {stale}; re-running")
        t0 = time.monotonic()
        if detect is None:
            _run_detect(log_path, centres, options, d_prov)
        else:
            detect(log_path, centres, options, d_prov)
        dt = time.monotonic() - t0
        report.invalidate_after("detect", STAGES)
        report.record(
            "detect",
            StageRecord(
                key=d_key,
                output=str(centres),
                params=d_params,
                seconds=dt,
                digests={str(centres): report.digest(centres)},
            ),
        )
        force.add("calibrate")
        result.stages.append(StageOutcome("detect", True, centres, dt, stale))
        emit(f"detect     ran     {centres} ({dt:.1f} s)")

    # ---- calibrate
    c_params = options.calibrate_params()
    centres_digest = report.digest(centres)
    # the calibration code is part of the key: an upgrade re-runs the stage
    c_key = stage_key(
        "calibrate",
        {"centres": centres_digest},
        {**c_params, "code": _code_digest("calibrate")},
    )
    c_prov = _provenance("calibrate", c_key, centres_digest)
    stale = "forced" if "calibrate" in force else report.stale_reason("calibrate", c_key)
    if not stale:
        mismatch = _calib_provenance_mismatch(calib_json, c_prov)
        stale = f"{calib_json}: {mismatch}" if mismatch else ""
    if not stale:
        from ballcal.replay.calibio import load_calibration_estimates

        doc = json.loads(calib_json.read_text(encoding="utf-8"))
        estimates = load_calibration_estimates(calib_json)
        estimates.pop("final", None)
        result.estimates = estimates
        result.final_method = str(doc.get("final_method", options.method))
        result.stages.append(StageOutcome("calibrate", False, calib_yaml, 0.0, "inputs unchanged"))
        emit(f"calibrate  reused  {calib_yaml}")
    else:
        if "calibrate" not in force and "calibrate" in report.stages:
            emit(f"calibrate  stale   {stale}; re-running")
        t0 = time.monotonic()
        _run_calibrate(log_path, centres, calib_yaml, calib_json, options, result, emit, c_prov)
        dt = time.monotonic() - t0
        outputs = [calib_yaml, calib_json, calib_yaml.with_suffix(".mcap")]
        report.record(
            "calibrate",
            StageRecord(
                key=c_key,
                output=str(calib_yaml),
                params=c_params,
                seconds=dt,
                digests={str(p): report.digest(p) for p in outputs if p.is_file()},
            ),
        )
        result.stages.append(StageOutcome("calibrate", True, calib_yaml, dt, stale))
        emit(f"calibrate  ran     {calib_yaml} ({dt:.2f} s)")
    report.summary = run_summary(calib_json, centres)
    report.save()
    return result


TOP_REASONS = 3
"""Rejection reasons listed per sensor in a run summary (the most frequent)."""


def run_summary(calib_json: Path, centres: Path) -> dict[str, Any]:
    """The numbers of a run: per rig sensor its status, pose (``t_m``, ``rpy_deg``,
    ``quat_xyzw``), 1σ where the joint solve gave one, points used, residual rms, and the
    frames detected and rejected with the top reasons; plus the calibration's warnings.
    (``ballcal run --json`` and ``LOG.run.json``'s ``summary``.)"""
    import json as _json

    from ballcal.replay.centres import detect_summary
    from ballcal.schemas import open_log

    doc = _json.loads(calib_json.read_text(encoding="utf-8"))
    log = open_log(centres)
    det_sensors = detect_summary(log).get("sensors", {})
    by_name = {s["sensor"]: s for s in doc.get("sensors", [])}
    rig = log.require_rig()
    sensors = []
    for spec in rig.sensors:
        name = spec.name
        d = det_sensors.get(name, {})
        reasons = sorted(d.get("rejections", {}).items(), key=lambda kv: (-kv[1], kv[0]))
        row: dict[str, Any] = {
            "sensor": name,
            "frames": d.get("frames"),
            "detected": d.get("detections"),
            "rejected": None if "frames" not in d else d["frames"] - d.get("detections", 0),
            "top_rejections": dict(reasons[:TOP_REASONS]),
        }
        s = by_name.get(name)
        if name == doc.get("reference"):
            row["status"] = "reference"
        elif s is None:
            row["status"] = "uncalibrated"
        else:
            unc = s.get("uncertainty") or {}
            jr = s.get("joint_residuals") or {}
            row.update(
                status="calibrated",
                method=s.get("method"),
                t_m=s.get("t_m"),
                rpy_deg=s.get("rpy_deg"),
                quat_xyzw=s.get("quat_xyzw"),
                t_sigma_mm=unc.get("t_sigma_mm"),
                rpy_sigma_deg=unc.get("rpy_sigma_deg"),
                points_used=s.get("points_used"),
                rms_mm=jr.get("rms_mm", (s.get("residuals") or {}).get("rms_mm")),
            )
        sensors.append(row)
    return {
        "reference": doc.get("reference"),
        "method": doc.get("final_method", doc.get("method")),
        "sensors": sensors,
        "uncalibrated": list(doc.get("uncalibrated", [])),
        "warnings": list(doc.get("warnings", [])),
    }


def _run_detect(
    log_path: Path,
    centres: Path,
    options: RunOptions,
    provenance: dict[str, str],
) -> None:
    from ballcal.detect import detect_log
    from ballcal.replay.progress import Progress

    progress = Progress("detect", quiet=options.quiet)
    detect_log(
        log_path,
        centres,
        detector=options.detector,
        model_path=options.model_path,
        workers=options.workers,
        progress=progress,
        radius_m=options.radius_m,
        provenance=provenance,
        config=options.detect_config,
    )
    progress.close()


def calibrate_centres(centres: Path, rig: Any, options: RunOptions, emit: Log | None = None) -> Any:
    """The calibration stage's computation: the centres log's tracks calibrated with the
    run's options, its load warnings (``emit``-ted when given) and input warnings (a
    truncated or damaged log) carried in the result. Raises ``ReplayError``."""
    from ballcal.calibrate import CalibrationError
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.centres import centres_input_warnings, load_centres

    load_warnings: list[str] = []
    tracks = load_centres(centres, warn=load_warnings.append)
    if emit is not None:
        for line in load_warnings:
            emit(f"warning: {line}")
    try:
        return calibrate_with_rig(
            tracks,
            rig,
            rig.reference,
            options.calibrate_params(),
            input_warnings=[*centres_input_warnings(centres), *load_warnings],
        )
    except CalibrationError as exc:
        raise ReplayError(f"{centres}: {exc}") from exc


def _run_calibrate(
    log_path: Path,
    centres: Path,
    calib_yaml: Path,
    calib_json: Path,
    options: RunOptions,
    result: RunResult,
    emit: Log,
    provenance: dict[str, str],
) -> None:
    from ballcal.replay.calibio import write_calibration_files
    from ballcal.schemas import open_log

    rig = open_log(centres).require_rig()
    calib = calibrate_centres(centres, rig, options, emit)
    estimates = write_calibration_files(
        calib,
        rig,
        calib_yaml,
        calib_json,
        source_log=log_path,
        params=options.calibrate_params(),
        log_path=calib_yaml.with_suffix(".mcap"),
        provenance=provenance,
    )
    result.estimates = estimates
    result.final_method = options.method
    result.calibration = calib
