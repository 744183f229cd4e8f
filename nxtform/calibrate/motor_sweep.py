"""The motor sweep of `nxtform calibrate motors`: the whole fleet held at powers while the camera
watches, then turned into per-segment wheel speeds for `nxtform.calibrate.motor_fit`.

For each power level p every robot runs four segments of `hold_s` each, all robots at once:
straight ahead at +p, straight back at -p (so it returns near its start), a turn in place
left -p / right +p, and back right -p / left +p. The first `settle_s` of each segment is not
measured (motor lag, Bluetooth latency).

One command per segment, with a tacho lease (`nxtform.drive.lease`) sized to outlast the hold:
every lease renewal is an UPDATE_RESET_COUNT that coasts the motor until its SETOUTPUTSTATE
lands, and when the two do not travel in one Bluetooth packet (a heartbeat riding on the
first, or a host or brick thread late by a millisecond) the motor coasts for a message time or
more. Renewed at 30 Hz that cost the dry run's left wheels 1 to 7 % of their speed, varying with
load; renewed only at segment starts, inside the unmeasured settling time, it costs nothing. A
robot whose host falls silent still stops by itself, `lease_s` after its last command.

Before each power level the robots turn back to their starting headings (timed turns checked
by the camera, bounded), then their excursion (their footprint along their heading for the
distance that level can cover) is checked against the arena and against each other; the sweep
stops when it does not fit, when a robot is lost by the camera, or when the camera stops. A
segment during which a robot's link had trouble (or did not write the command) is not used for
that robot. Motors are stopped on every way out of `run_sweep`; the rigs close every link in
`finally`.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nxtform.calibrate.motor_fit import FitError, RobotPoints, segment_motion
from nxtform.config import ArenaConfig, FleetConfig, RobotConfig
from nxtform.drive.diffdrive import DriveBase, MotorCalibration
from nxtform.drive.lease import LeaseModel
from nxtform.drive.nxt_link import Connector, LinkSet, NxtLink, default_connector
from nxtform.geometry import Array, wrap
from nxtform.nominal import NOMINAL_MOTOR
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.camera import Frame, FrameSource
from nxtform.vision.tracker import Tracker, TrackResult

STRAIGHT, TURN = "straight", "turn"
# An upper bound of wheel speed per power unit (deg/s; nominal 11 above a deadband of 8, plus
# spread), used only to size the room each robot needs: it overestimates on purpose.
ROOM_DPS_PER_POWER = NOMINAL_MOTOR.room_dps_per_power
MARGIN_M = 0.05  # free space kept between footprints and to the arena's edge
LOST_S = 1.0  # a robot unseen this long stops the sweep: nobody is watching it
# Turning back to the start headings between levels: gentle timed turns, then a look.
ALIGN_POWER = 16
ALIGN_TOL_RAD = math.radians(5.0)
ALIGN_TRIES = 3
ALIGN_MAX_TURN_S = 1.0
ALIGN_SETTLE_S = 0.3
LEASE_MARGIN_S = 0.3  # a segment's lease outlasts its hold by this (latency, a late next one)
# The lease's speed model: no deadband and the room's gain, so that no plausible motor reaches
# the end of its lease before `lease_s` (a faster one would coast during the hold).
SWEEP_LEASE = LeaseModel(dps_per_power=ROOM_DPS_PER_POWER, deadband_power=0.0)
# A heartbeat reply later than this marks a link down. NxtLink's 0.4 s was exceeded by the dry
# run's mock bricks on an overloaded 2-core machine; a robot is safe meanwhile (its
# lease), and a segment whose link had trouble is not used.
REPLY_TIMEOUT_S = 1.0


class CalibrationError(RuntimeError):
    """The sweep could not run or finish (links, camera, room); the message says which robot."""


@dataclass(frozen=True)
class SegmentSpec:
    """One held command: its kind, the powers of both wheels and the level it belongs to."""

    kind: str
    left: int
    right: int
    level: int


@dataclass(frozen=True)
class SweepPlan:
    """Power levels (ascending, 1..100) and how long each segment holds and settles."""

    powers: tuple[int, ...] = (6, 10, 13, 17, 24, 35, 50, 70)
    hold_s: float = 1.0
    settle_s: float = 0.4

    def __post_init__(self) -> None:
        if not self.powers or any(not 1 <= int(p) <= 100 for p in self.powers):
            raise ValueError(f"powers: expected whole numbers 1..100, got {list(self.powers)}")
        if len(set(self.powers)) != len(self.powers):
            raise ValueError(f"powers: expected distinct levels, got {list(self.powers)}")
        if not (self.settle_s > 0.0 and self.hold_s - self.settle_s >= 0.3):
            raise ValueError(
                f"hold {self.hold_s:g} s and settle {self.settle_s:g} s: expected settle > 0 and "
                "at least 0.3 s of hold left to measure")
        object.__setattr__(self, "powers", tuple(sorted(int(p) for p in self.powers)))

    def segments(self) -> list[SegmentSpec]:
        """Four segments per level: ahead, back, turn one way, turn back."""
        out = []
        for p in self.powers:
            out += [SegmentSpec(STRAIGHT, p, p, p), SegmentSpec(STRAIGHT, -p, -p, p),
                    SegmentSpec(TURN, -p, p, p), SegmentSpec(TURN, p, -p, p)]
        return out

    @property
    def duration_s(self) -> float:
        return len(self.segments()) * self.hold_s

    @property
    def lease_s(self) -> float:
        """How long one segment's command keeps a motor running without the next one."""
        return self.hold_s + LEASE_MARGIN_S

    def travel_m(self, power: int, wheel_radius_m: float) -> float:
        """An upper bound of how far one straight segment at `power` can carry a robot, its
        lease included (the host falling silent mid-segment)."""
        return math.radians(ROOM_DPS_PER_POWER * abs(power)) * wheel_radius_m * self.lease_s

    def back_m(self, power: int, wheel_radius_m: float) -> float:
        """How far behind its start a robot may end up: the part of a lease beyond the hold,
        should the host fall silent while it drives back."""
        return self.travel_m(power, wheel_radius_m) * LEASE_MARGIN_S / self.lease_s

    def link(self, robot: RobotConfig, connect: Connector,
             clock_ns: Callable[[], int] = time.monotonic_ns) -> NxtLink:
        """A link for the sweep: its lease outlasts one segment (see the module's docstring);
        `clock_ns` is the rig's clock, the one its camera stamps frames with."""
        return NxtLink(robot, connect=connect, lease_s=self.lease_s, lease_model=SWEEP_LEASE,
                       reply_timeout_s=REPLY_TIMEOUT_S, keep_log=64, clock_ns=clock_ns)


