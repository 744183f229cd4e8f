"""The mock brick, driven by nxt-python itself through its devfile backend on a real pty."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator

import nxt.brick
import nxt.error
import nxt.locator
import nxt.motor
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nxt.motor import Mode, Port, RegulationMode, RunState
from nxt.telegram import CODES, Opcode, Telegram
from support import wait_for

from hw_mock.brick import BtTiming, MockBrickFarm, MockBrickServer, make_world
from hw_mock.firmware import MockBrick
from hw_mock.world import LEFT, RobotBody, World
from nxtform.config import mock_fleet


@pytest.fixture
def farm() -> Iterator[MockBrickFarm]:
    with MockBrickFarm(make_world(mock_fleet(2)), BtTiming.instant()) as f:
        yield f


@pytest.fixture
def brick(farm: MockBrickFarm) -> Iterator[nxt.brick.Brick]:
    b = nxt.locator.find(backends=["devfile"], filename=farm.path("r1"), config=None)
    yield b
    b.close()


def last_applied(server: MockBrickServer, opcode: int) -> bytes:
    assert wait_for(lambda: any(a.opcode == opcode for a in server.applied_log()))
    return [a.telegram for a in server.applied_log() if a.opcode == opcode][-1]


def raw_request(brick: nxt.brick.Brick, telegram: bytes) -> bytes:
    """Send bytes as they are and read one framed reply with nxt-python's own socket."""
    with brick._lock:
        brick._sock.send(telegram)
        return brick._sock.recv()


# ------------------------------------------------------------------------------ bytes on the wire


def test_motor_commands_reach_the_mock_byte_exact(farm, brick):
    server = farm.server("r1")
    motor = nxt.motor.Motor(brick, Port.B)
    motor.run(50)
    assert last_applied(server, 0x04) == bytes.fromhex("8004013201010020" "00000000")
    motor.brake()
    assert wait_for(lambda: server.applied_log()[-1].telegram[3] == 0)
    assert server.applied_log()[-1].telegram == bytes.fromhex("8004010007010020" "00000000")
    motor.idle()
    assert wait_for(lambda: server.applied_log()[-1].telegram[4] == 0)
    assert server.applied_log()[-1].telegram == bytes.fromhex("8004010000000000" "00000000")


def test_output_state_decodes_and_counts_follow_the_shaft(farm, brick):
    world = farm.world
    motor = nxt.motor.Motor(brick, Port.C)
    motor.run(-70)
    time.sleep(0.3)
    _, power, mode, reg, turn, run, limit, tacho, block, rot = brick.get_output_state(Port.C)
    shaft = world.shaft_angle_deg(0, 1)
    assert (power, mode, reg, turn, run, limit) == (
        -70, Mode.ON, RegulationMode.SPEED, 0, RunState.RUNNING, 0)
    assert tacho < -50 and tacho == block == rot
    assert abs(tacho - shaft) < 40  # the world moved on a little after the reply
    brick.reset_motor_position(Port.C, True)  # BlockTachoCount only
    _, _, _, _, _, _, _, tacho2, block2, rot2 = brick.get_output_state(Port.C)
    assert abs(block2) < abs(tacho2) and abs(rot2) >= abs(tacho2)
    brick.reset_motor_position(Port.C, False)  # RotationCount only
    *_, tacho3, _block3, rot3 = brick.get_output_state(Port.C)
    assert abs(rot3) < abs(tacho3)


def test_battery_keepalive_device_info_and_tone(farm, brick):
    assert brick.get_battery_level() == 7800
    assert brick.keep_alive() == 10 * 60000
    name, address, quality, flash = brick.get_device_info()
    assert (name, address, quality, flash) == ("r1", "00:16:53:00:00:00", (0, 0, 0, 0), 40000)
    reply = raw_request(brick, bytes([0x01, 0x9B]))
    assert len(reply) == 33 and reply[:3] == bytes([0x02, 0x9B, 0x00])
    brick.play_tone(440, 200)
    assert wait_for(lambda: len(farm.server("r1").brick.tones) == 1)
    assert (farm.server("r1").brick.tones[0].frequency_hz, farm.server("r1").brick.tones[0]
            .duration_ms) == (440, 200)


def test_firmware_version_answers_as_lego_1_29_byte_exact(brick):
    # GET FIRMWARE VERSION (system 0x88): status, protocol minor, major, firmware minor, major.
    assert raw_request(brick, bytes([0x01, 0x88])) == bytes([0x02, 0x88, 0x00, 124, 1, 29, 1])
    assert brick.get_firmware_version() == ((1, 124), (1, 29))


