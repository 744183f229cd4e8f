"""NxtLink and LinkSet against mock bricks, through nxt-python's devfile backend on ptys."""

from __future__ import annotations

import dataclasses
import json
import struct
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from support import wait_for

from hw_mock.brick import Applied, BtTiming, MockBrickFarm, MockBrickServer, make_world
from hw_mock.world import LEFT, RIGHT
from nxtform.config import ConfigError, FleetConfig, mock_fleet
from nxtform.drive.lease import LeaseModel
from nxtform.drive.nxt_link import HELD_READ_TIMEOUT_S, LinkSet, NxtLink, devfile_connector


def sets(server: MockBrickServer) -> list[Applied]:
    return [a for a in server.applied_log() if a.opcode == 0x04]


@pytest.fixture
def fleet() -> FleetConfig:
    return mock_fleet(2)


@pytest.fixture
def farm(fleet: FleetConfig) -> Iterator[MockBrickFarm]:
    with MockBrickFarm(make_world(fleet), BtTiming()) as f:
        yield f


def link_for(farm: MockBrickFarm, robot, **kw) -> NxtLink:
    link = NxtLink(robot, connect=devfile_connector(farm.path(robot.name)), **kw)
    link.start()
    assert wait_for(lambda: link.up), link.stats()
    return link


def test_mock_robot_without_connect_is_a_clear_error(fleet):
    with pytest.raises(ConfigError, match="robot r1: brick 'mock:r1'"):
        NxtLink(fleet.robots[0])


def test_lease_commands_reach_the_brick_byte_exact_with_ports_and_direction(farm, fleet):
    robot = dataclasses.replace(fleet.robots[0], left_port="C", right_port="A",
                                motor_direction=-1)
    link = link_for(farm, robot, heartbeat_s=60.0)  # no heartbeat rides on this command
    server = farm.server("r1")
    try:
        assert link.stats()["lease_supported"] is True
        n0 = len(server.applied_log())
        link.command(60, -30)
        assert wait_for(lambda: len(server.applied_log()) >= n0 + 4)
        got = [a.telegram for a in server.applied_log()[n0:] if a.opcode in (0x04, 0x21)][:4]
        model = LeaseModel()
        expect = [
            bytes([0x80, 0x21, 2]),
            struct.pack("<BBBbBBbBI", 0x80, 0x04, 2, -60, 0x01, 0, 0, 0x20,
                        model.degrees(60, 0.5)),
            bytes([0x80, 0x21, 0]),
            struct.pack("<BBBbBBbBI", 0x80, 0x04, 0, 30, 0x01, 0, 0, 0x20,
                        model.degrees(30, 0.5)),
        ]
        assert got == expect
    finally:
        link.close()


def test_heartbeats_ride_on_lease_commands(farm, fleet):
    link = link_for(farm, fleet.robots[0], heartbeat_s=0.1)
    server = farm.server("r1")
    try:
        n0, rtt0 = len(server.applied_log()), link.stats()["rtt_ms"]["n"]
        for _ in range(50):
            link.command(40, 40)
            time.sleep(0.02)
        log = server.applied_log()[n0:]
        asked = [a for a in log if a.opcode == 0x21 and a.telegram[0] == 0x00]
        assert len(asked) >= 3  # the first 0x21 of a renewal asked for a reply
        assert not any(a.opcode == 0x0D for a in log)  # so no KEEPALIVE was needed
        assert link.up and link.stats()["rtt_ms"]["n"] >= rtt0 + 3
    finally:
        link.close()


def test_newest_command_wins_and_stale_ones_are_dropped(farm, fleet):
    link = link_for(farm, fleet.robots[0])
    server = farm.server("r1")
    try:
        for p in range(-100, 101):
            link.command(p, -p)
        # Settled: every command sent or dropped, and each one sent applied on both ports (the
        # first command's own left -100 must not pass for the last one's right -100).
        def settled() -> bool:
            st = link.stats()
            return st["sent"] + st["dropped"] == 201 and len(sets(server)) >= 2 * st["sent"]
        assert wait_for(settled), (link.stats(), len(sets(server)))
        st = link.stats()
        assert st["dropped"] > 0
        last = {a.port: a.power for a in sets(server)}  # each port's last applied power
        assert last == {1: 100, 2: -100}  # the last command, not some stale one in between
    finally:
        link.close()


