"""3D LiDAR ball-centre accuracy against the simulator's truth, and detection speed.

A level 3D LiDAR (vertical FOV -22.5..22.5 deg, 2048 columns, 10 Hz, range noise 2 cm,
2 % dropouts, mixed pixels at the ball's edge) in a cluttered room (``Scene.default``,
moderate clutter) watches a ball (radius 0.25 m) carried sideways at 0.6 m/s at a given
distance. Per seed: ``--sweeps`` sweeps, the background from 8 sweeps without the
ball (a long sequence gives it; a few sweeps of a ball moving 6 cm each do not), every sweep
detected (``detect.lidar.detect_sweep``, de-skew on), each centre compared with the
true centre at the observation's stamp (the inliers' mean point time). Cells: the
median error over every detection of every seed, the worst seed's median, the largest
error, and the share of sweeps detected.

2D hemisphere (``--hemisphere-seeds``): a level 2D scanner (270 deg at 0.5 deg, 25 Hz,
1.2 cm range noise, 1 % dropouts, mixed pixels) in the cluttered room watches a ball
(radius 0.3 m) carried at 0.6 m/s for 20 s through waypoints 2-6 m ahead that alternate
above and below the scan plane (0.1-0.6 m from it), each the farthest in the plane from
the earlier ones of 40 random candidates; the other sensors' track is the
true centre at 30 Hz with 2 mm Gaussian noise. Every scan is detected
(``detect.lidar2d.detect_scan``), both hypotheses go to
``calibrate.hemisphere.resolve_hemispheres``, and each chosen side is compared with the
truth: the share right among detections whose centre is at least 2 cm off the plane
(the issue's target, >= 99 %), per height band, and the error of the side-free pose fit
(``calibrate.hemisphere.fit_scan_pose``, the cut-circle model with the ball's radius).
A seed whose choice is refused as ambiguous is counted apart.

Speed: sweeps/s from the log message to the detection on a 64-beam, 2048-column sweep,
one process with one BLAS thread, in CPU seconds (``time.process_time``: what one core
does, whatever else the machine runs) and wall seconds, best of ``--repeat`` runs; the
baseline, timed in the same run, is the detector on a fully decoded sweep
(``decode_point_cloud`` then ``detect_sweep``), the detector's own path is
``foreground_cloud`` (only the returns in front of the background decoded) then
``detect_sweep``. Ratios: to the baseline and to the issue's floor of 20 sweeps/s.

Usage: ``.venv/bin/python bench/lidar_accuracy.py [--seeds 10] [--sweeps 5]
[--hemisphere-seeds 10] [--json]``
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal.calibrate import CalibrationError
from ballcal.calibrate.hemisphere import ball_track_at, resolve_hemispheres
from ballcal.calibrate.tracks import CentreTrack
from ballcal.capture.lidar import column_times_s, simulate_sweep, sweep_message
from ballcal.capture.scene import Scene
from ballcal.capture.trajectory import Trajectory
from ballcal.detect.lidar import LidarBackground, LidarTrack, detect_sweep, foreground_cloud
from ballcal.detect.lidar2d import detect_scan
from ballcal.replay.evaluate import pose_error
from ballcal.schemas import decode_laser_scan, decode_point_cloud, rig_from_dict
from ballcal.schemas.rig import SensorSpec

RADIUS_M = 0.25
BEAMS = (16, 32, 64, 128)
RANGES_M = (2.0, 4.0, 5.0, 6.0, 8.0, 10.0)
SPEED_FLOOR = 20.0


def lidar(beams: int, columns: int = 2048, noise_m: float = 0.02) -> SensorSpec:
    """A level LiDAR at the reference camera's origin, looking along its z axis."""
    rig = rig_from_dict(
        {
            "name": "bench",
            "reference": "cam",
            "ball": {"radius_m": RADIUS_M},
            "sensors": [
                {
                    "name": "cam",
                    "modality": "rgb",
                    "resolution": [640, 480],
                    "camera_matrix": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]],
                },
                {
                    "name": "lidar",
                    "modality": "lidar3d",
                    "frame_rate_hz": 10,
                    "lidar": {
                        "beams": beams,
                        "vertical_fov_deg": [-22.5, 22.5],
                        "columns": columns,
                        "range_noise_m": noise_m,
                        "dropout": 0.02,
                    },
                    "ref_from_sensor": {"t_m": [0, 0, 0], "quat_xyzw": [0.5, -0.5, 0.5, 0.5]},
                },
            ],
        }
    )
    return rig.sensor("lidar")


