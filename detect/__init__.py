"""Ball detection: every frame of a log -> one ball observation per sensor.

``detect_frame`` runs five stages, each a module with its own typed options:
candidates (tracking, the shipped ONNX ball net or a YOLO model, Hough and a filled-disc
filter), silhouette (sub-pixel edges on radial profiles, undistorted to rays, a RANSAC
cone), verify (named checks, each a rejection or nothing), repair (what is tried when a
check fails) and the 3D centre (the exact cone fit for intensity cameras, a
sphere-of-known-radius fit on depth pixels, a 3×3 covariance in the sensor frame); a
rejected frame carries a ``ballcal.RejectReason``, and a trace hook receives every
stage's events. An RGB-D camera's two streams are fused into one centre
(:mod:`detect.rgbd`). See ``docs/detection.md`` and ``docs/rgbd.md``.

Depends on ``schemas`` only.
"""

from ballcal.detect.coarse import Circle
from ballcal.detect.config import (
    DetectConfig,
    PerModality,
    config_overrides,
    load_detect_config,
    parse_detect_config,
    sensor_config,
)
from ballcal.detect.errors import DetectError
from ballcal.detect.frame import (
    DETECTORS,
    CandidateFailure,
    Observation,
    StageEvent,
    Trace,
    TrackState,
    detect_frame,
    detector_name,
    most_likely_failure,
    reason_name,
)
from ballcal.detect.geometry import (
    ConeFit,
    SphereFit,
    fit_cone,
    fit_sphere_known_radius,
    pixels_to_rays,
    project_points,
    radius_range_px,
    ransac_cone,
)
from ballcal.detect.lidar import (
    LidarBackground,
    LidarDetectConfig,
    LidarSphereFit,
    LidarTrack,
    SweepDetection,
    detect_lidar_sweeps,
    detect_sweep,
    fit_lidar_sphere,
    ransac_sphere,
)
from ballcal.detect.log import (
    BATCH_FRAMES,
    DEFAULT_MODEL,
    RADIUS_RANGE_M,
    DetectSummary,
    SensorSummary,
    annotation_message,
    check_radius,
    default_model_path,
    detect_log,
)
from ballcal.detect.onnx_model import COCO_SPORTS_BALL, OnnxDetector, load_model, shipped_model
from ballcal.detect.rgbd import (
    DepthPart,
    Fusion,
    RgbdConfig,
    RgbdDetection,
    RgbdTrack,
    depth_on_disc,
    detect_rgbd_frame,
    fuse_centres,
    rgbd_options,
)
from ballcal.detect.shards import Shard, detect_shard, merge_shards, plan_shards

__all__ = [
    "BATCH_FRAMES",
    "COCO_SPORTS_BALL",
    "DEFAULT_MODEL",
    "DETECTORS",
    "RADIUS_RANGE_M",
    "CandidateFailure",
    "Circle",
    "ConeFit",
    "DepthPart",
    "DetectConfig",
    "DetectError",
    "DetectSummary",
    "Fusion",
    "LidarBackground",
    "LidarDetectConfig",
    "LidarSphereFit",
    "LidarTrack",
    "Observation",
    "OnnxDetector",
    "PerModality",
    "RgbdConfig",
    "RgbdDetection",
    "RgbdTrack",
    "SensorSummary",
    "Shard",
    "SphereFit",
    "StageEvent",
    "SweepDetection",
    "Trace",
    "TrackState",
    "annotation_message",
    "check_radius",
    "config_overrides",
    "default_model_path",
    "depth_on_disc",
    "detect_frame",
    "detect_lidar_sweeps",
    "detect_log",
    "detect_rgbd_frame",
    "detect_shard",
    "detect_sweep",
    "detector_name",
    "fit_cone",
    "fit_lidar_sphere",
    "fit_sphere_known_radius",
    "fuse_centres",
    "load_detect_config",
    "load_model",
    "merge_shards",
    "most_likely_failure",
    "parse_detect_config",
    "pixels_to_rays",
    "plan_shards",
    "project_points",
    "radius_range_px",
    "ransac_cone",
    "ransac_sphere",
    "reason_name",
    "rgbd_options",
    "sensor_config",
    "shipped_model",
]
