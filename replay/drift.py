"""Calibration drift: how far each sensor of a rig moved between calibrations over time.

Each calibration (a ``LOG.calib.json``/``.yaml`` or an ``ok`` row of a batch's
``results.json``) gives every sensor's ``ref_from_sensor`` and, from the joint solve, its
6×6 covariance over ``[t_x, t_y, t_z]`` (m) and a rotation vector (rad) about the
reference frame's axes. Against the baseline (the first calibration of its group) a
sensor's change is

* ``dt = t − t_base`` (its norm in mm) and ``w = log(R · R_baseᵀ)`` (its angle in degrees),
* in units of the 1σ of that change *along the direction it moved*: with
  ``Σ = Σ + Σ_base`` (two independent calibrations), ``σ_t = sqrt(uᵀ Σ_tt u)`` for
  ``u = dt/|dt|`` and likewise ``σ_rot`` from the rotation block, so
  ``n_sigma_t = |dt| / σ_t`` and ``n_sigma_rot = |w| / σ_rot``.

A sensor is flagged when either exceeds ``k`` (default 3). A sensor without a covariance
(a method other than the joint solve) gets its change in mm/degrees and no flag.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.errors import ReplayError

Matrix = npt.NDArray[np.float64]

DEFAULT_K = 3.0
"""Sensors whose change exceeds this many σ are flagged."""


@dataclass(frozen=True)
class SensorPose:
    """One sensor in one calibration: ``ref_from_sensor`` (4, 4) and the (6, 6) covariance
    (m², rad²; None without one)."""

    ref_from_sensor: Matrix
    covariance: Matrix | None


@dataclass(frozen=True)
class Calibration:
    """One calibration of a rig: where it came from, its tags, reference and sensors."""

    label: str
    reference: str
    sensors: dict[str, SensorPose]
    tags: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class SensorDrift:
    """One sensor's change from the baseline (see the module docstring)."""

    group: str
    label: str
    baseline: str
    sensor: str
    dt_mm: float
    drot_deg: float
    sigma_t_mm: float | None
    sigma_rot_deg: float | None
    n_sigma_t: float | None
    n_sigma_rot: float | None
    flagged: bool
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "group": self.group,
            "label": self.label,
            "baseline": self.baseline,
            "sensor": self.sensor,
            "dt_mm": round(self.dt_mm, 4),
            "drot_deg": round(self.drot_deg, 5),
            "sigma_t_mm": _round(self.sigma_t_mm, 4),
            "sigma_rot_deg": _round(self.sigma_rot_deg, 6),
            "n_sigma_t": _round(self.n_sigma_t, 3),
            "n_sigma_rot": _round(self.n_sigma_rot, 3),
            "flagged": self.flagged,
            "note": self.note,
        }


def _round(v: float | None, nd: int) -> float | None:
    return None if v is None else round(v, nd)


def _matrix(node: Any, where: str, shape: tuple[int, int]) -> Matrix:
    try:
        m = np.asarray(node, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"{where}: expected a {shape[0]}x{shape[1]} matrix") from exc
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise ReplayError(f"{where}: expected a finite {shape[0]}x{shape[1]} matrix")
    return m


def calibration_from_doc(doc: Any, label: str, tags: dict[str, str] | None = None) -> Calibration:
    """A :class:`Calibration` from a calibration document or a ``results.json`` record
    (both list ``sensors`` with ``parent_from_child`` and, from the joint solve,
    ``uncertainty.covariance_6x6``)."""
    if (
        not isinstance(doc, dict)
        or "reference" not in doc
        or not isinstance(doc.get("sensors"), list)
    ):
        raise ReplayError(f"{label}: not a ballcal calibration (expected 'reference', 'sensors')")
    sensors: dict[str, SensorPose] = {}
    for i, s in enumerate(doc["sensors"]):
        where = f"{label}: sensors[{i}]"
        if not isinstance(s, dict) or "sensor" not in s:
            raise ReplayError(f"{where}: expected 'sensor' and 'parent_from_child'")
        pose = _matrix(s.get("parent_from_child"), f"{where}.parent_from_child", (4, 4))
        unc = s.get("uncertainty") or {}
        cov = unc.get("covariance_6x6") if isinstance(unc, dict) else None
        sensors[str(s["sensor"])] = SensorPose(
            pose, None if cov is None else _matrix(cov, f"{where}.covariance_6x6", (6, 6))
        )
    return Calibration(label, str(doc["reference"]), sensors, dict(tags or {}))


