"""Avoidance: the modified vector field around obstacles, and a safety filter on the commands.

Two layers around the path field of docs/control.md:

- `ObstacleField` bends the path field's desired heading theta_d around static obstacles
  (circles, and axis-aligned rectangles through their nearest point). Around each obstacle it
  lays an orbit field on the circle of radius R_a = obstacle + robot radius + margin, written in
  the same form as the path field (tangent plus atan(k e) toward R_a), turning the side that the
  path passes on, and blends it with theta_d by a smooth weight: 1 inside R_a, 0 beyond the
  influence radius R_a + influence_m, and 0 once the obstacle is behind the robot's desired
  heading. Posts closer together than a robot can pass between form a cluster, passed on one
  side per robot. It shapes the motion; it guarantees nothing by itself.
- `NeighbourField` does the same around the other robots, as moving obstacles, for robots on
  a collision course only, so that robots route around each other instead of being braked.
- `SafetyFilter` runs after the controller and is the hard guarantee: it scales down each
  robot's forward speed so that, with the commands held for one horizon, no pair of robots
  and no robot and obstacle come closer than d_min (a pair already closer may only separate).
  Turning is never limited. A priority rule and a turn bias keep robots that block each other
  from freezing for good.

Both are vectorised over robots and obstacles: arrays `(N, M)` over robot/obstacle pairs and
`(N, N)` over robot pairs, with no Python loop over either. Small teams (up to SMALL_TEAM) first
try a gate on Python floats that recognises, conservatively, a tick on which the general path
would take its early exit, and returns that exit's result, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from nxtform.control.tracking import ControlOutput
from nxtform.geometry import Array, wrap

# The avoidance layer's two margins, in one place (the supervisor's routing and make-way rules
# and the free-space look-ahead use them too): a robot's orbit round an obstacle keeps this much
# beyond its radius, and the safety filter keeps a pair of robots this much beyond their radii.
ORBIT_MARGIN_M = 0.05
PAIR_MARGIN_M = 0.03

_EMPTY3 = np.zeros((0, 3))
_EMPTY4 = np.zeros((0, 4))
# `Obstacles._inside`: a point's x, -x, y, -y (its depths to a box's left, right, bottom and
# top edges less their offsets), and minus the direction out through each edge (toward it).
_EDGE_AXES = np.array([0, 0, 1, 1])
_EDGE_SIGN = np.array([1.0, -1.0, 1.0, -1.0])
_INTO_EDGE = -np.array([-1.0, 1.0, -1j, 1j])

# Teams up to this size first try the quiet-tick gates (`_field_quiet`, `_neighbours_quiet`,
# `_safety_quiet`): Python floats over the pairs, about half a microsecond each, instead of the
# general path's 20-40 numpy calls (each about a microsecond whatever the team's size). A gate
# only ever answers "certainly quiet" (the general path would take its early exit, whose result
# it then returns, computed the same way) or "not sure" (the general path runs, 5-15 us later).
# Measured on CPU time on quiet ticks (gated against general, us): the filter 13/21 at 4 robots,
# 22/22 at 8, 28/23 at 10; the neighbour field 9/44 at 4, 19/73 at 8, 32/49 at 12; the obstacle
# field 5/21 at 4. The filter's gate crosses over first, at about 8 robots: pairs cost N^2 in
# Python while numpy's calls stay flat.
SMALL_TEAM = 8
# The gates' margin, relative and absolute: a value is trusted to be on one side of a
# threshold only this far from it, some 1e6 times any rounding difference between these
# Python floats (math's sin, cos, hypot) and numpy's own values of the same quantities.
_TOL = 1e-9
# Inputs the gates take: coordinates, speeds and angles within these magnitudes (anything
# else, NaN included, goes the general way), so that the rounding stays under _TOL.
_XY_MAX = 1e5
_ANGLE_MAX = 1e3
_SPEED_MAX = 10.0
_RATE_MAX = 1e3


def _cmax(travel: float, dx: float, dy: float, half: float) -> float:
    """SafetyFilter's cmax for one robot and constraint, on Python floats (to rounding): the
    largest cos between the direction (dx, dy) and the travel direction over the turn."""
    mid = abs(math.remainder(travel - math.atan2(dy, dx) + half, 2.0 * math.pi))
    return math.cos(max(mid - abs(half), 0.0))


def _as_obstacles(circles: Array | None, rects: Array | None) -> tuple[Array, Array]:
    """Validated `(M, 3)` circles (x, y, r) and `(K, 4)` rectangles (xmin, ymin, xmax, ymax)."""
    c = _EMPTY3 if circles is None else np.asarray(circles, dtype=float).reshape(-1, 3)
    r = _EMPTY4 if rects is None else np.asarray(rects, dtype=float).reshape(-1, 4)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r))):
        raise ValueError("obstacles must be finite numbers")
    if np.any(c[:, 2] <= 0.0):
        raise ValueError(f"circle radii must be positive, got {c[:, 2].tolist()}")
    if np.any(r[:, 2] < r[:, 0]) or np.any(r[:, 3] < r[:, 1]):
        raise ValueError("rectangles must be given as xmin, ymin, xmax, ymax with min <= max")
    return c, r


class Obstacles:
    """Circles and axis-aligned rectangles as one list of rounded boxes, for vectorised queries.

    A circle is a box of zero size with its radius, a rectangle a box with radius 0, so both
    take the same nearest-point computation: clamp the point to the box, then subtract the
    radius from the distance. Every obstacle is convex, so the half-plane through the nearest
    surface point, facing the query point, holds none of it: for any other point q the
    distance to the obstacle is at least s + u . (p - q), with s the surface distance and u the
    unit vector from p toward the nearest point. The safety filter relies on that bound.
    """

    def __init__(self, circles: Array | None, rects: Array | None,
                 share: NearestShare | None = None) -> None:
        c, r = _as_obstacles(circles, rects)
        self.circles, self.rects = c, r
        # Where `_memo` keeps its last points' offsets: one per owner of a tick's calls (the
        # avoidance stage hands the same one to its field and its filter).
        self.share = NearestShare() if share is None else share
        # Corners as (1, J, 2) x, y pairs: the clamp then works on both axes at once, and its
        # (N, J, 2) result reads as complex x + iy without a copy.
        self.lo = np.concatenate([c[:, :2], r[:, :2]])[None, :, :]
        self.hi = np.concatenate([c[:, :2], r[:, 2:]])[None, :, :]
        self.rad = np.concatenate([c[:, 2], np.zeros(len(r))])[None, :]
        self.n = len(c) + len(r)
        # For `_inside`: each box's edges (left, right, bottom, top) as (1, J, 4) offsets such
        # that a point's depth to them is [x, -x, y, -y] + offset (x - xmin, xmax - x, ...,
        # the same floats: a + (-b) is a - b exactly), in one add instead of four
        # subtractions and a stack (13 numpy calls instead of 27, 20-25 us less at 20 robots).
        lo2, hi2 = self.lo[0], self.hi[0]
        self._edge_offset = np.stack([-lo2[:, 0], hi2[:, 0], -lo2[:, 1], hi2[:, 1]], -1)[None]
        # What `nearest` depends on besides the points: `_Nearest` memos are keyed by it.
        self._boxes = self.lo.tobytes() + self.hi.tobytes() + self.rad.tobytes()

    def offsets(self, xy: Array) -> Array:
        """`(N, J)` complex offsets from each point to each obstacle's nearest box point."""
        p = xy[:, None, :2]
        return (np.minimum(np.maximum(p, self.lo), self.hi) - p).view(np.complex128)[..., 0]

    def nearest(self, xy: Array) -> tuple[Array, Array]:
        """Per point and obstacle `(N, J)`: unit vector toward the nearest point (complex x + iy)
        and the distance from the point to the surface (negative inside).

        A point inside a rectangle's box, or at a circle's centre, points toward the nearest edge
        of the box (for a circle: toward +x) and gets minus its depth.
        """
        z = self.offsets(xy)
        return self._from_offsets(xy, z, np.abs(z))

    def _from_offsets(self, xy: Array, z: Array, d: Array) -> tuple[Array, Array]:
        """`nearest` from the offsets `z` (`offsets(xy)`) and their lengths `d` (np.abs(z)),
        for a caller that has them already (`_Nearest`)."""
        if d.min() > 1e-12:
            return z / d, d - self.rad
        return self._inside(xy, z, d)

    def nearest_shared(self, xy: Array) -> tuple[Array, Array]:
        """`nearest`, taken from this tick's memo when the same points were asked already
        (by the field, the escape or the safety filter sharing this `NearestShare`)."""
        return self._memo(xy).nearest(self)

    def _memo(self, xy: Array) -> _Nearest:
        """The offsets (and `nearest`, on demand) of these points, shared by the calls of a
        tick on the same points and boxes (the last ones kept, see `_Nearest`)."""
        points = xy[:, :2].copy()  # a copy: the caller may write into its poses later
        key = points.tobytes()
        memo = self.share.last
        if memo is not None and memo.points_key == key and memo.boxes == self._boxes:
            return memo
        memo = _Nearest(self, points, key)
        self.share.last = memo
        return memo

    def _nearest_rows(self, xy: Array) -> tuple[Array, Array]:
        """`nearest` of points `(M, 2)` that are rows of the last memo's points (bit for bit;
        the escape's standing robots, a subset of the poses the field has just taken), read
        from it; computed afresh otherwise. A row's values depend on that row alone."""
        memo = self.share.last
        if memo is not None and memo.boxes == self._boxes and len(xy) and len(memo.points):
            bits = np.ascontiguousarray(xy[:, :2]).view(np.int64)
            hit = (bits[:, None, :] == memo.points.view(np.int64)[None, :, :]).all(axis=2)
            row = hit.argmax(axis=1)
            if hit.any(axis=1).all():
                u, s = memo.nearest(self)
                return u[row], s[row]
        return self.nearest(xy)

    def _inside(self, xy: Array, z: Array, d: Array) -> tuple[Array, Array]:
        """`nearest` where some points sit inside a box (d = 0): the nearest edge decides."""
        inside = d <= 1e-12
        u = z / np.where(inside, 1.0, d)
        # Depth to each edge (left, right, bottom, top), and the direction out through it.
        depth = (xy[:, _EDGE_AXES] * _EDGE_SIGN)[:, None, :] + self._edge_offset
        u = np.where(inside, _INTO_EDGE[np.argmin(depth, axis=-1)], u)
        s = np.where(inside, -depth.min(axis=-1), d) - self.rad
        return u, s


