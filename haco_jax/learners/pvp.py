"""PVP, Proxy Value Propagation (Peng et al., NeurIPS 2023) on TD3: HACO's successor.

Reward-free: nothing here reads the env reward or cost, nor HACO's intervention cost. Shapes:
``B`` batch rows, ``O`` obs dim, ``A`` action dim, ``M`` = 2 twin critic members. Per update:

* target action (TD3's smoothing): ``a' = clip(pi_targ(s') + clip(sigma * eps, -c, c), -1, 1)``,
  ``eps ~ N(0, I)`` pre-drawn (:func:`target_action`; ``sigma`` = ``target_policy_noise``,
  ``c`` = ``target_noise_clip``);
* reward-free TD on every row: ``y = gamma (1 - d) min_j Qtarg_j(s', a')`` and
  ``L_TD = sum_i mean_b [m_b * 0.5 (Q_i(s, a_b) - y)^2]`` with ``m_b = 0`` on the first row of a
  takeover when ``stop_td_at_takeover_start`` (else 1); ``a_b`` is the executed action (the
  human's on takeover rows);
* proxy values on takeover rows (``I_b = 1``):
  ``L_PV = w * sum_i mean_b I_b [(Q_i(s, a_h) - q)^2 + (Q_i(s, a_n) + q)^2]``: the human's action
  towards ``+q``, the agent's proposal towards ``-q`` (``w`` = ``pv_weight``, ``q`` =
  ``q_value_bound``);
* actor (TD3, delayed): ``L_pi = -mean_b Q_1(s, pi(s))``, the first critic member held constant,
  with ``pi(s) = tanh(mu(s))`` the mean of HACO's tanh-Gaussian actor. Every ``policy_delay``-th
  update applies it and Polyak-averages the target actor and the target critics with ``tau``;
  the critics learn on every update.

Each loss is a pure function of parameters, a batch and pre-drawn noise (:func:`critic_loss`,
:func:`actor_loss`, checked against float64 references); :func:`pvp_objective` is their sum in
one pass (the critic scores ``[a_b, a_n, pi(s)]`` in one call, the last slot with frozen
parameters), on HACO's fast path (bf16 products with f32 accumulation where
``matmul_dtype`` resolves to bfloat16; ``update_many`` scans blocks of updates). The actor is
HACO's module, so acting, evaluation, checkpoints, ``policy.msgpack`` and ``haco eval`` are
every other method's.

Batches are balanced as the authors' are: ``takeover_fraction`` (0.5) of each batch from the
takeover rows (their human buffer), the rest from the agent rows (their agent buffer). The
``takeover_start`` column is computed from the buffer's time order when a batch is gathered
(:func:`gather`, :meth:`haco_jax.buffer.ReplayBuffer.takeover_starts`).

Differences from the authors' code (``metadriverse/pvp``: ``pvp/pvp_td3.py``,
``pvp/sb3/haco/haco_buffer.py``, ``pvp/experiments/metadrive/``) that we keep:

1. **Proxy-value rows.** There, ``mean(I * mse(Q(s, a_b), +q))`` reduces the squared error over
   the whole batch *before* multiplying by the takeover flags, so the term is
   ``mean(I) * mean_b (Q(s, a_b) - q)^2`` (and likewise ``-q`` at ``a_n``) over *every* row,
   agent rows included (where ``a_b = a_n``, so those rows are pulled towards 0). We apply it
   per row on the takeover rows only, as the paper's ``J^PV`` over the human buffer states,
   normalised by the batch size as theirs is.
2. **The first takeover row.** Their env reports ``takeover = False`` on the step a takeover
   starts (``takeover_start = True`` instead), so that row gets neither the proxy-value loss
   nor (with ``intervention_start_stop_td``) the TD loss. In our buffer the first row of a
   takeover is a takeover row (the human's action was executed): it gets the proxy-value loss,
   and the TD loss is dropped there (``stop_td_at_takeover_start``), as theirs.
3. **One step, one set of parameters.** There the critic is stepped first and the delayed actor
   loss uses the stepped critic; here both losses are evaluated at the parameters the update
   starts from and differentiated in one pass (as HACO's update here).
4. **Update blocks.** They update after every env step; the trainer here updates in blocks of
   ``update_block`` (25) with batches drawn before the block, as for HACO (the policy acts with
   parameters at most 24 env steps old).
5. **Balanced sampling fallback.** They sample from one buffer alone until *both* hold more
   than ``batch_size`` rows, and skip the update while neither does; here the batch is balanced
   as soon as both kinds of rows exist, drawn with replacement from the first update on (one
   buffer, :meth:`haco_jax.buffer.ReplayBuffer.sample_indices`).
6. **The actor network.** TD3's actor is an MLP with a tanh output; ours is HACO's
   tanh-Gaussian actor of which only the mean head is used (its log-std head gets no gradient
   and is never read by training, acting or the default evaluation).
7. **Products.** bf16 operands with f32 accumulation where the hardware has fast bf16
   (``matmul_dtype="auto"``); theirs are f32 (PyTorch).
8. **One replay buffer** of ``buffer_capacity`` rows instead of two of 50K: the same rows in any
   run under 50K steps.
9. **Initialisation**: flax LeCun-normal weights and zero biases (this project's networks), not
   PyTorch's default uniform ones.
"""

