"""The first-flight check's test drive (`nxtform calibrate motors --check`): every robot at once,
slowly, the left motor alone forward, then the right motor alone, then both, each for `hold_s`
at `power`, the robot at rest in between; the camera's poses at rest before and after each run
go to the classifier (`nxtform.calibrate.wiring`).

A run turns a robot by about 45 deg and moves it under 0.1 m at the defaults. The clock is the
rig's: wall time on hardware, the world's held clock in a dry run (frames are read through
`LockstepFrames`, so each wait for a frame moves the world on). Motors are stopped on every way
out; the caller closes the links.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nxtform.calibrate.motor_sweep import SWEEP_LEASE, CalibrationError, Rig
from nxtform.calibrate.wiring import Motion, Observation
from nxtform.config import FleetConfig, RobotConfig
from nxtform.drive.nxt_link import Connector, LinkSet, NxtLink
from nxtform.geometry import Array
from nxtform.nominal import NOMINAL_MOTOR
from nxtform.vision.camera import FrameSource
from nxtform.vision.tracker import Tracker

RUNS = (("left", (1, 0)), ("right", (0, 1)), ("both", (1, 1)))
LEASE_MARGIN_S = 0.3  # a run's lease outlasts its hold by this
FRAME_TIMEOUT_S = 1.0


@dataclass(frozen=True)
class CheckPlan:
    """How hard and how long each run drives (power 1..100, seconds), how long a robot rests
    after it, and over how much of the rest's end its pose is taken."""

    power: int = 25
    hold_s: float = 1.0
    rest_s: float = 0.6
    look_s: float = 0.25

    def __post_init__(self) -> None:
        if not 1 <= self.power <= 100:
            raise ValueError(f"power: expected a whole number 1..100, got {self.power}")
        if not (0.2 <= self.hold_s <= 5.0):
            raise ValueError(f"hold: expected 0.2 to 5 s, got {self.hold_s:g}")
        if not (0.0 < self.look_s < self.rest_s):
            raise ValueError(f"rest {self.rest_s:g} s: expected more than {self.look_s:g} s")

    def wheel_m(self, robot: RobotConfig) -> float:
        """How far the nominal motor turns a wheel in one run (m)."""
        m = NOMINAL_MOTOR
        dps = m.gain_dps_per_power * max(self.power - m.deadband_power, 0.0)
        return math.radians(dps) * robot.wheel_radius_m * self.hold_s

    def link(self, robot: RobotConfig, connect: Connector,
             clock_ns: Callable[[], int]) -> NxtLink:
        """A link whose lease outlasts one run (one command per run, as the sweep's)."""
        return NxtLink(robot, connect=connect, lease_s=self.hold_s + LEASE_MARGIN_S,
                       lease_model=SWEEP_LEASE, reply_timeout_s=1.0, clock_ns=clock_ns)


def _rest_pose(t: list[float], poses: list[Array], seen: list[Array], t_from: float
               ) -> list[tuple[float, float, float] | None]:
    """Each robot's mean pose over the frames from `t_from` on (None: not seen in them)."""
    tt = np.asarray(t)
    use = tt >= t_from
    p = np.asarray(poses)[use]
    s = np.asarray(seen)[use]
    out: list[tuple[float, float, float] | None] = []
    for i in range(p.shape[1] if p.ndim == 3 else 0):
        k = s[:, i]
        if not k.any():
            out.append(None)
            continue
        q = p[k, i]
        th = math.atan2(float(np.sin(q[:, 2]).mean()), float(np.cos(q[:, 2]).mean()))
        out.append((float(q[:, 0].mean()), float(q[:, 1].mean()), th))
    return out


def _watch(source: FrameSource, tracker: Tracker, until: float) -> tuple[list, list, list]:
    """Track every frame until one taken at or after `until` (the rig's clock, s)."""
    t: list[float] = []
    poses: list[Array] = []
    seen: list[Array] = []
    while True:
        frame = source.read(FRAME_TIMEOUT_S)
        if frame is None:
            raise CalibrationError(f"no frame from the camera within {FRAME_TIMEOUT_S:g} s")
        try:
            res = tracker.update(frame.image, frame.t_capture)
        except ValueError as exc:
            raise CalibrationError(f"camera: {exc}") from None
        t.append(frame.t_capture)
        poses.append(res.poses.copy())
        seen.append(res.seen.copy())
        if frame.t_capture >= until:
            return t, poses, seen


def run_check(rig: Rig, fleet: FleetConfig, plan: CheckPlan,
              progress: Callable[[str], None] | None = None) -> list[Observation]:
    """Drive the three runs on every robot whose link is up; what each robot did. Motors are
    stopped on every way out (the rig closes the links)."""
    links, n = rig.links, len(fleet.robots)
    up = links.up_mask().copy()
    rest: dict[str, list] = {}
    try:
        t0 = rig.clock()
        t, p, s = _watch(rig.source, rig.tracker, t0 + plan.rest_s)
        before = _rest_pose(t, p, s, t[-1] - plan.look_s)
        for name, (left, right) in RUNS:
            if progress is not None:
                progress(f"{name} motor{'s' if name == 'both' else ''} forward at power "
                         f"{plan.power} for {plan.hold_s:g} s")
            links.command(np.tile([plan.power * left, plan.power * right], (n, 1)) * up[:, None])
            t_stop = rig.clock() + plan.hold_s
            _watch(rig.source, rig.tracker, t_stop)
            links.command(np.zeros((n, 2)))
            t, p, s = _watch(rig.source, rig.tracker, rig.clock() + plan.rest_s)
            after = _rest_pose(t, p, s, t[-1] - plan.look_s)
            rest[name] = [None if a is None or b is None else Motion(b, a)
                          for b, a in zip(before, after, strict=True)]
            before = after
        up &= links.up_mask()  # a link lost during the runs: its robot's runs do not count
    finally:
        links.stop_all()
    return [Observation(r.name, r.left_port, r.right_port, r.motor_direction, r.track_m,
                        plan.wheel_m(r), _link_error(links, i, up), r.marker_id,
                        rest["left"][i], rest["right"][i], rest["both"][i], r.marker_yaw_deg)
            for i, r in enumerate(fleet.robots)]


def _link_error(links: LinkSet, i: int, up: Array) -> str | None:
    """None for a link that was up for the runs, else why it was not."""
    if bool(up[i]):
        return None
    link = list(links)[i]
    # the error's type and first clause: a connector's advice after it is for its own device
    return ": ".join((link.last_error or "").split(": ")[:2]) or f"link {link.state}"
