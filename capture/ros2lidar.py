"""ROS 2 LiDAR messages to and from ballcal's log messages.

Reading: ``sensor_msgs/msg/PointCloud2`` (any field layout with float ``x y z``, either
byte order, organised or not, row padding) becomes ballcal's ``foxglove.PointCloud``
(:data:`schemas.messages.POINT_CLOUD_DTYPE`), and ``sensor_msgs/msg/LaserScan`` a
``foxglove.LaserScan``:

* points with a non-finite coordinate, or at the origin (how Ouster and others mark
  "no return" in organised clouds), are dropped;
* the beam index from a ``ring`` or ``channel`` field, else the rig beam whose elevation
  is nearest the point's;
* the point time from the first of :data:`TIME_FIELDS` the cloud has: integer fields in
  nanoseconds, float fields in seconds (Velodyne's ``time``, Hesai's ``timestamp``),
  either relative to the header stamp or absolute (values above :data:`ABSOLUTE_NS`);
  the sweep's stamp is the header stamp, moved to the earliest point when points are
  stamped before it (drivers that stamp a sweep at its end);
* a scan's ranges outside ``[range_min, range_max]`` or not finite are "no return"
  (NaN); its sample count must be the rig's (``lidar.angle_range_deg`` and
  ``angular_resolution_deg`` give it).

Writing: a ballcal ``foxglove.PointCloud`` becomes a ``PointCloud2`` with the same bytes
(fields ``x y z intensity`` float32, ``ring`` uint16, ``t_ns`` uint32, 24-byte points),
a ``foxglove.LaserScan`` a ``LaserScan`` with the rig's timing (``time_increment``,
``scan_time``) and range limits, ``+inf`` where there was no return (REP 117).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.errors import CaptureError
from ballcal.schemas.rig import LidarSpec, Modality, SensorSpec

POINT_CLOUD2_TYPE = "sensor_msgs/msg/PointCloud2"
LASER_SCAN_TYPE = "sensor_msgs/msg/LaserScan"
LIDAR_TYPES = {Modality.LIDAR3D: POINT_CLOUD2_TYPE, Modality.LIDAR2D: LASER_SCAN_TYPE}
"""The bag message type each LiDAR modality is read from."""

TIME_FIELDS = ("t_ns", "t", "offset_time", "time", "timestamp", "time_stamp")
"""Per-point time fields tried, in order (ballcal/Ouster/Livox ns, Velodyne/Hesai s)."""

RING_FIELDS = ("ring", "channel")
"""Beam index fields tried, in order."""

ABSOLUTE_NS = 10**15
"""Point times above this (ns) are absolute (since the epoch), not since the stamp."""

_ROS_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""``sensor_msgs/msg/PointField`` datatypes as numpy codes."""


def candidate_lidar_topics(sensor: SensorSpec) -> list[str]:
    """Bag topics tried, in order, for a LiDAR's sweeps or scans when none is given."""
    n = sensor.name
    if sensor.modality is Modality.LIDAR3D:
        names = [
            sensor.topics.image,
            f"/{n}/points",
            f"/{n}/points_raw",
            f"/{n}/velodyne_points",
            f"/{n}/lidar/points",
            f"/{n}/cloud",
        ]
    else:
        names = [sensor.topics.image, f"/{n}/scan", f"/{n}/scan_raw", f"/{n}/laser_scan"]
    return list(dict.fromkeys(names))


def _lidar(sensor: SensorSpec) -> LidarSpec:
    if sensor.lidar is None or not sensor.modality.is_lidar:
        raise CaptureError(f"sensor {sensor.name}: a {sensor.modality.value} is not a LiDAR")
    return sensor.lidar


@dataclass(frozen=True, eq=False)
class CloudPoints:
    """The points of one ``PointCloud2``: ``xyz_m`` (N, 3) sensor frame; ``intensity``
    (N,); ``ring`` (N,) beam index; ``t_ns`` (N,) since ``stamp_ns``; ``stamp_ns`` the
    sweep's stamp; ``estimated_ring``: the cloud had no ring field; ``has_time``: it had
    a time field."""

    xyz_m: npt.NDArray[np.float64]
    intensity: npt.NDArray[np.float64]
    ring: npt.NDArray[np.int64]
    t_ns: npt.NDArray[np.int64]
    stamp_ns: int
    estimated_ring: bool
    has_time: bool


def _field_dtype(msg: Any, where: str) -> tuple[np.dtype[Any], dict[str, str]]:
    order = ">" if bool(msg.is_bigendian) else "<"
    step = int(msg.point_step)
    names, formats, offsets, codes = [], [], [], {}
    for f in msg.fields:
        code = _ROS_TYPES.get(int(f.datatype))
        name = str(f.name)
        if code is None:
            raise CaptureError(f"{where}: field {name!r} has datatype {f.datatype} (1-8 expected)")
        size = np.dtype(code).itemsize
        if int(f.offset) + size * max(int(f.count), 1) > step:
            raise CaptureError(
                f"{where}: field {name!r} at offset {f.offset} does not fit a {step}-byte point"
            )
        if name in names or not name:
            continue
        names.append(name)
        formats.append(order + code)
        offsets.append(int(f.offset))
        codes[name] = code
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    return dt, codes


