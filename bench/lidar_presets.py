"""LiDAR presets end to end: ``ballcal demo --rig car|figure1`` over several seeds.

For each rig and seed the preset is simulated (``capture.simulate``, the demo's frame
count by default: 400 for these LiDAR rigs), detected (``detect.detect_log``) and
calibrated with the demo's defaults (``replay.pipeline.calibrate_centres``: SPW, MPW,
MPW-refine, the joint solve). Per sensor it prints the joint solve's rotation (deg) and
translation (mm) error against the simulator's truth, median and worst over the seeds,
against the issue's target (cameras and 3D LiDARs 0.1 deg / 5 mm, 2D LiDARs 0.3 deg / 10
mm); how often the sensor was marked unreliable; and how honest the joint solve's 6x6
pose covariance is: the normalised error ``e' Sigma^-1 e`` of ``e = (t_est - t_true,
log(R_est R_true'))`` (chi-square with 6 degrees of freedom if the covariance is right:
mean 6, median 5.35) and the translation error over its 1 sigma along the error's
direction.

Under it, the coverage of each sensor: its detections' 1 sigma spread along its own
axes and median range, and the joint solve's worst 1 sigma of translation and rotation
in its own axes (what a walk's spread and range are worth), and for 2D LiDARs what the
walk gave each (:func:`scan_geometry`: crossings, heights, range). ``--max-height M`` keeps
the walk within M of its dividing plane, ``--near-share F`` walks the nearest share F
of the view (1: all of it), for measuring that.

With ``--detections``, also each LiDAR's detections against the simulator's ball
(``/ground_truth/ball`` interpolated at each detection's stamp, mapped into the sensor
with its true pose), pooled over the seeds: the mean error along the line of sight
(a range bias or a sphere-fit bias) and along the ball's velocity (a timing or skew
bias) with their standard errors, the time offset that best explains the errors, and
chi-square / 3 of the errors against the detections' covariances (1 if they are
right); a 2D LiDAR's in ``(x, y, rho)`` against the true ``(p_x, p_y, sqrt(R^2 - p_z^2))``.

    .venv/bin/python bench/lidar_presets.py                       # car and figure1, 5 seeds
    .venv/bin/python bench/lidar_presets.py --rig car --seeds 10 --json
    .venv/bin/python bench/lidar_presets.py --cache-dir /tmp/lp   # keep the detected logs
    .venv/bin/python bench/lidar_presets.py --rig car --detections  # detection biases too
    .venv/bin/python bench/lidar_presets.py --rig car --frames 200 --near-share 1
    .venv/bin/python bench/lidar_presets.py --rig car --seeds 3 --scan-band 3  # a wider walk

``--cache-dir`` keeps each seed's simulated and detected logs and reuses them (the
calibration alone is rerun), for work on the calibration; without it they are written
to a temporary folder and removed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

TARGETS = {"lidar2d": (0.3, 10.0)}
"""Per modality (rotation deg, translation mm); every other sensor: DEFAULT_TARGET."""
DEFAULT_TARGET = (0.1, 5.0)
CHI2_6_MEDIAN = 5.348120627447116
CHI2_6_95 = 12.591587243743977


def _centres(
    rig_name: str,
    seed: int,
    frames: int,
    folder: Path,
    max_height_m: float | None = None,
    near_share: float | None = None,
    scan_band: float | None = None,
) -> tuple[Path, Path]:
    """(capture log, centres log) of one seed, simulated and detected unless present;
    ``max_height_m``: the walk kept within it of the dividing plane(s); ``near_share``:
    the share of the view it walks; ``scan_band``: how far (ball radii) it turns from
    the 2D LiDARs' scan planes (``capture.trajectory.walk``)."""
    from ballcal.capture import Scene, simulate
    from ballcal.capture.trajectory import walk
    from ballcal.detect import detect_log
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    tag = (
        f"{rig_name}-{frames}-{seed}"
        + ("" if max_height_m is None else f"-h{max_height_m:g}")
        + ("" if near_share is None else f"-n{near_share:g}")
        + ("" if scan_band is None else f"-b{scan_band:g}")
    )
    log = folder / f"{tag}.mcap"
    centres = folder / f"{tag}.centres.mcap"
    if not (log.exists() and centres.exists()):
        rig = load_rig(resolve_rig(rig_name))
        traj: Any = "walk"
        if max_height_m is not None or near_share is not None or scan_band is not None:
            floor = float(Scene.for_rig(rig, seed=seed).room_hi_m[1])
            rate = max(s.frame_rate_hz for s in rig.sensors if s.modality.is_camera)
            kw: dict[str, Any] = {"max_height_m": max_height_m}
            if near_share is not None:
                kw["near_share"] = near_share
            if scan_band is not None:
                kw["scan_band"] = scan_band
            traj = walk(rig, frames / rate, seed=seed, floor_y_m=floor, **kw)
        simulate(rig, log, frames=frames, seed=seed, trajectory=traj)
        detect_log(log, centres, detector="auto", workers=1)
    return log, centres


