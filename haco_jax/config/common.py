"""What every learner config shares: the allowed values of the choice fields, the matmul-dtype
helpers, :func:`to_dict`, the width and matmul-dtype checks, and the fields and checks of the
soft-actor-critic family (:class:`SoftActorCriticFields`, :class:`OnlineSoftActorCriticFields`,
:class:`SoftActorCriticChecks`). Re-exported by :mod:`haco_jax.config`.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import functools
from collections.abc import Iterator
from typing import Any, Optional

from haco_jax.config.validation import check_choice as _check_choice
from haco_jax.config.validation import check_range as _check_range
from haco_jax.config.validation import invalid as _invalid

AGGREGATIONS = ("min", "max")
COST_FNS = ("cosine", "constant")
MATMUL_DTYPES = ("auto", "bfloat16", "float32")
TD_LOSSES = ("mse", "huber")
BC_LOSSES = ("mle", "mse")
GAIL_REWARDS = ("logit", "softplus")
#: Which action HACO's conservative term pushes down on takeover rows: the stored agent action (the
#: paper), a sample of the current policy (CQL's push-down), the mean of the two, or a soft maximum
#: (log-sum-exp) over the stored action and uniform and policy candidates (CQL(H)'s push-down).
CONSERVATIVE_ACTIONS = ("agent", "policy", "both", "logsumexp")
#: How a tanh-Gaussian learner acts while it trains: a draw of its policy, or the mode it is tested with.
TRAINING_ACTIONS = ("sample", "mode")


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


_DEFER_MATMUL_DTYPE = contextvars.ContextVar("haco_defer_matmul_dtype", default=False)


@contextlib.contextmanager
def deferred_matmul_dtype() -> Iterator[None]:
    """Within the block, configs keep ``matmul_dtype="auto"`` as it is instead of resolving it
    (which imports JAX, seconds): the command line checks every flag first. Resolve afterwards
    with :func:`haco_jax.config.resolve_matmul_dtypes`."""
    token = _DEFER_MATMUL_DTYPE.set(True)
    try:
        yield
    finally:
        _DEFER_MATMUL_DTYPE.reset(token)


def check_widths(config: Any, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``getattr(config, name)`` (hidden-layer widths)
    is a non-empty tuple of positive ints."""
    widths = getattr(config, name)
    if not widths or any(h < 1 for h in widths):
        raise _invalid(config, name, widths, "a non-empty tuple of positive widths")


def coerce_widths(config: Any, name: str = "hidden_sizes") -> None:
    """Store ``getattr(config, name)`` (hidden-layer widths, any iterable) as a tuple of ints, in
    place (the config is frozen)."""
    object.__setattr__(config, name, tuple(int(h) for h in getattr(config, name)))


def check_actor(config: Any) -> None:
    """The tanh-Gaussian actor's fields: ``hidden_sizes`` (:func:`check_widths`), ``log_std_min``
    in ``[-100, 100]`` and ``log_std_max`` in ``(log_std_min, 100]``."""
    check_widths(config, "hidden_sizes")
    _check_range(config, "log_std_min", -100.0, 100.0)
    _check_range(config, "log_std_max", config.log_std_min, 100.0, lo_open=True)


def check_bools(config: Any, *names: str) -> None:
    """Raise ``ValueError`` naming the first of ``names`` whose value is not a ``bool``."""
    for name in names:
        value = getattr(config, name)
        if not isinstance(value, bool):
            raise _invalid(config, name, value, "a bool")


def check_rollout(config: Any) -> None:
    """An on-policy config's rollout: ``rollout_length`` in ``[1, 2^24]`` env steps,
    ``minibatch_size`` in ``[1, rollout_length]`` and dividing it (equal SGD minibatches)."""
    _check_range(config, "rollout_length", 1, 1 << 24)
    _check_range(config, "minibatch_size", 1, config.rollout_length)
    if config.rollout_length % config.minibatch_size:
        raise ValueError(
            f"{type(config).__name__}.minibatch_size={config.minibatch_size} does not divide rollout_length="
            f"{config.rollout_length}: every SGD epoch must split the rollout into equal minibatches"
        )


