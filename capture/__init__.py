"""The simulated rig (ground truth for every accuracy test) and real capture into MCAP.

Simulator: :func:`render_frame` renders one sensor's view of the ball (exact
per-pixel ray-sphere intersection through the distortion model);
:func:`simulate` writes a whole capture log with ground truth. See
``docs/capture.md``.
"""

from ballcal.capture.camera import (
    RayGrid,
    distort,
    project_points,
    ray_grid,
    sensor_from_ref_matrix,
    sphere_rim_points,
    undistort_pixels,
)
from ballcal.capture.errors import CaptureError
from ballcal.capture.faults import FaultSpec
from ballcal.capture.lidar import Sweep, cast_static, column_times_s, simulate_sweep, sweep_message
from ballcal.capture.props import HOLDERS, Capsule, Holder, capsule_layer
from ballcal.capture.recorder import (
    FRAME_SETS_TOPIC,
    CaptureResult,
    SensorStats,
    SensorStatus,
    StatusSnapshot,
    record,
)
from ballcal.capture.render import BallLayer, ball_bbox, ball_layer, depth_noise_std_m, render_frame
from ballcal.capture.ros2 import ImportResult, Ros2BagWriter, import_ros2_bag, read_tf_static
from ballcal.capture.scene import BoxProp, Scene, SphereProp
from ballcal.capture.simulate import (
    DEFAULT_START_NS,
    SensorSimCounts,
    SimulationSummary,
    capture_times_s,
    simulate,
)
from ballcal.capture.sources import (
    ArraySource,
    DeviceSource,
    Frame,
    FrameSource,
    ImageFolderSource,
    RealSenseSource,
    SimSource,
    VideoFileSource,
    make_sources,
)
from ballcal.capture.tap import FrameTap, LiveMessage
from ballcal.capture.trajectory import (
    Trajectory,
    common_volume_samples,
    make_trajectory,
    visibility_matrix,
    whole_ball_visible,
)

__all__ = [
    "DEFAULT_START_NS",
    "FRAME_SETS_TOPIC",
    "HOLDERS",
    "ArraySource",
    "BallLayer",
    "BoxProp",
    "Capsule",
    "CaptureError",
    "CaptureResult",
    "DeviceSource",
    "FaultSpec",
    "Frame",
    "FrameSource",
    "FrameTap",
    "Holder",
    "ImageFolderSource",
    "ImportResult",
    "LiveMessage",
    "RayGrid",
    "RealSenseSource",
    "Ros2BagWriter",
    "Scene",
    "SensorSimCounts",
    "SensorStats",
    "SensorStatus",
    "SimSource",
    "SimulationSummary",
    "SphereProp",
    "StatusSnapshot",
    "Sweep",
    "Trajectory",
    "VideoFileSource",
    "ball_bbox",
    "ball_layer",
    "capsule_layer",
    "capture_times_s",
    "cast_static",
    "column_times_s",
    "common_volume_samples",
    "depth_noise_std_m",
    "distort",
    "import_ros2_bag",
    "make_sources",
    "make_trajectory",
    "project_points",
    "ray_grid",
    "read_tf_static",
    "record",
    "render_frame",
    "sensor_from_ref_matrix",
    "simulate",
    "simulate_sweep",
    "sphere_rim_points",
    "sweep_message",
    "undistort_pixels",
    "visibility_matrix",
    "whole_ball_visible",
]
