"""Rig configuration: the ball, the reference sensor and every sensor.

A rig is one YAML file, loaded with a ``yaml.SafeLoader`` that refuses aliases and
deep nesting, from a regular file of at most 1 MiB, and validated in full:
every error names the file, the key path and what was expected. Units are SI
(metres, radians); a field holds degrees only when its name ends in ``_deg``.
Intrinsics follow the ROS ``camera_info`` / OpenCV convention.

Example (see ``rigs/`` for complete files)::

    name: lab4
    reference: depth
    ball: {radius_m: 0.125, colour_hint_rgb: [255, 120, 0]}
    sensors:
      - name: rgb
        modality: rgb
        resolution: [640, 480]            # width, height in pixels
        camera_matrix: [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]]
        distortion_model: plumb_bob
        distortion_coefficients: [0.05, -0.1, 0, 0, 0]
        frame_rate_hz: 30
        ref_from_sensor: {t_m: [0.1, 0, 0], rpy_deg: [0, 0, 0]}   # optional nominal pose
        source: {type: sim}
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from ballcal.schemas._compat import StrEnum
from ballcal.schemas.errors import SchemaError
from ballcal.schemas.topics import (
    CALIBRATION,
    CAPTURE_SUMMARY,
    GROUND_TRUTH_BALL,
    GROUND_TRUTH_TF,
    TF_STATIC,
    annotations_topic,
    ball_topic,
    camera_info_topic,
    depth_topic,
    image_topic,
    points_topic,
    scan_topic,
)

MAX_RIG_FILE_BYTES = 1 << 20
"""Largest rig or camera YAML file read (1 MiB); larger files are refused unread."""

MAX_YAML_DEPTH = 32
"""Deepest nesting of YAML collections accepted in a rig or camera file."""

MAX_ABS_VALUE = 1e6
"""Largest magnitude of any number in a rig (metres, pixels, Hz, degrees, coefficients)."""

MAX_RESOLUTION_PX = 16384
"""Largest image width or height accepted."""

MIN_BALL_RADIUS_M = 0.005
MAX_BALL_RADIUS_M = 1.0
"""Accepted ball radii (a 1 cm to 2 m ball)."""

MAX_FRAME_RATE_HZ = 1000.0
"""Largest frame rate accepted (a frame period of at least 1 ms)."""

MAX_LIDAR_BEAMS = 256
"""Most beams (rings) of a 3D LiDAR."""

MAX_LIDAR_COLUMNS = 16384
"""Most horizontal samples per sweep (3D) or per scan (2D)."""

MAX_LIDAR_RANGE_M = 1000.0
"""Largest LiDAR range accepted."""

_RESERVED_TOPICS = frozenset(
    {TF_STATIC, GROUND_TRUTH_TF, GROUND_TRUTH_BALL, CALIBRATION, CAPTURE_SUMMARY}
)


class Modality(StrEnum):
    """Kind of sensor: cameras (``rgb``, ``mono``, ``ir``, ``depth``; ``rgbd``: a colour
    stream and a depth stream registered to it, one pinhole and one pose) and LiDARs
    (``lidar3d``: a spinning multi-beam scanner; ``lidar2d``: a planar scanner)."""

    RGB = "rgb"
    MONO = "mono"
    IR = "ir"
    DEPTH = "depth"
    RGBD = "rgbd"
    LIDAR3D = "lidar3d"
    LIDAR2D = "lidar2d"

    @property
    def is_camera(self) -> bool:
        """True for modalities with an image and pinhole intrinsics."""
        return not self.is_lidar

    @property
    def is_lidar(self) -> bool:
        """True for the LiDAR modalities (a :class:`LidarSpec` instead of intrinsics)."""
        return self in (Modality.LIDAR3D, Modality.LIDAR2D)

    @property
    def is_intensity(self) -> bool:
        """True for colour, mono and IR cameras (silhouette-based 3D centre)."""
        return self in (Modality.RGB, Modality.MONO, Modality.IR)

    @property
    def has_depth(self) -> bool:
        """True for the modalities with a depth image (``depth``, ``rgbd``): their centre is a
        sphere fit on depth pixels, calibrated with the depth range model (a depth scale)."""
        return self in (Modality.DEPTH, Modality.RGBD)


class DistortionModel(StrEnum):
    """ROS ``camera_info`` distortion models (OpenCV coefficient order)."""

    NONE = "none"
    PLUMB_BOB = "plumb_bob"  # k1 k2 p1 p2 k3
    RATIONAL_POLYNOMIAL = "rational_polynomial"  # k1 k2 p1 p2 k3 k4 k5 k6
    EQUIDISTANT = "equidistant"  # k1 k2 k3 k4 (OpenCV fisheye)

    @property
    def n_coefficients(self) -> tuple[int, ...]:
        """Accepted coefficient counts for this model."""
        return {
            DistortionModel.NONE: (0, 5),
            DistortionModel.PLUMB_BOB: (4, 5),
            DistortionModel.RATIONAL_POLYNOMIAL: (8,),
            DistortionModel.EQUIDISTANT: (4,),
        }[self]


class SourceType(StrEnum):
    """Where capture takes a sensor's frames from."""

    SIM = "sim"
    DEVICE = "device"  # OpenCV VideoCapture: V4L2 index or device path
    VIDEO = "video"  # a video file
    IMAGES = "images"  # a folder of PNG/JPEG (16-bit PNG for depth)
    REALSENSE = "realsense"  # optional pyrealsense2


# Allowed keys per source type: key -> (required, python types)
# ``offset_ns`` (every source but sim): added to each frame's stamp, to line a source's
# clock up with the others'; ``start_ns`` (files): the stamp of the first frame when the
# files carry none (default: the capture's start on the host clock).
_CLOCK_KEYS: dict[str, tuple[bool, tuple[type, ...]]] = {"offset_ns": (False, (int,))}
_FILE_CLOCK_KEYS = {**_CLOCK_KEYS, "start_ns": (False, (int,))}
_SOURCE_KEYS: dict[SourceType, dict[str, tuple[bool, tuple[type, ...]]]] = {
    SourceType.SIM: {},
    SourceType.DEVICE: {"device": (True, (int, str)), "fourcc": (False, (str,)), **_CLOCK_KEYS},
    SourceType.VIDEO: {"path": (True, (str,)), **_FILE_CLOCK_KEYS},
    SourceType.IMAGES: {"path": (True, (str,)), "pattern": (False, (str,)), **_FILE_CLOCK_KEYS},
    SourceType.REALSENSE: {"serial": (False, (str,)), "stream": (False, (str,)), **_CLOCK_KEYS},
}
MAX_ABS_STAMP_NS = 1 << 62
"""Largest magnitude of a source's ``start_ns`` / ``offset_ns`` (about 146 years)."""


