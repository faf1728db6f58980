"""Turn a pipeline result into the review recording's data (``replay.review.ReviewData``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ballcal.schemas import Rig

# calibrate's per-point error series -> (method, stage) of the review plot
_SERIES = {
    "raw-spw": ("spw", "raw"),
    "raw-mpw": ("mpw", "raw"),
    "spw": ("spw", "chauvenet"),
    "mpw": ("mpw", "chauvenet"),
    "mpw-refine": ("mpw-refine", "refined"),
    "joint": ("joint", "chauvenet"),
}


def review_from_result(result: Any, rig: Rig) -> Any:
    """``ReviewData`` of a ``replay.pipeline.RunResult``.

    Per-point errors and removed points come from ``result.calibration``; ``ballcal run
    --rrd`` recomputes it when the calibration stage was reused (without it, the
    recording shows the poses only).
    """
    from ballcal.replay.evaluate import ground_truth_poses
    from ballcal.replay.review import PointErrors, ReviewData
    from ballcal.schemas import open_log, topics

    truth = None
    if topics.GROUND_TRUTH_TF in open_log(result.log).topics():
        truth = ground_truth_poses(result.log)
    calib = result.calibration
    point_errors: list[Any] = []
    removed: dict[str, dict[str, Any]] = {}
    decisions: list[str] = []
    if calib is not None:
        for name, s in calib.sensors.items():
            stamps = np.asarray(s.stamps_ns, dtype=np.int64)
            chauv = np.asarray(s.chauvenet_inliers, dtype=bool)
            refine = np.asarray(s.refine_inliers, dtype=bool)
            removed[name] = {"chauvenet": stamps[~chauv], "mpw-refine": stamps[chauv & ~refine]}
            for key, (method, stage) in _SERIES.items():
                if key not in s.errors:
                    continue
                err = np.asarray(s.errors[key], dtype=np.float64)
                mask = {"raw": np.ones_like(chauv), "chauvenet": chauv, "refined": refine}[stage]
                point_errors.append(PointErrors(name, method, stage, stamps[mask], err[mask]))
            decisions.append(
                f"{name}: {int((~chauv).sum())} points removed by Chauvenet, "
                f"{int((chauv & ~refine).sum())} by MPW-based refinement, "
                f"{s.points_used.get(s.method, 0)} used ({s.method}, {s.n_paths} paths)"
            )
        joint = getattr(calib, "joint", None)
        if joint is not None:
            for name, js in joint.sensors.items():
                decisions.append(
                    f"{name}: joint solve, 1 sigma t "
                    + " ".join(f"{v:.2f}" for v in js.t_sigma_mm)
                    + " mm, rpy "
                    + " ".join(f"{v:.4f}" for v in js.rpy_sigma_deg)
                    + f" deg; {js.n_used} detections used, noise scale {js.noise_scale:.2f}"
                )
        for p in calib.skipped_pairs:
            decisions.append(
                f"pair {p.parent}-{p.child} skipped: {p.reason} ({p.n_common} common samples)"
            )
        decisions.extend(f"warning: {w}" for w in calib.warnings)
        if calib.uncalibrated:
            decisions.append(
                f"warning: no path to the reference for {', '.join(calib.uncalibrated)}"
            )
    return ReviewData(
        rig=rig,
        calibrated=result.estimates,
        final_method=result.final_method,
        ground_truth=truth,
        removed=removed,
        point_errors=point_errors,
        decisions=decisions,
    )