def coverage(centres: Any, pose: np.ndarray, cov6: np.ndarray, is_scan: bool) -> dict[str, Any]:
    """A sensor's detections' 1σ spread (m) along its own axes (a 2D LiDAR's z is 0: its
    scan plane) and median range, and the joint solve's worst 1σ in its own axes:
    translation (mm) and rotation (deg), with the axis (0, 1, 2) each is worst along."""
    rot = pose[:3, :3]
    out: dict[str, Any] = {
        "n": len(centres),
        "spread_m": [float(v) for v in centres.std(axis=0)],
        "range_m": float(np.median(np.linalg.norm(centres, axis=1))),
    }
    if is_scan:
        out["spread_m"][2] = 0.0
    for key, block, scale in (
        ("t_mm", cov6[:3, :3], 1e3),
        ("rot_deg", cov6[3:, 3:], 180 / math.pi),
    ):
        w, v = np.linalg.eigh(rot.T @ block @ rot)
        out[f"sigma_{key}"] = scale * math.sqrt(max(float(w[-1]), 0.0))
        out[f"sigma_{key}_axis"] = int(np.argmax(np.abs(v[:, -1])))
    return out


def _normalised(est: np.ndarray, true: np.ndarray, cov6: np.ndarray) -> tuple[float, float]:
    """(e' Sigma^-1 e over the 6 pose errors, |dt| / its 1 sigma along dt)."""
    from scipy.spatial.transform import Rotation

    dt = est[:3, 3] - true[:3, 3]
    dw = Rotation.from_matrix(est[:3, :3] @ true[:3, :3].T).as_rotvec()
    e = np.concatenate([dt, dw])
    m2 = float(e @ np.linalg.solve(cov6, e))
    n = dt / max(float(np.linalg.norm(dt)), 1e-12)
    sd_t = math.sqrt(max(float(n @ cov6[:3, :3] @ n), 1e-30))
    return m2, float(np.linalg.norm(dt)) / sd_t


def detection_errors(log: Path, centres: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per LiDAR of a simulated log: its detections' errors against the true ball, in
    the sensor frame: ``e`` (N, 3) (a 2D LiDAR's in x, y, rho), the unit line of sight
    ``u`` (N, 3), the ball's velocity ``v`` (N, 3, m/s), the covariances ``cov`` (N, 3, 3)."""
    from ballcal.calibrate.joint_scan import cut_radius, scan_observations
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses
    from ballcal.schemas import open_log, topics

    truth = ground_truth_poses(log)
    reader = open_log(log)
    rig = reader.require_rig()
    gt = sorted(
        (int(m.message.stamp_ns), tuple(m.message.centre_ref_m))
        for m in reader.messages(topics=[topics.GROUND_TRUTH_BALL])
    )
    gt_t = np.array([g[0] for g in gt], dtype=np.float64)
    gt_p = np.array([g[1] for g in gt])
    tracks = load_centres(centres)
    out: dict[str, dict[str, np.ndarray]] = {}

    def ball(t: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, gt_t, gt_p[:, k]) for k in range(3)], axis=1)

    for s in rig.sensors:
        if not s.modality.is_lidar or s.name not in tracks:
            continue
        tr = tracks[s.name]
        pose = truth[s.name]
        t = tr.stamps_ns.astype(np.float64)
        p = (ball(t) - pose[:3, 3]) @ pose[:3, :3]
        v = ((ball(t + 5e6) - ball(t - 5e6)) @ pose[:3, :3]) / 1e-2
        cov = tr.covariances_m2
        assert cov is not None
        if s.modality.value == "lidar2d":
            r = float(rig.ball.radius_m)
            obs, cov = scan_observations(tr.centres_m, cov, r)
            p = np.c_[p[:, :2], cut_radius(p[:, 2], r)[0]]
            v = np.c_[v[:, :2], np.zeros(len(v))]
            e = obs - p
            u = np.c_[p[:, :2], np.zeros(len(p))]
        else:
            e = tr.centres_m - p
            u = p.copy()
        u /= np.maximum(np.linalg.norm(u, axis=1), 1e-9)[:, None]
        out[s.name] = {"e": e, "u": u, "v": v, "cov": cov}
    return out


