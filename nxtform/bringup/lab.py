"""The doctor's rows for a real lab, in the order a bring-up goes: Bluetooth, USB, each brick,
the camera, the calibration files, scheduling. The bricks are probed while the camera is.

A fleet, arena or camera-device file that does not read is bad input (ConfigError, exit 2);
everything else that is wrong is a row that says what to do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nxtform.bringup import bluetooth, calibration_files, camera, reach, realtime, usb
from nxtform.bringup.rows import OverranError, Row, System, started, todo
from nxtform.config import load_arena, load_fleet
from nxtform.runtime.devices import read_device_settings
from nxtform.vision.camera import DeviceSettings


@dataclass(frozen=True)
class DoctorOptions:
    """The files a flight reads, and how long a brick or the camera may take to answer."""

    fleet: Path = Path("configs/fleet.yaml")
    arena: Path = Path("configs/arena.yaml")
    camera: Path = Path("calibration/camera.yaml")
    camera_device: Path = Path("configs/camera_device.yaml")
    motors: Path = Path("calibration/motors.yaml")
    timeout_s: float = 8.0


@dataclass(frozen=True)
class Probes:
    """What touches hardware beyond files, replaceable in tests."""

    open_socket: Callable[[], None] = bluetooth.open_rfcomm_socket
    camera_opener: Callable[[int], Any] | None = None  # None: cv2.VideoCapture
    try_realtime: Callable[[], bool] = realtime.try_realtime
    try_nice: Callable[[], bool] = realtime.try_nice
    connectors: dict[str, reach.Connector] = field(default_factory=dict)  # by robot name


def device_settings(path: Path, system: System) -> DeviceSettings:
    """The camera device as a flight reads it, with this system's environment."""
    return read_device_settings(path, system.environ)


def lab_rows(o: DoctorOptions, system: System, probes: Probes | None = None) -> list[Row]:
    """Every row for the lab this machine is in."""
    p = probes or Probes()
    fleet, arena = load_fleet(o.fleet), load_arena(o.arena)
    settings = device_settings(o.camera_device, system)
    rows = [bluetooth.python_rfcomm_row(fleet, p.open_socket),
            bluetooth.adapters_row(fleet, system), bluetooth.device_files_row(fleet, system),
            usb.usb_row(fleet, system)]
    connectors = {r.name: p.connectors.get(r.name) or reach.hardware_connector(r, o.timeout_s)
                  for r in fleet.robots}
    wait_bricks = started(lambda: reach.brick_rows(fleet, connectors, o.timeout_s),
                          "doctor-bricks")
    calib = calibration_files.load_camera(o.camera)
    size = None if isinstance(calib, Row) else calib.image_size
    source = str(o.camera_device) if o.camera_device.exists() else \
        f"{o.camera_device} (missing: defaults)"
    devices = camera.video_devices_row(settings, source, system)
    if devices.ok:
        opened = camera.camera_open_row(settings, source, size, p.camera_opener,
                                        min(o.timeout_s, 5.0))
    else:
        opened = todo(camera.OPEN_CHECK, f"not tried: no usable /dev/video{settings.index}",
                      "see the camera devices row")
    try:
        rows += wait_bricks(o.timeout_s + 2.0)  # each brick has its own deadline inside
    except OverranError:
        rows.append(todo("bricks", f"the probes did not end within {o.timeout_s + 2:g} s",
                         "run nxtform bricks to see which brick hangs"))
    rows += [devices, opened,
             calibration_files.camera_row(o.camera, calib, (settings.width, settings.height),
                                          f"{o.camera_device} (width, height)", arena),
             calibration_files.motors_row(o.motors, fleet),
             realtime.realtime_row(system, p.try_realtime), realtime.nice_row(system, p.try_nice)]
    return rows
