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

from schemas.rig import Modality, SensorSpec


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
    """Hough and filled-disc candidates merged (interleaved, near-duplicates dropped).

    ``roi``: (x0, y0, x1, y1) full-resolution window to search instead of the whole frame.
    The radius range comes from the rig (:func:`detect.geometry.radius_range_px`).
    """
    from detect.geometry import radius_range_px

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
    if sensor.modality is Modality.DEPTH:
        first, second = hough, blob
    else:
        first, second = blob, hough
    merged: list[Circle] = []
    for i in range(max(len(first), len(second))):
        for lst in (first, second):
            if i < len(lst):
                c = lst[i]
                if all(
                    math.hypot(c.cx - m.cx, c.cy - m.cy) > 0.3 * m.r or abs(c.r - m.r) > 0.3 * m.r
                    for m in merged
                ):
                    merged.append(c)
    return [Circle(c.cx + x0, c.cy + y0, c.r, c.score, c.source) for c in merged]