# ---------------------------------------------------------------------------------------- room


def _point_segment(p: Array, a: Array, b: Array) -> float:
    ab = b - a
    den = float(ab @ ab)
    u = 0.0 if den == 0 else float(np.clip((p - a) @ ab / den, 0.0, 1.0))
    return float(np.linalg.norm(p - (a + u * ab)))


def segment_distance(a0: Array, a1: Array, b0: Array, b1: Array) -> float:
    """Shortest distance between the 2-D segments a0-a1 and b0-b1 (0 when they cross)."""
    def orient(p: Array, q: Array, r: Array) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    d1, d2 = orient(a0, a1, b0), orient(a0, a1, b1)
    d3, d4 = orient(b0, b1, a0), orient(b0, b1, a1)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return min(_point_segment(a0, b0, b1), _point_segment(a1, b0, b1),
               _point_segment(b0, a0, a1), _point_segment(b1, a0, a1))


def room_problems(poses: Array, fleet: FleetConfig, arena: ArenaConfig, plan: SweepPlan,
                  power: int) -> list[str]:
    """Why robots at `poses` cannot run the level `power` (empty when they can).

    Each robot sweeps its footprint from `back_m` behind where it is to `travel_m` ahead; that
    strip must stay in the arena and clear of every other robot's strip by `MARGIN_M`.
    """
    problems = []
    ends = []
    for r, pose in zip(fleet.robots, poses, strict=True):
        d = plan.travel_m(power, r.wheel_radius_m)
        ahead = np.array([math.cos(pose[2]), math.sin(pose[2])])
        here = np.asarray(pose[:2], dtype=float)
        a, b = here - plan.back_m(power, r.wheel_radius_m) * ahead, here + d * ahead
        ends.append((a, b))
        keep = r.radius_m + MARGIN_M
        for x, y in (a, b):
            if not (arena.x_min + keep <= x <= arena.x_max - keep
                    and arena.y_min + keep <= y <= arena.y_max - keep):
                problems.append(
                    f"robot {r.name} at ({here[0]:.2f}, {here[1]:.2f}) needs {d:.2f} m free "
                    f"ahead inside the arena for power {power}")
                break
    robots = fleet.robots
    for i in range(len(robots)):
        for j in range(i + 1, len(robots)):
            gap = segment_distance(*ends[i], *ends[j]) - robots[i].radius_m - robots[j].radius_m
            if gap < MARGIN_M:
                where = " and ".join(
                    f"{robots[k].name} at ({poses[k][0]:.2f}, {poses[k][1]:.2f}) heading "
                    f"{math.degrees(poses[k][2]):.0f} deg" for k in (i, j))
                problems.append(
                    f"robots {where} would come within {max(gap, 0.0):.2f} m of each other at "
                    f"power {power} (need {MARGIN_M:g} m)")
    return problems


