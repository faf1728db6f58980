"""``ballcal info``, ``ballcal recover``, ``ballcal check-rig``: inspect logs and rigs."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ballcal.replay.cli import EXIT_OK


def _info(args: argparse.Namespace) -> int:
    from ballcal.schemas import open_log

    log = open_log(args.log)
    topics = log.topics()
    rig = log.rig
    report: dict[str, Any] = {
        "path": str(log.path),
        "kind": log.kind,
        "truncated": log.truncated,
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
    if args.json:
        print(json.dumps(report, indent=2))
        return EXIT_OK
    print(f"log:   {log.path} ({log.kind or 'unknown kind'})")
    if log.recovery is not None:
        print(f"WARNING {log.recovery.describe(log.path)}")
    if rig is None:
        print("rig:   none embedded")
    else:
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
    print(
        f"wrote {args.output}: {report.messages_recovered} messages recovered, "
        f"{report.lost_bytes} of {report.file_bytes} bytes lost"
        + (f" ({report.reason})" if report.reason else "")
    )
    return EXIT_OK


def _check_rig(args: argparse.Namespace) -> int:
    from ballcal.schemas import load_rig

    rig = load_rig(args.rig)
    print(
        f"{args.rig}: rig {rig.name!r} OK, ball radius {rig.ball.radius_m * 1000:.1f} mm, "
        f"reference {rig.reference}"
    )
    for s in rig.sensors:
        k = s.camera_matrix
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
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``info``, ``recover`` and ``check-rig``."""
    p = sub.add_parser(
        "info",
        help="list a log's topics, message counts and embedded rig",
        description="Show what a ballcal MCAP log holds. A truncated log is "
        "read in recovery mode and the loss is reported.",
    )
    p.add_argument("log", help="MCAP log")
    p.add_argument("--json", action="store_true", help="print a JSON report")
    p.set_defaults(handler=_info)

    p = sub.add_parser(
        "recover",
        help="salvage a truncated log into a complete one",
        description="Re-write every complete message of a log cut short by a "
        "crash or power loss into a new, indexed MCAP file.",
    )
    p.add_argument("log", help="truncated MCAP log")
    p.add_argument("-o", "--output", required=True, help="output MCAP path")
    p.set_defaults(handler=_recover)

    p = sub.add_parser(
        "check-rig",
        help="validate a rig YAML and print its sensors",
        description="Load a rig YAML with full validation; errors name the "
        "file, the key path and what was expected.",
    )
    p.add_argument("rig", help="rig YAML")
    p.set_defaults(handler=_check_rig)
