"""Joint calibration: one covariance-weighted solve over every sensor and ball position.

Unknowns: each non-reference sensor's ``ref_from_sensor``; the ball centre (reference
frame) at every knot of a piecewise-linear ball track; optionally the ball radius, each
depth sensor's range scale and each sensor's clock offset. The gauge is fixed by the
reference (identity pose, clock offset 0).

Observation model, for a detection at stamp ``t`` of sensor ``s`` with centre ``c``
(sensor frame, metres) and covariance ``Σ`` (m²)::

    τ = t − δₛ                         (true time; δₛ the sensor's clock offset)
    X = (1 − λ)·X_a + λ·X_b            (ball track between the knots bracketing τ)
    p = Rₛᵀ (X − tₛ)                   (true ball centre, sensor frame)
    camera:  ĉ = p / ρ                  (ρ = true radius / radius the detector assumed:
                                          a size-based range scales with the radius)
    depth:   ĉ = u · (kₛ (‖p‖ − ρ r₀) + r₀ − η (kₛρ − 1) r₀),  u = p / ‖p‖
                                         (surface range scaled by kₛ, plus the assumed
                                          radius r₀ the sphere fit adds back, less the
                                          pull η of a sphere of radius r₀ fitted to a
                                          cap of radius kₛρr₀: DEPTH_CAP_GAIN)
    residual = σₛ⁻¹ · Σ^(−1/2) (ĉ − c)

``σₛ`` is each sensor's noise scale (variance components, estimated from the
residuals, so a detector whose covariances are optimistic or pessimistic by a
constant factor is re-weighted). A robust loss (Huber or Cauchy on each
observation's Mahalanobis norm, by iteratively reweighted least squares) replaces
hard outlier removal; only gross outliers (relative error above ``gross_outlier_rel``
at the initial poses) are dropped beforehand.

Solver: Levenberg–Marquardt on the sparse normal equations (analytic Jacobian,
block-sparse in poses × knots), factorised with SuperLU. Uncertainty: the inverse
of the final Gauss–Newton matrix (pose blocks by solving against their columns),
which includes the noise scales, with each sensor's information divided by the
integrated autocorrelation time of its residuals. Pure numpy/scipy: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.joint_scan import ScanRows, scan_observations, scan_predict
from ballcal.calibrate.tracks import CentreTrack, associate_points, estimate_time_offset, shifted
from ballcal.calibrate.transforms import homogeneous, invert, rpy_angles

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

JOINT_LOSSES = ("huber", "cauchy", "linear")
CHI2_3_MEDIAN = 2.365973884375338
"""Median of the χ² distribution with 3 degrees of freedom."""
COV_FLOOR_M2 = (1e-5) ** 2
"""Smallest variance (0.01 mm)² of a covariance's eigenvalues: keeps a degenerate one
invertible."""
COV_MAX_CONDITION = 1e6
"""A covariance's eigenvalues are floored at its largest / this (σ ratio 1000)."""
TRACK_PRIOR_PER_M = 1e-3
"""Weight (1/m) of a weak prior tying consecutive ball knots: it only keeps a knot that no
detection constrains (a clock update moved its detections off it) from making the
normal equations singular; its pull on a constrained knot is ~1e-10 of a detection's."""
MIN_SPREAD_SIGMAS = 3.0
"""A sensor whose ball positions spread (largest principal std) less than this many times
its detections' own noise (the median of each covariance's largest σ) is refused: the
motion is indistinguishable from noise, so there is nothing to estimate a pose from."""
MIN_CONDITIONING = 1e-3
"""... or whose positions are this close to a line (σ2/σ1, as SPW's refusal)."""
MAX_ERROR_T_M = 0.02
MAX_ERROR_ROT_DEG = 0.5
RELIABLE_SIGMAS = 3.0
"""A pose whose error may exceed 20 mm or 0.5° at ``RELIABLE_SIGMAS`` σ of the solve's
covariance is ``unreliable``: kept in the result, marked so in every output, and warned
about with the reason. (At 1σ the covariance of a short track is too optimistic to
bound the error; at 3σ no pose over 135 short-track cases was off by more, unmarked.)"""
MIN_NOISE_SCALE = 1e-3
SOKAL_C = 5.0
LAG_DIV = 4
OFFSET_SCANS = 2
"""Clock grid searches (each followed by a fresh start) before the solve proper."""
"""Variance components never rate a sensor more than 1000x better than its covariances."""
ISOTROPIC_SIGMA_M = 0.01
DEPTH_CAP_FRACTION = 0.85
"""ballcal's depth detector fits its sphere of the assumed radius r₀ to the depth pixels
within this fraction of the ball's image radius (``detect.centre.depth_fit``)."""


def cap_gain(fraction: float) -> float:
    """η of :data:`DEPTH_CAP_GAIN` for a sphere fitted to the depth pixels within
    ``fraction`` (0–1] of the ball's image radius: 2(1 − √(1 − a²))/a² − 1."""
    a2 = min(max(fraction, 1e-6), 1.0) ** 2
    return 2.0 * (1.0 - math.sqrt(1.0 - a2)) / a2 - 1.0


DEPTH_CAP_GAIN = cap_gain(DEPTH_CAP_FRACTION)
"""η = 0.31: a sphere of radius r₀ fitted (range along each ray) to the cap of a sphere
whose measured radius is R ≠ r₀ (true radius ρr₀, depth read k× long: R = kρr₀) matches
the cap's mean depth, not its nearest point, so its centre lies η(R − r₀) nearer than the
nearest point + r₀. With the pixels uniform over the disc of fraction a of the image
radius (sin θ = s, s² uniform on [0, a²]), the cap's depth at s is R(1 − √(1 − s²)) and
η = E[1/√(1 − s²)] − 1 = 2(1 − √(1 − a²))/a² − 1. On the simulator (``radius_scale=1.025``
and ``depth_scale.depth=1.03``, lab4, 10 seeds) the detected centres sit 0.26–0.38 of
R − r₀ nearer than the nearest point + r₀."""
"""Per-axis σ assumed for a track without covariances (its noise scale is then estimated)."""


