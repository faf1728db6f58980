"""Whole logs: every image frame of every sensor -> one ``ballcal.BallObservation``.

:func:`detect_log` streams a capture log (bounded memory: at most a few batches of
frames in flight), processes each sensor's frames in batches of :data:`BATCH_FRAMES`
consecutive frames (tracking restarts at each batch), optionally in worker processes,
and writes the observations, ``foxglove.ImageAnnotations`` overlays and a summary
into a ``centres`` log. Batches are written in submission order and every batch's
result depends only on its frames, so the output is identical for any worker count; the
centres log holds no wall-clock fact (``LogWriter(reproducible=True)``, a summary without
timings), so it is identical byte for byte. :mod:`detect.shards` detects the batches of
one log's time shards in separate processes and merges them through :func:`detect_log`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ballcal.detect.config import config_overrides, sensor_config
from ballcal.detect.errors import DetectError
from ballcal.detect.frame import (
    DETECTORS,
    DetectConfig,
    Observation,
    TrackState,
    detect_frame,
    detector_name,
    reason_name,
)
from ballcal.detect.lidar import detect_lidar_sweeps
from ballcal.detect.lidar2d import detect_lidar2d_scans
from ballcal.detect.rgbd import part_of
from ballcal.schemas import LogWriter, Rig, SchemaError, decode_image, dump_rig, open_log, parse_rig
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, SensorSpec
from ballcal.schemas.topics import annotations_topic

BATCH_FRAMES = 32
"""Frames of one sensor processed together (tracking restarts at each batch)."""

SUMMARY_METADATA = "ballcal.detect"
"""MCAP metadata record of a centres log with the detection summary (key ``summary_json``)."""

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "ballnet.onnx"
"""The shipped ball detector (used by ``auto`` when present)."""

RADIUS_RANGE_M = (0.005, 1.0)
"""Accepted ball radii (m) for an override of the rig's (``detect_log(radius_m=...)``)."""

ProgressFn = Callable[[int, int], None]


def check_radius(radius_m: float, *, option: str = "radius_m") -> float:
    """``radius_m`` if it is a finite ball radius within :data:`RADIUS_RANGE_M`, else a
    one-line ``DetectError`` naming ``option``."""
    lo, hi = RADIUS_RANGE_M
    if isinstance(radius_m, bool) or not isinstance(radius_m, int | float):
        raise DetectError(f"{option} {radius_m!r}: expected a ball radius in metres")
    if not (math.isfinite(radius_m) and lo <= radius_m <= hi):
        raise DetectError(
            f"{option} {radius_m:g}: expected a ball radius in metres between {lo:g} and {hi:g}"
        )
    return float(radius_m)


@dataclass
class SensorSummary:
    """Counters of one sensor: frames, detections, rejections by reason, answers by detector."""

    sensor: str
    frames: int = 0
    detections: int = 0
    rejections: dict[str, int] = field(default_factory=dict)
    detectors: dict[str, int] = field(default_factory=dict)
    busy_s: float = 0.0
    refinements: int = 0
    """Candidate refinements over the frames (the work budget's unit)."""
    max_refinements: int = 0
    """The most refinements one frame made."""
    budget_spent: int = 0
    """Frames whose work budget ran out before every candidate was tried."""
    rim_clipped: int = 0
    """Detections whose rim is clipped without the camera's blur to relocate it
    (``Observation.rim_clipped``)."""
    rgbd_parts: dict[str, int] = field(default_factory=dict)
    """An rgbd sensor's detections by what the centre is made of (``detect.rgbd.PARTS``)."""
    clip_blur_px: float | None = None
    """The lens blur (px) the first pass estimated for the clipped-edge model
    (:func:`estimate_clip_blurs`), if it did."""

    def add(self, obs: Observation) -> None:
        """Count one observation."""
        self.frames += 1
        self.busy_s += obs.elapsed_s
        self.refinements += obs.refinements
        self.max_refinements = max(self.max_refinements, obs.refinements)
        self.budget_spent += int(obs.budget_spent)
        self.rim_clipped += int(obs.rim_clipped)
        if obs.detected:
            self.detections += 1
            name = detector_name(obs.detector)
            self.detectors[name] = self.detectors.get(name, 0) + 1
            part = part_of(obs.detail)
            if part:
                self.rgbd_parts[part] = self.rgbd_parts.get(part, 0) + 1
        else:
            name = reason_name(obs.reason)
            self.rejections[name] = self.rejections.get(name, 0) + 1


