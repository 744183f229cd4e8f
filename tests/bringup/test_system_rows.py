"""Rows that read the system, against fake roots in a tmp folder: each row's ok and failures."""

from __future__ import annotations

import errno
import os
import resource
import socket
from pathlib import Path

import pytest

from nxtform.bringup import bluetooth, camera, realtime, usb
from nxtform.bringup.rows import System
from nxtform.config import BrickAddress, FleetConfig, mock_fleet
from nxtform.vision.camera import DeviceSettings


def fleet_of(*bricks: str) -> FleetConfig:
    """A fleet whose robots have these brick addresses (as a fleet file would give them)."""
    base = mock_fleet(len(bricks)).robots
    robots = tuple(r.__class__(**{**r.__dict__, "brick": BrickAddress.parse(b)})
                   for r, b in zip(base, bricks, strict=True))
    return FleetConfig(robots, "fleet.yaml")


def write(root: Path, path: str, text: str = "") -> Path:
    p = root / path.lstrip("/")
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def char_device(root: Path, path: str) -> Path:
    """A character device at `path` under the root: a link to /dev/null (no mknod needed)."""
    p = root / path.lstrip("/")
    p.parent.mkdir(parents=True, exist_ok=True)
    p.symlink_to("/dev/null")
    return p


def denying(*names: str):
    """os.access, but refusing the files whose names are given (the tests may run as root)."""
    return lambda path, mode: Path(path).name not in names and os.access(path, mode)


BT = fleet_of("00:16:53:01:02:03")
DEVFILE = fleet_of("/dev/rfcomm0")


# ------------------------------------------------------------------------------ python rfcomm

def test_rfcomm_ok_when_the_standard_library_has_it_and_a_socket_opens(monkeypatch):
    monkeypatch.setattr(socket, "AF_BLUETOOTH", 31, raising=False)
    monkeypatch.setattr(socket, "BTPROTO_RFCOMM", 3, raising=False)
    row = bluetooth.python_rfcomm_row(BT, open_socket=lambda: None, pybluez=lambda: False)
    assert row.ok and "socket.AF_BLUETOOTH" in row.detail and "no PyBluez" in row.detail


def test_rfcomm_kernel_without_bluetooth_sockets_says_modprobe(monkeypatch):
    monkeypatch.setattr(socket, "AF_BLUETOOTH", 31, raising=False)
    monkeypatch.setattr(socket, "BTPROTO_RFCOMM", 3, raising=False)

    def refuse() -> None:
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")

    row = bluetooth.python_rfcomm_row(BT, open_socket=refuse, pybluez=lambda: False)
    assert not row.ok and "EAFNOSUPPORT" in row.detail and "modprobe" in row.fix


def test_rfcomm_missing_is_a_todo_only_for_bluetooth_addresses(monkeypatch):
    monkeypatch.delattr(socket, "AF_BLUETOOTH", raising=False)
    monkeypatch.setattr("nxtform.drive.rfcomm._pybluez", lambda: None)  # none importable
    row = bluetooth.python_rfcomm_row(BT, pybluez=lambda: False)
    assert not row.ok and "no PyBluez" in row.detail and "/usr/bin/python3 -m venv" in row.fix
    assert bluetooth.python_rfcomm_row(DEVFILE, pybluez=lambda: False).ok


# ------------------------------------------------------------------------------ adapters

def test_adapter_present_and_unblocked_is_ok(tmp_path):
    write(tmp_path, "/sys/class/bluetooth/hci0/rfkill3/soft", "0\n")
    write(tmp_path, "/sys/class/bluetooth/hci0/rfkill3/hard", "0\n")
    row = bluetooth.adapters_row(BT, System(root=tmp_path))
    assert row.ok and row.detail.startswith("hci0")


@pytest.mark.parametrize("soft, hard, fix", [("1", "0", "rfkill unblock bluetooth"),
                                             ("0", "1", "wireless switch")])
def test_blocked_adapter_says_how_to_unblock(tmp_path, soft, hard, fix):
    write(tmp_path, "/sys/class/bluetooth/hci0/rfkill0/soft", soft)
    write(tmp_path, "/sys/class/bluetooth/hci0/rfkill0/hard", hard)
    row = bluetooth.adapters_row(DEVFILE, System(root=tmp_path))
    assert not row.ok and fix in row.fix


def test_no_adapter_is_a_todo_when_a_brick_is_on_bluetooth(tmp_path):
    row = bluetooth.adapters_row(BT, System(root=tmp_path))
    assert not row.ok and "no Bluetooth adapter" in row.detail and "btusb" in row.fix
    assert bluetooth.adapters_row(fleet_of("usb"), System(root=tmp_path)).ok


# ------------------------------------------------------------------------------ rfcomm devices

def test_bound_device_file_is_ok(tmp_path):
    char_device(tmp_path, "/dev/rfcomm0")
    row = bluetooth.device_files_row(DEVFILE, System(root=tmp_path))
    assert row.ok, row


def test_missing_device_file_says_rfcomm_bind(tmp_path):
    (tmp_path / "dev").mkdir()
    row = bluetooth.device_files_row(DEVFILE, System(root=tmp_path))
    assert not row.ok and "no device file /dev/rfcomm0" in row.detail
    assert "rfcomm bind 0" in row.fix


def test_plain_file_is_not_a_device(tmp_path):
    write(tmp_path, "/dev/rfcomm0")
    row = bluetooth.device_files_row(DEVFILE, System(root=tmp_path))
    assert not row.ok and "not a character device" in row.detail


