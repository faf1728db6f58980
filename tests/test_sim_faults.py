"""The radius_scale and depth_scale faults, their ground truth, and the corridor5 rig."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ballcal.capture import CaptureError, FaultSpec, Scene, make_trajectory, render_frame, simulate
from ballcal.capture.trajectory import Trajectory, union_volume_samples, whole_ball_visible
from ballcal.replay.cli import main
from ballcal.replay.evaluate import ground_truth_of
from ballcal.schemas import Rig, decode_image, open_log, parse_rig, topics
from tests.conftest import RIGS

Z_M = 2.0  # the ball sits on the optical axis, 2 m away
R_M = 0.12

# a pinhole rgb camera (the reference) and a pinhole depth camera 10 cm to its right
_PINHOLE_RIG = """
name: pinhole2
reference: rgb
ball: {radius_m: 0.12}
sensors:
  - name: rgb
    modality: rgb
    resolution: [320, 240]
    camera_matrix: [[400.0, 0.0, 159.5], [0.0, 400.0, 119.5], [0.0, 0.0, 1.0]]
    distortion_model: none
    frame_rate_hz: 30
    working_range_m: [0.5, 6.0]
    ref_from_sensor: {t_m: [0.0, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
  - name: depth
    modality: depth
    resolution: [320, 240]
    camera_matrix: [[400.0, 0.0, 159.5], [0.0, 400.0, 119.5], [0.0, 0.0, 1.0]]
    distortion_model: none
    frame_rate_hz: 30
    working_range_m: [0.5, 6.0]
    ref_from_sensor: {t_m: [0.1, 0.0, 0.0], rpy_deg: [0.0, 0.0, 0.0]}
"""


@pytest.fixture(scope="module")
def pinhole_rig() -> Rig:
    return parse_rig(_PINHOLE_RIG)


def _still(x_m: float = 0.0) -> Trajectory:
    """The ball held still at (x, 0, Z) in the reference frame."""
    p = np.array([[x_m, 0.0, Z_M], [x_m, 0.0, Z_M]])
    return Trajectory("still", np.array([0.0, 10.0]), p)


def _sim(rig: Rig, path: Path, faults: str = "", *, x_m: float = 0.0, noise: bool = False) -> Path:
    simulate(
        rig,
        path,
        frames=2,
        seed=3,
        trajectory=_still(x_m),
        faults=FaultSpec.parse(faults) if faults else None,
        clutter="none",
        noise=noise,
        image_format="png",
    )
    return path


def _frames(path: Path, topic: str) -> list[np.ndarray]:
    return [decode_image(m.message) for m in open_log(path).messages(topics=[topic])]


# ------------------------------------------------------------------ radius_scale


@pytest.mark.parametrize("factor", [1.0, 1.025, 1.25])
def test_radius_fault_renders_the_true_ball(
    factor: float, pinhole_rig: Rig, tmp_path: Path
) -> None:
    """Pinhole: a sphere of true radius r on the optical axis at distance Z images as a
    circle of radius f r / sqrt(Z^2 - r^2); the depth camera (10 cm aside) sees on the
    two pixels around the centre's ray the ray-sphere intersection for the true r; the
    ground truth has r, the rig in the log the nominal radius."""
    path = _sim(pinhole_rig, tmp_path / "r.mcap", f"radius_scale={factor}" if factor != 1 else "")
    r_true = R_M * factor
    rgb = pinhole_rig.sensor("rgb")
    empty = render_frame(
        rgb,
        [0.0, 0.0, Z_M],
        r_true,
        rng=np.random.default_rng(0),
        scene=Scene.for_rig(pinhole_rig, clutter="none", seed=3),
        noise=False,
        visible=False,
    )
    f = float(rgb.camera_matrix[0, 0])
    want_px = f * r_true / math.sqrt(Z_M**2 - r_true**2)
    for img in _frames(path, rgb.topics.image):
        diff = np.abs(img.astype(int) - empty.astype(int)).max(axis=2)
        # half the ball/background contrast: the anti-aliased edge's 50 % line
        mask = diff > 0.5 * np.percentile(diff[diff > 0], 90)
        assert math.sqrt(mask.sum() / math.pi) == pytest.approx(want_px, abs=0.5)
    # depth: the ball centre is at (-0.1, 0, Z) in the depth frame; on the pixels around
    # its image, z = the ray-sphere intersection (ray (x, y, 1) t, t the depth)
    depth = pinhole_rig.sensor("depth")
    c = np.array([-0.1, 0.0, Z_M])
    u = depth.camera_matrix[0, 0] * c[0] / c[2] + depth.camera_matrix[0, 2]
    v = 119
    z_want = []
    for uu in (math.floor(u), math.ceil(u)):
        ray = np.array([(uu - 159.5) / 400.0, (v - 119.5) / 400.0, 1.0])
        b = ray @ c
        a = ray @ ray
        t = (b - math.sqrt(b * b - a * (c @ c - r_true**2))) / a
        z_want.append(t)
    for img in _frames(path, depth.topics.image):
        got = [img[v, uu] / 1000.0 for uu in (math.floor(u), math.ceil(u))]
        np.testing.assert_allclose(got, z_want, atol=0.0006)  # the mm rounding
    # the ground truth has the true radius; the rig in the log keeps the nominal one
    log = open_log(path)
    assert log.require_rig().ball.radius_m == R_M
    radii = {m.message.radius_m for m in log.messages(topics=[topics.GROUND_TRUTH_BALL])}
    assert len(radii) == 1 and radii.pop() == pytest.approx(r_true, rel=1e-12)
    gt = ground_truth_of(path)
    assert gt.ball_radius_m == pytest.approx(r_true, rel=1e-12)
    assert gt.rig_ball_radius_m == R_M
    assert gt.radius_scale == pytest.approx(factor, rel=1e-12)
    assert gt.depth_scale == {"depth": 1.0}
    assert gt.faulty is (factor != 1.0)
    has_record = topics.GROUND_TRUTH_METADATA in log.metadata
    assert has_record is (factor != 1.0)


def test_radius_fault_image_radius_grows_by_the_factor(pinhole_rig: Rig, tmp_path: Path) -> None:
    """The same still ball with and without radius_scale=1.1: the image radius ratio is
    the pinhole one, F sqrt(Z^2 - r^2) / sqrt(Z^2 - F^2 r^2) (~F)."""
    a = _sim(pinhole_rig, tmp_path / "a.mcap")
    b = _sim(pinhole_rig, tmp_path / "b.mcap", "radius_scale=1.1")
    bg = _frames(_sim(pinhole_rig, tmp_path / "bg.mcap", x_m=50.0), "/rgb/image")[0]

    def radius(img: np.ndarray) -> float:
        diff = np.abs(img.astype(int) - bg.astype(int)).max(axis=2)
        mask = diff > 0.5 * np.percentile(diff[diff > 0], 90)
        return math.sqrt(mask.sum() / math.pi)

    ra, rb = radius(_frames(a, "/rgb/image")[0]), radius(_frames(b, "/rgb/image")[0])
    f = 1.1
    want = f * math.sqrt(Z_M**2 - R_M**2) / math.sqrt(Z_M**2 - (f * R_M) ** 2)
    assert rb / ra == pytest.approx(want, abs=0.01)


# ------------------------------------------------------------------ depth_scale


def test_depth_fault_scales_every_depth_value(lab_rig: Rig, tmp_path: Path) -> None:
    """lab4 with noise on: the faulty depth images are exactly F x the fault-free ones
    (the same noise draws; only the mm rounding differs), the other sensors' images
    are byte-identical, and the ground truth records F."""
    kw = {"frames": 3, "seed": 5, "clutter": "low"}
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    simulate(lab_rig, a, **kw)  # type: ignore[arg-type]
    simulate(lab_rig, b, faults=FaultSpec.parse("depth_scale.depth=1.07"), **kw)  # type: ignore[arg-type]
    la, lb = open_log(a), open_log(b)
    for s in lab_rig.sensors:
        ma = list(la.messages(topics=[s.topics.image]))
        mb = list(lb.messages(topics=[s.topics.image]))
        assert len(ma) == len(mb) >= 2  # 3 frames at 30 Hz, 2 for the 25 Hz IR
        for x, y in zip(ma, mb, strict=True):
            if s.name != "depth":
                assert x.message.SerializeToString() == y.message.SerializeToString()
                continue
            d1 = decode_image(x.message).astype(float)
            df = decode_image(y.message).astype(float)
            both = (d1 > 0) & (df > 0)
            assert both.mean() > 0.2  # the walls beyond 5 m read 0 (out of range)
            # d1 = round(z), df = round(1.07 z) in mm: |df - 1.07 d1| <= 0.5 + 0.5 x 1.07
            assert np.abs(df[both] - 1.07 * d1[both]).max() <= 0.5 + 0.5 * 1.07 + 1e-3
            assert np.median(df[both] / d1[both]) == pytest.approx(1.07, abs=2e-4)
    gt = ground_truth_of(b)
    assert gt.depth_scale == {"depth": 1.07}
    assert gt.ball_radius_m == lab_rig.ball.radius_m
    assert lb.metadata[topics.GROUND_TRUTH_METADATA]["depth_scale.depth"] == "1.07"
    assert ground_truth_of(a).depth_scale == {"depth": 1.0}
    assert topics.GROUND_TRUTH_METADATA not in la.metadata


def test_depth_fault_on_the_ball_is_the_scaled_true_depth(pinhole_rig: Rig) -> None:
    """render_frame directly: the ball's depth at its centre pixel is F x (Z - r)."""
    depth = pinhole_rig.sensor("depth")
    c = [0.0, 0.0, Z_M]  # on the depth camera's axis
    rng = np.random.default_rng(0)
    img = render_frame(depth, c, R_M, rng=rng, clutter="none", noise=False, depth_scale=1.2)
    # pixel (159.5, 119.5) is the principal point: the 4 around it are 0.5 px off axis
    ray = np.array([0.5 / 400.0, 0.5 / 400.0, 1.0])
    cc = np.array(c)
    b = ray @ cc
    t = (b - math.sqrt(b * b - (ray @ ray) * (cc @ cc - R_M**2))) / (ray @ ray)
    assert int(img[119, 159]) == round(1.2 * t * 1000.0)


# ------------------------------------------------------------------ parsing


def test_fault_text_and_yaml_round_trip(tmp_path: Path) -> None:
    text = FaultSpec.parse("radius_scale=1.025,depth_scale.depth=1.03,drop=0.01")
    y = tmp_path / "f.yaml"
    y.write_text("radius_scale: 1.025\ndepth_scale: {depth: 1.03}\ndrop: 0.01\n")
    assert FaultSpec.parse(str(y)) == text
    assert text.radius_scale == 1.025 and text.true_radius_m(0.12) == pytest.approx(0.123)
    assert text.depth_scale_factor("depth") == 1.03 and text.depth_scale_factor("rgb") == 1.0
    assert text.changes_truth and not FaultSpec().changes_truth
    assert not FaultSpec.parse("radius_scale=1,depth_scale.depth=1").changes_truth
    assert FaultSpec().radius_scale == 1.0 and dict(FaultSpec().depth_scale) == {}


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("radius_scale.rgb=1.1", "radius_scale is global"),
        ("radius_scale=x", "radius_scale: expected a number"),
        ("radius_scale=3", r"radius_scale 3: expected a factor in \[0.5, 2\]"),
        ("radius_scale=0", r"expected a factor in \[0.5, 2\]"),
        ("depth_scale=1.03", "depth_scale is per sensor"),
        ("depth_scale.rgb=1.03", "rgb is not a depth sensor"),
        ("depth_scale.depth=1.3", r"depth_scale.depth 1.3: expected a factor in \[0.8, 1.25\]"),
        ("depth_scale.depth=0.5", r"expected a factor in \[0.8, 1.25\]"),
        ("depth_scale.cam9=1.01", "no sensor 'cam9'"),
        ("depth_scale.depth=inf", "expected a finite number"),
    ],
)
def test_fault_errors_are_one_line(text: str, match: str, lab_rig: Rig) -> None:
    with pytest.raises(CaptureError, match=match) as err:
        FaultSpec.parse(text).check(lab_rig.sensor_names, depth_sensors=["depth"])
    assert "\n" not in str(err.value)


