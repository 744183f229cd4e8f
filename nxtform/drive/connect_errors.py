"""Why a brick could not be reached, as one line naming the cause and the fix.

A failed connect in nxt-python ends as `BrickNotFoundError: no brick found` or
`NoBackendError: No backend available`, whatever the cause. The connectors of
`nxtform.drive.connect` raise `BrickConnectError` instead, built here from the OS error. The errno
values are those Linux's Bluetooth stack (BlueZ, in the kernel) gives an RFCOMM connect: its
`bt_to_errno` maps the HCI status of a failed connection to an errno, and a connect with no
adapter up fails with EHOSTUNREACH (no route). docs/hardware.md has the table.
"""

from __future__ import annotations

import contextlib
import errno
import grp
import os
import re

import nxt.locator

PAIR_STEPS = ("bluetoothctl, then: power on, agent on, default-agent, scan on, pair {addr} "
              "(PIN 1234 on the computer and on the brick), trust {addr}, quit")
BIND_STEP = "sudo rfcomm bind 0 {addr}"  # lasts until the next reboot
EXAMPLE_ADDR = "00:16:53:xx:xx:xx"


class BrickConnectError(nxt.locator.BrickNotFoundError):
    """A brick that cannot be reached: `cause` and `fix`, shown as one line `cause: fix`.

    A `BrickNotFoundError`, so that code written against `nxt.locator.find` still catches it."""

    def __init__(self, cause: str, fix: str, code: int | None = None) -> None:
        super().__init__(f"{cause}: {fix}")
        self.cause = cause
        self.fix = fix
        self.errno = code


def errno_name(code: int) -> str:
    """`EHOSTDOWN` for 112 (on Linux), `errno 999` for a number the system has no name for."""
    return errno.errorcode.get(code, f"errno {code}")


def error_code(exc: BaseException) -> int | None:
    """The errno of an OS error, or of PyBluez's BluetoothError (an int `errno`, or, from old
    PyBluez versions, a message such as "(112, 'Host is down')")."""
    code = getattr(exc, "errno", None)
    if isinstance(code, int):
        return code
    if exc.args and isinstance(exc.args[0], int):
        return exc.args[0]
    match = re.match(r"\(?\s*(\d+)\s*,", str(exc))
    return int(match.group(1)) if match else None


# errno -> (cause, fix); `{addr}` is the brick's Bluetooth address, `{name}` the errno's name.
_BLUETOOTH: dict[int, tuple[str, str]] = {}


def _bt(codes: tuple[int, ...], cause: str, fix: str) -> None:
    for code in codes:
        _BLUETOOTH[code] = (cause, fix)


_bt((errno.EHOSTUNREACH, errno.ENODEV, errno.EADDRNOTAVAIL, errno.ENETDOWN),
    "no Bluetooth adapter is up ({name})",
    "plug one in and power it on: bluetoothctl power on (and rfkill unblock bluetooth)")
_bt((errno.EHOSTDOWN, errno.ETIMEDOUT),
    "brick off or out of range ({name}: it did not answer)",
    "switch it on with Bluetooth on (its Bluetooth menu, On/Off) and bring it within a few metres")
_bt((errno.EACCES, errno.EPERM, errno.EBADE),
    "brick not paired with this computer ({name}: authentication failed)",
    "pair it once: " + PAIR_STEPS)
_bt((errno.ECONNREFUSED, errno.ECONNRESET, errno.ECONNABORTED),
    "the brick refused the connection ({name}): not paired with this computer, or connected "
    "to another",
    "end the other connection, or pair it: " + PAIR_STEPS)
_bt((errno.EBUSY, errno.EALREADY, errno.EINPROGRESS),
    "the Bluetooth adapter is busy ({name}: another connection to the brick is being made)",
    "close other programs that use the brick and try again")


def bluetooth_error(exc: BaseException, addr: str) -> BrickConnectError:
    """The one line for a failed RFCOMM socket or connect to `addr`."""
    code = error_code(exc)
    if code is None and "timed out" in str(exc):
        code = errno.ETIMEDOUT  # PyBluez's socket timeout carries no errno
    if code in _BLUETOOTH:
        cause, fix = _BLUETOOTH[code]
        return BrickConnectError(cause.format(name=errno_name(code)), fix.format(addr=addr), code)
    return BrickConnectError(f"Bluetooth connect to {addr} failed ({exc})",
                             "see docs/hardware.md for the usual causes", code)


def socket_error(exc: OSError) -> BrickConnectError:
    """The one line for an RFCOMM socket this system would not create (before any connect)."""
    code = exc.errno
    if code in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT, errno.ESOCKTNOSUPPORT):
        return BrickConnectError(
            f"this system's kernel has no Bluetooth sockets ({errno_name(code)})",
            "load them (sudo modprobe bluetooth rfcomm), or run on the machine itself, not in a "
            "container", code)
    if code in (errno.EACCES, errno.EPERM):
        return BrickConnectError(
            f"not allowed to open a Bluetooth socket ({errno_name(code)})",
            "a sandbox (snap, flatpak, container) blocks them: run nxtform outside it", code)
    return BrickConnectError(f"cannot open a Bluetooth socket ({exc})",
                             "see docs/hardware.md for the usual causes", code)


def no_answer(timeout_s: float) -> BrickConnectError:
    """The connect's deadline passed with no answer from the brick."""
    return BrickConnectError(f"brick off or out of range (no answer within {timeout_s:g} s)",
                             _BLUETOOTH[errno.EHOSTDOWN][1], errno.ETIMEDOUT)


def no_bluetooth_support(addr: str) -> BrickConnectError:
    """This Python has no RFCOMM sockets and PyBluez is not importable."""
    return BrickConnectError(
        "this Python has no Bluetooth sockets (socket.AF_BLUETOOTH; pyenv and conda builds lack "
        "it) and no PyBluez",
        "make the venv from the system Python (/usr/bin/python3 -m venv .venv), or bind a device "
        "file (" + BIND_STEP.format(addr=addr) + ") and set brick: /dev/rfcomm0, or "
        "install Debian's python3-bluez and make the venv with --system-site-packages")


def _group_of(path: str) -> str:
    with contextlib.suppress(OSError, KeyError):
        return grp.getgrgid(os.stat(path).st_gid).gr_name
    return "dialout"


def devfile_error(exc: OSError, path: str) -> BrickConnectError:
    """The one line for a device file (`/dev/rfcommN`) that would not open. Opening a bound
    rfcomm device makes the Bluetooth connection, so its errors are Bluetooth's too."""
    code = exc.errno
    if code == errno.ENOENT:
        return BrickConnectError(f"no device file {path} ({errno_name(code)})",
                                 "bind it to the brick (again after each reboot): "
                                 + BIND_STEP.format(addr=EXAMPLE_ADDR),
                                 code)
    if code in (errno.EACCES, errno.EPERM) and not os.access(path, os.R_OK | os.W_OK):
        group = _group_of(path)
        return BrickConnectError(
            f"permission denied on {path} ({errno_name(code)}; its group is {group})",
            f"sudo usermod -aG {group} $USER, then log out and in again", code)
    if code == errno.ENODEV:
        return BrickConnectError(f"{path} is not bound to a brick ({errno_name(code)})",
                                 BIND_STEP.format(addr=EXAMPLE_ADDR), code)
    if code is not None and code in _BLUETOOTH:
        return bluetooth_error(exc, EXAMPLE_ADDR)
    return BrickConnectError(f"cannot open {path} ({exc})",
                             "name the brick's rfcomm device (e.g. /dev/rfcomm0); see "
                             "docs/hardware.md", code)
