"""Every error of a rig file at once (``ballcal check-rig``), from the one validator.

:func:`schemas.rig.rig_from_dict` stops at the first error. :func:`rig_errors` runs it
again and again on a copy of the document, each time setting aside the key the last
error was about (``SchemaError.key_path``): an optional key is removed, a required one
gets a stand-in value, a sensor that cannot be repaired becomes a stand-in sensor whose
further errors are not reported. So each reported message is exactly the validator's,
in document order, and no second error is made up by the setting aside. An error
without a key path (one the validator does not place) ends the collection.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ballcal.schemas.errors import SchemaError
from ballcal.schemas.rig import (
    MAX_RESOLUTION_PX,
    MAX_RIG_FILE_BYTES,
    MIN_BALL_RADIUS_M,
    Rig,
    _load_yaml,
    rig_from_dict,
)

MAX_ERRORS = 200
"""At most this many errors are collected from one document."""

_REQUIRED_STAND_INS: dict[str, Any] = {
    "resolution": [MAX_RESOLUTION_PX, MAX_RESOLUTION_PX],  # any principal point lies inside
    "camera_matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
}
"""Stand-in values of the keys a camera needs, so its other keys are still checked."""

_SENSOR_KEY = re.compile(r"^sensors\[(\d+)\](?:\.([A-Za-z0-9_]+))?")


def _stand_in_sensor(i: int, name: str) -> dict[str, Any]:
    """A valid camera with its own frame and topics, for a sensor that cannot be repaired."""
    tag = f"_stand_in_{i}"
    return {
        "name": name,
        "modality": "rgb",
        "resolution": [2, 2],
        "camera_matrix": [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]],
        "frame_id": tag,
        "topics": {"image": f"/{tag}/image", "camera_info": f"/{tag}/info", "ball": f"/{tag}/b"},
        "working_range_m": [1.5, 2.0],  # beyond any accepted ball radius
    }


class _Collector:
    def __init__(self, data: Any) -> None:
        self.doc: Any = copy.deepcopy(data)
        self.masked_top: set[str] = set()
        self.masked: dict[int, set[str]] = {}
        self.stand_ins: set[int] = set()
        self.errors: list[str] = []

    def _usable_name(self, i: int) -> str:
        """The sensor's own name when it is a valid and first use, else a unique one."""
        nodes = self.doc["sensors"]
        name = nodes[i].get("name") if isinstance(nodes[i], Mapping) else None
        earlier = {n.get("name") for n in nodes[:i] if isinstance(n, Mapping)}
        valid = isinstance(name, str) and name and "/" not in name and " " not in name
        if valid and name not in earlier:
            return str(name)
        return f"_stand_in_{i}"

    def _stand_in(self, i: int) -> bool:
        if i in self.stand_ins:
            name = f"_stand_in_{i}"  # its own name clashed: one more try with a unique one
            if self.doc["sensors"][i]["name"] == name:
                return False
        else:
            name = self._usable_name(i)
        self.stand_ins.add(i)
        self.doc["sensors"][i] = _stand_in_sensor(i, name)
        return True

    def step(self, exc: SchemaError) -> bool:
        """Record ``exc`` unless it follows from a setting aside; set its key aside.
        False when the collection must end."""
        path = exc.key_path
        m = _SENSOR_KEY.match(path or "")
        nodes = self.doc.get("sensors") if isinstance(self.doc, Mapping) else None
        if m is not None and isinstance(nodes, list) and int(m.group(1)) < len(nodes):
            i, key = int(m.group(1)), m.group(2)
            if i in self.stand_ins:
                return self._stand_in(i)
            if key is not None and key in self.masked.get(i, set()):
                return self._stand_in(i)  # a key set aside is now missing: not reported
            self.errors.append(str(exc))
            node = nodes[i]
            if key is None or not isinstance(node, dict) or key not in node:
                return self._stand_in(i)
            if key in ("name", "modality"):
                return self._stand_in(i)
            masked = self.masked.setdefault(i, set())
            if key in _REQUIRED_STAND_INS:
                node[key] = copy.deepcopy(_REQUIRED_STAND_INS[key])
            else:
                del node[key]
            masked.add(key)
            if key.startswith("distortion_"):  # the model and its coefficients go together
                for k in ("distortion_model", "distortion_coefficients"):
                    node.pop(k, None)
                    masked.add(k)
            if key == "camera_info_file":  # what the file would have given
                for k, value in _REQUIRED_STAND_INS.items():
                    if k not in node:
                        node[k] = copy.deepcopy(value)
                        masked.add(k)
            return True
        if not path or not isinstance(self.doc, dict):
            self.errors.append(str(exc))
            return False
        top, _, rest = path.partition(".")
        top = top.split("[")[0]
        if top in self.masked_top:
            return False
        self.errors.append(str(exc))
        if top == "ball":
            ball = self.doc.get("ball")
            sub = rest.split("[")[0].split(".")[0]
            if isinstance(ball, dict) and sub and sub != "radius_m":
                ball.pop(sub, None)
                return True
            if isinstance(ball, dict) and sub == "radius_m":
                ball["radius_m"] = MIN_BALL_RADIUS_M
                return True
            self.doc["ball"] = {"radius_m": MIN_BALL_RADIUS_M}
        elif top in ("reference", "sensors"):
            return False  # the last checks, or nothing left to check
        else:
            self.doc.pop(top, None)
        self.masked_top.add(top)
        return True


def rig_errors(
    data: Any,
    origin: str = "<rig>",
    base_dir: Path | None = None,
    *,
    files_allowed: bool = True,
) -> tuple[Rig | None, list[str]]:
    """Validate a parsed rig document: ``(rig, [])`` when valid, else ``(None, errors)``
    with every error :func:`schemas.rig.rig_from_dict` finds, one message each."""
    try:
        return rig_from_dict(data, origin, base_dir, files_allowed=files_allowed), []
    except SchemaError as first:
        collector = _Collector(data)
        exc = first
        seen: set[tuple[str | None, str]] = set()
        for _ in range(4 * MAX_ERRORS):
            if (exc.key_path, str(exc)) in seen or len(collector.errors) >= MAX_ERRORS:
                break
            seen.add((exc.key_path, str(exc)))
            if not collector.step(exc):
                break
            try:
                rig_from_dict(collector.doc, origin, base_dir, files_allowed=files_allowed)
                break
            except SchemaError as again:
                exc = again
        return None, collector.errors or [str(first)]


def check_rig_file(path: str | Path) -> tuple[Rig | None, list[str]]:
    """:func:`rig_errors` of a rig YAML file; a file that cannot be read or parsed is
    one error (as :func:`schemas.rig.load_rig` words it)."""
    from ballcal.schemas.safeio import read_regular_file

    p = Path(path)
    try:
        raw = read_regular_file(p, "rig file", MAX_RIG_FILE_BYTES)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SchemaError(f"{p}: not a rig YAML file (not UTF-8 text)") from exc
        data = _load_yaml(text, str(p))
    except SchemaError as exc:
        return None, [str(exc)]
    return rig_errors(data, str(p), p.parent)
