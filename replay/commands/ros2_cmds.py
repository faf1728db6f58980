"""``ballcal export`` (a calibration to a ROS 2 bag, URDF/xacro and launch file) and
``ballcal compare`` (two calibrations, a rig's nominal poses or a Kalibr camchain)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_json, add_quiet, json_to_stdout, write_json
from ballcal.replay.errors import ReplayError


def _names(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise ReplayError(f"--name {item!r}: expected CAMERA=SENSOR (e.g. cam0=rgb)")
        cam, sensor = item.split("=", 1)
        out[cam.strip()] = sensor.strip()
    return out


def _export(args: argparse.Namespace) -> int:
    from ballcal.replay.compare import load_poses
    from ballcal.replay.progress import Progress
    from ballcal.replay.ros2export import capture_log_of, export_ros2, load_mount_tree

    calib = Path(args.calib)
    poses = load_poses(calib, names=_names(args.name))
    log: Path | None = None
    if not args.no_bag:
        log = args.log if args.log is not None else capture_log_of(calib)
        if log is None:
            raise ReplayError(
                f"{calib}: cannot find the capture log it came from; give --log LOG "
                "(or --no-bag for the URDF and launch file only)"
            )
        if not log.exists():
            raise ReplayError(f"{log}: no such capture log")
    tree = load_mount_tree(args.mount) if args.mount is not None else []
    progress = Progress("export", quiet=args.quiet or log is None, unit="messages")
    try:
        result = export_ros2(
            poses,
            args.output,
            log_path=log,
            parent_frame=args.parent_frame,
            tree=tree,
            storage=args.storage,
            progress=progress,
        )
    finally:
        progress.close()
    if not args.quiet:
        print(result.describe())
    return EXIT_OK


def _compare(args: argparse.Namespace) -> int:
    from ballcal.replay.compare import compare_poses, load_poses

    names = _names(args.name)
    cmp = compare_poses(load_poses(args.a, names=names), load_poses(args.b, names=names))
    if args.json is not None:
        write_json(args.json, cmp.to_json())
    if not json_to_stdout(args.json):
        print(cmp.table())
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``export`` and ``compare``."""
    from ballcal.capture.ros2 import BAG_STORAGES

    p = sub.add_parser(
        "export",
        help="write a calibration as a ROS 2 bag, a URDF/xacro snippet and a launch file",
        description=(
            "Write the folder OUT: bag/ (a rosbag2 directory with the capture log's images, "
            "camera_info and /tf_static of the calibration, stamped at the capture's start), "
            "calibration.urdf, calibration.urdf.xacro (macro ballcal_calibration) and "
            "calibration.launch.py (tf2_ros static_transform_publisher nodes, ROS 2 Humble "
            "syntax). Transforms are optical to optical unless --parent-frame and --mount "
            "place each sensor relative to its mount frame (docs/capture.md)."
        ),
    )
    p.add_argument(
        "calib",
        help="calibration (LOG.calib.yaml/.json or a calibration .mcap), a rig YAML (nominal "
        "poses) or a Kalibr camchain.yaml",
    )
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder (new)")
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        help="capture log whose images and LiDAR sweeps go into the bag (default: the "
        "calibration's source, followed through its centres log)",
    )
    p.add_argument("--no-bag", action="store_true", help="write no bag, only URDF and launch")
    p.add_argument(
        "--storage",
        choices=list(BAG_STORAGES),
        default="sqlite3",
        help="bag storage: sqlite3 (.db3, ROS 2 Humble's default; default) or mcap",
    )
    p.add_argument(
        "--parent-frame",
        default=None,
        metavar="FRAME",
        help="express every sensor from FRAME (e.g. base_link) instead of the reference "
        "sensor's optical frame; needs --mount unless FRAME is that frame",
    )
    p.add_argument(
        "--mount",
        type=Path,
        default=None,
        metavar="URDF|TF.yaml",
        help="known fixed transforms (a URDF, or a YAML list of {parent, child, t_m, "
        "quat_xyzw | rpy_deg}): the chain from --parent-frame to the reference's frame, and "
        "each sensor's link -> optical frame (its transform is then to the link)",
    )
    p.add_argument(
        "--name",
        action="append",
        metavar="CAM=SENSOR",
        help="Kalibr camera -> sensor name (repeatable; default: from each rostopic)",
    )
    add_quiet(p, "no progress and no summary")
    p.set_defaults(handler=_export)

    p = sub.add_parser(
        "compare",
        help="compare two calibrations (or a rig's nominal poses, or a Kalibr camchain)",
        description=(
            "Per sensor: rotation (degrees, geodesic) and translation (mm) between the "
            "ref_from_sensor poses of A and B, and both in units of the 1-sigma uncertainty "
            "(Mahalanobis, covariances of A and B summed) when a calibration carries one. "
            "Either input may be a ballcal calibration (YAML, JSON, .mcap), a rig YAML or "
            "preset name (its nominal poses) or a Kalibr camchain.yaml (T_cn_cnm1 chain, "
            "cam0 the reference). B is re-expressed relative to A's reference sensor."
        ),
    )
    p.add_argument("a", type=Path, help="calibration A (calibration, rig YAML/preset, camchain)")
    p.add_argument("b", type=Path, help="calibration B (calibration, rig YAML/preset, camchain)")
    p.add_argument(
        "--name",
        action="append",
        metavar="CAM=SENSOR",
        help="Kalibr camera -> sensor name (repeatable; default: from each rostopic)",
    )
    add_json(p, "the comparison (instead of the table when on stdout)")
    p.set_defaults(handler=_compare)
