"""Command age and pose age through agents against in process, in one run (issue 16).

A world process with 12 mock robots (default Bluetooth timing) and one camera (its frame ring).
Pose age = a frame's capture time (the world's clock) -> its poses in the controller's hands:
(a) in process, a `Tracker` on a `FrameBusReader` of the world's ring as fly tracks (the poses
are in hand when the tracker returns), (b) one camera agent (`nxtform agent camera`, a process
of its own) on the same ring, its poses over Zenoh on loopback filed by `FusedPoseSource` (in
hand when filed: a read only blends what was filed). The two run side by side for
--pose-seconds: both see the same frames in the same seconds, so the machine's load at that
moment is in both figures alike (alternating would give each other seconds' load; the price is
that each tracker is load for the other: two trackers share the 2 cores). Robots stand while
it is measured (before any command, in view on their starts).
Command age: commands at 30 Hz, through the controller's own `LinkSet` (in process), and
through 2 brick agents (`nxtform agent bricks`, Zenoh on loopback) over the same bricks; age =
issue (the controller's hand-over) -> the last telegram written by the link that holds the
robot (`send_delay_ms` of NxtLink: for an agent the network's share is in it, the agent stamps
each command with its age on arrival). The two cannot hold the bricks at once: they take turns,
--cycles times (in process, then agents started afresh), --seconds split between the cycles,
and each side's figure is the median over its cycles (each cycle's pair is in `cmd_cycles`):
a load that comes and goes in the machine falls on both, not on one phase. The process runs as
fly's controller does (`rt.raise_priority`: nice -20, inherited by the links' and Zenoh's
threads) and the commands are issued from a thread at SCHED_RR as fly's loop
(`rt.realtime_thread`), so the controller's side is scheduled as in a flight. Last line: JSON.

    .venv/bin/python tools/bench_agents.py [--seconds 15] [--pose-seconds 10] [--cycles 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nxtform.agents.agent import LEASE_MODEL, LEASE_S  # noqa: E402
from nxtform.agents.launch import DryRunAgents  # noqa: E402
from nxtform.agents.remote import AgentLinks  # noqa: E402
from nxtform.agents.session import open_session  # noqa: E402
from nxtform.drive.nxt_link import LinkSet, NxtLink, devfile_connector  # noqa: E402
from nxtform.rt import raise_priority, realtime_thread  # noqa: E402
from nxtform.runtime.fused_source import FusedPoseSource  # noqa: E402
from nxtform.scenario.resolve import ScenarioOptions, resolve  # noqa: E402
from nxtform.scenario.world_file_cameras import CameraRing, write_camera_rings  # noqa: E402
from nxtform.simlink.lockstep import world_clock_offset_ns  # noqa: E402
from nxtform.simlink.world import start_world, stop_world  # noqa: E402
from nxtform.timebase import s_to_ns  # noqa: E402
from nxtform.vision.calibration import CameraCalibration  # noqa: E402
from nxtform.vision.frame_bus import FrameBusReader  # noqa: E402
from nxtform.vision.tracker import Tracker  # noqa: E402

ROBOTS, RATE_HZ = 12, 30.0
CAMERA = ROOT / "calibration/camera.yaml"
WARM_FRAMES = 15  # frames tracked by both before the measurement (first searches: whole frame)


def drive(links, seconds: float) -> None:
    """Commands at RATE_HZ on a fixed grid, powers changing so each is a new one, from a
    thread scheduled as fly's loop is (`rt.realtime_thread`)."""
    t = threading.Thread(target=_drive, args=(links, seconds), name="bench-drive", daemon=True)
    t.start()
    t.join(seconds + 10.0)


def _drive(links, seconds: float) -> None:
    realtime_thread()
    period = 1.0 / RATE_HZ
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        p = 30 + 10 * ((k // 15) % 2)
        links.command(np.tile([p, p], (ROBOTS, 1)))
        k += 1
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))


def figures(stats: dict) -> dict:
    p50 = [s["send_delay_ms"]["p50"] for s in stats.values() if s["send_delay_ms"]["p50"]]
    p99 = [s["send_delay_ms"]["p99"] for s in stats.values() if s["send_delay_ms"]["p99"]]
    return {"cmd_age_p50_ms": round(float(np.median(p50)), 3),
            "cmd_age_p99_ms": round(float(np.max(p99)), 3),
            "sent": sum(s["sent"] for s in stats.values()),
            "dropped": sum(s["dropped"] for s in stats.values())}


