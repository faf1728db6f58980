"""Frame sources for real capture, all behind one interface (:class:`FrameSource`).

Selected per sensor by the rig YAML's ``source``:

* ``device``: an OpenCV ``VideoCapture`` device (V4L2 index or device path);
  device timestamp = host receive time (OpenCV gives no reliable device clock);
* ``video``: a video file, timestamps from the container (``CAP_PROP_POS_MSEC``);
* ``images``: a folder of PNG/JPEG (depth: 16-bit PNG, millimetres), sorted by
  name; file stems that are integers above 1e15 are taken as nanosecond stamps,
  otherwise frame ``i`` is stamped ``start + i / frame_rate_hz``;
* ``sim``: the simulator (a walk trajectory), rendered live;
* ``realsense``: Intel RealSense through ``pyrealsense2`` (optional, NOT tested
  here: no device or package on the build machine).

Every source checks each frame against the rig (size, channels, dtype) and
raises :class:`~capture.errors.CaptureError` naming the sensor and the source.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.errors import CaptureError
from ballcal.schemas.rig import Modality, Rig, SensorSpec, SourceType


@dataclass(frozen=True)
class Frame:
    """One frame: the image (RGB uint8 (H, W, 3), mono/IR uint8 (H, W) or depth
    uint16 (H, W) mm), the device timestamp and host receive time (integer ns)
    and its index in the sensor's stream. ``encoded``/``encoding``: the file's own bytes
    and format (``jpeg``, ``png``) when the frame came from an image file, so the
    recorder can store them unchanged."""

    image: npt.NDArray[Any]
    device_stamp_ns: int
    host_stamp_ns: int
    index: int
    encoded: bytes | None = None
    encoding: str = ""


class FrameSource:
    """Base class: ``open()``, then ``read()`` until it returns ``None``, then ``close()``.

    ``live`` sources (devices, cameras) lose frames if not read in time; the
    recorder never blocks their reader thread. ``realtime`` sources are paced
    at the sensor's frame rate.
    """

    live = False

    def __init__(self, sensor: SensorSpec) -> None:
        self.sensor = sensor
        self.frames_read = 0

    @property
    def description(self) -> str:
        """What the source is, for messages."""
        return "source"

    def open(self) -> None:
        """Open the source; ``CaptureError`` if it cannot be opened."""

    def read(self) -> Frame | None:
        """The next frame, or ``None`` at the end of the stream."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the source."""

    def _error(self, what: str) -> CaptureError:
        return CaptureError(f"sensor {self.sensor.name} ({self.description}): {what}")

    def check(self, image: npt.NDArray[Any], where: str = "") -> npt.NDArray[Any]:
        """Convert to the rig's modality layout and check the size; ``CaptureError`` if wrong."""
        s = self.sensor
        img = np.asarray(image)
        if s.modality is Modality.DEPTH:
            if img.ndim == 3:
                img = img[..., 0]
            if img.dtype != np.uint16:
                raise self._error(
                    f"{where}expected a 16-bit depth image (millimetres), got {img.dtype}"
                )
        else:
            if img.dtype != np.uint8:
                raise self._error(f"{where}expected an 8-bit image, got {img.dtype}")
            if s.modality is Modality.RGB and img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=2)
            elif s.modality is not Modality.RGB and img.ndim == 3:
                import cv2

                img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        h, w = img.shape[:2]
        if (w, h) != (s.width_px, s.height_px):
            raise self._error(f"{where}image is {w}x{h}, the rig says {s.width_px}x{s.height_px}")
        return img


