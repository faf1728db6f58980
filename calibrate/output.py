"""Calibration results as plain data: YAML/JSON documents, a terminal report, tf2 lines.

Pure (no file I/O): callers write the returned text. Conventions in every
document: ``parent_from_child`` maps child-frame points into the parent
(reference) frame, metres; ``rpy_deg`` is ``[roll, pitch, yaw]`` in degrees with
``R = Rz(yaw)·Ry(pitch)·Rx(roll)`` (ROS and rig-YAML convention; the paper's
``(φ, θ, ψ)`` = (yaw, pitch, roll)); ``quat_xyzw`` is scalar-last.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.joint import JointResult, JointSensor
from ballcal.calibrate.rig_calibration import (
    ResidualStats,
    RigCalibration,
    SensorCalibration,
    Table7,
)
from ballcal.calibrate.transforms import quat_xyzw_from_matrix, rpy_angles

FORMAT_VERSION = 1


def _r(x: float, nd: int = 9) -> float:
    return float(round(float(x), nd))


def pose_fields(parent_from_child: npt.ArrayLike) -> dict[str, Any]:
    """``parent_from_child`` (4×4 rows), ``t_m``, ``rpy_deg`` [roll, pitch, yaw], ``quat_xyzw``."""
    m = np.asarray(parent_from_child, dtype=np.float64)
    phi, theta, psi = (math.degrees(a) for a in rpy_angles(m[:3, :3]))
    q = quat_xyzw_from_matrix(m[:3, :3])
    return {
        "parent_from_child": [[_r(v, 12) for v in row] for row in m],
        "t_m": [_r(v) for v in m[:3, 3]],
        "rpy_deg": [_r(psi, 7), _r(theta, 7), _r(phi, 7)],
        "quat_xyzw": [_r(v, 12) for v in q],
    }


def residual_fields(stats: ResidualStats) -> dict[str, Any]:
    """Residual statistics: eq. 24 relative errors in percent, distances in millimetres."""
    return {
        "points": stats.n_points,
        "mean_rel_error_pct": _r(100 * stats.mean_rel, 6),
        "std_rel_error_pct": _r(100 * stats.std_rel, 6),
        "rms_rel_error_pct": _r(100 * stats.rms_rel, 6),
        "rms_mm": _r(1e3 * stats.rms_m, 4),
        "max_mm": _r(1e3 * stats.max_m, 4),
    }


def joint_fields(js: JointSensor) -> dict[str, Any]:
    """The joint solve's uncertainty and diagnostics of one sensor."""
    return {
        "uncertainty": {
            "t_sigma_mm": [_r(v, 4) for v in js.t_sigma_mm],
            "rpy_sigma_deg": [_r(v, 6) for v in js.rpy_sigma_deg],
            "covariance_6x6": [[float(f"{v:.6e}") for v in row] for row in js.covariance],
            "covariance_convention": (
                "[t_x, t_y, t_z] m and rotation vector rad about the parent frame's axes, "
                "of the error T_est * T_true^-1"
            ),
        },
        "joint_residuals": {
            "detections": js.n_detections,
            "used": js.n_used,
            "gross_outliers": js.n_gross,
            "downweighted": js.n_downweighted,
            "rms_mm": _r(js.rms_mm, 4),
            "lateral_rms_mm": _r(js.lateral_rms_mm, 4),
            "range_rms_mm": _r(js.range_rms_mm, 4),
            "bearing_rms_px": None if js.bearing_rms_px is None else _r(js.bearing_rms_px, 4),
            "noise_scale": _r(js.noise_scale, 4),
            "whitened_rms": _r(js.whitened_rms, 4),
        },
        "depth_scale": None if js.depth_scale is None else _r(js.depth_scale, 7),
        "depth_scale_sigma": (
            None if js.depth_scale_sigma is None else float(f"{js.depth_scale_sigma:.3e}")
        ),
        "time_offset_sigma_ms": (
            None if js.time_offset_sigma_ns is None else _r(js.time_offset_sigma_ns / 1e6, 4)
        ),
        "weakest_link": (
            None
            if js.weakest_link is None
            else {"pair": list(js.weakest_link[:2]), "shared_samples": js.weakest_link[2]}
        ),
    }


