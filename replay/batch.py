"""Offline reprocessing of many logs: the pipeline of ``ballcal run`` over a whole batch.

:func:`collect_items` turns the inputs (capture logs, folders searched for capture logs,
manifests) into :class:`BatchItem` s; :func:`run_batch` runs detect → calibrate on every
item with :func:`replay.pipeline.run_pipeline`, on a local process pool or on a Ray
cluster, and writes into the output folder ``OUTDIR``:

* ``OUTDIR/batch.json`` — the plan: every item (log, rig override, tags, run folder),
  written before any log is processed, so ``--retry-failed`` knows the whole batch even
  after a crash;
* ``OUTDIR/runs/ID/`` — one run folder per log with the stage outputs of ``ballcal run``
  (``LOG.centres.mcap``, ``LOG.calib.yaml/json``, ``LOG.run.json``: the stage cache, so a
  re-run redoes only what changed) and ``result.json``, the log's result, written
  atomically by the worker as soon as that log is finished;
* ``OUTDIR/results.json`` — a list with one object per input log, in input order
  (:func:`result_record`), and ``OUTDIR/results.csv`` — one row per log and sensor.

With ``shard_s``, a log longer than that is detected in time shards (``auto``: as many
as the log and the worker count give), each a task of its own (:func:`process_shard`),
and merged into the centres log a single run writes, byte for byte
(:mod:`detect.shards`); :class:`Scheduler` runs the tasks on either engine.

A log that fails (unreadable, truncated beyond use, no rig, calibration impossible) gets
``status: failed`` and a one-line ``error``; the others go on. A worker process that dies
(killed, out of memory) loses only the task it was working on: the logs it had finished
have their ``result.json``, the shards it had detected their file; the local engine
restarts its pool and gives each unfinished task one more try (then runs it alone), Ray
retries the task (``max_retries=1``); a task whose worker died again fails its log.
``--retry-failed`` re-runs the failed and the unfinished logs of a previous batch and
keeps the rest.

The results do not depend on the engine or the worker count: each task is processed by
the same function with one detection process, and the tables are ordered by input.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TextIO

from ballcal.replay.errors import ReplayError

if TYPE_CHECKING:
    from ballcal.replay.pipeline import RunOptions
    from ballcal.schemas import Rig

AUTO: Literal["auto"] = "auto"
"""``--shard-s auto``: the shard length from each log and the worker count."""

ENGINES = ("local", "ray")
"""``--engine`` choices."""

PLAN_FILE = "batch.json"
RESULTS_JSON = "results.json"
RESULTS_CSV = "results.csv"
RESULT_FILE = "result.json"
RUNS_DIR = "runs"

MANIFEST_SUFFIXES = (".csv", ".yaml", ".yml")
"""Input files with these suffixes are manifests (``log``, optional ``rig``, tags)."""

OUTPUT_SUFFIXES = (".centres.mcap", ".calib.mcap")
"""Pipeline outputs, skipped when a folder is searched for capture logs."""

STATUS_OK = "ok"
STATUS_FAILED = "failed"
STATUS_SHARDED = "sharded"
"""A log task's answer (never final): its detection waits for its time shards."""

RESULT_FORMAT = 1
"""Version of the ``results.json`` objects."""

CSV_COLUMNS = [
    "log",
    "id",
    "status",
    "error",
    "sensor",
    "parent_frame",
    "method",
    "x_m",
    "y_m",
    "z_m",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
    "t_sigma_x_mm",
    "t_sigma_y_mm",
    "t_sigma_z_mm",
    "roll_sigma_deg",
    "pitch_sigma_deg",
    "yaw_sigma_deg",
    "points_used",
    "rms_mm",
    "frames",
    "detections",
    "warnings",
]
"""Columns of ``results.csv`` after the tag columns (``tag.NAME``)."""


