"""The NXT firmware's direct-command handling for one brick, as docs/nxt_protocol.md describes it.

`MockBrick.handle(telegram)` takes one unframed telegram and returns the unframed reply, or None
when none is due (0x80/0x81 suppress every reply, errors included). Motor outputs drive a robot of
`hw_mock.world.World`; the brick keeps TachoCount, BlockTachoCount and RotationCount as offsets
from the world's absolute shaft angle and computes the tacho-limit target by the firmware's rules
(`dOutputSetTachoLimit`, `dOutputTachoLimitControl`, `dOutputResetTachoLimit`).
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hw_mock.world import PORTS, World

# Telegram types and opcodes (docs/nxt_protocol.md, "The commands used").
DIRECT, SYSTEM, REPLY, NO_REPLY = 0x00, 0x01, 0x02, 0x80
PLAYTONE, SETOUTPUTSTATE, GETOUTPUTSTATE = 0x03, 0x04, 0x06
RESETMOTORPOSITION, GETBATTERYLEVEL, KEEPALIVE = 0x0A, 0x0B, 0x0D
UPDATE_RESET_COUNT, GET_DEVICE_INFO = 0x21, 0x9B
GET_FIRMWARE_VERSION = 0x88  # system command
OK, UNKNOWN_OPCODE, OUT_OF_RANGE = 0x00, 0xBE, 0xC0
MOTORON, BRAKE, REGULATED = 0x01, 0x02, 0x04
RUN_IDLE, RUN_RUNNING = 0x00, 0x20
ALL_PORTS = 0xFF
# The firmware reads a telegram into a fixed buffer and never checks its length: a short packet
# is read with the stale bytes of the previous one (c_cmd.c).
BUFFER_SIZE = 64


@dataclass
class OutputPort:
    """One output port's firmware state: the fields as commanded plus the counters' zero points."""

    power: int = 0
    mode: int = 0
    regulation: int = 0
    turn_ratio: int = 0
    run_state: int = RUN_IDLE
    tacho_limit: int = 0
    tacho_zero: float = 0.0  # shaft angle where TachoCount is 0
    block_zero: float = 0.0
    rotation_zero: float = 0.0
    target: float = 0.0  # tacho-limit target, in TachoCount units
    run_forever: bool = True
    limit_stopped: bool = False

    @property
    def running(self) -> bool:
        """Powered by the firmware: MOTORON set, a run state other than IDLE, no limit stop yet."""
        return bool(self.mode & MOTORON) and self.run_state != RUN_IDLE and not self.limit_stopped


@dataclass
class BrickInfo:
    """What GET DEVICE INFO, GET FIRMWARE VERSION and GETBATTERYLEVEL report."""

    name: str = "NXT"
    bt_address: str = "00:16:53:00:00:01"
    link_quality: tuple[int, int, int, int] = (0, 0, 0, 0)
    free_flash: int = 40000
    battery_mv: int = 7800
    sleep_minutes: int = 10
    # (major, minor) as LEGO firmware 1.29 reports them: protocol 1.124, firmware 1.29.
    protocol_version: tuple[int, int] = (1, 124)
    firmware_version: tuple[int, int] = (1, 29)


@dataclass
class Tone:
    """A PLAYTONE the brick received."""

    t: float
    frequency_hz: int
    duration_ms: int


@dataclass
class MockBrick:
    """Firmware model of one NXT brick bound to robot `robot` of `world`; thread-safe."""

    world: World
    robot: int
    info: BrickInfo = field(default_factory=BrickInfo)
    clock: Callable[[], float] = time.monotonic
    ports: list[OutputPort] = field(default_factory=list)
    tones: list[Tone] = field(default_factory=list)
    lease_opcode: bool = True  # False: a firmware that does not know UPDATE_RESET_COUNT (0x21)

    def __post_init__(self) -> None:
        self._lock = threading.RLock()
        self._buffer = bytearray(BUFFER_SIZE)
        self.reset()

    # ------------------------------------------------------------------------ world access

    def _motor(self, port: int) -> int | None:
        return self.world.motor_index(self.robot, PORTS[port])

    def _shaft(self, port: int) -> float:
        motor = self._motor(port)
        return 0.0 if motor is None else self.world.shaft_angle_deg(self.robot, motor)

    def _touch(self) -> None:
        """Bring the world to now and run the firmware's tacho-limit control on every port."""
        self.world.advance_to(self.clock())
        for p, st in enumerate(self.ports):
            if not st.running:
                continue
            count = self._shaft(p) - st.tacho_zero
            if st.run_forever:
                st.target = count  # "moves its target count to the current count every ms"
            elif (count >= st.target) if st.power >= 0 else (count <= st.target):
                st.limit_stopped = True  # the world has coasted it at that very substep

    def _drive(self, port: int) -> None:
        """Hand the port's state to the world: power, and the absolute angle where it coasts."""
        motor = self._motor(port)
        st = self.ports[port]
        if not st.running:
            if motor is not None:
                self.world.set_motor_power(self.robot, motor, 0.0)
            return
        count = self._shaft(port) - st.tacho_zero
        if not st.run_forever:
            reached = (count >= st.target) if st.power >= 0 else (count <= st.target)
            if reached:
                st.limit_stopped = True
                if motor is not None:
                    self.world.set_motor_power(self.robot, motor, 0.0)
                return
        if motor is not None:
            stop = None if st.run_forever else st.tacho_zero + st.target
            self.world.set_motor_power(self.robot, motor, float(st.power), stop_at_deg=stop)

    def reset(self) -> None:
        """Power-on state: outputs idle, every counter zero where the shafts are now."""
        with self._lock:
            self.world.advance_to(self.clock())
            self.ports = []
            for p in range(3):
                a = self._shaft(p)
                self.ports.append(OutputPort(tacho_zero=a, block_zero=a, rotation_zero=a))
                motor = self._motor(p)
                if motor is not None:
                    self.world.set_motor_power(self.robot, motor, 0.0)
            self._buffer = bytearray(BUFFER_SIZE)

    def counts(self, port: int) -> tuple[int, int, int]:
        """TachoCount, BlockTachoCount, RotationCount of a port now (encoder: 1 count a degree)."""
        with self._lock:
            self._touch()
            st, a = self.ports[port], self._shaft(port)
            return (round(a - st.tacho_zero), round(a - st.block_zero), round(a - st.rotation_zero))

    # ------------------------------------------------------------------------ telegrams

    def handle(self, telegram: bytes) -> bytes | None:
        """Answer one unframed telegram as the firmware does; None when no reply is sent."""
        if not telegram:
            return None
        with self._lock:
            n = min(len(telegram), BUFFER_SIZE)
            self._buffer[:n] = telegram[:n]
            buf = bytes(self._buffer)
            kind, op = buf[0], buf[1]
            want_reply = not (kind & NO_REPLY)
            base = kind & ~NO_REPLY
            if base == DIRECT:
                reply = self._direct(op, buf[2:])
            elif base == SYSTEM:
                reply = self._system(op)
            else:
                return None  # a reply sent to the brick, or noise: ignored
            return bytes([REPLY, op]) + reply if want_reply else None

    def _port_ok(self, port: int) -> bool:
        return 0 <= port < 3

    def _direct(self, op: int, a: bytes) -> bytes:
        """Status byte and payload of a direct command's reply."""
        if op == SETOUTPUTSTATE:
            port, power, mode, reg, turn, rs, limit = struct.unpack_from("<BbBBbBI", a)
            if port == ALL_PORTS:
                targets = [0, 1, 2]
            elif self._port_ok(port):
                targets = [port]
            else:
                return bytes([OUT_OF_RANGE])
            self._touch()
            for p in targets:
                self._set_output(p, power, mode, reg, turn, rs, limit)
            return bytes([OK])
        if op == GETOUTPUTSTATE:
            port = a[0]
            if not self._port_ok(port):
                return bytes([OUT_OF_RANGE]) + bytes(22)
            self._touch()
            st, ang = self.ports[port], self._shaft(port)
            run_state = st.run_state if st.running else RUN_IDLE
            return bytes([OK]) + struct.pack(
                "<BbBBbBIiii", port, st.power, st.mode, st.regulation, st.turn_ratio, run_state,
                st.tacho_limit, round(ang - st.tacho_zero), round(ang - st.block_zero),
                round(ang - st.rotation_zero),
            )
        if op == RESETMOTORPOSITION:
            port, relative = a[0], a[1]
            if not self._port_ok(port):
                return bytes([OUT_OF_RANGE])
            self._touch()
            if relative:
                self.ports[port].block_zero = self._shaft(port)
            else:
                self.ports[port].rotation_zero = self._shaft(port)
            return bytes([OK])
        if op == UPDATE_RESET_COUNT and self.lease_opcode:
            port = a[0]
            if not self._port_ok(port):
                return bytes([OUT_OF_RANGE])
            self._touch()
            st = self.ports[port]
            st.tacho_zero = self._shaft(port)
            st.target = 0.0
            self._drive(port)  # with a limit in force, count 0 has reached target 0: it coasts
            return bytes([OK])
        if op == GETBATTERYLEVEL:
            return bytes([OK]) + struct.pack("<H", self.info.battery_mv)
        if op == KEEPALIVE:
            return bytes([OK]) + struct.pack("<I", self.info.sleep_minutes * 60000)
        if op == PLAYTONE:
            hz, ms = struct.unpack_from("<HH", a)
            self.tones.append(Tone(self.clock(), hz, ms))
            return bytes([OK])
        return bytes([UNKNOWN_OPCODE])

    def _set_output(
        self, p: int, power: int, mode: int, reg: int, turn: int, rs: int, limit: int
    ) -> None:
        """SETOUTPUTSTATE on one port, with the firmware's tacho-limit rules."""
        st = self.ports[p]
        st.power = max(-100, min(100, power))
        st.mode, st.regulation, st.turn_ratio, st.run_state = mode, reg, turn, rs
        st.tacho_limit = limit
        st.limit_stopped = False
        count = self._shaft(p) - st.tacho_zero
        if limit == 0:
            st.run_forever = True
            if st.running:
                st.target = count
        else:
            st.run_forever = False
            st.target += limit if st.power >= 0 else -limit
        self._drive(p)

    def _system(self, op: int) -> bytes:
        """Status byte and payload of a system command's reply."""
        if op == GET_DEVICE_INFO:
            name = self.info.name.encode("ascii")[:14].ljust(15, b"\0")
            addr = bytes(int(x, 16) for x in self.info.bt_address.split(":")) + b"\0"
            return (
                bytes([OK]) + name + addr + bytes(self.info.link_quality)
                + struct.pack("<I", self.info.free_flash)
            )
        if op == GET_FIRMWARE_VERSION:  # minor before major, protocol then firmware
            (p_major, p_minor), (f_major, f_minor) = (self.info.protocol_version,
                                                      self.info.firmware_version)
            return bytes([OK, p_minor, p_major, f_minor, f_major])
        return bytes([UNKNOWN_OPCODE])
