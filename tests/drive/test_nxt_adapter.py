"""LeasedBrick, byte-exact on a mock socket, the way nxt-python's own tests check a Brick."""

from __future__ import annotations

import os
import termios
import threading
import time
from unittest.mock import Mock, call

import nxt.backend.bluetooth
import nxt.backend.devfile
import nxt.brick
import nxt.error
import pytest
from nxt.telegram import CODES, Opcode, Telegram

from nxtform.drive.lease import probe_reset_count
from nxtform.drive.nxt_adapter import LeasedBrick, reset_count_telegram
from nxtform.drive.nxt_link import LINK_ERRORS, CountingSock, configure_timeouts


@pytest.fixture
def sock():
    return Mock(spec_set=("send", "recv", "close"))


@pytest.fixture
def brick(sock):
    """A brick with a mock socket."""
    return nxt.brick.Brick(sock)


@pytest.fixture
def leased(brick):
    return LeasedBrick(brick)


def test_update_reset_count_without_reply(sock, leased):
    leased.update_reset_count(1, reply=False)
    assert sock.mock_calls == [call.send(bytes.fromhex("8021 01"))]


def test_update_reset_count_with_reply(sock, leased):
    sock.recv.return_value = bytes.fromhex("0221 00")
    leased.update_reset_count(2, reply=True)
    assert sock.mock_calls == [call.send(bytes.fromhex("0021 02")), call.recv()]


def test_update_reset_count_unknown_opcode_raises_nxt_pythons_own_instance(sock, leased):
    sock.recv.return_value = bytes.fromhex("0221 be")
    with pytest.raises(nxt.error.DirectProtocolError) as info:
        leased.update_reset_count(0, reply=True)
    assert info.value is CODES[0xBE]
    assert sock.mock_calls == [call.send(bytes.fromhex("0021 00")), call.recv()]


def test_probe_reset_count(sock, leased):
    sock.recv.return_value = bytes.fromhex("0221 00")
    assert probe_reset_count(leased, 0) is True
    sock.recv.return_value = bytes.fromhex("0221 be")
    assert probe_reset_count(leased, 0) is False
    sock.recv.return_value = bytes.fromhex("0221 c0")  # another error is not "unknown"
    with pytest.raises(nxt.error.DirectProtocolError):
        probe_reset_count(leased, 0)


def test_reset_count_telegram_bytes():
    assert reset_count_telegram(2, reply=False).to_bytes() == bytes.fromhex("8021 02")
    assert reset_count_telegram(0, reply=True).to_bytes() == bytes.fromhex("0021 00")


def test_send_request_writes_without_reading(sock, leased):
    leased.send_request(Telegram(Opcode.DIRECT_KEEP_ALIVE))
    assert sock.mock_calls == [call.send(bytes.fromhex("000d"))]
    leased.send_request(reset_count_telegram(1, reply=True))  # the heartbeat riding on 0x21
    assert sock.mock_calls[1:] == [call.send(bytes.fromhex("0021 01"))]


def test_send_request_wants_a_telegram_that_asks_for_a_reply(sock, leased):
    with pytest.raises(AssertionError):
        leased.send_request(Telegram(Opcode.DIRECT_KEEP_ALIVE, reply_req=False))
    assert sock.mock_calls == []


def test_read_reply_reads_one_packet(sock, leased):
    sock.recv.return_value = bytes.fromhex("020d00 10270000")
    assert leased.read_reply() == bytes.fromhex("020d00 10270000")
    assert sock.mock_calls == [call.recv()]


def test_request_then_read_is_what_brick_keep_alive_does(sock, leased):
    reply = bytes.fromhex("020d00 10270000")
    sock.recv.return_value = reply
    leased.send_request(Telegram(Opcode.DIRECT_KEEP_ALIVE))
    tgram = Telegram(Opcode.DIRECT_KEEP_ALIVE, pkt=leased.read_reply())
    tgram.check_status()
    assert tgram.parse_u32() == 10000
    split = sock.mock_calls

    ref = Mock(spec_set=("send", "recv", "close"))
    ref.recv.return_value = reply
    ref_brick = nxt.brick.Brick(ref)  # kept: a Brick closes its socket when collected
    assert ref_brick.keep_alive() == 10000
    assert split == ref.mock_calls == [call.send(bytes.fromhex("000d")), call.recv()]


def test_send_and_recv_happen_under_the_bricks_lock(sock, brick, leased):
    held: list[bool] = []
    sock.send.side_effect = lambda data: held.append(brick._lock.locked())
    sock.recv.side_effect = lambda: held.append(brick._lock.locked()) or bytes.fromhex("020d00")
    leased.send_request(Telegram(Opcode.DIRECT_KEEP_ALIVE))
    leased.read_reply()
    leased.update_reset_count(0, reply=False)
    assert held == [True, True, True]
    assert not brick._lock.locked()


def test_wrap_socket_puts_the_wrapper_in_the_bricks_path(sock, brick, leased):
    counter = leased.wrap_socket(CountingSock)
    assert isinstance(counter, CountingSock)
    brick.play_tone(440, 100)  # nxt-python's own method goes through the wrapper
    leased.update_reset_count(0, reply=False)
    leased.send_request(Telegram(Opcode.DIRECT_KEEP_ALIVE))
    assert counter.telegrams == 3
    assert sock.mock_calls == [
        call.send(bytes.fromhex("8003 b801 6400")),
        call.send(bytes.fromhex("8021 00")),
        call.send(bytes.fromhex("000d")),
    ]