@dataclass(frozen=True)
class BatchItem:
    """One log of a batch.

    ``log``: the capture log (absolute path). ``rig``: a rig YAML that replaces the
    log's embedded rig (None: the log's own). ``tags``: free facts from the manifest
    (vehicle, date, ...). ``id``: the run folder's name under ``OUTDIR/runs``, the log's
    stem and a digest of its absolute path (unique in a batch, stable across re-runs).
    """

    log: Path
    rig: Path | None = None
    tags: dict[str, str] = field(default_factory=dict)
    id: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (``batch.json``)."""
        return {
            "log": str(self.log),
            "rig": None if self.rig is None else str(self.rig),
            "tags": dict(self.tags),
            "id": self.id,
        }

    @staticmethod
    def from_json(doc: Any, where: str) -> BatchItem:
        """Inverse of :meth:`to_json`; a ``ReplayError`` naming ``where`` if malformed."""
        if not isinstance(doc, dict) or not isinstance(doc.get("log"), str):
            raise ReplayError(f"{where}: malformed batch item {doc!r}")
        rig = doc.get("rig")
        tags = doc.get("tags") or {}
        return make_item(
            Path(doc["log"]),
            rig=None if rig is None else Path(str(rig)),
            tags={str(k): str(v) for k, v in dict(tags).items()},
        )


def item_id(log: Path) -> str:
    """Run folder name of a log: ``STEM-XXXXXXXX`` (SHA-256 of the absolute path)."""
    digest = hashlib.sha256(str(log).encode()).hexdigest()[:8]
    return f"{log.name.removesuffix('.mcap')}-{digest}"


def make_item(
    log: Path, *, rig: Path | None = None, tags: dict[str, str] | None = None
) -> BatchItem:
    """A :class:`BatchItem` with absolute paths and its id."""
    log = Path(os.path.abspath(log))
    return BatchItem(
        log=log,
        rig=None if rig is None else Path(os.path.abspath(rig)),
        tags=dict(tags or {}),
        id=item_id(log),
    )


# --------------------------------------------------------------------------- inputs


def _manifest_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of a CSV or YAML manifest (each a mapping with at least ``log``)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(f"{path}: cannot read the manifest: {exc}") from exc
    if path.suffix.lower() == ".csv":
        reader = csv.DictReader(io.StringIO(text))
        if reader.fieldnames is None or "log" not in reader.fieldnames:
            raise ReplayError(
                f"{path}: a CSV manifest needs a header row with a 'log' column "
                "(optional: 'rig', any other column is a tag)"
            )
        return [dict(row) for row in reader]
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ReplayError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from exc
    if isinstance(doc, dict) and "logs" in doc:
        doc = doc["logs"]
    if not isinstance(doc, list):
        raise ReplayError(
            f"{path}: a YAML manifest is a list of {{log, rig, tags}} mappings (or 'logs:' one)"
        )
    rows: list[dict[str, Any]] = []
    for i, entry in enumerate(doc):
        if isinstance(entry, str):
            entry = {"log": entry}
        if not isinstance(entry, dict):
            raise ReplayError(
                f"{path}: entry {i + 1}: expected a mapping with 'log', got {entry!r}"
            )
        rows.append(entry)
    return rows


def read_manifest(path: Path) -> list[BatchItem]:
    """The items of a manifest; relative paths are relative to the manifest's folder.

    CSV: a header row with ``log``, optionally ``rig``; every other column is a tag.
    YAML: a list (or a mapping with ``logs:``) of mappings ``{log, rig, tags: {...}}``;
    other keys are tags too.
    """
    items: list[BatchItem] = []
    base = path.parent
    for i, row in enumerate(_manifest_rows(path)):
        log = row.get("log")
        if not isinstance(log, str) or not log.strip():
            raise ReplayError(f"{path}: entry {i + 1}: no 'log' path")
        rig = row.get("rig")
        tags: dict[str, str] = {}
        extra = row.get("tags")
        if extra is not None:
            if not isinstance(extra, dict):
                raise ReplayError(f"{path}: entry {i + 1}: 'tags' must be a mapping")
            tags.update({str(k): str(v) for k, v in extra.items()})
        for key, value in row.items():
            if key not in ("log", "rig", "tags") and value not in (None, ""):
                tags[str(key)] = str(value)
        items.append(
            make_item(
                base / log.strip(),
                rig=base / str(rig).strip() if rig not in (None, "") else None,
                tags=tags,
            )
        )
    return items


def _is_capture_log(path: Path) -> bool:
    """False for a readable log that is a pipeline output (centres, calibration);
    True otherwise (an unreadable one is kept, so the batch reports it)."""
    from ballcal.schemas import BallcalError, open_log

    if path.name.endswith(OUTPUT_SUFFIXES):
        return False
    try:
        kind = open_log(path).kind
    except BallcalError:
        return True
    return kind in ("", "capture")


def collect_items(inputs: Sequence[Path], *, exclude: Path | None = None) -> list[BatchItem]:
    """The batch's items from log files, folders and manifests, in the given order.

    A folder is searched recursively for ``*.mcap`` capture logs (pipeline outputs and
    anything under ``exclude``, the output folder, are skipped), in sorted path order. A
    log named twice is processed once (the first mention wins).
    """
    items: list[BatchItem] = []
    excluded = None if exclude is None else Path(os.path.abspath(exclude))
    for raw in inputs:
        path = Path(raw)
        if path.is_dir():
            found = []
            for p in sorted(path.rglob("*.mcap")):
                absolute = Path(os.path.abspath(p))
                if excluded is not None and absolute.is_relative_to(excluded):
                    continue
                if p.is_file() and _is_capture_log(p):
                    found.append(make_item(p))
            if not found:
                raise ReplayError(f"{path}: no capture logs (*.mcap) in this folder")
            items.extend(found)
        elif path.suffix.lower() in MANIFEST_SUFFIXES:
            if not path.is_file():
                raise ReplayError(f"{path}: manifest not found")
            items.extend(read_manifest(path))
        else:
            # a missing or broken log is kept: its result says why it failed
            items.append(make_item(path))
    seen: set[Path] = set()
    unique = []
    for item in items:
        if item.log not in seen:
            seen.add(item.log)
            unique.append(item)
    if not unique:
        raise ReplayError("no logs to process")
    return unique


# --------------------------------------------------------------------------- one log


def copy_log_with_rig(src: Path, dst: Path, rig: Rig | None) -> None:
    """Write ``dst``: every message and metadata record of ``src`` with ``rig`` embedded
    instead of the log's own rig (None: no rig at all). Written atomically."""
    from ballcal.schemas import LogWriter, open_log
    from ballcal.schemas.topics import LOG_METADATA, RIG_METADATA

    reader = open_log(src)
    meta = dict(reader.metadata.get(LOG_METADATA, {}))
    kind = meta.pop("kind", "capture") or "capture"
    with LogWriter(dst, rig, kind=kind, extra=meta, atomic=True) as writer:
        for m in reader.messages():
            writer.write(m.topic, m.message, m.log_time_ns, m.publish_time_ns)
        for name, data in sorted(reader.metadata.items()):
            if name not in (LOG_METADATA, RIG_METADATA):
                writer.add_metadata(name, dict(data))


def _rigged_log(item: BatchItem, run_dir: Path) -> Path:
    """The log to run: the item's own, or (with a rig override) a copy with that rig,
    made once and reused while the source log and the rig file are unchanged."""
    if item.rig is None:
        return item.log
    from ballcal.replay.stages import content_digest
    from ballcal.schemas import load_rig
    from ballcal.schemas.safeio import write_text_atomic

    rig = load_rig(item.rig)
    copy = run_dir / item.log.name
    record = run_dir / (item.log.name + ".rig.json")
    try:
        old = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        old = {}
    cache = old.get("cache") if isinstance(old, dict) else None
    cache = cache if isinstance(cache, dict) else {}
    want = {
        "source_sha256": content_digest(item.log, cache),
        "rig_sha256": content_digest(item.rig),
    }
    if (
        copy.is_file()
        and all(old.get(k) == v for k, v in want.items())
        and old.get("copy_sha256") == content_digest(copy, cache)
    ):
        return copy
    copy_log_with_rig(item.log, copy, rig)
    doc = {**want, "copy_sha256": content_digest(copy, cache), "cache": cache}
    write_text_atomic(record, json.dumps(doc, indent=1) + "\n")
    return copy


