"""The report's plant: the Euler-discretised unicycle with additive Gaussian noise."""

from __future__ import annotations

import numpy as np

from tracking.plants.base import Simulator
from tracking.problem.dynamics import unicycle_step, wrap_angle


class KinematicSimulator(Simulator):
    """x_{t+1} = f(x_t, u_t) + w_t with θ wrapped; a collision is a state with negative
    clearance (obstacles inflated by the footprint radius, or outside the walls)."""

    name = "kinematic"

    def reset(self, seed: int = 0) -> np.ndarray:
        self.rng = np.random.default_rng(seed)
        self.state = np.array(self.scenario.robot.start, dtype=float)
        self.state[2] = wrap_angle(self.state[2])
        self.collided = False
        return self.state.copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        nxt = unicycle_step(self.state, np.asarray(u, dtype=float), self.scenario.dt)
        nxt = nxt + self.sample_noise()
        nxt[2] = wrap_angle(nxt[2])
        self.state = nxt
        arena, radius = self.scenario.arena, self.scenario.robot.radius
        self.collided = bool(arena.clearance(nxt[:2], radius) < 0.0)
        return nxt.copy()
