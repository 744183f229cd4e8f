"""run.mcap read back with the real reader (`mcap`), decoded with the schemas the file carries.

A whole-loop dry run on held time (world process, camera pixels, tracker, mock bricks: the
same every run) writes run.mcap beside telemetry.csv; the file is read with mcap's reader and
each message decoded by its channel's schema (Foxglove's protobuf schemas through
mcap-protobuf-support, the project's JSON schemas as JSON), and checked against telemetry.csv
(the same ticks at the same instants, the same numbers), truth.csv, the camera's calibration
and summary.json. A `--sim direct` run of a mission with a loss, a return and an obstacle
checks the events and the arena's scene; a SIGKILLed run checks what a killed run leaves.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.decoder import DecoderFactory
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from support import start_test_world

from nxtform.runtime.mcap_log import FLUSH_S
from nxtform.runtime.truth import interpolate_poses, read_truth
from nxtform.simlink.world import held_world_args, stop_world
from nxtform.vision.calibration import CameraCalibration

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
NAMES = ["r1", "r2", "r3"]

TICK_TOPICS = {  # topic -> schema name: one message a tick
    "/tf": "foxglove.FrameTransforms", "/robots/measured": "foxglove.PosesInFrame",
    "/robots/true": "foxglove.PosesInFrame", "/formation/slots": "foxglove.PosesInFrame",
    "/formation/target": "foxglove.PoseInFrame", "/commands": "nxtform.Commands",
}
OTHER_TOPICS = {
    "/arena": "foxglove.SceneUpdate", "/events": "foxglove.Log",
    "/camera/image": "foxglove.CompressedImage", "/links": "nxtform.Links",
    "/summary": "nxtform.Summary",
}


class JsonDecoders(DecoderFactory):
    """JSON messages of channels with a JSON schema."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        if message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
            return json.loads
        return None


def decoders() -> list[DecoderFactory]:
    """Fresh decoder factories for one file: mcap-protobuf-support's caches a message class by
    schema id, and the ids a run's file gives its schemas follow which of its threads logged
    first, so a factory shared between two files decoded one file's poses as the other's
    transforms (AttributeError: poses), now and then."""
    return [ProtobufDecoders(), JsonDecoders()]


def fly(out: Path, *args: str, env: dict[str, str] | None = None, **kw: Any):
    cmd = [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--seed", "1", "--quiet",
           "--out", str(out), *args]
    if kw.pop("popen", False):
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def read_mcap(path: Path) -> tuple[dict[str, list[tuple[Message, Any]]], Any, dict]:
    """Every message by topic (log-time order) decoded with its schema, the file's summary
    section, and its metadata records by name."""
    by_topic: dict[str, list[tuple[Message, Any]]] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=decoders())
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=True):
            by_topic[channel.topic].append((message, decoded))
    return by_topic, summary, meta


def telemetry_ticks(path: Path) -> list[list[dict[str, str]]]:
    """telemetry.csv as its ticks: each a list of rows, one a robot, in NAMES order."""
    ticks: dict[str, list[dict[str, str]]] = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            ticks.setdefault(row["t"], []).append(row)
    out = list(ticks.values())
    assert all([r["robot"] for r in tick] == NAMES for tick in out)
    return out


def heading(q: Any) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def near_csv(value: float, text: str, extra: float = 0.0) -> bool:
    """Within 1e-6 of the CSV's number, or of its printed precision (6 significant digits)."""
    ref = float(text)
    return abs(value - ref) <= max(1e-6, 5.0000001e-6 * abs(ref)) + extra


def angle_near_csv(value: float, text: str, extra: float = 0.0) -> bool:
    d = math.remainder(value - float(text), 2 * math.pi)
    return near_csv(float(text) + d, text, extra)


