"""Simulator render rate per sensor, and the bounding-box ray trace against a
full-frame ray trace (the baseline, measured in the same run).

Run: .venv/bin/python bench/sim_render.py [--quick]
Prints a table: per preset rig and sensor, frames/s of ``render_frame`` (noise,
blur, compositing included) and ms per ball ray trace, bbox vs full frame.
Then one end-to-end ``simulate`` of lab4 (200 frames: render + encode + write).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal.capture import (
    Scene,
    ball_layer,
    make_trajectory,
    render_frame,
    sensor_from_ref_matrix,
    simulate,
)
from ballcal.schemas import SensorSpec, load_rig

RIGS = Path(__file__).resolve().parent.parent / "rigs"


def _per_call(fn: Callable[[int], object], n: int) -> float:
    """Seconds per call of fn(i), i = 0..n-1, after one warm-up call."""
    fn(0)
    t = time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - t) / n


def _bench_sensor(
    s: SensorSpec, scene: Scene, centres_ref: np.ndarray, radius: float, n: int
) -> tuple[float, float, float]:
    m = sensor_from_ref_matrix(s)
    cs = centres_ref @ m[:3, :3].T + m[:3, 3]
    scene.background(s)
    full = (0, 0, s.width_px, s.height_px)

    def render(i: int) -> object:
        return render_frame(s, cs[i % n], radius, rng=np.random.default_rng(i), scene=scene)

    def trace_bbox(i: int) -> object:
        return ball_layer(s, cs[i % n], radius)

    def trace_full(i: int) -> object:
        return ball_layer(s, cs[i % n], radius, bbox=full)

    return _per_call(render, n), _per_call(trace_bbox, n), _per_call(trace_full, max(3, n // 8))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    n = 10 if args.quick else 40
    print(
        f"{'rig':<10} {'sensor':<7} {'kind':<6} {'size':>9} {'render fps':>11} "
        f"{'ball bbox ms':>13} {'full-frame ms':>14} {'speedup':>8}"
    )
    for rig_name in ("lab4", "atlascar2", "ring8"):
        rig = load_rig(RIGS / f"{rig_name}.yaml")
        scene = Scene.for_rig(rig, seed=0)
        traj = make_trajectory(rig, "walk", 10.0, seed=0, floor_y_m=float(scene.room_hi_m[1]))
        c_ref = traj.position(np.linspace(0, 10, n))
        for s in rig.sensors:
            t_render, t_bbox, t_full = _bench_sensor(s, scene, c_ref, rig.ball.radius_m, n)
            print(
                f"{rig_name:<10} {s.name:<7} {s.modality.value:<6} "
                f"{s.width_px:>4}x{s.height_px:<4} {1 / t_render:>11.0f} {t_bbox * 1e3:>13.2f} "
                f"{t_full * 1e3:>14.1f} {t_full / t_bbox:>7.0f}x"
            )
    rig = load_rig(RIGS / "lab4.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        frames = 60 if args.quick else 200
        t = time.perf_counter()
        summary = simulate(rig, Path(tmp) / "sim.mcap", frames=frames, seed=0)
        dt = time.perf_counter() - t
    print()
    print(
        f"simulate lab4, {frames} frames of the fastest sensor: {summary.frames_written} frames "
        f"in {dt:.1f} s ({summary.frames_written / dt:.0f} frames/s, render + encode + write, "
        f"{summary.bytes_written / 1e6:.1f} MB)"
    )


if __name__ == "__main__":
    main()