def test_find_by_host_uses_device_info(farm):
    b = nxt.locator.find(backends=["devfile"], filename=farm.path("r2"), host="00:16:53:00:00:01",
                         config=None)
    assert b.get_device_info()[0] == "r2"
    b.close()
    with pytest.raises(nxt.locator.BrickNotFoundError):
        nxt.locator.find(backends=["devfile"], filename=farm.path("r2"),
                         host="00:16:53:00:00:09", config=None)


# ------------------------------------------------------------------------------ errors


def test_bad_ports_answer_out_of_range(brick):
    t = Telegram(Opcode.DIRECT_SET_OUT_STATE)  # with a reply, so the status comes back
    t.add_u8(5)
    t.add_bytes(bytes(10))
    with pytest.raises(nxt.error.DirectProtocolError) as err:
        brick._cmd(t)
    assert err.value is CODES[0xC0]
    assert raw_request(brick, bytes([0x00, 0x06, 0x07])) == bytes([0x02, 0x06, 0xC0]) + bytes(22)
    for op, payload in ((0x0A, bytes([3, 1])), (0x21, bytes([9]))):
        assert raw_request(brick, bytes([0x00, op]) + payload) == bytes([0x02, op, 0xC0])


def test_unknown_opcode_raises_nxt_pythons_own_error(brick):
    with pytest.raises(nxt.error.DirectProtocolError, match="unknown command opcode"):
        brick.get_current_program_name()
    assert raw_request(brick, bytes([0x00, 0x55])) == bytes([0x02, 0x55, 0xBE])


def test_no_reply_flag_suppresses_error_replies(brick):
    with brick._lock:
        brick._sock.send(bytes([0x80, 0x04, 0x09]) + bytes(10))  # bad port, no reply wanted
        brick._sock.send(bytes([0x80, 0x55]))  # unknown opcode, no reply wanted
    assert brick.get_battery_level() == 7800  # the first reply that comes is this one


def test_short_packet_reads_stale_bytes_of_the_previous_telegram(brick):
    full = raw_request(brick, bytes([0x00, 0x06, 0x02]))
    short = raw_request(brick, bytes([0x00, 0x06]))
    assert full[:4] == bytes([0x02, 0x06, 0x00, 0x02])
    assert short[:4] == bytes([0x02, 0x06, 0x00, 0x02]) and len(short) == 25


def test_unknown_update_reset_count_on_older_firmware():
    world = make_world(mock_fleet(1))
    with MockBrickFarm(world, BtTiming.instant(), lease_opcode=False) as farm:
        b = nxt.locator.find(backends=["devfile"], filename=farm.path("r1"), config=None)
        assert raw_request(b, bytes([0x00, 0x21, 0x01])) == bytes([0x02, 0x21, 0xBE])
        b.close()


# ------------------------------------------------------------------------------ firmware rules


