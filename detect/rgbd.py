"""RGB-D cameras as one sensor: the colour circle selects the depth pixels, and the centre
fuses the colour bearing with the depth sphere fit by their covariances.

An ``rgbd`` sensor (``schemas.rig.Modality.RGBD``) has a colour stream and a depth stream
registered to it: the same pinhole, the same pixels, one pose. Per frame:

1. **Colour part.** :func:`detect.frame.detect_frame` on the colour image (the sensor's
   colour view, :func:`schemas.rig.rgbd_streams`): the ball's circle and the cone fit's
   centre with its 3×3 covariance, precise across the line of sight (the bearing) and
   less so along it (a size-based range).
2. **Depth part.** A sphere of the rig's radius fitted
   (:func:`detect.geometry.fit_sphere_known_radius`) to the depth pixels whose rays lie
   inside the colour cone narrowed to ``rgbd_disc_fraction`` of its half-angle (the colour
   circle shrunk, exact for an off-axis ball): the colour part chooses the pixels, so the
   depth image's own silhouette — fattened by structured-light edge bleeding, merged with a
   holder or a background at a similar depth — never enters, nor do the rim's pixels, where
   the surface turns away and the depth noise along the ray biases the fit. Its covariance
   is precise along the line of sight (the range), and correlates the range with the
   lateral position.
3. **Fusion.** The information-form mean of the two: ``Σ = (Σc⁻¹ + Σd⁻¹)⁻¹``,
   ``c = Σ (Σc⁻¹ cc + Σd⁻¹ cd)``. Before it, two gates compare the parts: the depth centre's
   offset from the colour ray (in σ of the two covariances across the ray) and their
   difference in range (in σ along it). Outside either (a depth scale fault or a radius
   that is not the ball's puts the ranges apart; a far ball's small depth cap fixes the
   sphere's lateral position poorly), the colour part enters as a bearing only: its
   information across the ray, none along it. The range is then the depth part's on the
   colour ray (through the sphere fit's range–lateral correlation), so the centre stays a
   depth measurement, the model the calibration's depth scale expects. A depth centre more
   than half a ball radius off the colour ray is another surface: the colour part alone.

When the colour detector rejects the frame, the depth detector runs on the depth image
(:func:`detect_frame` on the depth view, with its own tracker) and its centre is the
frame's; when the depth part fails, the colour part is. The observation's ``detail`` (a
detected frame's ``reject_detail`` in the centres log) says which: ``rgbd fused``,
``rgbd fused, colour bearing only: ...``, ``rgbd colour only: ...`` or
``rgbd depth only: ...``, with the reason the other part failed.

Depends on ``schemas`` and the public API of :mod:`detect.frame` and
:mod:`detect.geometry` only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle, depth_to_m
from ballcal.detect.config import sensor_config, stage_config
from ballcal.detect.errors import DetectError
from ballcal.detect.frame import (
    DetectConfig,
    Observation,
    TrackState,
    detect_frame,
    reason_name,
)
from ballcal.detect.geometry import (
    SphereFit,
    fit_sphere_known_radius,
    lattice_nodes,
    lattice_step,
    pixels_to_normalized,
)
from ballcal.detect.onnx_model import OnnxDetector
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, SensorSpec, rgbd_streams

F64 = npt.NDArray[np.float64]

PARTS = ("fused", "bearing", "colour", "depth")
"""What an rgbd centre is made of: both parts fused, the colour part as a bearing fused with
the depth part's range, the colour part alone, the depth part alone."""


_LABELS = {
    "rgbd fused, colour bearing only": "bearing",
    "rgbd fused": "fused",
    "rgbd colour only": "colour",
    "rgbd depth only": "depth",
}


def part_of(detail: str) -> str:
    """The :data:`PARTS` entry a detected rgbd frame's ``detail`` names (``""`` for any
    other detail): what the centre is made of, as the centres log records it."""
    for label, part in _LABELS.items():  # the longer label first
        if detail == label or detail.startswith(label + ":"):
            return part
    return ""


