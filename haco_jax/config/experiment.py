"""The whole run's config: the loop's :class:`RunConfig`, the one :data:`METHODS` table and
:class:`ExperimentConfig` (a section per learner plus ``env``, ``gate`` and ``run``).

:data:`METHODS` is the one list of methods: each row names the method's section, its config
class and defaults, whether a human gate drives it and its line in ``haco train --help``. The
sections of :class:`ExperimentConfig`, the ``--<section>.<field>`` flags
(:mod:`haco_jax.config.flags`) and ``--method``'s choices and help derive from it;
:mod:`haco_jax.learners.registry` pairs each row with its learner.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

from haco_jax.config.env import EnvConfig
from haco_jax.config.gate import GateConfig
from haco_jax.config.haco import HACOConfig
from haco_jax.config.imitation import BCConfig, GAILConfig, ILConfig
from haco_jax.config.on_policy import CPOConfig, PPOConfig
from haco_jax.config.pvp import PVPConfig
from haco_jax.config.sac import CQLConfig, SACConfig, SACLagConfig
from haco_jax.config.validation import check_range as _check_range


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
        tb_update_every: updates between per-update diagnostics in TensorBoard (``update/*``: Q
            values, Q_int and its TD target, alpha, the batch's takeover fraction, gradient norms;
            ``update_int_q/*``: Q_int vs its Monte-Carlo target on the episodes since the last
            write); 0 = off. Metrics leave the device only at this rate.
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
    tb_update_every: int = 1_000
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
        _check_range(self, "tb_update_every", 0, 1 << 40)
        _check_range(self, "policy_hz", 0.1, 1000.0)
        object.__setattr__(self, "report_at", tuple(sorted(int(s) for s in self.report_at)))
        if any(s < 1 for s in self.report_at):
            raise ValueError(f"RunConfig.report_at={self.report_at!r} is invalid: expected positive env steps")


@dataclasses.dataclass(frozen=True)
class Method:
    """One row of :data:`METHODS`.

    Attributes:
        section: the :class:`ExperimentConfig` field holding its settings (its flags' prefix).
        config: the section's config class.
        needs_human: a human gate drives its data (else the agent drives alone, gate ``none``).
        family: its group in ``--method``'s help: ``"human"`` (the simulated human drives with it),
            ``"alone"`` (no human) or ``"offline"`` (on demonstrations, no env step).
        help: its words in ``--method``'s help (empty: another row's words name it).
        defaults: the section's defaults where they differ from the class's (a factory).
    """

    section: str
    config: type
    needs_human: bool
    family: str
    help: str = ""
    defaults: Optional[Callable[[], Any]] = None

    def default(self) -> Any:
        return self.defaults() if self.defaults is not None else self.config()


def _hg_dagger_config() -> ILConfig:
    return ILConfig(takeover_fraction=1.0, takeover_only=True)


def _iwr_config() -> ILConfig:
    return ILConfig(takeover_fraction=0.5, takeover_only=False)


def _ppo_lag_config() -> PPOConfig:
    return PPOConfig(lagrangian=True, cost_penalty=0.0)


#: The methods, in ``--method``'s order: the one list (see the module docstring).
METHODS: dict[str, Method] = {
    "haco": Method("haco", HACOConfig, True, "human", "haco (default)"),
    "sac-rs": Method("sac", SACConfig, False, "alone", "sac-rs"),
    "hg-dagger": Method("hg_dagger", ILConfig, True, "human", "hg-dagger, iwr (imitation of the takeovers)",
                        _hg_dagger_config),
    "iwr": Method("iwr", ILConfig, True, "human", "", _iwr_config),
    "ppo-rs": Method("ppo_rs", PPOConfig, False, "alone", "ppo-rs (reward shaping)"),
    "ppo-lag": Method("ppo_lag", PPOConfig, False, "alone", "sac-lag, ppo-lag (Lagrangian)", _ppo_lag_config),
    "cpo": Method("cpo", CPOConfig, False, "alone", "cpo (Constrained Policy Optimization)"),
    "sac-lag": Method("sac_lag", SACLagConfig, False, "alone", ""),
    "cql": Method("cql", CQLConfig, False, "offline", "cql (--cql.demos required)"),
    "gail": Method("gail", GAILConfig, False, "alone", "gail (--gail.demos required)"),
    "pvp": Method("pvp", PVPConfig, True, "human", "pvp (proxy value propagation, TD3)"),
    "bc": Method("bc", BCConfig, False, "offline", "bc (--bc.demos required)"),
}  # fmt: skip
#: The sections that every method has, after the learners' (``--env.*``, ``--gate.*``, ``--run.*``).
COMMON_SECTIONS = {"env": EnvConfig, "gate": GateConfig, "run": RunConfig}


def _section_default(method: str):
    return dataclasses.field(default_factory=METHODS[method].default)


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """Everything one run needs: the method and its learner settings, environment, human gate
    and loop settings.

    ``method`` picks the learner (:data:`METHODS`; :mod:`haco_jax.learners`) and so the section
    its settings come from (the row's ``section``, one field here each: an assert below ties the
    fields to the table); the other learner sections are recorded but unused. A run seeds its
    simulated human with ``run.seed`` (``gate.seed`` holds it; another non-zero ``gate.seed`` is
    refused) and trains on the train split (``env.split`` must be ``"train"``; the trainer
    evaluates on the test split). Methods without a human (``needs_human`` false in their row) need
    ``gate.kind="none"`` (the agent drives alone); :meth:`for_method` sets it.
    """

    haco: HACOConfig = _section_default("haco")
    env: Optional[EnvConfig] = None  # EnvConfig() (filled in __post_init__)
    gate: Optional[GateConfig] = None  # the method's gate kind (filled in __post_init__)
    run: RunConfig = dataclasses.field(default_factory=RunConfig)
    method: str = "haco"
    sac: SACConfig = _section_default("sac-rs")
    hg_dagger: ILConfig = _section_default("hg-dagger")
    iwr: ILConfig = _section_default("iwr")
    ppo_rs: PPOConfig = _section_default("ppo-rs")
    ppo_lag: PPOConfig = _section_default("ppo-lag")
    cpo: CPOConfig = _section_default("cpo")
    sac_lag: SACLagConfig = _section_default("sac-lag")
    cql: CQLConfig = _section_default("cql")
    gail: GAILConfig = _section_default("gail")  # GAIL, SAC generator (--gail.demos)
    pvp: PVPConfig = _section_default("pvp")  # PVP (Peng et al. 2023), TD3
    bc: BCConfig = _section_default("bc")  # BC, offline on demos (--bc.demos)

    def __post_init__(self) -> None:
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
        return METHODS[self.method].needs_human

    @property
    def learner(self) -> Any:
        """The settings of the method's learner (its section in :data:`METHODS`, e.g. ``self.haco``)."""
        return getattr(self, METHODS[self.method].section)

    @classmethod
    def for_method(cls, method: str, **sections) -> "ExperimentConfig":
        """The defaults of ``method`` (its gate kind, ``run.name`` = the method) with ``sections``."""
        if method not in METHODS:
            raise ValueError(f"method={method!r} is invalid: expected one of {tuple(METHODS)}")
        sections.setdefault("gate", GateConfig(kind="simulated" if METHODS[method].needs_human else "none"))
        sections.setdefault("run", RunConfig(name=method))
        return cls(method=method, **sections)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def section_classes() -> dict:
        """``{section: config class}`` of every section (the ``--<section>.<field>`` flags): the
        learners' in :data:`METHODS` order, then :data:`COMMON_SECTIONS`."""
        return {**{m.section: m.config for m in METHODS.values()}, **COMMON_SECTIONS}

    @classmethod
    def from_dict(cls, data: dict) -> "ExperimentConfig":
        """The config of a ``config.json``; also reads the layout of earlier SAC-RS runs
        (``report_at`` at the top level, no ``gate`` section). ``"overrides"`` (the record of
        settings changed on resume) is skipped: the sections hold the values in effect."""
        data = dict(data)
        data.pop("overrides", None)  # settings changed on resume (haco_jax.training.resume), already applied
        method = data.pop("method", "haco")
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r} (expected one of {tuple(METHODS)})")
        if "report_at" in data:  # earlier SAC-RS runs
            data["run"] = {**data.get("run", {}), "report_at": data.pop("report_at")}
        if "gate" not in data and not METHODS[method].needs_human:
            data["gate"] = {"kind": "none"}
        sections = cls.section_classes()
        # the section's own defaults where a field is missing (hg_dagger and iwr differ)
        defaults = {m.section: m.defaults for m in METHODS.values() if m.defaults is not None}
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
            if hasattr(section, "from_dict") and key in ("env", "gate"):  # fills the versioned fields
                kwargs[key] = section.from_dict(values)
            else:
                kwargs[key] = dataclasses.replace(defaults[key](), **values) if key in defaults else section(**values)
        return cls(method=method, **kwargs)


def resolve_matmul_dtypes(config: ExperimentConfig) -> ExperimentConfig:
    """``config`` with each learner section's ``matmul_dtype="auto"`` resolved (what building it
    outside :func:`~haco_jax.config.common.deferred_matmul_dtype` gives; imports JAX when
    one is ``"auto"``)."""
    changes = {
        f.name: dataclasses.replace(getattr(config, f.name))  # __post_init__ resolves it
        for f in dataclasses.fields(config)
        if getattr(getattr(config, f.name), "matmul_dtype", None) == "auto"
    }
    return dataclasses.replace(config, **changes) if changes else config


assert {m.section for m in METHODS.values()} | set(COMMON_SECTIONS) | {"method"} == {
    f.name for f in dataclasses.fields(ExperimentConfig)
}, "ExperimentConfig has one section field per METHODS row (and env, gate, run, method)"
