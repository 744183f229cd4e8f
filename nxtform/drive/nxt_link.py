"""One link per NXT brick over nxt-python's own Brick and Motor code, never blocking the loop.

Each `NxtLink` owns a daemon thread and a one-slot mailbox: `command()` only stores the newest
powers (a stale unsent one is dropped) and wakes the thread, which sends SETOUTPUTSTATE without a
reply. With a lease (docs/nxt_protocol.md, `nxtform.drive.lease`) every command is
UPDATE_RESET_COUNT + SETOUTPUTSTATE with a tacho limit per motor, so a robot stops by itself about
`lease_s` after its host falls silent. Liveness: a KEEPALIVE (or, every `battery_period_s`,
GETBATTERYLEVEL) is sent with a reply every `heartbeat_s`, pipelined: the thread keeps sending
commands while the reply is on its way, and a reply later than `reply_timeout_s`, a write or read
error, or bytes nobody asked for mark the link down. Connecting runs in a worker with a deadline (a
Bluetooth connect can hang); a down link reconnects with back-off. Device reads get a timeout from
the tty (VMIN 0, VTIME) or the socket, so no nxt-python call can block forever. What nxt-python
has no public method for (0x21, a request whose reply is read later, the socket) goes through
`nxtform.drive.nxt_adapter.LeasedBrick`, the one user of its private API.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import nxt.brick
import nxt.error
import nxt.motor
from nxt.telegram import Opcode, Telegram

from nxtform.config import ConfigError, RobotConfig
from nxtform.drive.connect import address_connector, connect_devfile
from nxtform.drive.lease import LeaseModel, probe_reset_count
from nxtform.drive.nxt_adapter import LeasedBrick, read_packet, reset_count_telegram
from nxtform.timebase import NS_PER_S, ns_to_s, s_to_ns

Connector = Callable[[], nxt.brick.Brick]

# nxt-python logs a traceback for every failed devfile open; without a handler of the
# application's own, Python's last-resort handler would print each one on stderr.
logging.getLogger("nxt").addHandler(logging.NullHandler())

IDLE, CONNECTING, UP, DOWN, CLOSED = "idle", "connecting", "up", "down", "closed"
# The link's schedule (heartbeats, anchors, reply deadlines) is kept in integer ns of its clock,
# so that on held time a decision such as "is the anchor 0.2 s old" has the same answer at any
# start time (`nxtform.timebase`).
# While commands flow, a due heartbeat waits this long for one to carry it.
RIDE_WINDOW_NS = 100_000_000
# How often a lease is anchored again with UPDATE_RESET_COUNT (and at every change of direction):
# between anchors the target can drift from the motor by the speed model's error over this time.
ANCHOR_PERIOD_NS = 200_000_000
_NEVER = -(2**62)  # a time before any other (ns)
# What a broken link raises inside nxt-python: a closed pty (OSError/EIO), a short read
# (struct.error), a reply that does not decode (ProtocolError, ValueError from an enum).
LINK_ERRORS: tuple[type[BaseException], ...] = (
    OSError, struct.error, nxt.error.ProtocolError, ValueError, TimeoutError, AttributeError,
)


# A request's reply is late after this long (the link's clock) and a blocking read gives up
# after it (wall time), unless the link is given other bounds.
REPLY_TIMEOUT_S = 0.4
# On held time a reply comes when the world's clock gets there (the set-up moves it in 5 ms
# steps), however long a loaded machine takes in wall time: a blocking read waits this long.
HELD_READ_TIMEOUT_S = 5.0
# How long (wall time) `LinkSet.flush` waits for the links to write what a tick handed them: on
# hardware a short bound; on held time nothing may move before they have (a command written
# after the advance lands a tick late), and a loaded machine kept their threads off the CPU
# for more than 0.5 s at load 10 on 2 cores and more than 1.5 s at load 15. As long as the
# held read's bound, under the 10 s after which a world takes its clock back from a
# controller gone silent (`nxtform.simlink.lockstep.HANDOVER_S`).
FLUSH_S = 0.5
HELD_FLUSH_S = 5.0


class LinkTimeoutError(TimeoutError):
    """The brick did not answer a request in time."""


def default_connector(robot: RobotConfig) -> Connector:
    """How to reach `robot.brick` (`nxtform.drive.connect`: one-line errors); a mock brick needs
    a resolved pty path."""
    addr = robot.brick
    if addr.kind == "mock":
        raise ConfigError(
            f"robot {robot.name}: brick 'mock:{addr.address}' is a mock brick with no device to "
            "open; run with --dry-run, or pass connect= with the mock's pty path"
        )
    if addr.kind not in ("bluetooth", "devfile", "usb"):
        raise ConfigError(f"robot {robot.name}: unknown brick kind {addr.kind!r}")
    return address_connector(addr)


def devfile_connector(path: str) -> Connector:
    """nxt-python's devfile socket on `path` (an rfcomm device or a mock brick's pty)."""
    return lambda: connect_devfile(path)


def configure_timeouts(brick: nxt.brick.Brick, read_timeout_s: float) -> int | None:
    """Give the brick's device a read timeout and flush stale bytes; returns its fd if any."""
    return LeasedBrick(brick).set_read_timeout(read_timeout_s)