class ImageFolderSource(FrameSource):
    """A folder of PNG/JPEG frames (see the module docstring)."""

    def __init__(
        self,
        sensor: SensorSpec,
        path: str | Path,
        pattern: str | None = None,
        *,
        start_ns: int | None = None,
        offset_ns: int = 0,
        realtime: bool = False,
    ) -> None:
        super().__init__(sensor)
        self.path = Path(path)
        self.pattern = pattern
        self.start_ns = start_ns
        self.offset_ns = offset_ns
        self.realtime = realtime
        self._files: list[Path] = []
        self._stamps: list[int] | None = None
        self._t0 = 0.0

    @property
    def description(self) -> str:
        return f"image folder {self.path}"

    def open(self) -> None:
        if not self.path.is_dir():
            raise self._error("folder not found")
        exts = {".png", ".jpg", ".jpeg"}
        files = (
            sorted(self.path.glob(self.pattern))
            if self.pattern
            else sorted(p for p in self.path.iterdir() if p.suffix.lower() in exts)
        )
        self._files = [p for p in files if p.is_file()]
        if not self._files:
            want = self.pattern or "*.png, *.jpg, *.jpeg"
            raise self._error(f"no images ({want}) in the folder")
        stems = [p.stem for p in self._files]
        if all(s.isdigit() and int(s) > 10**15 for s in stems):
            self._stamps = [int(s) for s in stems]
        if self.start_ns is None:
            self.start_ns = time.time_ns()
        self._t0 = time.monotonic()

    def read(self) -> Frame | None:
        import cv2

        i = self.frames_read
        if i >= len(self._files):
            return None
        f = self._files[i]
        if i == 0:
            self._t0 = time.monotonic()
        if self.realtime:
            delay = self._t0 + i / self.sensor.frame_rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        try:
            data = f.read_bytes()
        except OSError as exc:
            raise self._error(f"{f.name}: cannot read: {exc.strerror}") from exc
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise self._error(f"{f.name}: cannot decode the image")
        encoding = {b"\xff\xd8": "jpeg", b"\x89P": "png"}.get(data[:2], "")
        if img.ndim == 3 and img.shape[2] == 4:
            encoding = ""  # an alpha channel is dropped: the bytes are not the frame
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[..., :3]
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        img = self.check(img, f"{f.name}: ")
        host = time.time_ns()
        if self._stamps is not None:
            stamp = self._stamps[i]
        else:
            stamp = (self.start_ns or 0) + round(i * 1e9 / self.sensor.frame_rate_hz)
        self.frames_read += 1
        return Frame(img, stamp + self.offset_ns, host, i, data if encoding else None, encoding)