def sensor_document(s: SensorCalibration, joint: JointSensor | None = None) -> dict[str, Any]:
    """One sensor's entry: the final pose plus every method's pose and residuals (and,
    from a joint solve, its uncertainty, depth scale and clock)."""
    doc: dict[str, Any] = {
        "sensor": s.sensor,
        "parent_frame": s.parent_frame,
        "child_frame": s.child_frame,
        "method": s.method,
        "status": "unreliable" if s.unreliable else "calibrated",
        "unreliable_reason": s.unreliable,
        **pose_fields(s.final),
        "points_used": s.points_used.get(s.method, 0),
        "residuals": residual_fields(s.residuals[s.method]) if s.method in s.residuals else None,
        "paths_combined": s.n_paths,
        "trajectory_conditioning": None if s.conditioning is None else _r(s.conditioning, 6),
        "time_offset_ms": None if s.time_offset_ns is None else _r(s.time_offset_ns / 1e6, 3),
        "scale_vs_reference": (
            None if s.scale_vs_reference is None else _r(s.scale_vs_reference, 6)
        ),
    }
    if joint is not None:
        doc.update(joint_fields(joint))
    doc["methods"] = {
        m: {
            **pose_fields(t),
            "points_used": s.points_used.get(m, 0),
            "residuals": residual_fields(s.residuals[m]) if m in s.residuals else None,
        }
        for m, t in s.ref_from_sensor.items()
    }
    if s.table7 is not None:
        t7 = s.table7
        doc["table7"] = {
            "stages": ["raw", "chauvenet", "mpw_based_removal"],
            "total_points": list(t7.points),
            "mean_error_pct": [_r(v, 6) for v in t7.mean_error_pct],
            "stdev_pct": [_r(v, 6) for v in t7.stdev_pct],
            "mpw_mean_error_pct": [_r(v, 6) for v in t7.mpw_mean_error_pct],
            "mpw_stdev_pct": [_r(v, 6) for v in t7.mpw_stdev_pct],
            "mean_reduction_factor": _r(t7.mean_reduction, 6),
            "stdev_reduction_factor": _r(t7.stdev_reduction, 6),
        }
    return doc


def calibration_document(result: RigCalibration, *, source: str = "") -> dict[str, Any]:
    """The whole calibration as a JSON/YAML-ready mapping."""
    return {
        "ballcal_calibration": FORMAT_VERSION,
        "conventions": {
            "transform": "parent_from_child maps child-frame points into the parent frame",
            "units": "metres, degrees (names ending _deg)",
            "rpy_deg": "[roll, pitch, yaw], R = Rz(yaw) Ry(pitch) Rx(roll)",
            "quat_xyzw": "x, y, z, w (scalar last)",
        },
        "source": source,
        "reference": result.reference,
        "method": result.method,
        "parameters": result.parameters,
        **_joint_top(result.joint),
        "sensors": [
            sensor_document(s, None if result.joint is None else result.joint.sensors.get(n))
            for n, s in result.sensors.items()
        ],
        "uncalibrated": list(result.uncalibrated),
        "skipped_pairs": [
            {
                "parent": p.parent,
                "child": p.child,
                "common_samples": p.n_common,
                "reason": p.reason,
            }
            for p in result.skipped_pairs
        ],
        "warnings": list(result.warnings),
        "tf2_static_transform_publisher": tf2_commands(result),
    }


