"""Record frame sources into a ballcal capture log.

One reader thread per sensor reads its :class:`~capture.sources.FrameSource`,
encodes the frame (JPEG/PNG for colour, mono and IR; lossless 16UC1 for depth
- OpenCV's encoder runs outside the GIL, so sensors encode in parallel) and
puts it in the sensor's bounded queue; one writer (the calling thread) drains
the queues into the MCAP file. A live source (a device) is never blocked: when
its queue is full the frame is dropped and counted; file sources wait instead.

Timestamps: every image message's header holds the device timestamp; the log
time is the sync clock (``hardware``: the device timestamp, shared by
triggered sensors; ``software``: the host receive time) and the publish time
is the host receive time. Frames whose sync times agree within the tolerance
are grouped into ``ballcal.FrameSet`` messages on ``/capture/frame_sets``;
every frame is written whether or not it is in a set.

``ballcal.CaptureSummary`` on ``/capture/summary`` counts, per sensor, frames
received, written and dropped (with the reasons); it is written every 2 s and
at the end, so even a killed capture keeps its counts up to its last chunk.
Ctrl-C (SIGINT) and SIGTERM stop the readers, drain the queues and close the
file cleanly.
"""

from __future__ import annotations

import contextlib
import queue
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcal.capture.errors import CaptureError
from ballcal.capture.sources import Frame, FrameSource
from ballcal.capture.tap import FrameTap
from ballcal.schemas.rig import Modality, Rig

FRAME_SETS_TOPIC = "/capture/frame_sets"
"""``ballcal.FrameSet``: frames of several sensors taken at one instant."""

_END = object()


@dataclass
class SensorStats:
    """Counters of one sensor. ``received`` = ``written`` + ``dropped`` at the end."""

    received: int = 0
    written: int = 0
    dropped: int = 0
    drop_reasons: Counter[str] = field(default_factory=Counter)
    bytes: int = 0
    last_sync_ns: int = -1
    in_frame_sets: int = 0
    """Frames that joined a frame set (taken together with another sensor's)."""
    first_sync_ns: int = -1

    @property
    def drop_detail(self) -> str:
        """``reason: count; ...``."""
        return "; ".join(f"{k}: {v}" for k, v in sorted(self.drop_reasons.items()))


@dataclass(frozen=True)
class SensorStatus:
    """Live status of one sensor."""

    fps: float
    received: int
    written: int
    dropped: int
    queued: int


@dataclass(frozen=True)
class StatusSnapshot:
    """Live status of a capture, handed to the ``status`` callback."""

    elapsed_s: float
    bytes_written: int
    sensors: dict[str, SensorStatus]

    def line(self) -> str:
        """One terminal line: per-sensor fps and drops, MB written, elapsed."""
        parts = [
            f"{n} {s.fps:4.1f} fps" + (f" drop {s.dropped}" if s.dropped else "")
            for n, s in self.sensors.items()
        ]
        return f"{self.elapsed_s:6.1f} s  {self.bytes_written / 1e6:7.1f} MB  " + "  ".join(parts)


@dataclass
class CaptureResult:
    """What :func:`record` wrote."""

    path: Path
    sync: str
    sensors: dict[str, SensorStats]
    elapsed_s: float = 0.0
    bytes_written: int = 0
    frame_sets: int = 0
    interrupted: bool = False
    error: str | None = None
    warnings: list[str] = field(default_factory=list)
    """Sensors that joined no frame set, or few: their clocks do not line up with the
    others' (``--strict`` makes them an error)."""

    def describe(self) -> str:
        """A few lines for the terminal."""
        head = (
            f"{self.path}: {sum(s.written for s in self.sensors.values())} frames, "
            f"{self.bytes_written / 1e6:.1f} MB in {self.elapsed_s:.1f} s, "
            f"{self.frame_sets} frame sets ({self.sync} sync)"
            + (" [interrupted]" if self.interrupted else "")
        )
        lines = [head]
        for n, s in self.sensors.items():
            lines.append(
                f"  {n:<10} received {s.received:>6}  written {s.written:>6}  "
                f"dropped {s.dropped:>4}" + (f" ({s.drop_detail})" if s.dropped else "")
            )
        lines += [f"WARNING {w}" for w in self.warnings]
        return "\n".join(lines)


FEW_IN_SETS = 0.1
"""A sensor whose frames joined frame sets less often than this is warned about."""


