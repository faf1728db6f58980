"""The simulated rig (ground truth for every accuracy test) and real capture into MCAP.

Simulator: :func:`render_frame` renders one sensor's view of the ball (exact
per-pixel ray-sphere intersection through the distortion model);
:func:`simulate` writes a whole capture log with ground truth. See
``docs/capture.md``.
"""

from capture.camera import (
    RayGrid,
    distort,
    project_points,
    ray_grid,
    sensor_from_ref_matrix,
    sphere_rim_points,
    undistort_pixels,
)
from capture.errors import CaptureError
from capture.faults import FaultSpec
from capture.render import BallLayer, ball_bbox, ball_layer, depth_noise_std_m, render_frame
from capture.scene import BoxProp, Scene, SphereProp
from capture.simulate import (
    DEFAULT_START_NS,
    SensorSimCounts,
    SimulationSummary,
    capture_times_s,
    simulate,
)
from capture.trajectory import (
    Trajectory,
    common_volume_samples,
    make_trajectory,
    visibility_matrix,
    whole_ball_visible,
)

__all__ = [
    "DEFAULT_START_NS",
    "BallLayer",
    "BoxProp",
    "CaptureError",
    "FaultSpec",
    "RayGrid",
    "Scene",
    "SensorSimCounts",
    "SimulationSummary",
    "SphereProp",
    "Trajectory",
    "ball_bbox",
    "ball_layer",
    "capture_times_s",
    "common_volume_samples",
    "depth_noise_std_m",
    "distort",
    "make_trajectory",
    "project_points",
    "ray_grid",
    "render_frame",
    "sensor_from_ref_matrix",
    "simulate",
    "sphere_rim_points",
    "undistort_pixels",
    "visibility_matrix",
    "whole_ball_visible",
]
