"""``ballcal run`` and ``ballcal evaluate``: the pipeline over a recorded log, and its score."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_json, add_quiet, add_rrd, json_to_stdout, write_json
from ballcal.replay.paths import positive_int

METHOD_ORDER = ["spw", "mpw", "mpw-refine", "joint"]


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``run`` and ``demo``."""
    p.add_argument(
        "--detector",
        choices=["auto", "onnx", "hough"],
        default="auto",
        help="ball detector: the ONNX model when present, else Hough (default: auto)",
    )
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        metavar="FILE",
        help="ONNX model file (default: the shipped detect/models/ballnet.onnx)",
    )
    p.add_argument(
        "--workers", type=positive_int, default=1, help="detection worker processes (default 1)"
    )
    p.add_argument(
        "--detect-config",
        metavar="FILE",
        type=Path,
        help="YAML mapping of detection options to values (docs/detection.md)",
    )
    from ballcal.replay.commands.calib import add_calibration_options

    add_calibration_options(p)
    add_quiet(p, "no progress and no report")
    add_json(p, "a machine-readable summary")


def options_from_args(args: argparse.Namespace, out_dir: Path | None) -> Any:
    """``RunOptions`` from parsed arguments."""
    from ballcal.replay.commands.calib import calibration_kwargs
    from ballcal.replay.paths import parse_radius
    from ballcal.replay.pipeline import RunOptions

    kwargs = calibration_kwargs(args)
    # --radius M: detect with M (the centres log then records it, and calibration takes
    # the radius the centres were detected with); --radius estimate: the joint solve's
    radius_m = None
    if kwargs.get("radius", "rig") not in ("rig", "estimate"):
        radius_m = parse_radius(kwargs["radius"])
        kwargs["radius"] = "rig"
    detect_config = None
    if getattr(args, "detect_config", None) is not None:
        from ballcal.detect import load_detect_config

        detect_config = load_detect_config(args.detect_config)
    return RunOptions(
        detector=args.detector,
        model_path=args.model,
        workers=args.workers,
        radius_m=radius_m,
        detect_config=detect_config,
        out_dir=out_dir,
        force=frozenset(getattr(args, "force", None) or []),
        quiet=args.quiet or json_to_stdout(args.json),
        **kwargs,
    )


def errors_json(errors: Any) -> list[dict[str, Any]]:
    """The ``sensors`` list of the evaluation JSON."""
    return [
        {
            "name": sensor,
            "methods": {
                m: {"rot_err_deg": e.rot_err_deg, "trans_err_mm": e.trans_err_mm}
                for m, e in per.items()
            },
        }
        for sensor, per in errors.items()
    ]


def _run(args: argparse.Namespace) -> int:
    from ballcal.replay.paths import check_output
    from ballcal.replay.pipeline import run_pipeline, run_summary

    if args.rrd is not None:
        check_output(args.rrd, args.log, option="--rrd")
    if args.json is not None and not json_to_stdout(args.json):
        check_output(args.json, args.log, args.rrd, option="--json")
    opts = options_from_args(args, args.output_dir)
    lines: list[str] = []
    to_stdout = json_to_stdout(args.json)

    def say(line: str) -> None:
        lines.append(line)
        if not to_stdout:
            print(line, file=sys.stderr)

    # The review recording is built from the stage outputs afterwards (write_review), so no
    # stream is handed to the stages: nothing is held in memory while they run.
    result = run_pipeline(Path(args.log), opts, say=say)
    if args.rrd is not None:
        _write_rrd(args.rrd, result, opts)
    summary = {
        "log": str(result.log),
        "centres": str(result.centres),
        "calibration": str(result.calib_yaml),
        "report": str(result.report),
        "stages": [{"name": s.name, "ran": s.ran, "seconds": s.seconds} for s in result.stages],
        "final_method": result.final_method,
        **run_summary(result.calib_json, result.centres),
    }
    write_json(args.json, summary)
    if not to_stdout:
        doc = json.loads(result.calib_json.read_text(encoding="utf-8"))
        for line in calibration_summary(doc, quiet=args.quiet):
            print(line)
        print(f"calibration: {result.calib_yaml} (and {result.calib_json.name})")
    return EXIT_OK


def calibration_summary(doc: dict[str, Any], *, quiet: bool = False) -> list[str]:
    """A compact per-sensor table of a calibration document (pose, 1σ where the joint
    solve gave one, points, residual), its warnings and one tf2 line per sensor; with
    ``quiet`` the warnings only."""
    warnings = [f"warning: {w}" for w in doc.get("warnings", [])]
    if quiet:
        return warnings
    lines = [
        f"reference {doc.get('reference')}, method {doc.get('method')}",
        f"{'sensor':<12}{'x_m':>9}{'y_m':>9}{'z_m':>9}{'roll':>9}{'pitch':>9}{'yaw':>9}"
        f"{'1sig_t_mm':>11}{'1sig_deg':>10}{'points':>8}{'rms_mm':>8}",
    ]
    for s in doc.get("sensors", []):
        unc = s.get("uncertainty") or {}
        sig_t = max(unc.get("t_sigma_mm") or [float("nan")])
        sig_r = max(unc.get("rpy_sigma_deg") or [float("nan")])
        jr = s.get("joint_residuals") or {}
        rms = jr.get("rms_mm", (s.get("residuals") or {}).get("rms_mm", float("nan")))
        lines.append(
            f"{s['sensor']:<12}"
            + "".join(f"{v:9.4f}" for v in s["t_m"])
            + "".join(f"{v:9.3f}" for v in s["rpy_deg"])
            + f"{sig_t:11.2f}{sig_r:10.4f}{s.get('points_used', 0):8d}{rms:8.2f}"
            + ("  UNRELIABLE" if s.get("status") == "unreliable" else "")
        )
    for name in doc.get("uncalibrated", []):
        lines.append(f"{name:<12}not calibrated")
    if doc.get("ball_radius_estimated"):
        lines.append(
            f"ball radius {1e3 * doc['ball_radius_m']:.2f} mm "
            f"± {1e3 * (doc.get('ball_radius_sigma_m') or 0.0):.2f} (estimated)"
        )
    return lines + warnings + list(doc.get("tf2_static_transform_publisher", []))


