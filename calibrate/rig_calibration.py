"""The pure, high-level entry point: ball-centre tracks → every sensor's ``ref_from_sensor``.

Workflow (paper section 5, with the MPW of section 3):

1. associate every sensor pair by timestamps (nearest, or interpolated for
   unsynchronised sensors) or a shared frame index;
   pairs with fewer than ``min_pair_points`` common samples, or degenerate
   geometry, are skipped (reported) and their edge is left out of the paths;
2. SPW (Arun) per pair on the raw points → "raw" errors (eq. 24);
3. gross outliers (relative error > ``gross_outlier_rel`` under a RANSAC
   consensus fit) dropped — not in the paper, see docs/calibration.md; then
   Chauvenet on the SPW errors, ``chauvenet_iterations`` rounds, per pair
   (eq. 24 for pairs with the reference; for other pairs eq. 24 normalised by
   the mean of both ranges, so the result does not depend on sensor order);
4. recomputed SPW per pair → pairwise ⁿT̃ₘ (inverted or matched both ways);
   SPW result = the reference pairs; MPW result = COMBINE over paths;
5. MPW refinement: drop the points whose eq. 24 error is larger under MPW than
   under SPW; final SPW on the rest → "mpw-refine".

Sensors without a common-view pair with the reference still get MPW (and
"mpw-refine" falls back to it) when a path through other sensors exists.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.coverage import precision_warnings
from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.joint import (
    JointResult,
    autocorrelation_time,
    joint_solve,
    pair_consistency,
)
from ballcal.calibrate.mpw import MpwEstimate, mpw_estimates
from ballcal.calibrate.options import DEFAULTS, CalibrationOptions
from ballcal.calibrate.spw import (
    ChauvenetResult,
    PairwiseFit,
    chauvenet_outliers,
    fit_masked,
    fit_pairwise,
    point_distances_m,
    relative_errors,
    spw_chauvenet,
)
from ballcal.calibrate.tracks import (
    Association,
    CentreTrack,
    associate_points,
    estimate_time_offset,
    shifted,
)
from ballcal.calibrate.transforms import invert

Array = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

WARN_CONDITIONING = 0.1
"""σ₂/σ₁ below which a pair's trajectory is reported as near-collinear."""
WARN_SCALE = 0.01
"""|1 − similarity scale| above which a sensor's centres are reported as scaled."""


@dataclass(frozen=True)
class ResidualStats:
    """Eq. 24 statistics of one transform over one point set.

    ``mean_rel``/``std_rel``/``rms_rel`` are unitless (×100 for percent);
    ``rms_m``/``max_m`` are absolute distances ‖P − T·Q‖ in metres.
    """

    n_points: int
    mean_rel: float
    std_rel: float
    rms_rel: float
    rms_m: float
    max_m: float

    @staticmethod
    def of(a_from_b: Array, points_a_m: Array, points_b_m: Array) -> ResidualStats:
        """Statistics of ``a_from_b`` on (N, 3) points (frame a) vs (N, 3) points (frame b)."""
        e = relative_errors(a_from_b, points_a_m, points_b_m)
        d = point_distances_m(a_from_b, points_a_m, points_b_m)
        n = int(e.size)
        return ResidualStats(
            n_points=n,
            mean_rel=float(e.mean()) if n else float("nan"),
            std_rel=float(e.std(ddof=1)) if n > 1 else 0.0,
            rms_rel=float(np.sqrt(np.mean(e**2))) if n else float("nan"),
            rms_m=float(np.sqrt(np.mean(d**2))) if n else float("nan"),
            max_m=float(d.max()) if n else float("nan"),
        )


@dataclass(frozen=True)
class SkippedPair:
    """A sensor pair left out of the paths: too few common samples, or degenerate."""

    parent: str
    child: str
    n_common: int
    reason: str


@dataclass(frozen=True, eq=False)
class PairResult:
    """SPW between two sensors: ``parent_from_child`` after Chauvenet.

    ``association``: the n common samples (points in both frames, parent
    stamps, indices into both tracks); ``raw``: SPW on all of them;
    ``chauvenet``: the cleaned fit and inlier mask (over the n samples).
    """

    parent: str
    child: str
    association: Association
    raw: PairwiseFit
    chauvenet: ChauvenetResult

    @property
    def parent_index(self) -> npt.NDArray[np.intp]:
        """(n,) indices into the parent track of the common samples."""
        return self.association.index_a

    @property
    def child_index(self) -> npt.NDArray[np.intp]:
        """(n,) indices into the child track (nearest sample when interpolated)."""
        return self.association.index_b

    @property
    def parent_from_child(self) -> Array:
        """(4, 4) SPW after Chauvenet."""
        return self.chauvenet.fit.a_from_b

    @property
    def n_common(self) -> int:
        """Number of associated samples."""
        return int(self.parent_index.size)


