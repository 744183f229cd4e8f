"""The controller's side of brick agents: their robots' links as one `LinkSet`-like object.

`AgentLinks` publishes each tick's powers to every agent (one signed message per agent) and
keeps what the agents publish back: a robot is up while its agent's liveliness token is there,
its last state came within `STATE_TIMEOUT_S` and says its link is up. On held time (`--fast`)
the world's clock moves only once every agent has said what its links wrote (`flush`, a clock
op and its answer: `nxtform.agents.held`), and a robot is up as its agent's last answer says.
`FleetLinks` puts these and the controller's own links together in the fleet's order, so that
the loop's `LinkSink`, watchdog, summary and held clock use them as they use a `LinkSet`
(command, up_mask, stop_all, close_all, stats, iteration, flush, pace_by_commands).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from nxtform.agents import wire
from nxtform.agents.hosts import HostsConfig
from nxtform.agents.session import direct
from nxtform.drive.nxt_link import HELD_FLUSH_S, NxtLink
from nxtform.timebase import NS_PER_S

# A robot whose agent said nothing for this long is down (the agent publishes at 10 Hz).
STATE_TIMEOUT_S = 0.35
# Held time: a clock op an agent alive has not answered within this long (wall time) is sent
# again; one not answered within the flush's bound (HELD_FLUSH_S) is given up on and counted.
CLOCK_OP_RESEND_S = 1.0
# Held time begins once every agent is there: started as processes of their own, on a loaded
# 2-core machine they take seconds (as `runtime.devices.AGENT_LINKS_UP_TIMEOUT_S`).
AGENTS_ALIVE_S = 30.0


@dataclass
class RemoteLink:
    """One robot held by an agent, as the loop's messages and statistics see a link."""

    name: str
    agent: str
    state: str = "connecting"
    last_error: str | None = None
    up: bool = False


