"""Real-time copilot mode of the trainer (``run.realtime``: a person at the keyboard / gamepad).

The policy rate is held in wall-clock time (``run.policy_hz``); gradient updates run in a
background learner thread, so a frame never waits for training. The learner honours the
schedule of simulated mode: it runs at most ``updates_per_step`` updates per env step after
``learning_starts`` (so ``updates_per_step 1`` gives at most one update per env step, however
fast the CPU), and it pauses while the person has paused the drive. The run log and
``summary.json["realtime"]`` report frame-time jitter and updates per env step.
"""

from __future__ import annotations

import signal
import threading
import time
from typing import Callable, Optional

import jax
import numpy as np


class BackgroundLearner:
    """Runs the learner's updates in a thread, one batch per update, within the update budget.

    Args:
        learning: the run's :class:`~haco_jax.training.learning.Learning`: the learner, its
            current state, the buffer and the schedule's sampling RNG the batches are drawn with;
            each update goes back through its ``receive_update`` (without the lock; the actor picks
            the new state up next frame) and is counted in ``counters.updates``.
        counters: the run's :class:`~haco_jax.training.loop_state.Counters` (env steps and
            updates so far: the budget).
        gate: the human gate; no updates while the person has paused the drive.

    ``lock`` is held while a batch is drawn; the actor holds it while it adds rows and checkpoints.
    """

    def __init__(self, learning, counters, gate):
        self.learning, self.counters, self.gate, self.lock = learning, counters, gate, threading.Lock()
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._loop, name="haco-learner", daemon=True)

    def budget(self) -> int:
        """Updates allowed so far: ``updates_per_step`` per env step after ``learning_starts``."""
        learner = self.learning.learner
        return max(0, self.counters.env_steps - learner.learning_starts + 1) * learner.updates_per_step

    def _next_batch(self) -> Optional[dict]:
        """One batch of buffer rows, or ``None`` while no update is due (call under the lock)."""
        learner, buffer, c = self.learning.learner, self.learning.buffer, self.counters
        ready = not self.gate.paused and len(buffer) > 0 and learner.learning_starts <= c.env_steps
        if not ready or c.updates >= self.budget():
            return None
        rows = buffer.sample_indices(learner.batch_size, self.learning.schedule.sample_rng, learner.takeover_fraction)
        return learner.gather(buffer, rows)

    def _loop(self) -> None:
        try:
            while not self.stop.is_set():
                with self.lock:
                    batch = self._next_batch()
                if batch is None:
                    time.sleep(0.005)
                    continue
                state, metrics = self.learning.learner.update(self.learning.state, batch)
                jax.block_until_ready(metrics)
                self.learning.receive_update(state, metrics)  # the actor picks the new state up next frame
                self.counters.updates += 1
        except BaseException as err:  # surfaced in the main thread
            self.errors.append(err)

    def warm_up(self) -> None:
        """Compile the update before the person starts driving (the result is discarded)."""
        learner = self.learning.learner
        dummy = learner.gather(self.learning.buffer, np.zeros(learner.batch_size, np.int64))  # zeros if empty
        jax.block_until_ready(learner.update(self.learning.state, dummy)[1])


def run_realtime(
    run,
    stop_at: int,
    frame: Callable[[threading.Lock], None],
    gate,
    counters,
    learning,
    render: Callable[[], None],
    finish: Callable[..., dict],
    start: Optional[Callable[[], None]] = None,
) -> dict:
    """Drive at ``run.policy_hz`` (``run``: the :class:`~haco_jax.config.RunConfig`) until
    ``stop_at`` env steps, the person quits, or a signal (Ctrl-C, SIGTERM, SIGHUP: deferred to
    the end of the frame), with a :class:`BackgroundLearner` training ``learning`` (the run's
    :class:`~haco_jax.training.learning.Learning`); then ``finish(interrupted, signum=...,
    frame_stats=...)``, whose summary it returns.

    ``frame(lock)`` runs one env step, holding the learner thread's ``lock`` while it touches what
    that thread reads; ``render`` draws the window while the drive is paused, ``start`` (if given)
    begins the first episode; ``gate`` is polled for pause and quit, ``counters`` give the steps.
    """
    from haco_jax.training.signals import graceful_shutdown

    period = 1.0 / run.policy_hz
    background = BackgroundLearner(learning, counters, gate)
    background.warm_up()
    frame_times, late_frames, interrupted, signum = [], 0, False, None
    if start is not None:
        start()
    background.thread.start()
    next_tick = time.perf_counter()
    # Ctrl-C / SIGTERM / SIGHUP take effect between two frames: the step's buffer row is written
    with graceful_shutdown(defer=True) as shutdown:
        try:
            while counters.env_steps < stop_at and not background.errors:
                shutdown.raise_if_requested()
                if gate.quit_requested:
                    interrupted = True
                    break
                if gate.paused:
                    gate.poll()
                    render()
                    time.sleep(period)
                    next_tick = time.perf_counter()
                    continue
                frame_start = time.perf_counter()
                frame(background.lock)
                frame_times.append(time.perf_counter() - frame_start)
                next_tick += period
                delay = next_tick - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    late_frames += 1
                    next_tick = time.perf_counter()
        except KeyboardInterrupt as err:  # Ctrl-C, SIGTERM, SIGHUP (a second Ctrl-C: RunAborted, not caught)
            interrupted = True
            signum = getattr(err, "signum", signal.SIGINT)
        finally:
            background.stop.set()
            background.thread.join()
        if background.errors:
            raise background.errors[0]
        stats = frame_stats(run.policy_hz, frame_times, late_frames, counters)
        print(
            "real-time: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in stats.items())
        )
        done = counters.env_steps >= run.total_steps
        return finish(interrupted or not done, signum=signum, frame_stats=stats)


def frame_stats(policy_hz: float, frame_times: list, late_frames: int, counters) -> dict:
    """``summary.json["realtime"]``: the frame times (ms; mean, p95, max) of ``frame_times``
    (seconds), the frames that ran late, the updates per env step of ``counters``."""
    ft = np.asarray(frame_times) if frame_times else np.zeros(1)
    return {
        "policy_hz": policy_hz,
        "frame_ms_mean": float(ft.mean() * 1e3),
        "frame_ms_p95": float(np.percentile(ft, 95) * 1e3),
        "frame_ms_max": float(ft.max() * 1e3),
        "late_frames": int(late_frames),
        "updates_per_env_step": counters.updates / max(counters.env_steps, 1),
    }


def render(window, env, counters, gate, row=None):
    """Draw ``env``'s frame in the driving ``window`` (``None``: a new
    :class:`~haco_jax.human.display.DrivingWindow`, returned) with the HUD: the run's
    ``counters``, the ``gate``'s pause and status, whether the step's buffer ``row`` was a
    takeover. Returns the window."""
    from haco_jax.human.display import DrivingWindow, HudState

    c = counters
    window = DrivingWindow() if window is None else window
    window.render(
        env.render(),
        HudState(
            step=c.env_steps,
            episode=c.episodes + 1,
            takeover=bool(row["takeover"]) if row else False,
            takeover_rate=c.takeover_rate,
            episode_takeover_rate=c.ep_takeover_steps / max(c.ep_steps, 1),
            episode_cost=c.ep_intervention_cost,
            total_cost=c.intervention_cost,
            safety_violations=c.safety_violations,
            successes=c.successes,
            paused=gate.paused,
            status_message=gate.status_message,
            extra={"updates": c.updates},
        ),
    )
    return window