@dataclass(frozen=True)
class Table7:
    """The paper's Table 7 figures for one sensor (percent values as in the paper).

    Stages: raw point cloud, after Chauvenet, after MPW-based removal. Errors
    are SPW's eq. 24 errors on each stage's points (``mpw_*`` the same for
    MPW, raw and Chauvenet stages). Reduction factors: final / initial.
    """

    points: tuple[int, int, int]
    mean_error_pct: tuple[float, float, float]
    stdev_pct: tuple[float, float, float]
    mpw_mean_error_pct: tuple[float, float]
    mpw_stdev_pct: tuple[float, float]

    @property
    def mean_reduction(self) -> float:
        """Final mean error / raw mean error (the paper's "reduction factor")."""
        return self.mean_error_pct[2] / self.mean_error_pct[0]

    @property
    def stdev_reduction(self) -> float:
        """Final stdev / raw stdev."""
        return self.stdev_pct[2] / self.stdev_pct[0]


@dataclass(frozen=True, eq=False)
class SensorCalibration:
    """One sensor's result relative to the reference.

    ``ref_from_sensor``: (4, 4) per method computed ("spw", "mpw", "mpw-refine"
    — "spw" missing when the sensor has no common view with the reference);
    ``points_used``/``residuals`` per method (residuals on the points that
    method kept; empty without a reference pair). Per-point arrays over the
    samples common with the reference, for plotting: ``stamps_ns`` (reference
    stamps), ``errors`` (eq. 24, unitless) under "raw-spw", "raw-mpw", "spw",
    "mpw", "mpw-refine", and the masks ``gross_inliers`` (False = removed by
    the gross-outlier gate), ``chauvenet_inliers`` (False = removed by the gate
    or Chauvenet) and ``refine_inliers`` (False = removed by any of them or by
    MPW-based refinement).
    """

    sensor: str
    reference: str
    parent_frame: str
    child_frame: str
    method: str
    ref_from_sensor: dict[str, Array]
    points_used: dict[str, int]
    residuals: dict[str, ResidualStats]
    n_paths: int
    stamps_ns: npt.NDArray[np.int64]
    errors: dict[str, Array]
    chauvenet_inliers: BoolArray
    refine_inliers: BoolArray
    table7: Table7 | None
    conditioning: float | None
    gross_inliers: BoolArray | None = None
    time_offset_ns: int | None = None
    """Estimated clock offset (stamps late by this much), when estimated."""
    scale_vs_reference: float | None = None
    """Size of this sensor's centre cloud relative to the reference's (Umeyama, after
    Chauvenet): 1.02 = centres 2 % farther out — a range bias in detection."""
    unreliable: str | None = None
    """Why the final pose is not to be trusted, in words (the joint solve found it poorly
    determined, or could not determine it and the MPW-refine pose is kept unchecked);
    None for a pose the joint solve determined within its limits, or another method."""

    @property
    def final(self) -> Array:
        """(4, 4) ``ref_from_sensor`` of the requested method (or its fallback)."""
        return self.ref_from_sensor[self.method]


@dataclass(frozen=True, eq=False)
class RigCalibration:
    """Result of :func:`calibrate_rig`.

    ``sensors``: per non-reference sensor that could be calibrated;
    ``uncalibrated``: sensors with no path to the reference; ``pairs`` keyed
    by ``(parent, child)``; ``skipped_pairs``; ``warnings`` (human-readable);
    ``parameters``: the arguments used (JSON-serialisable).
    """

    reference: str
    method: str
    sensors: dict[str, SensorCalibration]
    uncalibrated: list[str]
    pairs: dict[tuple[str, str], PairResult]
    skipped_pairs: list[SkippedPair]
    warnings: list[str]
    parameters: dict[str, Any] = field(default_factory=dict)
    joint: JointResult | None = None
    """The joint solve's full result (uncertainty, radius, depth scales, clocks) when
    ``method="joint"``."""

    def ref_from_sensor(self, sensor: str, method: str | None = None) -> Array:
        """(4, 4) ``ref_from_sensor`` of ``sensor`` (identity for the reference)."""
        if sensor == self.reference:
            return np.eye(4)
        if sensor not in self.sensors:
            raise CalibrationError(
                f"sensor {sensor!r} was not calibrated "
                f"(calibrated: {', '.join(self.sensors) or 'none'})"
            )
        result = self.sensors[sensor]
        key = method or result.method
        if key not in result.ref_from_sensor:
            raise CalibrationError(
                f"sensor {sensor!r}: no {key!r} result (have {', '.join(result.ref_from_sensor)})"
            )
        return result.ref_from_sensor[key]


