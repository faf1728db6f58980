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


def hough_candidates(
    gray: npt.NDArray[np.uint8],
    r_min_px: float,
    r_max_px: float,
    *,
    roi: tuple[int, int, int, int] | None = None,
    max_candidates: int = 8,
    target_min_radius_px: float = 5.0,
) -> tuple[list[Circle], float]:
    """Circle candidates from ``HOUGH_GRADIENT_ALT`` on a downscaled copy.

    ``roi``: (x0, y0, x1, y1) search window in full-resolution pixels. Returns candidates
    in full-resolution pixels (best first) and the seconds spent.
    """
    import cv2

    t0 = time.perf_counter()
    x0, y0 = 0, 0
    img = gray
    if roi is not None:
        x0, y0, x1, y1 = roi
        img = gray[y0:y1, x0:x1]
    h, w = img.shape[:2]
    if h < 8 or w < 8:
        return [], time.perf_counter() - t0
    scale = min(1.0, max(target_min_radius_px / max(r_min_px, 1e-6), 0.25))
    small = (
        img
        if scale >= 0.999
        else cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    )
    s_real = small.shape[1] / w
    r_lo = max(math.floor(r_min_px * s_real), 2)
    r_hi = max(math.ceil(r_max_px * s_real), r_lo + 2)
    r_hi = min(r_hi, max(small.shape[:2]))
    out = cv2.HoughCircles(
        small,
        cv2.HOUGH_GRADIENT_ALT,
        dp=1.5,
        minDist=max(r_lo * 1.5, 3.0),
        param1=150,
        param2=0.6,
        minRadius=r_lo,
        maxRadius=r_hi,
    )
    cands: list[Circle] = []
    if out is not None:
        for cx, cy, r in np.asarray(out).reshape(-1, 3)[:max_candidates]:
            cands.append(
                Circle(
                    cx=float(cx) / s_real + x0,
                    cy=float(cy) / s_real + y0,
                    r=float(r) / s_real,
                    score=0.5,
                    source="hough",
                )
            )
    return cands, time.perf_counter() - t0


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

    On a copy downscaled so the smallest ball is ~``target_min_radius_px``, the response at
    radius r is mean(box inside the disc) − mean(ring of boxes around it); peaks of |response|
    over position and radius are candidates. Rings and lines respond weakly (inside ≈
    outside), which is what Hough does not distinguish. ``polarity``: +1 bright balls only,
    −1 dark only, 0 both. Returns full-resolution candidates (best first), seconds spent.
    """
    import cv2

    t0 = time.perf_counter()
    _h, w = gray.shape[:2]
    scale = min(1.0, max(target_min_radius_px / max(r_min_px, 1e-6), 0.125))
    small = (
        gray
        if scale >= 0.999
        else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    )
    sh, sw = small.shape[:2]
    s_real = sw / w
    img = small.astype(np.float32)
    r_lo = max(r_min_px * s_real, 2.0)
    r_hi = max(min(r_max_px * s_real, 0.45 * min(sh, sw)), r_lo * 1.01)
    n_scales = max(2, math.ceil(math.log(r_hi / r_lo) / math.log(1.25)) + 1)
    radii = np.geomspace(r_lo, r_hi, n_scales)
    best = np.full((sh, sw), -1.0, dtype=np.float32)
    best_r = np.zeros((sh, sw), dtype=np.float32)
    for r in radii:
        a = max(round(0.7 * r), 1)  # inner box half size (inside the disc)
        b = max(round(1.5 * r), a + 1)  # outer box half size
        ka, kb = 2 * a + 1, 2 * b + 1
        inner = cv2.boxFilter(img, -1, (ka, ka), borderType=cv2.BORDER_REFLECT)
        outer = cv2.boxFilter(img, -1, (kb, kb), borderType=cv2.BORDER_REFLECT)
        ring = (outer * float(kb * kb) - inner * float(ka * ka)) / float(kb * kb - ka * ka)
        resp = inner - ring
        if polarity > 0:
            score = resp
        elif polarity < 0:
            score = -resp
        else:
            score = np.abs(resp)
        upd = score > best
        best[upd] = score[upd]
        best_r[upd] = r
    peaks = (best >= cv2.dilate(best, np.ones((3, 3), np.uint8))) & (best > 8.0)
    ys, xs = np.nonzero(peaks)
    cands: list[Circle] = []
    if ys.size:
        order = np.argsort(-best[ys, xs])
        taken: list[tuple[float, float, float]] = []
        top = float(best[ys[order[0]], xs[order[0]]])
        for k in order:
            y, x = int(ys[k]), int(xs[k])
            r = float(best_r[y, x])
            if any((x - tx) ** 2 + (y - ty) ** 2 < (0.8 * max(r, tr)) ** 2 for tx, ty, tr in taken):
                continue
            taken.append((x, y, r))
            cands.append(
                Circle(
                    cx=(x + 0.5) / s_real - 0.5,
                    cy=(y + 0.5) / s_real - 0.5,
                    r=r / s_real,
                    score=float(best[y, x]) / max(top, 1e-6) * 0.5,
                    source="blob",
                )
            )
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
