"""A ring of camera frames in shared memory: one writer process (the camera), any readers.

The dry run's camera lives in the world process (hw_mock); nxtform reads its frames as it would a
camera device, through `FrameBusReader`, a `FrameSource`. Shared memory keeps a 1280x720 frame off
any pipe (no copy through the kernel, no pickling) and lets a reader always take the newest frame.

Layout (little-endian), in one `multiprocessing.shared_memory` block:

    header (64 bytes): magic "NXFB", version, width, height, channels, slots, writer pid,
                       then at byte 32 the number of frames written so far (u64, 0 = none)
    slot headers (32 bytes each): generation (u64), t_capture (i64 nanoseconds of the
                       writer's clock), frame index (u64)
    slot images: width * height * channels bytes each

A seqlock per slot: frame n goes to slot n % slots; the writer sets the slot's generation to
2n - 1 (odd: being written), copies the image and its times, then sets it to 2n and the frame
count to n. A reader takes frame n only if the generation is 2n before and after its copy, so a
frame overwritten during the copy is never returned torn. With 4 slots at 30 fps a slot is reused
every 133 ms; a copy takes well under 1 ms. Readers never block without a timeout: `read` polls
the frame count every `poll_s` until its deadline. Capture times cross the process boundary as
integers (`nxtform.timebase`); a reader's `Frame.t_capture` is the same time in seconds.
"""

from __future__ import annotations

import contextlib
import os
import time
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from nxtform.geometry import Array
from nxtform.timebase import ns_to_s
from nxtform.vision.camera import Frame

MAGIC = 0x4246584E  # "NXFB" little-endian
VERSION = 2  # 2: capture times in integer ns (1: float seconds)
HEADER = 64
SLOT_HEADER = 32
COUNT_OFFSET = 32


def _layout(width: int, height: int, channels: int, slots: int) -> tuple[int, int, int]:
    """(offset of the slot headers, offset of the first image, image bytes)."""
    image = width * height * channels
    images = HEADER + slots * SLOT_HEADER
    images = (images + 63) // 64 * 64
    return HEADER, images, image


class FrameBusWriter:
    """Creates the shared memory and publishes frames into it (the camera's side)."""

    def __init__(self, width: int, height: int, channels: int = 1, slots: int = 4,
                 name: str | None = None) -> None:
        if width < 1 or height < 1 or channels not in (1, 3) or slots < 2:
            raise ValueError(f"frame bus: bad geometry {width}x{height}x{channels}, {slots} slots")
        self.width, self.height, self.channels, self.slots = width, height, channels, slots
        self._hdr_at, self._img_at, self._img_bytes = _layout(width, height, channels, slots)
        size = self._img_at + slots * self._img_bytes
        self.shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        self.name = self.shm.name
        buf = self.shm.buf
        head = np.ndarray((8,), np.uint32, buf, 0)
        head[:] = (MAGIC, VERSION, width, height, channels, slots, os.getpid(), 0)
        self._count = np.ndarray((1,), np.uint64, buf, COUNT_OFFSET)
        self._count[0] = 0
        self._gen = np.ndarray((slots,), np.uint64, buf, self._hdr_at, (SLOT_HEADER,))
        self._t = np.ndarray((slots,), np.int64, buf, self._hdr_at + 8, (SLOT_HEADER,))
        self._index = np.ndarray((slots,), np.uint64, buf, self._hdr_at + 16, (SLOT_HEADER,))
        shape = (height, width) if channels == 1 else (height, width, channels)
        self._images = [
            np.ndarray(shape, np.uint8, buf, self._img_at + k * self._img_bytes)
            for k in range(slots)
        ]
        self.frames = 0

    def write(self, image: Array, t_capture_ns: int, index: int) -> None:
        """Publish one frame (uint8, the bus's shape) captured at `t_capture_ns` (the
        writer's clock, integer ns)."""
        n = self.frames + 1
        k = n % self.slots
        target = self._images[k]
        if image.shape != target.shape:
            raise ValueError(f"frame bus: image {image.shape}, expected {target.shape}")
        self._gen[k] = 2 * n - 1
        np.copyto(target, image, casting="unsafe")
        self._t[k] = int(t_capture_ns)
        self._index[k] = index
        self._gen[k] = 2 * n
        self._count[0] = n
        self.frames = n

    def close(self) -> None:
        """Release the views and remove the shared memory (readers keep what they mapped)."""
        self._images.clear()
        del self._count, self._gen, self._t, self._index
        with contextlib.suppress(BufferError):
            self.shm.close()
        with contextlib.suppress(FileNotFoundError):
            self.shm.unlink()


