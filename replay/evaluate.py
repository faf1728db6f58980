"""Score a calibration against ground truth: rotation error in degrees, translation in mm.

:func:`ground_truth_of` reads everything a simulated log knows to be true: the
sensor poses, the ball's true radius and each depth sensor's depth scale (the
last two differ from the rig only under the ``radius_scale`` / ``depth_scale``
faults, see :mod:`capture.faults`)."""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ballcal.replay.errors import ReplayError

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PoseError:
    """Error of one estimated ``ref_from_sensor`` against the truth."""

    rot_err_deg: float
    trans_err_mm: float


def pose_error(estimated_ref_from_sensor: Matrix, true_ref_from_sensor: Matrix) -> PoseError:
    """Geodesic rotation error (degrees) and translation error (mm) of a (4, 4) estimate."""
    from ballcal.calibrate.transforms import rotation_angle_rad

    est = np.asarray(estimated_ref_from_sensor, dtype=np.float64)
    true = np.asarray(true_ref_from_sensor, dtype=np.float64)
    rot = float(np.degrees(rotation_angle_rad(true[:3, :3], est[:3, :3])))
    trans = float(np.linalg.norm(est[:3, 3] - true[:3, 3]) * 1000.0)
    return PoseError(rot_err_deg=rot, trans_err_mm=trans)


def ground_truth_poses(log_path: Path) -> dict[str, Matrix]:
    """Sensor name -> true ``ref_from_sensor`` (4, 4) from a simulated log.

    Read from ``/ground_truth/tf_static``; the reference sensor is the identity.
    Raises ``ReplayError`` when the log carries no ground truth.
    """
    from ballcal.schemas import open_log, pose_of, topics

    log = open_log(log_path)
    rig = log.require_rig()
    if topics.GROUND_TRUTH_TF not in log.topics():
        raise ReplayError(
            f"{log_path}: no ground truth ({topics.GROUND_TRUTH_TF} missing); "
            "only simulated logs can be evaluated"
        )
    frame_to_sensor = {s.frame_id: s.name for s in rig.sensors}
    poses: dict[str, Matrix] = {rig.reference: np.eye(4)}
    for m in log.messages(topics=[topics.GROUND_TRUTH_TF]):
        for t in m.message.transforms:
            name = frame_to_sensor.get(t.child_frame_id)
            if name is not None:
                poses[name] = pose_of(t).matrix
        break
    return poses


@dataclass(frozen=True)
class GroundTruth:
    """What a simulated log knows to be true.

    ``poses``: sensor name -> true ``ref_from_sensor`` (4, 4) (the reference is the
    identity); ``ball_radius_m``: the ball's true radius; ``rig_ball_radius_m``: the
    radius the rig (and so the detector) assumes; ``depth_scale``: every depth
    sensor -> measured depth / true depth (1.0 where no fault scaled it).
    """

    poses: dict[str, Matrix]
    ball_radius_m: float
    rig_ball_radius_m: float
    depth_scale: dict[str, float]

    @property
    def radius_scale(self) -> float:
        """True radius / the rig's radius (1.0 without the ``radius_scale`` fault)."""
        return self.ball_radius_m / self.rig_ball_radius_m

    @property
    def faulty(self) -> bool:
        """True when the radius or a depth scale differs from the rig's description."""
        return self.ball_radius_m != self.rig_ball_radius_m or any(
            v != 1.0 for v in self.depth_scale.values()
        )

    def describe(self) -> str:
        """One line: the true radius and depth scales (for the terminal)."""
        scales = ", ".join(f"{k} x{v:.6g}" for k, v in self.depth_scale.items()) or "none"
        return (
            f"true ball radius {self.ball_radius_m:.6g} m (the rig says "
            f"{self.rig_ball_radius_m:.6g} m: radius_scale {self.radius_scale:.6g}); "
            f"depth scale (measured / true depth): {scales}"
        )

    def to_json(self) -> dict[str, object]:
        """The radius and depth-scale truths as JSON-able values (poses left out)."""
        return {
            "ball_radius_m": self.ball_radius_m,
            "rig_ball_radius_m": self.rig_ball_radius_m,
            "radius_scale": self.radius_scale,
            "depth_scale": dict(self.depth_scale),
        }