class VideoFileSource(FrameSource):
    """A video file read with OpenCV; stamps from the container's frame times."""

    def __init__(
        self,
        sensor: SensorSpec,
        path: str | Path,
        *,
        start_ns: int | None = None,
        offset_ns: int = 0,
        realtime: bool = False,
    ) -> None:
        super().__init__(sensor)
        self.path = Path(path)
        self.start_ns = start_ns
        self.offset_ns = offset_ns
        self.realtime = realtime
        self._cap: Any = None
        self._t0 = 0.0

    @property
    def description(self) -> str:
        return f"video file {self.path}"

    def open(self) -> None:
        import cv2

        if not self.path.is_file():
            raise self._error("file not found")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise self._error("OpenCV cannot open the video")
        self._cap = cap
        if self.start_ns is None:
            self.start_ns = time.time_ns()
        self._t0 = time.monotonic()

    def read(self) -> Frame | None:
        import cv2

        if self._cap is None:
            raise self._error("read before open")
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            return None
        i = self.frames_read
        if i == 0:
            self._t0 = time.monotonic()
        pos_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        offset_ns = (
            round(pos_ms * 1e6)
            if pos_ms > 0 or i == 0
            else round(i * 1e9 / self.sensor.frame_rate_hz)
        )
        if self.realtime:
            delay = self._t0 + offset_ns / 1e9 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else bgr
        img = self.check(img, f"frame {i}: ")
        self.frames_read += 1
        return Frame(img, (self.start_ns or 0) + offset_ns + self.offset_ns, time.time_ns(), i)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class DeviceSource(FrameSource):
    """An OpenCV ``VideoCapture`` device (V4L2 index or path); a live source."""

    live = True

    def __init__(
        self,
        sensor: SensorSpec,
        device: int | str,
        fourcc: str | None = None,
        *,
        offset_ns: int = 0,
    ) -> None:
        super().__init__(sensor)
        self.device = device
        self.fourcc = fourcc
        self.offset_ns = offset_ns
        self._cap: Any = None

    @property
    def description(self) -> str:
        return f"device {self.device}"

    def open(self) -> None:
        import cv2

        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            raise self._error("the device does not open (is it connected, and free?)")
        if self.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*self.fourcc[:4]))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.sensor.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.sensor.height_px)
        cap.set(cv2.CAP_PROP_FPS, self.sensor.frame_rate_hz)
        self._cap = cap

    def read(self) -> Frame | None:
        import cv2

        ok, bgr = self._cap.read()
        host = time.time_ns()
        if not ok or bgr is None:
            return None
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else bgr
        img = self.check(img, f"frame {self.frames_read}: ")
        i = self.frames_read
        self.frames_read += 1
        return Frame(img, host + self.offset_ns, host, i)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class SimSource(FrameSource):
    """The simulator as a capture source: a seeded walk, rendered frame by frame.

    ``realtime``: paced at the sensor's frame rate (like a camera); ``frames``:
    stream length (``None``: endless). All sim sources of one rig share the
    trajectory (build them with :func:`make_sources`).
    """

    def __init__(
        self,
        sensor: SensorSpec,
        rig: Rig,
        *,
        seed: int = 0,
        frames: int | None = None,
        realtime: bool = True,
        start_ns: int | None = None,
        shared: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(sensor)
        self.rig = rig
        self.seed = seed
        self.frames = frames
        self.realtime = realtime
        self.start_ns = start_ns
        self._shared = shared if shared is not None else {}
        self._t0 = 0.0

    @property
    def description(self) -> str:
        return "simulator"

    def open(self) -> None:
        from ballcal.capture.scene import Scene
        from ballcal.capture.trajectory import make_trajectory

        if "scene" not in self._shared:
            scene = Scene.for_rig(self.rig, seed=self.seed)
            self._shared["scene"] = scene
            self._shared["trajectory"] = make_trajectory(
                self.rig, "walk", 60.0, seed=self.seed, floor_y_m=float(scene.room_hi_m[1])
            )
        self._shared["scene"].background(self.sensor)  # trace the room now, not mid-capture

    def read(self) -> Frame | None:
        from ballcal.capture.camera import sensor_from_ref_matrix
        from ballcal.capture.render import render_frame

        i = self.frames_read
        if self.frames is not None and i >= self.frames:
            return None
        if i == 0:  # the shared clock starts at the first frame of any sim sensor
            self._t0 = self._shared.setdefault("t0", time.monotonic())
            if self.start_ns is None:
                self.start_ns = self._shared.setdefault("start_ns", time.time_ns())
        t = i / self.sensor.frame_rate_hz
        traj = self._shared["trajectory"]
        # walk back and forth along the 60 s trajectory
        period = traj.duration_s
        tt = t % (2 * period)
        tt = tt if tt <= period else 2 * period - tt
        m = sensor_from_ref_matrix(self.sensor)
        c = m[:3, :3] @ traj.position(tt)[0] + m[:3, 3]
        img = render_frame(
            self.sensor,
            c,
            self.rig.ball.radius_m,
            rng=np.random.default_rng([self.seed, i, zlib.crc32(self.sensor.name.encode())]),
            scene=self._shared["scene"],
            colour_rgb=self.rig.ball.colour_hint_rgb,
        )
        if self.realtime:
            delay = self._t0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.frames_read += 1
        return Frame(img, (self.start_ns or 0) + round(t * 1e9), time.time_ns(), i)


class ArraySource(FrameSource):
    """Frames from memory (cycled), for benchmarks and tests; optionally paced."""

    def __init__(
        self,
        sensor: SensorSpec,
        images: list[npt.NDArray[Any]],
        *,
        frames: int,
        realtime: bool = False,
        start_ns: int = 0,
    ) -> None:
        super().__init__(sensor)
        self.images = [self.check(im) for im in images]
        self.frames = frames
        self.realtime = realtime
        self.start_ns = start_ns
        self._t0 = 0.0

    @property
    def description(self) -> str:
        return "memory"

    def open(self) -> None:
        self._t0 = time.monotonic()

    def read(self) -> Frame | None:
        i = self.frames_read
        if i >= self.frames:
            return None
        if i == 0:
            self._t0 = time.monotonic()
        t = i / self.sensor.frame_rate_hz
        if self.realtime:
            delay = self._t0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.frames_read += 1
        img = self.images[i % len(self.images)]
        return Frame(img, self.start_ns + round(t * 1e9), time.time_ns(), i)


class RealSenseSource(FrameSource):  # pragma: no cover - needs pyrealsense2 and a camera
    """Intel RealSense colour or depth stream via ``pyrealsense2`` (optional extra).

    UNTESTED: neither the package nor a device is available where ballcal is
    built. Device timestamps are the camera's (``frame.get_timestamp()``, ms).
    """

    live = True

    def __init__(self, sensor: SensorSpec, serial: str | None, stream: str | None) -> None:
        super().__init__(sensor)
        self.serial = serial
        self.stream = stream or ("depth" if sensor.modality is Modality.DEPTH else "color")
        self._pipe: Any = None

    @property
    def description(self) -> str:
        return f"realsense {self.serial or '(first)'} {self.stream}"

    def open(self) -> None:
        try:
            import pyrealsense2 as rs  # type: ignore[import-not-found]
        except ImportError as exc:
            raise self._error("pyrealsense2 is not installed (pip install pyrealsense2)") from exc
        s = self.sensor
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        if self.stream == "depth":
            cfg.enable_stream(
                rs.stream.depth, s.width_px, s.height_px, rs.format.z16, int(s.frame_rate_hz)
            )
        elif self.stream == "infrared":
            cfg.enable_stream(
                rs.stream.infrared, s.width_px, s.height_px, rs.format.y8, int(s.frame_rate_hz)
            )
        else:
            cfg.enable_stream(
                rs.stream.color, s.width_px, s.height_px, rs.format.rgb8, int(s.frame_rate_hz)
            )
        pipe = rs.pipeline()
        try:
            pipe.start(cfg)
        except RuntimeError as exc:
            raise self._error(f"cannot start the stream: {exc}") from exc
        self._pipe = pipe

    def read(self) -> Frame | None:
        frames = self._pipe.wait_for_frames()
        host = time.time_ns()
        if self.stream == "depth":
            f = frames.get_depth_frame()
        elif self.stream == "infrared":
            f = frames.get_infrared_frame()
        else:
            f = frames.get_color_frame()
        if not f:
            return None
        img = self.check(np.asanyarray(f.get_data()).copy())
        i = self.frames_read
        self.frames_read += 1
        return Frame(img, round(float(f.get_timestamp()) * 1e6), host, i)

    def close(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None


def rgbd_capture_refusal(rig: Rig, sensor: SensorSpec) -> str:
    """The one line ``ballcal capture`` refuses an ``rgbd`` sensor with: what to do instead
    (record colour and registered depth to a ROS 2 bag with the camera's driver, then
    ``ballcal import`` it), with the depth topics the import looks for."""
    n = sensor.name
    return (
        f"{rig.origin}: sensor {n}: ballcal capture records one stream per sensor, not an "
        f"rgbd sensor's colour and registered depth; record both to a ROS 2 bag with the "
        f"camera's driver, depth aligned to colour (e.g. realsense2_camera with "
        f"align_depth.enable:=true and camera_name:={n}: ros2 bag record "
        f"/{n}/color/image_raw /{n}/color/camera_info "
        f"/{n}/aligned_depth_to_color/image_raw), then run ballcal import BAG --rig "
        f"{rig.origin} -o LOG.mcap (--topic {n}=/colour/topic --topic "
        f"{n}.depth=/depth/topic for other topic names)"
    )


def make_sources(
    rig: Rig,
    *,
    realtime: bool = False,
    seed: int = 0,
    sim_frames: int | None = None,
    base_dir: Path | None = None,
) -> dict[str, FrameSource]:
    """One source per camera sensor, from each sensor's ``source`` in the rig YAML.

    ``realtime``: pace file and sim sources at the frame rate; ``base_dir``:
    resolves relative paths (default: the rig file's folder).
    """
    start_ns = time.time_ns()
    shared: dict[str, Any] = {}
    base = base_dir if base_dir is not None else Path(rig.origin).parent
    out: dict[str, FrameSource] = {}
    for s in rig.sensors:
        if not s.modality.is_camera:
            continue
        if s.modality is Modality.RGBD:
            raise CaptureError(rgbd_capture_refusal(rig, s))
        if s.source is None:
            raise CaptureError(
                f"{rig.origin}: sensor {s.name}: no source; add e.g. "
                "'source: {type: images, path: DIR}' to the rig YAML"
            )
        opts = dict(s.source.options)

        def resolve(p: str) -> Path:
            q = Path(p)
            return q if q.is_absolute() else base / q

        src: FrameSource
        if s.source.type is SourceType.SIM:
            src = SimSource(s, rig, seed=seed, frames=sim_frames, realtime=True, shared=shared)
        elif s.source.type is SourceType.IMAGES:
            src = ImageFolderSource(
                s,
                resolve(opts["path"]),
                opts.get("pattern"),
                start_ns=opts.get("start_ns", start_ns),
                offset_ns=opts.get("offset_ns", 0),
                realtime=realtime,
            )
        elif s.source.type is SourceType.VIDEO:
            src = VideoFileSource(
                s,
                resolve(opts["path"]),
                start_ns=opts.get("start_ns", start_ns),
                offset_ns=opts.get("offset_ns", 0),
                realtime=realtime,
            )
        elif s.source.type is SourceType.DEVICE:
            dev = opts["device"]
            src = DeviceSource(s, dev, opts.get("fourcc"), offset_ns=opts.get("offset_ns", 0))
        else:
            src = RealSenseSource(s, opts.get("serial"), opts.get("stream"))
        out[s.name] = src
    if not out:
        raise CaptureError(f"{rig.origin}: no camera sensors to capture")
    return out