@dataclass(frozen=True)
class SourceSpec:
    """Capture source of one sensor: ``type`` plus its type-specific options."""

    type: SourceType
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``parent_from_child`` (maps child-frame points into parent).

    ``t_m``: (3,) translation in metres; ``quat_xyzw``: (4,) unit quaternion, scalar last.
    """

    t_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """(4, 4) homogeneous matrix of the transform."""
        from scipy.spatial.transform import Rotation

        out = np.eye(4)
        out[:3, :3] = Rotation.from_quat(self.quat_xyzw).as_matrix()
        out[:3, 3] = self.t_m
        return out

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw in degrees, ROS convention: R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
        import warnings

        from scipy.spatial.transform import Rotation

        with warnings.catch_warnings():  # at pitch ±90° (gimbal lock) scipy sets yaw to 0
            warnings.simplefilter("ignore", UserWarning)
            r, p, y = Rotation.from_quat(self.quat_xyzw).as_euler("xyz", degrees=True)
        return (float(r), float(p), float(y))

    @classmethod
    def from_matrix(cls, parent_from_child: npt.NDArray[np.float64]) -> Pose:
        """Build from a (4, 4) homogeneous matrix."""
        from scipy.spatial.transform import Rotation

        m = np.asarray(parent_from_child, dtype=np.float64)
        q = Rotation.from_matrix(m[:3, :3]).as_quat()
        return cls(
            t_m=(float(m[0, 3]), float(m[1, 3]), float(m[2, 3])),
            quat_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        )

    @classmethod
    def from_rpy(
        cls, t_m: Sequence[float], rpy_rad: Sequence[float]
    ) -> Pose:  # pragma: no cover - thin
        """Build from translation (m) and roll, pitch, yaw (rad), ROS convention."""
        from scipy.spatial.transform import Rotation

        q = Rotation.from_euler("xyz", list(rpy_rad)).as_quat()
        return cls(
            t_m=(float(t_m[0]), float(t_m[1]), float(t_m[2])),
            quat_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        )


@dataclass(frozen=True)
class BallSpec:
    """The calibration ball: radius in metres, optional colour hint (0-255 RGB)."""

    radius_m: float
    colour_hint_rgb: tuple[int, int, int] | None = None


@dataclass(frozen=True)
class LidarSpec:
    """A LiDAR's scan pattern and noise. Sensor frame (ROS convention): x forward, y left,
    z up; a 3D LiDAR spins about z, a 2D LiDAR scans the x-y plane.

    ``elevations_deg``: (B,) beam elevations above the x-y plane (``(0.0,)`` for 2D);
    azimuth of column c: ``azimuth_start_deg + c · azimuth_step_deg`` (counter-clockwise
    about z from x; a 3D sweep covers 360° starting behind the sensor at -180°);
    ``columns``: samples per beam per sweep; ``range_noise_m``: 1σ range noise;
    ``min_range_m``/``max_range_m``: returns outside are dropped; ``dropout``: probability
    that a return is lost; ``beam_divergence_mrad``: full beam divergence (the width of
    the ball's edge where mixed returns occur); ``mixed_pixels``: probability that a
    beam straddling the ball's edge gives a mixed (ball/background) range. Samples
    are taken at equal time steps over the sweep (period ``1 / frame_rate_hz``).
    """

    elevations_deg: tuple[float, ...]
    azimuth_start_deg: float
    azimuth_step_deg: float
    columns: int
    range_noise_m: float = 0.01
    min_range_m: float = 0.3
    max_range_m: float = 100.0
    dropout: float = 0.0
    beam_divergence_mrad: float = 3.0
    mixed_pixels: float = 0.5

    @property
    def beams(self) -> int:
        """Number of beams (rings)."""
        return len(self.elevations_deg)

    @property
    def azimuths_rad(self) -> npt.NDArray[np.float64]:
        """(C,) azimuth of every column, radians."""
        deg = self.azimuth_start_deg + self.azimuth_step_deg * np.arange(self.columns)
        return np.asarray(np.deg2rad(deg), dtype=np.float64)

    @property
    def elevations_rad(self) -> npt.NDArray[np.float64]:
        """(B,) beam elevations, radians."""
        return np.deg2rad(np.asarray(self.elevations_deg, dtype=np.float64))


@dataclass(frozen=True)
class SensorTopics:
    """MCAP topics of one sensor. ``image`` is the sensor's data topic: its images,
    depth images, point clouds (``lidar3d``) or laser scans (``lidar2d``); an ``rgbd``
    sensor's colour images. ``depth``: an ``rgbd`` sensor's registered depth images (None
    for every other modality)."""

    image: str
    camera_info: str
    ball: str
    depth: str | None = None


@dataclass(frozen=True)
class SensorSpec:
    """One sensor of the rig.

    ``camera_matrix``: (3, 3) K in pixels; ``distortion_coefficients``: (D,) in
    the OpenCV order of ``distortion_model``; ``ref_from_sensor``: optional
    nominal pose (maps sensor-frame points into the reference frame; the
    simulator uses it as ground truth).
    """

    name: str
    modality: Modality
    width_px: int
    height_px: int
    camera_matrix: npt.NDArray[np.float64]
    distortion_model: DistortionModel
    distortion_coefficients: npt.NDArray[np.float64]
    frame_id: str
    frame_rate_hz: float
    topics: SensorTopics
    working_range_m: tuple[float, float] = (0.3, 8.0)
    ref_from_sensor: Pose | None = None
    source: SourceSpec | None = None
    lidar: LidarSpec | None = None
    """The scan pattern of a ``lidar3d``/``lidar2d`` sensor (None for cameras)."""
    detect: Mapping[str, Any] = field(default_factory=dict)
    """This camera's detection options (the rig's ``detect:`` block): ``DetectConfig``
    field names to values, applied over ``--detect-config`` for this sensor alone
    (validated by ``ballcal.detect.sensor_config``; empty: the run's options)."""

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SensorSpec):
            return NotImplemented
        return sensor_to_dict(self) == sensor_to_dict(other)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Rig:
    """A whole rig. ``reference`` names the sensor all poses are expressed in."""

    name: str
    reference: str
    ball: BallSpec
    sensors: tuple[SensorSpec, ...]
    origin: str = "<rig>"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Rig):
            return NotImplemented
        return rig_to_dict(self) == rig_to_dict(other)

    __hash__ = None  # type: ignore[assignment]

    @property
    def sensor_names(self) -> list[str]:
        """Sensor names in file order."""
        return [s.name for s in self.sensors]

    def sensor(self, name: str) -> SensorSpec:
        """The sensor called ``name``; a ``SchemaError`` naming the known sensors if absent."""
        for s in self.sensors:
            if s.name == name:
                return s
        raise SchemaError(
            f"{self.origin}: no sensor named {name!r}; the rig has {', '.join(self.sensor_names)}"
        )


