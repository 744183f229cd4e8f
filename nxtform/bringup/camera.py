"""Camera rows: the video devices (/dev/video* and their sysfs names), and the configured
camera opened as a flight opens it (`nxtform.vision.camera.DeviceSource`): at the calibration's
size, at its frame rate, with the exposure locked (manual, so marker edges stay the same from
frame to frame).

The open and the reads run with deadlines; the rate is measured from the frames' capture times.
"""

from __future__ import annotations

import contextlib
import grp
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2

from nxtform.bringup.rows import OverranError, Row, System, bounded, ok, todo
from nxtform.errors import UsageError
from nxtform.vision.camera import DeviceSettings, DeviceSource

DEVICES_CHECK = "camera devices"
OPEN_CHECK = "camera opens"
V4L2_MANUAL_EXPOSURE = 1  # CAP_PROP_AUTO_EXPOSURE read back from OpenCV's V4L2 backend
MIN_RATE = 0.75  # of the configured fps, measured
RATE_FRAMES = 10


def video_devices(system: System) -> dict[str, str]:
    """videoN -> the name the driver gives it (sysfs), for every /dev/video*."""
    dev = system.path("/dev")
    found = sorted(dev.glob("video*"), key=lambda p: (len(p.name), p.name)) if dev.is_dir() \
        else []
    return {p.name: system.read_text(f"/sys/class/video4linux/{p.name}/name", "?")
            for p in found}


def _group_of(p: Path) -> str:
    with contextlib.suppress(OSError, KeyError):
        return grp.getgrgid(p.stat().st_gid).gr_name
    return "video"


def video_devices_row(settings: DeviceSettings, source: str, system: System) -> Row:
    """The configured index's /dev/videoN exists and this user may open it."""
    found = video_devices(system)
    listed = ", ".join(f"{k} ({v})" for k, v in found.items()) or "none"
    want = f"video{settings.index}"
    if not found:
        return todo(DEVICES_CHECK, "no camera (no /dev/video*)",
                    "plug the camera in; ls /dev/video* should list it")
    if want not in found:
        return todo(DEVICES_CHECK, f"{source}: index {settings.index}, but no /dev/{want} "
                    f"(found: {listed})", f"set index: in {source} to one of them")
    node = system.path(f"/dev/{want}")
    if not system.can_read_write(node):
        group = _group_of(node)
        return todo(DEVICES_CHECK, f"no permission to open /dev/{want} (its group is {group})",
                    f"sudo usermod -aG {group} $USER, then log out and in again")
    return ok(DEVICES_CHECK, f"/dev/{want} ({found[want]}) of {listed}")


@dataclass(frozen=True)
class CameraFacts:
    """What the opened camera delivered."""

    size: tuple[int, int]
    fps_set: float
    fps_measured: float
    auto_exposure: float | None  # as read back; None when the exposure was left automatic


def measure(settings: DeviceSettings, opener: Callable[[int], Any] | None,
            read_timeout_s: float) -> CameraFacts:
    """Open the device as a flight does, take RATE_FRAMES frames, close it."""
    caps: list[Any] = []

    def keep(index: int) -> Any:
        cap = (opener or cv2.VideoCapture)(index)
        caps.append(cap)
        return cap

    source = DeviceSource(settings, opener=keep)
    try:
        times, size = [], (0, 0)
        for _ in range(RATE_FRAMES):
            frame = source.read(read_timeout_s)
            if frame is None:
                break
            times.append(frame.t_capture)
            size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
        if not times:
            raise TimeoutError(f"no frame within {read_timeout_s:g} s")
        rate = (len(times) - 1) / (times[-1] - times[0]) if times[-1] > times[0] else 0.0
        cap = caps[0]
        auto = None if settings.exposure is None else float(cap.get(cv2.CAP_PROP_AUTO_EXPOSURE))
        return CameraFacts(size, float(cap.get(cv2.CAP_PROP_FPS)), rate, auto)
    finally:
        source.close()


def camera_open_row(settings: DeviceSettings, source: str, size: tuple[int, int] | None,
                    opener: Callable[[int], Any] | None = None, timeout_s: float = 5.0) -> Row:
    """The camera of `source` opens at `size` (the calibration's; None: its own setting) and
    its rate, and takes manual exposure."""
    want = size or (settings.width, settings.height)
    settings = replace(settings, width=want[0], height=want[1])
    dev = f"/dev/video{settings.index}"
    try:
        facts = bounded(lambda: measure(settings, opener, min(2.0, timeout_s)), timeout_s,
                        "doctor-camera")
    except UsageError:
        return todo(OPEN_CHECK, f"{dev} does not open", "close other programs that use the "
                    "camera (a browser, cheese, another nxtform), then replug it")
    except (TimeoutError, OverranError) as exc:
        return todo(OPEN_CHECK, f"{dev} opened but gave no frames ({exc})",
                    f"replug the camera; v4l2-ctl -d {dev} --list-formats-ext lists what it "
                    "gives")
    return camera_verdict(settings, source, facts)


def camera_verdict(settings: DeviceSettings, source: str, facts: CameraFacts) -> Row:
    w, h = settings.width, settings.height
    got = f"{facts.size[0]}x{facts.size[1]}"
    if facts.size != (w, h):
        return todo(OPEN_CHECK, f"asked for {w}x{h} ({settings.fourcc}), the camera gives {got}",
                    f"calibrate at {got} (nxtform calibrate intrinsics, then floor), or set a "
                    f"fourcc in {source} at which it gives {w}x{h}")
    if facts.fps_measured < MIN_RATE * settings.fps:
        return todo(OPEN_CHECK, f"{got} at {facts.fps_measured:.1f} fps, asked for "
                    f"{settings.fps:g} (the driver reports {facts.fps_set:g})",
                    f"set fourcc: MJPG in {source} (raw YUYV is slow at this size), a shorter "
                    "exposure, or a lower fps")
    if facts.auto_exposure is None:
        return todo(OPEN_CHECK, f"{got} at {facts.fps_measured:.1f} fps, exposure automatic "
                    f"({source}: exposure: null)",
                    f"set exposure: in {source}, e.g. 40 (4 ms) for little blur")
    if facts.auto_exposure != V4L2_MANUAL_EXPOSURE:
        return todo(OPEN_CHECK, f"{got} at {facts.fps_measured:.1f} fps, but the camera kept "
                    f"automatic exposure (auto_exposure reads {facts.auto_exposure:g})",
                    f"see its controls: v4l2-ctl -d /dev/video{settings.index} --list-ctrls "
                    "(auto_exposure must take 1, "
                    "manual)")
    return ok(OPEN_CHECK, f"{got} at {facts.fps_measured:.1f} fps (asked {settings.fps:g}), "
              f"exposure locked at {settings.exposure:g}")
