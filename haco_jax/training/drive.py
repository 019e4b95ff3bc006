"""The driver of the trainer's simulated mode (the default: no person at the controls,
single-threaded and deterministic) and of its offline mode, :func:`drive_to_end`: ticks under a
progress bar, SIGTERM / SIGHUP / Ctrl-C turned into an interruption, then the finish
(:meth:`~haco_jax.loop.Trainer.run` passes its steps in; this module never sees the trainer).

The real-time mode (a person at the keyboard / gamepad) has its own driver, :mod:`haco_jax.training.realtime`.
"""

from __future__ import annotations

import signal
from typing import Callable, Optional

#: Env steps (or offline ticks) between refreshes of the progress bar's live numbers.
POSTFIX_EVERY = 50


def drive_to_end(
    run,
    tick: Callable[[], None],
    more: Callable[[], bool],
    progress: Callable[[], int],
    elapsed_s: float,
    finish: Callable[[bool, Optional[int]], dict],
    unit: str,
    start: Optional[Callable[[], None]] = None,
    postfix: Optional[Callable[[], dict]] = None,
) -> dict:
    """Call ``start()`` once (if given), then ``tick()`` while ``more()``, one progress-bar
    ``unit`` a tick (of ``run.total_steps``, from ``progress()``, what it counts; the bar's clock
    starts ``elapsed_s`` back, a resumed run's earlier sessions; ``postfix()`` its live numbers
    every :data:`POSTFIX_EVERY` ticks). A ``KeyboardInterrupt`` (Ctrl-C, SIGTERM, SIGHUP:
    ``signals.RunInterrupted``, taking effect between two ticks) ends the ticks. Then
    ``finish(interrupted, signal number or None)``, still with the signals deferred, where
    ``interrupted``: a signal ended the ticks or ``progress()`` is short of ``run.total_steps`` (a
    run stopped after ``max_steps``); its result (the run summary) is returned. A second Ctrl-C
    (``signals.RunAborted``) propagates at once, without the finish."""
    from haco_jax.training.signals import graceful_shutdown, safe_progress

    bar = safe_progress(run.total_steps, run.name, run.progress, initial=progress(), unit=unit, dynamic_ncols=True)
    if not bar.disable:  # a resumed run's bar counts its earlier sessions' time too (its rate: this one's)
        bar.start_t -= elapsed_s
    signum: Optional[int] = None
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
                if postfix is not None and progress() % POSTFIX_EVERY == 0:
                    bar.set_postfix(postfix(), refresh=False)
        except KeyboardInterrupt as err:
            signum = getattr(err, "signum", signal.SIGINT)
        finally:
            bar.close()
        return finish(signum is not None or progress() < run.total_steps, signum)


def progress_postfix(counters, last_success: float, wall_s: float) -> dict:
    """The progress bar's live numbers: the run's ``counters``, the last periodic test success
    rate and its ``wall_s`` seconds."""
    c = counters
    return {
        "takeover": f"{c.takeover_rate:.2f}", "viol": f"{c.safety_violations:.0f}",
        "test_success": f"{last_success:.2f}", "ep": c.episodes,
        "upd/s": f"{c.updates / max(wall_s, 1e-9):.1f}",
    }  # fmt: skip
