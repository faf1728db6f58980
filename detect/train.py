"""Train ``ballnet``, our CenterNet-style ball detector, and export it to ONNX.

Needs the optional ``[train]`` extra (torch); nothing else in ballcal imports this module.

Data: frames of simulated capture logs (``ballcal simulate ...``; the ball's image circle
comes from the logged ground truth and the rig) plus frames rendered on the fly by
:mod:`detect.synth` with augmentations (clutter shapes, distractor rings and ellipses,
occlusion, blur, noise, JPEG artefacts, gain and gamma, inverted contrast, depth-like
nearness images). Inputs are grey, downscaled by ``INPUT_SCALE``, random 192×192 crops.

Net: a plain fully convolutional net (BN + ReLU, three stride-2 stages, two dilated 3×3
layers for context), ~95k parameters, stride 8, one 1×1 head with 4 channels: heatmap
(sigmoid), centre offset in the cell (sigmoid), radius in cells (softplus). The ONNX
graph is written directly with ``onnx.helper`` from the trained weights (BN folded into
the convolutions), so export needs no torch exporter.

Usage::

    .venv/bin/python -m ballcal.detect.train --logs /tmp/train/a.mcap /tmp/train/b.mcap \\
        --heldout /tmp/train/heldout.mcap --minutes 10 --seed 0 \\
        --out detect/models/ballnet.onnx
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.coarse import intensity_u8
from ballcal.detect.refine import fit_circle
from ballcal.detect.synth import render_frame, silhouette_points_px
from ballcal.schemas import Rig, SensorSpec, decode_image, load_rig, open_log
from ballcal.schemas.topics import GROUND_TRUTH_BALL

INPUT_SCALE = 0.5
CROP = 192
STRIDE = 8
CHANNELS = (16, 32, 48)


@dataclass
class Sample:
    """A grey frame at the model's input scale with its ball circles (input px).

    ``ignore``: balls that are only partly in view (cut by the image border): neither
    positives nor negatives (no heatmap loss near them).
    """

    gray: npt.NDArray[np.uint8]
    circles: list[tuple[float, float, float]]
    ignore: list[tuple[float, float, float]] = field(default_factory=list)


def _silhouette_px(
    sensor: SensorSpec, centre_m: npt.NDArray[np.float64], radius_m: float
) -> npt.NDArray[np.float64] | None:
    """(48, 2) silhouette points in distorted px, or None for a ball too near or behind."""
    if centre_m[2] <= radius_m * 1.5:
        return None
    pts = silhouette_points_px(sensor, centre_m, radius_m, 48)
    return pts if np.all(np.isfinite(pts)) else None


def image_circle(
    sensor: SensorSpec, centre_m: npt.NDArray[np.float64], radius_m: float
) -> tuple[float, float, float] | None:
    """The ball's image circle (cx, cy, r) in distorted px, or None if not fully in view."""
    pts = _silhouette_px(sensor, centre_m, radius_m)
    if pts is None:
        return None
    if (
        pts[:, 0].min() < 1
        or pts[:, 1].min() < 1
        or pts[:, 0].max() > sensor.width_px - 2
        or pts[:, 1].max() > sensor.height_px - 2
    ):
        return None
    return fit_circle(pts)


def partial_circle(
    sensor: SensorSpec, centre_m: npt.NDArray[np.float64], radius_m: float
) -> tuple[float, float, float] | None:
    """The image circle of a ball at least partly in view (None when none of it is)."""
    pts = _silhouette_px(sensor, centre_m, radius_m)
    if pts is None:
        return None
    cx, cy, r = fit_circle(pts)
    if cx + r < 0 or cy + r < 0 or cx - r > sensor.width_px or cy - r > sensor.height_px:
        return None
    return cx, cy, r


def _to_input(circ: tuple[float, float, float]) -> tuple[float, float, float]:
    cx, cy, r = circ
    return (cx + 0.5) * INPUT_SCALE - 0.5, (cy + 0.5) * INPUT_SCALE - 0.5, r * INPUT_SCALE


