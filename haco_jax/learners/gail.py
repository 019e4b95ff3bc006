"""GAIL with an off-policy SAC generator, trained by the one trainer (``haco train --method gail``).

Generative adversarial imitation learning (Ho & Ermon, 2016) with the off-policy generator of
Kostrikov et al. (2018, "Discriminator-Actor-Critic", DAC), one of the GAIL variants the HACO
paper cites. Pure imitation: the learner never reads the env reward or the env cost (the
trainer still counts the training safety violations, as for every learner). One update, on
``B`` agent rows of the replay buffer (:data:`BATCH_KEYS`) and ``B`` expert rows drawn on device
from the demonstrations with the state's key:

1. **discriminator** ``D(s, a) = sigmoid(l(s, a))``, an MLP on ``concat(s, a)`` (tanh hidden
   layers, as Ho & Ermon's; plain float32 flax ``Dense`` layers, since the gradient penalty
   differentiates through the input gradient), one Adam step on the binary cross-entropy of
   expert pairs (label 1) against the agent's own buffer pairs (label 0),
   ``E_E[-log D] + E_pi[-log(1 - D)] = E_E[softplus(-l)] + E_pi[softplus(l)]``, plus DAC's
   gradient penalty ``lambda * E[(||grad_x l(x_hat)||_2 - 1)^2]`` on the interpolates
   ``x_hat = eps x_E + (1 - eps) x_pi`` of the concatenated inputs, ``eps ~ U(0, 1)`` per row
   (Gulrajani et al. 2017; ``GAILConfig.grad_penalty``, 10);
2. **generator**: one SAC-RS step (:func:`haco_jax.learners.sac.update_step`, unchanged) on
   the learned reward of the batch's pairs, from the discriminator just updated (step 1),
   ``r = -log(1 - D) = softplus(l)`` (``GAILConfig.reward="softplus"``, > 0: a survival
   bonus; ``"logit"``: ``log D - log(1 - D) = l``, DAC's and AIRL's form, which needs DAC's
   absorbing states to be unbiased), with ``cost_penalty`` 0 and a stop-gradient.

Choices and deviations (``docs/methods.md``, "GAIL"): the paper's GAIL used a PPO generator (sample
batch 12800, 5 generator epochs, 2000 discriminator epochs, clip 0.2), which has no
counterpart here: one discriminator step per SAC step, every env step after
``learning_starts``. The agent pairs of the discriminator come from the whole replay buffer,
not only from the current policy, without DAC's importance weights (as DAC's own experiments).
By default absorbing states (DAC's fix for the reward bias at episode ends) are not modelled: a
terminal step masks the bootstrap as in SAC-RS, so the reward's sign decides what ending an
episode is worth; hence the positive ``"softplus"`` reward by default (with ``"logit"``,
negative wherever ``D < 0.5``, a SafeDriving run learned to drive off the road at once; with
``"softplus"``, a survival bonus, a 200K run dawdled short of the finish).

``GAILConfig.absorbing`` (opt-in) models them as DAC does, without extra buffer rows: every
terminal transition leads to one absorbing state ``s_abs`` that loops on itself. The
discriminator's input gains an indicator feature (0 on every real pair; ``s_abs`` is zeros with
indicator 1, its action zeros); each side of the BCE counts the absorbing pair once per terminal
row of its batch (:func:`discriminator_loss`), as a buffer holding one absorbing transition per
terminal one would; and a terminal row's reward gains the absorbing state's discounted value
``gamma / (1 - gamma) * r(s_abs)`` (:func:`generator_reward`), the bootstrap the terminal mask
of the SAC step leaves out (no entropy term at ``s_abs``). Ending an episode is then worth what
the discriminator says the expert's episode ends are worth. The gradient penalty stays on the
real pairs' interpolates.

The demonstrations (:func:`haco_jax.buffer.load_demos`, its ``obs`` and ``behavior_action``:
:func:`demo_pairs`) are not in the train state: :class:`GAILLearner` holds them as device arrays
and passes them to every jitted update, so checkpoints keep SAC-RS's size (the 36K demos would
add 38 MB to each) and a resumed run reads them again from ``GAILConfig.demos``. The state has
HACO's actor layout (``actor``, ``config``, ``obs_dim``, ``act_dim``), so ``train_state.act``,
evaluation and policy files work unchanged.
"""