class CountingSock:
    """nxt-python's socket with a count of the telegrams written through it: what a lockstep
    world waits to have read before it moves time on (`NxtLink.telegrams`, `LinkSet.flush`);
    it reads each reply whole (`nxt_adapter.read_packet`) within `read_timeout_s`."""

    def __init__(self, inner: Any, read_timeout_s: float = REPLY_TIMEOUT_S) -> None:
        self._inner = inner
        self.read_timeout_s = read_timeout_s
        self.telegrams = 0

    def send(self, data: bytes) -> None:
        self._inner.send(data)
        self.telegrams += 1

    def recv(self) -> bytes:
        return read_packet(self._inner, self.read_timeout_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


@dataclass
class _Command:
    """One mailbox entry: powers in the robot's frame, or a brake."""

    left: int
    right: int
    t_issued_ns: int
    brake: threading.Event | None = None


@dataclass
class _Pending:
    """A request on its way: what it was, when it went out, how to read its reply."""

    opcode: Opcode
    t_sent_ns: int
    deadline_ns: int
    decode: Callable[[Telegram], Any]


@dataclass
class _Session:
    """A connected brick with its two motors and what was learned at connect."""

    brick: nxt.brick.Brick
    leased: LeasedBrick  # the same brick, for what nxt-python has no public method for
    counter: CountingSock  # the brick's socket, counting telegrams
    left: nxt.motor.Motor
    right: nxt.motor.Motor
    fd: int | None
    lease: bool
    battery_mv: int


class NxtLink:
    """The link to one robot's brick: non-blocking commands, reconnect, lease, statistics."""

    def __init__(
        self,
        robot: RobotConfig,
        *,
        connect: Connector | None = None,
        lease_s: float = 0.5,
        connect_timeout_s: float = 5.0,
        battery_period_s: float = 10.0,
        heartbeat_s: float = 0.25,
        reply_timeout_s: float = REPLY_TIMEOUT_S,
        lease_model: LeaseModel | None = None,
        backoff_s: tuple[float, float] = (0.1, 2.0),
        keep_log: int = 0,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        last_brake_s: float = 1.0,
    ) -> None:
        for key, value in (("lease_s", lease_s), ("connect_timeout_s", connect_timeout_s),
                           ("battery_period_s", battery_period_s), ("heartbeat_s", heartbeat_s),
                           ("reply_timeout_s", reply_timeout_s)):
            if not (isinstance(value, (int, float)) and value >= 0 and np.isfinite(value)):
                raise ValueError(
                    f"robot {robot.name}: {key}: expected a number >= 0, got {value!r}")
        self.robot = robot
        self.name = robot.name
        # The time of the lease, heartbeats, reply deadlines and statistics (integer ns): wall
        # time on hardware, the world's held clock in a lockstep dry run. Bounded waits for
        # threads and connects stay on wall time.
        self.clock_ns = clock_ns
        self._connect = connect if connect is not None else default_connector(robot)
        self.lease_s = float(lease_s)
        self.lease_model = lease_model or LeaseModel()
        self.connect_timeout_s = float(connect_timeout_s)
        self.battery_period_s = float(battery_period_s)
        self.heartbeat_s = float(heartbeat_s)
        self.reply_timeout_s = float(reply_timeout_s)
        self._lease_ns = s_to_ns(self.lease_s)
        self._battery_period_ns = s_to_ns(self.battery_period_s)
        self._heartbeat_ns = s_to_ns(self.heartbeat_s)
        self._reply_timeout_ns = s_to_ns(self.reply_timeout_s)
        self.backoff_s = backoff_s
        self._ports = (nxt.motor.Port[robot.left_port], nxt.motor.Port[robot.right_port])
        self._lock = threading.Lock()
        self._slot: _Command | None = None
        self._sending = False
        # On held time (lockstep) the link writes only in a turn that carries a command, its
        # heartbeats included, and stays busy until that turn has written all it will: what it
        # writes is then always counted by the loop's flush before time moves.
        self.paced_by_commands = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._closing = threading.Event()
        # Asked to close while down (a reply timed out, a connect under way), a link that was
        # up once connects once more to brake the motors, until this (wall time) at most:
        # firmware with the lease stops them anyway, older firmware runs on until told.
        self.last_brake_s = float(last_brake_s)
        self._close_by = math.inf
        self._thread: threading.Thread | None = None
        self._session: _Session | None = None
        self._pending: _Pending | None = None
        self._state = IDLE
        # While the link waits to connect again: when (its clock, ns) it will try; else None.
        self.retry_at_ns: int | None = None
        self._ever_up = False
        self._next_beat = 0
        self._t_last_cmd = _NEVER
        self._anchored_at = [_NEVER, _NEVER]  # per motor: last UPDATE_RESET_COUNT (ns)
        self._anchor_sign = [0, 0]
        self._extended_at = [_NEVER, _NEVER]
        self._anchored_session: object | None = None  # a new session anchors first
        self._next_battery = 0
        # statistics
        self.sent = 0
        self.dropped = 0
        self.dropped_down = 0
        self.errors = 0
        self.reconnects = 0
        self.connect_failures = 0
        self.last_brakes = 0  # brakes written by a connect made to close (see last_brake_s)
        self._up_while_closing = False
        self.battery_mv: int | None = None
        self.lease_supported: bool | None = None
        self.last_error: str | None = None
        self.last_contact: int | None = None  # ns
        self.t_down: int | None = None  # ns
        self._rtt_ms: deque[float] = deque(maxlen=256)
        self._send_ms: deque[float] = deque(maxlen=256)  # issue -> last telegram written
        self.sent_log: deque[tuple[float, float, int, int]] = deque(maxlen=max(0, keep_log))

    # ------------------------------------------------------------------------ the loop's API

    def start(self) -> NxtLink:
        """Start the link's thread; connecting happens there. Returns at once."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"link-{self.name}",
                                            daemon=True)
            self._thread.start()
        return self

    def command(self, left_power: int, right_power: int, t_issued_ns: int | None = None
                ) -> None:
        """Leave the newest powers (robot frame, + forward) for the thread; never blocks/raises."""
        t = self.clock_ns() if t_issued_ns is None else int(t_issued_ns)
        cmd = _Command(_clip(left_power), _clip(right_power), t)
        with self._lock:
            if self._state != UP:
                self.dropped_down += 1
            elif self._slot is not None:
                self.dropped += 1  # the unsent one, or this one behind a pending brake
            if self._slot is None or self._slot.brake is None:
                self._slot = cmd
        self._wake()

    def stop(self, timeout_s: float = 0.5) -> bool:
        """Brake both motors (best effort, bounded): True once the brake went out."""
        done = threading.Event()
        with self._lock:
            self._slot = _Command(0, 0, self.clock_ns(), brake=done)
        self._wake()
        if self._state != UP or self._thread is None or not self._thread.is_alive():
            return False
        return done.wait(timeout_s)

    def close(self, timeout_s: float = 1.0) -> None:
        """Brake the motors, then end the thread and close the brick; bounded by `timeout_s`."""
        t_end = time.monotonic() + timeout_s
        if self._state == UP and not self._closing.is_set():
            self.stop(timeout_s * 0.5)
        self.request_close()
        if self._thread is not None:
            self._thread.join(max(0.0, t_end - time.monotonic()))
        if self._thread is None or not self._thread.is_alive():
            for fd in (self._wake_r, self._wake_w):
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._state = CLOSED

    def request_close(self) -> None:
        """Ask the thread to end (it brakes on its way out) and return at once; `close()` then
        waits for it. A link asked to close does not take a new brake in `close()`."""
        if not self._closing.is_set():
            self._close_by = time.monotonic() + self.last_brake_s
        self._closing.set()
        self._wake()

    def __enter__(self) -> NxtLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def up(self) -> bool:
        return self._state == UP

    def overdue(self, now_ns: int) -> bool:
        """A request is out whose reply deadline `now_ns` (the link's clock) has passed: the
        link's thread is about to give the session up."""
        pending = self._pending
        return pending is not None and now_ns > pending.deadline_ns

    def moving(self, now_ns: int) -> bool:
        """Held time: the link may act of its own before time moves past `now_ns` (connecting,
        at the start or again after a loss, or about to give an overdue session up)."""
        return (not self.up and self.state != CLOSED) or self.overdue(now_ns)

    def settled(self, pending: int, now_ns: int) -> bool:
        """Held time: the link will do nothing of its own before time moves past `now_ns`: it
        is up and not overdue, closed, waiting for the reply to a request its brick has
        (`pending`: requests the brick has read and not answered), or waiting to connect again
        later than now."""
        if self.up:
            return not self.overdue(now_ns)
        return (self.state == CLOSED or pending > 0
                or (self.retry_at_ns is not None and self.retry_at_ns > now_ns))

    @property
    def telegrams(self) -> int:
        """Telegrams written on the current session (0 when there is none)."""
        s = self._session
        return s.counter.telegrams if s is not None else 0

    @property
    def read_timeout_s(self) -> float:
        """The longest a blocking read of a reply (the set-up's, in nxt-python) waits, in wall
        time: the reply deadline on hardware, HELD_READ_TIMEOUT_S on held time (a link paced
        by commands)."""
        return HELD_READ_TIMEOUT_S if self.paced_by_commands else self.reply_timeout_s

    @property
    def busy(self) -> bool:
        """A command or a brake waits in the mailbox or is being written."""
        return self._slot is not None or self._sending

    @property
    def state(self) -> str:
        return self._state

    def stats(self) -> dict[str, Any]:
        """JSON-serialisable link statistics."""
        with self._lock:
            rtt = list(self._rtt_ms)
            send = list(self._send_ms)
        now = self.clock_ns()
        return {
            "state": self._state,
            "sent": self.sent,
            "dropped": self.dropped,
            "dropped_while_down": self.dropped_down,
            "errors": self.errors,
            "reconnects": self.reconnects,
            "connect_failures": self.connect_failures,
            "last_brakes": self.last_brakes,
            "rtt_ms": {
                "n": len(rtt),
                "p50": float(np.percentile(rtt, 50)) if rtt else None,
                "p99": float(np.percentile(rtt, 99)) if rtt else None,
            },
            "send_delay_ms": {
                "p50": float(np.percentile(send, 50)) if send else None,
                "p99": float(np.percentile(send, 99)) if send else None,
            },
            "last_contact_age_s": (None if self.last_contact is None
                                   else ns_to_s(now - self.last_contact)),
            "battery_mv": self.battery_mv,
            "lease_supported": self.lease_supported,
            "lease_s": self.lease_s if self.lease_supported else None,
            "last_error": self.last_error,
        }

    def restart_schedule(self, now_ns: int) -> None:
        """Heartbeats and battery reads timed as if the session had started at `now_ns`: on
        held time a flight then begins the same whenever its links came up."""
        with self._lock:
            self._next_beat = now_ns + self._heartbeat_ns
            self._next_battery = now_ns + self._battery_period_ns
            self.last_contact = now_ns

    # ------------------------------------------------------------------------ the thread

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _run(self) -> None:
        backoff = self.backoff_s[0]
        try:
            while not self._closing.is_set():
                if self._session is None:
                    if self._open_session():
                        backoff = self.backoff_s[0]
                    else:
                        self._back_off(backoff)
                        backoff = min(backoff * 2.0, self.backoff_s[1])
                    continue
                try:
                    self._serve()
                except LINK_ERRORS as exc:
                    self._mark_down(exc)
        finally:
            session, self._session = self._session, None
            if session is None and self._ever_up and time.monotonic() < self._close_by:
                with contextlib.suppress(Exception):
                    if self._open_session():  # the last brake's connect (bounded)
                        session, self._session = self._session, None
            if session is not None:
                with contextlib.suppress(*LINK_ERRORS):
                    session.left.brake()
                    session.right.brake()
                    self.last_brakes += self._up_while_closing  # counted once written
                with contextlib.suppress(*LINK_ERRORS):
                    session.brick.close()
            self._state = CLOSED

    def _back_off(self, seconds: float) -> None:
        """Wait `seconds` on the link's clock before the next connect (held time moves only
        with the loop: polled in short wall-time waits), or until the link is closed."""
        t_retry = self.clock_ns() + s_to_ns(seconds)
        self.retry_at_ns = t_retry
        try:
            while not self._closing.is_set() and self.clock_ns() < t_retry:
                self._closing.wait(min(0.02, seconds))
        finally:
            self.retry_at_ns = None

    def _open_session(self) -> bool:
        """Connect and set up in a worker, within `connect_timeout_s`; True when up."""
        self._state = CONNECTING
        box: dict[str, Any] = {}
        done = threading.Event()
        abandoned = threading.Event()

        def work() -> None:
            brick = None
            try:
                brick = self._connect()
                box["session"] = self._setup(brick)
            except BaseException as exc:
                box["error"] = exc
                if brick is not None:
                    with contextlib.suppress(Exception):
                        brick.close()
            finally:
                done.set()
                if abandoned.is_set() and "session" in box:
                    with contextlib.suppress(Exception):
                        box["session"].brick.close()

        threading.Thread(target=work, name=f"connect-{self.name}", daemon=True).start()
        t_end = time.monotonic() + self.connect_timeout_s
        while not done.wait(0.05):
            if self._closing.is_set():
                # Closing: a link that was up once lets the connect finish, by `_close_by`,
                # to brake the motors; one never up has nothing running to brake.
                t_end = min(t_end, self._close_by if self._ever_up else 0.0)
            if time.monotonic() > t_end:
                abandoned.set()
                if done.is_set() and "session" in box:
                    with contextlib.suppress(Exception):
                        box["session"].brick.close()
                box.setdefault("error", LinkTimeoutError(
                    f"connect did not finish within {self.connect_timeout_s:g} s"))
                box.pop("session", None)
                break
        if "session" not in box:
            exc = box.get("error", LinkTimeoutError("connect failed"))
            self.connect_failures += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._state = DOWN
            return False
        s: _Session = box["session"]
        now = self.clock_ns()
        self._session, self._pending = s, None
        self._up_while_closing = self._closing.is_set()  # for the last brake's count
        self.lease_supported = s.lease
        self.battery_mv = s.battery_mv
        self.last_contact = now
        self._next_beat = now + self._heartbeat_ns
        self._next_battery = now + self._battery_period_ns
        with self._lock:
            if self._slot is not None and now - self._slot.t_issued_ns > self._lease_ns:
                self._slot = None  # too old to act on after a reconnect
            if self._ever_up:
                self.reconnects += 1
            self._ever_up = True
            self._state = UP
        return True

    def _setup(self, brick: nxt.brick.Brick) -> _Session:
        """On a fresh brick: read timeouts, both motors, the 0x21 probe, the battery."""
        leased = LeasedBrick(brick)
        fd = leased.set_read_timeout(self.reply_timeout_s)
        counter = leased.wrap_socket(lambda sock: CountingSock(sock, self.read_timeout_s))
        left = nxt.motor.Motor(brick, self._ports[0])  # sends GETOUTPUTSTATE
        right = nxt.motor.Motor(brick, self._ports[1])
        lease = self.lease_s > 0 and probe_reset_count(leased, self._ports[0].value)
        t0 = self.clock_ns()
        battery = brick.get_battery_level()
        with self._lock:
            self._rtt_ms.append((self.clock_ns() - t0) / 1e6)
        return _Session(brick, leased, counter, left, right, fd, lease, battery)

    def _mark_down(self, exc: BaseException) -> None:
        session, self._session = self._session, None
        self._pending = None
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        self.t_down = self.clock_ns()
        self._state = DOWN
        if session is not None:
            with contextlib.suppress(Exception):
                session.brick.close()

    def _serve(self) -> None:
        """One turn: wait for a command, a reply or a heartbeat time; act on what came."""
        s = self._session
        assert s is not None
        now = self.clock_ns()
        if self._pending is not None:
            due = self._pending.deadline_ns
        elif self.paced_by_commands:  # a heartbeat goes only with a command: wait for one
            due = now + RIDE_WINDOW_NS
        else:
            due = self._beat_due_at(s, now)
        timeout = min(0.05, max(0, due - now) / NS_PER_S)
        fds = [self._wake_r] if s.fd is None else [self._wake_r, s.fd]
        readable, _, _ = select.select(fds, [], [], timeout)
        if self._wake_r in readable:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 4096)
        if s.fd is not None and s.fd in readable:
            self._read_reply(s)
        with self._lock:
            cmd, self._slot = self._slot, None
            self._sending = cmd is not None
        try:
            if cmd is not None:
                self._send(s, cmd)
            now = self.clock_ns()
            if self._pending is not None and now > self._pending.deadline_ns:
                raise LinkTimeoutError(
                    f"no reply to {self._pending.opcode.name} within {self.reply_timeout_s:g} s")
            beat_here = cmd is not None or not self.paced_by_commands
            if beat_here and self._pending is None and now >= self._beat_due_at(s, now):
                self._heartbeat(s, now)
        finally:
            self._sending = False

    def _beat_due_at(self, s: _Session, now: int) -> int:
        """When to send a heartbeat of its own: later while lease commands can carry it."""
        ride = (s.lease and s.fd is not None and now < self._next_battery
                and now - self._t_last_cmd < RIDE_WINDOW_NS)
        return self._next_beat + (RIDE_WINDOW_NS if ride else 0)

    def _send(self, s: _Session, cmd: _Command) -> None:
        """Motor powers out as SETOUTPUTSTATE without reply (with a lease renewal if known)."""
        if cmd.brake is not None:
            s.left.brake()
            s.right.brake()
            cmd.brake.set()
            return
        d = self.robot.motor_direction
        now = self.clock_ns()
        self._t_last_cmd = now
        # A heartbeat due (and not a battery read) rides on this command: its first
        # UPDATE_RESET_COUNT asks for a reply, which costs no extra telegram in the channel.
        ride = (s.lease and s.fd is not None and self._pending is None
                and now >= self._next_beat and now < self._next_battery)
        for k, (port, motor, power) in enumerate(((self._ports[0], s.left, cmd.left * d),
                                                  (self._ports[1], s.right, cmd.right * d))):
            if not s.lease:
                motor.run(power)
                continue
            sign = (power > 0) - (power < 0)
            # Anchor on a new session, a change of direction, when the last anchor is old, or
            # when a heartbeat is due (it rides on the anchor's reply: no KEEPALIVE needed).
            if (ride or s is not self._anchored_session or sign != self._anchor_sign[k]
                    or now - self._anchored_at[k] >= ANCHOR_PERIOD_NS):
                if ride:
                    self._request(s, reset_count_telegram(port.value, reply=True), _decode_status)
                    ride = False
                else:
                    s.leased.update_reset_count(port.value, reply=False)
                motor.weak_turn(power, self.lease_model.degrees(power, self.lease_s))
                self._anchored_at[k], self._anchor_sign[k] = now, sign
            else:
                extra = self.lease_model.extension(power, ns_to_s(now - self._extended_at[k]))
                motor.weak_turn(power, extra)
            self._extended_at[k] = now
        if s.lease and s is not self._anchored_session:
            self._anchored_session = s
            # Stagger the motors' periodic anchors by half a period, so that no command
            # carries two resets (four telegrams) once the session is under way.
            self._anchored_at[1] -= ANCHOR_PERIOD_NS // 2
        self.sent += 1
        t_sent = self.clock_ns()
        with self._lock:
            self._send_ms.append((t_sent - cmd.t_issued_ns) / 1e6)
        if self.sent_log.maxlen:
            self.sent_log.append((ns_to_s(cmd.t_issued_ns), ns_to_s(t_sent), cmd.left,
                                  cmd.right))

    def _heartbeat(self, s: _Session, now: int) -> None:
        """Ask for KEEPALIVE, or the battery when due; pipelined unless the socket has no fd."""
        if now >= self._next_battery:
            self._next_battery = now + self._battery_period_ns
            opcode, decode = Opcode.DIRECT_GET_BATT_LVL, _decode_battery
        else:
            opcode, decode = Opcode.DIRECT_KEEP_ALIVE, _decode_keepalive
        self._next_beat = now + self._heartbeat_ns
        if s.fd is None:  # no fd to watch: a blocking request through nxt-python's own method
            battery = decode is _decode_battery
            value = s.brick.get_battery_level() if battery else s.brick.keep_alive()
            self._got_reply(decode, value, now)
            return
        self._request(s, Telegram(opcode), decode)

    def _request(self, s: _Session, tgram: Telegram, decode: Callable[[Telegram], Any]) -> None:
        """Send a telegram that asks for a reply and go on: the reply is read when it comes."""
        now = self.clock_ns()
        s.leased.send_request(tgram)
        self._pending = _Pending(tgram.opcode, now, now + self._reply_timeout_ns, decode)
        self._next_beat = now + self._heartbeat_ns

    def _read_reply(self, s: _Session) -> None:
        """Bytes from the brick: the pending reply, or noise that means the line is corrupt."""
        pkt = s.leased.read_reply()
        pending = self._pending
        if not pkt:
            raise nxt.error.ProtocolError("empty read from the brick (link closed)")
        if pending is None:
            raise nxt.error.ProtocolError(f"unexpected bytes from the brick: {pkt[:16].hex()}")
        tgram = Telegram(pending.opcode, pkt=pkt)
        tgram.check_status()
        self._pending = None
        self._got_reply(pending.decode, pending.decode(tgram), pending.t_sent_ns)

    def _got_reply(self, decode: Callable[[Telegram], Any], value: Any, t_sent_ns: int) -> None:
        now = self.clock_ns()
        with self._lock:
            self._rtt_ms.append((now - t_sent_ns) / 1e6)
        self.last_contact = now
        if decode is _decode_battery:
            self.battery_mv = int(value)


def _decode_battery(tgram: Telegram) -> int:
    return tgram.parse_u16()


def _decode_status(tgram: Telegram) -> None:
    """A reply with a status only (checked before decoding)."""


def _decode_keepalive(tgram: Telegram) -> int:
    return tgram.parse_u32()


def _clip(power: Any) -> int:
    """A power as the brick takes it: a whole number in -100..100; not a finite number → 0."""
    try:
        value = float(power)
    except (TypeError, ValueError):
        return 0
    return int(max(-100, min(100, round(value)))) if np.isfinite(value) else 0


def settle_links(links: Iterable[NxtLink], now_ns: int,
                 pending: Callable[[], Mapping[str, int]], wait_s: float) -> None:
    """Held time, before and after it moves: wait (at most `wait_s` of wall time) until every
    link that is `moving` is `settled`, `pending()` saying what each brick has read and not yet
    answered (by robot). What a link does of its own then falls at the same held times in every
    run, however its thread was scheduled (a link that is up writes only with a tick's
    commands, which the flush counts)."""
    moving = [link for link in links if link.moving(now_ns)]
    if not moving:
        return
    t_end = time.monotonic() + wait_s
    while time.monotonic() < t_end:
        at_brick = pending()
        if all(link.settled(at_brick.get(link.name, 0), now_ns) for link in moving):
            return
        time.sleep(0.0005)


class LinkSet:
    """Many links driven together: one row of `(N, 2)` powers per link, in order."""

    def __init__(self, links: Iterable[NxtLink]) -> None:
        self.links = list(links)
        self.clock_ns: Callable[[], int] = (self.links[0].clock_ns if self.links
                                            else time.monotonic_ns)
        self.flush_timeouts = 0  # flushes that ended with a link still writing
        self.paced = False  # on held time: `pace_by_commands`

    def __len__(self) -> int:
        return len(self.links)

    def __iter__(self) -> Iterator[NxtLink]:
        return iter(self.links)

    def start(self) -> LinkSet:
        for link in self.links:
            link.start()
        return self

    def command(self, powers: np.ndarray) -> None:
        """Hand each link its (left, right) row; one issue time for all."""
        p = np.asarray(powers)
        if p.shape != (len(self.links), 2):
            raise ValueError(f"powers: expected shape ({len(self.links)}, 2), got {p.shape}")
        t = self.clock_ns()
        for link, (left, right) in zip(self.links, p.tolist(), strict=True):
            link.command(left, right, t)

    def stop_all(self, timeout_s: float = 0.5) -> list[bool]:
        """Brake every robot; all brakes are queued first, then waited for together. True for a
        link whose brake was written (as `NxtLink.stop`), not merely taken from the mailbox."""
        for link in self.links:
            link.stop(0.0)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and any(link.up and link.busy for link in self.links):
            time.sleep(0.005)
        return [link.up and not link.busy for link in self.links]

    def close_all(self, timeout_s: float = 1.5) -> None:
        """Stop all, then close all (threads end in parallel, bounded)."""
        self.stop_all(min(0.5, timeout_s / 3))
        for link in self.links:
            link.request_close()
        t_end = time.monotonic() + timeout_s
        for link in self.links:
            link.close(max(0.05, t_end - time.monotonic()))

    def up_mask(self) -> np.ndarray:
        return np.array([link.up for link in self.links], dtype=bool)

    def pace_by_commands(self, on: bool) -> None:
        """On held time: every link writes only in turns that carry a command (see
        `NxtLink.paced_by_commands`), so `flush` counts all it wrote, and waits for it longer."""
        self.paced = on
        for link in self.links:
            link.paced_by_commands = on

    def flush(self, timeout_s: float | None = None, to_ns: int | None = None
              ) -> dict[str, int]:
        """Wait (bounded, wall time: by default FLUSH_S, HELD_FLUSH_S when paced) until every
        up link has written what it was handed; returns each up link's telegrams written on
        its session, by robot name. (`to_ns`, where held time goes next, is for links in
        another process: these read the held clock itself.)"""
        if timeout_s is None:
            timeout_s = HELD_FLUSH_S if self.paced else FLUSH_S
        t_end = time.monotonic() + timeout_s
        while any(link.up and link.busy for link in self.links):
            if time.monotonic() >= t_end:
                self.flush_timeouts += 1
                break
            time.sleep(0.0002)
        return {link.name: link.telegrams for link in self.links if link.up}

    def restart_schedule(self, now_ns: int) -> None:
        """Every link's heartbeats and anchors timed from `now_ns` (held time's flight)."""
        for link in self.links:
            link.restart_schedule(now_ns)

    def local(self) -> list[NxtLink]:
        """The links this process holds (all of them)."""
        return self.links

    def moved(self) -> None:
        """Held time has moved: nothing to say (these links read the held clock itself)."""

    def stats(self) -> dict[str, dict[str, Any]]:
        return {link.name: link.stats() for link in self.links}

    def __enter__(self) -> LinkSet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close_all()
