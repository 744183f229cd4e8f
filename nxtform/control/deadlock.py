"""Deadlock: the rule that says a robot has stopped getting to its slot, and the geometry of
its resolutions (docs/control.md, "Deadlock").

The rule: a robot that is flown, further than `off_slot_m` from its reference, whose
reference is reachable (not `pinned`: within a robot's radius of a wall, a post or the arena's
edge), and whose distance to that reference has not fallen by `progress_m` for `window_s`
seconds, is stalled. The state is two numbers per robot, the best distance since the last
progress and when it was reached; the caller keeps them (the supervisor) and this module only
computes. Everything is numpy over robots: no Python loop over them.

The resolutions' geometry lives here too: where on its own route (the track its slot has
swept over the last seconds) a robot can rejoin in a straight line, and the passing order
(arc length along the route: the column's order in a passage).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nxtform.control.avoidance import Obstacles
from nxtform.geometry import Array


@dataclass(frozen=True)
class DeadlockParams:
    """The detector's and the resolutions' settings (docs/control.md, "Deadlock")."""

    window_s: float = 4.0  # W: no progress for this long is a stall
    progress_m: float = 0.05  # X: progress is the distance to the reference falling by this
    off_slot_m: float = 0.10  # only robots further than this from their reference stall
    route_s: float = 40.0  # the route looked back over, for a rejoin point (time on the path)
    route_step_s: float = 0.25  # its sampling
    catch_up: float = 1.0  # a rejoined reference runs (1 + this) times the path's speed
    yield_s: float = 3.0  # the robot that yields drops back this far along its route
    yield_range_m: float = 0.6  # two stalled robots this close (centres) are neighbours
    replan_after: int = 3  # stalls without progress before the slot assignment is re-planned
    block_m: float = 0.03  # a neighbour this close to the safety filter's distance blocks
    sight_step_m: float = 0.04  # a line of sight is checked at points this far apart


def stalled(err: Array, best: Array, t_best: Array, t: float, watched: Array,
            params: DeadlockParams, en_route: Array | None = None
            ) -> tuple[Array, Array, Array]:
    """One tick of the rule: `(stalled, best, t_best)` per robot.

    `err` is each robot's distance to its reference, `best`/`t_best` the best distance since
    the last progress and its time, `watched` the robots the rule applies to (flown, not
    pinned), `en_route` those whose reference is a point on the way to their slot (a corner
    of the way round a wall), which are never at it: that point can be at the robot's feet
    (hard mission 191: a robot on the face of a closing post's box, routed to the point just
    outside it, restarted its window every tick and was never found). A robot not watched,
    or at its reference, restarts its window now.
    """
    err = np.asarray(err, dtype=float)
    routed = (np.zeros(len(err), dtype=bool) if en_route is None
              else np.asarray(en_route, dtype=bool))
    if len(err) <= SMALL_TEAM:
        return _small_stalled(err, best, t_best, t, watched, params, routed)
    calm = ~np.asarray(watched, dtype=bool) | ((err <= params.off_slot_m) & ~routed)
    progressed = calm | (err < best - params.progress_m)
    best = np.where(progressed, err, best)
    t_best = np.where(progressed, t, t_best)
    return (t - t_best >= params.window_s) & ~calm, best, t_best


# Up to this many robots `stalled` runs `_small_stalled` (Python floats): every tick, 6.5
# against 15 us at 4 robots on CPU time.
SMALL_TEAM = 8


def _small_stalled(err: Array, best: Array, t_best: Array, t: float, watched: Array,
                   params: DeadlockParams, routed: Array) -> tuple[Array, Array, Array]:
    """`stalled` robot by robot on Python floats: the same comparisons and choices, so the
    same states (tests/control/test_small_stalled.py)."""
    stall, best_out, t_out = [], [], []
    for e, b, tb, w, r in zip(err.tolist(), np.asarray(best, dtype=float).tolist(),
                              np.asarray(t_best, dtype=float).tolist(),
                              np.asarray(watched, dtype=bool).tolist(), routed.tolist(),
                              strict=True):
        calm = not w or (e <= params.off_slot_m and not r)
        progressed = calm or e < b - params.progress_m
        tb = t if progressed else tb
        best_out.append(e if progressed else b)
        t_out.append(tb)
        stall.append(t - tb >= params.window_s and not calm)
    return (np.array(stall, dtype=bool), np.array(best_out, dtype=float),
            np.array(t_out, dtype=float))


def pinned(obstacles: Obstacles, refs_xy: Array, radius: float) -> Array:
    """Robots whose reference point is closer than a robot's radius to an obstacle surface
    (the arena's edges count as walls): the arena, not a deadlock, keeps them off it."""
    if obstacles.n == 0:
        return np.zeros(len(refs_xy), dtype=bool)
    pts = np.ascontiguousarray(np.asarray(refs_xy, dtype=float)[:, :2])
    if radius > 1e-9:
        # The surface distance without the unit vectors `nearest` also builds: the same
        # verdict. Where every point is outside every box (d > 1e-12) it is `nearest`'s own
        # d - rad. A point within 1e-12 of a box, which `nearest` gives minus its depth,
        # gets d - rad <= 1e-12 here and at most about 1e-12 - rad there: both under a
        # radius above 1e-9, so its row is pinned either way.
        return (np.abs(obstacles.offsets(pts)) - obstacles.rad).min(axis=1) < radius
    return obstacles.nearest(pts)[1].min(axis=1) < radius


def clear_sight(obstacles: Obstacles, start: Array, ends: Array, radius: float,
                step_m: float) -> Array:
    """Which of the points `ends` `(K, 2)` a robot of `radius` at `start` `(2,)` can reach in
    a straight line: every point of the segment, checked `step_m` apart, and the end itself,
    keep `radius` from every obstacle."""
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    if obstacles.n == 0 or len(ends) == 0:
        return np.ones(len(ends), dtype=bool)
    reach = float(np.max(np.hypot(*(ends - start).T), initial=0.0))
    f = np.linspace(0.0, 1.0, max(2, int(np.ceil(reach / step_m)) + 1))
    pts = start[None, None, :] + f[None, :, None] * (ends - start)[:, None, :]  # (K, S, 2)
    flat = np.ascontiguousarray(pts.reshape(-1, 2))
    gap = obstacles.nearest(flat)[1].min(axis=1).reshape(len(ends), len(f))
    # The start itself may be inside the margin (a robot pressed against a wall).
    return (gap[:, 1:] >= radius).all(axis=1)


def rejoin_lag(obstacles: Obstacles, robot_xy: Array, route_xy: Array, lags: Array,
               radius: float, step_m: float) -> float | None:
    """How far back in time along its route `route_xy` `(K, 2)` (its slot at `lags` `(K,)`
    seconds ago, ascending from 0) a robot at `robot_xy` should rejoin: the most recent point
    it can reach in a straight line (0: its reference itself), None when none is."""
    ok = clear_sight(obstacles, np.asarray(robot_xy, dtype=float)[:2], route_xy, radius,
                     step_m)
    if not ok.any():
        return None
    return float(lags[int(np.argmax(ok))])


def passing_order(along: Array, lag: Array, speed: float) -> Array:
    """Each robot's place along the route (m, larger is further ahead): its slot's offset
    along the path less the distance its reference has been held back. The safety filter's
    priority: in a passage the robot ahead in the column goes first."""
    return np.asarray(along, dtype=float) - abs(speed) * np.asarray(lag, dtype=float)


def yielders(poses: Array, stall: Array, order: Array, range_m: float) -> Array:
    """Per robot `(N,)`: the stalled neighbour within `range_m` that is further ahead in the
    passing order and that this stalled robot gives way to (the nearest such), or -1."""
    xy = np.asarray(poses, dtype=float)[:, :2]
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    pair = stall[:, None] & stall[None, :] & (d < range_m) & ~np.eye(len(xy), dtype=bool)
    ahead = pair & (order[None, :] > order[:, None])
    return np.where(ahead.any(axis=1), np.where(ahead, d, np.inf).argmin(axis=1), -1)


def blockers(poses: Array, refs: Array, stall: Array, present: Array, order: Array,
             reach_m: float) -> Array:
    """Per robot `(N,)` bool: a present robot that is in the way of a stalled one and behind
    it in the passing order, so it makes way. In the way: its centre within `reach_m` of the
    stalled robot's (the safety filter's distance and `block_m`: it is what holds the
    stalled robot) and on the stalled robot's side toward its reference. `refs` `(N, 5)`
    are the references (x, y, heading, v, w). Only where dropping back along its own route
    (against its reference's direction of travel) does not close on the stalled robot:
    one that would back into it (a robot trying to pass a team from behind) stays.

    The robot held is the one ahead in the passing order; the one holding it may be on its
    slot, not stalled at all (a robot parked at a corridor's mouth, with a wall's corner or a
    post on the other side of the way: missions 191 and 197 of the hard sweep), so giving way
    between stalled robots alone never moved it.
    """
    xy = np.asarray(poses, dtype=float)[:, :2]
    dz = xy[None, :, :] - xy[:, None, :]  # (i, j): from stalled i to j
    d = np.hypot(dz[..., 0], dz[..., 1])
    refs = np.asarray(refs, dtype=float)
    to_ref = refs[:, :2] - xy
    ahead = (dz * to_ref[:, None, :]).sum(axis=-1) > 0.0
    # j's way back along its route, against its reference's travel
    back = -np.copysign(1.0, refs[:, 3])[:, None] * np.column_stack(
        [np.cos(refs[:, 2]), np.sin(refs[:, 2])])
    clear = (-dz * back[None, :, :]).sum(axis=-1) <= 0.0  # (i, j): j backing off closes on i?
    pair = (stall[:, None] & present[None, :] & ~stall[None, :] & (d < reach_m) & ahead
            & clear & (order[None, :] < order[:, None]) & ~np.eye(len(xy), dtype=bool))
    return pair.any(axis=0)
