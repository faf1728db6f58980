"""Coarse circle candidates: the detector-facing channel of an image and ``cv2.HoughCircles``.

The Hough pass runs on a downscaled image (the smallest expected ball is kept at
≥ ~5 px radius) with ``HOUGH_GRADIENT_ALT``, whose cost is bounded by the image size;
the classic ``HOUGH_GRADIENT`` has been measured at seconds per cluttered 640×480 frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.schemas.rig import Modality, SensorSpec


@dataclass(frozen=True)
class Circle:
    """A circle in distorted image pixels: centre (``cx``, ``cy``), radius ``r`` (px).

    ``score``: detector confidence in [0, 1]; ``source``: ``hough``, ``onnx`` or ``track``.
    """

    cx: float
    cy: float
    r: float
    score: float = 0.0
    source: str = "hough"


def depth_to_u8(depth: npt.NDArray[Any], far_m: float) -> npt.NDArray[np.uint8]:
    """(H, W) depth (uint16 mm or float32 m) -> uint8 nearness image (invalid -> 0)."""
    z = depth.astype(np.float32) * (np.float32(0.001) if depth.dtype == np.uint16 else 1.0)
    near = np.clip(255.0 * (1.0 - z / np.float32(far_m)), 0, 255)
    near[~(z > 0)] = 0
    out: npt.NDArray[np.uint8] = near.astype(np.uint8)
    return out


def depth_to_m(depth: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """(H, W) depth (uint16 mm or float32 m) -> float32 metres, invalid (0 / NaN) -> NaN."""
    if depth.dtype == np.uint16:
        z = depth.astype(np.float32) * np.float32(0.001)
    else:
        z = depth.astype(np.float32)
    z[~(z > 0)] = np.nan
    return z


def hint_channel(
    rgb: npt.NDArray[np.uint8], hint_rgb: tuple[int, int, int]
) -> npt.NDArray[np.uint8]:
    """(H, W) uint8 similarity of each pixel's chroma to the ball colour hint (255 = same)."""
    import cv2

    hsv_hint = cv2.cvtColor(np.array([[list(hint_rgb)]], dtype=np.uint8), cv2.COLOR_RGB2HSV_FULL)[
        0, 0
    ]
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)
    dh = np.abs(hsv[:, :, 0].astype(np.int16) - int(hsv_hint[0]))
    dh = np.minimum(dh, 256 - dh).astype(np.float32)  # hue distance, 0..128
    sat = hsv[:, :, 1].astype(np.float32) / 255.0
    sim = np.clip(255.0 - 4.0 * dh, 0, 255) * sat
    out: npt.NDArray[np.uint8] = sim.astype(np.uint8)
    return out


def intensity_u8(
    sensor: SensorSpec, image: npt.NDArray[Any], hint_rgb: tuple[int, int, int] | None
) -> npt.NDArray[np.uint8]:
    """The uint8 channel the coarse stage searches: grey (mono/ir), grey or colour-hint
    similarity (rgb), nearness (depth)."""
    import cv2

    if sensor.modality is Modality.DEPTH:
        return depth_to_u8(image, sensor.working_range_m[1] * 1.25)
    if image.ndim == 3:
        if hint_rgb is not None:
            return hint_channel(image, hint_rgb)
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
    return np.asarray(image, dtype=np.uint8)


HOUGH_BAND_RATIO = 3.5
"""Each Hough pass covers radii [r, 3.5·r], on a copy scaled so r is ~5 px."""


