"""run.mcap: one run's file for Foxglove, written through foxglove-sdk beside telemetry.csv,
and the same channels served live (`--foxglove`, `runtime.foxglove_live`) from the same calls.

Every message has a Foxglove well-known schema (protobuf: FrameTransforms, PosesInFrame,
PoseInFrame, SceneUpdate, Log, CompressedImage) or a JSON schema of its own (commands, links,
summary), so the file opens in Foxglove with no plugin. docs/telemetry.md lists the channels.

The loop thread never waits on it: `tick` stacks the tick's columns (the same dict telemetry.csv
gets, so the two say the same thing at the same instants) into one array and offers it to a
bounded hand-over (`runtime.handoff`); a writer thread builds the messages and logs them, and
finishes and flushes a chunk at every FLUSH_S of run time (the tick that reaches it ends the
chunk) and at least every FLUSH_S of wall time, so a killed run keeps a readable file up to its
last flushed chunk, each chunk FLUSH_S of the run and a tick at most. Camera frames go through a
hand-over of their own (two deep: a frame that finds it full is dropped, never queued behind) to
a thread that encodes them as JPEG. Times are the run's one clock in integer ns (`s_to_ns` of
the tick's time, which the loop made from an integer, so exact); each message's header stamp is
its log time.

With a live server the channels are its own, made in its context before it started
(`runtime.run_channels`: a channel made later can be lost to a viewer already connected), so
each message goes to both sinks (the file and every viewer subscribed); without the file
(`--no-mcap`) to the server alone.
Obstacles a mission puts down later are logged when the tick that reaches their time is written
(a live viewer's clock never jumps ahead), and a viewer that subscribes to the scene after the
start is sent it again (it then goes into the file too: the same entities, replacing themselves).

After the loop: `drain` (the threads finished), then true poses known only now (a whole-loop
dry run's world) and the summary, then `close` (in the lifecycle's `end`, on every exit path).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import foxglove
import numpy as np
from foxglove import Context
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    Log,
    LogLevel,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from nxtform.runtime.foxglove_live import LiveServer
from nxtform.runtime.handoff import Handoff
from nxtform.runtime.mcap_scene import FRAME
from nxtform.runtime.run_channels import RunChannels
from nxtform.timebase import NS_PER_S, s_to_ns

# One camera frame in this many goes into the file (10 Hz at 30 Hz): tools/bench_mcap.py.
IMAGE_EVERY = 3
JPEG_QUALITY = 80
# A chunk is finished and flushed every this much run time, and at least this often of wall
# time: what a killed run can lose (tools/bench_mcap.py: what the flushes cost).
FLUSH_S = 1.0
FLUSH_NS = s_to_ns(FLUSH_S)
# The links' state is sampled (by the writer thread) once every this much run time.
LINKS_EVERY_S = 1.0
MAX_PENDING_TICKS = 1000
# The tick writer takes what is waiting this often, rather than being woken by every tick.
BATCH_S = 0.1
MAX_PENDING_IMAGES = 2

# The telemetry columns a tick's array holds, in this order (`tick`).
COLUMNS = ("x", "y", "theta", "x_true", "y_true", "theta_true", "slot_x", "slot_y",
           "slot_theta", "v_cmd", "w_cmd", "power_l", "power_r", "active", "saturation",
           "e_slot", "valid")
_C = {name: k for k, name in enumerate(COLUMNS)}

class LinkStats(Protocol):
    def stats(self) -> dict[str, dict[str, Any]]: ...


@dataclass(frozen=True)
class _Tick:
    t_ns: int
    table: np.ndarray  # (N, len(COLUMNS))
    target: tuple[float, float, float]
    events: tuple[tuple[str, float, str], ...]


def stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // NS_PER_S, nsec=t_ns % NS_PER_S)


def planar_pose(x: float, y: float, theta: float) -> Pose:
    """A floor pose (x, y, heading) as a 3D pose: on z = 0, turned about z."""
    return Pose(position=Vector3(x=x, y=y, z=0.0),
                orientation=Quaternion(z=math.sin(theta / 2), w=math.cos(theta / 2)))


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def jsonable(value: Any) -> Any:
    """`value` as strict JSON can hold it: NaN and infinities as null, numpy scalars as
    numbers, anything else unknown as its text."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _finite(float(value))
    if value is None or isinstance(value, str):
        return value
    return str(value)


