"""The first-flight check's verdicts (`nxtform calibrate motors --check`): from how each robot
moved when one wheel, then the other, then both were driven forward, which wiring mistake it
has. Pure: motions in, verdicts out (the test drive is `nxtform.calibrate.first_flight`).

What the camera gives per test run is the marker's pose at rest before and after. The turn
(`dtheta`) does not depend on how the marker is mounted; the chord between the two positions
does, turned by the marker's mounting angle phi. A wheel driven alone turns the robot about the
other wheel, so its chord points along the robot's true heading turned by dtheta / 2 (ahead
for a wheel driven forward, behind for one running backwards); each run with a chord so gives
phi up to a half turn. For both candidates (phi and phi + 180 deg) each run's travel of each
wheel follows (centre arc s, s -/+ dtheta * track / 2), hence which wheel each command moved
and which way; of the two, the reading with fewer mistakes is the verdict (a robot that drives
"backwards" with its marker turned round is the same robot as one built the right way: the
simpler one is named).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# A wheel moved in a run when it travelled this share of what the nominal motor would.
MOVED_FRACTION = 0.3
# A marker turned less than this (deg) from the robot's heading is taken as mounted straight.
MARKER_TOL_DEG = 10.0
LEFT, RIGHT = "left", "right"


@dataclass(frozen=True)
class Motion:
    """One run, from rest to rest: the marker's pose (x, y in m, heading in rad) before and
    after."""

    start: tuple[float, float, float]
    end: tuple[float, float, float]


@dataclass(frozen=True)
class Observation:
    """What the test drive saw of one robot. `link_error` is None when its link was up; a run
    is None when the camera did not see the robot at rest before or after it."""

    name: str
    left_port: str
    right_port: str
    motor_direction: int
    track_m: float
    expected_wheel_m: float  # how far a wheel goes in one run at the test power (nominal)
    link_error: str | None = None
    marker_id: int | None = None
    left: Motion | None = None  # the left motor alone, forward
    right: Motion | None = None  # the right motor alone, forward
    both: Motion | None = None  # both forward
    marker_yaw_deg: float = 0.0  # the fleet file's mounting angle (the tracker applied it)


@dataclass
class Verdict:
    """One robot's wiring as the check found it, what to fix, and the fleet file's keys that
    fix it (`fleet_fix`; what a file cannot say is in `findings` as an instruction)."""

    name: str
    findings: list[str] = field(default_factory=list)
    fleet_fix: dict[str, object] = field(default_factory=dict)
    swapped: bool = False
    reversed_left: bool = False
    reversed_right: bool = False
    dead_ports: tuple[str, ...] = ()
    marker_yaw_deg: float | None = None  # measured mounting angle, CCW; None: not measured
    no_link: bool = False
    unseen: bool = False
    unclear: bool = False
    filed: int = 0  # how many of the findings `fleet_fix` mends

    @property
    def ok(self) -> bool:
        return not self.findings

    @property
    def on_robot(self) -> bool:
        """Something to mend on the robot itself: a finding the fleet file cannot say."""
        return len(self.findings) > self.filed

    def file_fix(self, finding: str, **keys: object) -> None:
        """A finding that keys of the fleet file mend."""
        self.findings.append(finding)
        self.fleet_fix.update(keys)
        self.filed += 1

    def line(self) -> str:
        """One line: `r2: ok (...)` or `r2: <finding>; <finding>`."""
        if self.ok:
            yaw = ("" if self.marker_yaw_deg is None
                   else f"; marker {self.marker_yaw_deg:+.1f} deg from the heading")
            return f"{self.name}: ok (each motor drives its own wheel forward{yaw})"
        return f"{self.name}: " + "; ".join(self.findings)


@dataclass(frozen=True)
class _Run:
    """One run in the marker's frame: turn, chord length and angle (rad, m)."""

    dtheta: float
    chord: float
    beta: float


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _run(m: Motion) -> _Run:
    x0, y0, th0 = m.start
    x1, y1, th1 = m.end
    dx, dy = x1 - x0, y1 - y0
    f = math.cos(th0) * dx + math.sin(th0) * dy
    lat = -math.sin(th0) * dx + math.cos(th0) * dy
    return _Run(_wrap(th1 - th0), math.hypot(dx, dy), math.atan2(lat, f))


