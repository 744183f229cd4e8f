"""`nxtform fly --dry-run --agents 2 --cameras 2`: a floor twice as long seen by two cameras, the
world drawing both, a camera agent tracking each and two brick agents holding the robots, all on
127.0.0.1; the controller flies on the camera agents' poses fused (`FusedPoseSource`, its only
pose source). A wedge on the line path starts in the first camera's view only (x < 3.2 m) and
ends in the second's only (x > 4.8 m): measured all the way, every robot in the formation, no
collision. On held time (`--fast`): after every advance the controller waits until each camera
agent has reported the newest frame, and moves time a frame at a time, so each agent tracks
every frame it is shown and the flight is the same every time, beside busy processes too.
Also: the fused source's loop side on filed frames, and --cameras' bad input."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from support import BUSY, finish, wait_for

from nxtform.agents.hosts import Link
from nxtform.agents.poses import PoseFrame, Sighting
from nxtform.runtime.fused_source import FusedPoseSource

ROOT = Path(__file__).resolve().parents[2]
A_ONLY_X, B_ONLY_X = 3.2, 4.8  # the views' overlap at marker height (row_of_cameras, 8 x 3 m)
DURATION_S = 28.0  # 0.12 m/s on the line from x = 2.6 m: the last robot ends past 5.2 m


def _by_robot(path: Path) -> dict[str, list[dict[str, str]]]:
    rows: dict[str, list[dict[str, str]]] = defaultdict(list)
    with path.open(encoding="utf-8") as f:
        for r in csv.DictReader(f):
            rows[r["robot"]].append(r)
    return rows


def _fly_two_cameras(out: Path, duration_s: float, timeout_s: float) -> None:
    """`fly --dry-run --fast --agents 2 --cameras 2` on the line path, completed."""
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--agents", "2",
         "--cameras", "2", "--path", "line", "--duration", str(duration_s), "--seed", "2",
         "--quiet", "--out", str(out)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        code, err = finish(proc, timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 0, err[-3000:]


@pytest.mark.slow
def test_a_formation_flies_across_two_cameras_through_agents(tmp_path):
    out = tmp_path / "run"
    _fly_two_cameras(out, DURATION_S, 4 * DURATION_S + 120)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["collisions"] == 0, s.get("world")
    assert s["never_seen"] == []
    assert s["metrics_from"] == "world truth" and s["formation_rms_m"] < 0.05
    cam = s["camera"]
    assert cam["fused_from"] == ["cam-1", "cam-2"] and all(cam["alive"].values())
    frames = DURATION_S * 30
    # Both cameras' poses of every frame came (held time waited for them), none forged or
    # dropped; every tick had a fresh capture.
    assert cam["held"]["timeouts"] == 0 and cam["held"]["waits"] > frames, cam["held"]
    for c in ("cam-1", "cam-2"):
        assert cam["pose_age_ms"][c]["n"] > frames, cam["pose_age_ms"]
        rej = cam["rejected"][c]
        assert sum(rej.values()) == 0, rej
    assert cam["frames_used"] > 0.98 * frames and cam["stale_ticks"] <= 1, cam
    assert sorted(s["agents"]["hosts"]) == ["agent-1", "agent-2"]
    for c in ("cam-1", "cam-2"):  # each camera agent tracked the whole flight and ended cleanly
        log = (out / f"camera-agent-{c}.log").read_text()
        m = re.search(r"stopped; (\d+) frames published", log)
        assert m is not None and int(m.group(1)) > 0.5 * frames, log[-2000:]
    rows = _by_robot(out / "telemetry.csv")
    assert sorted(rows) == ["r1", "r2", "r3", "r4"]
    for name, g in rows.items():
        xt = np.array([float(r["x_true"]) for r in g])
        err = np.array([math.hypot(float(r["x"]) - float(r["x_true"]),
                                   float(r["y"]) - float(r["y_true"])) for r in g])
        active = np.array([r["active"] in ("1", "True", "true") for r in g])
        # from the first camera's view alone to the second's alone, measured on the way
        assert xt[0] < A_ONLY_X and xt[-1] > B_ONLY_X, (name, xt[0], xt[-1])
        assert active[30:].mean() > 0.98, (name, active.mean())
        assert np.median(err) < 0.01 and err.max() < 0.05, (name, np.median(err), err.max())
    print("\npose age p50/p99 ms: " + ", ".join(
        f"{c} {a['p50']:.1f}/{a['p99']:.1f}" for c, a in cam["pose_age_ms"].items())
        + f"; formation RMS {s['formation_rms_m'] * 100:.2f} cm, latency p50 "
        f"{s['latency_p50_ms']:.1f} ms, p99 {s['latency_p99_ms']:.1f} ms")


@pytest.mark.slow
def test_a_flight_on_two_camera_agents_is_the_same_every_time(tmp_path):
    """Held time through two brick and two camera agents, the first run beside a busy
    process: the same true poses and telemetry, byte for byte."""
    outs = [tmp_path / "a", tmp_path / "b"]
    busy = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        _fly_two_cameras(outs[0], 6.0, 150)
    finally:
        busy.kill()
        busy.wait()
    _fly_two_cameras(outs[1], 6.0, 150)
    for name in ("truth.csv", "telemetry.csv"):
        a, b = (out.joinpath(name).read_bytes() for out in outs)
        assert len(a) > 1000 and a == b, name


def test_the_fused_source_as_the_loop_reads_it(tmp_path):
    """No network: frames filed as the callback files them; the loop's side of the source
    (silence on the newest capture, reads counted, who was never seen)."""
    net = Link("floor", "ctl", bytes(32), tmp_path / "k", ("tcp/127.0.0.1:1",), (), 250)
    src = FusedPoseSource(net, ["a", "b"], ["r1", "r2"], session=None)

    def file(pf: PoseFrame) -> None:  # as the subscriber's callback files a checked frame
        with src._cond:
            src.file(pf)

    assert src.silent_for(5.0) == math.inf and not src.catch_up()
    assert not src.wait_first(0.01)
    file(PoseFrame("a", 1, 30, 1_000_000_000, {"r1": Sighting(1.0, 1.0, 0.0, 0.002)}))
    assert not src.wait_first(0.01) and src.wait_first(0.01, ["a"])
    file(PoseFrame("b", 2, 33, 1_100_000_000, {}))  # b looked and saw nobody
    assert src.wait_first(0.01)
    assert src.silent_for(1.5) == pytest.approx(0.4)  # the newest capture of any camera
    r = src.read(1.2)  # at the newest sighting's capture time
    assert r.t_capture == pytest.approx(1.0) and list(r.valid) == [True, False]
    assert src.t_capture == pytest.approx(1.0)
    src.read(1.23)  # nothing newer: a stale read
    assert (src.frames_used, src.stale_reads, src.unseen_robot_ticks) == (1, 1, 2)
    seen = src.last_seen_s()
    assert seen[0] == pytest.approx(1.0) and seen[1] == -math.inf
    assert src.wait_all_seen(0.01) == ["r2"]
    summ = src.summary()
    assert summ["pose_age_ms"]["a"]["n"] == 1 and summ["last_frame"] == {"a": 30, "b": 33}
    assert summ["rejected"]["b"] == dict.fromkeys(("mac", "malformed", "foreign", "replay",
                                                   "stale"), 0)


@pytest.mark.parametrize("extra, expected", [
    (["--dry-run"], "--cameras 2: expected with --dry-run --agents K"),
    (["--dry-run", "--agents", "2", "--view", "8099"], "not with --view or --video"),
    (["--dry-run", "--agents", "2", "--mission", "configs/missions/loss_recovery.yaml"],
     "not --mission"),
    (["--dry-run", "--agents", "2", "--cameras", "1"], "expected a camera count"),
])
def test_bad_camera_options_are_one_line_and_exit_2(tmp_path, extra, expected):
    args = ["--cameras", "2", *extra] if "--cameras" not in extra else extra
    r = subprocess.run([sys.executable, "-m", "nxtform", "fly", *args, "--out",
                        str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stderr
    assert expected in r.stderr
    assert len([ln for ln in r.stderr.strip().splitlines() if "error" in ln]) == 1, r.stderr


@pytest.mark.slow
def test_every_camera_agent_gone_stops_the_flight_and_brakes(tmp_path):
    """Both camera agents SIGKILLed mid-flight: no capture newer than 0.5 s, so the flight ends
    ('the camera gave no frame'), exit code 1, every robot braked (seen in the world)."""
    from nxtform.scenario.wire import WorldInfo
    from nxtform.simlink.world import world_request

    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--agents", "1",
         "--cameras", "2", "--path", "line", "--duration", "35", "--quiet", "--out", str(out)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        telemetry = out / "telemetry.csv"
        t_end = time.monotonic() + 90
        while not telemetry.exists() or telemetry.read_text().count("\n") < 4 * 30 * 3:
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < t_end, "nxtform did not fly on its camera agents"
            time.sleep(0.1)
        info = WorldInfo.load(out / "world.json")
        agents = json.loads((out / "agents.json").read_text())["agents"]
        # driving (a robot may stand a moment on its slot: a look is not enough)
        assert wait_for(lambda: np.asarray(world_request(info, {"cmd": "status"})["driving"])
                        .any(), 10.0, 0.02), "no robot driven before the kill"
        t_kill_ns = int(world_request(info, {"cmd": "status"})["t_ns"])  # world time, held
        for a in agents:
            if "camera" in a:
                os.kill(a["pid"], signal.SIGKILL)
        driving, still_ns, idle_ns = True, None, None
        t_wall_end = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < t_wall_end:
            try:  # until the world goes with the run
                st = world_request(info, {"cmd": "status"})
            except Exception:
                break
            driving = bool(np.asarray(st["driving"]).any())
            if driving:
                still_ns = int(st["t_ns"])
            elif still_ns is not None or int(st["t_ns"]) - t_kill_ns > 200_000_000:
                idle_ns = int(st["t_ns"])  # braked (and a look after the kill saw it so)
                print(f"\ncamera agents SIGKILLed -> every robot idle "
                      f"{(idle_ns - t_kill_ns) / 1e9:.2f} s of world time later")
                break
            time.sleep(0.01)
        code, err = finish(proc, 60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 1, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "stopped: the camera gave no frame for 0.5 s", s["status"]
    # the robots stopped within the silence (0.5 s) and the brake, not by the run's end
    assert idle_ns is not None or not driving, "robots still driven after the cameras went"
    assert still_ns is None or still_ns - t_kill_ns < 1_500_000_000, still_ns - t_kill_ns
    assert s["duration_s"] == 35.0 and s["ticks"] < 35 * 30 / 2