def _frame_set_warnings(stats: Mapping[str, SensorStats], tol_ms: float) -> list[str]:
    """A line per sensor that joined no frame set, or few, with the stamp ranges that
    show why (a clock that does not line up: a video's wall-clock stamps against an image
    folder's file-name stamps, say)."""
    written = {n: st for n, st in stats.items() if st.written > 0}
    if len(written) < 2:
        return []
    out = []
    for n, st in written.items():
        share = st.in_frame_sets / st.written
        if share >= FEW_IN_SETS:
            continue
        others = [o for o in written.values() if o is not st]
        lo = min(o.first_sync_ns for o in others)
        hi = max(o.last_sync_ns for o in others)
        what = "no frame set" if st.in_frame_sets == 0 else f"few frame sets ({100 * share:.0f} %)"
        out.append(
            f"{n} joined {what}: its frames are stamped {st.first_sync_ns * 1e-9:.3f} to "
            f"{st.last_sync_ns * 1e-9:.3f} s, the other sensors' {lo * 1e-9:.3f} to "
            f"{hi * 1e-9:.3f} s (sets need stamps within {tol_ms:g} ms); line the clocks up "
            "with the source's offset_ns or start_ns in the rig"
        )
    return out


def _encode(src: FrameSource, frame: Frame, stamp_ns: int, fmt: str, quality: int) -> Any:
    """The image message of a frame: depth raw; a JPEG/PNG file already in ``fmt`` passed
    through byte for byte (no re-encoding, no generation loss); anything else encoded."""
    from ballcal.schemas.messages import compressed_image, compressed_image_bytes, raw_image

    s = src.sensor
    if s.modality is Modality.DEPTH:
        return raw_image(frame.image, s.frame_id, stamp_ns)
    if frame.encoded is not None and frame.encoding == fmt:
        return compressed_image_bytes(frame.encoded, s.frame_id, stamp_ns, fmt)
    return compressed_image(frame.image, s.frame_id, stamp_ns, fmt=fmt, quality=quality)


class _FrameSets:
    """Online grouping of frames into sets whose sync times agree within ``tol_ns``."""

    def __init__(self, tol_ns: int, sync: str) -> None:
        self.tol_ns = tol_ns
        self.sync = sync
        self.open: list[tuple[int, dict[str, tuple[int, int]]]] = []
        self.count = 0
        self.members: Counter[str] = Counter()

    def add(self, sensor: str, t_ns: int, index: int) -> None:
        best = None
        for k, (t, members) in enumerate(self.open):
            d = abs(t - t_ns)
            if d <= self.tol_ns and sensor not in members and (best is None or d < best[0]):
                best = (d, k)
        if best is None:
            self.open.append((t_ns, {sensor: (t_ns, index)}))
        else:
            self.open[best[1]][1][sensor] = (t_ns, index)

    def close_before(self, t_ns: int | None) -> list[Any]:
        """Sets no frame can join any more (all sensors are past them), as messages."""
        from ballcal.schemas.gen import ballcal_pb2

        keep, out = [], []
        for t, members in self.open:
            if t_ns is None or t < t_ns - self.tol_ns:
                if len(members) >= 2:
                    for name in members:
                        self.members[name] += 1
                    msg = ballcal_pb2.FrameSet(stamp_ns=t, sync=self.sync)
                    for name, (stamp, idx) in members.items():
                        msg.sensors.append(name)
                        msg.frame_stamps_ns.append(stamp)
                        msg.frame_indices.append(idx)
                    out.append(msg)
                    self.count += 1
            else:
                keep.append((t, members))
        self.open = keep
        return out