def _sensor_warnings(name: str, warnings: Iterable[str]) -> list[str]:
    """The warnings that name ``name`` as their subject (``name: ...``) or in a pair
    (``a/b: ...``)."""
    out = []
    for w in warnings:
        head = w.split(":", 1)[0]
        if name in head.split("/"):
            out.append(w)
    return out


def _detections(centres: Path) -> dict[str, dict[str, int]]:
    """sensor -> {frames, detections} from a centres log's detection summary."""
    from ballcal.detect.log import SUMMARY_METADATA
    from ballcal.schemas import open_log

    meta = open_log(centres).metadata.get(SUMMARY_METADATA, {})
    try:
        summary = json.loads(meta.get("summary_json", "{}"))
    except ValueError:
        return {}
    return {
        str(name): {"frames": int(s.get("frames", 0)), "detections": int(s.get("detections", 0))}
        for name, s in dict(summary.get("sensors", {})).items()
    }


def result_record(
    item: BatchItem,
    doc: dict[str, Any] | None,
    *,
    error: str | None = None,
    detections: dict[str, dict[str, int]] | None = None,
    warnings: Sequence[str] = (),
    stages: dict[str, str] | None = None,
    outputs: dict[str, str] | None = None,
) -> dict[str, Any]:
    """One object of ``results.json``.

    ``log``, ``id``, ``rig`` (the override, or None), ``tags``, ``status`` (``ok`` or
    ``failed``), ``error`` (one line, None when it succeeded), ``stages`` (stage -> ``ran``
    or ``reused``), ``outputs`` (centres log, calibration files), ``reference``,
    ``method``, ``warnings`` (the calibration's and the pipeline's), ``uncalibrated`` and
    ``sensors``: per calibrated sensor its pose as in the calibration JSON
    (``parent_from_child``, ``t_m``, ``rpy_deg``, ``quat_xyzw``), ``uncertainty`` (1σ and
    the 6×6 covariance of the joint solve; None for other methods), ``residuals``,
    ``joint_residuals``, ``points_used``, ``detections`` (frames, detections of its
    images) and the ``warnings`` naming it.
    """
    rec: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "log": str(item.log),
        "id": item.id,
        "rig": None if item.rig is None else str(item.rig),
        "tags": dict(item.tags),
        "status": STATUS_OK if error is None else STATUS_FAILED,
        "error": error,
        "stages": dict(stages or {}),
        "outputs": dict(outputs or {}),
    }
    if doc is None:
        rec.update(reference=None, method=None, warnings=list(warnings), sensors=[])
        rec["uncalibrated"] = []
        return rec
    all_warnings = list(warnings) + [str(w) for w in doc.get("warnings", [])]
    dets = detections or {}
    sensors = []
    for s in doc.get("sensors", []):
        name = str(s["sensor"])
        sensors.append(
            {
                "sensor": name,
                "parent_frame": s.get("parent_frame"),
                "child_frame": s.get("child_frame"),
                "method": s.get("method"),
                "parent_from_child": s.get("parent_from_child"),
                "t_m": s.get("t_m"),
                "rpy_deg": s.get("rpy_deg"),
                "quat_xyzw": s.get("quat_xyzw"),
                "uncertainty": s.get("uncertainty"),
                "residuals": s.get("residuals"),
                "joint_residuals": s.get("joint_residuals"),
                "points_used": s.get("points_used"),
                "detections": dets.get(name),
                "warnings": _sensor_warnings(name, all_warnings),
            }
        )
    rec.update(
        reference=doc.get("reference"),
        method=doc.get("method"),
        warnings=all_warnings,
        uncalibrated=list(doc.get("uncalibrated", [])),
        reference_detections=dets.get(str(doc.get("reference"))),
        sensors=sensors,
    )
    return rec


def failure_line(record: dict[str, Any]) -> str:
    """``LOG: error`` of a failed record (the error alone when it already names the log)."""
    error = str(record.get("error") or "")
    log = str(record["log"])
    return error if error.startswith(log) else f"{log}: {error}"


def one_line(exc: BaseException) -> str:
    """An exception as one line (its first line; the class name for a non-ballcal one)."""
    from ballcal.schemas import BallcalError

    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if isinstance(exc, BallcalError):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


SHARDS_DIR = "shards"
"""Under a log's run folder: its shard plan (``plan.json``) and detected shards."""

FAULT_ENV = "BALLCAL_BATCH_FAULT"
"""Test hook: ``NAME[:TIMES]`` makes the worker detecting the log named ``NAME`` (or one of
its shards) exit abruptly (``os._exit``) after its first frame batch, the first ``TIMES``
times (default 1; counted by ``fault-died-K`` files in the log's run folder)."""

FAULT_EXIT = 70


@dataclass(frozen=True)
class Sharding:
    """How the batch shards a long log's detection: ``length`` seconds of log time per
    shard (a log longer than that), or :data:`AUTO`: as many shards as the log and
    ``workers`` (the batch's requested worker count) give
    (:func:`detect.shards.auto_shard_ns`). A function of the log and these alone."""

    length: float | Literal["auto"]
    workers: int = 1


def _sharding(shard_s: float | Sharding | None) -> Sharding | None:
    """``shard_s`` as a :class:`Sharding` (a bare number: that length)."""
    return shard_s if shard_s is None or isinstance(shard_s, Sharding) else Sharding(shard_s)


class ShardsPendingError(Exception):
    """A long log's detection waits for its time shards (raised through ``run_pipeline``
    by the batch's detection stage; the driver runs the shards, then the log again)."""

    def __init__(self, shards: int, missing: list[int]) -> None:
        super().__init__(f"{len(missing)} of {shards} shards to detect")
        self.shards = shards
        self.missing = missing


