"""``ballcal simulate``, ``ballcal capture``, ``ballcal import``: make capture logs."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ballcal.replay.cli import EXIT_ERROR, EXIT_OK
from ballcal.replay.cliopts import add_quiet
from ballcal.replay.livecli import add_live_options
from ballcal.replay.paths import (
    finite_float,
    jpeg_quality,
    non_negative_float,
    non_negative_int,
    positive_int,
)
from ballcal.replay.progress import Progress


def _check_inputs_survive(args: argparse.Namespace, *inputs: str | None) -> None:
    """``-o`` must not name one of the command's input files (the rig, a trajectory or
    faults file, the bag): writing the log would destroy it."""
    from ballcal.replay.paths import check_output
    from ballcal.replay.presets import resolve_rig

    check_output(args.output, resolve_rig(args.rig), *inputs)


def _simulate(args: argparse.Namespace) -> int:
    from ballcal.capture import FaultSpec, simulate
    from ballcal.replay import livecli
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    livecli.check_live_args(args)
    _check_inputs_survive(args, args.trajectory, args.faults)
    rig = load_rig(resolve_rig(args.rig))
    faults = FaultSpec.parse(args.faults) if args.faults else None
    progress = Progress("simulate", quiet=args.quiet)
    tap = (
        livecli.make_tap(args, rig, progress, simulated=True) if livecli.live_wanted(args) else None
    )
    with livecli.tapped(tap, args), progress:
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
            tap=tap,
        )
    if not args.quiet:
        print(summary.describe())
    return EXIT_OK


def _capture(args: argparse.Namespace) -> int:
    from ballcal.capture import make_sources, record
    from ballcal.replay import livecli
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    livecli.check_live_args(args)
    _check_inputs_survive(args)
    rig = load_rig(resolve_rig(args.rig))
    sources = make_sources(rig, realtime=args.realtime, seed=args.seed, sim_frames=args.frames)
    progress = Progress("capture", quiet=args.quiet, total=args.frames)
    tap = (
        livecli.make_tap(args, rig, progress, simulated=False)
        if livecli.live_wanted(args)
        else None
    )

    def status(snap: Any) -> None:
        progress.update(max((s.written for s in snap.sensors.values()), default=0))
        live = f" | {tap.last.line}" if tap is not None and tap.last is not None else ""
        progress.status(snap.line() + live)

    with livecli.tapped(tap, args), progress:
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
            tap=tap,
        )
    if args.strict and result.warnings:
        for line in result.warnings:
            print(f"ballcal capture: error: {line}", file=sys.stderr)
        return EXIT_ERROR
    if not args.quiet:
        print(result.describe())
    else:
        for line in result.warnings:
            print(f"warning: {line}", file=sys.stderr)
    return EXIT_OK


def _import(args: argparse.Namespace) -> int:
    from ballcal.capture import CaptureError, import_ros2_bag
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    _check_inputs_survive(args, args.bag)
    rig = load_rig(resolve_rig(args.rig))
    mapping: dict[str, str] = {}
    for item in args.topic or []:
        if "=" not in item:
            raise CaptureError(f"--topic {item!r}: expected SENSOR=/bag/topic")
        name, topic = item.split("=", 1)
        mapping[name.strip()] = topic.strip()
    progress = Progress("import", quiet=args.quiet)
    with progress:
        result = import_ros2_bag(
            args.bag,
            rig,
            args.output,
            topics=mapping or None,
            image_format=args.format,
            progress=progress,
        )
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
    add_quiet(p, "no progress and no summary")
    add_live_options(p)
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
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit non-zero when a sensor joined no frame set or few (clocks that do not "
        "line up), instead of only warning",
    )
    add_quiet(p, "no live status and no summary")
    add_live_options(p)
    p.set_defaults(handler=_capture)

    p = sub.add_parser(
        "import",
        help="convert a ROS 2 bag (directory, .db3 or .mcap) into a ballcal capture log",
        description="Read sensor_msgs/msg/Image, CompressedImage and CameraInfo (cameras), "
        "PointCloud2 (lidar3d) and LaserScan (lidar2d) from a ROS 2 bag (what `ros2 bag "
        "record` writes: a directory with metadata.yaml, or one .db3 or .mcap file; no ROS "
        "needed) and write a ballcal capture log for RIG. Each sensor's topic is given with "
        "--topic SENSOR=/bag/topic or found among the usual names (/SENSOR/image_raw, "
        "/SENSOR/color/image_raw, /SENSOR/points, /SENSOR/velodyne_points, /SENSOR/scan, "
        "...); an rgbd sensor's registered depth stream with --topic SENSOR.depth=/bag/topic "
        "or among /SENSOR/aligned_depth_to_color/image_raw, /SENSOR/depth_registered/"
        "image_raw, ...; the messages' header.frame_id becomes the sensor's frame in the log "
        "and every output after it.",
    )
    p.add_argument("bag", help="ROS 2 bag: a bag directory, a .db3 or a .mcap file")
    p.add_argument("--rig", required=True, help="rig YAML or preset name")
    p.add_argument("-o", "--output", required=True, help="output MCAP log")
    p.add_argument(
        "--topic",
        action="append",
        metavar="SENSOR=TOPIC",
        help="bag topic of a sensor (images, PointCloud2 or LaserScan; SENSOR.depth=TOPIC: an "
        "rgbd sensor's registered depth stream; repeatable; default: found among the usual "
        "names)",
    )
    p.add_argument(
        "--format", default="jpeg", choices=["jpeg", "png"], help="encoding of raw colour frames"
    )
    add_quiet(p, "no progress and no summary")
    p.set_defaults(handler=_import)
