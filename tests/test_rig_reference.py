"""docs/rig.md and schemas/rig.schema.json against the rig validator (schemas/rig.py).

The keys the validator accepts at each level are read from the validator itself: an
unknown key at that level is refused with the list of accepted keys. A key the validator
accepts that the page or the schema lacks fails, and so does one they list that the
validator refuses. Every shipped rig must validate against the schema.
"""

from __future__ import annotations

import copy
import json
import re
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import yaml

from ballcal.replay.presets import RIGS_DIR, preset_names, resolve_rig
from ballcal.schemas import SchemaError
from ballcal.schemas.rig import SourceType, rig_from_dict

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "rig.md"
UNKNOWN = "zz_not_a_key"


def _lab4() -> dict[str, Any]:
    data = yaml.safe_load(resolve_rig("lab4").read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


def _accepted(doc: dict[str, Any]) -> set[str]:
    """The keys the validator lists when it refuses ``UNKNOWN`` in ``doc``."""
    with pytest.raises(SchemaError) as info:
        rig_from_dict(doc, "rig.yaml")
    exc = info.value
    assert exc.key_path is not None and exc.key_path.endswith(UNKNOWN), str(exc)
    found = re.search(r"unknown key; expected one of (.+)$", str(exc))
    assert found, str(exc)
    return {k.strip() for k in found.group(1).split(",")}


def _probe(level: str) -> set[str]:
    doc = _lab4()
    sensor = doc["sensors"][1]  # not the reference
    if level == "rig":
        doc[UNKNOWN] = 1
    elif level == "ball":
        doc["ball"][UNKNOWN] = 1
    elif level == "sensor":
        sensor[UNKNOWN] = 1
    elif level == "topics":
        sensor["topics"] = {UNKNOWN: "/x"}
    elif level == "topics.rgbd":  # an rgbd sensor's topics: its depth stream's too
        sensor["modality"] = "rgbd"
        sensor["topics"] = {UNKNOWN: "/x"}
    elif level == "pose":
        sensor["ref_from_sensor"][UNKNOWN] = 1
    elif level == "camera_matrix":
        flat = [v for row in sensor["camera_matrix"] for v in row]
        sensor["camera_matrix"] = {"data": flat, UNKNOWN: 1}
    elif level.startswith("source."):
        sensor["source"] = {"type": level.split(".", 1)[1], UNKNOWN: 1}
    else:  # pragma: no cover - a level the test does not know
        raise AssertionError(level)
    return _accepted(doc)


LEVELS = [
    "rig",
    "ball",
    "sensor",
    "topics",
    "topics.rgbd",
    "pose",
    "camera_matrix",
    *(f"source.{t.value}" for t in SourceType),
]


def _doc_tables() -> dict[str, set[str]]:
    """``<!-- keys: LEVEL -->`` marks a table; its first column's `key`s."""
    tables: dict[str, set[str]] = {}
    level: str | None = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        marker = re.fullmatch(r"<!-- keys: (\S+) -->", line.strip())
        if marker:
            level = marker.group(1)
            assert level not in tables, f"docs/rig.md: two tables for {level}"
            tables[level] = set()
            continue
        if level is None:
            continue
        if line.startswith("|"):
            key = re.match(r"\|\s*`([^`]+)`\s*\|", line)
            if key:
                tables[level].add(key.group(1))
        elif line.strip():
            level = None
    return tables


def _schema() -> dict[str, Any]:
    text = resources.files("ballcal.schemas").joinpath("rig.schema.json").read_text("utf-8")
    data = json.loads(text)
    assert isinstance(data, dict)
    return data


def _schema_keys(level: str) -> set[str]:
    s = _schema()
    defs = s["$defs"]
    node = {
        "rig": s,
        "ball": s["properties"]["ball"],
        "sensor": defs["sensor"],
        "topics": defs["sensor"]["properties"]["topics"],
        "topics.rgbd": defs["sensor"]["properties"]["topics"],
        "pose": defs["pose"],
    }.get(level)
    if level == "camera_matrix":
        node = next(
            v
            for v in defs["sensor"]["properties"]["camera_matrix"]["oneOf"]
            if v.get("type") == "object"
        )
    if level.startswith("source."):
        t = level.split(".", 1)[1]
        node = next(
            v
            for v in defs["sensor"]["properties"]["source"]["oneOf"]
            if v["properties"]["type"]["const"] == t
        )
    assert node is not None, level
    assert node.get("additionalProperties") is False, level  # unknown keys refused too
    if level == "topics":  # the schema refuses depth unless the modality is rgbd
        return set(node["properties"]) - {"depth"}
    return set(node["properties"])


def test_every_level_of_the_validator_has_a_table() -> None:
    assert set(_doc_tables()) == set(LEVELS)


@pytest.mark.parametrize("level", LEVELS)
def test_doc_lists_exactly_the_keys_the_validator_accepts(level: str) -> None:
    accepted = _probe(level)
    documented = _doc_tables().get(level, set())
    assert not accepted - documented, f"docs/rig.md {level}: missing {accepted - documented}"
    assert not documented - accepted, f"docs/rig.md {level}: refused {documented - accepted}"


@pytest.mark.parametrize("level", LEVELS)
def test_schema_lists_exactly_the_keys_the_validator_accepts(level: str) -> None:
    assert _schema_keys(level) == _probe(level), level


def test_schema_is_valid_and_every_shipped_rig_passes_it() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    schema = _schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    assert preset_names(), RIGS_DIR
    for name in preset_names():
        doc = yaml.safe_load(resolve_rig(name).read_text(encoding="utf-8"))
        errors = [e.message for e in validator.iter_errors(doc)]
        assert errors == [], f"{name}: {errors}"


def test_schema_refuses_what_the_validator_refuses() -> None:
    """Structural faults: the validator and the schema both refuse each one."""
    jsonschema = pytest.importorskip("jsonschema")
    validator = jsonschema.Draft202012Validator(_schema())
    faults: list[tuple[tuple[Any, ...], Any]] = [
        (("ball", "radius_m"), 2.0),
        (("sensors", 1, "modality"), "sonar"),
        (("sensors", 1, "resolution"), [640]),
        (("sensors", 1, "frame_rate_hz"), 0),
        (("sensors", 1, "name"), "a/b"),
        (("sensors", 1, "ref_from_sensor"), {"t_m": [0, 0, 0]}),
        (
            ("sensors", 1, "ref_from_sensor"),
            {"t_m": [0, 0, 0], "rpy_deg": [0, 0, 0], "rpy_rad": [0, 0, 0]},
        ),
        (("sensors", 1, "source"), {"type": "images"}),
        (("sensors", 1, "camera_info_file"), "cam.yaml"),  # beside inline intrinsics
        (("sensors", 1, "distortion_model"), "fisheye"),
        (("sensors", 1, "topics"), {"depth": "/mono/depth"}),  # rgbd sensors only
        (  # lab4's depth camera as an rgbd sensor: both streams come from the simulator
            ("sensors", 3),
            {
                **_lab4()["sensors"][3],
                "modality": "rgbd",
                "source": {"type": "device", "device": 0},
            },
        ),
    ]
    for path, value in faults:
        doc = copy.deepcopy(_lab4())
        node: Any = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        with pytest.raises(SchemaError):
            rig_from_dict(doc, "rig.yaml", base_dir=ROOT)
        assert list(validator.iter_errors(doc)), f"schema accepts {path} = {value!r}"


def test_readme_points_to_the_reference() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "docs/rig.md" in readme


def test_schema_enums_are_the_validators() -> None:
    from ballcal.schemas.rig import DistortionModel, Modality

    sensor = _schema()["$defs"]["sensor"]["properties"]
    assert sensor["modality"]["enum"] == [m.value for m in Modality]
    assert sensor["distortion_model"]["enum"] == [d.value for d in DistortionModel]
    types = [v["properties"]["type"]["const"] for v in sensor["source"]["oneOf"]]
    assert types == [t.value for t in SourceType]
    table = DOC.read_text(encoding="utf-8")
    for m in Modality:  # the sensor table names every modality
        assert f"`{m.value}`" in table, m