class McapRunLog:
    """run.mcap of one run (`path`, or None for none) and the live server's channels (`live`,
    closed with it): `begin` before the loop, `tick`/`image` from the loop thread, `drain`,
    then `write_truth`/`write_summary`, then `close`."""

    def __init__(self, path: Path | None, names: Sequence[str], image_every: int = IMAGE_EVERY,
                 max_pending: int = MAX_PENDING_TICKS, live: LiveServer | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.live = live
        self.names = list(names)
        self.image_every = int(image_every)
        self.links: LinkStats | None = None
        self.t0_ns: int | None = None
        self.ticks_written = 0
        self.images_written = 0
        self.images_dropped = 0  # offered while two were waiting (the loop thread's count)
        self.images_failed = 0  # that JPEG could not encode (the image thread's)
        self.truth_written = 0
        self._tick_ns: list[int] = []  # the ticks in the file, for true poses after the run
        self._events_seen = 0
        self._frames_at_last_image: int | None = None
        self._next_links_ns: int | None = None
        self._last_flush = time.monotonic()
        self._flushed_ns: int | None = None  # the run time of the tick the last chunk ended at
        self._closed = False
        self._scene: list[SceneUpdate] = []  # what the floor shows so far (the live re-send)
        self._later: list[tuple[int, SceneUpdate]] = []  # obstacles not yet put down
        self._last_tick_ns: int | None = None
        self._ctx = live.context if live is not None else Context()
        try:
            self._writer = None if self.path is None else foxglove.open_mcap(
                self.path, allow_overwrite=True, context=self._ctx,
                writer_options=MCAPWriteOptions(compression=MCAPCompression.Zstd,
                                                compression_threads=0, profile="nxtform"))
        except BaseException:
            if live is not None:  # the log owns the server from here: nothing left serving
                live.close()
            raise
        # A live server's were made before it started (`runtime.run_channels` says why).
        self.ch = live.channels if live is not None else RunChannels(self._ctx)
        self._ticks: Handoff[_Tick] = Handoff("mcap", self._write_ticks, max_pending,
                                              batch_s=BATCH_S)
        self._images: Handoff[tuple[int, np.ndarray]] = Handoff(
            "mcap-images", self._write_images, MAX_PENDING_IMAGES)

    def wake(self) -> None:
        """The loop starts to wait: the writer threads take what is queued now."""
        self._ticks.wake()
        self._images.wake()

    # ------------------------------------------------------------------ before the loop

    def begin(self, t0_ns: int, scene: SceneUpdate,
              later: Sequence[tuple[float, SceneUpdate]] = (),
              meta: Mapping[str, str] | None = None) -> None:
        """Mission time zero, the floor's scene (and obstacles put down later, logged when
        the ticks reach their mission time), and the run's description as MCAP metadata."""
        self.t0_ns = int(t0_ns)
        self._next_links_ns = self.t0_ns
        self._flushed_ns = self.t0_ns  # the first chunk from mission time zero
        self.ch.scene.log(scene, log_time=self.t0_ns)  # (and again now and then when live)
        self._scene = [scene]
        self._later = sorted(((self.t0_ns + s_to_ns(at_s), update) for at_s, update in later),
                             key=lambda item: item[0])
        info = {"t0_ns": str(self.t0_ns), "robots": ",".join(self.names),
                "frame": FRAME, **(meta or {})}
        if self._writer is not None:
            self._writer.write_metadata("run", info)
        self._event(self.t0_ns, LogLevel.Info, "run", "start: " + ", ".join(
            f"{k} {v}" for k, v in info.items() if k not in ("t0_ns", "frame")))

    def _event(self, t_ns: int, level: LogLevel, name: str, message: str) -> None:
        self.ch.events.log(Log(timestamp=stamp(t_ns), level=level, name=name, message=message),
                           log_time=t_ns)

    # ------------------------------------------------------------------ the loop thread

    def tick(self, t: float, cols: Mapping[str, Any], target: tuple[float, float, float],
             transitions: Sequence[Any] = ()) -> None:
        """One tick (`cols`: the telemetry row's arrays; `transitions`: the supervisor's list,
        of which those not seen before go into the file as events). Never blocks."""
        table = np.empty((len(self.names), len(COLUMNS)))
        for k, c in enumerate(COLUMNS):  # over the columns: each one a numpy copy of N values
            table[:, k] = cols.get(c, np.nan)
        events: tuple[tuple[str, float, str], ...] = ()
        if len(transitions) > self._events_seen:
            events = tuple((tr.kind, tr.t_start, tr.detail)
                           for tr in transitions[self._events_seen:])
            self._events_seen = len(transitions)
        self._ticks.offer(_Tick(s_to_ns(t), table, target, events))

    def image(self, t: float, image: np.ndarray | None, frames_used: int) -> None:
        """The camera frame in use this tick; one new frame in `image_every` is kept."""
        if image is None or self.image_every <= 0:
            return
        last = self._frames_at_last_image
        if last is not None and frames_used - last < self.image_every:
            return
        self._frames_at_last_image = frames_used
        # a copy: the writer encodes it later, and a frame lent from the ring is not ours
        if not self._images.offer((s_to_ns(t), image.copy())):
            self.images_dropped += 1

    # ------------------------------------------------------------------ the writer threads

    def _write_ticks(self, batch: list[_Tick]) -> None:
        for tk in batch:
            self._write_tick(tk)
            if self._flushed_ns is None:
                self._flushed_ns = tk.t_ns
            elif tk.t_ns - self._flushed_ns >= FLUSH_NS:
                self._flush(tk.t_ns)
        if self.live is not None and self._last_tick_ns is not None and self.live.scene_wanted():
            for update in self._scene:  # for a viewer that came after the start: the floor again
                self.ch.scene.log(update, log_time=self._last_tick_ns)
        if time.monotonic() - self._last_flush >= FLUSH_S:
            self._flush(self._last_tick_ns)

    def _flush(self, t_ns: int | None) -> None:
        """Finish the chunk being written and write it out (a killed run keeps it)."""
        if self._writer is not None:
            self._writer.flush()
        self._last_flush = time.monotonic()
        if t_ns is not None:
            self._flushed_ns = t_ns

    def _put_down_due(self, t_ns: int) -> None:
        """The obstacles whose mission time this tick reached, logged at that time."""
        while self._later and self._later[0][0] <= t_ns:
            at_ns, update = self._later.pop(0)
            self.ch.scene.log(update, log_time=at_ns)
            self._scene.append(update)

    def _poses(self, ts: Timestamp, table: np.ndarray, k: int) -> PosesInFrame:
        return PosesInFrame(timestamp=ts, frame_id=FRAME, poses=[
            planar_pose(*row) for row in table[:, k:k + 3].tolist()])

    def _write_tick(self, tk: _Tick) -> None:
        t_ns, tab, ts = tk.t_ns, tk.table, stamp(tk.t_ns)
        self._put_down_due(t_ns)
        xyt = tab[:, 0:3].tolist()
        self.ch.tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id=FRAME, child_frame_id=name,
                           translation=Vector3(x=x, y=y, z=0.0),
                           rotation=Quaternion(z=math.sin(th / 2), w=math.cos(th / 2)))
            for name, (x, y, th) in zip(self.names, xyt, strict=True)]), log_time=t_ns)
        self.ch.measured.log(self._poses(ts, tab, _C["x"]), log_time=t_ns)
        if np.isfinite(tab[:, _C["x_true"]]).any():
            self.ch.true.log(self._poses(ts, tab, _C["x_true"]), log_time=t_ns)
            self.truth_written += 1
        self.ch.slots.log(self._poses(ts, tab, _C["slot_x"]), log_time=t_ns)
        self.ch.target.log(PoseInFrame(timestamp=ts, frame_id=FRAME,
                                       pose=planar_pose(*tk.target)), log_time=t_ns)
        self.ch.commands.log({"robots": [self._command(name, row) for name, row
                                         in zip(self.names, tab.tolist(), strict=True)]},
                             log_time=t_ns)
        for kind, _t_rel, detail in tk.events:
            self._event(t_ns, LogLevel.Warning if kind == "recovery" else LogLevel.Info,
                        "supervisor", f"{kind}: {detail}")
        if (self.links is not None and self._next_links_ns is not None
                and t_ns >= self._next_links_ns):
            self._next_links_ns = t_ns + s_to_ns(LINKS_EVERY_S)
            self.ch.links.log(json.dumps({"links": jsonable(self.links.stats())}),
                              log_time=t_ns)
        self._tick_ns.append(t_ns)
        self._last_tick_ns = t_ns
        self.ticks_written += 1

    @staticmethod
    def _command(name: str, row: list[float]) -> dict[str, Any]:
        return {"name": name, "active": bool(row[_C["active"]]),
                "seen": bool(row[_C["valid"]] == 1.0), "v": row[_C["v_cmd"]],
                "w": row[_C["w_cmd"]], "power_l": row[_C["power_l"]],
                "power_r": row[_C["power_r"]], "saturation": row[_C["saturation"]],
                "e_slot": _finite(row[_C["e_slot"]])}

    def _write_images(self, batch: list[tuple[int, np.ndarray]]) -> None:
        for t_ns, image in batch:
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                self.images_failed += 1
                continue
            self.ch.image.log(CompressedImage(timestamp=stamp(t_ns), frame_id="camera",
                                              data=jpeg.tobytes(), format="jpeg"),
                              log_time=t_ns)
            self.images_written += 1

    # ------------------------------------------------------------------ after the loop

    def drain(self, timeout_s: float = 5.0) -> None:
        """Let the writer threads finish what the loop handed over, and end them."""
        self._ticks.close(timeout_s)
        self._images.close(timeout_s)

    def write_truth(self, poses_at: Callable[[np.ndarray], np.ndarray]) -> int:
        """True poses known only after the run: `poses_at(t)` gives (len(t), N, 3) at the
        ticks' run-clock times (s); logged on /robots/true at those ticks. Returns how many."""
        if self._ticks.alive or not self._tick_ns or self._closed:
            return 0
        t_ns = np.asarray(self._tick_ns, dtype=np.int64)
        truth = np.asarray(poses_at(t_ns / NS_PER_S), dtype=float)
        for tn, poses in zip(t_ns.tolist(), truth, strict=True):
            self.ch.true.log(self._poses(stamp(tn), poses, 0), log_time=tn)
        self.truth_written += len(t_ns)
        return len(t_ns)

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        """The run's summary, as a message at the last tick and as MCAP metadata."""
        if self._closed:
            return
        t_ns = self._tick_ns[-1] if self._tick_ns else (self.t0_ns or 0)
        clean = jsonable(summary)
        status = str(clean.get("status", ""))
        self._event(t_ns, LogLevel.Info if status == "completed" else LogLevel.Error, "run",
                    f"end: {status}")
        self.ch.summary.log(json.dumps(clean), log_time=t_ns)
        if self._writer is not None:
            self._writer.write_metadata("summary", {k: json.dumps(v) for k, v in clean.items()})

    def close(self) -> None:
        """Finish the file (summary section, footer): after this it is a complete MCAP; and
        stop the live server."""
        if self._closed:
            return
        self.drain(1.0)
        self._closed = True
        if self._writer is not None:
            self._writer.close()
        if self.live is not None:
            self.live.close()

    def stats(self) -> dict[str, Any]:
        """For summary.json: what went into the file and what the loop had to drop."""
        return {"path": None if self.path is None else self.path.name,
                "live": None if self.live is None else self.live.url,
                "ticks": self.ticks_written,
                "ticks_dropped": self._ticks.dropped, "images": self.images_written,
                "image_every": self.image_every, "images_dropped": self.images_dropped,
                "images_failed": self.images_failed,
                "true_pose_ticks": self.truth_written,
                "error": None if self._ticks.error is None else repr(self._ticks.error)}


def run_meta(a: Any, sc: Any) -> dict[str, str]:
    """What was flown and how, for the file's "run" metadata (strings, as MCAP keeps them)."""
    return {"mission": str(sc.name), "formation": str(sc.formation),
            "path": str(getattr(a, "path", "")), "controller": str(getattr(a, "controller", "")),
            "seed": str(sc.seed), "duration_s": f"{sc.duration_s:g}",
            "rate_hz": f"{getattr(a, 'rate', 0.0):g}",
            "mode": "fast" if getattr(a, "fast", False) else "realtime"}


def open_run_log(a: Any, out: Path, names: Sequence[str],
                 live: LiveServer | None = None) -> McapRunLog | None:
    """run.mcap in `out` unless the run's options say `--no-mcap`, served live too on `live`
    (bound already, now the log's to close); None if neither. `--mcap-images N` keeps one
    camera frame in N (0: none)."""
    path = out / "run.mcap" if getattr(a, "mcap", True) else None
    if path is None and live is None:
        return None
    every = getattr(a, "mcap_images", None)
    return McapRunLog(path, names, IMAGE_EVERY if every is None else every, live=live)
