"""Calibrations out to ROS 2: a bag, a URDF/xacro snippet, a launch file of static transforms.

:func:`export_ros2` writes one folder:

* ``bag/``: a rosbag2 directory (``sqlite3`` or ``mcap`` storage, written by rosbags) with
  every image of a ballcal log (the same JPEG/PNG bytes as ``sensor_msgs/CompressedImage``
  on ``/<sensor>/image_raw/compressed``, depth and raw images as ``sensor_msgs/Image`` on
  ``/<sensor>/image_raw``), a ``CameraInfo`` with each image on ``/<sensor>/camera_info``,
  every LiDAR sweep as ``sensor_msgs/PointCloud2`` on ``/<sensor>/points`` and scan as
  ``sensor_msgs/LaserScan`` on ``/<sensor>/scan`` (:mod:`capture.ros2lidar`),
  and ``/tf_static`` with the calibrated transforms, stamped at the capture's start;
* ``calibration.urdf``: a complete URDF of the transforms (links and fixed joints);
* ``calibration.urdf.xacro``: the same joints as the macro ``ballcal_calibration`` to
  include in a robot's xacro (it declares only the links the robot cannot have yet);
* ``calibration.launch.py``: one ``tf2_ros static_transform_publisher`` node per transform
  (ROS 2 Humble's ``--x … --child-frame-id`` arguments).

By default each sensor's transform is from the reference sensor's optical frame to its own
(optical to optical, as calibrated). With ``parent_frame`` and a mount tree (a URDF, or a
YAML list of transforms) each sensor is expressed relative to a mount frame instead:
``parent_frame`` (e.g. ``base_link``) is placed through the tree's chain to the reference
sensor's frame, and a sensor whose frame has a parent link in the tree (``camera_link`` ->
``camera_optical_frame``) gets the transform ``parent_frame -> camera_link`` that, with the
tree's fixed ``camera_link -> camera_optical_frame``, puts the optical frame where the
calibration says.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.compare import RigPoses
from ballcal.replay.errors import ReplayError

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Transform:
    """A fixed transform: ``parent_from_child`` (4, 4), metres. ``sensor``: the calibrated
    sensor it places ("" for a transform of the mount tree)."""

    parent: str
    child: str
    parent_from_child: Matrix
    sensor: str = ""

    @property
    def xyz_m(self) -> tuple[float, float, float]:
        """Translation in metres."""
        x, y, z = (float(v) for v in self.parent_from_child[:3, 3])
        return x, y, z

    @property
    def quat_xyzw(self) -> tuple[float, float, float, float]:
        """Rotation as a unit quaternion, scalar last."""
        from ballcal.schemas import Pose

        return Pose.from_matrix(self.parent_from_child).quat_xyzw

    @property
    def rpy_rad(self) -> tuple[float, float, float]:
        """URDF ``rpy``: roll, pitch, yaw about fixed axes, R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
        import warnings

        from scipy.spatial.transform import Rotation

        with warnings.catch_warnings():
            # at pitch ±90° (a LiDAR beside a camera) roll and yaw are not unique; scipy's
            # choice (yaw 0) still gives the same rotation, so its warning is noise here
            warnings.filterwarnings("ignore", "Gimbal lock detected", UserWarning)
            r, p, y = Rotation.from_matrix(self.parent_from_child[:3, :3]).as_euler("xyz")
        return float(r), float(p), float(y)


def _from_xyz_rpy(xyz: Sequence[float], rpy_rad: Sequence[float]) -> Matrix:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", list(rpy_rad)).as_matrix()
    m[:3, 3] = list(xyz)
    return m


def _numbers(text: str | None, n: int, where: str) -> list[float]:
    if text is None:
        return [0.0] * n
    try:
        vals = [float(v) for v in text.split()]
    except ValueError as exc:
        raise ReplayError(f"{where}: expected {n} numbers, got {text!r}") from exc
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ReplayError(f"{where}: expected {n} finite numbers, got {text!r}")
    return vals


