"""Time shards of one log's camera detection, detected apart and merged bit for bit.

:func:`detect_log` cuts each camera's frames into batches of :data:`detect.log.BATCH_FRAMES`
consecutive frames (frame indices ``[32 b, 32 b + 32)`` of that camera) and tracks the ball
within a batch only: each batch starts from a fresh ``TrackState`` and seeds every frame
with its frame index, so a batch's observations are a function of its frames and their
indices alone. A shard is a set of whole batches, so no tracker state crosses a shard
boundary and no warm-up frames are needed:

* :func:`plan_shards` takes each camera frame's log time, in the order :func:`detect_log`
  reads them, from the MCAP message index (:func:`indexed_stamps`: the summary's chunk
  index and each chunk's message index records; no chunk is read) or, for a log without
  a usable index (truncated, written without message indexes), by reading the camera
  messages once; and assigns each batch to the time shard of ``shard_s`` seconds (or
  :data:`AUTO`: sized from the log and the worker count, :func:`auto_shard_ns`) that
  holds its first frame. A shard records the log-time window that holds its batches and,
  per camera, the index of the first frame of that camera in the window.
* :func:`detect_shard` reads only the shard's window, rebuilds the frame indices, detects
  its batches exactly as a worker of :func:`detect_log` does (:func:`detect.log._process_batch`)
  and saves them (:func:`save_shard`).
* :func:`merge_shards` runs :func:`detect_log` itself with an executor that answers each
  batch from the shards instead of detecting it (checking that the frames match), so the
  merged centres log is written by the same code, in the same order, from the same
  observations as a single run: byte for byte the same file. LiDAR sweeps and scans are
  not sharded; they are detected during the merge.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import pickle
import struct
from bisect import bisect_left
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ballcal.detect.errors import DetectError
from ballcal.detect.frame import DetectConfig, Observation
from ballcal.detect.log import (
    BATCH_FRAMES,
    DetectSummary,
    Item,
    _init_worker,
    _process_batch,
    check_radius,
    default_model_path,
    detect_log,
    estimate_clip_blurs,
)
from ballcal.schemas import dump_rig, open_log
from ballcal.schemas.rig import Modality

SHARD_FORMAT = 1
"""Version of a saved shard (:func:`save_shard`)."""

AUTO: Literal["auto"] = "auto"
"""``shard_s`` of :func:`plan_shards` (``--shard-s auto``): the shard length from the log
and the worker count (:func:`auto_shard_ns`)."""

AUTO_MIN_SHARD_IMAGES = 16 * BATCH_FRAMES
"""``auto``: a shard holds at least this many camera images (512: several seconds of
detection, against about 0.2 s of a shard task's start-up and its own read)."""

BatchResult = list[tuple[int, int, Observation]]
"""A batch's observations: (frame index, log time ns, observation) per frame."""


@dataclass(frozen=True)
class BatchRef:
    """One batch of one camera: frames ``first_index .. first_index + frames - 1`` of
    ``sensor``, logged from ``first_ns`` to ``last_ns`` (integer ns)."""

    sensor: str
    first_index: int
    frames: int
    first_ns: int
    last_ns: int


@dataclass(frozen=True)
class Shard:
    """Batches detected together: ``batches`` lie in the log-time window ``[start_ns,
    end_ns)``; ``first_index[sensor]`` is the frame index of that camera's first frame in
    the window (its frames before ``start_ns``)."""

    index: int
    start_ns: int
    end_ns: int
    first_index: dict[str, int]
    batches: tuple[BatchRef, ...]

    @property
    def frames(self) -> int:
        """Camera frames detected in this shard."""
        return sum(b.frames for b in self.batches)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (:func:`shard_from_json` reads it back)."""
        return {
            "index": self.index,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "first_index": dict(self.first_index),
            "batches": [dataclasses.asdict(b) for b in self.batches],
        }


def shard_from_json(doc: Mapping[str, Any]) -> Shard:
    """Inverse of :meth:`Shard.to_json`."""
    return Shard(
        index=int(doc["index"]),
        start_ns=int(doc["start_ns"]),
        end_ns=int(doc["end_ns"]),
        first_index={str(k): int(v) for k, v in dict(doc["first_index"]).items()},
        batches=tuple(BatchRef(**b) for b in doc["batches"]),
    )


def indexed_stamps(log_path: str | Path, topics: Mapping[str, str]) -> dict[str, list[int]] | None:
    """name -> the log times (ns) of the messages on each of ``topics`` (topic -> name), in
    the order :meth:`LogReader.messages` yields them (log time, then chunk offset, then
    place in the chunk), from the MCAP index alone: the summary's chunk indexes point at
    each chunk's message index records (a log time and an offset per message), so no
    chunk is read or decompressed. None when the log has no usable index (no summary or
    chunk index, a message index missing or damaged, or counts that disagree with the
    summary's statistics): then the messages must be read."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.opcode import Opcode
    from mcap.reader import make_reader
    from mcap.records import MessageIndex

    try:
        with open(log_path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or not summary.chunk_indexes or summary.statistics is None:
                return None
            ids = {cid: c.topic for cid, c in summary.channels.items() if c.topic in topics}
            entries: dict[int, list[tuple[int, int, int]]] = {cid: [] for cid in ids}
            for chunk in summary.chunk_indexes:
                for cid, offset in chunk.message_index_offsets.items():
                    if cid not in ids:
                        continue
                    f.seek(offset)
                    head = f.read(9)
                    if len(head) != 9 or head[0] != Opcode.MESSAGE_INDEX:
                        return None
                    body = f.read(int.from_bytes(head[1:], "little"))
                    record = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
                    if record.channel_id != cid:
                        return None
                    start = chunk.chunk_start_offset
                    entries[cid].extend((t, start, pos) for t, pos in record.records)
    except (OSError, McapError, ValueError, IndexError, struct.error):
        return None  # a damaged index: the messages are read instead
    counts = summary.statistics.channel_message_counts
    if any(len(entries[cid]) != counts.get(cid, 0) for cid in ids):
        return None  # a chunk without a message index for its channel
    out: dict[str, list[tuple[int, int, int]]] = {name: [] for name in topics.values()}
    for cid, topic in ids.items():
        out[topics[topic]].extend(entries[cid])
    return {name: [t for t, _, _ in sorted(e)] for name, e in out.items()}


def auto_shard_ns(times: Mapping[str, Sequence[int]], workers: int) -> int | None:
    """``--shard-s auto``: the shard length (ns) for a log whose cameras logged frames at
    ``times`` (name -> log times) on ``workers`` workers, or None for one task: the log
    in ``k = min(workers, images // AUTO_MIN_SHARD_IMAGES)`` shards of equal log time
    (k <= 1: one task). A function of the log and the worker count alone."""
    images = sum(len(t) for t in times.values())
    k = min(workers, images // AUTO_MIN_SHARD_IMAGES)
    stamps = [t for ts in times.values() for t in ts]
    if k <= 1 or not stamps:
        return None
    return max(math.ceil((max(stamps) - min(stamps) + 1) / k), 1)


def plan_shards(
    log_path: str | Path, shard_s: float | Literal["auto"], *, workers: int = 1
) -> list[Shard]:
    """The time shards of a log's camera detection, ``shard_s`` seconds each (measured
    from the first camera frame; a batch belongs to the shard of its first frame), or
    with :data:`AUTO` as many as :func:`auto_shard_ns` gives for ``workers``.

    The frame times come from the MCAP message index (:func:`indexed_stamps`) or, when
    the log has none usable (a truncated log read in recovery mode, a log written
    without message indexes), from one read of the camera topics (no detection). A log
    shorter than ``shard_s`` is one shard, and so is a log whose rig has an ``rgbd``
    sensor (its colour and depth streams are paired across batches, which shards do not
    replay: such a log is detected in one task, with the same result). Raises
    ``DetectError`` for ``shard_s <= 0``; a log without a rig raises the schema error of
    :meth:`LogReader.require_rig`.
    """
    if shard_s != AUTO and not (isinstance(shard_s, (int, float)) and shard_s > 0):
        raise DetectError(
            f"shard length {shard_s!r} s: expected a positive number of seconds or 'auto'"
        )
    reader = open_log(log_path)
    rig = reader.require_rig()
    cams = [s for s in rig.sensors if s.modality.is_camera]
    by_topic = {s.topics.image: s.name for s in cams}
    got = None if reader.truncated else indexed_stamps(log_path, by_topic)
    if got is None:
        got = {s.name: [] for s in cams}
        for m in reader.messages(topics=list(by_topic)):
            got[by_topic[m.topic]].append(m.log_time_ns)
    times = {s.name: got.get(s.name, []) for s in cams}
    batches: list[BatchRef] = []
    for name, stamps in times.items():
        for first in range(0, len(stamps), BATCH_FRAMES):
            chunk = stamps[first : first + BATCH_FRAMES]
            batches.append(BatchRef(name, first, len(chunk), chunk[0], chunk[-1]))
    if not batches:
        return []
    t0 = min(b.first_ns for b in batches)
    whole = max(b.last_ns for b in batches) - t0 + 1  # one shard: the whole log
    if shard_s == AUTO:
        shard_ns = auto_shard_ns(times, workers) or whole
    else:
        shard_ns = max(round(shard_s * 1e9), 1)
    if any(s.modality is Modality.RGBD for s in rig.sensors):
        shard_ns = whole
    groups: dict[int, list[BatchRef]] = {}
    for b in batches:
        groups.setdefault((b.first_ns - t0) // shard_ns, []).append(b)
    shards = []
    for index, key in enumerate(sorted(groups)):
        group = groups[key]
        start_ns = min(b.first_ns for b in group)
        end_ns = max(b.last_ns for b in group) + 1
        # each camera's stamps are in the order detection reads them: sorted by log time
        first_index = {name: bisect_left(stamps, start_ns) for name, stamps in times.items()}
        shards.append(Shard(index, start_ns, end_ns, first_index, tuple(group)))
    return shards


def warm_up() -> None:
    """Build what detection builds once per process on first use (the edge refinement's
    blur table, :func:`detect.refine._g_table`: about 0.5-0.8 s of CPU, 5.8 MB,
    deterministic) and load the message classes, so that a process forked after this
    call (a batch worker forked from a warmed-up forkserver) starts its first log warm.
    Detection results are the same with or without it."""
    from ballcal.detect.refine import _g_table
    from ballcal.schemas import message_classes

    _g_table()
    message_classes()


def _model_for(detector: str, model_path: str | Path | None) -> str | None:
    """The model file :func:`detect_log` uses for these options (None: none)."""
    if detector not in ("auto", "onnx"):
        return None
    model = Path(model_path) if model_path is not None else default_model_path()
    if model is None and detector == "onnx":
        raise DetectError("--detector onnx needs a model: pass --model PATH")
    return None if model is None else str(model)


def detect_shard(
    log_path: str | Path,
    shard: Shard,
    *,
    detector: str = "auto",
    model_path: str | Path | None = None,
    radius_m: float | None = None,
    config: DetectConfig | None = None,
    providers: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[tuple[str, int], BatchResult]:
    """Detect the batches of one shard in this process: (sensor, first frame index) ->
    the batch's observations, exactly as :func:`detect_log` computes them with the same
    options. ``progress(done, total)``: called after each batch."""
    reader = open_log(log_path)
    rig = reader.require_rig()
    if radius_m is not None:
        radius_m = check_radius(radius_m)
        rig = dataclasses.replace(rig, ball=dataclasses.replace(rig.ball, radius_m=radius_m))
    model = _model_for(detector, model_path)
    cams = [s for s in rig.sensors if s.modality.is_camera]
    rig, _blurs = estimate_clip_blurs(
        reader, rig, cams, detector=detector, model_path=model, providers=providers, config=config
    )  # the same first pass as detect_log's, from the log's start: the same rig
    _init_worker(dump_rig(rig), detector, model, providers, config)
    by_topic = {s.topics.image: s.name for s in rig.sensors if s.modality.is_camera}
    wanted = {(b.sensor, b.first_index): b for b in shard.batches}
    counters = {name: shard.first_index.get(name, 0) for name in by_topic.values()}
    pending: dict[tuple[str, int], list[Item]] = {}
    out: dict[tuple[str, int], BatchResult] = {}
    for m in reader.messages(topics=list(by_topic), start_ns=shard.start_ns, end_ns=shard.end_ns):
        name = by_topic[m.topic]
        idx = counters[name]
        counters[name] += 1
        key = (name, idx - idx % BATCH_FRAMES)
        ref = wanted.get(key)
        if ref is None:
            continue  # a frame of a batch of another shard
        items = pending.setdefault(key, [])
        items.append((idx, m.log_time_ns, m.schema_name, m.message.SerializeToString()))
        if len(items) == ref.frames:
            if (items[0][1], items[-1][1]) != (ref.first_ns, ref.last_ns):
                raise DetectError(
                    f"{log_path}: shard {shard.index}: the log changed since it was planned"
                )
            out[key] = _process_batch(name, pending.pop(key))
            if progress is not None:
                progress(len(out), len(wanted))
    if len(out) != len(wanted):
        raise DetectError(
            f"{log_path}: shard {shard.index}: {len(wanted) - len(out)} batch(es) not found "
            "in the log (it changed since it was planned)"
        )
    return out


def save_shard(path: Path, key: str, results: Mapping[tuple[str, int], BatchResult]) -> None:
    """Write a shard's results to ``path`` (atomically), tagged with ``key`` (what they
    were computed from: :func:`load_shard` refuses another key)."""
    from ballcal.schemas.safeio import create_temp

    fd, tmp = create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump({"format": SHARD_FORMAT, "key": key, "results": dict(results)}, f)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_shard(path: Path, key: str) -> dict[tuple[str, int], BatchResult] | None:
    """The results saved in ``path`` if they were computed for ``key``, else None
    (missing, unreadable or stale)."""
    try:
        with open(path, "rb") as f:
            doc = pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != SHARD_FORMAT or doc.get("key") != key:
        return None
    results = doc.get("results")
    return results if isinstance(results, dict) else None


def plan_key(stage_key: str, shards: Sequence[Shard]) -> str:
    """SHA-256 (first 16 hex) of a detection stage key and its shard plan: what a saved
    shard must have been computed for."""
    text = json.dumps([stage_key, [s.to_json() for s in shards]], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class _ShardExecutor(Executor):
    """Answers :func:`detect_log`'s batch submissions from detected shards."""

    def __init__(self, results: dict[tuple[str, int], BatchResult]) -> None:
        self.results = results

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        del fn, kwargs
        name, items = args
        fut: Future[Any] = Future()
        got = self.results.pop((name, items[0][0]), None)
        if got is None or [(i, t) for i, t, _ in got] != [(it[0], it[1]) for it in items]:
            fut.set_exception(
                DetectError(f"sensor {name}: frames {items[0][0]}..: no shard detected this batch")
            )
        else:
            fut.set_result(got)
        return fut


def merge_shards(
    log_path: str | Path,
    out_path: str | Path,
    results: Sequence[Mapping[tuple[str, int], BatchResult]],
    **detect_options: Any,
) -> DetectSummary:
    """Write the centres log of ``log_path`` from its shards' ``results`` (every shard of
    its plan) through :func:`detect_log` with ``detect_options`` (the options the shards
    were detected with, plus ``provenance`` etc.): the same file as a single
    ``detect_log`` run. Raises ``DetectError`` when a batch is missing or left over."""
    merged: dict[tuple[str, int], BatchResult] = {}
    for r in results:
        merged.update(r)
    executor = _ShardExecutor(merged)
    summary = detect_log(log_path, out_path, executor=executor, **detect_options)
    if executor.results:
        Path(out_path).unlink(missing_ok=True)
        raise DetectError(
            f"{log_path}: {len(executor.results)} shard batch(es) belong to no batch of the log"
        )
    return summary
