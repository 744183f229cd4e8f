"""USB: pyusb or libusb missing, no brick, permissions, a busy device, a brick by name; the
brick's endpoints are the mock firmware, so nxt-python's own USB socket runs against it."""

from __future__ import annotations

import array
import errno
import sys
import types

import pytest
import usb.core

from hw_mock.brick import make_world
from hw_mock.firmware import BrickInfo, MockBrick
from nxtform.config import BrickAddress, mock_fleet
from nxtform.drive.connect import address_connector
from nxtform.drive.connect_errors import BrickConnectError
from nxtform.drive.usb_brick import LEGO_VENDOR, NXT_PRODUCT


class Endpoints:
    """The NXT's bulk endpoints, out and in, answered by the firmware (one telegram a transfer,
    no length prefix)."""

    def __init__(self, brick: MockBrick) -> None:
        self.brick = brick
        self.replies: list[bytes] = []

    def write(self, data: bytes) -> None:
        reply = self.brick.handle(bytes(data))
        if reply is not None:
            self.replies.append(reply)

    def read(self, size: int) -> array.array:
        return array.array("B", self.replies.pop(0))


class FakeNxt:
    """A pyusb device for one mock NXT; `fail` (an errno) makes its reset fail as libusb would."""

    def __init__(self, name: str = "NXT", fail: int | None = None) -> None:
        robot = mock_fleet(1).robots[0]
        self.ep = Endpoints(MockBrick(make_world([robot]), 0, info=BrickInfo(name=name)))
        self.fail = fail

    def reset(self) -> None:
        if self.fail is not None:
            raise usb.core.USBError("libusb says no", -3, self.fail)

    def set_configuration(self) -> None:
        pass

    def get_active_configuration(self) -> dict:
        return {(0, 0): (self.ep, self.ep)}


def on_usb(monkeypatch, devices: list[FakeNxt], *, libusb: bool = True) -> list[object]:
    """pyusb sees `devices` (with a system libusb, or none); returns the backends it was given."""
    backends: list[object] = []

    def find(find_all: bool = False, backend: object = None, **ids: int) -> list[FakeNxt]:
        assert find_all and ids == {"idVendor": LEGO_VENDOR, "idProduct": NXT_PRODUCT}
        backends.append(backend)
        if backend is None and not libusb:
            raise usb.core.NoBackendError("No backend available")
        return devices

    monkeypatch.setattr(usb.core, "find", find)
    monkeypatch.setitem(sys.modules, "libusb_package", None)
    return backends


def connect(name: str = ""):
    return address_connector(BrickAddress("usb", name))()


def line_of(fn) -> str:
    with pytest.raises(BrickConnectError) as info:
        fn()
    assert "\n" not in str(info.value)
    return str(info.value)


def test_a_brick_on_usb_answers_through_nxt_pythons_usb_socket(monkeypatch):
    on_usb(monkeypatch, [FakeNxt()])
    brick = connect()
    assert brick.get_battery_level() == 7800
    brick.close()


def test_pyusb_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "usb.core", None)
    assert line_of(connect) == "pyusb is not installed: pip install 'nxtform[usb]'"


def test_libusb_missing(monkeypatch):
    on_usb(monkeypatch, [FakeNxt()], libusb=False)
    assert line_of(connect) == (
        "libusb is not installed (pyusb: no backend available): pip install 'nxtform[usb]' "
        "(brings libusb-package), or sudo apt install libusb-1.0-0")


def test_the_libusb_of_libusb_package_when_the_system_has_none(monkeypatch):
    backends = on_usb(monkeypatch, [FakeNxt()], libusb=False)
    bundled = object()
    package = types.SimpleNamespace(get_libusb1_backend=lambda: bundled)
    monkeypatch.setitem(sys.modules, "libusb_package", package)
    brick = connect()
    assert backends == [None, bundled]
    assert brick.get_battery_level() == 7800
    brick.close()


def test_no_brick_on_usb(monkeypatch):
    on_usb(monkeypatch, [])
    assert line_of(connect) == ("no NXT on USB (0694:0002): plug it in and switch it on; "
                                "lsusb -d 0694:0002 should list it")


@pytest.mark.parametrize(("code", "cause", "fix"), [
    (errno.EACCES, "permission denied on the NXT's USB device (EACCES)", "udev rule"),
    (errno.EBUSY, "the NXT's USB device is busy (EBUSY)", "another program holds it"),
    (errno.ENODEV, "the NXT left the USB bus (ENODEV)", "plug it in again"),
    (errno.EIO, "USB error on the NXT ([Errno 5] libusb says no)", "replug it"),
])
def test_usb_device_errors(monkeypatch, code, cause, fix):
    on_usb(monkeypatch, [FakeNxt(fail=code)])
    line = line_of(connect)
    assert line.startswith(cause + ": ") and fix in line


def test_a_brick_by_name(monkeypatch):
    on_usb(monkeypatch, [FakeNxt("ALPHA"), FakeNxt("BETA")])
    brick = connect("BETA")
    assert brick.get_device_info()[0] == "BETA"
    brick.close()
    assert line_of(lambda: connect("GAMMA")) == (
        "no NXT named 'GAMMA' on USB (found: ALPHA, BETA): check the fleet file's usb:<name> "
        "against the brick's name")
