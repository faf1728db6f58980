"""Whether the ball's walk determined each LiDAR's pose to ballcal's accuracy goals.

The joint solve marks a pose *unreliable* when 3σ of its covariance exceeds 20 mm or
0.5° (:data:`calibrate.joint.RELIABLE_SIGMAS`). A LiDAR's pose well inside that can still
miss the accuracy goals (3D LiDARs 5 mm / 0.1°, 2D LiDARs 10 mm / 0.3°) when the ball
spread little along one of its axes or stayed far: a 3D LiDAR seeing the ball 6 m ahead
over a thin band of heights determines its pitch, and so its height at the reference,
worst. :func:`precision_warnings` says so, naming the sensor, its 1σ and the axis it is
worst along, and the spread of the ball's detections in its view along each of its
axes, so that a weak walk is never silent.

A 2D LiDAR's weak axes are its own: it measures the cut circle in its plane, so its
in-plane pose (x, y, the turn about its z) comes from where the ball crossed the plane,
but its height above the ball's track and its tilt (z, the turns about x and y) only
from the heights the cut circles' radii give, ``ρ = √(r² − h²)``: a cut near the ball's
equator says almost nothing about the height (``dρ/dh = −h/ρ``), and the tilt is the
heights' slope over the crossings, extrapolated back to the sensor over their range.
Its warning counts the detections that cut the ball away from its equator and names the
in-plane axis the crossings spread least along.

Only LiDARs: their joint covariances are honest on the presets (normalised pose errors
near χ²₆, ``bench/lidar_presets.py``), while the cameras' are conservative by about 2× in
σ (their normalised errors' medians 1.4–3.0 against χ²₆'s 5.35), so a camera whose 2σ
reads 6 mm is within 1 mm in fact and a warning would cry wolf.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.joint import JointResult
from ballcal.calibrate.tracks import CentreTrack

F64 = npt.NDArray[np.float64]

PRECISION_SIGMAS = 1.0
"""A pose whose 1σ times this exceeds its goal (below) gets a precision warning. At 1σ: the
joint covariance of a 3D LiDAR's pose on the presets is 3-5 mm even where the pose is
within 3 mm (it carries the cameras' conservative ball track), so 2σ would warn about
every car walk; at 1σ it warns where the walk leaves the pose short of the goal."""
SCAN_PRECISION_SIGMAS = 2.0
"""... a 2D LiDAR's at this many: its covariance is honest (normalised pose errors near
χ²₆ on the ``car`` preset, ``bench/lidar_presets.py``), so a pose whose 1σ is half the
goal misses the goal about one time in twenty, and the presets' walk leaves its 1σ near
2 mm, well inside a 2σ warning."""
OFF_EQUATOR = 0.5
"""A 2D detection whose centre is more than this many ball radii off the scan plane cuts
the ball away from its equator, where its radius tells the height."""
PRECISION_GOAL = (0.005, 0.1)
"""(translation m, rotation deg) a 3D LiDAR's pose should be within."""
SCAN_PRECISION_GOAL = (0.010, 0.3)
"""... a 2D LiDAR's (its scan plane shows a slab of the ball's path)."""

LIDAR_AXES = ("x (forward)", "y (left)", "z (up)")


def _worst(cov3: F64) -> tuple[float, F64]:
    """(largest 1σ, its unit direction) of a 3x3 covariance."""
    w, v = np.linalg.eigh(0.5 * (cov3 + cov3.T))
    return math.sqrt(max(float(w[-1]), 0.0)), np.asarray(v[:, -1], dtype=np.float64)


