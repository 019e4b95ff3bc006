import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
import pytest


def make_batch(rng: np.random.Generator, batch_size: int, obs_dim: int, act_dim: int) -> dict:
    """A random HACO batch whose rows cover takeover/no-takeover x terminated/truncated/neither."""
    takeover = (np.arange(batch_size) % 2).astype(np.float32)
    end = np.arange(batch_size) % 3  # 0: running, 1: terminated, 2: truncated
    agent = rng.uniform(-1, 1, (batch_size, act_dim)).astype(np.float32)
    human = rng.uniform(-1, 1, (batch_size, act_dim)).astype(np.float32)
    behavior = np.where(takeover[:, None] > 0, human, agent)
    return {
        "obs": rng.normal(size=(batch_size, obs_dim)).astype(np.float32),
        "agent_action": agent,
        "behavior_action": behavior,
        "human_action": human * takeover[:, None],
        "takeover": takeover,
        "intervention_cost": (rng.random(batch_size) * takeover).astype(np.float32),
        "next_obs": rng.normal(size=(batch_size, obs_dim)).astype(np.float32),
        "terminated": (end == 1).astype(np.float32),
        "truncated": (end == 2).astype(np.float32),
        "reward": rng.normal(size=batch_size).astype(np.float32),
        "env_cost": (rng.random(batch_size) < 0.2).astype(np.float32),
    }


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