def _scene(seed: int) -> Scene:
    return Scene(
        room_lo_m=np.array([-6.0, -2.5, -2.0]),
        room_hi_m=np.array([6.0, 1.5, 13.0]),
        clutter="moderate",
        seed=seed,
    )


_BACKGROUNDS: dict[tuple[int, int], LidarBackground] = {}


def background(sensor: SensorSpec, seed: int) -> LidarBackground:
    """The static background from 8 sweeps with the ball elsewhere (out of the room), as a
    long calibration sequence gives it; cached per (beams, seed)."""
    assert sensor.lidar is not None
    key = (sensor.lidar.beams, seed)
    if key not in _BACKGROUNDS:
        bg = LidarBackground(sensor)
        scene = _scene(seed)
        away = np.array([0.0, -50.0, 0.0])
        for k in range(8):
            rng = np.random.default_rng([seed, 99, k])
            sw = simulate_sweep(sensor, scene, away, RADIUS_M, rng)
            bg.add(decode_point_cloud(sweep_message(sensor, sw, 0)))
        _BACKGROUNDS[key] = bg
    return _BACKGROUNDS[key]


def run(sensor: SensorSpec, distance_m: float, seed: int, sweeps: int) -> tuple[list[float], int]:
    """Per-detection centre errors (m) over ``sweeps`` sweeps, and the sweeps processed."""
    rng = np.random.default_rng([seed, int(distance_m * 100)])
    scene = _scene(seed)
    times = column_times_s(sensor)
    period = 1.0 / sensor.frame_rate_hz
    y0 = float(rng.uniform(-0.3, 0.3))
    x0 = float(rng.uniform(-0.8, -0.4))
    sensor_from_ref = np.linalg.inv(sensor.ref_from_sensor.matrix)  # type: ignore[union-attr]
    clouds, paths = [], []
    for k in range(sweeps):
        t = k * period + times
        centre_ref = np.stack(
            [x0 + 0.6 * t, np.full_like(t, y0), np.full_like(t, distance_m)], axis=1
        )
        sw = simulate_sweep(sensor, scene, centre_ref, RADIUS_M, np.random.default_rng([seed, k]))
        clouds.append(decode_point_cloud(sweep_message(sensor, sw, k * round(period * 1e9))))
        paths.append(centre_ref)
    # these few sweeps barely move the ball: the background comes from others
    bg = background(sensor, seed)
    track = LidarTrack()
    errs = []
    for k, cloud in enumerate(clouds):
        det = detect_sweep(sensor, cloud, bg, RADIUS_M, track=track, seed=k)
        if not det.observation.detected or det.observation.centre_m is None:
            continue
        t_s = (det.stamp_ns - cloud.stamp_ns) * 1e-9
        c_ref = np.array([np.interp(t_s, times, paths[k][:, i]) for i in range(3)])
        truth = sensor_from_ref[:3, :3] @ c_ref + sensor_from_ref[:3, 3]
        errs.append(float(np.linalg.norm(det.observation.centre_m - truth)))
    return errs, sweeps


def accuracy(seeds: int, sweeps: int) -> list[dict[str, Any]]:
    rows = []
    for beams in BEAMS:
        s = lidar(beams)
        for d in RANGES_M:
            all_errs: list[float] = []
            medians = []
            total = 0
            for seed in range(seeds):
                errs, n = run(s, d, seed, sweeps)
                total += n
                all_errs += errs
                if errs:
                    medians.append(float(np.median(errs)))
            rows.append(
                {
                    "beams": beams,
                    "range_m": d,
                    "median_mm": 1e3 * float(np.median(all_errs)) if all_errs else None,
                    "worst_seed_median_mm": 1e3 * max(medians) if medians else None,
                    "max_mm": 1e3 * max(all_errs) if all_errs else None,
                    "detected": len(all_errs) / total,
                }
            )
    return rows


# --------------------------------------------------------------------------- 2D hemisphere

SCAN_RADIUS_M = 0.3
H_BANDS_M = (0.0, 0.02, 0.05, 0.1, 0.2, 0.31)


