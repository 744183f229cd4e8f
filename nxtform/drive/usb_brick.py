"""An NXT brick on USB through nxt-python's USB socket, with a one-line error for each way it fails.

nxt-python's USB backend finds the brick with pyusb, which needs the libusb library: without it
every `find` ends as `NoBackendError: No backend available`. Here pyusb's own libusb is tried
first, then the one the `libusb-package` wheel carries (`pip install "nxtform[usb]"` brings both),
so a machine without a system libusb still works. docs/hardware.md has the udev rule that lets a
user open the device.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
from typing import Any

import nxt.brick

from nxtform.drive.connect_errors import BrickConnectError, errno_name

# As nxt.backend.usb has them; that module is imported only when pyusb is known to be there (it
# imports usb.core first thing).
LEGO_VENDOR = 0x0694
NXT_PRODUCT = 0x0002
_ID = f"{LEGO_VENDOR:04x}:{NXT_PRODUCT:04x}"
INSTALL_USB = "pip install 'nxtform[usb]'"


def _import(name: str) -> Any | None:
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


def _libusb_package_backend() -> Any | None:
    """The libusb bundled by the `libusb-package` wheel, as a pyusb backend, if installed."""
    package = _import("libusb_package")
    if package is None:
        return None
    with contextlib.suppress(Exception):
        return package.get_libusb1_backend()
    return None


def find_nxt_devices() -> list[Any]:
    """Every NXT (LEGO 0694:0002) on USB, as pyusb devices; raises BrickConnectError when
    pyusb or libusb is missing."""
    core = _import("usb.core")
    if core is None:
        raise BrickConnectError("pyusb is not installed", INSTALL_USB)
    ids = {"idVendor": LEGO_VENDOR, "idProduct": NXT_PRODUCT}
    try:
        return list(core.find(find_all=True, **ids))
    except core.NoBackendError:
        backend = _libusb_package_backend()
        if backend is None:
            raise BrickConnectError(
                "libusb is not installed (pyusb: no backend available)",
                f"{INSTALL_USB} (brings libusb-package), or sudo apt install libusb-1.0-0",
            ) from None
        return list(core.find(find_all=True, backend=backend, **ids))


def usb_error(exc: OSError) -> BrickConnectError:
    """The one line for a USB device that would not open (pyusb's USBError carries an errno)."""
    code = exc.errno
    if code in (errno.EACCES, errno.EPERM):
        return BrickConnectError(
            f"permission denied on the NXT's USB device ({errno_name(code)})",
            "install the udev rule of docs/hardware.md (LEGO 0694, NXT 0002), then replug it",
            code)
    if code == errno.EBUSY:
        return BrickConnectError(f"the NXT's USB device is busy ({errno_name(code)})",
                                 "another program holds it: close it and try again", code)
    if code in (errno.ENODEV, errno.ENOENT):
        return BrickConnectError(f"the NXT left the USB bus ({errno_name(code)})",
                                 "plug it in again and switch it on", code)
    return BrickConnectError(f"USB error on the NXT ({exc})",
                             "replug it; see docs/hardware.md", code)


def _open(dev: Any) -> nxt.brick.Brick:
    import nxt.backend.usb

    try:
        return nxt.backend.usb.USBSock(dev).connect()
    except OSError as exc:  # usb.core.USBError is an OSError
        raise usb_error(exc) from exc


def connect_usb(name: str | None = None) -> nxt.brick.Brick:
    """A `Brick` on the first NXT on USB, or the one called `name`; raises BrickConnectError."""
    devices = find_nxt_devices()
    if not devices:
        raise BrickConnectError(f"no NXT on USB ({_ID})",
                                f"plug it in and switch it on; lsusb -d {_ID} should list it")
    seen = []
    for dev in devices:
        brick = _open(dev)
        if name is None:
            return brick
        try:
            found = brick.get_device_info()[0]
        except Exception:
            brick.close()
            raise
        if found == name:
            return brick
        seen.append(found)
        brick.close()
    raise BrickConnectError(f"no NXT named {name!r} on USB (found: {', '.join(seen)})",
                            "check the fleet file's usb:<name> against the brick's name")