def age_figures(ages_ms: list[float], seen: float) -> dict:
    """p50/p99 of pose ages (ms), their count and the share of robots seen in them."""
    if not ages_ms:
        return {"pose_age_p50_ms": None, "pose_age_p99_ms": None, "pose_frames": 0,
                "pose_seen": seen}
    return {"pose_age_p50_ms": round(float(np.percentile(ages_ms, 50)), 3),
            "pose_age_p99_ms": round(float(np.percentile(ages_ms, 99)), 3),
            "pose_frames": len(ages_ms), "pose_seen": round(seen, 4)}


def pose_ages(tmp: Path, sc, info, seconds: float) -> tuple[dict, dict]:
    """(in process, through the camera agent): pose age figures of the same frames' seconds."""
    import cv2

    cv2.setNumThreads(1)  # as fly's tracker and the camera agent's
    offset = world_clock_offset_ns(info.control)

    def now_ns() -> int:
        return time.monotonic_ns() + offset

    # the world's one ring named for the camera agent (`--device world:cam`)
    write_camera_rings(tmp / "world", [CameraRing("cam", info.shm, tuple(info.image_size),
                                                  CAMERA)])
    (tmp / "cams").mkdir()
    cams = DryRunAgents.prepare(tmp / "cams", sc.fleet, 0, cameras={"cam": CAMERA})
    src = FusedPoseSource(cams.hosts.net, ["cam"], sc.names,
                          open_session(cams.hosts.net.listen, (), "bench"), clock_ns=now_ns)
    src.start()
    reader = FrameBusReader(info.shm)
    tracker = Tracker(sc.fleet, CameraCalibration.load(CAMERA))
    try:
        cams.start(tmp / "world" / "world.json")
        if not src.wait_frame(WARM_FRAMES, 60.0, ["cam"]):
            raise SystemExit(f"bench_agents: the camera agent published no frame "
                             f"{WARM_FRAMES} within 60 s: {cams.exits()}")
        for _ in range(WARM_FRAMES):
            frame = reader.read(1.0)
            if frame is not None:
                tracker.update(frame.image, frame.t_capture)
        local, seen, ring = [], [], []
        warm = len(src.age_ms["cam"])
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            frame = reader.read(0.2)
            if frame is None:
                continue
            t_ns = s_to_ns(frame.t_capture)
            ring.append((now_ns() - t_ns) / 1e6)  # the world's share: rendered, in the ring
            res = tracker.update(frame.image, frame.t_capture)
            local.append((now_ns() - t_ns) / 1e6)
            seen.append(float(np.mean(res.seen)))
        remote = list(src.age_ms["cam"])[warm:]
        got = src.read((src.newest_ns or 0) / 1e9)  # who is seen, at its newest capture
        # messages older than the fleet's max age (250 ms) are dropped, not filed: counted here
        stale = src.rejected()["cam"]["stale"]
        in_ring = {"frame_in_ring_p50_ms": round(float(np.percentile(ring, 50)), 3),
                   "frame_in_ring_p99_ms": round(float(np.percentile(ring, 99)), 3)
                   } if ring else {}
        return ({**age_figures(local, float(np.mean(seen)) if seen else 0.0), **in_ring},
                {**age_figures(remote, float(np.mean(got.valid))), "pose_stale_dropped": stale})
    finally:
        src.close()
        cams.stop()
        tracker.close()
        reader.close()


def _local_phase(sc, info, seconds: float) -> dict:
    """Commands through the controller's own `LinkSet` for `seconds`: its figures."""
    own = LinkSet([NxtLink(r, connect=devfile_connector(info.bricks[r.brick.address]),
                           lease_s=LEASE_S, lease_model=LEASE_MODEL)
                   for r in sc.fleet.robots])
    with own:
        t_end = time.monotonic() + 20
        while not own.up_mask().all() and time.monotonic() < t_end:
            time.sleep(0.05)
        drive(own, seconds)
        return figures(own.stats())