def load_log_samples(path: Path, every: int = 1) -> list[Sample]:
    """Grey frames and ball circles of a simulated capture log (rig poses = truth)."""
    import cv2

    log = open_log(path)
    rig = log.require_rig()
    gt = {
        m.log_time_ns: np.array(m.message.centre_ref_m)
        for m in log.messages(topics=[GROUND_TRUTH_BALL])
    }
    stamps = np.array(sorted(gt), dtype=np.int64)
    by_topic = {s.topics.image: s for s in rig.sensors if s.modality.is_camera}
    out: list[Sample] = []
    count = 0
    for m in log.messages(topics=list(by_topic)):
        count += 1
        if count % every:
            continue
        s = by_topic[m.topic]
        if s.ref_from_sensor is None or stamps.size == 0:
            continue
        k = int(stamps[np.argmin(np.abs(stamps - m.log_time_ns))])
        if abs(k - m.log_time_ns) > 2_000_000:
            continue
        inv = np.linalg.inv(s.ref_from_sensor.matrix)
        c = inv[:3, :3] @ gt[k] + inv[:3, 3]
        img = decode_image(m.message)
        gray = intensity_u8(s, img, None)
        small = cv2.resize(gray, None, fx=INPUT_SCALE, fy=INPUT_SCALE, interpolation=cv2.INTER_AREA)
        circ = image_circle(s, c, rig.ball.radius_m)
        circles, ignore = [], []
        if circ is not None:
            circles.append(_to_input(circ))
        else:
            part = partial_circle(s, c, rig.ball.radius_m)
            if part is not None:
                ignore.append(_to_input(part))
        out.append(Sample(np.ascontiguousarray(small), circles, ignore))
    return out


def _random_ball(
    s: SensorSpec, radius: float, rng: np.random.Generator, z_range: tuple[float, float]
) -> npt.NDArray[np.float64]:
    """A ball centre (sensor frame) at a log-uniform range towards a random pixel."""
    k = s.camera_matrix
    z = math.exp(rng.uniform(math.log(z_range[0]), math.log(z_range[1])))
    u, v = rng.uniform(-0.05, 1.05) * s.width_px, rng.uniform(-0.05, 1.05) * s.height_px
    ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
    out: npt.NDArray[np.float64] = z * ray / np.linalg.norm(ray)
    return out


def synth_sample(rig: Rig, rng: np.random.Generator) -> Sample:
    """One augmented frame from :mod:`detect.synth` (a random sensor of ``rig``).

    The ball at 0.5–9 m (log-uniform), flat or shaded (random light, ambient, highlight),
    on a flat or room-like textured background with clutter; 0–3 other balls of random
    colour and size (0.6–1.4 × the radius), which are positives too (a grey image cannot
    tell them from the ball; verification rejects them later); partial occlusion by a
    block or a pole.
    """
    import cv2

    cams = [s for s in rig.sensors if s.modality.is_camera]
    s = cams[int(rng.integers(len(cams)))]
    radius = rig.ball.radius_m
    circles: list[tuple[float, float, float]] = []
    ignore: list[tuple[float, float, float]] = []
    c = None
    background_m = float(rng.uniform(3.0, 9.0))
    is_depth = s.modality.value == "depth"
    z_range = (0.5, min(s.working_range_m[1], background_m - 0.3)) if is_depth else (0.5, 9.0)
    if rng.random() < 0.85:
        for _ in range(20):
            c = _random_ball(s, radius, rng, z_range)
            circ = image_circle(s, c, radius)
            if circ is not None:
                circles.append(circ)
                break
        else:
            c = None
    others: list[tuple[npt.NDArray[np.float64], float, tuple[int, int, int]]] = []
    if rng.random() < 0.35:
        for _ in range(int(rng.integers(1, 4))):
            rr = radius * float(rng.uniform(0.6, 1.4))
            oc = _random_ball(s, rr, rng, (0.7, z_range[1]))
            col = rng.integers(0, 256, 3)
            others.append((oc, rr, (int(col[0]), int(col[1]), int(col[2]))))
            oc_circ = image_circle(s, oc, rr)
            if oc_circ is not None:
                circles.append(oc_circ)
            else:
                part = partial_circle(s, oc, rr)
                if part is not None:
                    ignore.append(part)
    rgb = tuple(int(v) for v in rng.integers(0, 256, 3)) if rng.random() < 0.5 else (255, 110, 0)
    shaded = rng.random() < 0.7
    light = np.array([rng.uniform(-0.7, 0.7), rng.uniform(-1.0, 0.2), rng.uniform(-1.0, -0.1)])
    img = render_frame(
        s,
        c,
        radius,
        rng=rng,
        clutter=int(rng.integers(0, 40)),
        noise=float(rng.uniform(0, 6)),
        ball_rgb=(rgb[0], rgb[1], rgb[2]),
        depth_noise_m=float(rng.uniform(0, 0.003)),
        background_m=background_m,
        supersample=2,
        light=light if shaded else None,
        ambient=float(rng.uniform(0.15, 0.7)),
        specular=float(rng.uniform(0.0, 0.5)) if rng.random() < 0.5 else 0.0,
        texture=float(rng.uniform(5.0, 45.0)) if rng.random() < 0.7 else 0.0,
        spheres=others,
    )
    gray = intensity_u8(s, img, None)
    if circles and c is not None and rng.random() < 0.25:  # partial occlusion of the ball
        cx, cy, r = circles[0]
        value = int(rng.integers(0, 256))
        if rng.random() < 0.5:  # a block over one side
            ang = rng.uniform(0, 2 * math.pi)
            ox, oy = int(cx + 0.9 * r * math.cos(ang)), int(cy + 0.9 * r * math.sin(ang))
            sz = int(r * rng.uniform(0.4, 0.9))
            cv2.rectangle(gray, (ox - sz, oy - sz), (ox + sz, oy + sz), value, -1)
        else:  # a vertical pole (up to ~40 % of the ball hidden)
            half = max(1, int(r * rng.uniform(0.1, 0.35)))
            x = int(cx + r * rng.uniform(-0.8, 0.8))
            cv2.rectangle(gray, (x - half, 0), (x + half, s.height_px), value, -1)
    small = cv2.resize(gray, None, fx=INPUT_SCALE, fy=INPUT_SCALE, interpolation=cv2.INTER_AREA)
    return Sample(
        np.asarray(small, dtype=np.uint8),
        [_to_input(x) for x in circles],
        [_to_input(x) for x in ignore],
    )


