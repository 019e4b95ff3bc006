"""The trainer's simulated mode (the default: no person at the controls, single-threaded and
deterministic), :func:`run_simulated`, and the frame it shares with the offline loop
(:func:`haco_jax.training.offline.run_offline`), :func:`drive_to_end`: a progress bar, SIGTERM / SIGHUP /
Ctrl-C turned into an interruption, then :meth:`~haco_jax.loop.Trainer.finish`.

The real-time mode (a person at the keyboard / gamepad) has its own driver, :mod:`haco_jax.training.realtime`.
"""

from __future__ import annotations

import signal
from typing import Callable, Optional

#: Env steps (or offline ticks) between refreshes of the progress bar's live numbers.
POSTFIX_EVERY = 50


def drive_to_end(
    trainer,
    tick: Callable[[], None],
    more: Callable[[], bool],
    unit: str,
    start: Optional[Callable[[], None]] = None,
    postfix: Optional[Callable[[], dict]] = None,
) -> dict:
    """Call ``start()`` once (if given), then ``tick()`` while ``more()``, one progress-bar
    ``unit`` a tick (``postfix()`` its live numbers every :data:`POSTFIX_EVERY` ticks); a
    ``KeyboardInterrupt`` (Ctrl-C, SIGTERM, SIGHUP: ``signals.RunInterrupted``, taking effect
    between two ticks) ends the ticks and sets ``trainer.interrupt_signal`` to its number. Then
    ``trainer.finish``, as an interruption unless ``run.total_steps`` is reached (counted by
    :meth:`~haco_jax.loop.Trainer.progress_steps`). A second Ctrl-C (``signals.RunAborted``)
    propagates at once, without the finish. Returns the run summary."""
    from haco_jax.training.signals import graceful_shutdown, safe_progress

    run = trainer.config.run
    initial = trainer.progress_steps()
    bar = safe_progress(run.total_steps, run.name, run.progress, initial=initial, unit=unit, dynamic_ncols=True)
    if not bar.disable:  # a resumed run's bar counts its earlier sessions' time too (its rate: this one's)
        bar.start_t -= trainer.wall_seconds()
    interrupted = False
    # Ctrl-C / SIGTERM / SIGHUP take effect between ticks, where the run's state is whole (resume is exact)
    with graceful_shutdown(defer=True) as shutdown:
        try:
            if start is not None:
                start()
            shutdown.raise_if_requested()
            while more():
                tick()
                shutdown.raise_if_requested()
                bar.update(1)
                if postfix is not None and trainer.progress_steps() % POSTFIX_EVERY == 0:
                    bar.set_postfix(postfix(), refresh=False)
        except KeyboardInterrupt as err:
            interrupted = True
            trainer.interrupt_signal = getattr(err, "signum", signal.SIGINT)
        finally:
            bar.close()
        return trainer.finish(interrupted or trainer.progress_steps() < run.total_steps)


def run_simulated(trainer, stop_at: int) -> dict:
    """Env steps (:meth:`~haco_jax.loop.Trainer.step_once`, with the updates and evaluations they
    trigger) until ``stop_at`` env steps or the gate asks to quit; then ``trainer.finish``.
    Returns the run summary."""
    return drive_to_end(
        trainer,
        tick=lambda: trainer.step_once(),
        more=lambda: trainer.counters.env_steps < stop_at and not trainer.gate.quit_requested,
        unit="step",
        start=trainer.begin_episode if trainer.obs is None else None,
        postfix=lambda: progress_postfix(trainer),
    )


def progress_postfix(trainer) -> dict:
    """The progress bar's live numbers."""
    c = trainer.counters
    return {
        "takeover": f"{c.takeover_rate:.2f}", "viol": f"{c.safety_violations:.0f}",
        "test_success": f"{trainer.evals.last_success():.2f}", "ep": c.episodes,
        "upd/s": f"{c.updates / max(trainer.wall_seconds(), 1e-9):.1f}",
    }  # fmt: skip
