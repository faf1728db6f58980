"""``ballcal detect``: ball observations for every frame and sensor of a capture log."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import (
    DeprecatedAlias,
    add_json,
    add_quiet,
    add_rrd,
    json_to_stdout,
    write_json,
)
from ballcal.replay.paths import positive_int
from ballcal.replay.progress import Progress


def _detect(args: argparse.Namespace) -> int:
    from ballcal.detect import detect_log, load_detect_config
    from ballcal.replay.errors import ReplayError
    from ballcal.replay.paths import check_output, parse_radius
    from ballcal.schemas import open_log

    radius_m = parse_radius(args.radius)
    config = None if args.detect_config is None else load_detect_config(args.detect_config)
    log = open_log(args.log)
    if log.kind in ("centres", "calibration"):
        raise ReplayError(
            f"{args.log}: this is a {log.kind} log; `ballcal detect` reads a capture log"
        )
    if args.output is not None:
        check_output(args.output, args.log, option="-o")
    if args.rrd:
        check_output(args.rrd, args.log, args.output, option="--rrd")
    if args.json is not None and not json_to_stdout(args.json):
        check_output(args.json, args.log, args.output, args.rrd, option="--json")
    progress = Progress("detect", quiet=args.quiet)
    with progress:
        summary = detect_log(
            args.log,
            args.output,
            detector=args.detector,
            model_path=args.model,
            workers=args.workers,
            progress=progress,
            sensors=args.sensor or None,
            radius_m=radius_m,
            config=config,
        )
    if args.rrd:
        _write_rrd(Path(args.rrd), Path(args.log), summary.out_path)
    write_json(args.json, summary.to_dict())
    if not args.quiet and not json_to_stdout(args.json):
        print(summary.describe())
    return EXIT_OK


def _write_rrd(rrd: Path, log_path: Path, centres_log: Path) -> None:
    """The review recording of a detection run (``replay.review.write_review``, the
    layout of ``ballcal replay LOG --centres CENTRES``): images, LiDAR points, detections,
    3D centres at the rig's nominal poses; no calibration panels."""
    from ballcal.replay.commands.replay_cmd import review_of_logs
    from ballcal.replay.review import write_review
    from ballcal.schemas import open_log

    rig = open_log(centres_log).require_rig()  # the radius the detector used
    review, _ = review_of_logs(rig, log_path, centres_log, None)
    write_review(rrd, rig=rig, capture_log=log_path, centres_log=centres_log, review=review)


def register(sub: Any) -> None:
    """Add ``detect``."""
    p = sub.add_parser(
        "detect",
        help="detect the ball in every frame; write the per-sensor centres log",
        description=(
            "Detect the calibration ball in every image of every camera of a capture log "
            "and write LOG.centres.mcap: one ballcal.BallObservation per frame and sensor "
            "(detected or not, with the reason), foxglove ImageAnnotations overlays and a "
            "summary. 3D centres are in each sensor's frame, with a 3x3 covariance."
        ),
    )
    p.add_argument("log", help="capture MCAP log (with the rig embedded)")
    p.add_argument(
        "--detector",
        choices=["auto", "onnx", "hough"],
        default="auto",
        help="coarse detector: auto = the ONNX model when present, Hough otherwise or on "
        "low confidence (default: auto)",
    )
    p.add_argument(
        "--model",
        metavar="FILE",
        help="ONNX model, ballnet or a YOLO export (default: the shipped "
        "detect/models/ballnet.onnx)",
    )
    p.add_argument("-o", "--output", help="output centres log (default: LOG.centres.mcap)")
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes (default: 1)")
    p.add_argument(
        "--sensor",
        action="append",
        metavar="NAME",
        help="only this sensor (repeatable; default: all)",
    )
    p.add_argument(
        "--radius",
        metavar="M",
        help="ball radius in metres, replacing the rig's in the log (recorded in the output)",
    )
    p.add_argument(
        "--detect-config",
        metavar="FILE",
        help="YAML mapping of detection options to values (see docs/detection.md)",
    )
    add_rrd(p, "also write the Rerun review of the detections (the layout of `ballcal replay`)")
    p.add_argument("--rerun", dest="rrd", action=DeprecatedAlias, new="--rrd")
    add_json(p, "the detection summary")
    add_quiet(p, "no progress and no summary table")
    p.set_defaults(handler=_detect)