def assert_poses_match(poses: Any, rows: list[dict[str, str]], cols: tuple[str, str, str],
                       extra: float = 0.0) -> None:
    assert len(poses) == len(rows)
    for pose, row in zip(poses, rows, strict=True):
        x, y, th = (pose.position.x, pose.position.y, heading(pose.orientation))
        assert near_csv(x, row[cols[0]], extra), (x, row)
        assert near_csv(y, row[cols[1]], extra), (y, row)
        assert angle_near_csv(th, row[cols[2]], extra), (th, row)
        assert pose.position.z == 0.0


@pytest.fixture(scope="module")
def held_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap") / "run"
    fly(out, "--formation", "wedge", "--fast", "--duration", "5", "--robots", "3")
    by_topic, summary, meta = read_mcap(out / "run.mcap")
    return out, by_topic, summary, meta


def test_every_channel_is_there_with_its_schema(held_run):
    _out, by_topic, summary, _meta = held_run
    schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    expected = {**TICK_TOPICS, **OTHER_TOPICS}
    assert set(schemas) == set(expected)
    for topic, name in expected.items():
        schema = schemas[topic]
        assert schema.name == name, topic
        assert schema.encoding == ("jsonschema" if name.startswith("nxtform.") else "protobuf")
        assert by_topic[topic], topic
    assert summary.statistics.message_count == sum(len(v) for v in by_topic.values())


def test_one_message_a_tick_at_the_telemetry_rows_instants(held_run):
    out, by_topic, _summary, meta = held_run
    ticks = telemetry_ticks(out / "telemetry.csv")
    s = json.loads((out / "summary.json").read_text())
    assert len(ticks) == s["ticks"] > 100
    t0_ns = int(meta["run"]["t0_ns"])
    for topic in TICK_TOPICS:
        msgs = by_topic[topic]
        assert len(msgs) == len(ticks), topic
        for (msg, decoded), tick in zip(msgs, ticks, strict=True):
            # telemetry.csv prints mission time to 0.1 ms
            assert abs((msg.log_time - t0_ns) / 1e9 - float(tick[0]["t"])) <= 5.0001e-5, topic
            if topic != "/commands":
                stamp = decoded.timestamp if topic != "/tf" else decoded.transforms[0].timestamp
                assert stamp.seconds * 10**9 + stamp.nanos == msg.log_time, topic


def test_poses_and_commands_are_the_telemetrys(held_run):
    out, by_topic, _summary, _meta = held_run
    ticks = telemetry_ticks(out / "telemetry.csv")
    for (_m, measured), (_m2, tf), (_m3, slots), tick in zip(
            by_topic["/robots/measured"], by_topic["/tf"], by_topic["/formation/slots"], ticks,
            strict=True):
        assert measured.frame_id == "floor"
        assert_poses_match(measured.poses, tick, ("x", "y", "theta"))
        assert_poses_match(slots.poses, tick, ("slot_x", "slot_y", "slot_theta"))
        assert [t.child_frame_id for t in tf.transforms] == NAMES
        for t, pose in zip(tf.transforms, measured.poses, strict=True):
            assert t.parent_frame_id == "floor"
            assert (t.translation.x, t.translation.y) == (pose.position.x, pose.position.y)
    for (_m, cmd), tick in zip(by_topic["/commands"], ticks, strict=True):
        assert [r["name"] for r in cmd["robots"]] == NAMES
        for r, row in zip(cmd["robots"], tick, strict=True):
            for key, col in (("v", "v_cmd"), ("w", "w_cmd"), ("power_l", "power_l"),
                             ("power_r", "power_r"), ("saturation", "saturation"),
                             ("e_slot", "e_slot")):
                assert near_csv(r[key], row[col]), (key, r, row)
            assert r["active"] == (row["active"] == "1")
    moving = [cmd["robots"][0]["v"] for _m, cmd in by_topic["/commands"]]
    assert max(map(abs, moving)) > 0.01  # the team flew: the figures are not all zeros