class _Nearest:
    """`Obstacles.offsets` and `nearest` of one set of points, for one set of boxes: a tick
    takes them on the same poses three times (the obstacle field, the escape's cones on the
    standing robots, the safety filter, whose obstacles are the field's while no robot is
    lost). Keyed by the bits of the points' x, y and of the boxes (lo, hi, radius), the only
    inputs of either result; its arrays are never written to.
    """

    __slots__ = ("boxes", "d", "points", "points_key", "s", "u", "z")

    def __init__(self, obstacles: Obstacles, points: Array, points_key: bytes) -> None:
        self.boxes = obstacles._boxes
        self.points = points  # (N, 2) x, y, contiguous
        self.points_key = points_key
        self.z = obstacles.offsets(points)
        self.d = np.abs(self.z)
        self.u: Array | None = None
        self.s: Array | None = None

    def nearest(self, obstacles: Obstacles) -> tuple[Array, Array]:
        """`obstacles.nearest(points)` (obstacles with these boxes), computed once."""
        if self.u is None or self.s is None:
            self.u, self.s = obstacles._from_offsets(self.points, self.z, self.d)
        return self.u, self.s


class NearestShare:
    """The last `_Nearest` taken by the `Obstacles` that share this (one is enough: a tick's
    calls come one after the other on the same poses). Whoever runs those calls owns it."""

    __slots__ = ("last",)

    def __init__(self) -> None:
        self.last: _Nearest | None = None

    def clear(self) -> None:
        """Forget the last points: the next query computes afresh."""
        self.last = None


def _as_xy(poses: Array) -> Array:
    """Poses as float64 whose x, y columns can be read as complex numbers without a copy."""
    p = np.asarray(poses, dtype=np.float64)
    return p if p.strides[-1] == 8 else np.ascontiguousarray(p)


def obstacle_clearance(xy: Array, circles: Array | None, rects: Array | None) -> Array:
    """Distance from each point to the nearest obstacle surface, `(N,)` (inf with none)."""
    obs = Obstacles(circles, rects)
    if obs.n == 0:
        return np.full(len(xy), np.inf)
    return obs.nearest(_as_xy(xy))[1].min(axis=1)


def obstacle_clusters(circles: Array, gap_m: float) -> Array:
    """Cluster label per circle `(M,)`: circles whose surfaces are closer than `gap_m`, directly
    or through a chain of such circles, share a label (the lowest index among them).

    A robot cannot pass between two posts closer than its own width (plus margins), so the
    field must treat them as one obstacle when it picks the side to pass on: per-post choices
    made at different moments can disagree and steer a robot into the gap between them.
    The closure is computed by squaring the (M, M) reachability matrix, log2(M) times at most.
    """
    reach = _close_pairs(circles, gap_m)
    m = len(reach)
    if m == 0:
        return np.zeros(0, dtype=int)
    reach |= np.eye(m, dtype=bool)
    while True:
        nxt = (reach.astype(np.int64) @ reach.astype(np.int64)) > 0
        if np.array_equal(nxt, reach):
            break
        reach = nxt
    return np.argmax(reach, axis=1)


def cluster_bridges(circles: Array, gap_m: float) -> tuple[Array, Array]:
    """The bridges of a set of circles `(M, 3)`: every pair (i < j) whose surfaces are closer
    than `gap_m`, as index arrays `(B,)` i and j (the direct links `obstacle_clusters`
    chains)."""
    i, j = np.nonzero(np.triu(_close_pairs(circles, gap_m), 1))
    return i, j


def wall_bound_sides(circles: Array, rects: Array, gap_m: float) -> Array:
    """Per circle `(M,)`: the unit vector (complex) from its centre toward the nearest point of
    the nearest rectangle `(K, 4)` (a wall, the arena's edge) when its surface is closer to it
    than `gap_m`, the gap a robot cannot pass through; 0 for a circle with room all round.

    The obstacle field passes such a post on the side away from that wall: chosen from h x u
    like any other, half the times it led the robot into the gap, where the escape and the
    deadlock rule had to take it back out (plain sweep missions 96, 107, 147: a post 0.14-0.19
    m from the arena's edge)."""
    c = np.asarray(circles, dtype=float).reshape(-1, 3)
    r = np.asarray(rects, dtype=float).reshape(-1, 4)
    out = np.zeros(len(c), dtype=complex)
    if len(c) == 0 or len(r) == 0:
        return out
    centre = c[:, None, :2]
    near = np.minimum(np.maximum(centre, r[None, :, :2]), r[None, :, 2:])  # (M, K, 2)
    off = (near - centre) @ np.array([1.0, 1j])  # (M, K)
    dist = np.abs(off)
    k = dist.argmin(axis=1)
    rows = np.arange(len(c))
    d = dist[rows, k]
    bound = (d - c[:, 2] < gap_m) & (d > 1e-9)  # (a centre inside a wall: no side is open)
    out[bound] = off[rows, k][bound] / d[bound]
    return out


def _close_pairs(circles: Array, gap_m: float) -> Array:
    """`(M, M)` bool: the surfaces of circles i and j `(M, 3)` are closer than `gap_m`."""
    c = np.asarray(circles, dtype=float).reshape(-1, 3)
    gap = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
    return (gap - c[:, None, 2] - c[None, :, 2]) < gap_m


