"""Mock NXT bricks served on ptys, so that nxt-python's devfile backend reaches them as it does
`/dev/rfcomm0`: the same framing (2-byte little-endian length before each telegram, both ways),
Bluetooth timing (`hw_mock.bt_timing`), and faults to inject (drop, stall, garbage, switch off).

Each server keeps a stable symlink (`.path`) to its current pty slave, as udev names an rfcomm
device, so that a link dropped and restored is found again at the same path. One daemon thread per
server; every wait is a select with a timeout; fd changes happen on that thread only.

In lockstep (`hold()`, the world's clock held by a controller: `hw_mock.lockstep`) the stepper
does the serving: it reads what the controller wrote (`read_held`, before each advance: the
telegrams are in the pty by then, and reading them there spares a wake-up of every brick's
thread a tick), keeps the complete telegrams until it admits them (`admit_held`) at the time the
controller's tick handed them over, and delivers them and writes the replies as it steps the
world (`next_due_ns`, `run_due`); the thread only carries out faults. `release()` hands it all
back to the thread. Reads and fd changes take one lock (`_rx`), whichever thread does them.
The schedule (arrivals, deliveries, replies, stalls) is kept in integer nanoseconds of the
world's clock (`clock_ns`), so the stepper steps to a delivery's exact time and finds it due.
"""

from __future__ import annotations

import contextlib
import os
import select
import struct
import tempfile
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw_mock.bt_timing import BtTiming, Channel, Delivery
from hw_mock.firmware import (
    NO_REPLY,
    SETOUTPUTSTATE,
    BrickInfo,
    MockBrick,
)
from hw_mock.world import RobotBody, World
from nxtform.config import FleetConfig, RobotConfig
from nxtform.timebase import NS_PER_S, ns_to_s, s_to_ns

__all__ = ["Applied", "BtTiming", "MockBrick", "MockBrickFarm", "MockBrickServer", "make_world"]

MAX_FRAME = 256  # a length prefix beyond this is noise: the input is discarded to resync
_POLL_NS = 20_000_000
_PREWARM_NS = 3_000_000


@dataclass(frozen=True)
class Applied:
    """One telegram as the brick applied it: when it arrived, when it took effect (world time,
    ns), and its bytes."""

    t_arrival_ns: int
    t_applied_ns: int
    telegram: bytes

    @property
    def t_arrival(self) -> float:
        return ns_to_s(self.t_arrival_ns)

    @property
    def t_applied(self) -> float:
        return ns_to_s(self.t_applied_ns)

    @property
    def opcode(self) -> int:
        return self.telegram[1] if len(self.telegram) > 1 else -1

    @property
    def port(self) -> int:
        return self.telegram[2] if len(self.telegram) > 2 else -1

    @property
    def power(self) -> int | None:
        """The power of a SETOUTPUTSTATE, else None."""
        if self.opcode != SETOUTPUTSTATE or len(self.telegram) < 4:
            return None
        return struct.unpack_from("<b", self.telegram, 3)[0]

    @property
    def tacho_limit(self) -> int | None:
        if self.opcode != SETOUTPUTSTATE or len(self.telegram) < 12:
            return None
        return struct.unpack_from("<I", self.telegram, 8)[0]