def scanner() -> SensorSpec:
    """A level 2D scanner at the camera's origin, scanning the plane y = 0 of the camera."""
    rig = rig_from_dict(
        {
            "name": "bench2d",
            "reference": "cam",
            "ball": {"radius_m": SCAN_RADIUS_M},
            "sensors": [
                {
                    "name": "cam",
                    "modality": "rgb",
                    "resolution": [640, 480],
                    "camera_matrix": [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]],
                    "working_range_m": [0.5, 8.0],
                },
                {
                    "name": "scan",
                    "modality": "lidar2d",
                    "frame_rate_hz": 25,
                    "lidar": {
                        "angle_range_deg": [-135, 135],
                        "angular_resolution_deg": 0.5,
                        "range_noise_m": 0.012,
                        "dropout": 0.01,
                    },
                    "ref_from_sensor": {"t_m": [0, 0, 0], "quat_xyzw": [0.5, -0.5, 0.5, 0.5]},
                },
            ],
        }
    )
    return rig.sensor("scan")


HEMISPHERE_S = 20.0


def hemisphere_run(seed: int, duration_s: float = HEMISPHERE_S) -> dict[str, Any]:
    """One seed: per detection the true height above the plane and whether the side is
    right; the rigid pose fit's error."""
    s = scanner()
    assert s.lidar is not None and s.ref_from_sensor is not None
    rng = np.random.default_rng([seed, 2])
    scene = _scene(seed)
    # waypoints (reference frame, y down: the plane is y = 0) alternating sides
    knots = [np.array([rng.uniform(-1, 1), rng.uniform(-0.6, 0.6), rng.uniform(2.5, 5.5)])]
    times = [0.0]
    side = 1.0 if knots[0][1] < 0 else -1.0
    while times[-1] < duration_s + 1:
        # of 40 candidates on the other side, the one farthest (in the plane) from the
        # knots so far: the crossings spread over the plane, as a careful operator's do
        cand = np.stack(
            [
                rng.uniform(-1.5, 1.5, 40),
                -side * rng.uniform(0.1, 0.6, 40),
                rng.uniform(2.0, 6.0, 40),
            ],
            axis=1,
        )
        prev = np.array(knots)[:, [0, 2]]
        spread = np.min(np.linalg.norm(cand[:, None, [0, 2]] - prev[None], axis=2), axis=1)
        near = np.linalg.norm(cand - knots[-1], axis=1) < 2.5
        nxt = cand[int(np.argmax(np.where(near, spread, -1.0)))]
        side = -side
        times.append(times[-1] + float(np.linalg.norm(nxt - knots[-1])) / 0.6)
        knots.append(nxt)
    traj = Trajectory("walk", np.array(times), np.array(knots), smooth=True)
    period = 1.0 / s.frame_rate_hz
    bg_samples = []
    for _ in range(8):  # the background: scans without the ball
        sw = simulate_sweep(s, scene, np.array([0.0, -50.0, 0.0]), SCAN_RADIUS_M, rng)
        bg_samples.append(sw.ranges_m[0])
    background = np.nanmedian(np.stack(bg_samples), axis=0)
    ref_from_sensor = s.ref_from_sensor.matrix
    sensor_from_ref = np.linalg.inv(ref_from_sensor)
    stamps, above, below, cov_a, cov_b, h_true = [], [], [], [], [], []
    n_scans = int(duration_s / period)
    for k in range(n_scans):
        t0 = k * period
        ball = traj.position(t0 + column_times_s(s))
        sw = simulate_sweep(s, scene, ball, SCAN_RADIUS_M, rng)
        msg = sweep_message(s, sw, round(t0 * 1e9))
        angles, ranges = decode_laser_scan(msg)
        det = detect_scan(s, angles, ranges, round(t0 * 1e9), background, SCAN_RADIUS_M)
        obs = det.observation
        if not obs.detected or obs.centre_m is None or det.alt_centre_m is None:
            continue
        assert obs.covariance_m2 is not None and det.alt_covariance_m2 is not None
        truth = traj.position(det.stamp_ns * 1e-9)[0]
        h_true.append(float((sensor_from_ref[:3, :3] @ truth + sensor_from_ref[:3, 3])[2]))
        stamps.append(det.stamp_ns)
        above.append(obs.centre_m)
        below.append(det.alt_centre_m)
        cov_a.append(obs.covariance_m2)
        cov_b.append(det.alt_covariance_m2)
    track = CentreTrack(
        sensor="scan",
        stamps_ns=np.array(stamps, dtype=np.int64),
        centres_m=np.array(above),
        covariances_m2=np.array(cov_a),
        alt_centres_m=np.array(below),
        alt_covariances_m2=np.array(cov_b),
    )
    # the other sensors' track: the truth at 30 Hz with 2 mm noise
    t_ref = np.arange(0.0, duration_s, 1 / 30)
    ref_pts = traj.position(t_ref) + rng.normal(0, 0.002, (t_ref.size, 3))
    q, found = ball_track_at(
        track.stamps_ns, [(np.round(t_ref * 1e9).astype(np.int64), ref_pts, 1.0)]
    )
    try:
        chosen, _report, pose = resolve_hemispheres(track, q, found, radius_m=SCAN_RADIUS_M)
    except CalibrationError:  # refused as ambiguous: no side chosen, none wrong
        h = np.array(h_true)[found]
        return {"h_m": h, "right": None, "rot_deg": None, "trans_mm": None}
    h = np.array(h_true)[found]
    right = (chosen.centres_m[:, 2] > 0) == (h > 0)
    err = pose_error(pose, ref_from_sensor)
    return {"h_m": h, "right": right, "rot_deg": err.rot_err_deg, "trans_mm": err.trans_err_mm}


