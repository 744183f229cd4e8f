"""Benchmark: 6 mock bricks with Bluetooth timing, two motors each, commands at 50 Hz for 20 s.

Phase 1 drives them through `LinkSet` (one thread and one-slot mailbox per brick, lease commands
without reply). A command's age is the time from the loop issuing it to the mock brick applying
its last telegram (SETOUTPUTSTATE of the right motor), matched one to one by order and checked by
power. Phase 2, in the same run, is the naive way: for each robot in turn `Motor.run` on both
motors, then read both tacho counts (each a request/reply round trip), as fast as it goes.
Last line: JSON `{"bench": "link", "bricks", "target_hz", "sustained_hz", "cmd_age_p99_ms",
"naive_hz"}`.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection

import numpy as np
import nxt.locator
import nxt.motor

from hw_mock.brick import Applied, BtTiming, MockBrickFarm, make_world
from nxtform.config import mock_fleet
from nxtform.drive.nxt_link import LinkSet, NxtLink, configure_timeouts, devfile_connector


def powers_at(k: int, n: int) -> np.ndarray:
    """Changing powers for tick k: every command differs from the one before."""
    i = np.arange(n)[:, None]
    phase = 2 * math.pi * (k / 100.0) + i * 0.7 + np.array([[0.0, 1.3]])
    return np.round(70 * np.sin(phase)).astype(int) + (k % 2)


def serve_farm(n: int, timing: BtTiming, conn: Connection) -> None:
    """The mock bricks and their world in their own process, as in the dry run."""
    fleet = mock_fleet(n)
    with MockBrickFarm(make_world(fleet), timing) as farm:
        conn.send(farm.paths())
        while True:
            if not conn.poll(60.0) or conn.recv() != "log":
                return
            conn.send([[(a.t_arrival, a.t_applied, a.telegram) for a in s.applied_log()]
                       for s in farm])


class RemoteFarm:
    """The parent's handle on the farm process: pty paths, and the applied logs on request."""

    def __init__(self, n: int, timing: BtTiming) -> None:
        self.conn, child = mp.Pipe()
        self.proc = mp.get_context("fork").Process(target=serve_farm, args=(n, timing, child),
                                                   daemon=True)
        self.proc.start()
        if not self.conn.poll(10.0):
            raise SystemExit("bench_link: the mock farm did not start")
        self.paths: dict[str, str] = self.conn.recv()

    def path(self, name: str) -> str:
        return self.paths[name]

    def logs(self) -> list[list[Applied]]:
        self.conn.send("log")
        if not self.conn.poll(10.0):
            raise SystemExit("bench_link: the mock farm did not answer")
        return [[Applied(*row) for row in log] for log in self.conn.recv()]

    def close(self) -> None:
        self.conn.send("quit")
        self.proc.join(5.0)


def run_links(farm: RemoteFarm, fleet, hz: float, seconds: float, lease_s: float) -> dict:
    """Phase 1: the LinkSet at `hz`; returns loop rate, applied rate and command ages."""
    links = [NxtLink(r, connect=devfile_connector(farm.path(r.name)), keep_log=1_000_000,
                     lease_s=lease_s)
             for r in fleet.robots]
    ls = LinkSet(links).start()
    t_end = time.monotonic() + 10.0
    while not ls.up_mask().all() and time.monotonic() < t_end:
        time.sleep(0.01)
    if not ls.up_mask().all():
        ls.close_all()
        raise SystemExit(f"bench_link: links did not come up: {ls.stats()}")
    tick = 1.0 / hz
    t0 = time.monotonic()
    t_next, k, late = t0, 0, 0
    while True:
        now = time.monotonic()
        if now >= t0 + seconds:
            break
        ls.command(powers_at(k, len(links)))
        k += 1
        t_next += tick
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            late += 1
    elapsed = time.monotonic() - t0
    time.sleep(0.3)  # let the last commands land
    ages, applied_rates, mismatches = [], [], 0
    for link, log, robot in zip(links, farm.logs(), fleet.robots, strict=True):
        right = nxt.motor.Port[robot.right_port].value
        sent = [s for s in link.sent_log if s[0] >= t0]
        got = [a for a in log
               if a.opcode == 0x04 and a.port == right and a.t_arrival >= t0]
        got = got[: len(sent)]
        for (t_issued, _, _, r_power), a in zip(sent, got, strict=False):
            if a.power != r_power * robot.motor_direction:
                mismatches += 1
            ages.append(a.t_applied - t_issued)
        applied_rates.append(len(got) / elapsed)
    stats = ls.stats()
    ls.close_all()
    if mismatches:
        raise SystemExit(f"bench_link: {mismatches} applied commands do not match what was sent")
    a = np.array(ages) * 1e3
    return {
        "loop_hz": k / elapsed,
        "late_ticks": late,
        "applied_hz": applied_rates,
        "age_ms": {p: float(np.percentile(a, p)) for p in (50, 90, 99)} | {"max": float(a.max())},
        "dropped": sum(s["dropped"] for s in stats.values()),
        "sent": sum(s["sent"] for s in stats.values()),
        "rtt_ms_p50": float(np.median([s["rtt_ms"]["p50"] for s in stats.values()])),
        "lease": all(s["lease_supported"] for s in stats.values()),
    }


