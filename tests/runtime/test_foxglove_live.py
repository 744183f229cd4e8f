"""`nxtform fly --foxglove`: the run's channels served live, read by a real WebSocket client.

A dry run is started in a subprocess with the live server on a free port (`--foxglove 0`: the
run names the port it bound); a `websockets` client speaks Foxglove's WebSocket protocol to it
(the protocol's subprotocol, the server's `advertise`, a client's `subscribe`, binary message
frames), decodes each message with the schema the server advertised (the protobuf descriptors
through mcap-protobuf-support, the same decoder the file's readers use) and checks what it got
against the run's own run.mcap, message for message. Every wait is bounded and generous: the
machine is shared, and nothing here measures time.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import math
import queue
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
import websockets
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders

from nxtform.commands import fly as fly_command
from nxtform.runtime import foxglove_live
from nxtform.runtime.foxglove_live import DEFAULT_PORT, open_live, serve_live

ROOT = Path(__file__).resolve().parents[2]
NAMES = ["r1", "r2", "r3"]
# The protocol's subprotocol as foxglove-sdk 0.30 names it, and the protocol's older name.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
LIVE_LINE = re.compile(r"Foxglove live at ws://([0-9.]+):(\d+)")
ARENA = ((0.0, 0.0), (4.0, 3.0))  # configs/arena.yaml's bounds
WAIT_S = 120.0  # for anything the run has to do first: start-up on a loaded 2-core machine

ADVERTISED = {  # topic -> schema name, each advertised as a viewer connects
    "/tf": "foxglove.FrameTransforms", "/robots/measured": "foxglove.PosesInFrame",
    "/formation/slots": "foxglove.PosesInFrame", "/formation/target": "foxglove.PoseInFrame",
    "/arena": "foxglove.SceneUpdate", "/events": "foxglove.Log",
    "/commands": "nxtform.Commands", "/camera/image": "foxglove.CompressedImage",
}


class Run:
    """`nxtform fly --dry-run ... --foxglove 0` in a subprocess, its stderr read on a thread."""

    def __init__(self, out: Path, *args: str) -> None:
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--seed", "1", "--quiet",
             "--robots", str(len(NAMES)), "--out", str(out), "--foxglove", "0", *args],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def url(self) -> str:
        """The server's address, from the line the run prints once it is bound."""
        t_end = time.monotonic() + WAIT_S
        while time.monotonic() < t_end:
            try:
                line = self.lines.get(timeout=1.0)
            except queue.Empty:
                assert self.proc.poll() is None, "".join(self.stderr)[-3000:]
                continue
            if found := LIVE_LINE.search(line):
                assert found.group(1) == "127.0.0.1"  # loopback unless asked otherwise
                return f"ws://{found.group(1)}:{found.group(2)}"
        raise AssertionError(f"no 'Foxglove live at' line in {WAIT_S:g} s: {self.stderr}")

    def stop(self) -> int:
        """SIGTERM (the run ends as it does on any way out), bounded; its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(WAIT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(10)


class Viewer:
    """A Foxglove WebSocket client: the advertised channels, subscriptions, decoded messages."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[int, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self._subs: dict[int, dict[str, Any]] = {}
        self._decoders: dict[int, Any] = {}
        self.got: dict[str, list[tuple[int, Any, bytes]]] = defaultdict(list)
        # every advertise/unadvertise op as it came: (op, channel ids), for a failure's message
        self.ops: list[tuple[str, list[int]]] = []
        # the server's status ops (level, text): e.g. "Unknown channel ID" for a subscription lost
        self.statuses: list[tuple[int, str]] = []

    def by_topic(self) -> dict[str, dict[str, Any]]:
        return {c["topic"]: c for c in self.channels.values()}

    async def _next(self, t_end: float) -> None:
        """One frame from the server: a JSON op noted, or a message decoded and kept."""
        frame = await asyncio.wait_for(self.ws.recv(), max(0.1, t_end - time.monotonic()))
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                self.channels.update({c["id"]: c for c in op["channels"]})
                self.ops.append(("advertise", [c["id"] for c in op["channels"]]))
            elif op["op"] == "unadvertise":  # a channel gone: never a topic's channel again
                for cid in op["channelIds"]:
                    self.channels.pop(cid, None)
                self.ops.append(("unadvertise", list(op["channelIds"])))
            elif op["op"] == "status":
                self.statuses.append((op["level"], op["message"]))
            return
        opcode, sub_id, log_time = struct.unpack_from("<BIQ", frame)
        assert opcode == 1, opcode  # message data: the only binary op a server sends us
        channel = self._subs[sub_id]
        data = bytes(frame[13:])
        self.got[channel["topic"]].append((log_time, self._decode(channel, data), data))

    def _decode(self, channel: dict[str, Any], data: bytes) -> Any:
        if channel["encoding"] == "json":
            return json.loads(data)
        cid = channel["id"]
        if cid not in self._decoders:
            assert channel["encoding"] == channel["schemaEncoding"] == "protobuf"
            schema = Schema(id=cid, name=channel["schemaName"], encoding="protobuf",
                            data=base64.b64decode(channel["schema"]))
            self._decoders[cid] = ProtobufDecoders().decoder_for("protobuf", schema)
        return self._decoders[cid](data)

    async def until(self, done: Any, what: str, timeout_s: float = WAIT_S) -> None:
        """Read frames until `done()` (bounded: an AssertionError naming `what`)."""
        t_end = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() >= t_end:
                raise AssertionError(f"{what}: not within {timeout_s:g} s; got "
                                     f"{ {k: len(v) for k, v in self.got.items()} }; "
                                     f"subscribed {self._sub_ids()}; ops {self.ops[:20]}; "
                                     f"statuses {self.statuses[:20]}")
            try:
                await self._next(t_end)
            except asyncio.TimeoutError:
                continue

    def _sub_ids(self) -> dict[str, tuple[int, int]]:
        """Topic -> (subscription id, channel id) of each subscription made."""
        return {c["topic"]: (sid, c["id"]) for sid, c in self._subs.items()}

    async def subscribe(self, topics: list[str]) -> None:
        chans = self.by_topic()
        subs = [{"id": len(self._subs) + k, "channelId": chans[t]["id"]}
                for k, t in enumerate(topics)]
        for s in subs:
            self._subs[s["id"]] = self.channels[s["channelId"]]
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def connect(url: str) -> Any:
    return websockets.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S,
                              max_size=2**24, ping_interval=None)


