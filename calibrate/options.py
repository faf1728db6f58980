"""The calibration's options: one typed object, the single source of every default.

``calibrate_rig``, ``ballcal calibrate``, ``ballcal run``, ``ballcal demo`` and the
benches take their defaults from :class:`CalibrationOptions`; the paper's procedure as
published is :meth:`CalibrationOptions.paper`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from ballcal.calibrate.allpaths import LengthWeights
from ballcal.calibrate.combine import COMBINE_METHODS
from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.joint import JointOptions
from ballcal.calibrate.paths import PATH_STRATEGIES
from ballcal.calibrate.spw import MIN_CONDITIONING
from ballcal.calibrate.tracks import ASSOCIATION_MODES

METHODS = ("spw", "mpw", "mpw-refine", "joint")
PAIRWISE_MODES = ("invert", "both")
REFINE_RULES = ("paper", "chauvenet")
POINT_WEIGHTS = ("covariance", "none")
TIME_OFFSET_MODES = ("none", "estimate")


@dataclass(frozen=True)
class CalibrationOptions:
    """Every option of :func:`calibrate.calibrate_rig`, validated on construction.

    ``method``: the final result — "joint" (the joint solve, default), or the paper's
    "spw" / "mpw" / "mpw-refine" (all are computed: the joint solve starts from them).
    ``paths``: a :func:`calibrate.paths.select_paths` strategy ("all", "max-length:L",
    "length2", "longest", "n-length3", "direct"). ``combine``: "svd" | "euler" |
    "quaternion". ``tolerance_ns``: max time difference of associated samples.
    ``association``: "interpolate" (the later sensor of a pair interpolated to the
    earlier one's stamps; default), "stamps" (nearest, the paper's) or "frame-index".
    ``pairwise``: "invert" (match each pair once) or "both". ``point_weights``:
    "covariance" (1 / (tr Σₐ + tr Σ_b)) or "none". ``length_weights``: per-path weight by
    path length (None = the paper's uniform, "per-length", or a callable).
    ``min_pair_points``: pairs with fewer common samples are skipped.
    ``min_conditioning``: σ₂/σ₁ below which a pair is refused as collinear.
    ``refine_rule``: MPW-based removal — "chauvenet" (only outlying excess e_MPW − e_SPW;
    default) or "paper" (every point with e_MPW > e_SPW). ``gross_outlier_rel``: drop
    points with relative error above this under a RANSAC consensus fit before Chauvenet
    (None: the paper's procedure). ``time_offsets``: "estimate" each sensor's clock
    offset (within ±``max_time_offset_ns``) or "none". ``joint``: the joint solve's own
    options (:class:`calibrate.JointOptions`); its clock search range and gross-outlier
    gate are taken from ``max_time_offset_ns`` and ``gross_outlier_rel`` here, and
    ``time_offsets="estimate"`` estimates the clocks in the joint solve too.
    """

    method: str = "joint"
    paths: str = "all"
    combine: str = "svd"
    tolerance_ns: int = 5_000_000
    chauvenet_iterations: int = 2
    association: str = "interpolate"
    pairwise: str = "invert"
    point_weights: str = "covariance"
    length_weights: LengthWeights = None
    min_pair_points: int = 6
    min_conditioning: float = MIN_CONDITIONING
    refine_rule: str = "chauvenet"
    gross_outlier_rel: float | None = 0.05
    time_offsets: str = "none"
    max_time_offset_ns: int = 100_000_000
    joint: JointOptions = field(default_factory=JointOptions)

    def __post_init__(self) -> None:
        def one_of(name: str, value: str, allowed: tuple[str, ...]) -> None:
            if value not in allowed:
                raise CalibrationError(
                    f"unknown {name} {value!r}: expected one of {', '.join(allowed)}"
                )

        one_of("method", self.method, METHODS)
        one_of("combine method", self.combine, COMBINE_METHODS)
        if self.paths.partition(":")[0] not in {s.partition(":")[0] for s in PATH_STRATEGIES}:
            raise CalibrationError(
                f"unknown path strategy {self.paths!r}: expected one of "
                f"{', '.join(PATH_STRATEGIES)}"
            )
        one_of("association mode", self.association, ASSOCIATION_MODES)
        one_of("pairwise mode", self.pairwise, PAIRWISE_MODES)
        one_of("refine rule", self.refine_rule, REFINE_RULES)
        one_of("point weighting", self.point_weights, POINT_WEIGHTS)
        one_of("time_offsets", self.time_offsets, TIME_OFFSET_MODES)
        for name in ("tolerance_ns", "chauvenet_iterations", "max_time_offset_ns"):
            if getattr(self, name) < 0:
                raise CalibrationError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.min_pair_points < 1:
            raise CalibrationError(f"min_pair_points must be >= 1, got {self.min_pair_points}")
        if not (math.isfinite(self.min_conditioning) and self.min_conditioning >= 0):
            raise CalibrationError(
                f"min_conditioning must be a finite number >= 0, got {self.min_conditioning}"
            )
        if self.gross_outlier_rel is not None and not (
            math.isfinite(self.gross_outlier_rel) and self.gross_outlier_rel > 0
        ):
            raise CalibrationError(
                f"gross_outlier_rel must be > 0 or None, got {self.gross_outlier_rel}"
            )
        if not isinstance(self.joint, JointOptions):
            raise CalibrationError(
                f"joint options must be a JointOptions, got {type(self.joint).__name__}"
            )

    @classmethod
    def paper(cls, **overrides: Any) -> CalibrationOptions:
        """The paper's procedure as published: MPW-refine final, nearest-stamp pairing, no
        gross-outlier gate, unweighted SPW, every point with e_MPW > e_SPW removed."""
        base = cls(
            method="mpw-refine",
            association="stamps",
            refine_rule="paper",
            gross_outlier_rel=None,
            point_weights="none",
        )
        return base.with_overrides(overrides)

    def with_overrides(self, overrides: Mapping[str, Any]) -> CalibrationOptions:
        """A copy with ``overrides`` (option name → value); an unknown name is a
        :class:`CalibrationError` listing the known ones."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise CalibrationError(
                f"unknown calibration option(s) {', '.join(unknown)}; expected "
                f"{', '.join(sorted(known))}"
            )
        return replace(self, **dict(overrides)) if overrides else self

    def parameters(self) -> dict[str, Any]:
        """The options as JSON-ready values (a callable length weighting as "custom")."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "joint":
                v = {g.name: getattr(v, g.name) for g in fields(v)}
            elif f.name == "length_weights" and not isinstance(v, str | None):
                v = "custom"
            out[f.name] = v
        return out


DEFAULTS = CalibrationOptions()
"""The default options (what ``ballcal calibrate`` / ``run`` / ``demo`` use)."""
