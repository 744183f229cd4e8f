"""The RFCOMM connector against the mock brick's firmware on a socket pair: the bytes nxt-python's
Brick writes through `RfcommSock`, the replies it reads, and a whole NxtLink on it.

The socket pair stands in for the Bluetooth channel: the test's `socket` module gives
`socket(AF_BLUETOOTH, SOCK_STREAM, BTPROTO_RFCOMM)` a connect that hands over one end of a pair,
and the other end is served by `hw_mock.firmware.MockBrick` with the framing `hw_mock.brick`
uses on a pty (2-byte little-endian length, one write per framed reply).
"""

from __future__ import annotations

import dataclasses
import errno
import select
import socket
import struct
import sys
import threading
import types
from collections.abc import Iterator

import nxt.motor
import pytest
from support import wait_for

from hw_mock.brick import make_world
from hw_mock.firmware import BrickInfo, MockBrick
from nxtform.config import BrickAddress, RobotConfig, mock_fleet
from nxtform.drive import rfcomm
from nxtform.drive.connect_errors import BrickConnectError
from nxtform.drive.nxt_adapter import LeasedBrick
from nxtform.drive.nxt_link import NxtLink, default_connector

ADDR = "00:16:53:00:00:01"
AF_BLUETOOTH, BTPROTO_RFCOMM = 31, 3  # Linux's values


class SocketFirmware:
    """The mock brick's firmware serving one end of a socket pair, as MockBrickServer serves a
    pty (without its Bluetooth timing): every byte read is kept in `wire`."""

    def __init__(self, sock: socket.socket, brick: MockBrick) -> None:
        self.sock, self.brick = sock, brick
        self.wire = bytearray()
        self.frames: list[bytes] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.02)[0]:
                continue
            data = self.sock.recv(4096)
            if not data:
                return
            with self._lock:
                self.wire += data
            buf += data
            while len(buf) >= 2 and len(buf) >= 2 + struct.unpack_from("<H", buf)[0]:
                size = struct.unpack_from("<H", buf)[0]
                frame = bytes(buf[2:2 + size])
                del buf[:2 + size]
                with self._lock:
                    self.frames.append(frame)
                reply = self.brick.handle(frame)
                if reply is not None:
                    self.sock.sendall(struct.pack("<H", len(reply)) + reply)

    def received(self) -> tuple[bytes, list[bytes]]:
        with self._lock:
            return bytes(self.wire), list(self.frames)

    def hang_up(self) -> None:
        """The brick goes away: its end of the channel closes."""
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class Radio:
    """This test's Bluetooth: what the connector asked for, and the firmware at each channel."""

    def __init__(self, brick: MockBrick) -> None:
        self.brick = brick
        self.created: list[tuple[int, int, int]] = []
        self.connected: list[tuple[str, int]] = []
        self.timeouts: list[float | None] = []
        self.firmwares: list[SocketFirmware] = []

    def socket(self, family: int, kind: int, proto: int) -> PairedRfcomm:
        self.created.append((family, kind, proto))
        return PairedRfcomm(self)

    def module(self) -> types.SimpleNamespace:
        """A `socket` module with RFCOMM, as Debian's Python has, whose sockets reach the mock."""
        return types.SimpleNamespace(AF_BLUETOOTH=AF_BLUETOOTH, BTPROTO_RFCOMM=BTPROTO_RFCOMM,
                                     SOCK_STREAM=socket.SOCK_STREAM, socket=self.socket)

    def close(self) -> None:
        for fw in self.firmwares:
            fw.hang_up()


