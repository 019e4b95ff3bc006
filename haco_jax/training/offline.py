"""The trainer's offline loop: a learner with ``offline = True`` (CQL, BC) trains on a demo buffer
without stepping the env, through the same :class:`~haco_jax.loop.Trainer` and run folder.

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


def log_row(trainer) -> None:
    """One ``metrics.csv`` row of the offline run so far."""
    trainer.sync_update_metrics()
    c, wall = trainer.counters, trainer.wall_seconds()
    row = {"env_steps": 0, "updates": c.updates, "wall_s": wall, "updates_per_s": c.updates / max(wall, 1e-9)}
    row.update(trainer.last_update_metrics)
    trainer.run_dir.append_metrics(row)
    trainer.run_dir.scalars("train", row, c.updates, skip=("env_steps", "updates"))


def run_offline(trainer, stop_at: int) -> dict:
    """Tick the update schedule until ``stop_at`` ticks, with the evaluations and checkpoints they
    trigger; then :meth:`Trainer.finish` (the frame :func:`haco_jax.training.drive.drive_to_end`).
    Returns the run summary."""
    from haco_jax.training.drive import drive_to_end

    run = trainer.config.run

    def tick() -> None:
        step = trainer.progress_steps() + 1
        trainer.state, done = trainer.schedule.after_step(trainer.state, step)
        trainer.counters.updates += done
        if step == run.total_steps or (run.eval_every and step % run.eval_every == 0):
            log_row(trainer)
        trainer.periodic(step)

    return drive_to_end(trainer, tick, more=lambda: trainer.progress_steps() < stop_at, unit="update")


def offline_summary(trainer, summary: dict) -> dict:
    """``summary`` (:func:`~haco_jax.training.loop_state.run_summary`) of an offline run: no training
    violations (``None``, also in its reports) and the demo buffer it trained on."""
    reports = {k: {**v, "total_safety_violations": None} for k, v in summary["reports"].items()}
    offline = {"demos": trainer.learner.config.demos, "demo_rows": len(trainer.buffer)}
    return {**summary, "total_safety_violations": None, "reports": reports, "offline": offline}
