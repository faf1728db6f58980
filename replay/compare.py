"""Compare two sets of sensor poses: a ballcal calibration, a rig's nominal poses, a Kalibr
camchain — translation (mm) and rotation (degrees) per sensor, and both in units of the
1-sigma uncertainty where a calibration carries it.

:func:`load_poses` reads any of the three into a :class:`RigPoses`; :func:`compare_poses`
gives one :class:`PoseDifference` per sensor the two have in common.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.errors import ReplayError

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RigPoses:
    """Sensor poses from one file.

    ``poses``: sensor -> ``ref_from_sensor`` (4, 4), metres, the reference the identity;
    ``frames``: sensor -> frame id; ``covariance``: sensor -> (6, 6) covariance of
    ``[t_x, t_y, t_z]`` (m) and the rotation vector (rad) of the error ``T_est · T_true⁻¹``
    (the joint solve's convention), only where the file has one.
    """

    source: str
    kind: str  # "ballcal calibration" | "rig" | "kalibr camchain"
    reference: str
    poses: dict[str, Matrix]
    frames: dict[str, str] = field(default_factory=dict)
    covariance: dict[str, Matrix] = field(default_factory=dict)
    method: str = ""

    def describe(self) -> str:
        """One line: file, kind, reference."""
        method = f", method {self.method}" if self.method else ""
        return f"{self.source} ({self.kind}, reference {self.reference}{method})"

    def frame(self, sensor: str) -> str:
        """The sensor's frame id (its name where the file names none)."""
        return self.frames.get(sensor, sensor)


def _matrix(node: Any, where: str) -> Matrix:
    """A finite 4x4 rigid transform (``calibio``'s matrix check plus orthonormality)."""
    from ballcal.replay.calibio import _matrix as finite_matrix

    m: Matrix = finite_matrix(node, where)
    if not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-5) or not np.allclose(
        m[3], [0, 0, 0, 1]
    ):
        raise ReplayError(f"{where}: not a rigid transform (rotation not orthonormal)")
    return m


def _ballcal(doc: dict[str, Any], path: Path) -> RigPoses:
    reference = str(doc["reference"])
    sensors = doc["sensors"]
    if not isinstance(sensors, list):
        raise ReplayError(f"{path}: sensors: expected a list")
    poses: dict[str, Matrix] = {reference: np.eye(4)}
    frames: dict[str, str] = {}
    cov: dict[str, Matrix] = {}
    for i, entry in enumerate(sensors):
        where = f"{path}: sensors[{i}]"
        if not isinstance(entry, dict) or "sensor" not in entry or "parent_from_child" not in entry:
            raise ReplayError(f"{where}: expected 'sensor' and 'parent_from_child'")
        name = str(entry["sensor"])
        poses[name] = _matrix(entry["parent_from_child"], f"{where}.parent_from_child")
        if "child_frame" in entry:
            frames[name] = str(entry["child_frame"])
        if "parent_frame" in entry:
            frames.setdefault(reference, str(entry["parent_frame"]))
        c = (entry.get("uncertainty") or {}).get("covariance_6x6")
        if c is not None:
            m = np.asarray(c, dtype=np.float64)
            if m.shape != (6, 6) or not np.all(np.isfinite(m)):
                raise ReplayError(f"{where}.uncertainty.covariance_6x6: expected a 6x6 matrix")
            cov[name] = m
    return RigPoses(
        source=str(path),
        kind="ballcal calibration",
        reference=reference,
        poses=poses,
        frames=frames,
        covariance=cov,
        method=str(doc.get("method", "")),
    )


def _rig(path: Path) -> RigPoses:
    from ballcal.schemas import load_rig

    rig = load_rig(path)
    poses = {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor}
    if rig.reference not in poses:
        poses[rig.reference] = np.eye(4)
    return RigPoses(
        source=str(path),
        kind="rig",
        reference=rig.reference,
        poses=poses,
        frames={s.name: s.frame_id for s in rig.sensors},
    )


_CAM = re.compile(r"^cam(\d+)$")