def ground_truth_of(log_path: Path) -> GroundTruth:
    """The ground truth of a simulated log: poses, true ball radius, depth scales.

    The radius and depth scales come from the ``ballcal.ground_truth`` metadata
    record (``schemas.topics.GROUND_TRUTH_METADATA``) that the simulator writes
    under the ``radius_scale`` / ``depth_scale`` faults; without it the true radius
    is the rig's and every depth scale 1.0. Raises ``ReplayError`` when the log
    carries no ground truth.
    """
    from ballcal.schemas import open_log, topics
    from ballcal.schemas.rig import Modality

    poses = ground_truth_poses(log_path)
    log = open_log(log_path)
    rig = log.require_rig()
    meta = log.metadata.get(topics.GROUND_TRUTH_METADATA, {})
    nominal = float(rig.ball.radius_m)

    def number(key: str, default: float) -> float:
        if key not in meta:
            return default
        try:
            return float(meta[key])
        except ValueError as exc:
            raise ReplayError(
                f"{log_path}: metadata {topics.GROUND_TRUTH_METADATA} {key}: expected a "
                f"number, got {meta[key]!r}"
            ) from exc

    depth = {
        s.name: number(f"depth_scale.{s.name}", 1.0)
        for s in rig.sensors
        if s.modality is Modality.DEPTH
    }
    return GroundTruth(
        poses=poses,
        ball_radius_m=number("ball_radius_m", nominal),
        rig_ball_radius_m=nominal,
        depth_scale=depth,
    )


def relative_to(truth: Mapping[str, Matrix], reference: str) -> dict[str, Matrix]:
    """True poses re-expressed relative to ``reference``: ref_from_s = (true ref)⁻¹ · true s."""
    from ballcal.calibrate.transforms import invert

    ref_inv = invert(truth[reference])
    return {name: ref_inv @ m for name, m in truth.items()}


def evaluate_methods(
    estimates: Mapping[str, Mapping[str, Matrix]], truth: Mapping[str, Matrix], reference: str
) -> dict[str, dict[str, PoseError]]:
    """sensor -> method -> error, for every non-reference sensor with a true pose; a
    sensor no method calibrated maps to an empty dict (a row of dashes, not no row)."""
    out: dict[str, dict[str, PoseError]] = {s: {} for s in truth if s != reference}
    for method, poses in estimates.items():
        for sensor, est in poses.items():
            if sensor == reference or sensor not in truth:
                continue
            out.setdefault(sensor, {})[method] = pose_error(est, truth[sensor])
    return out


def format_table(
    errors: Mapping[str, Mapping[str, PoseError]],
    methods: list[str],
    *,
    unreliable: AbstractSet[str] = frozenset(),
) -> str:
    """A terminal table: one row per sensor, rotation (deg) and translation (mm) per method;
    a sensor in ``unreliable`` (its final pose poorly determined) is marked UNRELIABLE."""
    width = 7
    top = f"{'':<10}" + "".join(f" | {m:^{width + 8}}" for m in methods)
    sub = f"{'sensor':<10}" + "".join(f" | {'rot deg':>{width}} {'t mm':>7}" for _ in methods)
    lines = [top, sub, "-" * len(sub)]
    for sensor, per in errors.items():
        row = f"{sensor:<10}"
        if not per:
            lines.append(f"{row} | not calibrated (see the calibration's warnings)")
            continue
        for m in methods:
            e = per.get(m)
            row += (
                f" | {e.rot_err_deg:>{width}.3f} {e.trans_err_mm:>7.1f}"
                if e
                else f" | {'-':>{width}} {'-':>7}"
            )
        lines.append(row + ("  UNRELIABLE" if sensor in unreliable else ""))
    return "\n".join(lines)
