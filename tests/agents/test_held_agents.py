"""Brick agents on held time (`fly --dry-run --fast --agents 2`): the world moves only once
each agent has said what its links wrote, the agents' links stamp what the world delivers with
the time it moves to, and they settle their connecting links before and after time moves as the
controller settles its own (`nxtform.agents.held`), so a flight through two agent processes,
with a robot's brick lost and restored on the way, is the flight on the controller's own links,
byte for byte, even beside a busy process. And the clock ops themselves: an agent's clock
stands where the controller puts it, never goes back, and runs on from the world's time when it
is let go."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import BUSY, finish

from nxtform.agents import wire
from nxtform.agents.held import AgentClock, act, answer
from nxtform.config import load_fleet
from nxtform.drive.nxt_link import LinkSet, NxtLink

ROOT = Path(__file__).resolve().parents[2]
FLIGHT = ["--mission", str(Path(__file__).resolve().parent / "missions" / "held_loss.yaml"),
          "--seed", "2"]


def _fly(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--quiet", "--out",
         str(out), *FLIGHT, *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_a_fast_run_through_two_agents_losing_a_robot_is_the_run_on_own_links(tmp_path):
    own, through = tmp_path / "own", tmp_path / "agents"
    code, err = finish(_fly(own), 120)
    assert code == 0, err[-3000:]
    busy = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        code, err = finish(_fly(through, "--agents", "2"), 180)
    finally:
        busy.kill()
        busy.wait()
    assert code == 0, err[-3000:]
    for name in ("truth.csv", "telemetry.csv"):
        a, b = (out.joinpath(name).read_bytes() for out in (own, through))
        assert len(a) > 1000 and a == b, name
    s = json.loads((through / "summary.json").read_text())
    assert s["agents"]["hosts"] == {"agent-1": ["r1", "r2"], "agent-2": ["r3", "r4"]}
    assert s["lockstep"]["flush_timeouts"] == s["lockstep"]["barrier_timeouts"] == 0
    assert s["lockstep"]["setup_advances"] > 0  # the agents' links connected on held time
    assert s["links"]["r3"]["reconnects"] >= 1  # r3's link, on agent-2, came back
    assert s["links"]["r3"]["agent"]["name"] == "agent-2"
    for k in (1, 2):  # each agent said so at start, and braked as it ended
        log = (through / f"agent-{k}.log").read_text()
        assert "the world's clock is held" in log and "motors braked" in log, log


def test_the_agents_clock_stands_where_it_is_put_and_runs_on_from_the_worlds_time():
    clock = AgentClock()
    t0 = time.monotonic_ns()
    assert not clock.held and clock.now_ns() >= t0
    clock.hold(5_000_000_000)
    time.sleep(0.01)
    assert clock.held and clock.now_ns() == 5_000_000_000
    clock.hold(4_000_000_000)  # an op of an earlier time: never back
    assert clock.now_ns() == 5_000_000_000
    clock.hold(5_033_333_333)
    assert clock.now_ns() == 5_033_333_333
    clock.run_free(7_000_000_000)
    a = clock.now_ns()
    time.sleep(0.02)
    b = clock.now_ns()
    assert not clock.held and 7_000_000_000 <= a < 7_010_000_000 and b - a >= 20_000_000


def test_clock_ops_pace_the_links_and_answer_what_they_wrote():
    robots = load_fleet(ROOT / "configs/fleet.yaml").robots[:2]
    clock = AgentClock()
    links = LinkSet([NxtLink(r, connect=lambda: None, clock_ns=clock.now_ns) for r in robots])
    op = wire.ClockOp("fly", "a1", 11, "hold", 2_000_000_000)
    assert act(op, links, clock) == {}  # nothing up yet, nothing written
    try:
        assert links.paced and all(link.paced_by_commands for link in links)
        assert clock.now_ns() == 2_000_000_000
        assert all(link._thread is not None for link in links)  # held time began: they connect
        body = answer("a1", 12, op, {}, links)
        assert body["of"] == 11 and body["op"] == "hold" and set(body["links"]) == {"r1", "r2"}
        act(wire.ClockOp("fly", "a1", 13, "flush", 2_033_333_333), links, clock)
        assert clock.now_ns() == 2_033_333_333
        act(wire.ClockOp("fly", "a1", 14, "free", 2_050_000_000), links, clock)
        assert not links.paced and not clock.held
    finally:
        links.close_all(0.5)


def test_a_clock_op_is_signed_parsed_and_never_taken_for_a_command():
    key = bytes(range(32))
    k = wire.cmd_key("lab", "a1")
    op = wire.ClockOp("ctl", "a1", time.time_ns(), "flush", 123)
    payload = wire.encode(op.body())
    body = wire.Guard(key, 250_000_000).open(k, payload, wire.sign(key, k, payload))
    assert wire.ClockOp.parse(body) == op
    assert wire.Command.parse(body) is None
    for bad in ({"op": "jump"}, {"t_ns": -1}, {"t_ns": 1.5}, {"t_ns": True}):
        assert wire.ClockOp.parse({**op.body(), **bad}) is None
    cmd = wire.Command("ctl", "a1", op.seq + 1, ("r1",), ((10, 10),)).body()
    assert wire.ClockOp.parse(cmd) is None
    g = wire.Guard(key, 250_000_000)
    old = time.time_ns() - 10 * 250_000_000
    assert g.fresh(old) is None and g.rejected["stale"] == 1
    assert g.fresh(old, check_age=False) is not None  # held time: order alone
    assert g.fresh(old, check_age=False) is None and g.rejected["replay"] == 1
