"""Real-footage scene options of the simulator: holders, textured backdrops, overexposure,
depth edge bleeding — known answers from the geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballcal import capture
from ballcal.capture import CaptureError, FaultSpec, Holder, Scene, capsule_layer, render_frame
from ballcal.capture.props import Capsule
from ballcal.schemas import load_rig
from tests.conftest import REPO

R = 0.12


@pytest.fixture(scope="module")
def rig():  # type: ignore[no-untyped-def]
    return load_rig(REPO / "rigs" / "lab4.yaml")


def test_capsule_width_is_its_angular_diameter(rig) -> None:  # type: ignore[no-untyped-def]
    """A horizontal capsule at depth z covers 2·f·radius/z px in each column it crosses
    (summed coverage of the column), on an undistorted camera."""
    s = dataclasses.replace(rig.sensor("depth"))  # distortion none
    f = float(s.camera_matrix[1, 1])
    for z, rad in ((1.5, 0.012), (2.5, 0.03)):
        cap = Capsule((-0.3, 0.0, z), (0.3, 0.0, z), rad, (0.5, 0.5, 0.5), 0.4)
        lay = capsule_layer(s, cap)
        assert lay is not None
        col = round(float(s.camera_matrix[0, 2])) - lay.x0
        width = float(lay.coverage[:, col].sum())
        assert width == pytest.approx(2 * f * rad / z, abs=0.05)
        # its near surface: z - rad on the axis
        assert float(lay.z_m[:, col].min()) == pytest.approx(z - rad, abs=2e-4)


def test_no_holder_is_the_plain_rendering(rig) -> None:  # type: ignore[no-untyped-def]
    s = rig.sensor("rgb")
    c = np.array([0.1, 0.05, 2.0])
    a = render_frame(s, c, R, rng=np.random.default_rng(1))
    b = render_frame(s, c, R, rng=np.random.default_rng(1), holder=Holder("none"))
    assert np.array_equal(a, b)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind", ["stick", "hand"])
def test_holder_crosses_the_rim_and_keeps_the_ball(rig, kind: str, seed: int) -> None:  # type: ignore[no-untyped-def]
    """The holder shows outside the ball along its direction; the ball's upper half
    (away from the holder) is the plain rendering's."""
    s = rig.sensor("mono")
    c = np.array([0.0, -0.1, 2.0])
    down = capture.sensor_from_ref_matrix(s)[:3, :3] @ np.array([0.0, 1.0, 0.0])
    holder = Holder.random(kind, np.random.default_rng(seed), down=down, towards_camera=-c)
    plain = render_frame(s, c, R, rng=np.random.default_rng(3), noise=False)
    held = render_frame(s, c, R, rng=np.random.default_rng(3), noise=False, holder=holder)
    d = np.asarray(holder.direction)
    # a point 2 R beyond the ball's centre along the holder: the holder (or its arm)
    p = capture.project_points(s, (c + 2.2 * R * d)[None])[0]
    u, v = round(float(p[0])), round(float(p[1]))
    assert np.any(held[v - 1 : v + 2, u - 1 : u + 2] != plain[v - 1 : v + 2, u - 1 : u + 2])
    # the ball's far side from the holder is untouched
    q = capture.project_points(s, (c - 0.6 * R * d)[None])[0]
    u, v = round(float(q[0])), round(float(q[1]))
    assert np.array_equal(held[v - 2 : v + 3, u - 2 : u + 3], plain[v - 2 : v + 3, u - 2 : u + 3])


def test_holder_without_its_ball_and_in_depth(rig) -> None:  # type: ignore[no-untyped-def]
    s = rig.sensor("depth")
    c = np.array([0.0, -0.1, 2.0])
    holder = Holder("stick", (0.0, 1.0, 0.0))
    z = render_frame(s, c, R, rng=np.random.default_rng(0), noise=False, holder=holder)
    # straight below the centre, 0.5 m down the stick: the stick's near surface
    p = capture.project_points(s, (c + np.array([0.0, 0.5, 0.0]))[None])[0]
    u, v = round(float(p[0])), round(float(p[1]))
    assert z[v, u] / 1000.0 == pytest.approx(2.0 - 0.1 * R, abs=0.003)
    alone = render_frame(
        s, c, R, rng=np.random.default_rng(0), noise=False, holder=holder, visible=False
    )
    assert alone[v, u] == z[v, u]
    cx = capture.project_points(s, c[None])[0]
    assert alone[int(cx[1]), int(cx[0])] != z[int(cx[1]), int(cx[0])]  # no ball there