def _pair_weights(assoc: Association) -> Array | None:
    """Per-point weights 1 / (tr Σₐ + tr Σ_b) (isotropic approximation), mean 1."""
    if assoc.cov_a_m2 is None or assoc.cov_b_m2 is None or len(assoc) == 0:
        return None
    var = np.trace(assoc.cov_a_m2, axis1=1, axis2=2) + np.trace(assoc.cov_b_m2, axis1=1, axis2=2)
    if np.any(var <= 0.0):
        return None
    w = 1.0 / var
    return np.asarray(w / w.mean(), dtype=np.float64)


def _pct(x: float) -> float:
    return 100.0 * x


def _clock_stage(
    tracks: Mapping[str, CentreTrack],
    names: Sequence[str],
    opt: CalibrationOptions,
    warnings: list[str],
) -> tuple[Mapping[str, CentreTrack], dict[str, int]]:
    """Stage 1a: each sensor's clock offset against the reference (``time_offsets=
    "estimate"``), tracks corrected; returns (tracks, sensor → offset ns applied)."""
    reference = names[0]
    method, time_offsets, max_time_offset_ns = opt.method, opt.time_offsets, opt.max_time_offset_ns
    offsets: dict[str, int] = {}
    if time_offsets == "estimate":
        corrected = dict(tracks)
        for name in names[1:]:
            try:
                est = estimate_time_offset(
                    tracks[reference], tracks[name], max_offset_ns=max_time_offset_ns
                )
            except CalibrationError as exc:
                if method != "joint":  # the joint solve estimates every clock itself
                    warnings.append(f"{name}: clock offset not estimated ({exc})")
                continue
            if not est.identifiable:
                if method == "joint":
                    continue
                warnings.append(
                    f"{name}: clock offset against {reference} not identifiable (cost curve "
                    "flat or ambiguous: ball too slow for the detection noise); stamps kept"
                )
                continue
            offsets[name] = est.offset_ns
            corrected[name] = shifted(tracks[name], est.offset_ns)
            if abs(est.offset_ns) > 0.9 * max_time_offset_ns:
                warnings.append(
                    f"{name}: clock offset {est.offset_ns / 1e6:+.1f} ms is at the edge of the "
                    f"±{max_time_offset_ns / 1e6:g} ms search; widen it"
                )
        tracks = corrected
    return tracks, offsets


@dataclass(frozen=True, eq=False)
class _Pairwise:
    """Stage 2's output: every pair's SPW, the skipped pairs, the path graph's edges and
    the (S, S, 4, 4) pairwise transforms before (``tt_raw``) and after Chauvenet (``tt``)."""

    pairs: dict[tuple[str, str], PairResult]
    skipped: list[SkippedPair]
    edges: list[tuple[int, int]]
    tt_raw: Array
    tt: Array


