"""Time one controller tick for 1 to 100 robots, against a per-robot Python loop baseline.

A tick here is what the loop does between a pose reading and the powers: slot references for
the formation, the vector-field law, saturation and wheel power. The baseline computes the same
law robot by robot with `math` (as a straightforward port would); both results are compared
so the figures are for the same work.

    python tools/bench_control.py [--repeat 2000] [--cpu]

The avoidance layer (obstacle field + safety filter, tools/bench_avoidance.py's busy scene)
is timed for 4, 20 and 50 robots too, against the usual alternative: a barrier-certificate
quadratic program over all pairs (as the Robotarium's `si_barrier_cert`), solved here with
scipy's SLSQP on the same scene.

The free-space look-ahead (nxtform.control.freespace, the verdict over the corridor arena for
[wedge, column] at every spacing) is timed for 4, 20 and 50 robots too, as a flight calls it
(a period apart, so each call weighs the present and the grid's new instants, the others kept),
against one verdict's instants all computed slot by slot in plain Python (both compared). It
runs every `period_s` (0.2 s, every 6th tick at 30 Hz), so its cost per tick is a sixth of a
call.

The deadlock check (the supervisor's per-tick rule, nxtform.control.deadlock: the references
with any held back, which are pinned by the arena, the progress window) is timed for 4, 20 and
50 robots on the same arena, a tick with nobody stalled (the usual one) and a tick that
resolves a stall (a rejoin: the route sampled and the lines of sight checked, rare); the row
adds the look-ahead's share per tick to the check (the goal: under 0.5 ms at 20 robots).
The references (computed once a tick by the deadlock check, reused by the loop) are timed
with the routes round walls (every robot's way to its reference tested against the walls,
one robot routed through the passage) and without, in the same run; both as a tick's first
call at its time (the path's state and the slots the supervisor keeps are dropped first).

The whole per-tick stack is timed for 4, 20 and 50 robots as the loop runs it: `Flight.tick`
as `fly --sim direct` builds it (the corridor arena, wedge then column, avoidance on), each
robot near its slot, the telemetry writers off: the supervisor's update (with the look-ahead
every 6th tick and the deadlock check), the prediction, the references, the law, the
avoidance stage, the saturation, the safety filter, the powers. Its parts (law, avoidance,
look-ahead, deadlock check, the rest) are read in the same ticks, and the barrier QP is timed
on the team's poses in the same run (the goals: 4 robots under 0.2 ms; at least 5x faster
than the QP at every N: the run prints what 5x the QP's speed leaves for the whole stack,
beside the law alone, in the stack and as the plain-Python loop of the first rows).
`--cpu` reads every figure on the process's CPU time instead of wall time: on a machine whose
cores other jobs share it leaves out the waits for a core. BLAS runs one thread
(OPENBLAS_NUM_THREADS, unless set): the stack runs on one core, and so the QP.

Last line: {"bench": "control", "us_per_tick": {...}, "baseline_us_per_tick": {...},
            "avoidance_ms_per_tick": {...}, "qp_baseline_ms_per_tick": {...},
            "lookahead_ms_per_call": {...}, "lookahead_loop_ms_per_call": {...},
            "deadlock_ms_per_tick": {...}, "deadlock_resolve_ms": {...},
            "lookahead_plus_deadlock_ms_per_tick": {...},
            "references_routes_ms_per_call": {...}, "references_no_routes_ms_per_call": {...},
            "stack_ms_per_tick": {...}, "stack_parts_ms_per_tick": {"law": {...}, ...},
            "stack_qp_ms_per_tick": {...}, "qp_over_stack": {...}, "busy_qp_over_stack": {...},
            "five_x_qp_budget_ms_per_tick": {...},
            "clock": "wall" | "cpu"}
"""

from __future__ import annotations

import os

# One BLAS thread, before numpy loads: nxtform's stack runs on one core, and the QP's solver
# with a thread per core spun on cores other jobs held (its 50-robot figure went from 15 ms
# to 70-2400 ms a call, and its 20-robot one from 0.8 to 4-8 ms, on a loaded machine).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import functools
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.reference import CirclePath
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases, MotorCalibration
from nxtform.reading import PoseReading

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_avoidance  # the avoidance scene and its tick