def hough_candidates(
    gray: npt.NDArray[np.uint8],
    r_min_px: float,
    r_max_px: float,
    *,
    max_candidates: int = 8,
    target_min_radius_px: float = 5.0,
) -> tuple[list[Circle], float]:
    """Circle candidates from ``HOUGH_GRADIENT_ALT`` in radius bands, each on a copy
    downscaled so the band's smallest radius is ~``target_min_radius_px``.

    The cost of a pass grows with image area × radius range; bands keep both small (a
    640×480 frame costs a few ms whatever the clutter). Returns candidates in full-resolution
    pixels (best first: interleaved over bands, small radii first) and the seconds spent.
    """
    import cv2

    t0 = time.perf_counter()
    h, w = gray.shape[:2]
    if h < 8 or w < 8:
        return [], time.perf_counter() - t0
    bands: list[list[Circle]] = []
    lo = max(r_min_px, 1.0)
    while lo < r_max_px:
        hi = min(lo * HOUGH_BAND_RATIO, r_max_px)
        # the first band at ~5 px; larger radii get more pixels (edges stay sharp)
        target = target_min_radius_px if not bands else 1.6 * target_min_radius_px
        scale = min(1.0, target / lo)
        small = (
            gray
            if scale >= 0.999
            else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        )
        s_real = small.shape[1] / w
        r_lo = max(math.floor(lo * s_real), 2)
        r_hi = min(max(math.ceil(hi * s_real), r_lo + 2), max(small.shape[:2]))
        out = cv2.HoughCircles(
            small,
            cv2.HOUGH_GRADIENT_ALT,
            dp=1.5,
            minDist=max(r_lo * 1.5, 3.0),
            param1=_edge_threshold(np.asarray(small, dtype=np.uint8)),
            param2=0.6,
            minRadius=r_lo,
            maxRadius=r_hi,
        )
        band: list[Circle] = []
        if out is not None:
            for cx, cy, r in np.asarray(out).reshape(-1, 3)[:max_candidates]:
                band.append(
                    Circle(
                        cx=(float(cx) + 0.5) / s_real - 0.5,
                        cy=(float(cy) + 0.5) / s_real - 0.5,
                        r=float(r) / s_real,
                        score=0.5,
                        source="hough",
                    )
                )
        bands.append(band)
        lo = hi
    cands = [c for group in _interleave(bands) for c in group][:max_candidates]
    return cands, time.perf_counter() - t0


def _edge_threshold(img: npt.NDArray[np.uint8]) -> float:
    """Canny threshold for ``HOUGH_GRADIENT_ALT``: the 92nd percentile of the Scharr
    gradient magnitude, clipped to [250, 600]. Textured frames would otherwise feed the
    accumulator with tens of thousands of edge points (the cost explodes with them)."""
    import cv2

    sub = np.ascontiguousarray(img[::2, ::2])
    gx = cv2.Scharr(sub, cv2.CV_32F, 1, 0)
    gy = cv2.Scharr(sub, cv2.CV_32F, 0, 1)
    mag = cv2.magnitude(gx, gy).ravel()
    k = int(0.92 * (mag.size - 1))
    return float(np.clip(np.partition(mag, k)[k], 200.0, 600.0))


def _interleave(groups: list[list[Circle]]) -> list[list[Circle]]:
    """[[a1, a2], [b1]] -> [[a1], [b1], [a2]] (round robin)."""
    out: list[list[Circle]] = []
    for i in range(max((len(g) for g in groups), default=0)):
        out.extend([g[i]] for g in groups if i < len(g))
    return out


