"""``ballcal drift``: each sensor's change between calibrations of one rig over time."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.paths import finite_float


def _drift(args: argparse.Namespace) -> int:
    from ballcal.replay.drift import (
        compute_drift,
        format_drift,
        load_calibration_file,
        load_results_table,
    )
    from ballcal.replay.errors import ReplayError

    if args.table is not None and args.calibs:
        raise ReplayError("give calibration files or --table RESULTS, not both")
    if args.table is not None:
        cals = load_results_table(args.table)
    else:
        cals = [load_calibration_file(Path(p)) for p in args.calibs]
    if len(cals) < 2:
        raise ReplayError(f"drift needs at least two calibrations, got {len(cals)}")
    rows = compute_drift(cals, k=args.k, group_tag=args.group, date_tag=args.date_tag)
    from ballcal.replay.cliopts import STDOUT, write_json

    write_json(args.json, {"k": args.k, "rows": [r.to_json() for r in rows]})
    if args.json is None or str(args.json) != STDOUT:
        print(format_drift(rows, args.k))
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``drift``."""
    from ballcal.replay.drift import DEFAULT_K

    p = sub.add_parser(
        "drift",
        help="how far each sensor moved between calibrations of one rig, in mm, deg and sigma",
        description=(
            "Compare calibrations of the same rig over time: each sensor's change from the "
            "baseline (the first calibration, by the date tag when every one has it) in mm "
            "and degrees, and in units of the 1 sigma of that change (both calibrations' "
            "joint-solve covariances, along the direction it moved). Sensors that moved "
            "more than K sigma are flagged."
        ),
    )
    p.add_argument(
        "calibs", nargs="*", metavar="CALIB", help="calibration YAML/JSON files, oldest first"
    )
    p.add_argument(
        "--table",
        type=Path,
        default=None,
        metavar="RESULTS",
        help="a results.json of `ballcal batch` instead of CALIB files (its ok logs)",
    )
    p.add_argument(
        "--k",
        type=finite_float,
        default=DEFAULT_K,
        help=f"flag sensors that moved more than K sigma (default {DEFAULT_K:g})",
    )
    p.add_argument(
        "--group",
        default=None,
        metavar="TAG",
        help="--table: logs with the same value of this tag are one rig (default: all one rig)",
    )
    p.add_argument(
        "--date-tag",
        default="date",
        metavar="TAG",
        help="--table: order by this tag when every log has it (default: date)",
    )
    from ballcal.replay.cliopts import add_json

    add_json(p, "the drift rows (per sensor: change in mm, deg and sigma, flag)")
    p.set_defaults(handler=_drift)
