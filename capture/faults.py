"""Faults the simulator injects, each configurable per sensor.

Text form (``ballcal simulate --faults``): comma-separated ``key=value`` items,
per-sensor values as ``key.SENSOR=value``; or the path of a YAML file holding
the same keys as a mapping (per-sensor values as nested mappings)::

    drop=0.02,drop.ir=0.1,jitter_ms=1.5,offset_ms.depth=12,rate.ir=0.98,bursts=2,burst_s=1.5
    radius_scale=1.025,depth_scale.depth=1.03

or, as YAML::

    drop: {"*": 0.02, ir: 0.1}
    radius_scale: 1.025
    depth_scale: {depth: 1.03}

* ``drop``: probability that a frame is lost (never written);
* ``jitter_ms``: std of Gaussian noise added to every timestamp;
* ``offset_ms``: a constant clock offset (sensor clock = true time + offset);
* ``rate``: frame-rate factor (actual rate = nominal x factor; 0.98 runs 2 % slow);
* ``bursts``/``burst_s``/``burst_sensors``: how many windows (and how long) in which
  the ball is hidden from some sensors (default: a random non-reference sensor each);
* ``radius_scale`` (global, in [0.5, 2]): the ball's TRUE radius is the rig's
  ``ball.radius_m`` x this factor. Every sensor renders the true ball (depth
  included) and the ground truth records it (``BallGroundTruth.radius_m`` on
  ``/ground_truth/ball`` and ``ball_radius_m`` in the ``ballcal.ground_truth``
  metadata record), while the rig embedded in the log keeps the nominal radius, so
  the detector assumes a wrong one (a ball 2.5 % larger than its label says);
* ``depth_scale.SENSOR`` (per depth sensor, in [0.8, 1.25]): the depths that sensor
  writes are the true depths x this factor (a structured-light camera reading
  F - 1 long: the whole point cloud scaled about the camera centre); recorded as
  ``depth_scale.SENSOR`` in the ``ballcal.ground_truth`` metadata record;
* ``exposure`` (global or per sensor, in [0.25, 4]; rgb, mono and IR): the exposure
  factor of the camera; above 1 the image overexposes and clips at 255 (an orange ball's
  red channel saturates first and its colour turns yellow-white);
* ``depth_bleed_px.SENSOR`` (per depth sensor, an integer 0-8): structured-light edge
  bleeding: the nearer side of every depth edge spreads this many pixels outwards (a
  ball's depth disc 3-5 px fatter than its silhouette).

Neither changes the ball's path: the walk is planned with the rig's nominal radius,
so a faulty and a fault-free log of the same seed see the same motion.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcal.capture.errors import CaptureError

_PER_SENSOR = (
    "drop",
    "offset_ms",
    "rate",
    "jitter_ms",
    "depth_scale",
    "exposure",
    "depth_bleed_px",
)
_GLOBAL = ("bursts", "burst_s", "burst_sensors", "radius_scale")

RADIUS_SCALE_RANGE = (0.5, 2.0)
"""Accepted ``radius_scale`` factors (true radius / the rig's)."""
DEPTH_SCALE_RANGE = (0.8, 1.25)
"""Accepted ``depth_scale`` factors (measured depth / true depth)."""
EXPOSURE_RANGE = (0.25, 4.0)
"""Accepted ``exposure`` factors."""
DEPTH_BLEED_MAX_PX = 8
"""Largest accepted ``depth_bleed_px``."""


@dataclass(frozen=True)
class FaultSpec:
    """Faults to inject. Dicts map sensor name -> value; ``*_all`` apply to every sensor."""

    drop_all: float = 0.0
    drop: Mapping[str, float] = field(default_factory=dict)
    jitter_ms_all: float = 0.0
    jitter_ms: Mapping[str, float] = field(default_factory=dict)
    offset_ms: Mapping[str, float] = field(default_factory=dict)
    rate: Mapping[str, float] = field(default_factory=dict)
    bursts: int = 0
    burst_s: float = 1.0
    burst_sensors: tuple[str, ...] = ()
    radius_scale: float = 1.0
    depth_scale: Mapping[str, float] = field(default_factory=dict)
    exposure_all: float = 1.0
    exposure: Mapping[str, float] = field(default_factory=dict)
    depth_bleed_px: Mapping[str, float] = field(default_factory=dict)

    def exposure_factor(self, sensor: str) -> float:
        """Exposure factor of a sensor (1.0: nominal; > 1 overexposes)."""
        return float(self.exposure.get(sensor, self.exposure_all))

    def bleed_px(self, sensor: str) -> int:
        """Depth edge bleeding of a sensor, pixels (0: none)."""
        return int(self.depth_bleed_px.get(sensor, 0))

    def true_radius_m(self, nominal_radius_m: float) -> float:
        """The ball's true radius given the rig's (nominal) one."""
        return float(nominal_radius_m) * self.radius_scale

    def depth_scale_factor(self, sensor: str) -> float:
        """Measured / true depth of a sensor (1.0: exact)."""
        return float(self.depth_scale.get(sensor, 1.0))

    def drop_prob(self, sensor: str) -> float:
        """Frame-drop probability of a sensor."""
        return float(self.drop.get(sensor, self.drop_all))

    def jitter_std_ms(self, sensor: str) -> float:
        """Timestamp jitter (1 sigma, ms) of a sensor."""
        return float(self.jitter_ms.get(sensor, self.jitter_ms_all))

    def clock_offset_ns(self, sensor: str) -> int:
        """Constant clock offset of a sensor, integer ns."""
        return round(float(self.offset_ms.get(sensor, 0.0)) * 1e6)

    def rate_factor(self, sensor: str) -> float:
        """Actual / nominal frame rate of a sensor."""
        return float(self.rate.get(sensor, 1.0))

    def check(self, sensors: list[str], depth_sensors: Collection[str] | None = None) -> None:
        """Raise ``CaptureError`` for unknown sensors or out-of-range values.

        ``depth_sensors``: the names of the rig's depth sensors (``depth_scale``
        applies to those only); ``None`` skips that check."""
        known = set(sensors)
        for key, table in (
            ("drop", self.drop),
            ("jitter_ms", self.jitter_ms),
            ("offset_ms", self.offset_ms),
            ("rate", self.rate),
            ("depth_scale", self.depth_scale),
            ("exposure", self.exposure),
            ("depth_bleed_px", self.depth_bleed_px),
        ):
            for name in table:
                if name not in known:
                    raise CaptureError(
                        f"faults: {key}.{name}: no sensor {name!r}; the rig has "
                        f"{', '.join(sensors)}"
                    )
        for name in self.burst_sensors:
            if name not in known:
                raise CaptureError(
                    f"faults: burst_sensors: no sensor {name!r}; the rig has {', '.join(sensors)}"
                )
        for name in sensors:
            if not 0.0 <= self.drop_prob(name) < 1.0:
                raise CaptureError(f"faults: drop for {name}: expected 0 <= p < 1")
            if self.jitter_std_ms(name) < 0:
                raise CaptureError(f"faults: jitter_ms for {name}: expected >= 0")
            if not 0.2 <= self.rate_factor(name) <= 5.0:
                raise CaptureError(f"faults: rate for {name}: expected a factor in [0.2, 5]")
        if self.bursts < 0 or self.burst_s <= 0:
            raise CaptureError("faults: bursts >= 0 and burst_s > 0 expected")
        lo, hi = RADIUS_SCALE_RANGE
        if not lo <= self.radius_scale <= hi:
            raise CaptureError(
                f"faults: radius_scale {self.radius_scale:g}: expected a factor in [{lo:g}, {hi:g}]"
            )
        lo, hi = EXPOSURE_RANGE
        for name in sensors:
            if not lo <= self.exposure_factor(name) <= hi:
                raise CaptureError(
                    f"faults: exposure for {name} {self.exposure_factor(name):g}: expected a "
                    f"factor in [{lo:g}, {hi:g}]"
                )
        for name, px in self.depth_bleed_px.items():
            if depth_sensors is not None and name not in depth_sensors:
                which = ", ".join(sorted(depth_sensors)) or "none"
                raise CaptureError(
                    f"faults: depth_bleed_px.{name}: {name} is not a depth sensor (this "
                    f"rig's: {which})"
                )
            if px != int(px) or not 0 <= px <= DEPTH_BLEED_MAX_PX:
                raise CaptureError(
                    f"faults: depth_bleed_px.{name} {px:g}: expected an integer 0-"
                    f"{DEPTH_BLEED_MAX_PX}"
                )
        lo, hi = DEPTH_SCALE_RANGE
        for name, factor in self.depth_scale.items():
            if depth_sensors is not None and name not in depth_sensors:
                which = ", ".join(sorted(depth_sensors)) or "none"
                raise CaptureError(
                    f"faults: depth_scale.{name}: {name} is not a depth sensor; depth_scale "
                    f"applies to depth sensors only (this rig's: {which})"
                )
            if not lo <= factor <= hi:
                raise CaptureError(
                    f"faults: depth_scale.{name} {factor:g}: expected a factor in [{lo:g}, {hi:g}]"
                )

    @property
    def changes_truth(self) -> bool:
        """True when the faults change the physical truth (ball radius, depth scale)
        beyond the rig's description, i.e. when the log records them as ground truth."""
        return self.radius_scale != 1.0 or any(v != 1.0 for v in self.depth_scale.values())

    def ground_truth_metadata(self, rig_radius_m: float) -> dict[str, str]:
        """The ``ballcal.ground_truth`` metadata record of a log simulated with these
        faults: ``ball_radius_m`` (the true radius), ``radius_scale`` and one
        ``depth_scale.SENSOR`` per scaled sensor (``repr`` of the floats, exact)."""
        out = {
            "ball_radius_m": repr(self.true_radius_m(rig_radius_m)),
            "radius_scale": repr(float(self.radius_scale)),
        }
        for name in sorted(self.depth_scale):
            out[f"depth_scale.{name}"] = repr(float(self.depth_scale[name]))
        return out

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """From the text form or a YAML file path (see the module docstring)."""
        p = Path(text)
        if p.suffix in (".yaml", ".yml") or (p.is_file() and "=" not in text):
            return cls.from_mapping(_load_yaml(p), origin=str(p))
        items: dict[str, Any] = {}
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                keys = ", ".join(_PER_SENSOR + _GLOBAL)
                raise CaptureError(f"faults: {part!r}: expected key=value (keys: {keys})")
            key, value = (s.strip() for s in part.split("=", 1))
            if "." in key:
                base, sensor = key.split(".", 1)
                items.setdefault(base, {})
                if not isinstance(items[base], dict):
                    items[base] = {"*": items[base]}
                items[base][sensor] = value
            elif isinstance(items.get(key), dict):
                items[key]["*"] = value
            else:
                items[key] = value
        return cls.from_mapping(items, origin="--faults")

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], origin: str = "faults") -> FaultSpec:
        """From a mapping (the YAML form); values may be strings of numbers."""
        unknown = set(m) - set(_PER_SENSOR + _GLOBAL)
        if unknown:
            raise CaptureError(
                f"{origin}: unknown fault key(s) {', '.join(sorted(unknown))}; expected "
                f"{', '.join(_PER_SENSOR + _GLOBAL)}"
            )

        def num(key: str, v: Any) -> float:
            try:
                value = float(v)
            except (TypeError, ValueError) as exc:
                raise CaptureError(f"{origin}: {key}: expected a number, got {v!r}") from exc
            if not math.isfinite(value):
                raise CaptureError(f"{origin}: {key}: expected a finite number, got {v!r}")
            return value

        def split(key: str) -> tuple[float | None, dict[str, float]]:
            v = m.get(key)
            if v is None:
                return None, {}
            if isinstance(v, Mapping):
                table = {str(k): num(f"{key}.{k}", x) for k, x in v.items() if k != "*"}
                return (num(key, v["*"]) if "*" in v else None), table
            return num(key, v), {}

        drop_all, drop = split("drop")
        jit_all, jit = split("jitter_ms")
        off_all, off = split("offset_ms")
        rate_all, rate = split("rate")
        if off_all is not None or rate_all is not None:
            raise CaptureError(
                f"{origin}: offset_ms and rate are per sensor: write offset_ms.SENSOR=..."
            )
        ds_all, depth_scale = split("depth_scale")
        if ds_all is not None:
            raise CaptureError(
                f"{origin}: depth_scale is per sensor: write depth_scale.SENSOR=... "
                "(each depth sensor's own factor)"
            )
        bleed_all, bleed = split("depth_bleed_px")
        if bleed_all is not None:
            raise CaptureError(
                f"{origin}: depth_bleed_px is per sensor: write depth_bleed_px.SENSOR=N"
            )
        exp_all, exposure = split("exposure")
        rs = m.get("radius_scale", 1.0)
        if isinstance(rs, Mapping):
            raise CaptureError(
                f"{origin}: radius_scale is global (one ball): write radius_scale=F, "
                "not radius_scale.SENSOR=F"
            )
        sensors = m.get("burst_sensors", ())
        if isinstance(sensors, str):
            sensors = tuple(s for s in sensors.replace("+", " ").split() if s)
        return cls(
            drop_all=drop_all or 0.0,
            drop=drop,
            jitter_ms_all=jit_all or 0.0,
            jitter_ms=jit,
            offset_ms=off,
            rate=rate,
            bursts=int(num("bursts", m.get("bursts", 0))),
            burst_s=num("burst_s", m.get("burst_s", 1.0)),
            burst_sensors=tuple(str(s) for s in sensors),
            radius_scale=num("radius_scale", rs),
            depth_scale=depth_scale,
            exposure_all=1.0 if exp_all is None else exp_all,
            exposure=exposure,
            depth_bleed_px=bleed,
        )


def _load_yaml(p: Path) -> Mapping[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise CaptureError(f"{p}: fault file not found") from exc
    except UnicodeDecodeError as exc:
        raise CaptureError(f"{p}: not a fault YAML file (not UTF-8 text)") from exc
    except yaml.YAMLError as exc:
        raise CaptureError(f"{p}: not valid YAML: {exc}") from exc
    if not isinstance(data, Mapping):
        raise CaptureError(f"{p}: expected a mapping of fault keys")
    return data
