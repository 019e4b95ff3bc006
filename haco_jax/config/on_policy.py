"""The on-policy learners' hyper-parameters: :class:`PPOConfig` (PPO-RS, PPO-Lag) and
:class:`CPOConfig` (CPO); the paper's appendix "PPO/PPO-Lag" and "CPO" tables.
Re-exported by :mod:`haco_jax.config`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, Optional

from haco_jax.config.common import (
    MATMUL_DTYPES,
    check_actor,
    check_bools,
    check_matmul_dtype,
    check_rollout,
    coerce_widths,
)
from haco_jax.config.validation import check_range as _check_range

#: The allowed values of this module's choice fields, by class and field (checked in
#: ``__post_init__``; ``haco --help`` prints them: :func:`haco_jax.config.validation.field_choices`).
CHOICES: dict[str, dict[str, tuple]] = {
    "PPOConfig": {"matmul_dtype": MATMUL_DTYPES},
    "CPOConfig": {"matmul_dtype": MATMUL_DTYPES},
}


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """On-policy PPO-RS / PPO-Lag (:mod:`haco_jax.learners.ppo`; paper appendix "PPO/PPO-Lag"
    table: KL coefficient 0.2, GAE lambda 0.95, gamma 0.99, 20 SGD epochs, train batch 4000,
    minibatch 100, learning rate 5e-5, clip 0.2, cost limit 1 for PPO-Lag).

    The ``ppo_rs`` section of :class:`~haco_jax.config.ExperimentConfig` has these defaults
    (reward shaping ``reward - cost_penalty * env_cost``, as :class:`SACConfig`); its ``ppo_lag``
    section has ``lagrangian=True`` and ``cost_penalty=0`` (the cost enters through the multiplier).

    Attributes:
        gamma: discount factor (reward and cost).
        gae_lambda: GAE lambda (reward and cost advantages).
        rollout_length: env steps per rollout, the "train batch": one update every this many steps,
            on exactly those rows (the buffer holds only them: :attr:`buffer_capacity`).
        minibatch_size: rows per SGD minibatch; must divide ``rollout_length``.
        epochs: SGD passes over the rollout per update.
        lr: Adam learning rate of the actor.
        value_lr: Adam learning rate of the value (and cost-value) network (RLlib: the same ``lr``).
        clip: PPO's ratio clip epsilon.
        kl_coeff: initial coefficient of the KL(old || new) penalty (RLlib's PPO loss term).
        kl_target: adaptive KL target (RLlib): after an update whose mean KL exceeds
            ``2 * kl_target`` the coefficient grows by 1.5x, below ``kl_target / 2`` it halves;
            ``0`` keeps it fixed.
        entropy_coeff: weight of the pre-tanh Gaussian's entropy bonus (RLlib default 0).
        normalize_advantages: standardize the reward advantages over the rollout and centre the
            cost advantages (RLlib / safety-starter-agents).
        hidden_sizes: hidden widths of the actor and of each value network.
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        initial_alpha: unused (it lets ``train_state.networks`` build the modules).
        cost_penalty: reward shaping: the learner's reward is ``reward - cost_penalty * env_cost``.
        lagrangian: PPO-Lag: learn a cost value, mix the advantages ``(A_r - lambda A_c) / (1 +
            lambda)`` and update the multiplier ``lambda``.
        cost_limit: PPO-Lag's limit on the mean episode cost (the paper: 1).
        lagrange_lr: step of the projected ascent ``lambda <- max(0, lambda + lagrange_lr *
            (episode cost - cost_limit))``, once per rollout.
        lagrange_init: the multiplier's initial value.
        matmul_dtype: dtype of the operands of every matrix product (float32 by default).
    """

    gamma: float = 0.99
    gae_lambda: float = 0.95
    rollout_length: int = 4000
    minibatch_size: int = 100
    epochs: int = 20
    lr: float = 5e-5
    value_lr: float = 5e-5
    clip: float = 0.2
    kl_coeff: float = 0.2
    kl_target: float = 0.01
    entropy_coeff: float = 0.0
    normalize_advantages: bool = True
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    initial_alpha: float = 1.0
    cost_penalty: float = 1.0
    lagrangian: bool = False
    cost_limit: float = 1.0
    lagrange_lr: float = 0.05
    lagrange_init: float = 0.0
    matmul_dtype: str = "float32"

    def __post_init__(self) -> None:
        coerce_widths(self)
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "gae_lambda", 0.0, 1.0)
        check_rollout(self)
        _check_range(self, "epochs", 1, 10_000)
        _check_range(self, "lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "value_lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "clip", 0.0, 1.0, lo_open=True, hi_open=True)
        _check_range(self, "kl_coeff", 0.0, 1e6)
        _check_range(self, "kl_target", 0.0, 1e6)
        _check_range(self, "entropy_coeff", 0.0, 1e6)
        check_bools(self, "normalize_advantages", "lagrangian")
        check_actor(self)
        _check_range(self, "initial_alpha", 0.0, 1e6, lo_open=True)
        _check_range(self, "cost_penalty", 0.0, 1e6)
        _check_range(self, "cost_limit", 0.0, 1e9)
        _check_range(self, "lagrange_lr", 0.0, 1e6)
        _check_range(self, "lagrange_init", 0.0, 1e6)
        check_matmul_dtype(self)

    @property
    def buffer_capacity(self) -> int:
        """Rows the trainer's buffer holds: one rollout (an on-policy update reads no older row)."""
        return self.rollout_length

    @property
    def cost_critic(self) -> bool:
        """Whether the on-policy learner fits a cost value network and passes cost advantages
        (PPO-Lag's, :attr:`lagrangian`; CPO's always)."""
        return self.lagrangian


@dataclasses.dataclass(frozen=True)
class CPOConfig:
    """CPO (Achiam et al. 2017; ``--method cpo``, :mod:`haco_jax.learners.cpo_learner` on the
    on-policy learner :mod:`haco_jax.learners.on_policy`; the step :mod:`haco_jax.learners.cpo`):
    the paper's appendix "CPO" table plus the trust-region step's own knobs. Network as HACO's actor.

    *Paper table* values: ``kl_coeff`` 0.2, ``gae_lambda`` 0.95, ``gamma`` 0.99, ``epochs`` 20,
    ``rollout_length`` (train batch) 8000, ``minibatch_size`` 100, ``value_lr`` (learning rate)
    5e-5, ``clip`` 0.2, ``cost_limit`` 1. The table is PPO's layout (the authors' CPO ran on a PPO
    code base): ``epochs``, ``minibatch_size`` and ``value_lr`` train the reward and cost value
    networks; ``kl_coeff`` and ``clip`` have no role in the trust-region policy step (the KL bound
    ``target_kl`` replaces both) and are kept only so that the config is the table. Field names
    are :class:`PPOConfig`'s where the meaning is the same.
    *Standard choices* (not in the paper's table; the usual TRPO/CPO values): ``target_kl``,
    ``cg_iters``, ``cg_damping``, ``cg_residual_tol``, ``backtrack_ratio``, ``backtrack_steps``,
    ``cost_horizon``, ``normalize_advantages``.

    The class constants (not fields, no flags) are what :mod:`~haco_jax.learners.on_policy`
    reads of a config and CPO fixes: ``cost_critic`` True (a cost value network and cost
    advantages), ``lagrangian`` False (no multiplier: the constraint is in the step),
    ``cost_penalty`` 0 (no reward shaping), ``lr`` 0 (the actor's Adam never steps: the line
    search sets the parameters), ``kl_target`` 0 (no adaptive KL coefficient).

    Attributes:
        gamma: discount factor (GAE, the value targets; default horizon of ``cost_horizon``).
        gae_lambda: GAE lambda for both the reward and the cost advantages.
        kl_coeff: the table's KL coefficient (unused by the trust-region step).
        clip: the table's clip parameter (unused by the trust-region step).
        epochs: epochs of minibatch SGD on the value networks per rollout.
        rollout_length: env steps per rollout, the "train batch" (one policy step each, on exactly
            those rows; the buffer holds only them: :attr:`buffer_capacity`).
        minibatch_size: rows per value-network SGD step; must divide ``rollout_length``.
        value_lr: Adam learning rate of the value networks.
        cost_limit: ``d``, the bound on the mean episode cost ``J_c``.
        target_kl: ``delta``, the trust region: the mean KL(old || new) of a step is at most this.
        cg_iters: conjugate-gradient iterations per solve (two solves per step: ``H^-1 g``, ``H^-1 b``).
        cg_damping: added to the Fisher-vector product, ``(H + damping I) v``.
        cg_residual_tol: CG stops once the squared residual is below this.
        backtrack_ratio: the line search tries the step fractions ``ratio ** j``.
        backtrack_steps: ``j = 0 .. backtrack_steps - 1``; none accepted -> no policy change.
        cost_horizon: the factor from the per-step cost surrogate ``mean(ratio * A_c)`` to episode
            cost units: ``J_c(new) ~ J_c + cost_horizon * (L_c(new) - L_c(old))``. ``None``: the
            learner (``--method cpo``) passes the rollout's mean episode length (undiscounted
            ``J_c``, safety-starter-agents' convention); ``cpo_policy_step`` called without a
            ``horizon`` uses ``1 / (1 - gamma)`` (:meth:`resolved_cost_horizon`).
        normalize_advantages: standardize the reward advantages over the rollout and centre the
            cost advantages (never scaled: they stay in cost units), as :class:`PPOConfig`.
        hidden_sizes: hidden widths of the actor MLP (and of the value networks).
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        matmul_dtype: dtype of the actor's matrix products; float32 by default (conjugate
            gradients on bf16 products are too noisy).
    """

    cost_critic: ClassVar[bool] = True
    lagrangian: ClassVar[bool] = False
    cost_penalty: ClassVar[float] = 0.0
    lr: ClassVar[float] = 0.0
    kl_target: ClassVar[float] = 0.0

    gamma: float = 0.99
    gae_lambda: float = 0.95
    kl_coeff: float = 0.2
    clip: float = 0.2
    epochs: int = 20
    rollout_length: int = 8000
    minibatch_size: int = 100
    value_lr: float = 5e-5
    cost_limit: float = 1.0
    target_kl: float = 0.01
    cg_iters: int = 10
    cg_damping: float = 0.1
    cg_residual_tol: float = 1e-10
    backtrack_ratio: float = 0.8
    backtrack_steps: int = 10
    cost_horizon: Optional[float] = None
    normalize_advantages: bool = True
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    matmul_dtype: str = "float32"

    def __post_init__(self) -> None:
        coerce_widths(self)
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "gae_lambda", 0.0, 1.0)
        _check_range(self, "kl_coeff", 0.0, 1e6)
        _check_range(self, "clip", 0.0, 1e6)
        _check_range(self, "epochs", 1, 10_000)
        check_rollout(self)
        _check_range(self, "value_lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "cost_limit", -1e12, 1e12)
        _check_range(self, "target_kl", 0.0, 1e3, lo_open=True)
        _check_range(self, "cg_iters", 1, 10_000)
        _check_range(self, "cg_damping", 0.0, 1e6)
        _check_range(self, "cg_residual_tol", 0.0, 1e6)
        _check_range(self, "backtrack_ratio", 0.0, 1.0, lo_open=True, hi_open=True)
        _check_range(self, "backtrack_steps", 1, 1000)
        _check_range(self, "cost_horizon", 0.0, 1e12, lo_open=True, optional=True)
        check_bools(self, "normalize_advantages")
        check_actor(self)
        check_matmul_dtype(self)

    @property
    def buffer_capacity(self) -> int:
        """Rows the trainer's buffer holds: one rollout (an on-policy update reads no older row)."""
        return self.rollout_length

    def resolved_cost_horizon(self) -> float:
        """``cost_horizon``, or ``1 / (1 - gamma)`` when it is ``None``."""
        return 1.0 / (1.0 - self.gamma) if self.cost_horizon is None else float(self.cost_horizon)
