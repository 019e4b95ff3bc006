"""A finished run's train state and replay buffer at one checkpoint, for the probes that read
them (``probes/label_fit.py``, ``probes/intervention_share.py``)."""

from __future__ import annotations

import os


def state_and_buffer(run_dir: str, step: int):
    """``(config, state, buffer)`` of ``<run_dir>/checkpoints/<step>``: the run's
    :class:`~haco_jax.config.ExperimentConfig`, its learner state and its
    :class:`~haco_jax.buffer.ReplayBuffer`, sized from the run's ``policy.msgpack``."""
    from haco_jax.buffer import ReplayBuffer
    from haco_jax.runs.checkpoint import Checkpointer
    from haco_jax.runs.policy_file import load_policy
    from haco_jax.runs.restore import _template, load_run_config
    from haco_jax.training.resume import BUFFER_PREFIX

    policy = load_policy(os.path.join(run_dir, "policy.msgpack"))
    config = load_run_config(run_dir)
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"), writer=False)
    try:
        state, _, arrays = ckpt.restore(_template(config, policy.obs_dim, policy.act_dim), step)
    finally:
        ckpt.close()
    return config, state, ReplayBuffer.from_state_arrays(arrays, prefix=BUFFER_PREFIX)