def _kalibr(doc: dict[str, Any], path: Path, names: Mapping[str, str]) -> RigPoses:
    """Kalibr camchain: ``camN.T_cn_cnm1`` maps cam(N-1) points into camN; cam0 is the
    reference, ``ref_from_camN = (camN_from_cam0)⁻¹``."""
    from ballcal.calibrate.transforms import invert

    cams = sorted((int(m.group(1)), k) for k in doc if (m := _CAM.match(str(k))))
    if [i for i, _ in cams] != list(range(len(cams))):
        raise ReplayError(f"{path}: Kalibr cameras must be cam0, cam1, … without gaps")
    auto: dict[str, str] = {}
    for _, key in cams:
        topic = str((doc[key] or {}).get("rostopic", ""))
        parts = [p for p in topic.split("/") if p]
        auto[key] = parts[0] if parts else key
    if len(set(auto.values())) != len(auto):  # ambiguous topic names: camN
        auto = {key: key for _, key in cams}
    label = {key: names.get(key, auto[key]) for _, key in cams}
    poses: dict[str, Matrix] = {}
    cn_from_c0 = np.eye(4)
    for i, key in cams:
        if i > 0:
            t = (doc[key] or {}).get("T_cn_cnm1")
            if t is None:
                raise ReplayError(f"{path}: {key}: no T_cn_cnm1 (its pose from cam{i - 1})")
            cn_from_c0 = _matrix(t, f"{path}: {key}.T_cn_cnm1") @ cn_from_c0
        poses[label[key]] = invert(cn_from_c0)
    return RigPoses(
        source=str(path),
        kind="kalibr camchain",
        reference=label["cam0"],
        poses=poses,
        frames={v: v for v in label.values()},
    )


def load_poses(path: str | Path, *, names: Mapping[str, str] | None = None) -> RigPoses:
    """Poses from a ballcal calibration (YAML, JSON or calibration MCAP log), a rig YAML or
    preset name (its nominal ``ref_from_sensor`` poses) or a Kalibr ``camchain.yaml``.

    ``names``: Kalibr camera -> sensor name (``{"cam0": "rgb"}``); without it a camera is
    named by the first part of its ``rostopic`` (``/rgb/image_raw`` -> ``rgb``).
    Raises ``ReplayError`` with one line on anything else.
    """
    import yaml

    p = Path(path)
    if not p.exists() and not p.suffix:
        from ballcal.replay.presets import preset_names, resolve_rig

        if str(path) in preset_names():  # a rig preset by name: its nominal poses
            return _rig(resolve_rig(str(path)))
    if p.suffix == ".mcap":
        from ballcal.replay.calibio import load_calibration
        from ballcal.schemas import open_log

        reference, estimates = load_calibration(p)
        rig = open_log(p).rig
        frames = {s.name: s.frame_id for s in rig.sensors} if rig is not None else {}
        return RigPoses(str(p), "ballcal calibration", reference, estimates["final"], frames)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ReplayError(f"{p}: file not found") from exc
    except (UnicodeDecodeError, IsADirectoryError) as exc:
        raise ReplayError(f"{p}: not a YAML/JSON text file") from exc
    try:
        doc = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as exc:
        raise ReplayError(f"{p}: not valid YAML/JSON: {exc}") from exc
    if isinstance(doc, dict):
        sensors = doc.get("sensors")
        if "reference" in doc and isinstance(sensors, list):
            if all(isinstance(e, dict) and "parent_from_child" in e for e in sensors):
                return _ballcal(doc, p)
            if all(isinstance(e, dict) and "name" in e for e in sensors):
                return _rig(p)
        if any(_CAM.match(str(k)) for k in doc):
            return _kalibr(doc, p, names or {})
    raise ReplayError(
        f"{p}: not a ballcal calibration, a rig YAML or a Kalibr camchain "
        "(expected 'reference' + 'sensors', or cam0, cam1, … with T_cn_cnm1)"
    )


@dataclass(frozen=True)
class PoseDifference:
    """One sensor's ``ref_from_sensor`` in A against B.

    ``trans_mm``: |t_A − t_B|; ``rot_deg``: geodesic angle between the rotations;
    ``trans_sigma`` / ``rot_sigma``: the translation and rotation parts of the error
    ``T_A · T_B⁻¹`` in units of their 1-sigma (Mahalanobis distance under the summed
    covariance of the inputs that have one), ``None`` without a covariance.
    """

    trans_mm: float
    rot_deg: float
    trans_sigma: float | None = None
    rot_sigma: float | None = None
    sigma_from: str = ""  # "A", "B", "A+B" or ""


def _mahalanobis(v: Matrix, cov: Matrix) -> float | None:
    try:
        return float(np.sqrt(max(float(v @ np.linalg.solve(cov, v)), 0.0)))
    except np.linalg.LinAlgError:
        return None


