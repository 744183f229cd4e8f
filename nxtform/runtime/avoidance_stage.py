"""The avoidance stage of a tick: obstacles bend the field, a safety filter guards distances.

It keeps nxtform's map of obstacles (the arena's circles and walls, obstacles added during a
mission, and robots that were lost, at their last known position) and rebuilds the obstacle
field only when that map changes, so the field's per-pair choice of side is kept while nothing
moves on the map. The other robots are moving obstacles in the field too (`NeighbourField`):
robots on a collision course turn away from each other before the safety filter has to brake.
"""

from __future__ import annotations

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.avoidance import (
    ORBIT_MARGIN_M,
    PAIR_MARGIN_M,
    NearestShare,
    NeighbourField,
    ObstacleField,
    SafetyFilter,
    escape_cones,
    steer_to_heading,
)
from nxtform.control.tracking import ControlOutput
from nxtform.geometry import Array, wrap


class AvoidanceStage:
    """Obstacle field (posts clustered), neighbour field and safety filter for N robots of
    radii `radius`, with a deadlock breaker: a robot the filter holds without progress toward
    its slot for `stall_ticks` ticks passes the obstacles it is engaged with the other way.
    A robot the field steers that the filter has held `aligned_after` ticks of that count
    drives the field's share of its speed at the law's speed once aligned with its path's
    field, not at the crawl the law gives it while the field turns it away (docs/control.md
    §5c). A field rebuilt when the map changes (a robot lost, coasting or back, a post put
    down) keeps the sides robots chose on the one it replaces (`ObstacleField.carry_sides`).

    Cornered robots (`_escape`): one the filter has let stand (under `still_m_s`) for
    `escape_ticks` ticks in a row, tight (within `tight_m` of the filter's distance) against
    two or more obstacles whose
    outward normals leave a cone of way out narrower than `narrow_rad` each side, leaves
    along that cone's bisector at `escape_speed_m_s`, forwards or backwards, whichever its
    heading is nearer to, turning in place until it is aligned; a flown robot standing in that
    way out (centre within the filter's distance plus `make_way_m`, on the way-out side)
    backs off away from it meanwhile.

    Each flip, escape and backing off is a line of `events` (`take_events`), for the run's
    log of deadlock resolutions beside the supervisor's.

    `neighbours` False leaves the other robots to the filter alone; `cluster_gap_m`,
    `stall_ticks`, `aligned_after` (None: never) and `escape` are there to turn the
    clustering, the breaker, the aligned speed and the cornered robots' escape off in
    comparisons.
    """

    def __init__(
        self,
        radius: Array,
        arena: ArenaConfig | None,
        k_theta: float,
        margin_m: float = ORBIT_MARGIN_M,
        d_margin_m: float = PAIR_MARGIN_M,
        cluster_gap_m: float | None = None,
        neighbours: bool = True,
        stall_ticks: int = 90,
        aligned_after: int | None = 30,
        progress_m: float = 0.05,
        escape: bool = True,
        escape_ticks: int = 15,
        tight_m: float = 0.02,
        release_m: float = 0.06,
        narrow_rad: float = 0.25 * np.pi,
        escape_speed_m_s: float = 0.1,
        make_way_m: float = 0.1,
    ) -> None:
        self.radius = np.asarray(radius, dtype=float)
        self.k_theta = k_theta
        self.margin_m = margin_m
        # Posts closer than this (surface to surface) are passed on one side as one obstacle;
        # None: the field's default, a robot's width plus both orbit margins.
        self.cluster_gap_m = cluster_gap_m
        self.circles = arena.circles_array() if arena is not None else np.zeros((0, 3))
        # The arena's edges are walls too: a detour must not take a robot off the floor.
        self.walls = arena.walls_and_edges_array() if arena is not None else np.zeros((0, 4))
        # One nearest-point memo for the tick's obstacle queries on the same poses: the
        # field's, the escape's (on the field's obstacles) and the filter's.
        self._nearest = NearestShare()
        self.safety = SafetyFilter(self.radius, d_margin=d_margin_m, nearest=self._nearest)
        # The other robots as moving obstacles in the field (None: only the filter keeps
        # robots apart, braking them without changing where they are sent).
        self.neighbours = NeighbourField(self.radius) if neighbours else None
        self._field: ObstacleField | None = None
        self._field_key: bytes | None = None
        # `_map`'s circles while no robot is lost, and the `self.circles` they were built
        # from; the (map, walls) arrays `_field_key` was last computed from.
        self._map_cache: Array = np.zeros((0, 3))
        self._map_of: Array | None = None
        self._key_of: tuple[Array, Array] | None = None
        # Deadlock breaker: a robot off its slot by more than `progress_m`, held by the safety
        # filter for `stall_ticks` ticks in which its slot error did not fall by `progress_m`,
        # passes the obstacles it is engaged with on their other side.
        n = len(self.radius)
        self.stall_ticks = int(stall_ticks)
        # Held this many of those ticks, a robot the field steers drives the field's share at
        # the law's speed once aligned (None: never).
        self.aligned_after = aligned_after
        self.progress_m = float(progress_m)
        self._best = np.full(n, np.inf)
        self._stall = np.zeros(n, dtype=int)
        self._limited = np.zeros(n, dtype=bool)
        # Held by an obstacle (not by a flown robot) on the last tick: only those ticks count.
        self._nobody = np.zeros(n, dtype=bool)  # never written into
        self._by_obstacle = self._nobody
        self.flips = 0
        # The heading each robot steers for at the last `steer` (the field's), for the
        # filter: a held robot whose heading leads away from what binds it keeps its turn.
        self._heading: Array | None = None
        # Cornered robots (`_escape`): ticks in a row each stood cornered, and the robots
        # escaping at the last tick.
        self.escape = bool(escape)
        self.escape_ticks = int(escape_ticks)
        self.tight_m = float(tight_m)
        self.release_m = float(release_m)
        self.narrow_rad = float(narrow_rad)
        self.escape_speed_m_s = float(escape_speed_m_s)
        self.make_way_m = float(make_way_m)
        self._pressed = np.zeros(n, dtype=int)
        self.still_m_s = 0.02  # a robot sent slower than this by the filter stands
        self._v_sent = np.zeros(n)  # the filter's last forward speeds
        self._escaping = np.zeros(n, dtype=bool)
        self._making = np.zeros(n, dtype=bool)  # backing off out of a cornered robot's way
        # Resolutions since the last `take_events` (robot indices, as the supervisor's).
        self.events: list[str] = []

    def take_events(self) -> list[str]:
        """The breaker's and the escape's resolutions since the last call, oldest first."""
        out, self.events = self.events, []
        return out

    def add_obstacle(self, x: float, y: float, r: float) -> None:
        self.circles = np.vstack([self.circles, [x, y, r]])

    def _map(self, poses: Array, active: Array) -> Array:
        """Circles of the map plus inactive robots as circles at their poses.

        With no robot lost it is the map's circles alone, built once per `self.circles`
        (`add_obstacle` replaces that array, never writes into it): most ticks reuse it.
        """
        lost = ~active
        if not lost.any() and self._map_of is self.circles:
            return self._map_cache
        robots = np.column_stack([poses[lost, 0], poses[lost, 1], self.radius[lost]])
        circles = np.vstack([self.circles, robots])
        if not lost.any():
            self._map_cache, self._map_of = circles, self.circles
        return circles

    def steer(self, poses: Array, out: ControlOutput, active: Array) -> tuple[Array, Array]:
        """(v, w) with each robot's heading bent around obstacles and other robots near it."""
        theta_d = poses[:, 2] - out.e_theta
        theta, weight = theta_d, np.zeros(len(theta_d))
        circles = self._map(poses, active)
        if len(circles) or len(self.walls):
            # The same arrays as last tick (`_map`'s cached circles): the same key.
            same = (self._key_of is not None and circles is self._key_of[0]
                    and self.walls is self._key_of[1])
            key = self._field_key if same else (np.round(circles, 3).tobytes()
                                                + self.walls.tobytes())
            self._key_of = (circles, self.walls)
            if key != self._field_key:
                field = ObstacleField(circles, self.walls, self.radius,
                                      margin_m=self.margin_m,
                                      cluster_gap_m=self.cluster_gap_m,
                                      nearest=self._nearest, posts=len(self.circles),
                                      pass_margin_m=self.safety.d_margin)
                if self._field is not None:  # robots keep passing what they passed
                    field.carry_sides(self._field)
                self._field, self._field_key = field, key
            assert self._field is not None
            self._break_deadlocks(out.e_l, active)
            # The field bends the way a robot travels: for one reversing (parking at the end
            # of a path, backwards because it faces away) that is its heading + pi. Bent as
            # if it drove forwards, a robot backing away from a wall was turned along it and
            # parked 8 cm off its slot for good (a corridor's last slot, scenario 133).
            flip = np.where(np.asarray(out.v) < 0.0, np.pi, 0.0)
            # An obstacle is left out for a robot parking on a standing reference whose
            # straight way to it stays outside the orbit (ObstacleField.blend's reach); never
            # for one tracking a moving slot (left out there, a slot moving past a post
            # turned its robot late, configs/missions/obstacles.yaml's RMS 2.7 -> 8.2 cm).
            parking = out.standing if out.standing is not None else np.zeros(len(out.v), bool)
            reach = np.where(parking, out.e_l, np.inf)
            theta, weight = self._field.blend(poses, theta_d + flip, reach=reach)
            theta = theta - flip
        if self.neighbours is not None and len(theta_d) > 1:
            # A robot the filter held on its last tick is seen by the others moving at what
            # it was sent (standing, if held still: plain mission 157's spinning knot), the
            # rest at their law's speed (every robot at what it was sent: the gap standoff of
            # tests/runtime/test_gap_standoff.py no longer resolved in 60 s).
            theta, weight = self.neighbours.blend(poses, theta, weight, out.v, active,
                                                  np.where(self._limited, self._v_sent, out.v))
        self._heading = np.asarray(theta, dtype=float)
        if weight.max() <= 0.0:
            v, w = out.v, out.w
        else:
            aligned = (None if self.aligned_after is None
                       else self._stall >= self.aligned_after)
            v, w = steer_to_heading(out, poses, theta, weight, self.k_theta, aligned=aligned)
        return self._escape(poses, v, w, active)

    def _escape(self, poses: Array, v: Array, w: Array, active: Array) -> tuple[Array, Array]:
        """(v, w) with cornered robots sent out along their way out, and robots standing in
        it backing off (the class's docstring); the others' commands as they are.

        Why: tight against two obstacles whose way out is a narrow cone (a gap's mouth), a
        robot is held by the filter wherever the field points it outside that cone, and the
        filter's turn bias, away from one obstacle then the other, never aims it inside: hard
        mission 108's r5 stood 32 s 3 cm from two posts 0.23 m apart, its turn flipping sign
        every tick. A neighbour in that way out, itself held facing the cornered robot (its
        slot beyond it), stood as long. Both commands go through the filter as any others.
        """
        flown = np.asarray(active, dtype=bool)
        still = flown & (np.abs(self._v_sent) < self.still_m_s)
        if self._field is None or not self.escape or not (still | self._escaping).any():
            self._pressed[:] = 0
            self._escaping[:] = False
            self._making[:] = False
            return v, w
        # Escaping, a robot stays cornered until it is `release_m` out, not `tight_m`: just
        # out, it still faces the gap, and the law's first creep forwards took it back in.
        tight = np.where(self._escaping, self.release_m, self.tight_m)
        # The cones of the robots standing or escaping only: no other row is read below (a
        # robot neither has its count reset), and each row is its robot's alone. At 20
        # robots, the cones of all took 0.2 ms of a tick whenever one robot stood.
        asked = np.nonzero(still | self._escaping)[0]
        count = np.zeros(len(flown), dtype=int)
        way = np.ones(len(flown), dtype=complex)
        half = np.full(len(flown), 0.5 * np.pi)
        count[asked], way[asked], half[asked] = escape_cones(
            self._field.obstacles, poses[asked, :2],
            self.radius[asked] + self.safety.d_margin, tight[asked])
        corner = flown & (count >= 2) & (half > 0.0) & (half < self.narrow_rad)
        self._pressed = np.where(corner & (still | self._escaping), self._pressed + 1, 0)
        cornered = self._pressed >= self.escape_ticks
        self.events += [f"robot {i} cornered against {count[i]} obstacles: drives out along "
                        "its way out" for i in np.nonzero(cornered & ~self._escaping)[0]]
        self._escaping = cornered
        if not cornered.any():
            self._making[:] = False
            return v, w
        z = poses[:, 0] + 1j * poses[:, 1]
        dz = z[None, :] - z[:, None]  # (i, j): from cornered i to j
        reach = self.safety.pair_min + self.make_way_m
        block = (cornered[:, None] & flown[None, :] & ~cornered[None, :]
                 & ((dz * way.conj()[:, None]).real > 0.0) & (np.abs(dz) < reach))
        makes = block.any(axis=0)
        self.events += [f"robot {j} backs off out of a cornered robot's way out"
                        for j in np.nonzero(makes & ~self._making)[0]]
        self._making = makes
        away = (dz * block).sum(axis=0)
        want = np.where(cornered, way, np.where(makes, away / np.maximum(np.abs(away), 1e-12),
                                                1.0))
        moved = cornered | makes
        # Forwards or backwards, whichever the heading is nearer; aligned within half the
        # cone's half-width (a quarter turn for one backing off) it drives, else it turns in
        # place: its travel over the filter's horizon then stays inside the cone.
        th = poses[:, 2]
        angle = np.angle(want)
        ahead_err = wrap(th - angle)
        back_err = wrap(th + np.pi - angle)
        back = np.abs(back_err) < np.abs(ahead_err)
        err = np.where(back, back_err, ahead_err)
        limit = np.where(cornered, 0.5 * half, 0.25 * np.pi)
        speed = np.where(np.abs(err) < limit, self.escape_speed_m_s, 0.0)
        v_out = np.where(moved, np.where(back, -speed, speed), v)
        w_out = np.where(moved, -self.k_theta * err, w)
        assert self._heading is not None
        self._heading = np.where(moved, angle + np.where(back, np.pi, 0.0), self._heading)
        return v_out, w_out

    def _break_deadlocks(self, e_l: Array, active: Array) -> None:
        """Count, per robot, the filter-limited ticks since its slot error last fell by
        `progress_m` below what it was when the count began; at `stall_ticks`, flip the sides
        of the clusters it is engaged with.

        A count begins at a robot's first held tick, from its error then: before, the
        lowest error since its last progress was kept, so below `progress_m` no progress
        was possible and held ticks from long before added to a later stall (plain mission
        96: a robot flipped 1.3 s into its turn onto a post's orbit, half its 90 ticks
        counted while it flew its slot). Reaching its slot is progress too. Only flown
        robots count: a lost one is held still by the filter while its slot moves on,
        which is no deadlock, and it starts counting afresh when it is flown again.

        A held tick counts only when an obstacle holds the robot (`guard`'s `_by_obstacle`):
        the flip changes the sides of obstacles, not of neighbours. Counted for a robot held
        behind a neighbour, it flipped plain mission 172's r2 three quarters of the way round
        a post that had not held it once, and sent it back the long way (RMS 28 cm).
        """
        assert self._field is not None
        e = np.asarray(e_l, dtype=float)
        flown = np.asarray(active, dtype=bool)
        progressed = (e < self._best - self.progress_m) | (e <= self.progress_m) | ~flown
        self._best = np.where(progressed | (self._stall == 0), e, self._best)
        held = self._limited & self._by_obstacle & (e > self.progress_m)
        self._stall = np.where(progressed, 0, self._stall + held)
        due = self._stall >= self.stall_ticks
        if not due.any():
            return  # nobody has stalled long enough: no side to look at
        stuck = due & (np.abs(self._field.cluster_side) > 0).any(1)
        if stuck.any():
            self._field.flip(stuck, hold=self.stall_ticks)
            self.events += [f"robot {i} held {self.stall_ticks} ticks by the safety filter "
                            "without progress: passes its obstacles the other way"
                            for i in np.nonzero(stuck)[0]]
            self._stall[stuck] = 0
            self._best[stuck] = e[stuck]
            self.flips += int(stuck.sum())

    def guard(
        self, poses: Array, v: Array, w: Array, active: Array, priority: Array | None = None
    ) -> tuple[Array, Array, Array]:
        """Safety filter: no pair closer than r_i + r_j + margin, no robot into an obstacle."""
        heading = self._heading if self._heading is not None and len(self._heading) == len(
            v) else None
        v, w, limited = self.safety.apply(poses, v, w, active, self.circles, self.walls,
                                          priority, heading)
        self._limited = np.asarray(limited, dtype=bool).copy()
        bind = self.safety.binding
        # Nothing held it (most ticks): none held by an obstacle, without the arrays below.
        self._by_obstacle = (self._held_by_obstacle(poses, bind) if bind.max() >= 0
                             else self._nobody)
        self._v_sent = np.asarray(v, dtype=float).copy()
        return v, w, limited

    def _held_by_obstacle(self, poses: Array, bind: Array) -> Array:
        """Per robot, whether an obstacle held it this tick (what the breaker counts): the
        constraint that bound it (the filter's `binding`) stands (`bound_by_standing`: a
        post, a wall or the arena's edge, or a robot standing lost), not a flown robot; or a
        flown robot bound it while it is pressed against an obstacle (within `tight_m` of its
        filter distance): caught between the two, which a side flip may undo (the gap
        standoff of tests/runtime/test_gap_standoff.py: r5 in the gap's mouth, held by r4)."""
        by_obstacle = self.safety.bound_by_standing.copy()
        pinch = (bind >= 0) & ~by_obstacle
        if pinch.any() and self._field is not None and self._field.obstacles.n:
            obs = self._field.obstacles
            _, gap = obs.nearest_shared(poses)
            tight = (gap - (self.radius + self.safety.d_margin)[:, None]
                     < self.tight_m).any(axis=1)
            by_obstacle |= pinch & tight
        return by_obstacle