def _urdf_tree(path: Path, text: str) -> list[Transform]:
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ReplayError(f"{path}: not a valid URDF (XML): {exc}") from exc
    if root.tag != "robot":
        raise ReplayError(f"{path}: not a URDF (the root element is <{root.tag}>, not <robot>)")
    if any(el.tag.startswith("{") for el in root.iter()):
        raise ReplayError(f"{path}: has xacro elements; expand it first (`xacro FILE > x.urdf`)")
    out = []
    for i, joint in enumerate(root.findall("joint")):
        where = f"{path}: joint {joint.get('name', i)!r}"
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise ReplayError(f"{where}: expected <parent link=…/> and <child link=…/>")
        origin = joint.find("origin")
        xyz = _numbers(None if origin is None else origin.get("xyz"), 3, f"{where} origin xyz")
        rpy = _numbers(None if origin is None else origin.get("rpy"), 3, f"{where} origin rpy")
        out.append(
            Transform(str(parent.get("link")), str(child.get("link")), _from_xyz_rpy(xyz, rpy))
        )
    return out


def _yaml_tree(path: Path, doc: Any) -> list[Transform]:
    from scipy.spatial.transform import Rotation

    items = doc.get("transforms") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise ReplayError(
            f"{path}: expected a list of transforms ({{parent, child, t_m, quat_xyzw | "
            "rpy_deg}}) or a URDF"
        )
    out = []
    for i, e in enumerate(items):
        where = f"{path}: transforms[{i}]"
        if not isinstance(e, dict) or not e.get("parent") or not e.get("child"):
            raise ReplayError(f"{where}: expected 'parent' and 'child' frame names")
        try:
            t = np.asarray(e.get("t_m", [0.0, 0.0, 0.0]), dtype=np.float64)
            if "quat_xyzw" in e:
                q = np.asarray(e["quat_xyzw"], dtype=np.float64)
                if q.shape != (4,) or not np.isclose(np.linalg.norm(q), 1.0, atol=1e-6):
                    raise ReplayError(f"{where}.quat_xyzw: expected a unit quaternion [x, y, z, w]")
                rot = Rotation.from_quat(q).as_matrix()
            else:
                rpy = np.asarray(e.get("rpy_deg", [0.0, 0.0, 0.0]), dtype=np.float64)
                if rpy.shape != (3,):
                    raise ReplayError(f"{where}.rpy_deg: expected [roll, pitch, yaw]")
                rot = Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
        except (TypeError, ValueError) as exc:
            raise ReplayError(f"{where}: expected numbers: {exc}") from exc
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ReplayError(f"{where}.t_m: expected [x, y, z] metres")
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = rot, t
        out.append(Transform(str(e["parent"]), str(e["child"]), m))
    return out


