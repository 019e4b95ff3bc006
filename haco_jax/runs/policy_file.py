"""Committed policies: a run's final actor as ``<run_dir>/policy.msgpack``.

Every training run (``haco train``, SAC-RS, BC) writes one with :func:`save_policy`; ``haco eval
--policy FILE`` rebuilds the deterministic actor from it with :func:`load_policy`. Small enough
to commit (~0.53 MB for the default 256-256 actor on 260 observations), unlike the orbax
checkpoints with their critics, optimizer states and replay buffer.

Format: ``flax.serialization.msgpack_serialize`` of the dict ::

    {"format": "haco-policy", "version": 1,
     "meta": {"method": "haco" | "sac-rs" | "hg-dagger" | "iwr" | "bc", "obs_dim": int, "act_dim": int,
              "hidden_sizes": [int, ...], "log_std_min": float, "log_std_max": float,
              "env": EnvConfig dict or None (the run's env settings; its split is the train one),
              ...run facts such as "env_steps"},
     "params": the actor's flax parameters (float32 arrays, :class:`TanhGaussianActor` layout)}

HACO runs also write ``critics.msgpack`` (:func:`save_critics`: the final proxy Q and Q_int, same
container, format ``"haco-critics"``), so ``haco plot --q-map`` works on a run folder that keeps
no checkpoints.

The action of the loaded policy is the train state's deterministic one: ``tanh(mean)`` of
:func:`haco_jax.train_state.inference_actor` (float32 products), computed by
:func:`haco_jax.train_state.act` from the same parameters.
"""

from __future__ import annotations

import dataclasses
import json
import os
from types import SimpleNamespace
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from haco_jax.runs import folder as run_dir
from haco_jax.train_state import inference_actor

__all__ = [
    "POLICY_FILE",
    "PolicyFileError",
    "ActorSpec",
    "PolicyState",
    "save_policy",
    "load_policy",
    "env_config_of",
    "stored_env_config",
    "CRITICS_FILE",
    "has_critics",
    "save_critics",
    "load_critics",
    "save_run_files",
]

POLICY_FILE = run_dir.POLICY_FILE
CRITICS_FILE = run_dir.CRITICS_FILE
CRITICS_FORMAT = "haco-critics"
CRITIC_ENTRIES = ("proxy_q", "int_q")  # HACO's two critic ensembles (online parameters)
FORMAT = "haco-policy"
VERSION = 1


class PolicyFileError(ValueError):
    """A policy file that is missing, unreadable or not a policy (one-line message)."""


@dataclasses.dataclass(frozen=True)
class ActorSpec:
    """What :func:`haco_jax.train_state.actor_module` reads from a learner config (hashable)."""

    hidden_sizes: tuple[int, ...]
    log_std_min: float = -20.0
    log_std_max: float = 2.0


@dataclasses.dataclass
class PolicyState:
    """A loaded policy; quacks like a train state for :func:`haco_jax.train_state.act` and
    :func:`haco_jax.evaluation.rollout.haco_policy` (``actor.params``, ``config``, ``obs_dim``,
    ``act_dim``)."""

    actor: Any  # has ``params``: the actor's parameters
    config: ActorSpec
    obs_dim: int
    act_dim: int
    meta: dict


def env_config_of(env) -> Optional[Any]:
    """The ``EnvConfig`` of a SafeDriving env (through wrappers), else None."""
    config = getattr(getattr(env, "unwrapped", env), "env_config", None)
    from haco_jax.config.env import EnvConfig

    return config if isinstance(config, EnvConfig) else None


def stored_env_config(policy: PolicyState) -> Optional[Any]:
    """The ``EnvConfig`` a policy file recorded (``meta["env"]``, fields this code does not know
    dropped), else None; ``ValueError`` / ``TypeError`` when the stored settings are invalid."""
    stored = policy.meta.get("env")
    if not isinstance(stored, dict):
        return None
    from haco_jax.config.env import EnvConfig

    return EnvConfig.from_dict(stored, drop_unknown=True)


def save_policy(path: str, state: Any, method: str, env_config: Any = None, extra: Optional[dict] = None) -> str:
    """Write the actor of ``state`` (anything with ``actor.params``, a ``config`` with
    ``hidden_sizes`` / ``log_std_min`` / ``log_std_max``, ``obs_dim``, ``act_dim``) to ``path``
    (atomically); returns ``path``."""
    config = state.config
    meta = {
        "method": str(method),
        "obs_dim": int(state.obs_dim),
        "act_dim": int(state.act_dim),
        "hidden_sizes": [int(h) for h in config.hidden_sizes],
        "log_std_min": float(config.log_std_min),
        "log_std_max": float(config.log_std_max),
        "env": dataclasses.asdict(env_config) if env_config is not None else None,
        **(extra or {}),
    }
    meta = json.loads(json.dumps(meta))  # plain JSON types (msgpack takes no tuples)
    params = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), state.actor.params)
    payload = {"format": FORMAT, "version": VERSION, "meta": meta, "params": params}
    data = serialization.msgpack_serialize(payload)
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    return path


def _bad(path: str, why: str) -> PolicyFileError:
    return PolicyFileError(f"{path} is not a usable policy file: {why}")


def _read_payload(path: str, kind: str):
    """The decoded msgpack payload of the ``kind`` file (``"policy"``, ``"critics"``) at
    ``path``; :class:`PolicyFileError` (one line) when it is missing or does not decode."""
    if not os.path.isfile(path):
        raise PolicyFileError(f"{path}: no such {kind} file")
    try:
        with open(path, "rb") as f:
            return serialization.msgpack_restore(f.read())
    except Exception as err:  # msgpack raises several types on corrupt input
        raise PolicyFileError(
            f"{path} is not a usable {kind} file: cannot decode it ({type(err).__name__}: {err})"
        ) from None


