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

A log that fails (unreadable, truncated beyond use, no rig, calibration impossible) gets
``status: failed`` and a one-line ``error``; the others go on. A worker process that dies
(killed, out of memory) loses only the log it was working on: the logs it had finished
have their ``result.json``; the local engine restarts its pool and gives each unfinished
log one more try, Ray retries the task (``max_retries=1``); a log whose worker died twice
is reported failed. ``--retry-failed`` re-runs the failed and the unfinished logs of a
previous batch and keeps the rest.

The results do not depend on the engine or the worker count: each log is processed by
the same function, alone, with one detection process, and the tables are ordered by input.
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
from typing import TYPE_CHECKING, Any, TextIO

from ballcal.replay.errors import ReplayError

if TYPE_CHECKING:
    from ballcal.replay.pipeline import RunOptions
    from ballcal.schemas import Rig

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


def process_item(item: BatchItem, options: RunOptions, out_dir: Path) -> dict[str, Any]:
    """Run the pipeline on one log and write its ``result.json``; never raises for a
    bad log (the record says ``failed`` and why). Returns the record, with ``seconds``
    (wall time of this log) and ``frames`` (image frames detected or reused)."""
    with _one_thread_per_log():
        return _process_item(item, options, out_dir)


def _one_thread_per_log() -> Any:
    """Limit the BLAS/OpenMP thread pools (numpy's and scipy's OpenBLAS) to one thread for
    one log: the batch's parallelism is across logs, and two workers each spinning two BLAS
    threads on two cores run slower than one worker (Ray sets ``OMP_NUM_THREADS=1`` in its
    workers likewise). The libraries are loaded first so that the limit reaches them."""
    import numpy  # noqa: F401 - loads numpy's BLAS
    import scipy.linalg  # noqa: F401 - loads scipy's BLAS (the joint solve's)
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _process_item(item: BatchItem, options: RunOptions, out_dir: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    run_dir = out_dir / RUNS_DIR / item.id
    lines: list[str] = []
    record: dict[str, Any]
    try:
        from ballcal.replay.pipeline import run_pipeline

        run_dir.mkdir(parents=True, exist_ok=True)
        log = _rigged_log(item, run_dir)
        result = run_pipeline(log, replace(options, out_dir=run_dir, quiet=True), say=lines.append)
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
    except Exception as exc:  # one log's failure (any cause) must not end the batch
        record = result_record(
            item,
            None,
            error=one_line(exc),
            warnings=[w.removeprefix("warning: ") for w in lines if w.startswith("warning: ")],
        )
        record["frames"] = 0
    record["seconds"] = round(time.monotonic() - t0, 3)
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


def _local_context() -> Any:
    import multiprocessing as mp

    return mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")


def run_local(
    items: Sequence[BatchItem],
    options: RunOptions,
    out_dir: Path,
    *,
    workers: int,
    on_done: Done,
) -> None:
    """Process ``items`` on a pool of ``workers`` processes (``workers == 1``: in this
    process). A pool broken by a dying worker is restarted for the unfinished logs;
    a log whose worker died twice is reported failed."""
    if workers == 1:
        for item in items:
            on_done(item, process_item(item, options, out_dir))
        return
    deaths: dict[str, int] = {}
    todo = list(items)
    while todo:
        since = time.time()
        broken, unsubmitted = _pool_round(todo, options, out_dir, workers=workers, on_done=on_done)
        todo = unsubmitted
        for it in broken:
            result_file = out_dir / RUNS_DIR / it.id / RESULT_FILE
            recorded = _read_json(result_file)
            if (
                isinstance(recorded, dict)
                and recorded.get("id") == it.id
                and _fresh(result_file, since)
            ):
                on_done(it, recorded)  # it finished (and wrote its result) before the pool broke
                continue
            deaths[it.id] = deaths.get(it.id, 0) + 1
            if deaths[it.id] >= 2:
                record = result_record(it, None, error=WORKER_DIED)
                record.update(frames=0, seconds=0.0)
                _write_result(out_dir / RUNS_DIR / it.id, record)
                on_done(it, record)
            else:
                todo.append(it)


def _pool_round(
    items: Sequence[BatchItem],
    options: RunOptions,
    out_dir: Path,
    *,
    workers: int,
    on_done: Done,
) -> tuple[list[BatchItem], list[BatchItem]]:
    """Run ``items`` on one process pool: (the items in flight when it broke, the items
    not submitted)."""
    import contextlib
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    pending: dict[Future[dict[str, Any]], BatchItem] = {}
    broken: list[BatchItem] = []
    queue = list(items)
    with ProcessPoolExecutor(max_workers=workers, mp_context=_local_context()) as pool:
        while queue or pending:
            # at most 2 logs per worker in flight: a pool that breaks loses few submissions
            with contextlib.suppress(BrokenProcessPool):
                while queue and not broken and len(pending) < 2 * workers:
                    it = queue.pop(0)
                    pending[pool.submit(process_item, it, options, out_dir)] = it
            if not pending:
                break
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                it = pending.pop(fut)
                try:
                    record = fut.result()
                except BrokenProcessPool:
                    broken.append(it)
                    continue
                on_done(it, record)
    return broken, queue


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
) -> None:
    """Process ``items`` as Ray tasks (one CPU each). ``address``: a running cluster
    (``ray://HOST:10001`` or ``HOST:6379``, or ``auto``); None: a local Ray with
    ``workers`` CPUs, started for this batch and stopped after it. A task whose worker
    dies is retried once by Ray, then reported failed."""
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
        task = ray.remote(num_cpus=1, max_retries=1)(process_item)
        opts_ref = ray.put(options)
        refs = {task.remote(it, opts_ref, out_dir): it for it in items}
        left = list(refs)
        while left:
            ready, left = ray.wait(left, num_returns=1)
            for ref in ready:
                it = refs[ref]
                try:
                    record = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    record = result_record(it, None, error=f"{WORKER_DIED}: {one_line(exc)}")
                    record.update(frames=0, seconds=0.0)
                    _write_result(out_dir / RUNS_DIR / it.id, record)
                on_done(it, record)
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


def _public(record: dict[str, Any]) -> dict[str, Any]:
    """A record as in ``results.json``: without this run's timings."""
    return {k: v for k, v in record.items() if k not in ("seconds", "frames")}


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
) -> BatchSummary:
    """Process every item (or, with ``retry_failed``, the failed and unfinished items of
    the batch already in ``out_dir``) and write ``results.json`` / ``results.csv``.

    ``options``: the pipeline options of every log (their ``out_dir`` and ``workers``
    are replaced: each log gets its run folder and one detection process). ``progress``:
    draw a progress bar (None: when ``stream`` is a terminal); without one, one line per
    finished log is printed instead; ``quiet``: neither.
    """
    if engine not in ENGINES:
        raise ReplayError(f"--engine {engine!r}: expected one of {', '.join(ENGINES)}")
    if workers < 1:
        raise ReplayError(f"--workers must be >= 1, got {workers}")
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
                run_local(todo, opts, out_dir, workers=workers, on_done=on_done)
            else:
                run_ray(todo, opts, out_dir, address=address, workers=workers, on_done=on_done)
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