@pytest.mark.parametrize("bleed", [3, 5])
def test_depth_bleeding_fattens_the_disc(rig, bleed: int) -> None:  # type: ignore[no-untyped-def]
    """The ball's depth disc grows by the bleed (radius in px, from its area)."""
    s = rig.sensor("depth")
    c = np.array([0.05, 0.0, 2.0])
    kw = {"rng": np.random.default_rng(0), "noise": False}
    z0 = render_frame(s, c, R, **kw).astype(np.float64) / 1000.0
    z1 = render_frame(s, c, R, depth_bleed_px=bleed, **kw).astype(np.float64) / 1000.0
    on0 = (z0 > 0) & (z0 < 2.2)
    on1 = (z1 > 0) & (z1 < 2.2)
    r0, r1 = np.sqrt(on0.sum() / np.pi), np.sqrt(on1.sum() / np.pi)
    assert r1 - r0 == pytest.approx(bleed, abs=0.6)
    assert np.array_equal(z1[on0], z0[on0])  # the ball's own pixels keep their depth


def test_overexposure_clips_the_ball(rig) -> None:  # type: ignore[no-untyped-def]
    s = rig.sensor("rgb")
    c = np.array([0.0, 0.0, 1.5])
    img = render_frame(s, c, R, rng=np.random.default_rng(0), noise=False, gain=2.2)
    ref = render_frame(s, c, R, rng=np.random.default_rng(0), noise=False)
    p = capture.project_points(s, c[None])[0]
    sl = (slice(int(p[1]) - 5, int(p[1]) + 5), slice(int(p[0]) - 5, int(p[0]) + 5))
    assert (img[sl][..., 0] == 255).all()  # the red channel clipped
    # the others scaled by the gain: the hue moves towards yellow
    expect = np.minimum(2.2 * ref[sl][..., 1:].astype(np.float64), 255.0)
    assert np.abs(img[sl][..., 1:] - expect).max() <= 2.5


def test_textured_backdrop(rig) -> None:  # type: ignore[no-untyped-def]
    s = rig.sensor("rgb")
    plain = Scene.default(seed=3).background(s).colour
    again = Scene.default(seed=3, backdrop="plain").background(s).colour
    textured = Scene.default(seed=3, backdrop="textured").background(s).colour
    assert np.array_equal(plain, again)
    changed = np.any(plain != textured, axis=-1).mean()
    assert changed > 0.2
    # high contrast: neighbouring pixels differ a lot more often
    g = np.abs(np.diff(textured.mean(axis=-1), axis=1)) > 0.3
    g0 = np.abs(np.diff(plain.mean(axis=-1), axis=1)) > 0.3
    assert g.mean() > 5 * g0.mean()
    with pytest.raises(CaptureError, match="background"):
        Scene.default(backdrop="busy")


def test_fault_keys_exposure_and_bleed() -> None:
    f = FaultSpec.parse("exposure=2,exposure.ir=1.5,depth_bleed_px.depth=4")
    assert f.exposure_factor("rgb") == 2.0 and f.exposure_factor("ir") == 1.5
    assert f.bleed_px("depth") == 4 and f.bleed_px("rgb") == 0
    f.check(["rgb", "ir", "depth"], depth_sensors=["depth"])
    with pytest.raises(CaptureError, match="not a depth sensor"):
        FaultSpec.parse("depth_bleed_px.rgb=3").check(["rgb"], depth_sensors=[])
    with pytest.raises(CaptureError, match="integer"):
        FaultSpec.parse("depth_bleed_px.depth=2.5").check(["depth"], depth_sensors=["depth"])
    with pytest.raises(CaptureError, match="exposure"):
        FaultSpec.parse("exposure=9").check(["rgb"])
    with pytest.raises(CaptureError, match="per sensor"):
        FaultSpec.parse("depth_bleed_px=3")


def test_simulate_with_holder_and_backdrop(tmp_path, rig) -> None:  # type: ignore[no-untyped-def]
    from ballcal.schemas import open_log

    out = tmp_path / "s.mcap"
    capture.simulate(rig, out, frames=3, seed=1, holder="stick", background="textured")
    meta = open_log(out).metadata["ballcal.log"]
    assert meta["holder"] == "stick" and meta["background"] == "textured"
    with pytest.raises(CaptureError, match="holder"):
        capture.simulate(rig, tmp_path / "x.mcap", frames=3, holder="pole")