def _joint_top(joint: JointResult | None) -> dict[str, Any]:
    if joint is None:
        return {}
    return {
        "ball_radius_m": None if joint.radius_m is None else _r(joint.radius_m, 7),
        "ball_radius_sigma_m": (
            None if joint.radius_sigma_m is None else float(f"{joint.radius_sigma_m:.3e}")
        ),
        "ball_radius_estimated": joint.radius_estimated,
        "detector_ball_radius_m": (
            None if joint.detector_radius_m is None else _r(joint.detector_radius_m, 7)
        ),
        "joint_solve": {
            "instants": int(joint.knot_stamps_ns.size),
            "iterations": joint.iterations,
            "reweighting_rounds": joint.rounds,
            "cost": _r(joint.cost, 6),
        },
        "pair_consistency": [
            {
                "parent": p.parent,
                "child": p.child,
                "effective_samples": p.n_effective,
                "d_t_mm": _r(p.d_t_mm, 3),
                "d_rot_deg": _r(p.d_rot_deg, 5),
                "sigma_t_mm": _r(p.sigma_t_mm, 3),
                "sigma_rot_deg": _r(p.sigma_rot_deg, 5),
                "ratio": _r(p.ratio, 3),
            }
            for p in joint.consistency
        ],
    }


def to_json(result: RigCalibration, *, source: str = "") -> str:
    """The calibration document as indented JSON text."""
    return json.dumps(calibration_document(result, source=source), indent=2) + "\n"