# ---------------------------------------------------------------------------------------- sweep


@dataclass
class SegmentRecord:
    """When one segment's command was issued, when each link wrote it (`t_sent`, NaN if it did
    not), when the segment ended, and which robots it is good for (link up when it was issued
    and when it ended, no link error meanwhile, the command written)."""

    spec: SegmentSpec
    t_first: float
    t_end: float
    healthy: Array
    t_sent: Array = field(default_factory=lambda: np.zeros(0))


@dataclass
class SweepData:
    """Every frame's tracked poses and the segments commanded meanwhile."""

    names: list[str]
    plan: SweepPlan
    t: list[float] = field(default_factory=list)
    poses: list[Array] = field(default_factory=list)  # (N, 3) per frame
    seen: list[Array] = field(default_factory=list)  # (N,) per frame
    segments: list[SegmentRecord] = field(default_factory=list)


def _read(source: FrameSource, timeout_s: float) -> Frame:
    """The next frame, or CalibrationError when the camera stays silent."""
    frame = source.read(timeout_s)
    if frame is None:
        raise CalibrationError(f"no frame from the camera within {timeout_s:g} s")
    return frame


def _track(tracker: Tracker, frame: Frame) -> TrackResult:
    """The tracker's update; a frame it cannot use (wrong size) is a CalibrationError."""
    try:
        return tracker.update(frame.image, frame.t_capture)
    except ValueError as exc:
        raise CalibrationError(f"camera: {exc}") from None


def wait_ready(links: LinkSet, source: FrameSource, tracker: Tracker, *,
               timeout_s: float = 15.0, frame_timeout_s: float = 1.0,
               clock: Callable[[], float] = time.monotonic,
               locate: Callable[[str], str] | None = None) -> Array:
    """Wait until every link is up and the camera sees every robot (five frames in a row);
    returns their poses. Otherwise a CalibrationError names each robot not seen, its marker,
    where the camera last saw it, and (`locate`: a dry run's world knows) where it stands."""
    t_end = clock() + timeout_s
    streak = 0
    res = None
    while clock() < t_end:
        frame = _read(source, frame_timeout_s)
        res = _track(tracker, frame)
        streak = streak + 1 if bool(np.all(res.seen)) else 0
        if streak >= 5 and bool(np.all(links.up_mask())):
            return res.poses.copy()
    why = []
    if not all(link.up for link in links):
        why.append("no link to " + ", ".join(
            f"{link.name} ({link.last_error or link.state})" for link in links if not link.up))
    if res is not None and not bool(np.all(res.seen)):
        why.append("camera does not see " + "; ".join(
            _unseen(robot, res, i, locate) for i, robot in enumerate(tracker.fleet.robots)
            if not res.seen[i]))
    raise CalibrationError(f"not ready after {timeout_s:g} s: " + "; ".join(why or ["?"]))


def _unseen(robot: RobotConfig, res: TrackResult, i: int,
            locate: Callable[[str], str] | None) -> str:
    """One robot the camera does not see: its marker, where it was last seen, where it is."""
    parts = [f"marker {robot.marker_id}, {100 * robot.marker_size_m:g} cm"]
    if math.isfinite(float(res.age_s[i])):
        x, y, th = res.poses[i]
        parts.append(f"last seen {res.age_s[i]:.1f} s ago at ({x:.2f}, {y:.2f}) m, heading "
                     f"{math.degrees(th):.0f} deg")
    else:
        parts.append("never seen")
    if locate is not None:
        parts.append(locate(robot.name))
    return f"{robot.name} ({', '.join(parts)})"


