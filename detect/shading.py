"""Photometric fit of a shaded ball's image: where its rim is not in the image.

A matte ball lit from one side has a dark side whose grey can equal the background's:
there the silhouette is not in the image at all, and the strongest edge on a radial
profile is the shading ramp towards the terminator, 1-6 px inside the rim. Edge fits
then find the lit cap's contour, a circle 10-30 % too small (the centre 10-30 % too
far). The shading itself still says where the ball is: the brightness of a Lambertian
sphere is a known function of the image position relative to its circle,

    I(p) = A + B · max(0, n(p) · L),   n(p) = ((x − cx)/r, (y − cy)/r, −√(1 − ρ²)),

(orthographic normals, ρ = |p − c| / r; A: ambient, B: diffuse gain, L: the light's
unit direction, camera frame, z along the optical axis), and the terminator n · L = 0
is a projected great circle whose major axis is the silhouette's radius.

:func:`fit_shaded_disc` fits the blurred composite of that disc over the local
background,

    model = cov · I + (1 − cov) · bg,

to a window round a circle guess, over the pixels within 1.45 guess radii: (cx, cy, r,
light azimuth, elevation) by damped Gauss-Newton with a forward-difference Jacobian and
soft-L1 weights (a highlight, texture or an occluder's pixels weigh less); (A, B) are
solved linearly at every evaluation. ``bg`` is the median of the window over a ring of
1.2-1.7 r round the circle in 24 angular sectors, recomputed once the circle has moved
(a wall/floor line behind the ball gives two sectors' values, not a blend). The blur is
applied to the disc's edge only: ``cov`` = Φ((r − d) / σ) at distance d from the centre,
as a logistic; the shading varies slowly enough inside for its own blur not to matter.

Pure numpy. Used by :mod:`detect.frame` only to *locate* the circle: the 3D centre
still comes from the silhouette's edge points within ``DetectConfig.inlier_px`` of it.
The located circle is ~0.3 px off towards the lit side on a 13 px sphere (tested on
supersampled renderings): the steep rise of the shading just inside a lit rim is
blurred by the camera, not in the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

SECTORS = 24
"""Angular sectors of the background ring."""
RING = (1.2, 1.7)
"""Background ring, in radii of the circle."""
SUPPORT = 1.45
"""Pixels within this many guess radii of the guess centre are fitted."""
START_ELEVATION = 0.7
"""Light elevation (rad above the image plane, towards the camera) the fit starts from."""
SOFT_L1_SCALE = 6.0
"""Grey levels at which a residual's weight starts to fall (soft-L1)."""
_STEPS = np.array([0.05, 0.05, 0.05, 0.01, 0.01])
"""Forward-difference steps of (cx, cy, r) px and (azimuth, elevation) rad."""


@dataclass(frozen=True)
class ShadedFit:
    """A shaded disc fitted by :func:`fit_shaded_disc`.

    ``cx``, ``cy``, ``r``: the circle, px in the window; ``ambient``, ``diffuse``: A and
    B (grey levels); ``light``: (3,) unit light direction (camera frame, towards the
    light); ``residual_mad``: 1.4826 × the median absolute residual over the fitted
    pixels (grey levels); ``noise_mad``: the same statistic of the background ring
    about its sector medians (the image's own noise and texture there); ``iterations``:
    Levenberg-Marquardt steps of both stages.
    """

    cx: float
    cy: float
    r: float
    ambient: float
    diffuse: float
    light: tuple[float, float, float]
    residual_mad: float
    noise_mad: float
    iterations: int


def _light(az: float, el: float) -> tuple[float, float, float]:
    ce = math.cos(el)
    return (ce * math.cos(az), ce * math.sin(az), -math.sin(el))


