"""The detection options (:class:`DetectConfig`), per-modality values
(:class:`PerModality`), and ``DetectConfig`` from a YAML file (``--detect-config``):
validation and the stage key.

The file is one YAML mapping whose keys are :class:`DetectConfig` field names; fields it
does not name keep their defaults. Values have the field's type: an integer, a number
(``.inf`` allowed), ``true``/``false``, or, for the per-modality fields
(:class:`PerModality`), a mapping of camera modality to number (``{rgb: 0.30, mono:
0.34}``) or a list of ``[modality, number]`` pairs; ``{}`` or ``[]`` empties it (turns
that feature off). Any other key or value is a one-line ``DetectError`` naming the file
and the key.

Each detection stage reads its own typed view of these options (``SilhouetteConfig``,
``VerifyConfig``, ... in the stage modules, :func:`stage_config`), with the per-modality
values resolved for the sensor's modality.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import typing
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, cast

from ballcal.detect.errors import DetectError
from ballcal.schemas.rig import Modality, SensorSpec

_T = TypeVar("_T")

CAMERA_MODALITIES = tuple(m for m in Modality if m.is_camera)
"""The modalities a :class:`PerModality` may name, in the order it lists them."""

_MODALITIES = tuple(m.value for m in CAMERA_MODALITIES)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


@dataclass(frozen=True, init=False)
class PerModality:
    """A number per camera :class:`~ballcal.schemas.rig.Modality` (a feature on for
    the modalities it names, with that value; off for the others), e.g.
    ``PerModality({Modality.MONO: 11.0})``. Keys are ``Modality`` members (or their
    names, converted); an unknown or non-camera modality, a modality twice or a value
    that is not a number raises ``DetectError``, so a typo cannot silently turn a
    feature off. Listed, compared and hashed in the order of ``Modality``."""

    items: tuple[tuple[Modality, float], ...]

    def __init__(
        self, values: Mapping[Modality, float] | Iterable[tuple[Modality, float]] = ()
    ) -> None:
        pairs = list(values.items()) if isinstance(values, Mapping) else list(values)
        out: dict[Modality, float] = {}
        for pair in pairs:
            if not (isinstance(pair, tuple | list) and len(pair) == 2):
                raise DetectError(f"per-modality value {pair!r}: expected (modality, number)")
            key, v = pair
            try:
                m = Modality(key)
            except ValueError:
                m = None
            if m is None or not m.is_camera:
                raise DetectError(f"unknown modality {key!r} (expected {', '.join(_MODALITIES)})")
            if m in out:
                raise DetectError(f"modality {m.value!r} twice")
            if not _number(v) or math.isnan(v):
                raise DetectError(f"{m.value}: expected a number, got {v!r}")
            out[m] = float(v)
        object.__setattr__(self, "items", tuple((m, out[m]) for m in CAMERA_MODALITIES if m in out))

    def get(self, modality: Modality) -> float | None:
        """The value for ``modality``, or None when the feature is off for it."""
        for m, v in self.items:
            if m is modality:
                return v
        return None

    def __iter__(self) -> Iterator[tuple[Modality, float]]:
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)

    def __repr__(self) -> str:
        return "PerModality({" + ", ".join(f"{m.value!r}: {v!r}" for m, v in self.items) + "})"


def _opt(default: _T, doc: str) -> _T:
    """A :class:`DetectConfig` field with its one-paragraph reference text (the options
    table of ``docs/detection.md``, :func:`options_table`)."""
    out: _T = field(default=default, metadata={"doc": doc})
    return out


def _pm(**values: float) -> PerModality:
    return PerModality({Modality(k): v for k, v in values.items()})


_DEFAULT_LARGE_MAX_RMS_PX = _pm(rgb=0.30, mono=0.34)
_DEFAULT_MAX_TANGENTIAL_GRADIENT = _pm(rgb=0.18, mono=0.18, ir=0.1)
_DEFAULT_LTS_FRACTION = _pm(ir=0.5)
_DEFAULT_SHADED_FIT = _pm(mono=11.0)
_DEFAULT_LIMB_CORRECTION = _pm(mono=14.0)
_DEFAULT_EDGE_MODEL = _pm(ir=5.5)
_DEFAULT_EDGE_MODEL_SHADING = _pm()
_DEFAULT_HOLDER_ARC = _pm(ir=6.0)


@dataclass(frozen=True)
class DetectConfig:
    """Tunables of :func:`detect.frame.detect_frame` (defaults are what the benchmarks
    report): the user-facing options, one flat set whose names are the keys of a
    ``--detect-config`` file. What each does is its field's ``doc`` (``options_table``,
    ``docs/detection.md``). Per-modality fields are :class:`PerModality`; a tuple of
    (modality, number) pairs or a mapping is converted (and validated) on construction.
    """

    max_refinements: int = _opt(
        48,
        "Work budget per frame: no new candidate is started once this many refinements "
        "(silhouette fits: each candidate's, its re-tries on an outer circle, the shading "
        "fit's, the two-peak retries) have been made; a frame with no candidate tried is "
        "`time_budget`. Work, not time: no result depends on the machine's load.",
    )
    max_candidates: int = _opt(
        10, "Candidates refined per coarse detector call (tracker, model, Hough ROI, Hough)."
    )
    min_inlier_fraction: float = _opt(
        0.5,
        "Fraction of the rim-like silhouette edges (all edges for depth: 0.45, fixed) "
        "that must be on the fitted cone.",
    )
    inlier_px: float = _opt(
        0.8,
        "Distance (px) from the cone within which a silhouette edge is an inlier "
        "(depth: 1.2 px, fixed).",
    )
    max_rms_px: float = _opt(
        0.28,
        "RMS silhouette residual (px) above which a fit is `poor_fit`, for balls up to "
        "30 px radius; larger balls get ×sqrt(r / 30 px) (depth: 1 px, fixed).",
    )
    min_contrast: float = _opt(
        6.0,
        "Median inside/outside contrast of the disc (grey levels; millimetres for depth) "
        "below which a candidate is `low_confidence`.",
    )
    onnx_min_confidence: float = _opt(
        0.35, "`auto`: model candidates below this confidence are dropped."
    )
    sigma_floor_px: float = _opt(
        0.05, "Smallest per-ray silhouette noise (px) assumed for the covariance."
    )
    depth_sigma_floor_m: float = _opt(
        0.0005, "Depth: smallest per-pixel range noise (m) assumed for the sphere fit."
    )
    depth_inlier_m: float = _opt(
        0.015, "Depth: distance (m) from the sphere within which a depth pixel is an inlier."
    )
    track_max_misses: int = _opt(
        4, "Frames without a detection after which the tracked circle is no longer tried."
    )
    good_quality: float = _opt(
        0.7,
        "A fit at least this good (inlier fraction × contrast factor × seen fraction; "
        "depth: the fraction of the depth pixels on the sphere) ends the search; a poorer "
        "one is kept only if the later candidates find nothing better.",
    )
    max_arc_gap_deg: float = _opt(
        150.0,
        "Largest angular gap (degrees) between silhouette inliers (a corner or a straight "
        "edge fits a short arc only); above it the gap search (`gap_search_px`) runs.",
    )
    large_ball_px: float = _opt(
        11.0,
        "Intensity-camera circles at least this large (px) may leave a gap up to "
        "`large_max_arc_gap_deg` and have the RMS bound `large_max_rms_px`.",
    )
    large_max_arc_gap_deg: float = _opt(
        210.0,
        "Largest inlier gap (degrees) of a large circle: a shaded ball's dark side against "
        "a background of its grey hides up to half its rim.",
    )
    large_max_rms_px: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_LARGE_MAX_RMS_PX,
        "RMS bound (px, ×sqrt(r / 30 px) above 30 px) of large circles, per modality, "
        "instead of `max_rms_px` (rgb: JPEG q90's 8×8 blocks move the edge points).",
    )
    max_tangential_gradient: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_MAX_TANGENTIAL_GRADIENT,
        "Largest median |sin| of the angle between the image gradient and the radial "
        "direction at the inliers: a circle fitted to straight edges or a box's corner "
        "keeps their gradient directions. Modalities not named skip the check.",
    )
    min_hint_similarity: float = _opt(
        110.0,
        "rgb with a colour hint: median hue similarity (0-255) inside the disc "
        "(overexposure-aware) below which it is `low_confidence`.",
    )
    min_contrasted_rays: float = _opt(
        0.65,
        "Fraction of rays whose inside and outside differ by more than `min_contrast` "
        "(a filled disc differs on most of them).",
    )
    min_edge_strength: float = _opt(
        0.5,
        "Intensity cameras: an edge point is rim-like when its gradient peak is at least "
        "this × the 90th percentile over the rays (or it steps off a plateau, "
        "`max_inner_ramp`).",
    )
    min_rim_fraction: float = _opt(
        0.35, "Intensity cameras: fraction of all rays that must be on the cone."
    )
    max_inner_ramp: float = _opt(
        0.2,
        "An edge point steps off a plateau (rim-like) when the profile changes from 4σ to "
        "2σ inside it by at most this × the step across it.",
    )
    min_circle_rays: float = _opt(
        0.5,
        "Fraction of the 48 first-pass rays on the 2D circle (RANSAC) for a candidate to "
        "be refined further (`not_found` otherwise).",
    )
    min_rim_fraction_round: float = _opt(
        0.25,
        "`min_rim_fraction` when the inliers leave no gap over `round_gap_deg`: a ball "
        "seen all round, the rest of its rim the background's grey.",
    )
    round_gap_deg: float = _opt(
        90.0, "Largest inlier gap (degrees) for `min_rim_fraction_round` to apply."
    )
    second_edge_min_radius_px: float = _opt(
        20.0,
        "A model candidate at least this large (px) whose rays' strongest edges fit no "
        "circle is tried on each ray's two strongest edges (a large ball against a wall "
        "of its brightness); `.inf` turns it off.",
    )
    shaded_fit: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_SHADED_FIT,
        "Modalities (with the smallest circle radius, px) for which a frame whose "
        "candidates all failed has its best model or tracker candidates located by the "
        "shading of a matte sphere (a ball whose dark side has the background's grey). "
        "`{}` turns it off.",
    )
    shaded_blur_px: float = _opt(1.0, "Shading fit: the camera's blur σ (px) it assumes.")
    shaded_max_per_frame: int = _opt(2, "Shading fits tried per frame at most.")
    shaded_max_residual: float = _opt(
        2.0,
        "Shading fit: largest robust residual, × the background ring's own, for the "
        "shaded disc to explain the window.",
    )
    shaded_min_shading: float = _opt(
        1.0, "Shading fit: smallest diffuse gain, × the ambient level (strong shading)."
    )
    shaded_min_rim_fraction: float = _opt(
        0.25, "`min_rim_fraction` of a circle located by the shading fit."
    )
    shaded_max_tangential_gradient: float = _opt(
        0.3, "Smallest `max_tangential_gradient` of a circle located by the shading fit."
    )
    gap_search_px: float = _opt(
        1.5,
        "Intensity cameras, a fit whose inliers leave a gap over `max_arc_gap_deg`: the "
        "rays without an inlier are searched again within ± this (px) of the fitted circle "
        "for a weaker rim-like edge; 0 turns it off.",
    )
    outer_rim_px: float = _opt(
        4.0,
        "Intensity cameras: the rays an accepted fit does not cover are searched up to "
        "this far (px) outside it for a rim (an inner shading contour was fitted); 0 "
        "turns it off.",
    )
    limb_correction: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_LIMB_CORRECTION,
        "Modalities (with the smallest circle radius, px) whose accepted fit's gradient "
        "peaks are moved by the limb shift read from each profile.",
    )
    edge_model: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_EDGE_MODEL,
        "Modalities (with the smallest circle radius, px) whose accepted silhouette is "
        "relocated by the per-ray edge model (a limb-darkened rim convolved with a "
        "Gaussian; colour images on their luma); others keep the gradient peaks.",
    )
    edge_model_window_px: float = _opt(
        4.0, "Edge model: profile half-length (px) around the circle."
    )
    edge_model_search_px: float = _opt(
        1.5, "Edge model: candidate edges within ± this (px) of the circle."
    )
    edge_model_ramp: bool = _opt(False, "Edge model: add a linear inside term.")
    edge_model_shading: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_EDGE_MODEL_SHADING,
        "Modalities (with the smallest circle radius, px) whose accepted silhouette is "
        "relocated by the shaded edge model: the inside of every rim profile shaded by "
        "one Lambertian fit over the whole ball (one light, one albedo; colour on its "
        "luma), each ray's own levels inside and outside; before `edge_model`.",
    )
    edge_model_step_px: float = _opt(0.5, "Edge model: profile sample spacing (px).")
    edge_model_min_rays: float = _opt(
        0.5, "Edge model: fraction of the rim rays that must be located."
    )
    edge_model_min_inliers: float = _opt(
        0.8,
        "Edge model: the refitted cone's inliers, as a fraction of the verified fit's, "
        "for the model's silhouette to replace it.",
    )
    edge_model_max_shift_px: float = _opt(
        0.5, "Edge model: largest median move (px) of the edges from the gradient peaks."
    )
    depth_bleed_min_px: float = _opt(
        1.5,
        "Depth: a silhouette cone wider than the depth sphere's by at least this (px; "
        "structured-light edge bleeding) has the sphere refitted on the disc shrunk by "
        "the estimate, which then gives the centre alone.",
    )
    depth_max_bleed_px: float = _opt(
        6.0, "Depth: a wider bleed estimate (px) is `radius_inconsistent`."
    )
    trim_sigmas: float = _opt(
        2.5,
        "Intensity cameras, a fit whose RMS fails: refitted without the inliers beyond "
        "this many robust σ (1.4826 × MAD) of the residuals (the rays a holder crossing "
        "the rim touches); also trims the edge model's rays. 0 turns it off.",
    )
    trim_floor_px: float = _opt(0.08, "Trim: smallest robust σ (px).")
    trim_keep: float = _opt(0.75, "Trim: fraction of the inliers the trimmed fit must keep.")
    # --- robust cone fit (holders crossing the rim)
    lts_fraction: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_LTS_FRACTION,
        "Modalities whose silhouette cone is refitted by least trimmed squares, with "
        "the fraction of its inliers the fit is on (the rest cannot move it: a holder's "
        "edges along the rim), then on those within `trim_sigmas` of its σ. IR only: a "
        "lit mono rim's edges lie 0.2-0.3 px inside on its lit side, and rgb's JPEG "
        "chroma gives its rim an outward tail, which the trimmed fit takes for a holder "
        "(rgb: +0.06 % range at 4-8 m). `{}` turns it off.",
    )
    # --- holder arc (a holder crossing the rim: detect.repair.holder_cone)
    holder_arc: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        _DEFAULT_HOLDER_ARC,
        "Modalities whose silhouette is tested for a holder's arc, with the test's "
        "threshold z: an arc of neighbouring rays whose mean residual against the cone "
        "fitted to the other rays is more than z standard errors off — outside (a stick, "
        "fingers or a palm beside the rim), or over 0.5 px inside (in front of it) — is "
        "left out of the cone and of the centre stage's refits (repairs `holder_arc`, "
        "`holder_centre`). IR only: on rgb (z 4) the hand row's median range error "
        "goes 0.252 → 0.216 %, but the chroma-dominated dark side of a clean ball reads "
        "as such an arc (worst plain frame 0.59 → 0.98 %; lab4 mono worst 0.224 → "
        "0.239°); on mono (z 5) the stick and hand rows lost a frame each. `{}` turns "
        "it off.",
    )
    holder_arc_max_fraction: float = _opt(
        0.5, "Holder arc: the largest fraction of the silhouette's inliers it may leave out."
    )
    two_peak_retry: bool = _opt(
        True,
        "Intensity cameras: a model or tracker candidate rejected for too few rays on "
        "the cone or its RMS is tried again, once every other stage has failed, on each "
        "ray's better of its two strongest edges, then on the best of those and its "
        "innermost significant edge (texture right behind the ball).",
    )

    # ---- real-footage scenes: clipped rims (detect/clipped.py, ClipConfig; also
    # edge_model_min_inliers, sigma_floor_px) and flat depth (detect/centre.py flat_depth)
    clip_blur_px: PerModality = _opt(  # noqa: RUF009 (PerModality is frozen)
        PerModality({}),
        "Modalities with the camera's lens blur σ (px, measured on its unclipped edges) "
        "for the clipped-edge model, which relocates an accepted fit whose rim is clipped "
        "(an overexposed ball): the blurred step cut at the clip level, whose ramp below "
        "the clip says how far above it the ball was. Grey images only. A modality not "
        "named has its blur estimated (`clip_estimate_blur`: from the log's first "
        "clipped balls by `ballcal detect`, per frame otherwise).",
    )
    clip_estimate_blur: bool = _opt(
        True,
        "Clipped-edge model on the grey-image modalities without a `clip_blur_px`: the "
        "blur σ is estimated — by `ballcal detect` jointly over the first clipped balls "
        "of the sensor's log (a first pass), by a frame alone otherwise — as the σ whose "
        "clipped-step fit has the least residual (weakly identified: the range stays "
        "uncertain by a few percent and the detection is flagged `rim_clipped`). False: "
        "such rims keep the gradient peaks or the edge model (the range reads 3-5 % "
        "short), flagged too.",
    )
    clip_blur_estimated: bool = _opt(
        False,
        "The `clip_blur_px` values were estimated, not measured: detections located with "
        "them are flagged `rim_clipped` like those with a blur estimated per frame. "
        "`ballcal detect` sets it in a sensor's `detect:` block with the blur its first "
        "pass estimated.",
    )
    clip_margin: float = _opt(
        6.0,
        "Clipped-edge model: pixels within this many grey levels of 255 are clipped "
        "(censored: the model must reach the clip there).",
    )
    depth_min_curvature_sigmas: float = _opt(
        3.0,
        "Depth: the depth pixels must lie farther from their best plane than from the "
        "fitted sphere (sums of squares) by this many × sqrt(2 / N) of the sphere's (N "
        "pixels), else `low_confidence`: beyond the range where the depth noise exceeds "
        "the ball's relief a wall fits the sphere as well. 0 turns it off.",
    )
    clip_min_rays: float = _opt(
        0.5,
        "Clipped-edge model: the fraction of the rim rays whose inside is clipped for the "
        "model to replace the fit's silhouette.",
    )

    # ---- rgbd fusion (detect/rgbd.py, RgbdConfig; also depth_inlier_m, depth_sigma_floor_m)
    rgbd_disc_fraction: float = _opt(
        0.6,
        "rgbd: the depth pixels fitted lie within this fraction (0.1-1) of the colour "
        "cone's half-angle of its axis (the colour circle shrunk: the rim's pixels and the "
        "depth image's own, bled silhouette are left out).",
    )
    rgbd_max_points: int = _opt(
        800, "rgbd: about this many depth pixels are fitted at most (a regular lattice)."
    )
    rgbd_min_points: int = _opt(
        8, "rgbd: fewer valid depth pixels (at least 6) than this and the depth part fails."
    )
    rgbd_min_inlier_fraction: float = _opt(
        0.6,
        "rgbd: the depth sphere must explain at least this fraction of the depth pixels, "
        "else the depth part fails (the colour part alone).",
    )
    rgbd_bearing_gate_sigma: float = _opt(
        6.0,
        "rgbd: a depth centre more than this many σ off the colour ray has the colour "
        "used as a bearing only (no range).",
    )
    rgbd_range_gate_sigma: float = _opt(
        4.0,
        "rgbd: colour and depth ranges more than this many σ apart (a depth scale or a "
        "radius off) have the colour used as a bearing only.",
    )
    rgbd_max_off_ray_radii: float = _opt(
        0.5,
        "rgbd: a depth centre farther off the colour ray than this many ball radii is "
        "another surface: the colour part alone.",
    )

    def __post_init__(self) -> None:
        # the stages' views of this config (stage_config); not a field: not compared
        object.__setattr__(self, "_stage_views", {})
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type in ("PerModality", PerModality) and not isinstance(v, PerModality):
                try:
                    object.__setattr__(self, f.name, PerModality(v))
                except DetectError as exc:
                    raise DetectError(f"detect option {f.name!r}: {exc}") from None


_S = TypeVar("_S")


def stage_config(cls: type[_S], cfg: DetectConfig, modality: Modality) -> _S:
    """The stage config ``cls`` (a frozen dataclass whose fields are named like
    :class:`DetectConfig`'s) with the values of ``cfg``, the per-modality ones resolved
    for ``modality`` (``None``: off for it). Built once per config, class and modality
    (kept on the config object: a frame's detection asks for five)."""
    views: dict[tuple[type[Any], Modality], Any] = cfg.__dict__["_stage_views"]
    key = (cls, modality)
    out = views.get(key)
    if out is None:
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cast(Any, cls)):
            v = getattr(cfg, f.name)
            values[f.name] = v.get(modality) if isinstance(v, PerModality) else v
        out = views[key] = cls(**values)
    return cast(_S, out)


@functools.cache
def _field_types() -> dict[str, str]:
    hints = typing.get_type_hints(DetectConfig)
    out: dict[str, str] = {}
    for f in dataclasses.fields(DetectConfig):
        t = hints[f.name]
        out[f.name] = t.__name__ if isinstance(t, type) and typing.get_origin(t) is None else str(t)
    return out


PAIRS = "PerModality"
"""How :func:`_field_types` names the per-modality fields."""


def _value(origin: str, key: str, kind: str, v: Any) -> Any:
    def bad(expected: str) -> DetectError:
        return DetectError(f"{origin}: detect option {key!r}: expected {expected}, got {v!r}")

    if kind == "bool":
        if not isinstance(v, bool):
            raise bad("true or false")
        return v
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad("an integer")
        return v
    if kind == "float":
        if not _number(v) or math.isnan(v):
            raise bad("a number")
        return float(v)
    if kind == PAIRS:
        expected = f"a mapping of modality ({', '.join(_MODALITIES)}) to a number"
        if isinstance(v, Mapping):
            items = list(v.items())
        elif isinstance(v, list) and all(isinstance(p, list) and len(p) == 2 for p in v):
            items = [(p[0], p[1]) for p in v]
        else:
            raise bad(expected)
        seen: set[str] = set()
        pairs: list[tuple[str, float]] = []
        for m, x in items:
            if m not in _MODALITIES:
                raise DetectError(
                    f"{origin}: detect option {key!r}: unknown modality {m!r} "
                    f"(expected {', '.join(_MODALITIES)})"
                )
            if m in seen:
                raise DetectError(f"{origin}: detect option {key!r}: modality {m!r} twice")
            if not _number(x) or math.isnan(x):
                raise DetectError(
                    f"{origin}: detect option {key!r}: {m}: expected a number, got {x!r}"
                )
            seen.add(m)
            pairs.append((str(m), float(x)))
        return PerModality([(Modality(m), x) for m, x in pairs])
    raise DetectError(
        f"{origin}: detect option {key!r} cannot be set from a file"
    )  # pragma: no cover


def parse_detect_config(
    data: Any, origin: str = "<detect config>", base: DetectConfig | None = None
) -> DetectConfig:
    """``base`` (default: the defaults) with the fields of the mapping ``data`` (a parsed
    YAML document; ``None``, an empty file, changes nothing) validated and applied."""
    cfg = base or DetectConfig()
    if data is None:
        return cfg
    if not isinstance(data, Mapping):
        raise DetectError(
            f"{origin}: expected a mapping of detect option names to values, "
            f"got {type(data).__name__}"
        )
    types = _field_types()
    changes: dict[str, Any] = {}
    for key, v in data.items():
        if not isinstance(key, str) or key not in types:
            near = difflib.get_close_matches(str(key), list(types), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise DetectError(f"{origin}: unknown detect option {key!r}{hint}")
        changes[key] = _value(origin, key, types[key], v)
    out = dataclasses.replace(cfg, **changes)
    from ballcal.detect.rgbd import rgbd_options  # here: detect.rgbd imports this module

    try:  # the rgbd options are checked for range too
        rgbd_options(out)
    except DetectError as exc:
        raise DetectError(f"{origin}: {exc}") from None
    return out


def load_detect_config(path: str | Path) -> DetectConfig:
    """The :class:`DetectConfig` of a YAML file (see the module docstring); a one-line
    ``DetectError`` naming the file for an unreadable file, bad YAML or a bad option."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DetectError(f"{p}: cannot read the detect config ({exc.__class__.__name__})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise DetectError(f"{p}: not valid YAML: {exc.problem or 'syntax error'}{where}") from exc
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        raise DetectError(f"{p}: not valid YAML ({type(exc).__name__})") from exc
    return parse_detect_config(data, str(p))


def config_overrides(cfg: DetectConfig | None) -> dict[str, Any]:
    """The fields of ``cfg`` that differ from the defaults, JSON-ready (pairs as
    ``[modality, value]`` lists), sorted: what a detection result depends on besides
    the code (the pipeline's detect-stage key; equal configs give equal dicts)."""
    if cfg is None:
        return {}
    default = DetectConfig()
    out: dict[str, Any] = {}
    for f in sorted(dataclasses.fields(DetectConfig), key=lambda f: f.name):
        v = getattr(cfg, f.name)
        if v != getattr(default, f.name):
            out[f.name] = [[m.value, x] for m, x in v] if isinstance(v, PerModality) else v
    return out


def options_table() -> str:
    """The Markdown table of every option (name, type, default, what it does) that
    ``docs/detection.md`` holds (a test keeps the two equal)."""
    rows = ["| option | type | default | what it does |", "|---|---|---|---|"]
    types = _field_types()
    default = DetectConfig()
    for f in dataclasses.fields(DetectConfig):
        v = getattr(default, f.name)
        kind = types[f.name]
        if isinstance(v, PerModality):
            shown = "{" + ", ".join(f"{m.value}: {x:g}" for m, x in v) + "}" if len(v) else "{}"
            kind = "modality → number"
        elif isinstance(v, bool):
            shown = str(v).lower()
        else:
            shown = f"{v:g}" if isinstance(v, float) else str(v)
        rows.append(f"| `{f.name}` | {kind} | `{shown}` | {f.metadata['doc']} |")
    return "\n".join(rows)


def sensor_config(base: DetectConfig | None, sensor: SensorSpec) -> DetectConfig | None:
    """The options ``sensor`` is detected with: ``base`` (the run's ``--detect-config``;
    None: the defaults) with the sensor's ``detect:`` block from the rig applied over it
    (``base`` itself when the sensor has none).

    The block takes the keys and values of a ``--detect-config`` file; a per-modality
    option may also be a plain number, which sets it for this sensor's modality (an
    ``rgbd`` sensor names its streams instead: ``{rgb: x, depth: y}``). A bad key or value
    is a one-line ``DetectError`` naming the sensor. Built once per base and block."""
    if not sensor.detect:
        return base
    block = json.dumps(sensor.detect, sort_keys=True, allow_nan=True)
    return _sensor_config(base or DetectConfig(), sensor.name, sensor.modality, block)


@functools.lru_cache(maxsize=256)
def _sensor_config(
    base: DetectConfig, name: str, modality: Modality, block_json: str
) -> DetectConfig:
    origin = f"rig sensor {name!r}: detect"
    types = _field_types()
    data: dict[str, Any] = {}
    for key, v in json.loads(block_json).items():
        if types.get(key) == PAIRS and _number(v):
            if modality is Modality.RGBD:
                raise DetectError(
                    f"{origin}: detect option {key!r}: an rgbd sensor has two streams; "
                    f"give a mapping of stream modality to number (e.g. {{rgb: {v}, "
                    f"depth: {v}}}), got {v!r}"
                )
            values = dict(getattr(base, key))
            values[modality] = float(v)
            v = [[m.value, x] for m, x in PerModality(values)]
        data[key] = v
    return parse_detect_config(data, origin, base=base)
