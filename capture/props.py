"""What real footage has around the ball: the holder (a stick, a hand) attached to it.

A holder is a set of capsules (segments with a radius) in the sensor frame, ray-traced
per frame like the ball (:func:`capsule_layer`: coverage from each pixel ray's distance
to the capsule, anti-aliased over one pixel; depth of the capsule's near surface; the
surface normal for shading) and composited with the ball and the background in depth
order by :func:`capture.render.render_frame`. The ball occludes what of the holder lies
behind it, and the holder occludes the ball where it passes in front (a stick tilted
towards the camera, fingers wrapped round the ball's lower half).

* ``stick``: a 1.5 m pole of radius 0.1 R from inside the ball along the holder's
  direction (R: the ball's radius), crossing the ball's rim where it leaves it;
* ``hand``: a palm (a slab: two side-by-side capsules of radius 0.25 R, 0.7 R long,
  0.44 R apart) under the ball along the holder's direction, a forearm (radius 0.33 R,
  2 m long: the arm and the body it leads to, no round end in view) beyond it, four
  fingers (radius 0.08 R) lying on the ball's lower half, spread over its
  camera-facing side, and a thumb behind; skin colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ballcal.capture.camera import project_points, ray_grid
from ballcal.capture.errors import CaptureError
from ballcal.schemas.rig import SensorSpec

F64 = npt.NDArray[np.float64]

HOLDERS = ("none", "stick", "hand")
"""Holder kinds (``ballcal simulate --holder``)."""

STICK_COLOURS = ((0.22, 0.22, 0.24), (0.45, 0.33, 0.2), (0.8, 0.8, 0.78), (0.1, 0.1, 0.1))
"""Linear RGB of the sticks a random holder draws from (grey, wood, white, black)."""
SKIN_RGB = (0.8, 0.56, 0.45)
SKIN_IR = 0.62
STICK_IR = 0.4


@dataclass(frozen=True)
class Capsule:
    """A segment ``a_m`` -> ``b_m`` ((3,) metres, sensor frame) swept by a sphere of
    ``radius_m``; ``colour``: linear RGB in [0, 1]; ``ir``: IR intensity in [0, 1]."""

    a_m: tuple[float, float, float]
    b_m: tuple[float, float, float]
    radius_m: float
    colour: tuple[float, float, float]
    ir: float


@dataclass(frozen=True)
class Holder:
    """A holder attached to the ball. ``direction``: (3,) unit vector from the ball's
    centre towards the holder (down the stick, towards the hand), in the frame of the
    centre it is used with (:meth:`rotated` changes frames); ``colour``: the stick's
    linear RGB (a hand is skin-coloured)."""

    kind: str = "none"
    direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    colour: tuple[float, float, float] = STICK_COLOURS[0]

    def __post_init__(self) -> None:
        if self.kind not in HOLDERS:
            raise CaptureError(f"holder {self.kind!r}: expected one of {', '.join(HOLDERS)}")
        if not np.isfinite(self.direction).all() or np.linalg.norm(self.direction) < 1e-9:
            raise CaptureError(f"holder direction {self.direction}: expected a non-zero vector")

    @classmethod
    def random(
        cls,
        kind: str,
        rng: np.random.Generator,
        *,
        down: F64 | tuple[float, float, float] = (0.0, 1.0, 0.0),
        towards_camera: F64 | tuple[float, float, float] = (0.0, 0.0, -1.0),
    ) -> Holder:
        """A holder of ``kind`` pointing ``down`` (gravity; the reference frame's +y),
        tilted by up to 40 deg towards or away from the camera (``towards_camera``: a
        direction from the ball back to the camera) and swung up to 45 deg sideways;
        the stick's colour drawn from :data:`STICK_COLOURS`."""
        d = _unit(np.asarray(down, dtype=np.float64))
        v = np.asarray(towards_camera, dtype=np.float64)
        v = _unit(v - (v @ d) * d)
        side = np.cross(d, v)
        tilt = np.radians(rng.uniform(-40.0, 40.0))
        swing = np.radians(rng.uniform(-45.0, 45.0))
        dirn = _unit(
            np.cos(tilt) * np.cos(swing) * d
            + np.sin(tilt) * v
            + np.cos(tilt) * np.sin(swing) * side
        )
        colour = STICK_COLOURS[int(rng.integers(len(STICK_COLOURS)))]
        return cls(kind, (float(dirn[0]), float(dirn[1]), float(dirn[2])), colour)

    def rotated(self, rot: F64) -> Holder:
        """The same holder with its direction rotated by ``rot`` (3, 3) (e.g. the
        sensor-from-reference rotation)."""
        d = np.asarray(rot, dtype=np.float64) @ np.asarray(self.direction)
        return Holder(self.kind, (float(d[0]), float(d[1]), float(d[2])), self.colour)

    def capsules(self, centre_m: F64, radius_m: float) -> list[Capsule]:
        """The holder's capsules for a ball at ``centre_m`` (3,) of ``radius_m``, in the
        frame of the centre (a sensor frame: the camera at the origin)."""
        c = np.asarray(centre_m, dtype=np.float64).reshape(3)
        r = float(radius_m)
        d = _unit(np.asarray(self.direction, dtype=np.float64))
        if self.kind == "none":
            return []
        if self.kind == "stick":
            return [
                _capsule(c + 0.5 * r * d, c + (0.5 * r + 1.5) * d, 0.1 * r, self.colour, STICK_IR)
            ]
        # hand: the palm under the ball, a slab of two side-by-side capsules (a real palm
        # is flat, its outline no circle from any side), the forearm beyond it, fingers
        # on the ball's lower half
        v = -c / max(float(np.linalg.norm(c)), 1e-9)  # towards the camera
        e1 = v - (v @ d) * d
        e1 = _unit(e1) if np.linalg.norm(e1) > 1e-6 else _unit(np.cross(d, [1.0, 0.0, 0.0]))
        e2 = np.cross(d, e1)
        caps = [
            _capsule(
                c + 1.1 * r * d + k * 0.22 * r * e2,
                c + 1.8 * r * d + k * 0.22 * r * e2,
                0.25 * r,
                SKIN_RGB,
                SKIN_IR,
            )
            for k in (-1.0, 1.0)
        ]
        caps.append(
            _capsule(c + 2.0 * r * d, c + 2.0 * r * d + 2.0 * d, 0.33 * r, SKIN_RGB, SKIN_IR)
        )
        fr = 0.08 * r

        def on_ball(theta_deg: float, phi_deg: float) -> F64:
            th, ph = np.radians(theta_deg), np.radians(phi_deg)
            u = np.cos(th) * d + np.sin(th) * (np.cos(ph) * e1 + np.sin(ph) * e2)
            out: F64 = c + (r + fr) * u
            return out

        for phi in (-80.0, -35.0, 10.0, 55.0, 170.0):  # four fingers, a thumb behind
            caps.append(_capsule(on_ball(35.0, phi), on_ball(78.0, phi), fr, SKIN_RGB, SKIN_IR))
        return caps


def _unit(v: F64 | list[float]) -> F64:
    a = np.asarray(v, dtype=np.float64)
    out: F64 = a / max(float(np.linalg.norm(a)), 1e-12)
    return out


def _capsule(
    a: F64, b: F64, radius_m: float, colour: tuple[float, float, float], ir: float
) -> Capsule:
    return Capsule(
        (float(a[0]), float(a[1]), float(a[2])),
        (float(b[0]), float(b[1]), float(b[2])),
        float(radius_m),
        colour,
        float(ir),
    )


@dataclass(frozen=True)
class CapsuleLayer:
    """One capsule in a sensor's image, inside rows ``y0:y0+h``, cols ``x0:x0+w``:
    ``coverage`` (h, w) in [0, 1], ``z_m`` (h, w) depth along the optical axis of its
    near surface, ``normal`` (h, w, 3) unit surface normal (sensor frame),
    ``cos_view`` (h, w) cosine between the normal and the direction to the camera."""

    x0: int
    y0: int
    coverage: F64
    z_m: F64
    normal: F64
    cos_view: F64
    capsule: Capsule


def capsule_bbox(sensor: SensorSpec, cap: Capsule) -> tuple[int, int, int, int] | None:
    """Pixel box ``(x0, y0, x1, y1)`` (exclusive ends) holding the capsule's image, with
    a 3 px margin; ``None`` when no part of it is in front of the camera and in view."""
    a, b = np.asarray(cap.a_m), np.asarray(cap.b_m)
    s = np.linspace(0.0, 1.0, 65)[:, None]
    pts = a + s * (b - a)
    pts = pts[pts[:, 2] > max(cap.radius_m, 0.02)]
    if pts.shape[0] == 0:
        return None
    uv = project_points(sensor, pts)
    ok = np.isfinite(uv).all(axis=1)
    if not ok.any():
        return None
    f = float(max(sensor.camera_matrix[0, 0], sensor.camera_matrix[1, 1]))
    pad = f * cap.radius_m / float(pts[ok, 2].min()) * 1.3 + 3.0
    # the segment between samples: one sample spacing more
    step = float(np.max(np.hypot(*np.diff(uv[ok], axis=0).T))) if ok.sum() > 1 else 0.0
    pad += step
    w, h = sensor.width_px, sensor.height_px
    x0 = max(int(np.floor(uv[ok, 0].min() - pad)), 0)
    x1 = min(int(np.ceil(uv[ok, 0].max() + pad)) + 1, w)
    y0 = max(int(np.floor(uv[ok, 1].min() - pad)), 0)
    y1 = min(int(np.ceil(uv[ok, 1].max() + pad)) + 1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return (x0, y0, x1, y1)


def capsule_layer(sensor: SensorSpec, cap: Capsule) -> CapsuleLayer | None:
    """Ray-trace one capsule into the sensor's pixels (``None`` when it is not in view).

    For each pixel ray d (unit): the closest approach of the ray to the segment (distance
    ρ at ray length t); coverage = clip(0.5 − (ρ − radius) / (t · pixel angle), 0, 1);
    the near surface at t − √(radius² − ρ²)."""
    box = capsule_bbox(sensor, cap)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    grid = ray_grid(sensor)
    x = grid.x[y0:y1, x0:x1]
    y = grid.y[y0:y1, x0:x1]
    valid = grid.valid[y0:y1, x0:x1]
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    d = np.stack([x * inv, y * inv, inv], axis=-1)
    a = np.asarray(cap.a_m, dtype=np.float64)
    u = np.asarray(cap.b_m, dtype=np.float64) - a
    da = d @ a
    du = d @ u
    pa = a[None, None, :] - da[..., None] * d  # parts orthogonal to the ray
    pu = u[None, None, :] - du[..., None] * d
    puu = np.einsum("ijk,ijk->ij", pu, pu)
    s = np.where(puu > 1e-18, -np.einsum("ijk,ijk->ij", pa, pu) / np.maximum(puu, 1e-18), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = da + s * du
    rho = np.linalg.norm(pa + s[..., None] * pu, axis=-1)
    rad = cap.radius_m
    t_safe = np.maximum(t, 1e-6)
    cov = np.clip(0.5 - (rho - rad) / (t_safe * grid.pixel_rad[y0:y1, x0:x1]), 0.0, 1.0)
    cov[(t <= rad) | ~valid] = 0.0
    if not (cov > 0).any():
        return None
    t_hit = t - np.sqrt(np.maximum(rad * rad - rho * rho, 0.0))
    p = t_hit[..., None] * d
    q = a[None, None, :] + s[..., None] * u[None, None, :]
    nrm = p - q
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
    cos_view = np.clip(-np.einsum("ijk,ijk->ij", nrm, d), 0.0, 1.0)
    return CapsuleLayer(
        x0=x0, y0=y0, coverage=cov, z_m=t_hit * inv, normal=nrm, cos_view=cos_view, capsule=cap
    )
