"""A brick agent takes commands only from its controller: real Zenoh sessions on loopback, a
real agent process over a real world's mock bricks. Forged (wrong key), replayed, stale and
foreign commands are dropped and counted; good ones drive the robots; bad input is one line and
exit code 2; the wire format's checks alone."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import finish, slack, start_test_world, wait_for

from nxtform.agents import wire
from nxtform.agents.agent import LEASE_MODEL, LEASE_S
from nxtform.agents.hosts import HostsConfig, Link, load_key, write_key, write_part_file
from nxtform.agents.remote import AgentLinks
from nxtform.agents.session import free_tcp_endpoint, open_session
from nxtform.config import load_fleet
from nxtform.simlink.world import stop_world, world_request

ROOT = Path(__file__).resolve().parents[2]


def test_the_wire_drops_forged_replayed_and_stale_messages():
    key = bytes(range(32))
    g = wire.Guard(key, max_age_ns=250_000_000)
    k = wire.cmd_key("lab", "a1")
    seq = time.time_ns()
    body = wire.encode(wire.Command("ctl", "a1", seq, ("r1",), ((10, -10),)).body())
    assert g.open(k, body, wire.sign(b"x" * 32, k, body)) is None  # another key
    assert g.open(wire.cmd_key("lab", "a2"), body, wire.sign(key, k, body)) is None  # moved
    assert g.open(k, body + b" ", wire.sign(key, k, body)) is None  # altered
    assert g.rejected["mac"] == 3
    opened = g.open(k, body, wire.sign(key, k, body))
    assert wire.Command.parse(opened).powers == ((10, -10),)
    assert g.fresh(seq) is not None and g.fresh(seq) is None  # the same twice: a replay
    assert g.rejected["replay"] == 1 and g.accepted == 1
    fresh_guard = wire.Guard(key, max_age_ns=250_000_000)  # none taken yet: age alone decides
    assert fresh_guard.fresh(time.time_ns() - 300_000_000) is None  # older than 250 ms
    assert fresh_guard.fresh(time.time_ns() + 300_000_000) is None  # from the future
    assert fresh_guard.rejected["stale"] == 2
    bad = wire.encode({"v": 1, "seq": seq + 5, "ctl": "ctl", "agent": "a1", "robots": ["r1"],
                       "powers": [[500, 0]]})
    assert wire.Command.parse(g.open(k, bad, wire.sign(key, k, bad))) is None


def test_the_agents_lease_is_the_controllers():
    from nxtform.runtime import whole_loop

    assert whole_loop.LEASE_S == LEASE_S and whole_loop.LEASE_MODEL == LEASE_MODEL


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("world")
    proc, info = start_test_world(d, robots=2, seed=1)
    yield info, d / "world.json"
    stop_world(proc)


def _agent(tmp: Path, world_json: Path, endpoint: str, listen: str
           ) -> tuple[subprocess.Popen, Link]:
    """An agent process for r1, r2 connecting to `endpoint` and listening on `listen` (where
    the rogue reaches it: peers do not forward for each other)."""
    write_key(tmp / "k.key")
    key = load_key(tmp / "k.key")
    net = Link("lab", "ctl", key, tmp / "k.key", (listen,), (endpoint,), 250)
    write_part_file(tmp / "a1.yaml", "a1", net, list(load_fleet(ROOT / "configs/fleet.yaml")
                                                      .robots[:2]))
    env = {**os.environ, "NXTFORM_WORLD": str(world_json)}
    proc = subprocess.Popen([sys.executable, "-m", "nxtform", "agent", "bricks", "--fleet",
                             str(tmp / "a1.yaml"), "--dry-run"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, Link("lab", "ctl", key, tmp / "k.key", (endpoint,), (), 250)


def _driving(info) -> bool:
    return bool(np.any(world_request(info, {"cmd": "status"})["driving"]))


def _publish(session, key: bytes, body: dict) -> bytes:
    k = wire.cmd_key("lab", "a1")
    payload = wire.encode(body)
    session.put(k, payload, attachment=wire.sign(key, k, payload))
    return payload


@pytest.mark.slow
def test_only_the_named_controller_drives_the_agents_robots(world, tmp_path):
    info, world_json = world
    endpoint = free_tcp_endpoint()
    session = open_session((endpoint,), (), "test controller")
    agent_ep = free_tcp_endpoint()
    proc, net = _agent(tmp_path, world_json, endpoint, agent_ep)
    links = AgentLinks(HostsConfig(net, {"a1": ("r1", "r2")}, "test"), ["r1", "r2"],
                       session).start()
    try:
        assert wait_for(lambda: links.up_mask().all(), 30.0), proc.stderr
        rogue = open_session((), (agent_ep,), "rogue")
        time.sleep(0.5)  # its session meets the agent's
        forged = {"v": 1, "ctl": "ctl", "agent": "a1", "robots": ["r1", "r2"],
                  "powers": [[80, 80], [80, 80]]}
        other = dict(forged, ctl="intruder")
        t_end, n = time.monotonic() + 1.5, 0
        while time.monotonic() < t_end:  # a stream of each kind, at 30 Hz
            n += 1
            _publish(rogue, b"\x01" * 32, {**forged, "seq": time.time_ns()})  # wrong key
            _publish(rogue, net.key, {**other, "seq": time.time_ns()})  # not its controller
            _publish(rogue, net.key, {**forged, "seq": time.time_ns() - 400_000_000})  # stale
            assert not _driving(info)
            time.sleep(1 / 30)
        # the real controller: driven; a captured command replayed: dropped
        good = wire.Command("ctl", "a1", links.seq.next(), ("r1", "r2"), ((60, 60), (60, 60)))
        payload = _publish(session, net.key, good.body())
        # Commanded at 30 Hz until the world's bricks drive: within 20 ticks on a quiet
        # machine; on a loaded one the agent's process may stall for longer.
        t_end = time.monotonic() + 5.0 * slack()
        for _ in range(20):
            links.command(np.array([[60, 60], [60, 60]]))
            time.sleep(1 / 30)
        while not _driving(info) and time.monotonic() < t_end:
            links.command(np.array([[60, 60], [60, 60]]))
            time.sleep(1 / 30)
        assert _driving(info)
        k = wire.cmd_key("lab", "a1")
        rogue.put(k, payload, attachment=wire.sign(net.key, k, payload))
        links.stop_all()
        assert wait_for(lambda: not _driving(info), 1.0 * slack())

        def rejected() -> dict:
            st = links.last_state.get("a1", {})
            return st.get("rejected", {})

        assert wait_for(lambda: rejected().get("replay", 0) >= 1, 2.0), rejected()
        r = rejected()
        assert r["mac"] == n and r["foreign"] == n and r["stale"] == n, (n, r)
        rogue.close()
    finally:
        links.close_all()
        proc.terminate()
        code, err = finish(proc, 10)
    assert code == 0, err
    assert "only from controller 'ctl'" in err and "motors braked" in err


def test_bad_agent_input_is_one_line_and_exit_2(tmp_path):
    key = tmp_path / "k.key"
    key.write_text("abcd\n")
    key.chmod(0o600)
    net = Link("lab", "ctl", b"", key, (), ("tcp/127.0.0.1:7447",), 250)
    fleet = load_fleet(ROOT / "configs/fleet.yaml")
    write_part_file(tmp_path / "p.yaml", "a1", net, list(fleet.robots[:1]))

    def agent(*args: str) -> tuple[int, str]:
        p = subprocess.run([sys.executable, "-m", "nxtform", "agent", "bricks", *args],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
        return p.returncode, p.stderr.strip()

    code, err = agent("--fleet", str(tmp_path / "p.yaml"))
    assert code == 2 and len(err.splitlines()) == 1 and "expected at least 32 hex" in err
    key.write_text("ab" * 32)
    key.chmod(0o644)
    code, err = agent("--fleet", str(tmp_path / "p.yaml"))
    assert code == 2 and "chmod 600" in err, err
    key.chmod(0o600)
    code, err = agent("--fleet", str(tmp_path / "p.yaml"))  # a mock brick, no --dry-run
    assert code == 2 and "mock brick" in err, err
    text = (tmp_path / "p.yaml").read_text().replace("tcp/127.0.0.1:7447", "tcp/127.0.0.1:99999")
    (tmp_path / "p.yaml").write_text(text)
    code, err = agent("--fleet", str(tmp_path / "p.yaml"), "--dry-run")
    assert code == 2 and "connect" in err and "99999" in err, err


def test_fly_refuses_agents_it_cannot_fly_with_one_line_and_exit_2(tmp_path):
    def fly(*args: str) -> tuple[int, str]:
        p = subprocess.run([sys.executable, "-m", "nxtform", "fly", *args], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        return p.returncode, p.stderr.strip()

    code, err = fly("--dry-run", "--sim", "direct", "--agents", "2")
    assert code == 2 and "not with --sim direct" in err and len(err.splitlines()) == 1
    code, err = fly("--agents", "2")
    assert code == 2 and "need --dry-run" in err
    write_key(tmp_path / "k.key")
    (tmp_path / "hosts.yaml").write_text(
        "fleet: lab\ncontroller: ctl\nkey_file: k.key\nlisten: [tcp/127.0.0.1:7447]\n"
        "agents: {a1: [r1, r99]}\n")
    code, err = fly("--dry-run", "--hosts", str(tmp_path / "hosts.yaml"))
    assert code == 2 and "r99" in err and "hosts.yaml" in err and len(err.splitlines()) == 1