def vector_tick(ctrl, bases, motors, wheel_max, path, slots, poses, t):
    refs = slot_states(path.state(t), slots)
    out = ctrl.compute(poses, refs)
    v, w, _ = bases.saturate(out.v, out.w, wheel_max, 0.35)
    return motors.powers(bases.wheel_speeds(v, w))


def loop_tick(ctrl, radius, track, gain, dead, path, slots, poses, t):
    """The same tick, one robot at a time in plain Python."""
    tg = path.state(t)
    out = []
    for i in range(len(poses)):
        a, lat = slots[i]
        c, s = math.cos(tg.theta), math.sin(tg.theta)
        rx, ry = tg.x + c * a - s * lat, tg.y + s * a + c * lat
        u, q = tg.v - tg.w * lat, tg.w * a
        rv = math.hypot(u, q)
        rth = tg.theta + (math.atan2(q, u) if rv > 1e-6 else 0.0)
        rw = tg.w
        x, y, th = poses[i]
        ex, ey = x - rx, y - ry
        cr, sr = math.cos(rth), math.sin(rth)
        dx, dy = cr * ex + sr * ey, -sr * ex + cr * ey
        k = rw / rv if abs(rv) > 1e-6 else 0.0
        aa, bb = k * dx, 1 - k * dy
        d = math.hypot(aa, bb)
        tau = math.atan2(aa, bb)
        e_y = (2 * dy - k * (dx * dx + dy * dy)) / (1 + d)
        th_d = rth + tau - math.atan(ctrl.k_r * e_y)
        s_arc = tau / k if abs(k) > 1e-9 else dx
        cq = math.cos(th - rth - tau)
        v = d * (rv - ctrl.k_l * s_arc) * cq / max(cq * cq, ctrl.cos_floor**2)
        off = min(1.0, abs(e_y) / ctrl.creep_offset_m)
        v = max(v, rv * (ctrl.creep + (1 - ctrl.creep) * off))
        e_th = (th - th_d + math.pi) % (2 * math.pi) - math.pi
        g = ctrl.k_r / (1 + (ctrl.k_r * e_y) ** 2)
        ddx = v * math.cos(th - rth) - rv + rw * dy
        ddy = v * math.sin(th - rth) - rw * dx
        dth = rw + (k * bb / d**2 + g * aa / d) * ddx + (k * aa / d**2 - g * bb / d) * ddy
        w = dth - ctrl.k_theta * e_th
        wl, wr = (v - 0.5 * track * w) / radius, (v + 0.5 * track * w) / radius
        top = math.radians((100 - dead) * gain)
        scale = min(1.0, top / max(abs(wl), abs(wr), 1e-12), 0.35 / max(abs(v), 1e-12))
        powers = []
        for wheel in (wl * scale, wr * scale):
            dps = math.degrees(wheel)
            p = 0 if abs(dps) < 2.0 else math.copysign(dead + abs(dps) / gain, dps)
            powers.append(int(max(-100, min(100, round(p)))))
        out.append(powers)
    return np.array(out)


def qp_barrier(poses, v, d_min: float, gamma: float = 100.0):
    """The barrier-certificate QP: the single-integrator velocities closest to the nominal
    ones (speed v along each heading) with dh/dt >= -gamma h for h = |p_i - p_j|^2 - d^2."""
    from scipy.optimize import minimize

    n = len(poses)
    x = poses[:, :2]
    u_nom = np.stack([v * np.cos(poses[:, 2]), v * np.sin(poses[:, 2])], axis=1).ravel()
    i, j = np.triu_indices(n, 1)
    dx = x[i] - x[j]
    h = np.einsum("ij,ij->i", dx, dx) - d_min**2
    jac = np.zeros((len(i), 2 * n))
    rows = np.arange(len(i))
    for k in range(2):
        jac[rows, 2 * i + k] = 2 * dx[:, k]
        jac[rows, 2 * j + k] = -2 * dx[:, k]
    cons = {"type": "ineq", "fun": lambda u: jac @ u + gamma * h, "jac": lambda u: jac}
    res = minimize(lambda u: float(np.sum((u - u_nom) ** 2)), u_nom,
                   jac=lambda u: 2 * (u - u_nom), constraints=[cons], method="SLSQP")
    return res.x


