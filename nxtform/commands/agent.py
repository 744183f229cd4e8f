"""`nxtform agent`: a brick agent or a camera agent over Zenoh, or the fleet's key.

A brick agent holds the links of some robots, commanded over Zenoh; a camera agent publishes
one camera's poses over Zenoh.

`nxtform agent bricks --fleet part.yaml` holds the links of the part file's robots exactly as
`nxtform fly` holds its own (lease, heartbeats, reconnect), takes their commands from the one
controller its `agent:` section names (signed with the fleet's key) and publishes their state.
With `--dry-run` the fleet's `mock:` bricks are the running world's (NXTFORM_WORLD names its
world.json). SIGTERM, Ctrl-C, the end of `--duration` or (for an agent `fly` started) the end of
its parent brake every motor; a SIGKILL leaves the lease to stop them.

`nxtform agent camera --fleet part.yaml --camera CALIB --device DEV` tracks the part file's
markers in one camera's frames (a device index, a frame ring `shm:NAME`, or the dry run's world's
camera `world:NAME`) and publishes each frame's poses on the shared floor frame. docs/agents.md.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from nxtform.commands._inputs import HelpFormatter, number
from nxtform.errors import ConfigError, UsageError

# Set by `fly --agents N` on the agents it starts: they end (braking) when that process is gone.
ENV_PARENT = "NXTFORM_AGENT_PARENT"  # nxtform.agents.launch sets it
EPILOG = """\
examples:
  nxtform agent key configs/lab.key                make the fleet's shared key (mode 600)
  nxtform agent bricks --fleet part-a.yaml         hold part-a.yaml's robots for its controller
  NXTFORM_WORLD=runs/world-.../world.json nxtform agent bricks --fleet part.yaml --dry-run
  nxtform agent camera --fleet cam-a.yaml --camera calibration/cam-a.yaml --device 0
