"""calibrate_rig end to end on the example rigs' ground truth (seeded synthetic tracks)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ballcal.calibrate import (
    CalibrationError,
    CalibrationOptions,
    CentreTrack,
    calibrate_rig,
    simulate_tracks,
)
from ballcal.calibrate.transforms import apply, from_xyz_rpy, invert, rotation_angle_rad
from ballcal.schemas import Rig

BASE = CalibrationOptions(method="mpw-refine", association="stamps", refine_rule="paper")
"""The paper's pairing and refinement rule, with the gross-outlier gate and covariance
weights: what these tests exercise (the commands' defaults are the joint solve)."""


def _truth(rig: Rig) -> dict[str, np.ndarray]:
    out = {}
    for s in rig.sensors:
        assert s.ref_from_sensor is not None
        out[s.name] = s.ref_from_sensor.matrix
    return out


def _err(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(degrees, millimetres) between two transforms."""
    deg = float(np.degrees(rotation_angle_rad(a[:3, :3], b[:3, :3])))
    return deg, float(1e3 * np.linalg.norm(a[:3, 3] - b[:3, 3]))


@pytest.mark.parametrize("rig_name", ["lab_rig", "car_rig"])
@pytest.mark.parametrize(
    ("paths", "combine"),
    [("all", "svd"), ("all", "euler"), ("all", "quaternion"), ("length2", "svd"),
     ("longest", "quaternion"), ("n-length3", "euler"), ("max-length:2", "svd")],
)  # fmt: skip
def test_noise_free_exact(rig_name: str, paths: str, combine: str, request) -> None:  # type: ignore[no-untyped-def]
    rig = request.getfixturevalue(rig_name)
    truth = _truth(rig)
    tracks, _ = simulate_tracks(truth, n_points=40, noise_m=0.0, seed=1)
    res = calibrate_rig(tracks, rig.reference, BASE, paths=paths, combine=combine)
    assert set(res.sensors) == set(truth) - {rig.reference}
    for name, s in res.sensors.items():
        for method in ("spw", "mpw", "mpw-refine"):
            np.testing.assert_allclose(s.ref_from_sensor[method], truth[name], atol=1e-9)
        assert s.residuals["spw"].rms_m < 1e-9


def test_lab4_noisy_with_outliers_accuracy(lab_rig: Rig) -> None:
    truth = _truth(lab_rig)
    noise = {"rgb": 0.004, "mono": 0.004, "ir": 0.010, "depth": 0.006}
    tracks, _ = simulate_tracks(truth, n_points=120, noise_m=noise, outlier_fraction=0.05, seed=3)
    res = calibrate_rig(tracks, "rgb", BASE, method="spw")
    assert not res.skipped_pairs and not res.uncalibrated
    for name, s in res.sensors.items():
        for method in ("spw", "mpw"):
            deg, mm = _err(s.ref_from_sensor[method], truth[name])
            assert deg < 0.4 and mm < 15.0, (name, method, deg, mm)
        raw_deg, _ = _err(res.pairs[("rgb", name)].raw.a_from_b, truth[name])
        assert raw_deg > _err(s.final, truth[name])[0]  # Chauvenet helped
        # 6 outliers injected per sensor (rgb's 6 also hit every pair)
        assert 100 <= s.points_used["spw"] <= 114
        t7 = s.table7
        assert t7 is not None
        assert t7.points[0] == 120 and t7.points[0] >= t7.points[1] >= t7.points[2]
        assert t7.mean_error_pct[1] < t7.mean_error_pct[0]
        assert t7.mean_reduction < 1.0 and t7.stdev_reduction < 1.0
        assert s.chauvenet_inliers.shape == s.stamps_ns.shape == s.errors["spw"].shape
        assert not (s.refine_inliers & ~s.chauvenet_inliers).any()
        assert s.points_used["mpw-refine"] == int(s.refine_inliers.sum())


def test_refine_rules_and_methods(car_rig: Rig) -> None:
    truth = _truth(car_rig)
    tracks, _ = simulate_tracks(truth, n_points=100, noise_m=0.01, seed=4)
    paper = calibrate_rig(tracks, "s0", BASE, method="mpw-refine")
    soft = calibrate_rig(tracks, "s0", BASE, method="mpw-refine", refine_rule="chauvenet")
    for name in paper.sensors:
        p, s = paper.sensors[name], soft.sensors[name]
        assert p.method == "mpw-refine"
        np.testing.assert_array_equal(p.final, p.ref_from_sensor["mpw-refine"])
        # paper's rule drops roughly half the points, the Chauvenet rule few
        assert p.points_used["mpw-refine"] < 0.75 * p.points_used["spw"]
        assert s.points_used["mpw-refine"] > 0.9 * s.points_used["spw"]
        assert _err(s.final, truth[name])[1] < 15.0
        np.testing.assert_array_equal(paper.ref_from_sensor(name, "spw"), p.ref_from_sensor["spw"])


def test_incomplete_overlap_uses_paths_through_other_sensors(lab_rig: Rig) -> None:
    truth = _truth(lab_rig)
    n = 150
    first, second = np.arange(n) < 80, np.arange(n) >= 70
    visible = {"rgb": first, "mono": np.ones(n, bool), "ir": np.ones(n, bool), "depth": second}
    tracks, _ = simulate_tracks(truth, n_points=n, noise_m=0.003, visible=visible, seed=5)
    res = calibrate_rig(tracks, "rgb", BASE, method="mpw-refine", min_pair_points=15)
    skipped = {(p.parent, p.child): p for p in res.skipped_pairs}
    assert ("rgb", "depth") in skipped and skipped[("rgb", "depth")].n_common == 10
    assert "need 15" in skipped[("rgb", "depth")].reason
    depth = res.sensors["depth"]
    assert "spw" not in depth.ref_from_sensor and depth.method == "mpw"
    assert depth.n_paths == 4  # rgb-mono-depth, rgb-ir-depth, rgb-mono-ir-depth, rgb-ir-mono-depth
    deg, mm = _err(depth.final, truth["depth"])
    assert deg < 0.3 and mm < 10.0
    assert any("depth: no common view with rgb" in w for w in res.warnings)


def test_disconnected_sensor_reported(lab_rig: Rig) -> None:
    truth = _truth(lab_rig)
    n = 60
    visible = {"depth": np.zeros(n, bool)}
    visible["depth"][:2] = True
    tracks, _ = simulate_tracks(truth, n_points=n, noise_m=0.002, visible=visible, seed=6)
    res = calibrate_rig(tracks, "rgb", BASE)
    assert res.uncalibrated == ["depth"]
    with pytest.raises(CalibrationError, match="'depth' was not calibrated"):
        res.ref_from_sensor("depth")
    np.testing.assert_array_equal(res.ref_from_sensor("rgb"), np.eye(4))


def test_near_collinear_trajectory_warns_and_collinear_is_skipped() -> None:
    truth = {"a": np.eye(4), "b": from_xyz_rpy(0.3, 0, 0, 0.1, 0.2, 0.0)}
    t = np.linspace(0, 1, 50)
    line = np.stack([t, 0.5 * t, 2 + t], axis=1)
    wobble = line + np.stack([0 * t, 0.03 * np.sin(9 * t), 0 * t], axis=1)
    for pts, expect_skip in ((wobble, False), (line, True)):
        tracks = {
            n: CentreTrack(n, np.arange(50) * 10**8, apply(invert(m), pts))
            for n, m in truth.items()
        }
        if expect_skip:
            with pytest.raises(CalibrationError, match="nearly collinear"):
                calibrate_rig(tracks, "a", BASE)
        else:
            res = calibrate_rig(tracks, "a", BASE)
            assert any("near-collinear" in w for w in res.warnings)


def test_association_tolerance_with_jittered_stamps(lab_rig: Rig) -> None:
    truth = _truth(lab_rig)
    tracks, _ = simulate_tracks(truth, n_points=80, noise_m=0.0, stamp_jitter_ns=3_000_000, seed=7)
    res = calibrate_rig(tracks, "rgb", BASE, tolerance_ns=7_000_000)
    assert all(p.n_common == 80 for p in res.pairs.values())
    res = calibrate_rig(tracks, "rgb", BASE, tolerance_ns=1_000_000, min_pair_points=3)
    assert all(p.n_common < 80 for p in res.pairs.values())
    by_frame = calibrate_rig(tracks, "rgb", BASE, association="frame-index", tolerance_ns=0)
    assert all(p.n_common == 80 for p in by_frame.pairs.values())


def test_pairwise_both_ways_equals_inversion_for_arun(car_rig: Rig) -> None:
    truth = _truth(car_rig)
    tracks, _ = simulate_tracks(truth, n_points=60, noise_m=0.01, seed=8, with_covariances=False)
    inv = calibrate_rig(tracks, "s0", BASE, pairwise="invert", method="mpw", chauvenet_iterations=0)
    both = calibrate_rig(tracks, "s0", BASE, pairwise="both", method="mpw", chauvenet_iterations=0)
    assert ("s2", "s1") in both.pairs and ("s2", "s1") not in inv.pairs
    for name in inv.sensors:  # unweighted Arun is symmetric: both ways = inverse
        np.testing.assert_allclose(inv.sensors[name].final, both.sensors[name].final, atol=1e-9)


def test_bad_arguments(lab_rig: Rig) -> None:
    tracks, _ = simulate_tracks(_truth(lab_rig), n_points=20, noise_m=0.0)
    for kwargs, match in (
        ({"method": "best"}, "unknown method"),
        ({"combine": "mean"}, "combine method"),
        ({"paths": "some"}, "path strategy"),
        ({"pairwise": "twice"}, "pairwise mode"),
        ({"point_weights": "x"}, "point weighting"),
        ({"refine_rule": "x"}, "refine rule"),
        ({"association": "x"}, "association mode"),
        ({"time_offsets": "x"}, "time_offsets"),
        ({"min_pair_points": 0}, "min_pair_points"),
        ({"gross_outlier_rel": float("nan")}, "gross_outlier_rel"),
        ({"no_such_option": 1}, r"unknown calibration option\(s\) no_such_option"),
    ):
        with pytest.raises(CalibrationError, match=match):
            calibrate_rig(tracks, "rgb", BASE, **kwargs)
    with pytest.raises(CalibrationError, match="reference sensor 'lidar' has no track"):
        calibrate_rig(tracks, "lidar", BASE)
    with pytest.raises(CalibrationError, match="is for sensor"):
        calibrate_rig({"rgb": tracks["rgb"], "x": tracks["ir"]}, "rgb", BASE)


_angles = st.floats(-np.pi, np.pi)
_offsets = st.floats(-2.0, 2.0)


@settings(max_examples=15, deadline=None)
@given(
    g=st.tuples(_offsets, _offsets, _offsets, _angles, st.floats(-1.5, 1.5), _angles),
    h=st.tuples(_offsets, _offsets, _offsets, _angles, st.floats(-1.5, 1.5), _angles),
    seed=st.integers(0, 2**16),
)
def test_equivariance_under_frame_changes(g, h, seed) -> None:  # type: ignore[no-untyped-def]
    """Re-expressing the reference frame by G and a sensor frame by H changes the
    result exactly to G·T·H⁻¹ for SPW and MPW (outlier removal off: eq. 24 is not invariant)."""
    rng = np.random.default_rng(seed)
    truth = {"r": np.eye(4)} | {
        n: from_xyz_rpy(*rng.uniform(-1, 1, 3), *rng.uniform(-0.5, 0.5, 3)) for n in "abc"
    }
    tracks, _ = simulate_tracks(truth, n_points=30, noise_m=0.01, seed=seed, with_covariances=False)
    gm, hm = from_xyz_rpy(*g), from_xyz_rpy(*h)
    moved = dict(tracks)
    for name, mat in (("r", gm), ("b", hm)):
        t = tracks[name]
        moved[name] = CentreTrack(name, t.stamps_ns, apply(mat, t.centres_m))
    off = {"chauvenet_iterations": 0, "gross_outlier_rel": None, "method": "mpw"}
    base = calibrate_rig(tracks, "r", BASE, **off)  # type: ignore[arg-type]
    new = calibrate_rig(moved, "r", BASE, **off)  # type: ignore[arg-type]
    for name in "abc":
        post = invert(hm) if name == "b" else np.eye(4)
        for method in ("spw", "mpw"):
            expect = gm @ base.sensors[name].ref_from_sensor[method] @ post
            # SPW is exact (1e-15). MPW's separate translation mean (eq. 13) is
            # equivariant under a change of the *child* frame only to second order
            # in the spread of the path rotations (mean(Rₚ)·t_H vs R̂·t_H): 1e-7 m here.
            np.testing.assert_allclose(
                new.sensors[name].ref_from_sensor[method], expect, rtol=0, atol=1e-6
            )


@settings(max_examples=10, deadline=None)
@given(perm=st.permutations(["a", "b", "c", "d"]), seed=st.integers(0, 2**16))
def test_relabelling_sensors_does_not_change_results(perm, seed) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    truth = {"r": np.eye(4)} | {
        n: from_xyz_rpy(*rng.uniform(-1, 1, 3), *rng.uniform(-0.5, 0.5, 3)) for n in "abcd"
    }
    tracks, _ = simulate_tracks(truth, n_points=40, noise_m=0.01, outlier_fraction=0.05, seed=seed)
    base = calibrate_rig(tracks, "r", BASE, paths="all", method="mpw-refine")
    shuffled = {"r": tracks["r"]} | {n: tracks[n] for n in perm}
    other = calibrate_rig(shuffled, "r", BASE, paths="all", method="mpw-refine")
    for name in "abcd":
        for method in ("spw", "mpw", "mpw-refine"):
            np.testing.assert_allclose(
                other.sensors[name].ref_from_sensor[method],
                base.sensors[name].ref_from_sensor[method],
                atol=1e-9,
            )


def test_unsynchronised_rates_interpolation(lab_rig: Rig) -> None:
    """ir at 25 Hz, the rest at 30 Hz: nearest-stamp pairing keeps 1 in 6 ir frames within
    5 ms; interpolating to the reference stamps uses (nearly) all and stays accurate."""
    truth = _truth(lab_rig)
    kw = {"n_points": 90, "period_ns": 33_333_333, "noise_m": 0.0, "rates_hz": {"ir": 25.0}}
    tracks, _ = simulate_tracks(truth, seed=9, **kw)  # type: ignore[arg-type]
    assert len(tracks["ir"]) == 74  # 3 s at 25 Hz (90 x 33.33 ms, floor)
    near = calibrate_rig(tracks, "rgb", BASE, method="spw", chauvenet_iterations=0)
    interp = calibrate_rig(
        tracks, "rgb", BASE, method="spw", chauvenet_iterations=0, association="interpolate"
    )
    assert near.pairs[("rgb", "ir")].n_common <= 20
    pair = interp.pairs[("rgb", "ir")]
    assert pair.n_common >= 85 and pair.association.interpolated.sum() >= 70
    deg, mm = _err(interp.sensors["ir"].final, truth["ir"])
    assert deg < 0.1 and mm < 3.0  # linear interpolation of a smooth 3 m/s trajectory
    for name in ("mono", "depth"):  # same rate: exact
        np.testing.assert_allclose(interp.sensors[name].final, truth[name], atol=1e-9)


def test_range_bias_in_one_sensor_is_reported(lab_rig: Rig) -> None:
    truth = _truth(lab_rig)
    tracks, _ = simulate_tracks(truth, n_points=80, noise_m=0.002, seed=13)
    ir = tracks["ir"]
    tracks["ir"] = CentreTrack("ir", ir.stamps_ns, 1.021 * ir.centres_m)  # +2.1 % range
    res = calibrate_rig(tracks, "rgb", BASE, method="spw")
    assert res.sensors["ir"].scale_vs_reference == pytest.approx(1.021, abs=2e-3)
    assert res.sensors["mono"].scale_vs_reference == pytest.approx(1.0, abs=2e-3)
    assert [w for w in res.warnings if "range bias" in w] == [
        w for w in res.warnings if w.startswith("ir: centres are +2.1 %")
    ]
    assert any(w.startswith("ir: centres are +2.1 %") for w in res.warnings)


def test_point_masks_for_plotting(lab_rig: Rig) -> None:
    truth = _truth(lab_rig)
    tracks, _ = simulate_tracks(truth, n_points=100, noise_m=0.003, outlier_fraction=0.1, seed=14)
    res = calibrate_rig(tracks, "rgb", BASE)
    for s in res.sensors.values():
        g, c, r = s.gross_inliers, s.chauvenet_inliers, s.refine_inliers
        assert g is not None and g.shape == c.shape == r.shape == s.stamps_ns.shape
        assert not (c & ~g).any() and not (r & ~c).any()  # nested: gate ⊇ Chauvenet ⊇ refine
        assert (~g).sum() >= 10  # rgb's and this sensor's 25 cm outliers are gross
        assert np.all(np.diff(s.stamps_ns) > 0)
        assert s.errors["raw-spw"][~g].min() > s.errors["spw"][c].max()


def test_clock_offsets_estimated_and_corrected(lab_rig: Rig) -> None:
    """ir stamps 15 ms late, mono 7 ms early: at ~3 m/s the centres disagree by 2-5 cm
    (residuals; ir's pose is off by > 1 cm); estimating the offsets removes it."""
    from ballcal.calibrate.tracks import shifted

    truth = _truth(lab_rig)
    tracks, _ = simulate_tracks(
        truth, n_points=90, period_ns=33_333_333, noise_m=0.002, rates_hz={"ir": 25.0}, seed=15
    )
    late = dict(tracks)
    late["ir"] = shifted(tracks["ir"], -15_000_000)
    late["mono"] = shifted(tracks["mono"], 7_000_000)
    kw = {"method": "spw", "association": "interpolate"}
    naive = calibrate_rig(late, "rgb", BASE, **kw)  # type: ignore[arg-type]
    fixed = calibrate_rig(late, "rgb", BASE, time_offsets="estimate", **kw)  # type: ignore[arg-type]
    assert fixed.sensors["ir"].time_offset_ns == pytest.approx(15e6, abs=1.5e6)
    assert fixed.sensors["mono"].time_offset_ns == pytest.approx(-7e6, abs=1.5e6)
    assert fixed.sensors["depth"].time_offset_ns == pytest.approx(0, abs=1.5e6)
    for name in ("ir", "mono"):
        assert naive.sensors[name].residuals["spw"].rms_m > 0.02
        assert fixed.sensors[name].residuals["spw"].rms_m < 0.006  # ~ the 2 mm noise
        assert _err(fixed.sensors[name].final, truth[name])[1] < 5.0
    assert _err(naive.sensors["ir"].final, truth["ir"])[1] > 10.0
    with pytest.raises(CalibrationError, match="time_offsets"):
        calibrate_rig(late, "rgb", BASE, time_offsets="guess")
