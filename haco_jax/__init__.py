"""haco-jax: Human-AI Copilot Optimization (HACO) in JAX/Flax, with the SafeDriving benchmark.

Importing the package registers the benchmark with gymnasium as :data:`ENV_ID`, so
``gym.make("haco/SafeDriving-v0", split="test")`` works after ``import haco_jax``. The
registration names the env class by an entry-point string: highway-env, pygame and JAX are
imported only when an env is made.
"""

ENV_ID = "haco/SafeDriving-v0"


def register_envs() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent; a no-op without gymnasium)."""
    try:
        import gymnasium as gym
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="haco_jax.envs.safe_driving:SafeDrivingEnv",
            max_episode_steps=None,
            disable_env_checker=False,
        )


register_envs()
