"""``ballcal simulate``, ``ballcal capture``, ``ballcal import``: make capture logs."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, TextIO

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.paths import (
    finite_float,
    jpeg_quality,
    non_negative_float,
    non_negative_int,
    positive_int,
)


class ProgressLine:
    """A one-line progress indication on stderr: done/total, rate, ETA (``--quiet`` off)."""

    def __init__(
        self, label: str, unit: str = "frames", *, quiet: bool = False, stream: TextIO | None = None
    ) -> None:
        self.label = label
        self.unit = unit
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self._t0 = time.monotonic()
        self._last = 0.0
        self._shown = False

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if done < total and now - self._last < 0.25:
            return
        self._last = now
        elapsed = max(now - self._t0, 1e-9)
        rate = done / elapsed
        eta = (total - done) / rate if rate > 0 else float("inf")
        text = (
            f"\r{self.label}: {done}/{total} {self.unit}, {rate:.0f} {self.unit}/s, "
            f"ETA {eta:.0f} s   "
        )
        self.stream.write(text)
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        """End the line."""
        if self._shown and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


def _simulate(args: argparse.Namespace) -> int:
    from ballcal.capture import FaultSpec, simulate
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    rig = load_rig(resolve_rig(args.rig))
    faults = FaultSpec.parse(args.faults) if args.faults else None
    progress = ProgressLine("simulate", quiet=args.quiet)
    try:
        summary = simulate(
            rig,
            args.output,
            frames=args.frames,
            seed=args.seed,
            trajectory=args.trajectory,
            faults=faults,
            progress=progress,
            speed_m_s=args.speed,
            clutter=args.clutter,
            distractors=args.distractors,
            occluders=args.occluders,
            motion_blur=args.motion_blur,
            lighting=args.lighting,
            image_format=args.format,
            holder=args.holder,
            background=args.background,
        )
    finally:
        progress.close()
    if not args.quiet:
        print(summary.describe())
    return EXIT_OK


def _capture(args: argparse.Namespace) -> int:
    from ballcal.capture import make_sources, record
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    rig = load_rig(resolve_rig(args.rig))
    sources = make_sources(rig, realtime=args.realtime, seed=args.seed, sim_frames=args.frames)
    shown = False

    def status(snap: Any) -> None:
        nonlocal shown
        if not args.quiet:
            sys.stderr.write("\rcapture: " + snap.line() + "   ")
            sys.stderr.flush()
            shown = True

    try:
        result = record(
            rig,
            args.output,
            sources,
            sync=args.sync,
            tolerance_ms=args.tolerance_ms,
            duration_s=args.duration,
            max_frames=args.frames,
            image_format=args.format,
            jpeg_quality=args.quality,
            status=status,
            compression=args.compression,
        )
    finally:
        if shown:
            sys.stderr.write("\n")
    if not args.quiet:
        print(result.describe())
    return EXIT_OK


def _import(args: argparse.Namespace) -> int:
    from ballcal.capture import CaptureError, import_ros2_bag
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    rig = load_rig(resolve_rig(args.rig))
    mapping: dict[str, str] = {}
    for item in args.topic or []:
        if "=" not in item:
            raise CaptureError(f"--topic {item!r}: expected SENSOR=/bag/topic")
        name, topic = item.split("=", 1)
        mapping[name.strip()] = topic.strip()
    progress = ProgressLine("import", quiet=args.quiet)
    try:
        result = import_ros2_bag(
            args.bag,
            rig,
            args.output,
            topics=mapping or None,
            image_format=args.format,
            progress=progress,
        )
    finally:
        progress.close()
    if not args.quiet:
        print(result.describe())
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``simulate`` (and, where implemented, ``capture`` and ``import``)."""
    p = sub.add_parser(
        "simulate",
        help="render a simulated capture of a rig into an MCAP log with ground truth",
        description="Render every camera of RIG (a YAML path or a preset name) while a "
        "ball moves through the common view, and write a capture log with the frames, "
        "the camera calibrations and the ground truth (sensor poses, ball centres).",
    )
    p.add_argument("rig", help="rig YAML or preset name (lab4, atlascar2, ring8, corridor5)")
    p.add_argument("-o", "--output", required=True, help="output MCAP log")
    p.add_argument(
        "--frames",
        type=positive_int,
        default=300,
        help="frames of the fastest sensor (default 300)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--trajectory",
        default="walk",
        help="walk (smooth random path), grid (stops, paper Fig. 12) or a waypoint file "
        "('x y z' or 't_s x y z' rows, reference frame)",
    )
    p.add_argument(
        "--speed", type=finite_float, default=0.6, help="ball speed in m/s (default 0.6)"
    )
    p.add_argument(
        "--faults",
        default="",
        help="faults: 'drop=0.02,jitter_ms=1,offset_ms.SENSOR=10,rate.SENSOR=0.98,"
        "bursts=2,burst_s=1,radius_scale=1.025,depth_scale.SENSOR=1.03,exposure=2,"
        "depth_bleed_px.SENSOR=4' or a YAML file",
    )
    p.add_argument(
        "--clutter",
        default="moderate",
        choices=["none", "low", "moderate", "high"],
        help="background clutter (default moderate)",
    )
    p.add_argument(
        "--distractors", type=non_negative_int, default=0, help="other balls in the room"
    )
    p.add_argument(
        "--occluders", type=non_negative_int, default=0, help="poles that partly hide the ball"
    )
    p.add_argument(
        "--holder",
        default="none",
        choices=["none", "stick", "hand"],
        help="what holds the ball: nothing, a stick or a hand crossing its rim (default none)",
    )
    p.add_argument(
        "--background",
        default="plain",
        choices=["plain", "textured"],
        help="plain walls, or high-contrast checkerboards, stripes and people behind the "
        "working volume (default plain)",
    )
    p.add_argument("--motion-blur", action="store_true", help="blur the ball over 8 ms")
    p.add_argument(
        "--lighting", default="constant", choices=["constant", "varying"], help="lighting"
    )
    p.add_argument(
        "--format", default="jpeg", choices=["jpeg", "png"], help="colour/mono/IR encoding"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(handler=_simulate)

    p = sub.add_parser(
        "capture",
        help="record the rig's sources (devices, video files, image folders, sim) into MCAP",
        description="Record every sensor of RIG from the source its rig YAML names "
        "(source: {type: device|video|images|sim|realsense, ...}) into one capture log. "
        "One reader thread per sensor, bounded queues, one writer; live status on stderr; "
        "Ctrl-C finishes the file cleanly. Frames carry device and host timestamps and are "
        "grouped into frame sets (hardware: shared timestamps; software: host receive "
        "times within a tolerance); a summary counts every frame received, written and "
        "dropped per sensor.",
    )
    p.add_argument("rig", help="rig YAML (each sensor with a source)")
    p.add_argument("-o", "--output", required=True, help="output MCAP log")
    p.add_argument(
        "--duration", type=non_negative_float, default=None, help="stop after this many seconds"
    )
    p.add_argument(
        "--frames", type=positive_int, default=None, help="stop after N frames per sensor"
    )
    p.add_argument(
        "--sync",
        default="auto",
        choices=["auto", "hardware", "software"],
        help="frame-set grouping: hardware (device stamps), software (host receive time); "
        "auto: hardware unless a source is a live device",
    )
    p.add_argument(
        "--tolerance-ms",
        type=non_negative_float,
        default=None,
        help="frame-set tolerance (default: 1 ms hardware, half the fastest frame period software)",
    )
    p.add_argument(
        "--format",
        default="jpeg",
        choices=["jpeg", "png"],
        help="colour/mono/IR encoding (depth is always lossless 16UC1)",
    )
    p.add_argument("--quality", type=jpeg_quality, default=90, help="JPEG quality (default 90)")
    p.add_argument(
        "--compression",
        default="zstd",
        choices=["zstd", "lz4", "none"],
        help="MCAP chunk compression (default zstd; lz4 uses less CPU)",
    )
    p.add_argument("--realtime", action="store_true", help="pace file sources at their frame rates")
    p.add_argument("--seed", type=int, default=0, help="seed of sim sources")
    p.add_argument("-q", "--quiet", action="store_true", help="no status or summary")
    p.set_defaults(handler=_capture)

    p = sub.add_parser(
        "import",
        help="convert a ROS 2 bag (MCAP) into a ballcal capture log",
        description="Read sensor_msgs/msg/Image, CompressedImage and CameraInfo from a "
        "ROS 2 MCAP bag (no ROS needed) and write a ballcal capture log for RIG. Each "
        "sensor's image topic is given with --topic SENSOR=/bag/topic or found among the "
        "usual names (/SENSOR/image_raw, /SENSOR/color/image_raw, ...).",
    )
    p.add_argument("bag", help="ROS 2 bag (.mcap)")
    p.add_argument("--rig", required=True, help="rig YAML or preset name")
    p.add_argument("-o", "--output", required=True, help="output MCAP log")
    p.add_argument(
        "--topic", action="append", metavar="SENSOR=TOPIC", help="bag image topic of a sensor"
    )
    p.add_argument(
        "--format", default="jpeg", choices=["jpeg", "png"], help="encoding of raw colour frames"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(handler=_import)