def test_powers_are_clipped_and_nan_means_zero(farm, fleet):
    link = link_for(farm, fleet.robots[0], lease_s=0.0)
    server = farm.server("r1")
    try:
        link.command(250.4, float("nan"))
        assert wait_for(lambda: len(sets(server)) >= 2)
        assert {a.port: a.power for a in sets(server)} == {1: 100, 2: 0}
    finally:
        link.close()


def test_close_brakes_both_motors(farm, fleet):
    link = link_for(farm, fleet.robots[0])
    server = farm.server("r1")
    link.command(50, 50)
    assert wait_for(lambda: len(sets(server)) >= 2)
    link.close()
    assert link.state == "closed"

    def brake(port: int) -> bytes:  # Motor.brake(): power 0, mode ON|BRAKE|REGULATED
        return struct.pack("<BBBbBBbBI", 0x80, 0x04, port, 0, 0x07, 0x01, 0, 0x20, 0)

    def last() -> dict[int, bytes]:
        return {a.port: a.telegram for a in sets(server)}

    assert wait_for(lambda: last() == {1: brake(1), 2: brake(2)}), last()


def test_firmware_without_0x21_falls_back_to_plain_commands(fleet):
    with MockBrickFarm(make_world(fleet), BtTiming.instant(), lease_opcode=False) as farm:
        link = link_for(farm, fleet.robots[0])
        try:
            assert link.stats()["lease_supported"] is False
            link.command(40, 40)
            server = farm.server("r1")
            assert wait_for(lambda: len(sets(server)) >= 2)
            assert all(a.tacho_limit == 0 for a in sets(server))
            assert not any(a.opcode == 0x21 and a.telegram[0] == 0x80
                           for a in server.applied_log())
        finally:
            link.close()


def test_stats_are_json_and_battery_is_read(farm, fleet):
    link = link_for(farm, fleet.robots[0], battery_period_s=0.3)
    try:
        assert link.stats()["battery_mv"] == 7800  # read at connect
        farm.server("r1").brick.info.battery_mv = 7150  # the pack runs down
        assert wait_for(lambda: link.stats()["battery_mv"] == 7150)  # read again at its period
        assert wait_for(lambda: link.stats()["rtt_ms"]["n"] >= 3)
        st = json.loads(json.dumps(link.stats()))
        assert st["state"] == "up" and st["last_contact_age_s"] < 1.0
        assert st["send_delay_ms"]["p50"] is None  # nothing commanded yet
        link.command(20, 20)
        assert wait_for(lambda: link.stats()["send_delay_ms"]["p50"] is not None)
        assert link.stats()["send_delay_ms"]["p50"] >= 0.0
        assert st["rtt_ms"]["p50"] >= 1000 / 13 - 1  # the mock never answers sooner
    finally:
        link.close()


def test_connect_that_hangs_is_abandoned_at_its_deadline(fleet):
    release = threading.Event()

    def hang():
        release.wait(10)
        raise OSError("never")

    link = NxtLink(fleet.robots[0], connect=hang, connect_timeout_s=0.3).start()
    try:
        assert wait_for(lambda: link.stats()["connect_failures"] >= 1, timeout=3)
        assert "did not finish within 0.3 s" in link.stats()["last_error"]
        link.command(10, 10)  # never raises on a down link
        assert link.stats()["dropped_while_down"] == 1
        t0 = time.monotonic()
        link.close(timeout_s=1.0)
        assert time.monotonic() - t0 < 1.5
    finally:
        release.set()


FAULTS = {
    "drop": lambda s: s.drop(),
    "stall": lambda s: s.stall(1.5),
    "garbage": lambda s: s.garbage(12),
    "brick_off": lambda s: s.switch_off(),
}
RESTORE = {
    "drop": lambda s: s.restore(),
    "stall": lambda s: None,  # a stall ends by itself
    "garbage": lambda s: None,  # the link resyncs by reconnecting
    "brick_off": lambda s: s.switch_on(),
}


@pytest.mark.slow
@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_marks_link_down_within_1s_without_slowing_the_loop(farm, fleet, fault):
    link = link_for(farm, fleet.robots[0])
    server = farm.server("r1")
    calls: list[float] = []
    t_fault = t_down = None
    try:
        tick, t_next = 0.02, time.monotonic()
        t_end = t_next + 8.0
        while time.monotonic() < t_end:
            t0 = time.monotonic()
            link.command(50, 50)
            calls.append(time.monotonic() - t0)
            now = time.monotonic()
            if t_fault is None and now > t_end - 7.5:
                FAULTS[fault](server)
                t_fault = time.monotonic()
            if t_fault is not None and t_down is None and not link.up:
                t_down = time.monotonic()
                RESTORE[fault](server)
            if t_down is not None and link.up:
                break
            t_next += tick
            time.sleep(max(0.0, t_next - time.monotonic()))
        assert t_down is not None, link.stats()
        assert t_down - t_fault < 1.0
        # command() never waits on the link: a call that waited for a reply would take a round
        # trip (77 ms) or the reply timeout (0.4 s); the bounds leave room for a loaded machine.
        assert np.median(calls) < 0.001 and max(calls) < 0.05, (np.median(calls), max(calls))
        assert link.up, link.stats()
        assert link.stats()["reconnects"] == 1
        n = len(sets(server))
        assert wait_for(lambda: len(sets(server)) > n)  # commands flow again
    finally:
        link.close()


