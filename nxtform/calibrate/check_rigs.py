"""The first-flight check's rigs: a simulated world process on held time, or the lab.

The dry run's world runs on held time (`--held`, as `fly --dry-run --fast`): this process
holds the world's clock and moves it only while it waits, for the bricks' replies while the
links connect and for the camera's frames during the runs, so that the check sees the same
motions however loaded the machine is. The world is reached only through its ptys, its frame
ring and its control socket; the mistakes to build in are handed to it as its `--wiring`.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from nxtform.calibrate.first_flight import CheckPlan
from nxtform.calibrate.motor_sweep import CalibrationError, Rig
from nxtform.config import ArenaConfig, FleetConfig
from nxtform.drive.nxt_link import DOWN, LinkSet, default_connector, devfile_connector
from nxtform.geometry import Array
from nxtform.simlink.lockstep import LockstepClock
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.tracker import Tracker

# Held time while the links connect moves in steps this long, each once every link not yet up
# has its request at its brick or is waiting to retry (wall time for that: CONNECT_WAIT_S).
CONNECT_STEP_NS = 5_000_000
CONNECT_WAIT_S = 0.5
# How long the links get to come up (held time in a dry run, wall time on hardware); a link
# still down then is a robot with "no link".
CONNECT_S = 3.0
HARDWARE_CONNECT_S = 15.0


def _connect_held(ls: LockstepClock, links: LinkSet, t_end_ns: int) -> None:
    """Move held time on in short steps until every link is up or `t_end_ns` has come."""
    while ls.now_ns() < t_end_ns and not links.up_mask().all():
        wall_end = time.monotonic() + CONNECT_WAIT_S
        while time.monotonic() < wall_end:
            pending = ls.pending()
            if all(link.up or link.state == DOWN or pending.get(link.name, 0) > 0
                   for link in links):
                break
            time.sleep(0.0005)
        ls.sleep_until_ns(ls.now_ns() + CONNECT_STEP_NS)


@contextlib.contextmanager
def dry_check_rig(fleet: FleetConfig, arena: ArenaConfig, starts: Array, camera: Path,
                  plan: CheckPlan, seed: int, wiring: str) -> Iterator[Rig]:
    """A held world process with the robots at `starts` and the mistakes of `wiring` (the
    world's `--wiring`) built in; links connected on held time (those that cannot, within
    CONNECT_S of it, stay down); motors stopped and the clock handed back on the way out."""
    from nxtform.scenario.wire import WorldScenario
    from nxtform.simlink.lockstep import LockstepFrames, world_clock_offset_ns
    from nxtform.simlink.world import held_world_args, start_world, stop_world, world_request
    from nxtform.vision.frame_bus import FrameBusReader

    calib = CameraCalibration.load(camera)
    extra = [*held_world_args(), *(["--wiring", wiring] if wiring else [])]
    with tempfile.TemporaryDirectory(prefix="nxtform-check-") as tmp:
        try:
            proc, info = start_world(WorldScenario("calibrate motors --check", fleet, arena,
                                                   starts, seed), Path(tmp), camera,
                                     extra_args=extra)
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


@contextlib.contextmanager
def hardware_check_rig(fleet: FleetConfig, calib: CameraCalibration, plan: CheckPlan,
                       camera_index: int, fps: float = 30.0) -> Iterator[Rig]:
    """The lab: the camera device and each robot's brick as the fleet file names it; links that
    are not up within HARDWARE_CONNECT_S stay down (their robots get "no link")."""
    from nxtform.vision.camera import DeviceSettings, DeviceSource

    links = LinkSet(plan.link(r, default_connector(r), time.monotonic_ns)
                    for r in fleet.robots)
    width, height = calib.image_size
    try:
        source = DeviceSource(DeviceSettings(index=camera_index, width=width, height=height,
                                             fps=fps))
    except BaseException:
        links.close_all(0.2)
        raise
    try:
        links.start()
        t_end = time.monotonic() + HARDWARE_CONNECT_S
        while time.monotonic() < t_end and not links.up_mask().all():
            time.sleep(0.05)
        yield Rig(links, source, Tracker(fleet, calib))
    finally:
        links.close_all()
        source.close()