def rgbd_streams(sensor: SensorSpec) -> tuple[SensorSpec, SensorSpec]:
    """The two streams of an ``rgbd`` sensor as single-stream views: ``(colour, depth)``.

    Both keep the sensor's name, frame id, intrinsics and pose (registered depth is the
    same pinhole); the colour view is an ``rgb`` camera on ``topics.image``, the depth view
    a ``depth`` camera on ``topics.depth``. Renderers and per-stream detectors take them
    as they take any camera. Raises ``SchemaError`` for a sensor of another modality.
    """
    import dataclasses

    if sensor.modality is not Modality.RGBD or sensor.topics.depth is None:
        raise SchemaError(
            f"sensor {sensor.name}: {sensor.modality.value} is not an rgbd sensor (no depth "
            "stream registered to a colour stream)"
        )
    colour = dataclasses.replace(
        sensor,
        modality=Modality.RGB,
        topics=dataclasses.replace(sensor.topics, depth=None),
    )
    depth = dataclasses.replace(
        sensor,
        modality=Modality.DEPTH,
        topics=dataclasses.replace(sensor.topics, image=sensor.topics.depth, depth=None),
    )
    return colour, depth


# --------------------------------------------------------------------------- parsing


class _Where:
    """File name plus key path, for error messages."""

    def __init__(self, origin: str, path: str = "") -> None:
        self.origin = origin
        self.path = path

    def child(self, key: str | int) -> _Where:
        if isinstance(key, int):
            return _Where(self.origin, f"{self.path}[{key}]")
        return _Where(self.origin, f"{self.path}.{key}" if self.path else key)

    def error(self, expected: str, got: Any = None, *, show_got: bool = True) -> SchemaError:
        where = f"{self.origin}: {self.path}" if self.path else self.origin
        msg = f"{where}: expected {expected}"
        if show_got:
            msg += f", got {_describe(got)}"
        return SchemaError(msg, key_path=self.path)


def _describe(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"int of about {int(value.bit_length() * 0.30103) + 1} digits"
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _mapping(node: Any, where: _Where) -> Mapping[str, Any]:
    if not isinstance(node, Mapping):
        raise where.error("a mapping", node)
    return node


def _check_keys(
    node: Mapping[str, Any], where: _Where, required: Sequence[str], optional: Sequence[str]
) -> None:
    allowed = set(required) | set(optional)
    for key in node:
        if key not in allowed:
            raise SchemaError(
                f"{where.child(str(key)).origin}: {where.child(str(key)).path}: unknown key; "
                f"expected one of {', '.join(sorted(allowed))}",
                key_path=where.child(str(key)).path,
            )
    for key in required:
        if key not in node:
            raise SchemaError(
                f"{where.origin}: {where.child(key).path}: missing required key"
                + (f" (in {where.path})" if where.path else ""),
                key_path=where.child(key).path,
            )


def _str(node: Any, where: _Where) -> str:
    if not isinstance(node, str) or not node:
        raise where.error("a non-empty string", node)
    return node


def _float(
    node: Any,
    where: _Where,
    *,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    limit: float = MAX_ABS_VALUE,
) -> float:
    """A finite number with ``|value| <= limit`` (and the given bounds)."""
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise where.error("a number", node)
    try:
        value = float(node)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):
        raise where.error("a finite number", node)
    if positive and value <= 0:
        raise where.error("a positive number", node)
    if minimum is not None and value < minimum:
        raise where.error(f"a number >= {minimum:g}", node)
    if maximum is not None and value > maximum:
        raise where.error(f"a number <= {maximum:g}", node)
    if abs(value) > limit:
        raise where.error(f"a number of magnitude at most {limit:g}", node)
    return value


def _int(node: Any, where: _Where, *, positive: bool = False, maximum: int = 2**31 - 1) -> int:
    """An integer, at most ``maximum`` (no huge integers reach the stages)."""
    if isinstance(node, bool) or not isinstance(node, int):
        raise where.error("an integer", node)
    if positive and node <= 0:
        raise where.error("a positive integer", node)
    if node > maximum or node < -maximum:
        raise where.error(f"an integer of magnitude at most {maximum}", node)
    return node


def _floats(node: Any, where: _Where, n: int | None = None) -> list[float]:
    if isinstance(node, Mapping) and "data" in node:  # ROS {rows, cols, data}
        node = node["data"]
        where = where.child("data")
    if not isinstance(node, list | tuple):
        raise where.error(f"a list of {n} numbers" if n else "a list of numbers", node)
    if n is not None and len(node) != n:
        raise where.error(f"a list of {n} numbers", node)
    return [_float(v, where.child(i)) for i, v in enumerate(node)]


def _matrix3(node: Any, where: _Where) -> npt.NDArray[np.float64]:
    """A 3x3 matrix: nested [[...],[...],[...]], flat list of 9, or ROS {rows, cols, data}."""
    if isinstance(node, Mapping):
        m = _mapping(node, where)
        _check_keys(m, where, ["data"], ["rows", "cols"])
        if m.get("rows", 3) != 3 or m.get("cols", 3) != 3:
            raise where.error("a 3x3 matrix (rows: 3, cols: 3)", dict(m))
        node = m["data"]
        where = where.child("data")
    if not isinstance(node, list | tuple):
        raise where.error("a 3x3 matrix", node)
    if len(node) == 9 and all(not isinstance(v, list | tuple) for v in node):
        values = _floats(node, where, 9)
        return np.array(values, dtype=np.float64).reshape(3, 3)
    if len(node) != 3:
        raise where.error(f"a 3x3 matrix, got {len(node)} rows", None, show_got=False)
    rows = []
    for i, row in enumerate(node):
        if not isinstance(row, list | tuple) or len(row) != 3:
            raise where.child(i).error("a row of 3 numbers (3x3 matrix)", row)
        rows.append(_floats(row, where.child(i), 3))
    return np.array(rows, dtype=np.float64)


