"""The shared part of the on-policy learners (PPO-RS, PPO-Lag, CPO): state, GAE, value fits.

One update (:func:`make_updates`) reads one rollout: the ``T = rollout_length`` buffer rows of
the last ``T`` env steps in time order (:class:`haco_jax.training.schedule.OnPolicyScheduler`). Since the
parameters did not change while it was collected, everything "old" is recomputed from the rows
at update time: the acting policy's pre-tanh Gaussian and log-probabilities of the executed
actions, ``V(obs)`` and ``V(next_obs)``. Then:

1. GAE (:func:`gae`) of the reward ``r - cost_penalty * c`` and, with ``cost_critic``
   (PPO-Lag's ``lagrangian``; CPO), of the cost ``c``:
   ``delta_t = x_t + gamma (1 - terminated_t) V(next_obs_t) - V(obs_t)`` and
   ``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}`` with ``done = terminated or
   truncated``, so a truncated episode and the rollout's last row bootstrap with
   ``V(next_obs)`` and a terminated row does not; value targets ``A + V``.
2. The mean cost and the mean length (steps) of the episodes that ended in the rollout
   (:func:`episode_cost_estimate`; the part of an episode collected in earlier rollouts is
   carried in the state; a rollout where none ends keeps the last estimates, and the length is
   the running episode's until one has ended) and, with ``lagrangian``, the multiplier step
   ``lambda <- max(0, lambda + lagrange_lr (J_c - cost_limit))``.
3. The policy-improvement step, a swappable pure function ``policy_step(actor, rollout,
   episode_cost, config) -> (actor, metrics)`` (:class:`Rollout`; PPO's is
   :func:`haco_jax.learners.ppo.policy_step`).
4. The value (and, with ``cost_critic``, cost-value) regressions: ``epochs`` passes of Adam on minibatches of the
   squared error to the targets, the same minibatches as the policy step's.
5. RLlib's adaptive KL coefficient from the step's ``"ppo/kl"`` metric (when it reports one).

A config provides ``gamma``, ``gae_lambda``, ``rollout_length``, ``minibatch_size``, ``epochs``,
``lr`` (actor Adam), ``value_lr``, ``kl_coeff``, ``kl_target``, ``normalize_advantages``,
``cost_penalty``, ``cost_critic``, ``lagrangian`` (with it ``cost_limit``, ``lagrange_lr``,
``lagrange_init``), the actor's ``hidden_sizes`` / ``log_std_min`` / ``log_std_max`` and
``matmul_dtype`` (:class:`~haco_jax.config.PPOConfig`,
:class:`~haco_jax.config.CPOConfig`).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from haco_jax.networks import DTYPES, MLP, tanh_gaussian_log_prob
from haco_jax.train_state import actor_module, jitted_updates, train_state

BATCH_KEYS = ("obs", "behavior_action", "reward", "env_cost", "next_obs", "terminated", "truncated")


@struct.dataclass
class OnPolicyState:
    """An on-policy learner's carry (a pytree; ``config`` static). ``actor`` is HACO's
    tanh-Gaussian actor, so :func:`haco_jax.train_state.act`, evaluation and policy files work."""

    step: jax.Array  # int32 scalar: updates (rollouts) done
    rng: jax.Array  # PRNG key of the minibatch permutations
    actor: TrainState
    value: TrainState  # V(s) of the (shaped) reward
    cost_value: TrainState  # V_c(s) of the cost (trained only with ``cost_critic``)
    penalty: jax.Array  # f32 scalar: the Lagrange multiplier lambda >= 0 (stays 0 without lagrangian)
    kl_coeff: jax.Array  # f32 scalar: the adaptive KL coefficient
    episode_cost: jax.Array  # f32 scalar: the last mean episode cost estimate
    cost_carry: jax.Array  # f32 scalar: env cost of the episode still running at the last rollout's end
    episode_length: jax.Array  # f32 scalar: the last mean episode length estimate (env steps; 0 before any)
    length_carry: jax.Array  # f32 scalar: env steps of the episode still running at the last rollout's end
    config: Any = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


@struct.dataclass
class Rollout:
    """What the policy-improvement step gets: ``T`` rows in time order (``O`` obs, ``A`` action dims).

    ``obs`` (T, O); ``actions`` (T, A) the executed actions in (-1, 1); ``old_log_prob`` (T,) their
    log-probability under the acting policy (nats); ``old_mean``, ``old_log_std`` (T, A) its pre-tanh
    Gaussian; ``adv_reward`` (T,) reward GAE advantages (standardized with ``normalize_advantages``);
    ``adv_cost`` (T,) cost advantages in cost units (centred with ``normalize_advantages``, never
    scaled; zeros without ``cost_critic``); ``returns`` and ``cost_returns`` (T,) the value
    targets; ``penalty`` () the multiplier lambda after this rollout's step (0 without
    ``lagrangian``); ``kl_coeff`` () the KL coefficient; ``episode_length`` () the mean episode
    length estimate (env steps, module doc step 2); ``key`` the PRNG key of the step's randomness."""

    obs: jax.Array
    actions: jax.Array
    old_log_prob: jax.Array
    old_mean: jax.Array
    old_log_std: jax.Array
    adv_reward: jax.Array
    adv_cost: jax.Array
    returns: jax.Array
    cost_returns: jax.Array
    penalty: jax.Array
    kl_coeff: jax.Array
    episode_length: jax.Array
    key: jax.Array


