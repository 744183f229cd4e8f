"""A devfile brick reads each reply whole, however its tty hands the bytes over: nxt-python's
own devfile `recv` takes what one read returns, so a reply whose length came a byte at a time
raised struct.error (`nxtform doctor --dry-run`'s probe on a loaded machine). Byte-exact, on a
real pty with the reply written in pieces."""

from __future__ import annotations

import os
import threading
import time

from nxtform.drive.connect import connect_devfile

# GET_BATTERY_LEVEL (0x0B) asked with a reply: 2-byte length, then 0x00 0x0B.
REQUEST = b"\x02\x00\x00\x0b"
# Its reply: length 5, then 0x02 (reply), 0x0B, status 0, 7788 mV little-endian.
REPLY = b"\x05\x00\x02\x0b\x00" + (7788).to_bytes(2, "little")


def test_a_reply_written_a_byte_at_a_time_is_read_whole():
    master, slave = os.openpty()
    brick = connect_devfile(os.ttyname(slave))
    got: list[bytes] = []

    def answer() -> None:
        asked = b""
        t_end = time.monotonic() + 5.0
        while len(asked) < len(REQUEST) and time.monotonic() < t_end:
            asked += os.read(master, len(REQUEST) - len(asked))
        got.append(asked)
        for piece in (REPLY[:1], REPLY[1:3], REPLY[3:6], REPLY[6:]):
            os.write(master, piece)
            time.sleep(0.05)  # each piece read on its own

    brick_side = threading.Thread(target=answer, daemon=True)
    brick_side.start()
    try:
        assert brick.get_battery_level() == 7788
        brick_side.join(5.0)
        assert got == [REQUEST]
    finally:
        brick.close()
        os.close(slave)
        os.close(master)
