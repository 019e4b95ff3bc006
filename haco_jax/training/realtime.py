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

import jax
import numpy as np


class BackgroundLearner:
    """Updates the trainer's state in a thread, one batch per update, within the update budget;
    each update goes back through :meth:`~haco_jax.loop.Trainer.receive_update`."""

    def __init__(self, trainer, lock: threading.Lock):
        self.trainer, self.lock = trainer, lock
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.thread = threading.Thread(target=self._loop, name="haco-learner", daemon=True)

    def budget(self) -> int:
        """Updates allowed so far: ``updates_per_step`` per env step after ``learning_starts``."""
        t = self.trainer
        learner = t.learner
        return max(0, t.counters.env_steps - learner.learning_starts + 1) * learner.updates_per_step

    def _loop(self) -> None:
        t = self.trainer
        learner = t.learner
        try:
            while not self.stop.is_set():
                with self.lock:
                    ready = (
                        not t.gate.paused
                        and len(t.buffer) > 0
                        and t.counters.env_steps >= learner.learning_starts
                        and t.counters.updates < self.budget()
                    )
                    rows = (
                        t.buffer.sample_indices(learner.batch_size, t.schedule.sample_rng, learner.takeover_fraction)
                        if ready
                        else None
                    )
                    batch = None if rows is None else learner.gather(t.buffer, rows)
                if batch is None:
                    time.sleep(0.005)
                    continue
                state, metrics = learner.update(t.state, batch)
                jax.block_until_ready(metrics)
                t.receive_update(state, metrics)  # the actor picks the new state up next frame
        except BaseException as err:  # surfaced in the main thread
            self.errors.append(err)

    def warm_up(self) -> None:
        """Compile the update before the person starts driving (the result is discarded)."""
        t = self.trainer
        dummy = t.learner.gather(t.buffer, np.zeros(t.learner.batch_size, np.int64))  # rows of zeros if empty
        jax.block_until_ready(t.learner.update(t.state, dummy)[1])


def run_realtime(trainer, stop_at: int) -> dict:
    """Drive at ``run.policy_hz`` until ``stop_at`` env steps, the person quits, or a signal
    (Ctrl-C, SIGTERM, SIGHUP: deferred to the end of the frame); then ``trainer.finish`` with the
    signal and the frame statistics."""
    from haco_jax.training.signals import graceful_shutdown

    run = trainer.config.run
    period = 1.0 / run.policy_hz
    lock = threading.Lock()
    learner = BackgroundLearner(trainer, lock)
    learner.warm_up()
    frame_times, late_frames, interrupted, signum = [], 0, False, None
    if trainer.carry.obs is None:
        trainer.begin_episode()
    learner.thread.start()
    next_tick = time.perf_counter()
    # Ctrl-C / SIGTERM / SIGHUP take effect between two frames: the step's buffer row is written
    with graceful_shutdown(defer=True) as shutdown:
        try:
            while trainer.counters.env_steps < stop_at and not learner.errors:
                shutdown.raise_if_requested()
                if trainer.gate.quit_requested:
                    interrupted = True
                    break
                if trainer.gate.paused:
                    trainer.gate.poll()
                    trainer.render()
                    time.sleep(period)
                    next_tick = time.perf_counter()
                    continue
                frame_start = time.perf_counter()
                agent_action = trainer.policy_action()
                with lock:
                    row, terminated, truncated, info, _ = trainer.env_step(agent_action)
                    trainer.buffer.add(**row)
                trainer.render(row)
                if terminated or truncated:
                    trainer.end_episode(info)
                    trainer.begin_episode()
                if run.checkpoint_every and trainer.counters.env_steps % run.checkpoint_every == 0:
                    with lock:
                        trainer.save_checkpoint()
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
            learner.stop.set()
            learner.thread.join()
        if learner.errors:
            raise learner.errors[0]
        ft = np.asarray(frame_times) if frame_times else np.zeros(1)
        frame_stats = {
            "policy_hz": run.policy_hz,
            "frame_ms_mean": float(ft.mean() * 1e3),
            "frame_ms_p95": float(np.percentile(ft, 95) * 1e3),
            "frame_ms_max": float(ft.max() * 1e3),
            "late_frames": int(late_frames),
            "updates_per_env_step": trainer.counters.updates / max(trainer.counters.env_steps, 1),
        }
        print(
            "real-time: "
            + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in frame_stats.items())
        )
        done = trainer.counters.env_steps >= run.total_steps
        return trainer.finish(interrupted or not done, signum=signum, frame_stats=frame_stats)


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
