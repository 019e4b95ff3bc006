"""An episode's start and one env step through the gate, as functions of what they use (the
env, the gate, the current observation, the run's counters): the trainer's steps
(:meth:`~haco_jax.loop.Trainer.begin_episode`, :meth:`~haco_jax.loop.Trainer.env_step`) and the
resume's replay of a cut episode (:func:`haco_jax.training.resume.replay_episode`) take the same."""

from __future__ import annotations

from haco_jax.buffer import buffer_row


def reset(env, gate, seed: int):
    """Reset ``env`` on scene ``seed`` and ``gate`` on it; returns the first observation."""
    obs, _ = env.reset(seed=seed)
    gate.reset(env)
    return obs


def step(env, gate, obs, agent_action, counters) -> tuple:
    """The ``gate``'s decision on ``agent_action`` at ``obs``, the ``env`` step of the executed
    action and its count in ``counters``; returns ``(buffer row, next observation, terminated,
    truncated, info, decision)``."""
    decision = gate.step(obs, agent_action, env)
    executed = decision.human_action if decision.takeover else agent_action
    next_obs, reward, terminated, truncated, info = env.step(executed)
    env_cost = float(info.get("cost", 0.0))
    row = buffer_row(obs, agent_action, executed, decision, next_obs, terminated, truncated, reward, env_cost)
    counters.record_step(decision, reward, env_cost)
    return row, next_obs, terminated, truncated, info, decision