def scan_geometry(log: Path, centres: Path) -> dict[str, dict[str, Any]]:
    """Per 2D LiDAR of a simulated log, what its pose is determined from: the scans
    over the capture and those with a detection, how often the ball crossed its plane
    (sign changes of its true height, sampled at the scan rate), its detections by true
    height over the ball's radius (below 0.5: near the equator, where the cut circle's
    radius says little about the height; 0.5-0.8; 0.8 and over: near a pole) and their
    median range in the plane (m)."""
    from ballcal.capture.camera import ref_from_sensor_matrix
    from ballcal.replay.centres import load_centres
    from ballcal.schemas import open_log, topics

    reader = open_log(log)
    rig = reader.require_rig()
    gt = sorted(
        (int(m.message.stamp_ns), tuple(m.message.centre_ref_m))
        for m in reader.messages(topics=[topics.GROUND_TRUTH_BALL])
    )
    gt_t = np.array([g[0] for g in gt], dtype=np.float64)
    gt_p = np.array([g[1] for g in gt])
    tracks = load_centres(centres)
    r = float(rig.ball.radius_m)
    out: dict[str, dict[str, Any]] = {}
    for s in rig.sensors:
        if s.modality.value != "lidar2d":
            continue
        pose = ref_from_sensor_matrix(s)

        def height(t: np.ndarray, pose: np.ndarray = pose) -> np.ndarray:
            ball = np.stack([np.interp(t, gt_t, gt_p[:, k]) for k in range(3)], axis=1)
            return np.asarray((ball - pose[:3, 3]) @ pose[:3, :3], dtype=np.float64)

        t_scan = np.arange(gt_t[0], gt_t[-1], 1e9 / s.frame_rate_hz)
        z = height(t_scan)[:, 2]
        entry: dict[str, Any] = {
            "scans": int(t_scan.size),
            "crossings": int(np.sum(np.sign(z[1:]) != np.sign(z[:-1]))),
            "detections": 0,
            "bands": [0, 0, 0],
            "range_m": float("nan"),
        }
        if s.name in tracks:
            p = height(tracks[s.name].stamps_ns.astype(np.float64))
            a = np.abs(p[:, 2]) / r
            entry["detections"] = len(p)
            entry["bands"] = [int(np.sum(a < 0.5)), int(np.sum((a >= 0.5) & (a < 0.8)))]
            entry["bands"].append(int(np.sum(a >= 0.8)))
            entry["range_m"] = float(np.median(np.hypot(p[:, 0], p[:, 1])))
        out[s.name] = entry
    return out


def _scan_lines(res: dict[str, Any], summary: list[dict[str, Any]]) -> list[str]:
    """The 2D LiDARs' crossings table (:func:`scan_geometry`), medians over the seeds."""
    names = [n for n, m in res["modality"].items() if m == "lidar2d"]
    if not names:
        return []
    lines = [
        "2D LiDARs: what the walk gave each, median over the seeds (worst): scans with a "
        "detection of all scans, crossings of its plane, detections by true height / ball "
        "radius (< 0.5 near the equator | 0.5-0.8 | >= 0.8 near a pole), their median "
        "range in the plane, and the joint solve's worst 1 sigma (mm)",
        f"{'sensor':<13}| {'detected':>10} | crossings | {'<0.5 | 0.5-0.8 | >=0.8':>22} | "
        f"range m | 1 sigma t mm",
    ]
    sig = {s["sensor"]: [c["sigma_t_mm"] for c in s["coverage"]] for s in summary}
    for name in names:
        geo = [s["scan_geometry"][name] for s in res["seeds"] if name in s["scan_geometry"]]
        if not geo:
            continue
        bands = np.median([g["bands"] for g in geo], axis=0)
        st = sig.get(name) or [float("nan")]
        lines.append(
            f"{name:<13}| {np.median([g['detections'] for g in geo]):>4.0f} / "
            f"{np.median([g['scans'] for g in geo]):<3.0f} | "
            f"{np.median([g['crossings'] for g in geo]):>9.0f} | "
            f"{bands[0]:>4.0f} | {bands[1]:>7.0f} | {bands[2]:>5.0f}  | "
            f"{np.median([g['range_m'] for g in geo]):7.2f} | "
            f"{np.median(st):5.2f} ({max(st):5.2f})"
        )
    return lines