class PairedRfcomm:
    """An RFCOMM socket of the test: `connect` opens a socket pair with the firmware at the far
    end; everything else is the near end's own method."""

    def __init__(self, radio: Radio) -> None:
        self._radio = radio
        self._end: socket.socket | None = None
        self._timeout: float | None = None

    def settimeout(self, value: float | None) -> None:
        self._radio.timeouts.append(value)
        self._timeout = value
        if self._end is not None:
            self._end.settimeout(value)

    def connect(self, address: tuple[str, int]) -> None:
        self._radio.connected.append(address)
        near, far = socket.socketpair()
        near.settimeout(self._timeout)
        self._end = near
        self._radio.firmwares.append(SocketFirmware(far, self._radio.brick))

    def close(self) -> None:
        if self._end is not None:
            self._end.close()

    def __getattr__(self, name: str) -> object:
        assert self._end is not None, f"{name} before connect"
        return getattr(self._end, name)


@pytest.fixture
def robot() -> RobotConfig:
    return dataclasses.replace(mock_fleet(1).robots[0], brick=BrickAddress("bluetooth", ADDR))


@pytest.fixture
def radio(robot: RobotConfig, monkeypatch: pytest.MonkeyPatch) -> Iterator[Radio]:
    world = make_world([robot])
    r = Radio(MockBrick(world, 0, info=BrickInfo(bt_address=ADDR)))
    monkeypatch.setattr(rfcomm, "socket", r.module())
    yield r
    r.close()


def test_nxt_python_brick_over_the_stdlib_rfcomm_socket_byte_exact(robot, radio):
    brick = default_connector(robot)()
    try:
        assert radio.created == [(AF_BLUETOOTH, socket.SOCK_STREAM, BTPROTO_RFCOMM)]
        assert radio.connected == [(ADDR, 1)]  # the NXT's serial port: channel 1
        assert radio.timeouts == [rfcomm.DEFAULT_CONNECT_TIMEOUT_S, None]  # bounded connect
        assert brick.get_battery_level() == 7800
        assert brick.keep_alive() == 10 * 60_000
        fw = radio.firmwares[0]
        assert fw.received()[0] == bytes.fromhex("0200 000b" "0200 000d")
        motor = nxt.motor.Motor(brick, nxt.motor.Port.B)  # GETOUTPUTSTATE, with its reply
        motor.run(40)
        # port B, power 40, mode ON, regulation SPEED (as nxt-python sends it), RUNNING, no limit
        set_b40 = bytes.fromhex("8004 01 28 01 01 00 20 00000000")
        assert wait_for(lambda: set_b40 in fw.received()[1]), fw.received()[1]
        assert fw.received()[1][-2:] == [bytes.fromhex("0006 01"), set_b40]
        assert fw.brick.ports[1].power == 40 and fw.brick.ports[1].running
    finally:
        brick.close()


def test_the_adapter_sees_the_socket_read_timeout_and_fd(robot, radio):
    brick = default_connector(robot)()
    try:
        fd = LeasedBrick(brick).set_read_timeout(0.05)
        assert fd == brick._sock._sock.fileno()
        assert radio.timeouts[-1] == 0.05
        with pytest.raises(TimeoutError):  # no request: nothing comes, the read gives up
            brick._sock.recv()
    finally:
        brick.close()


def test_a_link_on_rfcomm_pipelines_heartbeats_and_reconnects_when_the_brick_hangs_up(
        robot, radio):
    with NxtLink(robot, heartbeat_s=0.05) as link:
        assert wait_for(lambda: link.up), link.stats()
        st = link.stats()
        assert st["lease_supported"] is True and st["battery_mv"] == 7800
        # heartbeats read when select says the socket's fd is readable
        assert wait_for(lambda: link.stats()["rtt_ms"]["n"] >= 3), link.stats()
        link.command(50, 50)
        fw = radio.firmwares[0]
        assert wait_for(lambda: any(f[1] == 0x04 and f[3] == 50 for f in fw.received()[1]))
        fw.hang_up()
        assert wait_for(lambda: link.stats()["errors"] >= 1), link.stats()
        assert "closed the channel" in link.stats()["last_error"]
        assert wait_for(lambda: link.up and link.stats()["reconnects"] == 1), link.stats()
        assert radio.connected == [(ADDR, 1), (ADDR, 1)]


