"""Detection speed per sensor type: frames/s and the ratio to the JPEG-decode floor.

Frames come from the simulator (lab4 rig, moderate clutter, the ball on a smooth path),
encoded as the capture stage logs them (JPEG for rgb/mono/ir, 16UC1 raw for depth).
Every row is measured in the same run, single-threaded (cv2.setNumThreads(1)), so the
ratios hold on a shared machine even when absolute numbers drift.

Rows: ``decode`` (the floor), ``hough coarse`` (decode + coarse candidates on the whole
frame), ``onnx coarse`` (decode + ballnet, when ``detect/models/ballnet.onnx`` exists),
``full, no tracking`` (every frame searched from scratch), ``full hough`` and
``full auto`` (decode + coarse + refine + 3D with tracking, as ``ballcal detect`` runs).

Usage: ``.venv/bin/python bench/detect_speed.py [--frames 60] [--repeat 3] [--clock cpu]``
(``--clock cpu``: this process's CPU time, for a machine other jobs share).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal import capture
from ballcal.detect import TrackState, default_model_path, detect_frame, load_model
from ballcal.detect.coarse import coarse_candidates, intensity_u8
from ballcal.schemas import compressed_image, decode_image, load_rig, raw_image

REPO = Path(__file__).resolve().parent.parent


def make_frames(rig: Any, name: str, n: int, seed: int, distance_m: float = 2.6) -> list[Any]:
    """``n`` encoded frames of sensor ``name``: the ball moving on a smooth loop around
    ``distance_m`` in front of the reference (the loop scaled with the distance, so that
    the ball stays in view: 2.6 m gives lab4's 10-20 px balls, 0.9 m 40-100 px)."""
    s = rig.sensor(name)
    rng = np.random.default_rng(seed)
    out = []
    inv = np.linalg.inv(s.ref_from_sensor.matrix)
    k = distance_m / 2.6
    for i in range(n):
        t = i / 30.0
        c_ref = k * np.array(
            [0.5 * np.sin(0.9 * t), 0.25 * np.cos(1.3 * t), 2.6 + 0.6 * np.sin(0.5 * t)]
        )
        c = inv[:3, :3] @ c_ref + inv[:3, 3]
        img = capture.render_frame(s, c, rig.ball.radius_m, rng=rng, clutter="moderate")
        msg = (
            raw_image(img, s.frame_id, i)
            if s.modality == "depth"
            else compressed_image(img, s.frame_id, i)
        )
        out.append(msg)
    return out


CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
"""``--clock``: wall-clock time, or this process's CPU time (what the frames cost whatever
else runs on the machine; detection is single-threaded here)."""


def rate(
    fn: Callable[[], int], repeat: int, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Best frames/s over ``repeat`` runs of ``fn`` (which returns frames processed)."""
    best = 0.0
    for _ in range(repeat):
        t0 = clock()
        n = fn()
        best = max(best, n / max(clock() - t0, 1e-9))
    return best


def main(argv: list[str] | None = None) -> int:
    import cv2

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="wall-clock time or this process's CPU time (default wall; cpu on a shared machine)",
    )
    p.add_argument(
        "--distance-m",
        type=float,
        default=2.6,
        help="mean ball distance from the reference (m; default 2.6: 10-20 px balls on lab4; "
        "0.9: large balls, 40-100 px)",
    )
    args = p.parse_args(argv)
    clock = CLOCKS[args.clock]
    cv2.setNumThreads(1)
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    radius = rig.ball.radius_m
    hint = rig.ball.colour_hint_rgb
    model_path = default_model_path()
    model = load_model(model_path) if model_path is not None else None
    rows: dict[str, dict[str, float]] = {}
    for s in rig.sensors:
        frames = make_frames(rig, s.name, args.frames, seed=1, distance_m=args.distance_m)
        h = hint if s.modality == "rgb" else None

        def decode(frames: list[Any] = frames) -> int:
            for m in frames:
                decode_image(m)
            return len(frames)

        def hough(frames: list[Any] = frames, s: Any = s, h: Any = h) -> int:
            for m in frames:
                img = decode_image(m)
                coarse_candidates(s, intensity_u8(s, img, h), radius)
            return len(frames)

        def onnx(frames: list[Any] = frames, s: Any = s) -> int:
            assert model is not None
            for m in frames:
                img = decode_image(m)
                model.detect(intensity_u8(s, img, None), img)
            return len(frames)

        def full(
            frames: list[Any] = frames,
            s: Any = s,
            h: Any = h,
            det: str = "hough",
            track: bool = True,
        ) -> int:
            state = TrackState()
            for i, m in enumerate(frames):
                if i % 32 == 0 or not track:
                    state = TrackState()
                img = decode_image(m)
                detect_frame(
                    s, img, radius, detector=det, state=state, model=model, hint_rgb=h, seed=i
                )
            return len(frames)

        r: dict[str, float] = {"decode": rate(decode, args.repeat, clock)}
        r["hough coarse"] = rate(hough, args.repeat, clock)
        if model is not None:
            r["onnx coarse"] = rate(onnx, args.repeat, clock)
        r["full, no tracking"] = rate(lambda: full(track=False), args.repeat, clock)
        r["full hough"] = rate(full, args.repeat, clock)
        if model is not None:
            r["full auto (onnx)"] = rate(lambda: full(det="auto"), args.repeat, clock)
        rows[f"{s.name} {s.width_px}x{s.height_px}"] = r
    names = list(next(iter(rows.values())).keys())
    print(
        f"detection speed, frames/s (x = ratio to decode-only), {args.frames} frames, "
        f"1 thread, {args.clock} clock"
    )
    print(f"{'sensor':<16}" + "".join(f"{n:>22}" for n in names))
    for sensor, r in rows.items():
        cells = []
        for n in names:
            v = r.get(n)
            cells.append(f"{v:>12.0f} ({r['decode'] / v:4.1f}x)" if v else f"{'-':>22}")
        print(f"{sensor:<16}" + "".join(f"{c:>22}" for c in cells))
    if model is None:
        print("(no detect/models/ballnet.onnx: ONNX rows skipped)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