"""


def register(sub: Any) -> None:
    p = sub.add_parser("agent", help="a brick or camera agent over Zenoh, or the fleet's key",
                       description=__doc__.splitlines()[0].split(": ", 1)[1], epilog=EPILOG,
                       formatter_class=HelpFormatter)
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    b = kinds.add_parser("bricks", help="hold the links of a part file's robots",
                         formatter_class=HelpFormatter)
    b.add_argument("--fleet", type=Path, required=True, metavar="FILE",
                   help="part file: an `agent:` section and the robots it holds (a fleet file)")
    b.add_argument("--dry-run", action="store_true",
                   help="mock: bricks are the running world's (NXTFORM_WORLD=<world.json>)")
    _duration_option(b)
    b.set_defaults(func=run_bricks)
    c = kinds.add_parser("camera", help="track one camera and publish its poses",
                         formatter_class=HelpFormatter)
    c.add_argument("--fleet", type=Path, required=True, metavar="FILE",
                   help="part file: an `agent:` section and the robots whose markers it tracks")
    c.add_argument("--camera", type=Path, required=True, metavar="CALIB",
                   help="this camera's calibration, its pose on the floor frame every camera "
                        "of the fleet shares")
    c.add_argument("--device", required=True, metavar="DEV",
                   help="INDEX: a camera device (0, 1, ...); shm:NAME: a frame ring; "
                        "world:CAMERA: that camera of the running dry-run world "
                        "(NXTFORM_WORLD=<world.json>)")
    c.add_argument("--capture-clock", choices=("host", "wall"), default=None,
                   help="what the published capture times are on: host, the frames' own clock "
                        "(one host: the controller's too); wall, this host's wall clock, for "
                        "cameras on several hosts kept in step by chrony or PTP (default: wall "
                        "for a device, host for a ring or a world's camera)")
    _duration_option(c)
    c.set_defaults(func=run_camera)
    k = kinds.add_parser("key", help="write a new random fleet key (hex, mode 600)",
                         formatter_class=HelpFormatter)
    k.add_argument("file", type=Path, metavar="FILE", help="where to write it (not an existing "
                   "file)")
    k.set_defaults(func=run_key)


def _duration_option(p: argparse.ArgumentParser) -> None:
    """An agent runs until SIGTERM or Ctrl-C, or for --duration."""
    p.add_argument("--duration", type=number("seconds", 0.0, None, lo_open=True),
                   default=None, metavar="S", help="end after S seconds (default: run until "
                   "SIGTERM or Ctrl-C)")


def run_key(a: argparse.Namespace) -> int:
    from nxtform.agents.hosts import write_key

    try:
        write_key(a.file)
    except FileExistsError:
        raise UsageError(f"{a.file}: expected a new file, it exists (a key is never "
                         "overwritten)") from None
    except OSError as exc:
        raise UsageError(f"{a.file}: cannot write a key there ({exc.strerror})") from None
    print(f"nxtform agent: wrote a new fleet key to {a.file} (give the controller and every "
          "agent of the fleet a copy, mode 600)")
    return 0


def _held_world_pending(dry_run: bool) -> Callable[[], dict[str, int]] | None:
    """A dry run's world whose clock is held: the links wait for the controller to say when
    held time begins, and settle with what the world's bricks have read and not answered
    (returned: a request on the world's control socket); None for any other world, or
    hardware."""
    if not dry_run:
        return None
    from nxtform.scenario.wire import WorldInfo
    from nxtform.simlink.client import WorldLinkError
    from nxtform.simlink.world import ENV_WORLD, world_request

    path = os.environ[ENV_WORLD]  # (checked by _connector)
    info = WorldInfo.load(path)
    try:
        held = bool(world_request(info, {"cmd": "clock"})["held"])
    except (OSError, WorldLinkError) as exc:
        raise UsageError(f"--dry-run: the world of {path} does not answer on its control "
                         f"socket ({exc})") from None
    if not held:
        return None
    return lambda: dict(world_request(info, {"cmd": "pending"})["pending"])


def _connector(dry_run: bool) -> Any:
    """How the agent reaches each robot's brick: the world's ptys in a dry run (the rule of
    `runtime.devices.brick_connector`, the controller's own)."""
    from nxtform.drive.nxt_link import default_connector

    if not dry_run:
        return default_connector
    from nxtform.runtime.devices import brick_connector
    from nxtform.scenario.wire import WorldInfo
    from nxtform.simlink.world import ENV_WORLD

    path = os.environ.get(ENV_WORLD)
    if not path:
        raise UsageError(f"--dry-run: expected {ENV_WORLD}=<the world.json of a running world> "
                         "(nxtform world prints it)")
    info = WorldInfo.load(path)
    return lambda robot: brick_connector(robot, info)


def run_bricks(a: argparse.Namespace) -> int:
    from nxtform.agents.agent import BrickAgent, agent_links, tune_process
    from nxtform.agents.held import AgentClock
    from nxtform.agents.hosts import load_agent
    from nxtform.agents.session import open_session
    from nxtform.rt import raise_priority

    cfg = load_agent(a.fleet)
    parent = _parent()
    scheduling = raise_priority()  # as fly's own links: before any thread starts (inherited)
    clock = AgentClock()  # the host's; a controller on held time moves it (agents.held)
    links = agent_links(cfg.fleet.robots, _connector(a.dry_run), clock)  # bad brick: exit 2
    pending = _held_world_pending(a.dry_run)
    held_world = pending is not None
    session = open_session(cfg.net.listen, cfg.net.connect, f"{a.fleet}: agent")
    agent = BrickAgent(cfg, links, session, clock, pending)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        agent.start(links_now=not held_world)
        tuned = tune_process()
        held_note = ("; the world's clock is held: the links connect when the controller "
                     "says held time begins, and on held time a message is taken in order "
                     "whatever its age" if held_world else "")
        print(f"nxtform {agent.accepts()}; scheduling {scheduling}; {tuned}{held_note}",
              file=sys.stderr, flush=True)
        why = _serve(agent, stop, parent, a.duration)
    finally:
        agent.close()  # every motor braked first
    print(f"nxtform agent {cfg.name}: {why}; motors braked", file=sys.stderr, flush=True)
    return 0


def _camera_frames(device: str, size: tuple[int, int]) -> Any:
    """The frames of `--device` (checked against the calibration's image size)."""
    if device.isdigit():
        from nxtform.vision.camera import DeviceSettings, DeviceSource

        return DeviceSource(DeviceSettings(index=int(device), width=size[0], height=size[1]))
    kind, _, name = device.partition(":")
    if kind == "world" and name:
        from nxtform.scenario.world_file_cameras import read_camera_rings
        from nxtform.simlink.world import ENV_WORLD

        path = os.environ.get(ENV_WORLD)
        if not path:
            raise UsageError(f"--device {device}: expected {ENV_WORLD}=<the world.json of a "
                             "running world with cameras>")
        rings = read_camera_rings(Path(path).parent if Path(path).is_file() else Path(path))
        if name not in rings:
            raise UsageError(f"--device {device}: expected one of the world's cameras "
                             f"({', '.join(rings)})")
        kind, name = "shm", rings[name].shm
    if kind != "shm" or not name:
        raise UsageError(f"--device {device!r}: expected a device index, shm:NAME or "
                         "world:CAMERA")
    from nxtform.vision.frame_bus import FrameBusReader

    try:
        ring = FrameBusReader(name)
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(f"--device {device}: expected a frame ring ({exc})") from None
    if (ring.width, ring.height) != tuple(size):
        ring.close()
        raise UsageError(f"--device {device}: its frames are {ring.width}x{ring.height}, the "
                         f"calibration's {size[0]}x{size[1]}: expected the same")
    return ring


def run_camera(a: argparse.Namespace) -> int:
    import cv2

    from nxtform.agents.poses import load_camera_agent
    from nxtform.agents.session import open_session
    from nxtform.rt import raise_priority
    from nxtform.runtime.camera_agent import CameraAgent
    from nxtform.vision.calibration import CameraCalibration

    cfg = load_camera_agent(a.fleet)
    calib = CameraCalibration.load(a.camera)
    parent = _parent()
    # As fly's own tracker: raised as the world and the controller are (a camera agent starved
    # by other work leaves the controller without poses), OpenCV on one thread.
    scheduling = raise_priority()
    cv2.setNumThreads(1)
    frames = _camera_frames(a.device, calib.image_size)
    try:
        session = open_session(cfg.net.listen, cfg.net.connect, f"{a.fleet}: camera agent")
    except BaseException:
        frames.close()
        raise
    clock = a.capture_clock or ("wall" if a.device.isdigit() else "host")
    agent = CameraAgent(cfg, calib, frames, session, a.device, capture_clock=clock)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if parent is not None:  # end with the process that started it
        threading.Thread(target=_watch_parent, args=(parent, stop), daemon=True).start()
    try:
        agent.start()
        print(f"nxtform {agent.accepts()}; scheduling {scheduling}", file=sys.stderr,
              flush=True)
        t_end = None if a.duration is None else time.monotonic() + a.duration
        why = agent.serve(stop, t_end)
    finally:
        agent.close()
    print(f"nxtform agent {cfg.name}: {why}; {agent.published} frames published",
          file=sys.stderr, flush=True)
    return 0


def _watch_parent(parent: int, stop: threading.Event) -> None:
    while not stop.wait(0.2):
        if os.getppid() != parent:
            stop.set()


def _parent() -> int | None:
    value = os.environ.get(ENV_PARENT)
    if value is None:
        return None
    if not value.isdigit():
        raise ConfigError(f"{ENV_PARENT}: expected a process id, got {value!r}")
    return int(value)


def _serve(agent: Any, stop: threading.Event, parent: int | None, duration: float | None
           ) -> str:
    """Until a signal, the duration or the parent's end; says once when every link is up."""
    t_end = None if duration is None else time.monotonic() + duration
    said_up = False
    while not stop.wait(0.1):
        if not said_up and agent.links.up_mask().all():
            said_up = True
            print(f"nxtform agent {agent.cfg.name}: every link up", file=sys.stderr, flush=True)
        if parent is not None and os.getppid() != parent:
            return "its parent process ended"
        if t_end is not None and time.monotonic() >= t_end:
            return "duration reached"
    return "stopped by a signal"
