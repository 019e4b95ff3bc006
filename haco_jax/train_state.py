"""HACO train state and its jitted update (DESIGN §3).

Public API:
    create(config, obs_dim, act_dim, seed) -> HACOState
    update(state, batch) -> (state, metrics)            one jitted gradient step
    update_many(state, batches) -> (state, metrics)     K steps in one ``lax.scan``
    act(state, obs, key, deterministic=False) -> (action, key)

All four losses are evaluated at the parameters the step starts from and differentiated in one
``value_and_grad`` of :func:`haco_jax.losses.haco_objective` (their sum, with each critic
scoring all its actions in one call so the state projection of ``s`` is computed once; the
policy's action is scored with frozen critic parameters). The whole step is one XLA program. The ablation switches in
:class:`~haco_jax.config.HACOConfig` are static: they change the compiled function; so are the
stability switches ``grad_clip_norm`` (:func:`optimizers`) and ``td_loss``/``huber_delta``
(:func:`haco_jax.losses.td_regression`), whose defaults compile today's program unchanged.
"""

from __future__ import annotations

import functools
from typing import Any, Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax import losses
from haco_jax.config import HACOConfig
from haco_jax.networks import DTYPES, CriticEnsemble, TanhGaussianActor, Temperature, sample_tanh_gaussian

BATCH_KEYS = (
    "obs",
    "agent_action",
    "behavior_action",
    "takeover",
    "intervention_cost",
    "next_obs",
    "terminated",
    "truncated",
)

Params = Any


class TargetTrainState(TrainState):
    """A :class:`flax.training.train_state.TrainState` (``params``, ``tx``, ``opt_state``,
    ``step``) with Polyak-averaged ``target_params`` (a critic and its target network)."""

    target_params: Params

    def soft_update(self, tau: float) -> "TargetTrainState":
        """``target <- tau * params + (1 - tau) * target``."""
        return self.replace(target_params=optax.incremental_update(self.params, self.target_params, tau))


@struct.dataclass
class HACOState:
    """Everything the learner carries between updates (a pytree; ``config`` is static)."""

    step: jax.Array  # int32 scalar: gradient updates done
    rng: jax.Array  # uint32 (2,) PRNG key for the update's policy samples
    actor: TrainState
    proxy_q: TargetTrainState
    int_q: TargetTrainState
    temperature: TrainState
    config: HACOConfig = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def actor_module(config: Any, act_dim: int, dtype: Any) -> TanhGaussianActor:
    """The actor of a config (any learner config with ``hidden_sizes`` and the log-std clip),
    with products in ``dtype``."""
    return TanhGaussianActor(config.hidden_sizes, act_dim, config.log_std_min, config.log_std_max, dtype)


@functools.lru_cache(maxsize=None)
def networks(config: HACOConfig, act_dim: int):
    """The (actor, critic ensemble, temperature) modules for a config (HACO's, SAC-RS's, BC's);
    cached."""
    dtype = DTYPES[config.matmul_dtype]
    actor = actor_module(config, act_dim, dtype)
    critic = CriticEnsemble(config.hidden_sizes, num_members=2, compute_dtype=dtype)
    temperature = Temperature(config.initial_alpha)
    return actor, critic, temperature


@functools.lru_cache(maxsize=None)
def optimizers(config: HACOConfig):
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