def augment(gray: npt.NDArray[np.uint8], rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    """Photometric augmentation: gain/gamma, inversion, blur, noise, JPEG artefacts."""
    import cv2

    g = gray.astype(np.float32) / 255.0
    g = np.clip(g * rng.uniform(0.6, 1.4) + rng.uniform(-0.15, 0.15), 0, 1) ** rng.uniform(0.7, 1.4)
    if rng.random() < 0.2:
        g = 1.0 - g
    if rng.random() < 0.3:
        g = cv2.GaussianBlur(g, (0, 0), float(rng.uniform(0.4, 1.5)))
    g = g + rng.normal(0, rng.uniform(0, 0.03), g.shape).astype(np.float32)
    out = np.clip(g * 255.0, 0, 255).astype(np.uint8)
    if rng.random() < 0.4:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 95))])
        if ok:
            out = np.asarray(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE), dtype=np.uint8)
    res: npt.NDArray[np.uint8] = out
    return res


def crop_targets(
    sample: Sample, rng: np.random.Generator, size: int = CROP
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """A random (size, size) crop (biased towards a ball, placed so that it fits) and its
    (6, s/8, s/8) targets: heatmap, offset x, offset y, radius (cells), mask of the centre
    cell, weight of the heatmap's negative term (0 near balls cut by the crop or the
    image: neither positives nor negatives)."""
    h, w = sample.gray.shape
    pad_h, pad_w = max(size - h, 0), max(size - w, 0)
    img = sample.gray
    if pad_h or pad_w:
        img = np.pad(img, ((0, pad_h), (0, pad_w)), mode="edge")
    hh, ww = img.shape
    if sample.circles and rng.random() < 0.8:
        cx, cy, r = sample.circles[int(rng.integers(len(sample.circles)))]
        lo = min(r + 1.0, size / 2)
        x0 = int(np.clip(cx - rng.uniform(lo, size - lo), 0, ww - size))
        y0 = int(np.clip(cy - rng.uniform(lo, size - lo), 0, hh - size))
    else:
        x0 = int(rng.integers(0, ww - size + 1))
        y0 = int(rng.integers(0, hh - size + 1))
    crop = augment(np.ascontiguousarray(img[y0 : y0 + size, x0 : x0 + size]), rng)
    n = size // STRIDE
    tgt = np.zeros((6, n, n), np.float32)
    tgt[5] = 1.0
    gy, gx = np.mgrid[0:n, 0:n].astype(np.float32)

    def unweight(lx: float, ly: float, r: float) -> None:
        fx, fy = (lx + 0.5) / STRIDE, (ly + 0.5) / STRIDE
        near = (gx + 0.5 - fx) ** 2 + (gy + 0.5 - fy) ** 2 < (max(r / STRIDE, 1.0) + 1.0) ** 2
        tgt[5][near] = 0.0

    for cx, cy, r in sample.ignore:
        unweight(cx - x0, cy - y0, r)
    for cx, cy, r in sample.circles:
        lx, ly = cx - x0, cy - y0
        if not (r < lx < size - r and r < ly < size - r):
            unweight(lx, ly, r)  # ball cut by the crop: neither a positive nor a negative
            continue
        fx, fy = (lx + 0.5) / STRIDE, (ly + 0.5) / STRIDE
        ix, iy = int(fx), int(fy)
        sigma = max(0.6, r / STRIDE / 2.5)
        g = np.exp(-((gx + 0.5 - fx) ** 2 + (gy + 0.5 - fy) ** 2) / (2 * sigma * sigma))
        tgt[0] = np.maximum(tgt[0], g)
        tgt[0, iy, ix] = 1.0
        tgt[1, iy, ix] = fx - ix
        tgt[2, iy, ix] = fy - iy
        tgt[3, iy, ix] = r / STRIDE
        tgt[4, iy, ix] = 1.0
    tgt[5][tgt[4] > 0] = 1.0
    return crop.astype(np.float32)[None] / 255.0, tgt


def build_net() -> Any:
    """The torch module (imported lazily: torch is an optional extra)."""
    import torch
    from torch import nn

    def block(cin: int, cout: int, stride: int = 1, dil: int = 1) -> list[nn.Module]:
        return [
            nn.Conv2d(cin, cout, 3, stride, padding=dil, dilation=dil, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        ]

    c1, c2, c3 = CHANNELS

    class BallNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            layers: list[nn.Module] = []
            layers += block(1, c1, 2) + block(c1, c1)
            layers += block(c1, c2, 2) + block(c2, c2)
            layers += block(c2, c3, 2) + block(c3, c3)
            layers += block(c3, c3, 1, 2) + block(c3, c3, 1, 4)
            self.body = nn.Sequential(*layers)
            self.head = nn.Conv2d(c3, 4, 1)
            with torch.no_grad():
                if self.head.bias is not None:  # heatmap starts near 0 (focal-loss prior)
                    self.head.bias.copy_(torch.tensor([-4.0, 0.0, 0.0, 0.5]))

        def forward(self, x: Any) -> Any:
            y = self.head(self.body(x))
            return torch.cat(
                [
                    torch.sigmoid(y[:, 0:1]),
                    torch.sigmoid(y[:, 1:3]),
                    nn.functional.softplus(y[:, 3:4]),
                ],
                dim=1,
            )

    return BallNet()


def loss_fn(pred: Any, tgt: Any) -> Any:
    """CenterNet focal loss on the heatmap + L1 on offsets and relative radius."""
    import torch

    heat = pred[:, 0].clamp(1e-4, 1 - 1e-4)
    gt = tgt[:, 0]
    pos = (gt >= 1.0).float()
    neg = 1.0 - pos
    pos_loss = -(torch.log(heat) * (1 - heat) ** 2 * pos).sum()
    neg = neg * tgt[:, 5]
    neg_loss = -(torch.log(1 - heat) * heat**2 * (1 - gt) ** 4 * neg).sum()
    npos = pos.sum().clamp(min=1.0)
    mask = tgt[:, 4]
    off = (torch.abs(pred[:, 1] - tgt[:, 1]) + torch.abs(pred[:, 2] - tgt[:, 2])) * mask
    rad = torch.abs(pred[:, 3] - tgt[:, 3]) / tgt[:, 3].clamp(min=0.5) * mask
    return (pos_loss + neg_loss) / npos + (off.sum() + 2.0 * rad.sum()) / npos


def export_onnx(net: Any, path: Path, meta: dict[str, str]) -> None:
    """Write the trained net as an ONNX graph (BN folded into the convolutions)."""
    import onnx
    import torch
    from onnx import TensorProto, helper, numpy_helper

    net.eval()
    nodes, inits = [], []
    cur = "image"
    mods = list(net.body)
    i = 0
    k = 0
    while i < len(mods):
        conv, bn = mods[i], mods[i + 1]
        w = conv.weight.detach().numpy().astype(np.float64)
        scale = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).detach().numpy()
        bias = bn.bias - bn.running_mean * bn.weight / torch.sqrt(bn.running_var + bn.eps)
        wf = (w * scale[:, None, None, None]).astype(np.float32)
        bf = bias.detach().numpy().astype(np.float32)
        inits += [numpy_helper.from_array(wf, f"w{k}"), numpy_helper.from_array(bf, f"b{k}")]
        pad, dil, stride = conv.padding[0], conv.dilation[0], conv.stride[0]
        nodes.append(
            helper.make_node(
                "Conv",
                [cur, f"w{k}", f"b{k}"],
                [f"c{k}"],
                kernel_shape=[3, 3],
                pads=[pad] * 4,
                dilations=[dil, dil],
                strides=[stride, stride],
            )
        )
        nodes.append(helper.make_node("Relu", [f"c{k}"], [f"r{k}"]))
        cur = f"r{k}"
        i += 3
        k += 1
    hw = net.head.weight.detach().numpy().astype(np.float32)
    hb = net.head.bias.detach().numpy().astype(np.float32)
    inits += [numpy_helper.from_array(hw, "wh"), numpy_helper.from_array(hb, "bh")]
    nodes.append(helper.make_node("Conv", [cur, "wh", "bh"], ["head"], kernel_shape=[1, 1]))
    inits += [
        numpy_helper.from_array(np.array([1, 2, 1], np.int64), "split"),
    ]
    nodes.append(helper.make_node("Split", ["head", "split"], ["h0", "h12", "h3"], axis=1))
    nodes.append(helper.make_node("Sigmoid", ["h0"], ["s0"]))
    nodes.append(helper.make_node("Sigmoid", ["h12"], ["s12"]))
    nodes.append(helper.make_node("Softplus", ["h3"], ["s3"]))
    nodes.append(helper.make_node("Concat", ["s0", "s12", "s3"], ["out"], axis=1))
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, "H", "W"])
    y = helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 4, "h", "w"])
    graph = helper.make_graph(nodes, "ballnet", [x], [y], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    model.producer_name = "ballcal detect.train"
    for key, value in meta.items():
        e = model.metadata_props.add()
        e.key, e.value = key, value
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))