from __future__ import annotations

import functools
from typing import Any, Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from haco_jax.config import PVPConfig
from haco_jax.learners.base import Learner, Pure
from haco_jax.learners.td3 import act, deterministic_action, target_action
from haco_jax.networks import DTYPES, CriticEnsemble
from haco_jax.train_state import (
    TargetTrainState,
    actor_module,
    critic_state,
    jitted_updates,
)

BATCH_KEYS = ("obs", "agent_action", "behavior_action", "takeover", "takeover_start", "next_obs", "terminated")
#: The buffer fields of a batch (``takeover_start`` is computed from them, :func:`gather`).
STORED_KEYS = tuple(k for k in BATCH_KEYS if k != "takeover_start")

sg = jax.lax.stop_gradient


@struct.dataclass
class PVPState:
    """The learner's carry: the actor and the twin critic, each with its target network."""

    step: jax.Array  # int32 scalar: gradient updates done
    rng: jax.Array  # PRNG key of the target-smoothing noise
    actor: TargetTrainState
    q: TargetTrainState
    config: PVPConfig = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


@struct.dataclass
class PVPSettings:
    """The static hyper-parameters of the losses (from :class:`~haco_jax.config.PVPConfig`)."""

    gamma: float = struct.field(pytree_node=False)
    pv_weight: float = struct.field(pytree_node=False, default=1.0)
    q_value_bound: float = struct.field(pytree_node=False, default=1.0)
    stop_td_at_takeover_start: bool = struct.field(pytree_node=False, default=True)

    @classmethod
    def from_config(cls, config: PVPConfig) -> "PVPSettings":
        return cls(config.gamma, config.pv_weight, config.q_value_bound, config.stop_td_at_takeover_start)


@functools.lru_cache(maxsize=None)
def networks(config: PVPConfig, act_dim: int):
    """The (actor, twin critic) modules of a config, products in its ``matmul_dtype``; cached."""
    dtype = DTYPES[config.matmul_dtype]
    return actor_module(config, act_dim, dtype), CriticEnsemble(config.hidden_sizes, num_members=2, compute_dtype=dtype)


@functools.lru_cache(maxsize=None)
def optimizers(config: PVPConfig):
    """``(actor, critic)`` plain Adam optimizers (cached: equal configs share compiled updates)."""
    return optax.adam(config.actor_lr), optax.adam(config.critic_lr)