def _pairwise_stage(
    tracks: Mapping[str, CentreTrack],
    names: Sequence[str],
    opt: CalibrationOptions,
    warnings: list[str],
) -> _Pairwise:
    """Stage 2: associate every pair, SPW, gross-outlier gate and Chauvenet."""
    n_sensors = len(names)
    tolerance_ns, chauvenet_iterations = opt.tolerance_ns, opt.chauvenet_iterations
    association, pairwise, point_weights = opt.association, opt.pairwise, opt.point_weights
    min_pair_points, min_conditioning = opt.min_pair_points, opt.min_conditioning
    gross_outlier_rel = opt.gross_outlier_rel
    pairs: dict[tuple[str, str], PairResult] = {}
    skipped: list[SkippedPair] = []
    edges: list[tuple[int, int]] = []
    tt_raw = np.tile(np.eye(4), (n_sensors, n_sensors, 1, 1))
    tt = tt_raw.copy()

    def run_pair(i: int, j: int) -> PairResult | None:
        a, b = tracks[names[i]], tracks[names[j]]
        assoc = associate_points(a, b, tolerance_ns=tolerance_ns, mode=association)
        n_common = len(assoc)
        label = f"SPW {names[j]} -> {names[i]}"
        if n_common < max(3, min_pair_points):
            skipped.append(
                SkippedPair(
                    names[i],
                    names[j],
                    n_common,
                    f"{n_common} common samples within {tolerance_ns / 1e6:g} ms, "
                    f"need {max(3, min_pair_points)}",
                )
            )
            return None
        pa, pb = assoc.points_a_m, assoc.points_b_m
        w = _pair_weights(assoc) if point_weights == "covariance" else None
        try:
            raw = fit_pairwise(
                pa,
                pb,
                w,
                min_points=min_pair_points,
                min_conditioning=min_conditioning,
                label=label,
            )
            cleaned = spw_chauvenet(
                pa,
                pb,
                w,
                iterations=chauvenet_iterations,
                min_points=min_pair_points,
                min_conditioning=min_conditioning,
                symmetric=i != 0 and j != 0,
                gross_threshold_rel=gross_outlier_rel,
                label=label,
            )
        except CalibrationError as exc:
            skipped.append(SkippedPair(names[i], names[j], n_common, str(exc)))
            return None
        if raw.conditioning < WARN_CONDITIONING:
            warnings.append(
                f"{names[i]}/{names[j]}: near-collinear trajectory (σ2/σ1 = "
                f"{raw.conditioning:.3f}); rotation is poorly constrained about its axis"
            )
        removed = n_common - int(cleaned.inliers.sum())
        if removed > 0.25 * n_common:
            warnings.append(
                f"{names[i]}/{names[j]}: outlier removal dropped {removed} of {n_common} "
                f"samples ({cleaned.gross_removed} gross, "
                f"{sum(cleaned.removed_per_iteration)} by Chauvenet)"
            )
        return PairResult(names[i], names[j], assoc, raw, cleaned)

    for i in range(n_sensors):
        for j in range(i + 1, n_sensors):
            res = run_pair(i, j)
            if res is None:
                continue
            pairs[(names[i], names[j])] = res
            edges.append((i, j))
            tt_raw[i, j] = res.raw.a_from_b
            tt[i, j] = res.parent_from_child
            if pairwise == "both" and i != 0:
                rev = run_pair(j, i)
                if rev is not None:
                    pairs[(names[j], names[i])] = rev
                    tt_raw[j, i] = rev.raw.a_from_b
                    tt[j, i] = rev.parent_from_child
                    continue
            tt_raw[j, i] = invert(tt_raw[i, j])
            tt[j, i] = invert(tt[i, j])

    return _Pairwise(pairs, skipped, edges, tt_raw, tt)


def _mpw_stage(pw: _Pairwise, opt: CalibrationOptions) -> tuple[MpwEstimate, MpwEstimate]:
    """Stage 3: MPW (COMBINE over the chosen paths) of the raw and cleaned pairs."""
    kwargs: dict[str, Any] = {
        "strategy": opt.paths,
        "combine": opt.combine,
        "edges": pw.edges,
        "length_weights": opt.length_weights,
    }
    return mpw_estimates(pw.tt_raw, 0, **kwargs), mpw_estimates(pw.tt, 0, **kwargs)


