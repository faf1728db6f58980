"""calibrate.joint: the joint solve against synthetic ground truth (known answers)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import yaml

from ballcal.calibrate import (
    CalibrationError,
    CentreTrack,
    JointOptions,
    calibrate_rig,
    calibration_document,
    joint_solve,
    simulate_rig_tracks,
)
from ballcal.calibrate.transforms import from_xyz_rpy, invert

Array = npt.NDArray[np.float64]
D = np.radians
POSES: dict[str, Array] = {
    "rgb": np.eye(4),
    "mono": from_xyz_rpy(0.45, 0.05, 0.10, D(1.5), D(-12.0), D(2.0)),
    "ir": from_xyz_rpy(-0.50, -0.10, 0.15, D(-2.0), D(13.0), D(-3.0)),
    "depth": from_xyz_rpy(0.95, -0.35, 0.35, D(3.0), D(-22.0), D(-6.0)),
}
DEPTH = ("depth",)
R0 = 0.12
NOISE_FREE = {"bearing_sigma_rad": 0.0, "range_sigma_rel": 0.0, "depth_sigma_m": 0.0}


def _err(est: Array, true: Array) -> tuple[float, float]:
    """(rotation error deg, translation error mm)."""
    d = est[:3, :3] @ true[:3, :3].T
    ang = float(np.degrees(np.arccos(np.clip((np.trace(d) - 1.0) / 2.0, -1.0, 1.0))))
    return ang, float(1e3 * np.linalg.norm(est[:3, 3] - true[:3, 3]))


def _perturbed(poses: dict[str, Array], seed: int) -> dict[str, Array]:
    rng = np.random.default_rng(seed)
    out = {}
    for n, p in poses.items():
        if n == "rgb":
            continue
        d = from_xyz_rpy(*rng.normal(0, 0.02, 3), *rng.normal(0, 0.01, 3))
        out[n] = p @ d
    return out


def test_noise_free_is_exact_with_every_unknown() -> None:
    """No noise, radius 2.5 % off, depth 3 % long, clocks ±30 ms: everything recovered."""
    tracks, _, _ = simulate_rig_tracks(
        POSES,
        depth_sensors=DEPTH,
        **NOISE_FREE,
        radius_scale=1.025,
        depth_scale={"depth": 1.03},
        clock_offset_ns={"mono": 30_000_000, "ir": -30_000_000},
        seed=0,
    )
    opts = JointOptions(estimate_radius=True, estimate_time_offsets=True)
    # radius is estimated with depth's scale fixed; estimate the scale with the radius known
    res = joint_solve(
        tracks,
        "rgb",
        detector_radius_m=R0,
        depth_sensors=DEPTH,
        initial=_perturbed(POSES, 1),
        initial_time_offsets_ns={"mono": 27_000_000, "ir": -26_000_000},
        options=JointOptions(
            radius_m=1.025 * R0, estimate_depth_scale=True, estimate_time_offsets=True
        ),
    )
    for name, s in res.sensors.items():
        np.testing.assert_allclose(s.ref_from_sensor, POSES[name], atol=1e-6)
    assert res.sensors["depth"].depth_scale == pytest.approx(1.03, abs=1e-6)
    assert res.sensors["mono"].time_offset_ns == pytest.approx(30_000_000, abs=1_000)
    assert res.sensors["ir"].time_offset_ns == pytest.approx(-30_000_000, abs=1_000)
    # radius estimated (depth scale 1): a radius fault alone
    tracks, _, _ = simulate_rig_tracks(
        POSES,
        depth_sensors=DEPTH,
        **NOISE_FREE,
        radius_scale=1.025,
        seed=0,
    )
    res = joint_solve(
        tracks,
        "rgb",
        detector_radius_m=R0,
        depth_sensors=DEPTH,
        initial=_perturbed(POSES, 2),
        options=opts,
    )
    assert res.radius_m == pytest.approx(1.025 * R0, abs=1e-8)
    for name, s in res.sensors.items():
        np.testing.assert_allclose(s.ref_from_sensor, POSES[name], atol=1e-6)


def test_depth_model_includes_the_cap_fit_pull() -> None:
    """Noise-free depth centres as ballcal's sphere fit of radius r₀ gives them on a
    sphere of radius k·ρ·r₀ (pulled η (kρ − 1) r₀ nearer, ``DEPTH_CAP_GAIN``): with the
    pull modelled the depth scale and the radius come out exact; leaving it out
    (``depth_cap_gain=0``) biases them by about η (kρ − 1) r₀ / range (~0.03 %)."""
    for kwargs, opts in (
        ({"depth_scale": {"depth": 1.03}}, {"estimate_depth_scale": True}),
        ({"radius_scale": 1.025}, {"estimate_radius": True}),
    ):
        tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, **NOISE_FREE, **kwargs)
        out = []
        for gain in (None, 0.0):
            extra = {} if gain is None else {"depth_cap_gain": gain}
            res = joint_solve(
                tracks,
                "rgb",
                detector_radius_m=R0,
                depth_sensors=DEPTH,
                initial=_perturbed(POSES, 3),
                options=JointOptions(**opts, **extra),
            )
            k = res.sensors["depth"].depth_scale
            assert k is not None and res.radius_m is not None
            out.append((k, res.radius_m / R0))
        truth = (kwargs.get("depth_scale", {}).get("depth", 1.0), kwargs.get("radius_scale", 1.0))
        np.testing.assert_allclose(out[0], truth, atol=1e-7)
        assert max(abs(out[1][0] - truth[0]), abs(out[1][1] - truth[1])) > 1e-4, out


def test_relabelled_and_re_referenced_rig_gives_the_same_answer() -> None:
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, seed=3)
    base = joint_solve(tracks, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)
    # sensor order does not matter
    shuffled = {n: tracks[n] for n in ("rgb", "depth", "ir", "mono")}
    again = joint_solve(shuffled, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)
    for n, s in base.sensors.items():
        np.testing.assert_allclose(again.sensors[n].ref_from_sensor, s.ref_from_sensor, atol=1e-7)
    # another reference: the same rig, expressed in mono's frame
    other = joint_solve(tracks, "mono", detector_radius_m=R0, depth_sensors=DEPTH)
    mono_from_rgb = other.sensors["rgb"].ref_from_sensor
    for n, s in base.sensors.items():
        if n == "mono":
            continue
        expect = invert(base.sensors["mono"].ref_from_sensor) @ s.ref_from_sensor
        rot, t = _err(other.sensors[n].ref_from_sensor, expect)
        assert rot < 1e-5 and t < 1e-4, (n, rot, t)
    rot, t = _err(invert(mono_from_rgb), base.sensors["mono"].ref_from_sensor)
    assert rot < 1e-5 and t < 1e-4


def test_unconnected_sensor_is_a_clear_error() -> None:
    n = 300
    vis = {"ir": np.arange(n) < 0}  # ir never sees the ball
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, visible=vis, seed=0, n_points=n)
    tracks["ir"] = CentreTrack(
        "ir", np.array([1, 2, 3], dtype=np.int64), np.ones((3, 3)), np.tile(np.eye(3), (3, 1, 1))
    )
    with pytest.raises(CalibrationError, match=r"ir: not connected to rgb"):
        joint_solve(tracks, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)


@pytest.mark.parametrize("seed", range(5))
def test_anisotropic_noise_joint_beats_spw(seed: int) -> None:
    """Range noise 0.4 % (16 mm at 4 m), bearing 0.1 mrad: the joint solve uses the
    anisotropy, SPW cannot."""
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, seed=seed)
    calib = calibrate_rig(
        tracks,
        "rgb",
        method="joint",
        association="interpolate",
        refine_rule="chauvenet",
        depth_sensors=DEPTH,
        detector_radius_m=R0,
    )
    for name, s in calib.sensors.items():
        rot_j, t_j = _err(s.ref_from_sensor["joint"], POSES[name])
        assert rot_j < 0.05 and t_j < 2.0, (name, rot_j, t_j)
    worst_spw = max(_err(s.ref_from_sensor["spw"], POSES[n])[1] for n, s in calib.sensors.items())
    worst_joint = max(
        _err(s.ref_from_sensor["joint"], POSES[n])[1] for n, s in calib.sensors.items()
    )
    assert worst_joint < 0.5 * worst_spw


@pytest.mark.parametrize("seed", range(3))
def test_radius_depth_scale_and_clocks_recovered(seed: int) -> None:
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, radius_scale=1.025, seed=seed)
    res = joint_solve(
        tracks,
        "rgb",
        detector_radius_m=R0,
        depth_sensors=DEPTH,
        options=JointOptions(estimate_radius=True),
    )
    assert abs(res.radius_m / (1.025 * R0) - 1.0) < 0.002
    assert res.radius_sigma_m is not None and res.radius_sigma_m < 0.001 * R0
    for name, s in res.sensors.items():
        rot, t = _err(s.ref_from_sensor, POSES[name])
        assert rot < 0.05 and t < 2.0, (name, rot, t)
    tracks, _, _ = simulate_rig_tracks(
        POSES, depth_sensors=DEPTH, depth_scale={"depth": 1.03}, seed=seed
    )
    res = joint_solve(
        tracks,
        "rgb",
        detector_radius_m=R0,
        depth_sensors=DEPTH,
        options=JointOptions(estimate_depth_scale=True),
    )
    k = res.sensors["depth"].depth_scale
    assert k is not None and abs(k / 1.03 - 1.0) < 0.001
    assert any("depth reads +3.0" in w for w in res.warnings)
    offsets = {"mono": 30_000_000, "ir": -30_000_000}
    tracks, _, _ = simulate_rig_tracks(
        POSES, depth_sensors=DEPTH, clock_offset_ns=offsets, seed=seed
    )
    res = joint_solve(
        tracks,
        "rgb",
        detector_radius_m=R0,
        depth_sensors=DEPTH,
        options=JointOptions(estimate_time_offsets=True),
    )
    period_ns = 33_333_333
    for name, off in offsets.items():
        got = res.sensors[name].time_offset_ns
        assert got is not None and abs(got - off) < 0.1 * period_ns, (name, got)
    for name, s in res.sensors.items():
        rot, t = _err(s.ref_from_sensor, POSES[name])
        assert rot < 0.05 and t < 2.0, (name, rot, t)


def test_unestimated_clock_offset_is_warned_not_silent() -> None:
    tracks, _, _ = simulate_rig_tracks(
        POSES, depth_sensors=DEPTH, clock_offset_ns={"mono": 30_000_000}, seed=0
    )
    res = joint_solve(tracks, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)
    assert any(w.startswith("mono: residuals follow the ball's velocity") for w in res.warnings)
    assert not any(w.startswith("ir: residuals follow") for w in res.warnings)


def test_radius_without_depth_is_not_estimated_and_says_so() -> None:
    cams = {n: p for n, p in POSES.items() if n != "depth"}
    tracks, _, _ = simulate_rig_tracks(cams, seed=0)
    res = joint_solve(
        tracks, "rgb", detector_radius_m=R0, options=JointOptions(estimate_radius=True)
    )
    assert not res.radius_estimated and res.radius_m == R0
    assert any("radius not estimable without a depth sensor" in w for w in res.warnings)


def test_uncertainty_is_honest_over_seeds() -> None:
    """Normalised errors (true error / reported 1σ, per component) fall in the 1/2/3σ
    bands at 68/95/99.7 % within ±10 points over 20 seeds × 3 sensors × 6 components."""
    z = []
    for seed in range(20):
        tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, seed=100 + seed)
        res = joint_solve(tracks, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)
        for n, s in res.sensors.items():
            from scipy.spatial.transform import Rotation

            e_rot = Rotation.from_matrix(s.ref_from_sensor[:3, :3] @ POSES[n][:3, :3].T)
            err = np.r_[s.ref_from_sensor[:3, 3] - POSES[n][:3, 3], e_rot.as_rotvec()]
            z.append(np.abs(err) / np.sqrt(np.diag(s.covariance)))
    za = np.concatenate(z)
    for k, expect in ((1, 68.3), (2, 95.4), (3, 99.7)):
        assert abs(100 * float((za < k).mean()) - expect) <= 10.0, (k, (za < k).mean())


def test_incomplete_overlap_corridor() -> None:
    """5 cameras 1.2 m apart along a corridor, the middle one the reference; the ball
    sweeps end to end and each camera sees it within 1.3 m of its axis, so the ends never
    see it together. The joint solve chains through the neighbours."""
    n = 600
    poses = {f"c{i}": from_xyz_rpy(1.2 * (i - 2), 0.0, 0.0, 0.0, 0.0, 0.0) for i in range(5)}
    k = np.arange(n)
    x = -3.0 + 6.0 * (0.5 - 0.5 * np.cos(2 * np.pi * 2 * k / n))
    truth = np.stack([x, 0.4 * np.sin(k * 0.05), 3.5 + 0.6 * np.sin(k * 0.031)], axis=1)
    vis = {name: np.abs(x - p[0, 3]) < 1.3 for name, p in poses.items()}
    assert not (vis["c0"] & vis["c4"]).any()
    rng = np.random.default_rng(4)
    stamps = k.astype(np.int64) * 33_333_333 + 1_000_000_000
    tracks = {}
    for name, pose in poses.items():
        p = (invert(pose) @ np.c_[truth, np.ones(n)].T).T[:, :3]
        d = np.linalg.norm(p, axis=1)
        uu = np.einsum("ni,nj->nij", p / d[:, None], p / d[:, None])
        cov = uu * ((0.004 * d) ** 2)[:, None, None]
        cov += (np.eye(3) - uu) * ((1e-4 * d) ** 2)[:, None, None]
        noise = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
        keep = vis[name]
        tracks[name] = CentreTrack(name, stamps[keep], (p + noise)[keep], cov[keep])
    res = joint_solve(tracks, "c2", detector_radius_m=R0)
    for name, s in res.sensors.items():
        true = invert(poses["c2"]) @ poses[name]
        rot, terr = _err(s.ref_from_sensor, true)
        # the far cameras sit at the end of a chain (1 sigma up to ~4 mm along x, 0.06 deg)
        assert rot < 0.15 and terr < 8.0, (name, rot, terr)
        t_err = np.abs(s.ref_from_sensor[:3, 3] - true[:3, 3])
        assert np.all(t_err < 4.0 * np.sqrt(np.diag(s.covariance)[:3])), (name, t_err)
    # the paper's procedure chains pairwise fits and is far worse on the far cameras
    cal = calibrate_rig(
        tracks, "c2", method="mpw-refine", association="interpolate", refine_rule="chauvenet"
    )
    far = max(_err(cal.sensors[n].final, invert(poses["c2"]) @ poses[n])[1] for n in ("c0", "c4"))
    far_joint = max(
        _err(res.sensors[n].ref_from_sensor, invert(poses["c2"]) @ poses[n])[1]
        for n in ("c0", "c4")
    )
    assert far_joint < 0.5 * far


def test_calibration_document_carries_the_joint_results(tmp_path: Path) -> None:
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, radius_scale=1.02, seed=1)
    calib = calibrate_rig(
        tracks,
        "rgb",
        method="joint",
        association="interpolate",
        depth_sensors=DEPTH,
        detector_radius_m=R0,
        joint=JointOptions(estimate_radius=True),
        focal_px={"rgb": 540.0, "mono": 620.0, "ir": 300.0},
    )
    doc = calibration_document(calib)
    assert doc["method"] == "joint"
    assert doc["ball_radius_m"] == pytest.approx(1.02 * R0, rel=0.002)
    assert doc["ball_radius_sigma_m"] > 0 and doc["ball_radius_estimated"] is True
    for s in doc["sensors"]:
        assert s["method"] == "joint"
        assert len(s["uncertainty"]["t_sigma_mm"]) == 3
        assert all(v > 0 for v in s["uncertainty"]["rpy_sigma_deg"])
        assert np.asarray(s["uncertainty"]["covariance_6x6"]).shape == (6, 6)
        np.testing.assert_allclose(
            s["parent_from_child"], s["methods"]["joint"]["parent_from_child"]
        )
    mono = next(s for s in doc["sensors"] if s["sensor"] == "mono")
    assert mono["joint_residuals"]["bearing_rms_px"] > 0
    depth = next(s for s in doc["sensors"] if s["sensor"] == "depth")
    assert depth["joint_residuals"]["bearing_rms_px"] is None
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(doc))  # plain data, YAML-serialisable


def test_free_running_cameras_at_other_phases() -> None:
    """Cameras whose frames fall 11 and 22 ms after the reference's (no common stamps):
    every detection is interpolated on the shared ball track, none is left alone."""
    from ballcal.calibrate.synthetic import lissajous_m

    rng = np.random.default_rng(2)
    n = 300
    phase = {"mono": 11_000_000, "ir": 22_000_000}
    tracks = {}
    for name, pose in POSES.items():
        t = np.arange(n, dtype=np.int64) * 33_333_333 + 1_000_000_000 + phase.get(name, 0)
        x = lissajous_m(t * 1e-9 * 1.5, (0.0, 0.0, 3.5), (1.0, 0.6, 1.0))
        p = (invert(pose) @ np.c_[x, np.ones(n)].T).T[:, :3]
        d = np.linalg.norm(p, axis=1)
        uu = np.einsum("ni,nj->nij", p / d[:, None], p / d[:, None])
        cov = (
            uu * ((0.004 * d) ** 2)[:, None, None]
            + (np.eye(3) - uu) * ((1e-4 * d) ** 2)[:, None, None]
        )
        noise = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
        tracks[name] = CentreTrack(name, t, p + noise, cov)
    res = joint_solve(tracks, "rgb", detector_radius_m=R0)
    assert res.knot_stamps_ns.size <= 310  # the reference's frames, not one per detection
    for name, s in res.sensors.items():
        rot, terr = _err(s.ref_from_sensor, POSES[name])
        assert rot < 0.05 and terr < 2.0, (name, rot, terr)
        assert max(s.t_sigma_mm) < 1.0


@pytest.mark.parametrize("jitter_m", [0.0, 1e-4])
def test_ball_held_still_is_refused(jitter_m: float) -> None:
    rng = np.random.default_rng(0)
    n = 200
    stamps = np.arange(n, dtype=np.int64) * 33_333_333
    ball_ref = np.array([0.1, 0.0, 3.0])
    tracks = {}
    for name, pose in POSES.items():
        c = (invert(pose) @ np.r_[ball_ref, 1.0])[:3] + rng.normal(0, jitter_m + 1e-12, (n, 3))
        tracks[name] = CentreTrack(name, stamps, c, np.tile(np.eye(3) * 1e-6, (n, 1, 1)))
    with pytest.raises(CalibrationError, match="hardly moved in its view"):
        joint_solve(tracks, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)


def test_calibrate_rig_joint_with_clock_estimation_has_no_false_warnings() -> None:
    offsets = {"mono": 30_000_000, "ir": -30_000_000}
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, clock_offset_ns=offsets, seed=5)
    calib = calibrate_rig(
        tracks,
        "rgb",
        method="joint",
        association="interpolate",
        time_offsets="estimate",
        depth_sensors=DEPTH,
        detector_radius_m=R0,
    )
    for name, off in offsets.items():
        got = calib.sensors[name].time_offset_ns
        assert got is not None and abs(got - off) < 3_333_333
        rot, t = _err(calib.sensors[name].final, POSES[name])
        assert rot < 0.05 and t < 2.0
    assert not [w for w in calib.warnings if "not identifiable" in w or "own SPW" in w]


def test_joint_leaves_out_a_sensor_it_cannot_solve_and_keeps_the_rest() -> None:
    tracks, _, _ = simulate_rig_tracks(POSES, depth_sensors=DEPTH, seed=6)
    ir = tracks["ir"]
    keep = np.arange(40, 48)  # 8 consecutive frames: the ball hardly moves
    tracks["ir"] = CentreTrack(
        "ir", ir.stamps_ns[keep], ir.centres_m[keep], ir.covariances_m2[keep]
    )  # type: ignore[index]
    calib = calibrate_rig(
        tracks,
        "rgb",
        method="joint",
        association="interpolate",
        depth_sensors=DEPTH,
        detector_radius_m=R0,
        min_pair_points=6,
    )
    assert calib.joint is not None
    assert "ir" not in calib.joint.sensors
    assert any(w.startswith("ir: left out of the joint solve") for w in calib.warnings)
    for name in ("mono", "depth"):
        assert calib.sensors[name].method == "joint"
        rot, t = _err(calib.sensors[name].final, POSES[name])
        assert rot < 0.05 and t < 2.0


def test_camera_range_scale_recovered_noise_free() -> None:
    """``estimate_range_scale``: a camera whose size-based ranges read 0.4 % long."""
    tracks, _, _ = simulate_rig_tracks(
        POSES,
        depth_sensors=DEPTH,
        **NOISE_FREE,
        seed=0,
    )
    mono = tracks["mono"]
    tracks["mono"] = CentreTrack(
        "mono", mono.stamps_ns, 1.004 * mono.centres_m, mono.covariances_m2
    )
    res = joint_solve(
        tracks,
        "rgb",
        detector_radius_m=R0,
        depth_sensors=DEPTH,
        initial=_perturbed(POSES, 3),
        options=JointOptions(estimate_range_scale=True, variance_components=False),
    )
    assert res.sensors["mono"].depth_scale == pytest.approx(1.004, abs=1e-7)
    for name, s in res.sensors.items():
        np.testing.assert_allclose(s.ref_from_sensor, POSES[name], atol=1e-6)


def test_rig_sensor_without_detections_is_named(lab_rig: object) -> None:
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.evaluate import evaluate_methods, format_table

    rig: Any = lab_rig
    truth = {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor}
    seen = {n: p for n, p in truth.items() if n != "ir"}
    tracks, _, _ = simulate_rig_tracks(seen, depth_sensors=DEPTH, seed=0)
    calib = calibrate_with_rig(
        tracks, rig, rig.reference, {"method": "joint", "association": "interpolate"}
    )
    assert "ir" in calib.uncalibrated
    assert "ir: no detections in the centres log; not calibrated" in calib.warnings
    estimates = {"joint": {n: s.final for n, s in calib.sensors.items()}}
    table = format_table(evaluate_methods(estimates, truth, rig.reference), ["joint"])
    assert any(line.startswith("ir") and "not calibrated" in line for line in table.splitlines())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bias_budget_covers_a_constant_bearing_error(seed: int) -> None:
    """A constant bearing error δ in one camera's detections (a centre pulled the same way
    in every frame) is invisible in the residuals: the solve rotates that sensor by δ. The
    bias budget (consider parameters) adds exactly that to the reported covariance: the
    error is ~1σ with a budget of δ, and many σ without one. The estimate is the same."""
    from scipy.spatial.transform import Rotation

    delta = 3e-4  # rad, about mono's x axis (0.19 px at f = 620 px)
    focal = {"rgb": 540.0, "mono": 620.0, "ir": 300.0, "depth": 525.0}
    tracks, _, _ = simulate_rig_tracks(
        POSES, depth_sensors=DEPTH, seed=seed, bearing_sigma_rad=2e-5, range_sigma_rel=5e-4
    )
    rot = Rotation.from_rotvec([delta, 0.0, 0.0]).as_matrix()
    m = tracks["mono"]
    tracks["mono"] = CentreTrack(
        "mono", m.stamps_ns, m.centres_m @ rot.T, m.covariances_m2, m.frame_index
    )
    z = {}
    poses = {}
    for budget in (0.0, delta * focal["mono"]):
        opts = JointOptions(
            bearing_bias_sigma_px=budget, range_bias_sigma=0.0, depth_range_bias_sigma=0.0
        )
        res = joint_solve(
            tracks, "rgb", detector_radius_m=R0, depth_sensors=DEPTH, focal_px=focal,
            options=opts,
        )  # fmt: skip
        s = res.sensors["mono"]
        poses[budget] = s.ref_from_sensor
        e = Rotation.from_matrix(s.ref_from_sensor[:3, :3] @ POSES["mono"][:3, :3].T).as_rotvec()
        assert 0.8 * delta < np.linalg.norm(e) < 1.2 * delta  # the bias is absorbed
        u = e / np.linalg.norm(e)
        z[budget] = float(np.linalg.norm(e) / np.sqrt(u @ s.covariance[3:, 3:] @ u))
    assert z[0.0] > 5.0
    assert 0.6 < z[delta * focal["mono"]] < 1.4
    np.testing.assert_allclose(poses[0.0], poses[delta * focal["mono"]], atol=1e-12)


def test_weakest_link_of_each_chain_is_reported() -> None:
    """ir never sees the ball with the reference and shares 40 samples with mono, which
    shares 80 with rgb: ir's chain is rgb-mono-ir and its weakest link mono-ir (40); mono's
    is rgb-mono (80). The calibration document carries it."""
    n = 300
    t = np.arange(n)
    visible = {
        "rgb": t < 150,
        "mono": (t >= 70) & (t < 190),
        "ir": t >= 150,
    }
    poses = {k: POSES[k] for k in visible}
    tracks, _, _ = simulate_rig_tracks(poses, seed=4, visible=visible)
    res = joint_solve(tracks, "rgb")
    assert res.sensors["ir"].weakest_link == ("mono", "ir", 40)
    assert res.sensors["mono"].weakest_link == ("rgb", "mono", 80)
    assert "rgb" not in res.sensors  # the reference has no chain
    from ballcal.calibrate.output import joint_fields

    doc = joint_fields(res.sensors["ir"])
    assert doc["weakest_link"] == {"pair": ["mono", "ir"], "shared_samples": 40}


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_far_cameras_through_a_few_shared_points_are_not_silently_wrong(seed: int) -> None:
    """mono and ir overlap the reference rgb only through 12 shared samples (the issue's
    far cameras): their weakest link says so, and each pose is either within its reported
    uncertainty (Mahalanobis distance inside the 99.9 % bound of 6 degrees of freedom) or
    carries a warning naming the sensor — never a confident wrong pose."""
    from scipy.spatial.transform import Rotation
    from scipy.stats import chi2

    n = 300
    t = np.arange(n)
    visible = {"rgb": t < 160, "mono": t >= 148, "ir": t >= 148}
    poses = {k: POSES[k] for k in visible}
    tracks, _, _ = simulate_rig_tracks(poses, seed=seed, visible=visible)
    res = joint_solve(tracks, "rgb")
    for name in ("mono", "ir"):
        s = res.sensors[name]
        assert s.weakest_link is not None and s.weakest_link[2] == 12
        e_rot = Rotation.from_matrix(s.ref_from_sensor[:3, :3] @ poses[name][:3, :3].T)
        err = np.r_[s.ref_from_sensor[:3, 3] - poses[name][:3, 3], e_rot.as_rotvec()]
        d2 = float(err @ np.linalg.solve(s.covariance, err))
        warned = any(w.startswith(f"{name}:") for w in res.warnings)
        assert d2 < chi2.ppf(0.999, 6) or warned, (name, d2, res.warnings)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spread_threshold_follows_the_detections_noise(seed: int) -> None:
    """The same small motion (about 1 cm of spread) carries a pose when the detections are
    precise (0.1 mm) and is refused when its spread is within 3x their noise (1 cm): the
    refusal is derived from the covariances, not a fixed length."""
    amp = (0.012, 0.008, 0.006)
    precise, _, _ = simulate_rig_tracks(
        POSES,
        depth_sensors=DEPTH,
        bearing_sigma_rad=3e-6,
        range_sigma_rel=3e-5,
        depth_sigma_m=1e-4,
        amplitude_m=amp,
        seed=seed,
    )
    res = joint_solve(precise, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)
    for name, s in res.sensors.items():
        _rot, terr = _err(s.ref_from_sensor, POSES[name])
        # precise but tiny: a pose comes out, its error within its own 4 sigma
        assert terr < 4.0 * max(s.t_sigma_mm) + 0.5, (name, terr, s.t_sigma_mm)
    noisy, _, _ = simulate_rig_tracks(
        POSES,
        depth_sensors=DEPTH,
        range_sigma_rel=0.01,
        depth_sigma_m=0.01,
        amplitude_m=amp,
        seed=seed,
    )
    with pytest.raises(CalibrationError, match=r"hardly moved in its view .*x its detections"):
        joint_solve(noisy, "rgb", detector_radius_m=R0, depth_sensors=DEPTH)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("n_points", [40, 100])
@pytest.mark.parametrize("amplitude_m", [(0.15, 0.08, 0.05), (1.0, 0.6, 1.0)])
def test_poorly_determined_pose_is_marked_unreliable_never_silently_wrong(
    seed: int, n_points: int, amplitude_m: tuple[float, float, float]
) -> None:
    """Short tracks (1.3-3.3 s), small or large motion: every pose off by more than the
    reliability limits (20 mm / 0.5 deg) is marked ``unreliable`` (in the result, the
    calibration document's ``status`` and a warning naming the sensor); a pose marked
    ``calibrated`` is within those limits."""
    tracks, _, _ = simulate_rig_tracks(
        POSES, depth_sensors=DEPTH, n_points=n_points, amplitude_m=amplitude_m, seed=seed
    )
    calib = calibrate_rig(
        tracks, "rgb", method="joint", association="interpolate", depth_sensors=DEPTH
    )
    doc = calibration_document(calib)
    status = {s["sensor"]: s["status"] for s in doc["sensors"]}
    assert set(status) == set(POSES) - {"rgb"}
    assert calib.sensors.keys() == status.keys()
    for name, s in calib.sensors.items():
        rot, terr = _err(s.final, POSES[name])
        if rot > 0.5 or terr > 20.0:
            assert s.unreliable is not None, (name, rot, terr)
        if s.unreliable is not None:
            assert status[name] == "unreliable"
            assert any(
                w.startswith(f"{name}: ") or (name in w and "marked unreliable" in w)
                for w in doc["warnings"]
            ), doc["warnings"]
        else:
            assert status[name] == "calibrated"
            assert rot <= 0.5 and terr <= 20.0, (name, rot, terr)