def to_yaml(result: RigCalibration, *, source: str = "") -> str:
    """The calibration document as YAML text (block style, keys in document order; number
    lists as flow rows, text lists one plain string per line, never folded)."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        pass

    def _list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
        # numbers in one flow row; text (tf2 lines, warnings) one item per line
        flat = all(not isinstance(v, list | dict | str) for v in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)

    _Dumper.add_representer(list, _list)
    return str(
        yaml.dump(
            calibration_document(result, source=source),
            Dumper=_Dumper,
            sort_keys=False,
            default_flow_style=False,
            width=1 << 16,  # never fold a line: each tf2 command stays one copyable string
            allow_unicode=True,
        )
    )


def tf2_commands(result: RigCalibration) -> list[str]:
    """One ``ros2 run tf2_ros static_transform_publisher …`` line per calibrated sensor."""
    lines = []
    for s in result.sensors.values():
        m = s.final
        q = quat_xyzw_from_matrix(m[:3, :3])
        x, y, z = (f"{v:.6f}" for v in m[:3, 3])
        qx, qy, qz, qw = (f"{v:.9f}" for v in q)
        lines.append(
            "ros2 run tf2_ros static_transform_publisher "
            f"--x {x} --y {y} --z {z} --qx {qx} --qy {qy} --qz {qz} --qw {qw} "
            f"--frame-id {s.parent_frame} --child-frame-id {s.child_frame}"
        )
    return lines


def report_table(result: RigCalibration) -> str:
    """A plain-text report: per sensor pose, points, residuals, Table 7 figures."""
    out = [
        f"reference {result.reference}   method {result.method}   "
        f"paths {result.parameters.get('paths')}   combine {result.parameters.get('combine')}",
        "",
        f"{'sensor':<12}{'method':<12}{'x_m':>9}{'y_m':>9}{'z_m':>9}"
        f"{'roll_deg':>10}{'pitch_deg':>10}{'yaw_deg':>10}{'points':>8}{'mean_e%':>9}"
        f"{'rms_mm':>9}",
    ]
    for s in result.sensors.values():
        first = True
        for m in ("spw", "mpw", "mpw-refine", "joint"):
            if m not in s.ref_from_sensor:
                continue
            f = pose_fields(s.ref_from_sensor[m])
            res = s.residuals.get(m)
            mark = "*" if m == s.method else " "
            mean = f"{100 * res.mean_rel:9.3f}" if res else f"{'-':>9}"
            rms = f"{1e3 * res.rms_m:9.2f}" if res else f"{'-':>9}"
            out.append(
                f"{s.sensor if first else '':<12}"
                f"{m + mark:<12}"
                + "".join(f"{v:9.4f}" for v in f["t_m"])
                + "".join(f"{v:10.3f}" for v in f["rpy_deg"])
                + f"{s.points_used.get(m, 0):8d}{mean}{rms}"
            )
            first = False
    t7_rows: list[tuple[str, Table7]] = []
    for n, s in result.sensors.items():
        if s.table7 is not None:
            t7_rows.append((n, s.table7))
    if t7_rows:
        out += ["", "Table 7 (SPW eq. 24 error, %): raw -> Chauvenet -> MPW-based removal"]
        out.append(
            f"{'sensor':<12}{'points':>16}{'mean error %':>24}{'stdev %':>24}{'reduction':>14}"
        )
        for n, t7 in t7_rows:
            pts = "/".join(str(p) for p in t7.points)
            mean = "/".join(f"{v:.2f}" for v in t7.mean_error_pct)
            std = "/".join(f"{v:.2f}" for v in t7.stdev_pct)
            red = f"{100 * t7.mean_reduction:.0f}%/{100 * t7.stdev_reduction:.0f}%"
            out.append(f"{n:<12}{pts:>16}{mean:>24}{std:>24}{red:>14}")
    if result.joint is not None:
        out += ["", *joint_report(result.joint)]
    if result.skipped_pairs:
        out += ["", "skipped pairs:"]
        out += [f"  {p.parent}/{p.child}: {p.reason}" for p in result.skipped_pairs]
    if result.uncalibrated:
        out += ["", f"not calibrated (no path to the reference): {', '.join(result.uncalibrated)}"]
    if result.warnings:
        out += ["", "warnings:"] + [f"  {w}" for w in result.warnings]
    out.append("")
    return "\n".join(out)


def joint_report(joint: JointResult) -> list[str]:
    """Report lines of a joint solve: 1σ, residuals, noise scale, depth scale, clock."""
    radius = "" if joint.radius_m is None else f", ball radius {1e3 * joint.radius_m:.2f} mm"
    if joint.radius_estimated and joint.radius_sigma_m is not None:
        radius += f" ± {1e3 * joint.radius_sigma_m:.2f} (estimated)"
    out = [
        f"joint solve: {joint.knot_stamps_ns.size} instants, {joint.iterations} iterations{radius}",
        f"{'sensor':<12}{'sig_t_mm (x y z)':>22}{'sig_rpy_deg (r p y)':>26}{'used':>7}"
        f"{'rms_px':>8}{'rms_mm':>8}{'noise':>7}{'depth_k':>9}{'clock_ms':>10}",
    ]
    for n, js in joint.sensors.items():
        st = " ".join(f"{v:6.2f}" for v in js.t_sigma_mm)
        sr = " ".join(f"{v:7.4f}" for v in js.rpy_sigma_deg)
        px = f"{js.bearing_rms_px:8.3f}" if js.bearing_rms_px is not None else f"{'-':>8}"
        dk = f"{js.depth_scale:9.4f}" if js.depth_scale is not None else f"{'-':>9}"
        ck = f"{js.time_offset_ns / 1e6:10.2f}" if js.time_offset_ns is not None else f"{'-':>10}"
        out.append(
            f"{n:<12}{st:>22}{sr:>26}{js.n_used:7d}{px}{js.rms_mm:8.2f}{js.noise_scale:7.2f}"
            f"{dk}{ck}"
        )
    if joint.consistency:
        out += ["", "direct pairs vs joint (worst first): d_t mm / d_rot deg (sigma of the pair)"]
        for p in joint.consistency[:6]:
            out.append(
                f"  {p.parent}/{p.child}: {p.d_t_mm:.2f} mm / {p.d_rot_deg:.4f} deg "
                f"({p.ratio:.1f} sigma, {p.n_effective} effective points)"
            )
    return out
