"""The configuration of brick agents and of the controller that commands them.

An agent's part file is a fleet file (its robots, `nxtform.config`) with an `agent:` section:
its name, the fleet, the one controller it takes commands from, the key file, its Zenoh
endpoints. The controller's hosts file says which robots each agent holds (the others stay on
the controller's own links), with the same fleet, controller, key and endpoints. Every error
names the file, the key and what was expected (exit code 2). Formats: docs/agents.md.
"""

from __future__ import annotations

import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from nxtform.config import FleetConfig, RobotConfig, Section, parse_fleet, read_yaml
from nxtform.errors import ConfigError

NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")  # one chunk of a key expression, no wildcards
ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
MIN_KEY_BYTES = 16
DEFAULT_MAX_AGE_MS = 250  # a command older than this is dropped: the lease's length


@dataclass(frozen=True)
class Link:
    """The Zenoh side of one end: fleet, controller, key, endpoints, how old a command may be."""

    fleet: str
    controller: str
    key: bytes
    key_file: Path
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    max_age_ms: int

    def endpoints(self) -> str:
        """Where this end listens and what it connects to, as its start line says it."""
        return (f"listening on {', '.join(self.listen) or '-'}, connecting to "
                f"{', '.join(self.connect) or '-'}")


@dataclass(frozen=True)
class AgentConfig:
    """A brick agent: its name, its Zenoh side, the robots it holds."""

    name: str
    net: Link
    fleet: FleetConfig


@dataclass(frozen=True)
class HostsConfig:
    """The controller's view: which agent holds which robots (by name)."""

    net: Link
    agents: dict[str, tuple[str, ...]]
    source: str
    # Camera agents whose poses the controller fuses (`nxtform.agents.poses`), by name.
    cameras: tuple[str, ...] = ()

    def remote(self) -> dict[str, str]:
        """Robot name -> the agent that holds it."""
        return {r: a for a, robots in self.agents.items() for r in robots}


def parse_name(sec: Section, key: str) -> str:
    value = sec.string(key)
    if not NAME.match(value):
        raise sec.fail(key, "a name of letters, digits, '_' or '-' (at most 64)", value)
    return value


def _endpoints(sec: Section, key: str) -> tuple[str, ...]:
    value = sec.raw(key, [])
    if not isinstance(value, list):
        raise sec.fail(key, "a list of Zenoh endpoints such as tcp/127.0.0.1:7447", value)
    for item in value:
        m = ENDPOINT.match(item) if isinstance(item, str) else None
        if m is None or not 0 < int(m.group(3)) <= 65535:
            raise sec.fail(key, "Zenoh endpoints <tcp|udp|tls|quic>/<host>:<port 1-65535>, "
                                "e.g. tcp/127.0.0.1:7447", item)
    return tuple(value)


def load_key(path: Path) -> bytes:
    """The fleet's shared secret: hex digits (at least 32) in a file only its owner may read."""
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise ConfigError(f"{path}: key file not found (make one: nxtform agent key "
                          f"{path})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: expected a key file of hex digits: {exc}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{path}: key file readable by others (mode {mode & 0o777:o}): "
                          f"expected mode 600 (chmod 600 {path})")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"{path}: expected at least {2 * MIN_KEY_BYTES} hex digits "
                          f"({MIN_KEY_BYTES} bytes) of key, got {len(text)} characters")
    return key


def parse_link(sec: Section, base: Path) -> Link:
    fleet, controller = parse_name(sec, "fleet"), parse_name(sec, "controller")
    key_file = Path(sec.string("key_file"))
    key_file = key_file if key_file.is_absolute() else base / key_file
    max_age = sec.integer("max_age_ms", DEFAULT_MAX_AGE_MS, min=1, max=10_000)
    return Link(fleet, controller, load_key(key_file), key_file, _endpoints(sec, "listen"),
                _endpoints(sec, "connect"), max_age)