def _fault_progress(item: BatchItem, run_dir: Path) -> Callable[[int, int], None] | None:
    """The progress callback of :data:`FAULT_ENV` for this item (None: not armed)."""
    spec = os.environ.get(FAULT_ENV, "")
    name, _, times = spec.partition(":")
    if not spec or name != item.log.name:
        return None
    limit = int(times or 1)

    def progress(done: int, total: int) -> None:
        died = len(list(run_dir.glob("fault-died-*")))
        if died < limit and done < total:
            (run_dir / f"fault-died-{died}").write_text(f"{os.getpid()}\n")
            os._exit(FAULT_EXIT)

    return progress


def _log_span_ns(path: Path) -> int | None:
    """Log time from the first to the last message (from the MCAP summary), or None."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # no or damaged summary: the planner reads the messages
        return None
    stats = None if summary is None else summary.statistics
    if stats is None or not stats.message_count:
        return None
    return int(stats.message_end_time - stats.message_start_time)


class _BatchDetect:
    """The batch's detection stage of one log (``run_pipeline(detect=...)``): the whole
    log in this process, or — with ``shard_s`` and a longer log — its time shards, which
    the driver runs as separate tasks (:class:`ShardsPendingError`) and this merges when they
    are all there (:func:`detect.shards.merge_shards`: the same file as one run). Shards
    that disagree with the log as the merge reads it (say a damaged chunk the index-based
    plan could not see) are dropped and the log is detected whole: sharding never changes
    the centres log."""

    def __init__(self, item: BatchItem, run_dir: Path, shard_s: float | Sharding | None) -> None:
        self.item = item
        self.run_dir = run_dir
        self.sharding = _sharding(shard_s)
        self.shards = 0
        """Shards merged by this call (0: the whole log in one task, or not run)."""

    def __call__(
        self, log_path: Path, centres: Path, options: RunOptions, provenance: dict[str, str]
    ) -> None:
        import shutil

        from ballcal.detect import DetectError, detect_log

        kwargs = _detect_kwargs(options, provenance)
        shards = None
        sharding = self.sharding
        if sharding is not None:
            if sharding.length == AUTO:
                worth = sharding.workers > 1  # else one task (the planner says how many)
            else:
                span = _log_span_ns(log_path)
                worth = span is None or span >= sharding.length * 1e9
            if worth:
                shards = _load_or_plan(log_path, self.run_dir, provenance, sharding)
        if shards is None or len(shards[1]) <= 1:
            # a plan of one shard, or (a whole task) shards that failed: none are used
            shutil.rmtree(self.run_dir / SHARDS_DIR, ignore_errors=True)
            detect_log(
                log_path, centres, progress=_fault_progress(self.item, self.run_dir), **kwargs
            )
            return
        from ballcal.detect.shards import load_shard, merge_shards

        key, plan = shards
        results, missing = [], []
        for shard in plan:
            got = load_shard(_shard_file(self.run_dir, shard.index), key)
            if got is None:
                missing.append(shard.index)
            else:
                results.append(got)
        if missing:
            raise ShardsPendingError(len(plan), missing)
        try:
            merge_shards(log_path, centres, results, **kwargs)
            self.shards = len(plan)
        except DetectError:  # the shards disagree with the log's read: detect it whole
            detect_log(log_path, centres, **kwargs)
        shutil.rmtree(self.run_dir / SHARDS_DIR, ignore_errors=True)  # kept in the centres log


def _detect_kwargs(options: RunOptions, provenance: dict[str, str]) -> dict[str, Any]:
    """``detect_log`` keywords of the pipeline's detection stage (one process)."""
    return {
        "detector": options.detector,
        "model_path": options.model_path,
        "radius_m": options.radius_m,
        "config": options.detect_config,
        "provenance": provenance,
    }


def _shard_file(run_dir: Path, index: int) -> Path:
    return run_dir / SHARDS_DIR / f"{index:05d}.pkl"


