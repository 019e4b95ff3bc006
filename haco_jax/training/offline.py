"""The trainer's offline mode: a learner with ``offline = True`` (CQL, BC) trains on a demo buffer
without stepping the env, through the same :class:`~haco_jax.loop.Trainer` and run folder (its
tick: :meth:`~haco_jax.loop.Trainer.update_tick`, driven by
:func:`haco_jax.training.drive.drive_to_end`); here its ``metrics.csv`` row and its summary.

* The buffer is the demo file (:func:`haco_jax.buffer.load_demos`, the learner's ``initial_buffer``); it is not
  copied into checkpoints (a resume reloads it from the same path).
* ``run.total_steps`` counts **gradient steps**: the loop ticks the update schedule
  (:class:`~haco_jax.training.schedule.UpdateScheduler`, one update per tick from the first, in blocks of
  ``update_block``) instead of env steps; ``run.eval_every``, ``run.checkpoint_every`` and
  ``run.report_at`` are in ticks too (:meth:`Trainer.progress_steps`). As online, updates owed at
  the end that do not fill a block are not run: pick ``total_steps`` a multiple of it.
* ``metrics.csv`` gets one row per ``run.eval_every`` ticks and one at the end (no episodes:
  ``env_steps`` 0, ``updates``, wall-clock and the learner's metrics); evaluation on the test
  split is as online. ``summary.json`` reports ``env_steps`` 0, ``total_safety_violations``
  ``null`` (no training interaction, the paper's "-"; so do its ``reports``) and ``offline``:
  the demo path and its row count.
"""

from __future__ import annotations


def log_row(run_dir, counters, wall_s: float, update_metrics: dict) -> None:
    """One ``metrics.csv`` row (and TensorBoard ``train/*``) of the offline run so far: its
    ``counters``, ``wall_s`` seconds and the last ``update_metrics``."""
    c = counters
    row = {"env_steps": 0, "updates": c.updates, "wall_s": wall_s, "updates_per_s": c.updates / max(wall_s, 1e-9)}
    row.update(update_metrics)
    run_dir.append_metrics(row)
    run_dir.scalars("train", row, c.updates, skip=("env_steps", "updates"))


def offline_summary(summary: dict, demos: str, demo_rows: int) -> dict:
    """``summary`` (:func:`~haco_jax.training.loop_state.run_summary`) of an offline run: no training
    violations (``None``, also in its reports) and the demo buffer it trained on (path, rows)."""
    reports = {k: {**v, "total_safety_violations": None} for k, v in summary["reports"].items()}
    offline = {"demos": demos, "demo_rows": int(demo_rows)}
    return {**summary, "total_safety_violations": None, "reports": reports, "offline": offline}
