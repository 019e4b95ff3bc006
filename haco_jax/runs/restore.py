"""Open a run folder for reading: its ``config.json``, where a checkpoint is, a checkpoint's
state, and HACO's value functions from the layouts older run folders keep.

* :func:`load_run_config`, :func:`checkpoint_location`, :func:`checkpoint_steps`,
  :func:`check_checkpoint` read without JAX (the command line checks first, then imports);
* :func:`restore_checkpoint`: a run's newest intact checkpoint (or one step) for a learner
  template of the given observation and action sizes;
* :func:`load_haco_state`: HACO's actor and critics for ``haco plot --q-map``, also from a run
  folder that keeps no checkpoints (``policy.msgpack`` and ``critics.msgpack``,
  :func:`final_state`) and from checkpoints of an earlier layout without a manifest
  (:func:`parameters_from_state_item`; ``tests/fixtures/checkpoint_pre_split``).

Every failure is a :class:`RunReadError` with a one-line message (the command line prints it).
"""

from __future__ import annotations

import json
import os
from typing import Any, Optional

import numpy as np

from haco_jax.runs.folder import CRITICS_FILE, POLICY_FILE


class RunReadError(ValueError):
    """A run folder, checkpoint or policy file that cannot be read as asked: one line."""


def load_run_config(run_dir: str):
    """The ``ExperimentConfig`` of a run folder's ``config.json``."""
    from haco_jax.config import ExperimentConfig

    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise RunReadError(f"{run_dir} has no config.json: not a run folder")
    try:
        with open(path) as f:
            return ExperimentConfig.from_dict(json.load(f))
    except (OSError, ValueError, TypeError) as err:
        raise RunReadError(f"{path} is not a usable run config: {err}") from None


def checkpoint_location(path: str) -> tuple[str, Optional[int]]:
    """``(run_dir, step)`` for a run folder (step ``None``), its checkpoints folder or one
    checkpoint ``<run>/checkpoints/<step>``."""
    path = os.path.abspath(path)
    if os.path.exists(os.path.join(path, "config.json")):
        return path, None
    if os.path.basename(path) == "checkpoints":
        return os.path.dirname(path), None
    parent = os.path.dirname(path)
    if os.path.basename(parent) == "checkpoints" and os.path.basename(path).isdigit():
        return os.path.dirname(parent), int(os.path.basename(path))
    raise RunReadError(f"{path} is neither a run folder nor a checkpoint under <run>/checkpoints/")


def checkpoint_steps(run_dir: str) -> list[int]:
    """The committed checkpoint steps of ``run_dir`` (``checkpoints/<step>/`` folders; an
    unfinished save's tmp folder is none), oldest first, read without orbax or JAX."""
    folder = os.path.join(run_dir, "checkpoints")
    if not os.path.isdir(folder):
        return []
    return sorted(int(n) for n in os.listdir(folder) if n.isdigit() and os.path.isdir(os.path.join(folder, n)))


def check_checkpoint(run_dir: str, step: Optional[int]) -> bool:
    """Whether ``run_dir`` has the checkpoint asked for (``step``, or any when None); a missing
    step is a :class:`RunReadError` naming the steps there. ``False`` when the folder keeps no
    checkpoint at all (a committed run folder: ``results/**/runs/*`` keep ``policy.msgpack`` but
    not ``checkpoints/``)."""
    steps = checkpoint_steps(run_dir)
    if step is not None and step not in steps:
        have = ", ".join(map(str, steps)) if steps else "none"
        raise RunReadError(f"{run_dir} has no checkpoint {step} (its checkpoints: {have})")
    return bool(steps)


def _template(config: Any, obs_dim: int, act_dim: int) -> Any:
    """A fresh state of ``config``'s learner: the structure a checkpoint restores into."""
    from haco_jax.learners import make_learner

    return make_learner(config).create(int(obs_dim), int(act_dim), seed=0)


def restore_checkpoint(path: str, obs_dim: int, act_dim: int) -> tuple[Any, Any, str, int]:
    """``(config, state, run_dir, step)`` of a run folder (its newest intact checkpoint), its
    checkpoints folder or one ``<run>/checkpoints/<step>``, for ``obs_dim`` observations and
    ``act_dim`` actions."""
    from haco_jax.runs.checkpoint import Checkpointer, CheckpointError

    run_dir, step = checkpoint_location(path)
    config = load_run_config(run_dir)
    template = _template(config, obs_dim, act_dim)
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"), writer=False)
    try:
        if step is None:
            step, state, _, _ = ckpt.restore_latest(template)
        else:
            state, _, _ = ckpt.restore(template, step)
    except (FileNotFoundError, CheckpointError) as err:
        policy = os.path.join(run_dir, POLICY_FILE)
        instead = f"; its final policy: --policy {policy}" if os.path.isfile(policy) else ""
        raise RunReadError(f"{err}{instead}") from None
    finally:
        ckpt.close()
    return config, state, run_dir, step