def precision_warnings(
    joint: JointResult,
    tracks: Mapping[str, CentreTrack],
    *,
    lidar_sensors: Collection[str] = (),
    scan_sensors: Collection[str] = (),
    radius_m: float | None = None,
) -> list[str]:
    """One warning per solved LiDAR (``lidar_sensors``: 3D, ``scan_sensors``: 2D; one
    marked unreliable too, the axes and spread being the reason) whose pose misses its
    goal at :data:`PRECISION_SIGMAS` σ (2D: :data:`SCAN_PRECISION_SIGMAS`) of the joint
    solve's covariance: its 1σ (mm, deg) and the sensor axis each is worst along (x
    forward, y left, z up), the 1σ spread (m) of its detections along its own axes (a 2D
    LiDAR's in its scan plane) and their median range; a 2D LiDAR's also how many of its
    detections (the chosen hemisphere's centres) are more than :data:`OFF_EQUATOR` ball
    radii (``radius_m``, the detector's; without it not counted) off its plane."""
    out: list[str] = []
    for name, js in joint.sensors.items():
        if name not in lidar_sensors and name not in scan_sensors:
            continue
        if name == joint.reference or name not in tracks:
            continue
        is_scan = name in scan_sensors
        goal_t, goal_rot = SCAN_PRECISION_GOAL if is_scan else PRECISION_GOAL
        rot = js.ref_from_sensor[:3, :3]
        cov_t = rot.T @ js.covariance[:3, :3] @ rot  # in the sensor's own axes
        cov_r = rot.T @ js.covariance[3:, 3:] @ rot
        sd_t, dir_t = _worst(cov_t)
        sd_r, dir_r = _worst(cov_r)
        sd_r_deg = math.degrees(sd_r)
        k = SCAN_PRECISION_SIGMAS if is_scan else PRECISION_SIGMAS
        if k * sd_t <= goal_t and k * sd_r_deg <= goal_rot:
            continue
        axes = LIDAR_AXES
        c = tracks[name].centres_m
        spread = c.std(axis=0)
        used = [0, 1] if is_scan else [0, 1, 2]
        thin = min(used, key=lambda a: float(spread[a]))
        spread_txt = " / ".join(f"{spread[a]:.2f}" for a in used)
        along = " / ".join(axes[a].split(" ")[0] for a in used)
        ax_t = int(np.argmax(np.abs(dir_t)))
        ax_r = int(np.argmax(np.abs(dir_r)))
        at = "" if k == 1.0 else f" at {k:g} sigma"
        range_txt = f"at a median range of {float(np.median(np.linalg.norm(c, axis=1))):.1f} m"
        if not is_scan:
            detail = f"{range_txt}; move the ball over a wider range along its {axes[thin]}"
            detail += " in its view"
        else:
            off = ""
            if radius_m is not None:
                n_off = int(np.sum(np.abs(c[:, 2]) > OFF_EQUATOR * radius_m))
                off = f", {n_off} of them more than {OFF_EQUATOR:g} ball radius off its plane"
            # out of the plane (z, the turns about x and y): the cut circles' heights
            out_of_plane = (sd_t * k > goal_t and ax_t == 2) or (
                sd_r_deg * k > goal_rot and ax_r != 2
            )
            if out_of_plane:
                detail = (
                    f"{range_txt}{off}; its height and tilt come from the cut circles' radii "
                    "alone: carry the ball through its plane turning within one radius above "
                    "and below it (a cut near the ball's equator says little about the "
                    f"height), at places spread wider along its {axes[thin]}"
                )
            else:
                detail = (
                    f"{range_txt}{off}; cross its scan plane at more places, spread wider "
                    f"along its {axes[thin]}"
                )
        out.append(
            f"{name}: pose short of {1e3 * goal_t:g} mm / {goal_rot:g} deg{at} (1 sigma "
            f"{1e3 * sd_t:.1f} mm, mostly along its {axes[ax_t]}, and "
            f"{sd_r_deg:.3f} deg, mostly about its {axes[ax_r]}): "
            f"its {len(c)} detections spread {spread_txt} m (1 sigma) along its {along}"
            + (" in its scan plane" if is_scan else "")
            + f", {detail}, nearer, or for longer"
        )
    return out