def on_the_arena(x: float, y: float, margin: float = 0.5) -> bool:
    (x0, y0), (x1, y1) = ARENA
    return (math.isfinite(x) and math.isfinite(y)
            and x0 - margin <= x <= x1 + margin and y0 - margin <= y <= y1 + margin)


def file_messages(path: Path, topic: str) -> dict[int, bytes]:
    """run.mcap's messages on `topic`: log time -> the message's bytes."""
    with path.open("rb") as f:
        return {m.log_time: bytes(m.data)
                for _s, _c, m in make_reader(f).iter_messages(topics=[topic])}


async def watch_whole_loop(url: str) -> tuple[Viewer, Viewer]:
    """A first viewer subscribes to the poses, commands, scene and camera and reads until it has
    some of each; a second one, connecting later, subscribes to the scene alone."""
    async with connect(url) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        v = Viewer(ws)
        await v.until(lambda: set(ADVERTISED) <= set(v.by_topic()), "the channels advertised")
        await v.subscribe(["/robots/measured", "/tf", "/commands", "/arena", "/camera/image"])
        await v.until(lambda: len(v.got["/robots/measured"]) >= 30 and all(
            v.got[t] for t in ("/tf", "/commands", "/arena", "/camera/image")),
            "30 ticks of poses, and a transform, a command, the scene and a camera frame")
    async with connect(url) as ws:
        late = Viewer(ws)
        await late.until(lambda: "/arena" in late.by_topic(), "the scene's channel")
        await late.subscribe(["/arena"])
        await late.until(lambda: late.got["/arena"], "the scene, sent again to a late viewer")
    return v, late


