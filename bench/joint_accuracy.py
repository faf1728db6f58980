"""Joint solve vs the paper's procedure: accuracy, honesty of the uncertainty, and speed.

For each rig, scenario and seed the rig is simulated and detected once (cached in
``--cache``); the same centres are then calibrated by every method and each sensor's
``ref_from_sensor`` is compared with the simulator's truth. Prints per rig × scenario ×
sensor × method the median and worst rotation (deg) and translation (mm) error over
seeds; for the joint solve also the estimated radius / depth scale / clock offsets
against the injected ones, and the share of normalised pose errors (true error / the
reported 1σ, per component) inside 1, 2 and 3σ (68.3 / 95.4 / 99.7 % if honest).

Methods: ``paper`` (the paper's procedure as published: nearest-stamp pairing, no
gross-outlier gate, unweighted SPW, every point with e_MPW > e_SPW removed), the
pipeline's ``spw``/``mpw``/``mpw-refine`` (interpolated pairing, gate, covariance
weights, Chauvenet refinement rule) and ``joint``.

Scenarios (``--scenarios``): ``clean``; ``radius`` (true ball radius 1.025 × the rig's,
``--radius estimate``); ``depth`` (depth reads 3 % long, ``--depth-scale estimate``);
``clock`` (mono +30 ms, ir −30 ms, ``--time-offsets estimate``).

Speed (``--speed``): the joint solve on synthetic tracks (4 sensors × 300 instants,
16 sensors × 2,000 instants) against SPW on the same tracks, as a ratio.

    python bench/joint_accuracy.py                                  # lab4, clean, 10 seeds
    python bench/joint_accuracy.py --rigs lab4,atlascar2,ring8,corridor5 --scenarios clean
    python bench/joint_accuracy.py --scenarios radius,depth,clock --seeds 5
    python bench/joint_accuracy.py --speed-only
    python bench/joint_accuracy.py --detect-config bench/detect-shaded.yaml \
        --cache bench/.cache/joint-shaded                           # another detector
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

PIPELINE = {
    "association": "interpolate",
    "refine_rule": "chauvenet",
    "point_weights": "covariance",
    "gross_outlier_rel": 0.05,
}
PAPER = {
    "association": "stamps",
    "refine_rule": "paper",
    "point_weights": "none",
    "gross_outlier_rel": None,
}
SCENARIOS: dict[str, dict[str, Any]] = {
    "clean": {"faults": "", "calib": {}},
    "radius": {"faults": "radius_scale=1.025", "calib": {"radius": "estimate"}},
    "depth": {"faults": "depth_scale.depth=1.03", "calib": {"depth_scale": "estimate"}},
    "clock": {
        "faults": "offset_ms.mono=30,offset_ms.ir=-30",
        "calib": {"time_offsets": "estimate"},
    },
}
Z_BANDS = (1.0, 2.0, 3.0)


def _centres(
    rig_name: str,
    scenario: str,
    seed: int,
    frames: int,
    cache: Path,
    detect_config: str | None = None,
) -> Path:
    """Simulate + detect once per (rig, scenario, seed, frames); returns the log path.
    ``detect_config``: a detect options YAML file for the detection (the cache does not
    record it: give such a run its own cache)."""
    from ballcal.capture import FaultSpec, simulate
    from ballcal.replay.pipeline import RunOptions, run_pipeline
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    d = cache / f"{rig_name}-{scenario}-f{frames}-s{seed}"
    d.mkdir(parents=True, exist_ok=True)
    log = d / "sim.mcap"
    if not log.exists():
        rig = load_rig(resolve_rig(rig_name))
        spec = SCENARIOS[scenario]["faults"]
        faults = FaultSpec.parse(spec) if spec else None
        tmp = d / "sim.partial.mcap"
        simulate(rig, tmp, frames=frames, seed=seed, faults=faults)
        tmp.replace(log)
    centres = d / "sim.centres.mcap"
    if not centres.exists():
        from ballcal.detect import load_detect_config

        cfg = load_detect_config(detect_config) if detect_config else None
        run_pipeline(log, RunOptions(quiet=True, method="spw", detect_config=cfg))
    return log


def _rot_err_vec(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(est[:3, :3] @ true[:3, :3].T).as_rotvec())


def run_accuracy(args: argparse.Namespace) -> dict[str, Any]:
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses, pose_error
    from ballcal.schemas import open_log

    cache = Path(args.cache)
    samples: dict[tuple[str, str, str, str], list[tuple[float, float]]] = {}
    z_all: dict[tuple[str, str], list[np.ndarray]] = {}
    extras: dict[tuple[str, str], list[dict[str, Any]]] = {}
    timing: dict[tuple[str, str], list[float]] = {}
    for rig_name in args.rigs.split(","):
        for scenario in args.scenarios.split(","):
            for seed in range(args.seeds):
                log = _centres(rig_name, scenario, seed, args.frames, cache, args.detect_config)
                centres = log.with_name("sim.centres.mcap")
                rig = open_log(centres).require_rig()
                truth = ground_truth_poses(log)
                tracks = load_centres(centres)
                truth_rel = {n: np.linalg.inv(truth[rig.reference]) @ m for n, m in truth.items()}
                calib_opts = dict(SCENARIOS[scenario]["calib"])
                t0 = time.perf_counter()
                joint = calibrate_with_rig(
                    tracks, rig, rig.reference, {**PIPELINE, "method": "joint", **calib_opts}
                )
                timing.setdefault((rig_name, scenario), []).append(time.perf_counter() - t0)
                paper = calibrate_with_rig(
                    tracks,
                    rig,
                    rig.reference,
                    {
                        **PAPER,
                        "method": "mpw-refine",
                        "time_offsets": calib_opts.get("time_offsets", "none"),
                    },
                )
                for sensor, s in joint.sensors.items():
                    for method, m in s.ref_from_sensor.items():
                        e = pose_error(m, truth_rel[sensor])
                        samples.setdefault((rig_name, scenario, sensor, method), []).append(
                            (e.rot_err_deg, e.trans_err_mm)
                        )
                    if sensor in paper.sensors:
                        e = pose_error(paper.sensors[sensor].final, truth_rel[sensor])
                        samples.setdefault((rig_name, scenario, sensor, "paper"), []).append(
                            (e.rot_err_deg, e.trans_err_mm)
                        )
                    js = joint.joint.sensors[sensor] if joint.joint is not None else None
                    if js is not None:
                        t_true = truth_rel[sensor]
                        err = np.r_[
                            js.ref_from_sensor[:3, 3] - t_true[:3, 3],
                            _rot_err_vec(js.ref_from_sensor, t_true),
                        ]
                        z = err / np.sqrt(np.maximum(np.diag(js.covariance), 1e-30))
                        z_all.setdefault((rig_name, scenario), []).append(z)
                if joint.joint is not None:
                    jr = joint.joint
                    extras.setdefault((rig_name, scenario), []).append(
                        {
                            "seed": seed,
                            "radius_m": jr.radius_m,
                            "radius_sigma_m": jr.radius_sigma_m,
                            "detector_radius_m": jr.detector_radius_m,
                            "depth_scale": {
                                n: s.depth_scale
                                for n, s in jr.sensors.items()
                                if s.depth_scale is not None
                            },
                            "time_offset_ms": {
                                n: s.time_offset_ns / 1e6
                                for n, s in jr.sensors.items()
                                if s.time_offset_ns is not None
                            },
                            "warnings": list(joint.warnings),
                        }
                    )
    rows = []
    for (rig_name, scenario, sensor, method), vals in samples.items():
        a = np.array(vals)
        rows.append(
            {
                "rig": rig_name,
                "scenario": scenario,
                "sensor": sensor,
                "method": method,
                "seeds": len(vals),
                "rot_err_deg_median": float(np.median(a[:, 0])),
                "rot_err_deg_max": float(a[:, 0].max()),
                "trans_err_mm_median": float(np.median(a[:, 1])),
                "trans_err_mm_max": float(a[:, 1].max()),
            }
        )
    honesty = []
    for (rig_name, scenario), zs in z_all.items():
        z = np.abs(np.array(zs))
        honesty.append(
            {
                "rig": rig_name,
                "scenario": scenario,
                "samples": int(z.size),
                "within_sigma_pct": [float(100 * (z < k).mean()) for k in Z_BANDS],
            }
        )
    estimates = [
        {"rig": r, "scenario": s, "per_seed": v, "joint_s_median": float(np.median(timing[(r, s)]))}
        for (r, s), v in extras.items()
    ]
    return {"frames": args.frames, "rows": rows, "honesty": honesty, "estimates": estimates}


def _synthetic_rig(n_sensors: int, seed: int) -> dict[str, np.ndarray]:
    """n cameras on a 1.5 m arc looking at the working volume 3.5 m ahead."""
    from ballcal.calibrate.transforms import from_xyz_rpy

    rng = np.random.default_rng(seed)
    out = {"s0": np.eye(4)}
    for i in range(1, n_sensors):
        ang = (i / max(n_sensors - 1, 1) - 0.5) * 0.6
        x = 3.5 * math.sin(ang)
        z = 3.5 * (1 - math.cos(ang))
        out[f"s{i}"] = from_xyz_rpy(
            x + rng.normal(0, 0.02),
            rng.normal(0, 0.05),
            z,
            rng.normal(0, 0.02),
            -ang + rng.normal(0, 0.02),
            rng.normal(0, 0.02),
        )
    return out


def run_speed(repeats: int) -> list[dict[str, Any]]:
    from ballcal.calibrate import calibrate_rig, joint_solve
    from ballcal.calibrate.synthetic import simulate_rig_tracks

    out = []
    for n_s, n_pts in ((4, 300), (16, 2000)):
        poses = _synthetic_rig(n_s, 0)
        depth = ("s1",)
        tracks, _, _ = simulate_rig_tracks(poses, depth_sensors=depth, n_points=n_pts, seed=0)
        t_spw, t_joint = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            calib = calibrate_rig(tracks, "s0", method="spw", paths="direct")
            t_spw.append(time.perf_counter() - t0)
            init = {n: s.final for n, s in calib.sensors.items()}
            t0 = time.perf_counter()
            joint_solve(tracks, "s0", detector_radius_m=0.12, depth_sensors=depth, initial=init)
            t_joint.append(time.perf_counter() - t0)
        out.append(
            {
                "sensors": n_s,
                "instants": n_pts,
                "spw_s": float(np.median(t_spw)),
                "joint_s": float(np.median(t_joint)),
                "ratio": float(np.median(t_joint) / np.median(t_spw)),
            }
        )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", default="lab4", help="comma-separated presets (default lab4)")
    parser.add_argument("--scenarios", default="clean", help=",".join(SCENARIOS))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument(
        "--cache",
        default=str(REPO / "bench" / ".cache" / "joint"),
        help="simulated logs and centres are kept here and reused",
    )
    parser.add_argument(
        "--detect-config",
        default=None,
        help="detect options YAML for the detection (default: the detector's defaults); "
        "the cache does not record it, so give it its own --cache",
    )
    parser.add_argument("--speed", action="store_true", help="also time the solve")
    parser.add_argument("--speed-only", action="store_true")
    parser.add_argument("--repeats", type=int, default=3, help="speed: repeats (median)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    for s in args.scenarios.split(","):
        if s not in SCENARIOS:
            parser.error(f"unknown scenario {s!r}: expected {', '.join(SCENARIOS)}")
    report: dict[str, Any] = {}
    if not args.speed_only:
        report.update(run_accuracy(args))
    if args.speed or args.speed_only:
        report["speed"] = run_speed(args.repeats)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    if "rows" in report:
        _print_accuracy(report, args.seeds)
    if "speed" in report:
        print("\nspeed (synthetic tracks, median of repeats; ratio = joint / SPW, same run)")
        print(f"{'sensors':>8} {'instants':>9} {'spw s':>8} {'joint s':>8} {'ratio':>7}")
        for r in report["speed"]:
            print(
                f"{r['sensors']:>8} {r['instants']:>9} {r['spw_s']:>8.3f} {r['joint_s']:>8.3f} "
                f"{r['ratio']:>7.1f}"
            )
    return 0


def _print_accuracy(report: dict[str, Any], seeds: int) -> None:
    rows = report["rows"]
    order = ["paper", "spw", "mpw", "mpw-refine", "joint"]
    keys = dict.fromkeys((r["rig"], r["scenario"]) for r in rows)
    for rig_name, scenario in keys:
        print(f"\n{rig_name}, {scenario}, {report['frames']} frames, {seeds} seeds")
        head = f"{'sensor':<10} {'method':<11} {'rot deg med':>11} {'max':>7}"
        print(f"{head} {'t mm med':>9} {'max':>7}")
        sensors = dict.fromkeys(
            r["sensor"] for r in rows if (r["rig"], r["scenario"]) == (rig_name, scenario)
        )
        for sensor in sensors:
            for method in order:
                r = next(
                    (
                        x
                        for x in rows
                        if (x["rig"], x["scenario"], x["sensor"], x["method"])
                        == (rig_name, scenario, sensor, method)
                    ),
                    None,
                )
                if r is None:
                    continue
                print(
                    f"{sensor:<10} {method:<11} {r['rot_err_deg_median']:>11.3f} "
                    f"{r['rot_err_deg_max']:>7.3f} {r['trans_err_mm_median']:>9.2f} "
                    f"{r['trans_err_mm_max']:>7.2f}"
                )
        h = next(
            (x for x in report["honesty"] if (x["rig"], x["scenario"]) == (rig_name, scenario)),
            None,
        )
        if h is not None:
            pct = " / ".join(f"{v:.1f}" for v in h["within_sigma_pct"])
            print(
                f"joint 1-sigma honesty: {pct} % of {h['samples']} normalised errors within "
                "1/2/3 sigma (68.3/95.4/99.7 if honest)"
            )
        est = next(
            (x for x in report["estimates"] if (x["rig"], x["scenario"]) == (rig_name, scenario)),
            None,
        )
        if est is not None:
            radii = [e["radius_m"] / e["detector_radius_m"] for e in est["per_seed"]]
            scales = [v for e in est["per_seed"] for v in e["depth_scale"].values()]
            clocks: dict[str, list[float]] = {}
            for e in est["per_seed"]:
                for n, v in e["time_offset_ms"].items():
                    clocks.setdefault(n, []).append(v)
            line = f"joint: {est['joint_s_median']:.2f} s per calibration (median)"
            line += f"; radius / rig radius median {np.median(radii):.4f} "
            line += f"[{min(radii):.4f}, {max(radii):.4f}]"
            if scales:
                line += f"; depth scale median {np.median(scales):.4f} "
                line += f"[{min(scales):.4f}, {max(scales):.4f}]"
            for n, v in clocks.items():
                line += f"; {n} clock {np.median(v):+.2f} ms [{min(v):+.2f}, {max(v):+.2f}]"
            print(line)


if __name__ == "__main__":
    sys.exit(main())
