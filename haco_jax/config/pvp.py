"""PVP's hyper-parameters, :class:`PVPConfig` (Proxy Value Propagation on TD3; Peng et al.,
NeurIPS 2023; the learner is :mod:`haco_jax.learners.pvp`). Re-exported by
:mod:`haco_jax.config`.

The defaults are the authors' MetaDrive setting (``metadriverse/pvp``,
``pvp/experiments/metadrive/train_pvp_metadrive.py`` with ``PVPTD3`` and SB3's TD3 defaults):
the paper names TD3 as the base algorithm and the proxy values +-1, and the authors' script
holds the numbers. Two are ours: ``update_block`` (the trainer's scanned blocks) and
``matmul_dtype`` (the fast path), both HACO's.
"""

from __future__ import annotations

import dataclasses

from haco_jax.config.common import MATMUL_DTYPES, check_bools, check_matmul_dtype, check_widths, coerce_widths
from haco_jax.config.validation import check_range as _check_range

#: The allowed values of this module's choice fields, by class and field (checked in
#: ``__post_init__``; ``haco --help`` prints them: :func:`haco_jax.config.validation.field_choices`).
CHOICES: dict[str, dict[str, tuple]] = {"PVPConfig": {"matmul_dtype": MATMUL_DTYPES}}


@dataclasses.dataclass(frozen=True)
class PVPConfig:
    """PVP (TD3 with a reward-free TD loss and the proxy-value loss; :mod:`haco_jax.learners.pvp`).

    Attributes:
        gamma: discount factor (0.99).
        tau: Polyak factor of the target actor and target critics, applied with every delayed
            actor update (0.005).
        actor_lr: Adam learning rate of the actor (1e-4; the authors' one ``learning_rate``).
        critic_lr: Adam learning rate of the twin critic (1e-4).
        batch_size: rows per gradient update (128: the authors' 64 human-buffer rows plus 64
            agent-buffer rows).
        takeover_fraction: share of each batch drawn from the takeover rows, the rest from the
            agent rows (0.5: the authors' balanced human / agent buffers); if one side is empty
            the whole batch comes from the other.
        learning_starts: env steps collected before the first update (100).
        updates_per_step: gradient updates per env step once learning has started (1).
        update_block: the trainer runs updates in blocks of this many (``update_many``; 25 as
            HACO's; the authors update after every env step, i.e. 1).
        buffer_capacity: replay buffer rows (one buffer; the takeover rows are the authors'
            human buffer, the others their agent buffer, each 50K rows there).
        hidden_sizes: hidden widths of the actor and of each critic (256-256).
        matmul_dtype: dtype of the operands of every matrix product in the networks (``"auto"``:
            bfloat16 where the hardware multiplies it fast, as HACO's; products accumulate in
            float32).
        pv_weight: weight of the proxy-value loss (the authors' ``cql_coefficient``, 1).
        q_value_bound: the proxy values: the human's action is regressed towards
            ``+q_value_bound`` and the agent's proposal towards ``-q_value_bound`` on takeover
            rows (1).
        policy_delay: the actor and both target networks are updated every this many critic
            updates (TD3's 2).
        target_policy_noise: standard deviation of the Gaussian smoothing noise added to the
            target actor's action in the TD target (TD3's 0.2).
        target_noise_clip: that noise is clipped to ``[-c, c]`` (TD3's 0.5).
        stop_td_at_takeover_start: drop the TD loss on the first row of each takeover (the
            authors' ``intervention_start_stop_td``, on by default there).
        exploration_noise: standard deviation of Gaussian noise added to the actor's action when
            it drives in training (clipped to ``[-1, 1]``; 0: the authors' ``action_noise=None``,
            the human's takeovers are the only exploration). Evaluation is always noise-free.
    """

    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    batch_size: int = 128
    takeover_fraction: float = 0.5
    learning_starts: int = 100
    updates_per_step: int = 1
    update_block: int = 25
    buffer_capacity: int = 1_000_000
    hidden_sizes: tuple[int, ...] = (256, 256)
    matmul_dtype: str = "auto"
    pv_weight: float = 1.0
    q_value_bound: float = 1.0
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    stop_td_at_takeover_start: bool = True
    exploration_noise: float = 0.0

    # the actor is HACO's tanh-Gaussian module, of which TD3 uses the mean: tanh(mu(s)); its
    # log-std head is never read (the policy file records these clip values all the same)
    log_std_min = -20.0
    log_std_max = 2.0

    def __post_init__(self) -> None:
        coerce_widths(self)
        check_widths(self, "hidden_sizes")
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "tau", 0.0, 1.0, lo_open=True)
        for name in ("actor_lr", "critic_lr"):
            _check_range(self, name, 0.0, 1.0, lo_open=True)
        _check_range(self, "batch_size", 1, 1 << 20)
        _check_range(self, "takeover_fraction", 0.0, 1.0)
        _check_range(self, "learning_starts", 0, 1 << 40)
        _check_range(self, "updates_per_step", 0, 1000)
        _check_range(self, "update_block", 1, 10_000)
        _check_range(self, "buffer_capacity", 1, 1 << 40)
        check_matmul_dtype(self)
        _check_range(self, "pv_weight", 0.0, 1e6)
        _check_range(self, "q_value_bound", 0.0, 1e6, lo_open=True)
        _check_range(self, "policy_delay", 1, 1000)
        _check_range(self, "target_policy_noise", 0.0, 10.0)
        _check_range(self, "target_noise_clip", 0.0, 10.0)
        check_bools(self, "stop_td_at_takeover_start")
        _check_range(self, "exploration_noise", 0.0, 10.0)