def test_device_file_without_permission_names_its_group(tmp_path):
    char_device(tmp_path, "/dev/rfcomm0")
    group = __import__("grp").getgrgid(os.stat("/dev/null").st_gid).gr_name
    row = bluetooth.device_files_row(DEVFILE, System(root=tmp_path,
                                                     access=denying("rfcomm0")))
    assert not row.ok and f"its group is {group}" in row.detail
    assert row.fix.startswith(f"sudo usermod -aG {group} $USER")


# ------------------------------------------------------------------------------ usb

def usb_device(root: Path, name: str, vendor: str, product: str, bus: int, num: int) -> Path:
    for key, value in (("idVendor", vendor), ("idProduct", product), ("busnum", str(bus)),
                       ("devnum", str(num))):
        write(root, f"/sys/bus/usb/devices/{name}/{key}", value + "\n")
    return write(root, f"/dev/bus/usb/{bus:03d}/{num:03d}")


def test_nxt_on_usb_found_and_openable(tmp_path):
    usb_device(tmp_path, "1-2", "0694", "0002", 1, 5)
    usb_device(tmp_path, "1-1", "1d6b", "0002", 1, 1)  # a hub
    row = usb.usb_row(fleet_of("usb"), System(root=tmp_path), pyusb=True)
    assert row.ok and row.detail.startswith("1 NXT(s) on USB")


def test_no_nxt_on_usb_says_plug_it_in(tmp_path):
    usb_device(tmp_path, "1-1", "1d6b", "0002", 1, 1)
    row = usb.usb_row(fleet_of("usb"), System(root=tmp_path), pyusb=True)
    assert not row.ok and "lsusb -d 0694:0002" in row.fix


def test_nxt_in_firmware_update_mode_says_flash(tmp_path):
    usb_device(tmp_path, "1-3", "03eb", "6124", 1, 7)
    row = usb.usb_row(fleet_of("usb"), System(root=tmp_path), pyusb=True)
    assert not row.ok and "firmware-update mode" in row.detail and "1.29" in row.fix


def test_nxt_node_without_permission_says_udev_rule(tmp_path):
    usb_device(tmp_path, "1-2", "0694", "0002", 2, 9)
    row = usb.usb_row(fleet_of("usb"), System(root=tmp_path, access=denying("009")),
                      pyusb=True)
    assert not row.ok and "/dev/bus/usb/002/009" in row.detail and "udev rule" in row.fix


def test_usb_brick_without_pyusb(tmp_path):
    row = usb.usb_row(fleet_of("usb"), System(root=tmp_path), pyusb=False)
    assert not row.ok and row.fix == "pip install 'nxtform[usb]'"
    assert usb.usb_row(BT, System(root=tmp_path), pyusb=False).ok  # not needed


# ------------------------------------------------------------------------------ camera devices

def test_configured_camera_device_found_with_its_name(tmp_path):
    char_device(tmp_path, "/dev/video0")
    char_device(tmp_path, "/dev/video1")
    write(tmp_path, "/sys/class/video4linux/video0/name", "HD Pro Webcam C920\n")
    row = camera.video_devices_row(DeviceSettings(index=0), "cam.yaml", System(root=tmp_path))
    assert row.ok and "/dev/video0 (HD Pro Webcam C920)" in row.detail


def test_no_camera_and_wrong_index(tmp_path):
    (tmp_path / "dev").mkdir()
    row = camera.video_devices_row(DeviceSettings(index=0), "cam.yaml", System(root=tmp_path))
    assert not row.ok and "no /dev/video*" in row.detail
    char_device(tmp_path, "/dev/video0")
    row = camera.video_devices_row(DeviceSettings(index=2), "cam.yaml", System(root=tmp_path))
    assert not row.ok and "no /dev/video2" in row.detail and "index: in cam.yaml" in row.fix


def test_camera_without_permission_names_its_group(tmp_path):
    char_device(tmp_path, "/dev/video0")
    row = camera.video_devices_row(DeviceSettings(index=0), "cam.yaml",
                                   System(root=tmp_path, access=denying("video0")))
    assert not row.ok and "no permission" in row.detail and "usermod -aG" in row.fix


# ------------------------------------------------------------------------------ scheduling

def limits(rtprio: int, nice: int):
    table = {resource.RLIMIT_RTPRIO: (rtprio, rtprio), resource.RLIMIT_NICE: (nice, nice)}
    return lambda which: table[which]


def test_scheduling_ok_for_a_user_with_limits():
    system = System(getrlimit=limits(10, 40), euid=1000, environ={})
    assert realtime.realtime_row(system, trial=lambda: True).ok
    assert realtime.nice_row(system, trial=lambda: True).ok


def test_scheduling_limits_too_low_say_limits_conf():
    system = System(getrlimit=limits(0, 0), euid=1000, environ={})
    rt, nice = realtime.realtime_row(system, lambda: True), realtime.nice_row(system, lambda: True)
    assert not rt.ok and "rtprio 10" in rt.fix and "limits.d" in rt.fix
    assert not nice.ok and "nice -20" in nice.fix and "nice 20 at best" in nice.detail


def test_scheduling_refused_despite_limits_says_container():
    system = System(getrlimit=limits(99, 40), euid=0, environ={})
    row = realtime.realtime_row(system, trial=lambda: False)
    assert not row.ok and "refused" in row.detail


def test_scheduling_turned_off_by_the_environment():
    system = System(getrlimit=limits(99, 40), euid=0, environ={"NXTFORM_NO_PRIORITY": "1"})
    row = realtime.realtime_row(system, trial=lambda: True)
    assert not row.ok and row.fix == "unset NXTFORM_NO_PRIORITY"