def _enum(enum_type: type[StrEnum], node: Any, where: _Where) -> Any:
    values = [e.value for e in enum_type]
    if not isinstance(node, str) or node not in values:
        raise where.error(f"one of {', '.join(values)}", node)
    return enum_type(node)


def _pose(node: Any, where: _Where) -> Pose:
    from scipy.spatial.transform import Rotation

    m = _mapping(node, where)
    _check_keys(m, where, ["t_m"], ["rpy_deg", "rpy_rad", "quat_xyzw"])
    t = _floats(m["t_m"], where.child("t_m"), 3)
    given = [k for k in ("rpy_deg", "rpy_rad", "quat_xyzw") if k in m]
    if len(given) != 1:
        raise SchemaError(
            f"{where.origin}: {where.path}: expected exactly one of rpy_deg, rpy_rad, quat_xyzw, "
            f"got {', '.join(given) or 'none'}",
            key_path=where.path,
        )
    key = given[0]
    if key == "quat_xyzw":
        q = np.array(_floats(m[key], where.child(key), 4))
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-6:
            raise where.child(key).error(f"a unit quaternion (norm {norm:.6g})", m[key])
        if abs(norm - 1.0) > 1e-12:
            q = q / norm
    else:
        angles = _floats(m[key], where.child(key), 3)
        q = Rotation.from_euler("xyz", angles, degrees=(key == "rpy_deg")).as_quat()
    return Pose(
        t_m=(t[0], t[1], t[2]), quat_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    )


def _source(node: Any, where: _Where) -> SourceSpec:
    m = _mapping(node, where)
    if "type" not in m:
        raise SchemaError(
            f"{where.origin}: {where.child('type').path}: missing required key",
            key_path=where.child("type").path,
        )
    stype = _enum(SourceType, m["type"], where.child("type"))
    spec = _SOURCE_KEYS[stype]
    _check_keys(
        m,
        where,
        ["type", *[k for k, (req, _) in spec.items() if req]],
        [k for k, (req, _) in spec.items() if not req],
    )
    options: dict[str, Any] = {}
    for key, (_, types) in spec.items():
        if key in m:
            value = m[key]
            if isinstance(value, bool) or not isinstance(value, types):
                raise where.child(key).error(" or ".join(t.__name__ for t in types), value)
            if isinstance(value, int) and key.endswith("_ns") and abs(value) > MAX_ABS_STAMP_NS:
                raise where.child(key).error(
                    f"nanoseconds of magnitude at most {MAX_ABS_STAMP_NS}", value
                )
            options[key] = value
    return SourceSpec(type=stype, options=options)


_SENSOR_REQUIRED = ["name", "modality"]
_SENSOR_OPTIONAL = [
    "resolution",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "camera_info_file",
    "frame_id",
    "frame_rate_hz",
    "topics",
    "working_range_m",
    "ref_from_sensor",
    "source",
    "lidar",
    "detect",
]

_CAMERA_ONLY_KEYS = (
    "resolution",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "camera_info_file",
    "working_range_m",
)


