"""``ballcal info``, ``ballcal recover``, ``ballcal check-rig``: inspect logs and rigs."""

from __future__ import annotations

import argparse
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_json, json_to_stdout, write_json


def _info(args: argparse.Namespace) -> int:
    from ballcal.schemas import open_log

    log = open_log(args.log)
    topics = log.topics()
    rig_error = log.rig_damage  # a damaged embedded rig is part of the report
    rig = None if rig_error else log.rig
    damage = log.verify()  # every chunk's CRC
    if rig_error:
        damage.append(rig_error)
    report: dict[str, Any] = {
        "path": str(log.path),
        "kind": log.kind,
        "truncated": log.truncated,
        "damaged": bool(damage) or (log.recovery is not None and log.recovery.damaged),
        "damage": damage,
        "rig": None
        if rig is None
        else {"name": rig.name, "reference": rig.reference, "sensors": rig.sensor_names},
        "topics": [
            {"topic": t.topic, "schema": t.schema_name, "messages": t.message_count}
            for t in sorted(topics.values(), key=lambda t: t.topic)
        ],
    }
    if log.recovery is not None:
        report["recovery"] = {
            "reason": log.recovery.reason,
            "file_bytes": log.recovery.file_bytes,
            "lost_bytes": log.recovery.lost_bytes,
            "messages_recovered": log.recovery.messages_recovered,
        }
    if args.json is not None:
        write_json(args.json, report)
        if json_to_stdout(args.json):
            return EXIT_OK
    print(f"log:   {log.path} ({log.kind or 'unknown kind'})")
    if log.recovery is not None:
        print(f"WARNING {log.recovery.describe(log.path)}")
    for line in damage:
        print(f"WARNING {line}")
    if rig is None and not rig_error:
        print("rig:   none embedded")
    elif rig is not None:
        print(
            f"rig:   {rig.name}, reference {rig.reference}, sensors {', '.join(rig.sensor_names)}"
        )
    width = max((len(t.topic) for t in topics.values()), default=5)
    print(f"{'topic':<{width}}  {'messages':>8}  schema")
    for t in sorted(topics.values(), key=lambda t: t.topic):
        print(f"{t.topic:<{width}}  {t.message_count:>8}  {t.schema_name}")
    return EXIT_OK


def _recover(args: argparse.Namespace) -> int:
    from ballcal.schemas import salvage_log

    report = salvage_log(args.log, args.output)
    if report.lost_bytes == 0 and not report.reason and not report.damaged:
        print(
            f"wrote {args.output}: {args.log} is complete (nothing lost); "
            f"copied {report.messages_recovered} messages"
        )
        return EXIT_OK
    skipped = (
        f", {report.chunks_skipped} damaged part(s) of {report.bytes_skipped} bytes skipped"
        if report.damaged
        else ""
    )
    print(
        f"wrote {args.output}: {report.messages_recovered} messages recovered{skipped}, "
        f"{report.lost_bytes} of {report.file_bytes} bytes lost"
        + (f" ({report.reason})" if report.reason else "")
    )
    return EXIT_OK


def _check_rig(args: argparse.Namespace) -> int:
    import sys
    import warnings

    from ballcal.replay.cli import EXIT_ERROR
    from ballcal.replay.presets import resolve_rig
    from ballcal.replay.rigviews import view_warnings
    from ballcal.schemas.rigcheck import check_rig_file

    path = resolve_rig(args.rig)
    rig, errors = check_rig_file(path)
    if rig is not None:  # the cameras' detect: blocks, against the detector's options
        from ballcal.detect import DetectError, sensor_config

        for s in rig.sensors:
            try:
                sensor_config(None, s)
            except DetectError as exc:
                errors.append(f"{path}: {exc}")
        if errors:
            rig = None
    if rig is None:
        for line in errors:
            print(f"ballcal check-rig: error: {line}", file=sys.stderr)
        if len(errors) > 1:
            print(f"ballcal check-rig: {path}: {len(errors)} errors", file=sys.stderr)
        return EXIT_ERROR
    print(
        f"{path}: rig {rig.name!r} OK, ball radius {rig.ball.radius_m * 1000:.1f} mm, "
        f"reference {rig.reference}"
    )
    for s in rig.sensors:
        k = s.camera_matrix
        with warnings.catch_warnings():  # scipy's gimbal-lock note on pitch +-90 deg
            warnings.simplefilter("ignore", UserWarning)
            pose = (
                ""
                if s.ref_from_sensor is None
                else (
                    "  t_m=[" + ", ".join(f"{v:.3f}" for v in s.ref_from_sensor.t_m) + "]"
                    " rpy_deg=[" + ", ".join(f"{v:.1f}" for v in s.ref_from_sensor.rpy_deg) + "]"
                )
            )
        if s.lidar is not None:  # LiDARs: the scan pattern instead of intrinsics
            lid = s.lidar
            what = (
                f"{lid.beams} beams x {lid.columns} columns"
                if s.modality.value == "lidar3d"
                else f"{lid.columns} samples at {lid.azimuth_step_deg:g} deg"
            )
            print(
                f"  {s.name:<10} {s.modality.value:<5} {what} "
                f"range noise {lid.range_noise_m * 1e3:g} mm {s.frame_rate_hz:g} Hz{pose}"
            )
            continue
        print(
            f"  {s.name:<10} {s.modality.value:<5} {s.width_px}x{s.height_px} "
            f"fx={k[0, 0]:.1f} fy={k[1, 1]:.1f} {s.frame_rate_hz:g} Hz{pose}"
        )
    cannot = view_warnings(rig)
    for line in cannot:
        print(f"warning: {line}", file=sys.stderr)
    return EXIT_ERROR if cannot and args.strict else EXIT_OK


def register(sub: Any) -> None:
    """Add ``info``, ``recover`` and ``check-rig``."""
    p = sub.add_parser(
        "info",
        help="list a log's topics, message counts and embedded rig",
        description="Show what a ballcal MCAP log holds. A truncated log is "
        "read in recovery mode and the loss is reported.",
    )
    p.add_argument("log", help="MCAP log")
    add_json(p, "the report (path, kind, rig, topics with message counts, recovery)")
    p.set_defaults(handler=_info)

    p = sub.add_parser(
        "recover",
        help="salvage a truncated log into a complete one",
        description="Re-write every complete message of a log cut short by a "
        "crash or power loss into a new, indexed MCAP file.",
    )
    p.add_argument("log", help="MCAP log, truncated or not (a complete log is copied as is)")
    p.add_argument("-o", "--output", required=True, help="output MCAP path (never the input)")
    p.set_defaults(handler=_recover)

    p = sub.add_parser(
        "check-rig",
        help="validate a rig YAML (every error at once), print its sensors and shared views",
        description="Validate a rig YAML or preset in full and report every error at once; "
        "each names the file, the key path and what was expected (docs/rig.md lists every "
        "key). A valid rig is printed sensor by sensor, with a warning for each camera it "
        "cannot calibrate at its nominal poses: one that shares no view with any other "
        "sensor, or has no chain of shared views to the reference.",
    )
    p.add_argument("rig", help="rig YAML or preset name (lab4, atlascar2, ring8, corridor5)")
    p.add_argument(
        "--strict", action="store_true", help="exit with status 1 on warnings, not only errors"
    )
    p.set_defaults(handler=_check_rig)
