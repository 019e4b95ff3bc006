"""A tiny deterministic gymnasium env for loop tests: a point drives along a line."""

import gymnasium as gym
import numpy as np


class TinyDriveEnv(gym.Env):
    """obs (3,) = [position/10, velocity, step/length]; action Box(-1, 1, (2,)).

    Episodes last ``length`` steps (truncation); reaching position >= 10 terminates with
    ``arrived``; ``info["cost"]`` = 1 when |action[1]| > 0.9 (a "dangerous" steer).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, length: int = 5, render_mode=None):
        self.length = length
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.resets = []

    def _obs(self):
        return np.array([self.pos / 10, self.vel, self.t / self.length], np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.resets.append(seed)
        self.pos = float(self.np_random.uniform(0, 1))
        self.vel, self.t = 0.0, 0
        return self._obs(), {}

    def step(self, action):
        action = np.clip(np.asarray(action, np.float64), -1, 1)
        self.vel = 0.9 * self.vel + 0.5 * action[0]
        self.pos += self.vel
        self.t += 1
        arrived = self.pos >= 10
        info = {"cost": float(abs(action[1]) > 0.9), "arrived": arrived, "route_completion": min(self.pos / 10, 1.0)}
        return self._obs(), float(self.vel), arrived, self.t >= self.length, info

    def render(self):
        frame = np.zeros((60, 80, 3), np.uint8)
        frame[:, : int(np.clip(self.pos * 8, 0, 80))] = 200
        return frame
