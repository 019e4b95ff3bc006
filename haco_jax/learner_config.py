"""The learners' hyper-parameters: :class:`HACOConfig`, :class:`SACConfig`, :class:`BCConfig`,
:class:`ILConfig`, :class:`PPOConfig`, :class:`CPOConfig`,
:class:`SACLagConfig`, :class:`CQLConfig`, :class:`GAILConfig`.

Defaults are the paper's values (appendix hyper-parameter tables) or, where the paper is silent
or ambiguous, the authors' public release (marked *official* in ``DESIGN.md`` §3). Re-exported
by :mod:`haco_jax.config`, the one place to import configs from.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, ClassVar, Optional

from haco_jax.validation import check_choice as _check_choice
from haco_jax.validation import check_range as _check_range

AGGREGATIONS = ("min", "max")
COST_FNS = ("cosine", "constant")
MATMUL_DTYPES = ("auto", "bfloat16", "float32")
TD_LOSSES = ("mse", "huber")
BC_LOSSES = ("mle", "mse")
GAIL_REWARDS = ("logit", "softplus")
#: The allowed values of every choice field, by class and field (checked in ``__post_init__``;
#: ``haco --help`` prints them).
CHOICES: dict[str, dict[str, tuple]] = {
    "HACOConfig": {
        "cost_fn": COST_FNS,
        "q_int_aggregation": AGGREGATIONS,
        "td_loss": TD_LOSSES,
        "matmul_dtype": MATMUL_DTYPES,
    },
    "SACConfig": {"matmul_dtype": MATMUL_DTYPES},
    "BCConfig": {"loss": BC_LOSSES, "matmul_dtype": MATMUL_DTYPES},
    "ILConfig": {"loss": BC_LOSSES, "matmul_dtype": MATMUL_DTYPES},
    "PPOConfig": {"matmul_dtype": MATMUL_DTYPES},
    "CPOConfig": {"matmul_dtype": MATMUL_DTYPES},
    "SACLagConfig": {"cost_q_aggregation": AGGREGATIONS, "matmul_dtype": MATMUL_DTYPES},
    "CQLConfig": {"matmul_dtype": MATMUL_DTYPES},
    "GAILConfig": {"reward": GAIL_REWARDS, "matmul_dtype": MATMUL_DTYPES},
}


@functools.lru_cache(maxsize=None)
def detect_matmul_dtype() -> str:
    """The fastest accurate-enough product dtype here: ``"bfloat16"`` on a GPU/TPU or on a CPU
    with bf16 matrix units (AMX-BF16 or AVX512-BF16 in ``/proc/cpuinfo``), else ``"float32"``.

    Detected once per process (it imports jax to ask for the default backend).
    """
    import jax

    if jax.default_backend() in ("gpu", "cuda", "rocm", "tpu"):
        return "bfloat16"
    try:
        with open("/proc/cpuinfo") as f:
            flags = set(f.read().split())
    except OSError:
        return "float32"
    return "bfloat16" if {"amx_bf16", "avx512_bf16"} & flags else "float32"


def resolve_matmul_dtype(value: str) -> str:
    """``"auto"`` -> :func:`detect_matmul_dtype`; a concrete dtype name is returned as is."""
    return detect_matmul_dtype() if value == "auto" else value


class _SoftActorCriticChecks:
    """Validation and helpers shared by the configs of the SAC-family learners."""

    def _check_common(self) -> None:
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "tau", 0.0, 1.0, lo_open=True)
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            _check_range(self, name, 0.0, 1.0, lo_open=True)
        _check_range(self, "batch_size", 1, 1 << 20)
        _check_range(self, "learning_starts", 0, 1 << 40)
        _check_range(self, "updates_per_step", 0, 1000)
        if self.target_entropy is not None:
            _check_range(self, "target_entropy", -1e6, 1e6)
        _check_range(self, "initial_alpha", 0.0, 1e6, lo_open=True)
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError(
                f"{type(self).__name__}.hidden_sizes={self.hidden_sizes!r} is invalid: expected a "
                "non-empty tuple of positive widths"
            )
        _check_range(self, "log_std_min", -100.0, 100.0)
        _check_range(self, "log_std_max", self.log_std_min, 100.0, lo_open=True)
        _check_range(self, "buffer_capacity", 1, 1 << 40)
        _check_choice(self, "matmul_dtype", MATMUL_DTYPES)
        object.__setattr__(self, "matmul_dtype", resolve_matmul_dtype(self.matmul_dtype))

    def resolved_target_entropy(self, act_dim: int) -> float:
        """The target entropy actually used: ``-act_dim`` unless set explicitly."""
        return -float(act_dim) if self.target_entropy is None else float(self.target_entropy)


@dataclasses.dataclass(frozen=True)
class HACOConfig(_SoftActorCriticChecks):
    """Learner hyper-parameters (DESIGN §3).

    Attributes:
        gamma: discount factor.
        tau: Polyak factor for every target network, applied after each update.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        batch_size: rows per gradient update.
        learning_starts: env steps collected before the first update.
        updates_per_step: gradient updates per env step once learning has started.
        update_block: the loop runs updates in blocks of this many (``update_many``); 1 = one
            jitted ``update`` per env step.
        cql_weight: weight of the conservative term ("CQL loss temperature" = 10).
        target_entropy: ``None`` means ``-dim(A)`` (*official*; the paper's table prints 2.0).
        initial_alpha: initial entropy temperature.
        hidden_sizes: hidden widths of every MLP (actor and each critic).
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        takeover_fraction: up to this share of each batch comes from takeover rows (0 = uniform).
        cost_fn: intervention cost, ``"cosine"`` = ``1 - cos(a_n, a_h)`` or ``"constant"`` = 1
            (ablation b). Applied by the human gate, on the first step of a takeover only.
        use_intervention_q: ``False`` drops Q_int from the policy loss and stops its updates
            (ablation c).
        q_int_aggregation: how the twin intervention critics combine (``"min"`` *official*).
        buffer_capacity: replay buffer rows.
        matmul_dtype: dtype of the operands of every matrix product in the networks, forward
            and backward (``"bfloat16"`` or ``"float32"``; products accumulate in float32, and
            parameters, optimizer state, losses and targets are float32 either way). ``"auto"``
            (default) picks bfloat16 where the hardware multiplies it fast (GPU; CPU with
            AMX/AVX512-BF16) and float32 elsewhere; the resolved value is what the config holds
            and what ``config.json`` records.
        grad_clip_norm: stability switch, **10** by default (a deviation from the paper and the
            official release, which use plain Adam; ``None`` restores that). A number ``c > 0`` chains
            ``optax.clip_by_global_norm(c)`` before Adam in the actor's optimizer and in each
            critic pair's optimizer: the actor's gradient, the proxy-Q pair's gradient and the
            Q_int pair's gradient are each rescaled to global L2 norm at most ``c`` (the two
            members of a twin pair share one norm; the three are clipped independently). The
            temperature's scalar gradient is never clipped. ``None``: plain Adam. With clipping
            on, the update also reports the pre-clip norms ``grad_norm/actor``,
            ``grad_norm/proxy_q`` (and ``grad_norm/int_q``). Why 10 (README, "Proxy-Q
            stability"): without it the proxy-Q human-minus-agent gap on takeover rows, which
            the linear conservative term leaves unbounded below at the agent action, blew up
            (35 -> 100-600, TD loss spikes to 2e3) and 2 of 3 seeds collapsed to 0.00 test
            success by 30K; the proxy-Q gradient norm is 200-550, so 10 rescales every step and
            keeps Adam's moments from being dominated by the spikes.
        td_loss: stability switch for the TD regression terms: ``"mse"`` (default, the paper's
            ``0.5 * (Q - y)^2``) or ``"huber"`` (``optax.huber_loss`` with ``huber_delta``:
            ``0.5 * e^2`` for ``|e| <= delta``, ``delta * (|e| - delta / 2)`` beyond, i.e. the
            TD gradient clipped to ``[-delta, delta]`` per row). It replaces the TD part of the
            proxy-Q loss and the intervention-Q loss; the conservative takeover term of the
            proxy-Q loss is unchanged. With ``"huber"`` the logged ``proxy_q/td_loss`` and
            ``int_q/loss`` are the Huber values; ``proxy_q/td_mse`` and ``int_q/mse`` report
            the MSE-form terms as well.
        huber_delta: the Huber threshold (in Q units; read only when ``td_loss="huber"``).
    """

    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 1e-4
    batch_size: int = 1024
    learning_starts: int = 100
    updates_per_step: int = 1
    update_block: int = 25
    cql_weight: float = 10.0
    target_entropy: Optional[float] = None
    initial_alpha: float = 1.0
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    takeover_fraction: float = 0.5
    cost_fn: str = "cosine"
    use_intervention_q: bool = True
    q_int_aggregation: str = "min"
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "auto"
    grad_clip_norm: Optional[float] = 10.0
    td_loss: str = "mse"
    huber_delta: float = 1.0

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "update_block", 1, 10_000)
        _check_range(self, "cql_weight", 0.0, 1e6)
        _check_range(self, "takeover_fraction", 0.0, 1.0)
        _check_choice(self, "cost_fn", COST_FNS)
        if not isinstance(self.use_intervention_q, bool):
            raise ValueError(f"HACOConfig.use_intervention_q={self.use_intervention_q!r} is invalid: expected a bool")
        _check_choice(self, "q_int_aggregation", AGGREGATIONS)
        if self.grad_clip_norm is not None:
            _check_range(self, "grad_clip_norm", 0.0, 1e12, lo_open=True)
            object.__setattr__(self, "grad_clip_norm", float(self.grad_clip_norm))
        _check_choice(self, "td_loss", TD_LOSSES)
        _check_range(self, "huber_delta", 0.0, 1e6, lo_open=True)
        object.__setattr__(self, "huber_delta", float(self.huber_delta))


def to_dict(config: Any) -> dict:
    """A JSON-ready dict of a (possibly nested) config dataclass."""
    return dataclasses.asdict(config)


@dataclasses.dataclass(frozen=True)
class SACConfig(_SoftActorCriticChecks):
    """SAC(-RS) baseline (paper appendix, "SAC/SAC-Lag/CQL" table).

    The reward-shaped variant trains on ``reward - cost_penalty * env_cost``. ``matmul_dtype``
    as in :class:`HACOConfig`, but float32 by default: SAC-RS is the f32 reference of the
    update benchmark and of the committed Table 1 row.

    Attributes:
        gamma: discount factor.
        tau: Polyak factor of the target critics, applied after each update.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        batch_size: rows per gradient update.
        learning_starts: env steps collected before the first update (the paper: 10K).
        updates_per_step: gradient updates per env step once learning has started.
        update_block: the trainer runs updates in blocks of this many (``update_many``); 1 = one
            jitted ``update`` per env step.
        target_entropy: ``None`` means ``-dim(A)``.
        initial_alpha: initial entropy temperature.
        hidden_sizes: hidden widths of every MLP (actor and each critic).
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        cost_penalty: reward shaping: the learner's reward is ``reward - cost_penalty * env_cost``.
        buffer_capacity: replay buffer rows.
        matmul_dtype: dtype of the operands of every matrix product in the networks (as in
            :class:`HACOConfig`; float32 by default).
    """

    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 1e-4
    batch_size: int = 256
    learning_starts: int = 10_000
    updates_per_step: int = 1
    update_block: int = 1
    target_entropy: Optional[float] = None
    initial_alpha: float = 1.0
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    cost_penalty: float = 1.0
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "float32"

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "cost_penalty", 0.0, 1e6)
        _check_range(self, "update_block", 1, 10_000)


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """BC hyper-parameters (paper appendix "BC" table; network as HACO's actor).

    ``initial_alpha`` is unused by BC; it is there so that ``train_state.networks`` (which
    :func:`haco_jax.train_state.act` calls) can build the modules from this config.

    Attributes:
        lr: Adam learning rate.
        batch_size: demonstration rows per gradient step.
        steps: gradient steps (the paper: 200K).
        loss: ``"mle"`` (negative log-likelihood of the expert action under the tanh-Gaussian)
            or ``"mse"`` (squared error of the mode ``tanh(mu)``); see :mod:`haco_jax.baselines.bc`.
        hidden_sizes: hidden widths of the actor MLP.
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        initial_alpha: unused by BC (it lets ``train_state.networks`` build the modules).
        scan_block: gradient steps per jitted ``lax.scan`` call.
        matmul_dtype: dtype of the operands of every matrix product in the actor (as in
            :class:`HACOConfig`; float32 by default).
    """

    lr: float = 1e-4
    batch_size: int = 32
    steps: int = 200_000
    loss: str = "mle"
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    initial_alpha: float = 1.0
    scan_block: int = 1000
    matmul_dtype: str = "float32"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        if not (0.0 < self.lr < 1.0):
            raise ValueError(f"BCConfig.lr={self.lr!r} is invalid: expected a number in (0, 1)")
        if self.batch_size < 1 or self.steps < 0 or self.scan_block < 1:
            raise ValueError("BCConfig.batch_size and scan_block must be >= 1, steps >= 0")
        _check_choice(self, "loss", BC_LOSSES)
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError("BCConfig.hidden_sizes must be a non-empty tuple of positive widths")
        _check_choice(self, "matmul_dtype", MATMUL_DTYPES)
        object.__setattr__(self, "matmul_dtype", resolve_matmul_dtype(self.matmul_dtype))


@dataclasses.dataclass(frozen=True)
class ILConfig:
    """Human-in-the-loop imitation: HG-DAgger and IWR (:mod:`haco_jax.baselines.hil`; paper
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
        buffer_capacity: replay buffer rows.
        matmul_dtype: dtype of the operands of every matrix product in the actor (as in
            :class:`HACOConfig`; float32 by default).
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
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "float32"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        _check_range(self, "lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "batch_size", 1, 1 << 20)
        _check_range(self, "learning_starts", 0, 1 << 40)
        _check_range(self, "updates_per_step", 0, 1000)
        _check_range(self, "update_block", 1, 10_000)
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError(
                f"ILConfig.hidden_sizes={self.hidden_sizes!r} is invalid: expected a non-empty tuple of positive widths"
            )
        _check_range(self, "log_std_min", -100.0, 100.0)
        _check_range(self, "log_std_max", self.log_std_min, 100.0, lo_open=True)
        _check_range(self, "initial_alpha", 0.0, 1e6, lo_open=True)
        _check_choice(self, "loss", BC_LOSSES)
        _check_range(self, "takeover_fraction", 0.0, 1.0)
        if not isinstance(self.takeover_only, bool):
            raise ValueError(f"ILConfig.takeover_only={self.takeover_only!r} is invalid: expected a bool")
        _check_range(self, "buffer_capacity", 1, 1 << 40)
        _check_choice(self, "matmul_dtype", MATMUL_DTYPES)
        object.__setattr__(self, "matmul_dtype", resolve_matmul_dtype(self.matmul_dtype))


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """On-policy PPO-RS / PPO-Lag (:mod:`haco_jax.baselines.ppo`; paper appendix "PPO/PPO-Lag"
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
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "gae_lambda", 0.0, 1.0)
        _check_range(self, "rollout_length", 1, 1 << 24)
        _check_range(self, "minibatch_size", 1, self.rollout_length)
        if self.rollout_length % self.minibatch_size:
            raise ValueError(
                f"PPOConfig.minibatch_size={self.minibatch_size} does not divide rollout_length="
                f"{self.rollout_length}: every SGD epoch must split the rollout into equal minibatches"
            )
        _check_range(self, "epochs", 1, 10_000)
        _check_range(self, "lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "value_lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "clip", 0.0, 1.0, lo_open=True, hi_open=True)
        _check_range(self, "kl_coeff", 0.0, 1e6)
        _check_range(self, "kl_target", 0.0, 1e6)
        _check_range(self, "entropy_coeff", 0.0, 1e6)
        for name in ("normalize_advantages", "lagrangian"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PPOConfig.{name}={getattr(self, name)!r} is invalid: expected a bool")
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError(
                f"PPOConfig.hidden_sizes={self.hidden_sizes!r} is invalid: expected a non-empty tuple of "
                "positive widths"
            )
        _check_range(self, "log_std_min", -100.0, 100.0)
        _check_range(self, "log_std_max", self.log_std_min, 100.0, lo_open=True)
        _check_range(self, "initial_alpha", 0.0, 1e6, lo_open=True)
        _check_range(self, "cost_penalty", 0.0, 1e6)
        _check_range(self, "cost_limit", 0.0, 1e9)
        _check_range(self, "lagrange_lr", 0.0, 1e6)
        _check_range(self, "lagrange_init", 0.0, 1e6)
        _check_choice(self, "matmul_dtype", MATMUL_DTYPES)
        object.__setattr__(self, "matmul_dtype", resolve_matmul_dtype(self.matmul_dtype))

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
    """CPO (Achiam et al. 2017; ``--method cpo``, :mod:`haco_jax.baselines.cpo_learner` on the
    on-policy learner :mod:`haco_jax.baselines.on_policy`; the step :mod:`haco_jax.baselines.cpo`):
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

    The class constants (not fields, no flags) are what :mod:`~haco_jax.baselines.on_policy`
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
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "gae_lambda", 0.0, 1.0)
        _check_range(self, "kl_coeff", 0.0, 1e6)
        _check_range(self, "clip", 0.0, 1e6)
        _check_range(self, "epochs", 1, 10_000)
        _check_range(self, "rollout_length", 1, 1 << 24)
        _check_range(self, "minibatch_size", 1, self.rollout_length)
        if self.rollout_length % self.minibatch_size:
            raise ValueError(
                f"CPOConfig.minibatch_size={self.minibatch_size} does not divide rollout_length="
                f"{self.rollout_length}: every SGD epoch must split the rollout into equal minibatches"
            )
        _check_range(self, "value_lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "cost_limit", -1e12, 1e12)
        _check_range(self, "target_kl", 0.0, 1e3, lo_open=True)
        _check_range(self, "cg_iters", 1, 10_000)
        _check_range(self, "cg_damping", 0.0, 1e6)
        _check_range(self, "cg_residual_tol", 0.0, 1e6)
        _check_range(self, "backtrack_ratio", 0.0, 1.0, lo_open=True, hi_open=True)
        _check_range(self, "backtrack_steps", 1, 1000)
        _check_range(self, "cost_horizon", 0.0, 1e12, lo_open=True, optional=True)
        if not isinstance(self.normalize_advantages, bool):
            raise ValueError(
                f"CPOConfig.normalize_advantages={self.normalize_advantages!r} is invalid: expected a bool"
            )
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError(
                f"CPOConfig.hidden_sizes={self.hidden_sizes!r} is invalid: expected a non-empty tuple of "
                "positive widths"
            )
        _check_range(self, "log_std_min", -100.0, 100.0)
        _check_range(self, "log_std_max", self.log_std_min, 100.0, lo_open=True)
        _check_choice(self, "matmul_dtype", MATMUL_DTYPES)
        object.__setattr__(self, "matmul_dtype", resolve_matmul_dtype(self.matmul_dtype))

    @property
    def buffer_capacity(self) -> int:
        """Rows the trainer's buffer holds: one rollout (an on-policy update reads no older row)."""
        return self.rollout_length

    def resolved_cost_horizon(self) -> float:
        """``cost_horizon``, or ``1 / (1 - gamma)`` when it is ``None``."""
        return 1.0 / (1.0 - self.gamma) if self.cost_horizon is None else float(self.cost_horizon)


@dataclasses.dataclass(frozen=True)
class SACLagConfig(_SoftActorCriticChecks):
    """SAC-Lagrangian (:mod:`haco_jax.baselines.sac_lag`; Ha et al. 2020; paper appendix
    "SAC/SAC-Lag/CQL" table: gamma 0.99, tau 0.005, learning rate 1e-4, 10K steps before
    learning, environmental horizon 1500, cost limit 1).

    SAC on the env reward with a twin cost critic and a learned Lagrange multiplier
    ``lambda = softplus(nu) >= 0``. The per-episode ``cost_limit`` becomes the Q-space threshold
    ``d_Q = cost_limit * (1 - gamma^T) / ((1 - gamma) T)`` with ``T = horizon``: the discounted
    cost-to-go of a policy that spends the episode's budget evenly over ``T`` steps
    (:func:`haco_jax.baselines.sac_lag.cost_threshold`; 0.0667 with the defaults).

    Attributes:
        gamma: discount factor (reward and cost critics).
        tau: Polyak factor of both target critics, applied after each update.
        actor_lr, critic_lr, alpha_lr: Adam learning rates (the cost critic uses ``critic_lr``).
        lambda_lr: Adam learning rate of the multiplier's raw parameter ``nu`` (the table's one
            learning rate, 1e-4).
        batch_size: rows per gradient update.
        learning_starts: env steps collected before the first update (the paper: 10K).
        updates_per_step: gradient updates per env step once learning has started.
        update_block: the trainer runs updates in blocks of this many (``update_many``); 1 = one
            jitted ``update`` per env step.
        target_entropy: ``None`` means ``-dim(A)``.
        initial_alpha: initial entropy temperature.
        hidden_sizes: hidden widths of every MLP (actor and each critic).
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        cost_limit: allowed env cost per episode (the paper: 1); must be >= 0.
        horizon: episode length ``T`` (env steps) that spreads ``cost_limit`` over the steps
            (the paper's "environmental horizon": 1500).
        initial_lambda: the multiplier's initial value (> 0; ``nu = log(expm1(lambda))``).
        cost_q_aggregation: how the twin cost critics combine in the target, the actor loss and
            the multiplier loss: ``"max"`` (default, pessimistic for a cost) or ``"min"``.
        buffer_capacity: replay buffer rows.
        matmul_dtype: dtype of the operands of every matrix product in the networks (as in
            :class:`HACOConfig`; float32 by default).
    """

    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 1e-4
    lambda_lr: float = 1e-4
    batch_size: int = 256
    learning_starts: int = 10_000
    updates_per_step: int = 1
    update_block: int = 1
    target_entropy: Optional[float] = None
    initial_alpha: float = 1.0
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    cost_limit: float = 1.0
    horizon: int = 1500
    initial_lambda: float = 1.0
    cost_q_aggregation: str = "max"
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "float32"

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "update_block", 1, 10_000)
        _check_range(self, "lambda_lr", 0.0, 1.0, lo_open=True)
        _check_range(self, "cost_limit", 0.0, 1e9)
        _check_range(self, "horizon", 1, 1 << 40)
        _check_range(self, "initial_lambda", 0.0, 1e6, lo_open=True)
        _check_choice(self, "cost_q_aggregation", AGGREGATIONS)


@dataclasses.dataclass(frozen=True)
class CQLConfig(_SoftActorCriticChecks):
    """CQL(H) on SAC, offline on expert demonstrations (:mod:`haco_jax.baselines.cql`; Kumar
    et al. 2020; paper appendix "SAC/SAC-Lag/CQL" table: gamma 0.99, tau 0.005, learning rate
    1e-4, BC iterations 200000, CQL loss temperature beta 5, min-Q weight multiplier 0.2).

    Trained by the one trainer without env interaction (``offline``): its buffer is the demo
    file ``demos`` and ``run.total_steps`` counts gradient steps (:mod:`haco_jax.offline`).

    Attributes:
        demos: path of the demonstration buffer (a ``ReplayBuffer`` ``.npz``, e.g.
            ``runs/demos/expert_36k.npz``); required for ``--method cql``.
        gamma: discount factor.
        tau: Polyak factor of the target critics, applied after each update.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        batch_size: demo rows per gradient update.
        update_block: gradient steps per jitted ``update_many`` block (``run.total_steps``,
            ``run.eval_every`` and ``run.checkpoint_every`` best multiples of it).
        target_entropy: ``None`` means ``-dim(A)``.
        initial_alpha: initial entropy temperature.
        hidden_sizes: hidden widths of every MLP (actor and each critic).
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        bc_iterations: the first this many gradient steps train the actor by maximum likelihood
            of the demo actions (with the entropy bonus) instead of the SAC objective (200K).
        cql_temperature: ``beta``, the temperature of the conservative soft-maximum
            ``beta * log E exp(Q / beta)`` over actions (5).
        min_q_weight: weight of the conservative term in the critic loss (0.2).
        num_sampled_actions: ``N`` actions per state from each proposal (uniform, policy at
            ``s``, policy at ``s'``) in the soft-maximum's importance-sampled estimate.
        matmul_dtype: dtype of the operands of every matrix product in the networks (as in
            :class:`HACOConfig`; float32 by default).
    """

    demos: str = ""
    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 1e-4
    batch_size: int = 256
    update_block: int = 25
    target_entropy: Optional[float] = None
    initial_alpha: float = 1.0
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    bc_iterations: int = 200_000
    cql_temperature: float = 5.0
    min_q_weight: float = 0.2
    num_sampled_actions: int = 10
    matmul_dtype: str = "float32"

    # the trainer's update schedule offline: every tick one update, from the first
    learning_starts = 0
    updates_per_step = 1
    buffer_capacity = 1

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "update_block", 1, 10_000)
        _check_range(self, "bc_iterations", 0, 1 << 40)
        _check_range(self, "cql_temperature", 0.0, 1e6, lo_open=True)
        _check_range(self, "min_q_weight", 0.0, 1e6)
        _check_range(self, "num_sampled_actions", 1, 10_000)

    def check_selected(self) -> None:
        """Raise ``ValueError`` unless this section can train a run (a demo file is named); the
        CQL learner calls it (:class:`haco_jax.learners.CQLLearner`), not ``__post_init__``, so
        that flags can fill ``demos`` into the defaults."""
        if not self.demos:
            raise ValueError(
                "method 'cql' trains offline on demonstrations: set --cql.demos PATH "
                "(e.g. runs/demos/expert_36k.npz, made by experiments/collect_demos.py)"
            )


@dataclasses.dataclass(frozen=True)
class GAILConfig(_SoftActorCriticChecks):
    """GAIL with an off-policy SAC generator (:mod:`haco_jax.baselines.gail`; Ho & Ermon 2016,
    generator as in Kostrikov et al. 2018, "Discriminator-Actor-Critic").

    Kept from the paper's appendix "GAIL" table: the 36K-transition data set (``demos``), the
    SGD batch 64 (``batch_size``: 64 agent rows from the replay buffer and 64 expert rows per
    update, for the discriminator and the generator alike), the generator learning rate 1e-4
    (``actor_lr``/``critic_lr``/``alpha_lr``, also the paper's SAC value) and the discriminator
    learning rate 5e-3 (``disc_lr``). Its PPO settings (sample batch 12800, 5 generator epochs,
    2000 discriminator epochs, clip 0.2) have no counterpart in an off-policy generator: here one
    discriminator step and one SAC step per update, every env step. The SAC fields default to
    :class:`SACConfig`'s (the paper's "SAC" table: ``learning_starts`` 10K), except
    ``batch_size``.

    Attributes:
        demos: path of the expert demonstrations, a ``ReplayBuffer`` ``.npz``
            (``experiments/collect_demos.py``; its ``obs`` and ``behavior_action`` rows);
            required for ``--method gail``.
        gamma: discount factor of the generator.
        tau: Polyak factor of the generator's target critics, applied after each update.
        actor_lr, critic_lr, alpha_lr: the generator's Adam learning rates.
        batch_size: agent rows (and as many expert rows) per gradient update.
        learning_starts: env steps collected before the first update.
        updates_per_step: gradient updates per env step once learning has started.
        update_block: the trainer runs updates in blocks of this many (``update_many``); 1 = one
            jitted ``update`` per env step.
        target_entropy: ``None`` means ``-dim(A)``.
        initial_alpha: initial entropy temperature.
        hidden_sizes: hidden widths of the actor and of each critic.
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        buffer_capacity: replay buffer rows (the agent's own transitions).
        matmul_dtype: dtype of the operands of every matrix product in the generator's networks
            (as in :class:`HACOConfig`; float32 by default). The discriminator is float32.
        disc_lr: the discriminator's Adam learning rate.
        disc_hidden_sizes: hidden widths of the discriminator MLP (tanh, as in Ho & Ermon).
        grad_penalty: weight of the discriminator's gradient penalty
            ``(||grad_x logit(x)|| - 1)^2`` on expert-agent interpolates (DAC, after Gulrajani
            et al. 2017: 10); 0 disables it.
        reward: the generator's reward from the discriminator's logit ``l``:
            ``"logit"`` = ``log D - log(1 - D)`` = ``l`` (DAC/AIRL: no sign bias, so neither a
            survival bonus nor an incentive to end episodes) or ``"softplus"`` =
            ``-log(1 - D)`` = ``softplus(l)`` > 0 (a survival bonus).
    """

    demos: str = ""
    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 1e-4
    batch_size: int = 64
    learning_starts: int = 10_000
    updates_per_step: int = 1
    update_block: int = 1
    target_entropy: Optional[float] = None
    initial_alpha: float = 1.0
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "float32"
    disc_lr: float = 5e-3
    disc_hidden_sizes: tuple[int, ...] = (256, 256)
    grad_penalty: float = 10.0
    reward: str = "logit"

    def __post_init__(self) -> None:
        self._check_common()
        if not isinstance(self.demos, str):
            raise ValueError(f"GAILConfig.demos={self.demos!r} is invalid: expected a path")
        _check_range(self, "update_block", 1, 10_000)
        _check_range(self, "disc_lr", 0.0, 1.0, lo_open=True)
        object.__setattr__(self, "disc_hidden_sizes", tuple(int(h) for h in self.disc_hidden_sizes))
        if not self.disc_hidden_sizes or any(h < 1 for h in self.disc_hidden_sizes):
            raise ValueError(
                f"GAILConfig.disc_hidden_sizes={self.disc_hidden_sizes!r} is invalid: expected a non-empty tuple "
                "of positive widths"
            )
        _check_range(self, "grad_penalty", 0.0, 1e6)
        _check_choice(self, "reward", GAIL_REWARDS)

    def generator_config(self) -> SACConfig:
        """The SAC generator's config: this config's SAC fields, no reward shaping by env cost
        (``cost_penalty`` 0: GAIL learns from the discriminator's reward alone)."""
        names = {f.name for f in dataclasses.fields(SACConfig)} - {"cost_penalty"}
        return SACConfig(cost_penalty=0.0, **{n: getattr(self, n) for n in names})