def load_policy(path: str) -> PolicyState:
    """Read a policy file; raises :class:`PolicyFileError` (one line) when it is missing,
    unreadable, not a policy or its parameters do not fit the actor its metadata describes."""
    payload = _read_payload(path, "policy")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise _bad(path, f"no {FORMAT!r} header")
    if not isinstance(payload.get("version"), int) or payload["version"] > VERSION:
        raise _bad(path, f"unsupported version {payload.get('version')!r} (this code reads <= {VERSION})")
    meta, params = payload.get("meta"), payload.get("params")
    try:
        spec = ActorSpec(
            tuple(int(h) for h in meta["hidden_sizes"]), float(meta["log_std_min"]), float(meta["log_std_max"])
        )
        obs_dim, act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
    except (KeyError, TypeError, ValueError) as err:
        raise _bad(path, f"incomplete metadata ({type(err).__name__}: {err})") from None
    if not spec.hidden_sizes or min(spec.hidden_sizes) < 1 or obs_dim < 1 or act_dim < 1:
        raise _bad(path, f"invalid sizes in its metadata: {meta}")
    expected = jax.eval_shape(
        inference_actor(spec, act_dim).init, jax.random.PRNGKey(0), jnp.zeros((1, obs_dim), jnp.float32)
    )
    try:
        ok = jax.tree_util.tree_structure(expected) == jax.tree_util.tree_structure(params) and all(
            isinstance(p, np.ndarray) and p.shape == e.shape and p.dtype == np.float32
            for e, p in zip(jax.tree_util.tree_leaves(expected), jax.tree_util.tree_leaves(params))
        )
    except Exception:
        ok = False
    if not ok:
        raise _bad(
            path,
            f"its parameters do not fit a {list(spec.hidden_sizes)} actor for "
            f"{obs_dim} observations and {act_dim} actions",
        )
    params = jax.tree_util.tree_map(jnp.asarray, params)
    return PolicyState(SimpleNamespace(params=params), spec, obs_dim, act_dim, dict(meta))


# ------------------------------------------------------------------------------ critics
def has_critics(state: Any) -> bool:
    """Whether ``state`` carries HACO's proxy Q and Q_int (what :func:`save_critics` writes)."""
    return all(hasattr(state, name) for name in CRITIC_ENTRIES)


def save_critics(path: str, state: Any, method: str, extra: Optional[dict] = None) -> str:
    """Write the online parameters of ``state``'s proxy Q and Q_int (float32; about 1.07 MB each
    for 256-256 twin critics on 260 observations) to ``path`` (atomically), so that ``haco plot
    --q-map`` works on a run folder that keeps no checkpoints (a committed one); returns ``path``.
    Same container as the policy file: msgpack of ``{"format": "haco-critics", "version",
    "meta": {"method", "obs_dim", "act_dim", "hidden_sizes", ...extra}, "params": {"proxy_q", "int_q"}}``."""
    meta = {
        "method": str(method),
        "obs_dim": int(state.obs_dim),
        "act_dim": int(state.act_dim),
        "hidden_sizes": [int(h) for h in state.config.hidden_sizes],
        **(extra or {}),
    }
    params = {
        name: jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), getattr(state, name).params)
        for name in CRITIC_ENTRIES
    }
    payload = {"format": CRITICS_FORMAT, "version": VERSION, "meta": json.loads(json.dumps(meta)), "params": params}
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as f:
        f.write(serialization.msgpack_serialize(payload))
    os.replace(tmp, path)
    return path


def save_run_files(folder, state: Any, method: str, env, meta: dict) -> None:
    """A finished (or interrupted) run's committed files in its run folder ``folder`` (a
    :class:`~haco_jax.runs.folder.RunDir`): :data:`POLICY_FILE` with ``env``'s settings and, when
    ``state`` has HACO's critics, :data:`CRITICS_FILE`; ``meta``: the run facts they record."""
    save_policy(folder.file(POLICY_FILE), state, method, env_config_of(env), meta)
    if has_critics(state):  # haco plot --q-map on a run folder without checkpoints
        save_critics(folder.file(CRITICS_FILE), state, method, meta)


def load_critics(path: str, template: Any) -> tuple[Any, dict]:
    """``(state, meta)``: ``template`` (a HACO state of the run's config and sizes) with the proxy
    Q and Q_int parameters of the critics file ``path``; :class:`PolicyFileError` (one line) when
    it is missing, unreadable or of other shapes than ``template``'s."""
    payload = _read_payload(path, "critics")
    if (
        not isinstance(payload, dict)
        or payload.get("format") != CRITICS_FORMAT
        or not isinstance(payload.get("params"), dict)
    ):
        raise PolicyFileError(f"{path} is not a usable critics file: no {CRITICS_FORMAT!r} header")
    changes = {}
    for name in CRITIC_ENTRIES:
        online = getattr(template, name)
        params = payload["params"].get(name)
        shapes = jax.tree_util.tree_map(np.shape, online.params)
        try:
            same = jax.tree_util.tree_map(np.shape, params) == shapes
        except Exception:
            same = False
        if not same:
            raise PolicyFileError(f"{path}: its {name} parameters do not fit this run's critics (other sizes)")
        changes[name] = online.replace(params=jax.tree_util.tree_map(jnp.asarray, params))
    return template.replace(**changes), dict(payload.get("meta") or {})
