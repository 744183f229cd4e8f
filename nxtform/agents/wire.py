"""What brick agents and their controller say to each other: key expressions, payloads, MACs.

Every payload is compact JSON (UTF-8, Zenoh encoding application/json) signed with HMAC-SHA256
of the fleet's shared key over `key expression + "\\n" + payload`; the MAC travels as the
sample's attachment, `hmac-sha256=<64 hex digits>`, so anyone may read the payload but only a
holder of the key can write one that is taken. Every message carries `seq`, the sender's
wall-clock time in integer ns, strictly increasing: a receiver drops what is not newer than the
last it took (a replay) or further than `max_age_ns` from its own clock (stale, or a clock
off). docs/agents.md.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

PROTOCOL = 1
ROOT = "nxtform"
MAC_PREFIX = b"hmac-sha256="
ENCODING = "application/json"


def cmd_key(fleet: str, agent: str) -> str:
    """Controller -> agent: the powers (or a brake) for the agent's robots, every tick."""
    return f"{ROOT}/{fleet}/agent/{agent}/cmd"


def state_key(fleet: str, agent: str) -> str:
    """Agent -> anyone: its links' state, battery, round trips; 10 Hz and after a brake."""
    return f"{ROOT}/{fleet}/agent/{agent}/state"


def held_key(fleet: str, agent: str) -> str:
    """Agent -> controller, on held time only: what its links wrote, answering a clock op."""
    return f"{ROOT}/{fleet}/agent/{agent}/held"


def alive_key(fleet: str, agent: str) -> str:
    """The agent's liveliness token: gone as soon as its Zenoh session is."""
    return f"{ROOT}/{fleet}/agent/{agent}/alive"


def sign(key: bytes, key_expr: str, payload: bytes) -> bytes:
    """The attachment of `payload` published on `key_expr`."""
    mac = hmac.new(key, key_expr.encode() + b"\n" + payload, hashlib.sha256).hexdigest()
    return MAC_PREFIX + mac.encode()


def verify(key: bytes, key_expr: str, payload: bytes, attachment: bytes | None) -> bool:
    """True when `attachment` is the MAC of `payload` on `key_expr` under `key`."""
    if attachment is None or not attachment.startswith(MAC_PREFIX):
        return False
    return hmac.compare_digest(sign(key, key_expr, payload), attachment)


def encode(body: dict[str, Any]) -> bytes:
    """A payload: compact JSON."""
    return json.dumps(body, separators=(",", ":")).encode()


class SeqClock:
    """Strictly increasing integer ns of wall-clock time: each message's `seq`."""

    def __init__(self, clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.clock_ns = clock_ns
        self._last = 0
        self._lock = threading.Lock()

    def next(self) -> int:
        with self._lock:
            self._last = max(self._last + 1, self.clock_ns())
            return self._last


@dataclass
class Guard:
    """Takes a message only if it is signed, newer than the last taken and fresh; counts the
    rest by reason (`rejected`)."""

    key: bytes
    max_age_ns: int
    clock_ns: Callable[[], int] = time.time_ns
    last_seq: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {
        "mac": 0, "malformed": 0, "foreign": 0, "replay": 0, "stale": 0})

    def open(self, key_expr: str, payload: bytes, attachment: bytes | None
             ) -> dict[str, Any] | None:
        """The message's body if it is signed and well formed (not yet checked for age)."""
        if not verify(self.key, key_expr, payload, attachment):
            self.rejected["mac"] += 1
            return None
        try:
            body = json.loads(payload)
        except ValueError:
            body = None
        if (not isinstance(body, dict) or body.get("v") != PROTOCOL
                or not isinstance(body.get("seq"), int) or isinstance(body["seq"], bool)):
            self.rejected["malformed"] += 1
            return None
        return body

    def fresh(self, seq: int, check_age: bool = True) -> int | None:
        """The message's age in ns (>= 0) if `seq` is newer than the last taken and within
        `max_age_ns` of this clock; else None (counted). Without `check_age` (held time: the
        world waits for the message, so its wall-clock age means nothing) newer is enough."""
        age = self.clock_ns() - seq
        if seq <= self.last_seq:
            self.rejected["replay"] += 1
            return None
        if check_age and abs(age) > self.max_age_ns:
            self.rejected["stale"] += 1
            return None
        self.last_seq = seq
        self.accepted += 1
        return max(0, age)

    def foreign(self) -> None:
        """A signed message that is not for this receiver (another controller, robot, agent)."""
        self.rejected["foreign"] += 1


@dataclass(frozen=True)
class Command:
    """One command message: powers per robot, in the robot's frame, or a brake for all."""

    controller: str
    agent: str
    seq: int
    robots: tuple[str, ...]
    powers: tuple[tuple[int, int], ...] = ()
    brake: bool = False

    def body(self) -> dict[str, Any]:
        out: dict[str, Any] = {"v": PROTOCOL, "ctl": self.controller, "agent": self.agent,
                               "seq": self.seq, "robots": list(self.robots)}
        if self.brake:
            out["brake"] = True
        else:
            out["powers"] = [list(p) for p in self.powers]
        return out

    @staticmethod
    def parse(body: dict[str, Any]) -> Command | None:
        """The command in a signed body, or None if it is not one (a clock op included)."""
        if "op" in body:
            return None
        robots, powers = body.get("robots"), body.get("powers", [])
        brake = body.get("brake", False) is True
        if (not isinstance(body.get("ctl"), str) or not isinstance(body.get("agent"), str)
                or not isinstance(robots, list) or not all(isinstance(r, str) for r in robots)
                or not isinstance(powers, list)):
            return None
        if not brake and (len(powers) != len(robots)
                          or not all(_power_pair(p) for p in powers)):
            return None
        return Command(body["ctl"], body["agent"], body["seq"], tuple(robots),
                       tuple((int(p[0]), int(p[1])) for p in powers) if not brake else (),
                       brake)


# What a controller on held time (`fly --dry-run --fast`) says of the agent's links' clock, on
# the command key, in order with the commands: `hold` (from now the links write only with a
# command, their clock stands at t_ns), `flush` (write what you were handed, then your clock is
# t_ns: the world moves there next), `settle` (the world is at t_ns: settle what it delivered),
# `restart` (the links' schedules start again at t_ns), `free` (the world's clock runs on its
# own again from t_ns, now). docs/agents.md, "Held time".
CLOCK_OPS = ("hold", "flush", "settle", "restart", "free")


@dataclass(frozen=True)
class ClockOp:
    """One clock message of held time; answered on `held_key` with what the links wrote."""

    controller: str
    agent: str
    seq: int
    op: str
    t_ns: int

    def body(self) -> dict[str, Any]:
        return {"v": PROTOCOL, "ctl": self.controller, "agent": self.agent, "seq": self.seq,
                "op": self.op, "t_ns": self.t_ns}

    @staticmethod
    def parse(body: dict[str, Any]) -> ClockOp | None:
        """The clock op in a signed body, or None if it is not one."""
        t = body.get("t_ns")
        if (not isinstance(body.get("ctl"), str) or not isinstance(body.get("agent"), str)
                or body.get("op") not in CLOCK_OPS or not isinstance(t, int)
                or isinstance(t, bool) or t < 0):
            return None
        return ClockOp(body["ctl"], body["agent"], body["seq"], body["op"], t)


def _power_pair(p: Any) -> bool:
    return (isinstance(p, list) and len(p) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and -100 <= v <= 100
                    for v in p))
