"""An independent, loop-based implementation of the reference predator-prey step.

Written entity by entity from ``shared/reference/predator-prey.md`` (the shape of FACMAC's
particle-world code), to check the vectorised env against. It is slow on purpose: no NumPy
broadcasting tricks that could share a bug with the env.
"""

from __future__ import annotations

import math

import numpy as np

DT, DAMPING, CONTACT_FORCE, MARGIN = 0.1, 0.25, 100.0, 1e-3


class ReferenceWorld:
    def __init__(self, n_pred: int, n_prey: int, n_land: int, view_radius: float = 1.5) -> None:
        self.n_pred, self.n_prey, self.n_land = n_pred, n_prey, n_land
        self.size = [0.075] * n_pred + [0.05] * n_prey + [0.2] * n_land
        self.max_speed = [1.0] * n_pred + [1.3] * n_prey
        self.movable = [True] * (n_pred + n_prey) + [False] * n_land
        self.view_radius = view_radius
        self.pos = [np.zeros(2) for _ in self.size]
        self.vel = [np.zeros(2) for _ in range(n_pred + n_prey)]

    def prey_action(self, k: int, offsets: np.ndarray) -> np.ndarray:
        """The "min" heuristic for prey ``k`` with the given 100 candidate offsets (complex)."""
        me = self.n_pred + k
        dists = [math.dist(self.pos[me], self.pos[j]) for j in range(self.n_pred)]
        closest = int(np.argmin(dists))
        scores = np.zeros(len(offsets))
        for c, z in enumerate(offsets):
            end = self.pos[me] + np.array([z.real, z.imag])
            for j in range(self.n_pred):
                d = math.dist(end, self.pos[j])
                if d < self.size[j] + self.size[me]:
                    scores[c] = -9_999_999.0
                    break
            else:
                scores[c] = math.dist(end, self.pos[closest])
        best = int(np.argmax(scores))
        if scores[best] < 0:
            return np.zeros(2)
        return np.array([offsets[best].real, offsets[best].imag])

    def step(self, actions: np.ndarray, prey_offsets: np.ndarray) -> float:
        n_mov = self.n_pred + self.n_prey
        forces = [np.zeros(2) for _ in range(n_mov)]
        for i in range(self.n_pred):
            forces[i] = forces[i] + np.clip(actions[i], -1, 1) * 3.0
        for k in range(self.n_prey):
            forces[self.n_pred + k] = forces[self.n_pred + k] + self.prey_action(k, prey_offsets[k])
        n = len(self.size)
        for a in range(n):
            for b in range(a + 1, n):
                delta = self.pos[a] - self.pos[b]
                dist = math.sqrt(float(np.sum(delta**2)))
                dist_min = self.size[a] + self.size[b]
                penetration = np.logaddexp(0, -(dist - dist_min) / MARGIN) * MARGIN
                force = CONTACT_FORCE * delta / dist * penetration
                if self.movable[a]:
                    forces[a] = forces[a] + force
                if self.movable[b]:
                    forces[b] = forces[b] - force
        for i in range(n_mov):
            self.vel[i] = self.vel[i] * (1 - DAMPING)
            self.vel[i] = self.vel[i] + forces[i] * DT
            speed = math.sqrt(float(np.sum(self.vel[i] ** 2)))
            if speed > self.max_speed[i]:
                self.vel[i] = self.vel[i] / speed * self.max_speed[i]
            self.pos[i] = self.pos[i] + self.vel[i] * DT
        reward = 0.0
        for k in range(self.n_prey):
            for j in range(self.n_pred):
                if math.dist(self.pos[self.n_pred + k], self.pos[j]) < self.size[j] + self.size[self.n_pred + k]:
                    reward += 10.0
        return reward

    def observation(self, i: int) -> np.ndarray:
        def seen(j: int) -> bool:
            return math.dist(self.pos[j], self.pos[i]) <= self.view_radius

        parts = [self.vel[i], self.pos[i]]
        n_mov = self.n_pred + self.n_prey
        for j in range(n_mov, n_mov + self.n_land):
            parts.append(self.pos[j] - self.pos[i] if seen(j) else np.zeros(2))
        for j in range(n_mov):
            if j != i:
                parts.append(self.pos[j] - self.pos[i] if seen(j) else np.zeros(2))
        for j in range(self.n_pred, n_mov):
            parts.append(self.vel[j] if seen(j) else np.zeros(2))
        return np.concatenate(parts)