def blob_candidates(
    gray: npt.NDArray[np.uint8],
    r_min_px: float,
    r_max_px: float,
    *,
    max_candidates: int = 6,
    target_min_radius_px: float = 4.0,
    polarity: int = 0,
) -> tuple[list[Circle], float]:
    """Filled-disc candidates: centre–surround box filters over a radius scale space.

    On a pyramid (each level half the previous, the first scaled so the smallest ball is
    ~``target_min_radius_px``), radii of 4–8 px are searched per level: the response at
    radius r is mean(box inside the disc) − mean(box around it), which is proportional
    to inside − surrounding-ring contrast. Peaks of |response| are candidates. Rings and
    lines respond weakly (inside ≈ outside), which Hough does not distinguish.
    ``polarity``: +1 bright balls only, −1 dark only, 0 both. Returns full-resolution
    candidates (best first) and the seconds spent.
    """
    import cv2

    t0 = time.perf_counter()
    w = gray.shape[1]
    scale = min(1.0, max(target_min_radius_px / max(r_min_px, 1e-6), 0.03))
    level = (
        gray
        if scale >= 0.999
        else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    )
    found: list[tuple[float, Circle]] = []
    lvl_radii = (4.0, 5.66, 8.0)
    while True:
        sh, sw = level.shape[:2]
        if sh < 12 or sw < 12:
            break
        s_real = sw / w
        r_lo_l, r_hi_l = r_min_px * s_real, r_max_px * s_real
        radii = [r for r in lvl_radii if r_lo_l * 0.8 <= r <= r_hi_l * 1.25 or r == lvl_radii[0]]
        if r_lo_l > lvl_radii[-1] * 1.25:
            radii = []
        img = level.astype(np.float32)
        best = np.zeros((sh, sw), dtype=np.float32)
        best_r = np.zeros((sh, sw), dtype=np.float32)
        for r in radii:
            a = max(round(0.7 * r), 1)  # inner box half size (inside the disc)
            b = max(round(1.5 * r), a + 1)  # outer box half size
            ka, kb = 2 * a + 1, 2 * b + 1
            inner = cv2.boxFilter(img, -1, (ka, ka), borderType=cv2.BORDER_REFLECT)
            outer = cv2.boxFilter(img, -1, (kb, kb), borderType=cv2.BORDER_REFLECT)
            resp = (inner - outer) * np.float32(kb * kb / (kb * kb - ka * ka))
            score = resp if polarity > 0 else (-resp if polarity < 0 else np.abs(resp))
            upd = score > best
            best = np.where(upd, score, best)
            best_r = np.where(upd, np.float32(r), best_r)
        if radii:
            peaks = (best >= cv2.dilate(best, np.ones((3, 3), np.uint8))) & (best > 8.0)
            ys, xs = np.nonzero(peaks)
            order = np.argsort(-best[ys, xs])[: 3 * max_candidates]
            for k in order:
                y, x = int(ys[k]), int(xs[k])
                found.append(
                    (
                        float(best[y, x]),
                        Circle(
                            cx=(x + 0.5) / s_real - 0.5,
                            cy=(y + 0.5) / s_real - 0.5,
                            r=float(best_r[y, x]) / s_real,
                            score=0.0,
                            source="blob",
                        ),
                    )
                )
        if r_hi_l <= lvl_radii[-1] * 1.25:
            break
        level = cv2.pyrDown(level)
    found.sort(key=lambda t: -t[0])
    cands: list[Circle] = []
    top = found[0][0] if found else 1.0
    for sc, c in found:
        if any(math.hypot(c.cx - o.cx, c.cy - o.cy) < 0.8 * max(c.r, o.r) for o in cands):
            continue
        cands.append(Circle(c.cx, c.cy, c.r, 0.5 * sc / max(top, 1e-6), "blob"))
        if len(cands) >= max_candidates:
            break
    return cands, time.perf_counter() - t0


def coarse_candidates(
    sensor: SensorSpec,
    gray: npt.NDArray[np.uint8],
    radius_m: float,
    *,
    roi: tuple[int, int, int, int] | None = None,
    polarity: int = 0,
) -> list[Circle]:
    """Hough and filled-disc candidates merged (interleaved, near-duplicates dropped);
    for depth sensors the metric disc candidates (:func:`depth_disc_candidates`) first.

    ``roi``: (x0, y0, x1, y1) full-resolution window to search instead of the whole frame.
    The radius range comes from the rig (:func:`detect.geometry.radius_range_px`).
    For depth sensors ``gray`` is the :func:`intensity_u8` nearness image, which the disc
    candidates map back to metres, exact to the u8 step (far / 255: 25 mm for a 5 m
    range), far below the disc test's contrast.
    """
    from ballcal.detect.geometry import radius_range_px

    r_lo, r_hi = radius_range_px(sensor, radius_m)
    x0 = y0 = 0
    img = gray
    if roi is not None:
        x0, y0, x1, y1 = roi
        img = gray[y0:y1, x0:x1]
        if img.shape[0] < 8 or img.shape[1] < 8:
            return []
        r_hi = min(r_hi, 0.5 * max(img.shape[:2]))
        r_lo = min(r_lo, r_hi * 0.5)
    hough, _ = hough_candidates(img, r_lo, r_hi, max_candidates=5)
    blob, _ = blob_candidates(img, r_lo, r_hi, max_candidates=4, polarity=polarity)
    lists = [blob, hough]
    if sensor.modality is Modality.DEPTH:
        far_m = sensor.working_range_m[1] * 1.25
        f_px = 0.5 * float(sensor.camera_matrix[0, 0] + sensor.camera_matrix[1, 1])
        disc, _ = depth_disc_candidates(img, f_px, radius_m, r_lo, r_hi, far_m, max_candidates=3)
        lists = [disc, hough, blob]
    merged: list[Circle] = []
    for i in range(max(len(lst) for lst in lists)):
        for lst in lists:
            if i < len(lst):
                c = lst[i]
                if all(
                    math.hypot(c.cx - m.cx, c.cy - m.cy) > 0.3 * m.r or abs(c.r - m.r) > 0.3 * m.r
                    for m in merged
                ):
                    merged.append(c)
    return [Circle(c.cx + x0, c.cy + y0, c.r, c.score, c.source) for c in merged]