def pose_difference(
    a_ref_from_sensor: Matrix,
    b_ref_from_sensor: Matrix,
    cov_a: Matrix | None = None,
    cov_b: Matrix | None = None,
) -> PoseDifference:
    """Difference of two (4, 4) poses; ``cov_a``/``cov_b``: (6, 6) in :class:`RigPoses`'
    convention, summed (the two estimates taken as independent)."""
    from scipy.spatial.transform import Rotation

    from ballcal.calibrate.transforms import invert
    from ballcal.replay.evaluate import pose_error

    e = pose_error(a_ref_from_sensor, b_ref_from_sensor)
    covs = [(n, c) for n, c in (("A", cov_a), ("B", cov_b)) if c is not None]
    if not covs:
        return PoseDifference(e.trans_err_mm, e.rot_err_deg)
    cov = sum((c for _, c in covs), np.zeros((6, 6)))
    err = np.asarray(a_ref_from_sensor) @ invert(np.asarray(b_ref_from_sensor))
    dt = err[:3, 3]
    dr = Rotation.from_matrix(err[:3, :3]).as_rotvec()
    return PoseDifference(
        e.trans_err_mm,
        e.rot_err_deg,
        _mahalanobis(dt, cov[:3, :3]),
        _mahalanobis(dr, cov[3:, 3:]),
        "+".join(n for n, _ in covs),
    )


@dataclass(frozen=True)
class Comparison:
    """:func:`compare_poses`' result: per common sensor, and what only one side has."""

    a: RigPoses
    b: RigPoses
    reference: str
    sensors: dict[str, PoseDifference]
    only_in_a: list[str]
    only_in_b: list[str]
    notes: list[str]

    def to_json(self) -> dict[str, Any]:
        """JSON-able numbers (mm, degrees, sigmas)."""
        return {
            "a": self.a.describe(),
            "b": self.b.describe(),
            "reference": self.reference,
            "sensors": {
                n: {
                    "trans_mm": d.trans_mm,
                    "rot_deg": d.rot_deg,
                    "trans_sigma": d.trans_sigma,
                    "rot_sigma": d.rot_sigma,
                    "sigma_from": d.sigma_from or None,
                }
                for n, d in self.sensors.items()
            },
            "only_in_a": self.only_in_a,
            "only_in_b": self.only_in_b,
            "notes": self.notes,
        }

    def table(self) -> str:
        """The per-sensor table (as ``ballcal evaluate``'s, plus the 1-sigma columns)."""

        def num(v: float | None, fmt: str) -> str:
            return "-" if v is None else format(v, fmt)

        sub = f"{'sensor':<10} | {'rot deg':>7} {'t mm':>7} | {'rot/1s':>7} {'t/1s':>7}"
        lines = [f"A: {self.a.describe()}", f"B: {self.b.describe()}", sub, "-" * len(sub)]
        for n, d in self.sensors.items():
            lines.append(
                f"{n:<10} | {d.rot_deg:>7.3f} {d.trans_mm:>7.1f} | "
                f"{num(d.rot_sigma, '.2f'):>7} {num(d.trans_sigma, '.2f'):>7}"
            )
        if self.only_in_a:
            lines.append(f"only in A: {', '.join(self.only_in_a)}")
        if self.only_in_b:
            lines.append(f"only in B: {', '.join(self.only_in_b)}")
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def compare_poses(a: RigPoses, b: RigPoses) -> Comparison:
    """A against B for every non-reference sensor both have (matched by name, else by
    frame id). B is re-expressed relative to A's reference when the two differ."""
    from ballcal.replay.evaluate import relative_to

    notes: list[str] = []
    rename = {n: n for n in b.poses}
    if not (set(a.poses) & set(b.poses)) - {a.reference}:  # no common name: try frame ids
        by_frame = {a.frame(n): n for n in a.poses}
        matched = {n: by_frame[b.frame(n)] for n in b.poses if b.frame(n) in by_frame}
        if matched:
            rename.update(matched)
            notes.append("sensors matched by frame id")
    b_poses = {rename[n]: m for n, m in b.poses.items()}
    b_cov = {rename[n]: c for n, c in b.covariance.items()}
    b_ref = rename[b.reference]
    if a.reference != b_ref:
        if a.reference not in b_poses:
            raise ReplayError(
                f"{b.source}: has no sensor {a.reference!r} (the reference of {a.source}); "
                f"it has {', '.join(sorted(b_poses))}"
            )
        b_poses = relative_to(b_poses, a.reference)
        if b_cov:
            b_cov = {}
            notes.append(f"B's 1-sigma not used: B is relative to {b_ref}, not {a.reference}")
    common = [n for n in a.poses if n in b_poses and n != a.reference]
    if not common:
        raise ReplayError(
            f"{a.source} and {b.source} have no sensor in common besides the reference "
            f"(A: {', '.join(sorted(a.poses))}; B: {', '.join(sorted(b_poses))})"
        )
    out = {
        n: pose_difference(a.poses[n], b_poses[n], a.covariance.get(n), b_cov.get(n))
        for n in common
    }
    return Comparison(
        a=a,
        b=b,
        reference=a.reference,
        sensors=out,
        only_in_a=[n for n in a.poses if n not in b_poses],
        only_in_b=[n for n in b_poses if n not in a.poses],
        notes=notes,
    )
