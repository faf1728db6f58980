"""The live monitor beside a capture: a worker process, the terminal status, the viewer.

:class:`LiveTap` is the :class:`capture.tap.FrameTap` of ``ballcal capture --live`` and
``ballcal simulate --live``. The capture offers every frame; the tap keeps the decimated
ones (:class:`replay.live.Decimator`) and queues them to one worker **process** (spawned,
so detection and the quick calibrations never hold the recorder's GIL) that runs
:class:`replay.live.LiveMonitor`, streams the live view to Rerun (when asked) and sends
back, at each quick calibration, the status and the live messages for the log
(:data:`replay.live.LIVE_STATUS_TOPIC`, ``/<sensor>/live_coverage``).

``blocking=False`` (a real capture): a frame that finds the worker's queue full is skipped
and counted, never waited for; the status says how many. ``blocking=True`` (the simulator,
which is not paced): every decimated frame is processed, so the verdicts depend on the
frames only. ``lockstep=True`` (with ``--stop-when-ready`` on the simulator): each frame
waits for its result, so the capture stops at the same frame on every run.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcal.replay.live import (
    LIVE_STATUS_TOPIC,
    Decimator,
    LiveMonitor,
    LiveOptions,
    LiveStatus,
    coverage_topic,
)
from ballcal.schemas.rig import Rig

START_TIMEOUT_S = 120.0
"""How long :meth:`LiveTap.start` waits for the worker to load the detector."""
WORKER_NICE = 19
"""The worker's scheduling priority drop: on a busy machine the recorder gets the CPU and
the live monitor skips frames instead."""
QUEUE_FRAMES = 4
"""Frames waiting for the worker; beyond them a non-blocking tap skips."""
APPLICATION_ID = "ballcal-live"


@dataclass(frozen=True)
class ViewerSpec:
    """Where the worker streams the live view: ``mode`` ``spawn`` (a native viewer),
    ``serve`` (a gRPC server and a web viewer on ``web_port``) or ``rrd`` (a recording
    written to ``path``); ``port``: the gRPC port."""

    mode: str
    port: int = 9876
    web_port: int | None = None
    path: str | None = None
    executable: str | None = None


@dataclass
class LiveUpdate:
    """One update from the worker: the status (as :meth:`LiveStatus.to_dict`), its line and
    its live messages as (topic, schema name, serialized bytes, log time ns) (protobuf
    messages do not pickle: :meth:`log_messages` rebuilds them)."""

    status: dict[str, Any]
    line: str
    serialized: list[tuple[str, str, bytes, int]] = field(default_factory=list)

    def log_messages(self) -> list[tuple[str, Any, int]]:
        """(topic, protobuf message, log time ns) of each live message."""
        from foxglove_schemas_protobuf.Log_pb2 import Log
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        classes: dict[str, Any] = {"foxglove.Log": Log, "foxglove.RawImage": RawImage}
        out = []
        for topic, schema, data, t in self.serialized:
            msg = classes[schema]()
            msg.ParseFromString(data)
            out.append((topic, msg, t))
        return out


def _status_messages(mon: LiveMonitor, status: LiveStatus) -> list[tuple[str, Any, int]]:
    """The live messages of one update: each sensor's coverage map and the status."""
    from foxglove_schemas_protobuf.Log_pb2 import Log

    from ballcal.schemas.messages import raw_image

    out: list[tuple[str, Any, int]] = []
    t = status.stamp_ns
    for name, st in mon.sensors.items():
        out.append(
            (coverage_topic(st.spec), raw_image(mon.coverage_image(name), st.spec.frame_id, t), t)
        )
    log = Log()
    log.timestamp.seconds, log.timestamp.nanos = divmod(t, 1_000_000_000)
    log.level = Log.INFO if status.all_ready else Log.WARNING
    log.message = json.dumps(status.to_dict())
    log.name = "ballcal.live"
    out.append((LIVE_STATUS_TOPIC, log, t))
    return out


