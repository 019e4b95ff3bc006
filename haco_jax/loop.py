"""The one training loop (docs/design.md §2): policy -> human gate -> env.step -> cost -> buffer -> update.

:class:`Trainer` drives one run of any learner (:mod:`haco_jax.learners`: HACO, SAC-RS,
HG-DAgger, IWR, PPO-RS, PPO-Lag, SAC-Lag; CQL offline, :mod:`haco_jax.training.offline`) with any gate
(:mod:`haco_jax.human`; ``NullGate`` when the agent drives alone) and owns its run folder
(:mod:`haco_jax.runs.folder`: ``config.json``, ``metrics.csv``, ``eval.json``,
``summary.json``, TensorBoard, ``curves.png``, ``checkpoints/<step>/``, ``policy.msgpack``,
HACO's ``critics.msgpack``).

Simulated mode (default; single-threaded and deterministic): after ``learning_starts`` env
steps, ``updates_per_step`` updates per env step, in blocks of ``update_block`` (``K``): one
jitted ``update_many`` (a ``lax.scan``) every ``K`` env steps. The ``K`` batches of a block are
drawn right after the previous block is dispatched, so they miss the last ``K`` env steps'
transitions, and the policy acts with parameters at most ``K - 1`` env steps old. On-policy
learners (PPO-RS, PPO-Lag) update once every rollout on exactly its rows
(:class:`~haco_jax.training.schedule.OnPolicyScheduler`). The driver of this mode (progress bar, signals,
finish) is :mod:`haco_jax.training.drive`.

The trainer owns its carry: :meth:`Trainer.state_dict` is the
:class:`~haco_jax.training.loop_state.LoopState` a checkpoint holds beside the train state and the
buffer, :meth:`Trainer.load_state_dict` puts one back; only this module assigns the trainer's
fields (the real-time learner thread hands its updates back through :meth:`Trainer.receive_update`).
Resume (``Trainer(..., resume=True)``, :mod:`haco_jax.training.resume`) continues from the newest
intact checkpoint and reproduces exactly the metrics an uninterrupted run would have. Real-time mode
(``run.realtime``, a person at the keyboard / gamepad) is :mod:`haco_jax.training.realtime`. SIGTERM,
SIGHUP and Ctrl-C end a run like an interruption, at the end of a step: checkpoint, summary and
policy are saved (the exit status of each: :mod:`haco_jax.exit_codes`).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Optional

import jax
import numpy as np

from haco_jax.buffer import buffer_row
from haco_jax.config import ExperimentConfig
from haco_jax.learners import Learner, make_learner
from haco_jax.runs.folder import RunDir
from haco_jax.runs.policy_file import CRITICS_FILE, POLICY_FILE, env_config_of, has_critics, save_critics, save_policy
from haco_jax.training import drive, offline, tb_updates
from haco_jax.training import resume as resume_lib
from haco_jax.training.eval_log import EvalLog
from haco_jax.training.loop_state import METRIC_COLUMNS, Counters, EpisodeStart, LoopState, episode_seed, run_summary
from haco_jax.training.schedule import make_scheduler


class Trainer:
    """One training run (see the module docstring).

    Args:
        config: the full experiment config (``config.json`` is written from it).
        env, eval_env: gymnasium envs with ``Box(-1, 1, (A,))`` actions. Default: SafeDriving with
            ``config.env`` on the train / test split.
        gate: a :class:`~haco_jax.human.gate.HumanGate`; default from ``config.gate``.
        learner: default :func:`haco_jax.learners.make_learner` of ``config``.
        run_dir: output folder (default ``<run.run_root>/<run.name>``).
        resume: continue from the newest intact checkpoint in ``run_dir``.
        window: a :class:`~haco_jax.human.display.DrivingWindow` (created on demand).
    """

    def __init__(
        self,
        config: ExperimentConfig,
        env=None,
        eval_env=None,
        gate=None,
        run_dir: Optional[str] = None,
        resume: bool = False,
        window=None,
        learner: Optional[Learner] = None,
    ):
        self.config = config
        run = config.run
        self.learner = learner or make_learner(config)
        self.metric_columns = list(METRIC_COLUMNS) + list(self.learner.metric_keys)
        self.run_dir = RunDir(run_dir or os.path.join(run.run_root, run.name), self.metric_columns, resume)
        self.run_dir.lock()
        try:
            frames = "rgb_array" if run.realtime or run.render else None
            self.env = env if env is not None else default_env(config, "train", frames)
            self.eval_env = eval_env if eval_env is not None else default_env(config, "test", None)
            self.gate = gate if gate is not None else default_gate(config)
            self.window = window
            self.obs_dim = int(np.prod(self.env.observation_space.shape))
            self.act_dim = int(np.prod(self.env.action_space.shape))
            self.state = self.learner.create(self.obs_dim, self.act_dim, seed=run.seed)
            self.buffer = self.learner.initial_buffer(self.obs_dim, self.act_dim, run.total_steps)
            self.schedule = make_scheduler(self.learner, self.buffer, run.seed)
            self.evals = EvalLog(self.run_dir)
            self.act_key = jax.random.PRNGKey(run.seed + 1)
            self.counters = Counters()
            self.interrupt_signal: Optional[int] = None  # the signal that ended run(), if one did
            self.last_update_metrics: dict = {}
            self.frame_stats: dict = {}
            self.episode_start = None
            self.obs = None
            self._wall_start, self._wall_offset = time.perf_counter(), 0.0
            if resume:  # writes nothing until the resume is accepted (opens TensorBoard then)
                self._resume()
            else:
                if run.tensorboard:
                    self.run_dir.open_tensorboard()
                self.state = self.learner.warm_start(self.state, run.seed)
                self.run_dir.write_config(config.to_dict())
                self.run_dir.start_metrics()
        except BaseException:
            self.run_dir.close()
            raise

    # ------------------------------------------------------------------------------ one step
    def begin_episode(self) -> None:
        seed = episode_seed(self.config.run.seed, self.counters.episodes)
        self.obs, _ = self.env.reset(seed=seed)
        self.gate.reset(self.env)
        self.counters.start_episode()
        self.episode_start = resume_lib.episode_start(
            seed, self.buffer.total_added, self.counters, self.gate, self.config.run.realtime
        )

    def end_episode(self, info: dict) -> None:
        self.sync_update_metrics()
        row = self.counters.end_episode(info, self.wall_seconds())
        row.update(self.last_update_metrics)
        self.run_dir.append_metrics(row)
        self.run_dir.scalars("train", row, self.counters.env_steps, skip=("episode", "env_steps"))

    def policy_action(self) -> np.ndarray:
        action, self.act_key = self.learner.act(self.state, self.obs, self.act_key)
        return np.asarray(action, np.float32)

    def env_step(self, agent_action: np.ndarray):
        """Gate + env step + bookkeeping; returns (buffer row, terminated, truncated, info, decision)."""
        decision = self.gate.step(self.obs, agent_action, self.env)
        executed = decision.human_action if decision.takeover else agent_action
        next_obs, reward, terminated, truncated, info = self.env.step(executed)
        env_cost = float(info.get("cost", 0.0))
        row = buffer_row(self.obs, agent_action, executed, decision, next_obs, terminated, truncated, reward, env_cost)
        self.counters.record_step(decision, reward, env_cost)
        self.obs = next_obs
        return row, terminated, truncated, info, decision

    def train_after_step(self) -> None:
        before = self.counters.updates
        self.state, done = self.schedule.after_step(self.state, self.counters.env_steps)
        self.counters.updates += done
        if done:  # run.tb_update_every
            window = max(1, self.config.run.tb_update_every // max(self.learner.updates_per_step, 1))
            tb_updates.log_updates(
                self.run_dir, self.config.run.tb_update_every, before, self.counters, self.schedule.metrics,
                lambda: self.learner.diagnostics(self.state, self.buffer, self.buffer.total_added - window),
            )  # fmt: skip

    def update_tick(self) -> None:
        """One tick of the offline loop: the update schedule at the next tick (no env step), the
        metrics row and the evaluations and checkpoints it triggers."""
        step = self.progress_steps() + 1
        self.state, done = self.schedule.after_step(self.state, step)
        self.counters.updates += done
        run = self.config.run
        if step == run.total_steps or (run.eval_every and step % run.eval_every == 0):
            self.sync_update_metrics()
            offline.log_row(self.run_dir, self.counters, self.wall_seconds(), self.last_update_metrics)
        self.periodic(step)

    def receive_update(self, state, metrics) -> None:
        """The real-time learner thread's one place to hand back an update (under its lock):
        the new state (the actor picks it up next frame), its metrics, one update more."""
        self.state = state  # atomic reference swap
        self.schedule.metrics = metrics
        self.counters.updates += 1

    def sync_update_metrics(self) -> None:
        self.last_update_metrics = self.schedule.last_metrics() or self.last_update_metrics

    # ------------------------------------------------------------------------------ running
    def wall_seconds(self) -> float:
        """Wall-clock seconds of the run, over all its sessions."""
        return self._wall_offset + time.perf_counter() - self._wall_start

    def set_elapsed(self, seconds: float) -> None:
        """Count ``seconds`` of earlier sessions (a resumed run) in :meth:`wall_seconds`."""
        self._wall_offset, self._wall_start = float(seconds), time.perf_counter()

    def progress_steps(self) -> int:
        """What ``run.total_steps`` counts: env steps; offline, update ticks (updates done + owed)."""
        if self.learner.offline:
            return self.counters.updates + self.schedule.pending_updates
        return self.counters.env_steps

    def run(self, max_steps: Optional[int] = None) -> dict:
        """Train until ``run.total_steps`` env steps (gradient steps offline; or ``max_steps``
        more in this call, which then saves as an interruption would). Returns the run summary."""
        run = self.config.run
        stop_at = run.total_steps if max_steps is None else min(run.total_steps, self.progress_steps() + max_steps)
        if run.realtime and not self.learner.offline:
            from haco_jax.training.realtime import run_realtime

            return run_realtime(self, stop_at)
        offline = self.learner.offline

        def more() -> bool:
            if offline:
                return self.progress_steps() < stop_at
            return self.counters.env_steps < stop_at and not self.gate.quit_requested

        def postfix() -> dict:
            return drive.progress_postfix(self.counters, self.evals.last_success(), self.wall_seconds())

        def finish(signum: Optional[int]) -> dict:
            return self.finish(signum is not None or self.progress_steps() < run.total_steps, signum)

        tick = self.update_tick if offline else self.step_once
        start = self.begin_episode if not offline and self.obs is None else None
        return drive.drive_to_end(
            run, tick, more, self.progress_steps, self.wall_seconds(), finish,
            unit="update" if offline else "step", start=start, postfix=None if offline else postfix,
        )  # fmt: skip

    def step_once(self) -> None:
        """One env step of the simulated loop, with the updates and evaluations it triggers."""
        row, terminated, truncated, info, _ = self.env_step(self.policy_action())
        self.buffer.add(**row)
        self.train_after_step()
        if self.window is not None or self.config.run.render:
            self.render(row)
        if terminated or truncated:
            self.end_episode(info)
            self.begin_episode()
        self.periodic()

    def periodic(self, steps: Optional[int] = None) -> None:
        run, steps = self.config.run, self.counters.env_steps if steps is None else steps
        if run.eval_every and steps % run.eval_every == 0:
            self.evaluate(run.eval_episodes)
        if steps in run.report_at and steps < run.total_steps and run.final_eval_episodes:
            self.evaluate(run.final_eval_episodes, kind="report")
        if run.checkpoint_every and steps % run.checkpoint_every == 0:
            self.save_checkpoint()

    def evaluate(self, episodes: int, kind: str = "periodic") -> dict:
        """The deterministic policy on ``episodes`` test scenes, with the learner's diagnostics of
        the training episodes since the last periodic evaluation (:class:`EvalLog`)."""
        window = self.config.run.eval_every or self.buffer.total_added
        since = self.buffer.total_added - window
        return self.evals.evaluate(
            self.learner.policy(self.state), self.eval_env, episodes, self.counters,
            lambda: self.learner.diagnostics(self.state, self.buffer, since), kind, self.progress_steps(),
        )  # fmt: skip

    # ------------------------------------------------------------------------------ finishing
    def finish(self, interrupted: bool, signum: Optional[int] = None, frame_stats: Optional[dict] = None) -> dict:
        """Final evaluation (unless interrupted), checkpoint, policy file, summary and plots; the
        signal that ended the run (``signum``) and real-time mode's ``frame_stats`` are recorded."""
        if signum is not None:
            self.interrupt_signal = signum
        if frame_stats is not None:
            self.frame_stats = frame_stats
        run = self.config.run
        self.sync_update_metrics()
        if not interrupted and run.final_eval_episodes and self.evals.final is None:
            self.evaluate(run.final_eval_episodes, kind="final")
            self.evals.report_final_at(run.report_at, self.progress_steps(), self.counters)
        self.save_checkpoint()
        meta = {"env_steps": self.counters.env_steps, "updates": self.counters.updates, "interrupted": interrupted}
        save_policy(self.run_dir.file(POLICY_FILE), self.state, self.learner.method, env_config_of(self.env), meta)
        if has_critics(self.state):  # haco plot --q-map on a run folder without checkpoints
            save_critics(self.run_dir.file(CRITICS_FILE), self.state, self.learner.method, meta)
        summary = self.summary(interrupted)
        self.run_dir.write_summary(summary)
        self.run_dir.flush()
        self.run_dir.plot()
        return summary

    def summary(self, interrupted: bool = False) -> dict:
        c, evals = self.counters, self.evals
        summary = run_summary(
            c, self.learner.method, evals.final, evals.reports, self.wall_seconds(), interrupted, self.frame_stats
        )
        if self.learner.offline:
            return offline.offline_summary(summary, self.learner.config.demos, len(self.buffer))
        return summary

    def close(self) -> None:
        self.gate.close()
        if self.window is not None:
            self.window.close()
        for env in (self.env, self.eval_env):
            try:
                env.close()
            except Exception:
                pass
        self.run_dir.close()

    def render(self, row: Optional[dict] = None) -> None:
        """Draw the driving window with the HUD (the window made on first use)."""
        from haco_jax.human.display import DrivingWindow
        from haco_jax.training.realtime import render

        if self.window is None:
            self.window = DrivingWindow()
        render(self.window, self.env, self.counters, self.gate, row)

    # ------------------------------------------------------------------------------ the carry
    def state_dict(self) -> LoopState:
        """The loop's carry: everything a checkpoint holds beside the train state and the buffer."""
        return LoopState(
            counters=dataclasses.asdict(self.counters),
            episode=dataclasses.asdict(self.episode_start) if self.episode_start else {},
            act_key=np.asarray(self.act_key).tolist(),
            sample_rng=self.schedule.sample_rng.bit_generator.state,
            pending_updates=self.schedule.pending_updates,
            metrics_rows=self.run_dir.metrics_rows,
            last_update_metrics=self.last_update_metrics,
            eval_history=self.evals.history,
            reports=self.evals.reports,
            wall_s=self.wall_seconds(),
        )

    def load_state_dict(self, carry: LoopState, arrays: dict) -> None:
        """Put back a checkpoint's carry and its ``arrays`` (the buffer, unless offline: the demo
        buffer this trainer loaded; the prefetched update block's rows)."""
        if not self.learner.offline:
            self.buffer = self.schedule.buffer = resume_lib.buffer_from_arrays(arrays, self.buffer.capacity)
        self.counters = Counters(**carry.counters)
        if resume_lib.PREFETCH in arrays:
            self.schedule.prefetched = self.schedule.draw(np.asarray(arrays[resume_lib.PREFETCH]))
        self.act_key = jax.numpy.asarray(np.asarray(carry.act_key, np.uint32))
        self.schedule.sample_rng.bit_generator.state = carry.sample_rng
        self.schedule.pending_updates = int(carry.pending_updates)
        self.last_update_metrics = dict(carry.last_update_metrics)
        self.evals.history, self.evals.reports = list(carry.eval_history), dict(carry.reports)
        self.set_elapsed(float(carry.wall_s))

    def save_checkpoint(self) -> None:
        """Checkpoint the train state, the buffer (not an offline learner's demo file) and the carry."""
        arrays = {} if self.learner.offline else self.buffer.state_arrays(prefix=resume_lib.BUFFER_PREFIX)
        if self.schedule.prefetched is not None:
            arrays[resume_lib.PREFETCH] = np.asarray(self.schedule.prefetched[0])
        keep = self.config.run.keep_checkpoints
        resume_lib.save_checkpoint(self.run_dir, keep, self.progress_steps(), self.state, self.state_dict(), arrays)

    def _resume(self) -> None:
        """Continue from the newest intact checkpoint (:mod:`haco_jax.training.resume`): first
        everything in memory (settings checked, checkpoint restored, the current episode
        replayed), then, once nothing can refuse it any more, the run folder's files."""
        saved, restored = resume_lib.restore(self.run_dir, self.config, self.state)
        if restored is None:  # stopped before its first save: nothing to keep
            print(f"resume: no checkpoint in {self.run_dir.path}; starting the run from its beginning")
            resume_lib.open_outputs(self.run_dir, self.config)
            self.run_dir.write_config(self.config.to_dict())
            self.run_dir.start_metrics()
            return
        self.state = restored.state
        self.load_state_dict(restored.carry, restored.arrays)
        snapshot = EpisodeStart(**restored.carry.episode) if restored.carry.episode else None
        replay = not self.learner.offline and snapshot is not None and snapshot.gate is not None
        if replay and getattr(self.gate, "replayable", False):
            try:
                self._replay_episode(snapshot)
            except resume_lib.ResumeError as err:
                changes = resume_lib.config_changes(saved, self.config.to_dict())
                raise resume_lib.ResumeError(f"{err}; {resume_lib.how_to_continue(changes)}") from None
        else:
            replay = False
        resume_lib.accept(self.run_dir, self.config, saved, self.counters.env_steps, restored.carry.metrics_rows)
        self.evals.write()
        if not self.learner.offline and not replay:
            # a person's gate cannot be replayed: keep the data, record the cut episode, start afresh
            if self.counters.ep_steps:
                self.end_episode({"interrupted": True})
            self.begin_episode()

    def _replay_episode(self, snapshot: EpisodeStart) -> None:
        """Rebuild the env and gate state mid-episode by replaying the stored steps."""
        saved = self.counters
        self.counters = Counters(**snapshot.counters)
        self.obs, _ = self.env.reset(seed=snapshot.seed)
        self.gate.reset(self.env)
        self.gate.load_state_dict(snapshot.gate)
        self.episode_start = snapshot
        buffer, first = self.buffer, snapshot.start_row
        if buffer.total_added - first > buffer.capacity:
            raise resume_lib.ResumeError("the current episode is longer than the buffer; cannot replay it")
        for row in range(first, buffer.total_added):
            stored = {k: v[row % buffer.capacity] for k, v in buffer.data.items()}
            if not np.allclose(stored["obs"], self.obs, atol=1e-6):
                raise resume_lib.ResumeError(f"resume replay diverged at buffer row {row}: observation differs")
            *_, decision = self.env_step(stored["agent_action"])
            if bool(decision.takeover) != bool(stored["takeover"]):
                raise resume_lib.ResumeError(f"resume replay diverged at buffer row {row}: takeover differs")
        # the replayed steps are already in the cumulative counters that were saved
        self.counters = dataclasses.replace(saved, **self.counters.episode_part())


# ---------------------------------------------------------------------------------- helpers
def default_env(config: ExperimentConfig, split: str, render_mode):
    """SafeDriving with ``config.env`` on ``split``."""
    from haco_jax.envs import make_env

    return make_env(dataclasses.replace(config.env, split=split), render_mode=render_mode)


def default_gate(config: ExperimentConfig):
    """The gate of ``config.gate`` (the simulated human priced by ``haco.cost_fn`` and seeded by
    ``run.seed``; ``NullGate`` for kind ``none``)."""
    from haco_jax.human import make_gate

    if config.gate.kind == "none":
        return make_gate(config.gate)
    kwargs = {"cost_fn": config.haco.cost_fn}
    if config.gate.kind == "simulated":
        kwargs["seed"] = config.run.seed
    return make_gate(config.gate, **kwargs)