def _write_rrd(rrd: Path, result: Any, options: Any = None) -> None:
    """The review recording of a run. When the calibration stage was reused (no
    calibration in memory), it is computed again from the centres with the run's options,
    so the review still shows the per-point errors, removed points and decisions; the
    calibration is deterministic, and a result that differs from the stored one (beyond
    1e-9) is an error, not a silently different review."""
    from ballcal.replay.review import write_review
    from ballcal.replay.reviewdata import review_from_result
    from ballcal.schemas import open_log

    rig = open_log(result.centres).require_rig()
    if result.calibration is None and options is not None:
        result.calibration = _recompute_calibration(result, rig, options)
    write_review(
        rrd,
        rig=rig,
        capture_log=result.log,
        centres_log=result.centres,
        review=review_from_result(result, rig),
    )


def _recompute_calibration(result: Any, rig: Any, options: Any) -> Any:
    import numpy as np

    from ballcal.replay.errors import ReplayError
    from ballcal.replay.pipeline import calibrate_centres

    calib = calibrate_centres(result.centres, rig, options)
    stored = json.loads(result.calib_json.read_text(encoding="utf-8"))
    for s in stored.get("sensors", []):
        mine = calib.sensors.get(s["sensor"])
        if mine is None or not np.allclose(
            mine.final, np.asarray(s["parent_from_child"]), rtol=0.0, atol=1e-9
        ):
            raise ReplayError(
                f"{result.calib_json}: the reused calibration differs from the one its centres "
                f"give now ({s['sensor']}); run again with --force calibrate"
            )
    return calib


def _evaluate(args: argparse.Namespace) -> int:
    from ballcal.replay.calibio import load_calibration, unreliable_sensors
    from ballcal.replay.errors import ReplayError
    from ballcal.replay.evaluate import evaluate_methods, format_table, ground_truth_of, relative_to

    reference, estimates = load_calibration(Path(args.calib))
    unreliable = unreliable_sensors(Path(args.calib))
    gt = ground_truth_of(Path(args.log))
    truth = gt.poses
    if reference not in truth:
        raise ReplayError(
            f"{args.calib}: reference sensor {reference!r} is not a sensor of {args.log} "
            f"({', '.join(truth)})"
        )
    truth = relative_to(truth, reference)
    errors = evaluate_methods(estimates, truth, reference)
    if not errors:
        calibrated = sorted({s for poses in estimates.values() for s in poses} - {reference})
        raise ReplayError(
            f"{args.calib}: none of its sensors ({', '.join(calibrated) or 'none'}) is in "
            f"{args.log} ({', '.join(truth)})"
        )
    methods = [m for m in METHOD_ORDER if m in estimates] + [
        m for m in estimates if m not in METHOD_ORDER
    ]
    if args.json is not None:
        doc: dict[str, Any] = {
            "sensors": errors_json(errors),
            "reference": reference,
            "unreliable": unreliable,
        }
        if gt.faulty:  # fault-free logs keep the output they always had
            doc["ground_truth"] = gt.to_json()
        write_json(args.json, doc)
    if not json_to_stdout(args.json):
        print(
            f"calibration {args.calib} (reference {reference}) against the ground truth of "
            f"{args.log}"
        )
        print(format_table(errors, methods, unreliable=set(unreliable)))
        for name, why in unreliable.items():
            print(f"  {name}: {why}")
        if gt.faulty:
            print(gt.describe())
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``run`` and ``evaluate``."""
    p = sub.add_parser(
        "run",
        help="detect and calibrate a recorded log, reusing unchanged stages",
        description=(
            "Run detect -> calibrate over a recorded MCAP log. Each stage writes its output "
            "beside the log (LOG.centres.mcap, LOG.calib.yaml/json, LOG.run.json), keyed by "
            "its inputs and parameters: a re-run reuses every stage whose inputs and "
            "parameters are unchanged."
        ),
    )
    p.add_argument("log", help="capture log (MCAP) with the rig embedded")
    p.add_argument(
        "-o",
        "--output-dir",
        type=Path,
        default=None,
        help="output folder (default: beside the log)",
    )
    add_rrd(p, "write a Rerun recording of the run", type=Path)
    p.add_argument(
        "--force",
        action="append",
        metavar="STAGE",
        help="re-run STAGE (detect, calibrate, all) and everything after it; repeatable",
    )
    add_pipeline_options(p)
    p.set_defaults(handler=_run)

    p = sub.add_parser(
        "evaluate",
        help="compare a calibration with the ground truth of a simulated log",
        description=(
            "Rotation error (degrees, geodesic) and translation error (mm) of each sensor's "
            "ref_from_sensor against the ground truth carried by a simulated log."
        ),
    )
    p.add_argument("calib", help="calibration file (LOG.calib.yaml or .json)")
    p.add_argument("log", help="simulated log with /ground_truth/tf_static")
    add_json(p, "the errors per sensor and method")
    p.set_defaults(handler=_evaluate)