def parameters_from_state_item(template: Any, step_dir: str) -> Any:
    """``template`` (a HACO state) with the actor, critic and temperature parameters of the
    ``state`` item of an orbax checkpoint step folder, read without its manifest: for checkpoints
    of earlier layouts that :class:`~haco_jax.runs.checkpoint.Checkpointer` no longer restores (no
    manifest; critic targets stored beside the critics). Optimizer states are not read (a Q map
    needs none). A missing entry or another shape is a ``ValueError``."""
    import jax
    import jax.numpy as jnp
    import orbax.checkpoint as ocp

    raw = ocp.StandardCheckpointer().restore(os.path.join(step_dir, "state"))

    def take(train_state, entry):
        params = raw.get(entry, {}).get("params") if isinstance(raw.get(entry), dict) else None
        shapes = jax.tree_util.tree_map(np.shape, train_state.params)
        if params is None or jax.tree_util.tree_map(np.shape, params) != shapes:
            raise ValueError(f"{step_dir}: its {entry!r} parameters are missing or have other shapes")
        return train_state.replace(params=jax.tree_util.tree_map(jnp.asarray, params))

    return template.replace(
        actor=take(template.actor, "actor"),
        proxy_q=take(template.proxy_q, "proxy_q"),
        int_q=take(template.int_q, "int_q"),
        temperature=take(template.temperature, "temperature"),
    )


def final_state(run_dir: str, config: Any, obs_dim: int, act_dim: int) -> tuple[Any, str, int]:
    """``(state, run_dir, env step)``: the final HACO state of a run folder that keeps no
    checkpoints, from its ``policy.msgpack`` (the actor) and ``critics.msgpack`` (proxy Q and
    Q_int; the temperature and optimizer states are the template's: a Q map needs none)."""
    from haco_jax.runs.policy_file import PolicyFileError, load_critics, load_policy

    template = _template(config, obs_dim, act_dim)
    try:
        policy = load_policy(os.path.join(run_dir, POLICY_FILE))
        state, meta = load_critics(os.path.join(run_dir, CRITICS_FILE), template)
    except PolicyFileError as err:
        raise RunReadError(str(err)) from None
    if jax_shapes(policy.actor.params) != jax_shapes(template.actor.params):
        raise RunReadError(f"{run_dir}: its {POLICY_FILE} does not fit this run's actor (other sizes)")
    state = state.replace(actor=state.actor.replace(params=policy.actor.params))
    print(f"{run_dir} keeps no checkpoints/: drawing its final {POLICY_FILE} and {CRITICS_FILE}")
    return state, run_dir, int(meta.get("env_steps", policy.meta.get("env_steps", 0)))


def jax_shapes(tree: Any) -> Any:
    """The pytree of the array shapes of ``tree``."""
    import jax

    return jax.tree_util.tree_map(np.shape, tree)


def load_haco_state(path: str, obs_dim: int, act_dim: int) -> tuple[Any, Any, str, int]:
    """``(config, state, run_dir, step)`` of a HACO checkpoint (:func:`restore_checkpoint`); a
    checkpoint it refuses for a missing manifest (an earlier layout) gives its parameters
    (:func:`parameters_from_state_item`, the newest step when ``path`` is a run folder); a run
    folder without checkpoints (a committed one) its final files (:func:`final_state`)."""
    run_dir, step = checkpoint_location(path)
    config = load_run_config(run_dir)
    if config.method != "haco":
        raise RunReadError(f"{run_dir} is a {config.method} run: the Q map needs HACO's proxy Q and Q_int")
    if step is None and not checkpoint_steps(run_dir):  # a committed run folder
        return (config, *final_state(run_dir, config, obs_dim, act_dim))
    try:
        return restore_checkpoint(path, obs_dim, act_dim)
    except RunReadError as err:
        folder = os.path.join(run_dir, "checkpoints")
        steps = sorted(int(n) for n in os.listdir(folder) if n.isdigit()) if os.path.isdir(folder) else []
        step = step if step is not None else (steps[-1] if steps else None)
        if "manifest" not in str(err) or step is None:
            raise
    try:
        state = parameters_from_state_item(_template(config, obs_dim, act_dim), os.path.join(folder, str(step)))
    except (ValueError, KeyError, FileNotFoundError) as err:
        raise RunReadError(str(err)) from None
    print(f"{run_dir}: checkpoint {step} has an earlier layout (no manifest): read its parameters only")
    return config, state, run_dir, step
