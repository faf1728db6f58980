"""LiDARs through ROS 2 bags: ``sensor_msgs/PointCloud2`` and ``LaserScan`` written with
rosbags (``rosbags.rosbag2.Writer`` + the Humble type store's CDR serialisation, in the
field layouts real drivers use), imported, detected and calibrated against the
simulator's truth; ``ballcal export`` writes the LiDAR topics back.

Truths: the simulator's sweeps (every point, ring and time of the imported cloud is the
simulated one, to float32 precision), its ground-truth poses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal.capture import CaptureError, import_ros2_bag
from ballcal.capture.lidar import simulate_sweep
from ballcal.capture.scene import Scene
from ballcal.schemas import (
    decode_laser_scan,
    decode_point_cloud,
    dump_rig,
    open_log,
    parse_rig,
    rig_from_dict,
)
from ballcal.schemas.rig import Rig, SensorSpec

RIGS = Path(__file__).resolve().parents[1] / "rigs"
LEVEL_QUAT = [0.5, -0.5, 0.5, 0.5]
START_NS = 1_700_000_000_000_000_000


def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _header(store: Any, stamp_ns: int, frame_id: str) -> Any:
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _fields(store: Any, spec: list[tuple[str, int, int]]) -> list[Any]:
    pf = store.types["sensor_msgs/msg/PointField"]
    return [pf(name=n, offset=o, datatype=d, count=1) for n, o, d in spec]


def velodyne_cloud(
    store: Any,
    xyz: np.ndarray,
    ring: np.ndarray | None,
    t_rel_s: np.ndarray,
    stamp_ns: int,
    frame_id: str,
    *,
    big_endian: bool = False,
    organised: tuple[int, int] | None = None,
) -> Any:
    """A ``PointCloud2`` as the ROS 2 velodyne driver lays it out: x y z intensity float32,
    ring uint16, time float32 (s since the stamp), 32-byte points with padding; the points
    given (with NaN rows for an organised cloud of ``(height, width)``)."""
    bo = ">" if big_endian else "<"
    names = ["x", "y", "z", "intensity", "time"] + (["ring"] if ring is not None else [])
    offsets = [0, 4, 8, 16, 20] + ([24] if ring is not None else [])
    formats = [bo + "f4"] * 5 + ([bo + "u2"] if ring is not None else [])
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 32})
    arr = np.zeros(xyz.shape[0], dtype=dt)
    arr["x"], arr["y"], arr["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    arr["intensity"] = 42.0
    arr["time"] = t_rel_s
    if ring is not None:
        arr["ring"] = ring
    h, w = (1, xyz.shape[0]) if organised is None else organised
    spec = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("time", 20, 7)]
    if ring is not None:
        spec.append(("ring", 24, 4))
    row_step = w * 32 + 16  # rows padded, as some drivers do
    data = np.zeros(h * row_step, dtype=np.uint8)
    raw = np.frombuffer(arr.tobytes(), dtype=np.uint8).reshape(h, w * 32)
    data.reshape(h, row_step)[:, : w * 32] = raw
    return store.types["sensor_msgs/msg/PointCloud2"](
        header=_header(store, stamp_ns, frame_id),
        height=h,
        width=w,
        fields=_fields(store, spec),
        is_bigendian=big_endian,
        point_step=32,
        row_step=row_step,
        data=data,
        is_dense=organised is None,
    )


def ouster_cloud(
    store: Any, xyz: np.ndarray, ring: np.ndarray, t_ns: np.ndarray, stamp_ns: int, frame: str
) -> Any:
    """A ``PointCloud2`` as the Ouster ROS 2 driver lays it out: x y z float32, pad,
    intensity float32, t uint32 (ns since the stamp), reflectivity uint16, ring uint16,
    ambient uint16, range uint32 (48-byte points)."""
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "t", "reflectivity", "ring", "ambient", "range"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2", "<u2", "<u4"],
            "offsets": [0, 4, 8, 16, 20, 24, 26, 28, 32],
            "itemsize": 48,
        }
    )
    arr = np.zeros(xyz.shape[0], dtype=dt)
    arr["x"], arr["y"], arr["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    arr["t"], arr["ring"] = t_ns, ring
    arr["range"] = np.round(np.linalg.norm(xyz, axis=1) * 1000).astype(np.uint32)
    spec = [
        ("x", 0, 7),
        ("y", 4, 7),
        ("z", 8, 7),
        ("intensity", 16, 7),
        ("t", 20, 6),
        ("reflectivity", 24, 4),
        ("ring", 26, 4),
        ("ambient", 28, 4),
        ("range", 32, 6),
    ]
    return store.types["sensor_msgs/msg/PointCloud2"](
        header=_header(store, stamp_ns, frame),
        height=1,
        width=xyz.shape[0],
        fields=_fields(store, spec),
        is_bigendian=False,
        point_step=48,
        row_step=48 * xyz.shape[0],
        data=np.frombuffer(arr.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def ros_scan(
    store: Any, sensor: SensorSpec, ranges: np.ndarray, stamp_ns: int, frame_id: str
) -> Any:
    """A ``sensor_msgs/msg/LaserScan`` of the rig's scan pattern; NaN -> +inf (no return)."""
    spec = sensor.lidar
    assert spec is not None
    step = np.deg2rad(spec.azimuth_step_deg)
    start = np.deg2rad(spec.azimuth_start_deg)
    return store.types["sensor_msgs/msg/LaserScan"](
        header=_header(store, stamp_ns, frame_id),
        angle_min=start,
        angle_max=start + step * (ranges.size - 1),
        angle_increment=step,
        time_increment=spec.azimuth_step_deg / 360.0 / sensor.frame_rate_hz,
        scan_time=1.0 / sensor.frame_rate_hz,
        range_min=spec.min_range_m,
        range_max=spec.max_range_m,
        ranges=np.where(np.isfinite(ranges), ranges, np.inf).astype(np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )


def write_bag(
    path: Path, messages: list[tuple[str, str, Any, int]], storage: str = "sqlite3"
) -> None:
    """A rosbag2 directory of ``(topic, msgtype, message, log time ns)`` written by rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _store()
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    conns: dict[str, Any] = {}
    with Writer(path, version=8, storage_plugin=plugin) as w:
        for topic, msgtype, msg, t in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], t, store.serialize_cdr(msg, msgtype))


def _rig() -> Rig:
    """A camera, a 32-beam LiDAR (512 columns) and a 2D scanner (0.5 deg)."""
    return rig_from_dict(
        {
            "name": "bagrig",
            "reference": "cam",
            "ball": {"radius_m": 0.25},
            "sensors": [
                {
                    "name": "cam",
                    "modality": "rgb",
                    "resolution": [640, 480],
                    "camera_matrix": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]],
                },
                {
                    "name": "lid",
                    "modality": "lidar3d",
                    "frame_rate_hz": 10,
                    "lidar": {
                        "beams": 32,
                        "vertical_fov_deg": [-16, 15],
                        "columns": 512,
                        "range_noise_m": 0.01,
                        "dropout": 0.05,
                    },
                    "ref_from_sensor": {"t_m": [0.2, -0.4, 0.1], "quat_xyzw": LEVEL_QUAT},
                },
                {
                    "name": "scan",
                    "modality": "lidar2d",
                    "frame_rate_hz": 25,
                    "lidar": {"angle_range_deg": [-135, 135], "angular_resolution_deg": 0.5},
                    "ref_from_sensor": {"t_m": [0.3, -0.2, 0.1], "quat_xyzw": LEVEL_QUAT},
                },
            ],
        }
    )


def _sweep(sensor: SensorSpec, seed: int, centre_ref: np.ndarray) -> Any:
    scene = Scene.default(clutter="moderate")
    return simulate_sweep(sensor, scene, centre_ref, 0.25, np.random.default_rng(seed))


def _points_of(sweep: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xyz, _, ring, t_ns = sweep.points()
    return xyz.astype(np.float32).astype(np.float64), ring, t_ns


@pytest.mark.parametrize(
    ("layout", "storage"),
    [
        ("velodyne", "sqlite3"),
        ("velodyne-big-endian-organised", "mcap"),
        ("velodyne-no-ring", "sqlite3"),
        ("ouster", "mcap"),
    ],
)
def test_point_cloud2_layouts_import_as_the_simulated_sweep(
    tmp_path: Path, layout: str, storage: str
) -> None:
    rig = _rig()
    lid = rig.sensor("lid")
    spec = lid.lidar
    assert spec is not None
    store = _store()
    sweeps = [_sweep(lid, k, np.array([0.3 * k, 0.0, 3.0])) for k in range(3)]
    period_ns = 100_000_000
    msgs = []
    for k, sw in enumerate(sweeps):
        xyz, ring, t_ns = _points_of(sw)
        start = START_NS + k * period_ns
        if layout == "ouster":
            msg = ouster_cloud(store, xyz, ring, t_ns, start, "os_lidar")
        elif layout == "velodyne-big-endian-organised":
            # every ray, NaN where none: (beams, columns); stamped at the sweep's end
            full = np.full((spec.beams * spec.columns, 3), np.nan)
            cols = np.rint(t_ns * spec.columns * 10 * 1e-9).astype(int)
            full[ring * spec.columns + cols] = xyz
            times = np.tile(np.arange(spec.columns) * (period_ns / spec.columns), 32)
            end = start + period_ns
            msg = velodyne_cloud(
                store,
                full,
                np.repeat(np.arange(32), spec.columns),
                (times - period_ns) * 1e-9,
                end,
                "velodyne",
                big_endian=True,
                organised=(32, spec.columns),
            )
        else:
            # stamped at the sweep's end, times negative (the velodyne driver's habit)
            end = start + period_ns
            msg = velodyne_cloud(
                store,
                xyz,
                None if layout == "velodyne-no-ring" else ring,
                (t_ns - period_ns) * 1e-9,
                end,
                "velodyne",
            )
        msgs.append(("/lid/points", "sensor_msgs/msg/PointCloud2", msg, start + period_ns + 5))
    bag = tmp_path / "bag"
    write_bag(bag, msgs, storage)
    out = tmp_path / "log.mcap"
    result = import_ros2_bag(bag, rig, out, topics={"lid": "/lid/points"})
    assert result.frames == {"lid": 3} and result.units == {"lid": "sweeps"}
    log = open_log(out)
    assert log.require_rig().sensor("lid").frame_id == (
        "os_lidar" if layout == "ouster" else "velodyne"
    )
    got = list(log.messages(topics=["/lid/points"]))
    assert len(got) == 3
    for k, m in enumerate(got):
        xyz, ring, t_ns = _points_of(sweeps[k])
        cloud = decode_point_cloud(m.message)
        # the stamp is the sweep's start, every point time after it
        assert abs(m.log_time_ns - (START_NS + k * period_ns)) <= 1_000
        order = np.lexsort((cloud.t_ns, cloud.ring))
        ref = np.lexsort((t_ns, ring))
        np.testing.assert_array_equal(cloud.ring[order], ring[ref])
        np.testing.assert_allclose(cloud.xyz_m[order], xyz[ref], atol=1e-6)
        shift = m.log_time_ns - (START_NS + k * period_ns)
        np.testing.assert_allclose(cloud.t_ns[order] + shift, t_ns[ref], atol=1_000)


def test_laser_scans_import_as_the_simulated_scan(tmp_path: Path) -> None:
    rig = _rig()
    scan = rig.sensor("scan")
    scan_spec = scan.lidar
    assert scan_spec is not None
    store = _store()
    sweeps = [_sweep(scan, k, np.array([0.0, -0.1, 2.0 + 0.1 * k])) for k in range(4)]
    msgs = [
        (
            "/scan/scan",
            "sensor_msgs/msg/LaserScan",
            ros_scan(store, scan, sw.ranges_m[0], START_NS + k * 40_000_000, "laser"),
            START_NS + k * 40_000_000 + 3,
        )
        for k, sw in enumerate(sweeps)
    ]
    bag = tmp_path / "bag"
    write_bag(bag, msgs)
    out = tmp_path / "log.mcap"
    result = import_ros2_bag(bag, rig, out)  # found among the usual names
    assert result.topics == {"scan": "/scan/scan"} and result.frames == {"scan": 4}
    assert not any("scan" in w and "runs from" in w for w in result.warnings)
    log = open_log(out)
    assert log.require_rig().sensor("scan").frame_id == "laser"
    for k, m in enumerate(log.messages(topics=["/scan/scan"])):
        assert m.log_time_ns == START_NS + k * 40_000_000
        angles, ranges = decode_laser_scan(m.message)
        truth = sweeps[k].ranges_m[0]
        np.testing.assert_array_equal(np.isnan(ranges), np.isnan(truth))
        np.testing.assert_allclose(ranges[~np.isnan(truth)], truth[~np.isnan(truth)], atol=1e-6)
        np.testing.assert_allclose(angles, scan_spec.azimuths_rad, atol=1e-6)


def test_bad_lidar_topics_are_one_clear_error(tmp_path: Path) -> None:
    rig = _rig()
    scan = rig.sensor("scan")
    store = _store()
    short = ros_scan(store, scan, np.full(100, 2.0), START_NS, "laser")
    bag = tmp_path / "bag"
    write_bag(bag, [("/scan/scan", "sensor_msgs/msg/LaserScan", short, START_NS)])
    with pytest.raises(CaptureError, match=r"100 ranges, the rig's scan pattern has 541") as e:
        import_ros2_bag(bag, rig, tmp_path / "a.mcap")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "a.mcap").exists()
    with pytest.raises(CaptureError, match=r"carries sensor_msgs/msg/LaserScan, expected "):
        import_ros2_bag(bag, rig, tmp_path / "b.mcap", topics={"lid": "/scan/scan"})
    # a cloud without x, y, z
    pf = _fields(store, [("a", 0, 7)])
    cloud = store.types["sensor_msgs/msg/PointCloud2"](
        header=_header(store, START_NS, "v"),
        height=1,
        width=1,
        fields=pf,
        is_bigendian=False,
        point_step=4,
        row_step=4,
        data=np.zeros(4, dtype=np.uint8),
        is_dense=True,
    )
    bag2 = tmp_path / "bag2"
    write_bag(bag2, [("/lid/points", "sensor_msgs/msg/PointCloud2", cloud, START_NS)])
    with pytest.raises(CaptureError, match=r"expected float x, y, z fields"):
        import_ros2_bag(bag2, rig, tmp_path / "c.mcap")


# --------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Rig, Path]:
    from ballcal.capture import simulate

    rig = _rig()
    path = tmp_path_factory.mktemp("lidarbag") / "sim.mcap"
    simulate(rig, path, frames=240, seed=4)
    return rig, path


def _bag_of_log(log_path: Path, bag: Path, cloud: Callable[..., Any], *, shift_ns: int = 0) -> None:
    """The simulated log as a bag written by rosbags: its JPEG frames as
    ``CompressedImage``, its sweeps as ``PointCloud2`` (``cloud`` lays them out), its scans
    as ``LaserScan``; LiDAR frame ids renamed (``lid`` -> ``velodyne``, ``scan`` -> ``laser``)."""
    store = _store()
    log = open_log(log_path)
    rig = log.require_rig()
    out = []
    for m in log.messages(topics=[s.topics.image for s in rig.sensors]):
        s = next(x for x in rig.sensors if x.topics.image == m.topic)
        if s.name == "cam":
            msg = store.types["sensor_msgs/msg/CompressedImage"](
                header=_header(store, m.log_time_ns, "cam_optical"),
                format=str(m.message.format),
                data=np.frombuffer(bytes(m.message.data), dtype=np.uint8),
            )
            out.append(
                ("/cam/image_raw/compressed", "sensor_msgs/msg/CompressedImage", msg, m.log_time_ns)
            )
        elif s.name == "lid":
            c = decode_point_cloud(m.message)
            msg = cloud(store, c.xyz_m, c.ring, c.t_ns, m.log_time_ns, "velodyne")
            out.append(
                ("/lid/points", "sensor_msgs/msg/PointCloud2", msg, m.log_time_ns + shift_ns)
            )
        else:
            _, r = decode_laser_scan(m.message)
            msg = ros_scan(store, s, r, m.log_time_ns, "laser")
            out.append(("/scan/scan", "sensor_msgs/msg/LaserScan", msg, m.log_time_ns + shift_ns))
    write_bag(bag, out)


def test_bag_import_detect_calibrate_against_the_simulator(
    simulated: tuple[Rig, Path], tmp_path: Path
) -> None:
    from ballcal.detect.log import detect_log
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses, pose_error

    rig, sim = simulated
    bag = tmp_path / "bag"
    _bag_of_log(sim, bag, ouster_cloud, shift_ns=2_000_000)  # received 2 ms after the stamp
    imported = tmp_path / "imported.mcap"
    result = import_ros2_bag(bag, rig, imported)
    assert result.topics == {
        "cam": "/cam/image_raw/compressed",
        "lid": "/lid/points",
        "scan": "/scan/scan",
    }
    assert result.frame_ids == {"cam": "cam_optical", "lid": "velodyne", "scan": "laser"}
    centres = tmp_path / "imported.centres.mcap"
    summary = detect_log(imported, centres, detector="hough")
    assert summary.sensors["lid"].detections >= 40
    tracks = load_centres(centres)
    assert tracks["scan"].alt_centres_m is not None  # both hemispheres kept
    out = calibrate_with_rig(tracks, open_log(imported).require_rig(), "cam", {})
    truth = ground_truth_poses(sim)
    err = pose_error(out.sensors["lid"].final, truth["lid"])
    assert err.trans_err_mm < 10.0 and err.rot_err_deg < 0.2, err
    assert any(w.startswith("scan: hemisphere chosen") for w in out.warnings)
    err = pose_error(out.sensors["scan"].final, truth["scan"])
    assert err.trans_err_mm < 30.0 and err.rot_err_deg < 1.2, err


def test_export_writes_lidar_topics_that_import_back(
    simulated: tuple[Rig, Path], tmp_path: Path
) -> None:
    from ballcal.replay.compare import load_poses
    from ballcal.replay.ros2export import export_ros2

    rig, sim = simulated
    rig_yaml = tmp_path / "rig.yaml"
    rig_yaml.write_text(dump_rig(rig))
    res = export_ros2(load_poses(rig_yaml), tmp_path / "out", log_path=sim)
    assert res.bag is not None
    log = open_log(sim)
    have = log.topics()
    assert res.bag_messages["/lid/points"] == have["/lid/points"].message_count
    assert res.bag_messages["/scan/scan"] == have["/scan/scan"].message_count
    back = tmp_path / "back.mcap"
    again = import_ros2_bag(res.bag, parse_rig(dump_rig(rig)), back)
    assert again.topics["lid"] == "/lid/points" and again.topics["scan"] == "/scan/scan"
    for topic in ("/lid/points", "/scan/scan"):
        a = list(log.messages(topics=[topic]))
        b = list(open_log(back).messages(topics=[topic]))
        assert [m.log_time_ns for m in a] == [m.log_time_ns for m in b]
        for ma, mb in zip(a[::7], b[::7], strict=True):
            if topic.endswith("points"):
                ca, cb = decode_point_cloud(ma.message), decode_point_cloud(mb.message)
                np.testing.assert_array_equal(ca.xyz_m, cb.xyz_m)
                np.testing.assert_array_equal(ca.t_ns, cb.t_ns)
                np.testing.assert_array_equal(ca.ring, cb.ring)
            else:
                ra, rb = decode_laser_scan(ma.message)[1], decode_laser_scan(mb.message)[1]
                np.testing.assert_array_equal(np.isnan(ra), np.isnan(rb))
                np.testing.assert_allclose(rb, ra.astype(np.float32), rtol=0, atol=0)  # float32


def test_import_cli_reads_lidar_topics(simulated: tuple[Rig, Path], tmp_path: Path) -> None:
    from ballcal.replay.cli import main

    rig, sim = simulated
    bag = tmp_path / "bag"
    _bag_of_log(sim, bag, ouster_cloud)
    rig_yaml = tmp_path / "rig.yaml"
    rig_yaml.write_text(dump_rig(dataclasses.replace(rig)))
    out = tmp_path / "cli.mcap"
    code = main(
        [
            "import",
            str(bag),
            "--rig",
            str(rig_yaml),
            "-o",
            str(out),
            "--topic",
            "lid=/lid/points",
            "--topic",
            "scan=/scan/scan",
            "--topic",
            "cam=/cam/image_raw/compressed",
            "--quiet",
        ]
    )
    assert code == 0
    assert open_log(out).topics()["/lid/points"].schema_name == "foxglove.PointCloud"
