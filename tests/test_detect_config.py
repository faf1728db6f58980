"""``--detect-config FILE.yaml``: validation, application to detection, the stage key,
and the option list in docs/detection.md."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import yaml

from ballcal.detect import (
    DetectConfig,
    DetectError,
    PerModality,
    config_overrides,
    load_detect_config,
)
from ballcal.detect.config import options_table
from ballcal.replay.cli import main
from ballcal.replay.pipeline import RunOptions, run_pipeline
from ballcal.schemas import open_log
from ballcal.schemas.rig import Modality

DOCS = Path(__file__).resolve().parent.parent / "docs" / "detection.md"


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    path = tmp_path_factory.mktemp("dcfg") / "small.mcap"
    simulate(load_rig(RIGS / "lab4.yaml"), path, frames=24, seed=1)
    return path


def _write(tmp_path: Path, text: str, name: str = "cfg.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_file_values_are_applied_with_the_fields_types(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        "max_refinements: 12\nmax_rms_px: 1\nedge_model_ramp: true\n"
        "second_edge_min_radius_px: .inf\n"
        "large_max_rms_px: {rgb: 0.31}\nshaded_fit: []\nedge_model: [[ir, 6]]\n",
    )
    cfg = load_detect_config(p)
    assert cfg == dataclasses.replace(
        DetectConfig(),
        max_refinements=12,
        max_rms_px=1.0,
        edge_model_ramp=True,
        second_edge_min_radius_px=float("inf"),
        large_max_rms_px=PerModality({Modality.RGB: 0.31}),
        shaded_fit=PerModality(),
        edge_model=(("ir", 6.0),),
    )
    assert isinstance(cfg.max_rms_px, float)
    assert load_detect_config(_write(tmp_path, "", "empty.yaml")) == DetectConfig()
    assert config_overrides(cfg)["large_max_rms_px"] == [["rgb", 0.31]]
    assert config_overrides(DetectConfig()) == {} == config_overrides(None)
    same = load_detect_config(_write(tmp_path, "max_refinements: 48\n", "same.yaml"))
    assert config_overrides(same) == {}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "max_refinments: 3\n",
            "unknown detect option 'max_refinments' (did you mean 'max_refinements'?)",
        ),
        ("zzz: 3\n", "unknown detect option 'zzz'"),
        ("max_refinements: 2.5\n", "detect option 'max_refinements': expected an integer, got 2.5"),
        ("max_refinements: true\n", "detect option 'max_refinements': expected an integer"),
        ("max_rms_px: fast\n", "detect option 'max_rms_px': expected a number, got 'fast'"),
        ("edge_model_ramp: 1\n", "detect option 'edge_model_ramp': expected true or false"),
        ("shaded_fit: {mnoo: 11}\n", "detect option 'shaded_fit': unknown modality 'mnoo'"),
        ("shaded_fit: {mono: x}\n", "detect option 'shaded_fit': mono: expected a number"),
        ("shaded_fit: 11\n", "detect option 'shaded_fit': expected a mapping of modality"),
        ("- max_refinements\n", "expected a mapping of detect option names to values"),
        ("max_refinements: [\n", "not valid YAML"),
    ],
)
def test_bad_files_are_one_line_errors_naming_file_and_key(
    tmp_path: Path, text: str, message: str
) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(DetectError) as exc:
        load_detect_config(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and message in msg and "\n" not in msg, msg


def test_per_modality_values_are_keyed_by_modality() -> None:
    """A per-modality option names camera modalities: a typo or a LiDAR is an error at
    construction (a string-keyed tuple once turned the feature off silently); equal
    values in another order are the same option; stages see the sensor's value."""
    from ballcal.detect.config import stage_config
    from ballcal.detect.verify import VerifyConfig

    with pytest.raises(DetectError, match="unknown modality 'mnoo'"):
        DetectConfig(shaded_fit=PerModality({"mnoo": 11.0}))  # type: ignore[dict-item]
    with pytest.raises(DetectError, match="detect option 'edge_model': unknown modality"):
        DetectConfig(edge_model=(("lidar3d", 5.0),))  # type: ignore[arg-type]
    with pytest.raises(DetectError, match="'rgb' twice"):
        PerModality([(Modality.RGB, 1.0), (Modality.RGB, 2.0)])
    a = PerModality({Modality.MONO: 0.34, Modality.RGB: 0.3})
    assert a == PerModality({Modality.RGB: 0.3, Modality.MONO: 0.34})
    assert list(a) == [(Modality.RGB, 0.3), (Modality.MONO, 0.34)]
    assert a.get(Modality.IR) is None and a.get(Modality.MONO) == 0.34
    cfg = DetectConfig(max_tangential_gradient=PerModality({Modality.IR: 0.2}))
    assert stage_config(VerifyConfig, cfg, Modality.IR).max_tangential_gradient == 0.2
    assert stage_config(VerifyConfig, cfg, Modality.RGB).max_tangential_gradient is None


