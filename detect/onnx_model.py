"""ONNX coarse detectors behind one interface: our CenterNet-style ball net, or a YOLO model.

* **ballnet** (ours, ``detect/models/ballnet.onnx``): grey input (1, 1, H, W) in [0, 1] with
  H, W multiples of 16; one output (1, 4, H/8, W/8): ball-centre heatmap (probability),
  x/y offset of the centre inside the stride-8 cell (cells), radius (cells). Recognised
  by the metadata property ``ballcal_model = ballnet``.
* **YOLO** (any Ultralytics export): RGB input (1, 3, H, W) in [0, 1], letterboxed; output
  (1, 4 + nc, N) for v8/v11 or (1, N, 5 + nc) for v5 (boxes cx, cy, w, h in input pixels,
  [objectness,] class scores). Boxes of ``class_id`` (COCO 32 "sports ball" by default)
  above ``conf`` are kept after NMS; the circle is the box's centre and mean half-side.

:func:`load_model` raises ``DetectError`` naming the file and what it found for a file
that is not ONNX or a model whose inputs/outputs fit neither kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import Circle
from ballcal.detect.errors import DetectError

F32 = npt.NDArray[np.float32]

COCO_SPORTS_BALL = 32
"""COCO class index of "sports ball" (0-based, as Ultralytics numbers the 80 classes)."""

BALLNET_STRIDE = 8


def _describe(args: Any) -> str:
    return ", ".join(f"{a.name} {list(a.shape)} {a.type}" for a in args) or "none"


def nms(boxes_xyxy: F32, scores: F32, iou: float) -> list[int]:
    """Greedy non-maximum suppression; indices of kept boxes, best first."""
    order = np.argsort(-scores)
    keep: list[int] = []
    x0, y0, x1, y1 = boxes_xyxy.T
    area = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        ix0 = np.maximum(x0[i], x0[rest])
        iy0 = np.maximum(y0[i], y0[rest])
        ix1 = np.minimum(x1[i], x1[rest])
        iy1 = np.minimum(y1[i], y1[rest])
        inter = np.maximum(ix1 - ix0, 0) * np.maximum(iy1 - iy0, 0)
        union = area[i] + area[rest] - inter
        ov = inter / np.maximum(union, 1e-9)
        order = rest[ov <= iou]
    return keep


@dataclass
class OnnxDetector:
    """A loaded ONNX coarse detector. Build with :func:`load_model`.

    ``kind``: ``ballnet`` or ``yolo``; ``layout``: ``v8`` / ``v5`` for YOLO.
    """

    path: Path
    session: Any
    kind: str
    input_name: str
    input_hw: tuple[int | None, int | None]
    layout: str = ""
    class_id: int = COCO_SPORTS_BALL
    conf: float = 0.25
    iou: float = 0.45
    max_candidates: int = 5
    input_scale: float = 1.0

    def detect(self, gray_u8: npt.NDArray[np.uint8], image: npt.NDArray[Any]) -> list[Circle]:
        """Circle candidates (full-resolution distorted px, best first) for one frame.

        ``gray_u8``: (H, W) grey / nearness channel (ballnet input); ``image``: the frame
        itself (rgb (H, W, 3) or (H, W); YOLO input, grey replicated to 3 channels).
        """
        if self.kind == "ballnet":
            return self._detect_ballnet(gray_u8)
        return self._detect_yolo(image)

    # ---------------------------------------------------------------- ballnet
    def _detect_ballnet(self, gray: npt.NDArray[np.uint8]) -> list[Circle]:
        import cv2

        s = self.input_scale
        img = gray if s == 1.0 else cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
        hh, ww = self.input_hw
        th = hh if hh is not None else int(math.ceil(h / 16) * 16)
        tw = ww if ww is not None else int(math.ceil(w / 16) * 16)
        canvas = np.zeros((th, tw), dtype=np.float32)
        ch, cw = min(h, th), min(w, tw)
        canvas[:ch, :cw] = img[:ch, :cw].astype(np.float32) / np.float32(255.0)
        if cw < tw:
            canvas[:ch, cw:] = canvas[:ch, cw - 1 : cw]
        if ch < th:
            canvas[ch:, :] = canvas[ch - 1 : ch, :]
        out = self.session.run(None, {self.input_name: canvas[None, None]})[0]
        return ballnet_decode(
            np.asarray(out, dtype=np.float32)[0],
            conf=self.conf,
            max_candidates=self.max_candidates,
            scale=s,
            limit_hw=(h, w),
        )

    # ---------------------------------------------------------------- YOLO
    def _detect_yolo(self, image: npt.NDArray[Any]) -> list[Circle]:
        import cv2

        rgb = image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)
        if rgb.dtype != np.uint8:  # depth: nearness is not what YOLO saw in training
            return []
        h, w = rgb.shape[:2]
        hh, ww = self.input_hw
        th = hh if hh is not None else int(math.ceil(h / 32) * 32)
        tw = ww if ww is not None else int(math.ceil(w / 32) * 32)
        r = min(th / h, tw / w)
        nh, nw = round(h * r), round(w * r)
        resized = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR) if r != 1 else rgb
        top, left = (th - nh) // 2, (tw - nw) // 2
        canvas = np.full((th, tw, 3), 114, dtype=np.uint8)
        canvas[top : top + nh, left : left + nw] = resized
        blob = canvas.transpose(2, 0, 1)[None].astype(np.float32) / np.float32(255.0)
        out = np.asarray(self.session.run(None, {self.input_name: blob})[0], dtype=np.float32)
        boxes, scores = yolo_decode(out, self.layout, self.class_id, path=self.path)
        keep = scores >= self.conf
        boxes, scores = boxes[keep], scores[keep]
        if boxes.shape[0] == 0:
            return []
        xyxy = np.stack(
            [
                boxes[:, 0] - boxes[:, 2] / 2,
                boxes[:, 1] - boxes[:, 3] / 2,
                boxes[:, 0] + boxes[:, 2] / 2,
                boxes[:, 1] + boxes[:, 3] / 2,
            ],
            axis=1,
        )
        cands = []
        for i in nms(xyxy.astype(np.float32), scores, self.iou)[: self.max_candidates]:
            cx, cy, bw, bh = boxes[i]
            cands.append(
                Circle(
                    cx=float((cx - left) / r),
                    cy=float((cy - top) / r),
                    r=float((bw + bh) / 4.0 / r),
                    score=float(scores[i]),
                    source="onnx",
                )
            )
        return cands


def ballnet_decode(
    out: F32,
    *,
    conf: float,
    max_candidates: int = 5,
    scale: float = 1.0,
    limit_hw: tuple[int, int] | None = None,
) -> list[Circle]:
    """Circles from a ballnet output (4, h, w): heatmap peaks (3×3 local maxima ≥ ``conf``).

    Centre = (cell + offset)·8 px, radius = channel 3 · 8 px, divided by ``scale`` (the
    input downscale factor) to give full-resolution pixels.
    """
    import cv2

    heat = out[0]
    peaks = (heat >= cv2.dilate(heat, np.ones((3, 3), np.uint8))) & (heat >= conf)
    ys, xs = np.nonzero(peaks)
    if limit_hw is not None:
        inside = (ys * BALLNET_STRIDE < limit_hw[0]) & (xs * BALLNET_STRIDE < limit_hw[1])
        ys, xs = ys[inside], xs[inside]
    order = np.argsort(-heat[ys, xs])[:max_candidates]
    cands = []
    for k in order:
        y, x = int(ys[k]), int(xs[k])
        cx = (x + float(out[1, y, x])) * BALLNET_STRIDE - 0.5
        cy = (y + float(out[2, y, x])) * BALLNET_STRIDE - 0.5
        r = max(float(out[3, y, x]), 0.1) * BALLNET_STRIDE
        cands.append(
            Circle(
                cx=(cx + 0.5) / scale - 0.5,
                cy=(cy + 0.5) / scale - 0.5,
                r=r / scale,
                score=float(heat[y, x]),
                source="onnx",
            )
        )
    return cands


def yolo_decode(
    out: F32, layout: str, class_id: int, *, path: Path | str = "<model>"
) -> tuple[F32, F32]:
    """(N, 4) boxes cx, cy, w, h (input px) and (N,) scores of ``class_id`` from a YOLO output.

    ``layout``: ``v8`` ((1, 4 + nc, N); also v11) or ``v5`` ((1, N, 5 + nc), score =
    objectness × class score).
    """
    if out.ndim != 3 or out.shape[0] != 1:
        raise DetectError(f"{path}: YOLO output must be (1, C, N) or (1, N, C), got {out.shape}")
    if layout == "v8":
        nc = out.shape[1] - 4
        if class_id >= nc:
            raise DetectError(
                f"{path}: the model has {nc} classes; class filter {class_id} needs more "
                "(pass class_id / --class-id)"
            )
        return out[0, :4].T.copy(), out[0, 4 + class_id].copy()
    if layout == "v5":
        nc = out.shape[2] - 5
        if class_id >= nc:
            raise DetectError(
                f"{path}: the model has {nc} classes; class filter {class_id} needs more"
            )
        return out[0, :, :4].copy(), (out[0, :, 4] * out[0, :, 5 + class_id]).copy()
    raise DetectError(f"{path}: unknown YOLO layout {layout!r}; expected v5 or v8")


def _names_count(meta: dict[str, str]) -> int | None:
    """Number of classes from Ultralytics' ``names`` metadata (a dict literal), if present."""
    import ast

    text = meta.get("names")
    if not text:
        return None
    try:
        names = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return None
    return len(names) if isinstance(names, dict | list) else None