@pytest.mark.slow
def test_lease_stops_a_silent_robot_within_lease_time(farm, fleet):
    link = link_for(farm, fleet.robots[0], lease_s=0.5)
    brick = farm.server("r1").brick
    world = farm.world
    try:
        for _ in range(40):
            link.command(60, 60)
            time.sleep(0.02)
        assert wait_for(lambda: brick.ports[1].running)
        t_last = sets(farm.server("r1"))[-1].t_applied  # silence from here on
        stopped: dict[int, float] = {}
        while len(stopped) < 2 and time.monotonic() < t_last + 2.0:
            brick.counts(1)  # brings the world to now; the firmware notes a limit stop
            for p in (1, 2):
                if p not in stopped and not brick.ports[p].running:
                    stopped[p] = time.monotonic()
            time.sleep(0.002)
        assert set(stopped) == {1, 2}
        assert max(stopped.values()) - t_last < 0.5 + 0.05  # 0.5 s lease, 50 ms polling slack
        time.sleep(0.4)  # coast (overshoot), then it stays put
        a = [brick.counts(p)[0] for p in (1, 2)]
        time.sleep(0.2)
        assert [brick.counts(p)[0] for p in (1, 2)] == a
        assert world.power[0, LEFT] == world.power[0, RIGHT] == 0.0
        assert link.up  # the link stayed up: silence came from the host
    finally:
        link.close()


@pytest.mark.slow
def test_without_a_lease_a_silent_robot_keeps_running(farm, fleet):
    link = link_for(farm, fleet.robots[0], lease_s=0.0)
    world = farm.world
    try:
        assert link.stats()["lease_supported"] is False
        link.command(60, 60)
        assert wait_for(lambda: world.power[0, LEFT] == 60.0)
        time.sleep(1.0)
        world.advance_to(time.monotonic())
        assert world.power[0, LEFT] == 60.0 and world.shaft_dps[0, LEFT] > 300
    finally:
        link.close()


def test_linkset_drives_many_and_closes_all(fleet):
    fleet3 = mock_fleet(3)
    world = make_world(fleet3)
    with MockBrickFarm(world, BtTiming()) as farm:
        links = [NxtLink(r, connect=devfile_connector(farm.path(r.name))) for r in fleet3.robots]
        with LinkSet(links) as ls:
            assert wait_for(lambda: ls.up_mask().all())
            ls.command(np.array([[10, 20], [30, 40], [50, 60]]))
            for i, s in enumerate(farm):
                assert wait_for(lambda s=s: len(sets(s)) >= 2)
                got = {a.port: a.power for a in sets(s)}
                assert got == {1: 10 + 20 * i, 2: 20 + 20 * i}
            with pytest.raises(ValueError, match="shape"):
                ls.command(np.zeros((2, 2)))
            assert set(json.loads(json.dumps(ls.stats()))) == {"r1", "r2", "r3"}
        assert not ls.up_mask().any()
        for s in farm:  # braked on exit (the brakes are still on their way for ~20 ms)
            assert wait_for(lambda s=s: sets(s)[-1].telegram[4] == 0x07)


def test_stop_all_returns_once_the_brakes_are_written(fleet):
    # Waiting on `busy`, not on the mailbox alone: a brake taken from the mailbox but still
    # being written does not count as out yet.
    with MockBrickFarm(make_world(fleet), BtTiming.instant()) as farm:
        links = [NxtLink(r, connect=devfile_connector(farm.path(r.name)), heartbeat_s=60.0,
                         battery_period_s=600.0) for r in fleet.robots]
        with LinkSet(links) as ls:
            assert wait_for(lambda: ls.up_mask().all())
            ls.command(np.array([[30, 30], [40, 40]]))
            assert wait_for(lambda: not any(link.busy for link in ls))
            before = [link.telegrams for link in ls]
            assert ls.stop_all() == [True, True]
            assert [link.telegrams for link in ls] == [n + 2 for n in before]  # two brakes each
            assert not any(link.busy for link in ls)


