"""The HACO actor loop (DESIGN §2): policy -> human gate -> env.step -> cost -> buffer -> update.

:class:`Trainer` drives one run and owns its outputs under ``runs/<name>/``:
``config.json``, ``metrics.csv`` (one row per episode), ``eval.json`` (periodic and final test
evaluations), TensorBoard events (``tb/``), checkpoints (``checkpoints/<step>/``: train state,
loop counters and the replay buffer), PNG curves (``curves.png``), ``summary.json`` and the final
actor, ``policy.msgpack`` (:mod:`haco_jax.policy_file`; ``haco eval --policy``).

Two modes:

* **simulated** (default): as fast as possible, single-threaded and deterministic. After
  ``learning_starts``, ``updates_per_step`` updates per env step, run in blocks of
  ``update_block`` (``K``) updates: one jitted ``update_many`` (a ``lax.scan``) every ``K``
  env steps. The lag this introduces: the ``K`` batches of a block are drawn at the same env
  step, and they are drawn right after the previous block is dispatched (with async dispatch,
  while it runs on the device; the ``haco`` CLI dispatches inline on the CPU, where this measured
  no slower), so they miss the transitions of the last ``K`` env steps; the policy acts with parameters at most ``K - 1`` env steps old. ``update_block 1`` is
  one update per env step (its batch still drawn one step ahead, during the previous update).
  ``Trainer(..., resume=True)`` continues from the latest checkpoint and
  reproduces exactly the metrics an uninterrupted run would have: the checkpoint stores the
  gate as it was at the start of the current episode, and resuming replays that episode's
  stored steps through the env and gate before going on.
* **real time** (``run.realtime``, a person at the keyboard / gamepad): the policy rate is held
  in wall-clock time, gradient updates run in a background thread so that a frame never waits
  for training, and the run log reports frame-time jitter and updates per env step.
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import json
import os
import pickle
import threading
import time
from typing import Any, Optional

import jax
import numpy as np

from haco_jax import diagnostics
from haco_jax import train_state as ts
from haco_jax.buffer import ReplayBuffer
from haco_jax.checkpoint import Checkpointer
from haco_jax.config import ExperimentConfig
from haco_jax.evaluate import TEST_KEYS, episode_collisions, evaluate, haco_policy
from haco_jax.policy_file import POLICY_FILE, env_config_of, save_policy

METRIC_COLUMNS = (
    "episode", "env_steps", "length", "return", "env_cost", "arrived", "crashed", "collisions",
    "out_of_road",
    "route_completion", "takeover_steps", "takeover_starts", "takeover_rate", "intervention_cost",
    "total_takeover_rate", "total_takeover_steps", "total_intervention_cost",
    "total_safety_violations", "successes", "updates", "wall_s", "updates_per_s",
)
UPDATE_METRIC_KEYS = (
    "proxy_q/td_loss", "proxy_q/cql_loss", "proxy_q/human_minus_agent", "int_q/loss",
    "int_q/q_agent", "policy/loss", "policy/log_prob", "alpha/value", "proxy_q/q_behavior",
    "grad_norm/actor", "grad_norm/proxy_q", "grad_norm/int_q",  # pre-clip; with grad_clip_norm only
)
WALL_CLOCK_COLUMNS = ("wall_s", "updates_per_s")
PREFETCH_FILE = "next_block_indices.npy"  # the prefetched update block's buffer rows


@dataclasses.dataclass
class Counters:
    """Cumulative and current-episode counters of a run (JSON-serialisable)."""

    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    takeover_steps: int = 0
    takeover_starts: int = 0
    intervention_cost: float = 0.0
    safety_violations: float = 0.0
    successes: int = 0
    ep_steps: int = 0
    ep_return: float = 0.0
    ep_env_cost: float = 0.0
    ep_takeover_steps: int = 0
    ep_takeover_starts: int = 0
    ep_intervention_cost: float = 0.0

    def record_step(self, decision, reward: float, env_cost: float) -> None:
        self.env_steps += 1
        self.ep_steps += 1
        self.ep_return += float(reward)
        self.ep_env_cost += float(env_cost)
        self.safety_violations += float(env_cost)
        self.intervention_cost += decision.cost
        self.ep_intervention_cost += decision.cost
        if decision.takeover:
            self.takeover_steps += 1
            self.ep_takeover_steps += 1
        if decision.takeover_start:
            self.takeover_starts += 1
            self.ep_takeover_starts += 1

    def start_episode(self) -> None:
        self.ep_steps = 0
        self.ep_return = self.ep_env_cost = self.ep_intervention_cost = 0.0
        self.ep_takeover_steps = self.ep_takeover_starts = 0


def episode_seed(run_seed: int, episode: int) -> int:
    """The env reset seed of training episode ``episode`` (independent of everything else)."""
    return int(np.random.default_rng([run_seed, episode, 7]).integers(0, 2**31 - 1))


def _float_metrics(metrics: dict) -> dict:
    out = {}
    for key in UPDATE_METRIC_KEYS:
        if key in metrics:
            value = np.asarray(metrics[key])
            out[key] = float(value.reshape(-1)[-1])
    return out


class Trainer:
    """One HACO training run (see the module docstring).

    Args:
        config: the full experiment config (``runs/<name>/config.json`` is written from it).
        env, eval_env: gymnasium envs with ``Box(-1, 1, (A,))`` actions. Default: SafeDriving
            with ``config.env`` on the train split / the same config on the test split.
        gate: a :class:`~haco_jax.human.gate.HumanGate`. Default: built from ``config.gate``
            with ``cost_fn = config.haco.cost_fn`` and ``seed = config.run.seed``.
        run_dir: output folder (default ``<run.run_root>/<run.name>``).
        resume: continue from the latest checkpoint in ``run_dir``.
        window: a :class:`~haco_jax.human.display.DrivingWindow` for rendering (created on demand
            when ``run.render`` or ``run.realtime``).
    """

    metric_columns = list(METRIC_COLUMNS) + list(UPDATE_METRIC_KEYS)

    def __init__(self, config: ExperimentConfig, env=None, eval_env=None, gate=None,
                 run_dir: Optional[str] = None, resume: bool = False, window=None):
        self.config = config
        run = config.run
        self.run_dir = os.path.abspath(run_dir or os.path.join(run.run_root, run.name))
        if not resume and os.path.exists(os.path.join(self.run_dir, "metrics.csv")):
            raise FileExistsError(
                f"{self.run_dir} already holds a run; pick another --run.name or pass --resume"
            )
        os.makedirs(self.run_dir, exist_ok=True)
        wants_frames = run.realtime or run.render
        self.env = env if env is not None else self._make_env("train", "rgb_array" if wants_frames else None)
        self.eval_env = eval_env if eval_env is not None else self._make_env("test", None)
        self.gate = gate if gate is not None else self._make_gate()
        self.window = window
        obs_space, act_space = self.env.observation_space, self.env.action_space
        self.obs_dim = int(np.prod(obs_space.shape))
        self.act_dim = int(np.prod(act_space.shape))
        hc = config.haco
        self.state = ts.create(hc, self.obs_dim, self.act_dim, seed=run.seed)
        self.buffer = ReplayBuffer(min(hc.buffer_capacity, run.total_steps + 1), self.obs_dim, self.act_dim)
        self.sample_rng = np.random.default_rng([run.seed, 1])
        self.act_key = jax.random.PRNGKey(run.seed + 1)
        self.counters = Counters()
        self.eval_history: list[dict] = []
        self.final_eval: Optional[dict] = None
        self.metrics_rows = 0
        self.last_update_metrics: dict = {}
        self.pending_updates = 0
        self._prefetched: Optional[tuple[np.ndarray, dict]] = None  # the next update block
        self.frame_stats: dict = {}
        self.checkpointer = Checkpointer(os.path.join(self.run_dir, "checkpoints"), run.keep_checkpoints)
        self.tb = None
        if run.tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(os.path.join(self.run_dir, "tb"))
        self._episode_snapshot: dict = {}
        self._wall_start = time.perf_counter()
        self._wall_offset = 0.0
        self.obs = None
        if resume:
            self._resume()
        else:
            with open(os.path.join(self.run_dir, "config.json"), "w") as f:
                json.dump(config.to_dict(), f, indent=2)
            with open(os.path.join(self.run_dir, "metrics.csv"), "w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.metric_columns).writeheader()

    # ------------------------------------------------------------------------------ building
    def _make_env(self, split: str, render_mode):
        from haco_jax.envs import make_env

        return make_env(dataclasses.replace(self.config.env, split=split), render_mode=render_mode)

    def _make_gate(self):
        from haco_jax.human import make_gate

        kwargs: dict[str, Any] = {"cost_fn": self.config.haco.cost_fn}
        if self.config.gate.kind == "simulated":
            kwargs["seed"] = self.config.run.seed
        return make_gate(self.config.gate, **kwargs)

    # ------------------------------------------------------------------------------ episodes
    def _begin_episode(self) -> None:
        c = self.counters
        seed = episode_seed(self.config.run.seed, c.episodes)
        self.obs, _ = self.env.reset(seed=seed)
        self.gate.reset(self.env)
        c.start_episode()
        self._episode_snapshot = {
            "seed": seed,
            "start_row": self.buffer.total_added,
            "counters": dataclasses.asdict(c),
            "gate": self._gate_snapshot(),
        }

    def _gate_snapshot(self) -> Optional[str]:
        try:
            return base64.b64encode(pickle.dumps(self.gate)).decode("ascii")
        except Exception:  # device gates (pygame handles) cannot be snapshotted
            return None

    def _end_episode(self, info: dict) -> None:
        c = self.counters
        arrived = bool(info.get("arrived", False))
        collisions = episode_collisions(info, int(bool(info.get("crashed", False))))
        c.successes += int(arrived)
        c.episodes += 1
        wall = self.wall_seconds()
        row = {
            "episode": c.episodes, "env_steps": c.env_steps, "length": c.ep_steps,
            "return": c.ep_return, "env_cost": c.ep_env_cost, "arrived": int(arrived),
            "crashed": int(collisions > 0), "collisions": collisions,
            "out_of_road": int(bool(info.get("out_of_road", False))),
            "route_completion": float(info.get("route_completion", 0.0)),
            "takeover_steps": c.ep_takeover_steps, "takeover_starts": c.ep_takeover_starts,
            "takeover_rate": c.ep_takeover_steps / max(c.ep_steps, 1),
            "intervention_cost": c.ep_intervention_cost,
            "total_takeover_rate": c.takeover_steps / max(c.env_steps, 1),
            "total_takeover_steps": c.takeover_steps,
            "total_intervention_cost": c.intervention_cost,
            "total_safety_violations": c.safety_violations,
            "successes": c.successes, "updates": c.updates, "wall_s": wall,
            "updates_per_s": c.updates / max(wall, 1e-9),
        }
        row.update(self.last_update_metrics)
        self._write_metrics_row(row)
        if self.tb is not None:
            for key, value in row.items():
                if key not in ("episode", "env_steps"):
                    self.tb.add_scalar(f"train/{key}", value, c.env_steps)

    def _write_metrics_row(self, row: dict) -> None:
        with open(os.path.join(self.run_dir, "metrics.csv"), "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.metric_columns, extrasaction="ignore")
            writer.writerow({k: row.get(k, "") for k in self.metric_columns})
        self.metrics_rows += 1

    # ------------------------------------------------------------------------------ one step
    def _policy_action(self) -> np.ndarray:
        action, self.act_key = ts.act(self.state, self.obs, self.act_key)
        return np.asarray(action, np.float32)

    def _env_step(self, agent_action: np.ndarray):
        """Gate + env step + bookkeeping; returns (row, terminated, truncated, info, decision)."""
        decision = self.gate.step(self.obs, agent_action, self.env)
        executed = decision.human_action if decision.takeover else agent_action
        next_obs, reward, terminated, truncated, info = self.env.step(executed)
        env_cost = float(info.get("cost", 0.0))
        row = {
            "obs": self.obs, "agent_action": agent_action, "behavior_action": executed,
            "human_action": decision.human_action if decision.takeover else np.zeros_like(agent_action),
            "takeover": float(decision.takeover), "intervention_cost": decision.cost,
            "next_obs": next_obs, "terminated": float(terminated), "truncated": float(truncated),
            "reward": float(reward), "env_cost": env_cost,
        }
        self.counters.record_step(decision, reward, env_cost)
        self.obs = next_obs
        return row, terminated, truncated, info, decision

    def _train_after_step(self) -> None:
        hc = self.config.haco
        if self.counters.env_steps < hc.learning_starts:
            return
        self.pending_updates += hc.updates_per_step
        block = hc.update_block
        while self.pending_updates >= block:
            _, batches = self._prefetched if self._prefetched is not None else self._draw_block()
            update = ts.update if block == 1 else ts.update_many
            self.state, metrics = update(self.state, batches)
            # Draw the next block's batches now: with async dispatch, while this block runs.
            self._prefetched = self._draw_block()
            self.pending_updates -= block
            self.counters.updates += block
            self._metrics_device = metrics

    def _draw_block(self, indices: Optional[np.ndarray] = None) -> tuple[np.ndarray, dict]:
        """Row indices and device arrays of one update block: ``(B,)`` for ``update_block`` 1,
        else ``(K, B)`` (the ``K`` batches of a block are drawn at the same env step). Given
        ``indices`` (a resumed checkpoint's prefetched block), only gathers them."""
        hc = self.config.haco
        if indices is None:
            if hc.update_block == 1:
                indices = self.buffer.sample_indices(hc.batch_size, self.sample_rng, hc.takeover_fraction)
            else:
                indices = self.buffer.sample_many_indices(
                    hc.update_block, hc.batch_size, self.sample_rng, hc.takeover_fraction)
        return indices, jax.device_put(self.buffer.gather(indices, ts.BATCH_KEYS))

    # ------------------------------------------------------------------------------ running
    def wall_seconds(self) -> float:
        return self._wall_offset + time.perf_counter() - self._wall_start

    def run(self, max_steps: Optional[int] = None) -> dict:
        """Train until ``run.total_steps`` env steps (or ``max_steps`` more in this call, which
        then saves a checkpoint as an interruption would). Returns the run summary."""
        run = self.config.run
        stop_at = run.total_steps if max_steps is None else min(run.total_steps, self.counters.env_steps + max_steps)
        if run.realtime:
            return self._run_realtime(stop_at)
        progress = self._progress_bar()
        interrupted = False
        try:
            if self.obs is None:
                self._begin_episode()
            while self.counters.env_steps < stop_at:
                if self._step_once():
                    break
                if progress is not None:
                    progress.update(1)
                    if self.counters.env_steps % 50 == 0:
                        progress.set_postfix(self._postfix(), refresh=False)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if progress is not None:
                progress.close()
        return self._finish(interrupted or self.counters.env_steps < run.total_steps)

    def _step_once(self) -> bool:
        """One env step of the simulated loop; True when the gate asks to quit."""
        if self.gate.quit_requested:
            return True
        row, terminated, truncated, info, _ = self._env_step(self._policy_action())
        self.buffer.add(**row)
        self._train_after_step()
        if self.window is not None or self.config.run.render:
            self._render(row)
        if terminated or truncated:
            self._sync_update_metrics()
            self._end_episode(info)
            self._begin_episode()
        self._periodic()
        return False

    def _sync_update_metrics(self) -> None:
        metrics = getattr(self, "_metrics_device", None)
        if metrics is not None:
            self.last_update_metrics = _float_metrics(metrics)

    def _periodic(self) -> None:
        run, steps = self.config.run, self.counters.env_steps
        if run.eval_every and steps % run.eval_every == 0:
            self._evaluate(run.eval_episodes)
        if run.checkpoint_every and steps % run.checkpoint_every == 0:
            self.save_checkpoint()

    def _progress_bar(self):
        if not self.config.run.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=self.config.run.total_steps, initial=self.counters.env_steps,
                    desc=self.config.run.name, unit="step", dynamic_ncols=True)

    def _postfix(self) -> dict:
        c = self.counters
        last = self.eval_history[-1]["success_rate"] if self.eval_history else float("nan")
        return {"takeover": f"{c.takeover_steps / max(c.env_steps, 1):.2f}",
                "test_success": f"{last:.2f}", "ep": c.episodes,
                "upd/s": f"{c.updates / max(self.wall_seconds(), 1e-9):.1f}"}

    # ------------------------------------------------------------------------------ evaluation
    def _evaluate(self, episodes: int, final: bool = False) -> dict:
        result = evaluate(haco_policy(self.state), self.eval_env, episodes)
        result["env_steps"] = self.counters.env_steps
        result["updates"] = self.counters.updates
        result.update(self._intervention_q_diagnostics(final))
        if final:
            self.final_eval = result
        else:
            self.eval_history.append(result)
        if self.tb is not None:
            prefix = "final" if final else "test"
            for key in TEST_KEYS:
                self.tb.add_scalar(f"{prefix}/{key}", result[key], self.counters.env_steps)
        self._write_eval_json()
        return result

    def _intervention_q_diagnostics(self, final: bool) -> dict:
        """Q_int next to the Monte-Carlo discounted future intervention cost
        (:func:`haco_jax.diagnostics.intervention_q_diagnostics`; keys ``q_int_*``,
        ``mc_int_cost_*``, ``int_diag_*``) on the complete training episodes that ended in the
        last ``run.eval_every`` env steps (every held one when periodic evaluation is off; the
        newest one if none ended), within the newest ``diagnostics.DEFAULT_MAX_ROWS`` rows.
        Also written to TensorBoard under ``int_q_diag/`` (``final_int_q_diag/``)."""
        try:
            window = self.config.run.eval_every or self.buffer.total_added
            idx = diagnostics.recent_episode_indices(self.buffer, self.buffer.total_added - window)
            diag = diagnostics.intervention_q_diagnostics(
                self.state, self.buffer.gather(idx, diagnostics.DIAGNOSTIC_FIELDS))
        except Exception as err:  # a diagnostic must never lose a run
            print(f"warning: intervention-Q diagnostics failed: {err!r}")
            return {}
        if self.tb is not None:
            prefix = "final_int_q_diag" if final else "int_q_diag"
            for key, value in diag.items():
                if isinstance(value, (int, float)):  # skips None (no rows) and the aggregation name
                    self.tb.add_scalar(f"{prefix}/{key}", value, self.counters.env_steps)
        return diag

    def _write_eval_json(self) -> None:
        def strip(r):
            return {k: v for k, v in r.items() if k != "wall_s"}

        payload = {
            "history": [strip(r) for r in self.eval_history],
            "final": strip(self.final_eval) if self.final_eval else None,
            "wall_s": [r.get("wall_s") for r in self.eval_history],
        }
        tmp = os.path.join(self.run_dir, "eval.json.tmp")
        with open(tmp, "w") as f:
            json.dump(payload, f, indent=2)
        os.replace(tmp, os.path.join(self.run_dir, "eval.json"))

    # ------------------------------------------------------------------------------ checkpoints
    def save_checkpoint(self) -> None:
        """Checkpoint the train state, buffer, rngs, counters and the episode-start snapshot."""
        step = self.counters.env_steps
        meta = {
            "counters": dataclasses.asdict(self.counters),
            "episode": self._episode_snapshot,
            "act_key": np.asarray(self.act_key).tolist(),
            "sample_rng": self.sample_rng.bit_generator.state,
            "pending_updates": self.pending_updates,
            "metrics_rows": self.metrics_rows,
            "last_update_metrics": self.last_update_metrics,
            "eval_history": self.eval_history,
            "wall_s": self.wall_seconds(),
        }
        self.checkpointer.save(step, self.state, meta)
        folder = os.path.join(self.checkpointer.directory, str(step))
        if self._prefetched is not None:
            np.save(os.path.join(folder, PREFETCH_FILE), self._prefetched[0])
        self.buffer.save(os.path.join(folder, "buffer.npz"))
        if self.tb is not None:
            self.tb.flush()

    def _resume(self) -> None:
        step = self.checkpointer.latest_step()
        if step is None:
            raise FileNotFoundError(f"no checkpoint to resume under {self.checkpointer.directory}")
        self.state, meta = self.checkpointer.restore(self.state, step)
        folder = os.path.join(self.checkpointer.directory, str(step))
        self.buffer = ReplayBuffer.load(os.path.join(folder, "buffer.npz"))
        if os.path.exists(os.path.join(folder, PREFETCH_FILE)):
            self._prefetched = self._draw_block(np.load(os.path.join(folder, PREFETCH_FILE)))
        self.act_key = jax.numpy.asarray(np.asarray(meta["act_key"], np.uint32))
        self.sample_rng.bit_generator.state = meta["sample_rng"]
        self.pending_updates = int(meta["pending_updates"])
        self.last_update_metrics = dict(meta["last_update_metrics"])
        self.eval_history = list(meta["eval_history"])
        self._wall_offset = float(meta["wall_s"])
        self._wall_start = time.perf_counter()
        self._truncate_metrics(int(meta["metrics_rows"]))
        self._write_eval_json()
        saved = Counters(**meta["counters"])
        snapshot = meta["episode"]
        if snapshot.get("gate") and not self.config.run.realtime:
            self._replay_episode(snapshot, saved)
        else:  # a person's gate cannot be replayed: keep the data, start a fresh episode
            self.counters = saved
            self._begin_episode()

    def _truncate_metrics(self, rows: int) -> None:
        path = os.path.join(self.run_dir, "metrics.csv")
        self.metrics_rows = rows
        if not os.path.exists(path):
            return
        with open(path) as f:
            lines = f.readlines()
        with open(path, "w") as f:
            f.writelines(lines[: rows + 1])  # header + the rows the checkpoint had seen

    def _replay_episode(self, snapshot: dict, saved: Counters) -> None:
        """Rebuild env and gate state mid-episode by replaying the stored steps."""
        self.gate = pickle.loads(base64.b64decode(snapshot["gate"]))
        self.counters = Counters(**snapshot["counters"])
        self.obs, _ = self.env.reset(seed=snapshot["seed"])
        self._episode_snapshot = snapshot
        first, last = snapshot["start_row"], self.buffer.total_added
        if last - first > self.buffer.capacity:
            raise RuntimeError("the current episode is longer than the buffer; cannot replay it")
        for global_row in range(first, last):
            i = global_row % self.buffer.capacity
            stored = {k: v[i] for k, v in self.buffer.data.items()}
            if not np.allclose(stored["obs"], self.obs, atol=1e-6):
                raise RuntimeError(f"resume replay diverged at buffer row {global_row}: observation differs")
            row, *_ , decision = self._env_step(stored["agent_action"])
            if bool(decision.takeover) != bool(stored["takeover"]):
                raise RuntimeError(f"resume replay diverged at buffer row {global_row}: takeover differs")
        # Steps in the replayed episode are already in the cumulative counters that were saved.
        saved_eps = {k: v for k, v in dataclasses.asdict(self.counters).items() if k.startswith("ep_")}
        self.counters = dataclasses.replace(saved, **saved_eps)

    # ------------------------------------------------------------------------------ finishing
    def _finish(self, interrupted: bool) -> dict:
        run = self.config.run
        self._sync_update_metrics()
        if not interrupted and run.final_eval_episodes and self.final_eval is None:
            self._evaluate(run.final_eval_episodes, final=True)
        self.save_checkpoint()
        save_policy(os.path.join(self.run_dir, POLICY_FILE), self.state, "haco", env_config_of(self.env),
                    {"env_steps": self.counters.env_steps, "updates": self.counters.updates,
                     "interrupted": bool(interrupted)})
        summary = self.summary(interrupted)
        with open(os.path.join(self.run_dir, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        if self.tb is not None:
            self.tb.flush()
        try:
            from haco_jax.plotting import plot_run

            plot_run(self.run_dir)
        except Exception as err:  # plotting must never lose a run
            print(f"warning: could not plot {self.run_dir}: {err}")
        return summary

    def summary(self, interrupted: bool = False) -> dict:
        c = self.counters
        final = self.final_eval or {}
        return {
            "run_dir": self.run_dir,
            "interrupted": interrupted,
            "env_steps": c.env_steps,
            "episodes": c.episodes,
            "updates": c.updates,
            "takeover_steps": c.takeover_steps,
            "takeover_rate": c.takeover_steps / max(c.env_steps, 1),
            "total_intervention_cost": c.intervention_cost,
            "total_safety_violations": c.safety_violations,
            "train_successes": c.successes,
            "test": {k: final[k] for k in TEST_KEYS if k in final},
            "wall_s": self.wall_seconds(),
            **({"realtime": self.frame_stats} if self.frame_stats else {}),
        }

    def close(self) -> None:
        self.gate.close()
        if self.window is not None:
            self.window.close()
        if self.tb is not None:
            self.tb.close()
        self.checkpointer.close()
        for env in (self.env, self.eval_env):
            try:
                env.close()
            except Exception:
                pass

    # ------------------------------------------------------------------------------ rendering
    def _render(self, row: Optional[dict] = None) -> None:
        from haco_jax.human.display import DrivingWindow, HudState

        if self.window is None:
            self.window = DrivingWindow()
        c = self.counters
        hud = HudState(
            step=c.env_steps, episode=c.episodes + 1,
            takeover=bool(row["takeover"]) if row else False,
            takeover_rate=c.takeover_steps / max(c.env_steps, 1),
            episode_takeover_rate=c.ep_takeover_steps / max(c.ep_steps, 1),
            episode_cost=c.ep_intervention_cost, total_cost=c.intervention_cost,
            safety_violations=c.safety_violations, successes=c.successes,
            paused=self.gate.paused, status_message=self.gate.status_message,
            extra={"updates": c.updates},
        )
        self.window.render(self.env.render(), hud)

    # ------------------------------------------------------------------------------ real time
    def _run_realtime(self, stop_at: int) -> dict:
        """A person copilots: fixed wall-clock policy rate, training in a background thread."""
        run, hc = self.config.run, self.config.haco
        period = 1.0 / run.policy_hz
        lock = threading.Lock()
        stop = threading.Event()
        errors: list[BaseException] = []

        def learner():
            try:
                while not stop.is_set():
                    with lock:
                        ready = self.counters.env_steps >= hc.learning_starts and len(self.buffer) > 0
                        batch = self.buffer.sample(hc.batch_size, self.sample_rng, hc.takeover_fraction) if ready else None
                    if batch is None:
                        time.sleep(0.01)
                        continue
                    state, metrics = ts.update(self.state, batch)
                    jax.block_until_ready(metrics)
                    self.state = state  # atomic reference swap: the actor picks it up next frame
                    self._metrics_device = metrics
                    self.counters.updates += 1
            except BaseException as err:  # surfaced in the main thread
                errors.append(err)

        # Compile the update before the person starts driving, so the first takeovers do not
        # wait seconds for XLA (the result of this dummy update is discarded).
        dummy = {k: np.zeros((hc.batch_size, *shape), np.float32) for k, shape in self.buffer.shapes.items()}
        jax.block_until_ready(ts.update(self.state, dummy)[1])
        thread = threading.Thread(target=learner, name="haco-learner", daemon=True)
        frame_times, late_frames = [], 0
        interrupted = False
        if self.obs is None:
            self._begin_episode()
        thread.start()
        next_tick = time.perf_counter()
        try:
            while self.counters.env_steps < stop_at and not errors:
                if self.gate.quit_requested:
                    interrupted = True
                    break
                if self.gate.paused:
                    self.gate.poll()
                    self._render()
                    time.sleep(period)
                    next_tick = time.perf_counter()
                    continue
                frame_start = time.perf_counter()
                agent_action = self._policy_action()
                with lock:
                    row, terminated, truncated, info, _ = self._env_step(agent_action)
                    self.buffer.add(**row)
                self._render(row)
                if terminated or truncated:
                    self._sync_update_metrics()
                    self._end_episode(info)
                    self._begin_episode()
                if run.checkpoint_every and self.counters.env_steps % run.checkpoint_every == 0:
                    with lock:
                        self.save_checkpoint()
                frame_times.append(time.perf_counter() - frame_start)
                next_tick += period
                delay = next_tick - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    late_frames += 1
                    next_tick = time.perf_counter()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            stop.set()
            thread.join()
        if errors:
            raise errors[0]
        ft = np.asarray(frame_times) if frame_times else np.zeros(1)
        self.frame_stats = {
            "policy_hz": run.policy_hz,
            "frame_ms_mean": float(ft.mean() * 1e3),
            "frame_ms_p95": float(np.percentile(ft, 95) * 1e3),
            "frame_ms_max": float(ft.max() * 1e3),
            "late_frames": int(late_frames),
            "updates_per_env_step": self.counters.updates / max(self.counters.env_steps, 1),
        }
        print("real-time: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.frame_stats.items()))
        return self._finish(interrupted or self.counters.env_steps < run.total_steps)