@dataclass(frozen=True)
class JointOptions:
    """Options of :func:`joint_solve` (every default is the documented one).

    ``estimate_radius``: estimate the ball radius (needs a depth sensor whose range
    scale is fixed, i.e. not estimated, to be identifiable). ``radius_m``: the true
    radius when known and different from the one the detector assumed (None = the
    detector's). ``estimate_depth_scale``: one range scale per depth sensor.
    ``estimate_range_scale``: one range scale per non-reference camera (a size-based range
    that reads a few 0.1 % long; library only: on the simulator it did not help).
    ``estimate_time_offsets``: one clock offset per non-reference sensor (initialised
    from the moving ball against a neighbour in the sensor graph).
    ``loss``/``loss_scale``: robust loss on each observation's Mahalanobis norm, in
    units of that sensor's noise scale. ``variance_components``: estimate each
    sensor's noise scale from its residuals. ``gross_outlier_rel``: before the solve,
    drop detections farther than this fraction of their range from the initial ball
    track (None: keep all). ``merge_ns``: stamps closer than this share one ball knot.
    ``max_gap_ns``: longest knot interval a detection is interpolated over.
    ``depth_cap_gain``: η of the depth model (see :data:`DEPTH_CAP_GAIN`; 0 for a depth
    detector whose centre is the visible surface's nearest point plus the assumed radius);
    ``depth_cap_gains``: per sensor, instead (an RGB-D sensor's depth part is fitted on a
    narrower disc: :func:`cap_gain` of its fraction).

    Bias budget (the uncertainty only; never the estimate). Detections carry errors that
    are the same for a whole recording: a range that reads a little long, a centre pulled
    a fraction of a pixel one way by the shading. No residual shows them (a constant
    bearing error is indistinguishable from a rotated sensor), so the reported covariance
    adds their effect as consider parameters (Schmidt): per sensor, a range scale of 1σ
    ``range_bias_sigma`` (cameras; ``depth_range_bias_sigma`` for depth sensors and
    LiDARs; left out where the scale is estimated) and a bearing error of 1σ
    ``bearing_bias_sigma_px`` pixels about each image axis (needs ``focal_px``), propagated
    through the solve's own sensitivity. Defaults: the per-recording biases of ballcal's
    detector on the simulator (``docs/calibration.md``, "Honest uncertainty"); 0 turns a
    term off.
    """

    estimate_radius: bool = False
    radius_m: float | None = None
    estimate_depth_scale: bool = False
    estimate_range_scale: bool = False
    estimate_time_offsets: bool = False
    max_time_offset_ns: int = 100_000_000
    loss: str = "huber"
    loss_scale: float = 3.0
    variance_components: bool = True
    gross_outlier_rel: float | None = 0.05
    merge_ns: int = 5_000_000
    max_gap_ns: int = 100_000_000
    max_iterations: int = 60
    max_rounds: int = 8
    depth_cap_gain: float = DEPTH_CAP_GAIN
    depth_cap_gains: Mapping[str, float] = field(default_factory=dict)
    range_bias_sigma: float = 7e-4
    depth_range_bias_sigma: float = 3e-4
    bearing_bias_sigma_px: float = 0.03

    def __post_init__(self) -> None:
        if self.loss not in JOINT_LOSSES:
            raise CalibrationError(
                f"unknown joint loss {self.loss!r}: expected one of {', '.join(JOINT_LOSSES)}"
            )
        if not (math.isfinite(self.loss_scale) and self.loss_scale > 0):
            raise CalibrationError(f"joint loss_scale must be > 0, got {self.loss_scale}")
        if self.radius_m is not None and not (
            math.isfinite(self.radius_m) and 0.001 <= self.radius_m <= 5.0
        ):
            raise CalibrationError(
                f"ball radius {self.radius_m} m out of range (expected 0.001-5 m)"
            )
        if self.merge_ns < 0 or self.max_gap_ns <= 0:
            raise CalibrationError("joint merge_ns must be >= 0 and max_gap_ns > 0")
        if self.max_iterations < 1 or self.max_rounds < 1:
            raise CalibrationError("joint max_iterations and max_rounds must be >= 1")
        for gain in (self.depth_cap_gain, *self.depth_cap_gains.values()):
            if not (math.isfinite(gain) and 0.0 <= gain <= 1.0):
                raise CalibrationError(f"joint depth_cap_gain must be in [0, 1], got {gain}")
        for name in ("range_bias_sigma", "depth_range_bias_sigma", "bearing_bias_sigma_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise CalibrationError(f"joint {name} must be in [0, 1], got {v}")


@dataclass(frozen=True, eq=False)
class JointSensor:
    """One sensor's result of the joint solve.

    ``ref_from_sensor``: (4, 4). ``covariance``: (6, 6) over ``[t_x, t_y, t_z]`` (m, reference
    frame) and a rotation vector (rad, about the reference frame's axes) of the error
    ``T_est · T_true⁻¹``; zero for the reference. ``t_sigma_mm``/``rpy_sigma_deg``: 1σ of
    ``t_m`` and of ``rpy_deg`` [roll, pitch, yaw]. Residuals over the detections kept
    (not gross outliers): ``rms_mm`` (3D), ``lateral_rms_mm`` (across the line of sight),
    ``range_rms_mm`` (along it), ``bearing_rms_px`` (cameras, when the focal length was
    given). ``noise_scale``: σₛ (1 = the detector's covariances are right).
    ``implied_time_offset_ms``/``..._sigma_ms``: the clock offset the residuals point to
    when offsets were not estimated (diagnostic).
    """

    sensor: str
    ref_from_sensor: Array
    covariance: Array
    t_sigma_mm: tuple[float, float, float]
    rpy_sigma_deg: tuple[float, float, float]
    is_depth: bool
    n_detections: int
    n_used: int
    n_gross: int
    n_downweighted: int
    rms_mm: float
    lateral_rms_mm: float
    range_rms_mm: float
    bearing_rms_px: float | None
    whitened_rms: float
    noise_scale: float
    depth_scale: float | None = None
    depth_scale_sigma: float | None = None
    time_offset_ns: int | None = None
    time_offset_sigma_ns: float | None = None
    implied_time_offset_ms: float | None = None
    implied_time_offset_sigma_ms: float | None = None
    weakest_link: tuple[str, str, int] | None = None
    """The weakest pair on the sensor's chain to the reference through the maximum spanning
    tree of the co-visibility graph (the chain whose weakest pair is strongest): (sensor,
    sensor, ball samples they share). None for the reference."""
    unreliable: str | None = None
    """Why the pose is not to be trusted (3σ of its covariance exceeds 20 mm or 0.5°, see
    ``RELIABLE_SIGMAS``), in words; None for a well-determined pose and the reference."""


def weakest_links(
    counts: npt.NDArray[np.int64], names: Sequence[str], parent: Mapping[int, int]
) -> dict[str, tuple[str, str, int]]:
    """Per non-reference sensor, the pair with the fewest shared samples on its chain to
    ``names[0]`` along ``parent`` (a maximum spanning tree: no other chain has a stronger
    weakest pair)."""
    out: dict[str, tuple[str, str, int]] = {}
    for i in range(1, len(names)):
        if i not in parent:
            continue
        best: tuple[str, str, int] | None = None
        c = i
        while c != 0:
            q = parent[c]
            n = int(counts[c, q])
            if best is None or n < best[2]:
                best = (names[q], names[c], n)
            c = q
        if best is not None:
            out[names[i]] = best
    return out


@dataclass(frozen=True)
class PairConsistency:
    """Direct SPW of one sensor pair against the joint result.

    ``d_rot_deg``/``d_t_mm``: rotation angle and translation norm of
    ``spw⁻¹ · joint`` (parent_from_child); ``sigma_rot_deg``/``sigma_t_mm``: their
    expected size from the SPW fit's residuals over its effective sample size
    (``n_common`` divided by the residuals' autocorrelation time; the joint result's own
    uncertainty is far smaller); ``ratio``: the larger of d/σ over rotation and
    translation.
    """

    parent: str
    child: str
    n_effective: int
    d_rot_deg: float
    d_t_mm: float
    sigma_rot_deg: float
    sigma_t_mm: float

    @property
    def ratio(self) -> float:
        """max(d_rot/σ_rot, d_t/σ_t)."""
        r = self.d_rot_deg / max(self.sigma_rot_deg, 1e-12)
        t = self.d_t_mm / max(self.sigma_t_mm, 1e-12)
        return max(r, t)


@dataclass(frozen=True, eq=False)
class JointResult:
    """Result of :func:`joint_solve`.

    ``sensors``: every sensor but the reference. ``radius_m``: the ball radius used
    (estimated when ``radius_estimated``; ``radius_sigma_m`` then its 1σ; None when the
    detector's radius was not given). ``detector_radius_m``: the radius the detector
    assumed. ``knot_stamps_ns``/
    ``ball_ref_m``: the ball track (reference frame). ``consistency``: direct pairs
    vs the joint result, worst first. ``warnings``: one line each, naming the sensor.
    """

    reference: str
    sensors: dict[str, JointSensor]
    radius_m: float | None
    radius_sigma_m: float | None
    radius_estimated: bool
    detector_radius_m: float | None
    knot_stamps_ns: npt.NDArray[np.int64]
    ball_ref_m: Array
    iterations: int
    rounds: int
    cost: float
    consistency: list[PairConsistency] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- small maths


def _skew(v: Array) -> Array:
    """(N, 3) → (N, 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[0])
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], axis=-1),
            np.stack([v[:, 2], z, -v[:, 0]], axis=-1),
            np.stack([-v[:, 1], v[:, 0], z], axis=-1),
        ],
        axis=1,
    )


def _exp_so3(w: Array) -> Array:
    """(N, 3) rotation vectors → (N, 3, 3) rotation matrices."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_rotvec(w).as_matrix(), dtype=np.float64).reshape(-1, 3, 3)


def _log_so3(r: Array) -> Array:
    """(3, 3) rotation → (3,) rotation vector."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(r).as_rotvec(), dtype=np.float64)


def _whiteners(cov: Array) -> Array:
    """(N, 3, 3) covariances (m²) → (N, 3, 3) W with Wᵀ W = Σ⁻¹ (W = L⁻¹, Σ = L Lᵀ)."""
    c = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
    w, v = np.linalg.eigh(c)
    w = np.maximum(w, np.maximum(COV_FLOOR_M2, w[:, -1:] / COV_MAX_CONDITION))
    # symmetric inverse square root: W = V diag(1/√λ) Vᵀ
    return np.asarray(np.einsum("nij,nj,nkj->nik", v, 1.0 / np.sqrt(w), v), dtype=np.float64)


# --------------------------------------------------------------------------- knots


@dataclass(frozen=True, eq=False)
class _Obs:
    """All detections, concatenated: sensor index, stamp, centre, whitener."""

    sensor: IntArray
    stamp_ns: npt.NDArray[np.int64]
    centre_m: Array
    whitener: Array
    is_depth: npt.NDArray[np.bool_]
    cap_gain: Array  # (N,) η of the depth model (0 for cameras and LiDARs)
    scan: ScanRows | None = None
    """2D LiDAR rows: centre (x, y, ρ) of the cut circle (``calibrate.joint_scan``)."""


def _cluster_knots(
    tau_ns: npt.NDArray[np.int64], sensor: IntArray, merge_ns: int, max_gap_ns: int
) -> npt.NDArray[np.int64]:
    """Knot times (ns) of the ball track from all detections' true times.

    Sensors are visited reference first, then by number of detections. A detection
    becomes a knot unless it lies within ``merge_ns`` of a knot already placed, or
    between two placed knots at most 1.5 periods of the densest sensor apart (then it
    is interpolated between them). So the knots are the reference's detections (or the
    densest sensor's), and another sensor adds knots only where those do not cover the
    ball (a gap, or a stretch only it sees): every detection of a sensor at another
    rate or phase (free-running cameras) is interpolated on a track the others
    constrain too.
    """
    n_s = int(sensor.max()) + 1 if sensor.size else 0
    counts = np.bincount(sensor, minlength=n_s)
    order = [0, *sorted(range(1, n_s), key=lambda i: (-int(counts[i]), i))]
    dense = int(np.argmax(counts)) if n_s else 0
    t_dense = np.sort(tau_ns[sensor == dense])
    base_period = float(np.median(np.diff(t_dense))) if t_dense.size >= 2 else float(max_gap_ns)
    bridge = min(1.5 * base_period, float(max_gap_ns))
    knots = np.zeros(0, dtype=np.int64)
    for i in order:
        t_i = np.sort(tau_ns[sensor == i])
        if knots.size == 0:
            knots = np.unique(t_i)
            continue
        j = np.searchsorted(knots, t_i)
        lo = knots[np.clip(j - 1, 0, knots.size - 1)]
        hi = knots[np.clip(j, 0, knots.size - 1)]
        near = (np.abs(t_i - lo) <= merge_ns) | (np.abs(hi - t_i) <= merge_ns)
        inside = (j > 0) & (j < knots.size) & ((hi - lo) <= bridge)
        new = t_i[~near & ~inside]
        if new.size:
            # new knots closer than merge_ns to each other: keep the first of each run
            keep = np.ones(new.size, dtype=bool)
            keep[1:] = np.diff(new) > merge_ns
            knots = np.union1d(knots, new[keep])
    return np.asarray(knots, dtype=np.int64)


def _interp_weight(
    tau: Array, knots: npt.NDArray[Any], ka: IntArray, kb: IntArray
) -> tuple[Array, Array, npt.NDArray[np.bool_]]:
    """(λ, knot interval, interval > 0): X(τ) = (1 − λ) X_a + λ X_b; λ = 0 on one knot."""
    k = knots.astype(np.float64)
    span = k[kb] - k[ka]
    has = span > 0
    lam = np.where(has, (tau - k[ka]) / np.where(has, span, 1.0), 0.0)
    return np.asarray(lam, dtype=np.float64), span, has


def _bracket(
    tau_ns: npt.NDArray[np.float64], knots_ns: npt.NDArray[np.int64], merge_ns: int, max_gap_ns: int
) -> tuple[IntArray, IntArray, npt.NDArray[np.bool_]]:
    """(ka, kb, valid): the knots bracketing each time; ka == kb where it sits on one knot."""
    k = knots_ns.astype(np.float64)
    hi = np.searchsorted(k, tau_ns, side="right")
    n = k.size
    lo = np.clip(hi - 1, 0, n - 1)
    hi_c = np.clip(hi, 0, n - 1)
    inside = (hi > 0) & (hi < n) & ((k[hi_c] - k[lo]) <= max_gap_ns)
    ka = lo.copy()
    kb = np.where(inside, hi_c, lo)
    valid = inside.copy()
    # outside a bracket: snap to the nearest knot when close enough
    near_lo = np.abs(tau_ns - k[lo]) <= merge_ns
    near_hi = np.abs(tau_ns - k[hi_c]) <= merge_ns
    snap_lo = ~inside & near_lo
    snap_hi = ~inside & ~near_lo & near_hi
    kb = np.where(snap_lo, lo, kb)
    ka = np.where(snap_hi, hi_c, ka)
    kb = np.where(snap_hi, hi_c, kb)
    valid |= snap_lo | snap_hi
    return ka.astype(np.intp), kb.astype(np.intp), valid


# --------------------------------------------------------------------------- initialisation


def covisibility_counts(
    tracks: Mapping[str, CentreTrack],
    names: Sequence[str],
    tolerance_ns: int,
    max_gap_ns: int = 100_000_000,
) -> npt.NDArray[np.int64]:
    """(S, S) number of samples each pair of tracks shares (interpolated association,
    over gaps of at most ``max_gap_ns``)."""
    n = len(names)
    out = np.zeros((n, n), dtype=np.int64)
    for i in range(n):
        for j in range(i + 1, n):
            assoc = associate_points(
                tracks[names[i]],
                tracks[names[j]],
                tolerance_ns=tolerance_ns,
                mode="interpolate",
                max_gap_ns=max_gap_ns,
            )
            out[i, j] = out[j, i] = len(assoc)
    return out


def spanning_tree(
    counts: npt.NDArray[np.int64], names: Sequence[str], min_common: int = 6
) -> dict[int, int]:
    """Maximum spanning tree of the sensor graph from node 0: child index → parent index.

    Edges are pairs with at least ``min_common`` shared samples, weighted by the
    count (Prim). Raises :class:`CalibrationError` naming the sensors that no chain
    of such pairs connects to ``names[0]``.
    """
    n = len(names)
    parent: dict[int, int] = {}
    inside = {0}
    while len(inside) < n:
        best: tuple[int, int, int] | None = None
        for i in inside:
            for j in range(n):
                if j in inside or counts[i, j] < min_common:
                    continue
                cand = (int(counts[i, j]), -j, i)
                if best is None or cand > best:
                    best = cand
        if best is None:
            missing = [names[j] for j in range(n) if j not in inside]
            raise CalibrationError(
                f"{', '.join(missing)}: not connected to {names[0]} through sensors that see "
                f"the ball together (>= {min_common} shared samples per pair); record the ball "
                "where these sensors overlap the others",
                sensors=tuple(missing),
            )
        _, neg_j, i = best
        parent[-neg_j] = i
        inside.add(-neg_j)
    return parent


def _tree_order(parent: Mapping[int, int]) -> list[int]:
    """Children in an order where every parent comes first (BFS from node 0)."""
    order: list[int] = []
    frontier = [0]
    while frontier:
        nxt = []
        for p in frontier:
            kids = sorted(c for c, q in parent.items() if q == p)
            order.extend(kids)
            nxt.extend(kids)
        frontier = nxt
    return order


def chain_initial_poses(
    tracks: Mapping[str, CentreTrack],
    names: Sequence[str],
    parent: Mapping[int, int],
    tolerance_ns: int,
    known: Mapping[str, Array] | None = None,
    max_gap_ns: int = 100_000_000,
) -> dict[str, Array]:
    """``ref_from_sensor`` for every node, chaining SPW (with Chauvenet) along the tree.

    ``known`` poses (e.g. from MPW) are used as they are.
    """
    from ballcal.calibrate.spw import spw_chauvenet

    out: dict[str, Array] = {names[0]: np.eye(4)}
    for c in _tree_order(parent):
        name = names[c]
        if known is not None and name in known:
            out[name] = np.asarray(known[name], dtype=np.float64)
            continue
        p = parent[c]
        assoc = associate_points(
            tracks[names[p]],
            tracks[name],
            tolerance_ns=tolerance_ns,
            mode="interpolate",
            max_gap_ns=max_gap_ns,
        )
        fit = spw_chauvenet(
            assoc.points_a_m,
            assoc.points_b_m,
            min_conditioning=0.0,
            gross_threshold_rel=0.05,
            label=f"joint init {name} -> {names[p]}",
        )
        out[name] = out[names[p]] @ fit.fit.a_from_b
    return out


# --------------------------------------------------------------------------- the model


@dataclass
class _State:
    knots_m: Array  # (K, 3) ball centres, reference frame
    rot: Array  # (S, 3, 3) ref_from_sensor rotations
    trans: Array  # (S, 3) ref_from_sensor translations, m
    rho: float  # true radius / detector radius
    kscale: Array  # (S,) range scale: measured / true range (depth or camera)
    delta_s: Array  # (S,) extra clock offset (s) on top of the initial one

    def copy(self) -> _State:
        return _State(
            self.knots_m.copy(),
            self.rot.copy(),
            self.trans.copy(),
            self.rho,
            self.kscale.copy(),
            self.delta_s.copy(),
        )


@dataclass(frozen=True)
class _Layout:
    """Column layout of the parameter vector."""

    n_knots: int
    pose_sensors: tuple[int, ...]  # sensor indices with a free pose
    scale_sensors: tuple[int, ...]
    offset_sensors: tuple[int, ...]
    radius: bool

    @property
    def pose0(self) -> int:
        return 3 * self.n_knots

    @property
    def scale0(self) -> int:
        return self.pose0 + 6 * len(self.pose_sensors)

    @property
    def offset0(self) -> int:
        return self.scale0 + len(self.scale_sensors)

    @property
    def radius_col(self) -> int:
        return self.offset0 + len(self.offset_sensors)

    @property
    def n(self) -> int:
        return self.radius_col + (1 if self.radius else 0)


@dataclass(frozen=True, eq=False)
class _Eval:
    r: Array  # (3N [+ 3(K-1) track prior],) whitened, weighted residuals
    e_m: Array  # (N, 3) prediction − measurement, sensor frame (m)
    maha: Array  # (N,) ‖W e‖ (unscaled by σₛ, unweighted)
    jac: Any  # scipy.sparse csr (3N, n), or None without the Jacobian


def _measure(
    p: Array,
    is_depth: npt.NDArray[np.bool_],
    k: Array,
    rho: float,
    r0_m: float,
    with_m: bool,
    cap_gain: Array | float = 0.0,
    scan: ScanRows | None = None,
) -> tuple[Array, Array, Array, Array]:
    """The observation model: (N, 3) true centres ``p`` (sensor frame, m) → (predicted
    detections (N, 3), their Jacobian ∂ĉ/∂p (N, 3, 3) (zeros without ``with_m``), ranges
    ‖p‖ (N,), unit directions (N, 3)).

    Camera: ĉ = k p / ρ (a size-based range scales with the assumed radius, and reads k
    long); depth: ĉ = u (k (‖p‖ − ρ r₀) + r₀ − η (kρ − 1) r₀), η = ``cap_gain``
    (:data:`DEPTH_CAP_GAIN`); 2D LiDAR (``scan`` rows): the cut circle
    ĉ = k (p_x, p_y, √((ρ r₀)² − p_z²)) − g m (:func:`calibrate.joint_scan.scan_predict`).
    """
    n = np.linalg.norm(p, axis=1)
    u = p / np.maximum(n, 1e-9)[:, None]
    g = k * (n - rho * r0_m) + r0_m - cap_gain * (k * rho - 1.0) * r0_m
    pred = np.where(is_depth[:, None], u * g[:, None], (k / rho)[:, None] * p)
    sc = scan.mask if scan is not None and scan.mask.any() else None
    if not with_m:
        if scan is not None and sc is not None:
            pred[sc] = scan_predict(
                p[sc], k[sc], rho * r0_m, False, scan.gain[sc], scan.sigma_m[sc]
            )[0]
        return pred, np.zeros((p.shape[0], 3, 3)), n, u
    eye = np.eye(3)
    uu = np.einsum("ni,nj->nij", u, u)
    m_dep = (g / np.maximum(n, 1e-9))[:, None, None] * (eye - uu) + k[:, None, None] * uu
    m_cam = (k / rho)[:, None, None] * eye
    m = np.where(is_depth[:, None, None], m_dep, m_cam)
    if scan is not None and sc is not None:
        pred[sc], m[sc], _, _ = scan_predict(
            p[sc], k[sc], rho * r0_m, True, scan.gain[sc], scan.sigma_m[sc]
        )
    return pred, m, n, u


def _evaluate(
    st: _State,
    obs: _Obs,
    tau0_s: Array,
    knot_s: Array,
    ka: IntArray,
    kb: IntArray,
    row_scale: Array,
    r0_m: float,
    lay: _Layout,
    with_jac: bool,
    all_offset_cols: bool = False,
    prior: bool = True,
) -> tuple[_Eval, Array | None]:
    """Residuals (and the sparse Jacobian) at ``st``.

    ``row_scale``: (N,) √(robust weight)/σₛ per detection. Returns the evaluation and,
    when ``all_offset_cols``, the (3N, S) dense Jacobian columns of every sensor's clock
    offset (for the implied-offset diagnostic).
    """
    s = obs.sensor
    tau = tau0_s - st.delta_s[s]
    lam, span, has = _interp_weight(tau, knot_s, ka, kb)
    xa, xb = st.knots_m[ka], st.knots_m[kb]
    x = xa + lam[:, None] * (xb - xa)
    vel = np.where(has[:, None], (xb - xa) / np.where(has, span, 1.0)[:, None], 0.0)
    rs = st.rot[s]
    d = x - st.trans[s]
    p = np.einsum("nji,nj->ni", rs, d)
    dep = obs.is_depth
    k = st.kscale[s]
    eta = obs.cap_gain
    pred, m, n, u = _measure(p, dep, k, st.rho, r0_m, with_jac or all_offset_cols, eta, obs.scan)
    e = pred - obs.centre_m
    we = np.einsum("nij,nj->ni", obs.whitener, e)
    maha = np.linalg.norm(we, axis=1)
    r = (we * row_scale[:, None]).ravel()
    nk = st.knots_m.shape[0]
    if prior and nk > 1:
        r = np.concatenate([r, TRACK_PRIOR_PER_M * (st.knots_m[:-1] - st.knots_m[1:]).ravel()])
    if not with_jac and not all_offset_cols:
        return _Eval(r, e, maha, None), None
    a = row_scale[:, None, None] * np.einsum("nij,njk->nik", obs.whitener, m)
    art = np.einsum("nij,nkj->nik", a, rs)  # A Rᵀ
    off_cols = None
    if all_offset_cols:
        dr_dd = -np.einsum("nij,nj->ni", art, vel)  # (N, 3)
        off_cols = np.zeros((r.size, st.rot.shape[0]))
        rows = np.arange(3 * s.size)
        off_cols[rows, np.repeat(s, 3)] = dr_dd.ravel()
    if not with_jac:
        return _Eval(r, e, maha, None), off_cols
    import scipy.sparse as sp

    nobs = s.size
    rows3 = (3 * np.arange(nobs))[:, None] + np.arange(3)[None, :]  # (N, 3)
    blocks_r: list[npt.NDArray[Any]] = []
    blocks_c: list[npt.NDArray[Any]] = []
    blocks_v: list[npt.NDArray[Any]] = []

    def add(block: Array, cols: npt.NDArray[np.intp], mask: npt.NDArray[np.bool_]) -> None:
        """(N, 3, q) block at columns (N, q) for the rows where ``mask``."""
        q = block.shape[2]
        rr = np.broadcast_to(rows3[:, :, None], (nobs, 3, q))[mask]
        cc = np.broadcast_to(cols[:, None, :], (nobs, 3, q))[mask]
        blocks_r.append(rr.ravel())
        blocks_c.append(cc.ravel())
        blocks_v.append(block[mask].ravel())

    allm = np.ones(nobs, dtype=bool)
    kcols = np.arange(3)[None, :]
    add(art * (1.0 - lam)[:, None, None], 3 * ka[:, None] + kcols, allm)
    add(art * lam[:, None, None], 3 * kb[:, None] + kcols, has)
    pose_index = np.full(st.rot.shape[0], -1, dtype=np.intp)
    for i, si in enumerate(lay.pose_sensors):
        pose_index[si] = lay.pose0 + 6 * i
    pm = pose_index[s] >= 0
    pc = pose_index[s][:, None] + np.arange(6)[None, :]
    jt = -art
    jw = np.einsum("nij,njk->nik", a, _skew(p))
    add(np.concatenate([jt, jw], axis=2), pc, pm)
    if lay.scale_sensors:
        sc_index = np.full(st.rot.shape[0], -1, dtype=np.intp)
        for i, si in enumerate(lay.scale_sensors):
            sc_index[si] = lay.scale0 + i
        mm = sc_index[s] >= 0
        dk_dep = u * (n - st.rho * r0_m * (1.0 + eta))[:, None]
        dk = np.einsum("nij,nj->ni", obs.whitener, np.where(dep[:, None], dk_dep, p / st.rho))
        dk *= row_scale[:, None]
        add(dk[:, :, None], sc_index[s][:, None], mm)
    if lay.offset_sensors:
        of_index = np.full(st.rot.shape[0], -1, dtype=np.intp)
        for i, si in enumerate(lay.offset_sensors):
            of_index[si] = lay.offset0 + i
        mo = of_index[s] >= 0
        dd = -np.einsum("nij,nj->ni", art, vel)
        add(dd[:, :, None], of_index[s][:, None], mo)
    if lay.radius:
        dh = np.where(
            dep[:, None], -(k * r0_m * (1.0 + eta))[:, None] * u, -(k / st.rho**2)[:, None] * p
        )
        if obs.scan is not None and obs.scan.mask.any():  # 2D LiDAR: the cut circle's ρ
            sc, g_s, s_s = obs.scan.mask, obs.scan.gain, obs.scan.sigma_m
            dh[sc] = r0_m * scan_predict(p[sc], k[sc], st.rho * r0_m, False, g_s[sc], s_s[sc])[2]
        dr = row_scale[:, None] * np.einsum("nij,nj->ni", obs.whitener, dh)
        add(dr[:, :, None], np.full((nobs, 1), lay.radius_col, dtype=np.intp), allm)
    n_rows = 3 * nobs
    if prior and nk > 1:
        rows_p = n_rows + np.arange(3 * (nk - 1))
        cols_p = np.arange(3 * (nk - 1))
        blocks_r += [rows_p, rows_p]
        blocks_c += [cols_p, cols_p + 3]
        blocks_v += [
            np.full(rows_p.size, TRACK_PRIOR_PER_M),
            np.full(rows_p.size, -TRACK_PRIOR_PER_M),
        ]
        n_rows += 3 * (nk - 1)
    jac = sp.csr_matrix(
        (np.concatenate(blocks_v), (np.concatenate(blocks_r), np.concatenate(blocks_c))),
        shape=(n_rows, lay.n),
    )
    return _Eval(r, e, maha, jac), off_cols


def _apply_step(st: _State, dx: Array, lay: _Layout) -> _State:
    out = st.copy()
    out.knots_m = st.knots_m + dx[: lay.pose0].reshape(-1, 3)
    if lay.pose_sensors:
        pv = dx[lay.pose0 : lay.scale0].reshape(-1, 6)
        idx = np.asarray(lay.pose_sensors)
        out.trans[idx] = st.trans[idx] + pv[:, :3]
        out.rot[idx] = np.einsum("nij,njk->nik", st.rot[idx], _exp_so3(pv[:, 3:]))
    for i, si in enumerate(lay.scale_sensors):
        out.kscale[si] = st.kscale[si] + dx[lay.scale0 + i]
    for i, si in enumerate(lay.offset_sensors):
        out.delta_s[si] = st.delta_s[si] + dx[lay.offset0 + i]
    if lay.radius:
        out.rho = st.rho + float(dx[lay.radius_col])
    return out


def _spd_lu(a: Any) -> Any:
    """SuperLU of the normal equations (symmetric positive definite) with diagonal pivots
    in the natural order: knots first (block-tridiagonal, no fill), then the few pose and
    global columns (the dense border). 0.08 s at 16 sensors x 2,000 instants, against
    ~2 s for partial pivoting and 1.9 s for a minimum-degree ordering."""
    import scipy.sparse.linalg as spla

    return spla.splu(
        a.tocsc(),
        permc_spec="NATURAL",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


def _levenberg_marquardt(
    st: _State,
    evaluate: Callable[[_State, bool], _Eval],
    lay: _Layout,
    max_iterations: int,
) -> tuple[_State, int]:
    """Minimise ½‖r‖² from ``st``; ``evaluate(state, with_jac)`` returns an :class:`_Eval`."""
    import scipy.sparse as sp

    ev = evaluate(st, True)
    cost = 0.5 * float(ev.r @ ev.r)
    mu = 1e-4
    it = 0
    while it < max_iterations:
        it += 1
        jac = ev.jac
        h = (jac.T @ jac).tocsc()
        g = jac.T @ ev.r
        diag = np.maximum(h.diagonal(), 1e-12)
        improved = False
        for _ in range(12):
            a = (h + sp.diags(mu * diag)).tocsc()
            try:
                dx = -_spd_lu(a).solve(g)
            except RuntimeError:
                mu *= 10.0
                continue
            trial = _apply_step(st, dx, lay)
            ev_t = evaluate(trial, False)
            cost_t = 0.5 * float(ev_t.r @ ev_t.r)
            if np.isfinite(cost_t) and cost_t <= cost:
                improved = True
                break
            mu *= 4.0
        if not improved:
            break
        rel = (cost - cost_t) / max(cost, 1e-300)
        st, cost = trial, cost_t
        mu = max(mu / 3.0, 1e-9)
        step_small = float(np.max(np.abs(dx))) < 1e-10
        ev = evaluate(st, True)
        if rel < 1e-12 or step_small:
            break
    return st, it


# --------------------------------------------------------------------------- entry point


def joint_solve(
    tracks: Mapping[str, CentreTrack],
    reference: str,
    *,
    detector_radius_m: float | None = None,
    depth_sensors: Sequence[str] = (),
    lidar_sensors: Sequence[str] = (),
    scan_sensors: Sequence[str] = (),
    initial: Mapping[str, Array] | None = None,
    initial_time_offsets_ns: Mapping[str, int] | None = None,
    focal_px: Mapping[str, float] | None = None,
    pair_fits: Mapping[tuple[str, str], tuple[Array, int, float, Array, Array]] | None = None,
    options: JointOptions | None = None,
    min_pair_points: int = 6,
    tolerance_ns: int = 5_000_000,
) -> JointResult:
    """Jointly calibrate every sensor of ``tracks`` against ``reference``.

    ``tracks``: per sensor, ball centres (metres, sensor frame) with (N, 3, 3)
    covariances (m²; isotropic 1 cm assumed where missing, then rescaled by the
    variance components). ``detector_radius_m``: the radius the detector assumed (only
    needed to estimate the radius or a depth scale, or to apply ``options.radius_m``).
    ``depth_sensors``: names of the sensors whose centres come from depth (range
    model with a depth scale). ``lidar_sensors``: names of the sensors whose centres come
    from a known-radius sphere fit on LiDAR returns: a 3D point, ĉ = p at the rig's radius
    (the range model without a depth scale, so an estimated radius shifts them along the
    line of sight as it does a depth sensor's). ``scan_sensors``: those of
    ``lidar_sensors`` that are 2D LiDARs, their tracks one hemisphere hypothesis per
    detection (the start): their residual is the cut circle's centre and radius against
    the ball track, which no side enters (:mod:`calibrate.joint_scan`; needs
    ``detector_radius_m``). ``initial``: ``ref_from_sensor`` (4, 4)
    to start from (e.g. MPW); sensors missing from it are initialised by chaining SPW along a
    maximum spanning tree of the co-visibility graph. ``initial_time_offsets_ns``:
    clock offsets already known (true time = stamp − offset). ``focal_px``: focal
    length per camera, for the residual in pixels. ``pair_fits``: direct SPW per pair
    ``(parent, child) → (parent_from_child, n_points, rms_m, centroid_child_m,
    spread_m)`` for the consistency table.

    Raises :class:`CalibrationError` when a sensor is not connected to the reference
    or the problem is degenerate.
    """
    return _joint_solve(
        tracks,
        reference,
        detector_radius_m=detector_radius_m,
        depth_sensors=depth_sensors,
        lidar_sensors=lidar_sensors,
        scan_sensors=scan_sensors,
        initial=initial,
        initial_time_offsets_ns=initial_time_offsets_ns,
        focal_px=focal_px,
        pair_fits=pair_fits,
        options=options,
        min_pair_points=min_pair_points,
        tolerance_ns=tolerance_ns,
        _scans=OFFSET_SCANS,
        _warnings=[],
    )


def _joint_solve(
    tracks: Mapping[str, CentreTrack],
    reference: str,
    *,
    detector_radius_m: float | None,
    depth_sensors: Sequence[str],
    initial: Mapping[str, Array] | None,
    lidar_sensors: Sequence[str] = (),
    scan_sensors: Sequence[str] = (),
    initial_time_offsets_ns: Mapping[str, int] | None,
    focal_px: Mapping[str, float] | None,
    pair_fits: Mapping[tuple[str, str], tuple[Array, int, float, Array, Array]] | None,
    options: JointOptions | None,
    min_pair_points: int,
    tolerance_ns: int,
    _scans: int,
    _warnings: list[str],
) -> JointResult:
    """:func:`joint_solve`; ``_scans``: clock grid searches still to do before solving."""
    opt = options or JointOptions()
    if reference not in tracks:
        raise CalibrationError(f"joint: reference sensor {reference!r} has no track")
    radius_known = detector_radius_m is not None
    if detector_radius_m is None:
        if opt.estimate_radius or opt.estimate_depth_scale or opt.radius_m is not None:
            raise CalibrationError(
                "joint: estimating the radius or a depth scale, or a given radius, needs "
                "the radius the detector assumed (detector_radius_m)"
            )
        # the radius enters only through the radius and depth-scale terms, both fixed
        detector_radius_m = 0.0
    elif not (math.isfinite(detector_radius_m) and detector_radius_m > 0):
        raise CalibrationError(f"joint: detector radius must be > 0, got {detector_radius_m}")
    names = [reference, *[n for n in tracks if n != reference]]
    empty = [n for n in names if len(tracks[n]) == 0]
    if empty:
        raise CalibrationError(f"joint: {', '.join(empty)}: no detections", sensors=tuple(empty))
    if len(names) < 2:
        raise CalibrationError("joint: calibration needs at least two sensors")
    warnings: list[str] = list(_warnings)
    n_s = len(names)
    depth_set = set(depth_sensors)
    unknown_depth = depth_set - set(names)
    if unknown_depth:
        depth_set -= unknown_depth
    # LiDARs: the range model with no scale (k stays 1); a depth sensor named as both is depth
    lidar_set = (set(lidar_sensors) & set(names)) - depth_set
    scan_set = lidar_set & set(scan_sensors)
    if scan_set and not radius_known:
        raise CalibrationError(
            f"joint: {', '.join(sorted(scan_set))}: a 2D LiDAR needs the radius the detector "
            "assumed (detector_radius_m)"
        )
    range_set = depth_set | lidar_set
    offsets0 = {n: int((initial_time_offsets_ns or {}).get(n, 0)) for n in names}
    offsets0[reference] = 0
    init_tracks = {n: shifted(tracks[n], offsets0[n]) for n in names}

    # sensor graph → initial poses (and clock offsets, when estimated)
    counts = covisibility_counts(init_tracks, names, tolerance_ns, opt.max_gap_ns)
    parent = spanning_tree(counts, names, min_common=min_pair_points)
    links = weakest_links(counts, names, parent)
    if opt.estimate_time_offsets:
        for c in _tree_order(parent):
            name = names[c]
            if initial_time_offsets_ns is not None and name in initial_time_offsets_ns:
                continue
            try:
                est = estimate_time_offset(
                    init_tracks[names[parent[c]]],
                    init_tracks[name],
                    max_offset_ns=opt.max_time_offset_ns,
                )
            except CalibrationError as exc:
                warnings.append(f"{name}: clock offset not initialised ({exc}); starting from 0")
                continue
            # a start only (the solve refines it and judges identifiability), so taken
            # even where the pairwise cost curve alone is too flat to be trusted
            offsets0[name] = est.offset_ns  # the parent's track is already corrected
            init_tracks[name] = shifted(tracks[name], offsets0[name])
    poses0 = chain_initial_poses(
        init_tracks, names, parent, tolerance_ns, known=initial, max_gap_ns=opt.max_gap_ns
    )

    # observations
    sens_l, stamp_l, cen_l, cov_l, dep_l, cap_l = [], [], [], [], [], []
    for i, name in enumerate(names):
        tr = tracks[name]
        sens_l.append(np.full(len(tr), i, dtype=np.intp))
        stamp_l.append(tr.stamps_ns)
        cen_l.append(tr.centres_m)
        if tr.covariances_m2 is None:
            cov_l.append(np.tile(np.eye(3) * ISOTROPIC_SIGMA_M**2, (len(tr), 1, 1)))
        else:
            cov_l.append(tr.covariances_m2)
        dep_l.append(np.full(len(tr), name in range_set, dtype=bool))
        gain = opt.depth_cap_gains.get(name, opt.depth_cap_gain) if name in depth_set else 0.0
        cap_l.append(np.full(len(tr), gain))
    no_cov = [n for n in names if tracks[n].covariances_m2 is None]
    if no_cov:
        warnings.append(
            f"{', '.join(no_cov)}: no per-detection covariances; isotropic weights "
            "(noise level estimated from the residuals)"
        )
    cov_all = np.concatenate(cov_l)
    obs = _Obs(
        sensor=np.concatenate(sens_l),
        stamp_ns=np.concatenate(stamp_l),
        centre_m=np.concatenate(cen_l),
        whitener=_whiteners(cov_all),
        is_depth=np.concatenate(dep_l),
        cap_gain=np.concatenate(cap_l),
    )
    off0 = np.asarray([offsets0[n] for n in names], dtype=np.int64)
    tau0_ns = obs.stamp_ns - off0[obs.sensor]
    t_origin = int(tau0_ns.min())
    knots_ns = _cluster_knots(tau0_ns, obs.sensor, opt.merge_ns, opt.max_gap_ns)
    knot_s = np.asarray((knots_ns - t_origin) * 1e-9, dtype=np.float64)
    tau0_s = np.asarray((tau0_ns - t_origin) * 1e-9, dtype=np.float64)

    # parameters and gauge
    rho0 = 1.0 if opt.radius_m is None else opt.radius_m / detector_radius_m
    depth_idx = [i for i, n in enumerate(names) if n in depth_set]
    range_idx = [i for i, n in enumerate(names) if n in range_set]
    # the reference's range scale is part of the gauge (1, the frame's metre)
    scale_sensors: list[int] = [i for i in depth_idx if i != 0] if opt.estimate_depth_scale else []
    if opt.estimate_range_scale:
        scale_sensors += [i for i in range(1, n_s) if i not in range_idx]
        scale_sensors.sort()
    radius_free = opt.estimate_radius
    if radius_free:
        if not range_idx:
            warnings.append(
                "ball radius not estimable without a depth sensor or LiDAR (with cameras alone "
                "it only scales every translation); kept "
                f"{rho0 * detector_radius_m * 1e3:.1f} mm"
            )
            radius_free = False
        elif opt.estimate_depth_scale and depth_idx and depth_idx[0] != 0 and not lidar_set:
            fixed = depth_idx[0]
            scale_sensors.remove(fixed)
            warnings.append(
                f"{names[fixed]}: depth scale held at 1 (radius and every depth scale together "
                "are not identifiable); the radius is relative to its depth"
            )
    lay = _Layout(
        n_knots=int(knots_ns.size),
        pose_sensors=tuple(range(1, n_s)),
        scale_sensors=tuple(scale_sensors),
        offset_sensors=tuple(range(1, n_s)) if opt.estimate_time_offsets else (),
        radius=radius_free,
    )
    rot0 = np.stack([poses0[n][:3, :3] for n in names])
    trans0 = np.stack([poses0[n][:3, 3] for n in names])

    # initial ball track: every detection mapped into the reference frame (its model
    # inverted at the initial radius / scale), median per nearest knot
    ka, kb, valid = _bracket(tau0_ns.astype(np.float64), knots_ns, opt.merge_ns, opt.max_gap_ns)
    n_invalid = int((~valid).sum())
    rng_m = np.linalg.norm(obs.centre_m, axis=1)
    knots0, lam0, in_ref = _initial_track(
        obs, tau0_ns, knots_ns, ka, kb, valid, rot0, trans0, rho0, detector_radius_m
    )
    x_init = knots0[ka] + lam0[:, None] * (knots0[kb] - knots0[ka])
    err_init = np.linalg.norm(in_ref - x_init, axis=1)
    gross = np.zeros(obs.sensor.size, dtype=bool)
    if opt.gross_outlier_rel is not None:
        gross = err_init > opt.gross_outlier_rel * np.maximum(rng_m, 0.1)
    usable = valid & ~gross
    for i, name in enumerate(names):
        mine = obs.sensor == i
        if int((usable & mine).sum()) < 3:
            raise CalibrationError(
                f"joint: {name}: {int((usable & mine).sum())} usable detections on the ball "
                "track (need >= 3)",
                sensors=(name,),
            )
        pts = in_ref[usable & mine]
        sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False) / math.sqrt(pts.shape[0])
        min_spread_m = MIN_SPREAD_SIGMAS * _median_noise_m(obs.whitener[usable & mine])
        if sv[0] < min_spread_m or sv[1] < MIN_CONDITIONING * sv[0]:
            what = (
                f"the ball hardly moved in its view (spread {1e3 * sv[0]:.1f} mm, need "
                f"{1e3 * min_spread_m:.1f}: {MIN_SPREAD_SIGMAS:g}x its detections' noise)"
                if sv[0] < min_spread_m
                else f"its ball positions lie on a line (σ2/σ1 = {sv[1] / sv[0]:.1e})"
            )
            raise CalibrationError(
                f"joint: {name}: {what}: its pose is not determined; move the ball through "
                "its whole view",
                sensors=(name,),
            )
        frac = float((gross & mine).sum()) / max(int(mine.sum()), 1)
        if frac > 0.25:
            warnings.append(
                f"{name}: {100 * frac:.0f} % of its detections are gross outliers at the "
                "initial poses (wrong detections, or a poor initialisation)"
            )
    if n_invalid:
        warnings.append(
            f"{n_invalid} detection(s) outside the ball track (no knot within "
            f"{opt.max_gap_ns / 1e6:g} ms) left out"
        )

    if scan_set:
        # 2D LiDARs: from here on, the cut circle (x, y, ρ) instead of a chosen side's centre
        scan_idx = [names.index(n) for n in scan_set]
        obs = _with_scan_observations(obs, cov_all, scan_idx, detector_radius_m)
    st = _State(
        knots_m=knots0,
        rot=rot0,
        trans=trans0,
        rho=rho0,
        kscale=np.ones(n_s),
        delta_s=np.zeros(n_s),
    )
    sigma_s = np.ones(n_s)
    robust_w = usable.astype(np.float64)
    total_it = 0
    rounds = 0
    sel = np.flatnonzero(usable)

    def make_eval(
        ka_: IntArray,
        kb_: IntArray,
        row_scale: Array,
        sel: IntArray = sel,
        lay: _Layout = lay,
    ) -> Callable[[_State, bool], _Eval]:
        sub = _Obs(
            obs.sensor[sel],
            obs.stamp_ns[sel],
            obs.centre_m[sel],
            obs.whitener[sel],
            obs.is_depth[sel],
            obs.cap_gain[sel],
            None if obs.scan is None else obs.scan.take(sel),
        )

        def ev(state: _State, with_jac: bool) -> _Eval:
            ka_s, kb_s = ka_[sel], kb_[sel]
            if lay.offset_sensors:
                # the knots bracketing each detection follow its clock: the track is
                # interpolated, never extrapolated, at every trial offset
                tau_ns = tau0_ns[sel].astype(np.float64) - state.delta_s[sub.sensor] * 1e9
                ka_s, kb_s, _ = _bracket(tau_ns, knots_ns, opt.merge_ns, opt.max_gap_ns)
            out, _ = _evaluate(
                state,
                sub,
                tau0_s[sel],
                knot_s,
                ka_s,
                kb_s,
                row_scale[sel],
                detector_radius_m,
                lay,
                with_jac,
            )
            return out

        return ev

    def scan_offsets() -> None:
        """Each sensor's clock offset by a grid search against the ball track of the
        others (its pose refitted at every offset): a start the solve cannot miss."""
        knots_only = _Layout(len(knots_ns), (), (), (), False)
        tau_now = tau0_ns.astype(np.float64) - st.delta_s[obs.sensor] * 1e9
        ka_n, kb_n, _ = _bracket(tau_now, knots_ns, opt.merge_ns, opt.max_gap_ns)
        step_ns = 2_000_000
        grid = np.arange(-opt.max_time_offset_ns, opt.max_time_offset_ns + 1, step_ns)
        for i in lay.offset_sensors:
            others = np.flatnonzero(usable & (obs.sensor != i))
            mine = np.flatnonzero(usable & (obs.sensor == i))
            rs = np.sqrt(robust_w) / sigma_s[obs.sensor]
            track, _ = _levenberg_marquardt(
                st.copy(), make_eval(ka_n, kb_n, rs, others, knots_only), knots_only, 10
            )
            costs = np.full(grid.size, np.inf)
            base = tau0_ns[mine].astype(np.float64)
            for g_i, off in enumerate(grid):
                costs[g_i] = _offset_cost(
                    track.knots_m,
                    knots_ns,
                    base - (st.delta_s[i] * 1e9 + off),
                    obs.centre_m[mine],
                    obs.whitener[mine],
                    bool(obs.is_depth[mine][0]) if mine.size else False,
                    float(obs.cap_gain[mine][0]) if mine.size else 0.0,
                    st.rot[i],
                    st.trans[i],
                    st.rho,
                    float(st.kscale[i]),
                    detector_radius_m,
                    opt.merge_ns,
                    opt.max_gap_ns,
                    float(sigma_s[i]),
                    scan=None if obs.scan is None else obs.scan.take(mine),
                )
            if not np.isfinite(costs).any():
                continue
            kbest = int(np.argmin(costs))
            best = float(grid[kbest])
            if 0 < kbest < grid.size - 1 and np.all(np.isfinite(costs[kbest - 1 : kbest + 2])):
                c0, c1, c2 = costs[kbest - 1 : kbest + 2]
                den = c0 - 2 * c1 + c2
                if den > 0:
                    best += 0.5 * step_ns * (c0 - c2) / den
            st.delta_s[i] += best * 1e-9

    if opt.estimate_time_offsets and _scans > 0:
        # clocks by a grid search against the others' ball track, then the whole solve
        # afresh at those clocks: the ball knots, the poses and the outlier gate were all
        # set up with the clocks wrong (knots split in two where stamps no longer merge)
        scan_offsets()
        scanned = {n: int(off0[i] + round(st.delta_s[i] * 1e9)) for i, n in enumerate(names)}
        return _joint_solve(
            tracks,
            reference,
            detector_radius_m=detector_radius_m,
            depth_sensors=depth_sensors,
            lidar_sensors=lidar_sensors,
            scan_sensors=scan_sensors,
            initial=None,
            initial_time_offsets_ns=scanned,
            focal_px=focal_px,
            pair_fits=pair_fits,
            options=opt,
            min_pair_points=min_pair_points,
            tolerance_ns=tolerance_ns,
            _scans=_scans - 1,
            _warnings=[],
        )

    for rounds in range(1, opt.max_rounds + 1):
        if opt.estimate_time_offsets:
            tau_now = tau0_ns.astype(np.float64) - st.delta_s[obs.sensor] * 1e9
            ka, kb, _ = _bracket(tau_now, knots_ns, opt.merge_ns, opt.max_gap_ns)
        row_scale = np.sqrt(robust_w) / sigma_s[obs.sensor]
        st, its = _levenberg_marquardt(st, make_eval(ka, kb, row_scale), lay, opt.max_iterations)
        total_it += its
        ev_all, _ = _evaluate(
            st,
            obs,
            tau0_s,
            knot_s,
            ka,
            kb,
            np.ones(obs.sensor.size),
            detector_radius_m,
            lay,
            False,
        )
        new_sigma = sigma_s.copy()
        if opt.variance_components:
            red = _redundancy(st, obs, tau0_s, knot_s, ka, kb, row_scale, usable, detector_radius_m)
            # Förstner: σ² = Σ r² / Σ redundancy over the detections that other sensors
            # check (a detection alone on its knot has redundancy ~0 and says nothing
            # about its noise); squared residuals winsorised at the robust-loss threshold
            for i in range(n_s):
                sel_i = usable & (obs.sensor == i) & (red > 0.3)
                if int(sel_i.sum()) < 10:
                    continue
                cap = 3.0 * (opt.loss_scale * sigma_s[i]) ** 2
                m2 = np.minimum(ev_all.maha[sel_i] ** 2, cap)
                var = float(m2.sum()) / float(red[sel_i].sum())
                new_sigma[i] = max(math.sqrt(var), MIN_NOISE_SCALE)
        z = ev_all.maha / new_sigma[obs.sensor]
        k = opt.loss_scale
        if opt.loss == "huber":
            w_new = np.where(z <= k, 1.0, k / np.maximum(z, 1e-12))
        elif opt.loss == "cauchy":
            w_new = 1.0 / (1.0 + (z / k) ** 2)
        else:
            w_new = np.ones_like(z)
        w_new = np.where(usable, w_new, 0.0)
        d_sigma = float(np.max(np.abs(new_sigma / sigma_s - 1.0)))
        d_w = float(np.max(np.abs(w_new - robust_w))) if w_new.size else 0.0
        sigma_s, robust_w = new_sigma, w_new
        if rounds > 1 and d_sigma < 0.01 and d_w < 0.02:
            break
    # final evaluation with the final weights (covariance and diagnostics)
    row_scale = np.sqrt(robust_w) / sigma_s[obs.sensor]

    def final_eval(
        state: _State, scale: Array, with_jac: bool, **kw: bool
    ) -> tuple[_Eval, Array | None]:
        """``_evaluate`` on every detection at the final knots and brackets."""
        return _evaluate(
            state, obs, tau0_s, knot_s, ka, kb, scale, detector_radius_m, lay, with_jac, **kw
        )

    ev_fin, off_cols = final_eval(st, row_scale, True, all_offset_cols=True)
    cost = 0.5 * float(ev_fin.r @ ev_fin.r)
    # uncertainty: each sensor's information divided by the integrated autocorrelation
    # time of its residuals (consecutive detections share biases: the ball moves little
    # between frames), so that N correlated detections count as N / τ independent ones
    tau_int = np.ones(n_s)
    whitened = np.einsum("nij,nj->ni", obs.whitener, ev_fin.e_m)
    for i in range(n_s):
        keep_i = np.flatnonzero(usable & (obs.sensor == i))
        keep_i = keep_i[np.argsort(tau0_ns[keep_i], kind="stable")]
        tau_int[i] = autocorrelation_time(whitened[keep_i] / sigma_s[i])
    ev_cov, _ = final_eval(st, row_scale / np.sqrt(tau_int[obs.sensor]), True)
    cov_cols = _marginal_covariance(ev_cov.jac, lay)
    bias_sigma = np.zeros((n_s, 3))  # per sensor: range scale, bearing about x and y (rad)
    for i, name in enumerate(names):
        if i not in lay.scale_sensors:
            is_dep = name in range_set  # depth sensors and LiDARs: a surface range
            bias_sigma[i, 0] = opt.depth_range_bias_sigma if is_dep else opt.range_bias_sigma
        if focal_px is not None and name in focal_px and focal_px[name] > 0:
            bias_sigma[i, 1:] = opt.bearing_bias_sigma_px / focal_px[name]
    if np.any(bias_sigma > 0):
        cov_cols = _with_bias_budget(
            cov_cols,
            ev_fin,
            bias_sigma,
            lambda k: (
                final_eval(
                    _State(st.knots_m, st.rot, st.trans, st.rho, k, st.delta_s), row_scale, False
                )[0].r
            ),
            st.kscale,
            obs,
            row_scale,
        )

    # per-sensor results
    eye4 = np.eye(4)
    sensors: dict[str, JointSensor] = {}
    c_dir = obs.centre_m / np.maximum(np.linalg.norm(obs.centre_m, axis=1), 1e-9)[:, None]
    e_along = np.einsum("ni,ni->n", ev_fin.e_m, c_dir)
    e_lat = np.linalg.norm(ev_fin.e_m - e_along[:, None] * c_dir, axis=1)
    scale_pos = {si: lay.scale0 + i for i, si in enumerate(lay.scale_sensors)}
    off_pos = {si: lay.offset0 + i for i, si in enumerate(lay.offset_sensors)}
    for i in range(1, n_s):
        name = names[i]
        mine = obs.sensor == i
        keep = mine & usable
        m6 = homogeneous(st.rot[i], st.trans[i])
        j = lay.pose_sensors.index(i)
        blk = cov_cols.pose_block(j)
        # right perturbation (sensor frame) → error about the reference frame's axes
        jr = np.zeros((6, 6))
        jr[:3, :3] = np.eye(3)
        jr[3:, 3:] = st.rot[i]
        cov6 = jr @ blk @ jr.T
        t_sig = tuple(float(1e3 * math.sqrt(max(cov6[a, a], 0.0))) for a in range(3))
        rpy_sig = _rpy_sigma_deg(m6, cov6[3:, 3:])
        rng_k = np.linalg.norm(obs.centre_m[keep], axis=1)
        bearing = None
        if focal_px is not None and name in focal_px and name not in range_set:
            bearing = float(focal_px[name] * math.sqrt(float(np.mean((e_lat[keep] / rng_k) ** 2))))
        implied = implied_sig = None
        if not opt.estimate_time_offsets and off_cols is not None:
            col = off_cols[:, i]
            jj = float(col @ col)
            if jj > 0:
                implied = float(-(col @ ev_fin.r) / jj) * 1e3
                implied_sig = float(1.0 / math.sqrt(jj)) * 1e3
        d_scale = d_scale_sig = None
        if name in depth_set or i in scale_pos:
            d_scale = float(st.kscale[i])
            if i in scale_pos:
                d_scale_sig = cov_cols.scalar_sigma(scale_pos[i])
        t_off = t_off_sig = None
        if opt.estimate_time_offsets or name in (initial_time_offsets_ns or {}):
            t_off = int(offsets0[name] + round(st.delta_s[i] * 1e9))
            if i in off_pos:
                t_off_sig = cov_cols.scalar_sigma(off_pos[i]) * 1e9
        sensors[name] = JointSensor(
            unreliable=_unreliable_reason(cov6, t_sig, links.get(name)) if i else None,
            sensor=name,
            ref_from_sensor=m6 if i else eye4,
            covariance=cov6,
            t_sigma_mm=(t_sig[0], t_sig[1], t_sig[2]),
            rpy_sigma_deg=rpy_sig,
            is_depth=name in depth_set,
            n_detections=int(mine.sum()),
            n_used=int(keep.sum()),
            n_gross=int((mine & gross).sum()),
            n_downweighted=int((keep & (robust_w < 0.999)).sum()),
            rms_mm=_rms(1e3 * np.linalg.norm(ev_fin.e_m[keep], axis=1)),
            lateral_rms_mm=_rms(1e3 * e_lat[keep]),
            range_rms_mm=_rms(1e3 * e_along[keep]),
            bearing_rms_px=bearing,
            whitened_rms=_rms(ev_fin.maha[keep] / sigma_s[i]) / math.sqrt(3.0),
            noise_scale=float(sigma_s[i]),
            depth_scale=d_scale,
            depth_scale_sigma=d_scale_sig,
            time_offset_ns=t_off,
            time_offset_sigma_ns=t_off_sig,
            weakest_link=links.get(name),
            implied_time_offset_ms=implied,
            implied_time_offset_sigma_ms=implied_sig,
        )
    radius_sigma = None
    if lay.radius:
        radius_sigma = cov_cols.scalar_sigma(lay.radius_col) * detector_radius_m
    result_warnings = warnings + _diagnostic_warnings(
        sensors,
        names,
        opt,
        reference,
        tracks,
        radius_free,
        st.rho,
        detector_radius_m,
        radius_sigma,
    )
    consistency, consistency_warnings = pair_consistency(sensors, reference, pair_fits or {})
    result_warnings += consistency_warnings
    return JointResult(
        reference=reference,
        sensors=sensors,
        radius_m=float(st.rho * detector_radius_m) if radius_known else None,
        radius_sigma_m=radius_sigma,
        radius_estimated=radius_free,
        detector_radius_m=detector_radius_m if radius_known else None,
        knot_stamps_ns=(knots_ns).astype(np.int64),
        ball_ref_m=st.knots_m.copy(),
        iterations=total_it,
        rounds=rounds,
        cost=cost,
        consistency=consistency,
        warnings=result_warnings,
    )


def _with_scan_observations(obs: _Obs, cov_m2: Array, scan_idx: Sequence[int], r0_m: float) -> _Obs:
    """``obs`` (covariances ``cov_m2`` (N, 3, 3)) with the rows of the 2D LiDARs
    ``scan_idx`` as their cut circles (x, y, ρ) and its whiteners
    (:func:`calibrate.joint_scan.scan_observations`)."""
    is_scan = np.isin(obs.sensor, np.asarray(scan_idx, dtype=np.intp))
    centre, whitener = obs.centre_m.copy(), obs.whitener.copy()
    circles, cov = scan_observations(centre[is_scan], cov_m2[is_scan], r0_m)
    centre[is_scan] = circles
    whitener[is_scan] = _whiteners(cov)
    cov_rows = cov_m2.copy()
    cov_rows[is_scan] = cov
    scan = ScanRows.of(is_scan, cov_rows)
    return _Obs(obs.sensor, obs.stamp_ns, centre, whitener, obs.is_depth, obs.cap_gain, scan)


def _initial_track(
    obs: _Obs,
    tau_ns: npt.NDArray[np.int64] | Array,
    knots_ns: npt.NDArray[np.int64],
    ka: IntArray,
    kb: IntArray,
    valid: npt.NDArray[np.bool_],
    rot: Array,
    trans: Array,
    rho: float,
    r0_m: float,
) -> tuple[Array, Array, Array]:
    """(knots (K, 3), λ (N,), detections in the reference frame (N, 3)) at given poses:
    every detection's model inverted, the median of those nearest each knot, knots
    without any interpolated from their neighbours."""
    c_obs = obs.centre_m
    rng_m = np.linalg.norm(c_obs, axis=1)
    c_true = np.where(
        obs.is_depth[:, None],
        c_obs / np.maximum(rng_m, 1e-9)[:, None] * (rng_m + (rho - 1.0) * r0_m)[:, None],
        c_obs * rho,
    )
    in_ref = np.einsum("nij,nj->ni", rot[obs.sensor], c_true) + trans[obs.sensor]
    lam0, _, _ = _interp_weight(np.asarray(tau_ns, dtype=np.float64), knots_ns, ka, kb)
    nearest = np.where(lam0 < 0.5, ka, kb)
    knots0 = np.full((knots_ns.size, 3), np.nan)
    order = np.argsort(nearest[valid], kind="stable")
    nv, pv = nearest[valid][order], in_ref[valid][order]
    if nv.size:
        cuts = np.flatnonzero(np.diff(nv)) + 1
        for grp_k, grp_p in zip(np.split(nv, cuts), np.split(pv, cuts), strict=True):
            knots0[grp_k[0]] = np.median(grp_p, axis=0)
    have = np.isfinite(knots0[:, 0])
    if not have.any():
        raise CalibrationError("joint: no detection could be placed on the ball track")
    kt = knots_ns.astype(np.float64)
    for dim in range(3):
        knots0[~have, dim] = np.interp(kt[~have], kt[have], knots0[have, dim])
    return knots0, np.asarray(lam0, dtype=np.float64), np.asarray(in_ref, dtype=np.float64)


def _offset_cost(
    knots_m: Array,
    knots_ns: npt.NDArray[np.int64],
    tau_ns: Array,
    centre_m: Array,
    whitener: Array,
    is_depth: bool,
    cap_gain: float,
    rot: Array,
    trans: Array,
    rho: float,
    kscale: float,
    r0_m: float,
    merge_ns: int,
    max_gap_ns: int,
    noise_scale: float,
    scan: ScanRows | None = None,
) -> float:
    """Robust cost (Cauchy at 3σ) of one sensor's detections at true times ``tau_ns``
    against a fixed ball track, after refitting its pose (4 Gauss–Newton steps); inf
    with fewer than 6 detections on the track. ``scan``: a 2D LiDAR's rows (x, y, ρ)."""
    ka, kb, valid = _bracket(tau_ns, knots_ns, merge_ns, max_gap_ns)
    if int(valid.sum()) < 6:
        return float("inf")
    lam, _, _ = _interp_weight(tau_ns, knots_ns, ka, kb)
    x = knots_m[ka] + lam[:, None] * (knots_m[kb] - knots_m[ka])
    x, c, w = x[valid], centre_m[valid], whitener[valid]
    scan_v = None if scan is None else scan.take(valid)
    cost = float("inf")
    for it in range(5):
        p = (x - trans) @ rot
        pred, m, _, _ = _measure(
            p,
            np.full(p.shape[0], is_depth),
            np.full(p.shape[0], kscale),
            rho,
            r0_m,
            True,
            cap_gain,
            scan_v,
        )
        r = np.einsum("nij,nj->ni", w, pred - c)
        m2 = np.einsum("ni,ni->n", r, r)
        scale2 = 9.0 * noise_scale**2
        cost = float(np.sum(np.log1p(m2 / scale2)) * scale2)
        if it == 4:
            break
        a = np.einsum("nij,njk->nik", w, m)
        art = a @ rot.T
        jac = np.concatenate([-art, np.einsum("nij,njk->nik", a, _skew(p))], axis=2)
        h = np.einsum("nki,nkj->ij", jac, jac)
        grad = np.einsum("nki,nk->i", jac, r)
        try:
            dx = -np.linalg.solve(h + 1e-9 * np.trace(h) * np.eye(6), grad)
        except np.linalg.LinAlgError:
            break
        trans = trans + dx[:3]
        rot = rot @ _exp_so3(dx[None, 3:])[0]
    # compared across offsets, where different numbers of detections fall on the track:
    # scaled to all of them
    return float(cost / max(int(valid.sum()), 1) * centre_m.shape[0])


def _redundancy(
    st: _State,
    obs: _Obs,
    tau0_s: Array,
    knot_s: Array,
    ka: IntArray,
    kb: IntArray,
    row_scale: Array,
    usable: npt.NDArray[np.bool_],
    r0_m: float,
) -> Array:
    """(N,) redundancy of each detection's 3 residuals (3 − its leverage on the ball track).

    The leverage counts the knots only (block-diagonal approximation; the few pose
    parameters are shared by hundreds of detections): ``tr(Jᵢ Hₖ⁻¹ Jᵢᵀ)`` with ``Hₖ`` the
    knot's 3×3 information. Variance components divide squared residuals by it, so
    that a sensor that dominates the ball's position (small residuals) is not taken
    for a precise one.
    """
    lay0 = _Layout(
        n_knots=knot_s.size, pose_sensors=(), scale_sensors=(), offset_sensors=(), radius=False
    )
    ev, _ = _evaluate(st, obs, tau0_s, knot_s, ka, kb, row_scale, r0_m, lay0, True, prior=False)
    jac = ev.jac.tocsr()
    jac = jac.multiply(np.repeat(usable.astype(np.float64), 3)[:, None]).tocsr()
    h = (jac.T @ jac).tocsr()
    nk = knot_s.size
    blocks = np.zeros((nk, 3, 3))
    for a in range(3):
        for b in range(3):
            blocks[:, a, b] = np.asarray(h[np.arange(nk) * 3 + a, np.arange(nk) * 3 + b]).ravel()
    blocks += 1e-12 * np.eye(3)
    hinv = np.linalg.inv(blocks)
    n = obs.sensor.size
    lev = np.zeros(n)
    jc = jac.tocsc()
    for kk in (ka, kb):
        # rows 3i..3i+2, columns 3k..3k+2 of the Jacobian
        blk = np.zeros((n, 3, 3))
        for a in range(3):
            for b in range(3):
                blk[:, a, b] = np.asarray(jc[3 * np.arange(n) + a, 3 * kk + b]).ravel()
        lev += np.einsum("nij,njk,nik->n", blk, hinv[kk], blk)
    same = ka == kb
    lev = np.where(same, lev / 2.0, lev)
    return np.clip(3.0 - lev, 0.0, 3.0)


def autocorrelation_time(r: Array, max_lag: int = 50) -> float:
    """Integrated autocorrelation time of (N, 3) residuals in time order (≥ 1).

    τ = 1 + 2 Σₖ ρₖ over lags k = 1, 2, … with Sokal's window (stop once k ≥ 5τ, at most
    ``max_lag``); ρₖ from the mean dot product of residuals k detections apart.
    """
    n = r.shape[0]
    if n < 10:
        return 1.0
    c = r - r.mean(axis=0)
    var = float(np.mean(np.einsum("ni,ni->n", c, c)))
    if var <= 0.0:
        return 1.0
    tau = 1.0
    for k in range(1, min(max_lag, n // LAG_DIV) + 1):
        rho = float(np.mean(np.einsum("ni,ni->n", c[:-k], c[k:]))) / var
        tau += 2.0 * rho
        if k >= SOKAL_C * tau:
            break
    return max(tau, 1.0)


def _rms(x: Array) -> float:
    return float(math.sqrt(float(np.mean(x**2)))) if x.size else float("nan")


def _rpy_sigma_deg(m: Array, cov_w: Array) -> tuple[float, float, float]:
    """1σ of [roll, pitch, yaw] (deg) from a rotation-vector covariance about the
    reference axes (left perturbation), by a numerical Jacobian."""
    base = rpy_angles(m[:3, :3])  # (phi=yaw, theta=pitch, psi=roll)
    jac = np.zeros((3, 3))
    h = 1e-6
    for a in range(3):
        w = np.zeros(3)
        w[a] = h
        r = _exp_so3(w[None, :])[0] @ m[:3, :3]
        d = rpy_angles(r) - base
        d = (d + np.pi) % (2 * np.pi) - np.pi
        jac[:, a] = d / h
    cov = jac @ cov_w @ jac.T
    sig = np.degrees(np.sqrt(np.maximum(np.diag(cov), 0.0)))
    # rpy_angles returns (yaw, pitch, roll); report [roll, pitch, yaw]
    return (float(sig[2]), float(sig[1]), float(sig[0]))


@dataclass(frozen=True, eq=False)
class _MarginalCov:
    cols: Array  # (n, q) columns of H⁻¹ for the pose and global parameters
    first: int  # parameter index of column 0

    def pose_block(self, j: int) -> Array:
        a = 6 * j
        return np.asarray(self.cols[self.first + a : self.first + a + 6, a : a + 6])

    def scalar_sigma(self, index: int) -> float:
        q = index - self.first
        return float(math.sqrt(max(float(self.cols[index, q]), 0.0)))


def _with_bias_budget(
    cov: _MarginalCov,
    ev: _Eval,
    sigma: Array,
    residual_at_scale: Any,
    kscale: Array,
    obs: _Obs,
    row_scale: Array,
) -> _MarginalCov:
    """``cov`` plus the effect of per-sensor biases held as consider parameters.

    ``sigma``: (S, 3) 1σ of each sensor's range scale and bearing errors about its x and y
    axes (rad). For a bias b with residual sensitivity ∂r/∂b, the estimate moves by
    s = −(JᵀJ)⁻¹ Jᵀ ∂r/∂b (the solve's own response to it, with its weights), and the
    covariance of the non-knot parameters grows by Σ σ_b² s sᵀ. ∂r/∂(range scale) is a
    central difference of the residuals; a bearing error δ rotates the observed centres
    (c → c + δ × c), so ∂r/∂δ = −W (eₐ × c) per row.
    """
    n_s = sigma.shape[0]
    n_r = ev.r.size
    cols: list[Array] = []
    weights: list[float] = []
    whitened_rows = obs.whitener * row_scale[:, None, None]  # (N, 3, 3)
    for i in range(n_s):
        if sigma[i, 0] > 0:
            h = 1e-6
            kp, km = kscale.copy(), kscale.copy()
            kp[i] += h
            km[i] -= h
            cols.append((residual_at_scale(kp) - residual_at_scale(km)) / (2.0 * h))
            weights.append(float(sigma[i, 0]) ** 2)
        mine = obs.sensor == i
        if sigma[i, 1] > 0 and mine.any():
            c = obs.centre_m
            for axis in (0, 1):
                e_axis = np.zeros(3)
                e_axis[axis] = 1.0
                dc = np.cross(e_axis[None, :], c) * mine[:, None]
                col = np.zeros(n_r)
                col[: 3 * c.shape[0]] = -np.einsum("nij,nj->ni", whitened_rows, dc).ravel()
                cols.append(col)
                weights.append(float(sigma[i, 1 + axis]) ** 2)
    if not cols:
        return cov
    d = np.stack(cols, axis=1)  # (rows, B)
    g = np.asarray(ev.jac.T @ d)  # (n, B)
    h_mat = (ev.jac.T @ ev.jac).tocsc()
    s_full = -_spd_lu(h_mat).solve(g)  # (n, B)
    s_q = s_full[cov.first :, :] * np.sqrt(np.array(weights))[None, :]
    extra = s_q @ s_q.T  # (q, q)
    out = cov.cols.copy()
    out[cov.first :, :] += extra
    return _MarginalCov(out, cov.first)


def _marginal_covariance(jac: Any, lay: _Layout) -> _MarginalCov:
    """Columns of (JᵀJ)⁻¹ for every non-knot parameter."""

    h = (jac.T @ jac).tocsc()
    n = lay.n
    first = lay.pose0
    q = n - first
    rhs = np.zeros((n, q))
    rhs[first + np.arange(q), np.arange(q)] = 1.0
    try:
        cols = _spd_lu(h).solve(rhs)
    except RuntimeError as exc:
        raise CalibrationError(
            "joint: the problem is degenerate (singular normal equations): a sensor's "
            "detections do not constrain its pose (ball held still, or on one line?)"
        ) from exc
    own = cols[first + np.arange(q), np.arange(q)]
    if not np.all(np.isfinite(cols)) or np.any(own <= 0.0):
        raise CalibrationError(
            "joint: the problem is degenerate (the normal equations are not positive "
            "definite): a sensor's detections do not constrain its pose or clock"
        )
    return _MarginalCov(np.asarray(cols, dtype=np.float64), first)


def _median_noise_m(whitener: Array) -> float:
    """Median over detections of the largest σ (m) of each covariance, from the whiteners
    (Σ⁻¹ = WᵀW, so the largest σ² is 1 / the smallest eigenvalue of WᵀW). (N, 3, 3)."""
    if whitener.shape[0] == 0:
        return 0.0
    info = np.einsum("nki,nkj->nij", whitener, whitener)
    smallest = np.linalg.eigvalsh(info)[:, 0]
    return float(np.median(1.0 / np.sqrt(np.maximum(smallest, 1e-300))))


def _unreliable_reason(
    cov6: Array, t_sigma_mm: Sequence[float], link: tuple[str, str, int] | None
) -> str | None:
    """The words for a pose whose ``RELIABLE_SIGMAS`` σ exceeds ``MAX_ERROR_T_M`` or
    ``MAX_ERROR_ROT_DEG``, or None. The rotation's σ is about its worst axis (roll/pitch/
    yaw σ blow up near pitch ±90°, e.g. a LiDAR frame (z up) against a camera's optical
    frame (y down))."""
    rot_sig_deg = math.degrees(math.sqrt(max(float(np.linalg.eigvalsh(cov6[3:, 3:])[-1]), 0.0)))
    k = RELIABLE_SIGMAS
    if k * max(t_sigma_mm) <= 1e3 * MAX_ERROR_T_M and k * rot_sig_deg <= MAX_ERROR_ROT_DEG:
        return None
    where = (
        f"; the weakest link of its chain to the reference is {link[0]}-{link[1]} with "
        f"{link[2]} shared ball samples"
        if link is not None
        else ""
    )
    return (
        f"pose poorly determined (1 sigma up to {max(t_sigma_mm):.1f} mm / "
        f"{rot_sig_deg:.2f} deg; {k:g} sigma exceeds {1e3 * MAX_ERROR_T_M:.0f} mm / "
        f"{MAX_ERROR_ROT_DEG:g} deg): too few shared detections or too little ball motion "
        f"in its view{where}"
    )


def _diagnostic_warnings(
    sensors: Mapping[str, JointSensor],
    names: Sequence[str],
    opt: JointOptions,
    reference: str,
    tracks: Mapping[str, CentreTrack],
    radius_free: bool,
    rho: float,
    r0: float,
    radius_sigma: float | None,
) -> list[str]:
    out: list[str] = []
    for name in names[1:]:
        s = sensors[name]
        period_ms = _period_ms(tracks[name])
        if s.implied_time_offset_ms is not None and s.implied_time_offset_sigma_ms is not None:
            d, sig = s.implied_time_offset_ms, s.implied_time_offset_sigma_ms
            if abs(d) > max(4.0 * sig, 0.1 * period_ms):
                out.append(
                    f"{name}: residuals follow the ball's velocity as a clock offset would "
                    f"(at least {d:+.1f} ms, ±{sig:.1f}, against {reference}); rerun with "
                    "--time-offsets estimate"
                )
        poorly_timed = (
            opt.estimate_time_offsets
            and s.time_offset_sigma_ns is not None
            and 3e-6 * s.time_offset_sigma_ns > 0.25 * period_ms
        )
        if poorly_timed and s.time_offset_sigma_ns is not None:
            out.append(
                f"{name}: clock offset poorly identifiable (1 sigma "
                f"{s.time_offset_sigma_ns / 1e6:.1f} ms; ball too slow or too little "
                "motion in this sensor's view)"
            )
        if (
            s.depth_scale is not None
            and s.depth_scale_sigma is not None
            and abs(s.depth_scale - 1.0) > 0.01
        ):
            out.append(
                f"{name}: depth reads {100 * (s.depth_scale - 1):+.2f} % "
                f"(depth scale {s.depth_scale:.4f} ± {s.depth_scale_sigma:.4f}, estimated "
                "and corrected)"
            )
        if s.unreliable is not None:
            out.append(f"{name}: {s.unreliable}")
        if s.noise_scale <= MIN_NOISE_SCALE * 1.0001:
            out.append(
                f"{name}: residuals far below its detections' covariances (noise scale at the "
                f"floor {MIN_NOISE_SCALE:g}): duplicated or constant detections?"
            )
        if s.whitened_rms > 3.0:
            out.append(
                f"{name}: residuals {s.whitened_rms:.1f}x the detector's covariance after "
                "rescaling (model misfit)"
            )
    if radius_free and radius_sigma is not None and abs(rho - 1.0) > 0.005:
        out.append(
            f"ball radius estimated {rho * r0 * 1e3:.2f} ± {radius_sigma * 1e3:.2f} mm "
            f"(the detector assumed {r0 * 1e3:.2f} mm, {100 * (rho - 1):+.2f} %)"
        )
    return out


def _period_ms(track: CentreTrack) -> float:
    if len(track) < 2:
        return 33.0
    return float(np.median(np.diff(track.stamps_ns))) / 1e6


def pair_consistency(
    sensors: Mapping[str, JointSensor],
    reference: str,
    pair_fits: Mapping[tuple[str, str], tuple[Array, int, float, Array, Array]],
) -> tuple[list[PairConsistency], list[str]]:
    """Direct pairs vs the joint result, worst (largest ratio) first, and a warning for
    each pair beyond 3σ. ``pair_fits`` as in :func:`joint_solve`."""

    def pose(n: str) -> Array:
        return np.eye(4) if n == reference else sensors[n].ref_from_sensor

    out: list[PairConsistency] = []
    for (a, b), (a_from_b, n_pts, rms_m, centroid_b, spread) in pair_fits.items():
        if (a != reference and a not in sensors) or (b != reference and b not in sensors):
            continue
        joint_ab = invert(pose(a)) @ pose(b)
        diff = invert(a_from_b) @ joint_ab
        d_rot = float(np.degrees(np.linalg.norm(_log_so3(diff[:3, :3]))))
        # the translations compared at the origin of b: lever arm of the rotation error
        d_t = float(1e3 * np.linalg.norm(a_from_b[:3, 3] - joint_ab[:3, 3]))
        n_eff = max(n_pts, 1)
        spread_rms = float(np.sqrt(np.mean(np.asarray(spread) ** 2)))
        sig_rot = rms_m / (math.sqrt(n_eff) * max(spread_rms, 1e-6))
        lever = float(np.linalg.norm(centroid_b))
        sig_t = math.sqrt(rms_m**2 / n_eff + (lever * sig_rot) ** 2)
        out.append(
            PairConsistency(
                parent=a,
                child=b,
                n_effective=n_pts,
                d_rot_deg=d_rot,
                d_t_mm=d_t,
                sigma_rot_deg=math.degrees(sig_rot),
                sigma_t_mm=1e3 * sig_t,
            )
        )
    out.sort(key=lambda p: -p.ratio)
    warnings = [
        f"{pc.parent}/{pc.child}: the pair's own SPW differs from the joint result by "
        f"{pc.d_t_mm:.1f} mm / {pc.d_rot_deg:.3f} deg ({pc.ratio:.1f} sigma of that "
        "fit): a range bias in one of the two (SPW takes ranges at face value), or "
        "biased detections in one of them if the pair stands out in the table"
        for pc in out
        if pc.ratio > 3.0
    ]
    return out, warnings