def record(
    rig: Rig,
    out_path: str | Path,
    sources: Mapping[str, FrameSource],
    *,
    sync: str = "auto",
    tolerance_ms: float | None = None,
    duration_s: float | None = None,
    max_frames: int | None = None,
    queue_frames: int = 16,
    image_format: str = "jpeg",
    jpeg_quality: int = 90,
    status: Callable[[StatusSnapshot], None] | None = None,
    status_interval_s: float = 0.5,
    stop_event: threading.Event | None = None,
    flush_interval_s: float = 1.0,
    handle_signals: bool = True,
    compression: str = "zstd",
    tap: FrameTap | None = None,
) -> CaptureResult:
    """Capture from ``sources`` (sensor name -> source) into ``out_path``.

    Every source is opened before the file is created (a source that does not
    open leaves no file). Stops when every source ends, after ``duration_s``,
    after ``max_frames`` per sensor, on ``stop_event``, or on Ctrl-C/SIGTERM.
    ``sync``: ``hardware``, ``software`` or ``auto`` (hardware when no source
    is live). ``compression``: MCAP chunk compression (``zstd``, ``lz4``, ``none``;
    JPEG frames barely compress). A source failing mid-capture stops the capture;
    the file is closed with everything written so far and ``CaptureError`` is raised.
    ``tap``: a live monitor (:class:`capture.tap.FrameTap`) offered every frame by the
    reader threads before encoding; its messages are written at each status interval and
    at the end; when it asks to stop, the capture stops as on ``stop_event``.
    """
    from ballcal.schemas import LogWriter, camera_calibration, metadata_json, topics
    from ballcal.schemas.gen import ballcal_pb2
    from ballcal.schemas.messages import rig_transforms

    if image_format not in ("jpeg", "png"):
        raise CaptureError(f"capture: image format {image_format!r}: expected jpeg or png")
    for name in sources:
        rig.sensor(name)
    if sync == "auto":
        sync = "software" if any(s.live for s in sources.values()) else "hardware"
    if sync not in ("hardware", "software"):
        raise CaptureError(f"capture: sync {sync!r}: expected hardware, software or auto")
    rates = [src.sensor.frame_rate_hz for src in sources.values()]
    tol_ms = (
        tolerance_ms
        if tolerance_ms is not None
        else (1.0 if sync == "hardware" else 500.0 / max(rates))
    )
    opened: list[FrameSource] = []
    try:
        for src in sources.values():
            src.open()
            opened.append(src)
    except BaseException:
        for src in opened:
            src.close()
        raise

    stop = stop_event or threading.Event()
    stats = {n: SensorStats() for n in sources}
    queues: dict[str, queue.Queue[Any]] = {n: queue.Queue(maxsize=queue_frames) for n in sources}
    errors: list[BaseException] = []
    lock = threading.Lock()

    def reader(name: str, src: FrameSource) -> None:
        st = stats[name]
        q = queues[name]
        try:
            while not stop.is_set():
                if max_frames is not None and st.received >= max_frames:
                    break
                frame = src.read()
                if frame is None:
                    break
                with lock:
                    st.received += 1
                log_ns = frame.device_stamp_ns if sync == "hardware" else frame.host_stamp_ns
                if tap is not None:
                    tap.offer(name, frame.index, max(log_ns, 0), frame.image)
                try:
                    msg = _encode(src, frame, frame.device_stamp_ns, image_format, jpeg_quality)
                except Exception as exc:  # an encoder failure loses that frame only
                    with lock:
                        st.dropped += 1
                        st.drop_reasons[f"encode error ({type(exc).__name__})"] += 1
                    continue
                item = (frame.index, max(log_ns, 0), frame.host_stamp_ns, msg)
                if src.live:
                    try:
                        q.put_nowait(item)
                    except queue.Full:
                        with lock:
                            st.dropped += 1
                            st.drop_reasons["queue full (writer behind)"] += 1
                else:
                    while True:
                        try:
                            q.put(item, timeout=0.1)
                            break
                        except queue.Full:
                            if stop.is_set() and not writer_alive.is_set():
                                with lock:
                                    st.dropped += 1
                                    st.drop_reasons["writer stopped"] += 1
                                break
        except BaseException as exc:
            errors.append(
                exc
                if isinstance(exc, CaptureError)
                else CaptureError(f"sensor {name} ({src.description}): {type(exc).__name__}: {exc}")
            )
            stop.set()
        finally:
            while True:
                try:
                    q.put(_END, timeout=0.1)
                    break
                except queue.Full:
                    if not writer_alive.is_set():
                        break

    writer_alive = threading.Event()
    writer_alive.set()
    interrupted = threading.Event()
    old_handlers: dict[int, Any] = {}

    def on_signal(signum: int, _frame: Any) -> None:
        interrupted.set()
        stop.set()

    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, on_signal)

    path = Path(out_path)
    t0 = time.monotonic()
    start_ns = time.time_ns()
    result = CaptureResult(path=path, sync=sync, sensors=stats)
    sets = _FrameSets(round(tol_ms * 1e6), sync)
    threads = [
        threading.Thread(target=reader, args=(n, s), name=f"capture-{n}", daemon=True)
        for n, s in sources.items()
    ]
    try:
        writer = LogWriter(
            path,
            rig,
            kind="capture",
            extra={
                "source": ",".join(f"{n}:{s.description}" for n, s in sources.items()),
                "sync": sync,
                "parameters": metadata_json(
                    {"tolerance_ms": tol_ms, "format": image_format, "quality": jpeg_quality}
                ),
            },
            flush_interval_s=flush_interval_s,
            compression=compression,
        )
    except BaseException:
        for src in opened:
            src.close()
        for signum, handler in old_handlers.items():
            signal.signal(signum, handler)
        raise

    def summary_msg() -> Any:
        msg = ballcal_pb2.CaptureSummary(
            stamp_ns=time.time_ns(),
            elapsed_s=time.monotonic() - t0,
            bytes_written=writer.bytes_written(),
        )
        with lock:
            for n, st in stats.items():
                msg.sensors.append(
                    ballcal_pb2.SensorCaptureCounts(
                        sensor=n,
                        frames_received=st.received,
                        frames_written=st.written,
                        frames_dropped=st.dropped,
                        drop_detail=st.drop_detail,
                    )
                )
        return msg

    try:
        for src in sources.values():
            writer.write(
                src.sensor.topics.camera_info, camera_calibration(src.sensor, start_ns), start_ns
            )
        if rig.reference in rig.sensor_names and any(
            s.ref_from_sensor is not None for s in rig.sensors if s.name != rig.reference
        ):
            # the rig's nominal poses, so that viewers place the sensors before calibration
            writer.write(topics.TF_STATIC, rig_transforms(rig, start_ns), start_ns)
        for t in threads:
            t.start()
        active = set(sources)
        last_status = last_summary = time.monotonic()
        last_counts = {n: 0 for n in sources}
        while active:
            got = False
            for n in list(active):
                try:
                    item = queues[n].get_nowait()
                except queue.Empty:
                    continue
                got = True
                if item is _END:
                    active.discard(n)
                    continue
                index, log_ns, host_ns, msg = item
                src = sources[n]
                writer.write(src.sensor.topics.image, msg, log_ns, publish_time_ns=host_ns)
                st = stats[n]
                with lock:
                    st.written += 1
                    st.bytes += msg.ByteSize()
                st.last_sync_ns = log_ns
                if st.first_sync_ns < 0:
                    st.first_sync_ns = log_ns
                sets.add(n, log_ns, index)
            now = time.monotonic()
            if got:
                # a set can close once every active sensor is past it; a sensor with no
                # frame yet holds all sets open for its first 2 s, then is ignored
                lasts = [stats[n].last_sync_ns for n in active]
                waiting = any(t < 0 for t in lasts) and now - t0 < 2.0
                horizon = None if waiting else min((t for t in lasts if t >= 0), default=None)
                if horizon is not None:
                    for fs in sets.close_before(horizon):
                        writer.write(FRAME_SETS_TOPIC, fs, fs.stamp_ns)
            else:
                time.sleep(0.001)
            if duration_s is not None and now - t0 >= duration_s:
                stop.set()
            if now - last_summary >= 2.0:
                writer.write(topics.CAPTURE_SUMMARY, summary_msg(), time.time_ns())
                last_summary = now
            if tap is not None and now - last_status >= status_interval_s:
                for topic, live_msg, live_ns in tap.poll():
                    writer.write(topic, live_msg, live_ns)
                if tap.stop_requested:
                    stop.set()
            if status is not None and now - last_status >= status_interval_s:
                dt = now - last_status
                snap = {}
                for n, st in stats.items():
                    snap[n] = SensorStatus(
                        fps=(st.written - last_counts[n]) / dt,
                        received=st.received,
                        written=st.written,
                        dropped=st.dropped,
                        queued=queues[n].qsize(),
                    )
                    last_counts[n] = st.written
                status(StatusSnapshot(now - t0, writer.bytes_written(), snap))
                last_status = now
            elif now - last_status >= status_interval_s:
                last_status = now
        for fs in sets.close_before(None):
            writer.write(FRAME_SETS_TOPIC, fs, fs.stamp_ns)
        if tap is not None:
            for topic, live_msg, live_ns in tap.finish():
                writer.write(topic, live_msg, live_ns)
        writer.write(topics.CAPTURE_SUMMARY, summary_msg(), time.time_ns())
    finally:
        writer_alive.clear()
        stop.set()
        for t in threads:
            if t.ident is not None:  # started (a failure before the start leaves none)
                t.join(timeout=5.0)
        for src in opened:
            with contextlib.suppress(Exception):
                src.close()
        writer.close()
        for signum, handler in old_handlers.items():
            signal.signal(signum, handler)
    result.elapsed_s = time.monotonic() - t0
    result.bytes_written = path.stat().st_size
    result.frame_sets = sets.count
    result.interrupted = interrupted.is_set()
    for n, st in stats.items():
        st.in_frame_sets = sets.members[n]
    result.warnings = _frame_set_warnings(stats, tol_ms)
    if errors:
        result.error = str(errors[0])
        raise CaptureError(
            f"{errors[0]} (capture stopped; {path} holds the "
            f"{sum(s.written for s in stats.values())} frames written before)"
        ) from errors[0]
    return result
