"""Human-in-the-loop imitation: HG-DAgger and IWR, trained online by the one trainer.

Both learn only HACO's tanh-Gaussian actor by behaviour cloning (:func:`haco_jax.losses.bc_row_losses`,
``ILConfig.loss``) of the executed action ``behavior_action``, which on a takeover row is the
human's action, on the rows of the replay buffer (the aggregated data set):

* **HG-DAgger** (Kelly et al., 2019, "HG-DAgger: Interactive imitation learning with human
  experts"; ``ILConfig.takeover_only=True``, ``takeover_fraction=1.0``): only the human's
  corrections are imitated. Each row's loss is weighted by its takeover flag and the sum is
  divided by ``max(#takeover rows, 1)``: the mean over the batch's takeover rows, and zero
  gradient on a batch without any (before the first takeover the sampler can only draw agent
  rows).
* **IWR**, intervention weighted regression (Mandlekar et al., 2020, "Human-in-the-loop
  imitation learning using remote teleoperation"; ``takeover_only=False``,
  ``takeover_fraction=0.5``): every executed row is imitated, the agent's accepted steps too,
  with uniform weights; the re-weighting of the data distribution towards the interventions
  comes from the sampler, which draws half of each batch from the takeover rows.

The paper (HACO, ICLR 2022, Table 1: HG-DAgger 0.04, IWR 0.64 test success at 50K steps)
warms both up with BC on a 30K pre-collected human data set and then runs 4 rounds of 5,000
steps with BC epochs between the rounds. Here the warm-up is :func:`warm_up`
(``ILConfig.warmup_demos`` / ``warmup_rows`` / ``warmup_steps``; the learner also keeps the rows
in the buffer, :class:`haco_jax.learners.hil.HGDAggerLearner`); without ``warmup_demos`` the actor
starts random. **Deviation**: the rounds are not modelled: both train online in
:class:`haco_jax.loop.Trainer` like HACO (an update every env step after ``learning_starts``,
in blocks of ``update_block``, on the whole buffer so far).

The state has the actor layout of HACO's (``actor``, ``config``, ``obs_dim``, ``act_dim``), so
``train_state.act``, evaluation, checkpoints and policy files work unchanged. Metrics:
``il/loss`` (the weighted loss), ``il/mse`` (the squared error of the mode, same weights) and
``il/takeover_rows`` (the share of the batch's rows that were takeovers).
"""

from __future__ import annotations

import functools
import os
from typing import ClassVar, Mapping

import flax.struct as struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from haco_jax.buffer import ReplayBuffer, load_demos
from haco_jax.config import ILConfig
from haco_jax.learners.base import Learner, Pure
from haco_jax.losses import bc_row_losses
from haco_jax.train_state import jitted_updates, networks, train_state

BATCH_KEYS = ("obs", "behavior_action", "takeover")


@struct.dataclass
class ILState:
    step: jax.Array  # int32 scalar: gradient updates done
    rng: jax.Array  # PRNG key (unused by the deterministic loss; kept for HACO's state layout)
    actor: TrainState
    config: ILConfig = struct.field(pytree_node=False)
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)


def create(config: ILConfig, obs_dim: int, act_dim: int, seed: int) -> ILState:
    """A fresh state: a random actor with Adam at ``config.lr``."""
    actor = networks(config, act_dim)[0]
    k_actor, k_rng = jax.random.split(jax.random.PRNGKey(seed))
    params = actor.init(k_actor, jnp.zeros((1, obs_dim), jnp.float32))
    return ILState(
        step=jnp.zeros((), jnp.int32),
        rng=k_rng,
        actor=train_state(actor, params, optax.adam(config.lr)),
        config=config,
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
    )


def il_loss(params, actor, batch: Mapping[str, jax.Array], loss: str, takeover_only: bool):
    """The weighted BC loss of a batch (see the module docstring); returns (loss, metrics)."""
    rows, sq_err = bc_row_losses(params, actor, batch["obs"], batch["behavior_action"], loss)
    is_takeover = (batch["takeover"] > 0.5).astype(jnp.float32)
    weights = is_takeover if takeover_only else jnp.ones_like(is_takeover)
    norm = jnp.maximum(jnp.sum(weights), 1.0)
    value = jnp.sum(weights * rows) / norm
    return value, {
        "il/loss": value,
        "il/mse": jnp.sum(weights * sq_err) / norm,
        "il/takeover_rows": jnp.mean(is_takeover),
    }


def _update_step(state: ILState, batch: Mapping[str, jax.Array]):
    config = state.config
    actor = networks(config, state.act_dim)[0]
    (_, metrics), grads = jax.value_and_grad(il_loss, has_aux=True)(
        state.actor.params, actor, batch, config.loss, config.takeover_only
    )
    return state.replace(step=state.step + 1, actor=state.actor.apply_gradients(grads=grads)), metrics


#: ``update(state, batch)``: one jitted step (keys ``BATCH_KEYS``; extras ignored);
#: ``update_many(state, batches)``: ``K`` steps in one ``lax.scan`` (leading ``K`` axis).
update, update_many = jitted_updates(_update_step, BATCH_KEYS)

WARMUP_CHUNK = 500  # warm-up steps per jitted scan