def _phi_half_turn(runs: list[_Run], min_chord: float) -> float | None:
    """The marker's mounting angle up to a half turn: the chord-weighted mean, mod pi, of
    dtheta / 2 - beta over the runs that moved the robot's centre; None when none did."""
    c = s = 0.0
    for r in runs:
        if r.chord < min_chord:
            continue
        a = 2 * (r.dtheta / 2 - r.beta)
        c += r.chord * math.cos(a)
        s += r.chord * math.sin(a)
    if math.hypot(c, s) == 0.0:
        return None
    return math.atan2(s, c) / 2


def wheel_travel(r: _Run, phi: float, track_m: float) -> tuple[float, float]:
    """Each wheel's signed travel (m) in a run, for a marker mounted at `phi`."""
    half = r.dtheta / 2
    arc = r.chord if abs(half) < 1e-9 else r.chord * half / math.sin(half)
    ahead = math.cos(r.beta + phi - half) >= 0.0
    s = arc if ahead else -arc
    return s - r.dtheta * track_m / 2, s + r.dtheta * track_m / 2


@dataclass(frozen=True)
class _Reading:
    """One candidate reading: which wheel each command moved (None: neither) and its sign."""

    phi: float
    by_left: tuple[str, int] | None
    by_right: tuple[str, int] | None
    both: tuple[float, float] | None
    cross: bool  # a command moved both wheels

    def mistakes(self) -> float:
        n = 0.0
        moved = [m for m in (self.by_left, self.by_right) if m is not None]
        n += sum(1 for m in (self.by_left, self.by_right) if m is None)
        if (self.by_left and self.by_left[0] == RIGHT) or (self.by_right and
                                                          self.by_right[0] == LEFT):
            n += 1
        backwards = [m for m in moved if m[1] < 0]
        # One or both reversed: one fix each way. A hair more than a swap: swapped ports with a
        # marker turned by phi drive exactly as reversed motors with it turned by phi + 180 deg,
        # and swapped cables are the likelier mistake.
        n += 1.01 if backwards else 0.0
        if abs(math.degrees(_wrap(self.phi))) > MARKER_TOL_DEG:
            n += 1
        return n + 0.001 * abs(_wrap(self.phi))  # a tie: the marker nearer straight


def _which(travel: tuple[float, float], need: float) -> tuple[tuple[str, int] | None, bool]:
    """The wheel a single-wheel run moved and its direction; True when both moved."""
    left, right = travel
    moved = [(LEFT, left), (RIGHT, right)]
    big = [(w, s) for w, s in moved if abs(s) >= need]
    if not big:
        return None, False
    w, s = max(big, key=lambda x: abs(x[1]))
    return (w, 1 if s > 0 else -1), len(big) == 2


def _reading(runs: dict[str, _Run], phi: float, o: Observation) -> _Reading:
    need = MOVED_FRACTION * o.expected_wheel_m
    by: dict[str, tuple[str, int] | None] = {}
    cross = False
    for key in (LEFT, RIGHT):
        r = runs.get(key)
        if r is None:
            by[key] = None
            continue
        by[key], both_moved = _which(wheel_travel(r, phi, o.track_m), need)
        cross |= both_moved
    b = runs.get("both")
    both = None if b is None else wheel_travel(b, phi, o.track_m)
    return _Reading(phi, by[LEFT], by[RIGHT], both, cross)


def classify(o: Observation) -> Verdict:
    """The verdict for one robot's observation (see the module's docstring)."""
    v = Verdict(o.name)
    if o.link_error is not None:
        v.no_link = True
        v.findings.append(f"no link to its brick ({o.link_error}): brick off, out of range, "
                          "or the fleet file's brick address is wrong")
        return v
    motions = {LEFT: o.left, RIGHT: o.right, "both": o.both}
    runs = {k: _run(m) for k, m in motions.items() if m is not None}
    if len(runs) < 3:
        v.unseen = True
        mid = "" if o.marker_id is None else f" (marker {o.marker_id})"
        v.findings.append(f"the camera did not see it{mid} at rest between the runs: not "
                          "checked")
        return v
    phi0 = _phi_half_turn(list(runs.values()), MOVED_FRACTION * o.expected_wheel_m / 2)
    candidates = [0.0] if phi0 is None else [_wrap(phi0), _wrap(phi0 + math.pi)]
    best = min((_reading(runs, phi, o) for phi in candidates), key=_Reading.mistakes)
    _findings(v, best, o, phi0 is not None)
    return v