class FakeClock:
    """A clock the test moves by hand, so the world's motion is exact."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def fw_brick() -> tuple[MockBrick, World, FakeClock]:
    clock = FakeClock()
    world = World([RobotBody("r1")], [[0.0, 0.0, 0.0]], seed=3, t0=0.0)
    return MockBrick(world, 0, clock=clock), world, clock


def set_out(port: int, power: int, limit: int, mode: int = 0x01, rs: int = 0x20) -> bytes:
    return struct.pack("<BBBbBBbBI", 0x80, 0x04, port, power, mode, 0, 0, rs, limit)


def out_state(b: MockBrick, port: int) -> tuple:
    reply = b.handle(bytes([0x00, 0x06, port]))
    assert reply is not None
    return struct.unpack("<BBBBbBBbBIiii", reply)


def test_tacho_limit_stops_the_motor_after_its_degrees_and_coasts():
    b, world, clock = fw_brick()
    b.handle(set_out(1, 60, 180))
    clock.t = 3.0
    state = out_state(b, 1)
    tacho = state[10]
    assert 180 <= tacho < 260  # reached the target, then coasted a little
    assert state[8] == 0x00 and state[9] == 180  # run state IDLE, limit as sent
    assert world.power[0, LEFT] == 0.0
    clock.t = 4.0
    assert out_state(b, 1)[10] == tacho  # at rest


def test_limits_add_to_the_running_target_and_limit_zero_reanchors():
    b, _, clock = fw_brick()
    b.handle(set_out(1, 60, 0))  # run forever: the target follows the count
    clock.t = 0.5
    start = out_state(b, 1)[10]
    b.handle(set_out(1, 60, 100))
    b.handle(set_out(1, 60, 100))  # adds: 200 from where it was
    clock.t = 3.0
    moved = out_state(b, 1)[10] - start
    assert 200 <= moved < 260


def test_negative_power_subtracts_the_limit():
    b, _, clock = fw_brick()
    b.handle(set_out(2, -60, 150))
    clock.t = 3.0
    assert -230 < out_state(b, 2)[10] <= -150


def test_update_reset_count_then_limit_is_a_lease_from_where_the_motor_is():
    b, _, clock = fw_brick()
    for _ in range(20):  # renewals every 20 ms keep it running
        b.handle(bytes([0x80, 0x21, 0x01]))
        b.handle(set_out(1, 60, 200))
        clock.t += 0.02
        assert out_state(b, 1)[8] == 0x20
    assert out_state(b, 1)[10] < 40  # TachoCount counts from the last reset
    clock.t += 3.0
    final = out_state(b, 1)[10]
    assert 200 <= final < 260 and out_state(b, 1)[8] == 0x00
    reply = b.handle(bytes([0x00, 0x21, 0x01]))
    assert reply == bytes([0x02, 0x21, 0x00]) and out_state(b, 1)[10] == 0


def test_without_limit_the_motor_keeps_running():
    b, _, clock = fw_brick()
    b.handle(set_out(1, 60, 0))
    clock.t = 3.0
    assert out_state(b, 1)[8] == 0x20 and out_state(b, 1)[10] > 1000


# ------------------------------------------------------------------------------ timing, faults


def test_bluetooth_timing_bounds_from_below():
    world = make_world(mock_fleet(1))
    timing = BtTiming(latency_s=0.02, msg_cost_s=0.005, rtt_s=0.08)
    with MockBrickFarm(world, timing) as farm:
        b = nxt.locator.find(backends=["devfile"], filename=farm.path("r1"), config=None)
        t0 = time.monotonic()
        b.get_battery_level()
        assert time.monotonic() - t0 >= 0.08
        b.play_tone(300, 10)
        assert wait_for(lambda: len(farm.server("r1").applied_log()) >= 2)
        a = farm.server("r1").applied_log()[-1]
        assert a.t_applied - a.t_arrival >= 0.025 - 1e-4
        b.close()


def test_many_bricks_each_on_its_own_pty():
    world = make_world(mock_fleet(4))
    with MockBrickFarm(world, BtTiming.instant()) as farm:
        assert len(set(farm.paths().values())) == 4
        for name, path in farm.paths().items():
            b = nxt.locator.find(backends=["devfile"], filename=path, config=None)
            assert b.get_device_info()[0] == name
            b.close()


def test_faults_seen_by_nxt_python(farm):
    server, world = farm.server("r1"), farm.world
    b = nxt.locator.find(backends=["devfile"], filename=server.path, config=None)
    nxt.motor.Motor(b, Port.B).run(80)
    assert wait_for(lambda: world.power[0, LEFT] == 80.0)
    server.drop()
    with pytest.raises(OSError):
        b.get_battery_level()
    b.close()
    server.restore()
    b = nxt.locator.find(backends=["devfile"], filename=server.path, config=None)
    assert b.get_battery_level() == 7800
    assert world.power[0, LEFT] == 80.0  # a dropped link does not stop the brick
    server.garbage(7)
    with pytest.raises((nxt.error.ProtocolError, struct.error)):
        b.get_battery_level()
    b.close()
    server.switch_off()
    assert not world.enabled[0] and world.power[0, LEFT] == 0.0
    with pytest.raises(nxt.locator.BrickNotFoundError):
        nxt.locator.find(backends=["devfile"], filename=server.path, config=None)
    server.switch_on()
    b = nxt.locator.find(backends=["devfile"], filename=server.path, config=None)
    *_, tacho, block, rot = b.get_output_state(Port.B)
    assert (tacho, block, rot) == (0, 0, 0)  # a power cycle loses the counters
    b.close()


@settings(max_examples=12, deadline=None)
@given(power=st.integers(30, 100), sign=st.sampled_from([1, -1]), limit=st.integers(1, 360),
       port=st.sampled_from([1, 2]))
def test_any_limit_stops_after_its_degrees_plus_a_coast(power, sign, limit, port):
    b, world, clock = fw_brick()
    b.handle(set_out(port, sign * power, limit))
    clock.t = 2.5
    moved = sign * out_state(b, port)[10]
    motor = port - 1
    coast = world.hidden.gain_dps_per_power[0, motor] * power * world.hidden.lag_s[0, motor]
    assert limit <= moved <= limit + 1.5 * coast + 2
    assert out_state(b, port)[8] == 0x00  # run state IDLE after the limit stop
