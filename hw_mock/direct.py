"""Direct wiring of the world to the loop, for the core dry run before camera and bricks.

`TruthSensor` reads the world's true poses as they were `delay_s` ago, with Gaussian noise:
a stand-in for camera + tracker with a known latency. `DirectMotors` applies powers to the
world at once: a stand-in for the links. Both are replaced in the whole-loop dry run.
"""

from __future__ import annotations

import numpy as np

from hw_mock.world import World
from nxtform.geometry import Array, wrap
from nxtform.reading import PoseReading


class TruthSensor:
    """True poses from `delay_s` ago plus noise (position std in m, heading std in rad)."""

    def __init__(
        self, world: World, noise_m: float, noise_rad: float, delay_s: float, seed: int = 0
    ) -> None:
        self.world = world
        self.noise_m = noise_m
        self.noise_rad = noise_rad
        self.delay_s = delay_s
        self.rng = np.random.default_rng(seed + 7919)
        self.hidden = np.zeros(world.n, dtype=bool)  # markers covered (a lost robot)

    def read(self, t: float) -> PoseReading:
        self.world.advance_to(t)
        t_cap = t - self.delay_s
        p = self.world.pose_at(t_cap)
        n = len(p)
        p[:, :2] += self.noise_m * self.rng.standard_normal((n, 2))
        p[:, 2] = wrap(p[:, 2] + self.noise_rad * self.rng.standard_normal(n))
        return PoseReading(p, t_cap, ~self.hidden)


class DirectMotors:
    """Sets `(N, 2)` robot-frame powers on the world's motors (applying each motor direction)."""

    def __init__(self, world: World) -> None:
        self.world = world

    def send(self, powers: Array, t: float) -> None:
        self.world.advance_to(t)
        self.world.set_powers(powers * self.world.direction[:, None])

    def up_mask(self) -> Array:
        """Robots whose brick is on (a switched-off brick is a link down)."""
        return self.world.enabled.copy()

    def stop_all(self) -> None:
        self.world.set_powers(np.zeros((self.world.n, 2)))
