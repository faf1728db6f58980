"""Benchmark: the whole SPW + Chauvenet + MPW + MPW-refine pipeline, speed and accuracy.

Speed: ``calibrate.calibrate_rig`` on seeded synthetic tracks (4 sensors ×
100 points from ``rigs/lab4.yaml``, then 8 and 16 sensors), against a baseline
measured in the same run — three bare SPW fits (the reference pairs, no
Chauvenet). Best of ``--repeat`` runs.

Accuracy: rotation error (degrees, geodesic) and translation error (mm) against
the rig's ground-truth ``ref_from_sensor``, RMS over sensors and ``--seeds``
seeded data sets, per method (raw SPW without Chauvenet, SPW, MPW with each
combine, MPW-refine with the paper's and the Chauvenet removal rule).

Optionally (``--sim DIR``), the same on the simulator + detector: every
``DIR/NAME.centres.mcap`` with its capture log ``DIR/NAME.mcap`` (from
``ballcal simulate`` and ``ballcal detect``), scored against the capture's
``/ground_truth/tf_static``, per association (nearest stamp, interpolation).

    .venv/bin/python bench/calibrate_pipeline.py [--json] [--repeat 30] [--seeds 30] [--sim DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from ballcal.calibrate import CalibrationOptions, calibrate_rig, fit_pairwise, simulate_tracks
from ballcal.calibrate.transforms import from_xyz_rpy, rotation_angle_rad
from ballcal.schemas import load_rig

PAPER_RULES = CalibrationOptions(method="mpw-refine", association="stamps", refine_rule="paper")
"""The paper's pairing and refinement rule (with the gross gate and covariance weights)."""

RIGS = Path(__file__).resolve().parent.parent / "rigs"
NOISE_LAB4 = {"rgb": 0.004, "mono": 0.004, "ir": 0.010, "depth": 0.006}


def truth_of(rig_file: str) -> tuple[str, dict[str, np.ndarray]]:
    rig = load_rig(RIGS / rig_file)
    return rig.reference, {
        s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor
    }


def ring_rig(n: int) -> tuple[str, dict[str, np.ndarray]]:
    """N sensors on a 2 m arc looking at the working volume (for scaling rows)."""
    out = {"s0": np.eye(4)}
    for i in range(1, n):
        a = np.radians(-40 + 80 * i / max(n - 1, 1))
        out[f"s{i}"] = from_xyz_rpy(
            2.5 * np.sin(a), 0.1 * (i % 3), 2.5 * (1 - np.cos(a)), 0.0, a, 0.02 * i
        )
    return "s0", out