def _sensor_stage(
    names: Sequence[str],
    pw: _Pairwise,
    mpw_raw: MpwEstimate,
    mpw: MpwEstimate,
    opt: CalibrationOptions,
    offsets: Mapping[str, int],
    fids: Mapping[str, str],
    depth_sensors: Sequence[str],
    warnings: list[str],
) -> tuple[dict[str, SensorCalibration], list[str]]:
    """Stage 4: each sensor's SPW / MPW / MPW-refine result, residuals and Table 7;
    returns (sensors, uncalibrated)."""
    reference, n_sensors, pairs = names[0], len(names), pw.pairs
    method, point_weights, joint = opt.method, opt.point_weights, opt.joint
    min_pair_points, min_conditioning = opt.min_pair_points, opt.min_conditioning
    refine_rule = opt.refine_rule
    sensors: dict[str, SensorCalibration] = {}
    uncalibrated: list[str] = []
    for m in range(1, n_sensors):
        name = names[m]
        pair = pairs.get((reference, name))
        mpw_m = mpw.source_from[m]
        has_mpw = bool(np.all(np.isfinite(mpw_m)))
        if pair is None and not has_mpw:
            uncalibrated.append(name)
            warnings.append(f"{name}: no common view with {reference} and no path through others")
            continue
        ref_from: dict[str, Array] = {}
        used: dict[str, int] = {}
        resid: dict[str, ResidualStats] = {}
        errors: dict[str, Array] = {}
        table7: Table7 | None = None
        conditioning: float | None = None
        scale_vs_ref: float | None = None
        final_method = "mpw-refine" if method == "joint" else method  # joint: set below
        if pair is None:
            stamps = np.zeros(0, dtype=np.int64)
            chauv_in = np.zeros(0, dtype=bool)
            refine_in = np.zeros(0, dtype=bool)
            ref_from["mpw"] = mpw_m
            ref_from["mpw-refine"] = mpw_m
            used["mpw"] = used["mpw-refine"] = 0
            if method == "joint":
                warnings.append(
                    f"{name}: no common view with {reference}; joint solve started from MPW "
                    "through other sensors"
                )
                final_method = "mpw"
            elif method != "mpw":
                warnings.append(
                    f"{name}: no common view with {reference}; using MPW through other sensors"
                )
                final_method = "mpw"
        else:
            pa = pair.association.points_a_m
            pb = pair.association.points_b_m
            stamps = pair.association.stamps_ns
            conditioning = pair.raw.conditioning
            scale_vs_ref = 1.0 / pair.chauvenet.fit.scale
            if abs(scale_vs_ref - 1.0) > WARN_SCALE:
                jo = joint
                if method == "joint" and jo.estimate_depth_scale and name in depth_sensors:
                    tail = f"the joint solve estimates {name}'s depth scale (see below)"
                elif method == "joint" and jo.estimate_radius:
                    tail = "the joint solve estimates the ball radius (see below)"
                elif method == "joint":
                    tail = (
                        "the joint solve weighs ranges by their covariance; --depth-scale "
                        "estimate or --radius estimate would estimate such a bias"
                    )
                else:
                    tail = (
                        "the rigid calibration absorbs it in the translation (estimate it "
                        "with --method joint --depth-scale estimate or --radius estimate)"
                    )
                warnings.append(
                    f"{name}: centres are {100 * (scale_vs_ref - 1):+.1f} % in size relative to "
                    f"{reference}'s (similarity scale); a range bias in detection (ball radius, "
                    f"depth scale or intrinsics) — {tail}"
                )
            chauv_in = pair.chauvenet.inliers
            spw_c = pair.parent_from_child
            errors["raw-spw"] = relative_errors(pair.raw.a_from_b, pa, pb)
            if np.all(np.isfinite(mpw_raw.source_from[m])):
                errors["raw-mpw"] = relative_errors(mpw_raw.source_from[m], pa, pb)
            errors["spw"] = relative_errors(spw_c, pa, pb)
            errors["mpw"] = relative_errors(mpw_m, pa, pb)
            ref_from["spw"] = spw_c
            ref_from["mpw"] = mpw_m
            used["spw"] = used["mpw"] = int(chauv_in.sum())
            # Step 5: drop points whose error is larger under MPW than under SPW.
            if refine_rule == "paper":
                refine_in = chauv_in & (errors["mpw"] <= errors["spw"])
            else:
                excess = errors["mpw"] - errors["spw"]
                refine_in = chauv_in.copy()
                refine_in[np.flatnonzero(chauv_in)[chauvenet_outliers(excess[chauv_in])]] = False
            w = _pair_weights(pair.association) if point_weights == "covariance" else None
            try:
                final_fit = fit_masked(
                    pa,
                    pb,
                    w,
                    refine_in,
                    min_points=min_pair_points,
                    min_conditioning=min_conditioning,
                    label=f"MPW-refine {name} -> {reference}",
                )
                ref_from["mpw-refine"] = final_fit.a_from_b
            except CalibrationError as exc:
                warnings.append(f"{name}: MPW-based refinement not used ({exc}); keeping SPW")
                refine_in = chauv_in.copy()
                ref_from["mpw-refine"] = spw_c
            used["mpw-refine"] = int(refine_in.sum())
            errors["mpw-refine"] = relative_errors(ref_from["mpw-refine"], pa, pb)
            resid["spw"] = ResidualStats.of(spw_c, pa[chauv_in], pb[chauv_in])
            resid["mpw"] = ResidualStats.of(mpw_m, pa[chauv_in], pb[chauv_in])
            resid["mpw-refine"] = ResidualStats.of(
                ref_from["mpw-refine"], pa[refine_in], pb[refine_in]
            )
            raw_stats = ResidualStats.of(pair.raw.a_from_b, pa, pb)
            raw_mpw = errors.get("raw-mpw", np.full(pa.shape[0], np.nan))
            table7 = Table7(
                points=(int(pa.shape[0]), int(chauv_in.sum()), int(refine_in.sum())),
                mean_error_pct=(
                    _pct(raw_stats.mean_rel),
                    _pct(resid["spw"].mean_rel),
                    _pct(resid["mpw-refine"].mean_rel),
                ),
                stdev_pct=(
                    _pct(raw_stats.std_rel),
                    _pct(resid["spw"].std_rel),
                    _pct(resid["mpw-refine"].std_rel),
                ),
                mpw_mean_error_pct=(
                    _pct(float(np.mean(raw_mpw))),
                    _pct(resid["mpw"].mean_rel),
                ),
                mpw_stdev_pct=(
                    _pct(float(np.std(raw_mpw, ddof=1))),
                    _pct(resid["mpw"].std_rel),
                ),
            )
        sensors[name] = SensorCalibration(
            sensor=name,
            reference=reference,
            parent_frame=fids.get(reference, reference),
            child_frame=fids.get(name, name),
            method=final_method,
            ref_from_sensor=ref_from,
            points_used=used,
            residuals=resid,
            n_paths=int(mpw.n_paths[m]),
            stamps_ns=stamps,
            errors=errors,
            chauvenet_inliers=chauv_in,
            refine_inliers=refine_in,
            table7=table7,
            conditioning=conditioning,
            scale_vs_reference=scale_vs_ref,
            time_offset_ns=offsets.get(name),
            gross_inliers=None
            if pair is None
            else (
                pair.chauvenet.gross_inliers
                if pair.chauvenet.gross_inliers is not None
                else np.ones(pair.n_common, dtype=bool)
            ),
        )
    return sensors, uncalibrated


