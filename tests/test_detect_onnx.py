"""The ONNX model interface, with tiny models built here with ``onnx.helper``:
YOLO v8/v11 and v5 output layouts (class filter, confidence, NMS, letterbox), a
ballnet-layout model, and clear errors for models that fit neither."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from ballcal import capture  # noqa: E402
from ballcal.detect import COCO_SPORTS_BALL, DetectError, detect_frame, load_model  # noqa: E402
from ballcal.schemas import Rig  # noqa: E402
from ballcal.schemas.gen import ballcal_pb2 as pb  # noqa: E402

N_ANCHORS = 120


def _save(graph: onnx.GraphProto, path: Path, meta: dict[str, str] | None = None) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in (meta or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def constant_output_model(
    path: Path, table: np.ndarray, *, input_shape: list[int | str] | None = None
) -> Path:
    """A model whose output is ``table`` (+ 0 × mean of the input, so the input is used)."""
    shape = input_shape or [1, 3, 320, 320]
    x = helper.make_tensor_value_info("images", TensorProto.FLOAT, shape)
    y = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(table.shape))
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Reshape", ["z", "shape"], ["zr"]),
        helper.make_node("Add", ["table", "zr"], ["output0"]),
    ]
    inits = [
        numpy_helper.from_array(table.astype(np.float32), "table"),
        numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
        numpy_helper.from_array(np.ones(table.ndim, np.int64), "shape"),
    ]
    return _save(helper.make_graph(nodes, "tiny", [x], [y], inits), path)


def v8_table(
    boxes: list[tuple[float, float, float, float, int, float]], nc: int = 80
) -> np.ndarray:
    """(1, 4 + nc, N): rows cx, cy, w, h then class scores (Ultralytics v8/v11)."""
    t = np.zeros((1, 4 + nc, N_ANCHORS), np.float32)
    for i, (cx, cy, w, h, cls, score) in enumerate(boxes):
        t[0, :4, i] = cx, cy, w, h
        t[0, 4 + cls, i] = score
    return t


def v5_table(
    boxes: list[tuple[float, float, float, float, int, float]], nc: int = 80
) -> np.ndarray:
    """(1, N, 5 + nc): cx, cy, w, h, objectness, class scores (v5)."""
    t = np.zeros((1, N_ANCHORS * 3, 5 + nc), np.float32)
    for i, (cx, cy, w, h, cls, score) in enumerate(boxes):
        t[0, i, :5] = cx, cy, w, h, 1.0
        t[0, i, 5 + cls] = score
    return t


# a 640x480 frame letterboxed into 320x320: scale 0.5, 40 px bars top and bottom
BOXES = [
    (160.0, 160.0, 40.0, 40.0, COCO_SPORTS_BALL, 0.9),  # -> circle (320, 240) r = 40 px
    (162.0, 161.0, 40.0, 42.0, COCO_SPORTS_BALL, 0.8),  # overlapping: removed by NMS
    (60.0, 100.0, 30.0, 30.0, 0, 0.95),  # a person: removed by the class filter
    (260.0, 200.0, 20.0, 20.0, COCO_SPORTS_BALL, 0.1),  # below the confidence threshold
]


@pytest.mark.parametrize("layout", ["v8", "v5"])
def test_yolo_layouts_letterbox_classes_nms(tmp_path: Path, layout: str) -> None:
    table = v8_table(BOXES) if layout == "v8" else v5_table(BOXES)
    det = load_model(constant_output_model(tmp_path / f"{layout}.onnx", table))
    assert det.kind == "yolo" and det.layout == layout
    image = np.zeros((480, 640, 3), np.uint8)
    cands = det.detect(image[:, :, 0], image)
    assert len(cands) == 1
    c = cands[0]
    assert (c.cx, c.cy, c.r) == pytest.approx((320.0, 240.0, 40.0), abs=1e-4)
    assert c.score == pytest.approx(0.9, abs=1e-6) and c.source == "onnx"


def test_yolo_names_metadata_decides_layout(tmp_path: Path) -> None:
    # 3 classes, 40 anchors: (1, 7, 40) is v8 by the names count, whatever the shape says
    nc = 3
    t = np.zeros((1, 4 + nc, 40), np.float32)
    t[0, :4, 0] = 160, 160, 40, 40
    t[0, 4 + 2, 0] = 0.9
    path = constant_output_model(tmp_path / "m.onnx", t)
    m = onnx.load(str(path))
    entry = m.metadata_props.add()
    entry.key, entry.value = "names", "{0: 'a', 1: 'b', 2: 'ball'}"
    onnx.save(m, str(path))
    det = load_model(path, class_id=2)
    assert det.layout == "v8"
    img = np.zeros((480, 640, 3), np.uint8)
    assert len(det.detect(img[:, :, 0], img)) == 1


def test_onnx_known_answer_on_rendered_frame(tmp_path: Path, lab_rig: Rig) -> None:
    """The model gives a rough box at the ball; refinement gives the exact centre."""
    s = lab_rig.sensor("rgb")
    c = np.array([0.35, -0.2, 2.8])
    img = capture.render_frame(s, c, 0.12, rng=np.random.default_rng(0), clutter="moderate")
    u, v = capture.project_points(s, c[None])[0]
    # input 640x480 letterboxed into 640x640: scale 1, 80 px bars; a box 20 % off in size
    box = (u + 3.0, v + 80.0 - 2.0, 2.4 * 23.0, 2.4 * 23.0, COCO_SPORTS_BALL, 0.7)
    model = load_model(
        constant_output_model(tmp_path / "y.onnx", v8_table([box]), input_shape=[1, 3, 640, 640])
    )
    obs = detect_frame(s, img, 0.12, detector="onnx", model=model)
    assert obs.detected, obs.detail
    assert obs.detector == pb.DETECTOR_ONNX
    assert obs.centre_m is not None
    assert np.linalg.norm(obs.centre_m - c) < 0.003 * np.linalg.norm(c)


def test_auto_falls_back_to_hough_on_low_confidence(tmp_path: Path, lab_rig: Rig) -> None:
    s = lab_rig.sensor("rgb")
    c = np.array([0.0, 0.1, 2.5])
    img = capture.render_frame(s, c, 0.12, rng=np.random.default_rng(1), clutter="moderate")
    weak = (100.0, 100.0, 30.0, 30.0, COCO_SPORTS_BALL, 0.3)  # wrong place, low score
    model = load_model(constant_output_model(tmp_path / "w.onnx", v8_table([weak])), conf=0.2)
    obs = detect_frame(s, img, 0.12, detector="auto", model=model, hint_rgb=(255, 110, 0))
    assert obs.detected and obs.detector == pb.DETECTOR_HOUGH
    only = detect_frame(s, img, 0.12, detector="onnx", model=model)
    assert not only.detected  # the model alone points at the wrong place


def ballnet_like_model(path: Path) -> Path:
    """(1, 1, H, W) -> (1, 4, H/8, W/8): heat = sigmoid(20·(mean8x8 − 0.5)), offsets 0.5,
    radius sigmoid(0) = 0.5 cells; the ballnet layout with a trivially known answer."""
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, "H", "W"])
    y = helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 4, "h", "w"])
    w = np.zeros((4, 1, 1, 1), np.float32)
    w[0, 0, 0, 0] = 20.0
    b = np.array([-10.0, 0.0, 0.0, 0.0], np.float32)
    nodes = [
        helper.make_node("AveragePool", ["image"], ["p"], kernel_shape=[8, 8], strides=[8, 8]),
        helper.make_node("Conv", ["p", "w", "b"], ["c"]),
        helper.make_node("Sigmoid", ["c"], ["out"]),
    ]
    inits = [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")]
    return _save(
        helper.make_graph(nodes, "ballnet_like", [x], [y], inits),
        path,
        {"ballcal_model": "ballnet"},
    )


def test_ballnet_layout_decoding(tmp_path: Path) -> None:
    det = load_model(ballnet_like_model(tmp_path / "b.onnx"))
    assert det.kind == "ballnet"
    gray = np.zeros((100, 130), np.uint8)  # not a multiple of 16: padded
    gray[24:32, 40:48] = 255  # cell (x=5, y=3)
    cands = det.detect(gray, gray)
    assert len(cands) == 1
    c = cands[0]
    assert (c.cx, c.cy, c.r) == pytest.approx((5.5 * 8 - 0.5, 3.5 * 8 - 0.5, 4.0), abs=1e-4)


def test_not_an_onnx_file(tmp_path: Path) -> None:
    bad = tmp_path / "model.onnx"
    bad.write_bytes(b"this is not a model\x00\x01")
    with pytest.raises(DetectError, match=r"model\.onnx: not a loadable ONNX model"):
        load_model(bad)
    with pytest.raises(DetectError, match="not found"):
        load_model(tmp_path / "missing.onnx")


def test_unexpected_inputs_and_outputs_are_named(tmp_path: Path) -> None:
    # two inputs
    a = helper.make_tensor_value_info("a", TensorProto.FLOAT, [1, 3, 32, 32])
    b = helper.make_tensor_value_info("b", TensorProto.FLOAT, [1, 3, 32, 32])
    o = helper.make_tensor_value_info("o", TensorProto.FLOAT, [1, 3, 32, 32])
    g = helper.make_graph([helper.make_node("Add", ["a", "b"], ["o"])], "two", [a, b], [o])
    with pytest.raises(DetectError, match=r"unexpected model inputs: found a \[1, 3, 32, 32\]"):
        load_model(_save(g, tmp_path / "two.onnx"))
    # a 2D output
    t2 = np.zeros((1, 84), np.float32)
    with pytest.raises(DetectError, match=r"unexpected model outputs: found output0 \[1, 84\]"):
        load_model(constant_output_model(tmp_path / "flat.onnx", t2))
    # too few classes for the sports-ball filter
    few = v8_table([], nc=10)
    with pytest.raises(DetectError, match="10 classes; class filter 32"):
        load_model(constant_output_model(tmp_path / "few.onnx", few))


@pytest.mark.parametrize("name", ["rgb", "mono", "ir", "depth"])
def test_shipped_ballnet_known_answer(lab_rig: Rig, name: str) -> None:
    """The shipped ballnet alone (no Hough) finds the ball on simulator frames."""
    from ballcal.detect import default_model_path

    path = default_model_path()
    if path is None:
        pytest.skip("detect/models/ballnet.onnx is not shipped")
    model = load_model(path)
    assert model.kind == "ballnet" and path.stat().st_size < 2_000_000
    s = lab_rig.sensor(name)
    rng = np.random.default_rng(21)
    inv = np.linalg.inv(s.ref_from_sensor.matrix) if s.ref_from_sensor else np.eye(4)
    found, rel = 0, []
    tried = 0
    while tried < 6:
        c_ref = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(1.8, 3.5)])
        if not capture.whole_ball_visible(s, c_ref[None], 0.12, margin_px=4.0)[0]:
            continue
        tried += 1
        c = inv[:3, :3] @ c_ref + inv[:3, 3]
        img = capture.render_frame(s, c, 0.12, rng=rng, clutter="moderate")
        obs = detect_frame(s, img, 0.12, detector="onnx", model=model, seed=tried)
        if obs.detected and obs.centre_m is not None:
            found += 1
            expected = pb.DETECTOR_DEPTH if name == "depth" else pb.DETECTOR_ONNX
            assert obs.detector == expected
            rel.append(np.linalg.norm(obs.centre_m - c) / np.linalg.norm(c))
    assert found >= 4, found  # ballnet alone; `auto` adds Hough behind it
    assert np.median(rel) < (0.015 if name == "ir" else 0.003), rel


# The shipped model's candidates on seeded simulator frames (tests/test_detect_coarse.py's
# set: 30 frames per sensor at 0.9-5.5 m, moderate clutter, candidates >= 0.35 as `auto`
# uses them). Measured (top-1, top-5): rgb 30, 30; mono 30, 30; ir 29, 29 (the previous
# 10-minute model: 25, 25; 23, 23; 29, 29).
SHIPPED_MIN = {"rgb": (27, 27), "mono": (27, 27), "ir": (26, 26)}  # (top-1, top-5) of 30


@pytest.mark.parametrize("name", ["rgb", "mono", "ir"])
def test_shipped_ballnet_recall_on_seeded_frames(lab_rig: Rig, name: str) -> None:
    """Top-1 and top-5 recall of the shipped model alone: the ball (centre within 0.5 r,
    radius within 30 %) among its candidates."""
    from ballcal.detect import default_model_path
    from ballcal.detect.coarse import intensity_u8
    from tests.test_detect_coarse import on_ball, seeded_frames

    path = default_model_path()
    if path is None:
        pytest.skip("detect/models/ballnet.onnx is not shipped")
    model = load_model(path)
    s = lab_rig.sensor(name)
    top1 = top5 = 0
    for img, truth in seeded_frames(s, 30, seed=3):
        cands = [c for c in model.detect(intensity_u8(s, img, None), img) if c.score >= 0.35]
        assert len(cands) <= model.max_candidates
        top1 += bool(cands) and on_ball(cands[0], truth)
        top5 += any(on_ball(c, truth) for c in cands)
    min1, min5 = SHIPPED_MIN[name]
    assert top1 >= min1 and top5 >= min5, (top1, top5)


def test_shipped_ballnet_few_peaks_without_a_ball(lab_rig: Rig) -> None:
    """Ball-less frames (moderate clutter): few confident peaks (verification rejects
    the rest). Measured: 0 of 30 frames with a peak >= 0.35."""
    from ballcal.detect import default_model_path
    from ballcal.detect.coarse import intensity_u8

    path = default_model_path()
    if path is None:
        pytest.skip("detect/models/ballnet.onnx is not shipped")
    model = load_model(path)
    frames_with_peak = 0
    for name in ("rgb", "mono", "ir"):
        s = lab_rig.sensor(name)
        rng = np.random.default_rng(5)
        for _ in range(10):
            img = capture.render_frame(
                s, [0, 0, 2.0], 0.12, rng=rng, clutter="moderate", visible=False
            )
            cands = [c for c in model.detect(intensity_u8(s, img, None), img) if c.score >= 0.35]
            frames_with_peak += bool(cands)
    assert frames_with_peak <= 2, frames_with_peak