@functools.partial(jax.jit, static_argnames="steps")
def _warm_up_chunk(state: ILState, obs: jax.Array, actions: jax.Array, key: jax.Array, steps: int):
    def body(s, k):
        idx = jax.random.randint(k, (s.config.batch_size,), 0, obs.shape[0])
        batch = {"obs": obs[idx], "behavior_action": actions[idx], "takeover": jnp.ones(idx.shape, jnp.float32)}
        return _update_step(s, batch)

    return jax.lax.scan(body, state, jax.random.split(key, steps))


def warm_up(state: ILState, obs, actions, steps: int, seed: int) -> tuple[ILState, dict]:
    """Behaviour cloning of the warm-up rows, ``obs (N, O)`` and the human's ``actions (N, A)``,
    for ``steps`` gradient steps of :func:`il_loss` (every row weighted 1, as a takeover row),
    minibatches of ``config.batch_size`` drawn uniformly (with replacement) by a key of
    ``seed``. Deterministic. Returns the state (``step`` counts these updates too) and the last
    step's metrics (``{}`` for 0 steps)."""
    obs, actions = jnp.asarray(obs, jnp.float32), jnp.asarray(actions, jnp.float32)
    key, metrics, done = jax.random.fold_in(jax.random.PRNGKey(seed), 7), {}, 0
    while done < steps:
        n = min(WARMUP_CHUNK, steps - done)
        key, k = jax.random.split(key)
        state, chunk = _warm_up_chunk(state, obs, actions, k, n)
        metrics, done = {name: v[-1] for name, v in chunk.items()}, done + n
    return state, metrics


# ------------------------------------------------------------------- the trainer's learner
class _ImitationLearner(Learner):
    """Human-in-the-loop imitation on the takeovers (:mod:`haco_jax.learners.hil`): BC of the
    executed actions, weighted by ``config.takeover_only``, on batches with
    ``config.takeover_fraction`` takeover rows (the base :meth:`Learner.sample_indices`).

    With ``config.warmup_demos`` (the paper's protocol): :meth:`warm_start` behaviour-clones the
    file's first ``warmup_rows`` rows for ``warmup_steps`` (:func:`hil.warm_up`; a fresh run
    only, a resume restores its checkpoint) and :meth:`initial_buffer` holds them before the
    run's own rows, their ``takeover`` flag :attr:`demos_as_takeover`."""

    needs_human = True
    pure = Pure(create, update, update_many, BATCH_KEYS)
    metric_keys = ("il/loss", "il/mse", "il/takeover_rows")
    demos_as_takeover: ClassVar[bool]

    def __init__(self, config):
        if config.warmup_demos and not os.path.isfile(config.warmup_demos):
            raise FileNotFoundError(
                f"--{self.method.replace('-', '_')}.warmup_demos {config.warmup_demos}: no such file"
            )
        super().__init__(config)
        self._warmup_rows = None

    def warmup_rows(self, obs_dim: int, act_dim: int):
        """The warm-up rows (every buffer field, ``(N, ...)`` arrays; loaded once), or ``None``
        without ``config.warmup_demos``. ``ValueError`` when the file holds fewer rows."""
        if not self.config.warmup_demos:
            return None
        if self._warmup_rows is None:
            flag = f"--{self.method.replace('-', '_')}.warmup_demos"
            demos, n = load_demos(self.config.warmup_demos, obs_dim, act_dim, flag), self.config.warmup_rows
            if len(demos) < n:
                raise ValueError(
                    f"--{self.method.replace('-', '_')}.warmup_rows {n}: {self.config.warmup_demos} holds "
                    f"only {len(demos)} rows"
                )
            self._warmup_rows = demos.gather(np.arange(n))
        return self._warmup_rows

    def warm_start(self, state, seed):
        rows = self.warmup_rows(state.obs_dim, state.act_dim)
        if rows is not None and self.config.warmup_steps:
            state, _ = warm_up(state, rows["obs"], rows["behavior_action"], self.config.warmup_steps, seed)
        return state

    def initial_buffer(self, obs_dim, act_dim, total_steps):
        """Without warm-up the base's empty buffer; with it, one of ``N + total_steps + 1`` rows
        (at most ``buffer_capacity``, which must hold the ``N`` warm-up rows) that starts with them."""
        rows = self.warmup_rows(obs_dim, act_dim)
        if rows is None:
            return super().initial_buffer(obs_dim, act_dim, total_steps)
        n = len(rows["obs"])
        if self.config.buffer_capacity < n:
            raise ValueError(f"buffer_capacity {self.config.buffer_capacity} cannot hold the {n} warm-up rows")
        buffer = ReplayBuffer(min(self.config.buffer_capacity, n + total_steps + 1), obs_dim, act_dim)
        buffer.add_batch({**rows, "takeover": np.full(n, float(self.demos_as_takeover), np.float32)})
        return buffer


class HGDAggerLearner(_ImitationLearner):
    """HG-DAgger (Kelly et al. 2019): imitate the human's takeover actions only; its warm-up rows
    join the takeover rows (the aggregated data set is the initial human data plus the
    corrections)."""

    method = "hg-dagger"
    demos_as_takeover = True


class IWRLearner(_ImitationLearner):
    """IWR (Mandlekar et al. 2020): imitate every executed action, half of each batch takeovers;
    its warm-up rows join the non-intervention rows, so the interventions keep their half."""

    method = "iwr"
    demos_as_takeover = False