def _bias_lines(rig_name: str, pooled: dict[str, list[dict[str, np.ndarray]]]) -> list[str]:
    lines = [
        f"{rig_name}: LiDAR detections against the simulator's ball, pooled over the seeds "
        "(mean +- standard error, mm; a 2D LiDAR's line of sight in its plane)",
        f"{'sensor':<13}| {'n':>4} | {'along sight':>13} | {'along velocity':>14} | "
        f"{'time offset ms':>14} | chi2/3",
    ]
    for name, parts in pooled.items():
        e = np.concatenate([q["e"] for q in parts])
        u = np.concatenate([q["u"] for q in parts])
        v = np.concatenate([q["v"] for q in parts])
        cov = np.concatenate([q["cov"] for q in parts])
        sight = np.einsum("ni,ni->n", e, u)
        speed = np.linalg.norm(v, axis=1)
        vel = np.einsum("ni,ni->n", e, v / np.maximum(speed, 1e-9)[:, None])
        moving = speed > 0.05
        dt_ms = 1e3 * float(np.sum(e[moving] * v[moving]) / np.sum(v[moving] * v[moving]))
        dt_se = 1e3 * float(np.std(vel[moving] / speed[moving]) / math.sqrt(moving.sum()))
        chi2 = float(np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e))) / 3.0
        n = e.shape[0]

        def ms(x: np.ndarray, k: int = n) -> str:
            return f"{1e3 * x.mean():+5.2f} +- {1e3 * x.std() / math.sqrt(k):4.2f}"

        lines.append(
            f"{name:<13}| {n:>4} | {ms(sight):>13} | {ms(vel):>14} | "
            f"{dt_ms:+6.2f} +- {dt_se:4.2f} | {chi2:5.2f}"
        )
    return lines


def run_rig(
    rig_name: str,
    seeds: int,
    frames: int,
    cache: Path | None,
    detections: bool = False,
    max_height_m: float | None = None,
    near_share: float | None = None,
    scan_band: float | None = None,
) -> dict[str, Any]:
    """Every seed's joint errors per sensor of one preset (and, with ``detections``,
    the LiDAR detection bias lines under ``bias``)."""
    from ballcal.replay.centres import load_centres
    from ballcal.replay.evaluate import ground_truth_poses, pose_error
    from ballcal.replay.pipeline import RunOptions, calibrate_centres
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    rig = load_rig(resolve_rig(rig_name))
    per_seed: list[dict[str, Any]] = []
    pooled: dict[str, list[dict[str, np.ndarray]]] = {}
    with tempfile.TemporaryDirectory(prefix="ballcal-lidar-presets-") as tmp:
        folder = cache if cache is not None else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for seed in range(seeds):
            log, centres = _centres(
                rig_name, seed, frames, folder, max_height_m, near_share, scan_band
            )
            tracks = load_centres(centres)
            if detections:
                for name, part in detection_errors(log, centres).items():
                    pooled.setdefault(name, []).append(part)
            calib = calibrate_centres(centres, rig, RunOptions(quiet=True))
            truth = ground_truth_poses(log)
            row: dict[str, Any] = {
                "seed": seed,
                "sensors": {},
                "warnings": list(calib.warnings),
                "scan_geometry": scan_geometry(log, centres),
            }
            for name, sc in calib.sensors.items():
                est = sc.final
                err = pose_error(est, truth[name])
                entry: dict[str, Any] = {
                    "method": sc.method,
                    "rot_err_deg": err.rot_err_deg,
                    "trans_err_mm": err.trans_err_mm,
                    "unreliable": sc.unreliable is not None,
                }
                if calib.joint is not None and name in calib.joint.sensors:
                    js = calib.joint.sensors[name]
                    m2, t_ratio = _normalised(est, truth[name], js.covariance)
                    entry.update(
                        {
                            "nees6": m2,
                            "t_over_sigma": t_ratio,
                            "t_sigma_mm": max(js.t_sigma_mm),
                            "rot_sigma_deg": math.degrees(
                                math.sqrt(max(np.linalg.eigvalsh(js.covariance[3:, 3:])[-1], 0))
                            ),
                            "coverage": coverage(
                                tracks[name].centres_m,
                                truth[name],
                                js.covariance,
                                rig.sensor(name).modality.value == "lidar2d",
                            ),
                        }
                    )
                row["sensors"][name] = entry
            for name in calib.uncalibrated:
                row["sensors"][name] = {"uncalibrated": True}
            per_seed.append(row)
    modality = {s.name: s.modality.value for s in rig.sensors}
    bias = _bias_lines(rig_name, pooled) if detections else []
    return {
        "rig": rig_name,
        "frames": frames,
        "max_height_m": max_height_m,
        "near_share": near_share,
        "scan_band": scan_band,
        "modality": modality,
        "seeds": per_seed,
        "bias": bias,
    }


