"""Camera agents over Zenoh on loopback, on held time: two real `nxtform agent camera`
processes track the two frame rings of a world that sees a longer floor with two cameras; the
controller's side fuses their messages. A robot driven (by the fused poses themselves) from the
first camera's view through the overlap into the second's is measured in every frame on the way,
by both cameras in the overlap, its track never lost; forged messages are dropped; bad input is
one line, exit code 2.

The world moves only when the test has each camera's message of the last frame (held time), so
no frame is lost to a busy machine: what is tested is the views and the fusion, not the load."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from support import finish, wait_for

from hw_mock.lockstep import Stepper
from hw_mock.process import WorldOptions, WorldProcess
from nxtform.agents import wire
from nxtform.agents.hosts import Link, load_hosts, load_key, robot_entry, write_key
from nxtform.agents.launch import DryRunAgents
from nxtform.agents.poses import PoseFrame, Sighting, poses_key
from nxtform.agents.session import free_tcp_endpoint, open_session
from nxtform.config import ArenaConfig, mock_fleet
from nxtform.runtime.fused_source import FusedPoseSource
from nxtform.scenario.wire import WorldScenario
from nxtform.scenario.world_file_cameras import WorldCamera, read_camera_rings, write_world_cameras
from nxtform.simlink.world import start_world, stop_world
from nxtform.vision.fusion import SIGMA0_M, fuse
from nxtform.vision.fusion_floor import row_of_cameras

ROOT = Path(__file__).resolve().parents[2]
FLOOR = ArenaConfig(0.0, 0.0, 8.0, 3.0)
FLEET = mock_fleet(2)
# r1 starts in camera a's view only and is driven along y = 1.5 into camera b's; r2 stands in a's
STARTS = np.array([[2.4, 1.5, 0.0], [1.2, 0.8, 2.0]])
X_END = 5.9
FRAME_WAIT_S = 20.0  # wall time a step waits for both agents' messages (never hit when well)


def part_file(path: Path, name: str, key_file: Path, endpoint: str) -> Path:
    doc = {"agent": {"name": name, "fleet": "floor", "controller": "ctl",
                     "key_file": str(key_file), "connect": [endpoint], "max_age_ms": 10_000},
           "robots": [robot_entry(r) for r in FLEET.robots]}
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def steer(pose: Sighting) -> np.ndarray:
    """Powers (left, right) that keep r1 on y = 1.5 heading +x (a small P law on the fused pose)."""
    c = -35.0 * math.remainder(pose.theta, math.tau) - 25.0 * (pose.y - 1.5)
    c = float(np.clip(c, -20, 20))
    return np.array([[55.0 - c, 55.0 + c], [0.0, 0.0]])


@pytest.fixture
def floor(tmp_path):
    cams = []
    for name, calib in zip(("a", "b"), row_of_cameras(FLOOR, 2), strict=True):
        calib.save(tmp_path / f"camera-{name}.yaml")
        cams.append(WorldCamera(name, tmp_path / f"camera-{name}.yaml"))
    write_world_cameras(tmp_path, cams)
    sc = WorldScenario("crossing", FLEET, FLOOR, STARTS, seed=5)
    wp = WorldProcess(WorldOptions(sc, tmp_path / "unused.yaml", 30.0, 0.002, tmp_path, None,
                                   1.0, clock_start_ns=0, held=True)).start()
    yield wp, tmp_path
    wp.close()


def start_agents(tmp_path: Path, endpoint: str) -> tuple[list[subprocess.Popen], Link]:
    key_file = tmp_path / "floor.key"
    write_key(key_file)
    rings = read_camera_rings(tmp_path)
    env = {**os.environ, "NXTFORM_AGENT_PARENT": str(os.getpid()), "NXTFORM_NO_PRIORITY": "1",
           "NXTFORM_WORLD": str(tmp_path)}
    # camera a found by its name in the world's camera_rings.json, b by its ring's name
    devices = {"a": "world:a", "b": f"shm:{rings['b'].shm}"}
    procs = [subprocess.Popen(
        [sys.executable, "-m", "nxtform", "agent", "camera",
         "--fleet", str(part_file(tmp_path / f"cam-{n}.yaml", n, key_file, endpoint)),
         "--camera", str(tmp_path / f"camera-{n}.yaml"), "--device", devices[n]],
        cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True) for n in ("a", "b")]
    net = Link("floor", "ctl", load_key(key_file), key_file, (endpoint,), (), 10_000)
    return procs, net


def drive_across(wp: WorldProcess, src: FusedPoseSource) -> tuple[list, dict]:
    """Drive r1 on held time, a frame a step, until it is past X_END; every frame waits for
    both agents' messages. Returns (frame, t_ns, fused sighting, cameras, true pose) a frame,
    and capture time -> camera -> robot -> sighting."""
    stepper = Stepper(wp, 6_000_000)
    rows, sightings = [], {}
    stepper.begin()
    wp.world.set_powers(np.array([[55.0, 55.0], [0.0, 0.0]]))
    for _ in range(900):  # 30 s of held time at most; it takes about 13
        stepper.advance(stepper.next_publication_ns(), {}, [])
        k = wp.next_frame - 1
        t_ns = wp.frame_grid.at(k)
        assert src.wait_frame(k, FRAME_WAIT_S, ["a", "b"]), f"frame {k} not tracked"
        fused = src.at_capture(t_ns)
        truth = wp.world.pose_at(t_ns / 1e9)[0]
        assert "r1" in fused, f"frame {k}: r1 seen by no camera at x = {truth[0]:.3f} m"
        pose, cams = fused["r1"]
        rows.append((k, t_ns, pose, cams, truth))
        sightings[t_ns] = src.sightings_at(t_ns)
        reading = src.read(t_ns / 1e9)
        assert reading.valid[0] and reading.t_capture == t_ns / 1e9
        wp.world.set_powers(steer(pose))
        if truth[0] > X_END:
            break
    wp.world.set_powers(np.zeros((2, 2)))
    stepper.end()
    return rows, sightings


def test_a_robot_crossing_from_one_view_to_the_next_is_measured_in_every_frame(floor):
    wp, tmp_path = floor
    endpoint = free_tcp_endpoint()
    procs, net = start_agents(tmp_path, endpoint)
    src = FusedPoseSource(net, ["a", "b"], FLEET.names(), open_session((endpoint,), (), "test"),
                          clock_ns=wp.clock.now_ns)  # capture times are on the world's clock
    src.start()
    try:
        assert wait_for(lambda: all(src.alive.values()), 30.0), "camera agents not up"
        rows, sightings = drive_across(wp, src)
        ages = src.ages()
    finally:
        src.close()
        for p in procs:
            p.terminate()
        errs = [finish(p, 10.0) for p in procs]
    assert [rc for rc, _ in errs] == [0, 0], errs
    # held time stands while the agents track: every pose is as old as the frame's publication
    lag_ms = wp.publish_lag_ns / 1e6
    assert all(a["n"] >= len(rows) and a["p50"] == a["p99"] == lag_ms for a in ages.values())
    assert all("publishes each frame's poses" in e for _, e in errs)
    assert rows[-1][4][0] > X_END, "r1 did not reach camera b's side"
    frames = [r[0] for r in rows]
    assert frames == list(range(frames[0], frames[0] + len(frames)))  # every frame, in order
    cams = [r[3] for r in rows]
    assert cams[0] == ("a",) and cams[-1] == ("b",)
    both = [i for i, c in enumerate(cams) if c == ("a", "b")]
    assert len(both) > 60  # about 1.5 m of overlap at 0.3 m/s: 5 s, 150 frames
    # a before the overlap, b after it: the hand-over goes one way
    assert all(c == ("a",) or c == ("a", "b") for c in cams[:both[0]])
    assert all(c == ("b",) or c == ("a", "b") for c in cams[both[-1]:])
    err = np.array([math.hypot(p.x - tr[0], p.y - tr[1]) for _, _, p, _, tr in rows])
    head = np.array([abs(math.remainder(p.theta - tr[2], math.tau)) for _, _, p, _, tr in rows])
    assert err.max() < 0.005 and np.median(err) < 0.001, (err.max(), np.median(err))
    assert head.max() < 0.1
    xy = np.array([[p.x, p.y] for _, _, p, _, _ in rows])
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert step.max() < 0.03  # no jump at either edge of the overlap (0.01 m a frame driven)
    # in the overlap the camera nearer its image centre (a before x = 4 m, b after) weighs more
    for i in both:
        k, t_ns, pose, _, tr = rows[i]
        sa, sb = (sightings[t_ns][c]["r1"] for c in ("a", "b"))
        if abs(tr[0] - 4.0) > 0.1:
            assert (sa.sigma_m < sb.sigma_m) == (tr[0] < 4.0), (k, tr[0], sa, sb)
        wa = 1 / sa.sigma_m**2 / (1 / sa.sigma_m**2 + 1 / sb.sigma_m**2)
        assert pose.x == pytest.approx(wa * sa.x + (1 - wa) * sb.x, abs=1e-12)
    print(f"\n{len(rows)} frames from x = {rows[0][4][0]:.2f} to {rows[-1][4][0]:.2f} m, "
          f"{len(both)} seen by both; error vs truth max {err.max() * 100:.2f} cm, median "
          f"{np.median(err) * 100:.2f} cm; heading max {np.degrees(head.max()):.2f} deg; "
          f"largest step {step.max() * 100:.2f} cm")
    assert all(p.sigma_m < SIGMA0_M * 2 for _, _, p, _, _ in rows)
    assert src.rejected() == {c: dict.fromkeys(("mac", "malformed", "foreign", "replay",
                                                "stale"), 0) for c in ("a", "b")}


def test_forged_and_foreign_pose_messages_are_dropped(tmp_path):
    endpoint = free_tcp_endpoint()
    key = bytes(range(32))
    net = Link("floor", "ctl", key, tmp_path / "k", (endpoint,), (), 250)
    src = FusedPoseSource(net, ["a"], ["r1"], open_session((endpoint,), (), "test")).start()
    other = open_session((), (endpoint,), "forger")
    pub = other.declare_publisher(poses_key("floor", "a"), encoding=wire.ENCODING)
    seq = wire.SeqClock()

    def put(pf: PoseFrame, k: bytes, as_camera: str = "a") -> None:
        payload = wire.encode(pf.body())
        pub.put(payload, attachment=wire.sign(k, poses_key("floor", as_camera), payload))

    try:
        time.sleep(0.5)  # the two sessions meet
        s = Sighting(1.0, 1.0, 0.0, 0.003)
        put(PoseFrame("a", seq.next(), 1, 10, {"r1": s}), b"x" * 32)  # another key
        put(PoseFrame("b", seq.next(), 2, 20, {"r1": s}), key)  # says it is b, on a's key
        put(PoseFrame("a", seq.next(), 3, 30, {"r1": s}), key, as_camera="b")  # moved
        put(PoseFrame("a", seq.next(), 4, 40, {"r1": s}), key)  # good
        assert wait_for(lambda: src.last_frame["a"] == 4, 5.0)
        assert src.rejected()["a"]["mac"] == 2 and src.rejected()["a"]["foreign"] == 1
        assert set(src.at_capture(40)) == {"r1"} and src.at_capture(10) == {}
    finally:
        pub.undeclare()
        other.close()
        src.close()


def test_fusion_weighs_by_inverse_variance_and_blends_headings():
    x, y, th, sig = fuse([(1.0, 0.0, 0.1, 0.003), (1.03, 0.0, -0.1, 0.006)])
    assert x == pytest.approx((1.0 + 1.03 / 4) / 1.25) and y == 0.0  # weights 1 : 1/4
    assert th == pytest.approx(math.atan2(0.75 * math.sin(0.1), 1.25 * math.cos(0.1)))
    assert sig == pytest.approx(1 / math.sqrt(1 / 0.003**2 + 1 / 0.006**2))
    # headings either side of +-pi blend to pi, not to 0
    th2 = fuse([(0.0, 0.0, math.pi - 0.01, 1.0), (0.0, 0.0, -math.pi + 0.01, 1.0)])[2]
    assert abs(math.remainder(th2 - math.pi, math.tau)) < 1e-9
    assert fuse([]) is None


@pytest.mark.parametrize("device, expected", [
    ("nope", "expected a device index, shm:NAME or world:CAMERA"),
    ("shm:nxtform-no-such-ring", "expected a frame ring"),
    ("world:a", "NXTFORM_WORLD"),
])
def test_bad_device_is_one_line_and_exit_2(tmp_path, device, expected):
    key_file = tmp_path / "k.key"
    write_key(key_file)
    part = part_file(tmp_path / "cam.yaml", "a", key_file, "tcp/127.0.0.1:7447")
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    r = subprocess.run([sys.executable, "-m", "nxtform", "agent", "camera", "--fleet", str(part),
                        "--camera", str(ROOT / "calibration/camera.yaml"), "--device", device],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and expected in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_dry_run_starts_a_camera_agent_for_each_camera_of_the_world(tmp_path):
    """`DryRunAgents` with cameras: a brick agent and one camera agent per camera of a world
    process (free-running, as `fly --dry-run` starts it), on loopback; the controller's side
    hears both cameras, sees each robot where the views say, and every agent ends cleanly."""
    fleet = mock_fleet(3)
    starts = np.array([[1.5, 1.5, 0.0], [4.0, 1.2, 1.0], [6.5, 1.8, -2.0]])  # a, both, b
    calibs = {}
    for name, calib in zip(("a", "b"), row_of_cameras(FLOOR, 2), strict=True):
        calib.save(tmp_path / f"camera-{name}.yaml")
        calibs[name] = tmp_path / f"camera-{name}.yaml"
    write_world_cameras(tmp_path, [WorldCamera(n, p) for n, p in calibs.items()])
    proc, _ = start_world(WorldScenario("dry", fleet, FLOOR, starts, 2), tmp_path,
                          calibs["a"], linger_s=2.0)
    da = DryRunAgents.prepare(tmp_path, fleet, 1, cameras=calibs)
    assert load_hosts(tmp_path / "hosts.yaml", fleet).cameras == ("a", "b")
    # the controller's one session (its brick agents' links would share it), not the source's
    session = open_session(da.hosts.net.listen, (), "test")
    src = FusedPoseSource(da.hosts.net, list(da.hosts.cameras), fleet.names(), session,
                          close_session=False).start()
    try:
        da.start(tmp_path / "world.json")
        listed = json.loads((tmp_path / "agents.json").read_text())["agents"]
        assert [a["name"] for a in listed] == ["agent-1", "a", "b"]

        def both_saw_r2() -> bool:
            return any(src.at_capture(t).get("r2", (None, ()))[1] == ("a", "b")
                       for t in src.capture_times())

        assert wait_for(both_saw_r2, 60.0, 0.05), src.rejected()
        t = max(t for t in src.capture_times() if len(src.sightings_at(t)) == 2)
        fused = src.at_capture(t)
        assert {n: c for n, (_, c) in fused.items()} == {"r1": ("a",), "r2": ("a", "b"),
                                                         "r3": ("b",)}
        for i, name in enumerate(fleet.names()):
            assert math.hypot(fused[name][0].x - starts[i, 0],
                              fused[name][0].y - starts[i, 1]) < 0.01
        assert src.read(t / 1e9).valid.all()
        # the brick agent is up too (stopped while still starting, it would die of the signal)
        log = tmp_path / "agent-1.log"
        assert wait_for(lambda: "every link up" in log.read_text(), 60.0, 0.05), log.read_text()
    finally:
        src.close()
        shared_left_open = not session.is_closed()
        session.close()
        da.stop()
        stop_world(proc)
    assert shared_left_open
    assert da.exits() == {"agent-1": 0, "a": 0, "b": 0}


def test_frames_of_another_size_than_the_calibration_are_bad_input(tmp_path):
    from nxtform.agents.poses import CameraAgentConfig
    from nxtform.errors import UsageError
    from nxtform.runtime.camera_agent import CameraAgent
    from nxtform.vision.calibration import CameraCalibration
    from nxtform.vision.frame_bus import FrameBusReader, FrameBusWriter

    writer = FrameBusWriter(640, 480)
    writer.write(np.zeros((480, 640), np.uint8), 0, 0)
    endpoint = free_tcp_endpoint()
    net = Link("floor", "ctl", bytes(32), tmp_path / "k", (endpoint,), (), 250)
    cfg = CameraAgentConfig("a", net, FLEET)
    calib = CameraCalibration.load(ROOT / "calibration/camera.yaml")
    agent = CameraAgent(cfg, calib, FrameBusReader(writer.name),
                        open_session((endpoint,), (), "test"), "shm:small").start()
    try:
        with pytest.raises(UsageError, match=r"--device shm:small: frame is 640x480 but the "
                                             r"camera calibration is for 1280x720"):
            agent.step(1.0)
        assert agent.published == 0
    finally:
        agent.close()
        writer.close()


def test_a_robot_seen_earlier_is_predicted_to_the_newest_capture_time(tmp_path):
    """Two cameras off each other's grid: r1 last seen by a at 1.00 s moving +x at 0.5 m/s,
    r2 by b at 1.10 s; a read gives both at 1.10 s, r1 moved on by 5 cm; r1 blended from two
    sightings of one instant carries their blended velocity."""
    endpoint = free_tcp_endpoint()
    key = bytes(range(32))
    net = Link("floor", "ctl", key, tmp_path / "k", (endpoint,), (), 250)
    src = FusedPoseSource(net, ["a", "b"], ["r1", "r2"],
                          open_session((endpoint,), (), "test")).start()
    other = open_session((), (endpoint,), "cameras")
    pubs = {c: other.declare_publisher(poses_key("floor", c), encoding=wire.ENCODING)
            for c in ("a", "b")}
    seq = wire.SeqClock()

    def put(cam: str, frame: int, t_ns: int, robots: dict[str, Sighting]) -> None:
        payload = wire.encode(PoseFrame(cam, seq.next(), frame, t_ns, robots).body())
        pubs[cam].put(payload, attachment=wire.sign(key, poses_key("floor", cam), payload))

    try:
        time.sleep(0.5)
        put("a", 30, 1_000_000_000, {"r1": Sighting(1.0, 2.0, 0.0, 0.001, 0.5, 0.0, 0.2)})
        put("b", 33, 1_100_000_000, {"r2": Sighting(5.0, 1.0, 1.0, 0.001)})
        assert wait_for(lambda: src.last_frame == {"a": 30, "b": 33}, 5.0)
        r = src.read(1.2)
        assert r.t_capture == 1.1 and r.valid.all()
        assert r.poses[0] == pytest.approx([1.05, 2.0, 0.02]) and r.poses[1] == pytest.approx(
            [5.0, 1.0, 1.0])
        assert not src.read(1.0 + 0.51).valid[0]  # r1 unseen for longer than coast_s
        put("a", 34, 1_133_333_333, {"r1": Sighting(1.0, 2.0, 0.0, 0.001, 0.2, 0.0, 0.0)})
        put("b", 34, 1_133_333_333, {"r1": Sighting(1.0, 2.0, 0.0, 0.002, 1.2, 0.0, 0.0)})
        assert wait_for(lambda: src.last_frame == {"a": 34, "b": 34}, 5.0)
        fused, cams = src.at_capture(1_133_333_333)["r1"]
        assert cams == ("a", "b") and fused.vx == pytest.approx(0.2 * 0.8 + 1.2 * 0.2)
    finally:
        for p in pubs.values():
            p.undeclare()
        other.close()
        src.close()
