"""``ballcal detect``: ball observations for every frame and sensor of a capture log."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.paths import positive_int


class _Progress:
    """frames done/total, rate and ETA on stderr, at most ~5 updates per second."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if now - self.last < 0.2 and done < total:
            return
        self.last = now
        el = now - self.t0
        rate = done / el if el > 0 else 0.0
        eta = (total - done) / rate if rate > 0 and total >= done else 0.0
        pct = 100.0 * done / total if total else 100.0
        width = 24
        fill = int(width * min(pct, 100.0) / 100.0)
        bar = "#" * fill + "-" * (width - fill)
        sys.stderr.write(
            f"\r{self.label} [{bar}] {done}/{total} frames {pct:5.1f}% "
            f"{rate:6.1f} frames/s ETA {eta:5.1f} s"
        )
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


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
    if args.rerun:
        check_output(args.rerun, args.log, args.output, option="--rerun")
    progress = None if args.quiet else _Progress("detect")
    rec: Any = None
    if args.rerun:
        import rerun as rr

        rec = rr.RecordingStream("ballcal-detect")
        rec.save(args.rerun)
    try:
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
        if progress is not None:
            progress.close()
        if rec is not None:
            rec.disconnect()
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    elif not args.quiet:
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
    p.add_argument("--model", help="ONNX model (ballnet or a YOLO export); default: shipped")
    p.add_argument("-o", "--output", help="output centres log (default: LOG.centres.mcap)")
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes (default: 1)")
    p.add_argument("--sensor", action="append", help="only this sensor (repeatable)")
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
    p.add_argument("--rerun", metavar="RRD", help="also write a Rerun recording to this file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")
    p.set_defaults(handler=_detect)
