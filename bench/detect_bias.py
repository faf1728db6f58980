"""Per-recording detection biases: what the joint solve's bias budget must cover.

For each seed of a simulated rig (the cache of ``bench/joint_accuracy.py``: simulated and
detected once), every sensor's detected centres are compared with the simulator's ball
centre at the same instants, in the sensor's frame: the mean relative range error (a range
scale the whole recording shares) and the median bearing error along the image's x and y
(pixels, at the sensor's focal length), and for the cameras the mean silhouette radius error
f·(asin(R/d̂) − asin(R/d)) in pixels (the size-based range's cause: a radius δr px off puts a
ball of r px δr/r too near). Prints one row per seed × sensor and the median and largest
magnitudes per modality. These are the biases that no residual reveals
(``docs/calibration.md``, "Honest uncertainty").

    python bench/detect_bias.py [--rig lab4] [--seeds 10] [--frames 200]
        [--cache DIR --detect-config FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))

from joint_accuracy import _centres  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="lab4", help="rig preset (default lab4)")
    ap.add_argument("--seeds", type=int, default=10, help="seeds (default 10)")
    ap.add_argument("--frames", type=int, default=200, help="frames per log (default 200)")
    ap.add_argument("--cache", default=str(REPO / "bench" / ".cache" / "joint"))
    ap.add_argument(
        "--detect-config",
        default=None,
        help="detect options YAML (default: the detector's defaults); its own --cache",
    )
    args = ap.parse_args()
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses
    from ballcal.schemas import open_log, topics

    print(
        f"{'seed':>4} {'sensor':<10} {'range bias %':>12} {'bearing x px':>12} {'bearing y px':>12}"
        f" {'radius px':>10}"
    )
    per_modality: dict[str, list[tuple[float, float]]] = {}
    for seed in range(args.seeds):
        log = _centres(args.rig, "clean", seed, args.frames, Path(args.cache), args.detect_config)
        rig = open_log(log).require_rig()
        gt = [
            (m.message.stamp_ns, np.array(m.message.centre_ref_m))
            for m in open_log(log).messages(topics=[topics.GROUND_TRUTH_BALL])
        ]
        ts = np.array([g[0] for g in gt], dtype=np.float64)
        ps = np.array([g[1] for g in gt])
        truth = ground_truth_poses(log)
        tracks = load_centres(log.with_name("sim.centres.mcap"))
        for name, tr in tracks.items():
            s = rig.sensor(name)
            sensor_from_ref = np.linalg.inv(np.linalg.inv(truth[rig.reference]) @ truth[name])
            p_ref = np.stack([np.interp(tr.stamps_ns, ts, ps[:, i]) for i in range(3)], axis=1)
            p = p_ref @ sensor_from_ref[:3, :3].T + sensor_from_ref[:3, 3]
            rng = np.linalg.norm(p, axis=1)
            along = np.einsum("ni,ni->n", tr.centres_m - p, p / rng[:, None])
            range_bias = float(np.mean(along / rng))
            f = float(s.camera_matrix[0, 0])
            e = f * (tr.centres_m[:, :2] / tr.centres_m[:, 2:3] - p[:, :2] / p[:, 2:3])
            bx, by = (float(np.median(e[:, k])) for k in (0, 1))
            radius = rig.ball.radius_m
            dr = f * (
                np.arcsin(radius / np.linalg.norm(tr.centres_m, axis=1)) - np.arcsin(radius / rng)
            )
            dr_px = float(np.mean(dr))
            print(
                f"{seed:>4} {name:<10} {100 * range_bias:>+12.3f} {bx:>+12.3f} {by:>+12.3f}"
                f" {dr_px:>+10.4f}"
            )
            key = s.modality.value
            per_modality.setdefault(key, []).append(
                (abs(range_bias), max(abs(bx), abs(by)), abs(dr_px))
            )
    print(
        f"\n{'modality':<10} {'|range| % median (max)':>24} {'|bearing| px median (max)':>26}"
        f" {'|radius| px median (max)':>25}"
    )
    for key, vals in sorted(per_modality.items()):
        a = np.array(vals)
        print(
            f"{key:<10} {100 * np.median(a[:, 0]):>14.3f} ({100 * a[:, 0].max():.3f})"
            f" {np.median(a[:, 1]):>16.3f} ({a[:, 1].max():.3f})"
            f" {np.median(a[:, 2]):>15.4f} ({a[:, 2].max():.4f})"
        )


if __name__ == "__main__":
    main()
