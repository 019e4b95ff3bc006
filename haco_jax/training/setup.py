"""The parts of a run that the trainer makes when it is not given them (:func:`parts`: the
train / test envs of :func:`default_env`, the gate of :func:`default_gate`), their sizes
(:func:`dims`) and closing them at the end (:func:`close_all`)."""

from __future__ import annotations

import dataclasses

import numpy as np


def parts(config, env=None, eval_env=None, gate=None) -> tuple:
    """``(env, eval_env, gate)``: those given, the defaults of ``config`` for the others (the
    train env renders frames in real time or with ``run.render``)."""
    frames = "rgb_array" if config.run.realtime or config.run.render else None
    env = env if env is not None else default_env(config, "train", frames)
    eval_env = eval_env if eval_env is not None else default_env(config, "test", None)
    return env, eval_env, gate if gate is not None else default_gate(config)


def dims(env) -> tuple[int, int]:
    """``(obs_dim, act_dim)`` of ``env``'s flat observation and action."""
    return int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))


def default_env(config, split: str, render_mode):
    """SafeDriving with ``config.env`` (an :class:`~haco_jax.config.ExperimentConfig`'s) on ``split``."""
    from haco_jax.envs import make_env

    return make_env(dataclasses.replace(config.env, split=split), render_mode=render_mode)


def default_gate(config):
    """The gate of ``config.gate`` (the simulated human priced by ``haco.cost_fn`` and seeded by
    ``run.seed``; ``NullGate`` for kind ``none``)."""
    from haco_jax.human import make_gate

    if config.gate.kind == "none":
        return make_gate(config.gate)
    kwargs = {"cost_fn": config.haco.cost_fn}
    if config.gate.kind == "simulated":
        kwargs["seed"] = config.run.seed
    return make_gate(config.gate, **kwargs)


def close_all(gate, window, envs, run_dir) -> None:
    """Close a run's ``gate``, driving ``window`` (if one was made), ``envs`` (an env that fails
    to close is skipped) and, last, its run folder."""
    gate.close()
    if window is not None:
        window.close()
    for env in envs:
        try:
            env.close()
        except Exception:
            pass
    run_dir.close()
