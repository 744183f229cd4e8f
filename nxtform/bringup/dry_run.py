"""The doctor's rows against the simulated world, started as `fly --dry-run` starts one: a world
process (`nxtform.simlink.world`) reached only through its brick ptys, its frame ring and its
control socket. Rows with no meaning there (adapters, USB, /dev/video*) check what stands in
for them and say so; the bricks, the camera's size and rate, the calibration files and the
scheduling limits are checked as on hardware.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from nxtform.bringup import bluetooth, calibration_files, camera, reach, realtime
from nxtform.bringup.lab import DoctorOptions, Probes
from nxtform.bringup.rows import Row, System, ok, todo
from nxtform.config import ArenaConfig, FleetConfig, load_arena, load_fleet
from nxtform.drive.nxt_link import devfile_connector
from nxtform.scenario.wire import WorldInfo, WorldScenario
from nxtform.simlink.world import start_world, stop_world, world_request
from nxtform.vision.frame_bus import FrameBusReader

WORLD_CHECK = "simulated world"
RATE_WINDOW_S = 0.7


def start_poses(fleet: FleetConfig, arena: ArenaConfig) -> np.ndarray:
    """The robots side by side across the arena's middle, heading +y, a robot's width apart."""
    n = len(fleet.robots)
    gap = 3 * max(r.radius_m for r in fleet.robots)
    cx, cy = arena.centre
    xs = cx + (np.arange(n) - (n - 1) / 2) * gap
    return np.column_stack([xs, np.full(n, cy), np.full(n, math.pi / 2)])


def brick_key(robot: Any) -> str:
    """How world.json names a robot's brick: its mock name, else the robot's own name."""
    return robot.brick.address if robot.brick.kind == "mock" else robot.name


def dry_run_rows(o: DoctorOptions, system: System, probes: Probes | None = None,
                 seed: int = 1) -> list[Row]:
    """Every row against a world started for the check (its files in a temporary folder)."""
    p = probes or Probes()
    fleet, arena = load_fleet(o.fleet), load_arena(o.arena)
    calib = calibration_files.load_camera(o.camera)
    if isinstance(calib, Row):  # the world draws with this file: it cannot start without it
        return [calib, todo(WORLD_CHECK, f"not started: it draws with {o.camera}",
                            "see the camera calibration row")]
    with tempfile.TemporaryDirectory(prefix="nxtform-doctor-") as tmp:
        scenario = WorldScenario("doctor", fleet, arena, start_poses(fleet, arena), seed)
        try:
            proc, info = start_world(scenario, Path(tmp), o.camera, linger_s=2.0)
        except RuntimeError as exc:  # its message ends with the world's last log lines
            return [todo(WORLD_CHECK, str(exc), "see the lines above; python -m hw_mock --help")]
        try:
            status = world_request(info, {"cmd": "status"}, timeout_s=o.timeout_s)
            rows = _stand_ins(fleet, info, status, system)
            rows += reach.brick_rows(fleet, {r.name: devfile_connector(info.bricks[brick_key(r)])
                                             for r in fleet.robots}, o.timeout_s)
            rows += [_frame_ring_row(info, system), _frames_row(info, calib.image_size),
                     calibration_files.camera_row(o.camera, calib, info.image_size,
                                                  "the world's camera", arena,
                                                  default_ok="the camera the world draws with"),
                     calibration_files.motors_row(o.motors, fleet,
                                                  nominal_ok="fly --dry-run flies with them")]
            world_sched = f"; the world process runs at {status.get('scheduling', '?')}"
            for row in (realtime.realtime_row(system, p.try_realtime),
                        realtime.nice_row(system, p.try_nice)):
                rows.append(Row(row.check, row.ok, row.detail + world_sched, row.fix))
            return rows
        finally:
            stop_world(proc)


def _stand_ins(fleet: FleetConfig, info: WorldInfo, status: dict[str, Any],
               system: System) -> list[Row]:
    """Python RFCOMM, adapters, rfcomm devices and USB, as the dry run replaces them."""
    n = len(fleet.robots)
    rows = [ok(bluetooth.RFCOMM_CHECK, "dry run: no Bluetooth; the bricks are reached through "
               "nxt-python's devfile backend on the world's ptys")]
    if status.get("pid") == info.pid:
        rows.append(ok(bluetooth.ADAPTER_CHECK, f"stands in: the world process (pid {info.pid}) "
                       "answers on its control socket; its bricks keep Bluetooth's timing"))
    else:
        rows.append(todo(bluetooth.ADAPTER_CHECK, f"the control socket answered for pid "
                         f"{status.get('pid')}, world.json names {info.pid}",
                         "stop stray hw_mock processes and run again"))
    ptys = [info.bricks.get(brick_key(r)) for r in fleet.robots]
    missing = [r.name for r, path in zip(fleet.robots, ptys, strict=True) if path is None]
    problems = [bluetooth.device_problem(path, System(access=system.access))
                for path in ptys if path is not None]
    bad = next((pr for pr in problems if pr is not None), None)
    if missing:
        rows.append(todo(bluetooth.DEVFILE_CHECK, f"the world has no brick for "
                         f"{', '.join(missing)}", "a bug: report it with the fleet file"))
    elif bad is not None:
        rows.append(todo(bluetooth.DEVFILE_CHECK, f"stand-in pty: {bad[0]}", bad[1]))
    else:
        rows.append(ok(bluetooth.DEVFILE_CHECK, f"stands in: {n} ptys of the world "
                       f"({ptys[0]}, ...), character devices, readable and writable"))
    rows.append(ok("nxt on usb", f"not used: the dry run's {n} bricks are all on ptys"))
    return rows


def _frame_ring_row(info: WorldInfo, system: System) -> Row:
    """The frame ring in /dev/shm stands in for /dev/videoN."""
    ring = Path("/dev/shm") / info.shm.lstrip("/")
    if not ring.exists() or not system.can_read_write(ring):
        return todo(camera.DEVICES_CHECK, f"the world's frame ring {ring} cannot be opened",
                    "stop stray hw_mock processes, then run again")
    return ok(camera.DEVICES_CHECK, f"stands in: the world's frame ring {ring} "
              f"({info.image_size[0]}x{info.image_size[1]})")


def _frames_row(info: WorldInfo, size: tuple[int, int]) -> Row:
    """Frames of the calibration's size, at the world's rate; exposure fixed by the world."""
    reader = FrameBusReader(info.shm)
    try:
        frame = reader.read(2.0)
        if frame is None:
            return todo(camera.OPEN_CHECK, "the world published no frame within 2 s",
                        "the machine is overloaded: see uptime, then run again")
        got = (int(frame.image.shape[1]), int(frame.image.shape[0]))
        n0, t0 = reader.frames_written(), time.monotonic()
        time.sleep(RATE_WINDOW_S)
        rate = (reader.frames_written() - n0) / (time.monotonic() - t0)
    finally:
        reader.close()
    if got != tuple(size):
        return todo(camera.OPEN_CHECK, f"frames are {got[0]}x{got[1]}, the calibration is for "
                    f"{size[0]}x{size[1]}", "a bug: the world draws with the calibration file")
    if rate < camera.MIN_RATE * info.fps:
        return todo(camera.OPEN_CHECK, f"{got[0]}x{got[1]} at {rate:.1f} fps, the world's "
                    f"camera runs at {info.fps:g}", "the machine is overloaded: see uptime")
    return ok(camera.OPEN_CHECK, f"{got[0]}x{got[1]} at {rate:.1f} fps (the world's "
              f"{info.fps:g}); exposure fixed: the world draws every frame with one exposure")