def _load_or_plan(
    log_path: Path, run_dir: Path, provenance: dict[str, str], sharding: Sharding
) -> tuple[str, list[Any]]:
    """(plan key, shards) of this log for this detection stage: ``shards/plan.json``
    when it was made for the same stage key, log and shard length (with ``auto``: worker
    count), else a new plan."""
    from ballcal.detect.shards import plan_key, plan_shards, shard_from_json
    from ballcal.schemas.safeio import write_text_atomic

    path = run_dir / SHARDS_DIR / "plan.json"
    stage_key = provenance.get("stage_key", "")
    auto = sharding.length == AUTO
    want: dict[str, Any] = {
        "stage_key": stage_key,
        "log": str(log_path),
        "shard_s": sharding.length,
        "workers": sharding.workers if auto else None,
    }
    doc = _read_json(path)
    if isinstance(doc, dict) and all(doc.get(k) == v for k, v in want.items()):
        try:
            return str(doc["key"]), [shard_from_json(s) for s in doc["shards"]]
        except (KeyError, TypeError, ValueError):
            pass
    shards = plan_shards(log_path, sharding.length, workers=sharding.workers)
    key = plan_key(stage_key, shards)
    (run_dir / SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    doc = {**want, "key": key, "shards": [s.to_json() for s in shards]}
    write_text_atomic(path, json.dumps(doc) + "\n")
    return key, shards


def process_item(
    item: BatchItem, options: RunOptions, out_dir: Path, shard_s: float | Sharding | None = None
) -> dict[str, Any]:
    """Run the pipeline on one log and write its ``result.json``; never raises for a
    bad log (the record says ``failed`` and why). Returns the record, with ``seconds``
    (wall time of this log) and ``frames`` (image frames detected or reused). With
    ``shard_s`` (seconds, or a :class:`Sharding`), a log longer than that whose detection
    is stale returns instead a record with ``status: sharded`` and the ``missing``
    shards (nothing written): the driver detects them (:func:`process_shard`) and calls
    this again to merge them."""
    with _one_thread_per_log():
        return _process_item(item, options, out_dir, shard_s)


def process_shard(
    item: BatchItem, options: RunOptions, out_dir: Path, index: int
) -> dict[str, Any]:
    """Detect shard ``index`` of a log planned by :func:`process_item` and save it in
    the log's run folder. Returns ``{id, shard, frames, seconds}``, and ``error`` (one
    line) when it failed; a shard already saved for this plan is not detected again."""
    from ballcal.detect.shards import detect_shard, load_shard, save_shard, shard_from_json

    t0 = time.monotonic()
    cpu0 = time.process_time()
    run_dir = out_dir / RUNS_DIR / item.id
    rec: dict[str, Any] = {"id": item.id, "shard": index, "frames": 0}
    try:
        with _one_thread_per_log():
            doc = _read_json(run_dir / SHARDS_DIR / "plan.json")
            if not isinstance(doc, dict):
                raise ReplayError(f"{run_dir / SHARDS_DIR}: the shard plan is gone")
            key = str(doc["key"])
            path = _shard_file(run_dir, index)
            if load_shard(path, key) is None:
                shard = shard_from_json(doc["shards"][index])
                opts = replace(options, out_dir=None)
                results = detect_shard(
                    Path(doc["log"]),
                    shard,
                    progress=_fault_progress(item, run_dir),
                    **{k: v for k, v in _detect_kwargs(opts, {}).items() if k != "provenance"},
                )
                save_shard(path, key, results)
                rec["frames"] = shard.frames
    except Exception as exc:  # reported as the log's failure
        rec["error"] = one_line(exc)
    rec["seconds"] = round(time.monotonic() - t0, 3)
    rec["cpu_s"] = round(time.process_time() - cpu0, 3)
    return rec


def _one_thread_per_log() -> Any:
    """Limit the BLAS/OpenMP thread pools (numpy's and scipy's OpenBLAS) to one thread for
    one log: the batch's parallelism is across logs, and two workers each spinning two BLAS
    threads on two cores run slower than one worker (Ray sets ``OMP_NUM_THREADS=1`` in its
    workers likewise). The libraries are loaded first so that the limit reaches them."""
    import numpy  # noqa: F401 - loads numpy's BLAS
    import scipy.linalg  # noqa: F401 - loads scipy's BLAS (the joint solve's)
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _process_item(
    item: BatchItem, options: RunOptions, out_dir: Path, shard_s: float | Sharding | None = None
) -> dict[str, Any]:
    t0 = time.monotonic()
    cpu0 = time.process_time()
    run_dir = out_dir / RUNS_DIR / item.id
    lines: list[str] = []
    record: dict[str, Any]
    try:
        from ballcal.replay.pipeline import run_pipeline

        run_dir.mkdir(parents=True, exist_ok=True)
        log = _rigged_log(item, run_dir)
        detect = _BatchDetect(item, run_dir, shard_s)
        result = run_pipeline(
            log, replace(options, out_dir=run_dir, quiet=True), say=lines.append, detect=detect
        )
        doc = json.loads(result.calib_json.read_text(encoding="utf-8"))
        detections = _detections(result.centres)
        record = result_record(
            item,
            doc,
            detections=detections,
            warnings=[w.removeprefix("warning: ") for w in lines if w.startswith("warning: ")],
            stages={s.name: "ran" if s.ran else "reused" for s in result.stages},
            outputs={
                "centres": str(result.centres),
                "calib_yaml": str(result.calib_yaml),
                "calib_json": str(result.calib_json),
                "run_report": str(result.report),
            },
        )
        record["frames"] = sum(d["frames"] for d in detections.values())
        record["shards"] = detect.shards
    except ShardsPendingError as pending:
        return {
            "id": item.id,
            "status": STATUS_SHARDED,
            "shards": pending.shards,
            "missing": pending.missing,
        }
    except Exception as exc:  # one log's failure (any cause) must not end the batch
        record = result_record(
            item,
            None,
            error=one_line(exc),
            warnings=[w.removeprefix("warning: ") for w in lines if w.startswith("warning: ")],
        )
        record["frames"] = 0
    record["seconds"] = round(time.monotonic() - t0, 3)
    record["cpu_s"] = round(time.process_time() - cpu0, 3)
    _write_result(run_dir, record)
    return record


def _write_result(run_dir: Path, record: dict[str, Any]) -> None:
    from ballcal.schemas.safeio import write_text_atomic

    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(run_dir / RESULT_FILE, json.dumps(record, indent=1) + "\n")
    except OSError as exc:
        print(f"warning: {run_dir / RESULT_FILE}: cannot write: {exc.strerror}", file=sys.stderr)


# --------------------------------------------------------------------------- engines

Done = Callable[[BatchItem, dict[str, Any]], None]
"""Called in the driver as each log finishes, with its record."""

WORKER_DIED = "the worker process died while processing this log (killed or out of memory)"


@dataclass(frozen=True)
class Task:
    """One unit of work on a worker: a log (``shard`` None: :func:`process_item`) or one
    time shard of a log's detection (:func:`process_shard`)."""

    item: BatchItem
    shard: int | None = None
    whole: bool = False
    """A log task that detects the log in one task (its shards failed)."""


def run_task(
    task: Task, options: RunOptions, out_dir: Path, shard_s: float | Sharding | None
) -> dict[str, Any]:
    """What a worker runs for a :class:`Task` (both engines)."""
    if task.shard is None:
        return process_item(task.item, options, out_dir, None if task.whole else shard_s)
    return process_shard(task.item, options, out_dir, task.shard)


class Scheduler:
    """The driver's queue of :class:`Task` s: a log's record is final (``on_done``)
    unless it asks for shards; the shards go first in the queue (a long log spreads over
    the free workers), and when the last of them is detected the log is queued again to
    merge them and calibrate. When a shard fails (an error, not a dying worker: e.g. a
    damaged chunk in its window, which the index-based plan could not see), its log is
    detected in one task instead (``whole``), which gives the single run's result or the
    log's own error. A task whose worker died is given one more try; one that
    was in flight when a worker died twice is run alone (``isolate``: a local pool cannot
    tell which of its workers died), and its log fails if it dies there too (or at once
    when the engine knows the task and has retried it: Ray)."""

    def __init__(self, items: Sequence[BatchItem], out_dir: Path, on_done: Done) -> None:
        from collections import deque

        self.queue: deque[Task] = deque(Task(it) for it in items)
        self.out_dir = out_dir
        self.on_done = on_done
        self.deaths: dict[tuple[str, int | None], int] = {}
        self.shards_left: dict[str, set[int]] = {}
        self.isolate: list[Task] = []
        self.shard_rounds: dict[str, int] = {}
        self.finished: set[str] = set()
        self.whole: set[str] = set()
        """Logs detected in one task because a shard failed."""

    def result(self, task: Task, record: dict[str, Any]) -> None:
        """A task's return value."""
        it = task.item
        if it.id in self.finished or (task.shard is not None and it.id in self.whole):
            return
        if task.shard is None and record.get("status") == STATUS_SHARDED:
            missing = [int(i) for i in record["missing"]]
            rounds = self.shard_rounds[it.id] = self.shard_rounds.get(it.id, 0) + 1
            if rounds > 2:  # its shards were detected and saved, yet are not read back
                where = self.out_dir / RUNS_DIR / it.id / SHARDS_DIR
                self._fail(it, f"{where}: the detected shards cannot be read back")
                return
            self.shards_left[it.id] = set(missing)
            self.queue.extendleft(Task(it, i) for i in reversed(missing))
        elif task.shard is None:
            self._final(it, record)
        elif record.get("error"):
            self._whole(it)
        else:
            left = self.shards_left.get(it.id, set())
            left.discard(task.shard)
            if not left:
                self.queue.appendleft(Task(it))

    def died(self, task: Task, since: float, *, final: bool = False, alone: bool = False) -> None:
        """The worker running ``task`` died, or a worker of its pool (broken since
        ``since``, ``time.time()``); ``final``: the engine already retried it; ``alone``:
        it was the only task in flight."""
        it = task.item
        if it.id in self.finished or (task.shard is not None and it.id in self.whole):
            return
        result_file = self.out_dir / RUNS_DIR / it.id / RESULT_FILE
        recorded = _read_json(result_file)
        if (
            task.shard is None
            and isinstance(recorded, dict)
            and recorded.get("id") == it.id
            and _fresh(result_file, since)
        ):
            self._final(it, recorded)  # it finished (and wrote its result) before the pool broke
            return
        key = (it.id, task.shard)
        self.deaths[key] = self.deaths.get(key, 0) + 1
        if final or (alone and self.deaths[key] >= 2):
            self._fail(it, WORKER_DIED)
        elif self.deaths[key] >= 2:
            self.isolate.append(task)
        else:
            self.queue.appendleft(task)

    def _whole(self, it: BatchItem) -> None:
        """Detect ``it`` in one task: drop its queued shards, queue the log first."""
        from collections import deque

        self.whole.add(it.id)
        self.shards_left.pop(it.id, None)
        self.queue = deque(t for t in self.queue if t.item.id != it.id)
        self.queue.appendleft(Task(it, whole=True))

    def _fail(self, it: BatchItem, error: str) -> None:
        record = result_record(it, None, error=error)
        record.update(frames=0, seconds=0.0)
        _write_result(self.out_dir / RUNS_DIR / it.id, record)
        self._final(it, record)

    def _final(self, it: BatchItem, record: dict[str, Any]) -> None:
        self.finished.add(it.id)
        self.shards_left.pop(it.id, None)
        self.on_done(it, record)


PRELOAD = (
    "numpy",
    "scipy.linalg",
    "scipy.sparse",
    "scipy.optimize",
    "cv2",
    "onnxruntime",
    "mcap.reader",
    "ballcal.replay.batch",
    "ballcal.replay.pipeline",
    "ballcal.replay.calibio",
    "ballcal.detect",
    "ballcal.calibrate",
    "ballcal.replay.batch_worker",
)
"""Modules the forkserver imports once, so that every pool worker (and a worker that
replaces a dead one) starts with them loaded instead of importing them again; the last,
:mod:`replay.batch_worker`, also builds the detector's per-process tables."""


def _local_context() -> Any:
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))  # takes effect when the forkserver starts
    return ctx


