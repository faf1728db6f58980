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
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from capture import (
    Scene,
    ball_layer,
    make_trajectory,
    render_frame,
    sensor_from_ref_matrix,
    simulate,
)  # noqa: E402
from schemas import load_rig  # noqa: E402

RIGS = Path(__file__).resolve().parent.parent / "rigs"


def _time(fn, n: int) -> float:  # type: ignore[no-untyped-def]
    fn()  # warm caches
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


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
            m = sensor_from_ref_matrix(s)
            cs = c_ref @ m[:3, :3].T + m[:3, 3]
            scene.background(s)
            k = [0]

            def render(s=s, cs=cs, k=k) -> None:  # type: ignore[no-untyped-def]
                render_frame(
                    s, cs[k[0] % n], rig.ball.radius_m, rng=np.random.default_rng(k[0]), scene=scene
                )
                k[0] += 1

            t_render = _time(render, n)
            t_bbox = (
                _time(lambda s=s, cs=cs: [ball_layer(s, c, rig.ball.radius_m) for c in cs[:5]], 3)
                / 5
            )
            full = (0, 0, s.width_px, s.height_px)
            t_full = (
                _time(
                    lambda s=s, cs=cs: [
                        ball_layer(s, c, rig.ball.radius_m, bbox=full) for c in cs[:5]
                    ],
                    1,
                )
                / 5
            )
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
