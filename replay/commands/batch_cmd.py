"""``ballcal batch``: the pipeline of ``ballcal run`` over many logs, locally or on Ray."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Literal

from ballcal.replay.cli import EXIT_ERROR, EXIT_OK
from ballcal.replay.paths import positive_float, positive_int

DEFAULT_OUT_DIR = Path("ballcal-batch")


def shard_length(text: str) -> float | Literal["auto"]:
    """argparse type of ``--shard-s``: ``auto`` or a finite number of seconds > 0."""
    if text.strip().lower() == "auto":
        return "auto"
    return positive_float(text)


def _batch(args: argparse.Namespace) -> int:
    from ballcal.replay.batch import collect_items, failure_line, run_batch
    from ballcal.replay.commands.pipeline_cmds import options_from_args
    from ballcal.replay.errors import ReplayError

    if args.address is not None and args.engine != "ray":
        raise ReplayError("--address needs --engine ray")
    items = None
    if args.retry_failed:
        if args.inputs:
            raise ReplayError("--retry-failed takes the logs of the previous batch in -o; no INPUT")
    elif not args.inputs:
        raise ReplayError("give INPUT logs, folders or manifests (or --retry-failed)")
    else:
        items = collect_items([Path(p) for p in args.inputs], exclude=args.output_dir)
    opts = options_from_args(args, None)
    summary = run_batch(
        items,
        opts,
        args.output_dir,
        engine=args.engine,
        workers=args.workers,
        address=args.address,
        retry_failed=args.retry_failed,
        quiet=args.quiet or args.json is not None,
        stream=sys.stderr,
        shard_s=args.shard_s,
    )
    failed = summary.failed
    from ballcal.replay.cliopts import STDOUT, write_json

    write_json(
        args.json,
        {
            "out_dir": str(summary.out_dir),
            "logs": len(summary.results),
            "processed": summary.processed,
            "failed": [{"log": r["log"], "error": r["error"]} for r in failed],
            "results": str(summary.out_dir / "results.json"),
        },
    )
    if args.json is None or str(args.json) != STDOUT:
        rate = summary.processed / summary.seconds if summary.seconds > 0 else 0.0
        print(
            f"{len(summary.results) - len(failed)} of {len(summary.results)} logs calibrated "
            f"({summary.processed} processed in {summary.seconds:.1f} s, {rate:.2f} logs/s, "
            f"{summary.frames} frames, engine {args.engine}, {args.workers} "
            f"worker{'s' if args.workers != 1 else ''})"
        )
        for r in failed:
            print(f"failed: {failure_line(r)}")
        if failed:
            print(f"re-run the failed logs: ballcal batch --retry-failed -o {summary.out_dir}")
        print(f"results: {summary.out_dir / 'results.json'} (and results.csv)")
    return EXIT_ERROR if failed else EXIT_OK


def register(sub: Any) -> None:
    """Add ``batch``."""
    from ballcal.replay.batch import ENGINES
    from ballcal.replay.commands.pipeline_cmds import add_pipeline_options

    p = sub.add_parser(
        "batch",
        help="detect and calibrate many logs on a local process pool or a Ray cluster",
        description=(
            "Run detect -> calibrate (as `ballcal run`) over every log of a batch. INPUT: "
            "capture logs, folders (searched for capture logs) or manifests (CSV with a "
            "'log' column, optional 'rig', other columns are tags; or YAML: a list of "
            "{log, rig, tags}). Each log's outputs and stage cache go to OUTDIR/runs/ID/, "
            "so a re-run redoes only what changed; OUTDIR/results.json and results.csv "
            "hold every log's status and calibration. A failing log is reported and the "
            "others go on; the exit code is 1 if any failed."
        ),
        conflict_handler="resolve",  # --workers below replaces the detection one
    )
    p.add_argument("inputs", nargs="*", metavar="INPUT", help="log, folder or manifest")
    p.add_argument(
        "-o",
        "--output-dir",
        type=Path,
        default=DEFAULT_OUT_DIR,
        help=f"output folder (default: {DEFAULT_OUT_DIR})",
    )
    p.add_argument(
        "--retry-failed",
        action="store_true",
        help="re-run only the failed and unfinished logs of the batch in -o (no INPUT)",
    )
    p.add_argument(
        "--force",
        action="append",
        metavar="STAGE",
        help="re-run STAGE (detect, calibrate, all) and everything after it on every log; "
        "repeatable",
    )
    add_pipeline_options(p)
    p.add_argument(
        "--engine",
        choices=list(ENGINES),
        default="local",
        help="local: a process pool on this machine; ray: Ray tasks (default: local)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="logs processed at once (local processes, or the CPUs of a local Ray); "
        "each log is detected in one process; --shard-s auto cuts a long log into at most "
        "this many shards, also with --address (default 1)",
    )
    p.add_argument(
        "--shard-s",
        type=shard_length,
        default=None,
        metavar="SECONDS|auto",
        help="detect each log longer than SECONDS (log time) in time shards of that length, "
        "spread over the workers; auto: each log in as many equal shards as --workers, "
        "but at least 512 camera images each (a shorter log, or --workers 1: one task); "
        "the centres log is the same file as without (default: every log in one task)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="--engine ray: address of a running Ray cluster (ray://HOST:10001, HOST:6379 "
        "or auto; default: start a local Ray for this batch)",
    )
    p.set_defaults(handler=_batch)
