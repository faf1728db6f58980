"""Build and decode the messages ballcal logs carry.

Images: colour frames are RGB ``uint8`` arrays (H, W, 3); mono/IR are (H, W)
``uint8``; depth is (H, W) ``uint16`` millimetres (0 = invalid) or ``float32``
metres. All stamps are integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.schemas.errors import SchemaError
from ballcal.schemas.rig import DistortionModel, Pose, Rig, SensorSpec


def _stamp(msg_stamp: Any, stamp_ns: int) -> None:
    msg_stamp.FromNanoseconds(int(stamp_ns))


def stamp_ns_of(timestamp: Any) -> int:
    """Integer nanoseconds of a ``google.protobuf.Timestamp``."""
    return int(timestamp.ToNanoseconds())


def camera_calibration(sensor: SensorSpec, stamp_ns: int) -> Any:
    """``foxglove.CameraCalibration`` of a sensor (K, D, R = I, P = [K | 0]).

    A sensor without distortion (``distortion_model: none``, e.g. a registered depth
    image) is written as ``plumb_bob`` with five zeros, as ROS's ``camera_info`` consumers
    expect (an empty model name is not one they know)."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    msg = CameraCalibration()
    _stamp(msg.timestamp, stamp_ns)
    msg.frame_id = sensor.frame_id
    msg.width = sensor.width_px
    msg.height = sensor.height_px
    model = sensor.distortion_model
    if model is DistortionModel.NONE:
        msg.distortion_model = DistortionModel.PLUMB_BOB.value
        msg.D.extend([0.0] * 5)
    else:
        msg.distortion_model = model.value
        msg.D.extend(float(v) for v in sensor.distortion_coefficients)
    msg.K.extend(float(v) for v in sensor.camera_matrix.ravel())
    msg.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    p = np.zeros((3, 4))
    p[:, :3] = sensor.camera_matrix
    msg.P.extend(float(v) for v in p.ravel())
    return msg


def frame_transform(parent: str, child: str, parent_from_child: Pose, stamp_ns: int) -> Any:
    """``foxglove.FrameTransform``: pose of ``child`` in ``parent`` (child points to parent)."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

    msg = FrameTransform()
    _stamp(msg.timestamp, stamp_ns)
    msg.parent_frame_id = parent
    msg.child_frame_id = child
    msg.translation.x, msg.translation.y, msg.translation.z = parent_from_child.t_m
    q = parent_from_child.quat_xyzw
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = q
    return msg


def frame_transforms(transforms: Sequence[tuple[str, str, Pose]], stamp_ns: int) -> Any:
    """``foxglove.FrameTransforms`` from (parent, child, parent_from_child) triples."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    msg = FrameTransforms()
    for parent, child, pose in transforms:
        msg.transforms.append(frame_transform(parent, child, pose, stamp_ns))
    return msg


def rig_transforms(rig: Rig, stamp_ns: int) -> Any:
    """``FrameTransforms`` of every sensor with a ``ref_from_sensor`` pose (parent = reference)."""
    ref = rig.sensor(rig.reference).frame_id
    return frame_transforms(
        [
            (ref, s.frame_id, s.ref_from_sensor)
            for s in rig.sensors
            if s.ref_from_sensor is not None and s.name != rig.reference
        ],
        stamp_ns,
    )


def pose_of(transform: Any) -> Pose:
    """The ``Pose`` (parent_from_child) of a ``foxglove.FrameTransform``."""
    t, r = transform.translation, transform.rotation
    return Pose(t_m=(t.x, t.y, t.z), quat_xyzw=(r.x, r.y, r.z, r.w))


def compressed_image(
    image: npt.NDArray[np.uint8], frame_id: str, stamp_ns: int, fmt: str = "jpeg", quality: int = 90
) -> Any:
    """``foxglove.CompressedImage`` (JPEG or PNG) of an RGB (H, W, 3) or mono (H, W) uint8 image."""
    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise SchemaError(
            f"compressed image for {frame_id}: expected uint8 (H, W) or (H, W, 3), "
            f"got {image.dtype} {image.shape}"
        )
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", bgr)
    else:
        raise SchemaError(f"compressed image for {frame_id}: format {fmt!r}: expected jpeg or png")
    if not ok:
        raise SchemaError(f"compressed image for {frame_id}: OpenCV could not encode {fmt}")
    msg = CompressedImage()
    _stamp(msg.timestamp, stamp_ns)
    msg.frame_id = frame_id
    msg.format = fmt
    msg.data = buf.tobytes()
    return msg


