"""Bluetooth to an NXT brick without PyBluez: its RFCOMM channel 1 over the standard library.

nxt-python's bluetooth backend needs PyBluez, which no longer installs on current Python. Linux's
CPython has RFCOMM sockets of its own (`socket.AF_BLUETOOTH`, `BTPROTO_RFCOMM`) where it was built
with the BlueZ headers (Debian's /usr/bin/python3 is; pyenv and conda builds often are not).
`connect_bluetooth` opens the channel with whichever this Python has: the standard library's
socket first, then PyBluez if importable; with neither it says so and how to get one.

`RfcommSock` gives nxt-python's `Brick` what its `BluetoothSock` gives: the same framing (a 2-byte
little-endian length before each telegram, both ways), `bsize` and `type`, and the connected
socket as `_sock`, where `nxtform.drive.nxt_adapter.LeasedBrick.set_read_timeout` looks for
`settimeout` and `fileno`.
"""

from __future__ import annotations

import importlib
import socket
import struct
from collections.abc import Callable
from typing import Any, Protocol

import nxt.brick

from nxtform.drive.connect_errors import (
    BrickConnectError,
    bluetooth_error,
    no_answer,
    no_bluetooth_support,
    socket_error,
)

RFCOMM_CHANNEL = 1  # the NXT's serial port profile (nxt-python's bluetooth backend: PORT)
# Below NxtLink's default connect deadline (5 s), so that the socket's own timeout, with its
# clearer message, ends a connect to a brick that is off before the link gives up on it.
DEFAULT_CONNECT_TIMEOUT_S = 4.0


class StreamSocket(Protocol):
    """What `RfcommSock` needs of a connected socket (the standard library's or PyBluez's)."""

    def sendall(self, data: bytes, /) -> Any: ...
    def recv(self, size: int, /) -> bytes: ...
    def settimeout(self, value: float | None, /) -> None: ...
    def fileno(self) -> int: ...
    def close(self) -> None: ...


# (address, channel, timeout_s) -> a connected socket; raises BrickConnectError
ChannelOpener = Callable[[str, int, float], StreamSocket]


class RfcommSock:
    """A connected RFCOMM channel to one brick, in nxt-python's backend socket style."""

    bsize = 118  # block size, as nxt-python's BluetoothSock
    type = "bluetooth"  # connection type, used by nxt-python to evaluate latency

    def __init__(self, host: str, open_channel: ChannelOpener,
                 timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> None:
        self._host = host
        self._open_channel = open_channel
        self._timeout_s = timeout_s
        self._sock: StreamSocket | None = None

    def __str__(self) -> str:
        return f"RFCOMM ({self._host})"

    def connect(self) -> nxt.brick.Brick:
        """Open the channel (within the timeout) and return a `Brick` on it."""
        self._sock = self._open_channel(self._host, RFCOMM_CHANNEL, self._timeout_s)
        return nxt.brick.Brick(self)

    def close(self) -> None:
        """Close the channel; closing twice is harmless."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def send(self, data: bytes) -> None:
        """Write one telegram with its length prefix (all of it, unlike a bare `send`)."""
        self._connected().sendall(struct.pack("<H", len(data)) + data)

    def recv(self) -> bytes:
        """Read one telegram: its 2-byte length, then exactly that many bytes. A stream socket
        may hand them over in pieces; a read timeout raises TimeoutError, the brick closing the
        channel ConnectionResetError (both link errors to `nxtform.drive.nxt_link`)."""
        (size,) = struct.unpack("<H", self._read_exactly(2))
        return self._read_exactly(size)

    def _connected(self) -> StreamSocket:
        if self._sock is None:
            raise ConnectionResetError(f"{self} is closed")
        return self._sock

    def _read_exactly(self, size: int) -> bytes:
        sock = self._connected()
        data = b""
        while len(data) < size:
            chunk = sock.recv(size - len(data))
            if not chunk:
                raise ConnectionResetError(f"{self}: the brick closed the channel")
            data += chunk
        return data


def open_stdlib_channel(host: str, channel: int, timeout_s: float) -> StreamSocket:
    """RFCOMM with the standard library's socket (this Python must have AF_BLUETOOTH)."""
    try:
        sock = socket.socket(socket.AF_BLUETOOTH, socket.SOCK_STREAM, socket.BTPROTO_RFCOMM)
    except OSError as exc:
        raise socket_error(exc) from exc
    return _connect(sock, host, channel, timeout_s, (OSError,))


def pybluez_opener(bluetooth: Any) -> ChannelOpener:
    """RFCOMM with PyBluez (`bluetooth`, the imported module), as nxt-python's backend does."""

    def open_channel(host: str, channel: int, timeout_s: float) -> StreamSocket:
        try:
            sock = bluetooth.BluetoothSocket(bluetooth.RFCOMM)
        except OSError as exc:
            raise socket_error(exc) from exc
        return _connect(sock, host, channel, timeout_s, (OSError, bluetooth.BluetoothError))

    return open_channel


def _connect(sock: Any, host: str, channel: int, timeout_s: float,
             errors: tuple[type[BaseException], ...]) -> StreamSocket:
    """Connect `sock` within `timeout_s`, then leave it blocking (the link sets its own read
    timeout); any failure closes it and becomes a BrickConnectError."""
    try:
        sock.settimeout(timeout_s)
        sock.connect((host, channel))
        sock.settimeout(None)
    except BaseException as exc:
        sock.close()
        if isinstance(exc, TimeoutError) and exc.errno is None:  # the socket's timeout, not
            raise no_answer(timeout_s) from exc  # the kernel's ETIMEDOUT (also a TimeoutError)
        if isinstance(exc, errors):
            raise bluetooth_error(exc, host) from exc
        raise
    return sock


def _pybluez() -> Any | None:
    """PyBluez's `bluetooth` module if it imports here (it may fail on import in odd ways)."""
    try:
        module = importlib.import_module("bluetooth")
    except Exception:
        return None
    return module if hasattr(module, "BluetoothSocket") else None


def channel_opener(host: str) -> ChannelOpener:
    """How this Python opens RFCOMM: the standard library, else PyBluez, else the one line
    that says neither is here and what to do (with `host` in the commands it shows)."""
    if hasattr(socket, "AF_BLUETOOTH") and hasattr(socket, "BTPROTO_RFCOMM"):
        return open_stdlib_channel
    bluetooth = _pybluez()
    if bluetooth is not None:
        return pybluez_opener(bluetooth)
    raise no_bluetooth_support(host)


def connect_bluetooth(host: str, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> nxt.brick.Brick:
    """A `Brick` on the brick at Bluetooth address `host`; raises BrickConnectError."""
    return RfcommSock(host, channel_opener(host), timeout_s).connect()


__all__ = ["DEFAULT_CONNECT_TIMEOUT_S", "RFCOMM_CHANNEL", "BrickConnectError", "RfcommSock",
           "channel_opener", "connect_bluetooth", "open_stdlib_channel", "pybluez_opener"]