def test_true_poses_are_the_worlds_at_each_tick(held_run):
    """Known only after the run (the world's truth.csv): written at the end at the ticks'
    exact times. telemetry.csv's were looked up at its times printed to 0.1 ms, so against it
    they agree to what the robots move in 50 us (0.5 m/s: 2.5e-5 m, 3 rad/s: 1.5e-4 rad)."""
    out, by_topic, _summary, _meta = held_run
    ts, poses = read_truth(out / "truth.csv", NAMES)
    msgs = by_topic["/robots/true"]
    times = np.array([m.log_time for m, _d in msgs]) / 1e9
    want = interpolate_poses(ts, poses, times)
    for (_m, got), exact, tick in zip(msgs, want, telemetry_ticks(out / "telemetry.csv"),
                                      strict=True):
        xyt = np.array([(p.position.x, p.position.y, heading(p.orientation)) for p in got.poses])
        assert np.allclose(xyt[:, :2], exact[:, :2], rtol=0, atol=1e-9)
        assert np.allclose(np.remainder(xyt[:, 2] - exact[:, 2] + np.pi, 2 * np.pi) - np.pi, 0,
                           atol=1e-9)
        assert_poses_match(got.poses, tick, ("x_true", "y_true", "theta_true"), extra=1.5e-4)


def test_camera_frames_decode_at_the_cameras_size(held_run):
    out, by_topic, _summary, _meta = held_run
    w, h = CameraCalibration.load(ROOT / "calibration/camera.yaml").image_size
    images = by_topic["/camera/image"]
    ticks = len(by_topic["/tf"])
    assert ticks // 3 - 2 <= len(images) <= ticks // 3 + 2  # one camera frame in 3
    for msg, img in images:
        assert img.format == "jpeg" and img.frame_id == "camera"
        pixels = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
        assert pixels is not None and pixels.shape == (h, w, 3)
        assert img.timestamp.seconds * 10**9 + img.timestamp.nanos == msg.log_time
    first = cv2.imdecode(np.frombuffer(images[0][1].data, np.uint8), cv2.IMREAD_COLOR)
    assert float(first.std()) > 1.0  # a picture of the floor, not a blank frame
    s = json.loads((out / "summary.json").read_text())
    assert s["mcap"]["images"] == len(images) and s["mcap"]["ticks_dropped"] == 0


def test_links_events_scene_and_summary(held_run):
    out, by_topic, _summary, meta = held_run
    s = json.loads((out / "summary.json").read_text())
    links = by_topic["/links"]
    assert 4 <= len(links) <= 6  # once a second of a 5 s run
    for _m, d in links:
        assert sorted(d["links"]) == NAMES
        assert all(link["state"] for link in d["links"].values())
    assert links[-1][1]["links"]["r1"]["rtt_ms"]["n"] > 0
    events = [e.message for _m, e in by_topic["/events"]]
    assert events[0].startswith("start: ") and "formation wedge" in events[0]
    assert events[-1] == "end: completed"
    (_m, scene), = by_topic["/arena"]
    ids = {e.id: e for e in scene.entities}
    assert set(ids) == {"arena", "corridors", "path"}
    assert len(ids["arena"].lines[0].points) == 4 and len(ids["path"].lines[0].points) > 50
    (_m, got), = by_topic["/summary"]
    assert got["status"] == "completed" == s["status"]
    assert got["ticks"] == s["ticks"] and got["formation_rms_m"] == s["formation_rms_m"]
    assert meta["run"]["robots"] == ",".join(NAMES)


MISSION = """\
name: mcap_events
robots: 3
formation: wedge
duration_s: 4.5
path: circle
arena:
  bounds: {min: [0.0, 0.0], max: [4.0, 3.0]}
  walls:
    - {min: [3.7, 0.1], max: [3.9, 0.4]}
  obstacles:
    - {centre: [0.3, 2.7], radius_m: 0.08}
  corridors:
    - {min: [0.1, 0.1], max: [0.4, 0.3]}
events:
  - {at_s: 1.0, lose: r2}
  - {at_s: 2.0, restore: r2}
  - {at_s: 3.0, add_obstacle: {centre: [3.6, 2.7], radius_m: 0.08}}
"""


