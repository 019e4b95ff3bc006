"""What HACO's value functions learned: maps of min proxy Q and Q_int over the action square
(``haco plot --q-map RUN``, :mod:`haco_jax.cli.plot`; the paper's appendix figure of the proxy
value). The maths and the figure of a state's parameters; reading a run is
:func:`haco_jax.runs.restore.load_haco_state`.

For ``K`` states of one test episode, :func:`q_maps` evaluates, on an ``N x N`` grid of actions
``(acceleration, steering)`` in ``[-1, 1]^2``, the proxy Q (the min over its twin members, as the
policy loss uses it) and Q_int (its twin members combined by ``q_int_aggregation``, the
learner's own aggregation), both with float32 products. :func:`plot_q_maps` draws one column per
state (proxy Q on top, Q_int below; steering on x, acceleration on y) with the agent's
deterministic action (white circle), the human's action (red star) and the proxy Q's grid
maximum (black cross) marked.

The states (:func:`episode_states`) come from one episode on a test scene driven as in training:
the agent's deterministic policy with the simulated human as copilot (its takeovers are
executed), so some states are the human's (``takeover``) and the human's action (the simulated
human's, noisy, expert action, computed on every step) is known in all of them.
:func:`pick_states` takes half of the ``K`` from the takeover steps and half from the agent's,
evenly spaced in time.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class QMaps:
    """The maps of :func:`q_maps`: ``proxy_q[k, i, j]`` / ``q_int[k, i, j]`` at state ``k``,
    acceleration ``accel[i]`` and steering ``steer[j]`` (float64, Q units: discounted proxy value /
    discounted future intervention cost)."""

    accel: np.ndarray  # (N,)
    steer: np.ndarray  # (N,)
    proxy_q: np.ndarray  # (K, N, N)
    q_int: np.ndarray  # (K, N, N)


def action_grid(n: int) -> np.ndarray:
    """``(n, n, 2)`` float32 actions: ``grid[i, j] = (accel_i, steer_j)``, both ``linspace(-1, 1, n)``."""
    if n < 2:
        raise ValueError(f"the Q-map grid needs n >= 2 actions per axis, got {n}")
    axis = np.linspace(-1.0, 1.0, n, dtype=np.float32)
    accel, steer = np.meshgrid(axis, axis, indexing="ij")
    return np.stack([accel, steer], axis=-1)


def q_maps(state: Any, obs, n: int = 41) -> QMaps:
    """Min proxy Q and Q_int of a :class:`~haco_jax.learners.haco.HACOState` over the action grid.

    Args:
        state: any HACO state (its ``proxy_q`` / ``int_q`` online parameters and ``config``).
        obs: ``(K, O)`` observations.
        n: actions per axis (:func:`action_grid`).

    Returns:
        :class:`QMaps` with ``(K, n, n)`` maps.
    """
    obs = np.asarray(obs, np.float32).reshape(-1, state.obs_dim)
    k = obs.shape[0]
    if state.act_dim != 2:
        raise ValueError(f"a Q map needs 2-D actions, the state has {state.act_dim}")
    grid = action_grid(n)
    actions = np.ascontiguousarray(np.broadcast_to(grid.reshape(n * n, 1, 2), (n * n, k, 2)))  # (copies, K, A)
    q, qc = _map_fn(state.config.hidden_sizes, state.config.q_int_aggregation)(
        state.proxy_q.params, state.int_q.params, obs, actions
    )

    def as_maps(values):  # (n * n, K) -> (K, n, n)
        return np.asarray(values, np.float64).T.reshape(k, n, n)

    return QMaps(
        accel=grid[:, 0, 0].astype(np.float64),
        steer=grid[0, :, 1].astype(np.float64),
        proxy_q=as_maps(q),
        q_int=as_maps(qc),
    )


@functools.lru_cache(maxsize=None)
def _map_fn(hidden_sizes: tuple, aggregation: str):
    """A jitted ``(proxy params, int params, obs (K, O), actions (C, K, A)) -> (min proxy Q (C, K),
    aggregated Q_int (C, K))`` with float32 products (cached per network shape)."""
    import jax
    import jax.numpy as jnp

    from haco_jax.losses import aggregate_members
    from haco_jax.networks import CriticEnsemble

    critic = CriticEnsemble(tuple(hidden_sizes), num_members=2, compute_dtype=jnp.float32)

    def fn(proxy_params, int_params, obs, actions):
        q = critic.apply(proxy_params, obs, actions)  # (M, C, K)
        qc = critic.apply(int_params, obs, actions)
        return jnp.min(q, axis=0), aggregate_members(qc, aggregation)

    return jax.jit(fn)


def episode_states(state: Any, env, gate, seed: int = 0, max_steps: int = 1000) -> dict:
    """One episode of the deterministic policy with ``gate`` as copilot (takeovers executed).

    Returns ``(T, ...)`` arrays: ``obs`` ``(T, O)``, ``agent_action`` and ``human_action``
    ``(T, 2)``, ``takeover`` ``(T,)`` bool and ``step`` ``(T,)`` (the step index in the episode).
    """
    from haco_jax.evaluation.rollout import haco_policy

    policy = haco_policy(state)
    obs, _ = env.reset(seed=seed)
    gate.reset(env)
    rows: dict[str, list] = {"obs": [], "agent_action": [], "human_action": [], "takeover": [], "step": []}
    for t in range(max_steps):
        action = np.asarray(policy(obs), np.float32)
        decision = gate.step(obs, action, env)
        for key, value in zip(rows, (obs, action, decision.human_action, bool(decision.takeover), t)):
            rows[key].append(value)
        obs, _, terminated, truncated, _ = env.step(decision.human_action if decision.takeover else action)
        if terminated or truncated:
            break
    return {key: np.asarray(values) for key, values in rows.items()}


def pick_states(takeover, k: int) -> np.ndarray:
    """Indices (sorted) of ``k`` rows: up to ``k // 2`` takeover rows, the rest agent rows (or
    takeover rows where agent rows run out), each group evenly spaced in time."""
    takeover = np.asarray(takeover, bool)
    if k < 1 or k > takeover.size:
        raise ValueError(f"cannot pick {k} states from an episode of {takeover.size} steps")
    human, agent = np.flatnonzero(takeover), np.flatnonzero(~takeover)
    n_human = min(len(human), max(k // 2, k - len(agent)))

    def spread(idx, m):
        return idx[np.round(np.linspace(0, len(idx) - 1, m)).astype(int)] if m else idx[:0]

    return np.sort(np.concatenate([spread(human, n_human), spread(agent, k - n_human)]))


def plot_q_maps(maps: QMaps, states: dict, path: str, title: str = "") -> str:
    """Draw :func:`q_maps`' maps of ``states`` (rows of :func:`episode_states`, ``K`` of them, with
    ``agent_action``, ``human_action``, ``takeover``, ``step``) into ``path`` (PNG); returns it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = maps.proxy_q.shape[0]
    fig, axes = plt.subplots(2, k, figsize=(2.9 * k, 5.6), squeeze=False, constrained_layout=True)
    extent = (maps.steer[0], maps.steer[-1], maps.accel[0], maps.accel[-1])
    for col in range(k):
        agent, human = states["agent_action"][col], states["human_action"][col]
        for row, (values, name, cmap) in enumerate(((maps.proxy_q, "min proxy Q", "viridis"),
                                                     (maps.q_int, "Q_int", "magma"))):  # fmt: skip
            ax = axes[row, col]
            image = ax.imshow(values[col], origin="lower", extent=extent, aspect="equal", cmap=cmap)
            fig.colorbar(image, ax=ax, shrink=0.8)
            if row == 0:
                i, j = np.unravel_index(np.argmax(values[col]), values[col].shape)
                ax.plot(maps.steer[j], maps.accel[i], "x", color="black", ms=8, mew=2, label="argmax Q")
                who = "takeover (human drives)" if states["takeover"][col] else "agent drives"
                ax.set_title(f"t={int(states['step'][col])}: {who}", fontsize=8)
            ax.plot(agent[1], agent[0], "o", mfc="white", mec="black", ms=8, label="agent action")
            ax.plot(human[1], human[0], "*", color="red", mec="black", ms=12, label="human (expert) action")
            ax.set_xlabel("steering", fontsize=8)
            ax.set_ylabel(f"{name}\nacceleration" if col == 0 else "acceleration", fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(loc="lower left", fontsize=6, framealpha=0.8)
    if title:
        fig.suptitle(title, fontsize=10)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def q_map_figure(state: Any, env, gate, path: str, k: int = 4, n: int = 41, seed: int = 0, title: str = "") -> dict:
    """The whole figure for any HACO state: an episode (:func:`episode_states`), ``k`` states
    (:func:`pick_states`), their maps (:func:`q_maps`) and the plot; returns the picked states
    and the maps (``"states"``, ``"maps"``)."""
    episode = episode_states(state, env, gate, seed)
    picked = pick_states(episode["takeover"], min(k, len(episode["takeover"])))
    states = {key: value[picked] for key, value in episode.items()}
    maps = q_maps(state, states["obs"], n)
    plot_q_maps(maps, states, path, title)
    return {"states": states, "maps": maps, "episode_steps": len(episode["takeover"])}


__all__ = [
    "QMaps",
    "action_grid",
    "episode_states",
    "pick_states",
    "plot_q_maps",
    "q_map_figure",
    "q_maps",
]