#: The :class:`Rollout` fields with one entry per row (a minibatch slices these).
ROW_FIELDS = ("obs", "actions", "old_log_prob", "old_mean", "old_log_std", "adv_reward", "adv_cost", "returns",
              "cost_returns")  # fmt: skip

PolicyStep = Callable[[TrainState, Rollout, jax.Array, Any], tuple[TrainState, dict]]


@functools.lru_cache(maxsize=None)
def modules(config: Any, act_dim: int):
    """The (actor, value network) modules of a config; the value network is an MLP ``(N, O) -> (1, N)``."""
    dtype = DTYPES[config.matmul_dtype]
    return actor_module(config, act_dim, dtype), MLP(config.hidden_sizes, 1, dtype)


def create(config: Any, obs_dim: int, act_dim: int, seed: int) -> OnPolicyState:
    """A fresh state: random actor, value and cost-value networks, lambda = ``lagrange_init``."""
    actor, value = modules(config, act_dim)
    k_actor, k_v, k_c, k_rng = jax.random.split(jax.random.PRNGKey(seed), 4)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    penalty = config.lagrange_init if config.lagrangian else 0.0
    return OnPolicyState(
        step=jnp.zeros((), jnp.int32),
        rng=k_rng,
        actor=train_state(actor, actor.init(k_actor, obs), optax.adam(config.lr)),
        value=train_state(value, value.init(k_v, obs, rows=True), optax.adam(config.value_lr)),
        cost_value=train_state(value, value.init(k_c, obs, rows=True), optax.adam(config.value_lr)),
        penalty=jnp.asarray(penalty, jnp.float32),
        kl_coeff=jnp.asarray(config.kl_coeff, jnp.float32),
        episode_cost=jnp.zeros((), jnp.float32),
        cost_carry=jnp.zeros((), jnp.float32),
        episode_length=jnp.zeros((), jnp.float32),
        length_carry=jnp.zeros((), jnp.float32),
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
    )


# ------------------------------------------------------------------------------------ maths
def gae(rewards, values, next_values, terminated, done, gamma: float, lam: float) -> jax.Array:
    """GAE advantages (T,) of a rollout in time order (all inputs (T,); see the module docstring)."""
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values

    def back(carry, x):
        delta, d = x
        adv = delta + gamma * lam * (1.0 - d) * carry
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros((), deltas.dtype), (deltas, done), reverse=True)
    return adv


def episode_cost_estimate(costs, done, carry):
    """``(sum of the costs of the episodes that end in the rollout, how many end, the cost of the
    one still running at its end)``; ``carry`` is that running cost from the previous rollout."""

    def fwd(running, x):
        c, d = x
        running = running + c
        return running * (1.0 - d), running * d

    carry, ended = jax.lax.scan(fwd, carry, (costs, done))
    return jnp.sum(ended), jnp.sum(done), carry


