"""Import ROS 2 bags (MCAP, CDR) into ballcal capture logs, without ROS.

Reads ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8, mono8, mono16,
16UC1, 32FC1), ``sensor_msgs/msg/CompressedImage`` (jpeg, png, and
``compressedDepth`` PNG) and ``sensor_msgs/msg/CameraInfo``. Each rig sensor's
image topic is given (``SENSOR=/bag/topic``) or found among the usual names.
Every frame is checked against the rig (size, layout); colour JPEG/PNG data is
passed through unchanged when it already matches the sensor. The log time of
each frame is its header stamp (device clock); the publish time is the bag's
log time (receive time). The output is written atomically: a failed import
leaves no log behind.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.errors import CaptureError
from ballcal.schemas.rig import Modality, Rig, SensorSpec

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_SEP = "=" * 80 + "\n"


def _with_deps(main: str, *deps: tuple[str, str]) -> str:
    return main + "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in deps)


_STD_DEPS = (("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME))

IMAGE_MSGDEF = _with_deps(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
    *_STD_DEPS,
)
"""Full ROS 2 message definition of ``sensor_msgs/msg/Image`` (for writing test bags)."""

COMPRESSED_IMAGE_MSGDEF = _with_deps(
    "std_msgs/Header header\nstring format\nuint8[] data\n", *_STD_DEPS
)
"""Full ROS 2 message definition of ``sensor_msgs/msg/CompressedImage``."""

CAMERA_INFO_MSGDEF = _with_deps(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
    "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
    "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    *_STD_DEPS,
    (
        "sensor_msgs/RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
    ),
)
"""Full ROS 2 message definition of ``sensor_msgs/msg/CameraInfo``."""

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"


def candidate_topics(sensor: SensorSpec) -> list[str]:
    """Bag topics tried, in order, for a sensor's images when none is given."""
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


