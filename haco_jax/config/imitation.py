"""The imitation learners' hyper-parameters: :class:`BCConfig` (offline BC), :class:`ILConfig`
(HG-DAgger, IWR) and :class:`GAILConfig` (GAIL with a SAC generator); the paper's appendix
"BC", "HG-DAgger", "IWR" and "GAIL" tables. Re-exported by :mod:`haco_jax.config`.
"""

from __future__ import annotations

import dataclasses

from haco_jax.config.common import (
    BC_LOSSES,
    GAIL_REWARDS,
    MATMUL_DTYPES,
    TRAINING_ACTIONS,
    OnlineSoftActorCriticFields,
    check_actor,
    check_bools,
    check_matmul_dtype,
    check_widths,
    coerce_widths,
)
from haco_jax.config.sac import SACConfig
from haco_jax.config.validation import check_choice as _check_choice
from haco_jax.config.validation import check_range as _check_range

#: The allowed values of this module's choice fields, by class and field (checked in
#: ``__post_init__``; ``haco --help`` prints them: :func:`haco_jax.config.validation.field_choices`).
CHOICES: dict[str, dict[str, tuple]] = {
    "BCConfig": {"loss": BC_LOSSES, "matmul_dtype": MATMUL_DTYPES},
    "ILConfig": {"loss": BC_LOSSES, "training_action": TRAINING_ACTIONS, "matmul_dtype": MATMUL_DTYPES},
    "GAILConfig": {"reward": GAIL_REWARDS, "matmul_dtype": MATMUL_DTYPES},
}


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """BC hyper-parameters (paper appendix "BC" table: dataset 36K transitions, batch 32, learning
    rate 1e-4, 200K SGD steps; network as HACO's actor).

    Trained by the one trainer without env interaction (``--method bc``, offline as CQL): its
    buffer is the demo file ``demos`` and ``run.total_steps`` counts gradient steps (the paper's
    200K: ``--run.total_steps 200000``; :mod:`haco_jax.training.offline`).

    ``initial_alpha`` is unused by BC; it is there so that ``train_state.networks`` (which
    :func:`haco_jax.train_state.act` calls) can build the modules from this config.

    Attributes:
        demos: path of the demonstration buffer (a ``ReplayBuffer`` ``.npz``, e.g.
            ``runs/demos/expert_36k.npz``); required for ``--method bc``.
        lr: Adam learning rate.
        batch_size: demonstration rows per gradient step.
        loss: ``"mle"`` (negative log-likelihood of the expert action under the tanh-Gaussian)
            or ``"mse"`` (squared error of the mode ``tanh(mu)``); see :mod:`haco_jax.learners.bc`.
        hidden_sizes: hidden widths of the actor MLP.
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        initial_alpha: unused by BC (it lets ``train_state.networks`` build the modules).
        update_block: gradient steps per jitted ``lax.scan`` block (``run.total_steps``,
            ``run.eval_every`` and ``run.checkpoint_every`` best multiples of it).
        matmul_dtype: dtype of the operands of every matrix product in the actor (as in
            :class:`HACOConfig`; float32 by default).
    """

    demos: str = ""
    lr: float = 1e-4
    batch_size: int = 32
    loss: str = "mle"
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    initial_alpha: float = 1.0
    update_block: int = 1000
    matmul_dtype: str = "float32"

    # the trainer's update schedule offline: every tick one update, from the first
    learning_starts = 0
    updates_per_step = 1
    buffer_capacity = 1

    def __post_init__(self) -> None:
        coerce_widths(self)
        if not (0.0 < self.lr < 1.0):
            raise ValueError(f"BCConfig.lr={self.lr!r} is invalid: expected a number in (0, 1)")
        if self.batch_size < 1 or self.update_block < 1:
            raise ValueError("BCConfig.batch_size and update_block must be >= 1")
        _check_choice(self, "loss", BC_LOSSES)
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError("BCConfig.hidden_sizes must be a non-empty tuple of positive widths")
        check_matmul_dtype(self)

    def check_selected(self) -> None:
        """Raise ``ValueError`` unless this section can train a run (a demo file is named); the
        BC learner calls it, as CQL's (:meth:`CQLConfig.check_selected`)."""
        if not self.demos:
            raise ValueError(
                "method 'bc' trains offline on demonstrations: set --bc.demos PATH "
                "(e.g. runs/demos/expert_36k.npz, made by experiments/collect_demos.py)"
            )


