"""The human-gate protocol shared by every gate (simulated, keyboard, joystick, scripted).

Per environment step the loop calls ``decision = gate.step(obs, a_n, env)`` *before*
``env.step``, executes ``decision.human_action if decision.takeover else a_n`` and stores
``(takeover, human_action, cost)`` in the buffer.

The **first-step rule** (Algorithm 1, lines 11-14) lives here, once, for every gate::

    cost_t = cost_fn(a_n,t, a_h,t)  if I_t and not I_{t-1}  else 0

Episode boundaries (documented choice): the paper counts ``I(s_{t-1})`` *within* an episode, so
:meth:`HumanGate.reset` clears the "previous takeover" flag. A takeover that continues across an
episode end therefore starts again on the new episode's first step: that step is a takeover start
and is charged the cost. Subclasses implement :meth:`HumanGate._decide` (and optionally
``_reset`` / ``poll`` / ``close``).

Loop contract for real-person gates: when ``gate.paused`` is True the loop must not step the env;
it should call ``gate.poll()`` (which pumps device events, so the person can un-pause) at its
frame rate. When ``gate.quit_requested`` becomes True the loop saves a checkpoint and exits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Optional, Union

import numpy as np

from haco_jax.human.costs import CostFn, get_cost_fn


def as_action(a) -> np.ndarray:
    """Return ``a`` as a float32 array of shape (2,), clipped to [-1, 1]."""
    arr = np.asarray(a, dtype=np.float32).reshape(-1)
    if arr.shape != (2,):
        raise ValueError(f"expected an action of shape (2,), got {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"non-finite action {arr}")
    return np.clip(arr, -1.0, 1.0).astype(np.float32)


@dataclass(frozen=True, eq=False)
class GateDecision:
    """The gate's answer for one step.

    Attributes:
        takeover: ``I_t`` -- the human controls this step (execute ``human_action``).
        human_action: float32 (2,) ``[acceleration, steering]`` in [-1, 1]. It always holds the
            human's *current command*: for the simulated human the (noisy) expert action on every
            step; for keyboard/joystick the device's command, zeros when idle; for the scripted gate
            the scripted action. Only meaningful for learning when ``takeover`` is True.
        cost: intervention cost ``C_t``: ``cost_fn(a_n, a_h)`` at a takeover start, else 0.0.
        takeover_start: ``I_t and not I_{t-1}`` (within the episode).
        info: gate-specific diagnostics (e.g. trigger reason, deviation); may be empty.
    """

    takeover: bool
    human_action: np.ndarray
    cost: float
    takeover_start: bool
    info: dict = field(default_factory=dict)


class HumanGate:
    """Base class: bookkeeping, the first-step rule and running statistics.

    Args:
        cost_fn: ``"cosine"`` | ``"constant"`` or a callable ``(a_n, a_h) -> float``.

    Statistics (read by the HUD / loop): ``total_steps``, ``total_takeover_steps``,
    ``total_takeover_starts``, ``total_cost``, ``episode_steps``, ``episode_takeover_steps``,
    ``episode_cost``, ``episodes`` (number of ``reset`` calls), and the properties
    ``takeover_rate`` / ``episode_takeover_rate``.
    """

    def __init__(self, cost_fn: Union[str, CostFn] = "cosine") -> None:
        self.cost_fn: CostFn = get_cost_fn(cost_fn) if isinstance(cost_fn, str) else cost_fn
        self._prev_takeover = False
        self._paused = False
        self.quit_requested = False
        self.status_message = ""
        self.total_steps = 0
        self.total_takeover_steps = 0
        self.total_takeover_starts = 0
        self.total_cost = 0.0
        self.episodes = 0
        self._reset_episode_stats()

    # ------------------------------------------------------------------ protocol
    def reset(self, env=None) -> None:
        """Start of an episode: clears the previous-takeover flag (within-episode rule)."""
        self._prev_takeover = False
        self._reset_episode_stats()
        self.episodes += 1
        self._reset(env)

    def step(self, obs, agent_action, env=None) -> GateDecision:
        """Decide takeover for this step and price it with the first-step rule.

        Args:
            obs: the observation the agent acted on (any shape; gates may ignore it).
            agent_action: a_n, array-like (2,); clipped to [-1, 1] for the decision and the cost.
            env: the environment (the simulated human reads ground truth from it).
        """
        a_n = as_action(agent_action)
        out = self._decide(obs, a_n, env)
        if len(out) == 2:
            takeover, human_action = out
            info: dict = {}
        else:
            takeover, human_action, info = out
        takeover = bool(takeover)
        a_h = as_action(human_action)
        start = takeover and not self._prev_takeover
        cost = float(self.cost_fn(a_n, a_h)) if start else 0.0
        self._prev_takeover = takeover

        self.total_steps += 1
        self.episode_steps += 1
        if takeover:
            self.total_takeover_steps += 1
            self.episode_takeover_steps += 1
        if start:
            self.total_takeover_starts += 1
            self.episode_takeover_starts += 1
        self.total_cost += cost
        self.episode_cost += cost
        return GateDecision(takeover=takeover, human_action=a_h, cost=cost,
                            takeover_start=start, info=dict(info))

    def poll(self) -> None:
        """Process pending device events without deciding (call while ``paused``)."""

    def close(self) -> None:
        """Release devices / windows. Safe to call twice."""

    # ------------------------------------------------------------------ flags / stats
    @property
    def paused(self) -> bool:
        """True while the session is paused (user toggle or disconnected device)."""
        return self._paused

    @property
    def previous_takeover(self) -> bool:
        """``I_{t-1}`` within the current episode."""
        return self._prev_takeover

    @property
    def takeover_rate(self) -> float:
        return self.total_takeover_steps / max(self.total_steps, 1)

    @property
    def episode_takeover_rate(self) -> float:
        return self.episode_takeover_steps / max(self.episode_steps, 1)

    def _reset_episode_stats(self) -> None:
        self.episode_steps = 0
        self.episode_takeover_steps = 0
        self.episode_takeover_starts = 0
        self.episode_cost = 0.0

    # ------------------------------------------------------------------ subclass hooks
    def _reset(self, env) -> None:
        """Subclass hook for episode start."""

    def _decide(self, obs, agent_action: np.ndarray, env):
        """Return ``(takeover, human_action)`` or ``(takeover, human_action, info)``."""
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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

    def _decide(self, obs, agent_action, env):
        t = self._t_episode if self.per_episode else self._t_global
        self._t_global += 1
        self._t_episode += 1
        if callable(self._human_action):
            a_h = self._human_action(obs, agent_action, t)
        else:
            a_h = self._human_action
        return bool(self._schedule(t)), a_h, {"t": t}


__all__ = ["GateDecision", "HumanGate", "ScriptedGate", "as_action"]
