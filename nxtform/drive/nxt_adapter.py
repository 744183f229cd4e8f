"""The one place that touches nxt-python's private API (docs/nxt_protocol.md).

nxt-python 3.5.1 gives every opcode a `Brick` method that builds a `Telegram` and sends it
through `Brick._cmd` (send, then read the reply, under `Brick._lock`) or `Brick._cmd_noreply`.
The driver needs three things it has no public method for:

- UPDATE_RESET_COUNT (0x21): `Opcode.DIRECT_UPDATE_RESET_COUNT` is known but has no method;
- a pipelined request: send a telegram that wants a reply and read the reply later, when the
  device's fd is readable, so that commands keep flowing meanwhile (`Brick._cmd` does both at
  once and blocks for the round trip);
- the backend socket itself: to count the telegrams written through it (the lockstep barrier)
  and to give its device a read timeout (the devfile backend's `_device`, a tty; the Bluetooth
  backend's `_sock`, an RFCOMM socket, as on `nxtform.drive.rfcomm.RfcommSock`), so that no read
  can block forever.

`LeasedBrick` does these over a `Brick` obtained the ordinary way (`nxt.locator.find`), in
nxt-python's own style, under the brick's own lock like every public method. None of the names
it uses (`Brick._cmd`, `_cmd_noreply`, `_lock`, `_sock`, `DevFileSock._device`,
`BluetoothSock._sock`) is public API, which is why `pyproject.toml` pins `nxt-python==3.5.1`:
upgrading means re-reading this module against the new source (and its tests,
tests/drive/test_nxt_adapter.py, which check the bytes on the socket). All other driver code goes
through this class or nxt-python's public API (`Brick` methods, `nxt.motor.Motor`).
"""

from __future__ import annotations

import termios
from collections.abc import Callable
from typing import Any, TypeVar

import nxt.brick
from nxt.telegram import Opcode, Telegram

W = TypeVar("W")


def reset_count_telegram(port: int, reply: bool) -> Telegram:
    """UPDATE_RESET_COUNT for one output port (0-2): zeroes TachoCount and the tacho target."""
    tgram = Telegram(Opcode.DIRECT_UPDATE_RESET_COUNT, reply_req=reply)
    tgram.add_u8(port)
    return tgram


class LeasedBrick:
    """A connected nxt-python `Brick` with the few operations its public API lacks."""

    def __init__(self, brick: nxt.brick.Brick) -> None:
        self.brick = brick  # for everything public: motors, keep_alive, battery, close

    def update_reset_count(self, port: int, reply: bool) -> None:
        """UPDATE_RESET_COUNT on an output port (0-2).

        With `reply`, wait for the answer and check its status: a firmware without the opcode
        raises `nxt.telegram.CODES[0xBE]` (a `DirectProtocolError`), as any `Brick` method would.
        """
        tgram = reset_count_telegram(port, reply)
        if reply:
            self.brick._cmd(tgram)
        else:
            self.brick._cmd_noreply(tgram)

    def send_request(self, tgram: Telegram) -> None:
        """Write a telegram that asks for a reply, under the brick's lock, without reading it:
        the reply is read later with `read_reply` (the link's pipelined heartbeat)."""
        assert tgram.reply_req
        with self.brick._lock:
            self.brick._sock.send(tgram.to_bytes())

    def read_reply(self) -> bytes:
        """One packet from the brick, under its lock (blocks up to the device's read timeout).
        The caller decodes it: `Telegram(opcode, pkt=...)` then `check_status()`."""
        with self.brick._lock:
            return self.brick._sock.recv()

    def wrap_socket(self, wrap: Callable[[Any], W]) -> W:
        """Put `wrap(socket)` in place of the brick's backend socket (a wrapper that forwards
        `send`, `recv`, `close` and the rest); returns the wrapper."""
        wrapped = wrap(self.brick._sock)
        self.brick._sock = wrapped
        return wrapped

    def set_read_timeout(self, read_timeout_s: float) -> int | None:
        """Give the socket's device a read timeout and flush stale bytes; returns its fd to
        select on, or None for a socket with neither (then only blocking calls are safe).

        A devfile tty gets VMIN 0 and VTIME (tenths of a second, 1-255); a Bluetooth socket
        gets `settimeout`. A wrapper from `wrap_socket` must forward attribute reads."""
        sock = self.brick._sock
        device = getattr(sock, "_device", None)  # nxt.backend.devfile.DevFileSock
        if device is not None:
            fd = device.fileno()
            attrs = termios.tcgetattr(fd)
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = max(1, min(255, round(read_timeout_s * 10)))
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            termios.tcflush(fd, termios.TCIOFLUSH)
            return int(fd)
        inner = getattr(sock, "_sock", None)  # BluetoothSock, nxtform.drive.rfcomm.RfcommSock
        if inner is not None and hasattr(inner, "settimeout"):
            inner.settimeout(read_timeout_s)
            return int(inner.fileno())
        return None