@dataclass
class DetectSummary:
    """What :func:`detect_log` did. ``sensors``: per-sensor counters in rig order."""

    log_path: Path
    out_path: Path
    sensors: dict[str, SensorSummary]
    elapsed_s: float = 0.0
    workers: int = 1
    detector: str = "auto"
    model_path: Path | None = None
    radius_m: float = 0.0
    """The ball radius detection assumed (the rig's, or the override)."""
    radius_source: str = "rig"
    """``rig`` (the radius of the rig in the log) or ``override`` (``radius_m=``)."""
    input_warning: str = ""
    """Set when the input log was truncated (read in recovery mode) or damaged (chunks that
    fail their CRC skipped)."""

    @property
    def frames(self) -> int:
        """Frames processed over all sensors."""
        return sum(s.frames for s in self.sensors.values())

    @property
    def detections(self) -> int:
        """Frames with a detected ball over all sensors."""
        return sum(s.detections for s in self.sensors.values())

    def to_dict(self, *, timings: bool = True) -> dict[str, Any]:
        """JSON-ready summary. ``timings=False``: only what detection decided, without
        this run's facts (``output``, ``workers``, ``elapsed_s``, ``ms_per_frame``): the
        record stored in the centres log, the same for every run of the same inputs."""
        doc: dict[str, Any] = {
            "log": str(self.log_path),
            "output": str(self.out_path),
            "detector": self.detector,
            "model": None if self.model_path is None else str(self.model_path),
            "workers": self.workers,
            "ball_radius_m": self.radius_m,
            "ball_radius_source": self.radius_source,
            "elapsed_s": round(self.elapsed_s, 3),
            "input_warning": self.input_warning,
            "sensors": {
                name: {
                    "frames": s.frames,
                    "detections": s.detections,
                    "rejections": dict(sorted(s.rejections.items())),
                    "detectors": dict(sorted(s.detectors.items())),
                    "refinements": s.refinements,
                    "max_refinements": s.max_refinements,
                    "budget_spent": s.budget_spent,
                    "ms_per_frame": round(1e3 * s.busy_s / max(s.frames, 1), 2),
                    **({"rgbd_parts": dict(sorted(s.rgbd_parts.items()))} if s.rgbd_parts else {}),
                    **({"rim_clipped": s.rim_clipped} if s.rim_clipped else {}),
                    **({"clip_blur_px": s.clip_blur_px} if s.clip_blur_px is not None else {}),
                }
                for name, s in self.sensors.items()
            },
        }
        if not timings:
            for key in ("output", "workers", "elapsed_s"):
                del doc[key]
            for sensor in doc["sensors"].values():
                del sensor["ms_per_frame"]
        return doc

    def describe(self) -> str:
        """A table for the terminal."""
        lines = [f"WARNING {self.input_warning}"] if self.input_warning else []
        lines += [
            f"WARNING sensor {name}: {s.rim_clipped} detections with a clipped rim "
            "(overexposed ball) located without the camera's lens blur"
            + (
                f" (estimated from the log: {s.clip_blur_px:g} px)"
                if s.clip_blur_px is not None
                else ""
            )
            + ": their range is uncertain by a few percent; set clip_blur_px to the "
            "camera's lens blur (--detect-config or the rig's detect: block)"
            for name, s in self.sensors.items()
            if s.rim_clipped
        ]
        lines += [
            f"{'sensor':<10} {'frames':>6} {'found':>6} {'ms/frame':>8}  detectors / rejections",
        ]
        for name, s in self.sensors.items():
            dets = ", ".join(f"{k} {v}" for k, v in sorted(s.detectors.items())) or "-"
            if s.rgbd_parts:
                dets += " (" + ", ".join(f"{k} {v}" for k, v in sorted(s.rgbd_parts.items())) + ")"
            rej = ", ".join(f"{k} {v}" for k, v in sorted(s.rejections.items()))
            lines.append(
                f"{name:<10} {s.frames:>6} {s.detections:>6} "
                f"{1e3 * s.busy_s / max(s.frames, 1):>8.2f}  {dets}" + (f"; {rej}" if rej else "")
            )
        rate = self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0
        lines.append(
            f"{self.frames} frames in {self.elapsed_s:.2f} s ({rate:.0f} frames/s, "
            f"{self.workers} worker{'s' if self.workers != 1 else ''}) -> {self.out_path}"
        )
        return "\n".join(lines)


