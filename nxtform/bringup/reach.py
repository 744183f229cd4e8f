"""One row per fleet brick: reached through the fleet's own connector, then its battery, its
firmware version (GET FIRMWARE VERSION, 0x88) and whether it knows UPDATE_RESET_COUNT (0x21),
which the lease needs: LEGO 1.29 has it, 1.05 lacks it. The link's own probe decides that.

Every brick is probed at once, each in a worker with a deadline: a brick that is off costs the
connect's timeout, not the others' time too. Reads get the device's read timeout first.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import nxt.brick
import nxt.error
import nxt.motor

from nxtform.bringup.rows import OverranError, Row, ok, started, todo
from nxtform.config import FleetConfig, RobotConfig
from nxtform.drive.connect import address_connector
from nxtform.drive.connect_errors import BrickConnectError
from nxtform.drive.lease import probe_reset_count
from nxtform.drive.nxt_adapter import LeasedBrick

Connector = Callable[[], nxt.brick.Brick]
LOW_BATTERY_MV = 6500  # six AA cells at about 1.1 V: the motors no longer reach calibrated speed
REPLY_TIMEOUT_S = 1.0
FLASH_FIX = ("flash LEGO firmware 1.29 (LEGO MINDSTORMS NXT software: Tools, Update NXT "
             "Firmware)")


@dataclass(frozen=True)
class BrickFacts:
    """What a connected brick said about itself."""

    battery_mv: int
    protocol: tuple[int, int]
    firmware: tuple[int, int]
    lease: bool
    rtt_ms: float


def _version(v: tuple[int, int]) -> str:
    return f"{v[0]}.{v[1]:02d}" if v[1] < 100 else f"{v[0]}.{v[1]}"


def probe(connect: Connector, port: int, reply_timeout_s: float = REPLY_TIMEOUT_S) -> BrickFacts:
    """Connect, then battery, firmware version and the 0x21 probe; the brick is closed after."""
    brick = connect()
    try:
        leased = LeasedBrick(brick)
        leased.set_read_timeout(reply_timeout_s)
        t0 = time.monotonic()
        battery = brick.get_battery_level()
        rtt_ms = (time.monotonic() - t0) * 1000
        protocol, firmware = brick.get_firmware_version()
        lease = probe_reset_count(leased, port)
        return BrickFacts(int(battery), protocol, firmware, lease, rtt_ms)
    finally:
        with contextlib.suppress(Exception):
            brick.close()


def verdict(robot: RobotConfig, facts: BrickFacts) -> Row:
    """ok, or the one thing that is wrong with a brick that answered."""
    check = f"brick {robot.name}"
    fw = f"firmware {_version(facts.firmware)} (protocol {_version(facts.protocol)})"
    volts = f"battery {facts.battery_mv / 1000:.2f} V"
    if not facts.lease:
        return todo(check, f"{fw} lacks UPDATE_RESET_COUNT (0x21): no lease, a robot whose "
                    "host falls silent keeps driving", FLASH_FIX)
    if facts.battery_mv < LOW_BATTERY_MV:
        return todo(check, f"{volts}, below {LOW_BATTERY_MV / 1000:.1f} V",
                    "charge or replace its batteries")
    return ok(check, f"{volts}, {fw}, lease (0x21) yes, round trip {facts.rtt_ms:.0f} ms")


def failure(robot: RobotConfig, exc: BaseException, timeout_s: float) -> Row:
    """The row of a brick that could not be probed: the connect error's own line if any."""
    check = f"brick {robot.name}"
    if isinstance(exc, BrickConnectError):
        return todo(check, exc.cause, exc.fix)
    if isinstance(exc, OverranError):
        return todo(check, f"no answer within {timeout_s:g} s",
                    "switch it on with Bluetooth on and bring it within a few metres")
    if isinstance(exc, (nxt.error.ProtocolError, OSError, ValueError)):
        return todo(check, f"it answered wrongly ({type(exc).__name__}: {exc})",
                    "switch it off and on, and close other programs that use it")
    raise exc


def hardware_connector(robot: RobotConfig, timeout_s: float) -> Connector | Row:
    """The fleet's connector for a real brick, or the row saying a mock brick has none."""
    if robot.brick.kind == "mock":
        return todo(f"brick {robot.name}", f"mock:{robot.brick.address} is a simulated brick",
                    f"run nxtform doctor --dry-run, or give {robot.name}'s real brick address "
                    "in the fleet file")
    return address_connector(robot.brick, timeout_s=max(0.5, timeout_s - 1.0))


def brick_rows(fleet: FleetConfig, connectors: dict[str, Connector | Row],
               timeout_s: float) -> list[Row]:
    """All bricks probed together, each within `timeout_s`; one row each, in fleet order."""
    results: dict[str, Row] = {}
    waits = []
    for robot in fleet.robots:
        conn = connectors[robot.name]
        if isinstance(conn, Row):
            results[robot.name] = conn
            continue
        port = nxt.motor.Port[robot.left_port].value
        waits.append((robot, started(lambda c=conn, p=port: probe(c, p),
                                          f"doctor-{robot.name}")))
    t_end = time.monotonic() + timeout_s
    for robot, wait in waits:
        try:
            results[robot.name] = verdict(robot, wait(max(0.0, t_end - time.monotonic())))
        except Exception as exc:
            results[robot.name] = failure(robot, exc, timeout_s)
    return [results[r.name] for r in fleet.robots]