class MockBrickServer:
    """One MockBrick on a pty with Bluetooth timing and fault injection; `.path` for nxt-python."""

    def __init__(
        self,
        brick: MockBrick,
        timing: BtTiming | None = None,
        *,
        name: str | None = None,
        link_dir: str | Path | None = None,
        seed: int = 0,
        log_size: int = 200_000,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.brick = brick
        self.timing = timing or BtTiming()
        self.clock_ns = clock_ns  # the brick's firmware reads the same clock in seconds
        self.name = name or f"nxt{brick.robot}"
        self._own_dir = link_dir is None
        self._dir = Path(link_dir) if link_dir is not None else Path(tempfile.mkdtemp("-nxtmock"))
        self.path = str(self._dir / self.name)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None  # kept open so the master never sees a hang-up
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._requests: deque[tuple[Callable[[], None], threading.Event]] = deque()
        self._inbuf = bytearray()
        self._channel = Channel(self.timing)
        self._deliveries: deque[Delivery] = deque()
        self._replies: deque[tuple[int, bytes]] = deque()
        self._stall_until_ns = 0
        self._drain_after_stall = False
        # Lockstep: telegrams read but not yet admitted to the channel; the deliveries and the
        # replies change hands between this thread and the stepper under `_io`.
        self._io = threading.Lock()
        # The pty's reads and its opening and closing, on whichever thread does them.
        self._rx = threading.RLock()
        self._held = False
        self._held_frames: list[bytes] = []
        self.frames_in_session = 0  # telegrams read from the current pty (the lockstep barrier)
        self.requests_in_session = 0  # of them, those that ask for a reply
        self.replies_in_session = 0  # replies written to the current pty
        self.off = False
        self.applied: deque[Applied] = deque(maxlen=log_size)
        self.frames_in = 0
        self.replies_out = 0
        self.garbage_out = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------------ lifecycle

    def start(self) -> MockBrickServer:
        """Open the pty and serve it on a daemon thread."""
        if self._thread is None:
            self._open_pty()
            self._thread = threading.Thread(target=self._run, name=f"mock-{self.name}", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving, close the pty and remove the symlink (bounded: the thread polls)."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self._own_dir:
            with contextlib.suppress(OSError):
                self._dir.rmdir()

    def __enter__(self) -> MockBrickServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def requests_pending(self) -> int:
        """Requests read on the current link and not yet answered (on held time what the host
        wrote is read first)."""
        if self._held:
            self.read_held()
        return self.requests_in_session - self.replies_in_session

    @property
    def stalled(self) -> bool:
        """The link is stalled (`stall`): nothing written to it is read."""
        return self.clock_ns() < self._stall_until_ns

    @property
    def connected(self) -> bool:
        """A pty is open for the host (not dropped, not switched off)."""
        return self._master is not None

    def applied_log(self) -> list[Applied]:
        """A copy of what the brick applied, oldest first."""
        with self._lock:
            return list(self.applied)

    # ------------------------------------------------------------------------ faults

    def drop(self) -> None:
        """The link drops: the host's device gets EIO; the brick keeps running (and its motors)."""
        self._on_thread(self._close_pty)

    def restore(self) -> None:
        """End a drop or stall: a fresh pty appears at the same `.path`."""
        def act() -> None:
            self._stall_until_ns = 0
            if self._master is None and not self.off:
                self._open_pty()
        self._on_thread(act)

    def stall(self, seconds: float) -> None:
        """The link stalls: nothing is read, delivered or answered; what was sent is lost."""
        def act() -> None:
            self._stall_until_ns = self.clock_ns() + s_to_ns(seconds)
            self._drain_after_stall = True
            with self._io:
                self._held_frames.clear()
                self._deliveries.clear()
                self._replies.clear()
                self._channel.close_burst()
        self._on_thread(act)

    def garbage(self, nbytes: int) -> None:
        """Noise on the line: `nbytes` random bytes reach the host."""
        noise = self._rng.integers(0, 256, size=nbytes, dtype=np.uint8).tobytes()
        def act() -> None:
            if self._master is not None:
                with contextlib.suppress(OSError):
                    os.write(self._master, noise)
                    self.garbage_out += nbytes
        self._on_thread(act)

    def switch_off(self) -> None:
        """The brick is switched off: its motors stop, the link drops, its state is lost."""
        def act() -> None:
            self.off = True
            self._close_pty()
            self.brick.world.set_enabled(self.brick.robot, False)
        self._on_thread(act)

    def switch_on(self) -> None:
        """Power the brick up again: counters zero, outputs idle, a new link at the same path."""
        def act() -> None:
            self.off = False
            self.brick.world.set_enabled(self.brick.robot, True)
            self.brick.reset()
            self._stall_until_ns = 0
            if self._master is None:
                self._open_pty()
        self._on_thread(act)

    def _on_thread(self, act: Callable[[], None]) -> None:
        """Run a change on the server thread (where the fds live) and wait for it, bounded."""
        if self._thread is None or not self._thread.is_alive():
            act()
            return
        done = threading.Event()
        with self._lock:
            self._requests.append((act, done))
        self._wake()
        if not done.wait(timeout=2.0):
            raise TimeoutError(f"mock brick {self.name}: server thread did not answer in 2 s")

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    # ------------------------------------------------------------------------ pty

    def _open_pty(self) -> None:
        with self._rx:
            self._open_pty_locked()

    def _open_pty_locked(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = f"{self.path}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        self._inbuf.clear()
        self.frames_in_session = 0
        self.requests_in_session = self.replies_in_session = 0

    def _close_pty(self) -> None:
        with self._rx:
            self._close_pty_locked()

    def _close_pty_locked(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._inbuf.clear()
        # No link now: nothing read on it is waiting for an answer (a request read just before
        # the brick was switched off is never answered, and a held controller waiting for its
        # reconnecting link's next request must not take that one for it).
        self.frames_in_session = 0
        self.requests_in_session = self.replies_in_session = 0
        with self._io:
            self._held_frames.clear()
            self._deliveries.clear()
            self._replies.clear()
            self._channel.close_burst()

    # ------------------------------------------------------------------------ serving

    def _run(self) -> None:
        while not self._stop.is_set():
            self._serve_requests()
            now = self.clock_ns()
            stalled = now < self._stall_until_ns
            fds = [self._wake_r]
            held = self._held
            if self._master is not None and not stalled and not held:
                if self._drain_after_stall:
                    self._drain()
                fds.append(self._master)
            if (not held and self._deliveries
                    and self._deliveries[0].t_effect_ns - now <= _PREWARM_NS):
                # Bring the world to now shortly before a delivery, so that applying it costs a
                # substep or two rather than every substep since the world was last touched.
                self.brick.world.advance_to(ns_to_s(now))
                now = self.clock_ns()
            timeout = _POLL_NS if held else self._timeout_ns(now)
            if stalled:
                timeout = min(timeout, max(0, self._stall_until_ns - now))
            readable, _, _ = select.select(fds, [], [], timeout / NS_PER_S)
            if self._wake_r in readable:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
            if self._master is not None and self._master in readable:
                self._read()
            with self._io:
                if not self._held:
                    now = self.clock_ns()
                    self._deliver(now)
                    self._write_replies(now)

    # ------------------------------------------------------------------------ lockstep

    def hold(self) -> None:
        """Lockstep begins: from now on the stepper admits, delivers and replies."""
        with self._io:
            self._held = True

    def release(self) -> None:
        """Lockstep ends: what is held is admitted now and the thread serves on its own."""
        with self._io:
            self._admit_held(self.clock_ns())
            self._held = False
        self._wake()

    def read_held(self) -> None:
        """On held time, the stepper's read: every complete telegram the host has written so
        far (none while the link is stalled: those are lost)."""
        with self._rx:
            if self._master is None or self.stalled:
                return
            if self._drain_after_stall:
                self._drain()
                return
            while self._master is not None and self._read(pause_s=0.0):
                pass

    def admit_held(self, t_arrival_ns: int) -> int:
        """Admit the telegrams read while held as arriving at `t_arrival_ns`; returns how
        many."""
        with self._io:
            return self._admit_held(t_arrival_ns)

    def next_due_ns(self) -> int | None:
        """When the next delivery or reply is due (ns), None when nothing is."""
        with self._io:
            due = [self._deliveries[0].t_effect_ns] if self._deliveries else []
            if self._replies and self._master is not None:
                due.append(self._replies[0][0])
            return min(due) if due else None

    def run_due(self, now: int) -> None:
        """Deliver and answer what is due by `now` (ns; the stepper, world already at now)."""
        with self._io:
            self._deliver(now)
            if self._master is None:
                self._replies.clear()  # no host end: nobody to answer
            self._write_replies(now)

    def _admit_held(self, t_arrival: int) -> int:
        frames, self._held_frames = self._held_frames, []
        for frame in frames:
            self._admit(t_arrival, frame)
        return len(frames)

    def _admit(self, t: int, frame: bytes) -> None:
        delivery, _ = self._channel.admit(t, frame, _wants_reply(frame))
        if not self._deliveries or self._deliveries[-1] is not delivery:
            self._deliveries.append(delivery)

    def _serve_requests(self) -> None:
        while True:
            with self._lock:
                if not self._requests:
                    return
                act, done = self._requests.popleft()
            try:
                act()
            finally:
                done.set()

    def _timeout_ns(self, now: int) -> int:
        nxt = now + _POLL_NS
        if self._deliveries:
            due = self._deliveries[0].t_effect_ns
            nxt = min(nxt, due if due - now <= _PREWARM_NS else due - _PREWARM_NS)
        if self._replies:
            nxt = min(nxt, self._replies[0][0])
        return max(0, nxt - now)

    def _drain(self) -> None:
        """Discard what piled up during a stall."""
        with self._rx:
            self._drain_locked()

    def _drain_locked(self) -> None:
        self._drain_after_stall = False
        while self._master is not None:
            try:
                if not os.read(self._master, 65536):
                    break
            except (BlockingIOError, OSError):
                break
        self._inbuf.clear()

    def _read(self, pause_s: float = 0.005) -> bool:
        """Read what the pty has and take the complete telegrams in it; False when it had
        nothing, or no host end is open (the server's thread then pauses `pause_s`, so as not
        to spin; the stepper does not)."""
        with self._rx:
            return self._read_locked(pause_s)

    def _read_locked(self, pause_s: float) -> bool:
        if self._master is None:
            return False
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            return False
        except OSError:
            time.sleep(pause_s)  # no host end open right now: nothing to read
            return False
        if not data:
            return False
        t = self.clock_ns()
        self._inbuf += data
        while len(self._inbuf) >= 2:
            (plen,) = struct.unpack_from("<H", self._inbuf)
            if plen == 0 or plen > MAX_FRAME:
                self._inbuf.clear()  # framing lost: wait for the next clean telegram
                return True
            if len(self._inbuf) < 2 + plen:
                return True
            frame = bytes(self._inbuf[2 : 2 + plen])
            del self._inbuf[: 2 + plen]
            with self._io:
                if self._held:
                    self._held_frames.append(frame)
                else:
                    self._admit(t, frame)
                self.frames_in += 1
                self.frames_in_session += 1
                self.requests_in_session += _wants_reply(frame)
        return True

    def _deliver(self, now: int) -> None:
        while self._deliveries and self._deliveries[0].t_effect_ns <= now:
            d = self._deliveries.popleft()
            if d is self._channel.open:
                self._channel.close_burst()
            for t_arrival, frame, reply_at in d.telegrams:
                reply = self.brick.handle(frame)
                t_applied = self.clock_ns()
                with self._lock:
                    self.applied.append(Applied(t_arrival, t_applied, frame))
                if reply is not None:
                    framed = struct.pack("<H", len(reply)) + reply
                    self._replies.append((max(reply_at, t_applied), framed))

    def _write_replies(self, now: int) -> None:
        while self._replies and self._replies[0][0] <= now and self._master is not None:
            _, framed = self._replies.popleft()
            try:
                os.write(self._master, framed)  # one write per framed reply (nxt_protocol.md)
                self.replies_out += 1
                self.replies_in_session += 1
            except OSError:
                return


def _wants_reply(frame: bytes) -> bool:
    """A direct or system command that asks for a reply (bit 7 of its first byte clear)."""
    return frame[0] in (0x00, 0x01) and not frame[0] & NO_REPLY


def make_world(
    robots: FleetConfig | Sequence[RobotConfig | RobotBody],
    *,
    clock: Callable[[], float] = time.monotonic,
    seed: int = 0,
    spacing_m: float = 0.4,
) -> World:
    """A World for a fleet (FleetConfig or RobotBody list), robots in a row, started at clock()."""
    cfgs = robots.robots if isinstance(robots, FleetConfig) else robots
    bodies = []
    for r in cfgs:
        if isinstance(r, RobotBody):
            bodies.append(r)
        else:
            bodies.append(
                RobotBody(r.name, r.wheel_radius_m, r.track_m, r.radius_m, r.left_port,
                          r.right_port, r.motor_direction)
            )
    start = np.array([[i * spacing_m, 0.0, np.pi / 2] for i in range(len(bodies))])
    return World(bodies, start, seed=seed, t0=clock())


class MockBrickFarm:
    """One MockBrickServer per robot of a world, each on its own pty, in one temp directory."""

    def __init__(
        self,
        world: World,
        timing: BtTiming | None = None,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        lease_opcode: bool = True,
    ) -> None:
        def clock() -> float:
            return ns_to_s(clock_ns())

        if abs(world.t - clock()) > 1.0:
            raise ValueError(
                f"world time {world.t:.3f} is not the clock's {clock():.3f}: build the World "
                "with t0=clock() (hw_mock.brick.make_world does)"
            )
        self.world = world
        self._dir = Path(tempfile.mkdtemp("-nxtfarm"))
        self.servers: list[MockBrickServer] = []
        for i, body in enumerate(world.bodies):
            info = BrickInfo(name=body.name[:14], bt_address=f"00:16:53:00:{i // 256:02X}:"
                             f"{i % 256:02X}")
            brick = MockBrick(world, i, info=info, clock=clock, lease_opcode=lease_opcode)
            self.servers.append(
                MockBrickServer(brick, timing, name=body.name, link_dir=self._dir, seed=i,
                                clock_ns=clock_ns)
            )

    def start(self) -> MockBrickFarm:
        for s in self.servers:
            s.start()
        return self

    def close(self) -> None:
        for s in self.servers:
            s.close()
        with contextlib.suppress(OSError):
            self._dir.rmdir()

    def __enter__(self) -> MockBrickFarm:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[MockBrickServer]:
        return iter(self.servers)

    def server(self, name: str) -> MockBrickServer:
        """The server of the robot called `name`."""
        for s in self.servers:
            if s.name == name:
                return s
        raise KeyError(f"no mock brick for robot {name!r} (have {[s.name for s in self.servers]})")

    def path(self, name: str) -> str:
        return self.server(name).path

    def paths(self) -> dict[str, str]:
        return {s.name: s.path for s in self.servers}