from __future__ import annotations

import functools
from typing import Mapping, Sequence

import flax.linen as nn
import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax import losses
from haco_jax.buffer import load_demos
from haco_jax.config import GAILConfig
from haco_jax.learners import sac
from haco_jax.learners.base import Learner, Pure
from haco_jax.train_state import jitted_updates, train_state

BATCH_KEYS = ("obs", "behavior_action", "next_obs", "terminated")
GP_EPS = 1e-12  # inside the square root of the penalty's norm (finite gradient at 0)


class Discriminator(nn.Module):
    """``l(s, a)``: ``obs (B, O)``, ``action (B, A)`` -> logits ``(B,)`` (``D = sigmoid(l)`` is the
    probability that the pair is the expert's); tanh hidden layers, float32."""

    hidden_sizes: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden_sizes:
            x = jnp.tanh(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]


@struct.dataclass
class GAILState:
    generator: sac.SACState  # the SAC generator (actor, twin critic with target, temperature)
    discriminator: TrainState
    rng: jax.Array  # PRNG key of the expert minibatches and the penalty's interpolation weights
    config: GAILConfig = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)

    @property
    def actor(self) -> TrainState:
        return self.generator.actor

    @property
    def step(self) -> jax.Array:
        return self.generator.step


@functools.lru_cache(maxsize=None)
def discriminator_module(config: GAILConfig) -> Discriminator:
    return Discriminator(config.disc_hidden_sizes)


@functools.lru_cache(maxsize=None)
def discriminator_optimizer(config: GAILConfig) -> optax.GradientTransformation:
    """Adam at ``disc_lr``; cached, so the states of equal configs share compiled updates."""
    return optax.adam(config.disc_lr)


def create(config: GAILConfig, obs_dim: int, act_dim: int, seed: int) -> GAILState:
    """A fresh state: SAC-RS's generator of ``seed`` and a random discriminator (on
    ``obs_dim + 1`` observation features with ``config.absorbing``: :func:`disc_obs`)."""
    k_disc, k_rng = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1))
    module = discriminator_module(config)
    obs = disc_obs(jnp.zeros((1, obs_dim), jnp.float32), config.absorbing)
    params = module.init(k_disc, obs, jnp.zeros((1, act_dim), jnp.float32))
    return GAILState(
        generator=sac.create(config.generator_config(), obs_dim, act_dim, seed),
        discriminator=train_state(module, params, discriminator_optimizer(config)),
        rng=k_rng,
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
    )


def disc_obs(obs: jax.Array, absorbing: bool) -> jax.Array:
    """The discriminator's observation features of real states ``obs (B, O)``: ``obs`` itself, or
    with ``absorbing`` ``(B, O + 1)``, an indicator column of zeros appended."""
    return jnp.concatenate([obs, jnp.zeros_like(obs[:, :1])], axis=-1) if absorbing else obs


def absorbing_pair(obs_dim: int, act_dim: int) -> dict:
    """The absorbing state's discriminator pair: ``obs (1, O + 1)`` zeros with indicator 1,
    ``action (1, A)`` zeros."""
    return {"obs": jnp.zeros((1, obs_dim + 1)).at[0, -1].set(1.0), "action": jnp.zeros((1, act_dim))}


def _side_bce(logits: jax.Array, terminal: jax.Array, logit_abs: jax.Array, sign: float) -> jax.Array:
    """``(sum_b softplus(sign * l_b) + n * softplus(sign * l_abs)) / (B + n)``, ``n = sum(terminal)``:
    one side's BCE with the absorbing pair counted once per terminal row."""
    n = jnp.sum(terminal)
    total = jnp.sum(jax.nn.softplus(sign * logits)) + n * jax.nn.softplus(sign * logit_abs)
    return total / (logits.shape[0] + n)