def _disc_centroid(
    zs: npt.NDArray[np.float32],
    vs: npt.NDArray[np.float32],
    x: int,
    y: int,
    r: float,
    contrast_m: float,
    radius_m: float,
) -> tuple[float, float]:
    """Centroid of the near pixels (depth below inner mean + half the contrast, at most
    + 0.8 R) within 1.5 r of a disc peak at (x, y), level px: the peak of the four-side
    test is flat where the ball stands before a far (or invalid) background."""
    m = math.ceil(1.5 * r)
    ya, yb, xa, xb = max(y - m, 0), y + m + 1, max(x - m, 0), x + m + 1
    v = vs[ya:yb, xa:xb]
    z = zs[ya:yb, xa:xb] / np.maximum(v, np.float32(1e-3))
    yy, xx = np.mgrid[ya : ya + z.shape[0], xa : xa + z.shape[1]]
    a = max(round(0.6 * r), 1)
    box = (np.abs(yy - y) <= a) & (np.abs(xx - x) <= a) & (v > 0.5)
    if not box.any():
        return float(x), float(y)
    thr = float(z[box].mean()) + min(0.5 * contrast_m, 0.8 * radius_m)
    near = (v > 0.5) & (z < thr) & ((yy - y) ** 2 + (xx - x) ** 2 <= (1.5 * r) ** 2)
    if near.sum() < 4:
        return float(x), float(y)
    return float(xx[near].mean()), float(yy[near].mean())


