"""Gates without a person: :class:`ScriptedGate` (a fixed takeover schedule, for tests of the
loop) and :class:`NullGate` (no human at all, ``GateConfig.kind == "none"``).

Both are re-exported by :mod:`haco_jax.human.gate` and :mod:`haco_jax.human`.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Union

import numpy as np

from haco_jax.human.costs import CostFn
from haco_jax.human.gate import HumanGate

__all__ = ["NullGate", "ScriptedGate"]


class ScriptedGate(HumanGate):
    """A gate with a fixed takeover schedule, for tests of the loop.

    Args:
        schedule: either a callable ``t -> bool`` or an iterable of step indices that are takeover
            steps. ``t`` is the gate's step index: global (number of ``step`` calls since
            construction, not reset by ``reset``) unless ``per_episode=True`` (steps since the
            last ``reset``).
        human_action: the human's action: a constant array-like (2,), or a callable
            ``(obs, agent_action, t) -> array (2,)``. Default: zeros (note: the cosine cost of a
            zero action is 0).
        cost_fn: as in :class:`HumanGate`.
        per_episode: see ``schedule``.

    State (:meth:`state_dict`): the base statistics and ``t_global`` (the global step index).
    ``schedule`` and ``human_action`` are construction arguments (not saved): the gate is
    replayable as long as they are deterministic functions of their arguments.
    """

    def __init__(
        self,
        schedule: Union[Callable[[int], bool], Iterable[int]],
        human_action: Union[None, Callable[..., Any], Any] = None,
        cost_fn: Union[str, CostFn] = "cosine",
        per_episode: bool = False,
    ) -> None:
        super().__init__(cost_fn)
        if callable(schedule):
            self._schedule = schedule
        else:
            steps = frozenset(int(s) for s in schedule)
            self._schedule = steps.__contains__
        if human_action is None:
            human_action = np.zeros(2, np.float32)
        self._human_action = human_action
        self.per_episode = per_episode
        self._t_global = 0
        self._t_episode = 0

    def _reset(self, env) -> None:
        self._t_episode = 0

    def _clear_episode_state(self) -> None:
        self._t_episode = 0

    def _state(self) -> dict:
        return {"t_global": int(self._t_global)}

    def _load_state(self, state: dict) -> None:
        self._t_global = int(state["t_global"])

    def _decide(self, obs, agent_action, env):
        t = self._t_episode if self.per_episode else self._t_global
        self._t_global += 1
        self._t_episode += 1
        if callable(self._human_action):
            a_h = self._human_action(obs, agent_action, t)
        else:
            a_h = self._human_action
        return bool(self._schedule(t)), a_h, {"t": t}


class NullGate(HumanGate):
    """No human: the agent drives alone (``GateConfig.kind == "none"``).

    Every step: ``takeover=False``, ``human_action=zeros(2, float32)``, ``cost=0.0``,
    ``takeover_start=False``, empty ``info``. Replayable; its state is the base statistics only.

    Args:
        config: kept as ``self.config`` (may be None).
        cost_fn, seed: accepted for ``make_gate``'s uniform call and ignored (never charged).
    """

    def __init__(self, config=None, *, cost_fn=None, seed=None) -> None:
        super().__init__("cosine")
        self.config = config

    def _decide(self, obs, agent_action, env):
        return False, np.zeros(2, np.float32), {}
