"""The train-state toolkit of every learner (docs/design.md §3): flax ``TrainState``s with
Polyak-averaged targets, the modules and optimizers of a config, one gradient step applied to
every sub-state, the one ``update`` / ``update_many`` wrapper of a pure step
(:func:`jitted_updates`) and the tanh-Gaussian actor's action (:func:`act`).

Public API:
    networks(config, act_dim) -> (actor, critic ensemble, temperature)   modules, cached
    optimizers(config) -> (actor, critic, temperature) optax transformations, cached
    train_state / critic_state / trainable / apply_all_gradients           building and stepping states
    jitted_updates(step_fn, batch_keys) -> (update, update_many)           one jitted step / K in a scan
    act(state, obs, key, deterministic=False) -> (action, key)             the policy's action

HACO's own state and step are :mod:`haco_jax.learners.haco`.
"""

from __future__ import annotations

import functools
from typing import Any, Mapping, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax.networks import DTYPES, CriticEnsemble, TanhGaussianActor, Temperature, sample_tanh_gaussian

Params = Any


class TargetTrainState(TrainState):
    """A :class:`flax.training.train_state.TrainState` (``params``, ``tx``, ``opt_state``,
    ``step``) with Polyak-averaged ``target_params`` (a critic and its target network)."""

    target_params: Params

    def soft_update(self, tau: float) -> "TargetTrainState":
        """``target <- tau * params + (1 - tau) * target``."""
        return self.replace(target_params=optax.incremental_update(self.params, self.target_params, tau))


def actor_module(config: Any, act_dim: int, dtype: Any) -> TanhGaussianActor:
    """The actor of a config (any learner config with ``hidden_sizes`` and the log-std clip),
    with products in ``dtype``."""
    return TanhGaussianActor(config.hidden_sizes, act_dim, config.log_std_min, config.log_std_max, dtype)


@functools.lru_cache(maxsize=None)
def networks(config: Any, act_dim: int):
    """The (actor, critic ensemble, temperature) modules for a config (HACO's, SAC-RS's, BC's);
    cached."""
    dtype = DTYPES[config.matmul_dtype]
    actor = actor_module(config, act_dim, dtype)
    critic = CriticEnsemble(config.hidden_sizes, num_members=2, compute_dtype=dtype)
    temperature = Temperature(config.initial_alpha)
    return actor, critic, temperature


@functools.lru_cache(maxsize=None)
def optimizers(config: Any):
    """``(actor, critic, temperature)`` optimizers: Adam, with ``clip_by_global_norm`` chained
    before it for the actor and the critics when ``config.grad_clip_norm`` is set (the critic
    optimizer is applied to each critic pair separately, so each pair's gradient is clipped to
    its own global norm). The temperature's optimizer is plain Adam. Cached per config, so the
    states of equal configs have equal (static) ``tx`` fields and share compiled updates."""
    clip = getattr(config, "grad_clip_norm", None)

    def clipped_adam(lr):
        if clip is None:
            return optax.adam(lr)
        return optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr))

    return (
        clipped_adam(config.actor_lr),
        clipped_adam(config.critic_lr),
        optax.adam(config.alpha_lr),
    )


def train_state(module, params: Params, tx: optax.GradientTransformation) -> TrainState:
    """A fresh :class:`TrainState` of ``module`` (its ``step`` an int32 array, so that the
    state's leaf types do not change across updates, e.g. in ``lax.scan``)."""
    return TrainState(
        step=jnp.zeros((), jnp.int32), apply_fn=module.apply, params=params, tx=tx, opt_state=tx.init(params)
    )


def critic_state(critic, params: Params, tx: optax.GradientTransformation) -> TargetTrainState:
    """A critic's train state, its target a copy of its parameters."""
    return TargetTrainState(
        step=jnp.zeros((), jnp.int32),
        apply_fn=critic.apply,
        params=params,
        tx=tx,
        opt_state=tx.init(params),
        target_params=jax.tree_util.tree_map(jnp.copy, params),
    )


def trainable(state: Any, names: tuple) -> dict:
    """``{name: state.<name>.params}``: the parameters one ``value_and_grad`` differentiates."""
    return {name: getattr(state, name).params for name in names}