def calibrate_rig(
    tracks: Mapping[str, CentreTrack],
    reference: str,
    options: CalibrationOptions | None = None,
    *,
    frame_ids: Mapping[str, str] | None = None,
    depth_sensors: Sequence[str] = (),
    detector_radius_m: float | None = None,
    focal_px: Mapping[str, float] | None = None,
    lidar_sensors: Sequence[str] = (),
    scan_sensors: Sequence[str] = (),
    **overrides: Any,
) -> RigCalibration:
    """Calibrate every sensor relative to ``reference`` from per-sensor ball-centre tracks.

    ``options``: a :class:`calibrate.CalibrationOptions` (default: its defaults, the
    commands' too); ``overrides``: any of its fields by name, applied on top (e.g.
    ``method="spw"``); :meth:`CalibrationOptions.paper` is the paper's procedure.
    Stages: associate every sensor pair → gross-outlier gate and Chauvenet → SPW per
    pair → MPW over the transformation paths → MPW-based refinement → (``method=
    "joint"``) the joint solve started from MPW-refine → diagnostics (warnings, pair
    consistency). ``depth_sensors``: which tracks come from depth; ``detector_radius_m``:
    the ball radius the detector assumed (needed by the joint solve to estimate the
    radius or a depth scale); ``focal_px``: per camera, for residuals in pixels;
    ``frame_ids``: sensor → frame id for the outputs; ``lidar_sensors``: which tracks come
    from LiDAR sphere fits (the joint solve's 3D point model, see :func:`joint_solve`);
    ``scan_sensors``: which of them are 2D LiDARs with one hemisphere hypothesis per
    detection (the joint solve's cut-circle model, :mod:`calibrate.joint_scan`).
    """
    opt = (options or DEFAULTS).with_overrides(overrides)
    method, point_weights = opt.method, opt.point_weights
    if reference not in tracks:
        raise CalibrationError(
            f"reference sensor {reference!r} has no track (tracks: {', '.join(tracks) or 'none'})"
        )
    for key, track in tracks.items():
        if track.sensor != key:
            raise CalibrationError(f"track under key {key!r} is for sensor {track.sensor!r}")
    names: list[str] = [reference, *[s for s in tracks if s != reference]]
    if len(names) < 2:
        raise CalibrationError("calibration needs at least two sensors")
    fids = dict(frame_ids or {})
    warnings: list[str] = []
    if point_weights == "covariance":
        unweighted = [n for n in names if tracks[n].covariances_m2 is None]
        if unweighted and len(unweighted) < len(names):
            warnings.append(
                f"{', '.join(unweighted)}: no per-point covariances; every pair with "
                f"{'it' if len(unweighted) == 1 else 'them'} is fitted unweighted"
            )
    # 1 clocks → 2 pairs (association, gate, Chauvenet, SPW) → 3 MPW → 4 per-sensor
    # results and MPW refinement → 5 joint solve (method "joint") with its diagnostics
    clocked, offsets = _clock_stage(tracks, names, opt, warnings)
    pw = _pairwise_stage(clocked, names, opt, warnings)
    mpw_raw, mpw = _mpw_stage(pw, opt)
    sensors, uncalibrated = _sensor_stage(
        names, pw, mpw_raw, mpw, opt, offsets, fids, depth_sensors, warnings
    )
    joint_result: JointResult | None = None
    if method == "joint" and sensors:
        joint_result = _joint_stage(
            tracks,
            reference,
            sensors,
            pw.pairs,
            offsets,
            opt,
            depth_sensors,
            detector_radius_m,
            focal_px,
            warnings,
            lidar_sensors,
            scan_sensors,
        )
    if not sensors:
        raise CalibrationError(
            f"no sensor could be calibrated against {reference!r}: "
            + "; ".join(f"{s.parent}/{s.child}: {s.reason}" for s in pw.skipped)
        )
    parameters: dict[str, Any] = {
        "reference": reference,
        **opt.parameters(),
        "exact_all_paths_dp": mpw.exact_dp,
    }
    if method != "joint":
        del parameters["joint"]
    return RigCalibration(
        reference=reference,
        method=method,
        sensors=sensors,
        uncalibrated=uncalibrated,
        pairs=pw.pairs,
        skipped_pairs=pw.skipped,
        warnings=warnings,
        parameters=parameters,
        joint=joint_result,
    )