def test_a_closed_brick_raises_a_link_error(sock, brick, leased):
    brick.close()
    with pytest.raises(LINK_ERRORS):
        leased.send_request(Telegram(Opcode.DIRECT_KEEP_ALIVE))
    with pytest.raises(LINK_ERRORS):
        leased.read_reply()
    with pytest.raises(LINK_ERRORS):
        leased.update_reset_count(0, reply=False)
    assert sock.mock_calls == [call.close()]


def test_read_timeout_on_a_socket_without_a_device(sock, brick, leased):
    assert leased.set_read_timeout(0.4) is None
    assert configure_timeouts(brick, 0.4) is None
    assert sock.mock_calls == []


def test_read_timeout_on_a_devfile_tty_and_stale_bytes_flushed():
    master, slave = os.openpty()
    try:
        brick = nxt.backend.devfile.DevFileSock(os.ttyname(slave)).connect()
        try:
            leased = LeasedBrick(brick)
            leased.wrap_socket(CountingSock)  # the wrapper forwards to the device
            os.write(master, b"stale")
            time.sleep(0.05)
            fd = leased.set_read_timeout(0.3)
            attrs = termios.tcgetattr(fd)
            assert attrs[6][termios.VMIN] == 0 and attrs[6][termios.VTIME] == 3
            t0 = time.monotonic()
            with pytest.raises(LINK_ERRORS):  # nothing left to read: a short read, bounded
                leased.read_reply()
            assert 0.2 < time.monotonic() - t0 < 2.0
            assert configure_timeouts(brick, 30.0) == fd
            assert termios.tcgetattr(fd)[6][termios.VTIME] == 255  # at most 25.5 s
        finally:
            brick.close()
    finally:
        os.close(master)
        os.close(slave)


def test_read_timeout_on_a_bluetooth_socket():
    inner = Mock(spec_set=("connect", "send", "recv", "close", "settimeout", "fileno"))
    inner.fileno.return_value = 7
    bluetooth = Mock(spec_set=("BluetoothSocket", "RFCOMM"))
    bluetooth.BluetoothSocket.return_value = inner
    brick = nxt.backend.bluetooth.BluetoothSock(bluetooth, "00:16:53:01:02:03").connect()
    assert LeasedBrick(brick).set_read_timeout(0.4) == 7
    assert inner.mock_calls == [
        call.connect(("00:16:53:01:02:03", 1)), call.settimeout(0.4), call.fileno()]
    brick.close()


def _tty_brick(read_timeout_s: float):
    """nxt-python's devfile brick on a pty (master end for the test), read timeout set, its
    socket wrapped as the link wraps it."""
    master, slave = os.openpty()
    brick = nxt.backend.devfile.DevFileSock(os.ttyname(slave)).connect()
    leased = LeasedBrick(brick)
    leased.set_read_timeout(0.1)
    leased.wrap_socket(lambda s: CountingSock(s, read_timeout_s))
    return master, slave, brick, leased


def test_a_reply_split_over_reads_is_read_whole():
    """A tty with a read timeout hands over what has come: the length's first byte alone, the
    rest later. nxt-python's devfile recv then fails ("unpack requires a buffer of 2 bytes");
    the link reads the packet whole."""
    master, slave, brick, leased = _tty_brick(2.0)
    try:
        packet = bytes.fromhex("0213 00 1234")  # a reply: 0x02, opcode, status, payload
        os.write(master, bytes([len(packet)]))  # the length's low byte, then a pause

        def rest() -> None:
            time.sleep(0.25)  # more than the tty's read timeout: its read returns empty first
            os.write(master, b"\x00" + packet[:2])
            time.sleep(0.05)
            os.write(master, packet[2:])
        threading.Thread(target=rest, daemon=True).start()
        assert leased.read_reply() == packet
    finally:
        brick.close()
        os.close(master)
        os.close(slave)


def test_a_reply_that_never_comes_whole_times_out_naming_the_device():
    master, slave, brick, leased = _tty_brick(0.3)
    try:
        os.write(master, b"\x05\x00\x02\x13")  # 2 of the 5 bytes announced
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match=r"/dev/pts/\d+: 2 of 5 bytes") as info:
            leased.read_reply()
        assert 0.25 < time.monotonic() - t0 < 2.0
        assert isinstance(info.value, LINK_ERRORS)  # the link drops and reconnects
    finally:
        brick.close()
        os.close(master)
        os.close(slave)


def test_a_line_that_closes_mid_reply_fails_at_once():
    """An empty read quicker than the tty's timeout is its end closing (a brick switched off):
    the link hears of it at once rather than after the read's whole bound."""
    master, slave, brick, leased = _tty_brick(5.0)
    try:
        os.write(master, b"\x05\x00\x02")
        time.sleep(0.05)
        os.close(master)  # the brick's end goes away: the tty hangs up
        master = None
        t0 = time.monotonic()
        with pytest.raises(LINK_ERRORS):
            leased.read_reply()
        assert time.monotonic() - t0 < 1.0
    finally:
        brick.close()
        if master is not None:
            os.close(master)
        os.close(slave)