def run_sweep(links: LinkSet, source: FrameSource, tracker: Tracker, plan: SweepPlan,
              arena: ArenaConfig, *, ready_timeout_s: float = 15.0, frame_timeout_s: float = 1.0,
              progress: Callable[[str], None] | None = None,
              clock: Callable[[], float] = time.monotonic,
              locate: Callable[[str], str] | None = None) -> SweepData:
    """Drive the plan on every robot at once, one command per segment, the camera read every
    frame; motors stopped on every way out (the caller still closes the links). The links must
    come from `plan.link` (a lease that outlasts a segment).

    Before each level the robots turn back to the headings they started with (late commands
    make the turns of a level unequal, and the heading would wander), then the room is checked.
    """
    fleet = tracker.fleet
    n = len(fleet.robots)
    data = SweepData(fleet.names(), plan)
    specs = plan.segments()
    try:
        poses = wait_ready(links, source, tracker, timeout_s=ready_timeout_s,
                           frame_timeout_s=frame_timeout_s, clock=clock, locate=locate)
        headings = poses[:, 2].copy()
        errors_start = [link.errors for link in links]
        for k, spec in enumerate(specs):
            if k % 4 == 0:
                poses = _realign(links, source, tracker, headings, poses, frame_timeout_s,
                                 clock)
                problems = room_problems(poses, fleet, arena, plan, spec.level)
                if problems:
                    raise CalibrationError("; ".join(problems))
                if progress is not None:
                    progress(f"power {spec.level:3d}: segments {k + 1}-{k + 4} of {len(specs)}")
            errors0 = np.array([link.errors for link in links], dtype=float)
            now = clock()
            rec = SegmentRecord(spec, now, now + plan.hold_s, links.up_mask().copy())
            data.segments.append(rec)
            links.command(np.tile([spec.left, spec.right], (n, 1)))
            while clock() < rec.t_end:
                frame = _read(source, frame_timeout_s)
                res = _watch(tracker, frame)
                data.t.append(frame.t_capture)
                data.poses.append(res.poses.copy())
                data.seen.append(res.seen.copy())
                poses = np.where(res.seen[:, None], res.poses, poses)
            _close_segment(rec, links, errors0, clock())
        for i, (link, e0) in enumerate(zip(links, errors_start, strict=True)):
            spoilt = sum(1 for rec in data.segments if not rec.healthy[i])
            if (link.errors != e0 or spoilt) and progress is not None:
                # The segments it spoilt are not used; the fit says if too few are left.
                progress(f"link {link.name}: {link.errors - e0} error(s) "
                         f"({link.last_error}), {spoilt} segment(s) not used")
    finally:
        links.stop_all()
    return data


def _watch(tracker: Tracker, frame: Frame) -> TrackResult:
    """Track a frame; a robot unseen for `LOST_S` stops the sweep."""
    res = _track(tracker, frame)
    lost = [name for name, age in zip(tracker.fleet.names(), res.age_s, strict=True)
            if age > LOST_S]
    if lost:
        raise CalibrationError(f"the camera lost {', '.join(lost)} for over {LOST_S:g} s")
    return res


def _realign(links: LinkSet, source: FrameSource, tracker: Tracker, headings: Array,
             poses: Array, frame_timeout_s: float, clock: Callable[[], float]) -> Array:
    """Turn each robot in place back toward its heading in `headings`; returns the latest poses.

    Timed turns rather than a tight loop on the camera (whose poses come late under load): each
    try turns every robot off by more than `ALIGN_TOL_RAD` for the time the nominal motor would
    take at `ALIGN_POWER`, stops it, lets it settle and measures again; `ALIGN_TRIES` tries.
    """
    fleet = tracker.fleet
    n = len(headings)
    r = np.array([rb.wheel_radius_m for rb in fleet.robots])
    track = np.array([rb.track_m for rb in fleet.robots])
    nominal = MotorCalibration.nominal(n)
    wheel = nominal.wheel_speeds(np.full((n, 2), float(ALIGN_POWER)))[:, 0]  # rad/s
    rate = 2 * r * wheel / track  # turn rate of the nominal robot, rad/s
    for _ in range(ALIGN_TRIES):
        err = wrap(headings - poses[:, 2])
        turning = np.abs(err) > ALIGN_TOL_RAD
        if not turning.any():
            break
        sign = np.where(turning, np.sign(err), 0.0)
        duration = np.abs(err) / rate
        t_go = clock()
        while turning.any() and clock() - t_go < ALIGN_MAX_TURN_S:
            turning &= clock() - t_go < duration
            links.command(np.column_stack([-ALIGN_POWER * sign * turning,
                                           ALIGN_POWER * sign * turning]))
            res = _watch(tracker, _read(source, frame_timeout_s))
            poses = np.where(res.seen[:, None], res.poses, poses)
        links.command(np.zeros((n, 2)))
        t_rest = clock()
        while clock() - t_rest < ALIGN_SETTLE_S:
            res = _watch(tracker, _read(source, frame_timeout_s))
            poses = np.where(res.seen[:, None], res.poses, poses)
    return poses


