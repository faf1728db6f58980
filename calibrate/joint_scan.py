"""The 2D LiDAR's observation in the joint solve: the cut circle, not a 3D centre.

A planar scanner measures the circle where its scan plane (the sensor's x-y plane) cuts
the ball: the circle's centre ``(x, y)`` and radius ``ρ``, with their 3×3 covariance
from the circle fit (:func:`detect.lidar2d.fit_circle_ranges`). The ball's height above
the plane, ``h = ±√(r² − ρ²)``, is the derived quantity, and a poor one: its sign is
the hemisphere ambiguity, and near the ball's equator ``dh/dρ = −ρ/h`` is unbounded,
so a Gaussian in ``h`` about ``√(r² − ρ̂²)`` is biased and far from Gaussian where the
plane cuts the ball near its widest (the bounded fit also clips ``ρ̂`` at ``r``).

The joint solve therefore compares the ball track with what the fit measured. For the
true centre ``p`` (sensor frame) of a ball of radius ``R = ρ_b r₀`` (``ρ_b`` the joint
solve's radius ratio, ``r₀`` the radius the detector assumed)::

    ĉ = k · (p_x, p_y, ρ(p_z)) − g · m(R − ρ(p_z)),   ρ(z) = √(R² − z²)

against the observation ``(x, y, ρ̂)`` whitened by its covariance Σ. ``ρ(z)`` is even in
``z``: the residual does not depend on the side of the plane, so no hemisphere choice
enters the solve (it only gives the starting pose).

The second term is the mean effect of the fit's bound ``ρ̂ ≤ r``: where the unbounded
fit would give ``ρ̂ > R``, the bounded one stops at ``R`` and moves the centre along
with it, by ``g = Σ[:, ρ] / σ_ρ²`` per unit of ``ρ`` given up (the constrained least-
squares solution, to first order). For a Gaussian fit error of 1σ ``σ_ρ`` and a true cut
``a = R − ρ`` below the ball's radius, the mean given up is
``m(a) = σ_ρ φ(a/σ_ρ) − a (1 − Φ(a/σ_ρ))`` (``0.4 σ_ρ`` on the equator, vanishing
beyond a few σ_ρ). Without it the cut circles near the equator read about 3 mm
narrow on the ``car`` preset (``bench/lidar_presets.py --detections``), which moves the
scan plane wherever more of them lie on one side. Where the plane would barely touch
the ball (``ρ < MIN_RHO_FRACTION · R``, and beyond ``|z| = R``) ``ρ(z)`` continues
linearly with the slope it has there, so the model and its derivative stay finite.
``k``: a range scale (1 in the solve; the bias budget's consider parameter): ranges
that read ``k`` long scale the whole arc about the sensor, circle centre and radius.

:func:`scan_observations` turns the detector's hypotheses (``(x, y, ±h)`` with the
covariance of :func:`detect.lidar2d.hemisphere_hypotheses`) back into ``(x, y, ρ̂)`` and
its covariance, exactly; :func:`scan_predict` is the model above with its Jacobians.
Pure numpy: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

MIN_RHO_FRACTION = 0.1
"""Below a cut radius of this fraction of the ball's, ``ρ(z)`` continues linearly."""


def scan_observations(
    centres_m: Array, covariances_m2: Array, radius_m: float
) -> tuple[Array, Array]:
    """The circle fits behind 2D LiDAR centres: ``(x, y, ρ̂)`` (N, 3) and their
    covariance (N, 3, 3), from centres ``(x, y, ±h)`` (N, 3, m, either hypothesis) with
    the covariance :func:`detect.lidar2d.hemisphere_hypotheses` gives them (m²) and the
    ball radius the detector assumed (m).

    The detector writes ``h = √(r² − ρ̂²)``, ``var h = s² / (h² + 2 s)`` with
    ``s = ρ̂ σ_ρ`` and ``cov(xy, h) = ±g cov(xy, ρ)``, ``g = −ρ̂ h / (h² + 2 s)``;
    inverted: ``s = v + √(v² + v h²)`` (``v = var h``), ``σ_ρ = s / ρ̂``. Where ``h = 0``
    (``g = 0``) the xy-ρ cross terms are not recoverable and are set to 0."""
    c = np.asarray(centres_m, dtype=np.float64)
    cov = np.asarray(covariances_m2, dtype=np.float64)
    h = np.abs(c[:, 2])
    rho = np.sqrt(np.maximum(radius_m * radius_m - h * h, 0.0))
    v = np.maximum(cov[:, 2, 2], 0.0)
    s = v + np.sqrt(v * v + v * h * h)
    rho_safe = np.maximum(rho, 1e-9)
    var_rho = (s / rho_safe) ** 2
    g = -rho * h / (h * h + 2.0 * s + 1e-12)
    sign = np.where(c[:, 2] < 0, -1.0, 1.0)
    recoverable = np.abs(g) > 1e-9
    cross = np.where(
        recoverable[:, None], cov[:, :2, 2] / np.where(recoverable, g * sign, 1.0)[:, None], 0.0
    )
    out_cov = np.zeros_like(cov)
    out_cov[:, :2, :2] = cov[:, :2, :2]
    out_cov[:, :2, 2] = cross
    out_cov[:, 2, :2] = cross
    out_cov[:, 2, 2] = var_rho
    obs = np.stack([c[:, 0], c[:, 1], rho], axis=1)
    return obs, out_cov