def _smoothstep(x: Array) -> Array:
    """0 for x <= 0, 1 for x >= 1, and 3x^2 - 2x^3 between: C1, so headings blend without kinks."""
    t = np.minimum(np.maximum(x, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def _smoothstep_into(x: Array) -> Array:
    """`_smoothstep(x)` written into x, a temporary of the caller's (the same floats, with one
    temporary instead of five): for the fields' stacked weight arguments."""
    np.minimum(np.maximum(x, 0.0, out=x), 1.0, out=x)
    rest = np.multiply(x, 2.0)
    np.subtract(3.0, rest, out=rest)
    np.multiply(x, x, out=x)
    return np.multiply(x, rest, out=x)


class ObstacleField:
    """The path field (docs/control.md, section 2) modified around static obstacles.

    For robot i and obstacle j, with n the outward normal at the nearest obstacle point,
    gamma its angle and e = (surface distance) - (robot radius + margin) the radial error to the
    orbit (e = r_c - R_a for a circle), the orbit heading is

        theta_o = gamma + side (pi/2 + atan(k e))

    the path field's form (eq 7) about the obstacle: tangent on R_a, turning inward outside it
    and outward inside it. side = +1 orbits counter-clockwise. It is chosen from the sign of
    h x u (h the desired heading, u toward the obstacle: obstacle on the left -> pass it on the
    right, counter-clockwise; exactly ahead -> counter-clockwise) when the pair engages, and is
    then held per pair while it stays engaged, flipping only if h x u points the other way by
    more than `side_hysteresis` (a sine), so noise on a head-on approach cannot make it chatter.

    Clusters: circles whose surfaces are closer than `cluster_gap_m` (default: a robot's
    width plus both orbit margins, i.e. their orbits overlap), directly or through a chain,
    share one side per robot, chosen as above with u toward the cluster's area-weighted
    centre. Chosen post by post, at the different moments each pair engaged, the sides could
    disagree: the two orbits then steer the robot into the gap between the posts, where the
    safety filter holds it for good (two posts 4 cm apart held robots for 40 s).

    Bridges: the gap between two posts of a cluster closer than `cluster_gap_m` is filled, for
    the field only, by a capsule (the segment between their centres, of the smaller post's
    radius), a member of their cluster with its own orbit. With one side per cluster the
    posts' own orbits still lead into the gap: passing the cluster clockwise from above, the
    orbit of the post ahead turns the robot down between the two once the other one is
    behind it (released), and in the gap the two orbits' tangents cancel (tools/scenarios.py
    hard sweep mission 108: a robot taken into a 0.23 m gap between posts, 3 cm from both,
    and held there 32 s). The capsule's orbit runs round the cluster's outside, and a robot
    inside it is turned out of it, the way it came in.

    Walls: a post alone (no cluster) closer to a rectangle (a wall, the arena's edge) than a
    robot can pass the safety filter (its width plus the filter's margin on both sides) is
    passed on the side away from it (`wall_bound_sides`), its side chosen
    from h x w with w toward the wall instead of h x u: there is no way between them. A robot
    already in that gap, or heading away from the wall, leaves by h x u.

    The weight of obstacle j is smoothstep(1 - e / influence_m) * smoothstep(cos b /
    release_band), with b the obstacle's bearing from the desired heading: 1 inside R_a, 0 at
    the influence radius R_a + influence_m, and 0 once the obstacle is behind (|b| >= 90
    degrees), when following the path no longer closes on it. Several obstacles combine as the
    w^2-weighted mean of their orbit headings, blended with theta_d by the largest weight.

    `nearest`: the nearest-point memo its obstacles keep (`NearestShare`), to share with the
    escape and the safety filter of the same ticks; its own when not given. `posts`: how many
    of `circles`, first, are posts, the only ones a wall binds (the others, robots standing
    lost, come and go: bound, a lost robot by a corridor's flank held hard mission 15's r8
    26.4 s against 12.9); None: all. `pass_margin_m`: the safety filter's margin, which a
    robot keeps on both sides of a gap it passes (the wall rule's closed gap).
    """

    def __init__(
        self,
        circles: Array | None,
        rects: Array | None,
        robot_radius: Array,
        margin_m: float = ORBIT_MARGIN_M,
        influence_m: float = 0.35,
        k: float = 4.0,
        side_hysteresis: float = 0.5,
        release_band: float = 0.2,
        cluster_gap_m: float | None = None,
        nearest: NearestShare | None = None,
        posts: int | None = None,
        pass_margin_m: float = PAIR_MARGIN_M,
    ) -> None:
        if margin_m < 0 or influence_m <= 0 or k <= 0 or release_band <= 0:
            raise ValueError("margin must be >= 0; influence, k and release band > 0")
        self.obstacles = Obstacles(circles, rects, nearest)
        self.robot_radius = np.asarray(robot_radius, dtype=float).reshape(-1)
        self.margin_m = float(margin_m)
        self.influence_m = float(influence_m)
        self.k = float(k)
        self.side_hysteresis = float(side_hysteresis)
        self.release_band = float(release_band)
        # Per robot/obstacle pair: +1 counter-clockwise, -1 clockwise, 0 not engaged.
        self.side = np.zeros((len(self.robot_radius), self.obstacles.n))
        # Clusters: circles a robot cannot pass between (orbits that overlap, by default)
        # share one side per robot; every rectangle is a cluster of its own.
        n_c = len(self.obstacles.circles)
        gap = (2.0 * (float(self.robot_radius.max(initial=0.0)) + self.margin_m)
               if cluster_gap_m is None else float(cluster_gap_m))
        first = np.concatenate([obstacle_clusters(self.obstacles.circles, gap),
                                n_c + np.arange(len(self.obstacles.rects))])
        roots, self.label = np.unique(first, return_inverse=True)
        self.label = self.label.reshape(-1)
        self.member = self.label[:, None] == np.arange(len(roots))[None, :]  # (J, C)
        size = self.member.sum(axis=0)
        self._grouped = size[self.label] > 1  # (J,) obstacles sharing their cluster
        # Bridges (capsules over the gaps inside clusters), after the J obstacles in every
        # per-pair array of `_blend`: ends a, b (complex), radius, and their cluster.
        bi, bj = cluster_bridges(self.obstacles.circles, gap)
        cz = self.obstacles.circles[:, :2] @ np.array([1.0, 1j])
        self._bridge_a, self._bridge_b = cz[bi], cz[bj]
        self._bridge_r = np.minimum(self.obstacles.circles[bi, 2], self.obstacles.circles[bj, 2])
        self._label_all = np.concatenate([self.label, self.label[bi]])
        self._member_all = self._label_all[:, None] == np.arange(len(roots))[None, :]
        self._grouped_all = np.concatenate([self._grouped, np.ones(len(bi), dtype=bool)])
        # Every obstacle a cluster of its own and no bridge (`_member_all` the identity):
        # each cluster's strongest member is the obstacle itself, and `_choose_sides` reads
        # weight and cross as they are instead of through the (N, J, C) argmax.
        self._alone = bool(len(bi) == 0 and np.array_equal(self._label_all,
                                                            np.arange(self.obstacles.n)))
        self._any_grouped = bool(self._grouped.any())
        # Surface distance of the orbit R_a, per robot/obstacle (and bridge) pair.
        self._orbit = np.broadcast_to(
            (self.robot_radius + self.margin_m)[:, None], (len(self.robot_radius),
                                                           self.obstacles.n + len(bi))).copy()
        # Area-weighted centre of each cluster of circles: the side is chosen toward it.
        area = np.concatenate([self.obstacles.circles[:, 2] ** 2,
                               np.zeros(len(self.obstacles.rects))])
        centre = np.concatenate([self.obstacles.circles[:, :2] @ np.array([1.0, 1j]),
                                 np.zeros(len(self.obstacles.rects), dtype=complex)])
        wsum = (area[:, None] * self.member).sum(axis=0)
        self._centre = (area * centre) @ self.member / np.where(wsum > 0, wsum, 1.0)
        # Posts alone against a wall (`wall_bound_sides`: no robot passes between them) are
        # passed on the side away from it, from h x w with w toward the wall, whatever h x u
        # says, and `flip` leaves that side (`_choose_sides`). Not for a robot already in the
        # gap (beyond the post toward the wall, within the post's and a robot's radius of the
        # line between them) or heading away from the wall: it leaves the way it steers. Not
        # for a cluster of several posts: one wall's side for all of it sent robots round the
        # far side of hard mission 61's corridor mouth, where a lost robot of the cluster
        # stood 0.23 m from a wall (its longest stall 29.8 -> 44.3 s).
        n_r = len(self.obstacles.rects)
        one = (self.member.argmax(axis=0) if len(roots)
               else np.zeros(0, dtype=int))  # (C,) a member of each cluster
        # Closed: narrower than the safety filter lets a robot through, its radius plus the
        # filter's margin on both sides (0.24 m). A gap between that and the orbits' 0.28 m is
        # tight but open: plain mission 40's row has a slot through a 0.27 m one (by the
        # arena's top edge), and with it closed that robot stood south of the post for 20.6 s.
        closed = 2.0 * (float(self.robot_radius.max(initial=0.0)) + pass_margin_m)
        toward = np.concatenate([wall_bound_sides(self.obstacles.circles, self.obstacles.rects,
                                                  closed), np.zeros(n_r, dtype=complex)])
        if posts is not None:  # the circles after them are robots standing lost: not bound
            toward[posts:len(self.obstacles.circles)] = 0.0
        self._wall_dir = toward[one] * (size == 1)  # (C,) 0: not a post alone by a wall
        self._wall_bound = self._wall_dir != 0.0
        self._any_wall_bound = bool(self._wall_bound.any())
        self._wall_anchor = centre[one]
        self._wall_reach = (np.concatenate([self.obstacles.circles[:, 2], np.zeros(n_r)])[one]
                            + float(self.robot_radius.max(initial=0.0)))
        # Per robot/cluster: the wall's side held on the last blend (`flip` leaves it).
        self._wall_kept = np.zeros((len(self.robot_radius), len(roots)), dtype=bool)
        # Per robot/cluster: the side every obstacle of the cluster is passed on.
        self.cluster_side = np.zeros((len(self.robot_radius), len(roots)))
        # Per robot: blends left during which a side forced by `flip` is not renewed.
        self._hold = np.zeros(len(self.robot_radius), dtype=int)
        self._rows = np.arange(len(self.robot_radius))
        # For `_field_quiet`: each obstacle's box (xmin, ymin, xmax, ymax) and radius, and per
        # pair the surface distance plus radius beyond which the weight is certainly 0.
        lo, hi = self.obstacles.lo[0].tolist(), self.obstacles.hi[0].tolist()
        rad = self.obstacles.rad[0].tolist()
        reach_out = self.influence_m * (1.0 + _TOL) + _TOL
        self._orbit_py = (self.robot_radius + self.margin_m).tolist()
        # Per robot and obstacle: the box grown by that distance (outside it, the distance
        # certainly is beyond), then the box, its radius and the distance.
        self._far = [[(a[0] - f, a[1] - f, b[0] + f, b[1] + f, a[0], a[1], b[0], b[1], r, f)
                      for a, b, r, f in zip(lo, hi, rad, [r + o + reach_out for r in rad],
                                            strict=True)]
                     for o in self._orbit_py]
        # Per robot and bridge: its segment's box grown by the bridge's radius, the orbit and
        # the influence (outside it, the bridge's weight is certainly 0; inside, not sure).
        ba, bb = self._bridge_a.tolist(), self._bridge_b.tolist()
        self._bridge_far = [[(min(a.real, b.real) - f, min(a.imag, b.imag) - f,
                              max(a.real, b.real) + f, max(a.imag, b.imag) + f)
                             for a, b, f in zip(ba, bb, [r + o + reach_out for r in
                                                         self._bridge_r.tolist()], strict=True)]
                            for o in self._orbit_py]
        self._gated = bool(np.all(np.abs(self.obstacles.lo) < _XY_MAX)
                           and np.all(np.abs(self.obstacles.hi) < _XY_MAX))

    def reset(self) -> None:
        """Forget every pair's chosen side (e.g. after robots were moved by hand)."""
        self.side[:] = 0.0
        self.cluster_side[:] = 0.0
        self._hold[:] = 0
        self._wall_kept[:] = False

    def carry_sides(self, old: ObstacleField, moved_m: float = 0.05) -> None:
        """Take over the sides robots chose on `old`, the field this one replaces: each of
        this field's clusters keeps, per robot, the side of an old cluster it shares an
        obstacle with (a circle of the same radius within `moved_m`, a rectangle the same).

        The stage builds a new field whenever a robot is lost, coasts while lost, comes back
        or a post is put down; started afresh, every robot chose its sides again where it
        stood: mid-way round a post, `--sim full` mission 13's r2 turned back the long way
        when the lost r1 came back, and crawled off its slot for 20.9 s."""
        if len(old.robot_radius) != len(self.robot_radius) or not old.cluster_side.any():
            return
        nc, oc = self.obstacles.circles, old.obstacles.circles
        n_c = len(nc)
        match = np.full(self.obstacles.n, -1)  # per new obstacle: the old one it is, or -1
        if n_c and len(oc):
            d = np.hypot(nc[:, None, 0] - oc[None, :, 0], nc[:, None, 1] - oc[None, :, 1])
            d[np.abs(nc[:, None, 2] - oc[None, :, 2]) >= 1e-9] = np.inf  # another radius
            k = d.argmin(axis=1)
            match[:n_c] = np.where(d[np.arange(n_c), k] <= moved_m, k, -1)
        orects = old.obstacles.rects.tolist()
        for j, rect in enumerate(self.obstacles.rects.tolist()):
            if rect in orects:
                match[n_c + j] = len(oc) + orects.index(rect)
        for c in range(self.cluster_side.shape[1]):
            olds = old.label[match[self.member[:, c] & (match >= 0)]]
            for o in np.unique(olds).tolist():  # the first old cluster a robot chose a side on
                take = (self.cluster_side[:, c] == 0.0) & (old.cluster_side[:, o] != 0.0)
                self.cluster_side[take, c] = old.cluster_side[take, o]
                self._wall_kept[take, c] = old._wall_kept[take, o]
        self.side = self.cluster_side[:, self.label]
        self._hold = old._hold.copy()

    def flip(self, robots: Array, hold: int = 90) -> None:
        """Pass every cluster these robots (bool `(N,)`) are engaged with on the other side,
        held for `hold` blends whatever h x u says (a released cluster still forgets it).

        The way out of a trap the side rule walked into (a gap too narrow for the robot):
        the stage calls it for a robot that the safety filter has held without progress
        toward its slot for a while. A post alone against a wall keeps its side: the other
        one is the gap.
        """
        robots = np.asarray(robots, dtype=bool)
        self.cluster_side[robots] *= np.where(self._wall_kept[robots], 1.0, -1.0)
        self._hold[robots] = hold

    def blend(self, poses: Array, theta_d: Array, reach: Array | None = None,
              reach_band_m: float = 0.05) -> tuple[Array, Array]:
        """Desired headings bent around the obstacles, and each robot's blend weight in [0, 1].

        `poses` (N, 3), `theta_d` (N,) the path field's headings. Updates the per-pair side.
        Headings come back in [-pi, pi]; where the weight is 0 they are theta_d's (to rounding).
        `reach` (N,), each robot's distance to its reference: an obstacle is left out (its
        weight fading to 0 over `reach_band_m`) for a robot whose reference is so near that no
        point of the straight way to it comes inside the orbit (surface distance less reach
        >= orbit). Bent anyway, a robot parking on a slot 0.2 m from a wall, or the arena's
        edge, was turned along it and stood 3-8 cm off its slot for good.
        """
        theta_d = np.asarray(theta_d, dtype=float)
        n = len(theta_d)
        if n != len(self.robot_radius):
            raise ValueError(f"expected {len(self.robot_radius)} robots, got {n}")
        if self.obstacles.n == 0:
            return theta_d.copy(), np.zeros(n)
        if (n <= SMALL_TEAM and self._gated
                and self._field_quiet(poses, theta_d, reach, reach_band_m)):
            # The `big.max() <= 0` exit below, without the (N, J) arrays.
            self.side[:] = 0.0
            self.cluster_side[:] = 0.0
            return theta_d.copy(), np.zeros(n)
        return self._blend(poses, theta_d, reach, reach_band_m)

    def _blend(self, poses: Array, theta_d: Array, reach: Array | None,
               reach_band_m: float) -> tuple[Array, Array]:
        """`blend`'s general numpy path, over every robot/obstacle pair (any team size)."""
        u, s = self._nearest(_as_xy(poses))
        e = s - self._orbit
        hc = np.exp(-1j * theta_d)  # conj(h), h the desired heading
        z = u * hc[:, None]  # real: h . u = cos(bearing); imag: h x u
        cross = z.imag
        # The smoothsteps' arguments (orbit, ahead, and clear of the reach) as the rows of one
        # array, written in place (the same floats): one smoothstep call instead of three
        # (12 numpy calls less, 10-15 us at 20 robots).
        args = np.empty((2 if reach is None else 3, *e.shape))
        np.subtract(1.0, np.multiply(e, 1.0 / self.influence_m, out=args[0]), out=args[0])
        np.multiply(z.real, 1.0 / self.release_band, out=args[1])
        if reach is not None:
            clear = np.subtract(e, np.asarray(reach, dtype=float)[:, None], out=args[2])
            np.multiply(clear, 1.0 / reach_band_m, out=clear)
        factor = _smoothstep_into(args)
        weight = factor[0] * factor[1]
        if reach is not None:
            weight *= np.subtract(1.0, factor[2], out=factor[2])
        big = weight.max(axis=1)
        if big.max() <= 0.0:
            self.side[:] = 0.0
            self.cluster_side[:] = 0.0
            return theta_d.copy(), big
        side = self._choose_sides(poses, hc, cross, weight)
        # Orbit heading: outward normal -u rotated by side (pi/2 + atan(k e)), without trig:
        # cos(pi/2 + a) = -sin(a), sin(pi/2 + a) = cos(a), a = atan(g) -> (-g, 1) / sqrt(1 + g^2).
        g = self.k * e
        orbit = u * ((g - 1j * side) / np.sqrt(1.0 + g * g))
        m = (weight * weight * orbit).sum(axis=1)
        # 1e-9 of h keeps the blend defined where the orbit points exactly against the path.
        blended = hc.conj() * (1.0 + 1e-9 - big) + big * (m / (np.abs(m) + 1e-300))
        return np.arctan2(blended.imag, blended.real), big

    def _nearest(self, xy: Array) -> tuple[Array, Array]:
        """`Obstacles.nearest` `(N, J + B)` over the obstacles and then the bridges: unit
        vector toward the nearest point of each bridge's segment, and the distance to it less
        the bridge's radius (negative inside the capsule)."""
        u, s = self.obstacles.nearest_shared(xy)
        if len(self._bridge_r) == 0:
            return u, s
        p = xy[:, :2].view(np.complex128)[:, :1]  # (N, 1)
        ab = self._bridge_b - self._bridge_a
        f = ((p - self._bridge_a) * ab.conj()).real / (ab * ab.conj()).real
        z = self._bridge_a + np.clip(f, 0.0, 1.0) * ab - p
        d = np.abs(z)
        # On the segment itself (d = 0): out across it, to its left.
        ub = np.where(d > 1e-12, z / np.where(d > 1e-12, d, 1.0), -1j * ab / np.abs(ab))
        return np.concatenate([u, ub], axis=1), np.concatenate([s, d - self._bridge_r], axis=1)

    def _field_quiet(self, poses: Array, theta_d: Array, reach: Array | None,
                     reach_band_m: float) -> bool:
        """True if every robot/obstacle weight of `_blend` is certainly 0: each pair is beyond
        the influence radius, or behind the desired heading, or left out by `reach`.

        False whenever a pair is within `_TOL` of a threshold, a robot is in a box, or an
        input is not a moderate finite number: the general path then decides.
        """
        p = _as_xy(poses)
        if p.ndim != 2 or p.shape[0] != len(theta_d) or p.shape[1] < 2:
            return False
        rows = p.tolist()
        th = theta_d.tolist()
        if reach is None:
            left = [math.inf] * len(th)
        else:
            r = np.asarray(reach, dtype=float)
            if r.shape != theta_d.shape:
                return False
            left = r.tolist()
        band = reach_band_m * (1.0 + _TOL) + _TOL
        for row, t, rch, far_i, orbit_i, bridges_i in zip(rows, th, left, self._far,
                                                          self._orbit_py, self._bridge_far,
                                                          strict=True):
            x, y = row[0], row[1]
            if not (abs(x) < _XY_MAX and abs(y) < _XY_MAX and abs(t) < _ANGLE_MAX
                    and rch == rch):
                return False
            for ax, ay, bx, by in bridges_i:
                if ax < x < bx and ay < y < by:
                    return False  # near a bridge: the general path decides
            c, s = math.cos(t), math.sin(t)
            for ax, ay, bx, by, lx, ly, hx, hy, rad, far in far_i:
                if x <= ax or x >= bx or y <= ay or y >= by:
                    continue  # beyond the influence radius: outside the grown box
                ox = min(max(x, lx), hx) - x
                oy = min(max(y, ly), hy) - y
                d = math.hypot(ox, oy)
                if d >= far:
                    continue
                if d < 1e-6:
                    return False  # in the box, or nearly: the nearest-edge rule decides
                if ox * c + oy * s <= -_TOL * (abs(ox) + abs(oy)):
                    continue  # behind the desired heading
                if (d - rad - orbit_i) - rch >= band:
                    continue  # the reference is nearer than the orbit: left out
                return False
        return True

    def _choose_sides(self, poses: Array, hc: Array, cross: Array, weight: Array) -> Array:
        """Per pair side `(N, J + B)` (obstacles, then bridges) from the per robot/cluster side,
        which it updates; `self.side` `(N, J)` is each obstacle's cluster's.

        The side of a cluster is chosen from h x u with u toward the cluster's centre (toward
        the nearest point for an obstacle alone), when the robot engages any of its members,
        and held as long as one stays engaged, flipping only past the hysteresis (the new
        side is then the fresh one); a released cluster forgets it.
        """
        label = self._label_all
        if self._any_grouped:
            zc = self._centre[None, :] - _as_xy(poses)[:, :2].view(np.complex128)
            zc = zc * hc[:, None]
            cross_c = zc.imag / (np.abs(zc) + 1e-300)  # (N, C)
            cross = np.where(self._grouped_all, cross_c[:, label], cross)
        if self._alone:
            # Each cluster is its obstacle: the values the general way below picks.
            w_c, cross_cl = weight, cross
        else:
            # Per cluster: its weight is its members' largest, its cross that of its
            # strongest member (all members carry the centre's cross when grouped; bridges
            # are members).
            wm = np.where(self._member_all[None, :, :], weight[:, :, None], -1.0)  # (N, J+B, C)
            strongest = wm.argmax(axis=1)  # (N, C)
            # Plain fancy indexing: the same elements as np.take_along_axis, at a quarter the
            # cost.
            rows = self._rows[:, None]
            w_c = weight[rows, strongest]
            cross_cl = cross[rows, strongest]
        if self._any_wall_bound:
            # Against a wall: the side from h x w, w toward the wall (the wall "on the left"
            # is passed on the right, as an obstacle is), not from where the robot stands;
            # unless the robot is in the gap already, or its heading leads away from the wall
            # (more than 120 degrees from w): then it is on the wall's side of the post, and
            # leaves the way it steers, by h x u.
            p = _as_xy(poses)[:, :2].view(np.complex128)  # (N, 1)
            rel = (p - self._wall_anchor[None, :]) * self._wall_dir.conj()[None, :]  # (N, C)
            in_gap = (rel.real > 0.0) & (np.abs(rel.imag) < self._wall_reach[None, :])
            hw = self._wall_dir[None, :] * hc[:, None]  # (N, C): real h . w, imag h x w
            self._wall_kept = self._wall_bound[None, :] & ~in_gap & (hw.real > -0.5)
            cross_cl = np.where(self._wall_kept, hw.imag, cross_cl)
        prev = self.cluster_side
        renew = (prev * cross_cl < -self.side_hysteresis) | (prev == 0.0)
        held = self._hold > 0
        if held.any():
            renew &= ~held[:, None] | (prev == 0.0)
            self._hold = np.maximum(self._hold - 1, 0)
        side_c = np.where(renew, np.copysign(1.0, cross_cl), prev) * (w_c > 0.0)
        self.cluster_side = side_c
        if self._alone:  # label is 0 .. J - 1: the gathers below are copies
            self.side = side_c.copy()
            return side_c * (weight > 0.0)
        # Every member of an engaged cluster is passed on its side, the ones weighed out
        # (not the nearest) too; the bridges' columns stay internal.
        self.side = side_c[:, self.label]
        return side_c[:, label] * (weight > 0.0)


class NeighbourField:
    """The other robots as moving obstacles in the field: robots route around each other.

    Without it a robot meets another only in the safety filter, which brakes it (and turns it
    by its bias) but never changes where the field sends it, so robots whose paths cross keep
    aiming at each other and hold each other up (four robots crossing through one point take
    three times as long). Here robot j is, for robot i, a circle of radius r_j at j's pose with
    the static field's orbit law around it (centre distance r_i + r_j + margin_m, the same
    tangent plus atan(k e) form), and a weight that is the product of

    - smoothstep(1 - e / influence_m) on the orbit error e: 1 on the orbit, 0 beyond it;
    - a conflict: with i moving along its desired heading at its commanded speed and j along
      its pose heading at its own, their closest approach must come within the orbit distance
      (smoothly, over `miss_band_m`) and within `horizon_s`. Robots flying abreast, following
      at the same speed, parting, or that have already given way are not deflected;
    - smoothstep(closing / closing_ref): i closes on j;
    - smoothstep(cos b / release_band), b the bearing of j from i's desired heading: j ahead.

    Side: the one i's motion relative to j already takes (vrel x u, u from i toward j: j on
    the left -> keep it on the left, counter-clockwise about j); where that is unclear
    (|vrel x u| < ahead_sin) behind j, the side whose orbit tangent runs against j's motion,
    so a robot crossing a neighbour's lane drops back behind it instead of being carried
    along abeam; with j standing or head-on, to the right (counter-clockwise), the filter's
    convention, so both give way the same way. It is taken afresh each tick by default
    (side_hysteresis 0): a pair of neighbours can stay engaged for many seconds, and a side
    held since the moment it engaged kept a robot from ever crossing into its own lane.
    Like the static field it shapes the motion; the safety filter still guarantees distances.
    """

    def __init__(
        self,
        robot_radius: Array,
        margin_m: float = ORBIT_MARGIN_M,
        influence_m: float = 0.3,
        k: float = 4.0,
        closing_ref: float = 0.05,
        release_band: float = 0.2,
        ahead_sin: float = 0.26,
        side_hysteresis: float = 0.0,
        horizon_s: float = 3.0,
        miss_band_m: float = 0.05,
    ) -> None:
        if margin_m < 0 or min(influence_m, k, closing_ref, release_band, horizon_s,
                               miss_band_m) <= 0:
            raise ValueError("margin must be >= 0; the other parameters > 0")
        self.horizon_s = float(horizon_s)
        self.miss_band_m = float(miss_band_m)
        self.radius = np.asarray(robot_radius, dtype=float).reshape(-1)
        n = len(self.radius)
        self.margin_m = float(margin_m)
        self.influence_m = float(influence_m)
        self.k = float(k)
        self.closing_ref = float(closing_ref)
        self.release_band = float(release_band)
        self.ahead_sin = float(ahead_sin)
        self.side_hysteresis = float(side_hysteresis)
        # Surface distance of the orbit about j, per pair: r_i + r_j + margin centre to centre.
        self._orbit = self.radius[:, None] + self.radius[None, :] + self.margin_m
        self._not_self = ~np.eye(n, dtype=bool)
        self._orbit_clear = self._orbit + self.miss_band_m  # `_blend`'s miss threshold
        # Per pair: +1 counter-clockwise about j, -1 clockwise, 0 not engaged.
        self.side = np.zeros((n, n))
        # For `_neighbours_quiet`, per pair: the squared centre distance beyond which the orbit
        # factor is certainly 0, and the miss distance beyond which the conflict factor is.
        orbit = self._orbit.tolist()
        reach_out = self.influence_m * (1.0 + _TOL) + _TOL
        self._far2 = [[(o + reach_out) ** 2 for o in row] for row in orbit]
        self._clear = [[o + self.miss_band_m for o in row] for row in orbit]

    def reset(self) -> None:
        """Forget every pair's side."""
        self.side[:] = 0.0

    def blend(
        self, poses: Array, theta: Array, weight: Array, speed: Array, active: Array,
        moving: Array | None = None,
    ) -> tuple[Array, Array]:
        """Headings `theta` (N,) (the static field's, with its weights `weight`) bent around
        the other active robots, and the combined weight (the larger of the two).

        `speed` (N,) is each robot's forward speed command (signed), `active` which robots
        are flown; an inactive robot, or one without a finite pose, neither routes nor is
        routed around here (the stage maps lost robots as static obstacles). `moving` (N,)
        is each robot's speed as the others see it, along its pose heading (None: `speed`;
        the stage passes the safety filter's last command for a robot it held). A robot
        held still is a standing obstacle, whatever its law asks: taken at its law's speed
        while it turned in place, its velocity swung round with it, and the others' sides
        flipped tick after tick (tools/scenarios.py plain mission 157: four robots spun round
        a post for 12 s, 1 m behind their slots).
        """
        theta = np.asarray(theta, dtype=float)
        n = len(theta)
        if n != len(self.radius):
            raise ValueError(f"expected {len(self.radius)} robots, got {n}")
        seen = speed if moving is None else moving
        if n <= SMALL_TEAM and self._neighbours_quiet(poses, theta, speed, active, seen):
            # The early exits of `_blend` (no pair, or no pair in conflict), without its arrays.
            self.side[:] = 0.0
            return theta.copy(), np.asarray(weight, dtype=float)
        return self._blend(poses, theta, weight, speed, active, seen)

    def _neighbours_quiet(self, poses: Array, theta: Array, speed: Array, active: Array,
                          moving: Array) -> bool:
        """True if `_blend` certainly takes one of its early exits: no pair of flown robots, or
        every pair has one factor of its weight certainly 0 (beyond the orbit's influence, j
        behind i's heading, not closing, passing clear, or the closest approach too late).

        Conservative as `ObstacleField._field_quiet`: within `_TOL` of a threshold, or on an
        input that is not a moderate finite number, it answers False.
        """
        p = _as_xy(poses)
        n = len(theta)
        spd = np.asarray(speed, dtype=float)
        seen = np.asarray(moving, dtype=float)
        act = np.asarray(active, dtype=bool)
        if (p.ndim != 2 or p.shape[0] != n or p.shape[1] < 3 or spd.shape != (n,)
                or seen.shape != (n,) or act.shape != (n,)):
            return False
        rows = p.tolist()
        th = theta.tolist()
        fin = np.isfinite(p).all(axis=1).tolist()
        flown = []  # per flown robot: index, x, y, cos, sin of its desired heading, its
        # velocity along that heading, its velocity as others see it (`moving` along its pose
        # heading), its |speed| plus |moving| (the velocities' rounding scale)
        for i, (row, t, sp, sj, a, f) in enumerate(
                zip(rows, th, spd.tolist(), seen.tolist(), act.tolist(), fin, strict=True)):
            if not abs(t) < _ANGLE_MAX:
                return False  # a NaN heading anywhere makes the general path's sum NaN
            if not (a and f):
                continue
            x, y, hj = row[0], row[1], row[2]
            if not (abs(x) < _XY_MAX and abs(y) < _XY_MAX and abs(hj) < _ANGLE_MAX
                    and abs(sp) < _SPEED_MAX and abs(sj) < _SPEED_MAX):
                return False
            c, s = math.cos(t), math.sin(t)
            flown.append((i, x, y, c, s, sp * c, sp * s, sj * math.cos(hj), sj * math.sin(hj),
                          abs(sp) + abs(sj)))
        soon = self.horizon_s
        for i, xi, yi, c, s, vix, viy, _, _, ai in flown:
            far2, clear = self._far2[i], self._clear[i]
            for j, xj, yj, _, _, _, _, vjx, vjy, aj in flown:
                if j == i:
                    continue
                dx, dy = xj - xi, yj - yi
                d2 = dx * dx + dy * dy
                if d2 >= far2[j]:
                    continue  # beyond the orbit's influence
                if d2 < 1e-12:
                    return False  # coincident, or nearly: u's fallback decides
                ad = abs(dx) + abs(dy)
                if dx * c + dy * s <= -_TOL * ad:
                    continue  # j behind i's desired heading
                vrx, vry = vix - vjx, viy - vjy
                # The velocities' rounding scales with the speeds, not with their difference.
                big = ai + aj
                if vrx * dx + vry * dy <= -_TOL * ad * big:
                    continue  # i does not close on j (exactly 0 when both stand)
                v2 = vrx * vrx + vry * vry
                if v2 < 1e-12 * (1.0 - 1e-6):
                    continue  # no closest approach: t* = inf, too late
                if v2 <= 1e-12 * (1.0 + 1e-6):
                    return False
                vn = math.sqrt(v2)
                d = math.sqrt(d2)
                rel = _TOL + 1e-12 * big / vn  # relative rounding bound of vrel
                t_star = (dx * vrx + dy * vry) / v2
                if t_star - soon >= 4.0 * rel * (abs(t_star) + d / vn) + _TOL:
                    continue  # the closest approach comes after the horizon
                miss = math.hypot(dx - vrx * t_star, dy - vry * t_star)
                if miss - clear[j] >= 4.0 * rel * d + _TOL * (1.0 + d):
                    continue  # passing clear
                return False
        return True

    def _weight_args(self, e: Array, closing: Array, ahead: Array, miss: Array,
                     t_star: Array) -> Array:
        """The smoothsteps' arguments of `_blend`'s weight factors, as the rows of one
        (5, N, N) array: orbit, closing, ahead, miss, soon (each factor of a pair's weight is
        0 exactly where its argument is <= 0; a NaN argument makes the weight NaN, whatever
        the others).

        Written in place into one array (the same floats as one expression each): the exit
        test then takes their minimum, and the weight their smoothsteps, in one call each
        instead of five (about 25 numpy calls less on a tick that weighs, 30-40 us at 20
        robots).
        """
        args = np.empty((5, *e.shape))
        a_orbit, a_closing, a_ahead, a_miss, a_soon = args
        np.subtract(1.0, np.multiply(e, 1.0 / self.influence_m, out=a_orbit), out=a_orbit)
        np.multiply(closing, 1.0 / self.closing_ref, out=a_closing)
        np.multiply(ahead, 1.0 / self.release_band, out=a_ahead)
        np.multiply(np.subtract(self._orbit_clear, miss, out=a_miss), 1.0 / self.miss_band_m,
                    out=a_miss)
        np.subtract(2.0, np.multiply(t_star, 2.0 / self.horizon_s, out=a_soon), out=a_soon)
        return args

    def _blend(
        self, poses: Array, theta: Array, weight: Array, speed: Array, active: Array,
        moving: Array | None = None,
    ) -> tuple[Array, Array]:
        """`blend`'s general numpy path, over every pair (any team size)."""
        if moving is None:
            moving = speed
        p = _as_xy(poses)
        ok = np.asarray(active, dtype=bool) & np.isfinite(p).all(axis=1)
        everyone = bool(ok.all())
        # Every robot flown and seen: every pair but the diagonal's (two numpy calls less).
        pair = self._not_self if everyone else self._not_self & ok[:, None] & ok[None, :]
        if not pair.any():
            self.side[:] = 0.0
            return theta.copy(), np.asarray(weight, dtype=float)
        if everyone:
            # Every robot flown and seen: the masks below would keep every value as it is.
            z = p[:, 0] + 1j * p[:, 1]
            speed = np.asarray(speed, dtype=float)
            moving = np.asarray(moving, dtype=float)
            heading_j = p[:, 2]
        else:
            z = np.where(ok, p[:, 0] + 1j * p[:, 1], 0.0)
            speed = np.where(ok, np.asarray(speed, dtype=float), 0.0)
            moving = np.where(ok, np.asarray(moving, dtype=float), 0.0)
            heading_j = np.where(ok, p[:, 2], 0.0)
        dz = z[None, :] - z[:, None]  # from i to j
        d = np.abs(dz)
        apart = d > 1e-12  # False on the diagonal (d = 0): with everyone, pair & apart
        u = np.where(apart if everyone else pair & apart, dz / np.where(apart, d, 1.0), 1.0)
        e = d - self._orbit
        h = np.exp(1j * theta)
        # Closing rate of i on j: (v_i - v_j) . u, with v_i along i's desired heading (the
        # way it is about to go) and v_j along j's pose heading at the speed j is seen to
        # move (`moving`: all that i can know of j).
        vel_i = speed * h
        vel_j = moving * np.exp(1j * heading_j)
        vrel = vel_i[:, None] - vel_j[None, :]
        vrel_c = vrel.conj()
        closing = (vrel * u.conj()).real
        # Closest approach if both hold these velocities: at t* = dz . vrel / |vrel|^2, with
        # the miss distance |dz - vrel t*|. A pair that would pass clear (or only after the
        # horizon) is no conflict, however close it is now: robots that have already given
        # way, or fly side by side, or follow at the same speed, go on as they are.
        v2 = (vrel * vrel_c).real
        t_star = np.where(v2 > 1e-12, (dz * vrel_c).real / np.maximum(v2, 1e-12), np.inf)
        miss = np.abs(dz - vrel * np.where(np.isfinite(t_star), t_star, 0.0))
        zh = u * h.conj()[:, None]  # real: cos(bearing of j from h); imag: h x u
        args = self._weight_args(e, closing, zh.real, miss, t_star)
        # Exact early exit (most ticks): no pair has every factor positive and no argument is
        # NaN, so every weight is 0 and the result is the `big.max() <= 0` branch's below.
        if _weighs_nothing(args, pair):
            self.side[:] = 0.0
            return theta.copy(), np.asarray(weight, dtype=float)
        # The factors' product in their order (a reduction over the outer axis multiplies
        # row after row: the same floats as f0 * f1 * f2 * f3 * f4, in one call).
        wgt = np.multiply.reduce(_smoothstep_into(args), axis=0)
        wgt *= pair
        big = wgt.max(axis=1)
        if big.max() <= 0.0:
            self.side[:] = 0.0
            return theta.copy(), np.asarray(weight, dtype=float)
        # The side to pass j on is the one i's motion relative to j already takes (vrel x u:
        # j left of the relative velocity -> keep it on the left, counter-clockwise). Where
        # that is unclear (|vrel x u| < ahead_sin: i closes straight on j), behind j: the
        # side whose orbit tangent runs against j's velocity, so a robot that has to cross
        # the lane of one flying beside it drops back and crosses behind it instead of being
        # carried along abeam; with j standing or head-on, to the right (counter-clockwise).
        cross = (u * vrel_c).imag / (np.abs(vrel) + 1e-12)
        ccw_along_j = (-1j * u * vel_j.conj()[None, :]).real / (np.abs(vel_j)[None, :] + 1e-12)
        tie = np.where(ccw_along_j > self.ahead_sin, -1.0, 1.0)
        fresh = np.where(np.abs(cross) < self.ahead_sin, tie, np.sign(cross))
        prev = self.side
        renew = (prev * cross < -self.side_hysteresis) | (prev == 0.0)
        side = np.where(renew, fresh, prev) * (wgt > 0.0)
        self.side = side
        g = self.k * e
        orbit = u * ((g - 1j * side) / np.sqrt(1.0 + g * g))
        m = (wgt * wgt * orbit).sum(axis=1)
        blended = h * (1.0 + 1e-9 - big) + big * (m / (np.abs(m) + 1e-300))
        return np.arctan2(blended.imag, blended.real), np.maximum(weight, big)


def _weighs_nothing(args: Array, pair: Array) -> bool:
    """True if no pair has all of `NeighbourField._weight_args`' arguments `(5, N, N)`
    positive (their minimum, NaN if one is, is not > 0) and none is NaN (their sum, in this
    order, is NaN then, or where +inf meets -inf): every weight is then exactly 0."""
    if ((args.min(axis=0) > 0.0) & pair).any():
        return False
    total = args[0] + args[1]
    total += args[2]
    total += args[3]
    total += args[4]
    return not np.isnan(total).any()


def escape_cones(obstacles: Obstacles, xy: Array, clearance: Array, tight_m: Array | float
                 ) -> tuple[Array, Array, Array]:
    """Per robot `(N,)`: how many obstacles it is tight against (its surface distance within
    `tight_m` (per robot, or one for all) of `clearance` (N,), the safety filter's distance
    r + d_margin, or inside it),
    the unit direction (complex) that opens its distance to all of them fastest (the
    bisector of the cone of directions with a positive component along every one of their
    outward normals), and that cone's half-width (rad; 0 or less: no direction opens them
    all). With fewer than two it is 1 (+x) and pi / 2.

    Below its distance the filter lets a robot only stop, turn, or move apart: in the mouth
    of a gap too narrow for it, tight against both sides, only the headings inside this cone
    move it (tools/scenarios.py hard mission 108: a cone 24 degrees wide, that neither the
    field nor the filter's turn bias ever aimed the robot into).
    """
    n = len(xy)
    if obstacles.n == 0:
        return np.zeros(n, dtype=int), np.ones(n, dtype=complex), np.full(n, 0.5 * np.pi)
    u, s = obstacles._nearest_rows(_as_xy(xy))
    tight = (s - np.asarray(clearance, dtype=float)[:, None]
             < np.reshape(np.asarray(tight_m, dtype=float), (-1, 1)))
    count = tight.sum(axis=1)
    several = count >= 2
    if not several.any():  # the usual case: every row takes the defaults below
        return count, np.ones(n, dtype=complex), np.full(n, 0.5 * np.pi)
    out = np.where(tight, -u, 0.0)  # outward normals of the tight ones
    mean = out.sum(axis=1)
    first = out[np.arange(n), tight.argmax(axis=1)]
    size = np.abs(mean)
    ref = np.where(size > 1e-9, mean / np.maximum(size, 1e-300), first)
    ref = np.where(count > 0, ref, 1.0)
    off = np.angle(out * ref.conj()[:, None])  # each normal's angle from the reference
    hi = np.where(several, np.where(tight, off, -np.inf).max(axis=1), 0.0)
    lo = np.where(several, np.where(tight, off, np.inf).min(axis=1), 0.0)
    half = np.where(several, 0.5 * (np.pi - (hi - lo)), 0.5 * np.pi)
    way = np.where(several, ref * np.exp(0.5j * (hi + lo)), 1.0)
    return count, way, half


def steer_to_heading(
    out: ControlOutput, poses: Array, theta_new: Array, weight: Array, k_theta: float = 3.0,
    aligned: Array | None = None,
) -> tuple[Array, Array]:
    """Commands that follow the blended heading, from the path controller's own output.

    The path law's turn rate is dtheta_d/dt - k_theta e_theta; its feed-forward part
    (out.w + k_theta out.e_theta) is kept with weight (1 - weight) and the feedback is taken
    on the blended heading instead, so with weight 0 this returns exactly (out.v, out.w). The
    forward speed is scaled by cos of the new heading error where the obstacle field rules,
    so a robot turns onto its orbit before it drives along it. `k_theta` must be the
    controller's. `aligned` (N,) bool: robots whose field share runs at `out.v_aligned`, the
    law's speed as if headed along its path's field, where that is the larger and they drive
    forwards (the avoidance stage's, for robots held a while: the law's own speed, cut by
    the heading error the field causes, had them crawl round posts).
    """
    err = wrap(poses[:, 2] - theta_new)
    w = (1.0 - weight) * (out.w + k_theta * out.e_theta) - k_theta * err
    v = out.v * (1.0 - weight + weight * np.maximum(np.cos(err), 0.0))
    if aligned is not None and out.v_aligned is not None and aligned.any():
        # The field's share at the speed once aligned, where that is the larger, for robots
        # driving forwards.
        fast = aligned & (out.v >= 0.0) & (out.v_aligned > out.v)
        v_fast = out.v * (1.0 - weight) + out.v_aligned * weight * np.maximum(np.cos(err), 0.0)
        v = np.where(fast, v_fast, v)
    return v, w


class SafetyFilter:
    """Hard minimum distance between robots and from obstacles, after the controller.

    d_min is r_i + r_j + d_margin between robots i and j (centre to centre) and r_i + d_margin
    from robot centre to obstacle surface; d_margin has to cover the pose noise. The model is the
    unicycle holding (v, w) for `horizon_s` = T. Along the unit vector u from robot i to a
    neighbour (or to an obstacle's nearest point), i's approach over any t <= T is at most
    T |v| c_max, with c_max the largest cos between u and its travel direction over the turn it
    makes in T (1 if the turn sweeps across u). Since a distance is never less than its
    projection on u (and, for a convex obstacle, on its normal), the distance stays above d_min
    over the whole horizon if each robot's approach stays within its share of the slack
    s = d - d_min: i's forward speed is scaled by the smallest share / approach over its
    constraints. A pair already closer than d_min gets no slack: each may only stop, turn, or
    move apart. Robots moving away from everything near are never slowed; turning is never
    limited; saturating (v, w) together afterwards (DriveBases.saturate) keeps the guarantee,
    and so does any tick shorter than T.

    Shares: a robot whose neighbour does not close on it gets the whole slack. When both
    close, the one with higher priority gets 1 - yield_share and the other yields with
    yield_share; default priority is the index (the lower index yields), or pass a priority
    array (e.g. how far each robot is behind its slot, so the laggard goes first).

    Deadlocks: a robot slowed to a fraction f of its speed has its turn rate blended as
    f w + (1 - f) w_bias, turning away from the constraint that binds it (to its right unless
    that constraint is clearly to its right, so two robots head-on both turn right and slide
    past each other) until it moves tangentially. There is no bias when the binding neighbour
    drives away from the robot: that is following, which resolves itself, and turning away
    would keep the follower from crossing behind it. The bias is chosen on the commands as
    given, then the speed limits are computed again with the turn rates as sent, so the
    guarantee is for the commands returned. Nor is there a bias for a robot leaving: the
    heading it steers for (`apply`'s `heading`) does not close on the binding constraint and
    it already turns toward it at least as fast as the bias would; biased, a robot sent back
    out of a gap at a wall's corner was turned back into it each time its turn swept across
    the post, and stayed. Against a constraint that stands (a post, a wall, a lost robot), a
    robot driving forwards whose steered-for heading closes on it less than its travel does
    now is biased toward that heading, the way the field turns it, not to its right: biased
    away from the field's turn, a robot in a pocket by a post and a lost robot had its turn
    flip sign every other tick for seconds (`toward_field`; two robots that both move keep
    the right-hand rule, which is what lets them slide past each other).

    `nearest`: the nearest-point memo to share with the `ObstacleField` of the same ticks
    (`NearestShare`), so that poses the field has just taken are not measured again.
    """

    def __init__(
        self,
        radius: Array,
        d_margin: float = PAIR_MARGIN_M,
        horizon_s: float = 0.3,
        turn_bias: float = 1.5,
        yield_share: float = 0.25,
        ahead_sin: float = 0.26,
        leaving_turn: bool = True,
        toward_field: bool = True,
        nearest: NearestShare | None = None,
    ) -> None:
        if d_margin < 0 or horizon_s <= 0 or not 0.0 <= yield_share <= 0.5:
            raise ValueError("expected d_margin >= 0, horizon_s > 0 and 0 <= yield_share <= 0.5")
        self.radius = np.asarray(radius, dtype=float).reshape(-1)
        self.d_margin = float(d_margin)
        self.horizon_s = float(horizon_s)
        self.turn_bias = float(turn_bias)
        self.yield_share = float(yield_share)
        self.ahead_sin = float(ahead_sin)
        # False biases a leaving robot's turn like any other (comparisons; see `apply`).
        self.leaving_turn = bool(leaving_turn)
        # False biases a robot held by a standing constraint to its right, whatever heading it
        # steers for (comparisons; see `apply`).
        self.toward_field = bool(toward_field)
        n = len(self.radius)
        self.pair_min = self.radius[:, None] + self.radius[None, :] + self.d_margin
        self._rows = np.arange(n)
        self._inv_share_by_index = self._shares(self._rows.astype(float))
        # The last priority's shares, by its bytes: the supervisor's priority changes only
        # when the passing order does, so most ticks reuse them.
        self._share_key: bytes | None = None
        self._share_cache = self._inv_share_by_index
        self._obstacle_key: tuple[bytes, bytes] | None = None
        # The obstacles' nearest-point memo, shared with the field of the same tick if given.
        self._nearest = NearestShare() if nearest is None else nearest
        self._set_obstacles(Obstacles(None, None, self._nearest))
        # Per robot, after `apply`: the column (the N robots, then the obstacles: circles,
        # then rectangles) of the constraint that limited its speed, -1 if none did; and
        # whether that constraint stands (an obstacle, or a robot not flown).
        self._unbound = np.full(n, -1)  # never written into
        self._nobody = np.zeros(n, dtype=bool)  # never written into
        self.binding = self._unbound
        self.bound_by_standing = self._nobody

    def _set_obstacles(self, obs: Obstacles) -> None:
        """Precompute d_min for every constraint column: the N robots first, then the K
        obstacles, with -inf on the diagonal so that a robot's slack to itself is +inf."""
        n = len(self.radius)
        self._obstacles = obs
        eye = np.eye(n, obs.n + n)
        obstacle_min = (self.radius + self.d_margin)[:, None] + obs.rad
        self._min_all = np.where(eye > 0, -np.inf, np.concatenate([self.pair_min, obstacle_min], 1))
        self._eye = eye
        # `_geometry`'s fallbacks, which depend on the layout only: the coincident robots'
        # +-x (sign of column less row) and the robots' distances from obstacle surfaces.
        self._coincident_sign = np.sign(np.arange(n + obs.n)[None, :]
                                        - self._rows[:, None]).astype(float)
        self._clearance = (self.radius + self.d_margin)[:, None]
        # For `_safety_quiet`: d_min per robot and constraint, and the obstacles' boxes.
        self._min_py = self._min_all.tolist()
        lo, hi = obs.lo[0].tolist(), obs.hi[0].tolist()
        self._boxes = [(a[0], a[1], b[0], b[1]) for a, b in zip(lo, hi, strict=True)]
        self._gated = bool(np.all(np.abs(obs.lo) < _XY_MAX) and np.all(np.abs(obs.hi) < _XY_MAX))

    def _shares(self, prio: Array) -> Array:
        """`(N, N)` 1 / (robot i's share of a pair's slack when both close), by priority."""
        first = prio[:, None] > prio[None, :]
        share = np.where(first, 1.0 - self.yield_share, self.yield_share)
        return 1.0 / np.maximum(share, 1e-300)

    def _shares_for(self, priority: Array) -> Array:
        """`_shares` of this priority (ties broken by index), kept until the priority changes."""
        key = priority.tobytes()
        if key != self._share_key:
            self._share_cache = self._shares(priority + 1e-9 * self._rows)
            self._share_key = key
        return self._share_cache

    def _obstacles_for(self, circles: Array | None, rects: Array | None) -> None:
        """Use these obstacles; rebuilt (and validated) only when their numbers change."""
        c = _EMPTY3 if circles is None else np.asarray(circles, dtype=float)
        r = _EMPTY4 if rects is None else np.asarray(rects, dtype=float)
        key = (c.tobytes() + bytes(c.shape), r.tobytes() + bytes(r.shape))
        if key != self._obstacle_key:
            self._set_obstacles(Obstacles(c, r, self._nearest))
            self._obstacle_key = key

    def _geometry(self, poses: Array) -> tuple[Array, Array]:
        """conj(u) toward every neighbour and obstacle `(N, N + K)`, and max(d - d_min, 0)."""
        z = poses[:, :2].view(np.complex128)[:, 0]
        dz = z[None, :] - z[:, None]
        obs = self._obstacles
        memo = None
        if obs.n:
            memo = obs._memo(poses)
            dz = np.concatenate((dz, memo.z), axis=1)
        d = np.abs(dz)
        slack = d - self._min_all
        denom = d + self._eye  # 1 on the diagonal, where dz = 0 gives u = 0
        if denom.min() >= 1e-12:
            return dz.conj() / denom, np.maximum(slack, 0.0)
        # Coincident robots: fall back to +-x, antisymmetric so that u_ji = -u_ij; a robot
        # inside an obstacle's box: the obstacle's own nearest-edge rule (the memo's: the
        # field's, most ticks).
        n = len(z)
        same = denom < 1e-12
        u = np.where(same, self._coincident_sign, dz / np.where(same, 1.0, denom))
        if memo is not None:
            uo, so = memo.nearest(obs)
            u[:, n:] = uo
            slack[:, n:] = so - self._clearance
        return u.conj(), np.maximum(slack, 0.0)

    def _safety_quiet(self, poses: Array, v0: Array, w0: Array, inv_share: Array) -> bool:
        """True if `apply` certainly returns the commands unchanged: for every robot and
        constraint, need / room (`_overrun`, share included) is certainly at most 1.

        A robot standing (v = 0) needs nothing anywhere, exactly. Otherwise a constraint
        whose room is at least the robot's whole reach (times its share) passes at once; the
        rest take cmax on Python floats, and the pair's share only where both may close.
        Conservative as `ObstacleField._field_quiet`: False when not sure.
        """
        n = len(self.radius)
        if poses.ndim != 2 or poses.shape[0] != n or v0.shape != (n,) or w0.shape != (n,):
            return False
        rows = poses.tolist()
        vs, ws = v0.tolist(), w0.tolist()
        t_h = self.horizon_s
        bot = []  # per robot: x, y, travel direction, half its turn over T, its reach
        for row, v, w in zip(rows, vs, ws, strict=True):
            x, y, th = row[0], row[1], row[2]
            if not (abs(x) < _XY_MAX and abs(y) < _XY_MAX and abs(th) < _ANGLE_MAX
                    and abs(v) < _SPEED_MAX and abs(w) < _RATE_MAX):
                return False
            bot.append((x, y, th + math.pi if math.copysign(1.0, v) < 0.0 else th,
                        (0.5 * t_h) * w, abs(v) * t_h))
        shares: list[list[float]] | None = None
        boxes = self._boxes
        for i, (xi, yi, travel, half, reach) in enumerate(bot):
            if reach == 0.0:
                continue  # need = cmax * 0 = +-0 everywhere: ratio +-0
            mins = self._min_py[i]
            # Room beyond reach * (1 + 1e-6) + 1e-6 is certainly enough (rounding: 1e-10 m).
            grow = reach * (1.0 + 1e-6) + 1e-6
            for j, (xj, yj, travel_j, half_j, reach_j) in enumerate(bot):
                if j == i:
                    continue
                if shares is None:
                    shares = inv_share.tolist()
                mult = shares[i][j]
                dx, dy = xj - xi, yj - yi
                far = mins[j] + grow * mult
                if dx >= far or dx <= -far or dy >= far or dy <= -far:
                    continue  # even its whole reach, at its smaller share, fits
                d = math.hypot(dx, dy)
                room = (d - mins[j]) * (1.0 - _TOL) - _TOL * (1.0 + d)
                if reach * mult * (1.0 + _TOL) <= room:
                    continue
                if d < 1e-6:
                    return False
                cm = _cmax(travel, dx, dy, half)
                if cm < -_TOL:
                    continue  # moving away: a negative need
                if reach_j == 0.0 or _cmax(travel_j, -dx, -dy, half_j) < -_TOL:
                    mult = 1.0  # j does not close on i: i has the whole room
                if (cm + _TOL) * reach * mult * (1.0 + _TOL) <= room:
                    continue
                return False
            for k, (lx, ly, hx, hy) in enumerate(boxes):
                far = mins[n + k] + grow
                if xi <= lx - far or xi >= hx + far or yi <= ly - far or yi >= hy + far:
                    continue  # the box grown by the reach does not hold the robot
                ox = min(max(xi, lx), hx) - xi
                oy = min(max(yi, ly), hy) - yi
                d = math.hypot(ox, oy)
                room = (d - mins[n + k]) * (1.0 - _TOL) - _TOL * (1.0 + d)
                if reach * (1.0 + _TOL) <= room:
                    continue
                if d < 1e-6:
                    return False
                cm = _cmax(travel, ox, oy, half)
                if cm < -_TOL or (cm + _TOL) * reach * (1.0 + _TOL) <= room:
                    continue
                return False
        return True

    def _overrun(self, need: Array, inv_room: Array, inv_share: Array) -> Array:
        """need / room per robot/constraint: above 1 where the approach would eat into d_min.

        `inv_room` is 1 / (room + 1e-300). A pair where both robots close counts each one's
        room as its share only. Robots with room 0 (too close already) get a huge ratio
        wherever they approach at all, 0 where they stand or move tangentially and a negative
        one where they move away.
        """
        n = len(need)
        ratio = need * inv_room
        closing = need[:, :n] > 0.0
        # Multiplied where both close only: the same as by 1.0 elsewhere, without the where.
        pairs = ratio[:, :n]
        np.multiply(pairs, inv_share, out=pairs, where=closing & closing.T)
        return ratio

    def _turn_bias(self, uc_j: Array, z0_j: Array, th: Array, forward: Array, w0: Array,
                   standing: Array, heading: Array | None) -> tuple[Array, Array]:
        """Per robot, if the filter holds it: the turn rate of its bias, and whether it keeps
        its own turn instead. `uc_j` is conj(u) toward the constraint that binds it, `z0_j`
        that times its travel direction, `standing` whether that constraint stands (an
        obstacle or a robot not flown), `heading` the heading it steers for (`apply`)."""
        # Turn away: right (negative) unless the binding constraint is clearly on the right
        # (h x u = -Im z0_j < -ahead_sin).
        side = np.where(z0_j.imag > self.ahead_sin, self.turn_bias, -self.turn_bias)
        keep = np.zeros(len(th), dtype=bool)
        if heading is None or not (self.leaving_turn or self.toward_field):
            return side, keep
        steer_for = np.asarray(heading, dtype=float)
        zd = uc_j * np.exp(1j * steer_for)  # real: cos of the steered-for heading against u
        if self.leaving_turn:
            # Leaving: a held robot whose steered-for heading does not close on the binding
            # constraint (cos under ahead_sin: away from it, or along it; a robot the field
            # sends back out of a gap at a wall's corner) and that turns toward it at least
            # as fast as the bias would keeps its own turn: turning in place is always safe,
            # and that turn may sweep across the constraint on the way, where the bias turned
            # it back, tick after tick, its turn flipping sign (missions 191 and 197 of the
            # hard sweep). A robot turning slower (one standing head-on, or held on its orbit
            # at the filter's distance) is biased: that is what gets it moving.
            keep = (zd.real * forward < self.ahead_sin) & (np.abs(w0) >= self.turn_bias)
        if self.toward_field:
            # Toward the field: held by a constraint that stands, driving forwards, with the
            # steered-for heading closing on it less than its travel now, a robot is biased
            # toward that heading. Mission 27's r2, in the pocket between a post and a lost
            # robot, faced the lost one; the field sent it round under it (a turn of +4.5
            # rad/s across its bearing), the bias turned it back (-1.5), and the speed
            # `steer_to_heading` gives came and went at 90 degrees of heading error: the turn
            # flipped sign every other tick for 4 s.
            toward = wrap(steer_for - th)
            opens = ((zd.real * forward < z0_j.real) & (forward > 0.0) & standing
                     & (np.abs(toward) > 1e-3))
            side = np.where(opens, np.copysign(self.turn_bias, toward), side)
        return side, keep

    def apply(
        self,
        poses: Array,
        v: Array,
        w: Array,
        active: Array,
        circles: Array | None = None,
        rects: Array | None = None,
        priority: Array | None = None,
        heading: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """Filtered (v, w) and a flag per robot whose command the filter changed.

        `active` False marks a robot the loop does not command (lost, disabled): it is kept as
        an obstacle at its pose, standing still, and its command is returned as zero. A robot
        whose pose is not finite (NaN: not seen) is stopped too and is no obstacle to anyone.
        `priority` (N,): a larger value takes the larger share of the slack (default: index,
        ties broken by index). `heading` (N,): the heading each robot is steering for (the
        field's); a held robot whose desired travel leads away from the constraint that
        binds it keeps its own turn instead of the bias (default: none is known, the bias
        applies). Obstacles are validated and laid out again only when their numbers change,
        so passing the arena's arrays every tick costs nothing extra.
        """
        v_in = np.asarray(v, dtype=float)
        w_in = np.asarray(w, dtype=float)
        n = len(v_in)
        if n != len(self.radius):
            raise ValueError(f"expected {len(self.radius)} robots, got {n}")
        # Per robot: the constraint column that bound it (`binding`), -1 where none did.
        self.binding, self.bound_by_standing = self._unbound, self._nobody
        active = np.asarray(active, dtype=bool)
        poses = _as_xy(poses)
        if not np.isfinite(poses.sum()):
            # A robot with no pose (NaN) is stopped, and parked far away, out of everyone's way.
            known = np.isfinite(poses).all(axis=1)
            active = active & known
            far = np.column_stack([1e6 * (1.0 + self._rows), np.full((n, 2), 0.0)])
            poses = np.where(known[:, None], poses, far)
        v0 = v_in * active
        w0 = w_in * active
        self._obstacles_for(circles, rects)
        inv_share = (self._inv_share_by_index if priority is None
                     else self._shares_for(np.asarray(priority, dtype=float)))
        if n <= SMALL_TEAM and self._gated and self._safety_quiet(poses, v0, w0, inv_share):
            # The exits below (nobody's need comes to its room), without the (N, N + K) arrays.
            return v0, w0, (v0 != v_in) | (w0 != w_in)
        uc, room = self._geometry(poses)
        reach = np.abs(v0) * self.horizon_s
        # Fast exit: nobody can use up even a yielding share of its smallest slack.
        if (room.min(axis=1) * self.yield_share > reach).all():
            return v0, w0, (v0 != v_in) | (w0 != w_in)
        inv_room = 1.0 / (room + 1e-300)
        th = poses[:, 2]
        # Travel direction (heading, or heading + pi when reversing), against each u:
        # z0 = exp(i delta0), delta0 = travel angle - angle of u.
        forward = np.copysign(1.0, v0)  # +-1: the travel direction along the heading
        z0 = uc * (np.exp(1j * th) * forward)[:, None]
        reach = reach[:, None]

        def cmax_of(z0: Array, w: Array) -> Array:
            """The largest cos between u and the travel direction over the horizon, for rows
            of z0 turning at w (need = cmax * reach: the most i closes in T).

            Over the horizon the travel direction sweeps an arc of half-width |w| T / 2 about
            delta_m = delta0 + w T / 2; the largest cos on it is cos(max(|delta_m| - |w| T / 2,
            0)), 1 when the arc passes over u (any arc length, no special case for big turns).
            Computed in place in one array (the same floats, fewer temporaries).
            """
            half = (0.5 * self.horizon_s) * w
            zm = z0 * np.exp(1j * half)[:, None]
            mid = np.arctan2(zm.imag, zm.real)
            np.abs(mid, out=mid)
            np.subtract(mid, np.abs(half)[:, None], out=mid)
            np.maximum(mid, 0.0, out=mid)
            return np.cos(mid, out=mid)

        cmax = cmax_of(z0, w0)
        ratio = self._overrun(cmax * reach, inv_room, inv_share)
        worst = ratio.max(axis=1)
        if worst.max() <= 1.0:
            return v0, w0, (v0 != v_in) | (w0 != w_in)
        # Speed factor f = room / need of the binding constraint (within 1e-300 m of it).
        f = 1.0 / np.maximum(worst, 1.0)
        j = ratio.argmax(axis=1)
        # No bias behind a neighbour that drives away (its own need toward i is negative): that
        # is following, not a deadlock, and turning away would keep i from getting past it.
        receding = (j < n) & (ratio[np.minimum(j, n - 1), self._rows] < 0.0)
        standing = (j >= n) | ~active[np.minimum(j, n - 1)]  # an obstacle, or a robot not flown
        side, keep = self._turn_bias(uc[self._rows, j], z0[self._rows, j], th, forward, w0,
                                     standing, heading)
        w1 = w0 + np.where(receding | keep, 0.0, 1.0 - f) * (side - w0)
        # A row's cmax depends on its own turn rate only: the rows whose w1 has w0's bits
        # keep theirs, and only the turned ones (the limited robots, a few of the team) are
        # computed again (at 20 robots 15-20 us less, at 50 robots 40-60 us).
        turned = w1.view(np.int64) != w0.view(np.int64)
        if turned.all():
            cmax = cmax_of(z0, w1)
        elif turned.any():
            cmax[turned] = cmax_of(z0[turned], w1[turned])
        worst = self._overrun(cmax * reach, inv_room, inv_share).max(axis=1)
        # Room 0 (closer than d_min already) leaves a factor of about 1e-300: make it a stop.
        v1 = np.where(worst < 1e250, v0 / np.maximum(worst, 1.0), 0.0)
        limited = (v1 != v_in) | (w1 != w_in)
        bound = limited & (f < 1.0)
        self.binding = np.where(bound, j, -1)
        self.bound_by_standing = bound & standing
        return v1, w1, limited