@dataclass(frozen=True)
class RgbdConfig:
    """Tunables of the rgbd fusion (the per-stream detectors take the rest of
    :class:`DetectConfig`): the ``rgbd_*`` options of :class:`DetectConfig` and its depth
    sphere fit's ``depth_inlier_m`` / ``depth_sigma_floor_m``, the fields named alike
    (``detect.config.stage_config(RgbdConfig, cfg, Modality.RGBD)``; a ``--detect-config``
    file sets them). Checked for range on construction (``DetectError``).

    ``rgbd_disc_fraction``: the depth pixels used lie within this fraction of the colour
    cone's half-angle of its axis (see :func:`depth_on_disc`); ``rgbd_max_points``: about
    this many depth pixels are fitted at most (a regular lattice over the disc);
    ``rgbd_min_points``: fewer valid depth pixels than this and the depth part fails;
    ``rgbd_min_inlier_fraction``: the sphere must explain at least this share of them;
    ``depth_inlier_m`` / ``depth_sigma_floor_m``: the sphere fit's inlier band and
    per-pixel σ floor; ``rgbd_bearing_gate_sigma``: the depth centre may lie at most this
    many σ off the colour ray, ``rgbd_range_gate_sigma``: the two ranges may differ by at
    most this many σ, before the colour is used as a bearing only;
    ``rgbd_max_off_ray_radii``: a depth centre farther off the colour ray than this many
    ball radii is another surface (the colour part alone).
    """

    rgbd_disc_fraction: float = 0.6
    rgbd_max_points: int = 800
    rgbd_min_points: int = 8
    rgbd_min_inlier_fraction: float = 0.6
    depth_inlier_m: float = 0.015
    depth_sigma_floor_m: float = 0.0005
    rgbd_bearing_gate_sigma: float = 6.0
    rgbd_range_gate_sigma: float = 4.0
    rgbd_max_off_ray_radii: float = 0.5

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> DetectError:
            return DetectError(
                f"detect option {name!r}: expected {expected}, got {getattr(self, name)!r}"
            )

        if not 0.1 <= self.rgbd_disc_fraction <= 1.0:
            raise bad("rgbd_disc_fraction", "a number from 0.1 to 1")
        if self.rgbd_min_points < 6:
            raise bad("rgbd_min_points", "an integer of at least 6")
        if self.rgbd_max_points < self.rgbd_min_points:
            raise bad("rgbd_max_points", f"at least rgbd_min_points ({self.rgbd_min_points})")
        if not 0.0 < self.rgbd_min_inlier_fraction <= 1.0:
            raise bad("rgbd_min_inlier_fraction", "a number above 0, at most 1")
        for name in ("rgbd_bearing_gate_sigma", "rgbd_range_gate_sigma", "rgbd_max_off_ray_radii"):
            if not float(getattr(self, name)) > 0:  # .inf: no gate
                raise bad(name, "a positive number (or .inf)")
        if not (math.isfinite(self.depth_inlier_m) and self.depth_inlier_m > 0):
            raise bad("depth_inlier_m", "a positive number")
        if not (math.isfinite(self.depth_sigma_floor_m) and self.depth_sigma_floor_m >= 0):
            raise bad("depth_sigma_floor_m", "a number of at least 0")


def rgbd_options(config: DetectConfig | None) -> RgbdConfig:
    """The :class:`RgbdConfig` view of ``config`` (default: the defaults); ``DetectError``
    for an option out of range."""
    return stage_config(RgbdConfig, config or _DEFAULT_CONFIG, Modality.RGBD)


_DEFAULT_CONFIG = DetectConfig()
"""The defaults, built once (:func:`detect.config.stage_config` keeps its views on it)."""


@dataclass
class RgbdTrack:
    """Per-sensor tracking state of an rgbd sensor: one tracker per stream. The depth
    tracker follows the colour circle while the colour part detects (registered depth has
    the same pixels), and the depth detector when it runs (the colour part failed)."""

    colour: TrackState = field(default_factory=TrackState)
    depth: TrackState = field(default_factory=TrackState)