def depth_disc_candidates(
    depth: npt.NDArray[Any],
    f_px: float,
    radius_m: float,
    r_min_px: float,
    r_max_px: float,
    far_m: float,
    *,
    max_candidates: int = 3,
    min_contrast: float = 0.5,
) -> tuple[list[Circle], float]:
    """Depth-only candidates: discs of nearly constant depth z whose image radius is the
    ball's at that depth (f·R/(z + R)) and which are clearly nearer than the surround on
    all four sides (left, right, above, below), by ≥ ``min_contrast`` · R.

    Computed on metric depth: ``depth`` is float metres (NaN = invalid) or the uint8
    nearness image of :func:`depth_to_u8` with the same ``far_m`` (mapped back to metres,
    exact to its step far / 255, 25 mm for a 5 m range, well below the contrast tested).
    On a pyramid of halvings (the first level puts the smallest ball at ~2.3–4.5 px)
    radii of 2.8–5.7 px are tried per level; at each pixel only a radius within 1.2× of
    what its own inner mean depth predicts counts. Invalid pixels are left out of the
    inner mean and count as ``far_m`` in the surround (a ball before the end of the
    range). Edges, corners and poles are nearer than the surround on at most three sides,
    planes on none. Returns full-resolution candidates
    (best first; ``score`` ≤ 0.5) and the seconds spent.
    """
    import cv2

    t0 = time.perf_counter()
    h, w = depth.shape[:2]
    lvl_radii = (2.83, 4.0, 5.66)
    k = 0  # halvings to the first level: its smallest ball radius stays >= ~2.3 px
    while r_min_px / 2**k >= 1.6 * lvl_radii[0] and min(h, w) / 2 ** (k + 1) >= 24:
        k += 1
    sc = 0.5**k

    def down(a: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        if k == 0:
            return a
        return np.asarray(cv2.resize(a, None, fx=sc, fy=sc, interpolation=cv2.INTER_AREA))

    if depth.dtype == np.uint8:  # nearness = 255 (1 - z / far), 0 invalid: linear in z
        # averaged as uint8 (exact to half a step), then metres: z·valid = far (v - g / 255)
        v8 = (depth > 0).view(np.uint8) * np.uint8(255)
        if k > 0:
            v8 = np.asarray(cv2.resize(v8, None, fx=sc, fy=sc, interpolation=cv2.INTER_AREA))
            g8 = np.asarray(cv2.resize(depth, None, fx=sc, fy=sc, interpolation=cv2.INTER_AREA))
        else:
            g8 = depth
        vs = v8.astype(np.float32) * np.float32(1.0 / 255.0)
        zs = np.float32(far_m) * (vs - g8.astype(np.float32) * np.float32(1.0 / 255.0))
    else:
        valid = np.isfinite(depth)
        vs = down(valid.astype(np.float32))
        zs = down(np.where(valid, depth, 0.0).astype(np.float32))
    found: list[tuple[float, Circle]] = []
    levels: list[tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], float]] = []
    far = np.float32(far_m)
    k_r = f_px * radius_m
    while True:
        sh, sw = zs.shape[:2]
        if sh < 12 or sw < 12:
            break
        s_real = sw / w
        r_lo_l, r_hi_l = r_min_px * s_real, r_max_px * s_real
        radii = [r for r in lvl_radii if r_lo_l / 1.25 <= r <= r_hi_l * 1.25]
        zf = zs + (np.float32(1.0) - vs) * far
        best = np.zeros((sh, sw), dtype=np.float32)
        best_r = np.zeros((sh, sw), dtype=np.float32)
        for r in radii:
            a = max(round(0.6 * r), 1)  # inner box half size (inside the disc)
            ka = 2 * a + 1
            zsum = cv2.boxFilter(zs, -1, (ka, ka), normalize=False, borderType=cv2.BORDER_REFLECT)
            vsum = cv2.boxFilter(vs, -1, (ka, ka), normalize=False, borderType=cv2.BORDER_REFLECT)
            inner = cv2.divide(zsum, np.maximum(vsum, np.float32(1e-3)))
            # the inner depth that predicts this radius (level px), within 1.2x
            z_lo = k_r * s_real / (r * 1.2) - radius_m
            z_hi = k_r * s_real * 1.2 / r - radius_m
            ok = (vsum > np.float32(0.5 * ka * ka)) & (inner > z_lo) & (inner < z_hi)
            b = max(round(0.45 * r), 1)  # side box half size, centred 1.7 r away
            side = cv2.boxFilter(zf, -1, (2 * b + 1, 2 * b + 1), borderType=cv2.BORDER_REPLICATE)
            d = max(round(1.7 * r), a + b + 1)
            pad = cv2.copyMakeBorder(side, d, d, d, d, cv2.BORDER_REPLICATE)
            near_side = cv2.min(
                cv2.min(pad[d : d + sh, 0:sw], pad[d : d + sh, 2 * d : 2 * d + sw]),
                cv2.min(pad[0:sh, d : d + sw], pad[2 * d : 2 * d + sh, d : d + sw]),
            )
            score = cv2.subtract(near_side, inner) * np.float32(1.0 / radius_m)
            score[~ok] = 0.0
            upd = score > best
            best[upd] = score[upd]
            best_r[upd] = np.float32(r)
        if radii:
            peaks = (best >= cv2.dilate(best, np.ones((3, 3), np.uint8))) & (best > min_contrast)
            ys, xs = np.nonzero(peaks)
            order = np.argsort(-best[ys, xs])[: 3 * max_candidates]
            for k in order:
                y, x = int(ys[k]), int(xs[k])
                rl = float(best_r[y, x])
                if min(x, y, sw - 1 - x, sh - 1 - y) < 0.8 * rl:
                    continue  # the ball is wholly in view
                found.append(
                    (
                        float(best[y, x]),
                        Circle(
                            cx=float(x),
                            cy=float(y),
                            r=rl,
                            score=float(len(levels)),
                            source="depth",
                        ),
                    )
                )
            levels.append((zs, vs, s_real))
        if r_hi_l <= lvl_radii[-1] * 1.25:
            break
        zs = np.asarray(cv2.pyrDown(zs))
        vs = np.asarray(cv2.pyrDown(vs))
    found.sort(key=lambda t: -t[0])
    cands: list[Circle] = []
    for sc, c in found:  # c: level px, score = level index
        zl, vl, s_real = levels[int(c.score)]
        full = Circle((c.cx + 0.5) / s_real - 0.5, (c.cy + 0.5) / s_real - 0.5, c.r / s_real)
        # two balls cannot stand closer than r1 + r2 (poles give a row of peaks)
        if any(math.hypot(full.cx - o.cx, full.cy - o.cy) < full.r + o.r for o in cands):
            continue
        cx, cy = _disc_centroid(zl, vl, int(c.cx), int(c.cy), c.r, sc * radius_m, radius_m)
        cands.append(
            Circle(
                (cx + 0.5) / s_real - 0.5,
                (cy + 0.5) / s_real - 0.5,
                full.r,
                min(0.5, 0.1 * sc),
                "depth",
            )
        )
        if len(cands) >= max_candidates:
            break
    return cands, time.perf_counter() - t0
