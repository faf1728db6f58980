"""End-to-end accuracy: simulate -> detect -> calibrate, scored against ground truth.

For each seed the rig is simulated (``capture.simulate``) and detected once
(``replay.pipeline.run_pipeline``); the centres are then calibrated under several
configurations in the same run (association x MPW-refine rule), and every
sensor's ``ref_from_sensor`` is compared with the simulator's truth. Prints, per
configuration, sensor and method, the median and worst rotation error (degrees)
and translation error (mm) over seeds.

    python bench/pipeline_accuracy.py                      # lab4, 5 seeds, 200 frames
    python bench/pipeline_accuracy.py --rig atlascar2 --seeds 3 --json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

METHODS = ["spw", "mpw", "mpw-refine"]
CONFIGS = [
    ("interpolate", "chauvenet"),  # the pipeline's defaults
    ("interpolate", "paper"),  # the paper's refinement rule
    ("stamps", "paper"),  # the paper's pairing and rule
]


def main() -> int:
    from ballcal.calibrate import calibrate_rig
    from ballcal.capture import simulate
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses, pose_error
    from ballcal.replay.pipeline import RunOptions, run_pipeline
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rig", default="lab4")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--detector", default="auto")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--per-seed", action="store_true", help="also print every seed's errors (defaults only)"
    )
    args = parser.parse_args()
    rig = load_rig(resolve_rig(args.rig))
    frame_ids = {s.name: s.frame_id for s in rig.sensors}
    samples: dict[tuple[str, str, str, str], list[tuple[float, float]]] = {}
    t0 = time.monotonic()
    for seed in range(args.seeds):
        with tempfile.TemporaryDirectory() as tmp:
            log = Path(tmp) / "sim.mcap"
            simulate(rig, log, frames=args.frames, seed=seed)
            result = run_pipeline(log, RunOptions(quiet=True, detector=args.detector))
            truth = ground_truth_poses(log)
            tracks = load_centres(result.centres)
        for assoc, rule in CONFIGS:
            calib = calibrate_rig(
                tracks,
                rig.reference,
                method="mpw-refine",
                association=assoc,
                refine_rule=rule,
                frame_ids=frame_ids,
            )
            for sensor, s in calib.sensors.items():
                for method, m in s.ref_from_sensor.items():
                    e = pose_error(m, truth[sensor])
                    samples.setdefault((assoc, rule, sensor, method), []).append(
                        (e.rot_err_deg, e.trans_err_mm)
                    )
    elapsed = time.monotonic() - t0
    rows: list[dict[str, Any]] = []
    for (assoc, rule, sensor, method), vals in samples.items():
        a = np.array(vals)
        rows.append(
            {
                "association": assoc,
                "refine_rule": rule,
                "sensor": sensor,
                "method": method,
                "seeds": len(vals),
                "rot_err_deg_median": float(np.median(a[:, 0])),
                "rot_err_deg_max": float(a[:, 0].max()),
                "trans_err_mm_median": float(np.median(a[:, 1])),
                "trans_err_mm_max": float(a[:, 1].max()),
                "rot_err_deg_per_seed": [float(v) for v in a[:, 0]],
                "trans_err_mm_per_seed": [float(v) for v in a[:, 1]],
            }
        )
    if args.json:
        print(json.dumps({"rig": rig.name, "frames": args.frames, "rows": rows}, indent=2))
        return 0
    print(
        f"rig {rig.name}, {args.frames} frames, {args.seeds} seeds, detector {args.detector} "
        f"({elapsed:.0f} s)"
    )
    for assoc, rule in CONFIGS:
        print(f"\nassociation {assoc}, refine rule {rule}")
        head = f"{'sensor':<8} {'method':<11} {'rot deg med':>11} {'max':>7}"
        print(f"{head} {'t mm med':>9} {'max':>7}")
        for sensor in dict.fromkeys(r["sensor"] for r in rows):
            for method in METHODS:
                r = next(
                    (
                        x
                        for x in rows
                        if (x["association"], x["refine_rule"], x["sensor"], x["method"])
                        == (assoc, rule, sensor, method)
                    ),
                    None,
                )
                if r is None:
                    continue
                print(
                    f"{sensor:<8} {method:<11} {r['rot_err_deg_median']:>11.3f} "
                    f"{r['rot_err_deg_max']:>7.3f} {r['trans_err_mm_median']:>9.1f} "
                    f"{r['trans_err_mm_max']:>7.1f}"
                )
    if args.per_seed:
        assoc, rule = CONFIGS[0]
        print(f"\nper seed ({assoc}, {rule}): rot deg / t mm, seeds 0..{args.seeds - 1}")
        for r in rows:
            if (r["association"], r["refine_rule"]) != (assoc, rule):
                continue
            vals = "  ".join(
                f"{a:.3f}/{b:.1f}"
                for a, b in zip(r["rot_err_deg_per_seed"], r["trans_err_mm_per_seed"], strict=True)
            )
            print(f"{r['sensor']:<8} {r['method']:<11} {vals}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
