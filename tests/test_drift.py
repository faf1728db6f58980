"""``ballcal drift``: each sensor's change between calibrations, in mm, degrees and σ.

Analytic cases check the arithmetic (a known move against known covariances); the
simulated case calibrates a rig, then the same rig with one sensor moved by 5 mm and
0.2°, and drift must flag exactly that sensor, over two pairs of seeds.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from ballcal import capture
from ballcal.replay.cli import main
from ballcal.replay.drift import Calibration, SensorPose, compute_drift, sensor_drift
from ballcal.replay.errors import ReplayError
from ballcal.schemas import load_rig
from tests.conftest import RIGS

MOVED = "ir"
MOVE_T_MM = 5.0
MOVE_YAW_DEG = 0.2


def _pose(t_m: list[float], rotvec_rad: list[float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec_rad).as_matrix()
    m[:3, 3] = t_m
    return m


def test_change_in_sigma_is_along_the_direction_moved() -> None:
    # σ_x = 1 mm, σ_y = 10 mm, rotation σ 0.01 rad about every axis, in each calibration
    cov = np.diag([1e-6, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])
    base = SensorPose(_pose([1.0, 0.0, 0.0], [0.0, 0.0, 0.0]), cov)
    now = SensorPose(_pose([1.003, 0.0, 0.0], [0.0, 0.0, 0.02]), cov)
    dt_mm, dr_deg, s_t, s_r, n_t, n_r, flag = sensor_drift(base, now, k=3.0)
    assert dt_mm == pytest.approx(3.0)
    assert dr_deg == pytest.approx(math.degrees(0.02))
    assert s_t == pytest.approx(math.sqrt(2.0))  # two calibrations' σ_x combined
    assert s_r == pytest.approx(math.degrees(0.01 * math.sqrt(2.0)))
    assert n_t == pytest.approx(3.0 / math.sqrt(2.0))
    assert n_r == pytest.approx(2.0 / math.sqrt(2.0))
    assert not flag
    # the same 3 mm along y, where σ is 10 mm, is far less significant
    along_y = SensorPose(_pose([1.0, 0.003, 0.0], [0.0, 0.0, 0.0]), cov)
    assert sensor_drift(base, along_y)[4] == pytest.approx(0.3 / math.sqrt(2.0))
    # 6 mm along x is 4.2 σ: flagged
    far = SensorPose(_pose([1.006, 0.0, 0.0], [0.0, 0.0, 0.0]), cov)
    assert sensor_drift(base, far, k=3.0)[-1]
    assert not sensor_drift(base, far, k=5.0)[-1]


def test_groups_order_by_date_and_missing_uncertainty() -> None:
    cov = np.eye(6) * 1e-6
    a = Calibration("a", "rgb", {"ir": SensorPose(_pose([0, 0, 0], [0, 0, 0]), cov)}, {"date": "2"})
    b = Calibration(
        "b", "rgb", {"ir": SensorPose(_pose([0.01, 0, 0], [0, 0, 0]), None)}, {"date": "1"}
    )
    rows = compute_drift([a, b])
    assert [(r.label, r.baseline) for r in rows] == [("a", "b")]  # b is older: the baseline
    assert rows[0].n_sigma_t is None and not rows[0].flagged and "no uncertainty" in rows[0].note
    c = Calibration("c", "mono", {}, {"date": "3"})
    with pytest.raises(ReplayError, match="reference"):
        compute_drift([a, b, c])
    with pytest.raises(ReplayError, match="--k"):
        compute_drift([a, b], k=0.0)


def _moved_rig(path: Path) -> Path:
    doc = yaml.safe_load((RIGS / "lab4.yaml").read_text())
    for s in doc["sensors"]:
        if s["name"] == MOVED:
            s["ref_from_sensor"]["t_m"][0] += MOVE_T_MM / 1e3
            s["ref_from_sensor"]["rpy_deg"][2] += MOVE_YAW_DEG  # left Rz: exactly 0.2 deg
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture(scope="module")
def drift_batch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two pairs (seeds 0 and 1) of 40-frame logs, before and after the move, batched."""
    d = tmp_path_factory.mktemp("drift")
    moved = _moved_rig(d / "lab4_moved.yaml")
    rows = ["log,pair,date"]
    for seed in (0, 1):
        for i, (when, rig) in enumerate(
            (("2026-01-01", RIGS / "lab4.yaml"), ("2026-02-01", moved))
        ):
            log = d / f"pair{seed}_{when}.mcap"
            # 40 frames of a fast ball: 0.3-2.7 mm / 0.007-0.036 deg 1-sigma per sensor
            capture.simulate(load_rig(rig), log, frames=40, seed=seed + 100 * i, speed_m_s=2.5)
            rows.append(f"{log.name},p{seed},{when}")
    (d / "manifest.csv").write_text("\n".join(rows) + "\n")
    out = d / "out"
    assert (
        main(["batch", str(d / "manifest.csv"), "-o", str(out), "--workers", "2", "--quiet"]) == 0
    )
    return out


def test_drift_flags_exactly_the_moved_sensor(
    drift_batch: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = drift_batch / "results.json"
    assert main(["drift", "--table", str(table), "--group", "pair", "--json"]) == 0
    doc: dict[str, Any] = json.loads(capsys.readouterr().out)
    rows = doc["rows"]
    assert {r["group"] for r in rows} == {"p0", "p1"}
    for group in ("p0", "p1"):
        mine = [r for r in rows if r["group"] == group]
        assert {r["sensor"] for r in mine} == {"mono", "ir", "depth"}
        assert {r["sensor"] for r in mine if r["flagged"]} == {MOVED}, mine
        ir = next(r for r in mine if r["sensor"] == MOVED)
        # the measured move is the simulated one (bounds that held over seeds 0-4)
        assert abs(ir["dt_mm"] - MOVE_T_MM) < 2.5
        assert abs(ir["drot_deg"] - MOVE_YAW_DEG) < 0.06
    # the same from the calibration files of one pair, oldest first
    results = json.loads(table.read_text())
    files = [r["outputs"]["calib_json"] for r in results if r["tags"]["pair"] == "p0"]
    assert main(["drift", *files]) == 0
    out = capsys.readouterr().out
    assert "1 sensor change(s) above 3 sigma: ir in" in out


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one = tmp_path / "a.calib.json"
    one.write_text(json.dumps({"reference": "rgb", "sensors": []}))
    for argv, message in (
        (["drift", str(one)], "at least two calibrations"),
        (["drift", str(one), "--table", str(one)], "not both"),
        (["drift", str(one), str(tmp_path / "missing.json")], "not found"),
        (["drift", "--table", str(one)], "not a results.json"),
    ):
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and message in err, (argv, err)