def load_calibration_file(path: Path) -> Calibration:
    """A calibration YAML or JSON written by ``ballcal calibrate`` / ``run`` / ``batch``."""
    import yaml

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ReplayError(f"{path}: calibration file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(f"{path}: cannot read a calibration file: {exc}") from exc
    try:
        doc = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as exc:
        raise ReplayError(f"{path}: not a valid calibration file: {exc}") from exc
    return calibration_from_doc(doc, str(path))


def load_results_table(path: Path) -> list[Calibration]:
    """The ``ok`` records of a batch's ``results.json``, in its order, tagged."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ReplayError(f"{path}: results table not found") from exc
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{path}: not a results.json of `ballcal batch`: {exc}") from exc
    if not isinstance(doc, list):
        raise ReplayError(f"{path}: not a results.json of `ballcal batch` (expected a list)")
    out = []
    for rec in doc:
        if isinstance(rec, dict) and rec.get("status") == "ok":
            tags = {str(k): str(v) for k, v in dict(rec.get("tags") or {}).items()}
            out.append(calibration_from_doc(rec, str(rec.get("log", path)), tags))
    if not out:
        raise ReplayError(f"{path}: no calibrated log in this table")
    return out


def _rotvec(r: Matrix) -> Matrix:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(r).as_rotvec(), dtype=np.float64)


def _along(delta: Matrix, cov: Matrix) -> float:
    """1σ of ``cov`` along ``delta``'s direction (0 for a zero ``delta``)."""
    norm = float(np.linalg.norm(delta))
    if norm == 0.0:
        return 0.0
    u = delta / norm
    return math.sqrt(max(float(u @ cov @ u), 0.0))


def sensor_drift(
    base: SensorPose, now: SensorPose, *, k: float = DEFAULT_K
) -> tuple[float, float, float | None, float | None, float | None, float | None, bool]:
    """(dt_mm, drot_deg, σ_t_mm, σ_rot_deg, n_sigma_t, n_sigma_rot, flagged) of one
    sensor's change from ``base`` to ``now``."""
    dt = now.ref_from_sensor[:3, 3] - base.ref_from_sensor[:3, 3]
    w = _rotvec(now.ref_from_sensor[:3, :3] @ base.ref_from_sensor[:3, :3].T)
    dt_mm = 1e3 * float(np.linalg.norm(dt))
    drot_deg = math.degrees(float(np.linalg.norm(w)))
    if base.covariance is None or now.covariance is None:
        return dt_mm, drot_deg, None, None, None, None, False
    cov = base.covariance + now.covariance
    sig_t = _along(dt, cov[:3, :3])
    sig_r = _along(w, cov[3:, 3:])
    n_t = dt_mm / (1e3 * sig_t) if sig_t > 0 else (0.0 if dt_mm == 0 else math.inf)
    n_r = math.radians(drot_deg) / sig_r if sig_r > 0 else (0.0 if drot_deg == 0 else math.inf)
    return dt_mm, drot_deg, 1e3 * sig_t, math.degrees(sig_r), n_t, n_r, n_t > k or n_r > k


def _order(cals: Sequence[Calibration], date_tag: str) -> list[Calibration]:
    """By the ``date_tag`` tag when every calibration has it, else as given (stable)."""
    if cals and all(date_tag in c.tags for c in cals):
        return sorted(cals, key=lambda c: c.tags[date_tag])
    return list(cals)


def compute_drift(
    cals: Sequence[Calibration],
    *,
    k: float = DEFAULT_K,
    group_tag: str | None = None,
    date_tag: str = "date",
) -> list[SensorDrift]:
    """Every sensor's change from its group's baseline (the first calibration by date).

    ``group_tag``: calibrations with the same value of this tag are one rig (None: all
    are one rig). A calibration with another reference sensor than its baseline is an
    error; a sensor that the baseline lacks gets a row with a note and no numbers.
    """
    if not (k > 0 and math.isfinite(k)):
        raise ReplayError(f"--k {k}: expected a positive number of sigma")
    groups: dict[str, list[Calibration]] = {}
    for c in cals:
        key = c.tags.get(group_tag, "") if group_tag else ""
        groups.setdefault(key, []).append(c)
    rows: list[SensorDrift] = []
    for name, members in groups.items():
        ordered = _order(members, date_tag)
        base = ordered[0]
        for cal in ordered[1:]:
            if cal.reference != base.reference:
                raise ReplayError(
                    f"{cal.label}: reference sensor {cal.reference!r} differs from the "
                    f"baseline's ({base.label}: {base.reference!r}); drift needs one reference"
                )
            for sensor, pose in cal.sensors.items():
                if sensor not in base.sensors:
                    rows.append(
                        SensorDrift(
                            name,
                            cal.label,
                            base.label,
                            sensor,
                            math.nan,
                            math.nan,
                            None,
                            None,
                            None,
                            None,
                            False,
                            "not in the baseline",
                        )
                    )
                    continue
                dt_mm, dr, s_t, s_r, n_t, n_r, flag = sensor_drift(base.sensors[sensor], pose, k=k)
                note = "" if n_t is not None else "no uncertainty (not a joint solve)"
                rows.append(
                    SensorDrift(
                        name,
                        cal.label,
                        base.label,
                        sensor,
                        dt_mm,
                        dr,
                        s_t,
                        s_r,
                        n_t,
                        n_r,
                        flag,
                        note,
                    )
                )
    return rows


def format_drift(rows: Sequence[SensorDrift], k: float) -> str:
    """A table for the terminal (one row per calibration and sensor)."""

    def num(v: float | None, fmt: str) -> str:
        return "-" if v is None or math.isnan(v) else format(v, fmt)

    lines = [
        f"{'sensor':<10}{'dt_mm':>9}{'drot_deg':>10}{'1sig_mm':>9}{'1sig_deg':>10}"
        f"{'n_sig_t':>9}{'n_sig_r':>9}  flag  calibration (vs baseline)"
    ]
    for r in rows:
        flag = f">{k:g}sig" if r.flagged else ""
        group = f"[{r.group}] " if r.group else ""
        lines.append(
            f"{r.sensor:<10}{num(r.dt_mm, '9.3f')}{num(r.drot_deg, '10.4f')}"
            f"{num(r.sigma_t_mm, '9.3f')}{num(r.sigma_rot_deg, '10.4f')}"
            f"{num(r.n_sigma_t, '9.2f')}{num(r.n_sigma_rot, '9.2f')}  {flag:<6}"
            f"{group}{r.label} (vs {r.baseline}){'; ' + r.note if r.note else ''}"
        )
    flagged = [r for r in rows if r.flagged]
    lines.append(
        f"{len(flagged)} sensor change(s) above {k:g} sigma"
        + (": " + ", ".join(f"{r.sensor} in {r.label}" for r in flagged) if flagged else "")
    )
    return "\n".join(lines)