@dataclass
class ImportResult:
    """What :func:`import_ros2_bag` wrote."""

    path: Path
    topics: dict[str, str]  # sensor -> bag topic
    frames: dict[str, int] = field(default_factory=dict)
    passed_through: int = 0
    warnings: list[str] = field(default_factory=list)

    def describe(self) -> str:
        """A few lines for the terminal."""
        lines = [f"{self.path}: {sum(self.frames.values())} frames imported"]
        for s, t in self.topics.items():
            lines.append(f"  {s:<10} {self.frames.get(s, 0):>6} frames from {t}")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)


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
    """Convert a ROS 2 MCAP bag into a ballcal capture log for ``rig``.

    ``topics``: sensor name -> bag image topic. Without it every camera sensor
    is looked up among :func:`candidate_topics`; sensors not found are skipped
    (with a warning), and it is an error if none is found. A named topic that
    the bag lacks, or that is not an image, is an error naming sensor and bag.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ballcal.schemas import LogWriter, camera_calibration, compressed_image, raw_image

    bag = Path(bag_path)
    if not bag.is_file():
        raise CaptureError(f"{bag}: bag file not found")
    try:
        with open(bag, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
    except Exception as exc:
        raise CaptureError(f"{bag}: not a readable MCAP bag: {exc}") from exc
    if summary is None:
        raise CaptureError(f"{bag}: the bag has no summary (re-index it, e.g. `mcap recover`)")
    schema_of = {s.id: s.name for s in summary.schemas.values()}
    bag_topics = {c.topic: schema_of.get(c.schema_id, "") for c in summary.channels.values()}
    counts: dict[str, int] = {}
    if summary.statistics is not None:
        for c in summary.channels.values():
            counts[c.topic] = int(summary.statistics.channel_message_counts.get(c.id, 0))
    have = ", ".join(f"{t} ({s})" for t, s in sorted(bag_topics.items())) or "none"
    chosen: dict[str, str] = {}
    warnings: list[str] = []
    if topics:
        for name, topic in topics.items():
            sensor = rig.sensor(name)
            if topic not in bag_topics:
                raise CaptureError(
                    f"{bag}: sensor {sensor.name}: topic {topic} is not in the bag; bag has {have}"
                )
            if bag_topics[topic] not in IMAGE_TYPES:
                raise CaptureError(
                    f"{bag}: sensor {sensor.name}: topic {topic} carries {bag_topics[topic]}, "
                    f"expected {' or '.join(IMAGE_TYPES)}"
                )
            chosen[name] = topic
    else:
        for s in rig.sensors:
            if not s.modality.is_camera:
                continue
            found = [t for t in candidate_topics(s) if bag_topics.get(t) in IMAGE_TYPES]
            if found:
                chosen[s.name] = found[0]
            else:
                tried = ", ".join(candidate_topics(s))
                warnings.append(f"sensor {s.name}: no image topic found (tried {tried})")
        if not chosen:
            raise CaptureError(
                f"{bag}: no image topic for any sensor of rig {rig.name}; bag has {have}; "
                "name them with --topic SENSOR=/bag/topic"
            )
    by_topic = {t: rig.sensor(n) for n, t in chosen.items()}
    info_topics = {}
    for n, t in chosen.items():
        base = t.rsplit("/", 2 if t.endswith("/compressed") else 1)[0]
        cand = f"{base}/camera_info"
        if bag_topics.get(cand) == CAMERA_INFO_TYPE:
            info_topics[cand] = rig.sensor(n)
    total = sum(counts.get(t, 0) for t in by_topic)
    result = ImportResult(path=Path(out_path), topics=chosen, warnings=warnings)
    result.frames = {n: 0 for n in chosen}
    checked_info: set[str] = set()
    done = 0
    with LogWriter(
        out_path,
        rig,
        kind="capture",
        extra={"source": f"ros2 bag {bag}", "source_log": str(bag)},
        atomic=True,
    ) as writer:
        first = True
        with open(bag, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, ros in reader.iter_decoded_messages(
                topics=sorted(set(by_topic) | set(info_topics)), log_time_order=True
            ):
                if first:
                    for n in chosen:
                        s = rig.sensor(n)
                        writer.write(
                            s.topics.camera_info,
                            camera_calibration(s, message.log_time),
                            message.log_time,
                        )
                    first = False
                if channel.topic in info_topics:
                    s = info_topics[channel.topic]
                    if s.name not in checked_info:
                        checked_info.add(s.name)
                        warnings.extend(_compare_info(s, ros, channel.topic))
                    continue
                s = by_topic[channel.topic]
                where = f"{bag}: sensor {s.name}: {channel.topic} message {result.frames[s.name]}"
                stamp = _stamp_ns(ros.header)
                if stamp <= 0:
                    stamp = int(message.log_time)
                if _schema is not None and _schema.name.endswith("CompressedImage"):
                    img, kind = _decode_compressed(ros, where)
                    fitted = _fit(s, img, where)
                    if s.modality is not Modality.DEPTH and fitted.shape == img.shape:
                        out = _passthrough(bytes(ros.data), kind, s.frame_id, stamp)
                        result.passed_through += 1
                    elif s.modality is Modality.DEPTH:
                        out = raw_image(fitted, s.frame_id, stamp)
                    else:
                        out = compressed_image(
                            fitted, s.frame_id, stamp, fmt=image_format, quality=jpeg_quality
                        )
                else:
                    fitted = _fit(s, _decode_raw(ros, where), where)
                    if s.modality is Modality.DEPTH:
                        out = raw_image(fitted, s.frame_id, stamp)
                    else:
                        out = compressed_image(
                            fitted, s.frame_id, stamp, fmt=image_format, quality=jpeg_quality
                        )
                writer.write(s.topics.image, out, stamp, publish_time_ns=int(message.log_time))
                result.frames[s.name] += 1
                done += 1
                if progress is not None:
                    progress(done, total)
    result.warnings = warnings
    return result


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
