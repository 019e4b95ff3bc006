"""Intervention-Q diagnostics: does Q_int track the discounted future intervention cost?

Q_int (the twin intervention critic, combined by ``HACOConfig.q_int_aggregation``) is trained
on the intervention cost ``C_t`` that the gate pays on the first step of each takeover
(``1 - cos(a_n, a_h)`` or 1). Its regression target ``C + gamma * (1 - d) * agg Qc'(s', a')``
estimates the discounted future intervention cost. This module compares its values at the
stored ``(s_t, a_n,t)`` with the Monte-Carlo discounted sum of the costs that actually followed
within the episode.

Caveats of the comparison (it is a diagnostic, not an unbiased test):

* The MC return follows the *executed* trajectory (agent and human mixed), while Q_int's
  target bootstraps with ``a' ~ pi`` at every next state.
* The MC sum stops at the episode's end, also at a time-limit truncation where the TD target
  bootstraps; episodes cut by a truncation therefore count fewer future costs (their number
  is reported).

Pure functions (NumPy; the critic apply is one jitted call on the rows zero-padded to a power of
two, so that the varying row counts of successive calls compile a few programs, not one per call):
:func:`discounted_future_cost`, :func:`takeover_starts`, :func:`recent_episode_indices` and
:func:`intervention_q_diagnostics`.
"""

from __future__ import annotations

import functools
from typing import Any, Mapping, Optional

import jax
import numpy as np

#: Most buffer rows :func:`recent_episode_indices` looks at (the newest ones).
DEFAULT_MAX_ROWS = 16_384

#: Fields :func:`intervention_q_diagnostics` reads from the buffer rows.
DIAGNOSTIC_FIELDS = ("obs", "agent_action", "takeover", "intervention_cost", "terminated", "truncated")


