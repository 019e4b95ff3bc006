"""HACO's hyper-parameters, :class:`HACOConfig` (docs/design.md §3; the paper's appendix "HACO" table).
Re-exported by :mod:`haco_jax.config`.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from haco_jax.config.common import (
    AGGREGATIONS,
    CONSERVATIVE_ACTIONS,
    COST_FNS,
    MATMUL_DTYPES,
    TD_LOSSES,
    TRAINING_ACTIONS,
    OnlineSoftActorCriticFields,
    check_bools,
)
from haco_jax.config.validation import check_choice as _check_choice
from haco_jax.config.validation import check_int
from haco_jax.config.validation import check_range as _check_range

#: The allowed values of this module's choice fields, by class and field (checked in
#: ``__post_init__``; ``haco --help`` prints them: :func:`haco_jax.config.validation.field_choices`).
CHOICES: dict[str, dict[str, tuple]] = {
    "HACOConfig": {
        "cost_fn": COST_FNS,
        "q_int_aggregation": AGGREGATIONS,
        "td_loss": TD_LOSSES,
        "training_action": TRAINING_ACTIONS,
        "conservative_action": CONSERVATIVE_ACTIONS,
        "matmul_dtype": MATMUL_DTYPES,
    },
}


@dataclasses.dataclass(frozen=True)
class HACOConfig(OnlineSoftActorCriticFields):
    """Learner hyper-parameters (docs/design.md §3): the soft-actor-critic fields
    (:class:`~haco_jax.config.common.OnlineSoftActorCriticFields`: gamma 0.99, tau 0.005
    for every target network, learning rates 1e-4, hidden sizes 256-256) with HACO's batch of
    1024, 100 steps before learning and blocks of 25 updates, and HACO's own terms.

    Attributes:
        learning_starts: env steps collected before the first update (100).
        cql_weight: weight of the conservative term ("CQL loss temperature" = 10).
        target_entropy: ``None`` means ``-dim(A)`` (*official*; the paper's table prints 2.0).
        takeover_fraction: up to this share of each batch comes from takeover rows (0 = uniform).
        cost_fn: intervention cost, ``"cosine"`` = ``1 - cos(a_n, a_h)`` or ``"constant"`` = 1
            (ablation b). Applied by the human gate, on the first step of a takeover only.
        use_intervention_q: ``False`` drops Q_int from the policy loss and stops its updates
            (ablation c).
        q_int_aggregation: how the twin intervention critics combine (``"min"`` *official*).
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
            ``grad_norm/proxy_q`` (and ``grad_norm/int_q``). Why 10 (``results/HISTORY.md``, "Proxy-Q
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
        training_action: how the agent acts while it trains: ``"sample"`` (the paper: a draw of
            the tanh-Gaussian, SAC's exploration) or ``"mode"`` (the deterministic ``tanh(mu)``
            it is tested with; then the copilot's takeovers are its only exploration, and the
            entropy term still shapes the log-std it no longer acts with).
        conservative_action: the action whose proxy Q the conservative term pushes down on
            takeover rows, against the human's: ``"agent"`` (the paper and the official code:
            the agent action stored in the row), ``"policy"`` (a sample of the current policy at
            the row's state, as CQL pushes down the learned policy's actions; stop-gradient to
            the actor), ``"both"`` (the mean of the two Q values) or ``"logsumexp"`` (a soft
            maximum, ``logsumexp_j Q(s, a_j) - log n``, over the stored action and
            ``logsumexp_samples`` uniform and as many policy candidates, all stop-gradient: the
            push-down lands on whichever candidate the critic scores highest, as in CQL(H),
            without its importance weights). The stored action leaves the
            actor free to move where the critic extrapolates high: on v2 the final HACO
            critics rank the actor's own mode above the human's label on 65-72% of the takeover
            rows (``results/obs-v2/label-fit/``).
        logsumexp_samples: uniform candidates, and policy candidates, per row for
            ``conservative_action="logsumexp"`` (read only then).
    """

    batch_size: int = 1024
    learning_starts: int = 100
    update_block: int = 25
    matmul_dtype: str = "auto"
    cql_weight: float = 10.0
    takeover_fraction: float = 0.5
    cost_fn: str = "cosine"
    use_intervention_q: bool = True
    q_int_aggregation: str = "min"
    grad_clip_norm: Optional[float] = 10.0
    td_loss: str = "mse"
    huber_delta: float = 1.0
    training_action: str = "sample"
    conservative_action: str = "agent"
    logsumexp_samples: int = 2

    def __post_init__(self) -> None:
        self._check_common()
        _check_range(self, "cql_weight", 0.0, 1e6)
        _check_range(self, "takeover_fraction", 0.0, 1.0)
        _check_choice(self, "cost_fn", COST_FNS)
        check_bools(self, "use_intervention_q")
        _check_choice(self, "q_int_aggregation", AGGREGATIONS)
        if self.grad_clip_norm is not None:
            _check_range(self, "grad_clip_norm", 0.0, 1e12, lo_open=True)
            object.__setattr__(self, "grad_clip_norm", float(self.grad_clip_norm))
        _check_choice(self, "td_loss", TD_LOSSES)
        _check_range(self, "huber_delta", 0.0, 1e6, lo_open=True)
        object.__setattr__(self, "huber_delta", float(self.huber_delta))
        _check_choice(self, "training_action", TRAINING_ACTIONS)
        _check_choice(self, "conservative_action", CONSERVATIVE_ACTIONS)
        check_int(self, "logsumexp_samples", 1)
