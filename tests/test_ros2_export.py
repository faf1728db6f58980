"""ROS 2 round trip: simulate -> calibrate -> ``ballcal export`` (a rosbag2 bag written by
rosbags, sqlite3 and mcap storage) -> ``ballcal import`` -> calibrate gives the same
calibration; the bag's /tf_static, the URDF and the launch file each place every sensor
where the calibration does; ``--parent-frame``/``--mount`` checked against an analytic
chain; calibration logs stamped at the capture's start."""

from __future__ import annotations

import dataclasses
import shutil
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from ballcal.replay.cli import main
from ballcal.replay.compare import RigPoses, load_poses
from ballcal.replay.errors import ReplayError
from ballcal.replay.pipeline import RunOptions, run_pipeline
from ballcal.replay.ros2export import export_ros2, load_mount_tree
from ballcal.schemas import load_rig, open_log
from tests.conftest import RIGS

OPTICAL = {"rgb": "rgb_optical_frame", "mono": "mono_optical_frame", "ir": "ir_optical_frame"}


def _matrix(t_m: list[float], rpy_deg: list[float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    m[:3, 3] = t_m
    return m


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(simulated lab4 log whose frames are ``*_optical_frame`` except depth's, its
    calibration YAML from ``ballcal run``)."""
    from ballcal.capture import simulate

    rig = load_rig(RIGS / "lab4.yaml")
    rig = dataclasses.replace(
        rig,
        sensors=tuple(
            dataclasses.replace(s, frame_id=OPTICAL.get(s.name, s.frame_id)) for s in rig.sensors
        ),
    )
    path = tmp_path_factory.mktemp("ros2") / "lab.mcap"
    simulate(rig, path, frames=60, seed=3)
    result = run_pipeline(path, RunOptions(quiet=True))
    return path, result.calib_yaml


def _first_time_ns(path: Path) -> int:
    return next(m.log_time_ns for m in open_log(path).messages())


def test_calibration_logs_are_stamped_at_the_capture_start(
    calibrated: tuple[Path, Path], tmp_path: Path
) -> None:
    log, calib = calibrated
    start = _first_time_ns(log)
    assert start > 1_000_000_000_000_000_000  # the simulator's clock starts in 2025, not 1970
    for path in (calib.with_suffix(".mcap"),):
        stamps = {m.topic: m.log_time_ns for m in open_log(path).messages()}
        assert stamps == {"/calibration": start, "/tf_static": start}
        tf = next(iter(open_log(path).messages(topics=["/tf_static"]))).message
        assert all(t.timestamp.ToNanoseconds() == start for t in tf.transforms)
    # `ballcal calibrate --log` too (it used the wall clock)
    centres = log.with_suffix(".centres.mcap")
    out = tmp_path / "c.mcap"
    assert main(["calibrate", str(centres), "--log", str(out), "--quiet"]) == 0
    stamps = {m.topic: m.log_time_ns for m in open_log(out).messages()}
    assert stamps == {"/calibration": start, "/tf_static": start}


def _poses(calib: Path) -> dict[str, np.ndarray]:
    return load_poses(calib).poses


def _compose(transforms: list[tuple[str, str, np.ndarray]], root: str, frame: str) -> np.ndarray:
    """root_from_frame by walking parent links up from ``frame`` (a tree)."""
    parent = {c: (p, m) for p, c, m in transforms}
    out = np.eye(4)
    while frame != root:
        p, m = parent[frame]
        out = m @ out
        frame = p
    return out


def _launch_transforms(path: Path) -> list[tuple[str, str, np.ndarray]]:
    """Run the generated launch file against stand-ins for ``launch`` / ``launch_ros``
    and read back each static_transform_publisher's arguments."""
    nodes: list[dict[str, object]] = []
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda items: items  # type: ignore[attr-defined]
    actions = types.ModuleType("launch_ros.actions")
    actions.Node = lambda **kw: nodes.append(kw) or kw  # type: ignore[attr-defined]
    saved = {k: sys.modules.get(k) for k in ("launch", "launch_ros", "launch_ros.actions")}
    sys.modules.update(
        {
            "launch": launch,
            "launch_ros": types.ModuleType("launch_ros"),
            "launch_ros.actions": actions,
        }
    )
    try:
        scope: dict[str, object] = {}
        exec(compile(path.read_text(), str(path), "exec"), scope)
        scope["generate_launch_description"]()  # type: ignore[operator]
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    out = []
    for n in nodes:
        assert n["package"] == "tf2_ros" and n["executable"] == "static_transform_publisher"
        args = list(n["arguments"])  # type: ignore[call-overload]
        opt = dict(zip(args[::2], args[1::2], strict=True))
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat([float(opt[f"--q{k}"]) for k in "xyzw"]).as_matrix()
        m[:3, 3] = [float(opt[f"--{k}"]) for k in "xyz"]
        out.append((opt["--frame-id"], opt["--child-frame-id"], m))
    assert len({n["name"] for n in nodes}) == len(nodes)
    return out


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_round_trip_through_a_ros2_bag_gives_the_same_calibration(
    calibrated: tuple[Path, Path], tmp_path: Path, storage: str
) -> None:
    from ballcal.capture import read_tf_static

    log, calib = calibrated
    out = tmp_path / "export"
    # the capture log is found from the calibration (its source), no --log needed
    assert main(["export", str(calib), "-o", str(out), "--storage", storage, "-q"]) == 0
    bag = out / "bag"
    suffix = ".db3" if storage == "sqlite3" else ".mcap"
    assert (bag / "metadata.yaml").exists() and len(list(bag.glob(f"*{suffix}"))) == 1
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage
    original = _poses(calib)
    frames = {**OPTICAL, "depth": "depth"}

    # /tf_static in the bag, the URDF and the launch file: each places every sensor as calibrated
    tf = [(p, c, pose.matrix) for p, c, pose in read_tf_static(bag)]
    urdf = [
        (t.parent, t.child, t.parent_from_child) for t in load_mount_tree(out / "calibration.urdf")
    ]
    launch = _launch_transforms(out / "calibration.launch.py")
    for transforms in (tf, urdf, launch):
        assert len(transforms) == 3
        for name in ("mono", "ir", "depth"):
            got = _compose(transforms, "rgb_optical_frame", frames[name])
            np.testing.assert_allclose(got, original[name], atol=1e-8)

    # import with the plain lab4 rig (frame ids = sensor names): the bag's frames come back
    back = tmp_path / "back.mcap"
    assert main(["import", str(bag), "--rig", "lab4", "-o", str(back), "-q"]) == 0
    rig = open_log(back).require_rig()
    assert {s.name: s.frame_id for s in rig.sensors} == frames
    src = {m.topic: m for m in open_log(log).messages(topics=["/rgb/image", "/depth/depth"])}
    got = {m.topic: m for m in open_log(back).messages(topics=["/rgb/image", "/depth/depth"])}
    assert got["/rgb/image"].message.data == src["/rgb/image"].message.data  # JPEG bytes kept
    assert got["/depth/depth"].message.data == src["/depth/depth"].message.data
    assert got["/rgb/image"].log_time_ns == src["/rgb/image"].log_time_ns

    again = run_pipeline(back, RunOptions(quiet=True))
    again_poses = _poses(again.calib_yaml)
    assert set(again_poses) == set(original)
    for name, m in original.items():
        np.testing.assert_allclose(again_poses[name], m, atol=1e-9)
    doc = yaml.safe_load(again.calib_yaml.read_text())
    assert {s["child_frame"] for s in doc["sensors"]} == {
        frames[n] for n in ("mono", "ir", "depth")
    }
    assert all(
        "--frame-id rgb_optical_frame" in line for line in doc["tf2_static_transform_publisher"]
    )


# --------------------------------------------------------------------------- mount frames

REP103 = [-90.0, 0.0, -90.0]  # camera_link (x forward, z up) -> optical (z forward, y down)


def _mount_yaml(path: Path) -> dict[str, np.ndarray]:
    tree = [
        {"parent": "base_link", "child": "rgb_link", "t_m": [0.2, 0.05, 1.1], "rpy_deg": [0, 5, 2]},
        {"parent": "rgb_link", "child": "rgb_optical_frame", "rpy_deg": REP103},
        {"parent": "mono_link", "child": "mono_optical_frame", "rpy_deg": REP103},
        # a nominal pose the calibration replaces:
        {"parent": "base_link", "child": "mono_link", "t_m": [0.2, -0.4, 1.1]},
    ]
    path.write_text(yaml.safe_dump(tree))
    return {
        "base_from_rgb_link": _matrix([0.2, 0.05, 1.1], [0, 5, 2]),
        "link_from_optical": _matrix([0, 0, 0], REP103),
    }


def _urdf(path: Path) -> None:
    path.write_text(
        """<?xml version="1.0"?>
<robot name="r">
  <link name="base_link"/><link name="rgb_link"/><link name="rgb_optical_frame"/>
  <link name="mono_link"/><link name="mono_optical_frame"/>
  <joint name="a" type="fixed"><parent link="base_link"/><child link="rgb_link"/>
    <origin xyz="0.2 0.05 1.1" rpy="0 0.0872664626 0.0349065850"/></joint>
  <joint name="b" type="fixed"><parent link="rgb_link"/><child link="rgb_optical_frame"/>
    <origin rpy="-1.5707963268 0 -1.5707963268"/></joint>
  <joint name="c" type="fixed"><parent link="mono_link"/><child link="mono_optical_frame"/>
    <origin rpy="-1.5707963268 0 -1.5707963268"/></joint>
  <joint name="d" type="fixed"><parent link="base_link"/><child link="mono_link"/>
    <origin xyz="0.2 -0.4 1.1"/></joint>
</robot>
"""
    )


@pytest.mark.parametrize("kind", ["yaml", "urdf"])
def test_parent_frame_and_mount_tree(tmp_path: Path, kind: str) -> None:
    mount = tmp_path / f"mount.{kind}"
    truth = _mount_yaml(tmp_path / "mount.yaml")
    if kind == "urdf":
        _urdf(mount)
    ref_from_mono = _matrix([0.45, 0.05, 0.10], [2.0, -12.0, 1.5])
    ref_from_depth = _matrix([0.95, -0.35, 0.35], [-6.0, -22.0, 3.0])
    poses = RigPoses(
        source="x",
        kind="ballcal calibration",
        reference="rgb",
        poses={"rgb": np.eye(4), "mono": ref_from_mono, "depth": ref_from_depth},
        frames={"rgb": "rgb_optical_frame", "mono": "mono_optical_frame", "depth": "depth"},
    )
    out = tmp_path / "out"
    result = export_ros2(
        poses, out, parent_frame="base_link", tree=load_mount_tree(mount), log_path=None
    )
    got = {t.child: t for t in result.transforms}
    # mono is placed through its link; depth has no link in the tree: its optical frame
    assert {(t.parent, t.child, t.sensor) for t in result.transforms} == {
        ("base_link", "mono_link", "mono"),
        ("base_link", "depth", "depth"),
    }
    base_from_rgb_opt = truth["base_from_rgb_link"] @ truth["link_from_optical"]
    np.testing.assert_allclose(
        got["mono_link"].parent_from_child @ truth["link_from_optical"],
        base_from_rgb_opt @ ref_from_mono,
        atol=1e-9,
    )
    np.testing.assert_allclose(
        got["depth"].parent_from_child, base_from_rgb_opt @ ref_from_depth, atol=1e-9
    )
    # the URDF written is a complete tree in which every optical frame is where it belongs
    urdf = [
        (t.parent, t.child, t.parent_from_child) for t in load_mount_tree(out / "calibration.urdf")
    ]
    for frame, want in (
        ("rgb_optical_frame", base_from_rgb_opt),
        ("mono_optical_frame", base_from_rgb_opt @ ref_from_mono),
        ("depth", base_from_rgb_opt @ ref_from_depth),
    ):
        np.testing.assert_allclose(_compose(urdf, "base_link", frame), want, atol=1e-8)
    launch = _launch_transforms(out / "calibration.launch.py")
    np.testing.assert_allclose(
        _compose(launch, "base_link", "mono_optical_frame"),
        base_from_rgb_opt @ ref_from_mono,
        atol=1e-8,
    )
    xacro = (out / "calibration.urdf.xacro").read_text()
    assert '<xacro:macro name="ballcal_calibration">' in xacro
    assert '<link name="depth"/>' in xacro and '<link name="mono_link"/>' not in xacro


def test_export_errors_are_one_line(
    calibrated: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _log, calib = calibrated
    cases = [
        (["--parent-frame", "base_link", "--no-bag"], "does not connect it to the reference"),
        (["--log", str(tmp_path / "nope.mcap")], "no such capture log"),
        (["--log", str(calib.with_suffix(".mcap"))], "not a capture log"),
    ]
    for extra, message in cases:
        code = main(["export", str(calib), "-o", str(tmp_path / "o"), "-q", *extra])
        err = capsys.readouterr().err
        assert code == 1 and message in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.partial*"))
    (tmp_path / "o").mkdir()
    assert main(["export", str(calib), "-o", str(tmp_path / "o"), "--no-bag"]) == 1
    assert "already exists" in capsys.readouterr().err
    moved = tmp_path / "moved.calib.yaml"
    shutil.copy(calib, moved)
    text = moved.read_text().replace(str(calib.parent), str(tmp_path / "gone"))
    moved.write_text(text)
    assert main(["export", str(moved), "-o", str(tmp_path / "p")]) == 1
    assert "give --log LOG" in capsys.readouterr().err
    with pytest.raises(ReplayError, match="two parents"):
        (tmp_path / "t.yaml").write_text(
            yaml.safe_dump([{"parent": "a", "child": "c"}, {"parent": "b", "child": "c"}])
        )
        load_mount_tree(tmp_path / "t.yaml")
