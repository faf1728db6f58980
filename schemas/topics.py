"""Topic names and log conventions shared by every stage.

See ``schemas/README.md`` for the full table. Frame ids: each sensor's frame id
is its name in the rig (an OpenCV optical frame: x right, y down, z forward);
``rerun mcap convert`` turns a ``CameraCalibration`` with frame id ``F`` into a
pinhole from ``F`` to ``F_image_plane``, and we use the same names natively.
"""

from __future__ import annotations

TF_STATIC = "/tf_static"
"""``foxglove.FrameTransforms``: nominal or calibrated poses, parent = reference."""

GROUND_TRUTH_TF = "/ground_truth/tf_static"
"""``foxglove.FrameTransforms``: simulator ground-truth sensor poses."""

GROUND_TRUTH_BALL = "/ground_truth/ball"
"""``ballcal.BallGroundTruth``: simulator ball centre per frame, reference frame."""

CALIBRATION = "/calibration"
"""``ballcal.Calibration``: a calibration result."""

CAPTURE_SUMMARY = "/capture/summary"
"""``ballcal.CaptureSummary``: per-sensor frame counters of a capture run."""

RIG_METADATA = "ballcal.rig"
"""MCAP metadata record name holding the rig YAML (key ``yaml``)."""

RIG_ATTACHMENT = "rig.yaml"
"""MCAP attachment name holding the rig YAML (media type ``application/yaml``)."""

LOG_METADATA = "ballcal.log"
"""MCAP metadata record with log-level facts (``kind``, ``source_log``, ``parameters``)."""

GROUND_TRUTH_METADATA = "ballcal.ground_truth"
"""MCAP metadata record of a simulated log with the truths a fault changed: keys
``ball_radius_m`` (the ball's true radius), ``radius_scale`` and one
``depth_scale.SENSOR`` per depth sensor whose depths are scaled (values: Python
float ``repr``). Absent when no such fault was given: then the true radius is the
rig's and every depth scale 1."""


def image_topic(sensor: str) -> str:
    """Colour / mono / IR frames: ``foxglove.CompressedImage`` or ``foxglove.RawImage``."""
    return f"/{sensor}/image"


def depth_topic(sensor: str) -> str:
    """Depth frames: ``foxglove.RawImage`` 16UC1 (millimetres) or 32FC1 (metres)."""
    return f"/{sensor}/depth"


def points_topic(sensor: str) -> str:
    """3D LiDAR sweeps: ``foxglove.PointCloud`` (fields x, y, z, intensity, ring, t_ns)."""
    return f"/{sensor}/points"


def scan_topic(sensor: str) -> str:
    """2D LiDAR scans: ``foxglove.LaserScan``."""
    return f"/{sensor}/scan"


def camera_info_topic(sensor: str) -> str:
    """``foxglove.CameraCalibration`` of the sensor."""
    return f"/{sensor}/camera_info"


def ball_topic(sensor: str) -> str:
    """``ballcal.BallObservation``: one per frame of the sensor, detected or not."""
    return f"/{sensor}/ball"


def annotations_topic(sensor: str) -> str:
    """``foxglove.ImageAnnotations``: detection overlays for the sensor's image."""
    return f"/{sensor}/ball/annotations"


def image_plane_frame(frame_id: str) -> str:
    """The 2D image-plane frame of a camera frame (the ``rerun mcap convert`` name)."""
    return f"{frame_id}_image_plane"