class _Problem:
    """The window and the fixed support (pixels within ``SUPPORT`` guess radii);
    evaluates residuals there."""

    def __init__(self, win: F32, cx: float, cy: float, r: float, blur_px: float) -> None:
        self.win = win
        h, w = win.shape
        ys, xs = np.mgrid[0:h, 0:w]
        self.x_all = xs.astype(np.float64)
        self.y_all = ys.astype(np.float64)
        self.sel = np.hypot(self.x_all - cx, self.y_all - cy) < SUPPORT * r
        self.x = self.x_all[self.sel]
        self.y = self.y_all[self.sel]
        self.data = win[self.sel].astype(np.float64)
        # a blurred step of σ as a logistic: Φ(t) ≈ 1 / (1 + exp(-1.702 t))
        self.edge_gain = 1.702 / blur_px
        self.bg: F64 = np.zeros_like(self.x)
        self.noise = 0.0

    def set_background(self, cx: float, cy: float, r: float) -> None:
        dx, dy = self.x_all - cx, self.y_all - cy
        dist = np.hypot(dx, dy)
        sector = ((np.arctan2(dy, dx) + math.pi) * (SECTORS / (2 * math.pi))).astype(np.intp)
        sector %= SECTORS
        ring = (dist > RING[0] * r) & (dist < RING[1] * r)
        vals = self.win[ring].astype(np.float64)
        if vals.size == 0:
            self.bg = np.full_like(self.x, float(np.median(self.win)))
            self.noise = 0.0
            return
        level = np.full(SECTORS, float(np.median(vals)))
        ring_sector = sector[ring]
        for k in range(SECTORS):
            v = vals[ring_sector == k]
            if v.size >= 3:
                level[k] = float(np.median(v))
        self.bg = level[sector[self.sel]]
        self.noise = float(1.4826 * np.median(np.abs(vals - level[ring_sector])))

    def residual(self, p: F64) -> tuple[F64, F64]:
        """(M,) model − data over the support, and the linear (A, B)."""
        res, coef = self.residuals(p[None, :])
        return res[0], coef[0]

    def residuals(self, ps: F64) -> tuple[F64, F64]:
        """:meth:`residual` for (K, 5) parameter sets at once: (K, M) and (K, 2)."""
        cx, cy, r = ps[:, 0:1], ps[:, 1:2], ps[:, 2:3]
        ce = np.cos(ps[:, 4:5])
        lx, ly, lz = ce * np.cos(ps[:, 3:4]), ce * np.sin(ps[:, 3:4]), -np.sin(ps[:, 4:5])
        dx = (self.x[None, :] - cx) / r
        dy = (self.y[None, :] - cy) / r
        rho = np.sqrt(dx * dx + dy * dy)
        # outside the circle (where the blurred edge still reaches) the rim's normal
        rim = 1.0 / np.maximum(rho, 1.0)
        nz = np.sqrt(np.clip(1.0 - rho * rho, 0.0, 1.0))
        lam = np.maximum((dx * lx + dy * ly) * rim - nz * lz, 0.0)
        cov = 1.0 / (1.0 + np.exp(-self.edge_gain * (r - r * rho)))
        y = self.data[None, :] - (1.0 - cov) * self.bg[None, :]
        sh = cov * lam
        a00 = np.einsum("km,km->k", cov, cov)
        a01 = np.einsum("km,km->k", cov, sh)
        a11 = np.einsum("km,km->k", sh, sh)
        b0 = np.einsum("km,km->k", cov, y)
        b1 = np.einsum("km,km->k", sh, y)
        det = a00 * a11 - a01 * a01
        ok = np.abs(det) > 1e-9 * np.maximum(a00 * a11, 1e-12)
        det = np.where(ok, det, 1.0)
        coef = np.stack([(a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det], axis=1)
        res: F64 = cov * coef[:, :1] + sh * coef[:, 1:] - y
        res[~ok] = 1e3
        return res, coef


def fit_shaded_disc(
    win: F32,
    cx: float,
    cy: float,
    r: float,
    *,
    blur_px: float = 1.0,
    iterations: int = 20,
) -> ShadedFit | None:
    """Fit a Lambertian disc (see the module docstring) to ``win`` (H, W) float32 grey,
    unsmoothed, starting from the circle (``cx``, ``cy``, ``r``) in window px.

    ``blur_px``: the camera's blur σ (px). The light's start: the azimuth of the
    brightness centroid inside the guess, ``START_ELEVATION``. The window may cut the
    background ring (a ball near the image border: sectors without ring pixels take
    the ring's median). Returns None when the guess is too small (r < 3 px), the
    window does not hold the guess circle, or the fit degenerates (r outside 0.5-2
    guess radii).
    """
    h, w = win.shape
    if r < 3.0 or cx - r < 0 or cy - r < 0 or cx + r > w - 1 or cy + r > h - 1:
        return None
    prob = _Problem(win, cx, cy, r, blur_px)
    prob.set_background(cx, cy, r)
    inside = np.hypot(prob.x_all - cx, prob.y_all - cy) < r
    lit = np.clip(win - float(np.median(win[inside])), 0.0, None) * inside
    total = float(lit.sum())
    az0 = (
        math.atan2(float((lit * (prob.y_all - cy)).sum()), float((lit * (prob.x_all - cx)).sum()))
        if total > 0
        else -math.pi / 2
    )
    start = np.array([cx, cy, r, az0, START_ELEVATION])
    p, _cost, n_first = _levenberg_marquardt(prob, start, iterations)
    if not (0.5 * r < p[2] < 2.0 * r):
        return None
    # the background again round the moved circle, and a few more steps
    prob.set_background(float(p[0]), float(p[1]), float(p[2]))
    p, _cost, n_second = _levenberg_marquardt(prob, p, max(iterations // 2, 3))
    if not (0.5 * r < p[2] < 2.0 * r) or not np.all(np.isfinite(p)):
        return None
    res, coef = prob.residual(p)
    return ShadedFit(
        cx=float(p[0]),
        cy=float(p[1]),
        r=float(p[2]),
        ambient=float(coef[0]),
        diffuse=float(coef[1]),
        light=_light(float(p[3]), float(p[4])),
        residual_mad=float(1.4826 * np.median(np.abs(res))),
        noise_mad=prob.noise,
        iterations=n_first + n_second,
    )


def _weights(res: F64) -> F64:
    """Soft-L1 IRLS weights."""
    out: F64 = 1.0 / np.sqrt(1.0 + (res / SOFT_L1_SCALE) ** 2)
    return out


def _cost(res: F64) -> float:
    z = (res / SOFT_L1_SCALE) ** 2
    return float(np.sum(2.0 * (np.sqrt(1.0 + z) - 1.0)))


def _levenberg_marquardt(prob: _Problem, p0: F64, iterations: int) -> tuple[F64, float, int]:
    """Levenberg-Marquardt on the soft-L1 cost with a forward-difference Jacobian:
    (parameters, cost, iterations run)."""
    p = p0.astype(np.float64)
    res, _ = prob.residual(p)
    cost = _cost(res)
    damping = 1e-2
    done = 0
    for it in range(1, iterations + 1):
        done = it
        shifted = p[None, :] + np.diag(_STEPS)
        jac = ((prob.residuals(shifted)[0] - res[None, :]) / _STEPS[:, None]).T
        wts = _weights(res)
        jw = jac * wts[:, None]
        hess = jac.T @ jw
        grad = jw.T @ res
        improved = False
        for _ in range(4):
            try:
                step = np.linalg.solve(hess + damping * np.diag(np.diag(hess) + 1e-9), -grad)
            except np.linalg.LinAlgError:
                return p, cost, done
            q = p + step
            if not (q[2] > 1.0 and np.all(np.isfinite(q))):
                damping *= 10.0
                continue
            res_q, _ = prob.residual(q)
            cost_q = _cost(res_q)
            if cost_q < cost:
                p, res, cost = q, res_q, cost_q
                damping = max(damping * 0.3, 1e-4)
                improved = True
                break
            damping *= 10.0
        if not improved or float(np.max(np.abs(step[:3]))) < 0.01:
            break
    return p, cost, done
