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

Resuming mid-episode (``state_dict`` / ``load_state_dict``): a gate whose class attribute
``replayable`` is True decides deterministically from its construction arguments, its
:meth:`HumanGate.state_dict` taken at an episode start (right after ``reset(env)``) and the inputs
(observations, agent actions, env). The loop saves ``gate.state_dict()`` (a small JSON-able dict)
at each episode start; to resume it builds a fresh gate from the same config and arguments,
resets the env with the episode's seed, calls ``gate.reset(env)`` (optional for the built-in
gates) and then ``gate.load_state_dict(state)`` -- in that order: ``load_state_dict`` overwrites
the counters ``reset`` advanced -- and replays the episode's stored agent actions. Per-episode
history that ``reset`` clears is not part of the state. Real-person gates (keyboard, joystick)
have ``replayable = False``: their state dict holds only the statistics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np

from haco_jax.human.costs import CostFn, get_cost_fn
from haco_jax.human.state import rng_state_from_json, rng_state_to_json  # re-exported (were defined here)

#: Version of the :meth:`HumanGate.state_dict` layout.
STATE_VERSION = 1
_HEADER_KEYS = ("gate", "version", "stats")
#: Cumulative statistics (not cleared by ``reset``) held in every state dict under ``"stats"``.
STAT_KEYS = ("total_steps", "total_takeover_steps", "total_takeover_starts", "total_cost", "episodes")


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

    State (:meth:`state_dict`): ``{"gate": class name, "version": STATE_VERSION, "stats":
    {the cumulative statistics STAT_KEYS}}`` plus the subclass's entries (:meth:`_state`).
    The per-episode statistics and the previous-takeover flag are cleared by ``reset`` and are
    not part of it.
    """

    #: True when decisions are a deterministic function of the construction arguments, the
    #: :meth:`state_dict` at an episode start and the inputs, so that the loop can resume
    #: mid-episode by ``load_state_dict`` + replaying the episode. False for real-person gates.
    replayable: bool = True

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
        takeover, human_action, info = self._decide(obs, a_n, env)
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
        return GateDecision(takeover=takeover, human_action=a_h, cost=cost, takeover_start=start, info=dict(info))

    def poll(self) -> None:
        """Process pending device events without deciding (call while ``paused``)."""

    def close(self) -> None:
        """Release devices / windows. Safe to call twice."""

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """The gate's state at an episode start, as a small JSON-serialisable dict.

        Holds what is not derived from the config / construction arguments and that decisions
        after the next step depend on: the cumulative statistics and the subclass's entries
        (RNG state, counters, flags). Meant to be taken right after :meth:`reset`; per-episode
        history that ``reset`` clears is not included (taken mid-episode it describes the gate as
        if that episode had just started).
        """
        stats = {k: getattr(self, k) for k in STAT_KEYS}
        stats = {k: float(v) if k == "total_cost" else int(v) for k, v in stats.items()}
        state = {"gate": type(self).__name__, "version": STATE_VERSION, "stats": stats}
        extra = self._state()
        clash = set(extra) & set(_HEADER_KEYS)
        if clash:  # pragma: no cover - programming error in a subclass
            raise RuntimeError(f"{type(self).__name__}._state() uses reserved keys {sorted(clash)}")
        state.update(extra)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output into a gate built from the same config.

        Afterwards the gate is as the saved one was right after its ``reset(env)``: the
        per-episode state is cleared (statistics, previous-takeover flag, the subclass's
        episode state). Call it *after* ``reset(env)`` if you call that (``reset`` would advance
        ``episodes`` again). Raises ValueError for another gate class, another layout version or
        missing / unknown keys.
        """
        name = type(self).__name__
        if state.get("gate") != name:
            raise ValueError(f"state of gate {state.get('gate')!r} cannot be loaded into {name}")
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"{name}: state version {state.get('version')!r}, expected {STATE_VERSION}")
        extra = {k: v for k, v in state.items() if k not in _HEADER_KEYS}
        expected = set(self._state())
        if set(extra) != expected or set(state.get("stats", {})) != set(STAT_KEYS):
            missing = sorted((expected - set(extra)) | (set(STAT_KEYS) - set(state.get("stats", {}))))
            unknown = sorted((set(extra) - expected) | (set(state.get("stats", {})) - set(STAT_KEYS)))
            raise ValueError(f"{name}: state keys differ: missing {missing}, unknown {unknown}")
        for k in STAT_KEYS:
            v = state["stats"][k]
            setattr(self, k, float(v) if k == "total_cost" else int(v))
        self._prev_takeover = False
        self._reset_episode_stats()
        self._clear_episode_state()
        self._load_state(extra)

    def _state(self) -> dict:
        """Subclass hook: the subclass's JSON-able entries of :meth:`state_dict`."""
        return {}

    def _load_state(self, state: dict) -> None:
        """Subclass hook: restore :meth:`_state`'s entries (keys already validated)."""

    def _clear_episode_state(self) -> None:
        """Subclass hook: clear per-episode state without an env (used by ``load_state_dict``)."""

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
        """Return ``(takeover, human_action, info)`` (``info``: a dict of diagnostics, may be empty)."""
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "STATE_VERSION",
    "STAT_KEYS",
    "GateDecision",
    "HumanGate",
    "as_action",
    "rng_state_from_json",
    "rng_state_to_json",
]