def start_local_engine() -> None:
    """Start the local engine's forkserver now and wait until it has imported
    :data:`PRELOAD` (it forks one process), rather than when the first pool of
    ``workers > 1`` starts; quick when it runs already. ``bench/batch_scaling.py`` times
    it apart, as it times ``ray.init``."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=_local_context()) as pool:
        pool.submit(os.getpid).result()


def run_local(
    items: Sequence[BatchItem],
    options: RunOptions,
    out_dir: Path,
    *,
    workers: int,
    on_done: Done,
    shard_s: float | Sharding | None = None,
) -> None:
    """Process ``items`` on a pool of ``workers`` processes (``workers == 1``: in this
    process). A pool broken by a dying worker is restarted for the unfinished tasks;
    a task whose worker died twice fails its log."""
    sched = Scheduler(items, out_dir, on_done)
    if workers == 1:
        while sched.queue:
            task = sched.queue.popleft()
            sched.result(task, run_task(task, options, out_dir, shard_s))
        return
    while sched.queue or sched.isolate:
        since = time.time()
        alone = sched.isolate.pop(0) if sched.isolate else None
        broken = _pool_round(sched, options, out_dir, workers=workers, shard_s=shard_s, alone=alone)
        for task in broken:
            sched.died(task, since, alone=alone is not None)


def _pool_round(
    sched: Scheduler,
    options: RunOptions,
    out_dir: Path,
    *,
    workers: int,
    shard_s: float | Sharding | None,
    alone: Task | None = None,
) -> list[Task]:
    """Run the scheduler's tasks on one process pool until the queue is empty or the
    pool breaks (``alone``: only that task, on a pool of one); returns the tasks in
    flight when it broke."""
    import contextlib
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    pending: dict[Future[dict[str, Any]], Task] = {}
    broken: list[Task] = []
    if alone is not None:
        workers = 1
    with ProcessPoolExecutor(max_workers=workers, mp_context=_local_context()) as pool:
        if alone is not None:
            pending[pool.submit(run_task, alone, options, out_dir, shard_s)] = alone
        while (sched.queue and alone is None) or pending:
            # at most 2 tasks per worker in flight: a pool that breaks loses few submissions,
            # and shards queued later still go first
            with contextlib.suppress(BrokenProcessPool):
                while sched.queue and alone is None and len(pending) < 2 * workers:
                    task = sched.queue.popleft()
                    pending[pool.submit(run_task, task, options, out_dir, shard_s)] = task
            if not pending:
                break
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                task = pending.pop(fut)
                try:
                    record = fut.result()
                except BrokenProcessPool:
                    broken.append(task)
                    continue
                sched.result(task, record)
            if broken:
                broken.extend(pending.values())  # the pool is gone: nothing else comes back
                break
    return broken


def _fresh(path: Path, since: float) -> bool:
    """True if ``path`` was written at or after ``since`` (``time.time()``)."""
    try:
        return path.stat().st_mtime >= since
    except OSError:
        return False


def run_ray(
    items: Sequence[BatchItem],
    options: RunOptions,
    out_dir: Path,
    *,
    address: str | None,
    workers: int,
    on_done: Done,
    shard_s: float | Sharding | None = None,
) -> None:
    """Process ``items`` as Ray tasks (one CPU each). ``address``: a running cluster
    (``ray://HOST:10001`` or ``HOST:6379``, or ``auto``); None: a local Ray with
    ``workers`` CPUs, started for this batch and stopped after it. A task whose worker
    dies is retried once by Ray, then its log is reported failed."""
    try:
        import ray
    except ImportError as exc:
        raise ReplayError(
            "--engine ray needs Ray: pip install 'ballcal[ray]' (or use --engine local)"
        ) from exc
    started = False
    if not ray.is_initialized():
        try:
            if address is None:
                ray.init(
                    num_cpus=workers,
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                )
            else:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
        except Exception as exc:  # ConnectionError, RuntimeError, ... from the cluster
            where = f"--address {address}" if address else "a local Ray"
            raise ReplayError(f"cannot start {where}: {one_line(exc)}") from exc
        started = True
    try:
        sched = Scheduler(items, out_dir, on_done)
        remote = ray.remote(num_cpus=1, max_retries=1)(run_task)
        opts_ref = ray.put(options)
        # 2 tasks per CPU in flight, so that shards queued later go before the other logs
        cap = 2 * max(int(ray.cluster_resources().get("CPU", workers)), 1)
        pending: dict[Any, Task] = {}
        while sched.queue or pending:
            while sched.queue and len(pending) < cap:
                task = sched.queue.popleft()
                pending[remote.remote(task, opts_ref, out_dir, shard_s)] = task
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                task = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except ray.exceptions.RayError:
                    sched.died(task, time.time(), final=True)
                    continue
                sched.result(task, record)
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------- the batch


@dataclass
class BatchSummary:
    """What :func:`run_batch` did."""

    out_dir: Path
    results: list[dict[str, Any]]
    """One record per item, in input order (as in ``results.json``)."""
    processed: int
    """Logs run in this call (the rest kept their earlier result: ``--retry-failed``)."""
    seconds: float
    frames: int

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The records with ``status: failed``."""
        return [r for r in self.results if r["status"] != STATUS_OK]


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def load_plan(out_dir: Path) -> list[BatchItem]:
    """The items of a previous batch in ``out_dir`` (its ``batch.json``)."""
    plan_path = out_dir / PLAN_FILE
    doc = _read_json(plan_path)
    if not isinstance(doc, dict) or not isinstance(doc.get("items"), list):
        raise ReplayError(
            f"{plan_path}: no previous batch here (run `ballcal batch INPUT... -o {out_dir}` first)"
        )
    return [BatchItem.from_json(d, str(plan_path)) for d in doc["items"]]


def _prepare_out_dir(out_dir: Path) -> None:
    try:
        (out_dir / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReplayError(f"-o {out_dir}: cannot create the output folder: {exc.strerror}") from exc


RUN_FACTS = ("seconds", "cpu_s", "frames", "shards")
"""Keys of a log's ``result.json`` that describe this run, not the result (not in
``results.json``): wall and CPU seconds of its task, frames detected, shards merged."""


def _public(record: dict[str, Any]) -> dict[str, Any]:
    """A record as in ``results.json``: without this run's facts (timings, frames
    detected in this run, shards merged)."""
    return {k: v for k, v in record.items() if k not in RUN_FACTS}


def run_batch(
    items: Sequence[BatchItem] | None,
    options: RunOptions,
    out_dir: Path,
    *,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    retry_failed: bool = False,
    progress: bool | None = None,
    quiet: bool = False,
    stream: TextIO | None = None,
    shard_s: float | Literal["auto"] | None = None,
) -> BatchSummary:
    """Process every item (or, with ``retry_failed``, the failed and unfinished items of
    the batch already in ``out_dir``) and write ``results.json`` / ``results.csv``.

    ``options``: the pipeline options of every log (their ``out_dir`` and ``workers``
    are replaced: each log gets its run folder and one detection process). ``progress``:
    draw a progress bar (None: when ``stream`` is a terminal); without one, one line per
    finished log is printed instead; ``quiet``: neither. ``shard_s``: detect each log
    longer than this many seconds (log time) in time shards of that length, spread over
    the workers (:mod:`detect.shards`; the centres log is the same file as without);
    :data:`AUTO`: each log in as many shards as its length and ``workers`` give (one
    task for a short log or one worker), the same plan under any load.
    """
    if engine not in ENGINES:
        raise ReplayError(f"--engine {engine!r}: expected one of {', '.join(ENGINES)}")
    if workers < 1:
        raise ReplayError(f"--workers must be >= 1, got {workers}")
    if shard_s is not None and shard_s != AUTO and not (0 < shard_s < float("inf")):
        raise ReplayError(f"--shard-s {shard_s}: expected a positive number of seconds or auto")
    sharding = None if shard_s is None else Sharding(shard_s, workers)
    out_dir = Path(os.path.abspath(out_dir))  # Ray workers may run in another folder
    stream = stream if stream is not None else sys.stderr
    if retry_failed:
        if items:
            raise ReplayError("--retry-failed takes the logs of the previous batch; give no INPUT")
        plan = load_plan(out_dir)
        todo = []
        done_before: dict[str, dict[str, Any]] = {}
        for it in plan:
            rec = _read_json(out_dir / RUNS_DIR / it.id / RESULT_FILE)
            if isinstance(rec, dict) and rec.get("status") == STATUS_OK and rec.get("id") == it.id:
                done_before[it.id] = rec
            else:
                todo.append(it)
    else:
        if not items:
            raise ReplayError("no logs to process")
        plan = list(items)
        todo = list(plan)
        done_before = {}
        _prepare_out_dir(out_dir)
        from ballcal.schemas.safeio import write_text_atomic

        write_text_atomic(
            out_dir / PLAN_FILE,
            json.dumps({"items": [it.to_json() for it in plan]}, indent=1) + "\n",
        )
    opts = replace(options, workers=1, quiet=True, out_dir=None)
    records: dict[str, dict[str, Any]] = dict(done_before)
    t0 = time.monotonic()
    frames = 0
    with _BatchProgress(len(todo), stream=stream, enabled=progress, quiet=quiet) as bar:

        def on_done(it: BatchItem, record: dict[str, Any]) -> None:
            nonlocal frames
            records[it.id] = record
            frames += int(record.get("frames", 0))
            bar.advance(it, record, frames)

        if todo:
            if engine == "local":
                run_local(todo, opts, out_dir, workers=workers, on_done=on_done, shard_s=sharding)
            else:
                run_ray(
                    todo,
                    opts,
                    out_dir,
                    address=address,
                    workers=workers,
                    on_done=on_done,
                    shard_s=sharding,
                )
    results = [_public(records[it.id]) for it in plan if it.id in records]
    write_results(out_dir, results)
    return BatchSummary(
        out_dir=out_dir,
        results=results,
        processed=len(todo),
        seconds=time.monotonic() - t0,
        frames=frames,
    )


class _BatchProgress:
    """Progress over the batch: a tqdm bar (logs done, rate, ETA, frames) on a terminal;
    elsewhere one line per finished log."""

    def __init__(
        self, total: int, *, stream: TextIO, enabled: bool | None, quiet: bool = False
    ) -> None:
        self.total = total
        self.quiet = quiet
        self.stream = stream
        self.done = 0
        self.failed = 0
        tty = bool(getattr(stream, "isatty", lambda: False)())
        self.bar_on = not quiet and (tty if enabled is None else enabled)
        self.bar: Any = None

    def __enter__(self) -> _BatchProgress:
        if self.bar_on:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total, unit="log", file=self.stream, dynamic_ncols=True, desc="batch"
            )
        return self

    def advance(self, item: BatchItem, record: dict[str, Any], frames: int) -> None:
        self.done += 1
        self.failed += record["status"] != STATUS_OK
        line = f"[{self.done}/{self.total}] {record['status']:<6} "
        line += failure_line(record) if record.get("error") else str(item.log)
        if self.bar is not None:
            if record["status"] != STATUS_OK:
                self.bar.write(line, file=self.stream)
            self.bar.set_postfix(frames=frames, failed=self.failed, refresh=False)
            self.bar.update(1)
        elif not self.quiet:
            self.stream.write(line + "\n")
            self.stream.flush()

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------------- tables


def write_results(out_dir: Path, results: Sequence[dict[str, Any]]) -> None:
    """``results.json`` (the records) and ``results.csv`` (one row per log and sensor)."""
    from ballcal.schemas.safeio import write_text_atomic

    try:
        write_text_atomic(out_dir / RESULTS_JSON, json.dumps(list(results), indent=1) + "\n")
        write_text_atomic(out_dir / RESULTS_CSV, results_csv(results))
    except OSError as exc:
        raise ReplayError(f"{out_dir}: cannot write the results: {exc.strerror}") from exc


def _csv_rows(results: Sequence[dict[str, Any]], tag_names: list[str]) -> Iterator[list[Any]]:
    for r in results:
        tags = [r.get("tags", {}).get(t, "") for t in tag_names]
        base = [r["log"], r["id"], r["status"], r.get("error") or ""]
        if not r.get("sensors"):
            yield tags + base + [""] * (len(CSV_COLUMNS) - len(base))
            continue
        for s in r["sensors"]:
            unc = s.get("uncertainty") or {}
            t_sig = unc.get("t_sigma_mm") or ["", "", ""]
            r_sig = unc.get("rpy_sigma_deg") or ["", "", ""]
            res = s.get("joint_residuals") or s.get("residuals") or {}
            det = s.get("detections") or {}
            yield (
                tags
                + base
                + [s["sensor"], s.get("parent_frame"), s.get("method")]
                + list(s.get("t_m") or ["", "", ""])
                + list(s.get("rpy_deg") or ["", "", ""])
                + list(t_sig)
                + list(r_sig)
                + [
                    s.get("points_used", ""),
                    res.get("rms_mm", ""),
                    det.get("frames", ""),
                    det.get("detections", ""),
                    " | ".join(s.get("warnings", [])),
                ]
            )


def results_csv(results: Sequence[dict[str, Any]]) -> str:
    """The CSV text of ``results.csv``: tag columns ``tag.NAME`` first (sorted), then
    :data:`CSV_COLUMNS`; a failed log is one row with its error and no sensor."""
    tag_names = sorted({t for r in results for t in r.get("tags", {})})
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([f"tag.{t}" for t in tag_names] + CSV_COLUMNS)
    writer.writerows(_csv_rows(results, tag_names))
    return buf.getvalue()
