"""One flight: the tick that turns a pose reading into motor powers for every robot.

    poses (at capture time) -> predicted to when the command acts -> slot references ->
    controller (v, w) -> saturation keeping curvature -> wheel speeds -> power -> sink

The pose source and the command sink are the only parts that differ between a dry run and
hardware. Robots without a valid pose are commanded to stop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from nxtform.control.predict import CommandPredictor
from nxtform.control.tracking import Controller
from nxtform.drive.diffdrive import DriveBases, MotorCalibration, commanded_powers
from nxtform.geometry import Array
from nxtform.nominal import V_MAX_M_S
from nxtform.reading import PoseReading
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.report import RunRecorder, closest_approach_after
from nxtform.runtime.supervisor import Supervisor, flown_summary, transition_summary
from nxtform.runtime.telemetry import TelemetryWriter
from nxtform.scenario.mission import MissionEvent

if TYPE_CHECKING:
    from nxtform.runtime.mcap_log import McapRunLog


class PoseSource(Protocol):
    """The tracker's poses, or (`--sim direct`) the world's true poses with noise and delay."""

    def read(self, t: float) -> PoseReading: ...


class CommandSink(Protocol):
    def send(self, powers: Array, t: float) -> None: ...

    def up_mask(self) -> Array: ...

    def stop_all(self) -> None: ...


@dataclass
class FlightParts:
    supervisor: Supervisor
    controller: Controller
    bases: DriveBases
    motors: MotorCalibration
    source: PoseSource
    sink: CommandSink
    # Time from handing a command to the sink to it acting on the motors.
    link_latency_s: float = 0.0
    # Ground truth for the metrics, when there is one (dry runs): t -> poses (N, 3).
    truth: Callable[[float], Array] | None = None
    v_max: float | None = V_MAX_M_S
    # `fly --max-speed`: no wheel faster than this over the floor (m/s), for a first flight at
    # reduced speed; None leaves each wheel its motor's full power. The saturation step keeps
    # it (with the curvature), so the robot's own speed is held to it too.
    wheel_speed_cap_m_s: float | None = None
    # Obstacles and the safety filter; None flies the bare law.
    avoidance: AvoidanceStage | None = None
    # The mission's timeline; `on_world_event` acts out lose/restore/add_obstacle in a dry run.
    events: tuple[MissionEvent, ...] = ()
    on_world_event: Callable[[MissionEvent], None] | None = None
    # Also restart the law's internal state (integral action) for a robot given another slot,
    # not only for one out of the formation. Off by default: the bias it has learnt belongs to
    # the robot's motors, and keeping it settles switches faster (docs/control.md §3.1).
    reset_law_on_slot_change: bool = False


def capped_power(motors: MotorCalibration, wheel_max_rad_s: Array) -> Array:
    """`(N, 2)` the highest whole power whose wheel speed (by the calibration) is within each
    robot's `wheel_max_rad_s`: the powers are rounded to the nearest, which may be above."""
    top = motors.deadband_power + np.rad2deg(wheel_max_rad_s)[:, None] / motors.gain_dps_per_power
    return np.minimum(np.floor(top), motors.max_power).astype(np.int64)


def robot_times(names: list[str], sup: Supervisor, held_s: Array) -> dict[str, object]:
    """Each robot's time kept off its slot, for summary.json: its reference pinned by the
    arena, stuck (the deadlock rule's window for each stall it found), its command cut by the
    safety filter (s)."""
    def by_name(values: Array) -> dict[str, float]:
        return {n: round(float(v), 2) for n, v in zip(names, values, strict=True)}

    dw = sup.deadlock
    out: dict[str, object] = {"time_held_by_filter_s": by_name(held_s)}
    if dw is not None:
        out["time_pinned_s"] = by_name(dw.pinned_s)
        out["time_stuck_s"] = by_name(dw.stalls * dw.params.window_s)
    return out