def load_mount_tree(path: str | Path) -> list[Transform]:
    """The fixed transforms of a URDF (every joint's ``origin``, at zero joint position) or
    of a YAML list of ``{parent, child, t_m, quat_xyzw | rpy_deg}``."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(f"{p}: cannot read the mount tree: {exc}") from exc
    tree = (
        _urdf_tree(p, text)
        if text.lstrip().startswith("<")
        else _yaml_tree(p, _safe_yaml(yaml, text, p))
    )
    children = [t.child for t in tree]
    twice = sorted({c for c in children if children.count(c) > 1})
    if twice:
        raise ReplayError(f"{p}: frame(s) with two parents: {', '.join(twice)}")
    return tree


def _safe_yaml(yaml: Any, text: str, p: Path) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ReplayError(f"{p}: not valid YAML: {exc}") from exc


def _chain(tree: Sequence[Transform], start: str, goal: str) -> Matrix | None:
    """``start_from_goal`` through the tree (edges walked either way), None if unconnected."""
    from ballcal.calibrate.transforms import invert

    nbrs: dict[str, list[tuple[str, Matrix]]] = {}
    for t in tree:
        nbrs.setdefault(t.parent, []).append((t.child, t.parent_from_child))
        nbrs.setdefault(t.child, []).append((t.parent, invert(t.parent_from_child)))
    todo: list[tuple[str, Matrix]] = [(start, np.eye(4))]
    seen = {start}
    while todo:
        frame, start_from_frame = todo.pop(0)
        if frame == goal:
            return start_from_frame
        for nxt, frame_from_nxt in nbrs.get(frame, []):
            if nxt not in seen:
                seen.add(nxt)
                todo.append((nxt, start_from_frame @ frame_from_nxt))
    return None


def mounted_transforms(
    poses: RigPoses,
    *,
    parent_frame: str | None = None,
    tree: Sequence[Transform] = (),
) -> tuple[list[Transform], list[Transform]]:
    """(calibrated transforms, the tree's transforms they rely on).

    Without ``parent_frame`` and ``tree``: reference optical frame -> each sensor's frame.
    With them see the module doc. Raises ``ReplayError`` when ``parent_frame`` is not
    connected to the reference sensor's frame by the tree.
    """
    from ballcal.calibrate.transforms import invert

    ref_frame = poses.frame(poses.reference)
    parent = parent_frame or ref_frame
    parent_of = {t.child: t for t in tree}
    out: list[Transform] = []
    used: list[Transform] = []
    for name, ref_from_s in poses.poses.items():
        if name == poses.reference:
            continue
        f = poses.frame(name)
        mount = parent_of.get(f)
        if mount is not None and mount.parent != parent:
            out.append(
                Transform(parent, mount.parent, ref_from_s @ invert(mount.parent_from_child), name)
            )
            used.append(mount)
        else:
            out.append(Transform(parent, f, ref_from_s, name))
    if parent != ref_frame:
        placed = {t.child for t in out}
        kept = [t for t in tree if t.child not in placed]  # the calibration replaces these
        parent_from_ref = _chain(kept, parent, ref_frame)
        if parent_from_ref is None:
            raise ReplayError(
                f"--parent-frame {parent}: the mount tree does not connect it to the "
                f"reference sensor's frame {ref_frame!r} (give --mount URDF or tf list)"
            )
        out = [
            Transform(t.parent, t.child, parent_from_ref @ t.parent_from_child, t.sensor)
            for t in out
        ]
        used.extend(_chain_edges(kept, parent, ref_frame))
    return out, [u for i, u in enumerate(used) if all(u is not v for v in used[:i])]


def _chain_edges(tree: Sequence[Transform], start: str, goal: str) -> list[Transform]:
    """The tree's transforms on the path between two frames."""
    nbrs: dict[str, list[tuple[str, Transform]]] = {}
    for t in tree:
        nbrs.setdefault(t.parent, []).append((t.child, t))
        nbrs.setdefault(t.child, []).append((t.parent, t))
    prev: dict[str, tuple[str, Transform] | None] = {start: None}
    todo = [start]
    while todo:
        frame = todo.pop(0)
        for nxt, t in nbrs.get(frame, []):
            if nxt not in prev:
                prev[nxt] = (frame, t)
                todo.append(nxt)
    edges: list[Transform] = []
    node = goal
    while prev.get(node) is not None:
        back = prev[node]
        assert back is not None
        node, t = back
        edges.append(t)
    return edges[::-1]


# --------------------------------------------------------------------------- text outputs


def _f(v: float) -> str:
    return f"{v:.9f}".rstrip("0").rstrip(".") if v != 0 else "0"


def _origin(t: Transform) -> str:
    xyz = " ".join(_f(v) for v in t.xyz_m)
    rpy = " ".join(_f(v) for v in t.rpy_rad)
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _joint(t: Transform, indent: str) -> str:
    name = _node_name(f"{t.child}_joint")
    return (
        f'{indent}<joint name="{name}" type="fixed">\n'
        f'{indent}  <parent link="{t.parent}"/>\n'
        f'{indent}  <child link="{t.child}"/>\n'
        f"{indent}  {_origin(t)}\n"
        f"{indent}</joint>\n"
    )


def urdf_text(calibrated: Sequence[Transform], tree: Sequence[Transform], name: str) -> str:
    """A complete URDF: every frame a link, every transform a fixed joint."""
    joints = [*calibrated, *tree]
    links = list(dict.fromkeys([j.parent for j in joints] + [j.child for j in joints]))
    body = "".join(f'  <link name="{n}"/>\n' for n in links) + "".join(
        _joint(j, "  ") for j in joints
    )
    return (
        f'<?xml version="1.0"?>\n<!-- ballcal calibration: generated by ballcal export -->\n'
        f'<robot name="{name}">\n{body}</robot>\n'
    )


def xacro_text(calibrated: Sequence[Transform], tree: Sequence[Transform], name: str) -> str:
    """A xacro macro ``ballcal_calibration`` with the calibrated joints; it declares the
    links the mount tree does not have (the new child frames), not the parent or the
    tree's links, which the including robot already defines."""
    known = {t.parent for t in tree} | {t.child for t in tree}
    parents = {t.parent for t in calibrated}
    new = [t.child for t in calibrated if t.child not in known]
    links = "".join(f'    <link name="{n}"/>\n' for n in dict.fromkeys(new))
    joints = "".join(_joint(t, "    ") for t in calibrated)
    return (
        '<?xml version="1.0"?>\n<!-- ballcal calibration: generated by ballcal export. Include '
        "it and call the macro:\n"
        '     <xacro:include filename="calibration.urdf.xacro"/> <xacro:ballcal_calibration/>\n'
        f"     The robot must define the link(s) {', '.join(sorted(parents))}. -->\n"
        f'<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="{name}">\n'
        '  <xacro:macro name="ballcal_calibration">\n'
        f"{links}{joints}"
        "  </xacro:macro>\n</robot>\n"
    )


def _node_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", text).strip("_") or "frame"
    return name if not name[0].isdigit() else f"f_{name}"


def static_transform_args(t: Transform) -> list[str]:
    """``static_transform_publisher`` arguments (Humble and later): --x … --child-frame-id."""
    x, y, z = (f"{v:.9f}" for v in t.xyz_m)
    qx, qy, qz, qw = (f"{v:.12f}" for v in t.quat_xyzw)
    return [
        *("--x", x, "--y", y, "--z", z),
        *("--qx", qx, "--qy", qy, "--qz", qz, "--qw", qw),
        *("--frame-id", t.parent, "--child-frame-id", t.child),
    ]


def launch_text(transforms: Sequence[Transform]) -> str:
    """A ROS 2 Python launch file: one ``static_transform_publisher`` node per transform."""
    nodes = ""
    for t in transforms:
        args = ", ".join(f'"{a}"' for a in static_transform_args(t))
        nodes += (
            "            Node(\n"
            '                package="tf2_ros",\n'
            '                executable="static_transform_publisher",\n'
            f'                name="ballcal_tf_{_node_name(t.child)}",\n'
            f"                arguments=[{args}],\n"
            "            ),\n"
        )
    return (
        '"""Static transforms of a ballcal calibration (generated by ballcal export).\n\n'
        "ros2 launch ./calibration.launch.py\n"
        '"""\n\n'
        "from launch import LaunchDescription\n"
        "from launch_ros.actions import Node\n\n\n"
        "def generate_launch_description() -> LaunchDescription:\n"
        "    return LaunchDescription(\n"
        "        [\n"
        f"{nodes}"
        "        ]\n"
        "    )\n"
    )


def tf2_lines(transforms: Sequence[Transform]) -> list[str]:
    """One ``ros2 run tf2_ros static_transform_publisher …`` line per transform."""
    return [
        "ros2 run tf2_ros static_transform_publisher " + " ".join(static_transform_args(t))
        for t in transforms
    ]


# --------------------------------------------------------------------------- the folder


@dataclass
class ExportResult:
    """What :func:`export_ros2` wrote."""

    out_dir: Path
    transforms: list[Transform]
    tree: list[Transform]
    files: list[Path] = field(default_factory=list)
    bag: Path | None = None
    bag_messages: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def describe(self) -> str:
        """A few lines for the terminal: the files, the bag's topics, the tf2 lines."""
        lines = [f"{self.out_dir}:"]
        lines += [f"  {p.relative_to(self.out_dir)}" for p in self.files]
        if self.bag is not None:
            n = sum(self.bag_messages.values())
            lines.append(f"  {self.bag.relative_to(self.out_dir)}/ ({n} messages)")
            lines += [f"    {t:<32} {c:>6}" for t, c in sorted(self.bag_messages.items())]
        lines += tf2_lines(self.transforms)
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def capture_log_of(calib_path: Path) -> Path | None:
    """The capture log a ballcal calibration came from: its ``source``, or, when that is a
    centres log, the centres log's ``source_log``; None when not found."""
    import json

    import yaml

    from ballcal.schemas import open_log, topics
    from ballcal.schemas.errors import BallcalError

    try:
        text = calib_path.read_text(encoding="utf-8")
        doc = json.loads(text) if calib_path.suffix == ".json" else yaml.safe_load(text)
    except (OSError, ValueError, yaml.YAMLError):
        return None
    src = doc.get("source") if isinstance(doc, dict) else None
    for _ in range(2):
        if not src:
            return None
        p = Path(str(src))
        if not p.is_absolute():
            p = (calib_path.parent / p) if (calib_path.parent / p).exists() else p
        if not p.exists():
            return None
        try:
            log = open_log(p)
        except (OSError, BallcalError):
            return None
        if log.kind != "centres":
            return p
        src = log.metadata.get(topics.LOG_METADATA, {}).get("source_log")
    return None


def _write_bag(
    bag_dir: Path,
    log_path: Path,
    poses: RigPoses,
    tf: Sequence[Transform],
    storage: str,
    progress: Callable[[int, int], None] | None,
) -> dict[str, int]:
    from ballcal.capture import Ros2BagWriter
    from ballcal.schemas import Modality, Pose, open_log

    log = open_log(log_path)
    rig = log.require_rig()
    by_topic = {s.topics.image: s for s in rig.sensors}
    have = log.topics()
    if not any(t in have for t in by_topic):
        raise ReplayError(
            f"{log_path}: no image or LiDAR topic of rig {rig.name} ({', '.join(by_topic)}): "
            "not a capture log (export needs the images; --no-bag writes the rest)"
        )
    total = sum(have[t].message_count for t in by_topic if t in have)
    done = 0
    with Ros2BagWriter(bag_dir, storage) as bag:
        first = True
        for m in log.messages(topics=list(by_topic)):
            s = by_topic[m.topic]
            if first:
                triples = [(t.parent, t.child, Pose.from_matrix(t.parent_from_child)) for t in tf]
                bag.write_tf_static(triples, m.log_time_ns)
                first = False
            frame = poses.frames.get(s.name, s.frame_id)
            if s.modality.is_lidar:
                kind = "points" if s.modality is Modality.LIDAR3D else "scan"
                lidar = dataclasses.replace(s, frame_id=frame)
                bag.write_lidar(f"/{s.name}/{kind}", m.message, lidar, m.publish_time_ns)
                done += 1
                if progress is not None:
                    progress(done, total)
                continue
            base = f"/{s.name}/image_raw"
            compressed = m.message.DESCRIPTOR.full_name == "foxglove.CompressedImage"
            topic = f"{base}/compressed" if compressed else base
            bag.write_image(topic, m.message, frame, m.publish_time_ns)
            info = dataclasses.replace(s, frame_id=frame)
            bag.write_camera_info(f"/{s.name}/camera_info", info, m.log_time_ns)
            done += 1
            if progress is not None:
                progress(done, total)
        return dict(bag.counts)


def export_ros2(
    poses: RigPoses,
    out_dir: str | Path,
    *,
    log_path: Path | None = None,
    parent_frame: str | None = None,
    tree: Sequence[Transform] = (),
    storage: str = "sqlite3",
    robot_name: str = "ballcal_calibration",
    progress: Callable[[int, int], None] | None = None,
) -> ExportResult:
    """Write the export folder (module doc); ``log_path`` None: no bag. The folder is built
    beside ``out_dir`` and renamed into place: a failed export leaves nothing."""
    out = Path(out_dir)
    if out.exists():
        raise ReplayError(f"{out}: already exists; give a new folder to -o")
    calibrated, used = mounted_transforms(poses, parent_frame=parent_frame, tree=tree)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    result = ExportResult(out_dir=out, transforms=calibrated, tree=list(used))
    try:
        texts = {
            "calibration.urdf": urdf_text(calibrated, used, robot_name),
            "calibration.urdf.xacro": xacro_text(calibrated, tree, robot_name),
            "calibration.launch.py": launch_text([*calibrated, *used]),
        }
        for name, text in texts.items():
            (tmp / name).write_text(text, encoding="utf-8")
            result.files.append(out / name)
        if log_path is not None:
            result.bag_messages = _write_bag(
                tmp / "bag", log_path, poses, [*calibrated, *used], storage, progress
            )
            result.bag = out / "bag"
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result