# --------------------------------------------------------------------------- worker side


@dataclass
class _WorkerContext:
    rig: Rig
    detector: str
    model: Any
    hint_rgb: tuple[int, int, int] | None
    config: DetectConfig | None = None


_CTX: _WorkerContext | None = None


def _init_worker(
    rig_yaml: str,
    detector: str,
    model_path: str | None,
    providers: Any,
    config: DetectConfig | None = None,
) -> None:
    """Process-pool initializer (also used in-process for workers=1)."""
    global _CTX
    import cv2

    cv2.setNumThreads(1)
    rig = parse_rig(rig_yaml, origin="<centres worker>")
    model = None
    if model_path is not None:
        from ballcal.detect.onnx_model import load_model

        model = load_model(model_path, providers=providers)
    _CTX = _WorkerContext(rig, detector, model, rig.ball.colour_hint_rgb, config)


Item = tuple[int, int, str, bytes]  # frame index, log time ns, schema name, serialized image


def _decode_item(schema_name: str, data: bytes) -> Any:
    from ballcal.schemas import message_classes

    cls = message_classes()[schema_name]
    msg = cls()
    msg.ParseFromString(data)
    return decode_image(msg)


def _process_batch(sensor_name: str, items: list[Item]) -> list[tuple[int, int, Observation]]:
    """Detect the ball in one batch of consecutive frames of one sensor."""
    ctx = _CTX
    if ctx is None:  # pragma: no cover - initializer always runs first
        raise DetectError("detection worker used before initialisation")
    sensor = ctx.rig.sensor(sensor_name)
    state = TrackState()
    out: list[tuple[int, int, Observation]] = []
    for frame_index, stamp_ns, schema_name, data in items:
        t0 = time.perf_counter()
        try:
            image = _decode_item(schema_name, data)
        except (SchemaError, KeyError, ValueError) as exc:
            obs = Observation(
                sensor_name,
                False,
                pb.REJECT_DECODE_ERROR,
                f"sensor {sensor_name} frame {frame_index}: {exc}",
                elapsed_s=time.perf_counter() - t0,
            )
            state.update(None, state.detector)
            out.append((frame_index, stamp_ns, obs))
            continue
        obs = detect_frame(
            sensor,
            image,
            ctx.rig.ball.radius_m,
            detector=ctx.detector,
            state=state,
            model=ctx.model,
            hint_rgb=ctx.hint_rgb,
            config=ctx.config,
            seed=frame_index,
        )
        decode_s = time.perf_counter() - t0 - obs.elapsed_s
        out.append((frame_index, stamp_ns, _with_elapsed(obs, obs.elapsed_s + decode_s)))
    return out


RgbdItem = tuple[int, int, tuple[str, bytes] | None, tuple[str, bytes] | None]
"""An rgbd frame: frame index, log time ns, (schema name, serialized image) of the colour and
of the depth stream (None where that stream has no frame at this stamp)."""


