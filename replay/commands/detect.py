"""``ballcal detect``: ball observations for every frame and sensor of a capture log."""

from __future__ import annotations

import argparse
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
    rec: Any = None
    if args.rrd:
        import rerun as rr

        rec = rr.RecordingStream("ballcal-detect")
        rec.save(args.rrd)
    try:
        with progress:
            summary = detect_log(
                args.log,
                args.output,
                detector=args.detector,
                model_path=args.model,
                workers=args.workers,
                progress=progress,
                rerun_stream=rec,
                sensors=args.sensor or None,
                radius_m=radius_m,
                config=config,
            )
    finally:
        if rec is not None:
            rec.disconnect()
    write_json(args.json, summary.to_dict())
    if not args.quiet and not json_to_stdout(args.json):
        print(summary.describe())
    return EXIT_OK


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
    add_rrd(p, "also write a Rerun recording (image, circle and 3D centre per frame)")
    p.add_argument("--rerun", dest="rrd", action=DeprecatedAlias, new="--rrd")
    add_json(p, "the detection summary")
    add_quiet(p, "no progress and no summary table")
    p.set_defaults(handler=_detect)