def create(config: PVPConfig, obs_dim: int, act_dim: int, seed: int) -> PVPState:
    """A fresh state: random networks, each target equal to its online network."""
    if obs_dim < 1 or act_dim < 1:
        raise ValueError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
    actor, critic = networks(config, act_dim)
    actor_opt, critic_opt = optimizers(config)
    k_actor, k_q, k_rng = jax.random.split(jax.random.PRNGKey(seed), 3)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    action = jnp.zeros((1, act_dim), jnp.float32)
    return PVPState(
        step=jnp.zeros((), jnp.int32),
        rng=k_rng,
        actor=critic_state(actor, actor.init(k_actor, obs), actor_opt),  # a train state with its target
        q=critic_state(critic, critic.init(k_q, obs, action), critic_opt),
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
    )


# ------------------------------------------------------------------------------ losses
def _critic_terms(q_behavior, q_agent, q_next, batch, settings: PVPSettings):
    """The critic loss from critic outputs: ``q_behavior`` / ``q_agent`` (M, B) = Q_i(s, a_b) /
    Q_i(s, a_n), ``q_next`` (B,) = min_j Qtarg_j(s', a'). Returns ``(loss, metrics)``."""
    st = settings
    not_done = 1.0 - batch["terminated"].astype(jnp.float32)
    takeover = batch["takeover"].astype(jnp.float32)
    target = sg(st.gamma * not_done * q_next)  # (B,), no reward
    if st.stop_td_at_takeover_start:
        td_mask = 1.0 - batch["takeover_start"].astype(jnp.float32)
    else:
        td_mask = jnp.ones_like(takeover)
    td = jnp.sum(jnp.mean(td_mask * 0.5 * (q_behavior - target) ** 2, axis=-1))
    bound = st.q_value_bound
    pv_rows = (q_behavior - bound) ** 2 + (q_agent + bound) ** 2  # (M, B)
    pv = st.pv_weight * jnp.sum(jnp.mean(takeover * pv_rows, axis=-1))
    n_takeover = jnp.maximum(jnp.sum(takeover), 1.0)
    metrics = {
        "pvp/td_loss": td,
        "pvp/pv_loss": pv,
        "pvp/q_behavior": jnp.mean(q_behavior),
        "pvp/target": jnp.mean(target),
        # means over the batch's takeover rows (0 when it holds none)
        "pvp/q_human": jnp.sum(jnp.mean(q_behavior, axis=0) * takeover) / n_takeover,
        "pvp/q_novice": jnp.sum(jnp.mean(q_agent, axis=0) * takeover) / n_takeover,
    }
    return td + pv, metrics


def critic_loss(q_params, q_target_params, critic, batch, next_action, settings: PVPSettings):
    """Twin-critic loss ``L_TD + L_PV`` (module docstring). ``batch``: ``obs`` / ``next_obs``
    (B, O), ``behavior_action`` / ``agent_action`` (B, A), ``takeover``, ``takeover_start``,
    ``terminated`` (B,); ``next_action`` (B, A) from :func:`target_action`. Returns
    ``(loss, metrics)``."""
    q = critic.apply(q_params, batch["obs"], jnp.stack([batch["behavior_action"], batch["agent_action"]]))
    q_next = jnp.min(critic.apply(q_target_params, batch["next_obs"], next_action), axis=0)
    return _critic_terms(q[:, 0], q[:, 1], q_next, batch, settings)


def actor_loss(actor_params, q_params, actor, critic, obs):
    """TD3's ``-mean_b Q_1(s, pi(s))`` with the critic held constant. Returns ``(loss, metrics)``."""
    q1 = critic.apply(sg(q_params), obs, deterministic_action(actor, actor_params, obs))[0]
    loss = -jnp.mean(q1)
    return loss, {"policy/loss": loss}


