"""Frame sources behind one interface: a camera device, a video file, an image folder, and the
synthetic camera. Each frame carries its capture time on the `time.monotonic()` clock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from nxtform.errors import UsageError
from nxtform.geometry import Array

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


@dataclass
class Frame:
    """One image with its capture time (`time.monotonic()` seconds) and its index."""

    image: Array
    t_capture: float
    index: int


class FrameSource(Protocol):
    """Anything that gives frames: `read` waits up to `timeout_s`; None means none (yet/more)."""

    def read(self, timeout_s: float = 1.0) -> Frame | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class DeviceSettings:
    """Camera device settings: fixed exposure, gain and focus keep marker edges stable."""

    index: int = 0
    width: int = 1280
    height: int = 720
    fps: float = 30.0
    exposure: float | None = None  # driver units (V4L2: 100 us steps); None leaves auto
    gain: float | None = None
    focus: float | None = None  # None leaves autofocus on
    fourcc: str = "MJPG"


def load_device_settings(path: str | Path) -> DeviceSettings:
    """Device settings from a YAML file (keys: index, width, height, fps, exposure, gain,
    focus, fourcc; all optional); errors name the file and the key."""
    from nxtform.config import read_yaml
    from nxtform.vision.calibration import check_text_file

    check_text_file(path, "camera device settings (YAML: index, width, height, fps, ...)")
    sec = read_yaml(path)
    d = DeviceSettings()

    def opt(key: str) -> float | None:
        return None if sec.raw(key, None) is None else sec.number(key)

    out = DeviceSettings(
        index=sec.integer("index", d.index, min=0),
        width=sec.integer("width", d.width, min=1),
        height=sec.integer("height", d.height, min=1),
        fps=sec.number("fps", d.fps, min=0.0, strict_min=True),
        exposure=opt("exposure"),
        gain=opt("gain"),
        focus=opt("focus"),
        fourcc=sec.string("fourcc", d.fourcc),
    )
    sec.done()
    if len(out.fourcc) != 4:
        raise sec.fail("fourcc", "a four-character code such as MJPG", out.fourcc)
    return out


class DeviceSource:
    """A `cv2.VideoCapture` device read by a daemon thread that keeps only the newest frame."""

    def __init__(self, settings: DeviceSettings,
                 opener: Callable[[int], cv2.VideoCapture] | None = None) -> None:
        self.settings = settings
        cap = (opener or _open_device)(settings.index)
        if cap is None or not cap.isOpened():
            raise UsageError(f"no camera at index {settings.index} (cannot open the device)")
        self._cap = cap
        self._configure()
        self._lock = threading.Lock()
        self._new = threading.Condition(self._lock)
        self._frame: Frame | None = None
        self._taken = -1
        self._count = 0
        self._stop = threading.Event()
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def _configure(self) -> None:
        """Buffer size 1, size, rate, and fixed exposure, gain and focus when given."""
        s, cap = self.settings, self._cap
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        cap.set(cv2.CAP_PROP_FPS, s.fps)
        if s.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: 1 = manual
            cap.set(cv2.CAP_PROP_EXPOSURE, s.exposure)
        if s.gain is not None:
            cap.set(cv2.CAP_PROP_GAIN, s.gain)
        if s.focus is not None:
            cap.set(cv2.CAP_PROP_AUTOFOCUS, 0)
            cap.set(cv2.CAP_PROP_FOCUS, s.focus)

    def _run(self) -> None:
        """Grab continuously; the capture time is taken when the grab returns."""
        misses = 0
        while not self._stop.is_set():
            if not self._cap.grab():
                misses += 1
                if misses > 50:
                    self.error = "camera stopped delivering frames"
                    break
                time.sleep(0.01)
                continue
            t = time.monotonic()
            ok, img = self._cap.retrieve()
            if not ok:
                continue
            misses = 0
            with self._new:
                self._frame = Frame(img, t, self._count)
                self._count += 1
                self._new.notify_all()
        with self._new:
            self._new.notify_all()

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The newest frame not returned before, waiting up to `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        with self._new:
            while self._frame is None or self._frame.index == self._taken:
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return None
                self._new.wait(left)
            self._taken = self._frame.index
            return self._frame

    def close(self) -> None:
        """Stop the thread (bounded wait) and release the device."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()


def _open_device(index: int) -> cv2.VideoCapture:
    """The real device (tests pass a fake opener instead)."""
    return cv2.VideoCapture(index)


def read_timestamps(video: Path) -> Array | None:
    """Capture times saved beside a recording (`<video>.times.csv`, one per frame), if any."""
    p = video.with_name(video.name + ".times.csv")
    if not p.exists():
        return None
    rows = [line.split(",") for line in p.read_text().splitlines()[1:] if line.strip()]
    return np.array([float(r[1]) for r in rows])