def check_matmul_dtype(config: Any) -> None:
    """Check ``config.matmul_dtype`` (one of :data:`MATMUL_DTYPES`) and resolve ``"auto"`` in place
    (:func:`resolve_matmul_dtype`: the config then holds the concrete dtype; not within
    :func:`deferred_matmul_dtype`)."""
    _check_choice(config, "matmul_dtype", MATMUL_DTYPES)
    if not _DEFER_MATMUL_DTYPE.get():  # see deferred_matmul_dtype
        object.__setattr__(config, "matmul_dtype", resolve_matmul_dtype(config.matmul_dtype))


def to_dict(config: Any) -> dict:
    """A JSON-ready dict of a (possibly nested) config dataclass."""
    return dataclasses.asdict(config)


class SoftActorCriticChecks:
    """Validation and helpers shared by the configs of the SAC-family learners."""

    def _check_common(self) -> None:
        coerce_widths(self)
        _check_range(self, "gamma", 0.0, 1.0, hi_open=True)
        _check_range(self, "tau", 0.0, 1.0, lo_open=True)
        for name in ("actor_lr", "critic_lr", "alpha_lr"):
            _check_range(self, name, 0.0, 1.0, lo_open=True)
        _check_range(self, "batch_size", 1, 1 << 20)
        _check_range(self, "update_block", 1, 10_000)
        _check_range(self, "learning_starts", 0, 1 << 40)
        _check_range(self, "updates_per_step", 0, 1000)
        if self.target_entropy is not None:
            _check_range(self, "target_entropy", -1e6, 1e6)
        _check_range(self, "initial_alpha", 0.0, 1e6, lo_open=True)
        check_actor(self)
        _check_range(self, "buffer_capacity", 1, 1 << 40)
        check_matmul_dtype(self)

    def resolved_target_entropy(self, act_dim: int) -> float:
        """The target entropy actually used: ``-act_dim`` unless set explicitly."""
        return -float(act_dim) if self.target_entropy is None else float(self.target_entropy)


@dataclasses.dataclass(frozen=True)
class SoftActorCriticFields(SoftActorCriticChecks):
    """The fields of every soft-actor-critic learner (HACO, SAC-RS, SAC-Lag, GAIL's generator,
    CQL), declared once with SAC's defaults (the paper's appendix "SAC/SAC-Lag/CQL" table: gamma
    0.99, tau 0.005, learning rate 1e-4). A learner's config inherits them and re-declares only
    the defaults it changes.

    Attributes:
        gamma: discount factor.
        tau: Polyak factor of the target critics, applied after each update.
        actor_lr, critic_lr, alpha_lr: Adam learning rates.
        batch_size: rows per gradient update.
        update_block: the trainer runs updates in blocks of this many (``update_many``); 1 = one
            jitted ``update`` per env step.
        target_entropy: ``None`` means ``-dim(A)``.
        initial_alpha: initial entropy temperature.
        hidden_sizes: hidden widths of every MLP (actor and each critic).
        log_std_min, log_std_max: clip range of the actor's log standard deviation.
        matmul_dtype: dtype of the operands of every matrix product in the networks (``"auto"``:
            :func:`detect_matmul_dtype`); float32 unless a learner says otherwise.
    """

    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 1e-4
    batch_size: int = 256
    update_block: int = 1
    target_entropy: Optional[float] = None
    initial_alpha: float = 1.0
    hidden_sizes: tuple[int, ...] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    matmul_dtype: str = "float32"


@dataclasses.dataclass(frozen=True)
class OnlineSoftActorCriticFields(SoftActorCriticFields):
    """:class:`SoftActorCriticFields` plus the replay schedule of a learner that collects its own
    data (all but the offline CQL).

    Attributes:
        learning_starts: env steps collected before the first update (the paper's SAC: 10K).
        updates_per_step: gradient updates per env step once learning has started.
        buffer_capacity: replay buffer rows.
    """

    learning_starts: int = 10_000
    updates_per_step: int = 1
    buffer_capacity: int = 1_000_000
