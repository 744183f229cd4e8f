"""`nxtform bricks`: list the fleet's bricks, connect to each, show battery, round trip, state.

With `--dry-run` every robot gets a mock brick (hw_mock) on its own pty, with Bluetooth timing,
in this process, and the links reach them through nxt-python's devfile backend. A brick that
cannot be reached shows why and what to do, in one line (`nxtform.drive.connect_errors`).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path
from typing import Any

from nxtform.commands._inputs import HelpFormatter, number
from nxtform.config import FleetConfig, RobotConfig, load_fleet
from nxtform.drive.connect import address_connector
from nxtform.drive.connect_errors import BrickConnectError
from nxtform.drive.nxt_link import Connector, LinkSet, NxtLink, devfile_connector

EPILOG = """\
examples:
  nxtform bricks --dry-run                     the fleet of configs/fleet.yaml on mock bricks
  nxtform bricks --fleet configs/fleet.yaml --timeout 15
"""
MAX_TIMEOUT_S = 600.0


def register(subparsers: Any) -> None:
    """Add the `bricks` subcommand."""
    p = subparsers.add_parser("bricks", help="list the bricks, connect, show battery and latency",
                              description=__doc__.splitlines()[0], epilog=EPILOG,
                              formatter_class=HelpFormatter)
    p.add_argument("--fleet", type=Path, default=Path("configs/fleet.yaml"), metavar="FILE",
                   help="fleet file: each robot's brick (Bluetooth address, device file, usb)")
    p.add_argument("--dry-run", action="store_true", help="connect to mock bricks on ptys")
    p.add_argument("--timeout", type=number("seconds", 0.0, MAX_TIMEOUT_S, lo_open=True),
                   default=8.0, metavar="S",
                   help="how long to wait for every brick to answer (default: %(default)s s)")
    p.set_defaults(func=run)


def _address(robot: RobotConfig) -> str:
    b = robot.brick
    if b.kind == "usb" and not b.address:
        return "usb"
    return f"{b.kind}:{b.address}" if b.kind in ("mock", "usb") else b.address


def _row(robot: RobotConfig, st: dict[str, Any], shown: str) -> str:
    rtt = st["rtt_ms"]["p50"]
    battery = st["battery_mv"]
    lease = {True: "yes", False: "no", None: "?"}[st["lease_supported"]]
    note = "" if st["state"] == "up" else _note(st["last_error"])
    return (f"{robot.name:<10} {shown:<24} {st['state']:<10} "
            f"{'-' if battery is None else battery:>7} {'-' if rtt is None else f'{rtt:.1f}':>8} "
            f"{lease:>5}  {note}")


def _note(last_error: str | None) -> str:
    """A connect error's own line (cause: fix) without its type; other errors as the link
    reports them."""
    prefix = f"{BrickConnectError.__name__}: "
    text = last_error or ""
    return text[len(prefix):] if text.startswith(prefix) else text


def _connector(robot: RobotConfig, paths: dict[str, str] | None,
               link_s: float) -> Connector | None:
    """The dry run's pty, or the fleet's address with a Bluetooth connect that ends (with its
    own message) before the link's deadline; None for a mock brick (NxtLink says why)."""
    if paths is not None:
        return devfile_connector(paths[robot.name])
    if robot.brick.kind == "mock":
        return None
    return address_connector(robot.brick, timeout_s=link_s - min(1.0, link_s * 0.2))


def _links(fleet: FleetConfig, paths: dict[str, str] | None, timeout: float) -> LinkSet:
    link_s = max(0.5, timeout * 0.8)
    return LinkSet(NxtLink(r, connect=_connector(r, paths, link_s), connect_timeout_s=link_s)
                   for r in fleet.robots)


def run(args: argparse.Namespace) -> int:
    """Connect to every brick, wait for a few round trips, print one line per brick."""
    fleet = load_fleet(args.fleet)
    with contextlib.ExitStack() as stack:
        paths = None
        if args.dry_run:
            from hw_mock.brick import BtTiming, MockBrickFarm, make_world

            farm = stack.enter_context(MockBrickFarm(make_world(fleet), BtTiming()))
            paths = farm.paths()
        links = _links(fleet, paths, args.timeout)  # raises ConfigError for a mock brick
        stack.enter_context(links)
        t_end = time.monotonic() + args.timeout
        while time.monotonic() < t_end and not links.up_mask().all():
            time.sleep(0.02)
        # A few heartbeats for the round trip (about 13 a second over Bluetooth).
        t_rtt = min(t_end, time.monotonic() + 1.0)
        while time.monotonic() < t_rtt and any(
            link.up and link.stats()["rtt_ms"]["n"] < 3 for link in links
        ):
            time.sleep(0.02)
        stats = links.stats()
        src = " (dry run: mock bricks on ptys)" if args.dry_run else ""
        print(f"{len(fleet.robots)} bricks in {fleet.source}{src}")
        print(f"{'robot':<10} {'brick':<24} {'state':<10} {'battery':>7} {'rtt_ms':>8} "
              f"{'lease':>5}")
        for r in fleet.robots:
            print(_row(r, stats[r.name], _address(r)))
        up = int(links.up_mask().sum())
    print(f"{up} of {len(fleet.robots)} up")
    return 0 if up == len(fleet.robots) else 1
