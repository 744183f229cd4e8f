"""Bluetooth rows: Python's RFCOMM sockets (or PyBluez), the adapters, the rfcomm device files.

Python RFCOMM support is decided by the connector's own `channel_opener` (standard library
first, then PyBluez); a trial socket shows whether the kernel has Bluetooth sockets at all. The
adapters are /sys/class/bluetooth/hci* with their rfkill switches; a fleet's device files
(/dev/rfcommN) must exist, be character devices and be readable and writable by this user.
"""

from __future__ import annotations

import contextlib
import grp
import importlib.util
import socket
import stat
from collections.abc import Callable
from pathlib import Path

from nxtform.bringup.rows import Row, System, ok, todo
from nxtform.config import FleetConfig
from nxtform.drive.connect_errors import BIND_STEP, EXAMPLE_ADDR, BrickConnectError, socket_error
from nxtform.drive.rfcomm import channel_opener, open_stdlib_channel

RFCOMM_CHECK = "python rfcomm"
ADAPTER_CHECK = "bluetooth adapters"
DEVFILE_CHECK = "rfcomm devices"


def bluetooth_addresses(fleet: FleetConfig) -> list[str]:
    return [r.brick.address for r in fleet.robots if r.brick.kind == "bluetooth"]


def device_files(fleet: FleetConfig) -> list[str]:
    return [r.brick.address for r in fleet.robots if r.brick.kind == "devfile"]


def open_rfcomm_socket() -> None:
    """Create (and close) one RFCOMM socket: OSError when the kernel or a sandbox refuses."""
    sock = socket.socket(socket.AF_BLUETOOTH, socket.SOCK_STREAM, socket.BTPROTO_RFCOMM)
    sock.close()


def pybluez_installed() -> bool:
    return importlib.util.find_spec("bluetooth") is not None


def python_rfcomm_row(fleet: FleetConfig, open_socket: Callable[[], None] = open_rfcomm_socket,
                      pybluez: Callable[[], bool] = pybluez_installed) -> Row:
    """RFCOMM from this Python as the connector would open it; needed only for Bluetooth
    addresses (a device file or USB needs none)."""
    addrs = bluetooth_addresses(fleet)
    needed = f"{len(addrs)} Bluetooth address(es) in {fleet.source}"
    not_needed = f"not needed: no brick of {fleet.source} has a Bluetooth address"
    bluez = "PyBluez installed" if pybluez() else "no PyBluez"
    try:
        opener = channel_opener(addrs[0] if addrs else EXAMPLE_ADDR)
    except BrickConnectError as exc:
        if not addrs:
            return ok(RFCOMM_CHECK, f"no socket.AF_BLUETOOTH, {bluez} ({not_needed})")
        return todo(RFCOMM_CHECK, f"{exc.cause} ({needed})", exc.fix)
    if opener is not open_stdlib_channel:
        return ok(RFCOMM_CHECK, f"PyBluez (this Python has no socket.AF_BLUETOOTH); "
                  f"{needed if addrs else not_needed}")
    try:
        open_socket()
    except OSError as exc:
        err = socket_error(exc)
        if not addrs:
            return ok(RFCOMM_CHECK, f"{err.cause}; {not_needed}")
        return todo(RFCOMM_CHECK, f"{err.cause} ({needed})", err.fix)
    return ok(RFCOMM_CHECK, f"socket.AF_BLUETOOTH and BTPROTO_RFCOMM, a socket opens; {bluez}; "
              + (needed if addrs else not_needed))


def _adapters(system: System) -> dict[str, str]:
    """hci name -> "" when usable, else how rfkill blocks it ("soft", "hard")."""
    out: dict[str, str] = {}
    base = system.path("/sys/class/bluetooth")
    for hci in sorted(base.glob("hci*")) if base.is_dir() else []:
        blocked = ""
        for kill in sorted(hci.glob("rfkill*")):
            if system.read_text(kill / "hard") == "1":
                blocked = "hard"
            elif system.read_text(kill / "soft") == "1" and not blocked:
                blocked = "soft"
        out[hci.name] = blocked
    return out


def adapters_row(fleet: FleetConfig, system: System) -> Row:
    """A Bluetooth adapter not blocked by rfkill, when a brick is reached over Bluetooth (an
    address, or a device file: opening /dev/rfcommN makes the Bluetooth connection)."""
    needed = bool(bluetooth_addresses(fleet) or device_files(fleet))
    found = _adapters(system)
    usable = [name for name, how in found.items() if not how]
    if usable:
        return ok(ADAPTER_CHECK, f"{', '.join(usable)} (rfkill: not blocked)")
    why = f"for the Bluetooth bricks of {fleet.source}"
    if not needed:
        shown = ", ".join(f"{n} ({h}-blocked)" for n, h in found.items()) or "none"
        return ok(ADAPTER_CHECK, f"{shown}; not needed: no brick of {fleet.source} is on "
                  "Bluetooth")
    if not found:
        return todo(ADAPTER_CHECK, f"no Bluetooth adapter (no /sys/class/bluetooth/hci*) {why}",
                    "plug one in (a USB dongle: lsusb lists it) and load its driver: "
                    "sudo modprobe btusb")
    if any(how == "soft" for how in found.values()):
        name = next(n for n, h in found.items() if h == "soft")
        return todo(ADAPTER_CHECK, f"{name} is blocked by rfkill (soft) {why}",
                    "rfkill unblock bluetooth, then bluetoothctl power on")
    name = next(iter(found))
    return todo(ADAPTER_CHECK, f"{name} is blocked by a hardware switch (rfkill hard) {why}",
                "turn the computer's wireless switch or key on")


def _group_of(p: Path) -> str:
    with contextlib.suppress(OSError, KeyError):
        return grp.getgrgid(p.stat().st_gid).gr_name
    return "dialout"


def device_problem(path: str, system: System) -> tuple[str, str] | None:
    """(what is wrong, what to do) with one device file of the fleet, or None."""
    p = system.path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        return (f"no device file {path}",
                "bind it to the brick (again after each reboot): "
                + BIND_STEP.format(addr=EXAMPLE_ADDR))
    except OSError as exc:
        return f"cannot look at {path} ({exc.strerror})", "see docs/hardware.md"
    if not stat.S_ISCHR(mode):
        return (f"{path} is not a character device",
                "name the brick's rfcomm device in the fleet file, e.g. /dev/rfcomm0")
    if not system.can_read_write(p):
        group = _group_of(p)
        return (f"no permission to read and write {path} (its group is {group})",
                f"sudo usermod -aG {group} $USER, then log out and in again")
    return None


def device_files_row(fleet: FleetConfig, system: System) -> Row:
    """Each device file the fleet names; the /dev/rfcomm* found, for the record."""
    dev = system.path("/dev")
    present = sorted(system.shown(p) for p in dev.glob("rfcomm*")) if dev.is_dir() else []
    wanted = device_files(fleet)
    seen = ", ".join(present) or "none"
    if not wanted:
        return ok(DEVFILE_CHECK, f"found: {seen}; not needed: no brick of {fleet.source} is a "
                  "device file")
    for path in wanted:
        problem = device_problem(path, system)
        if problem is not None:
            return todo(DEVFILE_CHECK, f"{problem[0]} (found: {seen})", problem[1])
    return ok(DEVFILE_CHECK, f"{', '.join(wanted)}: character devices, readable and writable")