def test_cli_rejects_depth_scale_on_a_colour_camera(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.mcap"
    code = main(["simulate", "lab4", "-o", str(out), "--faults", "depth_scale.rgb=1.03", "-q"])
    assert code == 1
    assert "depth_scale.rgb: rgb is not a depth sensor" in capsys.readouterr().err
    assert not out.exists()


# ------------------------------------------------------------------ corridor5


@pytest.fixture(scope="module")
def corridor() -> Rig:
    from ballcal.schemas import load_rig

    return load_rig(RIGS / "corridor5.yaml")


def test_corridor_ends_never_see_the_ball_together(corridor: Rig) -> None:
    """Anywhere in any camera's view, even for a 1 cm ball: the two ends never both see
    it whole; neighbours share a good part of their views."""
    import dataclasses

    from ballcal.capture.trajectory import visibility_matrix
    from ballcal.schemas.rig import BallSpec

    small = dataclasses.replace(corridor, ball=BallSpec(radius_m=0.01))
    for rig in (corridor, small):
        pts, _ = union_volume_samples(rig, np.random.default_rng(0), n=20000)
        vis = visibility_matrix(rig, pts, margin_px=0.0).astype(bool)
        assert not (vis[:, 0] & vis[:, -1]).any()
        for i in range(4):
            both = (vis[:, i] & vis[:, i + 1]).sum()
            assert both > 0.3 * min(vis[:, i].sum(), vis[:, i + 1].sum())
    assert corridor.reference == "rgb0"
    assert [s.modality.value for s in corridor.sensors] == ["rgb", "mono", "rgb", "depth", "mono"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_corridor_default_walk_covers_every_neighbouring_pair(seed: int, corridor: Rig) -> None:
    """The default walk at 300 frames (10 s at 30 Hz): every neighbouring pair shares
    >= 50 frames with the whole ball in both, the two ends share none."""
    floor = float(Scene.for_rig(corridor, clutter="none").room_hi_m[1])
    traj = make_trajectory(corridor, "walk", 10.0, seed=seed, floor_y_m=floor)
    assert traj.kind == "sweep"  # no view common to every camera
    pos = traj.position(np.arange(300) / 30.0)
    vis = np.stack(
        [whole_ball_visible(s, pos, corridor.ball.radius_m) for s in corridor.sensors], 1
    )
    assert (vis[:, 0] & vis[:, -1]).sum() == 0
    for i in range(4):
        assert (vis[:, i] & vis[:, i + 1]).sum() >= 50
    assert vis.any(axis=1).mean() > 0.9
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1) * 30
    assert step.max() < 1.5  # m/s: carried, no jumps
    sv = np.linalg.svd(pos - pos.mean(axis=0), compute_uv=False) / np.sqrt(len(pos))
    assert sv[1] > 0.2  # not a straight line: depth varies


def test_walk_stays_a_walk_on_rigs_with_a_common_view(lab_rig: Rig, car_rig: Rig) -> None:
    for rig in (lab_rig, car_rig):
        assert make_trajectory(rig, "walk", 2.0, seed=0).kind == "walk"
    assert make_trajectory(lab_rig, "sweep", 5.0, seed=0).kind == "sweep"


def test_corridor_simulates(corridor: Rig, tmp_path: Path) -> None:
    out = tmp_path / "c.mcap"
    summary = simulate(corridor, out, frames=2, seed=0, clutter="none")
    t = open_log(out).topics()
    for s in corridor.sensors:
        assert t[s.topics.image].message_count == 2
    assert summary.trajectory == "sweep"


def test_cli_evaluate_shows_the_faulty_truths(
    pinhole_rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    import yaml

    truth = pinhole_rig.sensor("depth").ref_from_sensor.matrix  # type: ignore[union-attr]
    calib = tmp_path / "c.yaml"
    calib.write_text(
        yaml.safe_dump(
            {
                "reference": "rgb",
                "sensors": [{"sensor": "depth", "parent_from_child": truth.tolist()}],
            }
        )
    )
    plain = _sim(pinhole_rig, tmp_path / "plain.mcap")
    faulty = _sim(pinhole_rig, tmp_path / "faulty.mcap", "radius_scale=1.1,depth_scale.depth=1.05")
    assert main(["evaluate", str(calib), str(plain)]) == 0
    assert "true ball radius" not in capsys.readouterr().out
    assert main(["evaluate", str(calib), str(plain), "--json"]) == 0
    assert "ground_truth" not in json.loads(capsys.readouterr().out)
    assert main(["evaluate", str(calib), str(faulty)]) == 0
    out = capsys.readouterr().out
    assert "true ball radius 0.132 m (the rig says 0.12 m: radius_scale 1.1)" in out
    assert "depth x1.05" in out
    assert main(["evaluate", str(calib), str(faulty), "--json"]) == 0
    gt = json.loads(capsys.readouterr().out)["ground_truth"]
    assert gt["ball_radius_m"] == pytest.approx(0.132) and gt["rig_ball_radius_m"] == 0.12
    assert gt["depth_scale"] == {"depth": 1.05}