def _agents_phase(tmp: Path, sc, seconds: float) -> dict:
    """Commands through 2 brick agents (started here, stopped after) for `seconds`."""
    tmp.mkdir()
    agents = DryRunAgents.prepare(tmp, sc.fleet, 2)
    links = AgentLinks(agents.hosts, sc.names, open_session(
        agents.hosts.net.listen, (), "bench")).start()
    agents.start(tmp.parent / "world" / "world.json")
    try:
        t_end = time.monotonic() + 30
        while not links.up_mask().all() and time.monotonic() < t_end:
            time.sleep(0.05)
        drive(links, seconds)
        time.sleep(0.3)  # the agents' last state
        st = links.stats()
        remote = figures(st)
        net = [s["agent"]["net_age_ms"] for s in st.values()]
        remote["net_age_p50_ms"] = round(float(np.median([n["p50"] for n in net])), 3)
        remote["net_age_p99_ms"] = round(float(np.max([n["p99"] for n in net])), 3)
        return remote
    finally:
        links.close_all()
        agents.stop()


def command_ages(tmp: Path, sc, info, seconds: float, cycles: int
                 ) -> tuple[dict, dict, list[dict]]:
    """(in process, through 2 brick agents, each cycle's pair): command age figures.

    The two cannot hold the same bricks at once, so they take turns, `cycles` times, each
    `seconds / cycles` long: a pair's two phases are seconds apart, and the figures are the
    medians over the cycles (one cycle hit by another job's burst moves them little)."""
    each = seconds / cycles
    pairs = []
    for k in range(cycles):
        local = _local_phase(sc, info, each)
        remote = _agents_phase(tmp / f"agents-{k}", sc, each)
        print(f"cycle {k + 1}/{cycles}: commands in process {local}, through 2 agents "
              f"{remote}, load {os.getloadavg()[0]:.2f}", flush=True)
        pairs.append({"in_process": local, "through_agents": remote,
                      "added_cmd_age_p99_ms": added(remote, local, "cmd_age_p99_ms")})

    def med(side: str) -> dict:
        rows = [p[side] for p in pairs]
        out = {k: round(float(np.median([r[k] for r in rows])), 3) for k in rows[0]
               if k not in ("sent", "dropped")}
        return {**out, "sent": sum(r["sent"] for r in rows),
                "dropped": sum(r["dropped"] for r in rows)}

    return med("in_process"), med("through_agents"), pairs


def added(remote: dict, local: dict, key: str) -> float | None:
    """remote - local of `key` (ms), None when either is missing."""
    if remote.get(key) is None or local.get(key) is None:
        return None
    return round(remote[key] - local[key], 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="each command-age phase")
    ap.add_argument("--pose-seconds", type=float, default=10.0, help="the pose-age phase")
    ap.add_argument("--cycles", type=int, default=3,
                    help="turns of in process, then agents, that --seconds is split into")
    a = ap.parse_args()
    # As fly runs its controller: every thread at nice -20 (the links', Zenoh's), and the
    # thread that issues the commands (fly's loop) at SCHED_RR, when permitted.
    scheduling = raise_priority()
    tmp = Path(tempfile.mkdtemp(prefix="bench_agents-"))
    sc = resolve(ScenarioOptions(robots=ROBOTS, seed=1, fleet=ROOT / "configs/fleet.yaml",
                                 arena=ROOT / "configs/arena.yaml",
                                 formations=ROOT / "tests/agents/missions/formations.yaml",
                                 formation="grid"))
    wproc, info = start_world(sc.for_world(), tmp / "world", CAMERA)
    try:
        pose_local, pose_remote = pose_ages(tmp, sc, info, a.pose_seconds)
        print(f"poses in process: {pose_local}\nposes through a camera agent: {pose_remote}",
              flush=True)
        cmd_local, cmd_remote, cycles = command_ages(tmp, sc, info, a.seconds, a.cycles)
    finally:
        stop_world(wproc)
    local, remote = {**cmd_local, **pose_local}, {**cmd_remote, **pose_remote}
    print(json.dumps({"bench": "agents", "robots": ROBOTS, "rate_hz": RATE_HZ,
                      "agents": 2, "camera_agents": 1, "fps": info.fps,
                      "seconds": a.seconds, "pose_seconds": a.pose_seconds,
                      "in_process": local, "through_agents": remote,
                      **{f"added_{k}": added(remote, local, k)
                         for k in ("cmd_age_p50_ms", "cmd_age_p99_ms", "pose_age_p50_ms",
                                   "pose_age_p99_ms")},
                      "cmd_cycles": cycles, "scheduling": scheduling,
                      "load_avg_1m": round(os.getloadavg()[0], 2)}))
    subprocess.run(["rm", "-rf", str(tmp)], check=False)


if __name__ == "__main__":
    main()
