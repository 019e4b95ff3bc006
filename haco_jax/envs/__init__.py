"""SafeDriving benchmark on highway-env (docs/design.md §5).

``import haco_jax`` (which importing this package implies) registers ``haco/SafeDriving-v0`` with
gymnasium (:func:`haco_jax.register_envs`)::

    import gymnasium as gym, haco_jax
    env = gym.make("haco/SafeDriving-v0", split="test")        # kwargs -> EnvConfig fields

    from haco_jax.envs import EnvConfig, make_env
    env = make_env(EnvConfig(split="test"), render_mode="rgb_array")
"""

from __future__ import annotations

import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from typing import TYPE_CHECKING  # noqa: E402

from haco_jax import ENV_ID, register_envs  # noqa: E402
from haco_jax.config.env import EnvConfig  # noqa: E402

if TYPE_CHECKING:
    from haco_jax.envs.safe_driving import SafeDrivingEnv

__all__ = ["SafeDrivingEnv", "EnvConfig", "make_env", "ENV_ID"]


def __getattr__(name):
    # highway-env (about a second to import) only when an env is made: `haco --help` and the
    # command line's flag checks import haco_jax.config.env, hence this package
    if name == "SafeDrivingEnv":
        from haco_jax.envs.safe_driving import SafeDrivingEnv

        return SafeDrivingEnv
    raise AttributeError(f"module 'haco_jax.envs' has no attribute {name!r}")


def make_env(config: EnvConfig | None = None, render_mode: str | None = None, **overrides) -> "SafeDrivingEnv":
    """Build a (non-wrapped) ``SafeDrivingEnv``; ``overrides`` replace fields of ``config``."""
    from haco_jax.envs.safe_driving import SafeDrivingEnv

    return SafeDrivingEnv(config, render_mode=render_mode, **overrides)


register_envs()  # already done by ``import haco_jax``; kept for code that cleared the registry