@dataclass(frozen=True)
class DepthPart:
    """The depth part of one frame: the sphere fitted to the depth pixels inside the
    colour circle. ``centre_m`` (3,) and ``covariance_m2`` (3, 3) in the sensor frame;
    ``rms_m``: the fit's inlier RMS; ``points``: depth pixels fitted; ``inlier_fraction``."""

    centre_m: F64
    covariance_m2: F64
    rms_m: float
    points: int
    inlier_fraction: float


@dataclass(frozen=True)
class RgbdDetection:
    """The result of :func:`detect_rgbd_frame`.

    ``observation``: the sensor's one observation of the frame (what the centres log
    holds: the fused centre and covariance, or the part that worked); ``part``: one of
    :data:`PARTS` (``""`` when both parts failed); ``colour``: the colour detector's
    observation; ``depth``: the depth part on the colour disc (None when it was not fitted or
    failed); ``depth_observation``: the depth detector's observation on the depth image when
    it ran (the colour part failed), else None.
    """

    observation: Observation
    part: str
    colour: Observation
    depth: DepthPart | None = None
    depth_observation: Observation | None = None


def depth_on_disc(
    sensor: SensorSpec,
    depth_image: npt.NDArray[Any],
    circle: Circle,
    colour_centre_m: F64,
    radius_m: float,
    *,
    rng: np.random.Generator,
    config: RgbdConfig | None = None,
) -> DepthPart | str:
    """Fit a sphere of radius ``radius_m`` to the depth pixels the colour part selects.

    The pixels are those whose rays lie within ``rgbd_disc_fraction`` of the colour cone's
    half-angle (asin(R / ‖c‖), ``colour_centre_m`` (3,) the colour centre, sensor frame, m)
    of its axis — the colour circle shrunk, exact for an off-axis ball's ellipse — searched
    inside ``circle``'s box (image px; registered depth shares the colour pixels). Inner
    pixels only: towards the rim the surface turns away from the camera, and the depth
    noise along the ray turns into a biased residual of the sphere fit there. A large
    selection is thinned to a regular lattice of about ``rgbd_max_points`` pixels (its
    step from the expected count, :func:`detect.geometry.lattice_step`).
    ``depth_image``: (H, W) uint16 millimetres or float32 metres. Returns the
    :class:`DepthPart` or a sentence saying why there is none.
    """
    cfg = config or RgbdConfig()
    h, w = depth_image.shape[:2]
    dist = float(np.linalg.norm(colour_centre_m))
    if not (math.isfinite(dist) and dist > radius_m):
        return "the colour centre lies inside the ball's radius"
    axis = colour_centre_m / dist
    cos_max = math.cos(cfg.rgbd_disc_fraction * math.asin(radius_m / dist))
    rbox = 1.1 * float(circle.r) + 2.0
    cx, cy = float(circle.cx), float(circle.cy)
    x0, y0 = max(math.floor(cx - rbox), 0), max(math.floor(cy - rbox), 0)
    x1, y1 = min(math.ceil(cx + rbox) + 1, w), min(math.ceil(cy + rbox) + 1, h)
    if x1 <= x0 or y1 <= y0:
        return "the colour circle lies outside the depth image"
    # a regular lattice with about max_points nodes on the selection (the colour circle
    # shrunk to disc_fraction): bounded cost, the same pixels for the same circle
    disc_px = math.pi * (cfg.rgbd_disc_fraction * float(circle.r)) ** 2
    step = lattice_step(disc_px, cfg.rgbd_max_points)
    nx, ny = lattice_nodes(x0, x1, step), lattice_nodes(y0, y1, step)
    gx, gy = np.tile(nx, ny.size), np.repeat(ny, nx.size)  # the box's nodes, row-major
    px = np.empty((gx.size, 2))
    px[:, 0], px[:, 1] = gx, gy
    xy = pixels_to_normalized(sensor, px)
    cos_ray = (xy @ axis[:2] + axis[2]) / np.sqrt(1.0 + np.einsum("ij,ij->i", xy, xy))
    sel = np.flatnonzero(cos_ray >= cos_max)  # the depth is read on the selection only
    z = depth_to_m(depth_image[gy[sel], gx[sel]]).astype(np.float64)
    valid = np.isfinite(z)
    n_valid = int(np.count_nonzero(valid))
    if n_valid < cfg.rgbd_min_points:
        return f"only {n_valid} valid depth pixels inside the colour circle"
    zz = z[valid]
    pts = np.empty((n_valid, 3))
    pts[:, :2] = xy[sel[valid]] * zz[:, None]
    pts[:, 2] = zz
    sph: SphereFit = fit_sphere_known_radius(
        pts,
        radius_m,
        rng=rng,
        threshold_m=cfg.depth_inlier_m,
        sigma_floor_m=cfg.depth_sigma_floor_m,
    )
    frac = float(np.count_nonzero(sph.inliers)) / n_valid
    if frac < cfg.rgbd_min_inlier_fraction:
        return f"{frac:.0%} of the depth pixels inside the colour circle on the sphere"
    if not (np.all(np.isfinite(sph.centre_m)) and np.all(np.isfinite(sph.cov_m2))):
        return "the depth sphere fit did not converge"
    return DepthPart(
        centre_m=sph.centre_m,
        covariance_m2=sph.cov_m2,
        rms_m=sph.rms_m,
        points=n_valid,
        inlier_fraction=frac,
    )


