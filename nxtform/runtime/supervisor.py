"""The supervisor: turns the mission into slot references each tick, and keeps the team whole.

It decides who is in the formation (a robot unseen for `lost_after_s` is dropped and the rest
re-form with one slot fewer; one seen again for `rejoin_after_s` is taken back), which shape
is in force and at what spacing (the free-space look-ahead, `nxtform.control.freespace` and
`nxtform.control.choice`: the first of the allowed formations, in order of preference, whose
slots fit the stretch of path ahead, scaled down to a floor before the next is tried; the
operator's `switch` puts a formation first), and which robot takes which slot (an optimal
assignment on squared travel, made again at every change). Each change is a transition whose
completion time (every robot within `settle_tol_m` of its slot) the summary reports; a switch
of formation or of spacing is one, its detail naming the reason.

It also watches for deadlocks (`nxtform.control.deadlock`, docs/control.md "Deadlock"): a
flown robot that has not got `progress_m` closer to its reference for `window_s` is stalled,
and is resolved, in this order, by giving way to a stalled neighbour ahead of it in the
passing order, by rejoining its own route where it can reach it in a straight line, and after
`replan_after` stalls by a re-plan of the slot assignment. Each is a transition of kind
"deadlock" (the summary's `deadlocks`, run.mcap's /events).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.assignment import assign_slots
from nxtform.control.avoidance import ORBIT_MARGIN_M, PAIR_MARGIN_M, Obstacles
from nxtform.control.choice import CandidateSet, FormationChooser, candidate_set
from nxtform.control.deadlock import (
    DeadlockParams,
    blockers,
    passing_order,
    pinned,
    rejoin_lag,
    stalled,
    yielders,
)
from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.freespace import Candidate, FreeSpace, FreeSpaceParams, target_samples
from nxtform.control.reference import ReferencePath, TargetState, WaypointPath
from nxtform.control.route import WallRoutes
from nxtform.geometry import Array


@dataclass
class Transition:
    """A change of shape or roster: when it was decided and when the team had settled."""

    kind: str  # "switch", "recovery" (after a robot was lost), "rejoin" or "deadlock"
    t_start: float
    detail: str
    t_done: float | None = None

    @property
    def duration(self) -> float | None:
        return None if self.t_done is None else self.t_done - self.t_start


class DeadlockWatch:
    """The deadlock rule's state per robot (best distance to the reference since the last
    progress, and when; how far its reference is held back along its route, and since when;
    stalls since it last settled) and the static map the rule and the rejoin look at."""

    def __init__(self, n: int, arena: ArenaConfig | None, robot_radius: float,
                 params: DeadlockParams) -> None:
        self.params = params
        self.radius = robot_radius
        self.circles = arena.circles_array() if arena is not None else np.zeros((0, 3))
        # the arena's edges are walls, as for avoidance
        walls = arena.walls_and_edges_array() if arena is not None else np.zeros((0, 4))
        self.walls = walls
        self.static = Obstacles(self.circles, walls)
        self.best = np.full(n, np.inf)
        self.t_best = np.zeros(n)
        self.lag0 = np.zeros(n)
        self.t_lag = np.zeros(n)
        self.count = np.zeros(n, dtype=int)
        self.rate = np.full(n, params.catch_up)
        # Robots entering from behind whose reference waits (its lag held) until they reach it.
        self.waiting = np.zeros(n, dtype=bool)
        # Per robot, for the summary: time its reference was pinned by the arena (a wall, a
        # post or the edge within a robot's radius of it), and stalls found (each certifies
        # `window_s` without progress).
        self.pinned_s = np.zeros(n)
        self.stalls = np.zeros(n, dtype=int)
        self.t_watched: float | None = None  # the last tick the rule looked at

    def add_circle(self, x: float, y: float, r: float) -> None:
        """A post put down during the flight: in the map the rule and the rejoin look at."""
        self.circles = np.vstack([self.circles, [[x, y, r]]])
        self.static = Obstacles(self.circles, self.walls)

    def lag(self, t: float) -> Array:
        """Seconds each robot's reference is behind its slot on the route at time t: held
        back by a resolution, it catches up at `rate` (`catch_up` unless a re-join set it)
        times the path's own pace."""
        return np.maximum(self.lag0 - self.rate * (t - self.t_lag), 0.0)

    def hold_back(self, mask: Array, t: float, lag: Array, rate: Array | None = None) -> None:
        """Hold these robots' references `lag` seconds back along their routes from now,
        catching up at `rate` (default `catch_up`)."""
        self.lag0 = np.where(mask, lag, self.lag(t))
        self.t_lag = np.where(mask, t, self.t_lag)
        self.rate = np.where(mask, self.params.catch_up if rate is None else rate, self.rate)