def _camera_file(path: Path, where: _Where) -> dict[str, Any]:
    """Read a ROS ``camera_info`` YAML or an OpenCV FileStorage YAML into rig keys.

    The file must be a regular file of at most ``MAX_RIG_FILE_BYTES``; errors name
    the file and the problem, never its content.
    """
    from ballcal.schemas.safeio import read_regular_file

    raw = read_regular_file(path, "camera file", MAX_RIG_FILE_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SchemaError(f"{path}: not a camera YAML file (not UTF-8 text)") from exc
    if text.lstrip().startswith("%YAML:1.0") or "!!opencv-matrix" in text:
        import cv2

        try:
            fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        except cv2.error as exc:
            raise SchemaError(f"{path}: not a valid OpenCV camera YAML file") from exc
        try:
            k = fs.getNode("camera_matrix").mat()
            d = fs.getNode("distortion_coefficients").mat()
            w = int(fs.getNode("image_width").real())
            h = int(fs.getNode("image_height").real())
            model_node = fs.getNode("distortion_model")
            model = model_node.string() if not model_node.empty() else "plumb_bob"
        except (cv2.error, ValueError, OverflowError) as exc:
            raise SchemaError(f"{path}: not a valid OpenCV camera YAML file") from exc
        finally:
            fs.release()
        if k is None or d is None:
            raise SchemaError(
                f"{path}: expected OpenCV keys camera_matrix and distortion_coefficients"
            )
        return {
            "resolution": [w, h],
            "camera_matrix": k.astype(float).tolist(),
            "distortion_model": model,
            "distortion_coefficients": d.astype(float).ravel().tolist(),
        }
    data = _load_yaml(text, str(path))
    if not isinstance(data, Mapping):
        raise SchemaError(
            f"{path}: not a camera YAML file (expected a ROS camera_info mapping with "
            "image_width, image_height, camera_matrix, distortion_coefficients)"
        )
    cam = data
    for key in ("image_width", "image_height", "camera_matrix", "distortion_coefficients"):
        if key not in cam:
            raise SchemaError(f"{path}: {key}: missing required key (ROS camera_info YAML)")
    return {
        "resolution": [cam["image_width"], cam["image_height"]],
        "camera_matrix": cam["camera_matrix"],
        "distortion_model": cam.get("distortion_model", "plumb_bob"),
        "distortion_coefficients": cam["distortion_coefficients"],
    }


def _sensor(node: Any, where: _Where, base_dir: Path | None, files_allowed: bool) -> SensorSpec:
    m = dict(_mapping(node, where))
    _check_keys(m, where, _SENSOR_REQUIRED, _SENSOR_OPTIONAL)
    name = _str(m["name"], where.child("name"))
    if "/" in name or " " in name:
        raise where.child("name").error("a name without '/' or spaces", name)
    modality = _enum(Modality, m["modality"], where.child("modality"))
    if modality.is_lidar:
        return _lidar_sensor(m, where, name, modality)
    if "lidar" in m:
        raise where.child("lidar").error(
            f"no lidar block for a {modality.value} camera (only lidar3d and lidar2d "
            "sensors have one)",
            None,
            show_got=False,
        )
    if "camera_info_file" in m:
        cam_where = where.child("camera_info_file")
        if not files_allowed:
            raise cam_where.error(
                "no camera_info_file in a rig embedded in a log (a log carries its "
                "intrinsics inline; ballcal reads no file a log names)",
                None,
                show_got=False,
            )
        cam_path = Path(_str(m["camera_info_file"], cam_where))
        if not cam_path.is_absolute() and base_dir is not None:
            cam_path = base_dir / cam_path
        clash = [k for k in ("resolution", "camera_matrix", "distortion_coefficients") if k in m]
        if clash:
            raise cam_where.error(
                "either camera_info_file or inline intrinsics, not both "
                f"({', '.join(clash)} given)",
                None,
                show_got=False,
            )
        try:
            m.update(_camera_file(cam_path, cam_where))
        except SchemaError as exc:
            raise SchemaError(
                f"{cam_where.origin}: {cam_where.path}: {exc}", key_path=cam_where.path
            ) from exc
    if modality.is_camera:
        for key in ("resolution", "camera_matrix"):
            if key not in m:
                raise SchemaError(
                    f"{where.origin}: {where.child(key).path}: missing required key "
                    f"(a {modality.value} camera needs resolution and camera_matrix, "
                    "inline or via camera_info_file)",
                    key_path=where.child(key).path,
                )
    res_where = where.child("resolution")
    res = m.get("resolution", [1, 1])
    if not isinstance(res, list | tuple) or len(res) != 2:
        raise res_where.error("[width, height] in pixels", res)
    width = _int(res[0], res_where.child(0), positive=True, maximum=MAX_RESOLUTION_PX)
    height = _int(res[1], res_where.child(1), positive=True, maximum=MAX_RESOLUTION_PX)
    k = _matrix3(m.get("camera_matrix", np.eye(3).tolist()), where.child("camera_matrix"))
    k_where = where.child("camera_matrix")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise k_where.error("positive focal lengths fx, fy", k.tolist())
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or abs(k[1, 0]) > 0 or abs(k[2, 0]) > 0:
        raise k_where.error("an upper-triangular K with last row [0, 0, 1]", k.tolist())
    if modality.is_camera:
        if not (k[0, 0] >= 1.0 and k[1, 1] >= 1.0):
            raise k_where.error("focal lengths fx, fy of at least 1 pixel", k.tolist())
        if not (0.0 <= k[0, 2] <= width and 0.0 <= k[1, 2] <= height):
            raise k_where.error(
                f"a principal point (cx, cy) inside the {width}x{height} image",
                [float(k[0, 2]), float(k[1, 2])],
            )
    model = _enum(
        DistortionModel, m.get("distortion_model", "none"), where.child("distortion_model")
    )
    dist = np.array(
        _floats(m.get("distortion_coefficients", []), where.child("distortion_coefficients")),
        dtype=np.float64,
    )
    if dist.size not in model.n_coefficients:
        counts = " or ".join(str(c) for c in model.n_coefficients)
        raise where.child("distortion_coefficients").error(
            f"{counts} coefficients for distortion_model {model.value}", dist.tolist()
        )
    if model is DistortionModel.PLUMB_BOB and dist.size == 4:
        dist = np.append(dist, 0.0)
    if model is DistortionModel.NONE:
        dist = np.zeros(0)
    frame_id = _str(m.get("frame_id", name), where.child("frame_id"))
    rate = _float(
        m.get("frame_rate_hz", 30.0),
        where.child("frame_rate_hz"),
        positive=True,
        maximum=MAX_FRAME_RATE_HZ,
    )
    default_image = depth_topic(name) if modality is Modality.DEPTH else image_topic(name)
    topics_node = _mapping(m.get("topics", {}), where.child("topics"))
    rgbd = modality is Modality.RGBD
    _check_keys(
        topics_node,
        where.child("topics"),
        [],
        ["image", "camera_info", "ball", *(["depth"] if rgbd else [])],
    )
    topics = SensorTopics(
        image=_str(topics_node.get("image", default_image), where.child("topics").child("image")),
        camera_info=_str(
            topics_node.get("camera_info", camera_info_topic(name)),
            where.child("topics").child("camera_info"),
        ),
        ball=_str(topics_node.get("ball", ball_topic(name)), where.child("topics").child("ball")),
        depth=(
            _str(topics_node.get("depth", depth_topic(name)), where.child("topics").child("depth"))
            if rgbd
            else None
        ),
    )
    wr_where = where.child("working_range_m")
    wr = _floats(m.get("working_range_m", [0.3, 8.0]), wr_where, 2)
    if not 0 < wr[0] < wr[1]:
        raise wr_where.error("[min, max] with 0 < min < max (metres)", wr)
    pose = (
        _pose(m["ref_from_sensor"], where.child("ref_from_sensor"))
        if "ref_from_sensor" in m
        else None
    )
    source = _source(m["source"], where.child("source")) if "source" in m else None
    if rgbd and source is not None and source.type is not SourceType.SIM:
        raise (
            where.child("source")
            .child("type")
            .error(
                "sim for an rgbd sensor (its two streams are rendered together; a real "
                "RGB-D camera's logs come from a ROS 2 bag import or a capture log)",
                source.type.value,
            )
        )
    return SensorSpec(
        name=name,
        modality=modality,
        width_px=width,
        height_px=height,
        camera_matrix=k,
        distortion_model=model,
        distortion_coefficients=dist,
        frame_id=frame_id,
        frame_rate_hz=rate,
        topics=topics,
        working_range_m=(wr[0], wr[1]),
        ref_from_sensor=pose,
        source=source,
        detect=_detect_block(m["detect"], where.child("detect")) if "detect" in m else {},
    )


def _plain(node: Any, where: _Where) -> Any:
    """``node`` (YAML) as plain data: mappings with string keys, lists and scalars."""
    if isinstance(node, Mapping):
        out: dict[str, Any] = {}
        for k, v in node.items():
            if not isinstance(k, str):
                raise where.error("a mapping with string keys", k)
            out[k] = _plain(v, where.child(k))
        return out
    if isinstance(node, list):
        return [_plain(v, where.child(i)) for i, v in enumerate(node)]
    if node is None or isinstance(node, bool | int | float | str):
        return node
    raise where.error("a number, true/false, a list or a mapping", node)


def _detect_block(node: Any, where: _Where) -> dict[str, Any]:
    """A camera's ``detect:`` block: a mapping of detection option names to values. Its
    names and values are checked against ``DetectConfig`` by the detector
    (``ballcal.detect.sensor_config``; ``check-rig`` runs that check too), since the rig
    schema does not depend on the detector."""
    out = _plain(_mapping(node, where), where)
    return dict(out)


_LIDAR3D_KEYS = (
    ["beams"],
    [
        "vertical_fov_deg",
        "vertical_angles_deg",
        "columns",
        "horizontal_resolution_deg",
        "range_noise_m",
        "range_m",
        "dropout",
        "beam_divergence_mrad",
        "mixed_pixels",
    ],
)
_LIDAR2D_KEYS = (
    ["angle_range_deg", "angular_resolution_deg"],
    ["range_noise_m", "range_m", "dropout", "beam_divergence_mrad", "mixed_pixels"],
)


def _lidar_spec(node: Any, where: _Where, modality: Modality) -> LidarSpec:
    """Validate a sensor's ``lidar`` block (see :class:`LidarSpec` and ``schemas/README.md``)."""
    m = _mapping(node, where)
    required, optional = _LIDAR3D_KEYS if modality is Modality.LIDAR3D else _LIDAR2D_KEYS
    _check_keys(m, where, required, optional)
    noise = _float(
        m.get("range_noise_m", 0.01), where.child("range_noise_m"), minimum=0.0, maximum=1.0
    )
    rw = where.child("range_m")
    rng = _floats(m.get("range_m", [0.3, 100.0]), rw, 2)
    if not 0 < rng[0] < rng[1] <= MAX_LIDAR_RANGE_M:
        raise rw.error(f"[min, max] with 0 < min < max <= {MAX_LIDAR_RANGE_M:g} (metres)", rng)
    dropout = _float(m.get("dropout", 0.0), where.child("dropout"), minimum=0.0, maximum=0.9)
    div = _float(
        m.get("beam_divergence_mrad", 3.0),
        where.child("beam_divergence_mrad"),
        minimum=0.0,
        maximum=100.0,
    )
    mixed = _float(
        m.get("mixed_pixels", 0.5), where.child("mixed_pixels"), minimum=0.0, maximum=1.0
    )
    if modality is Modality.LIDAR3D:
        beams = _int(m["beams"], where.child("beams"), positive=True, maximum=MAX_LIDAR_BEAMS)
        given = [k for k in ("vertical_fov_deg", "vertical_angles_deg") if k in m]
        if len(given) != 1:
            raise SchemaError(
                f"{where.origin}: {where.path}: expected exactly one of vertical_fov_deg, "
                f"vertical_angles_deg, got {', '.join(given) or 'none'}"
            )
        if given[0] == "vertical_fov_deg":
            fw = where.child("vertical_fov_deg")
            fov = _floats(m["vertical_fov_deg"], fw, 2)
            if not -90.0 <= fov[0] < fov[1] <= 90.0:
                raise fw.error(
                    "[lowest, highest] beam elevation, -90 <= lowest < highest <= 90", fov
                )
            elev = (
                [float(v) for v in np.linspace(fov[0], fov[1], beams)]
                if beams > 1
                else [0.5 * (fov[0] + fov[1])]
            )
        else:
            aw = where.child("vertical_angles_deg")
            elev = _floats(m["vertical_angles_deg"], aw)
            if len(elev) != beams:
                raise aw.error(f"one elevation per beam ({beams})", elev)
            if any(not -90.0 <= e <= 90.0 for e in elev) or len(set(elev)) != len(elev):
                raise aw.error("distinct elevations between -90 and 90 degrees", elev)
        given = [k for k in ("columns", "horizontal_resolution_deg") if k in m]
        if len(given) != 1:
            raise SchemaError(
                f"{where.origin}: {where.path}: expected exactly one of columns, "
                f"horizontal_resolution_deg, got {', '.join(given) or 'none'}"
            )
        if given[0] == "columns":
            cols = _int(
                m["columns"], where.child("columns"), positive=True, maximum=MAX_LIDAR_COLUMNS
            )
        else:
            hw = where.child("horizontal_resolution_deg")
            res = _float(m["horizontal_resolution_deg"], hw, positive=True, maximum=90.0)
            cols = round(360.0 / res)
            if abs(cols * res - 360.0) > 1e-6 * 360.0 or cols > MAX_LIDAR_COLUMNS:
                raise hw.error(
                    f"a resolution dividing 360 degrees into at most {MAX_LIDAR_COLUMNS} columns",
                    res,
                )
        if cols < 16:
            raise where.child(given[0]).error("at least 16 columns per sweep", m[given[0]])
        return LidarSpec(
            elevations_deg=tuple(elev),
            azimuth_start_deg=-180.0,
            azimuth_step_deg=360.0 / cols,
            columns=cols,
            range_noise_m=noise,
            min_range_m=rng[0],
            max_range_m=rng[1],
            dropout=dropout,
            beam_divergence_mrad=div,
            mixed_pixels=mixed,
        )
    aw = where.child("angle_range_deg")
    ang = _floats(m["angle_range_deg"], aw, 2)
    if not -180.0 <= ang[0] < ang[1] <= 180.0:
        raise aw.error("[first, last] scan angle, -180 <= first < last <= 180", ang)
    rw2 = where.child("angular_resolution_deg")
    res = _float(m["angular_resolution_deg"], rw2, positive=True, maximum=90.0)
    count = math.floor((ang[1] - ang[0]) / res + 1e-9) + 1
    if not 16 <= count <= MAX_LIDAR_COLUMNS:
        raise rw2.error(
            f"between 16 and {MAX_LIDAR_COLUMNS} samples over angle_range_deg "
            f"({count} at this resolution)",
            res,
        )
    return LidarSpec(
        elevations_deg=(0.0,),
        azimuth_start_deg=ang[0],
        azimuth_step_deg=res,
        columns=count,
        range_noise_m=noise,
        min_range_m=rng[0],
        max_range_m=rng[1],
        dropout=dropout,
        beam_divergence_mrad=div,
        mixed_pixels=mixed,
    )


def _lidar_sensor(m: Mapping[str, Any], where: _Where, name: str, modality: Modality) -> SensorSpec:
    """A ``lidar3d``/``lidar2d`` sensor: no intrinsics, a ``lidar`` block instead."""
    if "detect" in m:
        raise where.child("detect").error(
            f"no detect block for a {modality.value} sensor (the detect options are the "
            "cameras' image detector's)",
            None,
            show_got=False,
        )
    for key in _CAMERA_ONLY_KEYS:
        if key in m:
            raise where.child(key).error(
                f"no {key} for a {modality.value} sensor (its range is lidar.range_m; "
                "intrinsics are for cameras)",
                None,
                show_got=False,
            )
    if "lidar" not in m:
        raise SchemaError(
            f"{where.origin}: {where.child('lidar').path}: missing required key "
            f"(a {modality.value} sensor needs its scan pattern)"
        )
    spec = _lidar_spec(m["lidar"], where.child("lidar"), modality)
    frame_id = _str(m.get("frame_id", name), where.child("frame_id"))
    rate = _float(
        m.get("frame_rate_hz", 10.0),
        where.child("frame_rate_hz"),
        positive=True,
        maximum=MAX_FRAME_RATE_HZ,
    )
    data_key = "points" if modality is Modality.LIDAR3D else "scan"
    default_data = points_topic(name) if modality is Modality.LIDAR3D else scan_topic(name)
    tw = where.child("topics")
    topics_node = _mapping(m.get("topics", {}), tw)
    _check_keys(topics_node, tw, [], [data_key, "ball"])
    topics = SensorTopics(
        image=_str(topics_node.get(data_key, default_data), tw.child(data_key)),
        camera_info=camera_info_topic(name),
        ball=_str(topics_node.get("ball", ball_topic(name)), tw.child("ball")),
    )
    pose = (
        _pose(m["ref_from_sensor"], where.child("ref_from_sensor"))
        if "ref_from_sensor" in m
        else None
    )
    source = _source(m["source"], where.child("source")) if "source" in m else None
    if source is not None and source.type is not SourceType.SIM:
        raise (
            where.child("source")
            .child("type")
            .error(
                f"sim for a {modality.value} sensor (LiDAR logs come from the simulator or a "
                "ROS 2 bag import)",
                source.type.value,
            )
        )
    return SensorSpec(
        name=name,
        modality=modality,
        width_px=1,
        height_px=1,
        camera_matrix=np.eye(3),
        distortion_model=DistortionModel.NONE,
        distortion_coefficients=np.zeros(0),
        frame_id=frame_id,
        frame_rate_hz=rate,
        topics=topics,
        working_range_m=(spec.min_range_m, spec.max_range_m),
        ref_from_sensor=pose,
        source=source,
        lidar=spec,
    )


def rig_from_dict(
    data: Any,
    origin: str = "<rig>",
    base_dir: Path | None = None,
    *,
    files_allowed: bool = True,
) -> Rig:
    """Validate a parsed rig document (the result of ``yaml.safe_load``) into a ``Rig``.

    ``origin`` names the file in error messages; ``base_dir`` resolves relative
    ``camera_info_file`` paths. ``files_allowed=False`` (a rig embedded in a log)
    refuses ``camera_info_file``, so such a rig never makes ballcal read a file.
    """
    where = _Where(origin)
    m = _mapping(data, where)
    _check_keys(m, where, ["reference", "ball", "sensors"], ["name"])
    name = _str(m.get("name", Path(origin).stem), where.child("name"))
    ball_where = where.child("ball")
    ball_node = _mapping(m["ball"], ball_where)
    _check_keys(ball_node, ball_where, ["radius_m"], ["colour_hint_rgb"])
    radius = _float(
        ball_node["radius_m"],
        ball_where.child("radius_m"),
        positive=True,
        minimum=MIN_BALL_RADIUS_M,
        maximum=MAX_BALL_RADIUS_M,
    )
    hint: tuple[int, int, int] | None = None
    if "colour_hint_rgb" in ball_node:
        hw = ball_where.child("colour_hint_rgb")
        raw = ball_node["colour_hint_rgb"]
        if not isinstance(raw, list | tuple) or len(raw) != 3:
            raise hw.error("[r, g, b] with values 0-255", raw)
        vals = [_int(v, hw.child(i)) for i, v in enumerate(raw)]
        if any(not 0 <= v <= 255 for v in vals):
            raise hw.error("[r, g, b] with values 0-255", raw)
        hint = (vals[0], vals[1], vals[2])
    sensors_where = where.child("sensors")
    nodes = m["sensors"]
    if not isinstance(nodes, list) or not nodes:
        raise sensors_where.error("a non-empty list of sensors", nodes)
    sensors = tuple(
        _sensor(n, sensors_where.child(i), base_dir, files_allowed) for i, n in enumerate(nodes)
    )
    seen: set[str] = set()
    frames: set[str] = set()
    topic_owner: dict[str, str] = {}
    for i, s in enumerate(sensors):
        if s.name in seen:
            raise sensors_where.child(i).child("name").error("a unique sensor name", s.name)
        if s.frame_id in frames:
            raise sensors_where.child(i).child("frame_id").error("a unique frame id", s.frame_id)
        seen.add(s.name)
        frames.add(s.frame_id)
        topics_where = sensors_where.child(i).child("topics")
        own = {
            "an image": s.topics.image,
            "a camera_info": s.topics.camera_info,
            "a ball": s.topics.ball,
            "a ball annotations": annotations_topic(s.name),
            **({"a depth": s.topics.depth} if s.topics.depth is not None else {}),
        }
        for role, topic in own.items():
            if topic in _RESERVED_TOPICS:
                raise topics_where.error(
                    f"{role} topic other than the reserved {topic}", topic, show_got=False
                )
            if topic in topic_owner:
                raise topics_where.error(
                    f"{role} topic of its own ({topic} is already {topic_owner[topic]})",
                    topic,
                    show_got=False,
                )
            topic_owner[topic] = f"the topic of sensor {s.name!r}"
    for i, s in enumerate(sensors):
        if s.modality.is_camera and s.working_range_m[0] <= radius:
            raise (
                sensors_where.child(i)
                .child("working_range_m")
                .error(
                    f"a near limit larger than the ball radius ({radius:g} m): the ball's "
                    "centre cannot be nearer to the camera than its radius",
                    list(s.working_range_m),
                )
            )
    reference = _str(m["reference"], where.child("reference"))
    if reference not in seen:
        raise where.child("reference").error(
            f"the name of a sensor of this rig ({', '.join(s.name for s in sensors)})", reference
        )
    if not next(s for s in sensors if s.name == reference).modality.is_camera:
        raise where.child("reference").error(
            "a camera sensor (the simulator plans the ball's path in the reference camera's "
            "view; a LiDAR cannot be the reference)",
            reference,
        )
    ref_pose = next(s.ref_from_sensor for s in sensors if s.name == reference)
    if ref_pose is not None and not np.allclose(ref_pose.matrix, np.eye(4), atol=1e-9):
        i = next(i for i, s in enumerate(sensors) if s.name == reference)
        raise (
            sensors_where.child(i)
            .child("ref_from_sensor")
            .error(
                "the identity for the reference sensor (t_m [0, 0, 0], no rotation): every pose "
                "is expressed in the reference sensor's frame",
                {"t_m": list(ref_pose.t_m), "rpy_deg": [round(v, 6) for v in ref_pose.rpy_deg]},
            )
        )
    return Rig(
        name=name,
        reference=reference,
        ball=BallSpec(radius_m=radius, colour_hint_rgb=hint),
        sensors=sensors,
        origin=origin,
    )


class _RigLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses aliases (``*name``, merge keys) and deep nesting.

    Aliases are what an alias bomb ("billion laughs") expands; a rig never needs
    them. Nesting deeper than ``MAX_YAML_DEPTH`` is refused before recursion runs out.
    """

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.get_event()  # type: ignore[no-untyped-call]
            raise yaml.composer.ComposerError(
                None,
                None,
                f"found alias *{event.anchor}; aliases are not allowed",
                event.start_mark,
            )
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"nested more than {MAX_YAML_DEPTH} levels deep",
                    self.peek_event().start_mark,  # type: ignore[no-untyped-call]
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _load_yaml(text: str, origin: str) -> Any:
    """Parse YAML with :class:`_RigLoader`; a one-line ``SchemaError`` without file content."""
    try:
        return yaml.load(text, Loader=_RigLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = exc.problem or exc.context or "syntax error"
        raise SchemaError(f"{origin}: not valid YAML: {problem}{where}") from exc
    except yaml.YAMLError as exc:
        raise SchemaError(f"{origin}: not valid YAML: {type(exc).__name__}") from exc
    except (ValueError, OverflowError, RecursionError) as exc:  # e.g. a 5,000-digit integer
        reason = str(exc).split(":")[0]
        raise SchemaError(f"{origin}: not valid YAML: a value cannot be read ({reason})") from exc


def parse_rig(
    text: str,
    origin: str = "<string>",
    base_dir: Path | None = None,
    *,
    files_allowed: bool = True,
) -> Rig:
    """Parse and validate rig YAML text (aliases refused, see :class:`_RigLoader`)."""
    data = _load_yaml(text, origin)
    return rig_from_dict(data, origin=origin, base_dir=base_dir, files_allowed=files_allowed)


def load_rig(path: str | Path) -> Rig:
    """Load and validate a rig YAML file; ``SchemaError`` naming the file on any problem.

    Only a regular file of at most ``MAX_RIG_FILE_BYTES`` is read (a device, FIFO or
    directory is refused without blocking). Relative ``camera_info_file`` paths are
    resolved against the rig file's folder.
    """
    from ballcal.schemas.safeio import read_regular_file

    p = Path(path)
    raw = read_regular_file(p, "rig file", MAX_RIG_FILE_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SchemaError(f"{p}: not a rig YAML file (not UTF-8 text)") from exc
    return parse_rig(text, origin=str(p), base_dir=p.parent)


# --------------------------------------------------------------------------- writing


def _pose_to_dict(pose: Pose) -> dict[str, Any]:
    return {"t_m": list(pose.t_m), "quat_xyzw": list(pose.quat_xyzw)}


def sensor_to_dict(s: SensorSpec) -> dict[str, Any]:
    """The rig-YAML mapping of one sensor (inverse of parsing; intrinsics inline)."""
    if s.lidar is not None:
        return _lidar_to_dict(s, s.lidar)
    out: dict[str, Any] = {
        "name": s.name,
        "modality": s.modality.value,
        "resolution": [s.width_px, s.height_px],
        "camera_matrix": s.camera_matrix.tolist(),
        "distortion_model": s.distortion_model.value,
        "distortion_coefficients": s.distortion_coefficients.tolist(),
        "frame_id": s.frame_id,
        "frame_rate_hz": s.frame_rate_hz,
        "topics": {
            "image": s.topics.image,
            "camera_info": s.topics.camera_info,
            "ball": s.topics.ball,
            **({"depth": s.topics.depth} if s.topics.depth is not None else {}),
        },
        "working_range_m": list(s.working_range_m),
    }
    if s.ref_from_sensor is not None:
        out["ref_from_sensor"] = _pose_to_dict(s.ref_from_sensor)
    if s.source is not None:
        out["source"] = {"type": s.source.type.value, **dict(s.source.options)}
    if s.detect:
        out["detect"] = copy.deepcopy(dict(s.detect))
    return out


def _lidar_to_dict(s: SensorSpec, lid: LidarSpec) -> dict[str, Any]:
    block: dict[str, Any] = {}
    if s.modality is Modality.LIDAR3D:
        block["beams"] = lid.beams
        block["vertical_angles_deg"] = list(lid.elevations_deg)
        block["columns"] = lid.columns
    else:
        block["angle_range_deg"] = [
            lid.azimuth_start_deg,
            lid.azimuth_start_deg + lid.azimuth_step_deg * (lid.columns - 1),
        ]
        block["angular_resolution_deg"] = lid.azimuth_step_deg
    block.update(
        range_noise_m=lid.range_noise_m,
        range_m=[lid.min_range_m, lid.max_range_m],
        dropout=lid.dropout,
        beam_divergence_mrad=lid.beam_divergence_mrad,
        mixed_pixels=lid.mixed_pixels,
    )
    data_key = "points" if s.modality is Modality.LIDAR3D else "scan"
    out: dict[str, Any] = {
        "name": s.name,
        "modality": s.modality.value,
        "frame_id": s.frame_id,
        "frame_rate_hz": s.frame_rate_hz,
        "topics": {data_key: s.topics.image, "ball": s.topics.ball},
        "lidar": block,
    }
    if s.ref_from_sensor is not None:
        out["ref_from_sensor"] = _pose_to_dict(s.ref_from_sensor)
    if s.source is not None:
        out["source"] = {"type": s.source.type.value, **dict(s.source.options)}
    return out


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    """The rig-YAML mapping of a rig; ``rig_from_dict(rig_to_dict(r)) == r``."""
    ball: dict[str, Any] = {"radius_m": rig.ball.radius_m}
    if rig.ball.colour_hint_rgb is not None:
        ball["colour_hint_rgb"] = list(rig.ball.colour_hint_rgb)
    return {
        "name": rig.name,
        "reference": rig.reference,
        "ball": ball,
        "sensors": [sensor_to_dict(s) for s in rig.sensors],
    }


def dump_rig(rig: Rig) -> str:
    """Rig YAML text (``parse_rig(dump_rig(r)) == r``); stored inside every log."""
    import yaml

    return yaml.safe_dump(rig_to_dict(rig), sort_keys=False, default_flow_style=None)
