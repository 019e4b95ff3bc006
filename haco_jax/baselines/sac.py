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
from haco_jax.train_state import TargetTrainState, critic_state, jitted_updates, networks, optimizers, train_state

BATCH_KEYS = ("obs", "behavior_action", "reward", "env_cost", "next_obs", "terminated")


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
    actor, critic, temperature = networks(config, act_dim)
    actor_opt, critic_opt, alpha_opt = optimizers(config)  # plain Adam each; cached, so equal configs share jits
    k_actor, k_q, k_rng = jax.random.split(jax.random.PRNGKey(seed), 3)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    action = jnp.zeros((1, act_dim), jnp.float32)
    return SACState(
        step=jnp.zeros((), jnp.int32),
        rng=k_rng,
        actor=train_state(actor, actor.init(k_actor, obs), actor_opt),
        q=critic_state(critic, critic.init(k_q, obs, action), critic_opt),
        temperature=train_state(temperature, temperature.init(jax.random.PRNGKey(0)), alpha_opt),
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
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


def _update_step(state: SACState, batch: Mapping[str, jax.Array]):
    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    batch_size = batch["obs"].shape[0]
    rng, k_next, k_now = jax.random.split(state.rng, 3)
    noise_next = jax.random.normal(k_next, (batch_size, state.act_dim))
    noise_now = jax.random.normal(k_now, (batch_size, state.act_dim))
    alpha = jnp.exp(state.temperature.params["params"]["log_alpha"])
    next_action, next_log_prob = losses.policy_action(actor, state.actor.params, batch["next_obs"], noise_next)
    next_action, next_log_prob = losses.sg(next_action), losses.sg(next_log_prob)

    def total(trainable):
        q_loss, metrics = critic_loss(
            trainable["q"],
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
            trainable["actor"], trainable["q"], None, actor, critic, batch["obs"], noise_now, alpha, "min"
        )
        a_loss, a_metrics = losses.temperature_loss(
            trainable["temperature"], pi_metrics["policy/log_prob"], config.resolved_target_entropy(state.act_dim)
        )
        return q_loss + pi_loss + a_loss, {**metrics, **pi_metrics, **a_metrics}

    trainable = {"actor": state.actor.params, "q": state.q.params, "temperature": state.temperature.params}
    (_, metrics), grads = jax.value_and_grad(total, has_aux=True)(trainable)
    return state.replace(
        step=state.step + 1,
        rng=rng,
        actor=state.actor.apply_gradients(grads=grads["actor"]),
        q=state.q.apply_gradients(grads=grads["q"]).soft_update(config.tau),
        temperature=state.temperature.apply_gradients(grads=grads["temperature"]),
    ), metrics


#: The traced step, also GAIL's generator step (:mod:`haco_jax.baselines.gail`).
update_step = _update_step
#: ``update(state, batch)``: one jitted step (keys ``BATCH_KEYS``; extras ignored);
#: ``update_many(state, batches)``: ``K`` steps in one ``lax.scan`` (leading ``K`` axis).
update, update_many = jitted_updates(_update_step, BATCH_KEYS)
