"""``ballcal demo``: simulate a rig, record MCAP, detect, calibrate, score against ground truth."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_rrd, json_to_stdout, write_json
from ballcal.replay.paths import positive_int

DEMO_FRAMES = 200
"""Frames the demo simulates by default (6.7 s of a 30 Hz camera)."""
LIDAR_DEMO_FRAMES = 400
"""... of a rig with a LiDAR (13.3 s: 133 sweeps of a 10 Hz LiDAR; docs/lidar.md, moving
the ball, says why)."""


def default_frames(rig: Any) -> int:
    """The demo's frame count for ``rig`` (:data:`DEMO_FRAMES`, or
    :data:`LIDAR_DEMO_FRAMES` when it has a LiDAR)."""
    return LIDAR_DEMO_FRAMES if any(s.modality.is_lidar for s in rig.sensors) else DEMO_FRAMES


def _demo(args: argparse.Namespace) -> int:
    from ballcal.capture import simulate
    from ballcal.replay.commands.pipeline_cmds import METHOD_ORDER, errors_json, options_from_args
    from ballcal.replay.evaluate import evaluate_methods, format_table, ground_truth_poses
    from ballcal.replay.pipeline import run_pipeline
    from ballcal.replay.presets import resolve_rig
    from ballcal.replay.progress import Progress
    from ballcal.schemas import load_rig

    rig_path = resolve_rig(args.rig)
    rig = load_rig(rig_path)
    if args.frames is None:
        args.frames = default_frames(rig)
    quiet = args.quiet or json_to_stdout(args.json)
    t_start = time.monotonic()
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="ballcal-demo-") as tmp:
        log_path = Path(tmp) / f"{rig.name}.mcap"
        progress = Progress("simulate", quiet=quiet)
        t0 = time.monotonic()
        summary = simulate(rig, log_path, frames=args.frames, seed=args.seed, progress=progress)
        progress.close()
        timings["simulate_s"] = time.monotonic() - t0
        if not quiet:
            print(summary.describe(), file=sys.stderr)
        opts = options_from_args(args, Path(tmp))
        result = run_pipeline(
            log_path, opts, say=None if quiet else (lambda s: print(s, file=sys.stderr))
        )
        for stage in result.stages:
            timings[f"{stage.name}_s"] = stage.seconds
        calib_doc = json.loads(result.calib_json.read_text())
        truth = ground_truth_poses(log_path)
        errors = evaluate_methods(result.estimates, truth, rig.reference)
        rrd = Path(args.rrd)
        t0 = time.monotonic()
        if not args.no_rrd:
            from ballcal.replay.commands.pipeline_cmds import _write_rrd

            _write_rrd(rrd, result)
        timings["rrd_s"] = time.monotonic() - t0
    timings["total_s"] = time.monotonic() - t_start
    methods = [m for m in METHOD_ORDER if m in result.estimates]
    unreliable = {
        s["sensor"]: s.get("unreliable_reason") or "unreliable"
        for s in calib_doc.get("sensors", [])
        if s.get("status") == "unreliable"
    }
    calib_warnings = [str(w) for w in calib_doc.get("warnings", [])]
    if args.json is not None:
        doc = {
            "rig": rig.name,
            "reference": rig.reference,
            "frames": args.frames,
            "seed": args.seed,
            "sensors": errors_json(errors),
            "final_method": result.final_method,
            "unreliable": unreliable,
            "warnings": calib_warnings,
            "rrd": None if args.no_rrd else str(rrd),
            "timings": timings,
        }
        write_json(args.json, doc)
        if json_to_stdout(args.json):
            return EXIT_OK
    print(
        f"\nrig {rig.name}: {len(rig.sensors)} sensors, reference {rig.reference}, "
        f"{args.frames} frames, seed {args.seed}"
    )
    print(
        "calibration error against simulator ground truth "
        "(rotation: geodesic angle; translation: Euclidean distance)"
    )
    print(format_table(errors, methods, unreliable=set(unreliable)))
    if calib_warnings:
        print(f"\ncalibration warnings ({result.final_method}):")
        for w in calib_warnings:
            print(f"  {w}")
    if not args.no_rrd:
        print(f"\nRerun recording: {rrd}  (view with: .venv/bin/rerun {rrd})")
    print(f"done in {timings['total_s']:.1f} s")
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``demo``."""
    from ballcal.replay.commands.pipeline_cmds import add_pipeline_options

    p = sub.add_parser(
        "demo",
        help="simulate a rig, calibrate it and compare with ground truth",
        description=(
            "Simulate the 4-sensor lab rig (or another preset) into a temporary MCAP log, "
            "run the full pipeline (detect, calibrate: SPW, MPW, MPW refine), print each "
            "sensor's error against ground truth and write a Rerun recording."
        ),
    )
    p.add_argument("--rig", default="lab4", help="rig preset name or rig YAML (default: lab4)")
    p.add_argument(
        "--frames",
        type=positive_int,
        default=None,
        help=f"simulated frames (default {DEMO_FRAMES}, {LIDAR_DEMO_FRAMES} for a rig with a "
        "LiDAR)",
    )
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    add_rrd(p, "Rerun recording to write (default demo.rrd)", default="demo.rrd")
    p.add_argument("--no-rrd", action="store_true", help="do not write a Rerun recording")
    add_pipeline_options(p)
    p.set_defaults(handler=_demo)
