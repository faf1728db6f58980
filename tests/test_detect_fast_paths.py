"""The detector's fast paths against the slower code they replace: kernels that give the
same numbers as the numpy calls they stand for (and the depth sphere fit and the rgbd depth
part the numbers of the code they replaced, bit for bit), and the two work savings that change which
work is done — an outer circle that is clutter round a large ball ends its refinement
(``detect.frame.OUTER_CIRCLE_SAME``), and the LTS cone refit carries on only its best
starts after two concentration steps (``detect.repair.LTS_KEEP``) — each within a stated
bound of the slow path and of the simulator's truth over 3 seeds. The speed itself is
measured by ``bench/detect_speed.py`` (docs/detection.md)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import (
    RgbdTrack,
    TrackState,
    detect_frame,
    detect_rgbd_frame,
    frame,
    geometry,
    refine,
    repair,
    rgbd,
    shipped_model,
)
from ballcal.detect.coarse import depth_to_m
from ballcal.detect.geometry import (
    _cross,
    _ray_jacobian,
    _ray_residuals,
    _ray_terms,
    _spheres_from_triples,
    det3,
    lattice_nodes,
    lattice_step,
    median,
    pixels_to_normalized,
    three_smallest,
)
from ballcal.detect.refine import _channel_norm, _ray_angles, smooth
from ballcal.detect.repair import _smallest
from ballcal.detect.rgbd import _cross3
from ballcal.detect.silhouette import profile_source
from ballcal.detect.verify import _channel_max
from ballcal.schemas import compressed_image, decode_image, load_rig, raw_image, rgbd_streams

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
    for n in (1, 2, 3, 4, 7, 160, 781, 800):
        x = rng.normal(size=n)
        assert median(x) == float(np.median(x))  # odd and even sizes
        assert median(x.astype(np.float32)) == float(np.median(x.astype(np.float32)))
        x[n // 2] = np.nan
        assert np.isnan(median(x)) and np.isnan(np.median(x))
    ties = np.array([3.0, 1.0, 3.0, 3.0, 2.0, 1.0])
    assert median(ties) == float(np.median(ties))
    p = rng.normal([0.1, -0.05, 1.5], 0.05, size=(300, 3))
    s_m = np.linalg.norm(p, axis=1)
    v = p / s_m[:, None]
    centre = np.array([0.1, -0.05, 1.62])
    ray, jac, ok = _ray_residuals(p, s_m, v, centre, R)
    ray2, h_m, hv, ok2 = _ray_terms(p, s_m, v, centre, R)
    assert 0 < ok.sum() < ok.size  # rays that meet the sphere and rays that do not
    assert np.array_equal(ray, ray2) and np.array_equal(ok, ok2)
    assert np.array_equal(_ray_jacobian(h_m, hv, ok), jac[ok])
    u = rng.random((48, 157))
    part = np.argpartition(u, 3, axis=1)[:, :3]
    three = three_smallest(u.copy())
    assert np.array_equal(np.sort(three, axis=1), np.sort(part, axis=1))  # the same samples
    vals = np.take_along_axis(u, three, axis=1)
    assert np.all(np.diff(vals, axis=1) > 0)  # smallest first


def _slow_ransac(monkeypatch: pytest.MonkeyPatch) -> None:
    """The RANSAC samples by argpartition, as before their fast path."""

    def three(u: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.argpartition(u, 3, axis=1)[:, :3]
        return out

    for mod in (geometry, refine, repair):
        monkeypatch.setattr(mod, "three_smallest", three)


@pytest.mark.parametrize(
    ("rig_name", "name", "dist_m"), [("lab4", "ir", 1.3), ("lab4", "rgb", 0.8)]
)
def test_ransac_samples_by_minima_give_the_centres_of_argpartition(
    rig_name: str, name: str, dist_m: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """RANSAC's 3-point samples taken as three row-wise minima (``three_smallest``: the
    same samples as argpartition, their points possibly in another order) change the
    hypotheses by rounding only: the circle, cone and LTS fits end on the same inliers,
    and the frames' observations are the same bits as with argpartition (lab4's IR camera at
    1.3 m, where every accepted cone is refitted by LTS, and its rgb camera's 67-82 px
    balls; 2 seeds)."""
    rig = load_rig(REPO / "rigs" / f"{rig_name}.yaml")
    view = rig.sensor(name)
    hint = rig.ball.colour_hint_rgb if name == "rgb" else None
    for seed in (0, 1):
        frames = _frames(rig_name, name, dist_m, seed, 4)
        state, fast = TrackState(), []
        for i, (_c, img) in enumerate(frames):
            obs = detect_frame(
                view, img, R, state=state, model=shipped_model(), hint_rgb=hint, seed=i
            )
            fast.append(obs.to_proto(frame_index=i, source_stamp_ns=0, frame_id="f"))
        with monkeypatch.context() as m:
            _slow_ransac(m)
            state, slow = TrackState(), []
            for i, (_c, img) in enumerate(frames):
                obs = detect_frame(
                    view, img, R, state=state, model=shipped_model(), hint_rgb=hint, seed=i
                )
                slow.append(obs.to_proto(frame_index=i, source_stamp_ns=0, frame_id="f"))
        assert all(a.detected for a in fast)
        assert [a.SerializeToString() for a in fast] == [b.SerializeToString() for b in slow]


def test_in_place_smoothing_gives_the_numbers_of_a_copy() -> None:
    """The working window is smoothed in place (``smooth(..., in_place=True)``): the same
    numbers as the smoothed copy, for colour, grey and depth windows of any size, and
    ``profile_source`` always hands a new array (never the image it was given)."""
    rng = np.random.default_rng(1)
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    for shape in ((456, 456, 3), (37, 91, 3), (120, 77), (6, 6)):
        img = rng.integers(0, 256, size=shape, dtype=np.uint8)
        name = "rgb" if len(shape) == 3 else "mono"
        src = profile_source(rig.sensor(name), img)
        copy = smooth(src)
        out = smooth(src, in_place=True)
        assert out is src and np.array_equal(out, copy)
    depth = rng.integers(0, 4000, size=(64, 80)).astype(np.uint16)
    src = profile_source(rig.sensor("depth"), depth)
    copy = smooth(src)
    assert np.array_equal(smooth(src, in_place=True), copy)
    f32 = rng.random((20, 30)).astype(np.float32)
    again = profile_source(rig.sensor("mono"), f32)
    assert again is not f32 and np.array_equal(again, f32)


def _sphere_fit_before(p: np.ndarray, radius_m: float, rng: np.random.Generator, **kw: Any) -> Any:
    """``fit_sphere_known_radius`` as it was before its fast path (np.median, every ray
    residual evaluated where it is used): the slow path the fast one must reproduce."""
    threshold_m, sigma_floor_m = kw["threshold_m"], kw["sigma_floor_m"]
    n = p.shape[0]
    med = np.median(p, axis=0)
    best = med + radius_m * med / max(float(np.linalg.norm(med)), 1e-9)
    lo2, hi2 = (radius_m - threshold_m) ** 2, (radius_m + threshold_m) ** 2
    pp = np.einsum("ij,ij->i", p, p)

    def counts(c: np.ndarray) -> np.ndarray:
        d2 = pp[None, :] + np.einsum("ij,ij->i", c, c)[:, None] - 2.0 * (c @ p.T)
        out: np.ndarray = np.count_nonzero((d2 > lo2) & (d2 < hi2), axis=1)
        return out

    best_count = int(counts(best[None, :])[0])
    cands = _spheres_from_triples(p[rng.integers(0, n, size=(48, 3))], radius_m)
    cnt = counts(cands)
    if cnt[int(np.argmax(cnt))] > best_count:
        best = cands[int(np.argmax(cnt))]
    centre = best.copy()
    res0 = np.linalg.norm(p - centre, axis=1) - radius_m
    mask = np.abs(res0) < threshold_m
    if mask.sum() >= 6:
        mad = float(np.median(np.abs(res0[mask] - np.median(res0[mask]))))
        mask = np.abs(res0) < max(threshold_m, 3.5 * 1.4826 * mad)
    s_m = np.linalg.norm(p, axis=1)
    v = p / np.maximum(s_m, 1e-12)[:, None]
    for _round in range(4):
        for _ in range(10):
            ray, jac, hits = _ray_residuals(p, s_m, v, centre, radius_m)
            use = mask & hits
            jtj = jac[use].T @ jac[use]
            step = np.linalg.solve(jtj, -(jac[use].T @ ray[use]))
            centre = centre + step
            if float(np.linalg.norm(step)) < 1e-9:
                break
        ray, _jac, hits = _ray_residuals(p, s_m, v, centre, radius_m)
        use = mask & hits
        mad = float(np.median(np.abs(ray[use] - np.median(ray[use]))))
        new_mask = hits & (np.abs(ray) < max(threshold_m, 3.5 * 1.4826 * mad))
        if new_mask.sum() < 6 or np.array_equal(new_mask, mask):
            break
        mask = new_mask
    ray, jac, hits = _ray_residuals(p, s_m, v, centre, radius_m)
    use = mask & hits
    jtj = jac[use].T @ jac[use]
    res = np.linalg.norm(p - centre, axis=1) - radius_m
    mad_s = float(np.median(np.abs(res[mask] - np.median(res[mask]))))
    inl = np.abs(res) < max(threshold_m, 3.5 * 1.4826 * mad_s)
    ri = ray[use]
    sigma = max(math.sqrt(float(ri @ ri) / max(ri.size - 3, 1)), sigma_floor_m)
    cov = sigma**2 * np.linalg.inv(jtj)
    return centre, res, inl, 0.5 * (cov + cov.T)


def _disc_points_before(sensor: Any, depth: Any, circle: Any, cc: Any, cfg: Any) -> np.ndarray:
    """The depth part's points as ``depth_on_disc`` selected them before its fast path
    (the depth read on every node of the box)."""
    h, w = depth.shape
    dist = float(np.linalg.norm(cc))
    axis = cc / dist
    cos_max = math.cos(cfg.rgbd_disc_fraction * math.asin(R / dist))
    rbox = 1.1 * float(circle.r) + 2.0
    x0, y0 = max(math.floor(circle.cx - rbox), 0), max(math.floor(circle.cy - rbox), 0)
    x1 = min(math.ceil(circle.cx + rbox) + 1, w)
    y1 = min(math.ceil(circle.cy + rbox) + 1, h)
    step = lattice_step(math.pi * (cfg.rgbd_disc_fraction * float(circle.r)) ** 2, 800)
    gx, gy = np.meshgrid(lattice_nodes(x0, x1, step), lattice_nodes(y0, y1, step))
    z = depth_to_m(depth[gy.ravel(), gx.ravel()]).astype(np.float64)
    px = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float64)
    xy = pixels_to_normalized(sensor, px)
    cos_ray = (xy @ axis[:2] + axis[2]) / np.sqrt(1.0 + np.einsum("ij,ij->i", xy, xy))
    idx = np.flatnonzero((cos_ray >= cos_max) & np.isfinite(z))
    zz = z[idx]
    out: np.ndarray = np.concatenate([xy[idx] * zz[:, None], zz[:, None]], axis=1)
    return out


@pytest.mark.parametrize("dist_m", [0.63, 1.3, 3.2])
def test_rgbd_depth_part_gives_the_numbers_of_the_code_it_replaced(
    dist_m: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """lab4_rgbd's camera, 83-101 px balls (the ~800-node lattice), 40-48 px and 16-19 px
    balls (every pixel of the disc), 3 seeds of noise: the depth part's pixels (read on
    the selected lattice nodes only) and its sphere fit (each ray residual evaluated once,
    np.median's numbers without its overhead) give the points and the centre, residuals,
    inliers and covariance of the code before it, bit for bit, and the fused centre lies
    within 0.05 % of the range of the truth (measured at 0.63 m: at most 0.03 %)."""
    rig = load_rig(REPO / "rigs" / "lab4_rgbd.yaml")
    s = rig.sensor("rgbd")
    colour_view, depth_view = rgbd_streams(s)
    cfg = rgbd.rgbd_options(None)
    seen: list[tuple[Any, Any]] = []
    fit = geometry.fit_sphere_known_radius

    def spy(pts: np.ndarray, radius_m: float, *, rng: np.random.Generator, **kw: Any) -> Any:
        state = rng.bit_generator.state
        out = fit(pts, radius_m, rng=rng, **kw)
        again = np.random.default_rng()
        again.bit_generator.state = state
        seen.append((pts, out))
        before = _sphere_fit_before(pts, radius_m, again, **kw)
        assert np.array_equal(out.centre_m, before[0]) and np.array_equal(out.residual_m, before[1])
        assert np.array_equal(out.inliers, before[2]) and np.array_equal(out.cov_m2, before[3])
        return out

    monkeypatch.setattr(rgbd, "fit_sphere_known_radius", spy)
    k = dist_m / 2.6
    for seed in (0, 1, 2):
        rng = np.random.default_rng(seed)
        state = RgbdTrack()
        for i in range(3):
            t = i / 30.0
            c = k * np.array([0.5 * np.sin(0.9 * t), 0.25 * np.cos(1.3 * t), 2.6])
            colour = capture.render_frame(colour_view, c, R, rng=rng, clutter="moderate")
            depth = capture.render_frame(depth_view, c, R, rng=rng, clutter="moderate")
            colour = decode_image(compressed_image(colour, colour_view.frame_id, i))
            depth = decode_image(raw_image(depth, depth_view.frame_id, i))
            seen.clear()
            det = detect_rgbd_frame(
                s, colour, depth, R, state=state, model=shipped_model(),
                hint_rgb=rig.ball.colour_hint_rgb, seed=i,
            )  # fmt: skip
            assert det.part == "fused" and len(seen) == 1, det.observation.detail
            circle, cc = det.colour.circle, det.colour.centre_m
            assert np.array_equal(
                seen[0][0], _disc_points_before(depth_view, depth, circle, cc, cfg)
            )
            assert det.observation.centre_m is not None
            err = np.linalg.norm(det.observation.centre_m - c)
            assert err < 5e-4 * np.linalg.norm(c)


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
