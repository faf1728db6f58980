"""The depth detector's centre range against the simulator's truth, with a depth-scale fault.

The joint solve models a depth centre as ĉ = u (k (‖p‖ − ρ r₀) + r₀ − η (kρ − 1) r₀)
(``calibrate.joint``, ``DEPTH_CAP_GAIN``); a depth scale is only as good as that model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ballcal import capture
from ballcal.calibrate.joint import DEPTH_CAP_GAIN
from ballcal.detect import detect_log
from ballcal.replay.centres import load_centres
from ballcal.replay.evaluate import ground_truth_poses
from ballcal.replay.presets import resolve_rig
from ballcal.schemas import load_rig, open_log, topics

K = 1.03
R0 = 0.12


def _range_offsets_m(log: Path, centres: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,) detected range along the true direction minus the joint's depth model, and (N,)
    the model's range σ from each detection's covariance, for the ``depth`` sensor."""
    rig = open_log(log).require_rig()
    gt = [
        (m.message.stamp_ns, m.message.centre_ref_m)
        for m in open_log(log).messages(topics=[topics.GROUND_TRUTH_BALL])
    ]
    ts = np.array([g[0] for g in gt], dtype=np.float64)
    ps = np.array([g[1] for g in gt], dtype=np.float64)
    truth = ground_truth_poses(log)
    tr = load_centres(centres)["depth"]
    sensor_from_ref = np.linalg.inv(np.linalg.inv(truth[rig.reference]) @ truth["depth"])
    p_ref = np.stack([np.interp(tr.stamps_ns, ts, ps[:, i]) for i in range(3)], axis=1)
    p = p_ref @ sensor_from_ref[:3, :3].T + sensor_from_ref[:3, 3]
    d = np.linalg.norm(p, axis=1)
    u = p / d[:, None]
    model = K * (d - R0) + R0 - DEPTH_CAP_GAIN * (K - 1.0) * R0
    assert tr.covariances_m2 is not None
    sigma = np.sqrt(np.einsum("ni,nij,nj->n", u, tr.covariances_m2, u))
    return np.einsum("ni,ni->n", tr.centres_m, u) - model, sigma


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_depth_centre_range_matches_the_joint_depth_model(seed: int, tmp_path: Path) -> None:
    """lab4, depths read 3 % long, 60 frames (ranges 1.3-5 m): the detected centres' range
    agrees with the joint's depth model to within 0.4 mm on average (weighted by their
    covariances). Without the cap-fit pull the offset is about −1.1 mm; with the former
    surface-distance sphere fit a further −0.3 to −3 mm that grows with the range."""
    rig = load_rig(resolve_rig("lab4"))
    log = tmp_path / "sim.mcap"
    capture.simulate(
        rig, log, frames=60, seed=seed, faults=capture.FaultSpec(depth_scale={"depth": K})
    )
    centres = tmp_path / "sim.centres.mcap"
    detect_log(log, centres, sensors=["depth"])
    off, sigma = _range_offsets_m(log, centres)
    assert off.size >= 40
    w = 1.0 / sigma**2
    mean = float(np.sum(w * off) / np.sum(w))
    assert abs(mean) < 4e-4, (seed, mean)
    # the covariance's range σ is about right (neither 3x optimistic nor pessimistic)
    z = (off - mean) / sigma
    assert 0.5 < float(np.std(z)) < 2.0, (seed, float(np.std(z)))