def _close_segment(rec: SegmentRecord, links: LinkSet, errors0: Array, now: float) -> None:
    """End a segment: its health, and when each link actually wrote its command (a link thread
    late under load would otherwise put the change of power inside the measuring window)."""
    errors = np.array([link.errors for link in links], dtype=float)
    rec.t_end = now
    rec.t_sent = np.full(len(links), np.nan)
    want = (rec.spec.left, rec.spec.right)
    for i, link in enumerate(links):
        sent = [ts for ti, ts, left, right in list(link.sent_log)
                if rec.t_first <= ti < rec.t_end and (left, right) == want]
        if sent:
            rec.t_sent[i] = min(sent)
    rec.healthy &= links.up_mask() & (errors == errors0) & np.isfinite(rec.t_sent)


def measure(data: SweepData, fleet: FleetConfig, *, min_seen_fraction: float = 0.6
            ) -> list[RobotPoints]:
    """Each robot's wheel speeds per segment, from the poses in its measuring window.

    The window starts `settle_s` after the robot's link wrote the segment's command. A segment
    counts for a robot when its link stayed healthy and the camera saw it in at least
    `min_seen_fraction` of the window's frames (and 5 frames).
    """
    t = np.asarray(data.t, dtype=float)
    poses = np.asarray(data.poses, dtype=float).reshape(len(t), len(fleet.robots), 3)
    seen = np.asarray(data.seen, dtype=bool).reshape(len(t), len(fleet.robots))
    out = [RobotPoints(r.name) for r in fleet.robots]
    for rec in data.segments:
        for i, r in enumerate(fleet.robots):
            if not rec.healthy[i]:
                continue
            window = (t >= rec.t_sent[i] + data.plan.settle_s) & (t < rec.t_end)
            frames = int(window.sum())
            use = window & seen[:, i]
            if use.sum() < max(5, min_seen_fraction * frames):
                continue
            try:
                motion = segment_motion(t[use], poses[use, i])
            except FitError:
                continue
            out[i].add(rec.spec.kind, rec.spec.left, rec.spec.right, motion,
                       DriveBase(r.wheel_radius_m, r.track_m))
    return out


# ---------------------------------------------------------------------------------------- rigs


@dataclass
class Rig:
    """What a sweep runs on: the links, the frame source, the tracker, and the clock its frames
    are stamped on; in a dry run, `ask` sends a request to the world's control socket (where a
    robot stands, which motor parameters the world drew)."""

    links: LinkSet
    source: FrameSource
    tracker: Tracker
    clock: Callable[[], float] = time.monotonic
    ask: Callable[[dict[str, Any]], dict[str, Any]] | None = None


@contextlib.contextmanager
def hardware_rig(fleet: FleetConfig, calib: CameraCalibration, plan: SweepPlan,
                 camera_index: int, fps: float = 30.0) -> Iterator[Rig]:
    """The lab: the camera device and each robot's brick as the fleet file names it (a brick
    address that cannot be opened is a ConfigError before anything starts)."""
    from nxtform.vision.camera import DeviceSettings, DeviceSource

    links = LinkSet(plan.link(r, default_connector(r)) for r in fleet.robots)
    width, height = calib.image_size
    try:
        source = DeviceSource(DeviceSettings(index=camera_index, width=width, height=height,
                                             fps=fps))
    except BaseException:
        links.close_all(0.2)  # never started: this only releases their pipes
        raise
    try:
        yield Rig(links.start(), source, Tracker(fleet, calib))
    finally:
        links.close_all()
        source.close()
