"""Intervention cost functions (pure numpy).

Both take ``agent_action`` a_n and ``human_action`` a_h, array-likes of shape (2,)
(``[acceleration, steering]``), and return a Python float. The gate applies them only at the
first step of a takeover (Algorithm 1, lines 11-14); they know nothing about that rule.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

CostFn = Callable[[np.ndarray, np.ndarray], float]

#: Norms below this count as a zero action; the cosine cost is then defined as 0.
ZERO_NORM_EPS = 1e-6


def cosine_cost(agent_action, human_action) -> float:
    """``1 - cos(a_n, a_h)`` (paper Eq. 4), in [0, 2].

    Both actions are clipped to [-1, 1] first (the env's action box). If either clipped action has
    norm < ``ZERO_NORM_EPS`` the angle is undefined and the cost is 0.
    """
    a_n = np.clip(np.asarray(agent_action, dtype=np.float64).reshape(-1), -1.0, 1.0)
    a_h = np.clip(np.asarray(human_action, dtype=np.float64).reshape(-1), -1.0, 1.0)
    if a_n.shape != a_h.shape:
        raise ValueError(f"action shapes differ: {a_n.shape} vs {a_h.shape}")
    nn, nh = float(np.linalg.norm(a_n)), float(np.linalg.norm(a_h))
    if nn < ZERO_NORM_EPS or nh < ZERO_NORM_EPS:
        return 0.0
    cos = float(np.dot(a_n, a_h)) / (nn * nh)
    return float(1.0 - np.clip(cos, -1.0, 1.0))


def constant_cost(agent_action=None, human_action=None) -> float:
    """Constant +1 per takeover start (ablation (b)); the actions are ignored."""
    return 1.0


_COST_FNS: dict[str, CostFn] = {"cosine": cosine_cost, "constant": constant_cost}


def get_cost_fn(name: str) -> CostFn:
    """Look up a cost function by name (``"cosine"`` | ``"constant"``)."""
    try:
        return _COST_FNS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown cost_fn {name!r}: expected one of {tuple(_COST_FNS)}") from None


__all__ = ["cosine_cost", "constant_cost", "get_cost_fn", "CostFn", "ZERO_NORM_EPS"]