@pytest.mark.slow
def test_a_whole_loop_dry_run_is_served_live(tmp_path):
    run = Run(tmp_path / "run", "--fast", "--duration", "600")
    try:
        v, late = asyncio.run(asyncio.wait_for(watch_whole_loop(run.url()), 4 * WAIT_S))
    finally:
        code = run.stop()
    assert code == 0, "".join(run.stderr)[-3000:]
    assert v.statuses == late.statuses == []  # no subscription refused, nothing warned
    assert v.server_info["name"] == "nxtform"
    assert not v.server_info["capabilities"]  # a viewer can watch, never publish or call
    chans = v.by_topic()
    for topic, schema in ADVERTISED.items():
        assert chans[topic]["schemaName"] == schema, topic
        assert chans[topic]["encoding"] == ("json" if schema.startswith("nxtform.")
                                            else "protobuf")
    poses = v.got["/robots/measured"]
    times = [t for t, _d, _b in poses]
    assert times == sorted(times) and len(set(times)) == len(times)
    for t_ns, msg, _b in poses:
        assert msg.frame_id == "floor" and len(msg.poses) == len(NAMES)
        assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == t_ns
        assert all(on_the_arena(p.position.x, p.position.y) for p in msg.poses), msg
    for _t, tf, _b in v.got["/tf"]:
        assert [x.child_frame_id for x in tf.transforms] == NAMES
        assert {x.parent_frame_id for x in tf.transforms} == {"floor"}
        assert all(on_the_arena(x.translation.x, x.translation.y) for x in tf.transforms)
    for _t, cmd, _b in v.got["/commands"]:
        assert [r["name"] for r in cmd["robots"]] == NAMES
    for viewer in (v, late):
        (_t, scene, _b), *_more = viewer.got["/arena"]
        assert "arena" in {e.id for e in scene.entities}
    _t, image, _b = v.got["/camera/image"][0]
    assert image.format == "jpeg" and image.data[:2] == b"\xff\xd8"  # a JPEG's start
    # The same calls logged to both sinks: each message served is the file's at its time.
    in_file = file_messages(run.out / "run.mcap", "/robots/measured")
    assert all(in_file.get(t) == data for t, _d, data in poses)


async def watch_poses(url: str, n: int) -> Viewer:
    async with connect(url) as ws:
        v = Viewer(ws)
        await v.until(lambda: "/robots/measured" in v.by_topic(), "the poses' channel")
        await v.subscribe(["/robots/measured"])
        await v.until(lambda: len(v.got["/robots/measured"]) >= n, f"{n} ticks of poses")
    return v


def test_no_mcap_serves_live_only(tmp_path):
    run = Run(tmp_path / "run", "--sim", "direct", "--fast", "--duration", "3600",
              "--no-mcap")
    try:
        v = asyncio.run(asyncio.wait_for(watch_poses(run.url(), 10), 2 * WAIT_S))
    finally:
        code = run.stop()
    assert code == 0, "".join(run.stderr)[-3000:]
    assert not (run.out / "run.mcap").exists() and (run.out / "telemetry.csv").exists()
    for _t, msg, _b in v.got["/robots/measured"]:
        assert [p.position.z for p in msg.poses] == [0.0] * len(NAMES)
        assert all(on_the_arena(p.position.x, p.position.y) for p in msg.poses)
    assert json.loads((run.out / "summary.json").read_text())["mcap"]["path"] is None


async def first_op(url: str) -> Viewer:
    """A viewer that connects and reads until the server's first advertise or unadvertise."""
    async with connect(url) as ws:
        v = Viewer(ws)
        await v.until(lambda: v.ops, "an advertise")
    return v


def test_every_channel_is_advertised_as_a_viewer_connects():
    # The run's channels exist before the server starts (runtime.run_channels): a channel made
    # while a viewer is connected can lose that viewer's subscription to it in foxglove-sdk.
    live = serve_live(0)
    try:
        v = asyncio.run(asyncio.wait_for(first_op(live.url), 2 * WAIT_S))
    finally:
        live.close()
    (op, ids), *_more = v.ops
    assert op == "advertise"
    assert {v.channels[cid]["topic"] for cid in ids} == live.channels.topics() >= set(ADVERTISED)