def compressed_image_bytes(data: bytes, frame_id: str, stamp_ns: int, fmt: str) -> Any:
    """``foxglove.CompressedImage`` carrying already encoded JPEG or PNG bytes unchanged
    (an image folder's files: no re-encoding, no generation loss)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    if fmt not in ("jpeg", "png"):
        raise SchemaError(f"compressed image for {frame_id}: format {fmt!r}: expected jpeg or png")
    msg = CompressedImage()
    _stamp(msg.timestamp, stamp_ns)
    msg.frame_id = frame_id
    msg.format = fmt
    msg.data = data
    return msg


def raw_image(image: npt.NDArray[Any], frame_id: str, stamp_ns: int) -> Any:
    """``foxglove.RawImage``: uint16 -> 16UC1 (mm), float32 -> 32FC1 (m), uint8 -> mono8/rgb8."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    encodings = {
        (np.dtype(np.uint16), 2): "16UC1",
        (np.dtype(np.float32), 2): "32FC1",
        (np.dtype(np.uint8), 2): "mono8",
        (np.dtype(np.uint8), 3): "rgb8",
    }
    enc = encodings.get((image.dtype, image.ndim))
    if enc is None or (image.ndim == 3 and image.shape[2] != 3):
        raise SchemaError(
            f"raw image for {frame_id}: unsupported array {image.dtype} {image.shape}; "
            "expected uint16/float32/uint8 (H, W) or uint8 (H, W, 3)"
        )
    arr = np.ascontiguousarray(image)
    msg = RawImage()
    _stamp(msg.timestamp, stamp_ns)
    msg.frame_id = frame_id
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = enc
    msg.step = int(arr.strides[0])
    msg.data = arr.astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()
    return msg


def decode_image(msg: Any) -> npt.NDArray[Any]:
    """Array of a ``CompressedImage`` (RGB or mono uint8) or ``RawImage`` (see module doc).

    Raises ``SchemaError`` naming the frame on corrupt data.
    """
    name = msg.DESCRIPTOR.full_name
    if name == "foxglove.CompressedImage":
        import cv2

        buf = np.frombuffer(msg.data, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None:
            raise SchemaError(
                f"image of {msg.frame_id or '?'} at {stamp_ns_of(msg.timestamp)} ns: "
                f"cannot decode {msg.format or 'compressed'} data ({buf.size} bytes)"
            )
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return np.asarray(img)
    if name == "foxglove.RawImage":
        dtypes = {
            "16UC1": ("<u2", 1),
            "32FC1": ("<f4", 1),
            "mono8": ("u1", 1),
            "rgb8": ("u1", 3),
            "mono16": ("<u2", 1),
            "bgr8": ("u1", 3),
        }
        if msg.encoding not in dtypes:
            raise SchemaError(f"raw image of {msg.frame_id}: unsupported encoding {msg.encoding!r}")
        dt, ch = dtypes[msg.encoding]
        itemsize = np.dtype(dt).itemsize
        row = msg.width * ch * itemsize
        step = msg.step or row
        if len(msg.data) < step * msg.height or step < row:
            raise SchemaError(
                f"raw image of {msg.frame_id}: {len(msg.data)} bytes is too short for "
                f"{msg.width}x{msg.height} {msg.encoding} (step {step})"
            )
        rows = np.frombuffer(msg.data, dtype=np.uint8)[: step * msg.height].reshape(
            msg.height, step
        )
        arr = rows[:, :row].copy().view(dt).reshape(msg.height, msg.width, ch)
        if msg.encoding == "bgr8":
            arr = arr[:, :, ::-1]
        out = arr[:, :, 0] if ch == 1 else arr
        return np.ascontiguousarray(out.astype(np.dtype(dt).newbyteorder("=")))
    raise SchemaError(f"not an image message: {name}")


# --------------------------------------------------------------------------- LiDAR

POINT_CLOUD_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("intensity", "<f4"),
        ("ring", "<u2"),
        ("_pad", "<u2"),
        ("t_ns", "<u4"),
    ]
)
"""Point layout of ballcal's ``foxglove.PointCloud`` sweeps (24-byte stride): position in
the sensor frame (m), intensity in [0, 1], beam index, time since the sweep's stamp (ns)."""