def minibatch_indices(key, rows: int, minibatch: int, epochs: int) -> jax.Array:
    """``(epochs * rows / minibatch, minibatch)`` int32 row indices: one permutation per epoch."""
    perms = jax.vmap(lambda k: jax.random.permutation(k, rows))(jax.random.split(key, epochs))
    return perms.reshape(epochs * (rows // minibatch), minibatch)


def fit_value(state: TrainState, obs, targets, indices):
    """Adam steps on ``mean (V(obs[idx]) - targets[idx])^2`` for each row of ``indices`` (S, M);
    returns (state, mean loss over the steps)."""

    def sgd(s, idx):
        def loss_fn(p):
            return jnp.mean((s.apply_fn(p, obs[idx], rows=True)[0] - targets[idx]) ** 2)

        loss, grads = jax.value_and_grad(loss_fn)(s.params)
        return s.apply_gradients(grads=grads), loss

    state, losses = jax.lax.scan(sgd, state, indices)
    return state, jnp.mean(losses)


def adapt_kl(kl_coeff, kl, kl_target: float):
    """RLlib's adaptive KL coefficient: x1.5 when ``kl > 2 kl_target``, x0.5 below ``kl_target / 2``."""
    if kl_target <= 0:
        return kl_coeff
    return jnp.where(kl > 2.0 * kl_target, kl_coeff * 1.5, jnp.where(kl < 0.5 * kl_target, kl_coeff * 0.5, kl_coeff))


# ------------------------------------------------------------------------------------ the update
def _update(policy_step: PolicyStep, state: OnPolicyState, batch: Mapping[str, jax.Array]):
    config = state.config
    obs, next_obs = batch["obs"], batch["next_obs"]
    terminated, cost = batch["terminated"], batch["env_cost"]
    done = jnp.maximum(terminated, batch["truncated"])

    def values(ts):
        return ts.apply_fn(ts.params, obs, rows=True)[0], ts.apply_fn(ts.params, next_obs, rows=True)[0]

    v, v_next = values(state.value)
    adv_r = gae(
        batch["reward"] - config.cost_penalty * cost, v, v_next, terminated, done, config.gamma, config.gae_lambda
    )
    returns = adv_r + v
    ended_cost, ended, carry = episode_cost_estimate(cost, done, state.cost_carry)
    episode_cost = jnp.where(ended > 0, ended_cost / jnp.maximum(ended, 1.0), state.episode_cost)
    ended_length, _, length_carry = episode_cost_estimate(jnp.ones_like(cost), done, state.length_carry)
    previous_length = jnp.where(state.episode_length > 0, state.episode_length, length_carry)
    episode_length = jnp.where(ended > 0, ended_length / jnp.maximum(ended, 1.0), previous_length)
    if config.cost_critic:
        vc, vc_next = values(state.cost_value)
        adv_c = gae(cost, vc, vc_next, terminated, done, config.gamma, config.gae_lambda)
        cost_returns = adv_c + vc
    else:
        adv_c = cost_returns = jnp.zeros_like(adv_r)
    if config.lagrangian:
        penalty = jnp.maximum(0.0, state.penalty + config.lagrange_lr * (episode_cost - config.cost_limit))
    else:
        penalty = state.penalty
    if config.normalize_advantages:
        adv_r = (adv_r - jnp.mean(adv_r)) / (jnp.std(adv_r) + 1e-8)
        adv_c = adv_c - jnp.mean(adv_c)
    mean, log_std = state.actor.apply_fn(state.actor.params, obs)
    actions = batch["behavior_action"]
    rng, key = jax.random.split(state.rng)
    rollout = Rollout(
        obs=obs, actions=actions, old_log_prob=tanh_gaussian_log_prob(mean, log_std, actions),
        old_mean=mean, old_log_std=log_std, adv_reward=adv_r, adv_cost=adv_c, returns=returns,
        cost_returns=cost_returns, penalty=penalty, kl_coeff=state.kl_coeff, episode_length=episode_length, key=key,
    )  # fmt: skip
    actor, metrics = policy_step(state.actor, rollout, episode_cost, config)
    indices = minibatch_indices(key, obs.shape[0], config.minibatch_size, config.epochs)
    value, v_loss = fit_value(state.value, obs, returns, indices)
    metrics = {**metrics, "value/loss": v_loss, "value/v": jnp.mean(v), "rollout/episode_cost": episode_cost,
               "rollout/episode_length": episode_length}  # fmt: skip
    cost_value = state.cost_value
    if config.cost_critic:
        cost_value, c_loss = fit_value(cost_value, obs, cost_returns, indices)
        metrics["cost_value/loss"] = c_loss
    if config.lagrangian:
        metrics["lagrange/penalty"] = penalty
    kl_coeff = adapt_kl(state.kl_coeff, metrics["ppo/kl"], config.kl_target) if "ppo/kl" in metrics else state.kl_coeff
    metrics["ppo/kl_coeff"] = state.kl_coeff
    return state.replace(
        step=state.step + 1, rng=rng, actor=actor, value=value, cost_value=cost_value, penalty=penalty,
        kl_coeff=kl_coeff, episode_cost=episode_cost, cost_carry=carry, episode_length=episode_length,
        length_carry=length_carry,
    ), metrics  # fmt: skip


def make_updates(policy_step: PolicyStep):
    """``(update, update_many)`` of the on-policy learner whose improvement step is
    ``policy_step``: ``update(state, rollout rows)`` is one jitted update on a dict of ``(T, ...)``
    arrays (:data:`BATCH_KEYS`, rows in time order); ``update_many`` scans over ``(K, T, ...)``."""
    return jitted_updates(functools.partial(_update, policy_step), BATCH_KEYS)