def summarise(res: dict[str, Any]) -> list[dict[str, Any]]:
    """Per sensor: median and worst errors over the seeds, target, met, marks, NEES."""
    names = [n for n in res["modality"] if any(n in s["sensors"] for s in res["seeds"])]
    out = []
    for name in names:
        rows = [s["sensors"].get(name, {"uncalibrated": True}) for s in res["seeds"]]
        ok = [r for r in rows if not r.get("uncalibrated")]
        rot = np.array([r["rot_err_deg"] for r in ok])
        tr = np.array([r["trans_err_mm"] for r in ok])
        target = TARGETS.get(res["modality"][name], DEFAULT_TARGET)
        nees = np.array([r["nees6"] for r in ok if "nees6" in r])
        out.append(
            {
                "sensor": name,
                "modality": res["modality"][name],
                "calibrated": len(ok),
                "seeds": len(rows),
                "rot_median_deg": float(np.median(rot)) if ok else None,
                "rot_worst_deg": float(rot.max()) if ok else None,
                "t_median_mm": float(np.median(tr)) if ok else None,
                "t_worst_mm": float(tr.max()) if ok else None,
                "target": target,
                "met": int(np.sum((rot <= target[0]) & (tr <= target[1]))),
                "unreliable": int(sum(bool(r.get("unreliable")) for r in ok)),
                "nees6_median": float(np.median(nees)) if nees.size else None,
                "nees6_mean": float(np.mean(nees)) if nees.size else None,
                "nees6_over_95": int(np.sum(nees > CHI2_6_95)),
                "nees6": [float(v) for v in nees],
                "coverage": [r["coverage"] for r in ok if "coverage" in r],
                "per_seed": [
                    None
                    if r.get("uncalibrated")
                    else (r["rot_err_deg"], r["trans_err_mm"], bool(r["unreliable"]))
                    for r in rows
                ],
            }
        )
    return out


