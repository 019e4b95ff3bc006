"""The trainer's run counters, live carry and resume state.

:class:`Counters` holds the cumulative and current-episode counts of a run (the source of every
``metrics.csv`` row and of ``summary.json``). :class:`Carry` is the loop's live carry, the one
object the trainer's steps change besides the train state, the buffer and the update schedule.
:class:`LoopState` (JSON-able) is everything besides the train state and the replay buffer that
a checkpoint must hold to continue a run exactly: the carry (counters, the policy's key, the
last update metrics, wall-clock, the snapshot of the current episode's start: its scene seed,
first buffer row, counters and the gate's ``state_dict``), the update schedule's carry
(:meth:`~haco_jax.training.schedule.UpdateScheduler.state_dict`), the evaluation history
(:meth:`~haco_jax.training.eval_log.EvalLog.state_dict`) and the ``metrics.csv`` row count.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Optional

import jax
import numpy as np

from haco_jax.evaluation.rollout import episode_collisions

METRIC_COLUMNS = (
    "episode",
    "env_steps",
    "length",
    "return",
    "env_cost",
    "arrived",
    "crashed",
    "collisions",
    "out_of_road",
    "route_completion",
    "takeover_steps",
    "takeover_starts",
    "takeover_rate",
    "intervention_cost",
    "total_takeover_rate",
    "total_takeover_steps",
    "total_intervention_cost",
    "total_safety_violations",
    "successes",
    "updates",
    "wall_s",
    "updates_per_s",
)


def episode_seed(run_seed: int, episode: int) -> int:
    """The env reset seed of training episode ``episode`` (independent of everything else)."""
    return int(np.random.default_rng([run_seed, episode, 7]).integers(0, 2**31 - 1))


@dataclasses.dataclass
class Counters:
    """Cumulative and current-episode (``ep_*``) counters of a run."""

    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    takeover_steps: int = 0
    takeover_starts: int = 0
    intervention_cost: float = 0.0
    safety_violations: float = 0.0
    successes: int = 0
    ep_steps: int = 0
    ep_return: float = 0.0
    ep_env_cost: float = 0.0
    ep_takeover_steps: int = 0
    ep_takeover_starts: int = 0
    ep_intervention_cost: float = 0.0

    def record_step(self, decision, reward: float, env_cost: float) -> None:
        self.env_steps += 1
        self.ep_steps += 1
        self.ep_return += float(reward)
        self.ep_env_cost += float(env_cost)
        self.safety_violations += float(env_cost)
        self.intervention_cost += decision.cost
        self.ep_intervention_cost += decision.cost
        if decision.takeover:
            self.takeover_steps += 1
            self.ep_takeover_steps += 1
        if decision.takeover_start:
            self.takeover_starts += 1
            self.ep_takeover_starts += 1

    def start_episode(self) -> None:
        self.ep_steps = 0
        self.ep_return = self.ep_env_cost = self.ep_intervention_cost = 0.0
        self.ep_takeover_steps = self.ep_takeover_starts = 0

    def end_episode(self, info: dict, wall_s: float) -> dict:
        """Count the episode that ``info`` (its last step's) ends; returns its metrics row."""
        arrived = bool(info.get("arrived", False))
        collisions = episode_collisions(info, int(bool(info.get("crashed", False))))
        self.successes += int(arrived)
        self.episodes += 1
        return {
            "episode": self.episodes,
            "env_steps": self.env_steps,
            "length": self.ep_steps,
            "return": self.ep_return,
            "env_cost": self.ep_env_cost,
            "arrived": int(arrived),
            "crashed": int(collisions > 0),
            "collisions": collisions,
            "out_of_road": int(bool(info.get("out_of_road", False))),
            "route_completion": float(info.get("route_completion", 0.0)),
            "takeover_steps": self.ep_takeover_steps,
            "takeover_starts": self.ep_takeover_starts,
            "takeover_rate": self.ep_takeover_steps / max(self.ep_steps, 1),
            "intervention_cost": self.ep_intervention_cost,
            "total_takeover_rate": self.takeover_rate,
            "total_takeover_steps": self.takeover_steps,
            "total_intervention_cost": self.intervention_cost,
            "total_safety_violations": self.safety_violations,
            "successes": self.successes,
            "updates": self.updates,
            "wall_s": wall_s,
            "updates_per_s": self.updates / max(wall_s, 1e-9),
        }

    @property
    def takeover_rate(self) -> float:
        return self.takeover_steps / max(self.env_steps, 1)

    def episode_part(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if k.startswith("ep_")}


def run_summary(
    c: Counters,
    method: str,
    final_eval: Optional[dict],
    reports: dict,
    wall_s: float,
    interrupted: bool,
    frame_stats: Optional[dict] = None,
) -> dict:
    """The ``summary.json`` of a run (one schema for every learner): totals, the final test
    metrics (:data:`~haco_jax.evaluation.rollout.TEST_KEYS`), the ``report_at`` reports, wall-clock."""
    from haco_jax.evaluation.rollout import TEST_KEYS

    final = final_eval or {}
    return {
        "run_dir": ".",
        "method": method,
        "interrupted": interrupted,
        "env_steps": c.env_steps,
        "episodes": c.episodes,
        "updates": c.updates,
        "takeover_steps": c.takeover_steps,
        "takeover_rate": c.takeover_rate,
        "total_intervention_cost": c.intervention_cost,
        "total_safety_violations": c.safety_violations,
        "train_successes": c.successes,
        "test": {k: final[k] for k in TEST_KEYS if k in final},
        "reports": reports,
        "wall_s": wall_s,
        "updates_per_s": c.updates / max(wall_s, 1e-9),
        **({"realtime": frame_stats} if frame_stats else {}),
    }


@dataclasses.dataclass
class EpisodeStart:
    """Where the current training episode began: enough to replay it on resume."""

    seed: int
    start_row: int  # the buffer's ``total_added`` at the episode's first step
    counters: dict  # Counters at the episode start
    gate: Optional[dict]  # the gate's state_dict at the episode start (None: not replayable)


@dataclasses.dataclass
class Carry:
    """The loop's live carry (:attr:`haco_jax.loop.Trainer.carry`): one object, so that a
    checkpoint takes it whole (:meth:`state_dict`) and a resume puts it back in one assignment
    (:meth:`from_loop_state`)."""

    counters: Counters
    act_key: Any  # the policy's sampling key
    obs: Any = None  # the current observation (None before the first episode; not checkpointed)
    episode: Optional[EpisodeStart] = None  # where the current training episode began
    last_update_metrics: dict = dataclasses.field(default_factory=dict)
    wall_offset: float = 0.0  # wall-clock seconds of the run's earlier sessions
    wall_start: float = dataclasses.field(default_factory=time.perf_counter)  # this session's start

    @classmethod
    def fresh(cls, run_seed: int) -> "Carry":
        """The carry of a new run seeded ``run_seed``."""
        return cls(Counters(), jax.random.PRNGKey(run_seed + 1))

    def wall_seconds(self) -> float:
        """Wall-clock seconds of the run, over all its sessions."""
        return self.wall_offset + time.perf_counter() - self.wall_start

    def state_dict(self) -> dict:
        """The carry's :class:`LoopState` fields (the current observation is not one)."""
        return {
            "counters": dataclasses.asdict(self.counters),
            "episode": dataclasses.asdict(self.episode) if self.episode else {},
            "act_key": np.asarray(self.act_key).tolist(),
            "last_update_metrics": self.last_update_metrics,
            "wall_s": self.wall_seconds(),
        }

    @classmethod
    def from_loop_state(cls, saved: "LoopState") -> "Carry":
        """The carry a checkpoint's ``saved`` state holds (its clock restarts now, ``wall_s`` on)."""
        return cls(
            counters=Counters(**saved.counters),
            act_key=jax.numpy.asarray(np.asarray(saved.act_key, np.uint32)),
            episode=EpisodeStart(**saved.episode) if saved.episode else None,
            last_update_metrics=dict(saved.last_update_metrics),
            wall_offset=float(saved.wall_s),
        )


@dataclasses.dataclass
class LoopState:
    """The JSON-able part of a checkpoint (the train state and the buffer travel as arrays)."""

    counters: dict
    episode: dict  # EpisodeStart as a dict
    act_key: list
    sample_rng: dict  # numpy bit-generator state
    pending_updates: int
    metrics_rows: int
    last_update_metrics: dict
    eval_history: list
    reports: dict
    wall_s: float

    def to_dict(self) -> dict:
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict) -> "LoopState":
        names = {f.name for f in dataclasses.fields(cls)}
        missing = {f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING} - set(data)
        if missing:
            raise ValueError(f"checkpoint metadata lacks {sorted(missing)}")
        return cls(**{k: v for k, v in data.items() if k in names})


def _jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays turned into Python numbers/lists."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
