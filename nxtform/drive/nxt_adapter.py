"""The one place that touches nxt-python's private API (docs/nxt_protocol.md).

nxt-python 3.5.1 gives every opcode a `Brick` method that builds a `Telegram` and sends it
through `Brick._cmd` (send, then read the reply, under `Brick._lock`) or `Brick._cmd_noreply`.
The driver needs three things it has no public method for:

- UPDATE_RESET_COUNT (0x21): `Opcode.DIRECT_UPDATE_RESET_COUNT` is known but has no method;
- a pipelined request: send a telegram that wants a reply and read the reply later, when the
  device's fd is readable, so that commands keep flowing meanwhile (`Brick._cmd` does both at
  once and blocks for the round trip);
- the backend socket itself: to count the telegrams written through it (the lockstep barrier),
  to give its device a read timeout (the devfile backend's `_device`, a tty; the Bluetooth
  backend's `_sock`, an RFCOMM socket, as on `nxtform.drive.rfcomm.RfcommSock`), so that no read
  can block forever, and to read a whole packet off a tty (`read_packet`): the devfile
  backend's `recv` reads the 2-byte length and the body once each, and a tty with a read
  timeout hands over what has come so far, so a reply split in two, or late, failed as
  "unpack requires a buffer of 2 bytes".

`LeasedBrick` does these over a `Brick` obtained the ordinary way (`nxt.locator.find`), in
nxt-python's own style, under the brick's own lock like every public method. None of the names
it uses (`Brick._cmd`, `_cmd_noreply`, `_lock`, `_sock`, `DevFileSock._device`,
`BluetoothSock._sock`) is public API, which is why `pyproject.toml` pins `nxt-python==3.5.1`:
upgrading means re-reading this module against the new source (and its tests,
tests/drive/test_nxt_adapter.py, which check the bytes on the socket). All other driver code goes
through this class or nxt-python's public API (`Brick` methods, `nxt.motor.Motor`).
"""

from __future__ import annotations

import struct
import termios
import time
from collections.abc import Callable
from typing import Any, TypeVar

import nxt.brick
from nxt.telegram import Opcode, Telegram

W = TypeVar("W")
# An empty read of a tty quicker than this is its end closing, not its read timeout (VTIME, at
# least 0.1 s, `LeasedBrick.set_read_timeout`).
CLOSED_READ_S = 0.02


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


def read_packet(sock: Any, timeout_s: float) -> bytes:
    """One packet from nxt-python's backend socket `sock`: from a devfile tty its length and
    exactly that many bytes, however the tty hands them over, within `timeout_s` of wall time
    (TimeoutError, naming the device, when they do not all come); other backends' own `recv`
    (`nxtform.drive.rfcomm.RfcommSock` already reads exactly)."""
    device = getattr(sock, "_device", None)  # nxt.backend.devfile.DevFileSock
    if device is None:
        return bytes(sock.recv())
    t_end = time.monotonic() + timeout_s
    (size,) = struct.unpack("<H", _read_exactly(device, 2, t_end))
    return _read_exactly(device, size, t_end)


def _read_exactly(device: Any, size: int, t_end: float) -> bytes:
    """`size` bytes off a tty whose reads return what came within its VTIME (maybe nothing,
    after at least a tenth of a second); an empty read at once is a line that closed."""
    data = b""
    name = getattr(device, "name", "the brick")
    while len(data) < size:
        t_read = time.monotonic()
        chunk = device.read(size - len(data))
        if chunk:
            data += chunk
        elif time.monotonic() - t_read < CLOSED_READ_S:
            raise ConnectionResetError(f"{name}: the line closed ({len(data)} of {size} "
                                       f"bytes of a reply read)")
        elif time.monotonic() >= t_end:
            raise TimeoutError(f"{name}: {len(data)} of {size} bytes of a reply came before "
                               f"the read timed out")
    return data
