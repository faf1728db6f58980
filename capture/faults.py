"""Faults the simulator injects, each configurable per sensor.

Text form (``ballcal simulate --faults``): comma-separated ``key=value`` items,
per-sensor values as ``key.SENSOR=value``; or the path of a YAML file holding
the same keys as a mapping (per-sensor values as nested mappings)::

    drop=0.02,drop.ir=0.1,jitter_ms=1.5,offset_ms.depth=12,rate.ir=0.98,bursts=2,burst_s=1.5

* ``drop``: probability that a frame is lost (never written);
* ``jitter_ms``: std of Gaussian noise added to every timestamp;
* ``offset_ms``: a constant clock offset (sensor clock = true time + offset);
* ``rate``: frame-rate factor (actual rate = nominal x factor; 0.98 runs 2 % slow);
* ``bursts``/``burst_s``/``burst_sensors``: how many windows (and how long) in which
  the ball is hidden from some sensors (default: a random non-reference sensor each).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capture.errors import CaptureError

_PER_SENSOR = ("drop", "offset_ms", "rate", "jitter_ms")
_GLOBAL = ("bursts", "burst_s", "burst_sensors")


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

    def check(self, sensors: list[str]) -> None:
        """Raise ``CaptureError`` for unknown sensors or out-of-range values."""
        known = set(sensors)
        for key, table in (
            ("drop", self.drop),
            ("jitter_ms", self.jitter_ms),
            ("offset_ms", self.offset_ms),
            ("rate", self.rate),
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
