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

Speed: sweeps/s of ``detect_sweep`` (and of decode + detect) on a 64-beam, 2048-column
sweep, single process, best of ``--repeat`` runs; the ratio is to the issue's floor of
20 sweeps/s.

Usage: ``.venv/bin/python bench/lidar_accuracy.py [--seeds 10] [--sweeps 5] [--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal.capture.lidar import column_times_s, simulate_sweep, sweep_message
from ballcal.capture.scene import Scene
from ballcal.detect.lidar import LidarBackground, LidarTrack, detect_sweep
from ballcal.schemas import decode_point_cloud, rig_from_dict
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


def speed(repeat: int) -> dict[str, float]:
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
    best_det = best_all = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k, c in enumerate(clouds):
            detect_sweep(s, c, bg, RADIUS_M, seed=k)
        best_det = max(best_det, len(clouds) / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for k, m in enumerate(msgs):
            detect_sweep(s, decode_point_cloud(m), bg, RADIUS_M, seed=k)
        best_all = max(best_all, len(msgs) / (time.perf_counter() - t0))
    return {
        "points_per_sweep": float(clouds[0].xyz_m.shape[0]),
        "detect_sweeps_per_s": best_det,
        "decode_detect_sweeps_per_s": best_all,
        "ratio_to_floor": best_all / SPEED_FLOOR,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")
    ap.add_argument("--sweeps", type=int, default=5, help="sweeps per seed (default 5)")
    ap.add_argument("--repeat", type=int, default=3, help="speed runs, best kept (default 3)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of tables")
    ap.add_argument("--speed-only", action="store_true", help="only the speed measurement")
    args = ap.parse_args(argv)
    spd = speed(args.repeat)
    if args.speed_only:
        print(json.dumps(spd, indent=2) if args.json else _speed_line(spd))
        return 0
    rows = accuracy(args.seeds, args.sweeps)
    if args.json:
        print(json.dumps({"seeds": args.seeds, "accuracy": rows, "speed": spd}, indent=2))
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
    print("\n" + _speed_line(spd))
    return 0


def _speed_line(spd: dict[str, float]) -> str:
    return (
        f"speed, 64 x 2048 sweep ({spd['points_per_sweep']:.0f} points), one process: "
        f"detect {spd['detect_sweeps_per_s']:.1f} sweeps/s, decode + detect "
        f"{spd['decode_detect_sweeps_per_s']:.1f} sweeps/s "
        f"({spd['ratio_to_floor']:.2f} x the 20 sweeps/s floor)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
