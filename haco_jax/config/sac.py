"""The soft-actor-critic baselines' hyper-parameters: :class:`SACConfig` (SAC-RS),
:class:`SACLagConfig` (SAC-Lag) and :class:`CQLConfig` (CQL, offline); the paper's appendix
"SAC/SAC-Lag/CQL" table. Re-exported by :mod:`haco_jax.config`.
"""

from __future__ import annotations

import dataclasses

from haco_jax.config.common import (
    AGGREGATIONS,
    MATMUL_DTYPES,
    OnlineSoftActorCriticFields,
    SoftActorCriticFields,
)
from haco_jax.config.validation import check_choice as _check_choice
from haco_jax.config.validation import check_range as _check_range

#: The allowed values of this module's choice fields, by class and field (checked in
#: ``__post_init__``; ``haco --help`` prints them: :func:`haco_jax.config.validation.field_choices`).
CHOICES: dict[str, dict[str, tuple]] = {
    "SACConfig": {"matmul_dtype": MATMUL_DTYPES},
    "SACLagConfig": {"cost_q_aggregation": AGGREGATIONS, "matmul_dtype": MATMUL_DTYPES},
    "CQLConfig": {"matmul_dtype": MATMUL_DTYPES},
}


@dataclasses.dataclass(frozen=True)
class SACConfig(OnlineSoftActorCriticFields):
    """SAC(-RS) baseline (paper appendix, "SAC/SAC-Lag/CQL" table): the soft-actor-critic fields
    with their defaults (:class:`~haco_jax.config.common.OnlineSoftActorCriticFields`,
    ``learning_starts`` 10K) and the reward shaping.

    The reward-shaped variant trains on ``reward - cost_penalty * env_cost``. ``matmul_dtype``
    as in :class:`HACOConfig`, but float32 by default: SAC-RS is the f32 reference of the
    update benchmark and of the committed Table 1 row.

    Attributes:
        cost_penalty: reward shaping: the learner's reward is ``reward - cost_penalty * env_cost``.
    """

    cost_penalty: float = 1.0

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "cost_penalty", 0.0, 1e6)


@dataclasses.dataclass(frozen=True)
class SACLagConfig(OnlineSoftActorCriticFields):
    """SAC-Lagrangian (:mod:`haco_jax.learners.sac_lag`; Ha et al. 2020; paper appendix
    "SAC/SAC-Lag/CQL" table: gamma 0.99, tau 0.005, learning rate 1e-4, 10K steps before
    learning, environmental horizon 1500, cost limit 1).

    SAC on the env reward with a twin cost critic and a learned Lagrange multiplier
    ``lambda = softplus(nu) >= 0``. The per-episode ``cost_limit`` becomes the Q-space threshold
    ``d_Q = cost_limit * (1 - gamma^T) / ((1 - gamma) T)`` with ``T = horizon``: the discounted
    cost-to-go of a policy that spends the episode's budget evenly over ``T`` steps
    (:func:`haco_jax.learners.sac_lag.cost_threshold`; 0.0667 with the defaults).

    The soft-actor-critic fields keep SAC-RS's defaults
    (:class:`~haco_jax.config.common.OnlineSoftActorCriticFields`); ``gamma`` and ``tau``
    serve the reward and the cost critics alike, and the cost critic learns at ``critic_lr``.

    Attributes:
        lambda_lr: Adam learning rate of the multiplier's raw parameter ``nu`` (the table's one
            learning rate, 1e-4).
        cost_limit: allowed env cost per episode (the paper: 1); must be >= 0.
        horizon: episode length ``T`` (env steps) that spreads ``cost_limit`` over the steps
            (the paper's "environmental horizon": 1500).
        initial_lambda: the multiplier's initial value (> 0; ``nu = log(expm1(lambda))``).
        cost_q_aggregation: how the twin cost critics combine in the target, the actor loss and
            the multiplier loss: ``"max"`` (default, pessimistic for a cost) or ``"min"``.
        matmul_dtype: as in :class:`HACOConfig`: ``"auto"`` (default) picks bfloat16 products
            (f32 accumulation) where the hardware multiplies them fast, else float32. Same run,
            interleaved, batch 256 (``bench/results/update_throughput_sac_family.json``): the
            bf16 update 1.34x the float32 one (load average 8-12); scanned blocks were not
            faster for it there, so ``update_block`` stays 1.
    """

    lambda_lr: float = 1e-4
    cost_limit: float = 1.0
    horizon: int = 1500
    initial_lambda: float = 1.0
    cost_q_aggregation: str = "max"
    matmul_dtype: str = "auto"

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "lambda_lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "cost_limit", 0.0, 1e9)
        _check_range(self, "horizon", 1, 1 << 40)
        _check_range(self, "initial_lambda", 0.0, 1e6, lo_open=True)
        _check_choice(self, "cost_q_aggregation", AGGREGATIONS)


