"""SAC with reward shaping (SAC-RS): the RL reference, on HACO's networks and losses.

The critic regresses onto ``r - cost_penalty * c_env + gamma (1 - d)(min Qtarg - alpha log pi)``;
the actor and temperature reuse :func:`haco_jax.losses.policy_loss` (without Q_int) and
:func:`haco_jax.losses.temperature_loss`. The state has the layout of HACO's (flax
``TrainState``s, the critic's with its target), so ``train_state.act``, evaluation, checkpoints
and policy files work unchanged.
"""

from __future__ import annotations

from typing import Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
from flax.training.train_state import TrainState

from haco_jax import losses
from haco_jax.config import SACConfig
from haco_jax.learners.base import Learner, Pure
from haco_jax.train_state import (
    TargetTrainState,
    apply_all_gradients,
    critic_state,
    jitted_updates,
    networks,
    optimizers,
    train_state,
    trainable,
)

BATCH_KEYS = ("obs", "behavior_action", "reward", "env_cost", "next_obs", "terminated")
TRAINABLE = ("actor", "q", "temperature")  # the sub-states one update steps (also CQL's)


@struct.dataclass
class SACState:
    step: jax.Array  # int32 scalar: gradient updates done
    rng: jax.Array  # PRNG key of the update's policy samples
    actor: TrainState
    q: TargetTrainState
    temperature: TrainState
    config: SACConfig = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def create(config: SACConfig, obs_dim: int, act_dim: int, seed: int) -> SACState:
    """A fresh SAC-RS state: random networks, the critic's target equal to it."""
    return new_state(SACState, config, obs_dim, act_dim, seed)


def new_state(cls: type, config, obs_dim: int, act_dim: int, seed: int, extra_critics: tuple = (), **fields):
    """A fresh ``cls`` (:class:`SACState` or a subclass, e.g. CQL's or SAC-Lag's): random
    networks from ``seed``, each critic's target equal to it. ``extra_critics``: the names of
    further twin-critic fields (SAC-Lag's ``cost_q``), each from its own key after ``q``'s;
    ``fields``: the subclass's other fields."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 3 + len(extra_critics))
    actor, (q, *extra), temperature = init_networks(config, obs_dim, act_dim, keys[0], tuple(keys[1:-1]))
    return cls(
        step=jnp.zeros((), jnp.int32),
        rng=keys[-1],
        actor=actor,
        q=q,
        temperature=temperature,
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
        **dict(zip(extra_critics, extra)),
        **fields,
    )


def init_networks(config, obs_dim: int, act_dim: int, k_actor: jax.Array, critic_keys: tuple):
    """The fresh ``(actor, critics, temperature)`` train states of a SAC-family config (SAC-RS,
    SAC-Lag, CQL): the actor initialised from ``k_actor``, one twin critic (its target equal to it)
    per key of ``critic_keys`` (a list), the temperature at ``initial_alpha``; the optimizers of
    :func:`haco_jax.train_state.optimizers` (plain Adam at the config's learning rates; cached, so
    equal configs share jits)."""
    actor, critic, temperature = networks(config, act_dim)
    actor_opt, critic_opt, alpha_opt = optimizers(config)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    action = jnp.zeros((1, act_dim), jnp.float32)
    return (
        train_state(actor, actor.init(k_actor, obs), actor_opt),
        [critic_state(critic, critic.init(k, obs, action), critic_opt) for k in critic_keys],
        train_state(temperature, temperature.init(jax.random.PRNGKey(0)), alpha_opt),
    )


def critic_loss(
    q_params, q_target_params, critic, batch, next_action, next_log_prob, alpha, gamma: float, cost_penalty: float
):
    """Soft TD loss on the shaped reward ``r - cost_penalty * c_env``; returns (loss, metrics)."""
    not_done = 1.0 - batch["terminated"]
    reward = batch["reward"] - cost_penalty * batch["env_cost"]
    q = critic.apply(q_params, batch["obs"], batch["behavior_action"])  # (M, B)
    q_next = jnp.min(critic.apply(q_target_params, batch["next_obs"], next_action), axis=0)
    target = losses.sg(reward + gamma * not_done * (q_next - alpha * next_log_prob))
    loss = losses.td_regression(q, target)
    return loss, {"sac/q_loss": loss, "sac/q": jnp.mean(q)}


def policy_samples(state, actor, batch: Mapping[str, jax.Array]):
    """The pre-drawn randomness and constants of one SAC-family step from ``state.rng``: returns
    ``(next rng, noise_now (B, A) for the actor's a ~ pi(.|s), alpha = exp(log_alpha), next_action
    (B, A) a' ~ pi(.|s'), next_log_prob (B,))``, the last two stop-gradient (the TD target's)."""
    batch_size = batch["obs"].shape[0]
    rng, k_next, k_now = jax.random.split(state.rng, 3)
    noise_next = jax.random.normal(k_next, (batch_size, state.act_dim))
    noise_now = jax.random.normal(k_now, (batch_size, state.act_dim))
    alpha = jnp.exp(state.temperature.params["params"]["log_alpha"])
    next_action, next_log_prob = losses.policy_action(actor, state.actor.params, batch["next_obs"], noise_next)
    return rng, noise_now, alpha, losses.sg(next_action), losses.sg(next_log_prob)


def _update_step(state: SACState, batch: Mapping[str, jax.Array]):
    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    rng, noise_now, alpha, next_action, next_log_prob = policy_samples(state, actor, batch)

    def total(p):
        q_loss, metrics = critic_loss(
            p["q"],
            state.q.target_params,
            critic,
            batch,
            next_action,
            next_log_prob,
            alpha,
            config.gamma,
            config.cost_penalty,
        )
        pi_loss, pi_metrics = losses.policy_loss(
            p["actor"], p["q"], None, actor, critic, batch["obs"], noise_now, alpha, "min"
        )
        a_loss, a_metrics = losses.temperature_loss(
            p["temperature"], pi_metrics["policy/log_prob"], config.resolved_target_entropy(state.act_dim)
        )
        return q_loss + pi_loss + a_loss, {**metrics, **pi_metrics, **a_metrics}

    (_, metrics), grads = jax.value_and_grad(total, has_aux=True)(trainable(state, TRAINABLE))
    return apply_all_gradients(state, grads, config.tau, rng=rng), metrics


#: The traced step, also GAIL's generator step (:mod:`haco_jax.learners.gail`).
update_step = _update_step
#: ``update(state, batch)``: one jitted step (keys ``BATCH_KEYS``; extras ignored);
#: ``update_many(state, batches)``: ``K`` steps in one ``lax.scan`` (leading ``K`` axis).
update, update_many = jitted_updates(_update_step, BATCH_KEYS)


# ------------------------------------------------------------------- the trainer's learner
class SACLearner(Learner):
    """SAC with reward shaping, the agent driving alone (:mod:`haco_jax.learners.sac`)."""

    method = "sac-rs"
    needs_human = False
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("sac/q_loss", "sac/q", "policy/loss", "policy/log_prob", "alpha/value")