def run_naive(farm: RemoteFarm, fleet, seconds: float) -> float:
    """Phase 2: for each robot in sequence, Motor.run both motors then read both tacho counts."""
    robots = []
    time.sleep(0.2)  # replies to the closed links' last requests land, then get flushed
    for r in fleet.robots:
        b = nxt.locator.find(backends=["devfile"], filename=farm.path(r.name), config=None)
        configure_timeouts(b, 1.0)  # flush stale input; a read can wait 1 s at most
        robots.append((b, nxt.motor.Motor(b, nxt.motor.Port[r.left_port]),
                       nxt.motor.Motor(b, nxt.motor.Port[r.right_port])))
    t0 = time.monotonic()
    loops = 0
    while time.monotonic() - t0 < seconds:
        p = powers_at(loops, len(robots))
        for i, (_, left, right) in enumerate(robots):
            left.run(int(p[i, 0]))
            right.run(int(p[i, 1]))
            left.get_tacho()
            right.get_tacho()
        loops += 1
    hz = loops / (time.monotonic() - t0)
    for b, left, right in robots:
        left.brake()
        right.brake()
        b.close()
    return hz


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bricks", type=int, default=6)
    ap.add_argument("--hz", type=float, default=50.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--naive-seconds", type=float, default=5.0)
    ap.add_argument("--no-lease-seconds", type=float, default=8.0,
                    help="also run the links without the lease for this long (0: skip)")
    args = ap.parse_args(argv)
    timing = BtTiming()
    fleet = mock_fleet(args.bricks)
    tick_ms, lat_ms = 1e3 / args.hz, timing.latency_s * 1e3
    print(f"timing: latency {lat_ms:.0f} ms, {1 / timing.msg_cost_s:.0f} msg/s, "
          f"{1 / timing.rtt_s:.0f} round trips/s; mock bricks in their own process")
    farm = RemoteFarm(args.bricks, timing)
    try:
        res = run_links(farm, fleet, args.hz, args.seconds, lease_s=0.5)
        report("links, lease 0.5 s", res, tick_ms, lat_ms)
        plain = None
        if args.no_lease_seconds > 0:
            plain = run_links(farm, fleet, args.hz, args.no_lease_seconds, lease_s=0.0)
            report("links, no lease", plain, tick_ms, lat_ms)
        naive_hz = run_naive(farm, fleet, args.naive_seconds)
    finally:
        farm.close()
    print(f"naive (run + read tacho, robot after robot): {naive_hz:.2f} Hz")
    out = {
        "bench": "link",
        "bricks": args.bricks,
        "target_hz": args.hz,
        "sustained_hz": round(min(res["applied_hz"]), 2),
        "cmd_age_p99_ms": round(res["age_ms"][99], 2),
        "naive_hz": round(naive_hz, 2),
    }
    if plain is not None:
        out["cmd_age_p99_ms_no_lease"] = round(plain["age_ms"][99], 2)
    print(json.dumps(out))
    return 0


def report(title: str, res: dict, tick_ms: float, lat_ms: float) -> None:
    """Print one phase's figures."""
    age = res["age_ms"]
    print(f"{title}: loop {res['loop_hz']:.2f} Hz ({res['late_ticks']} late ticks), applied per "
          f"brick {min(res['applied_hz']):.2f}..{max(res['applied_hz']):.2f} Hz, sent "
          f"{res['sent']}, dropped {res['dropped']}, lease in use {res['lease']}, heartbeat rtt "
          f"p50 {res['rtt_ms_p50']:.1f} ms")
    print(f"  command age ms: p50 {age[50]:.1f}, p90 {age[90]:.1f}, p99 {age[99]:.1f}, max "
          f"{age['max']:.1f} (goal p99 < {tick_ms:.0f} + {lat_ms:.0f} = {tick_ms + lat_ms:.0f})")


if __name__ == "__main__":
    sys.exit(main())