def _solve_dropping_failures(
    tracks: Mapping[str, CentreTrack],
    reference: str,
    names: list[str],
    warnings: list[str],
    left_out: dict[str, str],
    **kwargs: Any,
) -> JointResult:
    """:func:`joint_solve` on ``names``; a sensor the solve names in its error (too few
    usable detections, not connected, degenerate view) is left out (into ``left_out``,
    with the reason) and the rest solved again, with a warning. Raises when the reference
    itself is the problem."""
    todo = list(names)
    while True:
        try:
            return joint_solve({n: tracks[n] for n in todo}, reference, **kwargs)
        except CalibrationError as exc:
            culprits = [n for n in exc.sensors if n in todo[1:]]
            if not culprits or reference in exc.sensors or len(todo) - len(culprits) < 2:
                raise
            for n in culprits:
                warnings.append(f"{n}: left out of the joint solve ({exc})")
                left_out[n] = f"left out of the joint solve ({exc}); MPW-refine pose kept"
                todo.remove(n)
            kwargs["initial"] = {
                k: v for k, v in (kwargs.get("initial") or {}).items() if k not in culprits
            }


def _joint_stage(
    tracks: Mapping[str, CentreTrack],
    reference: str,
    sensors: dict[str, SensorCalibration],
    pairs: Mapping[tuple[str, str], PairResult],
    offsets: Mapping[str, int],
    cal: CalibrationOptions,
    depth_sensors: Sequence[str],
    detector_radius_m: float | None,
    focal_px: Mapping[str, float] | None,
    warnings: list[str],
    lidar_sensors: Sequence[str] = (),
    scan_sensors: Sequence[str] = (),
) -> JointResult | None:
    """Joint solve started from the MPW-refine poses (afresh when clocks are estimated);
    adds "joint" to every sensor it solved (in place). None, with a warning, when it
    fails for the reference (the other methods' results stand)."""
    from dataclasses import replace

    names = [reference, *sensors]
    initial = {n: s.ref_from_sensor.get("mpw-refine", s.final) for n, s in sensors.items()}
    pair_fits = {}
    for (a, b), pr in pairs.items():
        if a in names and b in names:
            inl = pr.chauvenet.inliers
            pa, pb = pr.association.points_a_m[inl], pr.association.points_b_m[inl]
            res_m = pa - (pb @ pr.parent_from_child[:3, :3].T + pr.parent_from_child[:3, 3])
            # effective sample size: consecutive residuals are correlated (shared biases)
            n_eff = max(int(inl.sum() / autocorrelation_time(res_m)), 1)
            pair_fits[(a, b)] = (
                pr.parent_from_child,
                n_eff,
                pr.chauvenet.fit.rms_m,
                pb.mean(axis=0),
                pr.chauvenet.fit.spread_m,
            )
    # the rig-level clock search range and gross-outlier gate hold for the joint solve too
    estimate_offsets = cal.time_offsets == "estimate"
    opts = replace(
        cal.joint,
        estimate_time_offsets=cal.joint.estimate_time_offsets or estimate_offsets,
        max_time_offset_ns=cal.max_time_offset_ns,
        gross_outlier_rel=cal.gross_outlier_rel,
    )
    # with clocks estimated, the pairs are checked afterwards, on those whose clocks the
    # joint solve left where the pairwise SPW had them
    left_out: dict[str, str] = {}
    try:
        result = _solve_dropping_failures(
            tracks,
            reference,
            names,
            warnings,
            left_out,
            detector_radius_m=detector_radius_m,
            depth_sensors=[n for n in depth_sensors if n in names],
            lidar_sensors=[n for n in lidar_sensors if n in names],
            scan_sensors=[n for n in scan_sensors if n in names],
            initial=initial,
            initial_time_offsets_ns=dict(offsets) if opts.estimate_time_offsets else None,
            focal_px=focal_px,
            pair_fits=None if opts.estimate_time_offsets else pair_fits,
            options=opts,
            min_pair_points=cal.min_pair_points,
            tolerance_ns=cal.tolerance_ns,
        )
    except CalibrationError as exc:
        # the sensors its error names (all, when it names the reference) keep a pose that
        # nothing checked; a failure that names no sensor leaves the statuses alone
        named = set(sensors) if reference in exc.sensors else set(exc.sensors) | set(left_out)
        marked = [n for n in sensors if n in named]
        warnings.append(
            f"joint solve not used ({exc}); keeping MPW-refine"
            + (f", unchecked: {', '.join(marked)} marked unreliable" if marked else "")
        )
        for name in named & set(sensors):
            why = left_out.get(
                name, f"the joint solve could not determine it ({exc}); MPW-refine pose kept"
            )
            sensors[name] = replace(sensors[name], unreliable=why)
        return None
    for name, why in left_out.items():
        if name in sensors:
            sensors[name] = replace(sensors[name], unreliable=why)
    if opts.estimate_time_offsets:
        moved = {
            n
            for n, js in result.sensors.items()
            if abs((js.time_offset_ns or 0) - offsets.get(n, 0)) > 2_000_000
        }
        comparable = {k: v for k, v in pair_fits.items() if not moved & set(k)}
        consistency, pair_warnings = pair_consistency(result.sensors, reference, comparable)
        result = replace(
            result, consistency=consistency, warnings=[*result.warnings, *pair_warnings]
        )
    for name, sc in list(sensors.items()):
        if name not in result.sensors:
            continue
        js = result.sensors[name]
        ref_from = dict(sc.ref_from_sensor)
        ref_from["joint"] = js.ref_from_sensor
        used = dict(sc.points_used)
        used["joint"] = js.n_used
        resid = dict(sc.residuals)
        pair = pairs.get((reference, name))
        errors = dict(sc.errors)
        if pair is not None:
            pa, pb = pair.association.points_a_m, pair.association.points_b_m
            inl = sc.chauvenet_inliers
            resid["joint"] = ResidualStats.of(js.ref_from_sensor, pa[inl], pb[inl])
            errors["joint"] = relative_errors(js.ref_from_sensor, pa, pb)
        sensors[name] = replace(
            sc,
            method="joint",
            ref_from_sensor=ref_from,
            points_used=used,
            residuals=resid,
            errors=errors,
            time_offset_ns=js.time_offset_ns if estimate_offsets else sc.time_offset_ns,
            unreliable=js.unreliable,
        )
    warnings.extend(result.warnings)
    warnings.extend(
        precision_warnings(
            result,
            tracks,
            lidar_sensors=set(lidar_sensors),
            scan_sensors=set(scan_sensors),
            radius_m=detector_radius_m,
        )
    )
    return result


def sensor_order(result: RigCalibration) -> Sequence[str]:
    """Reference first, then the calibrated sensors in input order."""
    return [result.reference, *result.sensors]