def _process_rgbd_batch(
    sensor_name: str, items: list[RgbdItem]
) -> list[tuple[int, int, Observation]]:
    """Detect the ball in one batch of consecutive frames of one rgbd sensor (both streams)."""
    from ballcal.detect.rgbd import RgbdTrack, detect_rgbd_frame

    ctx = _CTX
    if ctx is None:  # pragma: no cover - initializer always runs first
        raise DetectError("detection worker used before initialisation")
    sensor = ctx.rig.sensor(sensor_name)
    state = RgbdTrack()
    out: list[tuple[int, int, Observation]] = []
    for frame_index, stamp_ns, colour_msg, depth_msg in items:
        t0 = time.perf_counter()
        images: list[Any] = []
        missing = ["no colour frame at this stamp", "no depth frame at this stamp"]
        for k, msg in enumerate((colour_msg, depth_msg)):
            try:
                images.append(None if msg is None else _decode_item(*msg))
            except (SchemaError, KeyError, ValueError) as exc:
                images.append(None)
                missing[k] = f"{('colour', 'depth')[k]} frame {frame_index} not decoded: {exc}"
        det = detect_rgbd_frame(
            sensor,
            images[0],
            images[1],
            ctx.rig.ball.radius_m,
            detector=ctx.detector,
            state=state,
            model=ctx.model,
            hint_rgb=ctx.hint_rgb,
            config=ctx.config,
            seed=frame_index,
            missing_colour=missing[0],
            missing_depth=missing[1],
        )
        obs = det.observation
        if not obs.detected and colour_msg is not None and images[0] is None:
            obs = dataclasses.replace(obs, reason=pb.REJECT_DECODE_ERROR)
        out.append((frame_index, stamp_ns, _with_elapsed(obs, time.perf_counter() - t0)))
    return out


def _with_elapsed(obs: Observation, elapsed_s: float) -> Observation:
    from dataclasses import replace

    return replace(obs, elapsed_s=elapsed_s)


# --------------------------------------------------------------------------- main side


def annotation_message(sensor: SensorSpec, obs: Observation, stamp_ns: int) -> Any:
    """``foxglove.ImageAnnotations`` overlay of one observation (circle + label)."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    msg = ImageAnnotations()
    label = msg.texts.add()
    label.timestamp.FromNanoseconds(int(stamp_ns))
    label.font_size = 14
    label.background_color.a = 0.6
    if obs.detected and obs.circle is not None and obs.centre_m is not None:
        c = msg.circles.add()
        c.timestamp.FromNanoseconds(int(stamp_ns))
        c.position.x, c.position.y = obs.circle.cx, obs.circle.cy
        c.diameter = 2.0 * obs.circle.r
        c.thickness = 2.0
        c.outline_color.g, c.outline_color.a = 1.0, 1.0
        label.position.x = obs.circle.cx + obs.circle.r + 4
        label.position.y = obs.circle.cy
        label.text = f"{detector_name(obs.detector)} {obs.confidence:.2f} z={obs.centre_m[2]:.3f} m"
        label.text_color.g, label.text_color.a = 1.0, 1.0
    else:
        label.position.x, label.position.y = 8.0, 20.0
        label.text = f"no ball: {reason_name(obs.reason)}"
        label.text_color.r, label.text_color.a = 1.0, 1.0
    del sensor
    return msg


class _InlineExecutor:
    """An executor that runs the batch at once in this process (workers=1)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        try:
            fut.set_result(fn(*args))
        except BaseException as exc:  # re-raised by .result()
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        del wait, cancel_futures


def default_model_path() -> Path | None:
    """The shipped model if it exists."""
    return DEFAULT_MODEL if DEFAULT_MODEL.is_file() else None


CLIP_PASS_FRAMES = 256
"""The first pass of :func:`estimate_clip_blurs` reads at most this many frames of a
camera from the log's start."""