class Flight:
    """Holds the parts and runs one tick at a time; `t0` is mission time zero."""

    def __init__(
        self,
        parts: FlightParts,
        names: list[str],
        t0: float,
        telemetry: TelemetryWriter | None = None,
        recorder: RunRecorder | None = None,
        mcap: McapRunLog | None = None,
    ) -> None:
        self.p = parts
        self.mcap = mcap  # run.mcap: gets the same row as the telemetry, at the same instant
        self.names = names
        self.n = len(names)
        self.t0 = t0
        self.telemetry = telemetry
        self.recorder = recorder
        self.predictor = CommandPredictor(self.n)
        self.wheel_max = parts.motors.max_wheel_speed_rad_s()
        self.power_cap: Array | None = None
        if parts.wheel_speed_cap_m_s is not None:
            cap = parts.wheel_speed_cap_m_s / parts.bases.wheel_radius_m  # (N,) rad/s
            self.wheel_max = np.minimum(self.wheel_max, cap)
            self.power_cap = capped_power(parts.motors, cap)
        self.last_error: Array = np.zeros(self.n)
        self.last_seen: Array | None = None  # each robot's last measured pose (telemetry)
        # What the tick flies on: each robot's pose at the reading's capture time, measured,
        # or for one not seen, carried on from its last sighting under the commands since
        # (`_estimate`); and the capture time each row stands at.
        self.estimate: Array | None = None
        self.estimate_at: Array | None = None
        self.limited_ticks = 0
        # per robot: the time the safety filter cut its command (a neighbour or a post held it)
        self.held_by_filter_s = np.zeros(self.n)
        self._next_event = 0
        # For the controller's internal state (integral action): the last tick's time, slot
        # offsets, and which robots' commands were cut after the law (saturation, avoidance).
        self._t_last: float | None = None
        self._offsets: Array | None = None
        self._cut: Array = np.zeros(self.n, dtype=bool)

    def wake_writers(self) -> None:
        """The loop's `meanwhile`: the telemetry and run.mcap writers take this tick's rows
        while the loop waits, not while it ticks (`runtime.handoff`)."""
        if self.telemetry is not None:
            self.telemetry.wake()
        if self.mcap is not None:
            self.mcap.wake()

    def _run_events(self, t_rel: float) -> None:
        p = self.p
        while self._next_event < len(p.events) and p.events[self._next_event].at_s <= t_rel:
            ev = p.events[self._next_event]
            self._next_event += 1
            if ev.kind == "switch":
                p.supervisor.switch(ev.target)
            if ev.kind == "add_obstacle" and ev.obstacle is not None:
                o = ev.obstacle
                p.supervisor.add_obstacle(o.x, o.y, o.radius)  # its look-ahead, its stalls
                if p.avoidance is not None:
                    p.avoidance.add_obstacle(o.x, o.y, o.radius)
            if ev.kind != "switch" and p.on_world_event is not None:
                p.on_world_event(ev)

    def behaviour_summary(self, events_at: list[float]) -> dict[str, object]:
        """The behaviours' figures for summary.json: formation switches and recoveries (how
        long the team took to settle), how close it got back to its slots after the last
        mission event, and how often the safety filter had to cut in."""
        last = max(events_at, default=0.0)
        sup = self.p.supervisor
        out: dict[str, object] = dict(transition_summary(sup.transitions))
        t_end = self.recorder.t[-1] if self.recorder is not None and self.recorder.t else 0.0
        out["formations_flown"] = flown_summary(sup.flown, t_end)
        out.update(robot_times(self.names, sup, self.held_by_filter_s))
        out["last_event_s"] = last
        out["closest_to_slots_after_last_event_m"] = (
            closest_approach_after(self.recorder, last) if self.recorder is not None else None)
        out["safety_limited_ticks"] = self.limited_ticks
        return out

    def tick(self, t: float) -> bool:
        p = self.p
        self._run_events(t - self.t0)
        reading = p.source.read(t)
        if self.last_seen is None:
            self.last_seen = reading.poses.copy()
        if reading.valid.all():  # the usual tick: a copy, not two masked indexings
            self.last_seen[:] = reading.poses
        else:
            self.last_seen[reading.valid] = reading.poses[reading.valid]
        measured = self._estimate(reading)
        # A robot counts as present when it is seen and its brick can be reached.
        usable = reading.valid & p.sink.up_mask()
        p.supervisor.update(t - self.t0, measured, usable)
        t_act = t + p.link_latency_s
        poses = self.predictor.predict(measured, reading.t_capture, t_act)
        refs = p.supervisor.tick_references(t_act - self.t0)
        active = usable & p.supervisor.active
        # The law's state restarts for a robot out of the formation (and, if asked, for one
        # given another slot), and holds (dt 0) for one not flown now or whose command was cut
        # after the law on the last tick (saturation, avoidance, the safety filter).
        renew = ~p.supervisor.active
        if p.reset_law_on_slot_change:
            if self._offsets is not None:
                renew = renew | np.any(p.supervisor.offsets != self._offsets, axis=1)
            self._offsets = p.supervisor.offsets.copy()
        p.controller.reset(renew)
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        out = p.controller.compute(poses, refs, dt=np.where(active & ~self._cut, dt, 0.0))
        v, w = out.v, out.w
        if p.avoidance is not None:
            v, w = p.avoidance.steer(poses, out, active)
            for detail in p.avoidance.take_events():  # its breaker's flips, its escapes
                p.supervisor.log_resolution(t - self.t0, detail)
        v, w, scale = p.bases.saturate(v, w, self.wheel_max, p.v_max)
        if p.avoidance is not None:
            v, w, limited = p.avoidance.guard(poses, v, w, active,
                                              p.supervisor.priority)
            self.limited_ticks += int(limited.any())
            self.held_by_filter_s += dt * (np.asarray(limited, dtype=bool) & active)
        # Cut: moved by more than 1e-6 from the law's command, or not a number (np.isclose's
        # verdict for finite values, at a twentieth of its cost: it was 50 us of a 4-robot tick).
        self._cut = ~((np.abs(v - out.v) <= 1e-6) & (np.abs(w - out.w) <= 1e-6))
        v = np.where(active, v, 0.0)
        w = np.where(active, w, 0.0)
        # What the robots will really do is what the power gives, not what was asked.
        powers, v_eff, w_eff = commanded_powers(p.bases, p.motors, v, w, self.power_cap)
        p.sink.send(powers, t)
        self.predictor.record(t_act, v_eff, w_eff)
        self._log(t, reading, out, v, w, powers, scale, active)
        return True

    def _estimate(self, reading: PoseReading) -> Array:
        """Every robot at the reading's capture time: a robot measured (or coasted by the
        tracker) as the reading has it; one not, carried on from the capture time it stands at
        to this one under the commands recorded since (the predictor's), and kept there. A lost
        robot is then avoided where it went (its last commands, the camera's delay), not where
        it was last seen, which was up to 5 cm behind at 0.35 m/s."""
        valid, t_cap = reading.valid, reading.t_capture
        if self.estimate is None or self.estimate_at is None:
            self.estimate = reading.poses.copy()
            self.estimate_at = np.full(self.n, t_cap)
            return self.estimate
        est, at = self.estimate, self.estimate_at
        if valid.all():  # the usual tick: every robot seen, nobody behind
            est[:] = reading.poses
            at[:] = t_cap
            return est
        est[valid] = reading.poses[valid]
        at[valid] = t_cap
        behind = at < t_cap
        if behind.any():  # rare: robots not seen, grouped by the capture they stand at
            for t_from in np.unique(at[behind]):
                rows = behind & (at == t_from)
                est[rows] = self.predictor.predict(est, float(t_from), t_cap)[rows]
            at[behind] = t_cap
        return est

    def _log(self, t, reading, out, v, w, powers, scale, active) -> None:
        truth = self.p.truth(t) if self.p.truth is not None else None
        metric_poses = truth if truth is not None else self.last_seen
        sup = self.p.supervisor
        # the path's state and the slots as the supervisor kept them for this tick
        tgt = sup.target(t - self.t0)
        slot_now = sup.slots(t - self.t0)
        err = np.hypot(metric_poses[:, 0] - slot_now[:, 0], metric_poses[:, 1] - slot_now[:, 1])
        self.last_error = err
        if self.recorder is not None:
            self.recorder.add(
                t - self.t0, metric_poses, slot_now, (tgt.x, tgt.y), sup.active,
                scale, t - reading.t_capture, holding=sup.holding,
            )
        if self.telemetry is not None or self.mcap is not None:
            nan = np.full(self.n, math.nan)
            tp = truth if truth is not None else np.column_stack([nan, nan, nan])
            cols = {
                "active": active, "x": reading.poses[:, 0], "y": reading.poses[:, 1],
                "theta": reading.poses[:, 2], "x_true": tp[:, 0], "y_true": tp[:, 1],
                "theta_true": tp[:, 2], "slot_x": slot_now[:, 0], "slot_y": slot_now[:, 1],
                "slot_theta": slot_now[:, 2], "v_cmd": v, "w_cmd": w,
                "power_l": powers[:, 0], "power_r": powers[:, 1], "e_slot": err,
                "e_l": out.e_l, "e_theta": out.e_theta, "e_y": out.e_y, "saturation": scale,
            }
            if self.telemetry is not None:
                self.telemetry.write(t - self.t0, cols)
            if self.mcap is not None:
                self.mcap.tick(t, {**cols, "valid": reading.valid}, (tgt.x, tgt.y, tgt.theta),
                               sup.transitions)
