"""A brick agent: holds its robots' links (`NxtLink`: lease, heartbeats, reconnect) and drives
them with the commands its controller publishes over Zenoh.

It takes a command only when it is signed with the fleet's key, names this agent and the
controller of its configuration, is newer than the last one taken and not older than
`max_age_ms` (`nxtform.agents.wire.Guard`); anything else is counted and dropped. The links'
state goes out 10 times a second (and at once after a brake). The brick-side lease is untouched:
an agent that dies, or whose controller falls silent, leaves its robots stopping by themselves.
On held time (a `--fast` dry run) the controller moves the links' clock with clock ops and the
agent answers each with what its links wrote (`nxtform.agents.held`).
"""

from __future__ import annotations

import gc
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from nxtform.agents import held, wire
from nxtform.agents.hosts import AgentConfig
from nxtform.agents.session import direct
from nxtform.config import RobotConfig
from nxtform.drive.lease import LeaseModel
from nxtform.drive.nxt_link import LinkSet, NxtLink
from nxtform.timebase import NS_PER_S

STATE_PERIOD_S = 0.1
# The lease of the controller's own links (`nxtform.runtime.whole_loop.LEASE_S`, LEASE_MODEL,
# and why): a robot held by an agent stops as soon after silence as one held by the controller.
LEASE_S = 0.25
LEASE_MODEL = LeaseModel(min_deg=4)


# How long a thread of an agent's process may hold the GIL while another waits for it (Python's
# default: 5 ms). A command arrives on Zenoh's thread and needs the GIL at once; the state
# publisher (links' statistics, JSON, MAC: about 2 ms of Python 10 times a second) would make it
# wait out the default whole when they meet.
GIL_SWITCH_S = 0.0005


def tune_process() -> str:
    """The agent's process set for short waits on the command path: the GIL handed over after
    `GIL_SWITCH_S`, and what start-up allocated frozen out of the garbage collector's sweeps
    (a sweep runs on whichever thread allocates: a command's, for instance). Call once the
    agent has started; returns what was done, for the start line."""
    sys.setswitchinterval(GIL_SWITCH_S)
    gc.freeze()
    return f"GIL switch {GIL_SWITCH_S * 1e3:g} ms, start-up frozen out of GC"


def agent_links(robots: tuple[RobotConfig, ...], connector: Any, clock: held.AgentClock
                ) -> LinkSet:
    """The links an agent holds, as the controller would hold them (`connector(robot)` says how
    to reach each brick), on the agent's clock."""
    return LinkSet([NxtLink(r, connect=connector(r), lease_s=LEASE_S, lease_model=LEASE_MODEL,
                            clock_ns=clock.now_ns)
                    for r in robots])