def decode_point_cloud2(
    msg: Any, sensor: SensorSpec, stamp_ns: int, where: str, rate_hz: float | None = None
) -> CloudPoints:
    """The points of a ``sensor_msgs/msg/PointCloud2`` (module doc); ``stamp_ns``: its
    header stamp. A ``CaptureError`` naming ``where`` when malformed."""
    spec = _lidar(sensor)
    step = int(msg.point_step)
    h, w = int(msg.height), int(msg.width)
    if step <= 0:
        raise CaptureError(f"{where}: point_step {step}: expected > 0")
    dt, codes = _field_dtype(msg, where)
    missing = [k for k in ("x", "y", "z") if k not in codes]
    if missing or any(codes[k][0] != "f" for k in ("x", "y", "z")):
        raise CaptureError(
            f"{where}: expected float x, y, z fields; the cloud has "
            f"{', '.join(f'{k} ({c})' for k, c in codes.items()) or 'none'}"
        )
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    row = int(msg.row_step) or w * step
    if row < w * step or data.size < row * h:
        raise CaptureError(
            f"{where}: {data.size} data bytes is too short for {h} x {w} points of {step} bytes"
        )
    rows = data[: row * h].reshape(h, row)[:, : w * step]
    arr = np.ascontiguousarray(rows).reshape(-1).view(dt)
    xyz = np.stack([arr[k].astype(np.float64) for k in ("x", "y", "z")], axis=1)
    keep = np.all(np.isfinite(xyz), axis=1) & np.any(xyz != 0.0, axis=1)
    arr, xyz = arr[keep], xyz[keep]
    n = xyz.shape[0]
    intensity = (
        arr["intensity"].astype(np.float64) if "intensity" in codes else np.zeros(n, np.float64)
    )
    ring_name = next((k for k in RING_FIELDS if k in codes), None)
    if ring_name is not None:
        ring = arr[ring_name].astype(np.int64)
        if n and (int(ring.min()) < 0 or int(ring.max()) >= spec.beams):
            raise CaptureError(
                f"{where}: {ring_name} {int(ring.min())}..{int(ring.max())}, "
                f"the rig has {spec.beams} beams"
            )
    else:  # the rig beam of the nearest elevation
        el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
        beams = spec.elevations_rad
        order = np.argsort(beams)
        srt = beams[order]
        pos = np.clip(np.searchsorted(srt, el), 1, max(srt.size - 1, 1))
        if srt.size == 1:
            ring = np.zeros(n, dtype=np.int64)
        else:
            left = srt[pos - 1]
            right = srt[np.minimum(pos, srt.size - 1)]
            nearest = np.where(np.abs(el - left) <= np.abs(el - right), pos - 1, pos)
            ring = order[nearest].astype(np.int64)
    time_name = next((k for k in TIME_FIELDS if k in codes), None)
    t_ns = np.zeros(n, dtype=np.int64)
    stamp = int(stamp_ns)
    if time_name is not None and n:
        raw = arr[time_name]
        if codes[time_name][0] == "f":
            t_f = raw.astype(np.float64) * 1e9
        else:
            t_f = raw.astype(np.float64)
        if float(np.median(np.abs(t_f))) > ABSOLUTE_NS:  # absolute times
            if codes[time_name][0] == "f":
                t_abs = np.round(raw.astype(np.float64) * 1e9).astype(np.int64)
            else:
                t_abs = raw.astype(np.int64)
            first = int(t_abs.min())
            if first < stamp:
                stamp = first
            t_ns = t_abs - stamp
        else:
            rel = np.round(t_f).astype(np.int64)
            first = int(rel.min())
            if first < 0:
                stamp += first
                rel = rel - first
            t_ns = rel
        period_ns = 1e9 / (rate_hz or sensor.frame_rate_hz)
        if int(t_ns.max()) > 4 * period_ns:
            raise CaptureError(
                f"{where}: point times ({time_name}) span {int(t_ns.max()) / 1e9:.3f} s, "
                f"more than four sweeps at {sensor.frame_rate_hz:g} Hz"
            )
    return CloudPoints(
        xyz_m=xyz,
        intensity=intensity,
        ring=ring,
        t_ns=t_ns,
        stamp_ns=stamp,
        estimated_ring=ring_name is None,
        has_time=time_name is not None,
    )


def point_cloud_from_ros(msg: Any, sensor: SensorSpec, stamp_ns: int, where: str) -> Any:
    """A ``PointCloud2`` as ballcal's ``foxglove.PointCloud`` in the sensor's frame id,
    stamped at the sweep's start (see :func:`decode_point_cloud2`)."""
    from ballcal.schemas.messages import point_cloud

    pts = decode_point_cloud2(msg, sensor, stamp_ns, where)
    return point_cloud(
        pts.xyz_m,
        sensor.frame_id,
        pts.stamp_ns,
        intensity=pts.intensity,
        ring=pts.ring,
        t_ns=pts.t_ns,
    )


