"""The actor loop: buffer rows, first-step cost, resume, keyboard quit, real-time mode, CLI."""

import csv
import json
import os

import numpy as np
import pytest

from haco_jax.config import ExperimentConfig, HACOConfig, RunConfig
from haco_jax.human import ScriptedGate, cosine_cost
from haco_jax.loop import Trainer
from tests.run_helpers import eval_record, metrics_rows
from tests.tiny_env import TinyDriveEnv

HUMAN = np.array([0.5, -0.5], np.float32)
TINY_HACO = HACOConfig(hidden_sizes=(16, 16), batch_size=8, learning_starts=4, update_block=1)


def tiny_config(tmp_path, name="run", total_steps=15, **run):
    settings = dict(
        eval_every=0, eval_episodes=1, final_eval_episodes=1, checkpoint_every=0, progress=False, tensorboard=False
    )
    settings.update(run)
    run_cfg = RunConfig(name=name, run_root=str(tmp_path), total_steps=total_steps, **settings)
    return ExperimentConfig(haco=TINY_HACO, run=run_cfg)


def tiny_trainer(tmp_path, schedule, cost_fn="cosine", length=5, **kw):
    config = tiny_config(tmp_path, **kw)
    gate = ScriptedGate(schedule, human_action=HUMAN, cost_fn=cost_fn)
    return Trainer(config, env=TinyDriveEnv(length), eval_env=TinyDriveEnv(length), gate=gate)


def test_buffer_rows_and_first_step_cost(tmp_path):
    # Episodes are 5 steps: global steps 0-4, 5-9, 10-14. Takeovers: {0,1} starts on an
    # episode's first step; {3,4,5,6} spans the end of episode 1 (so step 5 starts anew).
    schedule = {0, 1, 3, 4, 5, 6, 12}
    trainer = tiny_trainer(tmp_path, schedule)
    trainer.run()
    data = {k: v[: len(trainer.learning.buffer)] for k, v in trainer.learning.buffer.data.items()}
    assert len(trainer.learning.buffer) == 15
    takeover = data["takeover"] > 0
    np.testing.assert_array_equal(np.flatnonzero(takeover), sorted(schedule))
    np.testing.assert_array_equal(data["behavior_action"][takeover], np.tile(HUMAN, (takeover.sum(), 1)))
    np.testing.assert_array_equal(data["behavior_action"][~takeover], data["agent_action"][~takeover])
    np.testing.assert_array_equal(data["human_action"][takeover], np.tile(HUMAN, (takeover.sum(), 1)))
    assert not np.any(data["human_action"][~takeover])
    starts = [0, 3, 5, 12]
    for i in range(15):
        expected = cosine_cost(data["agent_action"][i], HUMAN) if i in starts else 0.0
        assert data["intervention_cost"][i] == pytest.approx(expected, abs=1e-6), i
    assert all(data["intervention_cost"][i] > 0 for i in starts)  # random agent: cos < 1
    assert data["truncated"][[4, 9, 14]].tolist() == [1, 1, 1]
    # The next observation of a row is the observation of the next row within an episode.
    np.testing.assert_array_equal(data["next_obs"][:4], data["obs"][1:5])
    assert trainer.counters.takeover_starts == 4 and trainer.counters.episodes == 3
    assert trainer.counters.updates == 15 - 4 + 1
    trainer.close()


def test_constant_cost_ablation(tmp_path):
    trainer = tiny_trainer(tmp_path, {0, 1, 3, 4, 5}, cost_fn="constant")
    trainer.run()
    costs = trainer.learning.buffer.data["intervention_cost"][:15]
    assert costs.tolist().count(1.0) == 3 and costs.sum() == 3.0  # starts at 0, 3, 5
    trainer.close()


def test_outputs_and_metrics(tmp_path):
    trainer = tiny_trainer(tmp_path, {0, 1, 2}, eval_every=10, tensorboard=True, checkpoint_every=10)
    summary = trainer.run()
    trainer.close()
    run_dir = trainer.run_dir.path
    for name in ("config.json", "metrics.csv", "eval.json", "curves.png", "summary.json", "policy.msgpack"):
        assert os.path.exists(os.path.join(run_dir, name)), name
    assert os.listdir(os.path.join(run_dir, "tb"))
    assert {"success_rate", "safe_success_rate", "mean_cost", "collisions_per_episode"} <= set(summary["test"])
    from tests.test_baselines import _check_policy_file

    _check_policy_file(os.path.join(run_dir, "policy.msgpack"), trainer.learning.state, "haco")
    assert sorted(os.listdir(os.path.join(run_dir, "checkpoints"))) == ["10", "15"]
    rows = list(csv.DictReader(open(os.path.join(run_dir, "metrics.csv"))))
    assert [int(r["env_steps"]) for r in rows] == [5, 10, 15]
    assert [int(r["takeover_steps"]) for r in rows] == [3, 0, 0]
    assert float(rows[-1]["total_takeover_rate"]) == pytest.approx(3 / 15)
    ev = json.load(open(os.path.join(run_dir, "eval.json")))
    assert [h["env_steps"] for h in ev["history"]] == [10] and ev["final"]["episodes"] == 1
    assert summary["takeover_steps"] == 3 and not summary["interrupted"]
    config = json.load(open(os.path.join(run_dir, "config.json")))
    assert config["haco"]["batch_size"] == 8 and config["run"]["total_steps"] == 15