class Supervisor:
    """Formation, roster and slot assignment over time; robot i's slot offset is offsets[i]."""

    def __init__(
        self,
        path: ReferencePath,
        formations: dict[str, FormationSpec],
        formation: str,
        n: int,
        arena: ArenaConfig | None = None,
        corridor_formation: str = "column",
        robot_radius: float = 0.09,
        lost_after_s: float = 0.5,
        rejoin_after_s: float = 1.0,
        settle_tol_m: float = 0.02,
        preference: Sequence[str] = (),
        freespace: FreeSpaceParams | None = None,
        deadlock: DeadlockParams | None = DeadlockParams(),  # noqa: B008 (frozen)
        route_speed_m_s: float = 0.2,
        rejoin_from_behind: bool = True,
        rejoin_speed_m_s: float = 0.28,
        route_gap_m: float | None = None,
    ) -> None:
        self.path = path
        self._t_end = path_end_s(path)
        self.formations = formations
        self.planned = formation
        self.current = formation
        self.scale = 1.0
        # The shape flown over each stretch of the flight: (from mission time, formation, scale).
        self.flown: list[tuple[float, str, float]] = [(0.0, formation, 1.0)]
        self.n = n
        self.arena = arena
        self.preference = allowed_order(formation, preference or (corridor_formation,))
        self.robot_radius = robot_radius
        self.lost_after_s = lost_after_s
        self.rejoin_after_s = rejoin_after_s
        self.settle_tol_m = settle_tol_m
        self.present = np.ones(n, dtype=bool)
        self.offsets = formations[formation].slots_for(n).copy()
        self.transitions: list[Transition] = []
        self._unseen_since = np.full(n, np.nan)
        self._seen_since = np.zeros(n)
        self._last_poses: Array | None = None
        self._t = 0.0
        self._speed = 0.0
        self._assigned_once = False
        self._space = (FreeSpace(arena, robot_radius, freespace) if arena is not None
                       else None)
        self._chooser = (FormationChooser(self._space, path) if self._space is not None
                         else None)
        self._cands: CandidateSet | None = None
        self._cands_key: tuple[int, tuple[str, ...]] | None = None
        self._next_look = -np.inf
        self._forced = False
        # A robot with a wall between it and its reference heads for the first corner of the
        # way round (`control.route`), at `route_speed_m_s`.
        # Posts closer to a wall than `route_gap_m` (default: a robot's width and both orbit
        # margins of the avoidance field; 0 turns it off) are part of the wall for routing.
        gap = 2.0 * (robot_radius + ORBIT_MARGIN_M) if route_gap_m is None else route_gap_m
        self._routes = (WallRoutes(arena.walls_array(), np.array(
            [arena.x_min, arena.y_min, arena.x_max, arena.y_max]), robot_radius,
            posts=arena.circles_array(), gap_m=gap)
            if arena is not None and len(arena.walls) else None)
        self.route_speed_m_s = route_speed_m_s
        # A robot taken back enters its slot from behind, along its track, at about the speed
        # its motors allow (`_enter_from_behind`, docs/control.md 5b); False: it heads
        # straight for its slot, through the team if that is the way.
        self.rejoin_from_behind = rejoin_from_behind
        self.rejoin_speed_m_s = rejoin_speed_m_s
        self.entry_m = 0.3
        self.routed = np.zeros(n, dtype=bool)  # robots heading for a corner at the last call
        self._rejoining = np.zeros(n, dtype=bool)  # taken back, the team not settled since
        # Sent to a new slot by a switch or a recovery, and not on it (within settle_tol_m)
        # since: re-forming, not holding (its error is the reshuffle, not the tracking).
        self._reforming = np.zeros(n, dtype=bool)
        self._pinned_now = np.zeros(n, dtype=bool)  # reference pinned by the arena this tick
        # The references the deadlock check computed on this update, for `tick_references`
        # (the loop asks for them again at the same time on the same tick): (t, refs), or
        # None when there are none or something they depend on has changed since.
        self._watched_refs: tuple[float, Array] | None = None
        # The path's state and the slots at the last time asked (`target`, `_slot_states`).
        self._target_kept: tuple[float, ReferencePath, TargetState] | None = None
        self._slots_kept: tuple[float, ReferencePath, bytes, Array] | None = None
        # None turns the deadlock rule off (comparisons).
        self.deadlock = (DeadlockWatch(n, arena, robot_radius, deadlock)
                         if deadlock is not None else None)

    @property
    def active(self) -> Array:
        """Robots in the formation now (present in the roster)."""
        return self.present

    def target(self, t: float) -> TargetState:
        """The path's state at mission time t. The last time's is kept: a tick asks for the
        same t several times (the deadlock check, the slots, the tick's record), and the
        path's state is a function of t alone."""
        kept = self._target_kept
        if kept is not None and kept[0] == t and kept[1] is self.path:
            return kept[2]
        state = self.path.state(t)
        self._target_kept = (t, self.path, state)
        return state

    def slots(self, t: float) -> Array:
        """Slot states `(N, 5)` at mission time t: where the formation puts each robot."""
        return self._slot_states(t).copy()

    def _slot_states(self, t: float) -> Array:
        """`slots(t)`, the last time's kept for the same path and offsets (the references,
        the settling check and the tick's record ask for it on the same tick): shared, so
        read only (`slots` and `references` hand out copies)."""
        key = self.offsets.tobytes()
        kept = self._slots_kept
        if kept is not None and kept[0] == t and kept[1] is self.path and kept[2] == key:
            return kept[3]
        out = slot_states(self.target(t), self.offsets)
        self._slots_kept = (t, self.path, key, out)
        return out

    def references(self, t: float) -> Array:
        """What each robot is asked to track `(N, 5)` at mission time t: its slot, or for a
        robot a deadlock resolution holds back, its slot's state that many seconds earlier
        (its own route), at (1 + catch_up) times the path's speed. Absent robots keep their
        last slot. A Python loop over held-back robots only (the path is sampled one time at
        a time); usually there are none."""
        refs = self._slot_states(t).copy()
        if self.deadlock is not None:
            lag = self.deadlock.lag(t)
            # Back along the route from where the path is: once it has stopped for good, from
            # its end (held back from a standing slot, a robot still drops back along its way).
            t_route = min(t, self._t_end)
            ended = t >= self._t_end
            for i in np.nonzero(lag > 0.0)[0]:
                refs[i] = slot_states(self.path.state(max(t_route - lag[i], 0.0)),
                                      self.offsets[i:i + 1])[0]
                if not self.deadlock.waiting[i]:  # a waiting entry point moves at the path's pace
                    # its time on the route runs at rate (ended) or 1 + rate times the clock's
                    refs[i, 3:5] *= self.deadlock.rate[i] + (0.0 if ended else 1.0)
        return self._round_walls(refs)

    def tick_references(self, t: float) -> Array:
        """`references(t)` for the loop, right after `update`: the deadlock check's own
        references when they were for this same t and nothing they depend on has changed
        since (no resolution, no entry point moved), else computed anew. Once only: the
        next call computes them. (Each computation places the slots and tests every robot's
        way against the walls; the loop used to ask for them twice a tick.)"""
        kept, self._watched_refs = self._watched_refs, None
        if kept is not None and kept[0] == t:
            return kept[1]
        return self.references(t)

    def _round_walls(self, refs: Array) -> Array:
        """A robot with a wall between it and its reference is given the first corner of the
        shortest way round instead (heading from the robot to it, at `route_speed_m_s`): the
        law would hold it at the wall's face. A loop over such robots only."""
        routes, poses = self._routes, self._last_poses
        if routes is None or poses is None:
            return refs
        xy = poses[:, :2]
        self.routed = self.present & routes.blocked(xy, refs[:, :2])
        for i in np.nonzero(self.routed)[0]:
            corner = routes.first_corner(xy[i], refs[i, :2])
            if corner is None:
                self.routed[i] = False
                continue
            heading = math.atan2(corner[1] - xy[i, 1], corner[0] - xy[i, 0])
            refs[i] = (corner[0], corner[1], heading, self.route_speed_m_s, 0.0)
        return refs

    @property
    def holding(self) -> Array:
        """Robots holding their slots `(N,)`, for the summary's formation RMS over them: in the
        formation, and not re-joining (taken back, the team not settled since), re-forming
        (sent to a new slot by a switch or a recovery, not on it since), pinned (the
        reference within a robot's radius of the arena) or routed round a wall. A state, not
        an error threshold: a robot holding its slot badly still counts."""
        return (self.present & ~self._rejoining & ~self._reforming & ~self._pinned_now
                & ~self.routed)

    @property
    def priority(self) -> Array | None:
        """The passing order `(N,)` for the safety filter (larger goes first): each robot's
        slot offset along the path less how far its reference is held back. In a column the
        robot ahead goes first; one held back by a resolution goes after those it let by."""
        dw = self.deadlock
        if dw is None:
            return None
        return passing_order(self.offsets[:, 0], dw.lag(self._t), self._speed)

    def log_resolution(self, t: float, detail: str) -> None:
        """A deadlock resolution made outside the supervisor (the avoidance stage's breaker
        and escape) joins its own in the run's log: summary.json's `deadlocks`, run.mcap's
        /events."""
        self.transitions.append(Transition("deadlock", t, detail))

    def add_obstacle(self, x: float, y: float, r: float) -> None:
        """A post put down during the flight (a mission's `add_obstacle`): the look-ahead and
        the deadlock rule see it from now, and the look-ahead looks again at the next update.
        (Before, only the avoidance field did: a formation was chosen, and stalls were judged,
        as if it were not there.)"""
        if self._space is not None:
            self._space.add_circle(x, y, r)
            self._next_look = -np.inf
        if self.deadlock is not None:
            self.deadlock.add_circle(x, y, r)

    def switch(self, formation: str) -> None:
        """The operator asks for another formation: it goes first in the order of preference
        and takes effect at the next update (at a smaller spacing if its own does not fit)."""
        if formation not in self.formations:
            raise KeyError(formation)
        self.planned = formation
        self.preference = allowed_order(formation, self.preference)
        self._forced = True

    def update(self, t: float, poses: Array, valid: Array) -> None:
        """Roster, shape and assignment for this tick, from the poses the loop has."""
        self._watched_refs = None
        self._last_poses = poses
        self._t = t
        changes: list[tuple[str, str]] = []
        lost, back = self._roster(t, valid)
        if lost.any():
            self.present &= ~lost
            changes.append(("recovery", "lost " + ",".join(map(str, np.nonzero(lost)[0]))))
        if back.any():
            self.present |= back
            self._rejoining |= back
            changes.append(("rejoin", "back " + ",".join(map(str, np.nonzero(back)[0]))))
        shape = self._choose(t, poses, roster_changed=bool(changes))
        if shape is not None:
            changes.append(("switch", shape))
            self.flown.append((t, self.current, self.scale))
        if changes or not self._assigned_once:
            self._assign(t, poses)
            if back.any() and self.rejoin_from_behind:
                self._enter_from_behind(t, poses, back)
            for kind, detail in changes:
                self.transitions.append(Transition(kind, t, detail))
            if any(kind in ("switch", "recovery") for kind, _ in changes):
                self._reforming |= self.present
        if self.deadlock is not None:
            self._watch(t, poses)
        self._check_settled(t, poses)

    def _roster(self, t: float, valid: Array) -> tuple[Array, Array]:
        """Since when each robot is unseen and seen; the robots lost and taken back now. On
        a tick with every robot seen and present (the usual one) the same states in 2 numpy
        calls instead of some 15."""
        if valid.all() and self.present.all():
            self._unseen_since = np.full(self.n, np.nan)
            self._seen_since = np.minimum(self._seen_since, t)
            none = np.zeros(self.n, dtype=bool)
            return none, none.copy()
        unseen = ~valid
        self._unseen_since = np.where(
            unseen, np.where(np.isnan(self._unseen_since), t, self._unseen_since), np.nan
        )
        self._seen_since = np.where(valid, np.minimum(self._seen_since, t), np.inf)
        lost = self.present & unseen & (t - self._unseen_since >= self.lost_after_s)
        back = ~self.present & valid & (t - self._seen_since >= self.rejoin_after_s)
        return lost, back

    def _watch(self, t: float, poses: Array) -> None:
        """The deadlock rule on this tick's poses; the resolutions for robots it finds."""
        dw = self.deadlock
        assert dw is not None
        target = self.target(t)
        self._speed = target.v
        refs = self.references(t)
        waiting = bool(dw.waiting.any())
        # kept for `tick_references` unless an entry point moves or a stall is resolved below
        self._watched_refs = None if waiting else (t, refs)
        err = np.hypot(poses[:, 0] - refs[:, 0], poses[:, 1] - refs[:, 1])
        if waiting:  # an entry point moves with the team until its robot is there
            dw.waiting &= self.present & (err >= self.entry_m)
            dw.t_lag = np.where(dw.waiting, t, dw.t_lag)
        held = pinned(dw.static, refs, self.robot_radius)
        self._pinned_now = self.present & held
        if dw.t_watched is not None:
            dw.pinned_s += (t - dw.t_watched) * (self.present & held)
        dw.t_watched = t
        watched = self.present & ~held
        # a routed robot is on its way, never at its reference (`stalled`'s `en_route`)
        stall, dw.best, dw.t_best = stalled(err, dw.best, dw.t_best, t, watched, dw.params,
                                            self.routed)
        dw.stalls += stall
        if stall.any():
            self._watched_refs = None  # the resolution holds references back
            dw.t_best = np.where(stall, t, dw.t_best)  # a new window after each resolution
            dw.best = np.where(stall, err, dw.best)
            self._resolve(t, poses, stall)

    def _resolve(self, t: float, poses: Array, stall: Array) -> None:
        """Give way, rejoin the route, or re-plan: one event per robot resolved."""
        dw = self.deadlock
        assert dw is not None
        p = dw.params
        dw.count += stall
        lag = dw.lag(t)
        order = passing_order(self.offsets[:, 0], lag, self._speed)
        to = yielders(poses, stall, order, p.yield_range_m)
        give = to >= 0
        events: list[str] = []
        if give.any():
            dw.hold_back(give, t, lag + p.yield_s)
            events += [f"robot {i} stalled, gives way to robot {to[i]} (passing order)"
                       for i in np.nonzero(give)[0]]
        rest = stall & ~give
        if (rest & (dw.count >= p.replan_after)).any():
            self._assign(t, poses)
            dw.count[:] = 0
            dw.hold_back(self.present, t, np.zeros(self.n))
            events.append("robots " + ",".join(map(str, np.nonzero(rest)[0]))
                          + " stalled: slot assignment re-planned")
        else:
            # Make way: a robot in the way of a stalled one that is ahead of it in the
            # passing order drops back along its route too, stalled or not (on its slot).
            block = blockers(poses, self.references(t), rest, self.present, order,
                             2 * self.robot_radius + PAIR_MARGIN_M + p.block_m) & ~give
            if block.any():
                dw.hold_back(block, t, lag + p.yield_s)
                events += [f"robot {i} makes way for a stalled robot ahead of it (passing "
                           "order)" for i in np.nonzero(block)[0]]
            events += self._rejoin(t, poses, rest, lag)
        for detail in events:
            self.transitions.append(Transition("deadlock", t, detail))

    def _rejoin(self, t: float, poses: Array, robots: Array, lag: Array) -> list[str]:
        """Hold each robot's reference back to the latest point of its own route it can
        reach in a straight line (posts, walls, the arena's edge and lost robots in the way)."""
        dw = self.deadlock
        assert dw is not None
        p = dw.params
        idx = np.nonzero(robots)[0]
        if len(idx) == 0:
            return []
        lost = poses[~self.present]
        obstacles = Obstacles(np.vstack([dw.circles, np.column_stack(
            [lost[:, :2], np.full(len(lost), self.robot_radius)])]), dw.walls)
        back = np.arange(0.0, p.route_s, p.route_step_s)
        out: list[str] = []
        for i in idx:  # stalled robots only: the route behind each one's own reference
            route = target_samples(self.path, np.maximum(min(t, self._t_end) - lag[i] - back,
                                                         0.0))
            pts = slot_points(route, self.offsets[i])
            extra = rejoin_lag(obstacles, poses[i, :2], pts, back, self.robot_radius,
                               p.sight_step_m)
            if extra is None:
                out.append(f"robot {i} stalled, no point of its route in sight "
                           f"(stall {dw.count[i]})")
            elif extra > 0.0:
                dw.hold_back(np.arange(self.n) == i, t, lag[i] + extra)
                out.append(f"robot {i} stalled, rejoins its route {extra:.1f} s back")
            else:
                out.append(f"robot {i} stalled, its route is in sight (stall {dw.count[i]})")
        return out

    def _enter_from_behind(self, t: float, poses: Array, back: Array) -> None:
        """Robots taken back are given a point of their slot's track at least `entry_m` behind
        the team's last slot, the latest one they can reach in a straight line clear of the
        posts, walls, lost robots and the team (each robot of it a circle two radii wide).
        That entry point moves with the team (the lag held) until the robot is within
        `entry_m` of it, and then catches up along the track at `rejoin_speed_m_s`: the robot
        re-enters its slot from behind, on a way the team is not on."""
        dw = self.deadlock
        v = abs(self.target(t).v)
        if dw is None or v < 1e-6:
            return
        p = dw.params
        # The team is the robots flying their slots: one waiting for its own entry point or
        # held back along its route is not on the team's way (hard mission 145: r5, waiting
        # 0.25 m from r2 when r2 was restored, hid r2's track, and r2's entry point was taken
        # 23.9 s back; it never re-joined).
        team = self.present & ~back & ~dw.waiting & (dw.lag(t) <= 0.0)
        rear = float(self.offsets[self.present, 0].min())
        circles = np.vstack([dw.circles,
                             np.column_stack([poses[~self.present, :2],
                                              np.full(int((~self.present).sum()),
                                                      self.robot_radius)]),
                             np.column_stack([poses[team, :2],
                                              np.full(int(team.sum()), 2 * self.robot_radius)])])
        obstacles = Obstacles(circles, dw.walls)
        rate = max(p.catch_up, self.rejoin_speed_m_s / v - 1.0)
        for i in np.nonzero(back)[0]:  # the robots taken back this tick only
            first = (self.offsets[i, 0] - rear + self.entry_m) / v
            lags = np.arange(first, first + p.route_s, p.route_step_s)
            route = target_samples(self.path, np.maximum(t - lags, 0.0))
            extra = rejoin_lag(obstacles, poses[i, :2], slot_points(route, self.offsets[i]),
                               lags - first, self.robot_radius, p.sight_step_m)
            if extra is not None:
                dw.hold_back(np.arange(self.n) == i, t, np.full(self.n, first + extra),
                             np.full(self.n, rate))
                dw.waiting[i] = True

    def _choose(self, t: float, poses: Array, roster_changed: bool) -> str | None:
        """The look-ahead (every `period_s`, or at once after a change): the new shape's
        description when the formation or its spacing changes now, else None."""
        forced, self._forced = self._forced, False
        k = int(self.present.sum())
        if self._chooser is None or k == 0:
            want = None if self.planned == self.current else Candidate(self.planned, 1.0, 0)
            return self._apply(want, "operator") if want is not None else None
        if not (forced or roster_changed or t >= self._next_look):
            return None
        assert self._space is not None
        self._next_look = t + self._space.params.period_s
        cs = self._candidate_set(k)
        lost = poses[~self.present, :2] if k < self.n else None
        settled = all(tr.t_done is not None for tr in self.transitions
                       if tr.kind != "deadlock")
        want = self._chooser.decide(t, cs, Candidate(self.current, self.scale, -1), lost,
                                    force=forced, robots=poses[self.present, :2],
                                    settled=settled)
        if want is None and forced and self.current != self.planned:
            want = Candidate(self.planned, 1.0, 0)  # nothing fits: the operator's word holds
        if want is None:
            return None
        return self._apply(want, "operator" if forced else "look-ahead")

    def _apply(self, want: Candidate, reason: str) -> str | None:
        """Take `want` as the shape in force; its description, or None when it is the same."""
        if want.formation == self.current and abs(want.scale - self.scale) < 1e-9:
            return None
        detail = (f"{self.current}@{self.scale:.2f} -> {want.formation}@{want.scale:.2f} "
                  f"({reason})")
        self.current, self.scale = want.formation, want.scale
        return detail

    def _candidate_set(self, k: int) -> CandidateSet:
        key = (k, tuple(self.preference))
        if self._cands is None or self._cands_key != key:
            assert self._space is not None
            self._cands = candidate_set(self.formations, self.preference, k, self.robot_radius,
                                        self._space)
            self._cands_key = key
        return self._cands

    def _assign(self, t: float, poses: Array) -> None:
        idx = np.nonzero(self.present)[0]
        self._assigned_once = True
        if len(idx) == 0:
            return
        slots = self.formations[self.current].slots_for(len(idx)) * self.scale
        world = slot_states(self.target(t), slots)[:, :2]
        choice = assign_slots(poses[idx, :2], world)
        self.offsets[idx] = slots[choice]

    def _check_settled(self, t: float, poses: Array) -> None:
        pending = [tr for tr in self.transitions if tr.t_done is None]
        if not pending:
            return
        refs = self.slots(t)
        err = np.hypot(poses[:, 0] - refs[:, 0], poses[:, 1] - refs[:, 1])
        on_slot = err < self.settle_tol_m
        self._reforming &= ~on_slot
        if np.all(on_slot[self.present]):
            for tr in pending:
                tr.t_done = t
            self._rejoining[:] = False
            self._reforming[:] = False
            if self.deadlock is not None:
                self.deadlock.count[:] = 0