def test_stop_all_on_a_down_link_is_false_at_once(fleet):
    def refuse():
        raise OSError("no brick")

    ls = LinkSet([NxtLink(fleet.robots[0], connect=refuse, backoff_s=(0.05, 0.05))]).start()
    try:
        t0 = time.monotonic()
        assert ls.stop_all(timeout_s=0.5) == [False]
        assert time.monotonic() - t0 < 0.1
    finally:
        ls.close_all()
    assert [link.state for link in ls] == ["closed"]


def test_request_close_ends_the_thread_and_brakes_on_its_way_out(farm, fleet):
    link = link_for(farm, fleet.robots[0])
    server = farm.server("r1")
    link.command(50, 50)
    assert wait_for(lambda: len(sets(server)) >= 2)
    link.request_close()  # returns at once
    assert wait_for(lambda: link.state == "closed")
    assert wait_for(lambda: {a.port: a.telegram[4] for a in sets(server)} == {1: 0x07, 2: 0x07})
    t0 = time.monotonic()
    link.close()  # nothing left to stop or wait for
    assert time.monotonic() - t0 < 0.1 and link.state == "closed"


@pytest.mark.parametrize("last_brake_s", [2.0, 0.0])
def test_a_link_closed_while_down_connects_once_more_to_brake(farm, fleet, last_brake_s):
    """The brick stalls while its robot drives: the link goes down (no reply within 0.4 s)
    and is closed then, as a run ending at that moment closes it. It connects once more,
    once the stall is over, and brakes both motors; with no time for that (`last_brake_s`
    0) the brick keeps its last command, power 50."""
    link = link_for(farm, fleet.robots[0], last_brake_s=last_brake_s)
    server = farm.server("r1")
    link.command(50, 50)
    assert wait_for(lambda: len(sets(server)) >= 2)
    server.stall(0.8)
    assert wait_for(lambda: not link.up, 3.0), link.stats()
    link.close(3.0)
    assert link.state == "closed"
    time.sleep(1.0)  # the stall over: anything on its way has landed
    modes = {a.port: a.telegram[4] for a in sets(server)}  # 0x07: ON|BRAKE|REGULATED
    if last_brake_s:
        assert modes == {1: 0x07, 2: 0x07} and link.stats()["last_brakes"] == 1
    else:
        assert modes[1] != 0x07 and modes[2] != 0x07 and link.stats()["last_brakes"] == 0


class PlainSock:
    """A socket as nxt-python's Brick needs it (send, recv, close, type, bsize) with no fd."""

    type = "bluetooth"
    bsize = 118

    def __init__(self, brick) -> None:
        self._brick = brick  # kept: a Brick closes its socket when collected

    def send(self, data: bytes) -> None:
        self._brick._sock.send(data)

    def recv(self) -> bytes:
        return self._brick._sock.recv()

    def close(self) -> None:
        self._brick.close()


def test_a_socket_without_fd_uses_blocking_heartbeats(fleet):
    import nxt.brick
    import nxt.locator

    with MockBrickFarm(make_world(fleet), BtTiming.instant()) as farm:
        def connect() -> nxt.brick.Brick:
            b = nxt.locator.find(backends=["devfile"], filename=farm.path("r1"), config=None)
            return nxt.brick.Brick(PlainSock(b))

        link = NxtLink(fleet.robots[0], connect=connect, heartbeat_s=0.05).start()
        try:
            assert wait_for(lambda: link.up and link.stats()["rtt_ms"]["n"] >= 4), link.stats()
            link.command(30, 30)
            assert wait_for(lambda: len(sets(farm.server("r1"))) >= 2)
            assert link.stats()["lease_supported"] is True
        finally:
            link.close()


