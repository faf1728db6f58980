"""``ballcal paths`` (the paper's Table 1) and ``ballcal calibrate`` (centres log → calibration)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_json, add_quiet, json_to_stdout, write_json
from ballcal.replay.errors import ReplayError
from ballcal.replay.paths import non_negative_float, non_negative_int, positive_int

ENUMERATION_CHECK_LIMIT = 200_000
"""``ballcal paths`` counts by enumerating one target when Q_N is at most this."""


def paths_row(n_sensors: int, max_length: int | None = None) -> dict[str, Any]:
    """Table 1 row for N: per-length counts (lengths 1…N−1, zero above ``max_length``),
    Q_N per sensor and the full total; counted by enumeration when small enough."""
    from ballcal.calibrate import enumerate_paths, paths_per_length, paths_per_sensor

    if n_sensors < 3:
        raise ReplayError(f"paths: expected N >= 3 sensors (Table 1 starts at 3), got {n_sensors}")
    if max_length is not None and max_length < 1:
        raise ReplayError(f"paths: --max-length must be >= 1, got {max_length}")
    top = n_sensors - 1 if max_length is None else min(max_length, n_sensors - 1)
    per_length = [c if r <= top else 0 for r, c in enumerate(paths_per_length(n_sensors), 1)]
    enumerated = False
    if paths_per_sensor(n_sensors, top) <= ENUMERATION_CHECK_LIMIT:
        counted = [0] * (n_sensors - 1)
        for p in enumerate_paths(n_sensors, 0, n_sensors - 1, max_length=top):
            counted[len(p) - 2] += 1
        if counted != per_length:  # pragma: no cover - would be a bug in calibrate.paths
            raise ReplayError(f"paths: enumeration {counted} disagrees with eq. 3 {per_length}")
        enumerated = True
    q_n = sum(per_length)
    return {
        "N": n_sensors,
        "per_length": per_length,
        "per_sensor": q_n,
        "full_total": (n_sensors - 1) * q_n,
        "max_length": top,
        "enumerated": enumerated,
    }


def _paths(args: argparse.Namespace) -> int:
    row = paths_row(args.n_sensors, args.max_length)
    if args.json is not None:
        doc = {k: row[k] for k in ("N", "per_length", "per_sensor", "full_total")}
        write_json(args.json, doc, indent=None)
        if json_to_stdout(args.json):
            return EXIT_OK
    n = row["N"]
    widths = [max(len(f"{c:,}"), 3) for c in row["per_length"]]
    head = "  ".join(f"{r:>{w}}" for r, w in zip(range(1, n), widths, strict=True))
    body = "  ".join(f"{c:>{w},}" for c, w in zip(row["per_length"], widths, strict=True))
    print(f"N = {n}: transformation paths per sensor by length (paper Table 1, eq. 3)")
    print(f"length  {head}")
    print(f"paths   {body}")
    limit = "" if row["max_length"] == n - 1 else f" (lengths <= {row['max_length']})"
    print(f"Q_N = {row['per_sensor']:,} per sensor{limit}")
    print(f"full total = (N-1) x Q_N = {row['full_total']:,}")
    return EXIT_OK


def _calibrate(args: argparse.Namespace) -> int:
    from ballcal.calibrate import CalibrationError
    from ballcal.calibrate.output import calibration_document, report_table, tf2_commands
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.centres import calibration_message, centres_input_warnings, load_centres
    from ballcal.replay.paths import check_output
    from ballcal.replay.progress import Progress
    from ballcal.schemas import open_log

    centres = Path(args.centres)
    if not centres.exists():
        raise ReplayError(f"{centres}: no such centres log")
    if args.output is not None:
        check_output(args.output, centres, option="-o")
    if args.log is not None:
        check_output(args.log, centres, args.output, option="--log")
    if args.json is not None and not json_to_stdout(args.json):
        check_output(args.json, centres, args.output, args.log, option="--json")
    quiet = args.quiet
    progress = Progress("read centres", quiet=quiet, unit="messages")
    load_warnings: list[str] = []
    tracks = load_centres(centres, progress=progress, warn=load_warnings.append)
    progress.close()
    for line in load_warnings:
        print(f"warning: {line}", file=sys.stderr)
    rig = open_log(centres).require_rig()
    reference = args.reference or rig.reference
    t0 = time.perf_counter()
    try:
        result = calibrate_with_rig(
            tracks,
            rig,
            reference,
            calibration_kwargs(args),
            input_warnings=[*centres_input_warnings(centres), *load_warnings],
        )
    except CalibrationError as exc:
        raise ReplayError(f"{centres}: {exc}") from exc
    elapsed_s = time.perf_counter() - t0
    doc = calibration_document(result, source=str(centres))
    report_stream = sys.stderr if json_to_stdout(args.json) else sys.stdout
    # the log first: if it cannot be written (disk full), no calibration file is left
    # that could be taken for the outcome of a successful run
    if args.log is not None:
        _write_calibration_log(args.log, rig, result, centres, calibration_message)
    if args.output is not None:
        if args.output.suffix == ".json":
            text = json.dumps(doc, indent=2) + "\n"
        else:
            from ballcal.calibrate.output import to_yaml

            text = to_yaml(result, source=str(centres))
        _write_text(args.output, text)
    write_json(args.json, doc)
    if not quiet:
        counts = ", ".join(f"{n} {len(t)}" for n, t in tracks.items())
        print(f"{centres}: detected centres per sensor: {counts}", file=report_stream)
        missing = [s.name for s in rig.sensors if s.name not in tracks]
        if missing:
            print(f"warning: no detections for {', '.join(missing)}", file=report_stream)
        print(report_table(result), file=report_stream)
        for line in tf2_commands(result):
            print(line, file=report_stream)
        where = f" -> {args.output}" if args.output is not None else ""
        print(f"calibrated in {1e3 * elapsed_s:.1f} ms{where}", file=report_stream)
    return EXIT_OK


def _write_text(path: Path, text: str) -> None:
    from ballcal.schemas.safeio import write_text_atomic

    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise ReplayError(f"{path}: cannot write calibration: {exc.strerror}") from exc


def _write_calibration_log(
    path: Path, rig: Any, result: Any, centres: Path, calibration_message: Any
) -> None:
    from ballcal.replay.calibio import capture_start_ns
    from ballcal.schemas import LogWriter, Pose, frame_transforms, topics

    stamp_ns = capture_start_ns(centres)  # the capture's start, not the wall clock
    msg = calibration_message(result, source_log=str(centres), stamp_ns=stamp_ns)
    tf = frame_transforms(
        [
            (s.parent_frame, s.child_frame, Pose.from_matrix(s.final))
            for s in result.sensors.values()
        ],
        stamp_ns,
    )
    with LogWriter(
        path, rig, kind="calibration", extra={"source_log": str(centres)}, atomic=True
    ) as writer:
        writer.write(topics.CALIBRATION, msg, stamp_ns)
        writer.write(topics.TF_STATIC, tf, stamp_ns)


def _radius_text(text: str) -> str:
    """``--radius``: 'rig', 'estimate' or a radius in metres (checked as ``detect`` does)."""
    from ballcal.replay.paths import parse_radius

    if text in ("rig", "estimate"):
        return text
    return repr(parse_radius(text))


def _length_weights(text: str) -> str | None:
    if text not in ("uniform", "per-length"):
        raise argparse.ArgumentTypeError(f"expected uniform or per-length, got {text!r}")
    return None if text == "uniform" else text


def add_calibration_options(p: argparse.ArgumentParser) -> None:
    """Calibration options shared by ``ballcal calibrate``, ``ballcal run`` and ``ballcal demo``;
    their defaults are ``calibrate.CalibrationOptions``'s."""
    from ballcal.calibrate import COMBINE_METHODS
    from ballcal.calibrate.options import DEFAULTS as D
    from ballcal.calibrate.options import METHODS, PAIRWISE_MODES

    p.add_argument(
        "--method",
        choices=list(METHODS),
        default=D.method,
        help="final result: joint (default: one covariance-weighted solve over every sensor "
        "and ball position, with 1-sigma per pose; docs/calibration.md), or the paper's: "
        "spw (direct pairs with the reference), mpw (paths combined), mpw-refine (MPW-based "
        "point removal, then SPW); all are computed and written",
    )
    p.add_argument(
        "--radius",
        default="rig",
        metavar="rig|estimate|M",
        help="ball radius: the rig's (default); estimate (joint solve, needs a depth "
        "sensor); or M metres (run/demo: detect with it; calibrate: the true radius of a "
        "ball detected with the rig's, joint solve)",
    )
    p.add_argument(
        "--depth-scale",
        choices=["fixed", "estimate"],
        default="fixed",
        help="joint: estimate one range scale per depth sensor (structured-light depth that "
        "reads a few %% long) or keep it 1 (default)",
    )
    p.add_argument(
        "--paths",
        default=D.paths,
        help="all | max-length:L | length2 | longest | n-length3 | direct (default all)",
    )
    p.add_argument(
        "--combine",
        choices=list(COMBINE_METHODS),
        default=D.combine,
        help="MPW: how the estimates of the transformation paths are averaged (eq. 12-16): "
        "svd (rotation nearest the weighted mean of the matrices), euler (mean of the "
        "angles, wrapped at 180 deg) or quaternion (weighted quaternion mean)",
    )
    p.add_argument(
        "--tolerance-ms",
        type=non_negative_float,
        default=D.tolerance_ns / 1e6,
        help=f"max stamp difference of pairs ({D.tolerance_ns / 1e6:g} ms)",
    )
    p.add_argument(
        "--chauvenet-iterations",
        type=non_negative_int,
        default=D.chauvenet_iterations,
        help=f"(default {D.chauvenet_iterations}, as the paper)",
    )
    p.add_argument(
        "--association",
        choices=["interpolate", "stamps", "frame-index"],
        default=D.association,
        help=(
            "linear interpolation of the ball track (default, as `ballcal run`; sensors at "
            "different rates), nearest stamp within the tolerance (the paper's pairing), "
            "or shared frame index"
        ),
    )
    p.add_argument(
        "--pairwise",
        choices=list(PAIRWISE_MODES),
        default=D.pairwise,
        help="match each pair once and invert, or match both ways",
    )
    p.add_argument(
        "--point-weights",
        choices=["covariance", "none"],
        default=D.point_weights,
        help="SPW point weights 1 / (tr Σa + tr Σb) from the detections' covariances "
        "(default), or none (the paper)",
    )
    p.add_argument(
        "--length-weights",
        type=_length_weights,
        default=None,
        help="uniform (paper: every path weighs 1) or per-length (each length weighs 1)",
    )
    p.add_argument(
        "--min-pair-points",
        type=positive_int,
        default=D.min_pair_points,
        help=f"fewer: the pair is skipped (default {D.min_pair_points})",
    )
    p.add_argument(
        "--refine-rule",
        choices=["chauvenet", "paper"],
        default=D.refine_rule,
        help="MPW-based removal: chauvenet (outlying excess only; default, as `ballcal run`) "
        "or paper (every point with e_MPW > e_SPW; docs/pipeline.md)",
    )
    p.add_argument(
        "--gross-outlier",
        type=non_negative_float,
        default=D.gross_outlier_rel,
        metavar="REL",
        help="drop points with relative error > REL under a RANSAC fit before Chauvenet "
        f"(default {D.gross_outlier_rel}; 0 disables = the paper's procedure)",
    )
    p.add_argument(
        "--time-offsets",
        choices=["none", "estimate"],
        default=D.time_offsets,
        help="estimate and correct each sensor's clock offset against the reference",
    )
    p.add_argument(
        "--max-time-offset-ms",
        type=non_negative_float,
        default=D.max_time_offset_ns / 1e6,
        help=f"offset search range (±{D.max_time_offset_ns / 1e6:g} ms)",
    )


