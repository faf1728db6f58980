"""The ``--live`` options of ``ballcal simulate`` and ``ballcal capture``, and their display.

Terminal status: on a terminal, each update redraws the progress bar's status
(:class:`replay.progress.Progress`); on anything else one plain line per update
(``live frame 88: rgb ready, mono 1.8mm/0.037deg, ... | mono: pose 1σ ...``). When
every sensor is ready a line says so once (``live: EVERY SENSOR READY at frame 240 ...``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

from ballcal.replay.cliopts import add_rrd
from ballcal.replay.errors import ReplayError
from ballcal.replay.live import LiveOptions
from ballcal.replay.livetap import LiveTap, LiveUpdate, ViewerSpec
from ballcal.replay.paths import positive_float, positive_int
from ballcal.replay.progress import Progress, is_terminal
from ballcal.schemas.rig import Rig

_D = LiveOptions()


def add_live_options(p: argparse.ArgumentParser) -> None:
    """``--live`` and its options (target, decimation, viewer)."""
    g = p.add_argument_group("live feedback")
    g.add_argument(
        "--live",
        action="store_true",
        help="detect the ball beside the recording (decimated, in a worker process) and show "
        "coverage, co-visibility, a running calibration and a readiness verdict per sensor",
    )
    g.add_argument(
        "--stop-when-ready",
        action="store_true",
        help="end the capture as soon as every sensor is ready (implies --live)",
    )
    g.add_argument(
        "--target-mm",
        type=positive_float,
        default=_D.target_mm,
        help=f"pose 1-sigma a sensor must reach, translation (default {_D.target_mm:g})",
    )
    g.add_argument(
        "--target-deg",
        type=positive_float,
        default=_D.target_deg,
        help=f"pose 1-sigma a sensor must reach, rotation (default {_D.target_deg:g})",
    )
    g.add_argument(
        "--live-decimate",
        type=positive_int,
        default=_D.decimate,
        help="detect one frame per sensor every N frame periods of the fastest camera "
        f"(default {_D.decimate})",
    )
    g.add_argument(
        "--live-every",
        type=positive_int,
        default=_D.solve_every,
        help=f"new detections between two quick calibrations (default {_D.solve_every})",
    )
    view = g.add_mutually_exclusive_group()
    view.add_argument(
        "--spawn", action="store_true", help="show the live view in a native Rerun viewer"
    )
    view.add_argument(
        "--serve-web",
        action="store_true",
        help="serve the live view to a web browser (no display needed); after the capture it "
        "is served until Ctrl-C or SIGTERM",
    )
    add_rrd(view, "write the live view to a Rerun recording (.rrd)")
    g.add_argument(
        "--port", type=int, default=9876, help="gRPC port of the viewer / server (default 9876)"
    )
    g.add_argument(
        "--web-port",
        type=int,
        default=None,
        help="web viewer port of --serve-web (default: Rerun's, 9090)",
    )


def live_wanted(args: argparse.Namespace) -> bool:
    """True when the command line asks for live feedback."""
    return bool(args.live or args.stop_when_ready)


def check_live_args(args: argparse.Namespace) -> None:
    """Viewer flags without ``--live``: one clear error."""
    if not live_wanted(args) and (args.spawn or args.serve_web or args.rrd is not None):
        raise ReplayError("--spawn, --serve-web and --rrd show the live view: add --live")


class LiveDisplay:
    """Prints the live updates: redraws ``progress``'s status on a terminal, one line per
    update otherwise; the all-ready line once."""

    def __init__(self, progress: Progress, *, quiet: bool, stream: TextIO | None = None) -> None:
        self.progress = progress
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.tty = is_terminal(self.stream)
        self.announced = False

    def __call__(self, update: LiveUpdate) -> None:
        if self.quiet:
            return
        if self.tty:
            self.progress.status(update.line)
        else:
            self.stream.write(update.line + "\n")
            self.stream.flush()
        if update.status.get("all_ready") and not self.announced:
            self.announced = True
            line = (
                f"live: EVERY SENSOR READY at frame {update.status['frame']} (pose 1-sigma within "
                f"{update.status['target_mm']:g} mm / {update.status['target_deg']:g} deg, "
                "coverage spread)"
            )
            if self.tty:
                self.progress.status(line)
            self.stream.write(line + "\n")
            self.stream.flush()


def make_tap(
    args: argparse.Namespace,
    rig: Rig,
    progress: Progress,
    *,
    simulated: bool,
) -> LiveTap:
    """The started :class:`LiveTap` of the command line (``simulated``: every decimated
    frame is processed; with ``--stop-when-ready`` in lockstep, so the stop frame is
    reproducible)."""
    from ballcal.detect import default_model_path

    viewer: ViewerSpec | None = None
    if args.spawn:
        from ballcal.replay.commands.replay_cmd import check_can_spawn

        viewer = ViewerSpec("spawn", port=args.port, executable=str(check_can_spawn()))
    elif args.serve_web:
        viewer = ViewerSpec("serve", port=args.port, web_port=args.web_port)
    elif args.rrd is not None:
        viewer = ViewerSpec("rrd", path=str(Path(args.rrd)))
    options = LiveOptions(
        target_mm=args.target_mm,
        target_deg=args.target_deg,
        decimate=args.live_decimate,
        solve_every=args.live_every,
    )
    tap = LiveTap(
        rig,
        options,
        blocking=simulated,
        lockstep=simulated and args.stop_when_ready,
        stop_when_ready=args.stop_when_ready,
        model_path=default_model_path(),
        viewer=viewer,
        on_update=LiveDisplay(progress, quiet=args.quiet),
    )
    return tap.start()


@contextlib.contextmanager
def tapped(tap: LiveTap | None, args: argparse.Namespace) -> Iterator[None]:
    """Around a recording with an optional tap: an exception (Ctrl-C included) aborts the
    tap's worker and propagates; a recording that ends reports the tap's verdict."""
    try:
        yield
    except BaseException:
        if tap is not None:
            tap.abort()
        raise
    if tap is not None:
        report(tap, args)


def report(tap: LiveTap, args: argparse.Namespace) -> None:
    """After the capture: the verdict, skipped frames, the live view's whereabouts; with
    ``--serve-web``, serve until Ctrl-C."""
    from ballcal.replay.livetap import wait_ready_line

    if not args.quiet:
        print(wait_ready_line(tap), file=sys.stderr)
        if tap.skipped_line():
            print(tap.skipped_line(), file=sys.stderr)
        if args.rrd is not None:
            print(f"live view: {args.rrd} (view with: rerun {args.rrd})", file=sys.stderr)
    elif tap.error is not None:
        print(f"warning: live: {tap.error}", file=sys.stderr)
    if args.serve_web and tap.error is None:
        print(
            f"live view served on http://localhost:{args.web_port or 9090} until Ctrl-C",
            file=sys.stderr,
        )
        import signal

        def stop(_signum: int, _frame: object) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, stop)
        try:
            while tap.serving():
                time.sleep(0.5)
        except KeyboardInterrupt:
            print("stopped serving", file=sys.stderr)
        finally:
            signal.signal(signal.SIGTERM, previous)
    tap.close()