def create(config: HACOConfig, obs_dim: int, act_dim: int, seed: int) -> HACOState:
    """Initialise a fresh state: random networks, targets equal to their online critics."""
    if obs_dim < 1 or act_dim < 1:
        raise ValueError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
    actor, critic, temperature = networks(config, act_dim)
    actor_opt, critic_opt, alpha_opt = optimizers(config)
    k_actor, k_q, k_qc, k_rng = jax.random.split(jax.random.PRNGKey(seed), 4)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    action = jnp.zeros((1, act_dim), jnp.float32)
    actor_params = actor.init(k_actor, obs)
    q_params = critic.init(k_q, obs, action)
    qc_params = critic.init(k_qc, obs, action)
    temp_params = temperature.init(jax.random.PRNGKey(0))
    return HACOState(
        step=jnp.zeros((), jnp.int32),
        rng=k_rng,
        actor=train_state(actor, actor_params, actor_opt),
        proxy_q=critic_state(critic, q_params, critic_opt),
        int_q=critic_state(critic, qc_params, critic_opt),
        temperature=train_state(temperature, temp_params, alpha_opt),
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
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


def _update_step(state: HACOState, batch: Mapping[str, jax.Array]) -> tuple[HACOState, dict]:
    """One HACO gradient step (traced; see :func:`update`)."""
    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    use_int = config.use_intervention_q
    batch_size = batch["obs"].shape[0]

    rng, k_next, k_now = jax.random.split(state.rng, 3)
    noise_next = jax.random.normal(k_next, (batch_size, state.act_dim), jnp.float32)
    noise_now = jax.random.normal(k_now, (batch_size, state.act_dim), jnp.float32)
    alpha = jnp.exp(state.temperature.params["params"]["log_alpha"])
    next_action, next_log_prob = losses.policy_action(actor, state.actor.params, batch["next_obs"], noise_next)
    samples = losses.PolicySamples(losses.sg(next_action), losses.sg(next_log_prob), noise_now)

    trainable = {
        "actor": state.actor.params,
        "proxy_q": state.proxy_q.params,
        "temperature": state.temperature.params,
    }
    if use_int:
        trainable["int_q"] = state.int_q.params
    targets = {"proxy_q": state.proxy_q.target_params, "int_q": state.int_q.target_params}
    (_, metrics), grads = jax.value_and_grad(losses.haco_objective, has_aux=True)(
        trainable,
        targets,
        actor,
        critic,
        batch,
        samples,
        alpha,
        losses.ObjectiveSettings.from_config(config, state.act_dim),
    )
    if config.grad_clip_norm is not None:  # pre-clip norms (the clip computes them anyway)
        for name in trainable:
            if name != "temperature":
                metrics[f"grad_norm/{name}"] = optax.global_norm(grads[name])

    new_state = state.replace(
        step=state.step + 1,
        rng=rng,
        actor=state.actor.apply_gradients(grads=grads["actor"]),
        proxy_q=state.proxy_q.apply_gradients(grads=grads["proxy_q"]).soft_update(config.tau),
        temperature=state.temperature.apply_gradients(grads=grads["temperature"]),
    )
    if use_int:
        new_state = new_state.replace(int_q=state.int_q.apply_gradients(grads=grads["int_q"]).soft_update(config.tau))
    metrics["takeover_fraction"] = jnp.mean(batch["takeover"].astype(jnp.float32))
    return new_state, metrics


_update_jit = jax.jit(_update_step)


@jax.jit
def _update_many_jit(state: HACOState, batches: Mapping[str, jax.Array]):
    return jax.lax.scan(_update_step, state, batches)


def select_batch(batch: Mapping[str, Any], leading: int) -> dict:
    """Keep only the keys HACO reads (reward/env_cost are dropped) and check shapes."""
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise KeyError(f"batch is missing keys {missing}; expected {list(BATCH_KEYS)}")
    selected = {k: jnp.asarray(batch[k]) for k in BATCH_KEYS}
    rows = selected["obs"].shape[: leading + 1]
    for k, v in selected.items():
        if v.shape[: leading + 1] != rows:
            raise ValueError(f"batch[{k!r}] has leading shape {v.shape[: leading + 1]}, expected {rows}")
    return selected


def update(state: HACOState, batch: Mapping[str, Any]) -> tuple[HACOState, dict]:
    """One jitted HACO update on a batch dict (keys :data:`BATCH_KEYS`; extras ignored).

    Returns the new state and a dict of scalar metrics (device arrays).
    """
    return _update_jit(state, select_batch(batch, leading=0))


def update_many(state: HACOState, batches: Mapping[str, Any]) -> tuple[HACOState, dict]:
    """``K`` updates in one ``lax.scan``; every array in ``batches`` has a leading ``K`` axis.

    Equal to ``K`` calls of :func:`update`; metrics come back stacked with shape ``(K,)``.
    """
    return _update_many_jit(state, select_batch(batches, leading=1))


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


def act(state: HACOState, obs, key: jax.Array, deterministic: bool = False):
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


def jitted_updates(step_fn, batch_keys: tuple):
    """``(update, update_many)`` of a pure learner step ``step_fn(state, batch, *extra) -> (state,
    metrics)``: ``update`` runs one jitted step on a batch dict of ``(B, ...)`` arrays,
    ``update_many`` ``K`` steps in one ``lax.scan`` over ``(K, B, ...)`` arrays. Both keep only
    ``batch_keys`` (as float32; extras are dropped, a missing key is a ``KeyError``); further
    arguments ``*extra`` (pytrees of arrays, e.g. GAIL's demonstrations) are passed unchanged to
    every step. Used by the baselines (SAC-RS, HG-DAgger/IWR, GAIL); HACO's own :func:`update`
    also checks shapes."""
    one = jax.jit(step_fn)
    many = jax.jit(lambda state, batches, *extra: jax.lax.scan(lambda s, b: step_fn(s, b, *extra), state, batches))

    def select(batch):
        missing = [k for k in batch_keys if k not in batch]
        if missing:
            raise KeyError(f"batch is missing keys {missing}; expected {list(batch_keys)}")
        return {k: jnp.asarray(batch[k], jnp.float32) for k in batch_keys}

    def update(state, batch, *extra):
        return one(state, select(batch), *extra)

    def update_many(state, batches, *extra):
        return many(state, select(batches), *extra)

    return update, update_many