def pvp_objective(params, q_target_params, actor, critic, batch, next_action, settings: PVPSettings):
    """``L_TD + L_PV + L_pi`` in one pass; equal in value and gradient to :func:`critic_loss` plus
    :func:`actor_loss` (tested). The critic scores ``[a_b, a_n, pi(s)]`` in one call, so the
    state projection of ``s`` is computed once; the ``pi(s)`` slot is scored with frozen critic
    parameters and is the only slot whose action gradient is computed. ``params``: ``actor``
    and ``q``."""
    obs = batch["obs"]
    action = deterministic_action(actor, params["actor"], obs)
    actions = jnp.stack([batch["behavior_action"], batch["agent_action"], action])
    q = critic.apply(params["q"], obs, actions, trainable=2, action_grad_from=2)  # (M, 3, B)
    q_next = jnp.min(critic.apply(q_target_params, batch["next_obs"], next_action), axis=0)
    total, metrics = _critic_terms(q[:, 0], q[:, 1], q_next, batch, settings)
    pi_loss = -jnp.mean(q[0, 2])
    metrics["policy/loss"] = pi_loss
    return total + pi_loss, metrics


# ------------------------------------------------------------------------------ update
def _select(do: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where the bool scalar ``do`` holds, else ``old`` (leaf by leaf)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(do, a, b), new, old)


def _update_step(state: PVPState, batch: Mapping[str, jax.Array]):
    """One PVP update (traced): the critics every time; the actor and the Polyak averaging of
    both targets every ``policy_delay``-th update (the ``policy_delay``-th, ``2 policy_delay``-th,
    ... counting from 1, as TD3's counter)."""
    config = state.config
    actor, critic = networks(config, state.act_dim)
    rng, key = jax.random.split(state.rng)
    noise = jax.random.normal(key, (batch["obs"].shape[0], state.act_dim), jnp.float32)
    next_action = target_action(
        actor, state.actor.target_params, batch["next_obs"], noise, config.target_policy_noise, config.target_noise_clip
    )
    params = {"actor": state.actor.params, "q": state.q.params}
    (_, metrics), grads = jax.value_and_grad(pvp_objective, has_aux=True)(
        params, state.q.target_params, actor, critic, batch, next_action, PVPSettings.from_config(config)
    )
    delayed = (state.step + 1) % config.policy_delay == 0
    q = state.q.apply_gradients(grads=grads["q"])
    q = q.replace(target_params=_select(delayed, optax.incremental_update(q.params, q.target_params, config.tau),
                                        q.target_params))  # fmt: skip
    new_actor = _select(delayed, state.actor.apply_gradients(grads=grads["actor"]).soft_update(config.tau), state.actor)
    metrics["pvp/actor_updated"] = delayed.astype(jnp.float32)
    metrics["takeover_fraction"] = jnp.mean(batch["takeover"].astype(jnp.float32))
    return state.replace(step=state.step + 1, rng=rng, actor=new_actor, q=q), metrics


#: The traced step (for benchmarks and tests).
update_step = _update_step
#: ``update(state, batch)``: one jitted step (keys ``BATCH_KEYS``; extras ignored);
#: ``update_many(state, batches)``: ``K`` steps in one ``lax.scan`` (leading ``K`` axis).
update, update_many = jitted_updates(_update_step, BATCH_KEYS)


def gather(buffer, indices: np.ndarray) -> dict:
    """The batch (:data:`BATCH_KEYS`) of the buffer rows at ``indices`` (``(B,)`` or ``(K, B)``):
    the stored fields and the computed ``takeover_start``."""
    rows = buffer.gather(indices, STORED_KEYS)
    rows["takeover_start"] = buffer.takeover_starts(indices)
    return rows


# ------------------------------------------------------------------- the trainer's learner
class PVPLearner(Learner):
    """PVP (Peng et al. 2023), proxy value propagation on TD3 (:mod:`haco_jax.learners.pvp`): the
    human's takeovers drive it as they drive HACO; its batches carry ``takeover_start``
    (:func:`gather`) and it acts with TD3's deterministic actor (:func:`haco_jax.learners.td3.act`)."""

    method = "pvp"
    needs_human = True
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("pvp/td_loss", "pvp/pv_loss", "pvp/q_human", "pvp/q_novice", "pvp/q_behavior", "pvp/target",
                   "policy/loss")  # fmt: skip

    def act(self, state, obs, key, deterministic: bool = False):
        return act(state, obs, key, deterministic)

    def gather(self, buffer, indices):
        return gather(buffer, indices)