class VideoSource:
    """Frames of a video file; times from its `.times.csv` if recorded, else index / fps."""

    def __init__(self, path: str | Path, fps: float | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise UsageError(f"{self.path}: video file not found")
        self._cap = cv2.VideoCapture(str(self.path))
        ok, first = self._cap.read() if self._cap.isOpened() else (False, None)
        if not ok or first is None:
            self._cap.release()
            raise UsageError(f"{self.path}: cannot read video (not a video, or an unknown codec)")
        self._first: Array | None = first
        rate = fps or self._cap.get(cv2.CAP_PROP_FPS) or 30.0
        self.fps = float(rate if rate > 0 else 30.0)
        self.times = read_timestamps(self.path)
        self._index = 0

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next frame, or None at the end."""
        if self._first is not None:
            img, self._first = self._first, None
        else:
            ok, img = self._cap.read()
            if not ok:
                return None
        i = self._index
        self._index += 1
        recorded = self.times is not None and i < len(self.times)
        t = float(self.times[i]) if recorded else i / self.fps  # type: ignore[index]
        return Frame(img, t, i)

    def close(self) -> None:
        self._cap.release()


class FolderSource:
    """Images of a folder in name order; times from `times.csv` in it, else index / fps."""

    def __init__(self, path: str | Path, fps: float = 30.0) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise UsageError(f"{self.path}: image folder not found")
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise UsageError(f"{self.path}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        self.fps = fps
        times = self.path / "times.csv"
        self.times: dict[str, float] = {}
        if times.exists():
            for line in times.read_text().splitlines()[1:]:
                parts = line.split(",")
                if len(parts) >= 2:
                    self.times[parts[0]] = float(parts[1])
        self._index = 0

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next image, or None after the last."""
        if self._index >= len(self.files):
            return None
        p = self.files[self._index]
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise UsageError(f"{p}: cannot read image")
        i = self._index
        self._index += 1
        return Frame(img, self.times.get(p.name, i / self.fps), i)

    def close(self) -> None:
        self._index = len(self.files)


class SyntheticSource:
    """Frames drawn by a synthetic camera of robots at `poses_at(t)`, paced at `fps`.

    `poses_at(t)` returns poses (N, 3), or (poses, velocities (N, 2)) for motion blur.
    With `realtime`, `read` waits for the next frame time on the monotonic clock.
    """

    def __init__(self, camera: object, poses_at: Callable[[float], object], fps: float = 30.0,
                 exposure_s: float = 0.004, realtime: bool = True,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.camera = camera
        self.poses_at = poses_at
        self.period = 1.0 / fps
        self.exposure_s = exposure_s
        self.realtime = realtime
        self.clock = clock
        self._t0 = clock()
        self._index = 0
        self.last_truth: object | None = None

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next frame: captured at t0 + index / fps (waits for it when realtime)."""
        t = self._t0 + self._index * self.period
        if self.realtime:
            now = self.clock()
            if now < t:
                if t - now > timeout_s:
                    time.sleep(max(timeout_s, 0.0))
                    return None
                time.sleep(t - now)
            elif now - t > self.period:  # fell behind: skip to the newest frame time
                self._index = int((now - self._t0) / self.period)
                t = self._t0 + self._index * self.period
        got = self.poses_at(t)
        poses, vel = got if isinstance(got, tuple) else (got, None)
        img, truth = self.camera.render(  # type: ignore[attr-defined]
            np.asarray(poses, float), t, vel, exposure_s=self.exposure_s
        )
        self.last_truth = truth
        frame = Frame(img, t, self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        self._index = 0


def open_recording(path: str | Path, fps: float = 30.0) -> VideoSource | FolderSource:
    """A video file or an image folder, by what `path` is."""
    p = Path(path)
    if p.is_dir():
        return FolderSource(p, fps)
    if not p.exists():
        raise UsageError(f"{p}: no such video file or image folder")
    return VideoSource(p)


def open_source(camera_index: int | None = None, video: str | None = None,
                images: str | None = None, settings: DeviceSettings | None = None
                ) -> FrameSource:
    """The one source named by exactly one of a device index, a video file or an image folder."""
    given = [x is not None for x in (camera_index, video, images)]
    if sum(given) != 1:
        raise UsageError("give exactly one of --camera-index, --video or --images")
    if camera_index is not None:
        base = settings or DeviceSettings()
        return DeviceSource(DeviceSettings(**{**base.__dict__, "index": camera_index}))
    if video is not None:
        return VideoSource(video)
    return FolderSource(images)  # type: ignore[arg-type]


def frames_of(source: FrameSource, limit: int | None = None, timeout_s: float = 2.0,
              step: int = 1) -> list[Frame]:
    """Up to `limit` frames (every `step`-th) until the source ends or stays silent."""
    out: list[Frame] = []
    k = 0
    while limit is None or len(out) < limit:
        f = source.read(timeout_s)
        if f is None:
            break
        if k % step == 0:
            out.append(f)
        k += 1
    return out