@dataclasses.dataclass(frozen=True)
class ILConfig:
    """Human-in-the-loop imitation: HG-DAgger and IWR (:mod:`haco_jax.learners.hil`; paper
    appendix "HG-DAgger" / "IWR" tables: SGD batch 256, learning rate 4e-4; network as HACO's
    actor).

    The defaults are HG-DAgger's (the ``hg_dagger`` section of
    :class:`~haco_jax.config.ExperimentConfig`); its ``iwr`` section has
    ``takeover_fraction=0.5`` and ``takeover_only=False``. ``initial_alpha`` is unused; it is
    there so that ``train_state.networks`` can build the modules from this config.

    Attributes:
        lr: Adam learning rate.
        batch_size: rows per gradient update.
        learning_starts: env steps collected before the first update.
        updates_per_step: gradient updates per env step once learning has started.
        update_block: the trainer runs updates in blocks of this many (``update_many``); 1 = one
            jitted ``update`` per env step.
        hidden_sizes: hidden widths of the actor MLP.
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        initial_alpha: unused (it lets ``train_state.networks`` build the modules).
        loss: ``"mle"`` (negative log-likelihood of the executed action under the tanh-Gaussian)
            or ``"mse"`` (squared error of the mode), as in :class:`BCConfig`.
        takeover_fraction: share of each batch drawn from the takeover rows (the rest from the
            agent's rows; all from one side while the other is empty). HG-DAgger 1.0; IWR 0.5,
            its re-weighting of the data distribution towards the interventions.
        takeover_only: weight the loss by the takeover flag, so only the human's actions are
            imitated and a batch without takeover rows gives zero gradient (HG-DAgger: True);
            False imitates every executed action, the agent's accepted ones too (IWR).
        training_action: how the novice acts while it trains: ``"sample"`` (a draw of its
            tanh-Gaussian, as HACO's actor explores) or ``"mode"`` (the deterministic ``tanh(mu)``
            it is tested with, Kelly et al.'s novice); with ``loss="mse"`` the log-std is
            untrained, so its draws stay as noisy as at the start and the copilot takes them over.
        buffer_capacity: replay buffer rows.
        matmul_dtype: dtype of the operands of every matrix product in the actor (as in
            :class:`HACOConfig`: ``"auto"``, bfloat16 with f32 accumulation where the hardware
            multiplies it fast; same run, interleaved, batch 256, blocks of 25: 1.5x the float32
            update, ``bench/results/update_throughput_sac_family.json``).
        warmup_demos: the paper's warm-up data set (its "Initializing dataset size" 30K): a
            ``ReplayBuffer`` ``.npz`` of human (expert) driving (``experiments/collect_demos.py``);
            empty: no warm-up, the actor starts random and the buffer empty.
        warmup_rows: how many of its first rows the warm-up uses (the paper: 30K). They are
            behaviour-cloned for ``warmup_steps`` before the first env step and stay in the
            buffer as part of the aggregated data set: as takeover rows for HG-DAgger (human
            data, imitated with the corrections), as accepted rows for IWR (its non-intervention
            data; the interventions keep their half of each batch).
        warmup_steps: BC gradient steps of the warm-up (batch ``batch_size``, uniform over the
            rows; 25K x 256 is about the sample count of the BC baseline's 200K x 32).
    """

    lr: float = 4e-4
    batch_size: int = 256
    learning_starts: int = 100
    updates_per_step: int = 1
    update_block: int = 25
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    initial_alpha: float = 1.0
    loss: str = "mle"
    takeover_fraction: float = 1.0
    takeover_only: bool = True
    training_action: str = "sample"
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "auto"
    warmup_demos: str = ""
    warmup_rows: int = 30_000
    warmup_steps: int = 25_000

    def __post_init__(self) -> None:
        coerce_widths(self)
        if not isinstance(self.warmup_demos, str):
            raise ValueError(f"ILConfig.warmup_demos={self.warmup_demos!r} is invalid: expected a path or ''")
        _check_range(self, "warmup_rows", 1, 1 << 40)
        _check_range(self, "warmup_steps", 0, 1 << 40)
        _check_range(self, "lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "batch_size", 1, 1 << 20)
        _check_range(self, "learning_starts", 0, 1 << 40)
        _check_range(self, "updates_per_step", 0, 1000)
        _check_range(self, "update_block", 1, 10_000)
        check_actor(self)
        _check_range(self, "initial_alpha", 0.0, 1e6, lo_open=True)
        _check_choice(self, "loss", BC_LOSSES)
        _check_range(self, "takeover_fraction", 0.0, 1.0)
        check_bools(self, "takeover_only")
        _check_choice(self, "training_action", TRAINING_ACTIONS)
        _check_range(self, "buffer_capacity", 1, 1 << 40)
        check_matmul_dtype(self)


@dataclasses.dataclass(frozen=True)
class GAILConfig(OnlineSoftActorCriticFields):
    """GAIL with an off-policy SAC generator (:mod:`haco_jax.learners.gail`; Ho & Ermon 2016,
    generator as in Kostrikov et al. 2018, "Discriminator-Actor-Critic").

    Kept from the paper's appendix "GAIL" table: the 36K-transition data set (``demos``), the
    SGD batch 64 (``batch_size``: 64 agent rows from the replay buffer and 64 expert rows per
    update, for the discriminator and the generator alike), the generator learning rate 1e-4
    (``actor_lr``/``critic_lr``/``alpha_lr``, also the paper's SAC value). Its PPO settings
    (sample batch 12800, 5 generator epochs, 2000 discriminator epochs, clip 0.2) have no
    counterpart in an off-policy generator: here one discriminator step and one SAC step per
    update, every env step. The SAC fields default to :class:`SACConfig`'s (the paper's "SAC"
    table: ``learning_starts`` 10K;
    :class:`~haco_jax.config.common.OnlineSoftActorCriticFields`), except ``batch_size``.

    Not kept: the paper's discriminator learning rate 5e-3. With one Adam step per env step on
    SafeDriving's 259 observation features (mostly near +-1), it saturates the first tanh layer
    and the discriminator dies within ~3K updates: ``D`` = 0.5 on every pair, BCE ``log 4``,
    gradient penalty 1 (input gradient 0), hence a zero reward from then on
    (``experiments/probes/gail_disc_probe.py``, against random-action agent pairs: 98% of first-layer
    units saturated after 1K updates at 5e-3, dead by 3K; 16% at 1e-3 and 10% at 3e-4, both
    still separating; a 200K-step run at 5e-3 died at 1K updates and ended at 0.00
    test success). ``disc_lr`` is 3e-4.

    Attributes:
        demos: path of the expert demonstrations, a ``ReplayBuffer`` ``.npz``
            (``experiments/collect_demos.py``; its ``obs`` and ``behavior_action`` rows);
            required for ``--method gail``.
        batch_size: agent rows (and as many expert rows) per gradient update.
        buffer_capacity: replay buffer rows (the agent's own transitions).
        matmul_dtype: dtype of the operands of every matrix product in the generator's networks
            (float32 by default). The discriminator is float32.
        disc_lr: the discriminator's Adam learning rate.
        disc_hidden_sizes: hidden widths of the discriminator MLP (tanh, as in Ho & Ermon).
        grad_penalty: weight of the discriminator's gradient penalty
            ``(||grad_x logit(x)|| - 1)^2`` on expert-agent interpolates (DAC, after Gulrajani
            et al. 2017: 10); 0 disables it.
        reward: the generator's reward from the discriminator's logit ``l``:
            ``"softplus"`` = ``-log(1 - D)`` = ``softplus(l)`` > 0 (a survival bonus; the
            default) or ``"logit"`` = ``log D - log(1 - D)`` = ``l`` (DAC/AIRL's form, unbiased
            only with DAC's absorbing states, which are not modelled here: without them it is
            negative wherever the agent is told apart, ``D < 0.5``, so ending an episode early
            pays; a run with it learned to leave the road within ~12 steps of every episode
            by 34K env steps, ``results/paper-protocol/gail-logit-reward/``).
        absorbing: model DAC's absorbing states (opt-in; :mod:`haco_jax.learners.gail`): the
            discriminator also judges the state every terminal transition leads to, and a
            terminal row's reward gains that state's discounted value, so neither reward form
            pays for ending or for prolonging an episode by itself. Off by default: the
            committed GAIL rows ran without it.
    """

    demos: str = ""
    batch_size: int = 64
    disc_lr: float = 3e-4
    disc_hidden_sizes: tuple[int, ...] = (256, 256)
    grad_penalty: float = 10.0
    reward: str = "softplus"
    absorbing: bool = False

    def __post_init__(self) -> None:
        self._check_common()
        if not isinstance(self.demos, str):
            raise ValueError(f"GAILConfig.demos={self.demos!r} is invalid: expected a path")
        _check_range(self, "disc_lr", 0.0, 1.0, lo_open=True)
        coerce_widths(self, "disc_hidden_sizes")
        check_widths(self, "disc_hidden_sizes")
        _check_range(self, "grad_penalty", 0.0, 1e6)
        _check_choice(self, "reward", GAIL_REWARDS)
        check_bools(self, "absorbing")

    def generator_config(self) -> SACConfig:
        """The SAC generator's config: this config's SAC fields, no reward shaping by env cost
        (``cost_penalty`` 0: GAIL learns from the discriminator's reward alone)."""
        names = [f.name for f in dataclasses.fields(OnlineSoftActorCriticFields)]
        return SACConfig(cost_penalty=0.0, **{n: getattr(self, n) for n in names})
