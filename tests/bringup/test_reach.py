"""Each fleet brick's row, against mock bricks driven by nxt-python over real ptys."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator

import pytest

from hw_mock.brick import BtTiming, MockBrickFarm, make_world
from nxtform.bringup import reach
from nxtform.bringup.rows import Row
from nxtform.config import BrickAddress, mock_fleet
from nxtform.drive.nxt_link import devfile_connector

FLEET = mock_fleet(2)


@pytest.fixture
def farm() -> Iterator[MockBrickFarm]:
    with MockBrickFarm(make_world(FLEET), BtTiming.instant()) as f:
        yield f


def connectors(farm: MockBrickFarm) -> dict:
    return {name: devfile_connector(path) for name, path in farm.paths().items()}


def test_every_brick_reports_battery_firmware_and_lease(farm):
    farm.server("r2").brick.info.battery_mv = 8123
    rows = reach.brick_rows(FLEET, connectors(farm), timeout_s=5.0)
    assert [r.check for r in rows] == ["brick r1", "brick r2"] and all(r.ok for r in rows)
    assert rows[0].detail.startswith("battery 7.80 V, firmware 1.29 (protocol 1.124), lease")
    assert rows[1].detail.startswith("battery 8.12 V")


def test_firmware_without_the_lease_opcode_says_flash_1_29():
    with MockBrickFarm(make_world(FLEET), BtTiming.instant(), lease_opcode=False) as farm:
        farm.server("r1").brick.info.firmware_version = (1, 5)
        rows = reach.brick_rows(FLEET, connectors(farm), timeout_s=5.0)
    assert not rows[0].ok and "firmware 1.05" in rows[0].detail and "0x21" in rows[0].detail
    assert "LEGO firmware 1.29" in rows[0].fix


def test_low_battery_says_charge(farm):
    farm.server("r1").brick.info.battery_mv = 6100
    row = reach.brick_rows(FLEET, connectors(farm), timeout_s=5.0)[0]
    assert not row.ok and "battery 6.10 V" in row.detail and "batteries" in row.fix


def test_unreachable_brick_gives_the_connect_errors_own_line(farm, tmp_path):
    conns = connectors(farm)
    conns["r2"] = devfile_connector(str(tmp_path / "rfcomm7"))
    rows = reach.brick_rows(FLEET, conns, timeout_s=5.0)
    assert rows[0].ok and not rows[1].ok
    assert "no device file" in rows[1].detail and "rfcomm bind" in rows[1].fix


def test_a_hung_connect_ends_at_the_deadline(farm):
    release = threading.Event()
    conns = connectors(farm)
    conns["r1"] = lambda: release.wait(30) and None  # a connect that never returns in time
    t0 = time.monotonic()
    rows = reach.brick_rows(FLEET, conns, timeout_s=0.8)
    release.set()
    assert time.monotonic() - t0 < 2.0
    assert not rows[0].ok and "no answer within 0.8 s" in rows[0].detail and rows[1].ok


def test_a_mock_brick_on_hardware_says_dry_run():
    robot = FLEET.robots[0]
    row = reach.hardware_connector(robot, 5.0)
    assert isinstance(row, Row) and not row.ok and "--dry-run" in row.fix
    bt = dataclasses.replace(robot, brick=BrickAddress("bluetooth", "00:16:53:01:02:03"))
    assert callable(reach.hardware_connector(bt, 5.0))
