"""The devices a flight runs with: the camera, the bricks, the motor calibration, the world.

On hardware: the camera device of `--camera-device` (its size checked against the calibration)
and the bricks of the fleet file. In a dry run: a world process started for the run (its
scenario.json in the run's folder), or the running world `NXTFORM_WORLD` names, reached only
through its frame ring, its brick ptys and its control socket (`nxtform.simlink`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from nxtform.config import RobotConfig
from nxtform.drive.diffdrive import MotorCalibration
from nxtform.drive.nxt_link import (
    Connector,
    LinkSet,
    NxtLink,
    default_connector,
    devfile_connector,
)
from nxtform.errors import ConfigError
from nxtform.nominal import NOMINAL_MOTOR
from nxtform.runtime.lifecycle import RunEndedError
from nxtform.scenario.scenario import Scenario
from nxtform.scenario.wire import WorldInfo
from nxtform.simlink.client import WorldLinkError
from nxtform.simlink.lockstep import world_clock_offset_ns
from nxtform.simlink.world import (
    ENV_WORLD,
    WorldLaunch,
    held_world_args,
    launch_world,
    stop_world,
)
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.camera import DeviceSettings, FrameSource, load_device_settings

ENV_CAMERA_INDEX = "NXTFORM_CAMERA_INDEX"
LINKS_UP_TIMEOUT_S = 10.0


def world_log_tail(out: Path, lines: int = 5) -> str:
    """The last lines of the world process's log, for a message whose cause is the world."""
    log = out / "world.log"
    try:
        text = log.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    return f"; the end of {log}: " + " | ".join(text[-lines:]) if text else ""

def motor_calibration(path: Path, names: list[str], dry_run: bool = False
                      ) -> tuple[MotorCalibration, str]:
    """The motors' calibration for the team `names`, and where it came from. A robot missing
    from the file is an error naming it, but in a dry run, whose robots beyond the fleet
    file's are simulated ones no calibration can know: those fly with the nominal motor."""
    if path.exists() and dry_run:
        calib, missing = MotorCalibration.load_or_nominal(path, names)
        if missing:
            m = NOMINAL_MOTOR
            print(f"nxtform fly: {path} has no entry for {', '.join(missing)}: the nominal "
                  f"motor for {'it' if len(missing) == 1 else 'them'} (gain "
                  f"{m.gain_dps_per_power:g} deg/s per power, deadband "
                  f"{m.deadband_power:g})", file=sys.stderr)
        return calib, str(path)
    if path.exists():
        return MotorCalibration.load(path, names), str(path)
    m = NOMINAL_MOTOR
    print(f"nxtform fly: {path} not found: using nominal motor calibration (gain "
          f"{m.gain_dps_per_power:g} deg/s per power, deadband {m.deadband_power:g}); run "
          "`nxtform calibrate motors` for better tracking", file=sys.stderr)
    return MotorCalibration.nominal(len(names)), "nominal"


def connect_world(a: argparse.Namespace, sc: Scenario, out: Path,
                  launch: WorldLaunch | None = None) -> tuple[Any, Any, int]:
    """(world process or None, WorldInfo or None, the world's clock minus this machine's
    monotonic clock in ns): the running world `NXTFORM_WORLD` names, the world `launch`ed for
    this dry run (`launch_world`, started before this process's own start-up), a world process
    started now with the scenario written to out/scenario.json (its log in out/world.log), or
    none on hardware (offset 0)."""
    from_env = os.environ.get(ENV_WORLD)
    if not from_env and not a.dry_run:
        return None, None, 0
    if from_env:
        try:
            info = WorldInfo.load(from_env)
            return None, info, world_clock_offset_ns(info.control)
        except (ConfigError, WorldLinkError) as exc:
            raise ConfigError(f"{ENV_WORLD}={from_env}: expected the world.json of a running "
                              f"world (nxtform world prints it): {exc}") from None
    try:
        if launch is None:
            launch = launch_world(sc.for_world(), out, a.camera,
                                  extra_args=held_world_args() if a.fast else ())
        proc, info = launch.proc, launch.ready()
    except RuntimeError as exc:  # its message ends with the world's last log lines
        raise RunEndedError(f"failed: {exc}", device=True) from None
    try:
        return proc, info, world_clock_offset_ns(info.control)
    except WorldLinkError as exc:
        stop_world(proc)
        raise RunEndedError(f"failed: the world's control socket: {exc}{world_log_tail(out)}",
                             device=True) from None