def table(res: dict[str, Any], summary: list[dict[str, Any]]) -> str:
    n = len(res["seeds"])
    lines = [
        f"{res['rig']}: joint-solve error over {n} seeds x {res['frames']} frames"
        + (
            ""
            if res.get("max_height_m") is None
            else f" (walk within {res['max_height_m']:g} m of the dividing plane)"
        )
        + (
            ""
            if res.get("near_share") is None
            else f" (walk over the nearest {res['near_share']:g} of the view)"
        )
        + (
            ""
            if res.get("scan_band") is None
            else f" (walk turning within {res['scan_band']:g} ball radii of the scan planes)"
        )
        + " "
        "(median / worst); met = seeds within the target; NEES: e' Sigma^-1 e of the "
        f"6 pose errors, median (chi2_6: {CHI2_6_MEDIAN:.2f}) and how many above the chi2_6 "
        f"95 % point {CHI2_6_95:.1f} (expected 5 %)",
        f"{'sensor':<13}| {'modality':<8}| {'rot deg med/worst':>17} | {'t mm med/worst':>14} | "
        f"{'target':>10} | met | unrel | NEES med | >95%",
    ]
    for s in summary:
        if s["calibrated"] == 0:
            lines.append(f"{s['sensor']:<13}| {s['modality']:<8}| not calibrated in any seed")
            continue
        tgt = f"{s['target'][0]:g}/{s['target'][1]:g}"
        nees = "-" if s["nees6_median"] is None else f"{s['nees6_median']:.1f}"
        lines.append(
            f"{s['sensor']:<13}| {s['modality']:<8}| {s['rot_median_deg']:7.3f} / "
            f"{s['rot_worst_deg']:5.3f} | {s['t_median_mm']:5.1f} / {s['t_worst_mm']:5.1f} | "
            f"{tgt:>10} | {s['met']}/{s['seeds']} | {s['unreliable']:>5} | {nees:>8} | "
            f"{s['nees6_over_95']:>4}"
        )
    lines.append(
        "coverage: the detections' 1 sigma spread along the sensor's own axes (m; LiDARs x "
        "forward, y left, z up; cameras x right, y down, z forward; a 2D LiDAR's in its plane) "
        "and the joint solve's worst 1 sigma (sensor axes; the axis it is worst along), "
        "median over the seeds (worst)"
    )
    lines.append(
        f"{'sensor':<13}| {'detections':>10} | {'spread x / y / z m':>18} | {'range m':>7} | "
        f"{'1 sigma t mm':>16} | {'1 sigma rot deg':>18}"
    )
    axes = "xyz"
    for s in summary:
        cov = s["coverage"]
        if not cov:
            continue
        spread = np.median([c["spread_m"] for c in cov], axis=0)
        st = [c["sigma_t_mm"] for c in cov]
        sr = [c["sigma_rot_deg"] for c in cov]
        ax_t = axes[int(np.bincount([c["sigma_t_mm_axis"] for c in cov], minlength=3).argmax())]
        ax_r = axes[int(np.bincount([c["sigma_rot_deg_axis"] for c in cov], minlength=3).argmax())]
        lines.append(
            f"{s['sensor']:<13}| {np.median([c['n'] for c in cov]):>10.0f} | "
            f"{spread[0]:4.2f} / {spread[1]:4.2f} / {spread[2]:4.2f}    | "
            f"{np.median([c['range_m'] for c in cov]):7.1f} | "
            f"{np.median(st):5.2f} ({max(st):5.2f}) {ax_t} | "
            f"{np.median(sr):6.3f} ({max(sr):6.3f}) {ax_r}"
        )
    lines.append("per seed (rot deg / t mm, U = marked unreliable, - = not calibrated):")
    for s in summary:
        cells = [
            "-" if c is None else f"{c[0]:.3f}/{c[1]:.1f}{' U' if c[2] else ''}"
            for c in s["per_seed"]
        ]
        lines.append(f"  {s['sensor']:<13} " + "  ".join(cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", action="append", help="preset (repeatable; default: car and figure1)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per rig (default 5)")
    ap.add_argument(
        "--frames",
        type=int,
        default=None,
        help="frames per seed (default: the demo's, ballcal.replay.commands.demo.default_frames)",
    )
    ap.add_argument(
        "--cache-dir", type=Path, default=None, help="keep and reuse the logs here (default: none)"
    )
    ap.add_argument(
        "--detections", action="store_true", help="also the LiDAR detections' biases vs truth"
    )
    ap.add_argument(
        "--max-height",
        type=float,
        default=None,
        help="keep the walk within this many metres of its dividing plane (the 2D LiDARs' "
        "scan plane, else the middle of the 3D LiDARs' view), to see what height spread is "
        "worth (default: the whole view)",
    )
    ap.add_argument(
        "--near-share",
        type=float,
        default=None,
        help="walk the nearest share of the view (1: all of it; default: the walk's own, "
        "capture.trajectory.WALK_NEAR_SHARE)",
    )
    ap.add_argument(
        "--scan-band",
        type=float,
        default=None,
        help="turn the walk within this many ball radii of the 2D LiDARs' scan planes "
        "(default: the walk's own, capture.trajectory.WALK_SCAN_BAND)",
    )
    ap.add_argument("--json", action="store_true", help="print JSON instead of tables")
    args = ap.parse_args(argv)
    rigs = args.rig or ["car", "figure1"]
    t0 = time.monotonic()
    docs = []
    for name in rigs:
        frames = args.frames
        if frames is None:
            from ballcal.replay.commands.demo import default_frames
            from ballcal.replay.presets import resolve_rig
            from ballcal.schemas import load_rig

            frames = default_frames(load_rig(resolve_rig(name)))
        res = run_rig(
            name,
            args.seeds,
            frames,
            args.cache_dir,
            args.detections,
            args.max_height,
            args.near_share,
            args.scan_band,
        )
        summ = summarise(res)
        docs.append({"result": res, "summary": summ})
        if not args.json:
            print(table(res, summ), flush=True)
            if scan := _scan_lines(res, summ):
                print("\n".join(scan))
            if res["bias"]:
                print("\n".join(res["bias"]))
            print()
    if args.json:
        print(json.dumps(docs, indent=1))
    else:
        print(f"done in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