class _Viewer:
    """The Rerun side of the worker: images with detections, coverage maps, the
    co-visibility graph and the readiness text, on the ``frame`` timeline."""

    def __init__(self, rig: Rig, spec: ViewerSpec) -> None:
        import uuid

        import rerun as rr
        import rerun.blueprint as rrb

        self.rr = rr
        self.rig = rig
        self.rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=str(uuid.uuid4()), send_properties=False
        )
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        cams = [s for s in rig.sensors if s.modality.is_camera]
        bp = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Grid(
                        *[
                            rrb.Spatial2DView(origin=f"live/{s.name}/image", name=s.name)
                            for s in cams
                        ]
                    ),
                    rrb.Grid(
                        *[
                            rrb.Spatial2DView(
                                origin=f"live/{s.name}/coverage", name=f"{s.name} coverage"
                            )
                            for s in cams
                        ]
                    ),
                ),
                rrb.Vertical(
                    rrb.TextDocumentView(origin="live/readiness", name="readiness"),
                    rrb.GraphView(origin="live/covisibility", name="co-visibility"),
                    rrb.TextLogView(origin="live/log", name="updates"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        if spec.mode == "spawn":
            rr.spawn(
                port=spec.port,
                executable_path=spec.executable,
                default_blueprint=bp,
                recording=self.rec,
            )
        elif spec.mode == "serve":
            uri = self.rec.serve_grpc(grpc_port=spec.port, default_blueprint=bp)
            rr.serve_web_viewer(connect_to=uri, open_browser=False, web_port=spec.web_port)
        else:
            self.rec.save(str(spec.path), default_blueprint=bp)

    def frame(self, mon: LiveMonitor, sensor: str, stamp_ns: int, image: Any, obs: Any) -> None:
        rr = self.rr
        self.rec.set_time("frame", sequence=mon.decimator.frame_of(stamp_ns))
        spec = mon.sensors[sensor].spec
        if image.dtype.kind == "u" and image.itemsize == 2:
            self.rec.log(f"live/{sensor}/image", rr.DepthImage(image, meter=1000.0))
        else:
            self.rec.log(f"live/{sensor}/image", rr.Image(image).compress(jpeg_quality=75))
        if obs.detected and obs.circle is not None:
            self.rec.log(
                f"live/{sensor}/image/ball",
                rr.Ellipses2D(
                    centers=[[obs.circle.cx, obs.circle.cy]],
                    half_sizes=[[obs.circle.r, obs.circle.r]],
                    colors=[[0, 255, 0]],
                ),
            )
        else:
            self.rec.log(f"live/{sensor}/image/ball", rr.Clear(recursive=False))
        del spec

    def update(self, mon: LiveMonitor, status: LiveStatus) -> None:
        import numpy as np

        rr = self.rr
        self.rec.set_time("frame", sequence=status.frame)
        for name in mon.sensors:
            cov = mon.coverage_image(name)
            heat = np.zeros((*cov.shape, 3), dtype=np.uint8)
            heat[..., 0] = np.where(cov > 0, 255 - cov // 2, 90)  # unseen cells: dark red
            heat[..., 1] = cov
            heat[..., 2] = np.where(cov > 0, 0, 0)
            self.rec.log(f"live/{name}/coverage", rr.Image(heat))
        names = list(mon.sensors)
        labels = [f"{n}: {'READY' if s.ready else 'not ready'}" for n, s in status.sensors.items()]
        self.rec.log(
            "live/covisibility",
            rr.GraphNodes(
                names,
                labels=labels,
                colors=[[0, 200, 0] if s.ready else [230, 80, 40] for s in status.sensors.values()],
            ),
            rr.GraphEdges(
                [(p.a, p.b) for p in status.pairs if p.shared > 0], graph_type="undirected"
            ),
        )
        self.rec.log(
            "live/readiness",
            rr.TextDocument(readiness_markdown(status), media_type="text/markdown"),
        )
        self.rec.log(
            "live/log",
            rr.TextLog(status.line(), level="INFO" if status.all_ready else "WARN"),
        )

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def readiness_markdown(status: LiveStatus) -> str:
    """The readiness panel: one row per sensor, the pairs, what is missing."""
    head = (
        "# ALL SENSORS READY — you can stop\n\n"
        if status.all_ready
        else f"# Not ready yet (frame {status.frame})\n\n"
    )
    rows = [
        "| sensor | verdict | detections | 1σ mm | 1σ ° | span w/h |",
        "|---|---|---|---|---|---|",
    ]
    for s in status.sensors.values():
        ts = "–" if s.t_sigma_mm is None else f"{s.t_sigma_mm:.2f}"
        rs = "–" if s.rot_sigma_deg is None else f"{s.rot_sigma_deg:.3f}"
        rows.append(
            f"| {s.sensor} | {'ready' if s.ready else 'not ready'} | {s.detections} | {ts} | {rs} "
            f"| {100 * s.span[0]:.0f} % / {100 * s.span[1]:.0f} % |"
        )
    pairs = ["| pair | shared | spread mm | σ2/σ1 |", "|---|---|---|---|"]
    for p in status.pairs:
        pairs.append(
            f"| {p.a}–{p.b} | {p.shared} | {' / '.join(f'{1000 * v:.0f}' for v in p.spread_m)} "
            f"| {p.conditioning:.2f} |"
        )
    missing = status.reasons()
    tail = ("\n\n## Missing\n\n" + "\n".join(f"* {r}" for r in missing)) if missing else ""
    target = f"target {status.target_mm:g} mm / {status.target_deg:g}°\n\n"
    return head + target + "\n".join(rows) + "\n\n" + "\n".join(pairs) + tail


def _worker(
    rig_yaml: str,
    options: LiveOptions,
    model_path: str | None,
    viewer: ViewerSpec | None,
    inbox: Any,
    outbox: Any,
) -> None:
    """The worker process: frames in, updates out; ``None`` in ends it. Ctrl-C is the
    capture's to handle (it stops the recording, then ends the worker through the queue)."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(AttributeError, OSError):  # the recording first, always
        os.nice(WORKER_NICE)
    try:
        import cv2

        from ballcal.schemas import parse_rig

        cv2.setNumThreads(1)
        rig = parse_rig(rig_yaml, origin="<live worker>")
        model = None
        if model_path is not None and options.detector in ("auto", "onnx"):
            from ballcal.detect import load_model

            model = load_model(model_path)
        mon = LiveMonitor(rig, options, model=model)
        view = _Viewer(rig, viewer) if viewer is not None else None
    except Exception as exc:  # reported once; the capture goes on without live feedback
        outbox.put(("error", f"live monitor could not start: {type(exc).__name__}: {exc}"))
        return
    outbox.put(("started", None))
    try:
        while True:
            item = _get(inbox)
            if item is None:
                break
            sensor, frame_index, stamp_ns, image = item
            obs = mon.add_frame(sensor, frame_index, stamp_ns, image)
            if view is not None:
                view.frame(mon, sensor, stamp_ns, image, obs)
            if mon.maybe_solve():
                outbox.put(("update", _update(mon, view)))
            else:
                outbox.put(("ack", None))
        mon.solve()
        outbox.put(("final", _update(mon, view)))
        if view is not None:
            if viewer is not None and viewer.mode == "serve":
                _get(inbox)  # the web viewer is served until the tap lets it go
            view.close()
    except Exception as exc:
        outbox.put(("error", f"live monitor stopped: {type(exc).__name__}: {exc}"))


def _get(inbox: Any) -> Any:
    """The next item of the worker's queue; ``None`` (the end) when the capture's process
    is gone (killed: nothing will come)."""
    parent = mp.parent_process()
    while True:
        try:
            return inbox.get(timeout=1.0)
        except queue.Empty:
            if parent is not None and not parent.is_alive():
                return None


def _update(mon: LiveMonitor, view: _Viewer | None) -> LiveUpdate:
    status = mon.status()
    if view is not None:
        view.update(mon, status)
    return LiveUpdate(
        status.to_dict(),
        status.line(),
        [
            (topic, msg.DESCRIPTOR.full_name, msg.SerializeToString(), t)
            for topic, msg, t in _status_messages(mon, status)
        ],
    )


class LiveTap:
    """The live monitor of a capture (a :class:`capture.tap.FrameTap`).

    ``on_update(update)``: called from :meth:`poll` / :meth:`finish` (the capture's writer
    thread) for each update. ``stop_when_ready``: :attr:`stop_requested` turns True at the
    first update where every sensor is ready. Use :meth:`start` first; :meth:`finish` ends
    the worker (also on errors: :meth:`close`)."""

    def __init__(
        self,
        rig: Rig,
        options: LiveOptions | None = None,
        *,
        blocking: bool,
        lockstep: bool = False,
        stop_when_ready: bool = False,
        model_path: Path | None = None,
        viewer: ViewerSpec | None = None,
        on_update: Callable[[LiveUpdate], None] | None = None,
    ) -> None:
        from ballcal.schemas import dump_rig

        self.rig = rig
        self.options = options or LiveOptions()
        self.blocking = blocking or lockstep
        self.lockstep = lockstep
        self.stop_when_ready = stop_when_ready
        self.model_path = model_path
        self.viewer = viewer
        self.on_update = on_update
        self._rig_yaml = dump_rig(rig)
        self._decimator = Decimator(rig, self.options.decimate)
        self._cameras = {s.name for s in rig.sensors if s.modality.is_camera}
        self._lock = threading.Lock()
        self._ctx = mp.get_context("spawn")
        self._inbox: Any = None
        self._outbox: Any = None
        self._proc: Any = None
        self.offered = 0
        self.queued = 0
        self.skipped = 0
        self.processed = 0
        self.error: str | None = None
        self.last: LiveUpdate | None = None
        self.ready_at_frame: int | None = None
        self._stop = False
        self._finished = False

    def start(self) -> LiveTap:
        """Start the worker process and wait until its detector is loaded (a worker that
        cannot start sets :attr:`error`; the capture then goes on without live feedback)."""
        self._inbox = self._ctx.Queue(maxsize=QUEUE_FRAMES)
        self._outbox = self._ctx.Queue()
        self._proc = self._ctx.Process(
            target=_worker,
            args=(
                self._rig_yaml,
                self.options,
                None if self.model_path is None else str(self.model_path),
                self.viewer,
                self._inbox,
                self._outbox,
            ),
            name="ballcal-live",
            daemon=True,
        )
        self._proc.start()
        # wait until the detector is loaded, so the first frames are not skipped
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                kind, payload = self._outbox.get(timeout=0.5)
            except queue.Empty:
                if not self._proc.is_alive():
                    self.error = "live monitor ended before it started"
                    break
                continue
            if kind == "error":
                self.error = str(payload)
            break
        return self

    # ------------------------------------------------------------------ FrameTap
    @property
    def stop_requested(self) -> bool:
        """True once every sensor was ready (with ``stop_when_ready``)."""
        return self._stop

    def offer(self, sensor: str, frame_index: int, stamp_ns: int, image: Any) -> None:
        """Queue the frame when the decimation keeps it; skip it when the worker is behind
        (non-blocking) — never raises."""
        if sensor not in self._cameras or self.error is not None or self._finished:
            return
        with self._lock:
            self.offered += 1
            if not self._decimator.accept(sensor, stamp_ns):
                return
        item = (sensor, int(frame_index), int(stamp_ns), image)
        if self.blocking:
            while True:
                try:
                    self._inbox.put(item, timeout=0.5)
                    break
                except queue.Full:
                    if not self._proc.is_alive():
                        self._drain(block=False)
                        return
            with self._lock:
                self.queued += 1
            if self.lockstep:
                while self.processed < self.queued and self.error is None:
                    self._drain(block=True)
            return
        try:
            self._inbox.put_nowait(item)
            with self._lock:
                self.queued += 1
        except queue.Full:
            with self._lock:
                self.skipped += 1

    def poll(self) -> list[tuple[str, Any, int]]:
        """The live messages of the updates received since the last call."""
        return self._drain(block=False)

    def finish(self) -> list[tuple[str, Any, int]]:
        """End the worker (after it has processed every queued frame and a last quick
        calibration) and return the remaining messages."""
        if self._finished or self._proc is None:
            return []
        self._finished = True
        out: list[tuple[str, Any, int]] = []
        if self.error is None and self._proc.is_alive():
            self._inbox.put(None)
            final = False
            while not final and self.error is None:
                try:
                    kind, payload = self._outbox.get(timeout=1.0)
                except queue.Empty:
                    if not self._proc.is_alive():
                        self.error = self.error or "live monitor ended without its last update"
                    continue
                final = kind == "final"
                out += self._handle(kind, payload)
        if self.viewer is None or self.viewer.mode != "serve":
            self.close()
        return out

    def serving(self) -> bool:
        """True while the worker serves the live view (``--serve-web`` after the capture)."""
        return self._proc is not None and self._proc.is_alive()

    def close(self) -> None:
        """Stop the worker now (whatever it was doing)."""
        if self._proc is None:
            return
        if self._finished and self._proc.is_alive():
            with contextlib.suppress(queue.Full):  # release a worker serving the view
                self._inbox.put_nowait(None)
        self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        for q in (self._inbox, self._outbox):
            q.cancel_join_thread()
            q.close()
        self._proc = None

    def abort(self) -> None:
        """Stop the worker at once (the capture failed)."""
        self._finished = True
        if self._proc is not None and self._proc.is_alive():
            self._proc.terminate()
        self.close()

    # ------------------------------------------------------------------ updates
    def _drain(self, *, block: bool) -> list[tuple[str, Any, int]]:
        out: list[tuple[str, Any, int]] = []
        if self._outbox is None:
            return out
        while True:
            try:
                kind, payload = (
                    self._outbox.get(timeout=0.5) if block else self._outbox.get_nowait()
                )
            except queue.Empty:
                if block and self._proc is not None and not self._proc.is_alive():
                    self.error = self.error or "live monitor ended unexpectedly"
                if block and self.error is None:
                    continue
                return out
            out += self._handle(kind, payload)
            block = False

    def _handle(self, kind: str, payload: Any) -> list[tuple[str, Any, int]]:
        if kind == "error":
            self.error = str(payload)
            return []
        if kind == "started":  # after a start that stopped waiting
            return []
        if kind != "final":
            self.processed += 1
        if payload is None:
            return []
        update: LiveUpdate = payload
        self.last = update
        if update.status.get("all_ready") and self.ready_at_frame is None:
            self.ready_at_frame = int(update.status["frame"])
            if self.stop_when_ready:
                self._stop = True
        if self.on_update is not None:
            self.on_update(update)
        return update.log_messages()

    def skipped_line(self) -> str:
        """``live: skipped N of M frames (detector behind)``; empty when none."""
        if not self.skipped:
            return ""
        return (
            f"live: skipped {self.skipped} of {self.skipped + self.queued} decimated frames "
            "(the detector could not keep up; the recording is complete)"
        )


def wait_ready_line(tap: LiveTap) -> str:
    """The final verdict line of a live capture."""
    if tap.error is not None:
        return f"live: {tap.error}"
    if tap.ready_at_frame is not None:
        return f"live: every sensor ready at frame {tap.ready_at_frame}"
    if tap.last is None:
        return "live: no update (too few frames for a quick calibration)"
    missing = list(
        dict.fromkeys(r for s in tap.last.status["sensors"].values() for r in s["reasons"])
    )
    return "live: not ready: " + "; ".join(missing)
