"""What camera agents publish: each frame's poses on the shared floor frame, signed.

A camera agent (`nxtform agent camera`) tracks the markers in its own camera's frames and
publishes, for every frame it tracked, the robots it measured in it, on the floor frame every
camera of the fleet is calibrated to, with the frame's capture time in integer ns and its index;
a frame in which it measured nothing is published too (an empty `robots`), so a receiver knows
the frame was looked at. Signed and checked as the brick agents' messages are
(`nxtform.agents.wire`: HMAC-SHA256 over key expression and payload, `seq` newer and fresh).
Formats: docs/agents.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nxtform.agents import wire
from nxtform.agents.hosts import Link, parse_link, parse_name
from nxtform.config import MarkerFleet, Section, parse_markers, read_yaml


def poses_key(fleet: str, camera: str) -> str:
    """Camera agent -> anyone: one message per frame it tracked."""
    return f"{wire.ROOT}/{fleet}/camera/{camera}/poses"


def camera_alive_key(fleet: str, camera: str) -> str:
    """The camera agent's liveliness token."""
    return f"{wire.ROOT}/{fleet}/camera/{camera}/alive"


@dataclass(frozen=True)
class Sighting:
    """One robot measured in one frame: floor pose (m, rad), the camera's 1-sigma (m) and the
    tracker's velocity estimate (m/s, m/s, rad/s), for predicting it to another time."""

    x: float
    y: float
    theta: float
    sigma_m: float
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0

    def values(self) -> list[float]:
        return [self.x, self.y, self.theta, self.sigma_m, self.vx, self.vy, self.omega]


CAPTURE_CLOCKS = ("host", "wall")


@dataclass(frozen=True)
class PoseFrame:
    """One frame of one camera: its index on the camera's grid, capture time, the sightings.
    `clock` says what the capture time is on: `host`, the camera's host's own clock (a dry
    run's world clock, or `time.monotonic()`: comparable on one host only), or `wall`, the
    host's wall clock (`time.time_ns()`: comparable across hosts kept in step by chrony or
    PTP)."""

    camera: str
    seq: int
    frame: int
    t_capture_ns: int
    robots: dict[str, Sighting]
    clock: str = "host"

    def body(self) -> dict[str, Any]:
        return {"v": wire.PROTOCOL, "camera": self.camera, "seq": self.seq, "frame": self.frame,
                "t_ns": self.t_capture_ns, "clock": self.clock,
                "robots": {n: s.values() for n, s in self.robots.items()}}

    @staticmethod
    def parse(body: dict[str, Any]) -> PoseFrame | None:
        """The frame in a signed body, or None when it is not one (malformed)."""
        cam, frame, t_ns, robots = (body.get("camera"), body.get("frame"), body.get("t_ns"),
                                    body.get("robots"))
        clock = body.get("clock", "host")
        if (not isinstance(cam, str) or not _int(frame) or not _int(t_ns)
                or not isinstance(robots, dict) or clock not in CAPTURE_CLOCKS):
            return None
        out = {}
        for name, v in robots.items():
            if (not isinstance(v, list) or len(v) != 7
                    or not all(isinstance(c, int | float) and not isinstance(c, bool)
                               and math.isfinite(c) for c in v) or not v[3] > 0):
                return None
            out[name] = Sighting(*(float(c) for c in v))
        return PoseFrame(cam, body["seq"], frame, t_ns, out, clock)


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class CameraAgentConfig:
    """A camera agent: its name, its Zenoh side, the markers it tracks."""

    name: str
    net: Link
    markers: MarkerFleet


def load_camera_agent(path: str | Path) -> CameraAgentConfig:
    """A camera agent's part file: `agent:` as a brick agent's (name, fleet, controller,
    key_file, listen, connect, max_age_ms) and `robots:` with their markers (a fleet file, or
    one of marker keys only)."""
    top = read_yaml(path)
    sec = top.section("agent")
    name = parse_name(sec, "name")
    net = parse_link(sec, Path(path).parent)
    sec.done()
    if not net.listen and not net.connect:
        raise sec.fail("connect", "an endpoint to connect to or listen on (both are empty)")
    markers = parse_markers(Section({k: v for k, v in top.data.items() if k != "agent"},
                                    top.source))
    return CameraAgentConfig(name, net, markers)
