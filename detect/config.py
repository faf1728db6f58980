"""``DetectConfig`` from a YAML file (``--detect-config``): validation and the stage key.

The file is one YAML mapping whose keys are :class:`detect.frame.DetectConfig` field
names; fields it does not name keep their defaults. Values have the field's type: an
integer, a number (``.inf`` allowed), ``true``/``false``, or, for the per-modality
fields (``tuple[tuple[str, float], ...]``), a mapping of camera modality to number
(``{rgb: 0.30, mono: 0.34}``) or a list of ``[modality, number]`` pairs; ``{}`` or
``[]`` empties it (turns that feature off). Any other key or value is a one-line
``DetectError`` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ballcal.detect.errors import DetectError
from ballcal.detect.frame import DetectConfig
from ballcal.schemas.rig import Modality

PAIRS = "tuple[tuple[str, float], ...]"
"""How :class:`DetectConfig` types its per-modality fields."""

_MODALITIES = tuple(m.value for m in Modality if m.is_camera)


@functools.cache
def _field_types() -> dict[str, str]:
    hints = typing.get_type_hints(DetectConfig)
    out: dict[str, str] = {}
    for f in dataclasses.fields(DetectConfig):
        t = hints[f.name]
        out[f.name] = t.__name__ if isinstance(t, type) and typing.get_origin(t) is None else str(t)
    return out


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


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
        return tuple(pairs)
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
    return dataclasses.replace(cfg, **changes)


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
            out[f.name] = [list(p) for p in v] if isinstance(v, tuple) else v
    return out


def options_table() -> str:
    """The Markdown table of every option (name, type, default) that
    ``docs/detection.md`` holds (a test keeps the two equal)."""
    rows = ["| option | type | default |", "|---|---|---|"]
    types = _field_types()
    default = DetectConfig()
    for f in dataclasses.fields(DetectConfig):
        v = getattr(default, f.name)
        kind = types[f.name]
        if kind == PAIRS:
            shown = "{" + ", ".join(f"{m}: {x:g}" for m, x in v) + "}" if v else "{}"
            kind = "modality → number"
        elif isinstance(v, bool):
            shown = str(v).lower()
        else:
            shown = f"{v:g}" if isinstance(v, float) else str(v)
        rows.append(f"| `{f.name}` | {kind} | `{shown}` |")
    return "\n".join(rows)