def calibration_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """``calibrate_rig`` keyword arguments from :func:`add_calibration_options`' options."""
    return {
        "method": args.method,
        "paths": args.paths,
        "combine": args.combine,
        "tolerance_ns": round(args.tolerance_ms * 1e6),
        "chauvenet_iterations": args.chauvenet_iterations,
        "association": args.association,
        "pairwise": args.pairwise,
        "point_weights": args.point_weights,
        "length_weights": args.length_weights,
        "min_pair_points": args.min_pair_points,
        "refine_rule": args.refine_rule,
        "gross_outlier_rel": args.gross_outlier if (args.gross_outlier or 0) > 0 else None,
        "time_offsets": args.time_offsets,
        "max_time_offset_ns": round(args.max_time_offset_ms * 1e6),
        "radius": _radius_text(args.radius),
        "depth_scale": args.depth_scale,
    }


def register(sub: Any) -> None:
    """Add ``paths`` and ``calibrate``."""
    p = sub.add_parser(
        "paths",
        help="count transformation paths for N sensors (the paper's Table 1)",
        description=(
            "Number of transformation paths of each length from the reference to one sensor "
            "(P(N-2, r-1), eq. 3) and the full total (N-1) x Q_N, as in Table 1 of Santos et "
            "al. 2020. Counted by enumerating the paths when there are at most "
            f"{ENUMERATION_CHECK_LIMIT:,} per sensor."
        ),
    )
    p.add_argument("n_sensors", type=int, metavar="N", help="number of sensors (>= 3)")
    p.add_argument(
        "--max-length", type=int, default=None, metavar="L", help="only paths of length <= L"
    )
    add_json(p, "the row (N, per_length, per_sensor, full_total)")
    p.set_defaults(handler=_paths)

    p = sub.add_parser(
        "calibrate",
        help="calibrate the rig from a centres log (joint solve; SPW, MPW, MPW-refine)",
        description=(
            "Compute every sensor's ref_from_sensor from the ball centres of a centres log: "
            "association by timestamps, SPW (Arun) per sensor pair, Chauvenet outlier removal, "
            "multi-pairwise combination over transformation paths, MPW-based point refinement "
            "(the paper's procedure), then the joint solve over every sensor and ball position "
            "(default final method; its 1-sigma per pose, optionally the ball radius, depth "
            "scales and clocks). Prints a report table and one tf2 static_transform_publisher "
            "line per sensor."
        ),
    )
    p.add_argument("centres", help="centres log (MCAP, from `ballcal detect`)")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        help="write the calibration to this file: YAML, or JSON when it ends in .json",
    )
    add_json(p, "the calibration document (the JSON form of calib.yaml)")
    p.add_argument("--log", type=Path, default=None, help="also write a calibration MCAP log")
    p.add_argument("--reference", default=None, help="reference sensor (default: the rig's)")
    add_calibration_options(p)
    add_quiet(p)
    p.set_defaults(handler=_calibrate)
