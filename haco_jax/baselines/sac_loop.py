"""SAC-RS training driver: the agent drives train scenes alone (no human), paper's RL reference.

Each env step: stochastic policy action -> ``env.step`` -> replay buffer; after
``SACConfig.learning_starts`` env steps (paper: 10K), ``updates_per_step`` jitted SAC-RS updates
per env step (batch 256, reward ``r - cost_penalty * env_cost``). Every ``run.eval_every`` steps
the deterministic policy is evaluated on ``run.eval_episodes`` test scenes
(:func:`haco_jax.evaluate.evaluate`), and at every step in ``report_at`` (default 30K, the HACO
budget) and at the end on ``run.final_eval_episodes`` (50) test scenes.

Outputs under ``<run.run_root>/<run.name>/``:

* ``config.json``: ``{"sac": SACConfig, "env": EnvConfig, "run": RunConfig, "report_at": [...]}``
* ``metrics.csv``: one row per training episode (``METRIC_COLUMNS``)
* ``eval.json``: ``{"history": [...], "final": {...}, "reports": {"30000": {...}}}`` (HACO's shape)
* ``summary.json``: HACO's summary keys (``env_steps``, ``total_safety_violations``, ``test``, ...)
  plus ``"reports": {"30000": {"env_steps", "total_safety_violations", "test": {...}}}``
* ``checkpoints/<step>/``: the final SAC state (``run.checkpoint_every > 0``: also periodic)
* ``policy.msgpack``: the final actor (:mod:`haco_jax.policy_file`; ``haco eval --policy``)

Deterministic given ``run.seed`` (networks, policy noise, batch sampling, episode scenes).
There is no resume; a rerun into an existing folder is refused.

CLI::

    python -m haco_jax.baselines.sac_loop --run.name sac-s0 --run.seed 0 --run.total_steps 200000 \
        [--sac.batch_size 256 --sac.learning_starts 10000 ...] [--report-at 30000]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys
import time
from typing import Optional, Sequence

import jax
import numpy as np

from haco_jax import train_state as ts
from haco_jax.baselines import sac
from haco_jax.buffer import ReplayBuffer
from haco_jax.config import RunConfig, SACConfig
from haco_jax.evaluate import TEST_KEYS, episode_collisions, evaluate, haco_policy
from haco_jax.loop import episode_seed
from haco_jax.policy_file import POLICY_FILE, env_config_of, save_policy

METRIC_COLUMNS = (
    "episode", "env_steps", "length", "return", "env_cost", "arrived", "crashed", "collisions",
    "out_of_road", "route_completion", "total_safety_violations", "successes", "updates", "wall_s",
    "sac/q_loss", "policy/log_prob", "alpha/value",
)


def _strip(result: dict) -> dict:
    return {k: v for k, v in result.items() if k != "wall_s"}


class SACTrainer:
    """One SAC-RS run (see the module docstring)."""

    def __init__(self, sac_config: SACConfig, env_config=None, run: RunConfig = RunConfig(name="sac"),
                 report_at: Sequence[int] = (30_000,), env=None, eval_env=None,
                 run_dir: Optional[str] = None):
        from haco_jax.envs import EnvConfig, make_env

        self.config = sac_config
        self.env_config = env_config if env_config is not None else EnvConfig()
        self.run = run
        self.report_at = tuple(sorted(int(s) for s in report_at))
        self.run_dir = os.path.abspath(run_dir or os.path.join(run.run_root, run.name))
        if os.path.exists(os.path.join(self.run_dir, "metrics.csv")):
            raise FileExistsError(f"{self.run_dir} already holds a run; pick another --run.name")
        os.makedirs(self.run_dir, exist_ok=True)
        self.env = env if env is not None else make_env(dataclasses.replace(self.env_config, split="train"))
        self.eval_env = eval_env if eval_env is not None else make_env(dataclasses.replace(self.env_config, split="test"))
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.act_dim = int(np.prod(self.env.action_space.shape))
        self.state = sac.create(sac_config, self.obs_dim, self.act_dim, seed=run.seed)
        self.buffer = ReplayBuffer(min(sac_config.buffer_capacity, run.total_steps + 1), self.obs_dim, self.act_dim)
        self.sample_rng = np.random.default_rng([run.seed, 1])
        self.act_key = jax.random.PRNGKey(run.seed + 1)
        self.env_steps = self.episodes = self.updates = self.successes = 0
        self.safety_violations = 0.0
        self.eval_history: list[dict] = []
        self.reports: dict[str, dict] = {}
        self.final_eval: Optional[dict] = None
        self._metrics = None
        self._rows = 0
        self._start = time.perf_counter()
        with open(os.path.join(self.run_dir, "config.json"), "w") as f:
            json.dump({"method": "sac-rs", "sac": dataclasses.asdict(sac_config),
                       "env": dataclasses.asdict(self.env_config), "run": dataclasses.asdict(run),
                       "report_at": list(self.report_at)}, f, indent=2)

    # ------------------------------------------------------------------------------ logging
    def _write_row(self, row: dict) -> None:
        path = os.path.join(self.run_dir, "metrics.csv")
        with open(path, "a" if self._rows else "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS, extrasaction="ignore")
            if not self._rows:
                writer.writeheader()
            writer.writerow({k: row.get(k, "") for k in METRIC_COLUMNS})
        self._rows += 1

    def _write_eval(self) -> None:
        payload = {"history": [_strip(r) for r in self.eval_history],
                   "final": _strip(self.final_eval) if self.final_eval else None,
                   "reports": {k: _strip(v) for k, v in self.reports.items()}}
        tmp = os.path.join(self.run_dir, "eval.json.tmp")
        with open(tmp, "w") as f:
            json.dump(payload, f, indent=2)
        os.replace(tmp, os.path.join(self.run_dir, "eval.json"))

    def _evaluate(self, episodes: int) -> dict:
        result = evaluate(haco_policy(self.state), self.eval_env, episodes)
        result["env_steps"] = self.env_steps
        result["updates"] = self.updates
        return result

    def _report(self, result: dict) -> dict:
        return {"env_steps": self.env_steps, "total_safety_violations": self.safety_violations,
                "episodes": self.episodes, "updates": self.updates,
                "test": {k: result[k] for k in TEST_KEYS}}

    # ------------------------------------------------------------------------------ running
    def run_loop(self) -> dict:
        cfg, run = self.config, self.run
        bar = None
        if run.progress:
            from tqdm import tqdm

            bar = tqdm(total=run.total_steps, desc=run.name, unit="step", dynamic_ncols=True)
        obs, _ = self.env.reset(seed=episode_seed(run.seed, 0))
        ep_len, ep_ret, ep_cost = 0, 0.0, 0.0
        interrupted = False
        try:
            while self.env_steps < run.total_steps:
                action, self.act_key = ts.act(self.state, obs, self.act_key)
                action = np.asarray(action, np.float32)
                next_obs, reward, terminated, truncated, info = self.env.step(action)
                cost = float(info.get("cost", 0.0))
                self.buffer.add(obs=obs, agent_action=action, behavior_action=action,
                                human_action=np.zeros_like(action), takeover=0.0, intervention_cost=0.0,
                                next_obs=next_obs, terminated=float(terminated), truncated=float(truncated),
                                reward=float(reward), env_cost=cost)
                self.env_steps += 1
                ep_len += 1
                ep_ret += float(reward)
                ep_cost += cost
                self.safety_violations += cost
                obs = next_obs
                if self.env_steps >= cfg.learning_starts:
                    for _ in range(cfg.updates_per_step):
                        batch = self.buffer.sample(cfg.batch_size, self.sample_rng)
                        self.state, self._metrics = sac.update(self.state, batch)
                        self.updates += 1
                if terminated or truncated:
                    arrived = bool(info.get("arrived", False))
                    collisions = episode_collisions(info, int(bool(info.get("crashed", False))))
                    self.successes += int(arrived)
                    self.episodes += 1
                    row = {"episode": self.episodes, "env_steps": self.env_steps, "length": ep_len,
                           "return": ep_ret, "env_cost": ep_cost, "arrived": int(arrived),
                           "crashed": int(collisions > 0), "collisions": collisions,
                           "out_of_road": int(bool(info.get("out_of_road", False))),
                           "route_completion": float(info.get("route_completion", 0.0)),
                           "total_safety_violations": self.safety_violations,
                           "successes": self.successes, "updates": self.updates,
                           "wall_s": time.perf_counter() - self._start}
                    if self._metrics is not None:
                        row.update({k: float(np.asarray(self._metrics[k])) for k in
                                    ("sac/q_loss", "policy/log_prob", "alpha/value") if k in self._metrics})
                    self._write_row(row)
                    obs, _ = self.env.reset(seed=episode_seed(run.seed, self.episodes))
                    ep_len, ep_ret, ep_cost = 0, 0.0, 0.0
                self._periodic()
                if bar is not None:
                    bar.update(1)
                    if self.env_steps % 100 == 0:
                        last = self.eval_history[-1]["success_rate"] if self.eval_history else float("nan")
                        bar.set_postfix({"viol": f"{self.safety_violations:.0f}", "test_success": f"{last:.2f}",
                                         "ep": self.episodes}, refresh=False)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if bar is not None:
                bar.close()
        return self._finish(interrupted)

    def _periodic(self) -> None:
        run, steps = self.run, self.env_steps
        if run.eval_every and steps % run.eval_every == 0:
            self.eval_history.append(self._evaluate(run.eval_episodes))
            self._write_eval()
        if steps in self.report_at and steps < run.total_steps and run.final_eval_episodes:
            self.reports[str(steps)] = self._report(self._evaluate(run.final_eval_episodes))
            self._write_eval()
        if run.checkpoint_every and steps % run.checkpoint_every == 0 and steps < run.total_steps:
            self.save_checkpoint()

    def save_checkpoint(self) -> None:
        from haco_jax.checkpoint import Checkpointer

        ckpt = Checkpointer(os.path.join(self.run_dir, "checkpoints"), self.run.keep_checkpoints)
        try:
            ckpt.save(self.env_steps, self.state, {"env_steps": self.env_steps, "updates": self.updates})
        finally:
            ckpt.close()

    def _finish(self, interrupted: bool) -> dict:
        run = self.run
        if not interrupted and run.final_eval_episodes:
            self.final_eval = self._evaluate(run.final_eval_episodes)
            for step in self.report_at:  # a report step at (or beyond) the end is the final eval
                if step >= self.env_steps and str(step) not in self.reports:
                    self.reports[str(step)] = self._report(self.final_eval)
        self._write_eval()
        self.save_checkpoint()
        save_policy(os.path.join(self.run_dir, POLICY_FILE), self.state, "sac-rs", env_config_of(self.env),
                    {"env_steps": self.env_steps, "updates": self.updates, "interrupted": bool(interrupted)})
        final = self.final_eval or {}
        summary = {
            "run_dir": self.run_dir, "method": "sac-rs", "interrupted": interrupted,
            "env_steps": self.env_steps, "episodes": self.episodes, "updates": self.updates,
            "takeover_steps": 0, "takeover_rate": 0.0, "total_intervention_cost": 0.0,
            "total_safety_violations": self.safety_violations, "train_successes": self.successes,
            "test": {k: final[k] for k in TEST_KEYS if k in final},
            "reports": self.reports,
            "wall_s": time.perf_counter() - self._start,
            "updates_per_s": self.updates / max(time.perf_counter() - self._start, 1e-9),
        }
        with open(os.path.join(self.run_dir, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        return summary

    def close(self) -> None:
        for env in (self.env, self.eval_env):
            try:
                env.close()
            except Exception:
                pass


# ---------------------------------------------------------------------------------- CLI
def _add_flags(parser: argparse.ArgumentParser, section: str, cls) -> None:
    for f in dataclasses.fields(cls):
        parser.add_argument(f"--{section}.{f.name}", dest=f"{section}.{f.name}", default=None,
                            help=f"default: {f.default!r}" if f.default is not dataclasses.MISSING else None)


def _apply_flags(args, section: str, base):
    from haco_jax.cli import _parse_scalar

    changes = {}
    for f in dataclasses.fields(base):
        text = getattr(args, f"{section}.{f.name}")
        if text is not None:
            changes[f.name] = _parse_scalar(text, str(f.type), getattr(base, f.name), f"--{section}.{f.name}")
    return dataclasses.replace(base, **changes)


def main(argv: Optional[Sequence[str]] = None) -> int:
    from haco_jax.envs.env_config import EnvConfig

    parser = argparse.ArgumentParser(prog="python -m haco_jax.baselines.sac_loop",
                                     description="Train SAC-RS (no human) and evaluate it on test scenes.")
    parser.add_argument("--report-at", default="30000",
                        help="comma-separated env steps at which to evaluate on all test scenes and "
                             "record training safety violations (default: 30000)")
    _add_flags(parser, "sac", SACConfig)
    _add_flags(parser, "env", EnvConfig)
    _add_flags(parser, "run", RunConfig)
    args = parser.parse_args(argv)
    from haco_jax.cli import CLIError

    try:
        sac_config = _apply_flags(args, "sac", SACConfig())
        env_config = _apply_flags(args, "env", EnvConfig())
        run = _apply_flags(args, "run", RunConfig(name="sac-rs", total_steps=200_000, eval_every=5_000))
    except (ValueError, TypeError, CLIError) as err:
        print(f"sac_loop: error: {err}", file=sys.stderr)
        return 2
    report_at = [int(s) for s in args.report_at.split(",") if s.strip()]
    trainer = SACTrainer(sac_config, env_config, run, report_at=report_at)
    print(f"run folder: {trainer.run_dir}", flush=True)
    try:
        summary = trainer.run_loop()
    finally:
        trainer.close()
    print(json.dumps({k: v for k, v in summary.items() if k != "run_dir"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
