"""Live feedback while capturing: coverage, co-visibility, a running calibration, readiness.

:class:`LiveMonitor` is the pure core (no threads, no I/O, no viewer): it is fed the frames
of a capture (already decimated, :class:`Decimator`), runs the detector on each
(:func:`detect.detect_frame`, one tracking state per sensor) and keeps

* per sensor, an image-plane **coverage grid** (detections per cell), the span of the
  detected centres across the image (fraction of the width and of the height) and the
  thirds of the image the ball never reached (hints: ``mono: ball never in the left
  third``);
* the **co-visibility graph**: per sensor pair, the detections taken together (stamps
  within half the fastest frame period) and the 3D spread of those shared ball centres
  (principal standard deviations in the first sensor's frame, and σ2/σ1, the conditioning
  the calibration's degeneracy check uses);
* a running **quick calibration**: every ``solve_every`` new detections, the calibration
  stage of ``ballcal run`` on what is there (SPW per pair, then the joint solve:
  :func:`replay.calibio.calibrate_with_rig` with :class:`replay.pipeline.RunOptions`'
  defaults), so each pose's 1σ is the one the offline calibration would report on the
  same detections;
* a **readiness verdict** per sensor: ready when its pose 1σ (largest of the three
  translation axes, largest of roll/pitch/yaw) is at most ``target_mm`` / ``target_deg``,
  the detections span at least ``min_span`` of the image width or height (the ball
  moved across the image, not only about one spot), and the residuals point to no clock
  offset (its size from a second solve that estimates the clocks); otherwise the
  reasons, in words (``mono: ball seen over only 4 % x 3 % of the image ..., never in
  the left third``, ``ir–depth: only 14 shared points``, ``ir: clock looks 30 ms
  late``). The verdict follows the calibration's own uncertainty, so it does not demand
  image thirds the working volume never reaches; those are hints. The reference sensor
  has no pose to determine: it is ready when its coverage is spread.

The same frames in the same order give the same verdicts (detection is seeded by the
frame index, the calibration is deterministic).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.errors import ReplayError
from ballcal.schemas.rig import Modality, Rig, SensorSpec

F64 = npt.NDArray[np.float64]

LIVE_STATUS_TOPIC = "/live/status"
"""``foxglove.Log``: one message per live update; ``message`` = the status as JSON
(:meth:`LiveStatus.to_dict`), ``name`` = ``ballcal.live``."""
LIVE_COVERAGE_SUFFIX = "/live_coverage"
"""``foxglove.RawImage`` (mono8): each sensor's coverage grid at each update, on
``/<sensor>/live_coverage`` (:func:`coverage_topic`)."""
CLOCK_MIN_MS = 5.0
"""A clock offset the residuals point to is reported when larger than this and than 3σ."""
WEAK_LINK_POINTS = 50
"""A sensor that misses its target names its weakest link when it shares fewer samples."""
THIRDS = (("left", "centre", "right"), ("top", "middle", "bottom"))


def coverage_topic(sensor: SensorSpec) -> str:
    """The live coverage topic of ``sensor`` (``/<name>/live_coverage``)."""
    return f"/{sensor.name}{LIVE_COVERAGE_SUFFIX}"


@dataclass(frozen=True)
class LiveOptions:
    """Options of the live monitor (each default is the documented one).

    ``target_mm`` / ``target_deg``: the pose 1σ a sensor must reach. ``decimate``: keep the
    first frame of each sensor in every slot of ``decimate`` frame periods of the fastest
    sensor. ``solve_every``: new detections between two quick calibrations.
    ``grid_cols``: coverage grid columns (rows follow the image's aspect). ``min_span``:
    fraction of the image width or height the detected centres must span.
    ``detector``: as :func:`detect.detect_frame` (``auto``: the shipped model when present).
    """

    target_mm: float = 2.0
    target_deg: float = 0.05
    decimate: int = 2
    solve_every: int = 12
    grid_cols: int = 16
    min_span: float = 0.1
    detector: str = "auto"

    def __post_init__(self) -> None:
        for name in ("target_mm", "target_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ReplayError(f"live: {name} must be > 0, got {v}")
        if self.decimate < 1 or self.solve_every < 1 or self.grid_cols < 3:
            raise ReplayError(
                "live: decimate and solve_every must be >= 1 and grid_cols >= 3, got "
                f"{self.decimate}, {self.solve_every}, {self.grid_cols}"
            )
        if not (0.0 <= self.min_span <= 1.0):
            raise ReplayError(f"live: min_span must be in [0, 1], got {self.min_span}")


class Decimator:
    """Which frames the live monitor gets: the first frame of each sensor in every slot of
    ``decimate`` frame periods of the rig's fastest camera, counted from the first stamp
    offered (slots start half a period early, so frames on the slot grid are inside)."""

    def __init__(self, rig: Rig, decimate: int) -> None:
        rates = [s.frame_rate_hz for s in rig.sensors if s.modality.is_camera]
        self.period_ns = round(1e9 / max(rates)) if rates else round(1e9 / 30)
        self.slot_ns = self.period_ns * decimate
        self.start_ns: int | None = None
        self.last_slot: dict[str, int] = {}

    def frame_of(self, stamp_ns: int) -> int:
        """Frames of the fastest sensor from the first stamp to ``stamp_ns`` (0-based)."""
        start = stamp_ns if self.start_ns is None else self.start_ns
        return int((stamp_ns - start + self.period_ns // 2) // self.period_ns)

    def accept(self, sensor: str, stamp_ns: int) -> bool:
        """True when this frame is the sensor's first in its slot."""
        if self.start_ns is None:
            self.start_ns = stamp_ns
        slot = (stamp_ns - self.start_ns + self.period_ns // 2) // self.slot_ns
        if self.last_slot.get(sensor, -1) >= slot:
            return False
        self.last_slot[sensor] = int(slot)
        return True


@dataclass(frozen=True)
class PairLink:
    """Co-visibility of two sensors: ``shared`` detections taken together; ``spread_m``:
    principal standard deviations (m, largest first) of the shared ball centres in ``a``'s
    frame; ``conditioning``: spread[1] / spread[0] (0 = on a line)."""

    a: str
    b: str
    shared: int
    spread_m: tuple[float, float, float]
    conditioning: float


@dataclass(frozen=True)
class SensorReadiness:
    """One sensor's live verdict. ``t_sigma_mm``/``rot_sigma_deg``: the largest 1σ of its
    pose's translation axes and of roll/pitch/yaw in the last quick calibration (None:
    not calibrated yet; 0 for the reference). ``span``: fraction of the image width and
    height the detected centres span; ``thirds``: detections per third of the image
    (columns left-centre-right, rows top-middle-bottom). ``reasons``: what is missing."""

    sensor: str
    ready: bool
    detections: int
    span: tuple[float, float]
    thirds: tuple[tuple[int, int, int], tuple[int, int, int]]
    t_sigma_mm: float | None
    rot_sigma_deg: float | None
    clock_offset_ms: float | None
    reasons: tuple[str, ...]
    hints: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return {
            "sensor": self.sensor,
            "ready": self.ready,
            "detections": self.detections,
            "span": list(self.span),
            "thirds": [list(t) for t in self.thirds],
            "t_sigma_mm": self.t_sigma_mm,
            "rot_sigma_deg": self.rot_sigma_deg,
            "clock_offset_ms": self.clock_offset_ms,
            "reasons": list(self.reasons),
            "hints": list(self.hints),
        }


@dataclass(frozen=True)
class LiveStatus:
    """The monitor's state after an update. ``frame``: frames of the fastest sensor up to
    the newest frame seen; ``frames_seen``: frames detected on (all sensors);
    ``solved_at_frame``: ``frame`` at the last quick calibration (-1: none yet);
    ``calibration_error``: why the last one failed (empty when it ran)."""

    stamp_ns: int
    frame: int
    frames_seen: int
    solved_at_frame: int
    sensors: dict[str, SensorReadiness]
    pairs: list[PairLink]
    calibration_error: str = ""
    target_mm: float = 2.0
    target_deg: float = 0.05

    @property
    def all_ready(self) -> bool:
        """Every sensor ready."""
        return bool(self.sensors) and all(s.ready for s in self.sensors.values())

    def reasons(self) -> list[str]:
        """Every sensor's reasons, in the rig's order (each once)."""
        return list(dict.fromkeys(r for s in self.sensors.values() for r in s.reasons))

    def line(self) -> str:
        """One compact status line (for a non-terminal: one per update)."""
        parts = []
        for s in self.sensors.values():
            if s.ready:
                parts.append(f"{s.sensor} ready")
            elif s.t_sigma_mm is not None and s.rot_sigma_deg is not None and s.t_sigma_mm > 0:
                parts.append(f"{s.sensor} {s.t_sigma_mm:.1f}mm/{s.rot_sigma_deg:.3f}deg")
            else:
                parts.append(f"{s.sensor} {s.detections} det")
        head = f"live frame {self.frame}: " + ", ".join(parts)
        if self.all_ready:
            return head + " -- ALL READY"
        missing = self.reasons()
        return head + (f" | {missing[0]}" if missing else "")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (the payload of :data:`LIVE_STATUS_TOPIC`)."""
        return {
            "stamp_ns": self.stamp_ns,
            "frame": self.frame,
            "frames_seen": self.frames_seen,
            "solved_at_frame": self.solved_at_frame,
            "all_ready": self.all_ready,
            "target_mm": self.target_mm,
            "target_deg": self.target_deg,
            "calibration_error": self.calibration_error,
            "sensors": {n: s.to_dict() for n, s in self.sensors.items()},
            "pairs": [
                {
                    "a": p.a,
                    "b": p.b,
                    "shared": p.shared,
                    "spread_m": list(p.spread_m),
                    "conditioning": p.conditioning,
                }
                for p in self.pairs
            ],
        }


@dataclass
class _SensorState:
    spec: SensorSpec
    grid: npt.NDArray[np.int64]
    stamps: list[int] = field(default_factory=list)
    centres: list[F64] = field(default_factory=list)
    covs: list[F64] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    px: list[tuple[float, float]] = field(default_factory=list)
    track: Any = None


def grid_shape(sensor: SensorSpec, cols: int) -> tuple[int, int]:
    """(rows, cols) of a sensor's coverage grid: ``cols`` columns, square-ish cells."""
    rows = max(2, round(cols * sensor.height_px / max(sensor.width_px, 1)))
    return rows, cols


def spread_of(points_m: F64) -> tuple[tuple[float, float, float], float]:
    """Principal standard deviations (m, largest first) of (N, 3) points and σ2/σ1."""
    if points_m.shape[0] < 2:
        return (0.0, 0.0, 0.0), 0.0
    centred = points_m - points_m.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False) / math.sqrt(points_m.shape[0])
    s = (float(sv[0]), float(sv[1]), float(sv[2]) if sv.size > 2 else 0.0)
    return s, (s[1] / s[0] if s[0] > 0 else 0.0)


class LiveMonitor:
    """The live core: feed frames (:meth:`add_frame`) or ready observations
    (:meth:`add_observation`), call :meth:`maybe_solve` after each, read :meth:`status`.

    ``model``: an ``OnnxDetector`` for ``detector="auto"|"onnx"`` (None: Hough only under
    ``auto``). ``calibrate_params``: the calibration's parameters (default: those of
    ``ballcal run``)."""

    def __init__(
        self,
        rig: Rig,
        options: LiveOptions | None = None,
        *,
        model: Any = None,
        calibrate_params: Mapping[str, Any] | None = None,
    ) -> None:
        from ballcal.detect import TrackState
        from ballcal.replay.pipeline import RunOptions

        self.rig = rig
        self.options = options or LiveOptions()
        self.model = model
        self.params = dict(calibrate_params or RunOptions().calibrate_params())
        cams = [s for s in rig.sensors if s.modality.is_camera]
        if not cams:
            raise ReplayError(f"rig {rig.name}: no camera to monitor live")
        self.sensors = {
            s.name: _SensorState(
                spec=s,
                grid=np.zeros(grid_shape(s, self.options.grid_cols), dtype=np.int64),
                track=TrackState(),
            )
            for s in cams
        }
        self.decimator = Decimator(rig, self.options.decimate)
        self.tolerance_ns = self.decimator.period_ns // 2
        self.frames_seen = 0
        self.frame = 0
        self.stamp_ns = 0
        self.new_since_solve = 0
        self.solved_at_frame = -1
        self.calibration: Any = None
        self.calibration_error = "no calibration yet"
        self.clock_ms: dict[str, float] = {}

    # ------------------------------------------------------------------ input
    def add_frame(self, sensor: str, frame_index: int, stamp_ns: int, image: Any) -> Any:
        """Detect the ball in one frame; returns the ``detect.Observation``."""
        from ballcal.detect import detect_frame

        st = self._state(sensor)
        obs = detect_frame(
            st.spec,
            image,
            self.rig.ball.radius_m,
            detector=self.options.detector,
            state=st.track,
            model=self.model,
            hint_rgb=self.rig.ball.colour_hint_rgb,
            seed=frame_index,
        )
        self.add_observation(sensor, frame_index, stamp_ns, obs)
        return obs

    def add_observation(self, sensor: str, frame_index: int, stamp_ns: int, obs: Any) -> None:
        """Record one observation (a ``detect.Observation``) of ``sensor``."""
        st = self._state(sensor)
        self.frames_seen += 1
        if self.decimator.start_ns is None:
            self.decimator.start_ns = stamp_ns
        self.stamp_ns = max(self.stamp_ns, stamp_ns)
        self.frame = max(self.frame, self.decimator.frame_of(stamp_ns))
        if not obs.detected or obs.centre_m is None:
            return
        st.stamps.append(int(stamp_ns))
        st.centres.append(np.asarray(obs.centre_m, dtype=np.float64))
        cov = obs.covariance_m2 if obs.covariance_m2 is not None else np.eye(3) * 1e-4
        st.covs.append(np.asarray(cov, dtype=np.float64))
        st.frames.append(int(frame_index))
        if obs.circle is not None:
            x = float(obs.circle.cx) / st.spec.width_px
            y = float(obs.circle.cy) / st.spec.height_px
            st.px.append((x, y))
            rows, cols = st.grid.shape
            if 0.0 <= x < 1.0 and 0.0 <= y < 1.0:
                st.grid[int(y * rows), int(x * cols)] += 1
        self.new_since_solve += 1

    def _state(self, sensor: str) -> _SensorState:
        st = self.sensors.get(sensor)
        if st is None:
            raise ReplayError(
                f"live: no camera {sensor!r} in rig {self.rig.name} "
                f"(cameras: {', '.join(self.sensors)})"
            )
        return st

    # ------------------------------------------------------------------ calibration
    def tracks(self) -> dict[str, Any]:
        """Per sensor with detections, its ``calibrate.CentreTrack`` so far."""
        from ballcal.calibrate import CentreTrack

        out = {}
        for name, st in self.sensors.items():
            if not st.stamps:
                continue
            n = len(st.stamps)
            out[name] = CentreTrack(
                sensor=name,
                stamps_ns=np.array(st.stamps, dtype=np.int64),
                centres_m=np.array(st.centres, dtype=np.float64).reshape(n, 3),
                covariances_m2=np.array(st.covs, dtype=np.float64).reshape(n, 3, 3),
                frame_index=np.array(st.frames, dtype=np.int64),
            )
        return out

    def maybe_solve(self) -> bool:
        """Run the quick calibration when ``solve_every`` detections came since the last;
        True when it ran."""
        if self.new_since_solve < self.options.solve_every:
            return False
        self.solve()
        return True

    def solve(self) -> None:
        """The quick calibration now (SPW per pair and the joint solve, as ``ballcal run``)."""
        from ballcal.calibrate import CalibrationError
        from ballcal.replay.calibio import calibrate_with_rig

        self.new_since_solve = 0
        self.solved_at_frame = self.frame
        tracks = self.tracks()
        if self.rig.reference not in tracks:
            self.calibration = None
            self.calibration_error = f"reference {self.rig.reference} has not seen the ball yet"
            return
        self.clock_ms = {}
        try:
            self.calibration = calibrate_with_rig(tracks, self.rig, self.rig.reference, self.params)
            self.calibration_error = ""
        except (CalibrationError, ReplayError) as exc:
            self.calibration = None
            self.calibration_error = str(exc)
            return
        joint = self.calibration.joint
        late = [n for n, js in ({} if joint is None else joint.sensors).items() if _clock_alarm(js)]
        if late:  # the size of the offset: a solve that estimates the clocks
            try:
                fit = calibrate_with_rig(
                    tracks,
                    self.rig,
                    self.rig.reference,
                    {**self.params, "time_offsets": "estimate"},
                )
            except (CalibrationError, ReplayError):
                return
            for n in late:
                js = fit.joint.sensors.get(n) if fit.joint is not None else None
                if js is not None and js.time_offset_ns is not None:
                    self.clock_ms[n] = js.time_offset_ns / 1e6

    # ------------------------------------------------------------------ verdicts
    def pairs(self) -> list[PairLink]:
        """The co-visibility graph: every pair of cameras, detections within half the
        fastest frame period of each other."""
        names = list(self.sensors)
        stamps = {n: np.array(self.sensors[n].stamps, dtype=np.int64) for n in names}
        out = []
        for i, a in enumerate(names):
            sa = stamps[a]
            order = np.argsort(sa, kind="stable")
            sorted_a = sa[order]
            for b in names[i + 1 :]:
                sb = stamps[b]
                if sorted_a.size == 0 or sb.size == 0:
                    out.append(PairLink(a, b, 0, (0.0, 0.0, 0.0), 0.0))
                    continue
                j = np.searchsorted(sorted_a, sb)
                lo = np.clip(j - 1, 0, sorted_a.size - 1)
                hi = np.clip(j, 0, sorted_a.size - 1)
                k = np.where(np.abs(sorted_a[lo] - sb) <= np.abs(sorted_a[hi] - sb), lo, hi)
                near = np.abs(sorted_a[k] - sb) <= self.tolerance_ns
                idx = np.unique(order[k[near]])
                pts = np.array(self.sensors[a].centres, dtype=np.float64).reshape(-1, 3)[idx]
                spread, cond = spread_of(pts)
                out.append(PairLink(a, b, int(idx.size), spread, cond))
        return out

    def status(self) -> LiveStatus:
        """The verdicts now."""
        o = self.options
        pairs = self.pairs()
        joint = None if self.calibration is None else self.calibration.joint
        sensors: dict[str, SensorReadiness] = {}
        for name, st in self.sensors.items():
            reasons: list[str] = []
            n = len(st.stamps)
            px = np.array(st.px, dtype=np.float64).reshape(-1, 2)
            span = (float(np.ptp(px[:, 0])), float(np.ptp(px[:, 1]))) if px.shape[0] else (0.0, 0.0)
            thirds = tuple(
                tuple(int(v) for v in np.histogram(px[:, k], bins=3, range=(0.0, 1.0))[0])
                for k in (0, 1)
            )
            if n == 0:
                reasons.append(f"{name}: ball not seen yet")
            never = [
                f"the {THIRDS[axis][k]} third"
                for axis in (0, 1)
                for k in range(3)
                if thirds[axis][k] == 0
            ]
            hints = [f"{name}: ball never in {' or '.join(never)}"] if n and never else []
            if n and max(span) < o.min_span:
                reasons.append(
                    f"{name}: ball seen over only {100 * span[0]:.0f} % x {100 * span[1]:.0f} % "
                    f"of the image (needs {100 * o.min_span:.0f} % across)"
                    + (f", never in {' or '.join(never)}" if never else "")
                )
            t_sig: float | None = None
            r_sig: float | None = None
            clock: float | None = None
            if name == self.rig.reference:
                t_sig, r_sig = 0.0, 0.0
            elif joint is not None and name in joint.sensors:
                js = joint.sensors[name]
                t_sig, r_sig = float(max(js.t_sigma_mm)), float(max(js.rpy_sigma_deg))
                if t_sig > o.target_mm or r_sig > o.target_deg:
                    reasons.append(
                        f"{name}: pose 1σ {t_sig:.2f} mm / {r_sig:.3f}° "
                        f"(target {o.target_mm:g} mm / {o.target_deg:g}°)"
                    )
                    if js.weakest_link is not None and js.weakest_link[2] < WEAK_LINK_POINTS:
                        a, b, k = js.weakest_link
                        reasons.append(f"{a}–{b}: only {k} shared points")
                if _clock_alarm(js):
                    off = self.clock_ms.get(name, js.implied_time_offset_ms or 0.0)
                    clock = float(off)
                    reasons.append(
                        f"{name}: clock looks {abs(off):.0f} ms {'late' if off > 0 else 'early'}"
                    )
            elif n > 0:
                shared = [p for p in pairs if name in (p.a, p.b)]
                best = max(shared, key=lambda p: p.shared, default=None)
                why = self.calibration_error or "no path to the reference"
                if best is not None and best.shared < self.params.get("min_pair_points", 6):
                    reasons.append(f"{best.a}–{best.b}: only {best.shared} shared points")
                else:
                    reasons.append(f"{name}: not calibrated yet ({why})")
            ready = not reasons
            sensors[name] = SensorReadiness(
                sensor=name,
                ready=ready,
                detections=n,
                span=span,
                thirds=(thirds[0], thirds[1]),  # type: ignore[arg-type]
                t_sigma_mm=t_sig,
                rot_sigma_deg=r_sig,
                clock_offset_ms=clock,
                reasons=tuple(reasons),
                hints=tuple(hints),
            )
        return LiveStatus(
            stamp_ns=self.stamp_ns,
            frame=self.frame,
            frames_seen=self.frames_seen,
            solved_at_frame=self.solved_at_frame,
            sensors=sensors,
            pairs=pairs,
            calibration_error=self.calibration_error,
            target_mm=o.target_mm,
            target_deg=o.target_deg,
        )

    def coverage_image(self, sensor: str) -> npt.NDArray[np.uint8]:
        """(rows, cols) uint8 coverage map: 0 = never seen there, else 64 + detections
        scaled to 255 at the fullest cell."""
        g = self._state(sensor).grid
        out = np.zeros(g.shape, dtype=np.uint8)
        if g.max() > 0:
            seen = g > 0
            out[seen] = (64 + 191 * g[seen] / g.max()).astype(np.uint8)
        return out


def _clock_alarm(js: Any) -> bool:
    """True when a joint result's residuals point to a clock offset (> 5 ms and > 3σ)."""
    off, sig = js.implied_time_offset_ms, js.implied_time_offset_sigma_ms
    return off is not None and sig is not None and abs(off) > max(CLOCK_MIN_MS, 3 * sig)


def is_depth(sensor: SensorSpec) -> bool:
    """True for a depth camera."""
    return sensor.modality is Modality.DEPTH