def apply_all_gradients(state: Any, grads: Mapping[str, Params], tau: float, **changes: Any) -> Any:
    """``state`` one update on: ``step + 1``, each sub-state named in ``grads`` stepped by its
    optimizer (a :class:`TargetTrainState` then Polyak-averages its target with ``tau``), and the
    other fields in ``changes`` (e.g. the next ``rng``) replaced."""
    for name, grad in grads.items():
        sub = getattr(state, name).apply_gradients(grads=grad)
        changes[name] = sub.soft_update(tau) if isinstance(sub, TargetTrainState) else sub
    return state.replace(step=state.step + 1, **changes)


@functools.lru_cache(maxsize=None)
def _act_fn(config: Any, act_dim: int, deterministic: bool):
    """A jitted ``(actor_params, obs, key) -> (action, key)`` for one config (cached, so a call
    hashes no config and takes jit's fast dispatch path)."""
    actor = inference_actor(config, act_dim)

    def act_fn(actor_params, obs, key):
        mean, log_std = actor.apply(actor_params, obs)
        key, sample_key = jax.random.split(key)
        if deterministic:
            return jnp.tanh(mean), key
        action, _ = sample_tanh_gaussian(mean, log_std, jax.random.normal(sample_key, mean.shape, mean.dtype))
        return action, key  # (the unused log-probability is dropped by XLA)

    return jax.jit(act_fn)


@functools.lru_cache(maxsize=None)
def inference_actor(config: Any, act_dim: int) -> TanhGaussianActor:
    """The actor with float32 products, for acting: the same parameters as the training actor
    (whose products may be bf16); on one observation bf16 products are 3x slower here."""
    return actor_module(config, act_dim, jnp.float32)


def act(state: Any, obs, key: jax.Array, deterministic: bool = False):
    """Policy action(s) for one observation ``(O,)`` or many ``(N, O)``.

    Returns ``(action, key)``: ``action`` has shape ``(A,)`` or ``(N, A)`` in (-1, 1) (the mode
    ``tanh(mu)`` when ``deterministic``), and ``key`` is the advanced PRNG key. Only the actor
    parameters enter the jitted call (a few leaves, not the whole state), and the products are
    float32 (:func:`inference_actor`).
    """
    obs = np.asarray(obs, np.float32)
    if obs.shape[-1] != state.obs_dim or obs.ndim not in (1, 2):
        raise ValueError(f"obs has shape {obs.shape}; expected ({state.obs_dim},) or (N, {state.obs_dim})")
    return _act_fn(state.config, state.act_dim, bool(deterministic))(state.actor.params, obs, key)


def select_batch(batch: Mapping[str, Any], batch_keys: tuple, leading: Optional[int] = None) -> dict:
    """The ``batch_keys`` of ``batch`` as float32 arrays (extras are dropped, a missing key is a
    ``KeyError``); with ``leading`` (0: one batch ``(B, ...)``, 1: a block ``(K, B, ...)``) their
    first ``leading + 1`` dimensions must agree (a ``ValueError`` otherwise)."""
    missing = [k for k in batch_keys if k not in batch]
    if missing:
        raise KeyError(f"batch is missing keys {missing}; expected {list(batch_keys)}")
    selected = {k: jnp.asarray(batch[k], jnp.float32) for k in batch_keys}
    if leading is not None:
        rows = selected[batch_keys[0]].shape[: leading + 1]
        for k, v in selected.items():
            if v.shape[: leading + 1] != rows:
                raise ValueError(f"batch[{k!r}] has leading shape {v.shape[: leading + 1]}, expected {rows}")
    return selected


def jitted_updates(step_fn, batch_keys: tuple, check_shapes: bool = False):
    """``(update, update_many)`` of a pure learner step ``step_fn(state, batch, *extra) -> (state,
    metrics)``: ``update`` runs one jitted step on a batch dict of ``(B, ...)`` arrays,
    ``update_many`` ``K`` steps in one ``lax.scan`` over ``(K, B, ...)`` arrays (equal to ``K``
    calls of ``update``; metrics come back stacked with shape ``(K,)``). Both keep only
    ``batch_keys`` (:func:`select_batch`; ``check_shapes``: the rows of every key must agree);
    further arguments ``*extra`` (pytrees of arrays, e.g. GAIL's demonstrations) are passed
    unchanged to every step. The one update wrapper of every learner."""
    one = jax.jit(step_fn)
    many = jax.jit(lambda state, batches, *extra: jax.lax.scan(lambda s, b: step_fn(s, b, *extra), state, batches))

    def update(state, batch, *extra):
        return one(state, select_batch(batch, batch_keys, 0 if check_shapes else None), *extra)

    def update_many(state, batches, *extra):
        return many(state, select_batch(batches, batch_keys, 1 if check_shapes else None), *extra)

    return update, update_many