def test_existing_run_is_not_overwritten(tmp_path):
    tiny_trainer(tmp_path, set()).close()
    with pytest.raises(FileExistsError):
        tiny_trainer(tmp_path, set())


def test_keyboard_escape_saves_and_quits(tmp_path):
    import pygame

    from haco_jax.human.keyboard import KeyboardGate

    config = tiny_config(tmp_path, total_steps=50)
    gate = KeyboardGate()
    trainer = Trainer(config, env=TinyDriveEnv(5), eval_env=TinyDriveEnv(5), gate=gate)
    trainer.run(max_steps=6)
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE, mod=0, unicode="", scancode=0))
    summary = trainer.run()
    assert summary["interrupted"] and summary["env_steps"] < 50
    from haco_jax.training.resume import checkpointer

    assert checkpointer(trainer.run_dir, 1).latest_step() == summary["env_steps"]
    trainer.close()


def test_realtime_mode_trains_in_background(tmp_path):
    config = tiny_config(tmp_path, total_steps=40, realtime=True, policy_hz=50.0)
    gate = ScriptedGate({0, 1, 2, 10, 11}, human_action=HUMAN)
    trainer = Trainer(config, env=TinyDriveEnv(8, render_mode="rgb_array"), eval_env=TinyDriveEnv(8), gate=gate)
    summary = trainer.run()
    trainer.close()
    stats = summary["realtime"]
    assert summary["env_steps"] == 40 and summary["updates"] > 0
    # the background learner keeps simulated mode's budget: updates_per_step (1) per step after learning_starts
    assert summary["updates"] <= (40 - TINY_HACO.learning_starts + 1) * TINY_HACO.updates_per_step
    assert stats["updates_per_env_step"] > 0 and stats["frame_ms_max"] >= stats["frame_ms_mean"] > 0
    assert summary["wall_s"] >= 39 / 50  # the loop holds the policy rate: never faster than 50 Hz
    assert trainer.learning.buffer.data["takeover"][:40].sum() == 5


@pytest.mark.parametrize("stop_after,update_block", [(333, 1), (333, 7)])
def test_interrupt_and_resume_reproduces_metrics(tmp_path, stop_after, update_block):
    """SafeDriving + simulated human: stop mid-episode (and, with blocks of 7, mid-block with a
    prefetched block pending), resume, compare with an uninterrupted run."""

    def config(name):
        run = RunConfig(
            name=name,
            run_root=str(tmp_path),
            total_steps=500,
            eval_every=250,
            eval_episodes=1,
            final_eval_episodes=1,
            checkpoint_every=0,
            progress=False,
            tensorboard=False,
        )
        haco = HACOConfig(hidden_sizes=(16, 16), batch_size=16, learning_starts=50, update_block=update_block)
        return ExperimentConfig(haco=haco, run=run)

    full = Trainer(config("full"))
    full_summary = full.run()
    full.close()
    part = Trainer(config("part"))
    part.run(max_steps=stop_after)
    part.close()
    resumed = Trainer(config("part"), run_dir=str(tmp_path / "part"), resume=True)
    resumed_summary = resumed.run()
    resumed.close()

    def rows(name):
        return metrics_rows(tmp_path / name)

    def evals(name):
        return eval_record(tmp_path / name)

    assert rows("full") == rows("part") and len(rows("full")) >= 1
    assert evals("full") == evals("part")
    for key in ("env_steps", "updates", "takeover_steps", "total_intervention_cost", "total_safety_violations", "test"):
        assert full_summary[key] == resumed_summary[key], key