def best_ms(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def speed(repeat: int) -> list[dict[str, Any]]:
    ref, truth = truth_of("lab4.yaml")
    tracks, _ = simulate_tracks(
        truth, n_points=100, noise_m=NOISE_LAB4, outlier_fraction=0.05, seed=1
    )
    pts = {n: t.centres_m for n, t in tracks.items()}

    def baseline() -> None:
        for n in truth:
            if n != ref:
                fit_pairwise(pts[ref], pts[n])

    rows = [
        {
            "case": "baseline: 3 x SPW (reference pairs, no Chauvenet)",
            "ms": best_ms(baseline, repeat),
        }
    ]
    rows.append(
        {
            "case": "calibrate_rig 4 sensors x 100 pts (SPW+Chauvenet+MPW+refine)",
            "ms": best_ms(lambda: calibrate_rig(tracks, ref, PAPER_RULES), repeat),
        }
    )
    for n in (8, 16):
        r, tr = ring_rig(n)
        tk, _ = simulate_tracks(tr, n_points=100, noise_m=0.005, outlier_fraction=0.05, seed=2)
        rows.append(
            {
                "case": f"calibrate_rig {n} sensors x 100 pts (all-paths DP)",
                "ms": best_ms(
                    lambda tk=tk, r=r: calibrate_rig(tk, r, PAPER_RULES), max(1, repeat // 10)
                ),
            }
        )
    base = rows[0]["ms"]
    for row in rows:
        row["ratio"] = row["ms"] / base
    return rows


def accuracy(seeds: int) -> list[dict[str, Any]]:
    variants: list[tuple[str, str, dict[str, Any]]] = [
        (
            "SPW raw (no outlier removal)",
            "spw",
            {"chauvenet_iterations": 0, "gross_outlier_rel": None},
        ),
        ("SPW Chauvenet only (paper)", "spw", {"gross_outlier_rel": None}),
        ("SPW", "spw", {}),
        ("MPW svd", "mpw", {}),
        ("MPW euler", "mpw", {"combine": "euler"}),
        ("MPW quaternion", "mpw", {"combine": "quaternion"}),
        ("MPW svd length2", "mpw", {"paths": "length2"}),
        ("MPW-refine (paper rule)", "mpw-refine", {}),
        ("MPW-refine (chauvenet rule)", "mpw-refine", {"refine_rule": "chauvenet"}),
    ]
    rows = []
    for rig_file in ("lab4.yaml", "atlascar2.yaml"):
        ref, truth = truth_of(rig_file)
        noise = NOISE_LAB4 if rig_file == "lab4.yaml" else 0.01
        errs: dict[str, list[tuple[float, float]]] = {v[0]: [] for v in variants}
        for seed in range(seeds):
            tracks, _ = simulate_tracks(
                truth, n_points=100, noise_m=noise, outlier_fraction=0.05, seed=seed
            )
            for label, method, kw in variants:
                res = calibrate_rig(tracks, ref, PAPER_RULES, method=method, **kw)
                for name, s in res.sensors.items():
                    t = s.ref_from_sensor[method]
                    deg = float(np.degrees(rotation_angle_rad(t[:3, :3], truth[name][:3, :3])))
                    mm = float(1e3 * np.linalg.norm(t[:3, 3] - truth[name][:3, 3]))
                    errs[label].append((deg, mm))
        for label, _, _ in variants:
            e = np.array(errs[label])
            rows.append(
                {
                    "rig": rig_file,
                    "variant": label,
                    "rot_rms_deg": float(np.sqrt(np.mean(e[:, 0] ** 2))),
                    "trans_rms_mm": float(np.sqrt(np.mean(e[:, 1] ** 2))),
                    "rot_max_deg": float(e[:, 0].max()),
                    "trans_max_mm": float(e[:, 1].max()),
                }
            )
    return rows


def sim_accuracy(folder: Path) -> list[dict[str, Any]]:
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses
    from ballcal.schemas import open_log

    variants: list[tuple[str, str, dict[str, Any]]] = [
        ("SPW Chauvenet only (paper)", "spw", {"gross_outlier_rel": None}),
        ("SPW", "spw", {}),
        ("MPW svd", "mpw", {}),
        ("MPW-refine (paper rule)", "mpw-refine", {}),
        ("MPW-refine (chauvenet rule)", "mpw-refine", {"refine_rule": "chauvenet"}),
    ]
    rows = []
    for centres in sorted(folder.glob("*.centres.mcap")):
        capture = centres.with_name(centres.name.replace(".centres.mcap", ".mcap"))
        if not capture.exists():
            continue
        truth = ground_truth_poses(capture)
        rig = open_log(centres).require_rig()
        tracks = load_centres(centres)
        for assoc in ("stamps", "interpolate"):
            for label, method, kw in variants:
                res = calibrate_rig(
                    tracks, rig.reference, PAPER_RULES, method=method, association=assoc, **kw
                )
                for name, sres in res.sensors.items():
                    t = sres.ref_from_sensor[method]
                    rows.append(
                        {
                            "log": centres.name.replace(".centres.mcap", ""),
                            "association": assoc,
                            "variant": label,
                            "sensor": name,
                            "points": sres.points_used[method],
                            "rot_deg": float(
                                np.degrees(rotation_angle_rad(t[:3, :3], truth[name][:3, :3]))
                            ),
                            "trans_mm": float(1e3 * np.linalg.norm(t[:3, 3] - truth[name][:3, 3])),
                        }
                    )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--sim", type=Path, default=None, help="folder of simulated+detected logs")
    args = ap.parse_args()
    sp = speed(args.repeat)
    acc = accuracy(args.seeds)
    sim = sim_accuracy(args.sim) if args.sim is not None else []
    if args.json:
        print(json.dumps({"speed": sp, "accuracy": acc, "simulated": sim}, indent=1))
        return
    print(f"{'case':<64}{'ms':>10}{'x baseline':>12}")
    for r in sp:
        print(f"{r['case']:<64}{r['ms']:10.2f}{r['ratio']:12.1f}")
    print()
    print(
        f"accuracy vs ground truth: {args.seeds} seeds x 100 points, 5% outliers of 25 cm "
        "(lab4: noise 4/4/10/6 mm per axis rgb/mono/ir/depth; atlascar2: 10 mm)"
    )
    print(
        f"{'rig':<16}{'variant':<30}{'rot rms deg':>12}{'t rms mm':>10}{'rot max':>9}{'t max':>8}"
    )
    for r in acc:
        print(
            f"{r['rig']:<16}{r['variant']:<30}{r['rot_rms_deg']:12.3f}{r['trans_rms_mm']:10.2f}"
            f"{r['rot_max_deg']:9.3f}{r['trans_max_mm']:8.1f}"
        )
    if sim:
        print_sim(sim)


def print_sim(rows: list[dict[str, Any]]) -> None:
    """Per log/association/variant: RMS over sensors, and the worst sensor."""
    print()
    print("simulator + detector (ballcal simulate | detect), vs /ground_truth/tf_static")
    print(
        f"{'log':<14}{'association':<13}{'variant':<30}{'rot rms deg':>12}{'t rms mm':>10}  worst"
    )
    keys: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        keys.setdefault((r["log"], r["association"], r["variant"]), []).append(r)
    for (log, assoc, variant), rs in keys.items():
        rot = np.sqrt(np.mean([r["rot_deg"] ** 2 for r in rs]))
        tr = np.sqrt(np.mean([r["trans_mm"] ** 2 for r in rs]))
        worst = max(rs, key=lambda r: r["trans_mm"])
        print(
            f"{log:<14}{assoc:<13}{variant:<30}{rot:12.3f}{tr:10.1f}  "
            f"{worst['sensor']} {worst['trans_mm']:.0f} mm ({worst['points']} pts)"
        )


if __name__ == "__main__":
    main()