class Trickle:
    """A connected socket that hands over one byte per recv, as a stream socket may."""

    def __init__(self, data: bytes) -> None:
        self.data = bytearray(data)
        self.sent = bytearray()

    def recv(self, size: int) -> bytes:
        assert size > 0
        chunk = bytes(self.data[:1])
        del self.data[:1]
        return chunk

    def sendall(self, data: bytes) -> None:
        self.sent += data

    def close(self) -> None:
        pass


def test_recv_reads_a_telegram_that_comes_in_pieces_and_send_frames_it():
    inner = Trickle(bytes.fromhex("0500 020b00 781e") + b"\x03\x00")
    sock = rfcomm.RfcommSock(ADDR, lambda host, channel, timeout: inner)
    brick = sock.connect()
    assert brick.get_battery_level() == 7800
    assert inner.sent == bytes.fromhex("0200 000b")
    with pytest.raises(ConnectionResetError, match="closed the channel"):
        sock.recv()  # a length, then the brick hangs up
    sock.close()
    sock.close()


def test_no_af_bluetooth_and_no_pybluez_is_one_line_with_the_ways_out(robot, monkeypatch):
    monkeypatch.delattr(socket, "AF_BLUETOOTH", raising=False)
    monkeypatch.setitem(sys.modules, "bluetooth", None)  # import bluetooth: ImportError
    connect = default_connector(robot)
    with pytest.raises(BrickConnectError) as info:
        connect()
    line = str(info.value)
    assert "\n" not in line
    assert line.startswith("this Python has no Bluetooth sockets (socket.AF_BLUETOOTH")
    for way_out in ("/usr/bin/python3 -m venv", "sudo rfcomm bind 0", "brick: /dev/rfcomm0",
                    "python3-bluez", "--system-site-packages"):
        assert way_out in line


class FakePyBluez(types.ModuleType):
    """PyBluez's `bluetooth` module as far as the connector uses it, reaching the mock."""

    RFCOMM = 3

    class BluetoothError(OSError):
        pass

    def __init__(self, radio: Radio, fail: BaseException | None = None) -> None:
        super().__init__("bluetooth")
        self.radio, self.fail = radio, fail

    def BluetoothSocket(self, proto: int) -> PairedRfcomm:  # noqa: N802 (PyBluez's name)
        assert proto == self.RFCOMM
        sock = PairedRfcomm(self.radio)
        if self.fail is not None:
            def refuse(address: tuple[str, int]) -> None:
                raise self.fail
            sock.connect = refuse  # type: ignore[method-assign]
        return sock


def test_pybluez_is_used_where_the_stdlib_has_no_rfcomm(robot, radio, monkeypatch):
    monkeypatch.setattr(rfcomm, "socket", socket)
    monkeypatch.delattr(socket, "AF_BLUETOOTH", raising=False)
    monkeypatch.setitem(sys.modules, "bluetooth", FakePyBluez(radio))
    brick = default_connector(robot)()
    try:
        assert radio.connected == [(ADDR, 1)]
        assert brick.get_battery_level() == 7800
    finally:
        brick.close()


@pytest.mark.parametrize("fail", [
    FakePyBluez.BluetoothError(errno.EHOSTDOWN, "Host is down"),
    FakePyBluez.BluetoothError("(112, 'Host is down')"),  # PyBluez before 0.30: a string
])
def test_pybluez_errors_give_the_same_line(robot, radio, monkeypatch, fail):
    monkeypatch.setattr(rfcomm, "socket", socket)
    monkeypatch.delattr(socket, "AF_BLUETOOTH", raising=False)
    monkeypatch.setitem(sys.modules, "bluetooth", FakePyBluez(radio, fail))
    with pytest.raises(BrickConnectError, match=r"^brick off or out of range \(EHOSTDOWN"):
        default_connector(robot)()
