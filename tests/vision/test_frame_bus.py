"""The shared-memory frame ring: newest complete frame, no torn frames, bounded waits, and a
reader process that does not take the writer's memory with it when it ends."""

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from nxtform.vision.frame_bus import FrameBusReader, FrameBusWriter


@pytest.fixture
def bus():
    w = FrameBusWriter(64, 48, 1, slots=4)
    yield w
    w.close()


def frame(value: int, shape=(48, 64)) -> np.ndarray:
    return np.full(shape, value % 256, np.uint8)


def test_reader_gets_the_newest_frame_once(bus):
    r = FrameBusReader(bus.name)
    try:
        assert r.read(0.0) is None
        for k in range(1, 4):
            bus.write(frame(k), (100 + k) * 10**9, k)
        f = r.read(0.1)
        assert f is not None and f.index == 3 and f.t_capture == 103.0
        assert np.all(f.image == 3) and f.image.shape == (48, 64)
        assert r.read(0.0) is None  # nothing new
        bus.write(frame(9), 109 * 10**9, 9)
        f = r.read(0.1)
        assert f is not None and f.index == 9 and np.all(f.image == 9)
    finally:
        r.close()


def test_read_waits_no_longer_than_its_timeout(bus):
    r = FrameBusReader(bus.name)
    try:
        t0 = time.monotonic()
        assert r.read(0.05) is None
        assert 0.045 <= time.monotonic() - t0 < 0.5
    finally:
        r.close()


def test_read_returns_a_frame_written_while_waiting(bus):
    r = FrameBusReader(bus.name)
    try:
        timer = threading.Timer(0.05, lambda: bus.write(frame(5), 5 * 10**9, 5))
        timer.start()
        t0 = time.monotonic()
        f = r.read(2.0)
        timer.join()
        assert f is not None and f.index == 5 and time.monotonic() - t0 < 1.0
    finally:
        r.close()


def test_no_torn_frame_while_the_writer_races():
    w = FrameBusWriter(1280, 720, 1, slots=2)  # 2 slots: a slot is reused every other frame
    r = FrameBusReader(w.name, poll_s=0.0)
    stop = threading.Event()

    def write() -> None:
        k = 0
        while not stop.is_set():
            k += 1
            w.write(frame(k, (720, 1280)), k * 10**9, k)

    th = threading.Thread(target=write, daemon=True)
    th.start()
    try:
        got = 0
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            f = r.read(0.1)
            if f is None:
                continue
            got += 1
            # every pixel from the same frame, and that frame's own time stamp
            assert f.image.min() == f.image.max() == f.index % 256
            assert f.t_capture == float(f.index)
        assert got > 20
    finally:
        stop.set()
        th.join(2.0)
        r.close()
        w.close()


def test_a_reader_process_ending_leaves_the_memory_to_its_writer(bus):
    bus.write(frame(7), 7 * 10**9, 7)
    code = (
        "import sys; from nxtform.vision.frame_bus import FrameBusReader\n"
        f"r = FrameBusReader({bus.name!r}); f = r.read(1.0); r.close()\n"
        "sys.exit(0 if f is not None and f.index == 7 else 1)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "leaked shared_memory" not in proc.stderr
    r = FrameBusReader(bus.name)  # still there
    try:
        bus.write(frame(8), 8 * 10**9, 8)
        f = r.read(0.5)
        assert f is not None and f.index == 8
    finally:
        r.close()


def test_not_a_bus_is_refused():
    from multiprocessing import shared_memory

    shm = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ValueError, match="not a version 2 frame bus"):
            FrameBusReader(shm.name)
    finally:
        shm.close()
        shm.unlink()
    with pytest.raises(FileNotFoundError):
        FrameBusReader("nxtform-no-such-bus")


def test_bad_geometry_and_wrong_image_shape(bus):
    with pytest.raises(ValueError):
        FrameBusWriter(0, 10)
    with pytest.raises(ValueError, match="expected"):
        bus.write(np.zeros((10, 10), np.uint8), 0, 0)


def test_a_lent_frame_is_the_ring_itself_until_the_writer_laps_it(bus):
    """`lend`: no copy, a read-only view of the slot, good while the writer draws up to
    slots - 1 more frames (held time draws one per advance); a copied frame stays as it was."""
    lent, copied = FrameBusReader(bus.name), FrameBusReader(bus.name)
    lent.lend = True
    try:
        bus.write(frame(1), 10**9, 1)
        a, b = lent.read(0.1), copied.read(0.1)
        assert a is not None and b is not None and np.all(a.image == 1) and np.all(b.image == 1)
        assert not a.image.flags.writeable and b.image.flags.writeable
        for k in range(2, 2 + bus.slots - 1):
            bus.write(frame(k), k * 10**9, k)
        assert np.all(a.image == 1)  # three more frames: its slot untouched
        bus.write(frame(5), 5 * 10**9, 5)
        assert np.all(a.image == 5) and np.all(b.image == 1)  # lapped: the lent one changed
    finally:
        lent.close()
        copied.close()
