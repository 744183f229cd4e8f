"""Frame sources: device (newest frame only, daemon thread, clean stop), video, folder,
synthetic."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from nxtform.cli import UsageError
from nxtform.vision.camera import (
    DeviceSettings,
    DeviceSource,
    FolderSource,
    SyntheticSource,
    VideoSource,
    frames_of,
    open_source,
)


class FakeCapture:
    """Stands for cv2.VideoCapture: frames numbered in their first pixel, 2 ms apart."""

    def __init__(self, opened: bool = True) -> None:
        self.opened = opened
        self.props: dict[int, float] = {}
        self.n = 0
        self.released = threading.Event()

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def grab(self) -> bool:
        time.sleep(0.002)
        self.n += 1
        return True

    def retrieve(self):
        return True, np.full((4, 4), self.n % 256, np.uint8)

    def release(self) -> None:
        self.released.set()


def test_device_keeps_only_the_newest_frame_and_stops() -> None:
    fake = FakeCapture()
    src = DeviceSource(DeviceSettings(exposure=50, gain=2, focus=10), opener=lambda i: fake)
    assert fake.props[cv2.CAP_PROP_BUFFERSIZE] == 1
    assert fake.props[cv2.CAP_PROP_EXPOSURE] == 50 and fake.props[cv2.CAP_PROP_FOCUS] == 10
    a = src.read(1.0)
    time.sleep(0.05)  # many frames arrive meanwhile; only the newest is kept
    b = src.read(1.0)
    assert a is not None and b is not None
    assert b.index > a.index + 5
    assert b.t_capture > a.t_capture and abs(time.monotonic() - b.t_capture) < 0.05
    assert src._thread.daemon
    src.close()
    assert fake.released.is_set() and not src._thread.is_alive()


def test_device_read_times_out_without_a_new_frame() -> None:
    class Stuck(FakeCapture):
        def grab(self) -> bool:
            time.sleep(0.01)
            return False

    src = DeviceSource(DeviceSettings(), opener=lambda i: Stuck())
    t0 = time.monotonic()
    assert src.read(0.1) is None
    assert time.monotonic() - t0 < 0.5
    src.close()


def test_no_camera_at_that_index() -> None:
    with pytest.raises(UsageError, match="no camera at index 3"):
        DeviceSource(DeviceSettings(index=3), opener=lambda i: FakeCapture(opened=False))


def test_video_and_folder_sources(tmp_path) -> None:
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    for k in range(5):
        w.write(np.full((48, 64, 3), 40 * k, np.uint8))
    w.release()
    frames = frames_of(VideoSource(path))
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert frames[1].t_capture == pytest.approx(1 / 25)
    (tmp_path / "v.avi.times.csv").write_text("frame,t_capture\n" + "".join(
        f"{k},{10 + 0.5 * k}\n" for k in range(5)))
    assert [f.t_capture for f in frames_of(VideoSource(path))] == [10, 10.5, 11, 11.5, 12]
    folder = tmp_path / "imgs"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k}.png"), np.full((8, 8), k, np.uint8))
    got = frames_of(FolderSource(folder, fps=10))
    assert [int(f.image[0, 0]) for f in got] == [0, 1, 2]
    assert got[2].t_capture == pytest.approx(0.2)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UsageError, match="no images"):
        FolderSource(empty)
    with pytest.raises(UsageError, match="exactly one"):
        open_source(0, str(path), None)


def test_synthetic_source_paces_frames_and_passes_poses() -> None:
    class Cam:
        def __init__(self) -> None:
            self.calls: list[tuple[float, object]] = []

        def render(self, poses, t, vel, exposure_s):
            self.calls.append((t, vel))
            return np.zeros((2, 2), np.uint8), {"t": t}

    cam = Cam()
    src = SyntheticSource(cam, lambda t: (np.zeros((1, 3)), np.ones((1, 2))), fps=50.0)
    t0 = time.monotonic()
    frames = [src.read(1.0) for _ in range(5)]
    assert time.monotonic() - t0 >= 0.07  # 4 frame periods of 20 ms
    ts = [f.t_capture for f in frames]
    assert np.allclose(np.diff(ts), 0.02)
    assert cam.calls[0][1] is not None and src.last_truth == {"t": ts[-1]}


def test_device_settings_from_yaml(tmp_path) -> None:
    from nxtform.config import ConfigError
    from nxtform.vision.camera import load_device_settings

    p = tmp_path / "cam.yaml"
    p.write_text("index: 2\nexposure: 40\ngain: 0\nfocus: 15\nfps: 60\n")
    s = load_device_settings(p)
    assert (s.index, s.exposure, s.gain, s.focus, s.fps) == (2, 40.0, 0.0, 15.0, 60.0)
    assert s.width == 1280 and s.fourcc == "MJPG"
    p.write_text("index: 0\nexpossure: 40\n")
    with pytest.raises(ConfigError, match="expossure: unknown key"):
        load_device_settings(p)