def open_frames(info: Any, device: DeviceSettings | None) -> FrameSource:
    if info is not None:
        from nxtform.vision.frame_bus import FrameBusReader

        return FrameBusReader(info.shm)
    from nxtform.vision.camera import DeviceSource

    return DeviceSource(device or DeviceSettings())


def read_device_settings(path: Path, environ: Mapping[str, str] = os.environ
                         ) -> DeviceSettings:
    """The camera device as a flight reads it: the file (`--camera-device`; defaults when it is
    missing), `NXTFORM_CAMERA_INDEX` over its index."""
    settings = load_device_settings(path) if path.exists() else DeviceSettings()
    index = environ.get(ENV_CAMERA_INDEX)
    if index is not None:
        if not index.isdigit():
            raise ConfigError(f"{ENV_CAMERA_INDEX}: expected a device index (0, 1, ...), "
                              f"got {index!r}")
        settings = dataclasses.replace(settings, index=int(index))
    return settings


def camera_device(path: Path, calib: CameraCalibration, calib_from: Path) -> DeviceSettings:
    """The camera device's settings (`read_device_settings`), checked against the
    calibration's image size: poses from a camera calibrated at another size would be wrong
    everywhere."""
    settings = read_device_settings(path)
    w, h = calib.image_size
    if (settings.width, settings.height) != (w, h):
        raise ConfigError(
            f"{path}: width, height: expected the size {calib_from} was calibrated at, {w}x{h}, "
            f"got {settings.width}x{settings.height} (calibrate again at that size, or set it)")
    return settings


def brick_connector(robot: RobotConfig, info: Any) -> Connector:
    """mock:<name> bricks resolve to the running world's ptys; others as the fleet file says."""
    if robot.brick.kind != "mock" or info is None:
        return default_connector(robot)
    path = info.bricks.get(robot.brick.address)
    if path is None:
        raise ConfigError(f"robot {robot.name}: the running world has no brick "
                          f"mock:{robot.brick.address} (it has {', '.join(info.bricks)})")
    return devfile_connector(path)


def wait_links_up(links: Any, step: Callable[[], None] | None = None,
                  timeout_s: float = LINKS_UP_TIMEOUT_S) -> None:
    """Until every link is up, within `timeout_s` of wall time; on held time `step` moves the
    world on between looks (the bricks answer only as time passes)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if links.up_mask().all():
            return
        if step is None:
            time.sleep(0.02)
        else:
            step()
    down = [f"{link.name} ({link.last_error or link.state})" for link in links if not link.up]
    raise RunEndedError(f"failed: bricks not reachable within {timeout_s:g} s: "
                         + ", ".join(down), device=True)


# --------------------------------------------------------------------- links held by agents
# Brick agents start as processes of their own (Python, nxt-python, Zenoh) before their links
# connect: on a loaded 2-core machine that is seconds more than the controller's own links.
AGENT_LINKS_UP_TIMEOUT_S = 30.0


def open_links(sc: Scenario, make_link: Callable[[RobotConfig], NxtLink],
               hosts: Any = None, clock_ns: Callable[[], int] = time.monotonic_ns) -> Any:
    """The run's links: the controller's own (`make_link`) for every robot, or, with a hosts
    configuration (`nxtform.agents.hosts.HostsConfig`), its own for the robots no agent holds
    and `AgentLinks` over Zenoh for the others (on the loop's clock, `clock_ns`), as one
    LinkSet-like `FleetLinks`."""
    if hosts is None:
        return LinkSet([make_link(r) for r in sc.fleet.robots])
    from nxtform.agents.remote import AgentLinks, FleetLinks
    from nxtform.agents.session import open_session

    remote = hosts.remote()
    own = LinkSet([make_link(r) for r in sc.fleet.robots if r.name not in remote])
    held = [n for n in sc.names if n in remote]
    session = open_session(hosts.net.listen, hosts.net.connect, f"{hosts.source}: controller")
    parts = ([own] if len(own) else []) + [AgentLinks(hosts, held, session, clock_ns)]
    return FleetLinks(sc.names, parts)