def _ray_basis(direction_m: F64) -> F64:
    """(3, 3) orthonormal columns ``[e1, e2, u]`` with ``u`` along ``direction_m``."""
    u = direction_m / max(float(np.linalg.norm(direction_m)), 1e-12)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _cross3(u, a)
    e1 /= float(np.linalg.norm(e1))
    e2 = _cross3(u, e1)
    return np.stack([e1, e2, u], axis=1)


def _cross3(a: F64, b: F64) -> F64:
    """The cross product of two (3,) vectors (``np.cross``'s operations, without its
    per-call overhead)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@dataclass(frozen=True)
class Fusion:
    """The result of :func:`fuse_centres`: ``centre_m`` (3,), ``covariance_m2`` (3, 3);
    ``part``: ``fused``, ``bearing`` or ``colour`` (see :data:`PARTS`); ``off_ray_sigma``:
    the depth centre's distance from the colour ray in σ; ``range_sigma``: the range
    difference (depth − colour) in σ; ``range_diff_m``: that difference in metres; ``detail``:
    a sentence for the centres log."""

    centre_m: F64
    covariance_m2: F64
    part: str
    off_ray_sigma: float
    range_sigma: float
    range_diff_m: float
    detail: str


def fuse_centres(
    colour_m: F64,
    colour_cov_m2: F64,
    depth_m: F64,
    depth_cov_m2: F64,
    *,
    radius_m: float | None = None,
    config: RgbdConfig | None = None,
) -> Fusion:
    """Fuse the colour centre (3,) and the depth centre (3,) by their (3, 3) covariances (m²).

    In the basis of the colour ray (``e1``, ``e2`` across it, ``u`` along it) the two are
    compared: ``off_ray_sigma`` = √(Δ⊥ᵀ (Σc⊥ + Σd⊥)⁻¹ Δ⊥) and ``range_sigma`` =
    Δu / √(σc,u² + σd,u²) (the marginals). Both within their gates: the information-form
    mean of the two. Either outside: the colour's information across the ray (the inverse
    of its marginal there) plus the depth's — the colour as a bearing; the range, through the
    depth fit's range–lateral correlation, the depth's on the colour ray. The depth centre
    more than ``max_off_ray_radii`` × ``radius_m`` (m) off the colour ray: another surface,
    the colour part alone.
    """
    cfg = config or RgbdConfig()
    e = _ray_basis(colour_m)
    cc = e.T @ colour_cov_m2 @ e  # covariances in the ray basis
    cd = e.T @ depth_cov_m2 @ e
    delta = e.T @ (depth_m - colour_m)
    perp = cc[:2, :2] + cd[:2, :2]
    off = float(math.sqrt(max(float(delta[:2] @ np.linalg.solve(perp, delta[:2])), 0.0)))
    range_sd = math.sqrt(max(float(cc[2, 2] + cd[2, 2]), 1e-30))
    rsig = float(delta[2]) / range_sd
    info_d = np.linalg.inv(depth_cov_m2)
    off_m = float(np.linalg.norm(delta[:2]))
    if radius_m is not None and off_m > cfg.rgbd_max_off_ray_radii * radius_m:
        return Fusion(
            colour_m.copy(),
            colour_cov_m2.copy(),
            "colour",
            off,
            rsig,
            float(delta[2]),
            f"the depth sphere lies {1e3 * off_m:.1f} mm off the colour ray (more than "
            f"{cfg.rgbd_max_off_ray_radii:g} ball radii: another surface)",
        )
    if off > cfg.rgbd_bearing_gate_sigma or abs(rsig) > cfg.rgbd_range_gate_sigma:
        across = e[:, :2]
        info_c: F64 = across @ np.linalg.inv(cc[:2, :2]) @ across.T  # none along u
        detail = (
            f"colour and depth ranges differ by {1e3 * float(delta[2]):+.1f} mm "
            f"({rsig:+.1f} sigma; a depth scale or a radius off?)"
            if abs(rsig) > cfg.rgbd_range_gate_sigma
            else f"the depth sphere lies {1e3 * off_m:.1f} mm ({off:.1f} sigma) off the colour ray"
        )
        part = "bearing"
    else:
        info_c = np.asarray(np.linalg.inv(colour_cov_m2), dtype=np.float64)
        detail = ""
        part = "fused"
    cov = np.linalg.inv(info_c + info_d)
    cov = 0.5 * (cov + cov.T)
    centre = cov @ (info_c @ colour_m + info_d @ depth_m)
    return Fusion(centre, cov, part, off, rsig, float(delta[2]), detail)


def _detected(base: Observation, centre: F64, cov: F64, detail: str, **kw: Any) -> Observation:
    return dataclasses.replace(
        base, detected=True, centre_m=centre, covariance_m2=cov, detail=detail, **kw
    )


def detect_rgbd_frame(
    sensor: SensorSpec,
    colour_image: npt.NDArray[Any] | None,
    depth_image: npt.NDArray[Any] | None,
    ball_radius_m: float,
    *,
    detector: str = "auto",
    state: RgbdTrack | None = None,
    model: OnnxDetector | None = None,
    hint_rgb: tuple[int, int, int] | None = None,
    config: DetectConfig | None = None,
    rgbd_config: RgbdConfig | None = None,
    seed: int = 0,
    missing_colour: str = "no colour frame at this instant",
    missing_depth: str = "no depth frame at this instant",
) -> RgbdDetection:
    """Detect the ball in one frame of an ``rgbd`` sensor (both streams of one instant).

    ``colour_image``: (H, W, 3) uint8 RGB; ``depth_image``: (H, W) uint16 mm or float32 m,
    registered to it; either may be None (that stream's frame is missing, for the reason
    ``missing_colour`` / ``missing_depth`` the observation then gives). ``detector``,
    ``model``, ``hint_rgb``, ``config``, ``seed``: as for :func:`detect_frame` (the colour
    detector gets the hint; the depth detector, when it runs, the same seed); the fusion
    reads the ``rgbd_*`` options of ``config`` (:func:`rgbd_options`), or ``rgbd_config``
    when given. ``state``:
    the sensor's :class:`RgbdTrack`, updated in place (the colour circle also moves the
    depth tracker: registered depth has the same pixels). Never raises for a bad frame: the
    observation then says why, naming the sensor and both parts.
    """
    if sensor.modality is not Modality.RGBD:
        raise DetectError(f"sensor {sensor.name}: {sensor.modality.value} is not an rgbd sensor")
    colour_view, depth_view = rgbd_streams(sensor)
    config = sensor_config(config, sensor)  # the rig's detect: block (its streams inherit it)
    rcfg = rgbd_config or rgbd_options(config)
    track = state if state is not None else RgbdTrack()
    if colour_image is not None:
        colour = detect_frame(
            colour_view,
            colour_image,
            ball_radius_m,
            detector=detector,
            state=track.colour,
            model=model,
            hint_rgb=hint_rgb,
            config=config,
            seed=seed,
        )
    else:
        track.colour.update(None, track.colour.detector)
        colour = Observation(
            sensor.name,
            False,
            pb.REJECT_OTHER,
            f"sensor {sensor.name}: {missing_colour}",
        )
    colour_why = colour.detail.removeprefix(f"sensor {sensor.name}: ")
    if colour.detected and colour.centre_m is not None and colour.covariance_m2 is not None:
        track.depth.update(colour.circle, pb.DETECTOR_DEPTH)
        if depth_image is None:
            part: DepthPart | str = missing_depth
        else:
            checked = _depth_array(depth_view, depth_image)
            part = (
                depth_on_disc(
                    depth_view,
                    checked,
                    colour.circle if colour.circle is not None else Circle(0, 0, 0),
                    colour.centre_m,
                    ball_radius_m,
                    rng=np.random.default_rng([seed, 7]),
                    config=rcfg,
                )
                if not isinstance(checked, str)
                else checked
            )
        if isinstance(part, str):
            obs = _detected(
                colour, colour.centre_m, colour.covariance_m2, f"rgbd colour only: {part}"
            )
            return RgbdDetection(obs, "colour", colour)
        fusion = fuse_centres(
            colour.centre_m,
            colour.covariance_m2,
            part.centre_m,
            part.covariance_m2,
            radius_m=ball_radius_m,
            config=rcfg,
        )
        label = next(k for k, v in _LABELS.items() if v == fusion.part)
        obs = _detected(
            colour,
            fusion.centre_m,
            fusion.covariance_m2,
            f"{label}: {fusion.detail}" if fusion.detail else label,
        )
        return RgbdDetection(obs, fusion.part, colour, part)
    # the colour part failed: the depth detector on the depth image
    if depth_image is None:
        track.depth.update(None, track.depth.detector)
        obs = dataclasses.replace(
            colour,
            detail=f"sensor {sensor.name}: colour: {colour_why}; depth: {missing_depth}",
        )
        return RgbdDetection(obs, "", colour)
    depth_obs = detect_frame(
        depth_view,
        depth_image,
        ball_radius_m,
        detector=detector,
        state=track.depth,
        model=model,
        config=config,
        seed=seed,
    )
    if depth_obs.detected:
        obs = dataclasses.replace(
            depth_obs,
            detail=f"rgbd depth only: colour {reason_name(colour.reason)}: {colour_why}",
        )
        return RgbdDetection(obs, "depth", colour, None, depth_obs)
    depth_why = depth_obs.detail.removeprefix(f"sensor {sensor.name}: ")
    obs = dataclasses.replace(
        colour,
        detail=f"sensor {sensor.name}: colour: {colour_why}; depth "
        f"{reason_name(depth_obs.reason)}: {depth_why}",
        elapsed_s=colour.elapsed_s + depth_obs.elapsed_s,
    )
    return RgbdDetection(obs, "", colour, None, depth_obs)


def _depth_array(sensor: SensorSpec, image: Any) -> npt.NDArray[Any] | str:
    """The depth image as (H, W) uint16 / float32 of the sensor's size, or why it is not."""
    if not isinstance(image, np.ndarray):
        return f"depth frame is not an image array ({type(image).__name__})"
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2 or image.shape != (sensor.height_px, sensor.width_px):
        return (
            f"depth frame is {image.shape}, expected ({sensor.height_px}, {sensor.width_px}) "
            "registered to the colour frame"
        )
    if image.dtype not in (np.uint16, np.float32):
        return f"depth frame is {image.dtype}, expected uint16 millimetres or float32 metres"
    out: npt.NDArray[Any] = image
    return out