def hemisphere(seeds: int) -> dict[str, Any]:
    every = [hemisphere_run(seed) for seed in range(seeds)]
    runs = [r for r in every if r["right"] is not None]
    h = np.abs(np.concatenate([r["h_m"] for r in runs]))
    right = np.concatenate([r["right"] for r in runs])
    bands = []
    for lo, hi in itertools.pairwise(H_BANDS_M):
        sel = (h >= lo) & (h < hi)
        bands.append(
            {
                "h_lo_m": lo,
                "h_hi_m": hi,
                "detections": int(sel.sum()),
                "right": float(right[sel].mean()) if sel.any() else None,
            }
        )
    off = h >= 0.02
    per_seed = [float(r["right"][np.abs(r["h_m"]) >= 0.02].mean()) for r in runs]
    return {
        "seeds": seeds,
        "refused_seeds": len(every) - len(runs),
        "detections": int(h.size),
        "off_plane_2cm": int(off.sum()),
        "right_off_plane_2cm": float(right[off].mean()),
        "worst_seed_right_off_plane_2cm": min(per_seed),
        "bands": bands,
        "pose_rot_deg_median": float(np.median([r["rot_deg"] for r in runs])),
        "pose_trans_mm_median": float(np.median([r["trans_mm"] for r in runs])),
    }


def _hemisphere_lines(hem: dict[str, Any]) -> list[str]:
    lines = [
        f"2D LiDAR hemisphere over {hem['seeds']} seeds x {HEMISPHERE_S:g} s "
        f"({hem['refused_seeds']} refused as ambiguous; {hem['detections']} detections in "
        f"the others): right in {100 * hem['right_off_plane_2cm']:.2f} % of the "
        f"{hem['off_plane_2cm']} detections >= 2 cm off the plane (worst seed "
        f"{100 * hem['worst_seed_right_off_plane_2cm']:.2f} %); pose fit median "
        f"{hem['pose_rot_deg_median']:.3f} deg / {hem['pose_trans_mm_median']:.1f} mm",
        "|h| band (cm) | detections | side right",
    ]
    for b in hem["bands"]:
        share = "-" if b["right"] is None else f"{100 * b['right']:.2f} %"
        lines.append(
            f"{100 * b['h_lo_m']:4.0f} - {100 * b['h_hi_m']:<4.0f}  | {b['detections']:>10} "
            f"| {share}"
        )
    return lines


# --------------------------------------------------------------------------- speed


def speed(repeat: int) -> dict[str, float]:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _speed(repeat)


