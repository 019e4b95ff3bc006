"""SafeDriving benchmark on highway-env (DESIGN §5).

Importing this package registers ``haco/SafeDriving-v0`` with gymnasium (idempotently)::

    import gymnasium as gym, haco_jax.envs
    env = gym.make("haco/SafeDriving-v0", split="test")        # kwargs -> EnvConfig fields
    env = haco_jax.envs.make_env(EnvConfig(split="test"), render_mode="rgb_array")
"""

from __future__ import annotations

import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402

from haco_jax.envs.env_config import EnvConfig  # noqa: E402
from haco_jax.envs.safe_driving import SafeDrivingEnv  # noqa: E402

__all__ = ["SafeDrivingEnv", "EnvConfig", "make_env", "ENV_ID"]

ENV_ID = "haco/SafeDriving-v0"


def make_env(config: EnvConfig | None = None, render_mode: str | None = None,
             **overrides) -> SafeDrivingEnv:
    """Build a (non-wrapped) ``SafeDrivingEnv``; ``overrides`` replace fields of ``config``."""
    return SafeDrivingEnv(config, render_mode=render_mode, **overrides)


def _register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="haco_jax.envs.safe_driving:SafeDrivingEnv",
                     max_episode_steps=None, disable_env_checker=False)


_register()