def estimate_clip_blurs(
    reader: Any,
    rig: Rig,
    cams: Iterable[SensorSpec],
    *,
    detector: str,
    model_path: str | None,
    providers: Any,
    config: DetectConfig | None,
) -> tuple[Rig, dict[str, float]]:
    """The rig with each grey camera's lens blur for the clipped-edge model estimated
    from the log, where neither ``config`` nor the sensor's ``detect:`` block gives one
    (``clip_blur_px``) and ``clip_estimate_blur`` is on: a first pass over the camera's
    first :data:`CLIP_PASS_FRAMES` frames from the log's start (those with a pixel within
    ``clip_margin`` of 255, at most 4 × :data:`detect.clipped.PREPASS_FRAMES`, are
    detected), the joint fit of one blur over its first
    :data:`detect.clipped.PREPASS_FRAMES` clipped balls
    (:func:`detect.clipped.sensor_clip_blur_px`), written into the sensor's ``detect:``
    block. The same log gives the same rig whatever reads it (:func:`detect_log`, each
    of :mod:`detect.shards`' processes). Also returns {sensor: blur px} of the estimates."""
    from ballcal.detect.clipped import CLIP_LEVEL, PREPASS_FRAMES, sensor_clip_blur_px

    todo: list[SensorSpec] = []
    for s in cams:
        if s.modality not in (Modality.MONO, Modality.IR):
            continue
        eff = sensor_config(config, s) or DetectConfig()
        if eff.clip_blur_px.get(s.modality) is None and eff.clip_estimate_blur:
            todo.append(s)
    if not todo:
        return rig, {}
    found: dict[str, float] = {}
    for s in todo:
        cfg = sensor_config(config, s) or DetectConfig()
        hot = CLIP_LEVEL - cfg.clip_margin
        frames: list[tuple[int, Any]] = []
        for i, m in enumerate(reader.messages(topics=[s.topics.image])):
            if i >= CLIP_PASS_FRAMES or len(frames) >= 4 * PREPASS_FRAMES:
                break
            try:
                image = _decode_item(m.schema_name, m.message.SerializeToString())
            except (SchemaError, KeyError, ValueError):
                continue
            if np.asarray(image).ndim == 2 and np.any(np.asarray(image) >= hot):
                frames.append((i, image))  # only a frame with a clipped pixel can have a ball
        if not frames:
            continue
        model = None
        if model_path is not None:
            from ballcal.detect.onnx_model import load_model

            model = load_model(model_path, providers=providers)
        sigma, _n = sensor_clip_blur_px(
            s, frames, rig.ball.radius_m, detector=detector, model=model, config=cfg
        )
        if sigma is not None:
            found[s.name] = round(sigma, 4)
    if not found:
        return rig, {}
    sensors = [
        dataclasses.replace(
            s,
            detect={**dict(s.detect), "clip_blur_px": found[s.name], "clip_blur_estimated": True},
        )
        if s.name in found
        else s
        for s in rig.sensors
    ]
    return dataclasses.replace(rig, sensors=tuple(sensors)), found


