"""How to reach a brick, for each kind of address a fleet file gives, with one-line errors.

A Bluetooth address goes to `nxtform.drive.rfcomm` (the standard library's RFCOMM socket, or
PyBluez), `usb` to `nxtform.drive.usb_brick`, a device file (`/dev/rfcommN`, a mock brick's pty)
to nxt-python's devfile socket. Each connector returns a connected nxt-python `Brick` or raises
`BrickConnectError`, whose text is the cause and the fix in one line (`nxtform bricks` shows it).
"""

from __future__ import annotations

import contextlib
import os
import termios
import tty
from collections.abc import Callable

import nxt.backend.devfile
import nxt.brick

from nxtform.config import BrickAddress
from nxtform.drive.connect_errors import BrickConnectError, devfile_error
from nxtform.drive.nxt_adapter import read_packet
from nxtform.drive.rfcomm import DEFAULT_CONNECT_TIMEOUT_S, connect_bluetooth
from nxtform.drive.usb_brick import connect_usb

__all__ = ["DEFAULT_CONNECT_TIMEOUT_S", "BrickConnectError", "address_connector",
           "connect_devfile"]


class NoCttyDevFileSock(nxt.backend.devfile.DevFileSock):
    """nxt-python's devfile socket, its device opened with O_NOCTTY. Without it a session
    leader with no terminal (an agent `fly --agents` starts, a systemd service) takes the
    first brick's tty as its controlling terminal, and is sent SIGHUP, which ends it, when that
    link hangs up: an rfcomm link dropping, a lost mock brick's pty closing."""

    # A reply's bytes all come within this of asking for it (the probes' and the
    # calibration's replies; the links read through `nxt_link.CountingSock` with their own).
    reply_timeout_s = 2.0

    def connect(self) -> nxt.brick.Brick:
        fd = os.open(self._filename, os.O_RDWR | os.O_NOCTTY)
        self._device = os.fdopen(fd, "r+b", buffering=0)
        tty.setraw(self._device)  # as nxt-python's own: unbuffered, raw
        return nxt.brick.Brick(self)

    def recv(self) -> bytes:
        """One packet, whole (`nxt_adapter.read_packet`): nxt-python's own recv takes what
        one read returns, and a raw tty hands over what has come, so on a loaded machine a
        reply's 2-byte length came as 1 byte (struct.error in `nxtform doctor`'s probe)."""
        return read_packet(self, self.reply_timeout_s)


def connect_devfile(path: str) -> nxt.brick.Brick:
    """A `Brick` on the device file `path`, opened as nxt-python's devfile backend opens it
    (unbuffered, raw) but never as this process's controlling terminal, and with the open's
    own error instead of `BrickNotFoundError`."""
    sock = NoCttyDevFileSock(path)
    try:
        return sock.connect()
    except OSError as exc:
        raise devfile_error(exc, path) from exc
    except termios.error as exc:  # tty.setraw on something that is not a terminal
        with contextlib.suppress(Exception):
            sock.close()  # the file did open
        raise BrickConnectError(f"{path} is not a serial device ({exc.args[-1]})",
                                "name the brick's rfcomm device, e.g. /dev/rfcomm0") from exc


def address_connector(addr: BrickAddress, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S
                      ) -> Callable[[], nxt.brick.Brick]:
    """The connector for a bluetooth, devfile or usb address; `timeout_s` bounds a Bluetooth
    connect (a brick that is off answers nothing). A mock address has no device: ValueError."""
    if addr.kind == "bluetooth":
        return lambda: connect_bluetooth(addr.address, timeout_s)
    if addr.kind == "devfile":
        return lambda: connect_devfile(addr.address)
    if addr.kind == "usb":
        name = addr.address or None
        return lambda: connect_usb(name)
    raise ValueError(f"no connector for a {addr.kind!r} brick address")
