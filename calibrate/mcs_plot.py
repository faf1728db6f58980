"""Figure 7 of Santos et al. 2020 (gain against input uncertainty) and its Rerun recording.

OpenCV draws the figure (imported inside the function; no plotting library is
a dependency) and ``rerun`` is imported inside :func:`log_rerun`, so importing
this module costs nothing.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.mcs import VARIABLES, McsResult

_COLOURS_BGR: dict[str, tuple[int, int, int]] = {
    "phi": (180, 90, 20),
    "theta": (40, 140, 40),
    "psi": (20, 140, 200),
    "tx": (120, 40, 160),
    "ty": (30, 30, 200),
    "tz": (100, 100, 100),
}
_LABELS = {"phi": "phi", "theta": "theta", "psi": "psi", "tx": "t_x", "ty": "t_y", "tz": "t_z"}


def _check_variables(variables: Sequence[str]) -> list[int]:
    out = []
    for v in variables:
        if v not in VARIABLES:
            raise CalibrationError(
                f"MCS plot: unknown variable {v!r}; expected one of {', '.join(VARIABLES)}"
            )
        out.append(VARIABLES.index(v))
    return out


def _nice_step(span: float) -> float:
    raw = span / 6.0
    mag = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if raw <= m * mag:
            return m * mag
    return 10.0 * mag  # pragma: no cover


def figure7(
    result: McsResult,
    variables: Sequence[str] = ("phi", "ty"),
    *,
    width_px: int = 960,
    height_px: int = 600,
) -> npt.NDArray[np.uint8]:
    """(H, W, 3) BGR image: gain (%) against input uncertainty σ (rad or m) per variable.

    Solid lines and filled dots: eq. 23 with σ_M of eq. 22; dashed lines and
    rings: gain measured from the per-sample SVD combination. The x axis is
    the rows' ``sigma_rad`` (equal to ``sigma_m`` in the paper's set-up).
    """
    import cv2

    idx = _check_variables(variables)
    rows = result.rows
    if not rows:
        raise CalibrationError("MCS plot: expected at least one row, got none")
    x = np.array([r.sigma_rad for r in rows])
    eq22 = np.array([[r.gain_pct[i] for i in idx] for r in rows])
    svd = np.array([[r.gain_svd_pct[i] for i in idx] for r in rows])
    values = np.concatenate([eq22.ravel(), svd.ravel()])
    values = values[np.isfinite(values)]
    y_lo = min(-5.0, float(values.min()) if values.size else 0.0)
    y_hi = max(20.0, float(values.max()) if values.size else 0.0)
    pad = 0.05 * (y_hi - y_lo)
    y_lo, y_hi = y_lo - pad, y_hi + pad
    x_lo, x_hi = 0.0, float(x.max()) * 1.05

    img = np.full((height_px, width_px, 3), 255, np.uint8)
    left, right, top, bottom = 80, 30, 50, 70
    pw, ph = width_px - left - right, height_px - top - bottom

    def px(xv: float, yv: float) -> tuple[int, int]:
        return (
            round(left + (xv - x_lo) / (x_hi - x_lo) * pw),
            round(top + (y_hi - yv) / (y_hi - y_lo) * ph),
        )

    font = cv2.FONT_HERSHEY_SIMPLEX
    grey, black = (210, 210, 210), (0, 0, 0)
    step = _nice_step(y_hi - y_lo)
    for yv in np.arange(math.ceil(y_lo / step) * step, y_hi, step):
        p0, p1 = px(x_lo, yv), px(x_hi, yv)
        cv2.line(img, p0, p1, (120, 120, 120) if abs(yv) < 1e-9 else grey, 1)
        cv2.putText(img, f"{yv:g}", (8, p0[1] + 5), font, 0.45, black, 1, cv2.LINE_AA)
    xstep = _nice_step(x_hi - x_lo)
    for xv in np.arange(0.0, x_hi, xstep):
        p0, p1 = px(xv, y_lo), px(xv, y_hi)
        cv2.line(img, p0, p1, grey, 1)
        cv2.putText(img, f"{xv:g}", (p0[0] - 12, p0[1] + 20), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.rectangle(img, px(x_lo, y_hi), px(x_hi, y_lo), black, 1)
    cv2.putText(
        img,
        "input uncertainty (rad for angles, m for translations)",
        (left + pw // 2 - 220, height_px - 18),
        font,
        0.55,
        black,
        1,
        cv2.LINE_AA,
    )
    cv2.putText(img, "gain G (%)", (8, 30), font, 0.55, black, 1, cv2.LINE_AA)
    title = f"MCS gain, {len(result.paths)} paths, {result.pdf.value}, 0->{result.target}"
    cv2.putText(img, title, (left + 140, 30), font, 0.6, black, 1, cv2.LINE_AA)

    for j, i in enumerate(idx):
        colour = _COLOURS_BGR[VARIABLES[i]]
        pts = [px(float(a), float(b)) for a, b in zip(x, eq22[:, j], strict=True) if np.isfinite(b)]
        for p, q in itertools.pairwise(pts):
            cv2.line(img, p, q, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
        mpts = [px(float(a), float(b)) for a, b in zip(x, svd[:, j], strict=True) if np.isfinite(b)]
        for p, q in itertools.pairwise(mpts):
            n_dash = 8
            for d in range(0, n_dash, 2):
                a0 = (p[0] + (q[0] - p[0]) * d // n_dash, p[1] + (q[1] - p[1]) * d // n_dash)
                a1 = (
                    p[0] + (q[0] - p[0]) * (d + 1) // n_dash,
                    p[1] + (q[1] - p[1]) * (d + 1) // n_dash,
                )
                cv2.line(img, a0, a1, colour, 1, cv2.LINE_AA)
        for p in mpts:
            cv2.circle(img, p, 5, colour, 1, cv2.LINE_AA)
        ly = top + 20 + 22 * j
        cv2.line(img, (width_px - 300, ly), (width_px - 270, ly), colour, 2, cv2.LINE_AA)
        label = f"{_LABELS[VARIABLES[i]]}: eq. 22 (solid), SVD measured (rings)"
        cv2.putText(img, label, (width_px - 262, ly + 5), font, 0.42, black, 1, cv2.LINE_AA)
    return img


def log_rerun(
    result: McsResult,
    path: str | Path,
    *,
    image_bgr: npt.NDArray[np.uint8] | None = None,
    recording_id: str = "ballcal-mcs",
) -> None:
    """Write ``path`` (.rrd): per variable the gain series ``mcs/gain/{eq22,svd,euler}/VAR``
    and σ_M ``mcs/sigma_M/VAR`` (rad or m) on the timeline ``input_sigma`` (row index),
    the input σ as ``mcs/input/sigma_rad`` and ``mcs/input/sigma_m``, and the figure."""
    import rerun as rr

    rec = rr.RecordingStream("ballcal", recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.save(str(path))
    idx = np.arange(len(result.rows))
    indexes = [rr.TimeColumn("input_sigma", sequence=idx)]

    def series(entity: str, values: npt.ArrayLike) -> None:
        rec.send_columns(
            entity,
            indexes=indexes,
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        )

    series("mcs/input/sigma_rad", [r.sigma_rad for r in result.rows])
    series("mcs/input/sigma_m", [r.sigma_m for r in result.rows])
    for v, name in enumerate(VARIABLES):
        series(f"mcs/gain/eq22/{name}", [r.gain_pct[v] for r in result.rows])
        series(f"mcs/gain/svd/{name}", [r.gain_svd_pct[v] for r in result.rows])
        series(f"mcs/gain/euler/{name}", [r.gain_euler_pct[v] for r in result.rows])
        series(f"mcs/sigma_M/{name}", [r.sigma_eq22[v] for r in result.rows])
    if image_bgr is not None:
        rec.log("mcs/figure7", rr.Image(image_bgr[:, :, ::-1].copy()), static=True)
    rec.disconnect()