def load_agent(path: str | Path) -> AgentConfig:
    """An agent's part file: `agent:` (name, fleet, controller, key_file, listen, connect,
    max_age_ms) and `robots:` as in a fleet file."""
    top = read_yaml(path)
    sec = top.section("agent")
    name = parse_name(sec, "name")
    net = parse_link(sec, Path(path).parent)
    sec.done()
    rest = Section({k: v for k, v in top.data.items() if k != "agent"}, top.source)
    fleet = parse_fleet(rest)
    if not net.listen and not net.connect:
        raise sec.fail("connect", "an endpoint to connect to or listen on (both are empty)")
    return AgentConfig(name, net, fleet)


def load_hosts(path: str | Path, fleet: FleetConfig) -> HostsConfig:
    """The controller's hosts file, its robots checked against the fleet flown."""
    top = read_yaml(path)
    net = parse_link(top, Path(path).parent)
    agents_sec = top.section("agents")
    agents: dict[str, tuple[str, ...]] = {}
    owner: dict[str, str] = {}
    names = set(fleet.names())
    for agent, robots in agents_sec.items():
        if not isinstance(agent, str) or not NAME.match(agent):
            raise agents_sec.fail(str(agent), "an agent name of letters, digits, '_' or '-'")
        if not isinstance(robots, list) or not robots:
            raise agents_sec.fail(agent, "a list of the robots it holds", robots)
        for r in robots:
            if r not in names:
                raise agents_sec.fail(agent, f"robots of {fleet.source} "
                                             f"({', '.join(sorted(names))})", r)
            if r in owner:
                raise agents_sec.fail(agent, f"robots no other agent holds ({r} is "
                                             f"{owner[r]}'s)", r)
            owner[r] = agent
        agents[agent] = tuple(robots)
    cameras = _cameras(top)
    top.done()
    if not agents:
        raise top.fail("agents", "at least one agent with its robots")
    return HostsConfig(net, agents, str(path), cameras)


def _cameras(top: Section) -> tuple[str, ...]:
    """The hosts file's optional `cameras:`, a list of camera agents' names."""
    value = top.raw("cameras", [])
    if (not isinstance(value, list) or not all(isinstance(c, str) and NAME.match(c)
                                               for c in value)
            or len(set(value)) != len(value)):
        raise top.fail("cameras", "a list of distinct camera agent names (letters, digits, "
                                  "'_' or '-')", value)
    return tuple(value)


# ------------------------------------------------------------------------------ writing


def brick_text(robot: RobotConfig) -> str:
    """The fleet file's `brick:` of a robot."""
    b = robot.brick
    if b.kind == "mock":
        return f"mock:{b.address}"
    if b.kind == "usb":
        return f"usb:{b.address}" if b.address else "usb"
    return b.address


def robot_entry(robot: RobotConfig) -> dict[str, Any]:
    """A robot as a fleet file writes it."""
    return {"name": robot.name, "marker_id": robot.marker_id,
            "marker_size_m": robot.marker_size_m, "marker_height_m": robot.marker_height_m,
            "marker_yaw_deg": robot.marker_yaw_deg, "brick": brick_text(robot),
            "left_port": robot.left_port, "right_port": robot.right_port,
            "motor_direction": robot.motor_direction, "wheel_radius_m": robot.wheel_radius_m,
            "track_m": robot.track_m, "radius_m": robot.radius_m}


def link_entry(net: Link) -> dict[str, Any]:
    return {"fleet": net.fleet, "controller": net.controller, "key_file": str(net.key_file),
            "listen": list(net.listen), "connect": list(net.connect),
            "max_age_ms": net.max_age_ms}


def write_part_file(path: Path, name: str, net: Link, robots: list[RobotConfig]) -> None:
    """An agent's part file (`load_agent` reads it back)."""
    doc = {"agent": {"name": name, **link_entry(net)},
           "robots": [robot_entry(r) for r in robots]}
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def write_hosts_file(path: Path, hosts: HostsConfig) -> None:
    """A controller's hosts file (`load_hosts` reads it back)."""
    doc: dict[str, Any] = {**link_entry(hosts.net),
                           "agents": {a: list(r) for a, r in hosts.agents.items()}}
    if hosts.cameras:
        doc["cameras"] = list(hosts.cameras)
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def write_key(path: Path, nbytes: int = 32) -> None:
    """A new random key, mode 600, never over an existing file."""
    import os
    import secrets

    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(secrets.token_hex(nbytes) + "\n")
