"""A camera agent: one camera's frames through a tracker, each frame's poses out over Zenoh.

`nxtform agent camera` runs it: frames from its camera (a real device, or a ring of the dry
run's world), the tracker of `nxtform fly` on each, and for every frame tracked one signed
message (`nxtform.agents.poses`) with the robots measured in it on the shared floor frame (the
camera's calibration puts it there), each with the 1-sigma of `vision.fusion.image_sigma`, the
frame's capture time (integer ns) and its index. The controller fuses the cameras' messages
(`runtime.fused_source`). The agent commands nothing and takes nothing from the network.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np

from nxtform.agents import wire
from nxtform.agents.poses import CameraAgentConfig, PoseFrame, Sighting, camera_alive_key, poses_key
from nxtform.agents.session import realtime_network_threads
from nxtform.errors import UsageError
from nxtform.timebase import s_to_ns
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.camera import FrameSource
from nxtform.vision.fusion import image_sigma
from nxtform.vision.tracker import Tracker, TrackResult


class CameraAgent:
    """Tracks `cfg.markers` in `frames` (seen by `calib`) and publishes each frame's poses."""

    def __init__(self, cfg: CameraAgentConfig, calib: CameraCalibration, frames: FrameSource,
                 session: Any, device: str, capture_clock: str = "host") -> None:
        self.cfg, self.calib, self.frames, self.session = cfg, calib, frames, session
        self.device = device
        # What the published capture times are on (`poses.PoseFrame.clock`): the frames' own
        # clock, or the host's wall clock (cameras on several hosts).
        self.capture_clock = capture_clock
        self.tracker = Tracker(cfg.markers, calib)
        self.names = cfg.markers.names()
        self.heights = np.array([r.marker_height_m for r in cfg.markers.robots])
        self.key = poses_key(cfg.net.fleet, cfg.name)
        self.seq = wire.SeqClock()
        self.published = 0
        self._network_raised = False
        self.track_ms: deque[float] = deque(maxlen=512)
        self._pub: Any = None
        self._token: Any = None

    def accepts(self) -> str:
        """What this agent does, in one line (said at start)."""
        n = self.cfg.net
        when = ("capture times on this host's wall clock (keep it in step: chrony, PTP)"
                if self.capture_clock == "wall" else "capture times on the frames' own clock")
        return (f"camera agent {self.cfg.name}: tracks {', '.join(self.names)} in {self.device}; "
                f"publishes each frame's poses on {self.key}, signed HMAC-SHA256 with the key "
                f"of {n.key_file}, {when}; takes nothing from the network; {n.endpoints()}")

    def start(self) -> CameraAgent:
        self._pub = self.session.declare_publisher(self.key, encoding=wire.ENCODING,
                                                   express=True)
        self._token = self.session.liveliness().declare_token(
            camera_alive_key(self.cfg.net.fleet, self.cfg.name))
        return self

    def step(self, timeout_s: float) -> bool:
        """Track the next frame (waiting up to `timeout_s`) and publish it; False: none came."""
        frame = self.frames.read(timeout_s)
        if frame is None:
            return False
        w0 = time.perf_counter()
        try:
            result = self.tracker.update(frame.image, frame.t_capture)
        except ValueError as exc:  # a device that ignored the size asked for
            raise UsageError(f"--device {self.device}: {exc}") from None
        self.track_ms.append((time.perf_counter() - w0) * 1e3)
        self.publish(self.pose_frame(result, frame.index, self.capture_ns(frame.t_capture)))
        return True

    def capture_ns(self, t_capture_s: float) -> int:
        """A frame's capture time as published: on the frames' clock (`time.monotonic()` for
        a device, the world's for its rings), or converted to the host's wall clock at once
        (`capture_clock` "wall": the offset between the two clocks read now)."""
        t = s_to_ns(t_capture_s)
        if self.capture_clock == "wall":
            t += time.time_ns() - time.monotonic_ns()
        return t

    def pose_frame(self, result: TrackResult, index: int, t_ns: int) -> PoseFrame:
        """The message of one tracked frame: the robots measured in it."""
        seen = np.flatnonzero(result.seen)
        robots: dict[str, Sighting] = {}
        if len(seen):
            p, v = result.poses[seen], result.velocities[seen]
            pts = np.column_stack([p[:, :2], self.heights[seen]])
            sigma = image_sigma(self.calib, self.calib.project(pts))
            robots = {self.names[i]: Sighting(*(float(c) for c in (*p[j], sigma[j], *v[j])))
                      for j, i in enumerate(seen)}
        return PoseFrame(self.cfg.name, self.seq.next(), int(index), t_ns, robots,
                         self.capture_clock)

    def publish(self, pf: PoseFrame) -> None:
        payload = wire.encode(pf.body())
        self._pub.put(payload, attachment=wire.sign(self.cfg.net.key, self.key, payload))
        self.published += 1
        # Zenoh's thread that sends the poses exists once a peer is linked: raised as a brick
        # agent's are (`session.realtime_network_threads`), looked for once a second until then.
        if not self._network_raised and self.published % 30 == 1:
            self._network_raised = any(n.startswith("tx-") for n in realtime_network_threads())

    def serve(self, stop: threading.Event, t_end: float | None = None) -> str:
        """Frames until `stop` or the monotonic time `t_end`; says why it ended. The first
        frame is tracked once a subscriber is there to hear it: a message put before Zenoh has
        matched one is lost, and a world held by its controller shows each frame once, until
        that frame's poses are in."""
        heard = False
        while not stop.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                return "duration reached"
            if not heard:
                heard = bool(self._pub.matching_status.matching)
                if not heard:
                    stop.wait(0.01)
                    continue
            self.step(0.2)
        return "stopped"

    def close(self) -> None:
        """Leave the network, stop the tracker's worker, close the camera (bounded)."""
        if self._pub is not None:
            self._pub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self.tracker.close()
        self.frames.close()
        self.session.close()