def test_sim_direct_writes_events_true_poses_and_the_arena(tmp_path):
    mission = tmp_path / "mission.yaml"
    mission.write_text(MISSION)
    out = tmp_path / "run"
    fly(out, "--sim", "direct", "--fast", "--mission", str(mission))
    by_topic, summary, meta = read_mcap(out / "run.mcap")
    ticks = telemetry_ticks(out / "telemetry.csv")
    topics = {ch.topic for ch in summary.channels.values()}
    assert topics == set(TICK_TOPICS) | {"/arena", "/events", "/summary"}  # no camera, links
    for (_m, true), tick in zip(by_topic["/robots/true"], ticks, strict=True):
        assert_poses_match(true.poses, tick, ("x_true", "y_true", "theta_true"))
    events = [(m.log_time, e.message) for m, e in by_topic["/events"]]
    t0 = int(meta["run"]["t0_ns"])
    lost = [(t, e) for t, e in events if e.startswith("recovery: lost 1")]
    back = [(t, e) for t, e in events if e.startswith("rejoin: back 1")]
    assert len(lost) == 1 and 1.4 <= (lost[0][0] - t0) / 1e9 <= 1.7, events
    assert len(back) == 1 and 2.9 <= (back[0][0] - t0) / 1e9 <= 3.3, events
    scenes = by_topic["/arena"]
    assert [(m.log_time - t0) / 1e9 for m, _s in scenes] == [0.0, 3.0]
    arena = {e.id: e for e in scenes[0][1].entities}
    assert len(arena["arena"].cubes) == 1 and len(arena["arena"].cylinders) == 1
    assert len(arena["corridors"].cubes) == 1
    wall = arena["arena"].cubes[0]
    assert (wall.pose.position.x, wall.pose.position.y) == pytest.approx((3.8, 0.25))
    assert (wall.size.x, wall.size.y) == pytest.approx((0.2, 0.3))
    (post,) = scenes[1][1].entities[0].cylinders
    assert (post.pose.position.x, post.pose.position.y, post.size.x) == pytest.approx(
        (3.6, 2.7, 0.16))


def test_no_mcap_writes_none(tmp_path):
    out = tmp_path / "run"
    fly(out, "--sim", "direct", "--fast", "--duration", "1", "--robots", "3", "--no-mcap")
    assert (out / "telemetry.csv").exists() and not (out / "run.mcap").exists()


def recovered(path: Path) -> tuple[list[tuple[Any, Channel, Message, Any]], int, str]:
    """A file without its summary section (a killed writer) read the way mcap offers for one:
    sequentially (`NonSeekingReader`, chunk CRCs checked), every message decoded with its schema,
    up to where its records end. foxglove-sdk writes a chunk in place and fills in its length
    once the chunk is finished: the one in progress at the kill has a length of 2**64 - 1 (or
    the file ends inside a record). Returns the messages, the complete chunks, and how it
    ended."""
    got: list[tuple[Any, Channel, Message, Any]] = []
    with path.open("rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=decoders())
        try:
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                    log_time_order=False):
                got.append((schema, channel, message, decoded))
        except (EndOfFile, RecordLengthLimitExceeded) as exc:
            end = type(exc).__name__  # the chunk being written at the kill: its messages lost
        else:
            end = "footer"
    return got, len(finished_chunks(path)), end


def finished_chunks(path: Path) -> list[Chunk]:
    """The chunks of `path` that are finished (a writer may be appending to it)."""
    got: list[Chunk] = []
    with path.open("rb") as f, contextlib.suppress(EndOfFile, RecordLengthLimitExceeded):
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                got.append(rec)
    return got


def tf_count(path: Path) -> int:
    """/tf messages in the finished chunks of a file being written."""
    got: list[int] = []
    with path.open("rb") as f:
        channels: dict[int, str] = {}
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message) and channels[rec.channel_id] == "/tf":
                    got.append(rec.log_time)
        except (EndOfFile, RecordLengthLimitExceeded):
            pass
    return len(got)