def discriminator_loss(
    params, module: Discriminator, expert: Mapping, agent: Mapping, mix: jax.Array, gp: float, absorbing=None
):
    """BCE of expert (label 1) vs agent (label 0) pairs plus ``gp`` times the gradient penalty.

    ``expert`` and ``agent``: dicts of ``obs (B, O)`` and ``action (B, A)`` (with ``absorbing``:
    ``obs (B, O + 1)`` from :func:`disc_obs` and ``terminated (B,)`` 0/1); ``mix (B, 1)`` in
    [0, 1], the interpolation weights of the penalty (pre-drawn); ``absorbing``: ``None`` or
    :func:`absorbing_pair`, whose BCE terms count once per terminal row of each side
    (:func:`_side_bce`). Returns ``(loss, metrics)``.
    """
    logit_e = module.apply(params, expert["obs"], expert["action"])
    logit_a = module.apply(params, agent["obs"], agent["action"])
    absorbing_metrics = {}
    if absorbing is None:
        bce = jnp.mean(jax.nn.softplus(-logit_e)) + jnp.mean(jax.nn.softplus(logit_a))
    else:
        logit_abs = module.apply(params, absorbing["obs"], absorbing["action"])[0]
        bce = _side_bce(logit_e, expert["terminated"], logit_abs, -1.0)
        bce = bce + _side_bce(logit_a, agent["terminated"], logit_abs, 1.0)
        absorbing_metrics = {"gail/d_absorbing": jax.nn.sigmoid(logit_abs)}
    penalty = jnp.zeros(())
    if gp > 0.0:
        obs = mix * expert["obs"] + (1.0 - mix) * agent["obs"]
        action = mix * expert["action"] + (1.0 - mix) * agent["action"]
        # rows are independent, so the gradient of the sum is each row's input gradient
        g_obs, g_act = jax.grad(lambda o, a: jnp.sum(module.apply(params, o, a)), argnums=(0, 1))(obs, action)
        norm = jnp.sqrt(jnp.sum(g_obs**2, axis=-1) + jnp.sum(g_act**2, axis=-1) + GP_EPS)
        penalty = jnp.mean((norm - 1.0) ** 2)
    loss = bce + gp * penalty
    return loss, {
        "gail/disc_loss": bce,
        "gail/grad_penalty": penalty,
        "gail/d_expert": jnp.mean(jax.nn.sigmoid(logit_e)),
        "gail/d_agent": jnp.mean(jax.nn.sigmoid(logit_a)),
        **absorbing_metrics,
    }


def learned_reward(logits: jax.Array, kind: str) -> jax.Array:
    """The generator's reward from discriminator logits ``(B,)``: ``"logit"`` ``log D - log(1 - D)
    = l``; ``"softplus"`` ``-log(1 - D) = softplus(l)``."""
    return logits if kind == "logit" else jax.nn.softplus(logits)


def generator_reward(logits: jax.Array, kind: str, terminated=None, logit_abs=None, gamma: float = 0.99):
    """The generator's reward of the batch's pairs, logits ``(B,)``: :func:`learned_reward`, and
    with absorbing states (``terminated (B,)`` 0/1 and the absorbing pair's logit ``logit_abs``,
    a scalar) plus ``terminated * gamma / (1 - gamma) * r(s_abs)``: the discounted value of the
    absorbing state's self-loop, which the SAC target's terminal mask leaves out."""
    reward = learned_reward(logits, kind)
    if logit_abs is None:
        return reward
    return reward + terminated * (gamma / (1.0 - gamma)) * learned_reward(logit_abs, kind)


def discriminator_step(
    disc: TrainState, module, expert: Mapping, agent: Mapping, mix: jax.Array, gp: float, absorbing=None
):
    """One Adam step of the discriminator on :func:`discriminator_loss`; ``(disc, metrics)``."""
    (_, metrics), grads = jax.value_and_grad(discriminator_loss, has_aux=True)(
        disc.params, module, expert, agent, mix, gp, absorbing
    )
    return disc.apply_gradients(grads=grads), metrics