def test_cli_smoke_run_writes_every_output(tmp_path):
    from haco_jax.cli import main

    args = [
        "train",
        "--run.name",
        "cli",
        "--run.run_root",
        str(tmp_path),
        "--run.total_steps",
        "600",
        "--run.eval_every",
        "300",
        "--run.eval_episodes",
        "1",
        "--run.final_eval_episodes",
        "2",
        "--run.checkpoint_every",
        "300",
        "--run.progress",
        "false",
        "--haco.hidden_sizes",
        "16,16",
        "--haco.batch_size",
        "16",
        "--haco.learning_starts",
        "50",
    ]
    assert main(args) == 0
    run_dir = tmp_path / "cli"
    for name in ("config.json", "metrics.csv", "eval.json", "curves.png", "summary.json", "policy.msgpack"):
        assert (run_dir / name).exists(), name
    assert list((run_dir / "tb").iterdir())
    assert sorted(os.listdir(run_dir / "checkpoints")) == ["300", "600"]
    assert len((run_dir / "metrics.csv").read_text().splitlines()) >= 2  # header + >= 1 episode
    ev = json.loads((run_dir / "eval.json").read_text())
    assert len(ev["history"]) == 2 and ev["final"]["episodes"] == 2
    assert main(["eval", "--checkpoint", str(run_dir / "checkpoints" / "300"), "--episodes", "1"]) == 0
    assert (run_dir / "eval_step300_test.json").exists()
    # the committed policy drives exactly as the final checkpoint
    seeds = ["--scene-seeds", "100003,7", "--env.horizon", "150"]
    assert main(["eval", "--checkpoint", str(run_dir / "checkpoints" / "600"), *seeds]) == 0
    assert main(["eval", "--policy", str(run_dir / "policy.msgpack"), *seeds]) == 0
    by_ckpt = json.loads((run_dir / "eval_step600_seeds.json").read_text())
    by_policy = json.loads((run_dir / "eval_policy_seeds.json").read_text())
    assert by_policy["episodes"] == 2 and by_policy["scene_seeds"] == [100003, 7] and by_policy["method"] == "haco"
    assert [e["scene_seed"] for e in by_policy["episodes_detail"]] == [100003, 7]
    assert by_policy["episodes_detail"] == by_ckpt["episodes_detail"]
    assert "safe_success_rate" in by_policy and not by_policy["crash_terminates"]
    assert main(["plot", str(run_dir)]) == 0


@pytest.mark.parametrize(
    "argv,message",
    [
        (["train", "--haco.batch_size", "-1"], "batch_size"),
        (["train", "--haco.gamma", "abc"], "gamma"),
        (["train", "--run.realtime", "maybe"], "realtime"),
        (["train", "--bogus", "1"], "unrecognized"),
        (["eval", "--checkpoint", "/nonexistent/run"], "neither"),
        (["eval", "--policy", "/nonexistent/policy.msgpack"], "no such policy file"),
        (["eval"], "required"),
        (["eval", "--policy", "p.msgpack", "--checkpoint", "run"], "not allowed"),
        (["eval", "--policy", "p.msgpack", "--scene-seeds", "1,x"], "scene-seeds"),
        (["train", "--gate.style", "sometimes"], "style"),
        (["train", "--method", "sac-rs", "--gate.kind", "simulated"], "learns without a human"),
        (["train", "--gate.kind", "none"], "needs a human gate"),
        (["train", "--method", "ppo"], "invalid choice"),
        (["train", "--gate.seed", "3"], "seeded by run.seed"),
        (["train", "--env.split", "test"], "trains on the train split"),
    ],
)
def test_cli_errors_are_one_line(argv, message, capsys):
    from haco_jax.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err


def test_cli_crash_terminates_flag_restores_the_strict_protocol():
    from haco_jax.cli import build_parser
    from haco_jax.config.flags import config_from_args

    parser = build_parser()
    assert not config_from_args(parser.parse_args(["train"])).env.crash_terminates  # the default
    for text, strict in (("true", True), ("false", False), ("1", True), ("no", False)):
        config = config_from_args(parser.parse_args(["train", "--env.crash_terminates", text]))
        assert config.env.crash_terminates is strict


def test_evaluations_due_periodic_and_reports_before_the_end():
    """A periodic evaluation every ``eval_every``; a report at each ``report_at`` step short of the
    end (the final evaluation reports the end's); none without episodes to run."""
    from haco_jax.training.eval_log import evaluations_due

    run = RunConfig(total_steps=100, eval_every=20, eval_episodes=3, final_eval_episodes=7, report_at=(40, 50, 100))
    assert evaluations_due(run, 40) == [(3, "periodic"), (7, "report")]
    assert evaluations_due(run, 50) == [(7, "report")]
    assert evaluations_due(run, 60) == [(3, "periodic")]
    assert evaluations_due(run, 100) == [(3, "periodic")]  # the end's report comes with the final one
    assert evaluations_due(run, 33) == []
    quiet = RunConfig(total_steps=100, eval_every=0, final_eval_episodes=0, report_at=(50,))
    assert evaluations_due(quiet, 50) == []