CHUNKS_BEFORE_KILL = 3


def test_a_killed_run_keeps_its_mcap_up_to_the_last_flushed_chunk(tmp_path):
    """A held-time run SIGKILLed once its file has CHUNKS_BEFORE_KILL finished chunks: read back
    with mcap's sequential reader, the file holds every tick from the first, in order, each
    message decoding, up to its last finished chunk, and at least what was there before the
    kill. No camera frames go in (`--mcap-images 0`), so that the chunks the file gets are
    those of the writer's flush policy (a chunk finished at least every FLUSH_S of wall time),
    not of its 1 MB chunk size."""
    proc_w, _info = start_test_world(tmp_path / "world", robots=3, seed=1,
                                     extra_args=held_world_args())
    out = tmp_path / "run"
    mcap_path = out / "run.mcap"
    try:
        env = {**os.environ, "NXTFORM_WORLD": str(tmp_path / "world" / "world.json")}
        proc = fly(out, "--formation", "wedge", "--fast", "--robots", "3",
                   "--duration", "600", "--mcap-images", "0", env=env, popen=True)
        try:
            t_end = time.monotonic() + 120
            while time.monotonic() < t_end and (
                    not mcap_path.exists()
                    or len(finished_chunks(mcap_path)) < CHUNKS_BEFORE_KILL):
                assert proc.poll() is None, proc.communicate()[1][-2000:]
                time.sleep(0.05)
            seen_before = tf_count(mcap_path)
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    finally:
        stop_world(proc_w)
    got, chunks, end = recovered(mcap_path)
    assert chunks >= CHUNKS_BEFORE_KILL and end != "footer"  # killed: no summary, no footer
    with mcap_path.open("rb") as f, pytest.raises(McapError):
        make_reader(f).get_summary()  # the indexed reader needs what the kill left out
    by_topic: dict[str, list[tuple[Message, Any]]] = defaultdict(list)
    for _schema, channel, message, decoded in got:
        by_topic[channel.topic].append((message, decoded))
    tf = [m.log_time for m, _d in by_topic["/tf"]]
    assert len(tf) >= seen_before > 0  # nothing finished before the kill was lost by it
    assert tf == sorted(tf) and len(set(tf)) == len(tf)
    # Every tick from the first: the telemetry's first rows, at the same instants (its t is
    # mission time printed to 0.1 ms), none missing in between.
    rows = telemetry_ticks(out / "telemetry.csv")
    assert len(rows) >= len(tf) - 1  # the CSV's writer may be a batch behind the file's
    (start_msg, start), *_ = by_topic["/events"]
    assert start.message.startswith("start: ")
    t0 = start_msg.log_time  # mission time zero
    for t_ns, tick in zip(tf, rows, strict=False):
        assert abs((t_ns - t0) / 1e9 - float(tick[0]["t"])) <= 5.0001e-5
    for topic in ("/robots/measured", "/formation/slots", "/formation/target", "/commands"):
        # a chunk finished at 1 MB (not here, but allowed) may split one tick's messages
        assert abs(len(by_topic[topic]) - len(tf)) <= 1, topic
    for _m, measured in by_topic["/robots/measured"]:
        assert measured.frame_id == "floor" and len(measured.poses) == 3
        assert all(math.isfinite(p.position.x) for p in measured.poses)
    assert by_topic["/links"] and not by_topic["/camera/image"]
    # The flush policy: the first tick at FLUSH_S of run time or more past the tick the last
    # chunk ended at ends the chunk, so none spans more than FLUSH_S and one tick (30 Hz: the
    # rate's period is 1/30 s rounded down to the ns, 30 of them fall short of 1 s). By size
    # alone (1 MB) a chunk would span about 10 s here.
    spans = [(c.message_end_time - c.message_start_time) / 1e9
             for c in finished_chunks(mcap_path)]
    assert max(spans) <= FLUSH_S + 1 / 30, spans
