"""TD3's deterministic actor on HACO's tanh-Gaussian actor module (Fujimoto et al. 2018; PVP's,
:mod:`haco_jax.learners.pvp`): ``pi(s) = tanh(mu(s))`` (the log-std head unused), its target
action with TD3's smoothing noise, and acting with exploration noise. Shapes: ``B`` rows, ``O``
obs dim, ``A`` action dim."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from haco_jax.train_state import act as gaussian_act
from haco_jax.train_state import inference_actor


def deterministic_action(actor, actor_params, obs: jax.Array) -> jax.Array:
    """TD3's ``pi(s) = tanh(mu(s))``: obs (B, O) -> action (B, A) in (-1, 1)."""
    mean, _ = actor.apply(actor_params, obs)
    return jnp.tanh(mean)


def target_action(actor, actor_target_params, next_obs, noise, noise_std: float, noise_clip: float) -> jax.Array:
    """``clip(pi_targ(s') + clip(noise_std * noise, -noise_clip, noise_clip), -1, 1)``, noise (B, A)
    standard normal; stop-gradient."""
    smoothing = jnp.clip(noise_std * noise, -noise_clip, noise_clip)
    return jax.lax.stop_gradient(
        jnp.clip(deterministic_action(actor, actor_target_params, next_obs) + smoothing, -1.0, 1.0)
    )


@functools.lru_cache(maxsize=None)
def _noisy_act_fn(config: Any, act_dim: int):
    actor = inference_actor(config, act_dim)

    def act_fn(actor_params, obs, key):
        mean, _ = actor.apply(actor_params, obs)
        key, sample_key = jax.random.split(key)
        noise = config.exploration_noise * jax.random.normal(sample_key, mean.shape, mean.dtype)
        return jnp.clip(jnp.tanh(mean) + noise, -1.0, 1.0), key

    return jax.jit(act_fn)


def act(state: Any, obs, key: jax.Array, deterministic: bool = False):
    """TD3's action ``pi(s) = tanh(mu(s))`` for ``(O,)`` or ``(N, O)`` observations, plus
    ``N(0, exploration_noise^2)`` noise (clipped to ``[-1, 1]``) unless ``deterministic`` or the
    noise is 0 (the default). Returns ``(action, key)``, the key advanced either way."""
    if deterministic or state.config.exploration_noise == 0.0:
        return gaussian_act(state, obs, key, deterministic=True)
    obs = np.asarray(obs, np.float32)
    if obs.shape[-1] != state.obs_dim or obs.ndim not in (1, 2):
        raise ValueError(f"obs has shape {obs.shape}; expected ({state.obs_dim},) or (N, {state.obs_dim})")
    return _noisy_act_fn(state.config, state.act_dim)(state.actor.params, obs, key)
