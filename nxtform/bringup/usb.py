"""The USB row: NXT bricks on the bus (sysfs: LEGO vendor 0694, NXT product 0002), their device
nodes' permissions, and pyusb for the fleet's `usb` bricks (`nxtform.drive.usb_brick`).

A brick in firmware-update mode shows as 03eb:6124 (Atmel's SAM-BA boot loader) and cannot be
driven: it is named with what to do.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from nxtform.bringup.rows import Row, System, ok, todo
from nxtform.config import FleetConfig
from nxtform.drive.usb_brick import INSTALL_USB, LEGO_VENDOR, NXT_PRODUCT

USB_CHECK = "nxt on usb"
SAMBA = ("03eb", "6124")  # an NXT in firmware-update mode
UDEV_FIX = "install the udev rule of docs/hardware.md (LEGO 0694, NXT 0002), then replug it"


@dataclass(frozen=True)
class UsbDevice:
    """One device of /sys/bus/usb/devices with its ids and its node under /dev/bus/usb."""

    sysfs: str
    vendor: str
    product: str
    node: Path


def usb_devices(system: System) -> list[UsbDevice]:
    base = system.path("/sys/bus/usb/devices")
    out = []
    for dev in sorted(base.iterdir()) if base.is_dir() else []:
        vendor = system.read_text(dev / "idVendor").lower()
        if not vendor:
            continue  # an interface, not a device
        bus, num = system.read_text(dev / "busnum", "0"), system.read_text(dev / "devnum", "0")
        node = system.path(f"/dev/bus/usb/{int(bus):03d}/{int(num):03d}")
        out.append(UsbDevice(dev.name, vendor, system.read_text(dev / "idProduct").lower(),
                             node))
    return out


def pyusb_installed() -> bool:
    return importlib.util.find_spec("usb") is not None


def usb_row(fleet: FleetConfig, system: System, pyusb: bool | None = None) -> Row:
    """NXTs on USB against the fleet's `usb` bricks: enough of them, each node openable."""
    wanted = [r.name for r in fleet.robots if r.brick.kind == "usb"]
    devices = usb_devices(system)
    ids = (f"{LEGO_VENDOR:04x}", f"{NXT_PRODUCT:04x}")
    nxts = [d for d in devices if (d.vendor, d.product) == ids]
    samba = [d for d in devices if (d.vendor, d.product) == SAMBA]
    found = f"{len(nxts)} NXT(s) on USB ({ids[0]}:{ids[1]})"
    if not wanted:
        return ok(USB_CHECK, f"{found}; not needed: no brick of {fleet.source} is on USB")
    need = f"{len(wanted)} usb brick(s) in {fleet.source}"
    if not (pyusb_installed() if pyusb is None else pyusb):
        return todo(USB_CHECK, f"pyusb is not installed ({need})", INSTALL_USB)
    denied = [d for d in nxts if not system.can_read_write(d.node)]
    if denied:
        return todo(USB_CHECK, f"no permission to open {system.shown(denied[0].node)} "
                    f"(the NXT at {denied[0].sysfs})", UDEV_FIX)
    if len(nxts) < len(wanted):
        if samba:
            return todo(USB_CHECK, f"{found}, and one in firmware-update mode "
                        f"({SAMBA[0]}:{SAMBA[1]}) ({need})",
                        "flash LEGO firmware 1.29 onto it (LEGO MINDSTORMS NXT software: "
                        "Tools, Update NXT Firmware), then switch it on again")
        return todo(USB_CHECK, f"{found} ({need})",
                    f"plug it in and switch it on; lsusb -d {ids[0]}:{ids[1]} should list it")
    return ok(USB_CHECK, f"{found}, each openable ({need})")