def detect_log(
    log_path: str | Path,
    out_path: str | Path | None = None,
    *,
    detector: str = "auto",
    model_path: str | Path | None = None,
    workers: int = 1,
    progress: ProgressFn | None = None,
    sensors: Iterable[str] | None = None,
    providers: Any = None,
    radius_m: float | None = None,
    provenance: Mapping[str, str] | None = None,
    config: DetectConfig | None = None,
    executor: Executor | None = None,
) -> DetectSummary:
    """Detect the ball in every image frame of ``log_path``; write the centres log.

    ``out_path``: default ``LOG.centres.mcap`` next to the input. ``detector``: ``auto``
    (the model — ``model_path`` or the shipped one — when present, Hough otherwise or on
    low confidence), ``onnx`` or ``hough``. ``workers``: processes (1 = in this process).
    ``progress(done, total)``: called after each written batch (the Rerun review of a
    centres log is ``replay.review``'s, from the written log).
    ``sensors``: only these sensors (default: every sensor of the rig; LiDAR sweeps and
    scans are detected in this process, after the cameras, by
    :func:`detect.lidar.detect_lidar_sweeps` and
    :func:`detect.lidar2d.detect_lidar2d_scans`). ``radius_m``: the ball radius to assume
    instead of the rig's (validated by :func:`check_radius`); the centres log's rig and its
    ``ballcal.log`` metadata (``ball_radius_m``, ``ball_radius_source``) record the radius
    used. Raises
    ``DetectError`` for a bad model or options; per-frame problems are recorded in the
    observations. ``provenance``: extra string facts stored in the output's ``ballcal.log``
    metadata (the pipeline records its stage key and the input's digest there). The output
    is written atomically (a unique ``OUT.<random>.partial``, created exclusively, until
    complete). ``config``: the detection tunables (default ``DetectConfig()``; see
    :func:`detect.config.load_detect_config`); the fields that differ from the defaults
    are recorded in the metadata (``detect_config``, JSON). ``executor``: runs the camera
    frame batches (``submit(_process_batch, sensor, items)``) instead of this process or a
    pool of ``workers``; the caller owns it (:func:`detect.shards.merge_shards` passes one
    that answers with the batches its shards detected).
    """
    t_start = time.perf_counter()
    if detector not in DETECTORS:
        raise DetectError(f"detector {detector!r}: expected one of {', '.join(DETECTORS)}")
    if workers < 1:
        raise DetectError(f"workers must be >= 1, got {workers}")
    if radius_m is not None:
        radius_m = check_radius(radius_m)
    src = Path(log_path)
    out = Path(out_path) if out_path is not None else src.with_name(src.stem + ".centres.mcap")
    if out.resolve() == src.resolve():
        raise DetectError(f"{out}: the output would overwrite the input log")
    reader = open_log(src)
    rig = reader.require_rig()
    if radius_m is not None:
        rig = dataclasses.replace(rig, ball=dataclasses.replace(rig.ball, radius_m=radius_m))
    model: Path | None = None
    if detector in ("auto", "onnx"):
        model = Path(model_path) if model_path is not None else default_model_path()
        if model is None and detector == "onnx":
            raise DetectError(
                f"--detector onnx needs a model: pass --model PATH ({DEFAULT_MODEL} is absent)"
            )
        if model is not None:
            from ballcal.detect.onnx_model import load_model

            load_model(model, providers=providers)  # fail early, in this process, on a bad file
    wanted = set(sensors) if sensors is not None else None
    cams = [s for s in rig.sensors if s.modality.is_camera and (wanted is None or s.name in wanted)]
    for s in cams:  # a bad detect: block in the rig fails here, in one line, not per frame
        sensor_config(config, s)
    rig, clip_blurs = estimate_clip_blurs(
        reader,
        rig,
        cams,
        detector=detector,
        model_path=None if model is None else str(model),
        providers=providers,
        config=config,
    )
    cams = [rig.sensor(s.name) for s in cams]
    lidars = [
        s
        for s in rig.sensors
        if s.modality is Modality.LIDAR3D and (wanted is None or s.name in wanted)
    ]
    scanners = [
        s
        for s in rig.sensors
        if s.modality is Modality.LIDAR2D and (wanted is None or s.name in wanted)
    ]
    if wanted is not None:
        unknown = wanted - {s.name for s in rig.sensors}
        if unknown:
            raise DetectError(
                f"{src}: no sensor(s) {', '.join(sorted(unknown))}; rig has "
                f"{', '.join(rig.sensor_names)}"
            )
    by_topic = {s.topics.image: s for s in cams}
    # rgbd sensors: both streams, paired by stamp into one frame (:class:`_RgbdPairs`)
    pairs = {s.name: _RgbdPairs() for s in cams if s.modality is Modality.RGBD}
    depth_of = {s.topics.depth: s for s in cams if s.topics.depth is not None and s.name in pairs}
    topic_info = reader.topics()
    total = sum(
        topic_info[t].message_count
        for t in [*by_topic, *(s.topics.image for s in [*lidars, *scanners])]
        if t in topic_info
    )  # an rgbd sensor's frames: its colour frames (a depth frame joins its colour frame)
    summary = DetectSummary(
        log_path=src,
        out_path=out,
        sensors={s.name: SensorSummary(s.name) for s in [*cams, *lidars, *scanners]},
        workers=workers,
        detector=detector,
        model_path=model,
        radius_m=rig.ball.radius_m,
        radius_source="rig" if radius_m is None else "override",
        input_warning="" if reader.recovery is None else reader.recovery.describe(src),
    )
    for name, sigma in clip_blurs.items():
        summary.sensors[name].clip_blur_px = sigma
    init_args = (dump_rig(rig), detector, None if model is None else str(model), providers, config)
    owned = executor is None
    pool: Executor | _InlineExecutor
    if executor is not None:
        pool = executor
    elif workers == 1:
        _init_worker(*init_args)
        pool = _InlineExecutor()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context(
            "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        )
        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=init_args
        )
    inflight: deque[tuple[str, list[Any], Future[Any]]] = deque()
    pending: dict[str, list[Any]] = {s.name: [] for s in cams}  # Item or RgbdItem
    counters: dict[str, int] = {s.name: 0 for s in cams}
    done = 0
    max_inflight = 2 * workers + 2
    extra = {
        "source_log": str(src),
        "detector": detector,
        "ball_radius_m": repr(rig.ball.radius_m),
        "ball_radius_source": summary.radius_source,
        **dict(provenance or {}),
    }
    if model is not None:
        extra["model"] = str(model)
    overrides = config_overrides(config)
    if overrides:
        extra["detect_config"] = json.dumps(overrides, sort_keys=True)

    def drain(writer: LogWriter, keep: int) -> None:
        nonlocal done
        while len(inflight) > keep:
            name, items, fut = inflight.popleft()
            sensor = rig.sensor(name)
            results = fut.result()
            for (frame_index, stamp_ns, obs), _item in zip(results, items, strict=True):
                msg = obs.to_proto(
                    frame_index=frame_index, source_stamp_ns=stamp_ns, frame_id=sensor.frame_id
                )
                writer.write(sensor.topics.ball, msg, stamp_ns)
                writer.write(
                    annotations_topic(name), annotation_message(sensor, obs, stamp_ns), stamp_ns
                )
                summary.sensors[name].add(obs)
            done += len(results)
            if progress is not None:
                progress(done, total)

    try:
        with LogWriter(
            out, rig, kind="centres", extra=extra, atomic=True, reproducible=True
        ) as writer:
            for m in reader.messages(topics=[*by_topic, *depth_of]):
                if m.topic in depth_of or by_topic[m.topic].name in pairs:
                    sensor = depth_of[m.topic] if m.topic in depth_of else by_topic[m.topic]
                    frames = pairs[sensor.name].add(
                        m.topic in depth_of,
                        m.log_time_ns,
                        (m.schema_name, m.message.SerializeToString()),
                    )
                    for stamp_ns, colour_msg, depth_msg in frames:
                        idx = counters[sensor.name]
                        counters[sensor.name] += 1
                        pending[sensor.name].append((idx, stamp_ns, colour_msg, depth_msg))
                    if len(pending[sensor.name]) >= BATCH_FRAMES:
                        items = pending[sensor.name]
                        pending[sensor.name] = []
                        inflight.append(
                            (
                                sensor.name,
                                items,
                                pool.submit(_process_rgbd_batch, sensor.name, items),
                            )
                        )
                        drain(writer, max_inflight)
                    continue
                sensor = by_topic[m.topic]
                idx = counters[sensor.name]
                counters[sensor.name] += 1
                pending[sensor.name].append(
                    (idx, m.log_time_ns, m.schema_name, m.message.SerializeToString())
                )
                if len(pending[sensor.name]) >= BATCH_FRAMES:
                    items = pending[sensor.name]
                    pending[sensor.name] = []
                    inflight.append(
                        (sensor.name, items, pool.submit(_process_batch, sensor.name, items))
                    )
                    drain(writer, max_inflight)
            for name, rgbd_pairs in pairs.items():
                for stamp_ns, colour_msg, depth_msg in rgbd_pairs.flush():
                    pending[name].append((counters[name], stamp_ns, colour_msg, depth_msg))
                    counters[name] += 1
            for name, items in pending.items():
                if items:
                    batch_fn = _process_rgbd_batch if name in pairs else _process_batch
                    inflight.append((name, items, pool.submit(batch_fn, name, items)))
            drain(writer, 0)
            # 3D LiDARs: in this process, two passes (background, then detection)
            for sensor, index, sweep_ns, stamp_ns, obs in detect_lidar_sweeps(reader, rig, lidars):
                msg = obs.to_proto(
                    frame_index=index, source_stamp_ns=stamp_ns, frame_id=sensor.frame_id
                )
                writer.write(sensor.topics.ball, msg, sweep_ns)
                summary.sensors[sensor.name].add(obs)
                done += 1
                if progress is not None and done % BATCH_FRAMES == 0:
                    progress(done, total)
            # 2D LiDARs: both hemisphere hypotheses (the calibration chooses)
            for sensor, index, scan_ns, det in detect_lidar2d_scans(reader, rig, scanners):
                msg = det.observation.to_proto(
                    frame_index=index, source_stamp_ns=det.stamp_ns, frame_id=sensor.frame_id
                )
                if det.alt_centre_m is not None and det.alt_covariance_m2 is not None:
                    msg.alt_centre_m.extend(float(v) for v in det.alt_centre_m)
                    msg.alt_covariance_m2.extend(float(v) for v in det.alt_covariance_m2.ravel())
                writer.write(sensor.topics.ball, msg, scan_ns)
                summary.sensors[sensor.name].add(det.observation)
                done += 1
                if progress is not None and done % BATCH_FRAMES == 0:
                    progress(done, total)
            if progress is not None and (lidars or scanners):
                progress(done, total)
            summary.elapsed_s = time.perf_counter() - t_start
            if reader.damage:  # chunks skipped while reading: their frames are lost
                summary.input_warning = "; ".join(
                    [*([summary.input_warning] if summary.input_warning else []), *reader.damage]
                )
            writer.add_metadata(
                SUMMARY_METADATA, {"summary_json": json.dumps(summary.to_dict(timings=False))}
            )
    finally:
        if owned:
            pool.shutdown(wait=True, cancel_futures=True)
    summary.elapsed_s = time.perf_counter() - t_start
    return summary


