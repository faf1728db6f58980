"""Which sensors of a rig can see the ball together, at the rig's nominal poses.

A sensor is calibrated from ball positions it sees together with another sensor, and
every sensor needs a chain of such shared views to the reference. ``ballcal check-rig``
warns when the nominal poses (``ref_from_sensor``), intrinsics and working ranges
leave a sensor with no shared view, or with no chain to the reference. Shared views
are counted over ball centres sampled in every camera's view (seeded, deterministic)
where the whole ball lies inside both images, within both working ranges (a LiDAR: the
centre within its range and a ball radius of its beams).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.schemas.rig import Rig

DEFAULT_SAMPLES = 6000
"""Ball centres sampled over the cameras' views."""


def shared_views(
    rig: Rig, *, samples: int = DEFAULT_SAMPLES, seed: int = 0
) -> tuple[list[str], npt.NDArray[np.int64]]:
    """``(cameras, counts)``: the cameras with a nominal pose (the reference always) and
    the (C, C) number of sampled ball centres each pair sees whole together (the
    diagonal: each camera alone)."""
    from ballcal.capture.trajectory import union_volume_samples, whole_ball_visible

    cams = [s for s in rig.sensors if s.ref_from_sensor is not None or s.name == rig.reference]
    pts, _ = union_volume_samples(rig, np.random.default_rng(seed), n=samples)
    vis = np.stack(
        [
            _lidar_sees(s, pts, rig.ball.radius_m)
            if s.modality.is_lidar
            else whole_ball_visible(s, pts, rig.ball.radius_m, margin_px=2.0)
            for s in cams
        ],
        axis=1,
    ).astype(np.int64)
    return [s.name for s in cams], vis.T @ vis


def _lidar_sees(sensor: Any, centres_ref_m: npt.NDArray[np.float64], radius_m: float) -> Any:
    """(N,) True where a LiDAR's beams hit the ball (centres in the reference frame): the
    centre within its range, and (3D) within a radius of its vertical field of view or
    (2D) within a radius of its scan plane, inside its angle range."""
    from ballcal.capture.camera import sensor_from_ref_matrix

    lid = sensor.lidar
    m = sensor_from_ref_matrix(sensor)
    c = centres_ref_m @ m[:3, :3].T + m[:3, 3]  # x forward, y left, z up
    rng = np.linalg.norm(c, axis=1)
    ok = (rng > lid.min_range_m + radius_m) & (rng < lid.max_range_m - radius_m)
    horiz = np.hypot(c[:, 0], c[:, 1])
    if sensor.modality.value == "lidar2d":
        az = np.degrees(np.arctan2(c[:, 1], c[:, 0]))
        lo = lid.azimuth_start_deg
        hi = lo + lid.azimuth_step_deg * (lid.columns - 1)
        return ok & (np.abs(c[:, 2]) < 0.9 * radius_m) & (((az - lo) % 360.0) <= hi - lo)
    el = np.degrees(np.arctan2(c[:, 2], horiz))
    margin = np.degrees(np.arcsin(np.clip(radius_m / np.maximum(rng, radius_m), 0.0, 1.0)))
    return ok & (el > min(lid.elevations_deg) - margin) & (el < max(lid.elevations_deg) + margin)


def view_warnings(rig: Rig, *, samples: int = DEFAULT_SAMPLES, seed: int = 0) -> list[str]:
    """One line per camera the nominal rig cannot calibrate: no view shared with any
    other sensor, or no chain of shared views to the reference; and one per camera
    without a nominal pose (not checked)."""
    out = [
        f"{s.name}: no nominal pose (ref_from_sensor), so its shared views are not checked"
        for s in rig.sensors
        if s.modality.is_camera and s.ref_from_sensor is None and s.name != rig.reference
    ]
    names, counts = shared_views(rig, samples=samples, seed=seed)
    shares = counts > 0
    np.fill_diagonal(shares, False)
    ref = names.index(rig.reference)
    reach = {ref}
    frontier = [ref]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(shares[i]):
            if int(j) not in reach:
                reach.add(int(j))
                frontier.append(int(j))
    for i, name in enumerate(names):
        if counts[i, i] == 0:
            out.append(
                f"{name}: sees the whole ball nowhere in its working range "
                f"{list(rig.sensor(name).working_range_m)} m; it cannot be calibrated"
            )
        elif not shares[i].any():
            out.append(
                f"{name}: shares no view with any other sensor at the nominal poses (no ball "
                "position is seen whole by it and another sensor); it cannot be calibrated"
            )
        elif i not in reach:
            linked = ", ".join(names[int(j)] for j in np.flatnonzero(shares[i]))
            out.append(
                f"{name}: no chain of shared views to the reference {rig.reference} at the "
                f"nominal poses (it shares views only with {linked}); it cannot be calibrated "
                "relative to the reference"
            )
    return out