@dataclass(frozen=True, eq=False)
class ScanRows:
    """Which rows of the joint solve's observations (N of them) are 2D LiDAR cut
    circles: ``mask`` (N,); for the bound's term, ``gain`` (N, 3) ``Σ[:, ρ] / σ_ρ²`` and
    ``sigma_m`` (N,) ``σ_ρ`` (every row, meaningful on the masked ones)."""

    mask: npt.NDArray[np.bool_]
    gain: Array
    sigma_m: Array

    @staticmethod
    def of(mask: npt.NDArray[np.bool_], covariances_m2: Array) -> ScanRows:
        """From the (N, 3, 3) covariances of the ``(x, y, ρ̂)`` rows (others ignored)."""
        var = np.where(mask, covariances_m2[:, 2, 2], 1.0)
        var = np.maximum(var, 1e-12)
        gain = np.where(mask[:, None], covariances_m2[:, :, 2] / var[:, None], 0.0)
        return ScanRows(mask, gain, np.sqrt(var))

    def take(self, index: npt.NDArray[np.intp] | npt.NDArray[np.bool_]) -> ScanRows:
        """The rows at ``index``."""
        return ScanRows(self.mask[index], self.gain[index], self.sigma_m[index])


def cut_radius(z_m: Array, radius_m: float) -> tuple[Array, Array, Array]:
    """``(ρ(z), dρ/dz, dρ/dR)`` (each (N,)) of the circle a plane at height ``z`` cuts
    from a ball of radius ``R``: ``√(R² − z²)``, continued linearly below
    ``MIN_RHO_FRACTION · R`` (module doc)."""
    z = np.asarray(z_m, dtype=np.float64)
    f = MIN_RHO_FRACTION
    z_c = radius_m * np.sqrt(1.0 - f * f)
    az = np.abs(z)
    inside = az <= z_c
    q = np.maximum(radius_m * radius_m - z * z, (f * radius_m) ** 2)
    rho_in = np.sqrt(q)
    slope = z_c / (f * radius_m)  # |dρ/d|z|| at the joint
    rho_out = f * radius_m - slope * (az - z_c)
    rho = np.where(inside, rho_in, rho_out)
    d_z = np.where(inside, -z / rho_in, -np.sign(z) * slope)
    # d/dR of √(R² − z²) is R/ρ; of the linear piece f R − (√(1 − f²)/f)(|z| − R√(1 − f²))
    # it is f + (1 − f²)/f = 1/f
    d_r = np.where(inside, radius_m / rho_in, 1.0 / f)
    return rho, d_z, d_r


def bound_shortfall(a_m: Array, sigma_m: Array) -> tuple[Array, Array]:
    """``(m(a), dm/da)`` (each (N,)): the mean a fit error of 1σ ``sigma_m`` exceeds a
    bound ``a_m`` above the truth by, ``E[max(ε − a, 0)] = σ φ(a/σ) − a (1 − Φ(a/σ))``,
    and its derivative ``−(1 − Φ(a/σ))``."""
    from scipy.special import ndtr

    u = a_m / sigma_m
    tail = ndtr(-u)
    pdf = np.exp(-0.5 * u * u) / np.sqrt(2.0 * np.pi)
    return sigma_m * pdf - a_m * tail, -tail


def scan_predict(
    p_m: Array,
    k: Array,
    radius_m: float,
    with_m: bool,
    gain: Array | None = None,
    sigma_m: Array | None = None,
) -> tuple[Array, Array, Array, Array]:
    """The 2D LiDAR model (module doc) at true centres ``p_m`` (N, 3, sensor frame):
    ``(ĉ (N, 3), ∂ĉ/∂p (N, 3, 3) (zeros without with_m), ∂ĉ/∂R (N, 3), ∂ĉ/∂k (N, 3))``
    with range scales ``k`` (N,) and ball radius ``radius_m``; the bound's term with
    ``gain`` (N, 3) and ``sigma_m`` (N,) (:class:`ScanRows`; left out without them)."""
    p = np.asarray(p_m, dtype=np.float64)
    rho, d_z, d_r = cut_radius(p[:, 2], radius_m)
    base = np.stack([p[:, 0], p[:, 1], rho], axis=1)
    pred = k[:, None] * base
    m = np.zeros((p.shape[0], 3, 3))
    d_radius = np.zeros_like(pred)
    d_radius[:, 2] = k * d_r
    col = np.zeros_like(pred)  # ∂ĉ/∂ρ(z)
    col[:, 2] = k
    if gain is not None and sigma_m is not None:
        short, d_short = bound_shortfall(np.maximum(radius_m - rho, 0.0), sigma_m)
        pred -= gain * short[:, None]
        # a = R − ρ: ∂a/∂ρ = −1, ∂a/∂R = 1
        col += gain * d_short[:, None]
        d_radius[:, 2] = 0.0
        d_radius += col * d_r[:, None] - gain * d_short[:, None]
    if with_m:
        m[:, 0, 0] = k
        m[:, 1, 1] = k
        m[:, :, 2] = col * d_z[:, None]
    return pred, m, d_radius, base
