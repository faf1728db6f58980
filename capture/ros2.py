"""ROS 2 bags in and out, without ROS: read with and write through ``rosbags``.

Reading (:func:`import_ros2_bag`) takes what ``ros2 bag record`` writes: a bag
directory (``metadata.yaml`` + its ``.db3`` or ``.mcap`` files), or one storage
file on its own (``.db3``: sqlite3, Humble's default; ``.mcap``). Messages are
CDR; a bag without embedded message definitions (Humble's sqlite3) is read with
the Humble type store. It takes ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8,
bgra8, mono8, mono16, 16UC1, 32FC1), ``sensor_msgs/msg/CompressedImage`` (jpeg,
png, and ``compressedDepth`` PNG) and ``sensor_msgs/msg/CameraInfo`` for the cameras,
``sensor_msgs/msg/PointCloud2`` for a ``lidar3d`` and ``sensor_msgs/msg/LaserScan`` for a
``lidar2d`` (converted as :mod:`capture.ros2lidar` describes). Each rig sensor's topic is
given (``SENSOR=/bag/topic``) or found among the usual names. Every frame is checked
against the rig (size, layout); colour JPEG/PNG data is passed through unchanged when it
already matches the sensor. The log
time of each frame is its header stamp (device clock); the publish time is the
bag's log time (receive time). The images' ``header.frame_id`` becomes the rig
sensor's ``frame_id`` in the written log (so every later output names the
user's frames); so does a LiDAR's. The output is written atomically: a failed import leaves no
log behind.

Writing (:class:`Ros2BagWriter`) makes a rosbag2 directory (format version 8,
``sqlite3`` or ``mcap`` storage) of ``sensor_msgs`` images, ``CameraInfo``,
``PointCloud2`` and ``LaserScan``, and
a ``tf2_msgs/msg/TFMessage`` on ``/tf_static`` (transient-local QoS, as
``static_transform_publisher`` offers it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.errors import CaptureError
from ballcal.capture.ros2lidar import (
    LIDAR_TYPES,
    POINT_CLOUD2_TYPE,
    candidate_lidar_topics,
    laser_scan_from_ros,
    laser_scan_ros_of,
    point_cloud2_of,
    point_cloud_from_ros,
    scan_angles_warning,
)
from ballcal.schemas.rig import DistortionModel, Modality, Pose, Rig, SensorSpec

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE)
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
BAG_STORAGES = ("sqlite3", "mcap")
"""Storage plugins :class:`Ros2BagWriter` writes (``ros2 bag record -s``'s names)."""


def candidate_topics(sensor: SensorSpec) -> list[str]:
    """Bag topics tried, in order, for a sensor's images (a LiDAR's sweeps or scans) when
    none is given."""
    if sensor.modality.is_lidar:
        return candidate_lidar_topics(sensor)
    n = sensor.name
    kind = "depth" if sensor.modality is Modality.DEPTH else "color"
    names = [
        sensor.topics.image,
        f"/{n}/image_raw",
        f"/{n}/image_raw/compressed",
        f"/{n}/image",
        f"/{n}/image/compressed",
        f"/{n}/{kind}/image_raw",
        f"/{n}/{kind}/image_raw/compressed",
        f"/{n}/{kind}/image_rect_raw",
        f"/{n}/depth/image_rect_raw" if kind == "depth" else f"/{n}/infra1/image_rect_raw",
    ]
    return list(dict.fromkeys(names))


def expected_types(sensor: SensorSpec) -> tuple[str, ...]:
    """The bag message types a sensor's topic may carry."""
    lidar = LIDAR_TYPES.get(sensor.modality)
    return (lidar,) if lidar is not None else IMAGE_TYPES


def camera_info_topic(image_topic: str) -> str:
    """The ``camera_info`` topic beside an image topic (``/a/image_raw[/compressed]`` ->
    ``/a/camera_info``), as ``image_transport`` names them."""
    base = image_topic.rsplit("/", 2 if image_topic.endswith("/compressed") else 1)[0]
    return f"{base}/camera_info"


@dataclass
class ImportResult:
    """What :func:`import_ros2_bag` wrote. ``frame_ids``: sensor -> the frame id written
    (the bag's ``header.frame_id``, or the rig's when the bag has none)."""

    path: Path
    topics: dict[str, str]  # sensor -> bag topic
    frames: dict[str, int] = field(default_factory=dict)
    frame_ids: dict[str, str] = field(default_factory=dict)
    passed_through: int = 0
    warnings: list[str] = field(default_factory=list)

    units: dict[str, str] = field(default_factory=dict)
    """sensor -> what a message is (``frames``, ``sweeps``, ``scans``)."""

    def describe(self) -> str:
        """A few lines for the terminal."""
        lines = [f"{self.path}: {sum(self.frames.values())} messages imported"]
        for s, t in self.topics.items():
            fid = self.frame_ids.get(s, "")
            unit = self.units.get(s, "frames")
            lines.append(f"  {s:<10} {self.frames.get(s, 0):>6} {unit} from {t} (frame {fid})")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _storage_path(bag: Path) -> Path:
    """The path rosbags opens: the bag directory, or its one storage file when the
    directory has no ``metadata.yaml`` (a bag whose recorder was killed)."""
    if bag.is_dir() and not (bag / "metadata.yaml").exists():
        files = sorted(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
        if len(files) == 1:
            return files[0]
        found = ", ".join(p.name for p in files) or "no .db3 or .mcap file"
        raise CaptureError(
            f"{bag}: not a ROS 2 bag directory (no metadata.yaml; {found}); "
            "run `ros2 bag reindex` on it or pass one storage file"
        )
    if bag.is_file() and bag.suffix not in (".db3", ".mcap"):
        raise CaptureError(
            f"{bag}: not a ROS 2 bag (expected a bag directory, a .db3 or a .mcap file)"
        )
    return bag


@contextmanager
def open_bag(bag_path: str | Path) -> Iterator[Any]:
    """A ``rosbags.highlevel.AnyReader`` opened on a bag directory, ``.db3`` or ``.mcap``;
    any failure to open it is one ``CaptureError`` naming the bag."""
    from rosbags.highlevel import AnyReader

    bag = Path(bag_path)
    if not bag.exists():
        raise CaptureError(f"{bag}: bag not found")
    path = _storage_path(bag)
    try:
        reader = AnyReader([path], default_typestore=_typestore())
        reader.open()
    except CaptureError:
        raise
    except Exception as exc:  # rosbags, sqlite3 and mcap raise their own kinds
        raise CaptureError(f"{bag}: not a readable ROS 2 bag: {exc}") from exc
    try:
        yield reader
    finally:
        reader.close()


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _decode_raw(msg: Any, where: str) -> npt.NDArray[Any]:
    enc = str(msg.encoding)
    table: dict[str, tuple[str, int]] = {
        "rgb8": ("u1", 3),
        "bgr8": ("u1", 3),
        "rgba8": ("u1", 4),
        "bgra8": ("u1", 4),
        "mono8": ("u1", 1),
        "8UC1": ("u1", 1),
        "mono16": ("u2", 1),
        "16UC1": ("u2", 1),
        "32FC1": ("f4", 1),
    }
    if enc not in table:
        raise CaptureError(f"{where}: image encoding {enc!r} is not supported ({', '.join(table)})")
    kind, ch = table[enc]
    dt = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    h, w = int(msg.height), int(msg.width)
    row = w * ch * dt.itemsize
    step = int(msg.step) or row
    data = bytes(msg.data)
    if len(data) < step * h or step < row:
        raise CaptureError(f"{where}: {len(data)} bytes is too short for {w}x{h} {enc}")
    arr = np.frombuffer(data, dtype=np.uint8)[: step * h].reshape(h, step)[:, :row]
    img = arr.copy().view(dt).reshape(h, w, ch).astype(dt.newbyteorder("="))
    if enc in ("bgr8", "bgra8"):
        img = img[..., [2, 1, 0]]
    elif enc == "rgba8":
        img = img[..., :3]
    if enc == "32FC1":  # metres -> millimetres, NaN/inf/<=0 invalid
        m = img[..., 0].astype(np.float64)
        ok = np.isfinite(m) & (m > 0)
        return np.where(ok, np.round(np.where(ok, m, 0) * 1000), 0).clip(0, 65535).astype(np.uint16)
    return img[..., 0] if ch == 1 else np.ascontiguousarray(img)


def _decode_compressed(msg: Any, where: str) -> tuple[npt.NDArray[Any], str]:
    import cv2

    fmt = str(msg.format).lower()
    data = bytes(msg.data)
    if "compresseddepth" in fmt:
        data = data[12:]  # compressed_depth_image_transport's config header
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(f"{where}: cannot decode {msg.format or 'compressed'} data")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    kind = "png" if ("png" in fmt or data[:4] == b"\x89PNG") else "jpeg"
    return img, kind


def _fit(sensor: SensorSpec, img: npt.NDArray[Any], where: str) -> npt.NDArray[Any]:
    """Check/convert an image to the sensor's layout (like a capture source does)."""
    from ballcal.capture.sources import FrameSource

    class _Check(FrameSource):
        @property
        def description(self) -> str:
            return where

    return _Check(sensor).check(img)


def _frame_ids(
    reader: Any, by_topic: Mapping[str, SensorSpec], rig: Rig, warnings: list[str]
) -> dict[str, str]:
    """Sensor -> frame id: the ``header.frame_id`` of the first image on its topic, the
    rig's where the bag has none or where it would clash with another sensor's."""
    first: dict[str, str] = {}
    for conn in reader.connections:
        s = by_topic.get(conn.topic)
        if s is None or s.name in first:
            continue
        for c, _t, raw in reader.messages(connections=[conn]):
            fid = str(reader.deserialize(raw, c.msgtype).header.frame_id).strip()
            if fid:
                first[s.name] = fid
            break
    chosen = {s.name: first.get(s.name, s.frame_id) for s in rig.sensors}
    out: dict[str, str] = {}
    for s in rig.sensors:
        fid = chosen[s.name]
        clash = [n for n, f in chosen.items() if f == fid and n != s.name]
        if clash and s.name in first:
            warnings.append(
                f"sensor {s.name}: the bag's frame id {fid!r} is also {', '.join(clash)}'s; "
                f"keeping the rig's {s.frame_id!r}"
            )
            fid = s.frame_id
        elif s.name in first and s.frame_id not in (s.name, fid):
            warnings.append(
                f"sensor {s.name}: the bag's frame id {fid!r} replaces the rig's {s.frame_id!r}"
            )
        out[s.name] = fid
    return out


def import_ros2_bag(
    bag_path: str | Path,
    rig: Rig,
    out_path: str | Path,
    *,
    topics: Mapping[str, str] | None = None,
    image_format: str = "jpeg",
    jpeg_quality: int = 90,
    progress: Callable[[int, int], None] | None = None,
) -> ImportResult:
    """Convert a ROS 2 bag (directory, ``.db3`` or ``.mcap``) into a ballcal capture log.

    ``topics``: sensor name -> bag topic (images; a LiDAR's ``PointCloud2`` or
    ``LaserScan``). Without it every sensor is looked up among
    :func:`candidate_topics`; sensors not found are skipped (with a warning), and
    it is an error if none is found. A named topic that the bag lacks, or that
    carries another type than the sensor's, is an error naming sensor and bag.
    The log's rig is ``rig`` with each imported sensor's ``frame_id`` set to the
    bag's ``header.frame_id``.
    """
    from ballcal.schemas import LogWriter, camera_calibration, stamp_ns_of

    bag = Path(bag_path)
    with open_bag(bag) as reader:
        bag_topics = {c.topic: c.msgtype for c in reader.connections}
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        have = ", ".join(f"{t} ({s})" for t, s in sorted(bag_topics.items())) or "none"
        chosen: dict[str, str] = {}
        warnings: list[str] = []
        if topics:
            for name, topic in topics.items():
                sensor = rig.sensor(name)
                if topic not in bag_topics:
                    raise CaptureError(
                        f"{bag}: sensor {sensor.name}: topic {topic} is not in the bag; "
                        f"bag has {have}"
                    )
                if bag_topics[topic] not in expected_types(sensor):
                    raise CaptureError(
                        f"{bag}: sensor {sensor.name}: topic {topic} carries "
                        f"{bag_topics[topic]}, expected {' or '.join(expected_types(sensor))} "
                        f"for a {sensor.modality.value}"
                    )
                chosen[name] = topic
        else:
            for s in rig.sensors:
                want = expected_types(s)
                found = [t for t in candidate_topics(s) if bag_topics.get(t) in want]
                if found:
                    chosen[s.name] = found[0]
                else:
                    tried = ", ".join(candidate_topics(s))
                    what = "image" if s.modality.is_camera else want[0]
                    warnings.append(f"sensor {s.name}: no {what} topic found (tried {tried})")
            if not chosen:
                raise CaptureError(
                    f"{bag}: no image or LiDAR topic for any sensor of rig {rig.name}; "
                    f"bag has {have}; "
                    "name them with --topic SENSOR=/bag/topic"
                )
        fids = _frame_ids(reader, {t: rig.sensor(n) for n, t in chosen.items()}, rig, warnings)
        rig = dataclasses.replace(
            rig, sensors=tuple(dataclasses.replace(s, frame_id=fids[s.name]) for s in rig.sensors)
        )
        by_topic = {t: rig.sensor(n) for n, t in chosen.items()}
        info_topics = {}
        for n, t in chosen.items():
            if not rig.sensor(n).modality.is_camera:
                continue
            cand = camera_info_topic(t)
            if bag_topics.get(cand) == CAMERA_INFO_TYPE:
                info_topics[cand] = rig.sensor(n)
        total = sum(counts.get(t, 0) for t in by_topic)
        result = ImportResult(
            path=Path(out_path),
            topics=chosen,
            warnings=warnings,
            frame_ids={n: fids[n] for n in chosen},
        )
        result.frames = {n: 0 for n in chosen}
        result.units = {
            n: {Modality.LIDAR3D: "sweeps", Modality.LIDAR2D: "scans"}.get(
                rig.sensor(n).modality, "frames"
            )
            for n in chosen
        }
        checked_info: set[str] = set()
        done = 0
        wanted = [c for c in reader.connections if c.topic in by_topic or c.topic in info_topics]
        with LogWriter(
            out_path,
            rig,
            kind="capture",
            extra={"source": f"ros2 bag {bag}", "source_log": str(bag)},
            atomic=True,
        ) as writer:
            first = True
            for conn, log_time, raw in reader.messages(connections=wanted):
                ros = reader.deserialize(raw, conn.msgtype)
                if first:
                    for n in chosen:
                        s = rig.sensor(n)
                        if not s.modality.is_camera:
                            continue
                        writer.write(
                            s.topics.camera_info, camera_calibration(s, log_time), log_time
                        )
                    first = False
                if conn.topic in info_topics:
                    s = info_topics[conn.topic]
                    if s.name not in checked_info:
                        checked_info.add(s.name)
                        warnings.extend(_compare_info(s, ros, conn.topic))
                    continue
                s = by_topic[conn.topic]
                where = f"{bag}: sensor {s.name}: {conn.topic} message {result.frames[s.name]}"
                stamp = _stamp_ns(ros.header)
                if stamp <= 0:
                    stamp = int(log_time)
                if s.modality.is_lidar:
                    if conn.msgtype == POINT_CLOUD2_TYPE:
                        out = point_cloud_from_ros(ros, s, stamp, where)
                        stamp = stamp_ns_of(out.timestamp)  # moved to the earliest point
                    else:
                        if s.name not in checked_info:
                            checked_info.add(s.name)
                            w = scan_angles_warning(ros, s, conn.topic)
                            if w is not None:
                                warnings.append(w)
                        out = laser_scan_from_ros(ros, s, stamp, where)
                    writer.write(s.topics.image, out, stamp, publish_time_ns=int(log_time))
                    result.frames[s.name] += 1
                    done += 1
                    if progress is not None:
                        progress(done, total)
                    continue
                out = _to_log_image(s, ros, conn.msgtype, stamp, where, image_format, jpeg_quality)
                if out is None:
                    out = _passthrough(bytes(ros.data), _compressed_kind(ros), s.frame_id, stamp)
                    result.passed_through += 1
                writer.write(s.topics.image, out, stamp, publish_time_ns=int(log_time))
                result.frames[s.name] += 1
                done += 1
                if progress is not None:
                    progress(done, total)
    result.warnings = warnings
    return result


def _compressed_kind(msg: Any) -> str:
    fmt = str(msg.format).lower()
    return "png" if ("png" in fmt or bytes(msg.data[:4]) == b"\x89PNG") else "jpeg"


def _to_log_image(
    s: SensorSpec,
    ros: Any,
    msgtype: str,
    stamp: int,
    where: str,
    image_format: str,
    jpeg_quality: int,
) -> Any:
    """The log message of one bag image; ``None`` when its compressed bytes can be passed
    through untouched (colour/mono JPEG or PNG that already fits the sensor)."""
    from ballcal.schemas import compressed_image, raw_image

    if msgtype == COMPRESSED_IMAGE_TYPE:
        img, _kind = _decode_compressed(ros, where)
        fitted = _fit(s, img, where)
        if s.modality is not Modality.DEPTH and fitted.shape == img.shape:
            return None
    else:
        fitted = _fit(s, _decode_raw(ros, where), where)
    if s.modality is Modality.DEPTH:
        return raw_image(fitted, s.frame_id, stamp)
    return compressed_image(fitted, s.frame_id, stamp, fmt=image_format, quality=jpeg_quality)


def _passthrough(data: bytes, fmt: str, frame_id: str, stamp_ns: int) -> Any:
    """A ``foxglove.CompressedImage`` holding already-encoded JPEG/PNG bytes."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage()
    msg.timestamp.FromNanoseconds(stamp_ns)
    msg.frame_id = frame_id
    msg.format = fmt
    msg.data = data
    return msg


def _compare_info(sensor: SensorSpec, info: Any, topic: str) -> list[str]:
    out = []
    if (int(info.width), int(info.height)) != (sensor.width_px, sensor.height_px):
        raise CaptureError(
            f"sensor {sensor.name}: {topic} says {info.width}x{info.height}, "
            f"the rig says {sensor.width_px}x{sensor.height_px}"
        )
    k = np.array(list(info.k), dtype=np.float64).reshape(3, 3)
    if not np.allclose(k, sensor.camera_matrix, rtol=1e-3, atol=0.5):
        out.append(
            f"sensor {sensor.name}: {topic} K differs from the rig's camera_matrix "
            "(the rig's intrinsics are used)"
        )
    return out


# --------------------------------------------------------------------------- writing


def _tf_static_qos() -> Any:
    """The QoS ``static_transform_publisher`` offers on ``/tf_static`` (reliable,
    transient local, keep last 1), so that ``ros2 bag play`` latches it."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    never = QosTime(sec=9223372036, nsec=854775807)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


class Ros2BagWriter:
    """Write a rosbag2 directory (``metadata.yaml`` + one ``.db3`` or ``.mcap``) with rosbags.

    ``storage``: ``sqlite3`` (Humble's default) or ``mcap``. The directory must not exist.
    Use as a context manager; on an exception the partial bag directory is removed.
    """

    def __init__(self, path: str | Path, storage: str = "sqlite3") -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in BAG_STORAGES:
            raise CaptureError(
                f"bag storage {storage!r}: expected one of {', '.join(BAG_STORAGES)}"
            )
        self.path = Path(path)
        if self.path.exists():
            raise CaptureError(f"{self.path}: already exists; the bag writer makes a new folder")
        plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
        self._store = _typestore()
        self._writer = Writer(self.path, version=8, storage_plugin=plugin)
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> Ros2BagWriter:
        self._writer.open()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self._writer.close()
            return
        import shutil

        try:
            self._writer.close()
        finally:
            shutil.rmtree(self.path, ignore_errors=True)

    def _write(self, topic: str, msgtype: str, msg: Any, log_time_ns: int) -> None:
        conn = self._connections.get(topic)
        if conn is None:
            qos = [_tf_static_qos()] if topic == "/tf_static" else []
            conn = self._writer.add_connection(
                topic, msgtype, typestore=self._store, offered_qos_profiles=qos
            )
            self._connections[topic] = conn
        self._writer.write(conn, int(log_time_ns), self._store.serialize_cdr(msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        t = self._store.types
        stamp = t["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def write_image(self, topic: str, image: Any, frame_id: str, log_time_ns: int) -> None:
        """One ballcal log image (``foxglove.CompressedImage`` or ``RawImage``) as a
        ``sensor_msgs`` ``CompressedImage`` (the same JPEG/PNG bytes) or ``Image`` (the
        same pixels) stamped with its device time; ``log_time_ns``: the bag's receive time."""
        from ballcal.schemas import stamp_ns_of

        stamp = stamp_ns_of(image.timestamp)
        header = self._header(stamp, frame_id)
        t = self._store.types
        name = image.DESCRIPTOR.full_name
        if name == "foxglove.CompressedImage":
            msg = t[COMPRESSED_IMAGE_TYPE](
                header=header,
                format=str(image.format),
                data=np.frombuffer(bytes(image.data), dtype=np.uint8),
            )
            self._write(topic, COMPRESSED_IMAGE_TYPE, msg, log_time_ns)
            return
        if name != "foxglove.RawImage":
            raise CaptureError(f"{topic}: cannot write a {name} as a ROS image")
        data = bytes(image.data)
        msg = t[IMAGE_TYPE](
            header=header,
            height=int(image.height),
            width=int(image.width),
            encoding=str(image.encoding),
            is_bigendian=0,
            step=int(image.step),
            data=np.frombuffer(data, dtype=np.uint8),
        )
        self._write(topic, IMAGE_TYPE, msg, log_time_ns)

    def write_lidar(self, topic: str, message: Any, sensor: SensorSpec, log_time_ns: int) -> None:
        """One ballcal LiDAR message as ``sensor_msgs``: a ``foxglove.PointCloud`` as a
        ``PointCloud2`` (the same point bytes and fields), a ``foxglove.LaserScan`` as a
        ``LaserScan`` (the rig's timing and range limits), stamped with the sweep's stamp
        in ``sensor.frame_id``; ``log_time_ns``: the bag's receive time."""
        from ballcal.schemas import stamp_ns_of

        header = self._header(stamp_ns_of(message.timestamp), sensor.frame_id)
        name = message.DESCRIPTOR.full_name
        if name == "foxglove.PointCloud":
            msg = point_cloud2_of(self._store, message, header)
            self._write(topic, POINT_CLOUD2_TYPE, msg, log_time_ns)
        elif name == "foxglove.LaserScan":
            msg = laser_scan_ros_of(self._store, message, sensor, header)
            self._write(topic, LIDAR_TYPES[Modality.LIDAR2D], msg, log_time_ns)
        else:
            raise CaptureError(f"{topic}: cannot write a {name} as a ROS LiDAR message")

    def write_camera_info(self, topic: str, sensor: SensorSpec, stamp_ns: int) -> None:
        """``sensor_msgs/msg/CameraInfo`` of a rig sensor: K, D (``none`` -> ``plumb_bob``
        with zeros), R = I, P = [K | 0]."""
        t = self._store.types
        model = sensor.distortion_model
        d = [float(v) for v in sensor.distortion_coefficients]
        if model is DistortionModel.NONE:
            model_name, d = "plumb_bob", [0.0] * 5
        else:
            model_name = model.value
        k = np.asarray(sensor.camera_matrix, dtype=np.float64)
        p = np.zeros((3, 4))
        p[:, :3] = k
        roi = t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        msg = t[CAMERA_INFO_TYPE](
            header=self._header(stamp_ns, sensor.frame_id),
            height=sensor.height_px,
            width=sensor.width_px,
            distortion_model=model_name,
            d=np.array(d, dtype=np.float64),
            k=k.ravel().copy(),
            r=np.eye(3).ravel(),
            p=p.ravel(),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self._write(topic, CAMERA_INFO_TYPE, msg, stamp_ns)

    def write_tf_static(
        self, transforms: Sequence[tuple[str, str, Pose]], stamp_ns: int, topic: str = "/tf_static"
    ) -> None:
        """One ``tf2_msgs/msg/TFMessage``: (parent, child, ``parent_from_child``) triples."""
        t = self._store.types
        out = []
        for parent, child, pose in transforms:
            tx, ty, tz = (float(v) for v in pose.t_m)
            qx, qy, qz, qw = (float(v) for v in pose.quat_xyzw)
            out.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=self._header(stamp_ns, parent),
                    child_frame_id=child,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=t["geometry_msgs/msg/Vector3"](x=tx, y=ty, z=tz),
                        rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                    ),
                )
            )
        self._write(topic, TF_TYPE, t[TF_TYPE](transforms=out), stamp_ns)


def read_tf_static(bag_path: str | Path, topic: str = "/tf_static") -> list[tuple[str, str, Pose]]:
    """Every (parent, child, ``parent_from_child``) on a bag's ``/tf_static``, in order."""
    out: list[tuple[str, str, Pose]] = []
    with open_bag(bag_path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            return out
        for c, _t, raw in reader.messages(connections=conns):
            for tf in reader.deserialize(raw, c.msgtype).transforms:
                tr, q = tf.transform.translation, tf.transform.rotation
                pose = Pose(
                    t_m=(float(tr.x), float(tr.y), float(tr.z)),
                    quat_xyzw=(float(q.x), float(q.y), float(q.z), float(q.w)),
                )
                out.append((str(tf.header.frame_id), str(tf.child_frame_id), pose))
    return out