@dataclass(frozen=True, eq=False)
class PointCloudData:
    """A decoded sweep. ``xyz_m``: (N, 3) sensor frame, metres; ``intensity``: (N,);
    ``ring``: (N,) beam index (0 when the cloud has none); ``t_ns``: (N,) int64 time
    since ``stamp_ns`` (0 when the cloud has none); ``stamp_ns``: the message time."""

    xyz_m: npt.NDArray[np.float64]
    intensity: npt.NDArray[np.float64]
    ring: npt.NDArray[np.int64]
    t_ns: npt.NDArray[np.int64]
    stamp_ns: int
    frame_id: str


def point_cloud(
    xyz_m: npt.NDArray[np.float64],
    frame_id: str,
    stamp_ns: int,
    *,
    intensity: npt.NDArray[np.float64] | None = None,
    ring: npt.NDArray[np.integer[Any]] | None = None,
    t_ns: npt.NDArray[np.integer[Any]] | None = None,
) -> Any:
    """``foxglove.PointCloud`` of (N, 3) points (sensor frame, m) in the
    :data:`POINT_CLOUD_DTYPE` layout; ``t_ns``: per-point time since ``stamp_ns``."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    pts = np.asarray(xyz_m, dtype=np.float64).reshape(-1, 3)
    n = pts.shape[0]
    arr = np.zeros(n, dtype=POINT_CLOUD_DTYPE)
    arr["x"], arr["y"], arr["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if intensity is not None:
        arr["intensity"] = intensity
    if ring is not None:
        arr["ring"] = ring
    if t_ns is not None:
        if n and (int(np.min(t_ns)) < 0 or int(np.max(t_ns)) > 0xFFFFFFFF):
            raise SchemaError(f"point cloud for {frame_id}: t_ns outside [0, 2^32) ns")
        arr["t_ns"] = t_ns
    msg = PointCloud()
    _stamp(msg.timestamp, stamp_ns)
    msg.frame_id = frame_id
    msg.pose.orientation.w = 1.0
    msg.point_stride = POINT_CLOUD_DTYPE.itemsize
    types = {
        "<f4": PackedElementField.FLOAT32,
        "<u2": PackedElementField.UINT16,
        "<u4": PackedElementField.UINT32,
    }
    for name in ("x", "y", "z", "intensity", "ring", "t_ns"):
        dt, offset = POINT_CLOUD_DTYPE.fields[name][:2]  # type: ignore[index]
        f = msg.fields.add()
        f.name = name
        f.offset = offset
        f.type = types[dt.str]
    msg.data = arr.tobytes()
    return msg


_PACKED_TYPES = {1: "u1", 2: "i1", 3: "u2", 4: "i2", 5: "u4", 6: "i4", 7: "f4", 8: "f8"}
_OWN_LAYOUT = {
    "x": (0, 7),
    "y": (4, 7),
    "z": (8, 7),
    "intensity": (12, 7),
    "ring": (16, 3),
    "t_ns": (20, 5),
}
"""Field offsets and PackedElementField types of :data:`POINT_CLOUD_DTYPE`."""


def own_layout_words(msg: Any) -> npt.NDArray[np.uint32] | None:
    """(N, 6) little-endian 32-bit words of a ``foxglove.PointCloud`` in ballcal's own
    layout (:data:`POINT_CLOUD_DTYPE`: x, y, z, intensity as float32 bits, ring in the
    low 16 bits of word 4, t_ns in word 5), a view without copies; None for any other
    layout or a malformed cloud (:func:`decode_point_cloud` says what is wrong)."""
    stride = int(msg.point_stride)
    if stride != POINT_CLOUD_DTYPE.itemsize:
        return None
    layout = {f.name: (int(f.offset), int(f.type)) for f in msg.fields}
    data = msg.data
    if layout != _OWN_LAYOUT or len(data) % stride:
        return None
    return np.frombuffer(data, dtype="<u4").reshape(-1, stride // 4)


def decode_point_cloud(msg: Any) -> PointCloudData:
    """The points of any ``foxglove.PointCloud`` with float x, y, z fields (optional
    ``intensity``, ``ring``, ``t_ns``); a ``SchemaError`` naming the frame if malformed."""
    fields = {f.name: (int(f.offset), int(f.type)) for f in msg.fields}
    frame = msg.frame_id or "<no frame>"
    stride = int(msg.point_stride)
    if not all(k in fields for k in ("x", "y", "z")) or stride <= 0:
        raise SchemaError(f"point cloud {frame}: expected x, y, z fields and a point stride > 0")
    names, formats, offsets = [], [], []
    for name, (offset, ftype) in fields.items():
        code = _PACKED_TYPES.get(ftype)
        if code is None or offset + np.dtype(code).itemsize > stride:
            raise SchemaError(f"point cloud {frame}: field {name!r} has a bad type or offset")
        names.append(name)
        formats.append("<" + code)
        offsets.append(offset)
    if len(msg.data) % stride:
        raise SchemaError(
            f"point cloud {frame}: {len(msg.data)} data bytes is not a whole number of "
            f"{stride}-byte points"
        )
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": stride})
    layout = {k: (int(f.offset), int(f.type)) for f in msg.fields for k in (f.name,)}
    if stride == POINT_CLOUD_DTYPE.itemsize and layout == _OWN_LAYOUT:
        # ballcal's own layout: aligned 32-bit columns, no structured (slow) field copies
        words = np.frombuffer(msg.data, dtype="<u4").reshape(-1, stride // 4)
        return PointCloudData(
            xyz_m=words[:, :3].view("<f4").astype(np.float64),
            intensity=words[:, 3].view("<f4").astype(np.float64),
            ring=(words[:, 4] & 0xFFFF).astype(np.int64),
            t_ns=words[:, 5].astype(np.int64),
            stamp_ns=stamp_ns_of(msg.timestamp),
            frame_id=msg.frame_id,
        )
    arr = np.frombuffer(msg.data, dtype=dt)
    if (
        stride % 4 == 0
        and all(fields[k][1] == 7 for k in ("x", "y", "z"))
        and (fields["x"][0], fields["y"][0], fields["z"][0]) == (0, 4, 8)
    ):  # x, y, z as the first three float32s (ballcal's layout, most drivers'): one view
        flat = np.frombuffer(msg.data, dtype="<f4").reshape(-1, stride // 4)
        xyz = flat[:, :3].astype(np.float64)
    else:
        xyz = np.stack([arr[k].astype(np.float64) for k in ("x", "y", "z")], axis=1)
    n = arr.shape[0]
    return PointCloudData(
        xyz_m=xyz,
        intensity=arr["intensity"].astype(np.float64) if "intensity" in fields else np.zeros(n),
        ring=arr["ring"].astype(np.int64) if "ring" in fields else np.zeros(n, dtype=np.int64),
        t_ns=arr["t_ns"].astype(np.int64) if "t_ns" in fields else np.zeros(n, dtype=np.int64),
        stamp_ns=stamp_ns_of(msg.timestamp),
        frame_id=msg.frame_id,
    )


def laser_scan(
    ranges_m: npt.NDArray[np.float64],
    frame_id: str,
    stamp_ns: int,
    *,
    start_angle_rad: float,
    end_angle_rad: float,
    intensities: npt.NDArray[np.float64] | None = None,
) -> Any:
    """``foxglove.LaserScan``: (N,) ranges (m; NaN = no return) at equal angle steps from
    ``start_angle_rad`` to ``end_angle_rad`` (counter-clockwise about z from x)."""
    from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan

    msg = LaserScan()
    _stamp(msg.timestamp, stamp_ns)
    msg.frame_id = frame_id
    msg.pose.orientation.w = 1.0
    msg.start_angle = float(start_angle_rad)
    msg.end_angle = float(end_angle_rad)
    msg.ranges.extend(float(r) for r in np.asarray(ranges_m, dtype=np.float64))
    if intensities is not None:
        msg.intensities.extend(float(v) for v in intensities)
    return msg


def decode_laser_scan(msg: Any) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """``(angles_rad (N,), ranges_m (N,))`` of a ``foxglove.LaserScan`` (NaN = no return)."""
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    n = ranges.size
    if n == 0:
        return np.zeros(0), ranges
    angles = np.linspace(float(msg.start_angle), float(msg.end_angle), n)
    return angles, ranges