def scan_angles_warning(msg: Any, sensor: SensorSpec, where: str) -> str | None:
    """A warning when a ``LaserScan``'s angles differ from the rig's scan pattern by more
    than half a step (the rig's pattern times the samples); None when they agree."""
    spec = _lidar(sensor)
    step = np.deg2rad(spec.azimuth_step_deg)
    start = np.deg2rad(spec.azimuth_start_deg)
    off = abs(float(msg.angle_min) - start)
    d_step = abs(float(msg.angle_increment) - step) * max(spec.columns - 1, 1)
    if off > 0.5 * step or d_step > 0.5 * step:
        return (
            f"sensor {sensor.name}: {where}: the scan runs from "
            f"{np.rad2deg(float(msg.angle_min)):.3f} deg in steps of "
            f"{np.rad2deg(float(msg.angle_increment)):.4f} deg, the rig's lidar block from "
            f"{spec.azimuth_start_deg:.3f} deg in steps of {spec.azimuth_step_deg:.4f} deg "
            "(the bag's angles are used; the rig's for the sample times)"
        )
    return None


def laser_scan_from_ros(msg: Any, sensor: SensorSpec, stamp_ns: int, where: str) -> Any:
    """A ``sensor_msgs/msg/LaserScan`` as a ``foxglove.LaserScan`` (module doc)."""
    from ballcal.schemas.messages import laser_scan

    spec = _lidar(sensor)
    ranges = np.asarray(msg.ranges, dtype=np.float64).ravel()
    if ranges.size != spec.columns:
        raise CaptureError(
            f"{where}: {ranges.size} ranges, the rig's scan pattern has {spec.columns} "
            "samples (set lidar.angle_range_deg and angular_resolution_deg to the scanner's "
            f"angle_min {np.rad2deg(float(msg.angle_min)):.3f}, increment "
            f"{np.rad2deg(float(msg.angle_increment)):.4f} deg)"
        )
    lo, hi = float(msg.range_min), float(msg.range_max)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(ranges) & (ranges >= lo) & (ranges <= hi if hi > 0 else True)
    inten = np.asarray(msg.intensities, dtype=np.float64).ravel()
    end = float(msg.angle_min) + float(msg.angle_increment) * (ranges.size - 1)
    return laser_scan(
        np.where(ok, ranges, np.nan),
        sensor.frame_id,
        stamp_ns,
        start_angle_rad=float(msg.angle_min),
        end_angle_rad=end,
        intensities=np.where(ok, inten, 0.0) if inten.size == ranges.size else None,
    )


# --------------------------------------------------------------------------- writing


def point_cloud2_of(store: Any, cloud: Any, header: Any) -> Any:
    """``sensor_msgs/msg/PointCloud2`` of a ``foxglove.PointCloud`` (its bytes and fields:
    one unorganised row)."""
    t = store.types
    field_type = t["sensor_msgs/msg/PointField"]
    fox_to_ros = {1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5, 7: 7, 8: 8}  # foxglove -> ROS datatype
    fields = []
    for f in cloud.fields:
        code = fox_to_ros.get(int(f.type))
        if code is None:
            raise CaptureError(f"point cloud {cloud.frame_id}: field {f.name!r} has no ROS type")
        fields.append(field_type(name=str(f.name), offset=int(f.offset), datatype=code, count=1))
    stride = int(cloud.point_stride)
    data = bytes(cloud.data)
    n = len(data) // stride if stride else 0
    return t[POINT_CLOUD2_TYPE](
        header=header,
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=stride,
        row_step=stride * n,
        data=np.frombuffer(data, dtype=np.uint8),
        is_dense=True,
    )


def laser_scan_ros_of(store: Any, scan: Any, sensor: SensorSpec, header: Any) -> Any:
    """``sensor_msgs/msg/LaserScan`` of a ``foxglove.LaserScan``: its angles and ranges
    (``+inf`` where there was none), the rig's sample timing and range limits."""
    spec = _lidar(sensor)
    ranges = np.asarray(scan.ranges, dtype=np.float32)
    n = ranges.size
    inc = (float(scan.end_angle) - float(scan.start_angle)) / max(n - 1, 1)
    period = 1.0 / sensor.frame_rate_hz
    inten = np.asarray(scan.intensities, dtype=np.float32)
    return store.types[LASER_SCAN_TYPE](
        header=header,
        angle_min=float(scan.start_angle),
        angle_max=float(scan.end_angle),
        angle_increment=inc,
        time_increment=abs(spec.azimuth_step_deg) / 360.0 * period,
        scan_time=period,
        range_min=float(spec.min_range_m),
        range_max=float(spec.max_range_m),
        ranges=np.where(np.isfinite(ranges), ranges, np.float32(np.inf)).astype(np.float32),
        intensities=inten if inten.size == n else np.zeros(0, dtype=np.float32),
    )