def avoidance_figures(repeat: int) -> tuple[dict[str, float], dict[str, float]]:
    """ms a tick for 4, 20, 50 robots: nxtform's avoidance layer and the QP baseline."""
    from nxtform.control.avoidance import NearestShare, ObstacleField, SafetyFilter

    rng = np.random.default_rng(0)
    ours: dict[str, float] = {}
    qp: dict[str, float] = {}
    for n in (4, 20, 50):
        radius = np.full(n, 0.09)
        share = NearestShare()  # as the avoidance stage shares one
        field = ObstacleField(bench_avoidance.CIRCLES, bench_avoidance.RECTS, radius,
                              nearest=share)
        safety = SafetyFilter(radius, nearest=share)
        poses, v, w = bench_avoidance.scene(n, rng)
        active = np.ones(n, dtype=bool)
        theta_d = poses[:, 2] + rng.normal(0.0, 0.1, n)

        def tick(poses=poses, v=v, w=w, active=active, theta_d=theta_d, field=field,
                 safety=safety):
            field.blend(poses, theta_d)
            return safety.apply(poses, v, w, active, bench_avoidance.CIRCLES,
                                bench_avoidance.RECTS)

        ours[str(n)] = round(time_it(tick, repeat) / 1e3, 4)
        qp[str(n)] = round(
            time_it(functools.partial(qp_barrier, poses, v, 0.21), max(5, repeat // 200)) / 1e3,
            3,
        )
        print(f"{n:4d} robots: avoidance {ours[str(n)]:8.4f} ms/tick, barrier QP (SLSQP) "
              f"{qp[str(n)]:8.3f} ms/tick")
    return ours, qp


def lookahead_loop(space, targets, offsets):
    """The look-ahead's hard part (bounds, walls, corridor flanks), one point at a time."""
    b, q = space.bounds, space.q
    worst = []
    for cand in offsets:
        w = -math.inf
        for tx, ty, th in targets:
            c, sn = math.cos(th), math.sin(th)
            for a, lat in cand:
                x, y = tx + c * a - sn * lat, ty + sn * a + c * lat
                v = max(b[0] + q - x, x - (b[2] - q), b[1] + q - y, y - (b[3] - q))
                for r in space.rects:
                    dx, dy = max(r[0] - x, x - r[2]), max(r[1] - y, y - r[3])
                    sd = math.hypot(max(dx, 0.0), max(dy, 0.0)) + min(max(dx, dy), 0.0)
                    v = max(v, q - sd)
                w = max(w, v)
        worst.append(w)
    return np.array(worst)


def lookahead_figures(repeat: int) -> tuple[dict[str, float], dict[str, float]]:
    """ms per call for 4, 20, 50 robots: the look-ahead's verdict and a plain-Python loop."""
    from nxtform.config import load_arena
    from nxtform.control.choice import FormationChooser, candidate_set
    from nxtform.control.formation import load_formations
    from nxtform.control.freespace import FreeSpace, target_samples
    from nxtform.control.reference import WaypointPath

    root = Path(__file__).resolve().parents[1]
    arena = load_arena(root / "tests/scenario/missions/corridor_arena.yaml")
    formations = load_formations(root / "configs/formations.yaml")
    path = WaypointPath([(0.4, 1.5), (3.35, 1.5), (3.35, 2.6)], 0.12)
    space = FreeSpace(arena, 0.09)
    ours: dict[str, float] = {}
    loop: dict[str, float] = {}
    for n in (4, 20, 50):
        cs = candidate_set(formations, ["wedge", "column"], n, 0.09, space)
        chooser = FormationChooser(space, path)
        v = chooser.verdict(10.0, cs)
        targets = target_samples(path, chooser.sample_times(10.0))
        if not np.allclose(np.maximum(v.lasting_m, -5), np.maximum(
                lookahead_loop(space, targets, cs.offsets), -5)):
            raise SystemExit("vectorised and loop look-ahead disagree")
        calls = itertools.count()

        def flight_call(chooser=chooser, cs=cs, calls=calls):
            # a flight's calls, a period apart over 20 s of the path and round again
            chooser.verdict(10.0 + 0.2 * (next(calls) % 100), cs)

        ours[str(n)] = round(time_it(flight_call, repeat // 4) / 1e3, 4)
        loop[str(n)] = round(time_it(functools.partial(lookahead_loop, space, targets,
                                                       cs.offsets), 3) / 1e3, 2)
        print(f"{n:4d} robots: look-ahead {ours[str(n)]:8.4f} ms/call ({len(cs.candidates)} "
              f"candidates x {len(targets)} instants; per tick at 1 call in 6: "
              f"{ours[str(n)] / 6:.4f} ms), Python loop {loop[str(n)]:8.2f} ms/call")
    return ours, loop


def deadlock_figures(repeat: int, look: dict[str, float]
                     ) -> tuple[dict[str, float], dict[str, float], dict[str, float]]:
    """ms for 4, 20, 50 robots: the deadlock check of a quiet tick, a tick that resolves one
    robot's stall (a rejoin), and the check plus the look-ahead's share of a tick."""
    from nxtform.config import load_arena
    from nxtform.control.formation import load_formations
    from nxtform.control.reference import WaypointPath
    from nxtform.runtime.supervisor import Supervisor

    root = Path(__file__).resolve().parents[1]
    arena = load_arena(root / "tests/scenario/missions/corridor_arena.yaml")
    formations = load_formations(root / "configs/formations.yaml")
    path = WaypointPath([(0.4, 1.5), (3.35, 1.5), (3.35, 2.6)], 0.12)
    rng = np.random.default_rng(1)
    quiet: dict[str, float] = {}
    resolve: dict[str, float] = {}
    both: dict[str, float] = {}
    for n in (4, 20, 50):
        sup = Supervisor(path, formations, "column", n, arena)
        poses = sup.slots(10.0)[:, :3] + rng.normal(0.0, 0.01, (n, 3))
        sup.update(10.0, poses, np.ones(n, dtype=bool))
        quiet[str(n)] = round(time_it(functools.partial(first_call, sup, sup._watch, 10.0,
                                                        poses), repeat) / 1e3, 4)
        one = np.arange(n) == 0
        stuck = poses.copy()
        stuck[0, :2] = (2.3, 2.2)  # beside the corridor's upper wall, its slot out of sight
        resolve[str(n)] = round(time_it(functools.partial(sup._resolve, 10.0, stuck, one),
                                        max(20, repeat // 50)) / 1e3, 3)
        both[str(n)] = round(quiet[str(n)] + look[str(n)] / 6, 4)
        print(f"{n:4d} robots: deadlock check {quiet[str(n)]:8.4f} ms/tick, a resolving tick "
              f"{resolve[str(n)]:7.3f} ms; look-ahead (1 call in 6) + check "
              f"{both[str(n)]:.4f} ms/tick")
        route_figures(sup, n, repeat)
    return quiet, resolve, both


ROUTES: dict[str, dict[str, float]] = {"with": {}, "without": {}}


def first_call(sup, fn, *args):
    """`fn(*args)` as a tick's first call at its time: the path's state and the slots the
    supervisor keeps for the last time asked dropped first (`time_it` repeats one time, where
    they would be kept from the second call on and flatter the figure)."""
    sup._target_kept = sup._slots_kept = None
    return fn(*args)


def route_figures(sup, n: int, repeat: int) -> None:
    """ms per `Supervisor.references` call on the corridor arena (the deadlock check's; the
    loop reuses them on the same tick, `tick_references`), with the routes round walls (the
    blocked test for every robot, one robot routed through the passage) and without them, in
    the same run."""
    poses = sup.slots(10.0)[:, :3].copy()
    poses[0, :2] = (2.3, 2.2)  # beside the corridor's upper wall, its slot beyond it
    sup._last_poses = poses
    with_routes = time_it(functools.partial(first_call, sup, sup.references, 10.0),
                          repeat) / 1e3
    routes, sup._routes = sup._routes, None
    without = time_it(functools.partial(first_call, sup, sup.references, 10.0), repeat) / 1e3
    sup._routes = routes
    ROUTES["with"][str(n)] = round(with_routes, 4)
    ROUTES["without"][str(n)] = round(without, 4)
    print(f"{n:4d} robots: references with routes round walls {with_routes:.4f} ms/call, "
          f"without {without:.4f} ms/call")


class _Replay:
    """The whole-stack tick's pose source and command sink: the reading for the next tick is
    set before it, outside the timed call (the tracker's work is not the stack's)."""

    def __init__(self, n: int) -> None:
        self.reading = PoseReading(np.zeros((n, 3)), 0.0, np.ones(n, dtype=bool))
        self._up = np.ones(n, dtype=bool)

    def read(self, t: float) -> PoseReading:
        return self.reading

    def send(self, powers, t: float) -> None:
        pass

    def up_mask(self):
        return self._up

    def stop_all(self) -> None:
        pass


# The clock every figure is read on: wall time (the default), or with --cpu the process's CPU
# time, which leaves out the time the process waits for a core shared with other jobs (the
# figures under load are then near the quiet machine's wall-clock ones; all threads counted,
# so a solver using several is not flattered).
CLOCK = [time.perf_counter]

STACK_DT = 1 / 30  # the loop's tick
STACK_SPAN_S = 20.0  # a flight is restarted after this much mission time (the wedge, its
# switch to the column before the corridor, the column into it)


def _stack_flight(n: int, arena, formations, path):
    """A Flight as `fly --sim direct` builds it (supervisor on the corridor arena, the
    vector-field law, the avoidance stage), fed by a `_Replay`; the look-ahead's period a
    hair under 0.2 s so that it runs on exactly every 6th tick (the loop's own 30 Hz ticks
    land on the 6th or the 7th, by float rounding)."""
    from nxtform.control.freespace import FreeSpaceParams
    from nxtform.runtime.avoidance_stage import AvoidanceStage
    from nxtform.runtime.flight import Flight, FlightParts
    from nxtform.runtime.supervisor import Supervisor

    radius = np.full(n, 0.09)
    sup = Supervisor(path, formations, "wedge", n, arena, "column", 0.09,
                     freespace=FreeSpaceParams(period_s=0.2 - 1e-6))
    replay = _Replay(n)
    ctrl = VectorFieldController()
    parts = FlightParts(supervisor=sup, controller=ctrl,
                        bases=DriveBases(np.full(n, 0.028), np.full(n, 0.12)),
                        motors=MotorCalibration.nominal(n), source=replay, sink=replay,
                        avoidance=AvoidanceStage(radius, arena, ctrl.k_theta))
    return Flight(parts, [f"r{i}" for i in range(n)], 0.0), sup, replay


STACK_PARTS = ("law", "avoidance", "look-ahead", "deadlock check")


def _timed_parts(flight, sup, spent: dict[str, float]) -> None:
    """Wrap the calls a tick makes for each part of the stack so that their time adds up in
    `spent` (seconds): the law (`compute`), the avoidance stage (`steer`, `guard`), the
    look-ahead (the supervisor's `_choose`) and the deadlock check (`_watch`, its references
    included). The rest of a tick (the roster, the prediction, the loop's references, the
    saturation, the powers, the tick's record) is the whole less these."""
    def timed(obj, name: str, part: str) -> None:
        inner = getattr(obj, name)

        def call(*args, **kwargs):
            t0 = CLOCK[0]()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[part] += CLOCK[0]() - t0
        setattr(obj, name, call)

    timed(flight.p.controller, "compute", "law")
    timed(flight.p.avoidance, "steer", "avoidance")
    timed(flight.p.avoidance, "guard", "avoidance")
    timed(sup, "_choose", "look-ahead")
    timed(sup, "_watch", "deadlock check")


def stack_figures(blocks: int) -> tuple[dict[str, float], dict[str, dict[str, float]],
                                        dict[str, float]]:
    """ms a tick for 4, 20, 50 robots of the whole per-tick stack as the loop runs it
    (`Flight.tick`: the supervisor's update with the look-ahead when due and the deadlock
    check, the prediction, the references, the law, the avoidance stage's field, the
    saturation, the safety filter, the powers; the telemetry writers off), on the corridor
    arena with each robot near its slot, its parts (`_timed_parts`, in the same ticks), and
    the barrier QP on the same poses (the team's, halfway through a flight).

    Each tick is timed alone (the next reading set outside the timing: the robots on their
    slots plus noise); a sample is 6 ticks in a row, so it holds one look-ahead; a figure
    is the median sample over 6."""
    from nxtform.config import load_arena
    from nxtform.control.formation import load_formations
    from nxtform.control.reference import WaypointPath

    root = Path(__file__).resolve().parents[1]
    arena = load_arena(root / "tests/scenario/missions/corridor_arena.yaml")
    formations = load_formations(root / "configs/formations.yaml")
    path = WaypointPath([(0.4, 1.5), (3.35, 1.5), (3.35, 2.6)], 0.12)
    rng = np.random.default_rng(2)
    ours: dict[str, float] = {}
    parts: dict[str, dict[str, float]] = {p: {} for p in (*STACK_PARTS, "rest")}
    qp: dict[str, float] = {}
    for n in (4, 20, 50):
        samples = np.empty((blocks, len(STACK_PARTS) + 1))
        noise = rng.normal(0.0, [0.01, 0.01, 0.05], (n, 3))
        spent = dict.fromkeys(STACK_PARTS, 0.0)
        k, got, mid = 0, -1, None
        flight = None
        while got < blocks:
            if flight is None or k * STACK_DT > STACK_SPAN_S:
                flight, sup, replay = _stack_flight(n, arena, formations, path)
                _timed_parts(flight, sup, spent)
                k = 0
            total = 0.0
            for key in spent:
                spent[key] = 0.0
            for _ in range(6):
                t = k * STACK_DT
                replay.reading = PoseReading(sup.slots(t)[:, :3] + noise, t - STACK_DT,
                                             replay._up)
                t0 = CLOCK[0]()
                flight.tick(t)
                total += CLOCK[0]() - t0
                k += 1
                if mid is None and t >= STACK_SPAN_S / 2:
                    mid = replay.reading.poses.copy()
            if got >= 0:  # the first block of the run warms up
                samples[got] = [total, *spent.values()]
            got += 1
        ms = np.median(samples, axis=0) / 6 * 1e3
        ours[str(n)] = round(float(ms[0]), 4)
        for i, part in enumerate(STACK_PARTS):
            parts[part][str(n)] = round(float(ms[i + 1]), 4)
        rest = np.median(samples[:, 0] - samples[:, 1:].sum(axis=1)) / 6 * 1e3
        parts["rest"][str(n)] = round(float(rest), 4)
        assert mid is not None
        qp[str(n)] = round(time_it(functools.partial(qp_barrier, mid, np.full(n, 0.12), 0.21),
                                   max(5, blocks // 100)) / 1e3, 3)
        print(f"{n:4d} robots: whole stack (Flight.tick) {ours[str(n)]:7.4f} ms/tick = "
              + ", ".join(f"{p} {parts[p][str(n)]:.4f}" for p in (*STACK_PARTS, "rest"))
              + f"; barrier QP on its poses {qp[str(n)]:7.3f} ms/tick "
              f"({qp[str(n)] / ours[str(n)]:.1f}x the stack)")
    return ours, parts, qp


def time_it(fn, repeat: int) -> float:
    """Median of `repeat` calls, microseconds (median: robust to the other core's load)."""
    samples = np.empty(repeat)
    for i in range(repeat):
        t0 = CLOCK[0]()
        fn()
        samples[i] = CLOCK[0]() - t0
    return float(np.median(samples) * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2000)
    ap.add_argument("--cpu", action="store_true",
                    help="time on the process's CPU time, not wall time (a loaded machine)")
    args = ap.parse_args()
    if args.cpu:
        CLOCK[0] = time.process_time
    ctrl = VectorFieldController()
    path = CirclePath((0.0, 0.0), 3.0, 0.15)
    rng = np.random.default_rng(0)
    result: dict[str, dict[str, float]] = {"us_per_tick": {}, "baseline_us_per_tick": {}}
    for n in (1, 4, 10, 20, 50, 100):
        side = math.ceil(math.sqrt(n))
        spec = FormationSpec("grid", "custom", slots=tuple(
            (-0.3 * (i // side), 0.3 * (i % side) - 0.15 * side) for i in range(n)
        ))
        slots = spec.slots_for(n)
        refs = slot_states(path.state(1.0), slots)
        poses = refs[:, :3] + rng.normal(0, 0.05, (n, 3))
        bases = DriveBases(np.full(n, 0.028), np.full(n, 0.12))
        motors = MotorCalibration.nominal(n)
        wheel_max = motors.max_wheel_speed_rad_s()
        vec = vector_tick(ctrl, bases, motors, wheel_max, path, slots, poses, 1.0)
        ref = loop_tick(ctrl, 0.028, 0.12, 11.0, 8.0, path, slots, poses, 1.0)
        mismatch = int(np.abs(vec - ref).max())
        if mismatch > 1:
            raise SystemExit(f"vectorised and loop ticks disagree by {mismatch} power units")
        vec_args = (ctrl, bases, motors, wheel_max, path, slots, poses, 1.0)
        loop_args = (ctrl, 0.028, 0.12, 11.0, 8.0, path, slots, poses, 1.0)
        us = time_it(functools.partial(vector_tick, *vec_args), args.repeat)
        base = time_it(functools.partial(loop_tick, *loop_args), max(50, args.repeat // 10))
        result["us_per_tick"][str(n)] = round(us, 1)
        result["baseline_us_per_tick"][str(n)] = round(base, 1)
        print(f"{n:4d} robots: {us:8.1f} us/tick vectorised, {base:9.1f} us/tick Python loop "
              f"({base / us:5.1f}x)")
    ours, qp = avoidance_figures(args.repeat)
    look, look_loop = lookahead_figures(args.repeat)
    dead, dead_resolve, both = deadlock_figures(args.repeat, look)
    stack, stack_parts, stack_qp = stack_figures(max(50, args.repeat // 4))
    budget = {n: round(stack_qp[n] / 5, 4) for n in stack}
    for n in stack:
        print(f"{n:>4} robots: the QP over the whole stack: {stack_qp[n] / stack[n]:.1f}x on the "
              f"stack's poses, {qp[n] / stack[n]:.1f}x on the avoidance row's busy scene")
        # What "5x faster than the QP" leaves for the whole stack, against the law alone: the
        # stack's own law part, and the law as the plain-Python loop of the first rows.
        print(f"{n:>4} robots: 5x faster than the QP on the stack's poses is {budget[n]:.4f} ms "
              f"a tick for the whole stack; the law alone takes {stack_parts['law'][n]:.4f} ms "
              f"of a stack tick, and {result['baseline_us_per_tick'][n] / 1e3:.4f} ms as a "
              "plain-Python loop with its powers")
    print(json.dumps({"bench": "control", **result, "avoidance_ms_per_tick": ours,
                      "qp_baseline_ms_per_tick": qp, "lookahead_ms_per_call": look,
                      "lookahead_loop_ms_per_call": look_loop, "deadlock_ms_per_tick": dead,
                      "deadlock_resolve_ms": dead_resolve,
                      "lookahead_plus_deadlock_ms_per_tick": both,
                      "references_routes_ms_per_call": ROUTES["with"],
                      "references_no_routes_ms_per_call": ROUTES["without"],
                      "stack_ms_per_tick": stack, "stack_parts_ms_per_tick": stack_parts,
                      "stack_qp_ms_per_tick": stack_qp,
                      "qp_over_stack": {k: round(stack_qp[k] / stack[k], 2) for k in stack},
                      "five_x_qp_budget_ms_per_tick": budget,
                      "busy_qp_over_stack": {k: round(qp[k] / stack[k], 2) for k in stack},
                      "clock": "cpu" if args.cpu else "wall"}))


if __name__ == "__main__":
    main()