class _RgbdPairs:
    """Pairs an rgbd sensor's colour and depth frames by stamp (both streams of a registered
    RGB-D camera are stamped alike). Each stream's frames arrive in log-time order, so a frame
    older than the newest stamp seen on both streams gets no partner any more: it leaves
    alone (the other stream's frame of that instant is missing)."""

    MAX_OPEN = 4 * BATCH_FRAMES
    """Most frames waiting for a partner; beyond, the oldest leaves alone."""

    def __init__(self) -> None:
        self.open: dict[int, list[tuple[str, bytes] | None]] = {}
        self.last: list[int | None] = [None, None]  # newest stamp per stream: colour, depth

    def add(
        self, is_depth: bool, stamp_ns: int, msg: tuple[str, bytes]
    ) -> list[tuple[int, tuple[str, bytes] | None, tuple[str, bytes] | None]]:
        """Add one frame; the frames now complete (or partnerless), in stamp order."""
        slot = self.open.setdefault(stamp_ns, [None, None])
        slot[int(is_depth)] = msg
        self.last[int(is_depth)] = stamp_ns
        out = []
        for stamp in sorted(self.open):
            pair = self.open[stamp]
            if pair[0] is None or pair[1] is None:
                last = self.last[0 if pair[0] is None else 1]  # the missing stream's newest
                passed = last is not None and last > stamp
                if not passed and len(self.open) <= self.MAX_OPEN:
                    break  # its partner may still come (memory stays bounded)
            del self.open[stamp]
            out.append((stamp, pair[0], pair[1]))
        return out

    def flush(self) -> list[tuple[int, tuple[str, bytes] | None, tuple[str, bytes] | None]]:
        """Every frame still waiting, in stamp order (the end of the log)."""
        out = [(stamp, self.open[stamp][0], self.open[stamp][1]) for stamp in sorted(self.open)]
        self.open.clear()
        return out


def cpu_count() -> int:
    """Usable CPU cores of this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1