def _yolo_layout(shape: list[Any], path: Path, nc: int | None = None) -> str:
    """v8 (channels first, fewer channels than anchors) or v5 (anchors first).

    ``nc``: class count from the model's metadata, when known, decides first.
    """
    if len(shape) != 3:
        raise DetectError(
            f"{path}: unexpected YOLO output shape {shape}; expected (1, 4+nc, N) "
            "(Ultralytics v8/v11) or (1, N, 5+nc) (v5)"
        )
    a, b = shape[1], shape[2]
    if nc is not None:
        if a == 4 + nc:
            return "v8"
        if b == 5 + nc:
            return "v5"
    if isinstance(a, int) and isinstance(b, int):
        if b == 85 or (a > b and b >= 6):
            return "v5"
        return "v8"
    if isinstance(a, int):  # (1, C, N?)
        return "v8"
    if isinstance(b, int):  # (1, N?, C)
        return "v5"
    raise DetectError(f"{path}: YOLO output shape {shape} has no fixed class dimension")


def load_model(
    path: str | Path,
    *,
    providers: Any = None,
    class_id: int = COCO_SPORTS_BALL,
    conf: float | None = None,
    iou: float = 0.45,
    layout: str = "auto",
) -> OnnxDetector:
    """Load and check an ONNX detector (``ballnet`` or YOLO); CPU provider by default.

    ``conf``: peak / box threshold; by default a ballnet model's own (metadata ``conf``,
    else 0.3), 0.25 for YOLO.

    Raises ``DetectError`` naming the file for a missing / non-ONNX file or inputs and
    outputs that fit neither model kind (listing what the model has).
    """
    import onnxruntime as ort

    p = Path(path)
    if not p.is_file():
        raise DetectError(f"{p}: model file not found")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        sess = ort.InferenceSession(
            str(p), sess_options=opts, providers=providers or ["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DetectError(f"{p}: not a loadable ONNX model ({first[:200]})") from exc
    inputs, outputs = sess.get_inputs(), sess.get_outputs()
    meta = sess.get_modelmeta().custom_metadata_map
    if len(inputs) != 1 or len(inputs[0].shape) != 4:
        raise DetectError(
            f"{p}: unexpected model inputs: found {_describe(inputs)}; expected one image "
            "input (1, 1, H, W) (ballnet) or (1, 3, H, W) (YOLO)"
        )
    shape = list(inputs[0].shape)
    channels = shape[1]
    hh = shape[2] if isinstance(shape[2], int) else None
    ww = shape[3] if isinstance(shape[3], int) else None
    is_ballnet = meta.get("ballcal_model") == "ballnet" or (
        channels == 1 and len(outputs) == 1 and len(outputs[0].shape) == 4
    )
    if is_ballnet:
        oshape = list(outputs[0].shape)
        if channels != 1 or len(outputs) != 1 or len(oshape) != 4 or oshape[1] != 4:
            raise DetectError(
                f"{p}: ballnet model must map (1, 1, H, W) to one (1, 4, H/8, W/8) output; "
                f"found inputs {_describe(inputs)}, outputs {_describe(outputs)}"
            )
        scale = float(meta.get("input_scale", "1.0"))
        try:  # the model's own peak threshold (metadata ``conf``), else 0.3
            default_conf = float(meta.get("conf", "0.3"))
        except ValueError:
            default_conf = 0.3
        return OnnxDetector(
            path=p,
            session=sess,
            kind="ballnet",
            input_name=inputs[0].name,
            input_hw=(hh, ww),
            conf=default_conf if conf is None else conf,
            input_scale=scale,
        )
    if channels not in (3, None) and not isinstance(channels, str):
        raise DetectError(
            f"{p}: unexpected model inputs: found {_describe(inputs)}; a YOLO model takes "
            "(1, 3, H, W) RGB"
        )
    if len(outputs) < 1:
        raise DetectError(f"{p}: the model has no outputs")
    oshape = list(outputs[0].shape)
    if len(oshape) != 3:
        raise DetectError(
            f"{p}: unexpected model outputs: found {_describe(outputs)}; expected "
            "(1, 4+nc, N) (Ultralytics v8/v11) or (1, N, 5+nc) (v5)"
        )
    lay = _yolo_layout(oshape, p, _names_count(dict(meta))) if layout == "auto" else layout
    if lay not in ("v5", "v8"):
        raise DetectError(f"{p}: layout {layout!r}: expected auto, v5 or v8")
    fixed_c = oshape[1] if lay == "v8" else oshape[2]
    if isinstance(fixed_c, int):
        nc = fixed_c - (4 if lay == "v8" else 5)
        if nc <= class_id:
            raise DetectError(
                f"{p}: output {outputs[0].name} {oshape} ({lay} layout) has {nc} classes; "
                f"class filter {class_id} needs at least {class_id + 1}"
            )
    return OnnxDetector(
        path=p,
        session=sess,
        kind="yolo",
        input_name=inputs[0].name,
        input_hw=(hh, ww),
        layout=lay,
        class_id=class_id,
        conf=0.25 if conf is None else conf,
        iou=iou,
    )


_SHIPPED: dict[str, OnnxDetector | None] = {}


def shipped_model() -> OnnxDetector | None:
    """The shipped ``detect/models/ballnet.onnx``, loaded once per process (None if absent).

    Pass it as ``detect_frame(..., model=shipped_model())`` to get what ``auto`` does in
    ``ballcal detect``; ``detect_frame`` itself never loads a model implicitly.
    """
    if "ballnet" not in _SHIPPED:
        path = Path(__file__).resolve().parent / "models" / "ballnet.onnx"
        _SHIPPED["ballnet"] = load_model(path) if path.is_file() else None
    return _SHIPPED["ballnet"]