def path_end_s(path: ReferencePath) -> float:
    """When the path stops for good (a waypoint path that does not loop: its length at its
    speed); inf for one that never does."""
    if isinstance(path, WaypointPath) and not path.loop:
        return float(path.length / path.speed)
    return math.inf


def slot_points(targets: Array, offset: Array) -> Array:
    """Where one slot `offset` (along, lateral) is `(K, 2)` for target samples `(K, 3)`."""
    c, s = np.cos(targets[:, 2]), np.sin(targets[:, 2])
    a, lat = offset[0], offset[1]
    return np.column_stack([targets[:, 0] + c * a - s * lat, targets[:, 1] + s * a + c * lat])


def allowed_order(first: str, rest: Sequence[str]) -> list[str]:
    """The order of preference: `first`, then the others in their order, each once."""
    return list(dict.fromkeys((first, *rest)))


def transition_summary(transitions: list[Transition]) -> dict[str, list]:
    """Durations by kind, for summary.json (None where the team never settled); a switch is
    one of formation or of spacing (the look-ahead's or the operator's), listed with its time
    and reason in `formation_switches`; recoveries and re-joins likewise in `recoveries` and
    `rejoins` (item i of each list is the start of item i of its `*_time_s`); each deadlock
    resolution is a line of `deadlocks`."""
    out: dict[str, list] = {"switch_time_s": [], "recovery_time_s": [], "rejoin_time_s": [],
                            "formation_switches": [], "recoveries": [], "rejoins": [],
                            "deadlocks": []}
    times = {"switch": "switch_time_s", "recovery": "recovery_time_s", "rejoin": "rejoin_time_s"}
    starts = {"switch": "formation_switches", "recovery": "recoveries", "rejoin": "rejoins"}
    for tr in transitions:
        line = {"t_s": round(tr.t_start, 3), "detail": tr.detail}
        if tr.kind == "deadlock":
            out["deadlocks"].append(line)
            continue
        out[times[tr.kind]].append(None if tr.duration is None else round(tr.duration, 3))
        out[starts[tr.kind]].append(line)
    return out


def flown_summary(flown: Sequence[tuple[float, str, float]], t_end: float) -> list[dict]:
    """The formation flown over each stretch of the flight, for summary.json: from and to
    (mission time, s), the formation and its spacing (1 = the formation file's)."""
    ends = [t for t, _, _ in flown[1:]] + [t_end]
    return [{"from_s": round(t0, 3), "to_s": round(t1, 3), "formation": f, "spacing": round(k, 3)}
            for (t0, f, k), t1 in zip(flown, ends, strict=True)]


def finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else x
