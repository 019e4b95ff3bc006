"""Configuration dataclasses: the single source of truth for every hyper-parameter.

Defaults are the paper's values (appendix, "HACO" hyper-parameter table) or, where the paper is
silent or ambiguous, the authors' public release (marked *official* in ``DESIGN.md`` §3).
Environment and gate knobs live in :mod:`haco_jax.envs.env_config` and
:mod:`haco_jax.human.gate_config` and are re-exported here.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

from haco_jax.validation import check_choice as _check_choice
from haco_jax.validation import check_range as _check_range

AGGREGATIONS = ("min", "max")
COST_FNS = ("cosine", "constant")
MATMUL_DTYPES = ("auto", "bfloat16", "float32")
TD_LOSSES = ("mse", "huber")
BC_LOSSES = ("mle", "mse")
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
class RunConfig:
    """How a training run is driven, logged and evaluated (the loop's knobs).

    Attributes:
        name: run folder name under ``run_root`` (``runs/<name>/``).
        run_root: folder that holds the run folders.
        seed: seeds the networks, the policy noise, batch sampling, episode scenes and the gate.
        total_steps: env steps to collect (the paper: 30K, about 50 minutes of a person's time).
        eval_every: env steps between evaluations on test scenes (0 disables periodic eval).
        eval_episodes: test scenes per periodic evaluation.
        final_eval_episodes: test scenes in the final evaluation (the whole test split: 50).
        checkpoint_every: env steps between checkpoints (0 = only on exit).
        keep_checkpoints: how many checkpoints to keep.
        realtime: a person copilots: hold the policy rate in wall-clock time and train in a
            background thread. ``False`` (simulated human): as fast as possible, single-threaded
            and deterministic.
        policy_hz: wall-clock policy rate in real-time mode.
        render: show the driving window (real-time mode always renders).
        progress: show a progress bar.
        tensorboard: write TensorBoard event files.
        report_at: env steps at which to evaluate on ``final_eval_episodes`` test scenes and
            record the training counters (``eval.json`` / ``summary.json`` "reports"), e.g. SAC-RS
            at HACO's 30K budget in a 200K run; a step at or beyond the end is the final eval.
    """

    name: str = "haco"
    run_root: str = "runs"
    seed: int = 0
    total_steps: int = 30_000
    eval_every: int = 2_000
    eval_episodes: int = 10
    final_eval_episodes: int = 50
    checkpoint_every: int = 5_000
    keep_checkpoints: int = 3
    realtime: bool = False
    policy_hz: float = 10.0
    render: bool = False
    progress: bool = True
    tensorboard: bool = True
    report_at: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name in (".", ".."):
            raise ValueError(f"RunConfig.name={self.name!r} is invalid: expected a plain folder name")
        _check_range(self, "seed", 0, 2**31 - 1)
        _check_range(self, "total_steps", 1, 1 << 40)
        _check_range(self, "eval_every", 0, 1 << 40)
        _check_range(self, "eval_episodes", 1, 100_000)
        _check_range(self, "final_eval_episodes", 0, 100_000)
        _check_range(self, "checkpoint_every", 0, 1 << 40)
        _check_range(self, "keep_checkpoints", 1, 1000)
        _check_range(self, "policy_hz", 0.1, 1000.0)
        object.__setattr__(self, "report_at", tuple(sorted(int(s) for s in self.report_at)))
        if any(s < 1 for s in self.report_at):
            raise ValueError(f"RunConfig.report_at={self.report_at!r} is invalid: expected positive env steps")


def _lazy_env_gate():
    from haco_jax.envs.env_config import EnvConfig
    from haco_jax.human.gate_config import GateConfig

    return EnvConfig, GateConfig


# method -> (the ExperimentConfig section holding its config, whether a human gate drives it)
METHODS = {"haco": ("haco", True), "sac-rs": ("sac", False)}


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """Everything one run needs: the method and its learner settings, environment, human gate
    and loop settings.

    ``method`` picks the learner (:data:`METHODS`; :mod:`haco_jax.learners`) and so the section
    its settings come from (``haco`` or ``sac``); the other learner sections are recorded but
    unused. A run seeds its simulated human with ``run.seed`` (``gate.seed`` holds it; another
    non-zero ``gate.seed`` is refused) and trains on the train split (``env.split`` must be
    ``"train"``; the trainer evaluates on the test split). Methods without a human
    (``sac-rs``) need ``gate.kind="none"`` (the agent drives alone); :meth:`for_method` sets it.
    """

    haco: HACOConfig = dataclasses.field(default_factory=HACOConfig)
    env: Any = None  # EnvConfig (filled in __post_init__ to keep imports light)
    gate: Any = None  # GateConfig
    run: RunConfig = dataclasses.field(default_factory=RunConfig)
    method: str = "haco"
    sac: SACConfig = dataclasses.field(default_factory=SACConfig)

    def __post_init__(self) -> None:
        EnvConfig, GateConfig = _lazy_env_gate()
        if self.method not in METHODS:
            raise ValueError(f"method={self.method!r} is invalid: expected one of {tuple(METHODS)}")
        if self.env is None:
            object.__setattr__(self, "env", EnvConfig())
        if self.gate is None:
            object.__setattr__(self, "gate", GateConfig(kind="simulated" if self.needs_human else "none"))
        if self.env.split != "train":
            raise ValueError(
                f"env.split={self.env.split!r}: a run trains on the train split and evaluates on the "
                f"test split (pick scenes with env.scene_seeds or env.train_seed_start)"
            )
        if self.gate.seed not in (0, self.run.seed):
            raise ValueError(
                f"gate.seed={self.gate.seed}: in a run the simulated human is seeded by run.seed "
                f"({self.run.seed}); set --run.seed instead"
            )
        object.__setattr__(self, "gate", dataclasses.replace(self.gate, seed=self.run.seed))
        if not self.needs_human and self.gate.kind != "none":
            raise ValueError(
                f"method {self.method!r} learns without a human: gate.kind must be 'none', got {self.gate.kind!r}"
            )
        if self.needs_human and self.gate.kind == "none":
            raise ValueError(f"method {self.method!r} needs a human gate: gate.kind 'none' leaves it no demonstrations")

    @property
    def needs_human(self) -> bool:
        return METHODS[self.method][1]

    @property
    def learner(self) -> Any:
        """The settings of the method's learner (``self.haco`` or ``self.sac``)."""
        return getattr(self, METHODS[self.method][0])

    @classmethod
    def for_method(cls, method: str, **sections) -> "ExperimentConfig":
        """The defaults of ``method`` (its gate kind, ``run.name`` = the method) with ``sections``."""
        _, GateConfig = _lazy_env_gate()
        if method not in METHODS:
            raise ValueError(f"method={method!r} is invalid: expected one of {tuple(METHODS)}")
        sections.setdefault("gate", GateConfig(kind="simulated" if METHODS[method][1] else "none"))
        sections.setdefault("run", RunConfig(name=method))
        return cls(method=method, **sections)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ExperimentConfig":
        """The config of a ``config.json``; also reads the layout of earlier SAC-RS runs
        (``report_at`` at the top level, no ``gate`` section). ``"overrides"`` (the record of
        settings changed on resume) is skipped: the sections hold the values in effect."""
        EnvConfig, GateConfig = _lazy_env_gate()
        data = dict(data)
        data.pop("overrides", None)  # settings changed on resume (haco_jax.resume), already applied
        method = data.pop("method", "haco")
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r} (expected one of {tuple(METHODS)})")
        if "report_at" in data:  # earlier SAC-RS runs
            data["run"] = {**data.get("run", {}), "report_at": data.pop("report_at")}
        if "gate" not in data and not METHODS[method][1]:
            data["gate"] = {"kind": "none"}
        sections = {"haco": HACOConfig, "sac": SACConfig, "env": EnvConfig, "gate": GateConfig, "run": RunConfig}
        unknown = set(data) - set(sections)
        if unknown:
            raise ValueError(f"unknown config sections {sorted(unknown)}")
        kwargs = {}
        for key, section in sections.items():
            values = dict(data.get(key, {}))
            names = {f.name for f in dataclasses.fields(section)}
            bad = set(values) - names
            if bad:
                raise ValueError(f"unknown {key} config fields {sorted(bad)}")
            for f in dataclasses.fields(section):  # JSON gives lists where tuples are declared
                if isinstance(values.get(f.name), list):
                    values[f.name] = tuple(values[f.name])
            kwargs[key] = section(**values)
        return cls(method=method, **kwargs)


def __getattr__(name):  # re-export EnvConfig / GateConfig without importing them eagerly
    if name in ("EnvConfig", "GateConfig"):
        return dict(zip(("EnvConfig", "GateConfig"), _lazy_env_gate()))[name]
    raise AttributeError(name)
