"""The detector's fast paths against the slower code they replace: kernels that give the
same numbers as the numpy calls they stand for, and the two work savings that change which
work is done — an outer circle that is clutter round a large ball ends its refinement
(``detect.frame.OUTER_CIRCLE_SAME``), and the LTS cone refit carries on only its best
starts after two concentration steps (``detect.repair.LTS_KEEP``) — each within a stated
bound of the slow path and of the simulator's truth over 3 seeds. The speed itself is
measured by ``bench/detect_speed.py`` (docs/detection.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import TrackState, detect_frame, frame, repair, shipped_model
from ballcal.detect.geometry import _cross, det3
from ballcal.detect.refine import _channel_norm, _ray_angles
from ballcal.detect.repair import _smallest
from ballcal.detect.rgbd import _cross3
from ballcal.detect.verify import _channel_max
from ballcal.schemas import compressed_image, decode_image, load_rig, rgbd_streams

REPO = Path(__file__).resolve().parent.parent
R = 0.12  # lab4 ball radius, metres


def test_kernels_give_the_numbers_of_the_numpy_calls_they_replace() -> None:
    rng = np.random.default_rng(0)
    m = rng.normal(size=(200, 3, 3))
    np.testing.assert_allclose(det3(m), np.linalg.det(m), rtol=1e-12, atol=1e-14)
    d = rng.normal(size=(48, 91, 3)).astype(np.float32)
    assert np.array_equal(_channel_norm(d), np.sqrt(np.sum(d * d, axis=2)))
    patch = rng.integers(0, 256, size=(37, 41, 3), dtype=np.uint8)
    assert np.array_equal(_channel_max(patch), patch.max(axis=2))
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    assert np.array_equal(_cross(a, b), np.cross(a, b))
    assert all(np.array_equal(_cross3(x, y), np.cross(x, y)) for x, y in zip(a, b, strict=True))
    phi, cos, sin = _ray_angles(48)
    assert np.array_equal(phi, np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False))
    assert np.array_equal(cos, np.cos(phi)) and np.array_equal(sin, np.sin(phi))
    with pytest.raises(ValueError):
        cos[0] = 2.0  # shared between calls: read-only
    sq = rng.random((20, 150))
    sq[3, :40] = 0.5  # a row with ties at its h-th smallest value
    for h in (1, 37, 113, 150):
        mask = _smallest(sq, h)
        assert np.all(mask.sum(axis=1) == h)
        part = np.argpartition(sq, h - 1, axis=1)[:, :h]
        kth = np.take_along_axis(sq, part, axis=1).max(axis=1)
        # the h smallest of each row: every value kept is at most the h-th smallest
        assert np.all(np.where(mask, sq, -np.inf).max(axis=1) <= kth)
        rows = [i for i in range(sq.shape[0]) if i != 3]  # no ties: the same set
        ref = np.zeros_like(mask)
        np.put_along_axis(ref, part, True, axis=1)
        assert np.array_equal(mask[rows], ref[rows])


def _frames(rig_name: str, name: str, dist_m: float, seed: int, n: int) -> list[tuple[Any, Any]]:
    """``n`` (true centre, decoded JPEG q90 image) frames of ``name`` (a camera, or an rgbd
    sensor's colour stream): the start of ``bench/detect_speed.py``'s loop, the ball
    ``dist_m`` in front of it, near the optical axis, moderate clutter; ``seed`` the noise
    only."""
    rig = load_rig(REPO / "rigs" / f"{rig_name}.yaml")
    s = rig.sensor(name)
    view = rgbd_streams(s)[0] if rig_name == "lab4_rgbd" else s
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = i / 30.0
        k = dist_m / 2.6
        c = k * np.array([0.5 * np.sin(0.9 * t), 0.25 * np.cos(1.3 * t), 2.6])
        img = capture.render_frame(view, c, R, rng=rng, clutter="moderate")
        out.append((c, decode_image(compressed_image(img, view.frame_id, i))))
    return out


def _detect(view: Any, frames: list[tuple[Any, Any]], hint: Any) -> tuple[np.ndarray, int]:
    """(n, 3) centres (NaN: rejected) with tracking, as ``ballcal detect`` runs, and the
    refinements spent."""
    state = TrackState()
    out, work = [], 0
    for i, (_c, img) in enumerate(frames):
        obs = detect_frame(view, img, R, state=state, model=shipped_model(), hint_rgb=hint, seed=i)
        out.append(obs.centre_m if obs.detected else np.full(3, np.nan))
        work += obs.refinements
    return np.array(out), work


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clutter_round_a_large_ball_costs_no_extra_refinements(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A 100 px ball (lab4_rgbd's colour stream at 0.63 m) in front of the floor's and the
    walls' edges: the outer-circle repair finds a circle of clutter ~30 % larger, whose
    refinement comes back to the ball and finds the clutter circle again. Probed by a
    first pass on the window at hand and not refined (the fast path), the frame costs one
    refinement instead of three; the centres stay within 0.03 % of the range of the slow
    path's
    (measured: at most 0.0075 %), and both within 0.1 % of the truth (at most 0.06 %)."""
    rig = load_rig(REPO / "rigs" / "lab4_rgbd.yaml")
    view = rgbd_streams(rig.sensor("rgbd"))[0]
    frames = _frames("lab4_rgbd", "rgbd", 0.63, seed, 6)
    truth = np.array([c for c, _ in frames])
    fast, fast_work = _detect(view, frames, rig.ball.colour_hint_rgb)
    monkeypatch.setattr(frame, "OUTER_CIRCLE_SAME", -1.0)  # the slow path: never the same
    slow, slow_work = _detect(view, frames, rig.ball.colour_hint_rgb)
    # the repair happened in at least 2 frames: 3 refinements each on the slow path, 1 on
    # the fast one
    assert slow_work - fast_work >= 4, (slow_work, fast_work)
    assert np.isfinite(fast).all() and np.isfinite(slow).all()
    dist = np.linalg.norm(truth, axis=1)
    assert np.all(np.linalg.norm(fast - slow, axis=1) < 3e-4 * dist)
    assert np.all(np.linalg.norm(fast - truth, axis=1) < 1e-3 * dist)
    assert np.all(np.linalg.norm(slow - truth, axis=1) < 1e-3 * dist)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lts_best_starts_give_the_centres_of_all_starts(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """lab4's IR camera at 0.8 m (40-45 px balls: the LTS refit runs on every accepted
    fit, twice): carrying on only the ``LTS_KEEP`` best starts after two concentration
    steps gives the centres of carrying on all of them within 0.05 % of the range (23 of
    the 24 frames the same bits, the other 0.011 % apart), and both within 0.15 % of the
    truth (measured: at most 0.056 %)."""
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    view = rig.sensor("ir")
    frames = _frames("lab4", "ir", 0.8, seed, 8)
    truth = np.array([c for c, _ in frames])
    fast, _ = _detect(view, frames, None)
    monkeypatch.setattr(repair, "LTS_KEEP", 10**6)
    slow, _ = _detect(view, frames, None)
    assert np.isfinite(fast).all() and np.isfinite(slow).all()
    dist = np.linalg.norm(truth, axis=1)
    assert np.all(np.linalg.norm(fast - slow, axis=1) < 5e-4 * dist)
    assert np.all(np.linalg.norm(fast - truth, axis=1) < 1.5e-3 * dist)
    assert np.all(np.linalg.norm(slow - truth, axis=1) < 1.5e-3 * dist)