def _speed(repeat: int) -> dict[str, float]:
    s = lidar(64, 2048)
    scene = Scene.default(clutter="moderate")
    msgs = [
        sweep_message(
            s,
            simulate_sweep(
                s,
                scene,
                np.array([0.3 * np.sin(k), 0.0, 3.5]),
                RADIUS_M,
                np.random.default_rng(k),
            ),
            k * 100_000_000,
        )
        for k in range(20)
    ]
    clouds = [decode_point_cloud(m) for m in msgs]
    bg = LidarBackground(s)
    for c in clouds:
        bg.add(c)
    _ = bg.ranges_m

    def baseline() -> None:
        for k, m in enumerate(msgs):
            detect_sweep(s, decode_point_cloud(m), bg, RADIUS_M, seed=k)

    def detector() -> None:
        for k, m in enumerate(msgs):
            detect_sweep(s, foreground_cloud(m, s, bg), bg, RADIUS_M, seed=k)

    best: dict[str, tuple[float, float]] = {}
    for _ in range(repeat):  # interleaved: both see the same load
        for name, fn in (("baseline", baseline), ("detector", detector)):
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            old = best.get(name, (np.inf, np.inf))
            best[name] = (min(old[0], cpu), min(old[1], wall))
    n = len(msgs)
    rate = {k: (n / v[0], n / v[1]) for k, v in best.items()}
    return {
        "points_per_sweep": float(clouds[0].xyz_m.shape[0]),
        "baseline_cpu_sweeps_per_s": rate["baseline"][0],
        "baseline_wall_sweeps_per_s": rate["baseline"][1],
        "detector_cpu_sweeps_per_s": rate["detector"][0],
        "detector_wall_sweeps_per_s": rate["detector"][1],
        "ratio_to_baseline_cpu": rate["detector"][0] / rate["baseline"][0],
        "ratio_to_floor_cpu": rate["detector"][0] / SPEED_FLOOR,
        "ratio_to_floor_wall": rate["detector"][1] / SPEED_FLOOR,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")
    ap.add_argument("--sweeps", type=int, default=5, help="sweeps per seed (default 5)")
    ap.add_argument("--repeat", type=int, default=3, help="speed runs, best kept (default 3)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of tables")
    ap.add_argument("--speed-only", action="store_true", help="only the speed measurement")
    ap.add_argument(
        "--hemisphere-seeds",
        type=int,
        default=10,
        help="seeds of the 2D hemisphere measurement (default 10; 0: skip it)",
    )
    ap.add_argument(
        "--hemisphere-only", action="store_true", help="only the 2D hemisphere measurement"
    )
    args = ap.parse_args(argv)
    if args.hemisphere_only:
        hem = hemisphere(args.hemisphere_seeds)
        print(json.dumps(hem, indent=2) if args.json else "\n".join(_hemisphere_lines(hem)))
        return 0
    spd = speed(args.repeat)
    if args.speed_only:
        print(json.dumps(spd, indent=2) if args.json else _speed_line(spd))
        return 0
    hem = hemisphere(args.hemisphere_seeds) if args.hemisphere_seeds > 0 else None
    rows = accuracy(args.seeds, args.sweeps)
    if args.json:
        doc = {"seeds": args.seeds, "accuracy": rows, "hemisphere": hem, "speed": spd}
        print(json.dumps(doc, indent=2))
        return 0
    print(
        f"3D LiDAR centre error (mm): median over {args.seeds} seeds x {args.sweeps} sweeps "
        f"(worst seed's median, max) and detected share; ball radius {RADIUS_M} m, "
        "2 cm range noise, 2048 columns"
    )
    print("beams | " + " | ".join(f"{d:>16g} m" for d in RANGES_M))
    for beams in BEAMS:
        cells = []
        for r in rows:
            if r["beams"] != beams:
                continue
            if r["median_mm"] is None:
                cells.append(f"{'-':>18}")
            else:
                cells.append(
                    f"{r['median_mm']:4.1f} ({r['worst_seed_median_mm']:4.1f},{r['max_mm']:5.1f})"
                    f" {100 * r['detected']:3.0f}%"
                )
        print(f"{beams:>5} | " + " | ".join(cells))
    if hem is not None:
        print("\n" + "\n".join(_hemisphere_lines(hem)))
    print("\n" + _speed_line(spd))
    return 0


def _speed_line(spd: dict[str, float]) -> str:
    return (
        f"speed, message to detection, 64 x 2048 sweep ({spd['points_per_sweep']:.0f} points), "
        f"one process, one BLAS thread: detector {spd['detector_cpu_sweeps_per_s']:.1f} sweeps "
        f"per CPU second ({spd['detector_wall_sweeps_per_s']:.1f} per wall second), baseline "
        f"(full decode) {spd['baseline_cpu_sweeps_per_s']:.1f} "
        f"({spd['baseline_wall_sweeps_per_s']:.1f}); {spd['ratio_to_baseline_cpu']:.2f} x the "
        f"baseline, {spd['ratio_to_floor_cpu']:.2f} x the 20 sweeps/s floor "
        f"({spd['ratio_to_floor_wall']:.2f} x in wall time)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