def test_docs_list_every_option() -> None:
    assert options_table() in DOCS.read_text(encoding="utf-8")
    for f in dataclasses.fields(DetectConfig):
        assert f"| `{f.name}` |" in options_table()
        assert len(f.metadata["doc"]) > 20, f.name


def test_cli_detect_applies_the_config(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = _write(tmp_path, "max_refinments: 0\n")
    out = tmp_path / "c.centres.mcap"
    args = ["detect", str(small_log), "--detector", "hough", "-o", str(out), "--quiet"]
    assert main([*args, "--detect-config", str(bad)]) == 1
    assert capsys.readouterr().err == (
        f"ballcal detect: error: {bad}: unknown detect option 'max_refinments' "
        "(did you mean 'max_refinements'?)\n"
    )
    assert not out.exists()
    run_dir = tmp_path / "run"
    assert main(["run", str(small_log), "-o", str(run_dir), "--detect-config", str(bad)]) == 1
    assert capsys.readouterr().err.startswith(f"ballcal run: error: {bad}: unknown detect option")
    assert not run_dir.exists() or not list(run_dir.iterdir())
    none = _write(tmp_path, "max_refinements: 0\n", "none.yaml")
    assert main([*args, "--sensor", "rgb", "--detect-config", str(none), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    rgb = summary["sensors"]["rgb"]
    assert rgb["frames"] > 0 and rgb["detections"] == 0, rgb
    assert rgb["rejections"] == {"time_budget": rgb["frames"]}, rgb
    meta = open_log(out).metadata["ballcal.log"]
    assert json.loads(meta["detect_config"]) == {"max_refinements": 0}


def test_config_is_part_of_the_detect_stage_key(small_log: Path, tmp_path: Path) -> None:
    import shutil

    log = tmp_path / "small.mcap"
    shutil.copy2(small_log, log)
    ran = lambda r: [(s.name, s.ran) for s in r.stages]  # noqa: E731
    assert ran(run_pipeline(log, RunOptions(quiet=True, detector="hough")))[0] == ("detect", True)
    cfg = load_detect_config(_write(tmp_path, "good_quality: 0.75\n"))
    first = run_pipeline(log, RunOptions(quiet=True, detector="hough", detect_config=cfg))
    assert ran(first)[0] == ("detect", True)
    report = json.loads(first.report.read_text())
    assert report["stages"]["detect"]["params"]["config"] == {"good_quality": 0.75}
    again = load_detect_config(_write(tmp_path, "good_quality: 0.75\n", "again.yaml"))
    opts = RunOptions(quiet=True, detector="hough", detect_config=again)
    assert ran(run_pipeline(log, opts))[0] == ("detect", False)
    # defaults written out are the defaults
    default = load_detect_config(_write(tmp_path, "good_quality: 0.7\n", "default.yaml"))
    back = run_pipeline(log, RunOptions(quiet=True, detector="hough", detect_config=default))
    assert ran(back)[0] == ("detect", True)
    assert ran(run_pipeline(log, RunOptions(quiet=True, detector="hough")))[0] == ("detect", False)


def test_rgbd_options_reach_the_fusion_through_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The ``rgbd_*`` options of a ``--detect-config`` file reach the rgbd fusion: a range
    gate of ~0 σ makes every fused centre a colour bearing with the depth's range, no gate
    fuses them all; an option out of range is a one-line error before any work."""
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    log = tmp_path / "rgbd.mcap"
    simulate(load_rig(RIGS / "lab4_rgbd.yaml"), log, frames=12, seed=2)
    args = ["detect", str(log), "--sensor", "rgbd", "--detector", "hough", "--quiet", "--json"]

    def parts(text: str, name: str) -> dict[str, int]:
        out = tmp_path / f"{name}.centres.mcap"
        cfg = _write(tmp_path, text, f"{name}.yaml")
        assert main([*args, "-o", str(out), "--detect-config", str(cfg)]) == 0
        summary = json.loads(capsys.readouterr().out)["sensors"]["rgbd"]
        recorded = json.loads(open_log(out).metadata["ballcal.log"]["detect_config"])
        assert recorded == yaml.safe_load(text)  # recorded: part of the stage key
        return dict(summary["rgbd_parts"])

    loose = parts("rgbd_bearing_gate_sigma: .inf\nrgbd_range_gate_sigma: .inf", "loose")
    tight = parts("rgbd_bearing_gate_sigma: .inf\nrgbd_range_gate_sigma: 1.0e-9", "tight")
    assert loose.get("fused", 0) >= 8 and "bearing" not in loose, loose
    assert tight.get("bearing", 0) == loose["fused"] and "fused" not in tight, tight
    bad = _write(tmp_path, "rgbd_disc_fraction: 1.5\n", "bad.yaml")
    out = tmp_path / "bad.centres.mcap"
    assert main([*args, "-o", str(out), "--detect-config", str(bad)]) == 1
    assert capsys.readouterr().err == (
        f"ballcal detect: error: {bad}: detect option 'rgbd_disc_fraction': expected a number "
        "from 0.1 to 1, got 1.5\n"
    )
    assert not out.exists()
