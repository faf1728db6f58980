"""The simulated room around a rig: textured floor, walls, ceiling, clutter boxes,
distractor balls and occluders, all static and expressed in the rig's reference
frame (an optical frame: y points down, so the floor is the room's largest y).

Each sensor's background (colour, IR intensity and depth per pixel) is
ray-traced once and cached in the scene; per frame only the ball is rendered.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.camera import ray_grid, ref_from_sensor_matrix, sensor_key
from ballcal.capture.errors import CaptureError
from ballcal.schemas.rig import Rig, SensorSpec

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]

CLUTTER_LEVELS = ("none", "low", "moderate", "high")
BACKGROUNDS = ("plain", "textured")
"""``plain``: the walls' low-contrast texture and posters; ``textured``: besides, high-
contrast panels right behind the working volume: checkerboards (2-15 cm squares, tilted),
stripes (tripod legs, railings) and upright skin- and cloth-coloured ellipses (people, over
twice as tall as wide)."""
_POSTERS = {"none": 0, "low": 3, "moderate": 8, "high": 20}
_BOXES = {"none": 0, "low": 1, "moderate": 3, "high": 8}
_CONTRAST = {"none": 0.0, "low": 0.4, "moderate": 0.8, "high": 1.2}


@dataclass(frozen=True)
class BoxProp:
    """An axis-aligned box in the reference frame: corners ``lo_m``, ``hi_m`` (3,);
    ``colour``: linear RGB in [0, 1]; ``ir``: IR intensity in [0, 1]."""

    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]
    colour: tuple[float, float, float]
    ir: float = 0.35


@dataclass(frozen=True)
class SphereProp:
    """A static ball (a distractor): centre (3,) in the reference frame, radius in metres."""

    centre_m: tuple[float, float, float]
    radius_m: float
    colour: tuple[float, float, float]
    ir: float = 0.3


@dataclass
class Background:
    """One sensor's static view. ``colour``: (H, W, 3) float32 RGB in [0, 1];
    ``ir``: (H, W) float32 in [0, 1]; ``z_m``: (H, W) float32 depth along the
    optical axis in metres (inf where nothing is hit)."""

    colour: F32
    ir: F32
    z_m: F32
    cache: dict[str, Any] = field(default_factory=dict)


@dataclass
class Scene:
    """A static room in the reference frame. Build with :meth:`for_rig` or :meth:`default`.

    ``room_lo_m``/``room_hi_m``: (3,) room corners (floor at ``room_hi_m[1]``);
    ``light_dir_ref``: (3,) unit vector from a surface towards the light.
    """

    room_lo_m: F64
    room_hi_m: F64
    clutter: str = "moderate"
    seed: int = 0
    boxes: list[BoxProp] = field(default_factory=list)
    spheres: list[SphereProp] = field(default_factory=list)
    light_dir_ref: F64 = field(default_factory=lambda: _unit_vec([0.3, -1.0, -0.6]))
    backdrop: str = "plain"
    _panels: list[tuple[int, float, float, float, float, str, float, float, F64, F64]] = field(
        default_factory=list, repr=False
    )
    _textures: dict[int, F64] = field(default_factory=dict, repr=False)
    _posters: list[tuple[int, float, float, float, float, F64]] = field(
        default_factory=list, repr=False
    )
    _backgrounds: dict[tuple[object, ...], Background] = field(default_factory=dict, repr=False)
    lidar_ranges: dict[tuple[object, ...], F64] = field(default_factory=dict, repr=False)
    """Per-LiDAR cache of static ray ranges (see :func:`capture.lidar.static_ranges`)."""

    def __post_init__(self) -> None:
        if self.clutter not in CLUTTER_LEVELS:
            raise CaptureError(
                f"scene clutter {self.clutter!r}: expected one of {', '.join(CLUTTER_LEVELS)}"
            )
        if self.backdrop not in BACKGROUNDS:
            raise CaptureError(
                f"scene background {self.backdrop!r}: expected one of {', '.join(BACKGROUNDS)}"
            )
        if self.backdrop == "textured":
            self._make_panels()
        rng = np.random.default_rng([self.seed, 7])
        for face in range(6):
            self._textures[face] = rng.uniform(0.0, 1.0, (48, 48))
        lo, hi = self.room_lo_m, self.room_hi_m
        for _ in range(_POSTERS[self.clutter]):
            # faces 0/1: x walls, 4/5: z walls (2/3 are ceiling/floor)
            face = int(rng.choice([0, 1, 4, 5]))
            a_axis, b_axis = _face_axes(face)
            a0 = rng.uniform(lo[a_axis], hi[a_axis] - 0.6)
            b0 = rng.uniform(lo[b_axis] + 0.2, hi[b_axis] - 1.0)
            colour = rng.uniform(0.05, 0.95, 3)
            if self.clutter != "high" and colour[0] > 0.6 and colour[2] < 0.35:
                colour = colour[[2, 1, 0]]  # keep ball-like orange off the walls
            self._posters.append(
                (
                    face,
                    a0,
                    a0 + rng.uniform(0.3, 1.2),
                    b0,
                    b0 + rng.uniform(0.3, 0.9),
                    colour,
                )
            )
        if not self.boxes:
            floor = hi[1]
            for _ in range(_BOXES[self.clutter]):
                size = rng.uniform([0.3, 0.3, 0.3], [0.9, 1.0, 0.9])
                # along the side walls and the far wall, away from the working volume
                side = rng.integers(3)
                if side == 0:
                    x0 = lo[0] + 0.05
                    z0 = rng.uniform(lo[2], hi[2] - size[2])
                elif side == 1:
                    x0 = hi[0] - 0.05 - size[0]
                    z0 = rng.uniform(lo[2], hi[2] - size[2])
                else:
                    x0 = rng.uniform(lo[0], hi[0] - size[0])
                    z0 = hi[2] - 0.05 - size[2]
                self.boxes.append(
                    BoxProp(
                        lo_m=(float(x0), float(floor - size[1]), float(z0)),
                        hi_m=(float(x0 + size[0]), float(floor), float(z0 + size[2])),
                        colour=tuple(float(c) for c in rng.uniform(0.15, 0.7, 3)),  # type: ignore[arg-type]
                        ir=float(rng.uniform(0.3, 0.5)),
                    )
                )

    def _make_panels(self) -> None:
        """High-contrast panels on the walls and floor (``backdrop="textured"``), drawn
        from their own random stream (a plain scene of the same seed is unchanged)."""
        rng = np.random.default_rng([self.seed, 17])
        lo, hi = self.room_lo_m, self.room_hi_m
        for _ in range(60):
            face = int(rng.choice([0, 1, 3, 5, 5, 5]))  # mostly the far wall (+z)
            a_axis, b_axis = _face_axes(face)
            kind = str(rng.choice(["checker", "checker", "stripes", "blob"]))
            wa = float(rng.uniform(0.4, 2.0)) if kind != "blob" else float(rng.uniform(0.35, 0.6))
            # a person: upright, over twice as tall as wide (no ball-like disc)
            wb = float(rng.uniform(0.4, 2.0)) if kind != "blob" else float(rng.uniform(1.3, 1.8))
            a0 = float(rng.uniform(lo[a_axis], hi[a_axis] - wa))
            b0 = float(rng.uniform(lo[b_axis], hi[b_axis] - wb))
            cell = float(rng.uniform(0.02, 0.15))
            angle = float(rng.uniform(0, np.pi))
            if kind == "blob":  # a person: skin or clothing
                palette = [(0.8, 0.56, 0.45), (0.15, 0.15, 0.3), (0.7, 0.1, 0.1), (0.9, 0.9, 0.9)]
                col_a = np.array(palette[int(rng.integers(len(palette)))])
                col_b = col_a
            elif rng.random() < 0.5:
                col_a, col_b = np.array([0.05, 0.05, 0.05]), np.array([0.95, 0.95, 0.95])
            else:
                col_a, col_b = rng.uniform(0.0, 1.0, 3), rng.uniform(0.0, 1.0, 3)
            self._panels.append((face, a0, a0 + wa, b0, b0 + wb, kind, cell, angle, col_a, col_b))

    def _draw_panels(self, f: int, a: F64, b: F64, col: F64) -> None:
        """Paint the textured panels of face ``f`` onto ``col`` (N, 3) at (a, b) (N,)."""
        for pf, a0, a1, b0, b1, kind, cell, angle, col_a, col_b in self._panels:
            if pf != f:
                continue
            inside = (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)
            if not inside.any():
                continue
            if kind == "blob":
                ca, cb = (a0 + a1) / 2, (b0 + b1) / 2
                ra, rb = (a1 - a0) / 2, (b1 - b0) / 2
                inside &= ((a - ca) / ra) ** 2 + ((b - cb) / rb) ** 2 <= 1.0
                col[inside] = col_a
                continue
            ca, sa = np.cos(angle), np.sin(angle)
            u = (a[inside] * ca + b[inside] * sa) / cell
            v = (-a[inside] * sa + b[inside] * ca) / cell
            checker = (np.floor(u) + np.floor(v)) % 2 > 0
            odd = checker if kind == "checker" else np.floor(u) % 3 == 0
            col[inside] = np.where(odd[:, None], col_a, col_b)

    # ------------------------------------------------------------------ construction

    @classmethod
    def default(cls, clutter: str = "moderate", seed: int = 0, backdrop: str = "plain") -> Scene:
        """A 8 x 3.3 x 10 m room around a camera at the origin (floor 1.3 m below it)."""
        return cls(
            room_lo_m=np.array([-4.0, -2.0, -2.0]),
            room_hi_m=np.array([4.0, 1.3, 8.0]),
            clutter=clutter,
            seed=seed,
            backdrop=backdrop,
        )

    @classmethod
    def for_rig(
        cls,
        rig: Rig,
        *,
        clutter: str = "moderate",
        seed: int = 0,
        distractors: int = 0,
        occluders: int = 0,
        working_centre_ref_m: Sequence[float] | None = None,
        backdrop: str = "plain",
    ) -> Scene:
        """A room holding every sensor and its working range: the floor 1.3 m below
        the lowest sensor, walls 1 m beyond the far end of the sensors' views.

        ``distractors``: static balls of other colours placed near the floor and
        walls; ``occluders``: thin vertical poles between the rig and
        ``working_centre_ref_m`` (partial occlusion of the ball); ``backdrop``: see
        :data:`BACKGROUNDS`.
        """
        pts = []
        for s in rig.sensors:
            m = ref_from_sensor_matrix(s)
            pts.append(m[:3, 3])
            if s.modality.is_lidar:  # a LiDAR sees all round; the cameras size the room
                continue
            reach = min(s.working_range_m[1], 12.0)
            pts.append(m[:3, 3] + m[:3, 2] * reach)
        arr = np.array(pts)
        lo = arr.min(axis=0) - 1.5
        hi = arr.max(axis=0) + 1.5
        mid = (lo + hi) / 2
        half = np.maximum((hi - lo) / 2, [3.0, 0.0, 0.0])  # at least 6 m wide
        lo[0], hi[0] = mid[0] - half[0], mid[0] + half[0]
        positions = np.array([ref_from_sensor_matrix(s)[:3, 3] for s in rig.sensors])
        hi[1] = positions[:, 1].max() + 1.3
        lo[1] = min(lo[1], positions[:, 1].min() - 2.0)
        scene = cls(room_lo_m=lo, room_hi_m=hi, clutter=clutter, seed=seed, backdrop=backdrop)
        rng = np.random.default_rng([seed, 11])
        palette = [(0.1, 0.35, 0.9), (0.1, 0.75, 0.2), (0.85, 0.85, 0.9), (0.9, 0.1, 0.5)]
        r_ball = rig.ball.radius_m
        for i in range(distractors):
            radius = float(rng.uniform(0.6, 1.4) * r_ball)
            x = float(rng.uniform(lo[0] + 0.5, hi[0] - 0.5))
            z = float(rng.uniform(lo[2] + (hi[2] - lo[2]) * 0.5, hi[2] - 0.5))
            scene.spheres.append(
                SphereProp(
                    centre_m=(x, float(hi[1] - radius), z),
                    radius_m=radius,
                    colour=palette[i % len(palette)],
                )
            )
        if occluders:
            target = (
                np.asarray(working_centre_ref_m, dtype=np.float64)
                if working_centre_ref_m is not None
                else positions.mean(axis=0) + np.array([0.0, 0.0, 2.5])
            )
            origin = positions.mean(axis=0)
            for _ in range(occluders):
                f = float(rng.uniform(0.45, 0.7))
                p = origin + f * (target - origin) + np.array([rng.uniform(-0.4, 0.4), 0, 0])
                w = 0.05
                scene.boxes.append(
                    BoxProp(
                        lo_m=(float(p[0] - w), float(lo[1]), float(p[2] - w)),
                        hi_m=(float(p[0] + w), float(hi[1]), float(p[2] + w)),
                        colour=(0.3, 0.3, 0.32),
                        ir=0.45,
                    )
                )
        return scene

    # ------------------------------------------------------------------ rendering

    def background(self, sensor: SensorSpec) -> Background:
        """The sensor's cached static view (ray-traced on first use)."""
        key = sensor_key(sensor)
        bg = self._backgrounds.get(key)
        if bg is None:
            bg = self._trace(sensor)
            self._backgrounds[key] = bg
        return bg

    def _trace(self, sensor: SensorSpec) -> Background:
        grid = ray_grid(sensor)
        h, w = grid.x.shape
        m = ref_from_sensor_matrix(sensor)
        rot, origin = m[:3, :3], m[:3, 3]
        d_sensor = np.stack([grid.x, grid.y, np.ones_like(grid.x)], axis=-1).reshape(-1, 3)
        d = d_sensor @ rot.T  # ref-frame directions; the ray parameter is the sensor z
        n = d.shape[0]
        lo, hi = self.room_lo_m, self.room_hi_m
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axes = np.where(d > 0, (hi - origin) / d, (lo - origin) / d)
        t_axes = np.where(np.abs(d) < 1e-12, np.inf, t_axes)
        axis = np.argmin(t_axes, axis=1)
        t = t_axes[np.arange(n), axis]
        face = axis * 2 + (d[np.arange(n), axis] > 0).astype(int)  # 0:-x 1:+x 2:-y 3:+y ...
        hit = origin + d * t[:, None]
        colour = np.zeros((n, 3))
        ir = np.zeros(n)
        normal = np.zeros((n, 3))
        normal[np.arange(n), axis] = np.where(d[np.arange(n), axis] > 0, -1.0, 1.0)
        contrast = _CONTRAST[self.clutter]
        base = {  # walls cooler and lighter than the ball in every modality
            0: (0.50, 0.58, 0.72),
            1: (0.62, 0.64, 0.66),
            2: (0.85, 0.85, 0.88),  # ceiling (-y)
            3: (0.36, 0.36, 0.38),  # floor (+y)
            4: (0.55, 0.64, 0.66),
            5: (0.78, 0.80, 0.86),
        }
        for f in range(6):
            sel = face == f
            if not sel.any():
                continue
            a_axis, b_axis = _face_axes(f)
            a, b = hit[sel, a_axis], hit[sel, b_axis]
            tex = _bilinear(self._textures[f], a / 0.35, b / 0.35)
            shade = 1.0 + contrast * 0.45 * (tex - 0.5)
            col = np.asarray(base[f]) * shade[:, None]
            if f == 3:  # floor tiles, 0.6 m
                tile = (np.floor(a / 0.6) + np.floor(b / 0.6)) % 2
                col = col * (1.0 - 0.25 * min(contrast, 1.0) * tile)[:, None]
            for pf, a0, a1, b0, b1, pcol in self._posters:
                if pf != f:
                    continue
                inside = (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)
                col[inside] = pcol
            if self._panels:
                self._draw_panels(f, a, b, col)
            colour[sel] = col
            ir[sel] = 0.28 + 0.08 * (tex - 0.5) + (0.04 if f == 3 else 0.0)
        for box in self.boxes:
            blo, bhi = np.asarray(box.lo_m), np.asarray(box.hi_m)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (blo - origin) / d
                t2 = (bhi - origin) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            sel = (tmin <= tmax) & (tmin > 1e-6) & (tmin < t)
            if not sel.any():
                continue
            t[sel] = tmin[sel]
            p = origin + d[sel] * tmin[sel, None]
            centre = (blo + bhi) / 2
            rel = (p - centre) / ((bhi - blo) / 2)
            ax = np.argmax(np.abs(rel), axis=1)
            nn = np.zeros((int(sel.sum()), 3))
            nn[np.arange(len(ax)), ax] = np.sign(rel[np.arange(len(ax)), ax])
            normal[sel] = nn
            colour[sel] = box.colour
            ir[sel] = box.ir
        for sph in self.spheres:
            c = np.asarray(sph.centre_m) - origin
            a2 = np.einsum("ij,ij->i", d, d)
            bb = d @ c
            cc = float(c @ c) - sph.radius_m**2
            disc = bb * bb - a2 * cc
            ok = disc >= 0
            ts = np.where(ok, (bb - np.sqrt(np.where(ok, disc, 0.0))) / a2, np.inf)
            sel = ok & (ts > 1e-6) & (ts < t)
            if not sel.any():
                continue
            t[sel] = ts[sel]
            p = origin + d[sel] * ts[sel, None]
            normal[sel] = (p - np.asarray(sph.centre_m)) / sph.radius_m
            colour[sel] = sph.colour
            ir[sel] = sph.ir
        lam = np.clip(normal @ self.light_dir_ref, 0.0, 1.0)
        colour = colour * (0.55 + 0.45 * lam)[:, None]
        z = t.copy()
        z[~grid.valid.ravel()] = np.inf
        colour[~grid.valid.ravel()] = 0.0
        return Background(
            colour=np.clip(colour, 0, 1).reshape(h, w, 3).astype(np.float32),
            ir=np.clip(ir, 0, 1).reshape(h, w).astype(np.float32),
            z_m=z.reshape(h, w).astype(np.float32),
        )


def _unit_vec(v: Sequence[float]) -> F64:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def _face_axes(face: int) -> tuple[int, int]:
    """The two in-plane axes of a room face (0/1: x walls, 2/3: ceiling/floor, 4/5: z walls)."""
    return {0: (2, 1), 1: (2, 1), 2: (0, 2), 3: (0, 2), 4: (0, 1), 5: (0, 1)}[face]


def _bilinear(tex: F64, a: F64, b: F64) -> F64:
    """Periodic bilinear lookup of a (N, N) texture at continuous coordinates."""
    size = tex.shape[0]
    a0 = np.floor(a)
    b0 = np.floor(b)
    fa, fb = a - a0, b - b0
    i0 = a0.astype(np.int64) % size
    j0 = b0.astype(np.int64) % size
    i1 = (i0 + 1) % size
    j1 = (j0 + 1) % size
    out: F64 = (
        tex[i0, j0] * (1 - fa) * (1 - fb)
        + tex[i1, j0] * fa * (1 - fb)
        + tex[i0, j1] * (1 - fa) * fb
        + tex[i1, j1] * fa * fb
    )
    return out
