"""The calibration dry runs' rig: a simulated world process on held time.

`calibrate motors --dry-run` and its first-flight check (`--check --dry-run`) both run on a
world started held (`--held`, as `fly --dry-run --fast`): this process holds the world's clock
and moves it only while it waits, for the bricks' replies while the links connect and for the
camera's frames after, so the dry run sees the same motions however loaded the machine is. The
world is reached only through its ptys, its frame ring and its control socket.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Protocol

from nxtform.calibrate.motor_sweep import CalibrationError, Rig
from nxtform.config import ArenaConfig, FleetConfig, RobotConfig
from nxtform.drive.nxt_link import Connector, LinkSet, NxtLink, devfile_connector
from nxtform.geometry import Array
from nxtform.simlink.lockstep import LockstepClock
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.tracker import Tracker

# How long the links get to come up, in held time; a link still down then is a robot with
# "no link".
CONNECT_S = 3.0


class LinkPlan(Protocol):
    """What a procedure's plan says of its links (`SweepPlan`, `CheckPlan`)."""

    def link(self, robot: RobotConfig, connect: Connector,
             clock_ns: Callable[[], int] = ...) -> NxtLink: ...


def _connect_held(ls: LockstepClock, links: LinkSet, t_end_ns: int) -> None:
    """Move held time on in short steps until every link is up or `t_end_ns` has come."""
    while ls.now_ns() < t_end_ns and not links.up_mask().all():
        ls.connect_step()


@contextlib.contextmanager
def held_world_rig(title: str, fleet: FleetConfig, arena: ArenaConfig, starts: Array,
                   camera: Path, plan: LinkPlan, seed: int, wiring: str = "") -> Iterator[Rig]:
    """A held world process (`title` names its scenario) with the robots at `starts` and the
    mistakes of `wiring` (the world's `--wiring`) built in; links connected on held time (those
    that cannot, within CONNECT_S of it, stay down); each read of the rig's frames moves time
    on; motors stopped and the clock handed back on the way out. The
    world's files go to a temporary folder, its log's last lines into the error when it does
    not start."""
    from nxtform.scenario.wire import WorldScenario
    from nxtform.simlink.lockstep import LockstepFrames, world_clock_offset_ns
    from nxtform.simlink.world import held_world_args, start_world, stop_world, world_request
    from nxtform.vision.frame_bus import FrameBusReader

    calib = CameraCalibration.load(camera)
    extra = [*held_world_args(), *(["--wiring", wiring] if wiring else [])]
    with tempfile.TemporaryDirectory(prefix="nxtform-calibrate-") as tmp:
        try:
            proc, info = start_world(WorldScenario(title, fleet, arena, starts, seed), Path(tmp),
                                     camera, extra_args=extra)
        except RuntimeError as exc:  # its message ends with the world's last log lines
            raise CalibrationError(str(exc)) from None
        try:
            ls = LockstepClock(info.control, offset_ns=world_clock_offset_ns(info.control))
            frames = FrameBusReader(info.shm)
            t_taken = ls.take()
            links = LinkSet(plan.link(r, devfile_connector(info.bricks[r.brick.address]),
                                      ls.now_ns) for r in fleet.robots)
            ls.links = links
            links.pace_by_commands(True)
            try:
                links.start()
                _connect_held(ls, links, t_taken + int(CONNECT_S * 1e9))
                for link in links:
                    link.restart_schedule(ls.now_ns())
                yield Rig(links, LockstepFrames(frames, ls), Tracker(fleet, calib),
                          clock=ls.now, ask=lambda req: world_request(info, req, 2.0))
            finally:
                links.stop_all()
                with contextlib.suppress(Exception):  # the world takes it back by itself
                    ls.release()
                links.close_all()
                frames.close()
        finally:
            stop_world(proc)
