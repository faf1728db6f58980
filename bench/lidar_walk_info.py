"""What a walk gives a 2D LiDAR's pose: its predicted 1σ from the walk alone, in seconds.

For each seed the preset's walk (``capture.trajectory.walk``, as ``simulate`` makes it,
with ``--scan-band`` radii for the turns about the scan planes) is sampled at each 2D
LiDAR's scan times; where the ball cuts the scan plane a noise-free scan is ray-cast
(``capture.lidar.simulate_sweep``) and fitted by the detector's circle fit
(``detect.lidar2d.fit_circle_ranges``), whose covariance (at the rig's range noise)
is that detection's. The pose's Fisher information is the sum over detections of
``Jᵀ Σ⁻¹ J``, ``J`` the derivative of the observed cut circle ``(x, y, ρ(p_z))`` with
respect to the sensor's translation and rotation (sensor axes) at the true ball centre
``p`` (the joint solve's model, ``calibrate.joint_scan``), the ball track taken as
known. Its inverse is the best covariance such a walk allows: the joint solve's
(``bench/lidar_presets.py``) carries the cameras' track noise on top.

Printed per sensor and band, medians over the seeds (worst): the scans with the ball
cut, the plane crossings, the detections by height over the ball's radius (below 0.5:
near the equator, where ``ρ`` hardly changes with the height; 0.8 and over: near a
pole), their median range in the plane, the 1σ spread along the sensor's x and y of
those at least half a radius off the plane (the ones that tell the height, whose spread
fixes the tilt), the predicted worst translation 1σ (mm, with
the sensor axis it is along) and rotation 1σ (deg), and the share of the information
about the out-of-plane translation (z) that each height band gives.

    .venv/bin/python bench/lidar_walk_info.py                      # car, bands 3 and 1.2
    .venv/bin/python bench/lidar_walk_info.py --scan-band 2 --seeds 5
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

BANDS = (0.0, 0.5, 0.8, 1.0)
"""Height bands (|h| / ball radius) of the table."""


def _skew(p: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def walk_info(rig: Any, seed: int, frames: int, scan_band: float | None) -> dict[str, Any]:
    """Per 2D LiDAR of ``rig``: what the walk of ``seed`` over ``frames`` camera frames
    gives it (module doc)."""
    from ballcal.capture import Scene
    from ballcal.capture.camera import ref_from_sensor_matrix
    from ballcal.capture.lidar import simulate_sweep
    from ballcal.capture.trajectory import walk
    from ballcal.detect.lidar2d import fit_circle_ranges

    rate = max(s.frame_rate_hz for s in rig.sensors if s.modality.is_camera)
    floor = float(Scene.for_rig(rig, seed=seed).room_hi_m[1])
    kw: dict[str, Any] = {} if scan_band is None else {"scan_band": scan_band}
    duration = frames / rate
    traj = walk(rig, duration, seed=seed, floor_y_m=floor, **kw)
    r = float(rig.ball.radius_m)
    out: dict[str, Any] = {}
    for s in rig.sensors:
        if s.modality.value != "lidar2d" or s.lidar is None:
            continue
        pose = ref_from_sensor_matrix(s)
        t = np.arange(0.0, duration, 1.0 / s.frame_rate_hz)
        ball = traj.position(t)
        p_all = (ball - pose[:3, 3]) @ pose[:3, :3]
        info = np.zeros((6, 6))
        info_z = np.zeros(len(BANDS) - 1)
        heights, ranges, xy_off = [], [], []
        for c, p in zip(ball, p_all, strict=True):
            if abs(p[2]) >= r:
                continue
            sweep = simulate_sweep(s, None, c, r, np.random.default_rng(0), noise=False)
            hit = np.isfinite(sweep.ranges_m[0]) & sweep.on_ball[0]
            if hit.sum() < 4:
                continue
            xy = (sweep.directions[0, hit] * sweep.ranges_m[0, hit][:, None])[:, :2]
            fit = fit_circle_ranges(xy, range_noise_m=s.lidar.range_noise_m, max_radius_m=r)
            if fit is None:
                continue
            rho = math.sqrt(max(r * r - p[2] ** 2, 1e-12))
            jac = np.diag([1.0, 1.0, -p[2] / rho]) @ np.c_[-np.eye(3), _skew(p)]
            f = jac.T @ np.linalg.solve(fit.covariance, jac)
            info += f
            band = int(np.clip(np.searchsorted(BANDS, abs(p[2]) / r, side="right") - 1, 0, 2))
            info_z[band] += f[2, 2]
            heights.append(abs(p[2]) / r)
            ranges.append(float(np.hypot(p[0], p[1])))
            if abs(p[2]) >= 0.5 * r:
                xy_off.append(p[:2])
        cov = np.linalg.inv(info)
        w, v = np.linalg.eigh(cov[:3, :3])
        h = np.asarray(heights)
        z = p_all[:, 2]
        out[s.name] = {
            "scans": int(t.size),
            "detections": int(h.size),
            "crossings": int(np.sum(np.sign(z[1:]) != np.sign(z[:-1]))),
            "bands": [int(np.sum((h >= lo) & (h < hi))) for lo, hi in itertools.pairwise(BANDS)],
            "range_m": float(np.median(ranges)),
            "spread_off_m": [float(x) for x in np.std(np.asarray(xy_off), axis=0)],
            "sigma_t_mm": 1e3 * math.sqrt(max(float(w[-1]), 0.0)),
            "sigma_t_axis": int(np.argmax(np.abs(v[:, -1]))),
            "sigma_rot_deg": math.degrees(math.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:])[-1], 0))),
            "z_info_share": [float(x) for x in info_z / max(float(info_z.sum()), 1e-30)],
        }
    return out


def main(argv: list[str] | None = None) -> int:
    from ballcal.replay.commands.demo import default_frames
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="car", help="preset or rig YAML with 2D LiDARs (default car)")
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--frames", type=int, default=None, help="camera frames (default: the demo's)")
    ap.add_argument(
        "--scan-band",
        type=float,
        action="append",
        help="ball radii the walk turns within about the scan planes (repeatable; default: "
        "3 and the walk's own, capture.trajectory.WALK_SCAN_BAND)",
    )
    args = ap.parse_args(argv)
    from ballcal.capture.trajectory import WALK_SCAN_BAND

    rig = load_rig(resolve_rig(args.rig))
    frames = args.frames or default_frames(rig)
    bands = args.scan_band or [3.0, WALK_SCAN_BAND]
    print(
        f"{rig.name}: what the walk gives each 2D LiDAR ({frames} frames, seeds 0-"
        f"{args.seeds - 1}, median (worst)); predicted 1 sigma with the ball track known; "
        "detections by |h| / radius (< 0.5 near the equator | 0.5-0.8 | >= 0.8 near a pole) "
        "and each band's share of the information on the out-of-plane translation z"
    )
    print(
        f"{'band':>4} | {'sensor':<13}| {'detected':>9} | cross | {'<0.5 | 0.5-0.8 | >=0.8':>21} "
        f"| range m | off x / y m | {'1 sigma t mm':>15} | {'rot deg':>15} | z information share"
    )
    axes = "xyz"
    for band in bands:
        runs = [walk_info(rig, seed, frames, band) for seed in range(args.seeds)]
        for name in runs[0]:
            rows = [run[name] for run in runs]

            def med(key: str, rows: list[dict[str, Any]] = rows) -> float:
                return float(np.median([q[key] for q in rows]))

            b = np.median([q["bands"] for q in rows], axis=0)
            off = np.median([q["spread_off_m"] for q in rows], axis=0)
            share = np.median([q["z_info_share"] for q in rows], axis=0)
            st = [q["sigma_t_mm"] for q in rows]
            sr = [q["sigma_rot_deg"] for q in rows]
            ax = axes[int(np.bincount([q["sigma_t_axis"] for q in rows], minlength=3).argmax())]
            print(
                f"{band:>4g} | {name:<13}| {med('detections'):>3.0f} / {med('scans'):<3.0f} | "
                f"{med('crossings'):>5.0f} | {b[0]:>4.0f} | {b[1]:>7.0f} | {b[2]:>5.0f} | "
                f"{med('range_m'):7.2f} | {off[0]:4.2f} / {off[1]:4.2f} | "
                f"{np.median(st):5.2f} ({max(st):5.2f}) {ax} | "
                f"{np.median(sr):.3f} ({max(sr):.3f}) | "
                + " / ".join(f"{100 * x:.0f} %" for x in share),
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