class BrickAgent:
    """The links of `cfg.fleet`'s robots, commanded from `cfg.net.controller` over `session`."""

    def __init__(self, cfg: AgentConfig, links: LinkSet, session: Any,
                 clock: held.AgentClock,
                 pending: Callable[[], Mapping[str, int]] | None = None) -> None:
        self.cfg, self.links, self.session, self.clock = cfg, links, session, clock
        self.pending = pending  # held time: what each brick has read and not answered
        self.by_name: dict[str, NxtLink] = {link.name: link for link in links}
        net = cfg.net
        self.guard = wire.Guard(net.key, net.max_age_ms * NS_PER_S // 1000)
        self.cmd_key = wire.cmd_key(net.fleet, cfg.name)
        self.state_key = wire.state_key(net.fleet, cfg.name)
        self.held_key = wire.held_key(net.fleet, cfg.name)
        self.seq = wire.SeqClock()
        self.brake_seq = 0
        self.net_age_ms: deque[float] = deque(maxlen=512)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_state, name="agent-state",
                                        daemon=True)
        # Held time: clock ops are carried out here, off Zenoh's thread (an op waits for the
        # links' writes).
        self._ops: queue.Queue[wire.ClockOp] = queue.Queue()
        self._held_thread = threading.Thread(target=self._serve_clock, name="agent-held",
                                             daemon=True)
        self.clock_ops = 0
        self._sub: Any = None
        self._pub: Any = None
        self._held_pub: Any = None
        self._token: Any = None

    def accepts(self) -> str:
        """What this agent takes, in one line (said at start)."""
        n = self.cfg.net
        return (f"agent {self.cfg.name}: robots {', '.join(self.by_name)}; takes commands on "
                f"{self.cmd_key} only from controller {n.controller!r}, signed HMAC-SHA256 with "
                f"the key of {n.key_file}, newer than the last and at most {n.max_age_ms} ms "
                f"old; state on {self.state_key}; {n.endpoints()}")

    def start(self, links_now: bool = True) -> BrickAgent:
        """Links started (or, over a world whose clock is held from its start, at the
        controller's first `hold`: `agents.held`), command subscriber, state publisher and
        liveliness token declared."""
        if links_now:
            self.links.start()
        self._pub = self.session.declare_publisher(self.state_key, encoding=wire.ENCODING)
        self._held_pub = self.session.declare_publisher(self.held_key, encoding=wire.ENCODING,
                                                        express=True)
        self._sub = self.session.declare_subscriber(self.cmd_key, direct(self._on_command,
                                                                      raise_network=True))
        self._token = self.session.liveliness().declare_token(
            wire.alive_key(self.cfg.net.fleet, self.cfg.name))
        self._thread.start()
        self._held_thread.start()
        return self

    def _on_command(self, sample: Any) -> None:
        """Zenoh's callback, on the thread that received the command (`session.direct`): the
        command checked, to the links' mailboxes (never blocks)."""
        att = sample.attachment
        body = self.guard.open(self.cmd_key, sample.payload.to_bytes(),
                               att.to_bytes() if att is not None else None)
        if body is None:
            return
        op = wire.ClockOp.parse(body)
        cmd = wire.Command.parse(body) if op is None else None
        msg = op or cmd
        if (msg is None or msg.controller != self.cfg.net.controller
                or msg.agent != self.cfg.name
                or (cmd is not None and not all(r in self.by_name for r in cmd.robots))):
            self.guard.foreign()
            return
        holding = self.clock.held
        # On held time nothing moves until the agent has answered: age in wall time is no
        # measure of a message there, only the order (newer than the last) is.
        age = self.guard.fresh(msg.seq, check_age=op is None and not holding)
        if age is None:
            return
        if op is not None:
            self._ops.put(op)
            return
        assert cmd is not None
        self.net_age_ms.append(age / 1e6)
        if cmd.brake:
            for r in cmd.robots:
                self.by_name[r].stop(0.0)
            threading.Thread(target=self._after_brake, args=(cmd,), daemon=True).start()
            return
        # The command's age so far counts in the link's send delay: issue -> last telegram
        # (held time stands while it travels).
        t_issued = self.clock.now_ns() - (0 if holding else age)
        for r, (left, right) in zip(cmd.robots, cmd.powers, strict=True):
            self.by_name[r].command(left, right, t_issued)

    def _after_brake(self, cmd: wire.Command) -> None:
        """Once the brakes are written (bounded), say so in a state message."""
        t_end = time.monotonic() + 0.5
        named = [self.by_name[r] for r in cmd.robots]
        while time.monotonic() < t_end and any(ln.up and ln.busy for ln in named):
            time.sleep(0.002)
        with self._lock:
            self.brake_seq = max(self.brake_seq, cmd.seq)
        self.publish_state()

    def _serve_clock(self) -> None:
        """Held time: each clock op carried out, then answered (`nxtform.agents.held`)."""
        while not self._stop.is_set():
            try:
                op = self._ops.get(timeout=0.2)
            except queue.Empty:
                continue
            wrote = held.act(op, self.links, self.clock, self.pending)
            self.clock_ops += 1
            payload = wire.encode(held.answer(self.cfg.name, self.seq.next(), op, wrote,
                                              self.links))
            with self._lock:
                pub = self._held_pub
                if pub is not None:
                    pub.put(payload, attachment=wire.sign(self.cfg.net.key, self.held_key,
                                                          payload))

    def state(self) -> dict[str, Any]:
        """The state message's body."""
        ages = list(self.net_age_ms)
        g = self.guard
        return {"v": wire.PROTOCOL, "agent": self.cfg.name, "seq": self.seq.next(),
                "controller": self.cfg.net.controller, "accepted": g.accepted,
                "rejected": dict(g.rejected), "brake_seq": self.brake_seq,
                "clock_ops": self.clock_ops,
                "net_age_ms": {"n": len(ages),
                               "p50": float(np.percentile(ages, 50)) if ages else None,
                               "p99": float(np.percentile(ages, 99)) if ages else None},
                "robots": self.links.stats()}

    def publish_state(self) -> None:
        with self._lock:
            payload = wire.encode(self.state())
            if self._pub is not None:
                self._pub.put(payload, attachment=wire.sign(self.cfg.net.key, self.state_key,
                                                            payload))

    def _publish_state(self) -> None:
        while not self._stop.wait(STATE_PERIOD_S):
            try:
                self.publish_state()
            except Exception:  # a session closing under us: the next turn ends
                if self._stop.is_set():
                    return

    def close(self) -> None:
        """Brake every motor, close the links, then leave the network (bounded)."""
        self._stop.set()
        if self._sub is not None:
            self._sub.undeclare()
        self.links.close_all()
        self._thread.join(1.0)
        self._held_thread.join(1.0)
        with self._lock:
            pubs, self._pub, self._held_pub = (self._pub, self._held_pub), None, None
        for pub in pubs:
            if pub is not None:
                pub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()