def evaluate(
    model_path: Path, samples: list[Sample], conf: float | None = None
) -> dict[str, float]:
    """Recall (top peak on the ball, centre within 0.5 r, radius within 30 %) and false
    detections (frames with a peak ≥ ``conf`` off the ball), on full frames. ``conf``:
    peak threshold (default: the model's own, metadata ``conf``, else 0.3)."""
    from ballcal.detect.onnx_model import load_model

    det = load_model(model_path)
    det.input_scale = 1.0  # samples are already at the input scale
    if conf is not None:
        det.conf = conf
    pos = hit = hit5 = fp = 0
    small_pos = small_hit = 0
    t = 0.0
    for s in samples:
        t0 = time.perf_counter()
        cands = det.detect(s.gray, s.gray)
        t += time.perf_counter() - t0
        on_ball = []
        for c in cands:
            ok = any(
                math.hypot(c.cx - cx, c.cy - cy) < 0.5 * r and abs(c.r - r) < 0.3 * r
                for cx, cy, r in s.circles
            )
            on_ball.append(ok)
        if s.circles:
            pos += 1
            got = bool(on_ball) and on_ball[0]
            hit += int(got)
            hit5 += int(any(on_ball))
            if s.circles[0][2] / INPUT_SCALE < 25:
                small_pos += 1
                small_hit += int(got)
        if any(not ok for ok in on_ball):
            fp += 1
    n = max(len(samples), 1)
    return {
        "frames": float(len(samples)),
        "recall_top1": hit / max(pos, 1),
        "recall_top5": hit5 / max(pos, 1),
        "recall_top1_radius_lt_25px": small_hit / max(small_pos, 1),
        "frames_with_false_peak": fp / n,
        "ms_per_frame": 1e3 * t / n,
    }