@pytest.mark.parametrize("sim", ["direct", "full"])
def test_a_taken_port_fails_before_anything_moves(tmp_path, sim):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = tmp_path / "run"
        proc = subprocess.run(
            [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--sim", sim, "--fast",
             "--duration", "1", "--out", str(out), "--foxglove", str(port)],
            cwd=ROOT, capture_output=True, text=True, timeout=WAIT_S)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"nxtform fly: error: --foxglove {port}: 127.0.0.1:{port} is "
                               "already in use"), lines
    assert "expected a free port" in lines[0]
    assert not out.exists()  # no run folder made, no world launched


def parse_fly(*args: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    fly_command.register(p.add_subparsers())
    return p.parse_args(["fly", *args])


def test_the_port_defaults_to_foxglove_s_own():
    assert parse_fly("--foxglove").foxglove == DEFAULT_PORT == fly_command.FOXGLOVE_PORT
    assert parse_fly("--foxglove", "9001", "--dry-run").foxglove == 9001
    assert parse_fly("--dry-run").foxglove is None


def test_another_address_only_when_asked_and_then_a_warning(capsys):
    live = open_live(argparse.Namespace(foxglove=0, foxglove_host=None))
    assert live is not None
    try:
        assert live.host == "127.0.0.1" and live.port > 0
    finally:
        live.close()
    assert "warning" not in capsys.readouterr().err
    live = open_live(argparse.Namespace(foxglove=0, foxglove_host="0.0.0.0"))
    assert live is not None
    live.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[1].startswith("nxtform fly: warning: --foxglove-host 0.0.0.0: "
                                               "the robots' poses")
    assert foxglove_live.is_loopback("::1") and not foxglove_live.is_loopback("0.0.0.0")


def layout_topics(node: Any) -> set[str]:
    """Every topic a layout's panels name: 3D topics, image and log topics, plot paths'."""
    found: set[str] = set()
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "topics" and isinstance(value, dict):
                found |= set(value)
            elif key in ("imageTopic", "topicToRender"):
                found.add(value)
            elif key == "value" and isinstance(value, str) and value.startswith("/"):
                found.add(value.split(".", 1)[0])
            found |= layout_topics(value)
    elif isinstance(node, list):
        for item in node:
            found |= layout_topics(item)
    return found


def test_the_shipped_layout_is_the_one_built_and_names_the_runs_channels(tmp_path):
    from nxtform.runtime.foxglove_layout import layout_json
    from nxtform.runtime.mcap_log import McapRunLog
    from nxtform.runtime.run_channels import COMMANDS_SCHEMA

    shipped = (ROOT / "docs" / "foxglove_layout.json").read_text()
    assert shipped == layout_json()  # regenerate: python -m nxtform.runtime.foxglove_layout
    layout = json.loads(shipped)
    log = McapRunLog(tmp_path / "run.mcap", NAMES)
    try:
        channels = log.ch.topics()
    finally:
        log.close()
    named = layout_topics(layout)
    assert named <= channels, named - channels
    assert {"/arena", "/robots/measured", "/formation/slots", "/camera/image", "/commands",
            "/events"} <= named
    panels = {p["panelType"] for p in _panels(layout["content"])}
    assert {"ThreeDee", "Image", "Plot", "Log"} <= panels
    plots = [p for p in _panels(layout["content"]) if p["panelType"] == "Plot"]
    plotted = {s["value"].rsplit(".", 1)[1] for p in plots for s in p["config"]["paths"]}
    fields = set(COMMANDS_SCHEMA["properties"]["robots"]["items"]["properties"])
    assert {"e_slot", "v", "w"} <= plotted <= fields


def _panels(node: dict[str, Any]) -> list[dict[str, Any]]:
    if node.get("type") == "panel":
        return [node]
    return [p for item in node.get("items", node.get("tabs", []))
            for p in _panels(item["content"])]