def discounted_future_cost(costs, episode_ends, gamma: float) -> np.ndarray:
    """Monte-Carlo discounted future cost of every row, truncated at its episode's end.

    Args:
        costs: ``(N,)`` per-step costs ``C_t`` (here the intervention cost, in cost units:
            0 except on takeover starts), rows in time order, episodes one after the other.
        episode_ends: ``(N,)`` bool, True on the last row of an episode (terminated or
            truncated). Rows after the last True belong to an episode cut by the end of the
            array; their sums stop there too.
        gamma: discount factor in ``[0, 1]``.

    Returns:
        ``(N,)`` float64 ``G_t = sum_{k=t}^{e(t)} gamma^(k - t) C_k``, where ``e(t)`` is the last
        row of ``t``'s episode (same units as ``costs``; ``G_t`` includes ``C_t`` itself).
    """
    costs = np.asarray(costs, np.float64).reshape(-1)
    ends = np.asarray(episode_ends, bool).reshape(-1)
    if costs.shape != ends.shape:
        raise ValueError(f"costs has shape {costs.shape} but episode_ends has {ends.shape}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    out = np.empty_like(costs)
    running = 0.0
    for t in range(costs.shape[0] - 1, -1, -1):  # a few thousand rows: a plain loop is cheap
        if ends[t]:
            running = 0.0
        running = costs[t] + gamma * running
        out[t] = running
    return out


def takeover_starts(takeover, episode_ends) -> np.ndarray:
    """``(N,)`` bool: the gate's takeover-start rule ``I_t and not I_{t-1}`` within the episode
    (``I_{-1}`` = False at every episode's first row, the row after an ``episode_ends``)."""
    takeover = np.asarray(takeover).reshape(-1) > 0.5
    ends = np.asarray(episode_ends, bool).reshape(-1)
    previous = np.zeros_like(takeover)
    previous[1:] = takeover[:-1] & ~ends[:-1]
    return takeover & ~previous


def recent_episode_indices(buffer, since_row: int, max_rows: int = DEFAULT_MAX_ROWS) -> np.ndarray:
    """Buffer indices, in time order, of the recent **complete** episodes held in ``buffer``.

    An episode is complete when its first and last rows are both held and its last row is
    terminated or truncated; a break in the row chain (``next_obs`` of a row differing from the
    ``obs`` of the next row, e.g. after a resumed real-time session started a fresh episode)
    also ends a segment, which then counts as incomplete. Only the newest ``max_rows`` rows are
    examined (plus one before them, which tells whether the first of them starts an episode).
    Selected: every complete episode whose last row has global index ``>= since_row``
    (global index = position in the order rows were added, ``buffer.total_added - 1`` for the
    newest); if there is none, the newest complete episode. Empty when no episode is complete.
    """
    hi = buffer.total_added
    # One row more than max_rows when held: it tells whether the window's first row starts an
    # episode. The segment before the first boundary is complete only if it starts the run.
    lo = max(hi - buffer.size, hi - int(max_rows) - 1)
    if hi <= lo:
        return np.zeros(0, np.int64)
    idx = np.arange(lo, hi) % buffer.capacity
    data = buffer.data
    done = (data["terminated"][idx] > 0.5) | (data["truncated"][idx] > 0.5)
    chain_break = np.zeros_like(done)
    chain_break[:-1] = np.any(data["next_obs"][idx[:-1]] != data["obs"][idx[1:]], axis=-1) & ~done[:-1]
    episodes = []
    start = 0
    for end in np.flatnonzero(done | chain_break):
        if done[end] and (start > 0 or lo == 0):
            episodes.append((start, end))
        start = end + 1
    if not episodes:
        return np.zeros(0, np.int64)
    chosen = [(s, e) for s, e in episodes if lo + e >= since_row] or episodes[-1:]
    return np.concatenate([idx[s : e + 1] for s, e in chosen]).astype(np.int64)


def _mean(values: np.ndarray) -> Optional[float]:
    return float(np.mean(values, dtype=np.float64)) if values.size else None


def intervention_q_diagnostics(state: Any, rows: Mapping[str, Any]) -> dict:
    """Q_int next to the Monte-Carlo discounted future intervention cost on buffer rows.

    Args:
        state: a :class:`~haco_jax.train_state.HACOState` (its ``int_q`` parameters, ``config``
            ``gamma`` and ``q_int_aggregation``).
        rows: buffer rows (fields :data:`DIAGNOSTIC_FIELDS`, leading axis ``N``) in time order,
            forming complete episodes (as :func:`recent_episode_indices` selects); episode
            ends are read from ``terminated``/``truncated``.

    Returns:
        A flat dict (JSON-ready; a mean over no rows is ``None``):
        ``int_diag_rows``, ``int_diag_episodes``, ``int_diag_truncated_episodes``,
        ``int_diag_start_rows`` (row counts; starts by the gate's rule, :func:`takeover_starts`),
        ``q_int_aggregation``, and for ``part`` in ``start`` (takeover-start rows) and ``all``:
        ``q_int_<part>_member0`` / ``_member1`` (mean of each twin member at ``(s, a_n)``),
        ``q_int_<part>_min`` / ``_max`` (mean of the row-wise min / max of the two),
        ``q_int_<part>_agg`` (mean of the aggregation the learner uses), and
        ``mc_int_cost_<part>`` (mean of :func:`discounted_future_cost` with the config's gamma),
        all in intervention-cost units.
    """
    from haco_jax.losses import aggregate_members

    config = state.config
    obs = np.asarray(rows["obs"], np.float32).reshape(-1, state.obs_dim)
    n = obs.shape[0]
    ends = (np.asarray(rows["terminated"]).reshape(-1) > 0.5) | (np.asarray(rows["truncated"]).reshape(-1) > 0.5)
    start = takeover_starts(rows["takeover"], ends)
    mc = discounted_future_cost(rows["intervention_cost"], ends, config.gamma)
    out: dict = {
        "int_diag_rows": int(n),
        "int_diag_episodes": int(np.count_nonzero(ends)),
        "int_diag_truncated_episodes": int(np.count_nonzero(ends & (np.asarray(rows["truncated"]).reshape(-1) > 0.5))),
        "int_diag_start_rows": int(np.count_nonzero(start)),
        "q_int_aggregation": config.q_int_aggregation,
    }
    if n:
        action = np.asarray(rows["agent_action"], np.float32).reshape(n, state.act_dim)
        q = _critic_values(config, state.act_dim, state.int_q.params, obs, action)  # (M, N)
        agg = np.asarray(aggregate_members(q, config.q_int_aggregation), np.float64)
        q = np.asarray(q, np.float64)
    else:
        q, agg = np.zeros((2, 0)), np.zeros(0)
    for part, mask in (("start", start), ("all", np.ones(n, bool))):
        out[f"q_int_{part}_member0"] = _mean(q[0][mask])
        out[f"q_int_{part}_member1"] = _mean(q[1][mask])
        out[f"q_int_{part}_min"] = _mean(q.min(axis=0)[mask])
        out[f"q_int_{part}_max"] = _mean(q.max(axis=0)[mask])
        out[f"q_int_{part}_agg"] = _mean(agg[mask])
        out[f"mc_int_cost_{part}"] = _mean(mc[mask])
    return out


@functools.lru_cache(maxsize=None)
def _jitted_critic(config: Any, act_dim: int):
    from haco_jax import train_state as ts

    return jax.jit(ts.networks(config, act_dim)[1].apply)


def _critic_values(config: Any, act_dim: int, params: Any, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
    """``(M, N)`` critic ensemble values at ``(obs (N, O), action (N, A))``: one jitted call on the
    rows zero-padded to ``max(64, 2^ceil(log2 N))`` (padding rows dropped; rows are independent)."""
    n = obs.shape[0]
    size = max(64, 1 << (n - 1).bit_length())
    pad = ((0, size - n), (0, 0))
    q = _jitted_critic(config, act_dim)(params, np.pad(obs, pad), np.pad(action, pad))
    return np.asarray(q)[:, :n]


__all__ = [
    "DEFAULT_MAX_ROWS",
    "DIAGNOSTIC_FIELDS",
    "discounted_future_cost",
    "takeover_starts",
    "recent_episode_indices",
    "intervention_q_diagnostics",
]
