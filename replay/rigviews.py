"""Which sensors of a rig can see the ball together, at the rig's nominal poses.

A sensor is calibrated from ball positions it sees together with another sensor, and
every sensor needs a chain of such shared views to the reference. ``ballcal check-rig``
warns when the nominal poses (``ref_from_sensor``), intrinsics and working ranges
leave a camera with no shared view, or with no chain to the reference. Shared views
are counted over ball centres sampled in every camera's view (seeded, deterministic)
where the whole ball lies inside both images, within both working ranges.
"""

from __future__ import annotations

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

    cams = [
        s
        for s in rig.sensors
        if s.modality.is_camera and (s.ref_from_sensor is not None or s.name == rig.reference)
    ]
    pts, _ = union_volume_samples(rig, np.random.default_rng(seed), n=samples)
    vis = np.stack(
        [whole_ball_visible(s, pts, rig.ball.radius_m, margin_px=2.0) for s in cams], axis=1
    ).astype(np.int64)
    return [s.name for s in cams], vis.T @ vis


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