@dataclasses.dataclass(frozen=True)
class CQLConfig(SoftActorCriticFields):
    """CQL(H) on SAC, offline on expert demonstrations (:mod:`haco_jax.learners.cql`; Kumar
    et al. 2020; paper appendix "SAC/SAC-Lag/CQL" table: gamma 0.99, tau 0.005, learning rate
    1e-4, BC iterations 200000, CQL loss temperature beta 5, min-Q weight multiplier 0.2).

    Trained by the one trainer without env interaction (``offline``): its buffer is the demo
    file ``demos`` and ``run.total_steps`` counts gradient steps (:mod:`haco_jax.training.offline`). The
    soft-actor-critic fields keep SAC-RS's defaults
    (:class:`~haco_jax.config.common.SoftActorCriticFields`) but for ``update_block`` and
    ``matmul_dtype`` (HACO's fast path: scanned blocks of 25 updates, bf16 products).

    Attributes:
        demos: path of the demonstration buffer (a ``ReplayBuffer`` ``.npz``, e.g.
            ``runs/demos/expert_36k.npz``); required for ``--method cql``.
        batch_size: demo rows per gradient update.
        update_block: gradient steps per jitted ``update_many`` block (``run.total_steps``,
            ``run.eval_every`` and ``run.checkpoint_every`` best multiples of it).
        bc_iterations: the first this many gradient steps train the actor by maximum likelihood
            of the demo actions (with the entropy bonus) instead of the SAC objective (200K).
        cql_temperature: ``beta``, the temperature of the conservative soft-maximum
            ``beta * log E exp(Q / beta)`` over actions (5).
        min_q_weight: weight of the conservative term in the critic loss (0.2).
        num_sampled_actions: ``N`` actions per state from each proposal (uniform, policy at
            ``s``, policy at ``s'``) in the soft-maximum's importance-sampled estimate.
        matmul_dtype: as in :class:`HACOConfig`: ``"auto"`` (default) picks bfloat16 products
            (f32 accumulation) where the hardware multiplies them fast, else float32. Measured
            here (``bench/update_throughput.py --only cql --batch-size 256 --k 25``, same run,
            interleaved): the bf16 block 1.31x the float32 one under a load average of 8 (a
            profile of one step: 143 vs 257 ms); ``docs/methods.md`` "CQL (offline)" for the numbers.
    """

    demos: str = ""
    update_block: int = 25
    matmul_dtype: str = "auto"
    bc_iterations: int = 200_000
    cql_temperature: float = 5.0
    min_q_weight: float = 0.2
    num_sampled_actions: int = 10

    # the trainer's update schedule offline: every tick one update, from the first
    learning_starts = 0
    updates_per_step = 1
    buffer_capacity = 1

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "bc_iterations", 0, 1 << 40)
        _check_range(self, "cql_temperature", 0.0, 1e6, lo_open=True)
        _check_range(self, "min_q_weight", 0.0, 1e6)
        _check_range(self, "num_sampled_actions", 1, 10_000)

    def check_selected(self) -> None:
        """Raise ``ValueError`` unless this section can train a run (a demo file is named); the
        CQL learner calls it (:class:`haco_jax.learners.cql.CQLLearner`), not ``__post_init__``, so
        that flags can fill ``demos`` into the defaults."""
        if not self.demos:
            raise ValueError(
                "method 'cql' trains offline on demonstrations: set --cql.demos PATH "
                "(e.g. runs/demos/expert_36k.npz, made by experiments/collect_demos.py)"
            )
