"""Stage keys, run-report reuse and pose-error scoring."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ballcal.replay.evaluate import pose_error
from ballcal.replay.stages import RunReport, StageRecord, content_digest, stage_key


def test_digest_changes_with_content(tmp_path: Path) -> None:
    p = tmp_path / "a.bin"
    p.write_bytes(b"x" * 3_000_000)
    f1 = content_digest(p)
    assert content_digest(p) == f1
    data = bytearray(p.read_bytes())
    data[-10] = ord("y")  # in the last MiB
    p.write_bytes(bytes(data))
    os.utime(p, ns=(1, 1))
    f2 = content_digest(p)
    assert f2 != f1


def test_stage_key_depends_on_params_and_inputs() -> None:
    base = stage_key("calibrate", {"centres": "abc"}, {"method": "spw"})
    assert stage_key("calibrate", {"centres": "abc"}, {"method": "spw"}) == base
    assert stage_key("calibrate", {"centres": "abd"}, {"method": "spw"}) != base
    assert stage_key("calibrate", {"centres": "abc"}, {"method": "mpw"}) != base
    assert stage_key("detect", {"centres": "abc"}, {"method": "spw"}) != base


def test_report_round_trip_and_reuse(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    out.write_bytes(b"data")
    path = tmp_path / "x.run.json"
    r = RunReport(path=path, source_log="x.mcap")
    digests = {str(out): content_digest(out)}
    r.record(
        "detect",
        StageRecord(key="k1", output=str(out), params={"detector": "hough"}, digests=digests),
    )
    r.record("calibrate", StageRecord(key="k2", output=str(out), params={}, digests=digests))
    again = RunReport.load(path)
    assert again.reusable("detect", "k1")
    assert not again.reusable("detect", "other")
    again.invalidate_after("detect", ["detect", "calibrate"])
    assert "calibrate" not in again.stages
    out.write_bytes(b"dat4")  # same size: content changed
    assert "content changed" in again.stale_reason("detect", "k1")
    out.unlink()
    assert not again.reusable("detect", "k1")  # output gone


def test_record_without_digests_is_not_reused(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    out.write_bytes(b"data")
    r = RunReport(path=tmp_path / "x.run.json")
    r.record("detect", StageRecord(key="k1", output=str(out), params={}))
    assert not RunReport.load(r.path).reusable("detect", "k1")


def test_corrupt_report_reuses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "bad.run.json"
    path.write_text("{not json")
    assert RunReport.load(path).stages == {}


@pytest.mark.parametrize("angle_deg", [0.0, 0.5, 7.0, 179.0])
def test_pose_error_against_known_perturbation(angle_deg: float) -> None:
    rng = np.random.default_rng(int(angle_deg * 10))
    true = np.eye(4)
    true[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    true[:3, 3] = rng.normal(size=3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    est = true.copy()
    est[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix() @ true[:3, :3]
    est[:3, 3] += np.array([0.003, -0.004, 0.0])  # 5 mm
    err = pose_error(est, true)
    assert err.rot_err_deg == pytest.approx(angle_deg, abs=1e-6)
    assert err.trans_err_mm == pytest.approx(5.0, abs=1e-9)
