"""A tiny foreign env (not from `envs`): a double integrator that records its actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class RecordingIntegratorEnv(gym.Env):
    """n joints, action = acceleration in rad/s^2 over Box(-amax, amax); no project API.

    Exposes its state only as ``self.state`` (q, dq), so wrappers need ``state_fn``.
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, n: int = 2, amax: float = 4.0, dt: float = 0.05):
        self.n = n
        self.amax = amax
        self.step_dt = dt
        self.action_space = gym.spaces.Box(-amax, amax, (n,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2 * n,), np.float64)
        self.received: list[np.ndarray] = []
        self.q = np.zeros(n)
        self.dq = np.zeros(n)

    def state(self):
        return self.q.copy(), self.dq.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.q = self.np_random.uniform(-0.5, 0.5, self.n)
        self.dq = np.zeros(self.n)
        self.received = []
        return np.concatenate([self.q, self.dq]), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        self.received.append(a.copy())
        self.q = self.q + self.step_dt * self.dq + 0.5 * self.step_dt**2 * a
        self.dq = self.dq + self.step_dt * a
        return np.concatenate([self.q, self.dq]), -float(self.q @ self.q), False, False, {}
