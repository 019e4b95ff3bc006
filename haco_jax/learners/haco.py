"""HACO: its train state, its pure gradient step and the jitted update (docs/design.md §3).

Public API:
    create(config, obs_dim, act_dim, seed) -> HACOState
    update(state, batch) -> (state, metrics)            one jitted gradient step
    update_many(state, batches) -> (state, metrics)     K steps in one ``lax.scan``
    HACOLearner                                         the trainer's learner

All four losses are evaluated at the parameters the step starts from and differentiated in one
``value_and_grad`` of :func:`haco_objective` (below: their sum, with each critic
scoring all its actions in one call so the state projection of ``s`` is computed once; the
policy's action is scored with frozen critic parameters). The whole step is one XLA program.
The ablation switches in :class:`~haco_jax.config.HACOConfig` are static: they change the
compiled function; so are the stability switches ``grad_clip_norm``
(:func:`haco_jax.train_state.optimizers`) and ``td_loss``/``huber_delta``
(:func:`haco_jax.losses.td_regression`), whose defaults compile today's program unchanged.
The policy acts through :func:`haco_jax.train_state.act`.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

import flax.struct as struct
import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from haco_jax import losses
from haco_jax import train_state as ts
from haco_jax.config import HACOConfig
from haco_jax.learners.base import Learner, Pure
from haco_jax.networks import CriticEnsemble, TanhGaussianActor
from haco_jax.train_state import TargetTrainState, critic_state, jitted_updates, networks, optimizers, train_state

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


@struct.dataclass
class ObjectiveSettings:
    """The static hyper-parameters of :func:`haco_objective` (from :class:`HACOConfig`).

    Attributes:
        gamma: discount factor.
        cql_weight: weight of the conservative term.
        aggregation: ``"min"``/``"max"`` over the twin intervention critics.
        target_entropy: the temperature loss's entropy target (nats).
        use_intervention_q: ``False`` drops Q_int (ablation c).
        td_loss, huber_delta: the TD regression penalty of both critics (``losses.td_regression``).
        conservative_action: the pushed-down action of the conservative term (``losses.pushed_down_q``).
    """

    gamma: float = struct.field(pytree_node=False)
    cql_weight: float = struct.field(pytree_node=False)
    aggregation: str = struct.field(pytree_node=False, default="min")
    target_entropy: float = struct.field(pytree_node=False, default=-2.0)
    use_intervention_q: bool = struct.field(pytree_node=False, default=True)
    td_loss: str = struct.field(pytree_node=False, default="mse")
    huber_delta: float = struct.field(pytree_node=False, default=1.0)
    conservative_action: str = struct.field(pytree_node=False, default="agent")

    @classmethod
    def from_config(cls, config: Any, act_dim: int) -> "ObjectiveSettings":
        """The settings of a :class:`~haco_jax.config.HACOConfig` for ``act_dim`` actions."""
        return cls(config.gamma, config.cql_weight, config.q_int_aggregation, config.resolved_target_entropy(act_dim),
                   config.use_intervention_q, config.td_loss, config.huber_delta,
                   config.conservative_action)  # fmt: skip


@struct.dataclass
class PolicySamples:
    """The policy samples of one update, drawn before the objective (shapes ``B`` rows, ``A``
    action dims): ``next_action`` ``a' ~ pi(.|s')`` (B, A) and ``next_log_prob`` (B,)
    (stop-gradient), ``noise`` (B, A) standard normal for ``a ~ pi(.|s)``; ``candidates``
    (C, B, A) the stop-gradient actions of the ``"logsumexp"`` push-down
    (:func:`haco_jax.losses.conservative_candidates`; ``None`` otherwise)."""

    next_action: jax.Array
    next_log_prob: jax.Array
    noise: jax.Array
    candidates: Optional[jax.Array] = None


def haco_objective(
    params: Mapping[str, losses.Params],
    targets: Mapping[str, losses.Params],
    actor: TanhGaussianActor,
    critic: CriticEnsemble,
    batch: losses.Batch,
    samples: PolicySamples,
    alpha: jax.Array,
    settings: ObjectiveSettings,
) -> tuple[jax.Array, dict]:
    """All four HACO objectives in one pass: ``L_Q + L_C + L_pi + L_alpha``.

    Equal in value and in gradient to the sum of :mod:`haco_jax.losses`' ``proxy_q_loss``,
    ``intervention_q_loss``, ``policy_loss`` and ``temperature_loss`` (tested), but
    each critic scores all its actions in **one** call, so the state projection of ``s`` is
    computed once: the proxy Q at ``[a_b, a_n, a_pi]`` (``[a_b, a_n, sg(a_pi), a_pi]`` when the
    conservative term pushes the policy's action down, ``[a_b, a_n, *candidates, a_pi]`` for its
    ``"logsumexp"`` push-down) and Q_int at ``[a_n, a_pi]``, where the
    ``a_pi`` slot is scored with frozen critic parameters (``trainable`` slots of
    :class:`~haco_jax.networks.CriticEnsemble`) and is the only slot whose action gradient is
    computed (``action_grad_from``).

    ``params`` holds ``actor``, ``proxy_q``, ``temperature`` and (if ``use_intervention_q``)
    ``int_q``; ``targets`` the target parameters ``proxy_q`` and ``int_q``.
    """
    obs = batch["obs"]
    st = settings
    next_action, next_log_prob, noise = samples.next_action, samples.next_log_prob, samples.noise
    action, log_prob = losses.policy_action(actor, params["actor"], obs, noise)

    # data slots [a_b, a_n] (+ sg(a_pi) for a policy push-down, + the candidates for a log-sum-exp
    # one) train the critic; the last slot a_pi is scored with frozen parameters and is the only
    # one whose action gradient is computed
    data = [batch["behavior_action"], batch["agent_action"]]
    data += losses.pushed_down_actions(st.conservative_action, action, samples.candidates)
    k = len(data)
    q = critic.apply(params["proxy_q"], obs, jnp.stack([*data, action]), trainable=k, action_grad_from=k)  # (M, k+1, B)
    q_next = jnp.min(critic.apply(targets["proxy_q"], batch["next_obs"], next_action), axis=0)
    pushed = losses.pushed_down_q(q[:, 1], q[:, 2:k] if k > 2 else None, st.conservative_action)
    total, metrics = losses.proxy_terms(
        q[:, 0], pushed, q_next, batch, next_log_prob, alpha, st.gamma, st.cql_weight, st.td_loss, st.huber_delta
    )
    q_policy = jnp.min(q[:, k], axis=0)
    objective = alpha * log_prob - q_policy
    metrics.update({"policy/log_prob": jnp.mean(log_prob), "policy/q": jnp.mean(q_policy)})
    if st.use_intervention_q:
        qc = critic.apply(
            params["int_q"], obs, jnp.stack([batch["agent_action"], action]), trainable=1, action_grad_from=1
        )
        qc_next = losses.aggregate_members(
            critic.apply(targets["int_q"], batch["next_obs"], next_action), st.aggregation
        )
        qc_loss, qc_metrics = losses.intervention_terms(qc[:, 0], qc_next, batch, st.gamma, st.td_loss, st.huber_delta)
        qc_policy = losses.aggregate_members(qc[:, 1], st.aggregation)
        objective = objective + qc_policy
        total = total + qc_loss
        metrics.update({**qc_metrics, "policy/q_int": jnp.mean(qc_policy)})
    pi_loss = jnp.mean(objective)
    alpha_loss, alpha_metrics = losses.temperature_loss(
        params["temperature"], losses.sg(jnp.mean(log_prob)), st.target_entropy
    )
    metrics.update({"policy/loss": pi_loss, **alpha_metrics})
    return total + pi_loss + alpha_loss, metrics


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
    candidates = None
    if config.conservative_action == "logsumexp":  # its own keys: the default path's stream is unchanged
        k_uniform, k_candidate = jax.random.split(jax.random.fold_in(k_now, 1))
        shape = (config.logsumexp_samples, batch_size, state.act_dim)
        uniform = jax.random.uniform(k_uniform, shape, jnp.float32, -1.0, 1.0)
        candidates = losses.conservative_candidates(
            actor, state.actor.params, batch["obs"], uniform, jax.random.normal(k_candidate, shape, jnp.float32)
        )
    samples = PolicySamples(losses.sg(next_action), losses.sg(next_log_prob), noise_now, candidates)

    trainable = {
        "actor": state.actor.params,
        "proxy_q": state.proxy_q.params,
        "temperature": state.temperature.params,
    }
    if use_int:
        trainable["int_q"] = state.int_q.params
    targets = {"proxy_q": state.proxy_q.target_params, "int_q": state.int_q.target_params}
    (_, metrics), grads = jax.value_and_grad(haco_objective, has_aux=True)(
        trainable,
        targets,
        actor,
        critic,
        batch,
        samples,
        alpha,
        ObjectiveSettings.from_config(config, state.act_dim),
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


#: ``update(state, batch)``: one jitted HACO step on a batch dict (keys :data:`BATCH_KEYS`;
#: extras ignored; the rows of every key must agree); ``update_many(state, batches)``: ``K``
#: steps in one ``lax.scan``, every array with a leading ``K`` axis, metrics stacked ``(K,)``.
update, update_many = jitted_updates(_update_step, BATCH_KEYS, check_shapes=True)


def select_batch(batch: Mapping[str, Any], leading: Optional[int] = 0) -> dict:
    """The :data:`BATCH_KEYS` of ``batch`` as HACO's update takes them (shapes checked)."""
    return ts.select_batch(batch, BATCH_KEYS, leading)


# ------------------------------------------------------------------- the trainer's learner
class HACOLearner(Learner):
    """HACO (this module, :mod:`haco_jax.losses`)."""

    method = "haco"
    needs_human = True
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = (
        "proxy_q/td_loss",
        "proxy_q/cql_loss",
        "proxy_q/human_minus_agent",
        "int_q/loss",
        "int_q/q_agent",
        "policy/loss",
        "policy/log_prob",
        "alpha/value",
        "proxy_q/q_behavior",
        "grad_norm/actor",
        "grad_norm/proxy_q",
        "grad_norm/int_q",  # pre-clip; with grad_clip_norm only
    )

    def diagnostics(self, state, buffer, since_row):
        """Q_int next to the Monte-Carlo discounted future intervention cost on the complete
        training episodes that ended since ``since_row`` (:mod:`haco_jax.evaluation.diagnostics`)."""
        from haco_jax.evaluation import diagnostics

        idx = diagnostics.recent_episode_indices(buffer, since_row)
        return diagnostics.intervention_q_diagnostics(state, buffer.gather(idx, diagnostics.DIAGNOSTIC_FIELDS))