class FrameBusReader:
    """A `FrameSource` on a bus by name: `read` gives the newest complete frame not read yet."""

    def __init__(self, name: str, poll_s: float = 0.0005) -> None:
        self.shm = shared_memory.SharedMemory(name=name, create=False)
        buf = self.shm.buf
        head = np.ndarray((8,), np.uint32, buf, 0).copy()
        if head[0] != MAGIC or head[1] != VERSION:
            self.shm.close()
            raise ValueError(f"shared memory {name!r} is not a version {VERSION} frame bus")
        if int(head[6]) != os.getpid():
            # Python < 3.13 registers an attached block with this process's resource tracker,
            # which would unlink the writer's memory when this process ends: not ours to remove.
            with contextlib.suppress(Exception):
                resource_tracker.unregister(self.shm._name, "shared_memory")  # type: ignore[attr-defined]
        self.width, self.height, self.channels, self.slots = (int(v) for v in head[2:6])
        self.writer_pid = int(head[6])
        hdr_at, img_at, img_bytes = _layout(self.width, self.height, self.channels, self.slots)
        self._count = np.ndarray((1,), np.uint64, buf, COUNT_OFFSET)
        self._gen = np.ndarray((self.slots,), np.uint64, buf, hdr_at, (SLOT_HEADER,))
        self._t = np.ndarray((self.slots,), np.int64, buf, hdr_at + 8, (SLOT_HEADER,))
        self._index = np.ndarray((self.slots,), np.uint64, buf, hdr_at + 16, (SLOT_HEADER,))
        shape = ((self.height, self.width) if self.channels == 1
                 else (self.height, self.width, self.channels))
        self._images = [np.ndarray(shape, np.uint8, buf, img_at + k * img_bytes)
                        for k in range(self.slots)]
        self.poll_s = poll_s
        # Lend frames (read-only views into the ring) instead of copying them, for a reader
        # that knows the writer draws no frame while it uses one (held time: the world draws
        # only while this side waits, `nxtform.simlink.lockstep`). A lent frame is good until
        # the writer has drawn `slots - 1` more; whoever keeps one longer copies it.
        self.lend = False
        self._taken = 0
        self.torn = 0  # frames skipped because the writer overwrote them during the copy

    def frames_written(self) -> int:
        return int(self._count[0])

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The newest complete frame not returned before, waiting up to `timeout_s`; else None."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            n = int(self._count[0])
            if n > self._taken:
                got = self._copy(n)
                if got is not None:
                    self._taken = n
                    return got
                self.torn += 1
                if time.monotonic() < deadline:
                    continue
            if time.monotonic() >= deadline:
                return None
            time.sleep(self.poll_s)

    def _copy(self, n: int) -> Frame | None:
        k = n % self.slots
        if int(self._gen[k]) != 2 * n:
            return None
        if self.lend:
            image = self._images[k].view()
            image.flags.writeable = False
        else:
            image = self._images[k].copy()
        t_ns, index = int(self._t[k]), int(self._index[k])
        if int(self._gen[k]) != 2 * n:
            return None
        return Frame(image, ns_to_s(t_ns), index)

    def close(self) -> None:
        self._images.clear()
        del self._count, self._gen, self._t, self._index
        with contextlib.suppress(BufferError):
            self.shm.close()
