"""``ballcal compare``: against known perturbations of a rig's nominal poses written as a
Kalibr camchain (chained T_cn_cnm1) and as ballcal calibrations with a known covariance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from ballcal.replay.cli import main
from ballcal.replay.compare import compare_poses, load_poses
from ballcal.replay.errors import ReplayError
from ballcal.schemas import Rig
from tests.conftest import RIGS

LAB4 = RIGS / "lab4.yaml"


def _perturbed(m: np.ndarray, axis: list[float], angle_deg: float, dt_m: list[float]) -> np.ndarray:
    """``m`` with its rotation turned by ``angle_deg`` about ``axis`` and moved by ``dt_m``."""
    out = m.copy()
    rot = Rotation.from_rotvec(np.radians(angle_deg) * np.asarray(axis) / np.linalg.norm(axis))
    out[:3, :3] = m[:3, :3] @ rot.as_matrix()
    out[:3, 3] = m[:3, 3] + np.asarray(dt_m)
    return out


def _camchain(path: Path, order: list[str], ref_from: dict[str, np.ndarray]) -> None:
    """A Kalibr camchain: cam0 = order[0]; camN.T_cn_cnm1 = camN_from_cam(N-1)."""
    doc: dict[str, dict[str, object]] = {}
    for i, name in enumerate(order):
        cam: dict[str, object] = {
            "camera_model": "pinhole",
            "intrinsics": [500.0, 500.0, 320.0, 240.0],
            "rostopic": f"/{name}/image_raw",
        }
        if i:
            cn_from_cnm1 = np.linalg.inv(ref_from[name]) @ ref_from[order[i - 1]]
            cam["T_cn_cnm1"] = cn_from_cnm1.tolist()
        doc[f"cam{i}"] = cam
    path.write_text(yaml.safe_dump(doc))


def test_compare_rig_with_a_perturbed_kalibr_camchain(
    lab_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = {s.name: s.ref_from_sensor.matrix for s in lab_rig.sensors if s.ref_from_sensor}
    changed = dict(truth)
    changed["mono"] = _perturbed(truth["mono"], [1, 2, -1], 0.5, [0.003, 0.0, -0.004])  # 5 mm
    changed["ir"] = _perturbed(truth["ir"], [0, 0, 1], 1.25, [0.0, 0.0, 0.0])
    chain = tmp_path / "camchain.yaml"
    # chained through ir and mono: cam2 (depth) is reached through cam1 (ir) and cam0 (rgb)
    _camchain(chain, ["rgb", "ir", "depth", "mono"], changed)
    cmp = compare_poses(load_poses(LAB4), load_poses(chain))
    assert list(cmp.sensors) == ["mono", "ir", "depth"]
    assert cmp.sensors["mono"].trans_mm == pytest.approx(5.0, abs=1e-9)
    assert cmp.sensors["mono"].rot_deg == pytest.approx(0.5, abs=1e-9)
    assert cmp.sensors["ir"].rot_deg == pytest.approx(1.25, abs=1e-9)
    assert cmp.sensors["ir"].trans_mm == pytest.approx(0.0, abs=1e-9)
    assert cmp.sensors["depth"].rot_deg == pytest.approx(0.0, abs=1e-6)
    assert all(d.trans_sigma is None for d in cmp.sensors.values())  # no covariance anywhere
    # CLI: the table, and JSON with the same numbers
    assert main(["compare", str(LAB4), str(chain)]) == 0
    out = capsys.readouterr().out
    assert "kalibr camchain" in out and "rig" in out
    row = next(line for line in out.splitlines() if line.startswith("mono "))
    assert row.split()[2:4] == ["0.500", "5.0"]
    assert main(["compare", str(LAB4), str(chain), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sensors"]["ir"]["rot_deg"] == pytest.approx(1.25)
    assert main(["compare", "lab4", str(chain), "--json"]) == 0  # a preset name is a rig
    assert json.loads(capsys.readouterr().out)["sensors"] == doc["sensors"]
    # the camchain as A with another reference: cam names mapped, B re-expressed in A's ref
    names = [
        "--name",
        "cam0=ir",
        "--name",
        "cam1=rgb",
        "--name",
        "cam2=depth",
        "--name",
        "cam3=mono",
    ]
    _camchain(chain, ["ir", "rgb", "depth", "mono"], changed)
    assert main(["compare", str(chain), str(LAB4), "--json", *names]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "ir" and set(doc["sensors"]) == {"rgb", "depth", "mono"}
    # rgb relative to ir: ir's 1.25 deg turn is the only change between them
    assert doc["sensors"]["rgb"]["rot_deg"] == pytest.approx(1.25, abs=1e-9)


def _calib_doc(
    path: Path, ref_from: dict[str, np.ndarray], sigma_t_m: float, sigma_r_rad: float
) -> None:
    cov = np.diag([sigma_t_m**2] * 3 + [sigma_r_rad**2] * 3)
    doc = {
        "ballcal_calibration": 1,
        "reference": "rgb",
        "method": "joint",
        "sensors": [
            {
                "sensor": n,
                "parent_frame": "rgb",
                "child_frame": n,
                "parent_from_child": m.tolist(),
                "uncertainty": {"covariance_6x6": cov.tolist()},
            }
            for n, m in ref_from.items()
            if n != "rgb"
        ],
    }
    path.write_text(yaml.safe_dump(doc))


def test_compare_in_units_of_sigma(lab_rig: Rig, tmp_path: Path) -> None:
    truth = {s.name: s.ref_from_sensor.matrix for s in lab_rig.sensors if s.ref_from_sensor}
    a, b = tmp_path / "a.calib.yaml", tmp_path / "b.calib.json"
    moved = dict(truth)
    # 4 mm along the parent's x, no rotation: T_A T_B^-1 is a pure 4 mm translation
    moved["mono"] = truth["mono"].copy()
    moved["mono"][:3, 3] += [0.004, 0.0, 0.0]
    # 0.3 deg about the parent frame's z, applied on the left: rotation vector (0, 0, 0.3 deg)
    moved["ir"] = truth["ir"].copy()
    moved["ir"][:3, :3] = (
        Rotation.from_euler("z", 0.3, degrees=True).as_matrix() @ truth["ir"][:3, :3]
    )
    moved["ir"][:3, 3] = Rotation.from_euler("z", 0.3, degrees=True).apply(truth["ir"][:3, 3])
    _calib_doc(a, moved, sigma_t_m=0.002, sigma_r_rad=np.radians(0.1))
    cmp = compare_poses(load_poses(a), load_poses(LAB4))
    assert cmp.sensors["mono"].trans_sigma == pytest.approx(2.0, rel=1e-9)  # 4 mm / 2 mm
    assert cmp.sensors["mono"].rot_sigma == pytest.approx(0.0, abs=1e-9)
    assert cmp.sensors["ir"].rot_sigma == pytest.approx(3.0, rel=1e-6)  # 0.3 deg / 0.1 deg
    assert cmp.sensors["ir"].trans_sigma == pytest.approx(0.0, abs=1e-6)
    assert cmp.sensors["mono"].sigma_from == "A"
    # both with a covariance: summed, sqrt(2) larger sigma
    b.write_text(json.dumps(yaml.safe_load(a.read_text()).copy()))
    _calib_doc(tmp_path / "b.yaml", truth, sigma_t_m=0.002, sigma_r_rad=np.radians(0.1))
    cmp = compare_poses(load_poses(a), load_poses(tmp_path / "b.yaml"))
    assert cmp.sensors["mono"].trans_sigma == pytest.approx(2.0 / np.sqrt(2), rel=1e-9)
    assert cmp.sensors["mono"].sigma_from == "A+B"
    assert compare_poses(load_poses(b), load_poses(a)).sensors["mono"].trans_mm == 0.0


def test_compare_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.yaml"
    junk.write_text("just: text\n")
    assert main(["compare", str(LAB4), str(junk)]) == 1
    assert "not a ballcal calibration, a rig YAML or a Kalibr camchain" in capsys.readouterr().err
    assert main(["compare", str(LAB4), str(tmp_path / "none.yaml")]) == 1
    assert "file not found" in capsys.readouterr().err
    chain = tmp_path / "c.yaml"
    chain.write_text(
        yaml.safe_dump({"cam0": {"rostopic": "/a/image"}, "cam1": {"rostopic": "/b/image"}})
    )
    with pytest.raises(ReplayError, match="cam1: no T_cn_cnm1"):
        load_poses(chain)
    chain.write_text(yaml.safe_dump({"cam0": {"rostopic": "/x/image"}}))
    assert main(["compare", str(LAB4), str(chain)]) == 1
    assert "has no sensor 'rgb'" in capsys.readouterr().err
