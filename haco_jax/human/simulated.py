"""`SimulatedHuman`: a rule-based expert driver plus a human-like intervention policy.

Per step (``a_n`` = agent action, ``a_e`` = expert action, both (2,) ``[accel, steer]``):

* deviation ``d = sqrt((accel_weight*(a_n[0]-a_e[0]))^2 + (steer_weight*(a_n[1]-a_e[1]))^2)``.
* **Not in control, no decision pending** -- a takeover is *triggered* by
    - danger: ``forecast_unsafe(env, a_n, forecast_horizon_steps)`` says holding ``a_n`` leads to a
      collision / road departure **and** holding the expert's ``a_e`` does not (never missed). The
      forecast holds an action constant, which is pessimistic on curves and during lane changes;
      when the expert's own action is forecast unsafe too, the danger is not the agent's doing
      and only the deviation rule applies. Or
    - deviation: ``d > deviation_threshold`` for ``deviation_patience_steps`` consecutive steps;
      each step such a need exists it is missed (not noticed) with ``miss_probability``; a missed
      need is re-examined next step.
* **Reaction delay** (documented choice): a trigger at step t is acted on at step
  ``t + reaction_delay_steps``. The decision is *committed*: the takeover happens even if the
  agent corrected itself meanwhile -- the temporal mismatch that the paper's cosine cost mitigates.
  Exception, a reflex: *imminent* danger (the agent's action is forecast dangerous, in the sense
  above, within ``urgent_horizon_steps``) is acted on at once, also while a decision is pending.
  Without it a 0.2 s delay lets a random agent swerve into an adjacent car right after a release.
* **In control** -- the takeover lasts at least ``min_takeover_steps`` steps; the human releases on
  the first step on which the takeover has lasted that long *and* the agent's proposals have
  agreed (``d <= release_threshold`` and not forecast dangerous) for ``release_agreement_steps`` consecutive
  steps. The release step itself is driven by the agent.
* Human action ``a_h = clip(a_e + N(0, action_noise_std^2), -1, 1)`` on every step (also returned
  when not in control, as the human's suggestion).

All randomness comes from one ``np.random.default_rng(seed)``: the same seed and the same inputs
give the same decisions. ``reset`` clears the takeover state (a new episode starts with the agent in
control) but continues the random stream.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Tuple

import numpy as np

from haco_jax.config.gate import GateConfig
from haco_jax.human.gate import HumanGate, as_action
from haco_jax.human.state import rng_state_from_json, rng_state_to_json

ForecastFn = Callable[..., Tuple[bool, str]]


def weighted_deviation(agent_action, expert_action, steer_weight: float = 2.0, accel_weight: float = 0.5) -> float:
    """Weighted Euclidean distance between two (2,) actions ``[accel, steer]``."""
    a = np.asarray(agent_action, np.float64)
    e = np.asarray(expert_action, np.float64)
    da, ds = accel_weight * (a[0] - e[0]), steer_weight * (a[1] - e[1])
    return float(np.sqrt(da * da + ds * ds))


class SimulatedHuman(HumanGate):
    """Expert driver + intervention policy (see the module docstring for the rules).

    Args:
        config: a :class:`GateConfig` (its style presets are resolved here). Default ``GateConfig()``.
        expert: object with ``reset(env)`` and ``act(env) -> (2,) array``; default
            ``ExpertDriver(perception_m=config.expert_perception_m)`` (:mod:`haco_jax.human.expert`).
        forecast_fn: ``(env, action, horizon_steps) -> (unsafe, reason)``; default
            ``haco_jax.envs.forecast.forecast_unsafe``.
        seed: overrides ``config.seed``.
        cost_fn: the intervention cost (``HACOConfig.cost_fn``): a name or a callable.

    This class is the ``judge="proposal"`` human (the first simulated human, kept for
    comparison); :class:`haco_jax.human.behaviour.BehaviourHuman` (the default) reuses its
    machinery with rules that watch the car.

    ``info`` of each decision: ``expert_action`` (2,), ``deviation`` (float), ``reason`` (why a
    takeover was triggered / is held / was released, '' otherwise), ``pending`` (steps until a
    committed takeover begins, or -1).

    State (:meth:`state_dict`), besides the base statistics: ``seed`` (int), ``rng`` (the
    generator's bit-generator state, :func:`~haco_jax.human.state.rng_state_to_json`),
    ``forecast_calls`` (int) and ``trigger_counts`` (dict reason -> int). Not included, because
    ``reset(env)`` clears or rebuilds it: the takeover machinery (in control, hold / agreement /
    deviation counts, a pending decision) and the expert (the default ``ExpertDriver`` rebuilds
    its controller from the env at ``reset(env)``, or lazily at its first ``act`` on a new env).
    """

    JUDGE = "proposal"

    def __init__(
        self,
        config: Optional[GateConfig] = None,
        *,
        expert=None,
        forecast_fn: Optional[ForecastFn] = None,
        seed: Optional[int] = None,
        cost_fn="cosine",
    ) -> None:
        cfg = dataclasses.replace(config if config is not None else GateConfig(), judge=self.JUDGE).resolved()
        super().__init__(cost_fn)
        self.config = cfg
        self.seed = cfg.seed if seed is None else int(seed)
        self.rng = np.random.default_rng(self.seed)
        if expert is None:
            from haco_jax.human.expert import ExpertDriver  # lazy: optional at import time

            expert = ExpertDriver(perception_m=cfg.expert_perception_m)
        self.expert = expert
        if forecast_fn is None:
            from haco_jax.envs.forecast import forecast_unsafe

            forecast_fn = forecast_unsafe
        self.forecast_fn = forecast_fn
        self.forecast_calls = 0
        self.trigger_counts = {"danger": 0, "deviation": 0, "missed": 0}
        self._clear_state()

    # ------------------------------------------------------------------ internals
    def _clear_state(self) -> None:
        self.in_control = False
        self._held = 0  # takeover steps so far (including the current one)
        self._agree = 0  # consecutive agreeing agent proposals while in control
        self._dev_count = 0  # consecutive over-threshold deviations while not in control
        self._pending: Optional[int] = None  # steps until a committed takeover begins
        self._pending_reason = ""

    def _reset(self, env) -> None:
        self.expert.reset(env)
        self._clear_state()

    # ------------------------------------------------------------------ state
    def _clear_episode_state(self) -> None:
        self._clear_state()

    def _state(self) -> dict:
        return {
            "seed": int(self.seed),
            "rng": rng_state_to_json(self.rng),
            "forecast_calls": int(self.forecast_calls),
            "trigger_counts": {str(k): int(v) for k, v in self.trigger_counts.items()},
        }

    def _load_state(self, state: dict) -> None:
        counts = state["trigger_counts"]
        if set(counts) != set(self.trigger_counts):
            raise ValueError(
                f"{type(self).__name__}: trigger_counts keys {sorted(counts)}, expected {sorted(self.trigger_counts)}"
            )
        self.seed = int(state["seed"])
        rng_state_from_json(self.rng, state["rng"])
        self.forecast_calls = int(state["forecast_calls"])
        self.trigger_counts = {k: int(counts[k]) for k in self.trigger_counts}

    def _unsafe(self, env, action, horizon: Optional[int] = None) -> Tuple[bool, str]:
        self.forecast_calls += 1
        h = self.config.forecast_horizon_steps if horizon is None else horizon
        unsafe, reason = self.forecast_fn(env, action, h)
        return bool(unsafe), str(reason)

    def agent_dangerous(self, env, agent_action, expert_action, horizon: Optional[int] = None) -> Tuple[bool, str]:
        """Holding the agent's action is forecast unsafe while holding the expert's is not.

        ``horizon`` defaults to ``forecast_horizon_steps``.
        """
        unsafe, why = self._unsafe(env, agent_action, horizon)
        if not unsafe:
            return False, ""
        if self._unsafe(env, expert_action, horizon)[0]:
            return False, ""
        return True, why

    def _urgent(self, env, a_n, a_e) -> bool:
        h = self.config.urgent_horizon_steps
        return h > 0 and self.agent_dangerous(env, a_n, a_e, h)[0]

    def deviation(self, agent_action, expert_action) -> float:
        return weighted_deviation(agent_action, expert_action, self.config.steer_weight, self.config.accel_weight)

    def _trigger(self, env, a_n, a_e, dev) -> Tuple[bool, str, bool]:
        """Return ``(triggered, reason, urgent)``."""
        cfg = self.config
        unsafe, why = self.agent_dangerous(env, a_n, a_e)
        if unsafe:
            self.trigger_counts["danger"] += 1
            return True, f"danger:{why}" if why else "danger", self._urgent(env, a_n, a_e)
        self._dev_count = self._dev_count + 1 if dev > cfg.deviation_threshold else 0
        if self._dev_count >= cfg.deviation_patience_steps:
            if self.rng.random() < cfg.miss_probability:
                self.trigger_counts["missed"] += 1
                return False, "missed", False
            self.trigger_counts["deviation"] += 1
            return True, "deviation", False
        return False, "", False

    # ------------------------------------------------------------------ decision
    def _expert_and_human_action(self, env) -> Tuple[np.ndarray, np.ndarray]:
        """The expert's action ``a_e`` and the human's ``a_h = clip(a_e + noise)``, both (2,)."""
        a_e = as_action(self.expert.act(env))
        std = self.config.action_noise_std
        if std > 0:
            return a_e, np.clip(a_e + self.rng.normal(0.0, std, size=2), -1.0, 1.0)
        return a_e, a_e.copy()

    def _decide(self, obs, agent_action, env):
        cfg = self.config
        a_n = agent_action
        a_e, a_h = self._expert_and_human_action(env)
        dev = self.deviation(a_n, a_e)
        info = {"expert_action": a_e, "deviation": dev, "reason": "", "pending": -1}

        if self.in_control:
            self._held += 1
            agree = dev <= cfg.release_threshold and not self.agent_dangerous(env, a_n, a_e)[0]
            self._agree = self._agree + 1 if agree else 0
            # _held - 1 = steps already held before this one
            if self._held - 1 >= cfg.min_takeover_steps and self._agree >= cfg.release_agreement_steps:
                self._clear_state()
                info["reason"] = "release"
                return False, a_h, info
            info["reason"] = "hold"
            return True, a_h, info

        return self._react(env, a_n, a_e, info, lambda: self._trigger(env, a_n, a_e, dev)), a_h, info

    def _reaction_delay(self) -> int:
        """Steps between a (non-reflex) trigger and the takeover."""
        return self.config.reaction_delay_steps

    def _react(self, env, judged_action, a_e, info: dict, trigger) -> bool:
        """Advance the committed-decision machinery while the agent drives.

        ``trigger() -> (triggered, reason, urgent)`` is asked when no decision is pending;
        ``judged_action`` is the action whose imminent danger cuts a pending delay short.
        Returns True when the takeover begins on this step (``info`` gets the reason).
        """
        if self._pending is None:
            trig, reason, urgent = trigger()
            info["reason"] = reason
            if trig:
                self._pending = 0 if urgent else self._reaction_delay()
                self._pending_reason = reason + (":urgent" if urgent else "")
        else:
            self._pending -= 1
            info["reason"] = "reacting:" + self._pending_reason
            if self._pending > 0 and self._urgent(env, judged_action, a_e):
                self._pending = 0
                self._pending_reason += ":urgent"

        if self._pending is not None and self._pending <= 0:
            info["reason"] = "start:" + self._pending_reason
            self._clear_state()
            self.in_control = True
            self._held = 1
            return True
        info["pending"] = -1 if self._pending is None else int(self._pending)
        return False


__all__ = ["SimulatedHuman", "weighted_deviation"]