@pytest.mark.slow
def test_lease_is_extended_between_anchors_and_the_motor_never_coasts(farm, fleet):
    # Between anchors (every 0.2 s) a command is SETOUTPUTSTATE alone: the limit adds to the
    # running target, so the motor keeps running where reset + limit on every command made it
    # reach a zeroed target and coast between the two telegrams. The lease is long (2 s) so
    # that a loaded machine's stall of the link thread is not read as coasting: a lease that
    # runs out stops the motor, as it should, which this test is not about.
    link = link_for(farm, fleet.robots[0], heartbeat_s=60.0, lease_s=2.0)
    server = farm.server("r1")
    brick = server.brick
    world = farm.world
    try:
        link.command(60, 60)
        assert wait_for(lambda: brick.ports[1].running)
        n0 = len(server.applied_log())
        idle_seen = 0
        t_start = time.monotonic()
        for _ in range(50):
            link.command(60, 60)
            time.sleep(0.02)
            world.advance_to(time.monotonic())
            idle_seen += int(world.power[0, LEFT] == 0.0 or world.power[0, RIGHT] == 0.0)
        took_s = time.monotonic() - t_start  # 1 s, longer on a loaded machine
        log = server.applied_log()[n0:]
        resets = sum(a.opcode == 0x21 for a in log)
        limits = [a.tacho_limit for a in log if a.opcode == 0x04]
        assert len(limits) >= 80  # two motors, nearly every command applied
        assert resets <= 2 * (took_s / 0.2 + 2)  # anchors only (one a motor each 0.2 s)
        assert resets < len(limits) / 2  # not one per command
        assert min(limits) >= 1  # never 0, which would mean "run forever"
        assert idle_seen == 0
    finally:
        link.close()


def test_on_held_time_a_link_writes_only_with_a_command_so_flush_counts_it_all(fleet):
    """Held time moves while a link thread sleeps; paced by commands, a heartbeat that fell due
    waits for the next command's turn, and the link is busy until that turn wrote it: the
    count `flush` returns is all it will write before the world moves on."""
    held = [10**12]
    with MockBrickFarm(make_world(fleet), BtTiming.instant()) as farm:
        links = LinkSet([NxtLink(fleet.robots[0], connect=devfile_connector(farm.path("r1")),
                                 heartbeat_s=0.1, clock_ns=lambda: held[0])]).start()
        link = links.links[0]
        try:
            assert wait_for(lambda: link.up), link.stats()
            links.pace_by_commands(True)
            n0 = links.flush()["r1"]
            held[0] += 10**9  # a second of held time: heartbeats and a battery read fell due
            time.sleep(0.3)  # the link thread wakes on its timeouts meanwhile
            assert link.telegrams == n0, "wrote without a command while paced"
            links.command(np.array([[20.0, 20.0]]))
            counted = links.flush()["r1"]
            assert counted > n0
            time.sleep(0.3)
            assert link.telegrams == counted, "wrote after flush had counted"
            # not paced (real time), the same link writes a heartbeat of its own
            links.pace_by_commands(False)
            held[0] += 10**9
            assert wait_for(lambda: link.telegrams > counted, timeout=2.0)
        finally:
            links.close_all()


def test_a_link_on_held_time_waits_longer_for_a_reply_than_on_hardware(fleet):
    """A blocking read's wall-time bound is the reply deadline on hardware; paced by commands
    (held time, where a reply comes only when the world's clock gets there) it is
    HELD_READ_TIMEOUT_S, for every link the held clock paces (fly's, the first-flight check's)."""
    links = LinkSet([NxtLink(r, connect=devfile_connector("/nonexistent"), reply_timeout_s=0.4)
                     for r in fleet.robots[:2]])  # never started: nothing is opened
    assert [link.read_timeout_s for link in links] == [0.4, 0.4]
    links.pace_by_commands(True)
    assert [link.read_timeout_s for link in links] == [HELD_READ_TIMEOUT_S] * 2
    assert HELD_READ_TIMEOUT_S > 0.4
    links.pace_by_commands(False)
    assert [link.read_timeout_s for link in links] == [0.4, 0.4]


def test_a_link_that_cannot_connect_says_when_it_will_try_again_on_its_clock(fleet):
    """While it backs off, a link names the time of its next try (`retry_at_ns`, on its own
    clock), doubling the wait after each failure: on held time the connect step moves on
    without waiting for a link that will not try before then."""
    held = [10**12]
    link = NxtLink(fleet.robots[0], connect=devfile_connector("/nonexistent/brick"),
                   clock_ns=lambda: held[0], backoff_s=(0.1, 2.0)).start()
    try:
        assert wait_for(lambda: link.retry_at_ns is not None), link.stats()
        assert link.retry_at_ns == 10**12 + 100_000_000 and not link.up
        time.sleep(0.1)  # held time stands still: the link does not try again meanwhile
        assert link.retry_at_ns == 10**12 + 100_000_000 and link.connect_failures == 1
        held[0] += 100_000_000
        assert wait_for(lambda: link.retry_at_ns == held[0] + 200_000_000), link.retry_at_ns
        assert link.connect_failures == 2
    finally:
        link.close()
    assert link.retry_at_ns is None
