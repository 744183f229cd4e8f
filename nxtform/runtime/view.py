"""Live view of a run: the annotated frames fed to a browser page and/or a video file.

The headless OpenCV wheel opens no window, so the view is served over HTTP on loopback
(`MjpegServer`, open its `.url` in a browser: the annotated camera, a top-down map of the floor,
a legend and the live status) and/or written to a video file (`VideoSink`). `ViewAnnotator`
draws the robots, their slots, the errors and the target's path on a frame; `ViewFeeder` does
that on a thread of its own, so the control loop only hands over references.

Neither sink ever does heavy work on the caller's (control loop's) thread: `publish` and
`write` only hand over a reference to the image, so **do not modify an image after handing it
over** (`ViewAnnotator.draw` returns a fresh image every call). JPEG encoding and video
writing run on daemon threads; frames are dropped, never queued without bound, when the
consumers are slow.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from nxtform.geometry import Array
from nxtform.runtime.view_draw import (
    COAST_BGR,
    LINK_BGR,
    SEEN_BGR,
    SLOT_BGR,
    TARGET_BGR,
    ViewAnnotator,
)
from nxtform.runtime.view_map import map_state, to_json
from nxtform.runtime.view_server import MjpegServer
from nxtform.runtime.view_video import CODECS, VideoSink, VideoSinkError

__all__ = [
    "COAST_BGR",
    "CODECS",
    "LINK_BGR",
    "SEEN_BGR",
    "SLOT_BGR",
    "TARGET_BGR",
    "MjpegServer",
    "VideoSink",
    "VideoSinkError",
    "ViewAnnotator",
    "ViewFeeder",
]


class ViewFeeder:
    """Annotates and publishes the live view on its own thread, from a one-slot mailbox.

    The loop thread calls `offer(...)` with references to what it already has (the frame and a
    few small arrays); the newest offer wins, so annotation (a few ms) and JPEG or video
    encoding never run on the loop thread and never hold it up. `max_fps` caps the work.
    On held time (`held_every=n`, `--fast`) the view is paced by the loop instead: every n-th
    offer (a tick on held time is never late, so that is one every n periods of simulated
    time, counted, not compared), none dropped (an offer waits, bounded, for the one before to
    be taken: time stands still meanwhile), so a video at the loop's rate / n plays at true
    speed.
    """

    def __init__(
        self,
        annotator: ViewAnnotator,
        server: MjpegServer | None = None,
        video: VideoSink | None = None,
        max_fps: float = 15.0,
        trail: int = 300,
        held_every: int = 0,
        scene: dict[str, Any] | None = None,
    ) -> None:
        """`scene` is the map's floor (`view_map.map_scene`); without it the page shows no map,
        only the camera, the legend and the status."""
        self.annotator = annotator
        self.server = server
        self.video = video
        self.period = 1.0 / max_fps
        self._trail: list[tuple[float, float]] = []
        self._trail_len = trail
        self._slot: tuple[object, ...] | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.drawn = 0
        self.errors = 0
        if held_every < 0:
            raise ValueError(f"held_every: expected 0 (wall time) or a count >= 1, got "
                             f"{held_every}")
        self.held_every = held_every
        self.held_time = held_every > 0
        self._offers = 0  # held time: offers made, every held_every-th is taken
        self._taken = threading.Event()
        self._taken.set()
        self._thread = threading.Thread(target=self._run, name="view", daemon=True)
        self.ticks = 0  # offers made: the tick count the page shows
        if server is not None:
            server.set_scene(to_json(scene if scene is not None
                                     else {"names": annotator.names}))

    def start(self) -> ViewFeeder:
        """Start the view's thread; returns self."""
        self._thread.start()
        return self

    def offer(self, image: Array, poses: Array, seen: Array, slots: Array,
              target_xy: tuple[float, float], errors_m: Array, t: float, status: str) -> None:
        """Hand over the newest state (never blocks; an unread older offer is replaced)."""
        self.ticks += 1
        tick = self.ticks
        if self.held_time:
            k, self._offers = self._offers, self._offers + 1
            if k % self.held_every:
                return
            self._taken.wait(1.0)  # held time: waiting costs no simulated time
            self._taken.clear()
        with self._lock:
            # (the image copied too: it is drawn later, and a frame lent from the ring is
            # not ours to keep)
            self._slot = (image.copy(), poses.copy(), seen.copy(), slots.copy(), target_xy,
                          errors_m.copy(), t, status, tick)
        self._wake.set()

    def _run(self) -> None:
        """The view's thread: take the newest offer, draw it, publish the frame and the map's
        state, at most max_fps a second (every offer taken on held time)."""
        next_t = 0.0
        while not self._stop.is_set():
            if not self._wake.wait(0.5):
                continue
            self._wake.clear()
            now = time.monotonic()
            if now < next_t and not self.held_time:
                self._stop.wait(next_t - now)
            with self._lock:
                item, self._slot = self._slot, None
            if item is None:
                continue
            next_t = time.monotonic() + self.period
            image, poses, seen, slots, target, errors, t, status, tick = item
            self._trail.append(target)  # type: ignore[arg-type]
            del self._trail[: -self._trail_len]
            try:
                frame = self.annotator.draw(image, poses, seen, slots,  # type: ignore[arg-type]
                                            np.asarray(self._trail), errors, t, status)
                if self.server is not None:
                    self.server.publish(frame)
                    self.server.publish_state(to_json(map_state(
                        tick, t, status, poses, seen, slots, target,  # type: ignore[arg-type]
                        self._trail, errors)))  # type: ignore[arg-type]
                if self.video is not None:
                    self.video.write(frame)
                self.drawn += 1
            except Exception:  # a bad frame must not end the view, nor the flight
                self.errors += 1
            finally:
                self._taken.set()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread, then the server and the video (each bounded in time)."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self.server is not None:
            self.server.close()
        if self.video is not None:
            self.video.close(timeout)