def _update_step(state: GAILState, batch: Mapping[str, jax.Array], demos: Mapping[str, jax.Array]):
    config = state.config
    module = discriminator_module(config)
    batch_size = batch["obs"].shape[0]
    rng, k_idx, k_mix = jax.random.split(state.rng, 3)
    idx = jax.random.randint(k_idx, (batch_size,), 0, demos["obs"].shape[0])
    expert = {"obs": disc_obs(demos["obs"][idx], config.absorbing), "action": demos["action"][idx]}
    agent = {"obs": disc_obs(batch["obs"], config.absorbing), "action": batch["behavior_action"]}
    absorbing = None
    if config.absorbing:
        expert["terminated"], agent["terminated"] = demos["terminated"][idx], batch["terminated"]
        absorbing = absorbing_pair(state.obs_dim, state.act_dim)
    mix = jax.random.uniform(k_mix, (batch_size, 1))
    disc, metrics = discriminator_step(state.discriminator, module, expert, agent, mix, config.grad_penalty, absorbing)
    logits = module.apply(disc.params, agent["obs"], agent["action"])
    logit_abs = None if absorbing is None else module.apply(disc.params, absorbing["obs"], absorbing["action"])[0]
    reward = losses.sg(generator_reward(logits, config.reward, batch["terminated"], logit_abs, config.gamma))
    sac_batch = {**batch, "reward": reward, "env_cost": jnp.zeros_like(reward)}
    generator, sac_metrics = sac.update_step(state.generator, sac_batch)
    metrics = {**metrics, "gail/reward": jnp.mean(reward), **sac_metrics}
    return state.replace(generator=generator, discriminator=disc, rng=rng), metrics


#: ``update(state, batch, demos)``: one jitted step (keys ``BATCH_KEYS``; extras ignored; ``demos``
#: from :func:`device_demos`); ``update_many(state, batches, demos)``: ``K`` steps in one ``lax.scan``.
update, update_many = jitted_updates(_update_step, BATCH_KEYS)


# ------------------------------------------------------------------------- the demonstrations
def demo_pairs(buffer) -> dict[str, np.ndarray]:
    """The expert pairs of a demo buffer (:func:`haco_jax.buffer.load_demos`), float32: ``{"obs": (N, O),
    "action": (N, A) (its behavior_action), "terminated": (N,) (for the absorbing states)}``."""
    rows = buffer.gather(np.arange(len(buffer)), ("obs", "behavior_action", "terminated"))
    return {"obs": rows["obs"], "action": rows["behavior_action"], "terminated": rows["terminated"]}


def device_demos(demos: Mapping[str, np.ndarray], obs_dim: int, act_dim: int, path: str = "") -> dict:
    """``demos`` as device arrays after checking them against the env's dimensions (one-line
    ``ValueError`` on another observation or action dimension)."""
    got = (demos["obs"].shape[1], demos["action"].shape[1])
    if got != (obs_dim, act_dim):
        raise ValueError(
            f"--gail.demos {path}: demonstrations have obs dim {got[0]} and action dim {got[1]}, "
            f"the env has {obs_dim} and {act_dim}"
        )
    return {k: jnp.asarray(v, jnp.float32) for k, v in demos.items()}


# ------------------------------------------------------------------- the trainer's learner
class GAILLearner(Learner):
    """GAIL with a SAC generator on expert demonstrations, no human (:mod:`haco_jax.learners.gail`).
    The demonstrations are read once from ``config.demos`` and held here as device arrays,
    passed to every update: they stay out of the train state and so out of the checkpoints
    (a resumed run reads them again)."""

    method = "gail"
    needs_human = False
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("gail/disc_loss", "gail/grad_penalty", "gail/d_expert", "gail/d_agent", "gail/reward",
                   "sac/q_loss", "sac/q", "policy/loss", "policy/log_prob", "alpha/value")  # fmt: skip

    def __init__(self, config):
        super().__init__(config)
        # host arrays until create() checks the dims
        self.demos = demo_pairs(load_demos(config.demos, flag="--gail.demos"))
        if config.absorbing:  # the absorbing state's D, a column only where it exists
            self.metric_keys = (*type(self).metric_keys, "gail/d_absorbing")

    def create(self, obs_dim, act_dim, seed):
        self.demos = device_demos(self.demos, obs_dim, act_dim, self.config.demos)
        return super().create(obs_dim, act_dim, seed)

    def update(self, state, batch):
        return update(state, batch, self.demos)

    def update_many(self, state, batches):
        return update_many(state, batches, self.demos)