class AgentLinks:
    """The robots `names` (in this order), each held by the agent `hosts` gives it."""

    def __init__(self, hosts: HostsConfig, names: list[str], session: Any,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.hosts, self.session, self.names = hosts, session, list(names)
        owner = hosts.remote()
        self.agents = sorted({owner[n] for n in names})
        self.rows = {a: [i for i, n in enumerate(names) if owner[n] == a] for a in self.agents}
        self.links = [RemoteLink(n, owner[n]) for n in names]
        net = hosts.net
        self.seq = wire.SeqClock()
        self.guards = {a: wire.Guard(net.key, net.max_age_ms * NS_PER_S // 1000)
                       for a in self.agents}
        self.alive: dict[str, bool] = dict.fromkeys(self.agents, False)
        self.last_state: dict[str, dict[str, Any]] = {}
        self.state_at: dict[str, float] = {}
        self.clock_ns = clock_ns  # the loop's: the world's held clock on held time
        self.sent = 0
        # Held time: each agent's last answer to a clock op (its own guard: answers and state
        # come on two subscriptions, each in order, not in order with each other).
        self.paced = False
        self.answers: dict[str, dict[str, Any]] = {}
        self.answer_guards = {a: wire.Guard(net.key, net.max_age_ms * NS_PER_S // 1000)
                              for a in self.agents}
        self.flush_timeouts = 0  # clock ops an agent alive did not answer in time
        self._lock = threading.Lock()
        self._answered = threading.Condition(self._lock)
        self._pubs: dict[str, Any] = {}
        self._subs: list[Any] = []

    def __len__(self) -> int:
        return len(self.links)

    def __iter__(self) -> Iterator[RemoteLink]:
        self._refresh()
        return iter(self.links)

    def start(self) -> AgentLinks:
        """Publishers to each agent, subscribers to their state and liveliness."""
        fleet = self.hosts.net.fleet
        for a in self.agents:
            key = wire.cmd_key(fleet, a)
            self._pubs[a] = (key, self.session.declare_publisher(
                key, encoding=wire.ENCODING, express=True))
        self._subs.append(self.session.declare_subscriber(
            wire.state_key(fleet, "*"), self._on_state))
        self._subs.append(self.session.declare_subscriber(
            wire.held_key(fleet, "*"), direct(self._on_answer)))
        self._subs.append(self.session.liveliness().declare_subscriber(
            wire.alive_key(fleet, "*"), self._on_alive, history=True))
        return self

    def _agent_of(self, key_expr: str) -> str | None:
        parts = key_expr.split("/")
        return parts[3] if len(parts) == 5 and parts[3] in self.guards else None

    def _on_alive(self, sample: Any) -> None:
        agent = self._agent_of(str(sample.key_expr))
        if agent is not None:
            import zenoh

            with self._lock:
                self.alive[agent] = sample.kind == zenoh.SampleKind.PUT
                self._answered.notify_all()  # a clock op waits no longer for an agent gone

    def _opened(self, sample: Any, guards: dict[str, wire.Guard]
                ) -> tuple[str, dict[str, Any]] | None:
        """The agent a sample on one of its keys is from and its body, if it is signed with
        the fleet's key and says it is that agent's (not yet checked for order or age)."""
        key = str(sample.key_expr)
        agent = self._agent_of(key)
        if agent is None:
            return None
        att = sample.attachment
        body = guards[agent].open(key, sample.payload.to_bytes(),
                                  att.to_bytes() if att else None)
        return (agent, body) if body is not None and body.get("agent") == agent else None

    def _on_state(self, sample: Any) -> None:
        got = self._opened(sample, self.guards)
        if got is None or not isinstance(got[1].get("robots"), dict):
            return
        agent, body = got
        if self.guards[agent].fresh(body["seq"]) is None:
            return
        with self._lock:
            self.last_state[agent] = body
            self.state_at[agent] = time.monotonic()

    def _on_answer(self, sample: Any) -> None:
        """An agent's answer to a clock op (held time), on Zenoh's thread: filed, and the
        op's waiter woken."""
        got = self._opened(sample, self.answer_guards)
        if got is None:
            return
        agent, body = got
        if (not isinstance(body.get("of"), int) or not isinstance(body.get("telegrams"), dict)
                or not isinstance(body.get("links"), dict)):
            return
        if self.answer_guards[agent].fresh(body["seq"], check_age=False) is None:
            return
        with self._lock:
            self.answers[agent] = body
            self._answered.notify_all()

    def _refresh(self) -> None:
        """Each robot's up/state from its agent's last word: on held time its answer to the
        last clock op (the links as the world last moved), else its last state."""
        if self.paced:
            self._refresh_held()
            return
        now = time.monotonic()
        with self._lock:
            for link in self.links:
                st = self.last_state.get(link.agent)
                fresh = now - self.state_at.get(link.agent, -1e9) < STATE_TIMEOUT_S
                robot = st["robots"].get(link.name) if st is not None else None
                if not self.alive[link.agent] or not fresh or not isinstance(robot, dict):
                    link.up = False
                    link.state = "agent gone" if st is not None else "no agent yet"
                    link.last_error = f"agent {link.agent}: {link.state}"
                    continue
                link.state = str(robot.get("state"))
                link.up = link.state == "up"
                link.last_error = robot.get("last_error")

    def _refresh_held(self) -> None:
        with self._lock:
            for link in self.links:
                ans = self.answers.get(link.agent)
                state = ans["links"].get(link.name) if ans is not None else None
                if not self.alive[link.agent] or not isinstance(state, str):
                    link.up = False
                    link.state = "agent gone" if ans is not None else "no agent yet"
                    link.last_error = f"agent {link.agent}: {link.state}"
                    continue
                link.state, link.up = state, state == "up"

    # ------------------------------------------------------------------------ held time

    def clock_op(self, op: str, t_ns: int, timeout_s: float = HELD_FLUSH_S) -> dict[str, int]:
        """Send `op` at t_ns to every agent alive and wait (bounded, wall time) for each one's
        answer, or its end; returns the telegrams their up links have written, by robot. An
        op not answered within `CLOCK_OP_RESEND_S` is sent again (carrying one out twice is
        carrying it out once)."""
        with self._lock:
            to = [a for a in self.agents if self.alive[a]]
        first = {a: self._send_op(a, op, t_ns) for a in to}
        t_end = time.monotonic() + timeout_s
        t_resend = time.monotonic() + CLOCK_OP_RESEND_S
        while True:
            with self._answered:
                waiting = [a for a in to if self.alive[a]
                           and self.answers.get(a, {}).get("of", 0) < first[a]]
                now = time.monotonic()
                if not waiting or now >= t_end:
                    break
                self._answered.wait(min(t_end - now, t_resend - now, 0.05))
            if waiting and time.monotonic() >= t_resend:
                for a in waiting:
                    self._send_op(a, op, t_ns)
                t_resend = time.monotonic() + CLOCK_OP_RESEND_S
        if waiting:
            self.flush_timeouts += 1
        wrote: dict[str, int] = {}
        with self._lock:
            for a in to:
                ans = self.answers.get(a, {})
                if self.alive[a] and ans.get("of", 0) >= first[a]:
                    wrote.update({str(r): int(n) for r, n in ans["telegrams"].items()})
        return wrote

    def _send_op(self, agent: str, op: str, t_ns: int) -> int:
        msg = wire.ClockOp(self.hosts.net.controller, agent, self.seq.next(), op, int(t_ns))
        self._put(agent, msg)
        return msg.seq

    def wait_alive(self, timeout_s: float) -> bool:
        """Until every agent's liveliness token is there (bounded, wall time)."""
        with self._answered:
            return self._answered.wait_for(lambda: all(self.alive.values()), timeout_s)

    def pace_by_commands(self, on: bool) -> None:
        """Held time begins (the agents' links write only with a command, their clock stands
        at the loop's; an agent over a world held from its start connects its links now) or
        ends (their clock runs free from the world's time now). Held time begins once every
        agent is there (bounded: one still missing is told nothing, and its robots stay down)."""
        if on:
            self.wait_alive(AGENTS_ALIVE_S)
            self.clock_op("hold", self.clock_ns())
            self.paced = True
        else:
            self.paced = False
            self.clock_op("free", self.clock_ns())

    def flush(self, timeout_s: float | None = None, to_ns: int | None = None
              ) -> dict[str, int]:
        """Held time: every agent's links have written what they were handed, and their clock
        moves to `to_ns` (where the world goes next; the loop's time by default); returns the
        telegrams written (by robot, up links). In real time there is nothing to wait for."""
        if not self.paced:
            return {}
        t = self.clock_ns() if to_ns is None else to_ns
        return self.clock_op("flush", t, HELD_FLUSH_S if timeout_s is None else timeout_s)

    def restart_schedule(self, now_ns: int) -> None:
        """The agents' links' heartbeats and anchors timed from `now_ns` (held time)."""
        if self.paced:
            self.clock_op("restart", now_ns)

    def moved(self) -> None:
        """Held time has moved: each agent settles what the world delivered to its links and
        says how they stand (the robots' up state the next tick sees)."""
        if self.paced:
            self.clock_op("settle", self.clock_ns())

    def local(self) -> list[NxtLink]:
        """The links this process holds: none."""
        return []

    def command(self, powers: np.ndarray) -> None:
        """One signed message per agent with its robots' (left, right)."""
        p = np.asarray(powers, dtype=float)
        if p.shape != (len(self.links), 2):
            raise ValueError(f"powers: expected shape ({len(self.links)}, 2), got {p.shape}")
        p = np.clip(np.rint(np.nan_to_num(p)), -100, 100).astype(int)
        for a in self.agents:
            rows = self.rows[a]
            cmd = wire.Command(self.hosts.net.controller, a, self.seq.next(),
                               tuple(self.names[i] for i in rows),
                               tuple((int(p[i, 0]), int(p[i, 1])) for i in rows))
            self._put(a, cmd)
        self.sent += 1

    def _put(self, agent: str, cmd: wire.Command | wire.ClockOp) -> None:
        key, pub = self._pubs[agent]
        payload = wire.encode(cmd.body())
        pub.put(payload, attachment=wire.sign(self.hosts.net.key, key, payload))

    def up_mask(self) -> np.ndarray:
        self._refresh()
        return np.array([link.up for link in self.links], dtype=bool)

    def stop_all(self, timeout_s: float = 0.5) -> list[bool]:
        """A brake to every agent; True for a robot whose agent said it wrote it in time."""
        seqs = {}
        for a in self.agents:
            cmd = wire.Command(self.hosts.net.controller, a, self.seq.next(),
                               tuple(self.names[i] for i in self.rows[a]), brake=True)
            seqs[a] = cmd.seq
            self._put(a, cmd)
        t_end = time.monotonic() + timeout_s

        def braked(a: str) -> bool:
            with self._lock:
                return self.last_state.get(a, {}).get("brake_seq", 0) >= seqs[a]

        while time.monotonic() < t_end and not all(braked(a) or not self.alive[a]
                                                   for a in self.agents):
            time.sleep(0.005)
        done = {a: braked(a) for a in self.agents}
        return [done[link.agent] for link in self.links]

    def close_all(self, timeout_s: float = 1.5) -> None:
        """Brake, then leave the network (the agents keep their links and their lease)."""
        self.stop_all(min(0.5, timeout_s / 3))
        for sub in self._subs:
            sub.undeclare()
        for _, pub in self._pubs.values():
            pub.undeclare()
        self._subs, self._pubs = [], {}
        self.session.close()

    def stats(self) -> dict[str, dict[str, Any]]:
        """Each robot's link statistics as its agent last published them, with the agent's."""
        self._refresh()
        now = time.monotonic()
        out = {}
        with self._lock:
            for link in self.links:
                st = self.last_state.get(link.agent, {})
                robot = dict(st.get("robots", {}).get(link.name) or {"state": link.state})
                robot["agent"] = {"name": link.agent, "alive": self.alive[link.agent],
                                  "state_age_s": now - self.state_at.get(link.agent, now),
                                  "accepted": st.get("accepted"),
                                  "rejected": st.get("rejected"),
                                  "net_age_ms": st.get("net_age_ms")}
                out[link.name] = robot
        return out


class FleetLinks:
    """Links of one fleet, some the controller's own (`LinkSet`), some agents' (`AgentLinks`),
    driven as one `LinkSet` in the fleet's order `names`."""

    def __init__(self, names: list[str], parts: list[Any]) -> None:
        self.names, self.parts = list(names), parts
        index = {n: i for i, n in enumerate(names)}
        self.rows = [[index[link.name] for link in part.links] for part in parts]
        if sorted(r for rows in self.rows for r in rows) != list(range(len(names))):
            raise ValueError("FleetLinks: every robot must be in exactly one part")
        self.clock_ns = time.monotonic_ns

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[Any]:
        by_name = {link.name: link for part in self.parts for link in part}
        return iter([by_name[n] for n in self.names])

    @property
    def links(self) -> list[Any]:
        return list(self)

    def start(self) -> FleetLinks:
        for part in self.parts:
            part.start()
        return self

    def command(self, powers: np.ndarray) -> None:
        p = np.asarray(powers)
        if p.shape != (len(self.names), 2):
            raise ValueError(f"powers: expected shape ({len(self.names)}, 2), got {p.shape}")
        for part, rows in zip(self.parts, self.rows, strict=True):
            part.command(p[rows])

    def up_mask(self) -> np.ndarray:
        out = np.zeros(len(self.names), dtype=bool)
        for part, rows in zip(self.parts, self.rows, strict=True):
            out[rows] = part.up_mask()
        return out

    def stop_all(self, timeout_s: float = 0.5) -> list[bool]:
        """Every part braked at once (each bounded by `timeout_s`)."""
        out = [False] * len(self.names)
        results: list[list[bool]] = [[] for _ in self.parts]

        def one(k: int) -> None:
            results[k] = self.parts[k].stop_all(timeout_s)

        threads = [threading.Thread(target=one, args=(k,), daemon=True)
                   for k in range(len(self.parts))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout_s + 0.5)
        for rows, res in zip(self.rows, results, strict=True):
            for i, ok in zip(rows, res, strict=False):
                out[i] = ok
        return out

    def close_all(self, timeout_s: float = 1.5) -> None:
        for part in self.parts:
            part.close_all(timeout_s)

    # held time: as a LinkSet, each part in turn
    @property
    def paced(self) -> bool:
        return any(part.paced for part in self.parts)

    @property
    def flush_timeouts(self) -> int:
        return sum(part.flush_timeouts for part in self.parts)

    def pace_by_commands(self, on: bool) -> None:
        for part in self.parts:
            part.pace_by_commands(on)

    def flush(self, timeout_s: float | None = None, to_ns: int | None = None
              ) -> dict[str, int]:
        wrote: dict[str, int] = {}
        for part in self.parts:
            wrote.update(part.flush(timeout_s, to_ns=to_ns))
        return wrote

    def restart_schedule(self, now_ns: int) -> None:
        for part in self.parts:
            part.restart_schedule(now_ns)

    def local(self) -> list[Any]:
        return [link for part in self.parts for link in part.local()]

    def moved(self) -> None:
        for part in self.parts:
            part.moved()

    def stats(self) -> dict[str, dict[str, Any]]:
        merged: dict[str, dict[str, Any]] = {}
        for part in self.parts:
            merged.update(part.stats())
        return {n: merged[n] for n in self.names}
