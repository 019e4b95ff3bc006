"""Per-update diagnostics in TensorBoard at a configurable rate (``run.tb_update_every``).

Each time the run's update count crosses a multiple of ``tb_update_every`` (0 = off), the
trainer's last update metrics are pulled from the device once and written at step = updates:

* ``update/<metric>``: every metric of the learner's update (the last of a block), e.g. for
  HACO ``update/proxy_q/q_behavior``, ``update/proxy_q/target``, ``update/policy/q`` (Q values),
  ``update/int_q/q_agent`` and ``update/int_q/target`` (Q_int and its TD target),
  ``update/alpha/value``, ``update/takeover_fraction`` (of the batch) and, with gradient
  clipping on, ``update/grad_norm/<net>`` (pre-clip); ``update/env_steps`` maps updates to env
  steps;
* ``update_int_q/<entry>``: the learner's diagnostics (:meth:`haco_jax.learners.Learner.diagnostics`;
  HACO: Q_int next to its Monte-Carlo discounted intervention cost, :mod:`haco_jax.evaluation.diagnostics`)
  on the complete training episodes that ended since the previous write (their count is
  ``update_int_q/int_diag_episodes``), where any exists; methods without diagnostics write none.

Between writes nothing is read back, so the training loop's dispatch is unchanged. Simulated
mode only: the real-time mode's learner thread (:mod:`haco_jax.training.realtime`) writes none.
"""

from __future__ import annotations

from typing import Callable

from haco_jax.training.schedule import last_values

PREFIX = "update"
DIAG_PREFIX = "update_int_q"


def due(every: int, before: int, after: int) -> bool:
    """Whether updates ``before -> after`` cross a multiple of ``every`` (never when ``every`` is 0)."""
    return bool(every) and after // every > before // every


def log_updates(run_dir, every: int, updates_before: int, counters, metrics, diagnostics: Callable[[], dict]) -> bool:
    """Write to ``run_dir``'s TensorBoard the last update ``metrics`` (device arrays, read back
    only now) and ``diagnostics()``'s entries (the learner's, on the training episodes since the
    previous write) if the updates ``updates_before -> counters.updates`` cross a multiple of
    ``every``; returns whether it wrote."""
    updates = counters.updates
    if run_dir.tb is None or metrics is None or not due(every, updates_before, updates):
        return False
    run_dir.scalars(PREFIX, {**last_values(metrics), "env_steps": counters.env_steps}, updates)
    try:  # a failing diagnostic is a warning, never a lost run
        diag = diagnostics()
    except Exception as err:
        print(f"warning: update diagnostics failed: {err!r}")
        diag = {}
    run_dir.scalars(DIAG_PREFIX, {k: v for k, v in diag.items() if v is not None}, updates)
    return True


__all__ = ["DIAG_PREFIX", "PREFIX", "due", "last_values", "log_updates"]
