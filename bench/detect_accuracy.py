"""Detection accuracy against simulator ground truth, per modality, detector, distance and
clutter level.

Each cell renders independent frames of a lab4 sensor (``capture.render_frame``: exact
sphere projection through the lens model, shading, noise, blur, JPEG not applied) with
the ball at the given range and a random direction such that the whole ball is in view,
and detects it from scratch (no tracking: the worst case). The working range is widened
to 0.5–9 m so 8 m is searched. Per cell:

* ``recall``: detected with a 3D centre error < 5 % of the range;
* ``false``: detected but wrong (error ≥ 5 %), plus detections on frames without a ball;
* ``med %``: median 3D centre error as a percentage of the range; ``med mm`` the same in mm.

Usage: ``.venv/bin/python bench/detect_accuracy.py [--frames 12] [--quick]``
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import capture
from detect import default_model_path, detect_frame, load_model
from schemas import load_rig

REPO = Path(__file__).resolve().parent.parent
R = 0.12


def centres_at(s: Any, dist_m: float, n: int, rng: np.random.Generator) -> list[Any]:
    """``n`` ball centres (sensor frame) at range ``dist_m``, whole ball inside the image."""
    k = s.camera_matrix
    out = []
    tries = 0
    while len(out) < n and tries < 5000:
        tries += 1
        u = rng.uniform(0, s.width_px)
        v = rng.uniform(0, s.height_px)
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        c = dist_m * ray / np.linalg.norm(ray)
        pts = capture.sphere_rim_points(c, R, 24)
        px = capture.project_points(s, pts)
        if (
            np.all(np.isfinite(px))
            and px[:, 0].min() > 3
            and px[:, 1].min() > 3
            and px[:, 0].max() < s.width_px - 4
            and px[:, 1].max() < s.height_px - 4
        ):
            out.append(c)
    return out


def main(argv: list[str] | None = None) -> int:
    import cv2

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=12, help="frames per cell")
    p.add_argument("--quick", action="store_true", help="moderate clutter only, 3 distances")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    model_path = default_model_path()
    model = load_model(model_path) if model_path is not None else None
    detectors = ["hough"] + (["auto"] if model is not None else [])
    clutters = ["moderate"] if args.quick else ["none", "moderate", "high"]
    t0 = time.perf_counter()
    print(
        f"detection accuracy vs simulator ground truth, lab4 sensors, {args.frames} frames/cell, "
        "no tracking"
    )
    print(
        f"{'sensor':<6} {'detector':<8} {'clutter':<9} {'range':>6} {'ball px':>7} "
        f"{'recall':>7} {'false':>6} {'med %':>7} {'p90 %':>7} {'med mm':>7} {'ms':>6}"
    )
    for s0 in rig.sensors:
        s = dataclasses.replace(s0, working_range_m=(0.5, 9.0))
        if s.modality == "depth":
            dists = [1.0, 2.0, 3.0, 4.0] if not args.quick else [1.0, 2.0, 4.0]
        else:
            dists = [1.0, 2.0, 4.0, 6.0, 8.0] if not args.quick else [2.0, 4.0, 8.0]
        hint = rig.ball.colour_hint_rgb if s.modality == "rgb" else None
        for det in detectors:
            for clutter in clutters:
                rng = np.random.default_rng(args.seed)
                # frames without a ball: false detections
                empty_false = 0
                for i in range(args.frames):
                    img = capture.render_frame(
                        s, [0, 0, 2.0], R, rng=rng, clutter=clutter, visible=False
                    )
                    o = detect_frame(s, img, R, detector=det, model=model, hint_rgb=hint, seed=i)
                    empty_false += int(o.detected)
                for dist in dists:
                    cs = centres_at(s, dist, args.frames, rng)
                    errs, rel, ok, wrong, ms = [], [], 0, 0, []
                    for i, c in enumerate(cs):
                        img = capture.render_frame(s, c, R, rng=rng, clutter=clutter)
                        o = detect_frame(
                            s, img, R, detector=det, model=model, hint_rgb=hint, seed=i
                        )
                        ms.append(o.elapsed_s * 1e3)
                        if not o.detected or o.centre_m is None:
                            continue
                        e = float(np.linalg.norm(o.centre_m - c))
                        if e < 0.05 * dist:
                            ok += 1
                            errs.append(e * 1e3)
                            rel.append(100 * e / dist)
                        else:
                            wrong += 1
                    n = max(len(cs), 1)
                    r_px = s.camera_matrix[0, 0] * R / dist
                    med = f"{np.median(rel):7.3f}" if rel else f"{'-':>7}"
                    p90 = f"{np.percentile(rel, 90):7.3f}" if rel else f"{'-':>7}"
                    mm = f"{np.median(errs):7.2f}" if errs else f"{'-':>7}"
                    false = (wrong + empty_false) / (n + args.frames)
                    print(
                        f"{s.name:<6} {det:<8} {clutter:<9} {dist:>5.1f}m {r_px:>7.1f} "
                        f"{ok / n:>7.1%} {false:>6.1%} {med} {p90} {mm} {np.median(ms):>6.1f}",
                        flush=True,
                    )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