def _findings(v: Verdict, r: _Reading, o: Observation, phi_known: bool) -> None:
    """Name each mistake of the chosen reading, with its fix."""
    ports = {LEFT: o.left_port, RIGHT: o.right_port}
    dead = [k for k, m in ((LEFT, r.by_left), (RIGHT, r.by_right)) if m is None]
    v.dead_ports = tuple(ports[k] for k in dead)
    if len(dead) == 2:
        v.findings.append(f"does not move: neither port {o.left_port} nor {o.right_port} turns "
                          "a wheel (motors unplugged, or its batteries flat)")
        return
    for k in dead:
        v.findings.append(f"port {ports[k]} ({k}_port) drives nothing: its motor is unplugged, "
                          "its cable loose, or on another port")
    if r.cross:
        v.unclear = True
        v.findings.append("unclear: one motor alone moved both wheels (a wheel dragged or "
                          "blocked?); check the robot and run the check again")
        return
    wheels = {m[0]: m[1] for m in (r.by_left, r.by_right) if m is not None}
    if (r.by_left is not None and r.by_left[0] == RIGHT) or (
            r.by_right is not None and r.by_right[0] == LEFT):
        v.swapped = True
        v.file_fix(f"ports swapped: the left wheel's motor is on port {o.right_port}, the "
                   f"right wheel's on port {o.left_port} (fix: left_port: {o.right_port}, "
                   f"right_port: {o.left_port})", left_port=o.right_port,
                   right_port=o.left_port)
    v.reversed_left = wheels.get(LEFT, 1) < 0
    v.reversed_right = wheels.get(RIGHT, 1) < 0
    if v.reversed_left and v.reversed_right:
        v.file_fix(f"both motors reversed: positive power drives the robot backwards "
                   f"(fix: motor_direction: {-o.motor_direction})",
                   motor_direction=-o.motor_direction)
    elif v.reversed_left or v.reversed_right:
        side = LEFT if v.reversed_left else RIGHT
        v.findings.append(f"{side} motor reversed: positive power turns the {side} wheel "
                          f"backwards (fix: mount that motor the other way round; the fleet "
                          "file's motor_direction turns both motors, it cannot say this)")
    if phi_known:
        deg = math.degrees(_wrap(r.phi))
        v.marker_yaw_deg = deg
        if abs(deg) > MARKER_TOL_DEG:
            # the tracker already turned the heading back by the file's angle: add this to it
            total = round(math.degrees(_wrap(math.radians(o.marker_yaw_deg + deg))), 1)
            fix = (f"fix: marker_yaw_deg: {total:g}, or turn the marker back, its printed top "
                   "edge toward the robot's front")
            if abs(deg) > 180 - MARKER_TOL_DEG:
                finding = f"marker mounted turned round (measured {abs(deg):.0f} deg; {fix})"
            else:
                side = "counter-clockwise" if deg > 0 else "clockwise"
                finding = (f"marker mounted turned {abs(deg):.0f} deg {side} from the robot's "
                           f"heading ({fix})")
            v.file_fix(finding, marker_yaw_deg=total)
    _check_both(v, r, o)


def _check_both(v: Verdict, r: _Reading, o: Observation) -> None:
    """The run with both motors must move each wheel the way its own run did."""
    if r.both is None:
        return
    need = MOVED_FRACTION * o.expected_wheel_m
    wheels = {m[0]: m[1] for m in (r.by_left, r.by_right) if m is not None}
    for k, travel in zip((LEFT, RIGHT), r.both, strict=True):
        want = wheels.get(k, 0)
        if want and (travel * want < 0 or abs(travel) < need):
            v.unclear = True
            v.findings.append(f"unclear: with both motors on, the {k} wheel did not move as it "
                              "did alone (a wheel slipping or blocked?); run the check again")
            return