def waypoints(rig: Rig, n: int, seed: int) -> npt.NDArray[np.float64]:
    """(n, 3) ball waypoints (reference frame) for ``ballcal simulate --trajectory``: each
    towards a random pixel (central 80 %) of a random intensity camera, at a log-uniform
    range of 0.6–9 m, so the logs hold balls of every image size."""
    rng = np.random.default_rng(seed)
    cams = [s for s in rig.sensors if s.modality.is_camera and s.modality.value != "depth"]
    rows = []
    for _ in range(n):
        s = cams[int(rng.integers(len(cams)))]
        k = s.camera_matrix
        z = float(np.exp(rng.uniform(np.log(0.6), np.log(9.0))))
        u, v = rng.uniform(0.1, 0.9) * s.width_px, rng.uniform(0.1, 0.9) * s.height_px
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        pt = z * ray / np.linalg.norm(ray)
        m = s.ref_from_sensor.matrix if s.ref_from_sensor is not None else np.eye(4)
        rows.append(m[:3, :3] @ pt + m[:3, 3])
    return np.array(rows)


def main(argv: list[str] | None = None) -> int:
    """Train, export, evaluate; prints JSON metrics."""
    import torch

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--logs", nargs="*", default=[], type=Path, help="simulated capture logs")
    p.add_argument("--heldout", type=Path, help="held-out simulated log for the metrics")
    p.add_argument("--rig", default="rigs/lab4.yaml", help="rig for on-the-fly synthetic frames")
    p.add_argument("--minutes", type=float, default=10.0, help="wall-clock budget")
    p.add_argument(
        "--steps", type=int, default=0, help="train exactly this many steps (deterministic)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=24)
    p.add_argument("--crop", type=int, default=128, help="training crop size (multiple of 16)")
    p.add_argument("--synth-fraction", type=float, default=0.4)
    p.add_argument(
        "--conf", type=float, default=0.45, help="peak threshold written to the metadata"
    )
    p.add_argument("--out", type=Path, default=Path("detect/models/ballnet.onnx"))
    p.add_argument(
        "--write-waypoints",
        type=Path,
        help="only write a waypoint file for --rig (--seed, 60 points) and exit",
    )
    args = p.parse_args(argv)
    if args.write_waypoints is not None:
        np.savetxt(args.write_waypoints, waypoints(load_rig(args.rig), 60, args.seed), fmt="%.4f")
        return 0
    import cv2

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    rig = load_rig(args.rig)
    samples: list[Sample] = []
    for path in args.logs:
        samples += load_log_samples(path)
    print(f"{len(samples)} log frames", flush=True)
    net = build_net()
    n_params = sum(int(p.numel()) for p in net.parameters())
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    t0 = time.perf_counter()
    budget = args.minutes * 60.0
    step = 0
    running = 0.0
    pool: list[Sample] = []
    net.train()
    while (step < args.steps) if args.steps > 0 else (time.perf_counter() - t0 < budget):
        frac = step / args.steps if args.steps > 0 else (time.perf_counter() - t0) / budget
        for g in opt.param_groups:
            g["lr"] = 3e-3 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))) + 5e-5
        xs, ys = [], []
        for _ in range(args.batch):
            if not samples or rng.random() < args.synth_fraction:
                # each rendered frame gives two crops on average (rendering costs more
                # than a training step's share)
                if pool and rng.random() < 0.5:
                    smp = pool[int(rng.integers(len(pool)))]
                else:
                    smp = synth_sample(rig, rng)
                    pool.append(smp)
                    if len(pool) > 256:
                        pool.pop(0)
            else:
                smp = samples[int(rng.integers(len(samples)))]
            x, y = crop_targets(smp, rng, args.crop)
            xs.append(x)
            ys.append(y)
        xb = torch.from_numpy(np.stack(xs))
        yb = torch.from_numpy(np.stack(ys))
        loss = loss_fn(net(xb), yb)
        opt.zero_grad()
        loss.backward()
        opt.step()
        lv = float(loss.detach())
        running = 0.98 * running + 0.02 * lv if step else lv
        step += 1
        if step % 50 == 0:
            print(f"step {step} loss {running:.3f} {time.perf_counter() - t0:.0f}s", flush=True)
    meta = {
        "ballcal_model": "ballnet",
        "input_scale": str(INPUT_SCALE),
        "stride": str(STRIDE),
        "params": str(n_params),
        "seed": str(args.seed),
        "steps": str(step),
        "license": "Apache-2.0",
        "conf": str(args.conf),
    }
    export_onnx(net, args.out, meta)
    torch.save(net.state_dict(), args.out.with_suffix(".pt"))  # to resume; not shipped
    # the exported graph reproduces the torch net
    net.eval()
    with torch.no_grad():
        probe = torch.rand(1, 1, 96, 128)
        ref = net(probe).numpy()
    import onnxruntime as ort

    got = ort.InferenceSession(str(args.out), providers=["CPUExecutionProvider"]).run(
        None, {"image": probe.numpy()}
    )[0]
    report: dict[str, Any] = {
        "params": n_params,
        "steps": step,
        "train_s": round(time.perf_counter() - t0, 1),
        "onnx_bytes": args.out.stat().st_size,
        "onnx_max_abs_diff": float(np.abs(got - ref).max()),
    }
    if args.heldout is not None:
        held = load_log_samples(args.heldout)
        report["heldout"] = evaluate(args.out, held, conf=args.conf)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
