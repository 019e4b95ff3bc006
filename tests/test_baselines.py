"""BC on a synthetic dataset; the SAC-RS driver on SafeDriving at tiny scale."""

import json

import numpy as np
import pytest

from haco_jax.evaluation.rollout import TEST_KEYS, haco_policy
from haco_jax.learners import make_learner
from haco_jax.learners.bc import BCConfig, bc_loss, create, train_bc


def _demo_rows(obs, action):
    """Buffer rows of expert demonstrations: every row a takeover with ``action``."""
    zeros = np.zeros(len(obs), np.float32)
    return {"obs": obs, "agent_action": action, "behavior_action": action, "human_action": action,
            "takeover": zeros + 1, "intervention_cost": zeros, "next_obs": obs, "terminated": zeros,
            "truncated": zeros, "reward": zeros, "env_cost": zeros}  # fmt: skip


def _synthetic(n=2000, obs_dim=8, seed=0):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(obs_dim, 2)) / 2
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    return obs, np.tanh(obs @ w).astype(np.float32), w


@pytest.mark.parametrize("loss", ["mle", "mse"])
def test_bc_loss_decreases_and_imitates(loss):
    obs, action, w = _synthetic()
    history = []
    config = BCConfig(hidden_sizes=(32, 32), lr=1e-3, loss=loss, update_block=500)
    state = train_bc(obs, action, config, steps=1500, seed=0, history=history)
    assert history[-1]["bc/loss"] < history[0]["bc/loss"] - 0.05
    test_obs = np.random.default_rng(1).normal(size=(200, obs.shape[1])).astype(np.float32)
    pred = haco_policy(state)(test_obs)
    assert pred.shape == (200, 2)
    mse = float(np.mean((pred - np.tanh(test_obs @ w)) ** 2))
    assert mse < 0.01, mse
    assert int(state.step) == 1500


def test_bc_deterministic_and_its_trainer_update(tmp_path):
    """``train_bc`` is deterministic given the seed; the trainer's ``update_many`` over ``K``
    batches of a demo buffer equals ``K`` single updates and lowers the loss."""
    import chex

    from haco_jax.buffer import ReplayBuffer, load_demos
    from haco_jax.learners import bc

    obs, action, _ = _synthetic(n=64)
    config = BCConfig(hidden_sizes=(8,), update_block=50)
    a, b = train_bc(obs, action, config, steps=100, seed=3), train_bc(obs, action, config, steps=100, seed=3)
    np.testing.assert_array_equal(haco_policy(a)(obs[:4]), haco_policy(b)(obs[:4]))
    buf = ReplayBuffer(64, obs.shape[1], 2)
    buf.add_batch(_demo_rows(obs, action))
    buf.save(str(tmp_path / "demos.npz"))
    demos = load_demos(str(tmp_path / "demos.npz"), obs.shape[1], 2)
    idx = np.random.default_rng(0).integers(0, len(demos), (5, 16))
    state = create(config, obs.shape[1], 2, 0)
    many, metrics = bc.update_many(state, demos.gather(idx, bc.BATCH_KEYS))
    one = state
    for k in range(5):
        one, _ = bc.update(one, demos.gather(idx[k], bc.BATCH_KEYS))
    chex.assert_trees_all_close(many, one, rtol=1e-5, atol=1e-6)
    assert int(many.step) == 5 and metrics["bc/loss"].shape == (5,)
    assert float(metrics["bc/loss"][-1]) < float(metrics["bc/loss"][0])


def test_bc_mle_loss_handles_saturated_targets():
    import jax.numpy as jnp

    from haco_jax.learners.bc import _actor

    config = BCConfig(hidden_sizes=(8,))
    state = create(config, 4, 2, 0)
    obs = jnp.zeros((3, 4))
    action = jnp.array([[1.0, -1.0], [0.0, 0.5], [-1.0, 1.0]])
    loss, metrics = bc_loss(state.actor.params, _actor(config, 2), obs, action, "mle")
    assert np.isfinite(float(loss)) and np.isfinite(float(metrics["bc/mse"]))


def test_bc_config_validation():
    with pytest.raises(ValueError):
        BCConfig(loss="l1")
    with pytest.raises(ValueError):
        BCConfig(lr=0.0)


def _check_policy_file(path, state, method):
    """The committed actor of a run acts as the run's final train state."""
    from haco_jax.runs.policy_file import load_policy
    from haco_jax.train_state import act

    policy = load_policy(str(path))
    assert policy.meta["method"] == method and policy.meta["obs_dim"] == state.obs_dim
    obs = np.random.default_rng(0).uniform(-1, 1, (16, state.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(haco_policy(policy)(obs), haco_policy(state)(obs))
    import jax

    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(
        np.asarray(act(policy, obs[0], key, deterministic=True)[0]),
        np.asarray(act(state, obs[0], key, deterministic=True)[0]),
    )


def test_sac_rs_runs_through_the_one_trainer_and_resumes(tmp_path):
    from haco_jax.config import ExperimentConfig, RunConfig, SACConfig
    from haco_jax.evaluation.plotting import read_metrics
    from haco_jax.loop import Trainer
    from haco_jax.training.loop_state import METRIC_COLUMNS

    def config(total_steps):
        run = RunConfig(
            name="sac-tiny",
            run_root=str(tmp_path),
            seed=0,
            total_steps=total_steps,
            eval_every=125,
            eval_episodes=1,
            final_eval_episodes=2,
            checkpoint_every=0,
            progress=False,
            tensorboard=False,
            report_at=(150,),
        )
        return ExperimentConfig.for_method(
            "sac-rs", sac=SACConfig(hidden_sizes=(16, 16), batch_size=16, learning_starts=50), run=run
        )

    trainer = Trainer(config(250))
    try:
        assert type(trainer.gate).__name__ == "NullGate"
        part = trainer.run(max_steps=140)  # interrupted: a checkpoint at step 140
        assert part["interrupted"] and part["env_steps"] == 140
    finally:
        trainer.close()
    trainer = Trainer(config(250), run_dir=str(tmp_path / "sac-tiny"), resume=True)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    run_dir = tmp_path / "sac-tiny"
    for name in ("config.json", "metrics.csv", "eval.json", "summary.json"):
        assert (run_dir / name).exists(), name
    assert summary["method"] == "sac-rs" and summary["run_dir"] == "."
    assert summary["env_steps"] == 250 and summary["updates"] == 201 and summary["takeover_steps"] == 0
    assert set(summary["test"]) == set(TEST_KEYS)
    assert summary["test"]["safe_success_rate"] <= summary["test"]["success_rate"]
    _check_policy_file(run_dir / "policy.msgpack", trainer.learning.state, "sac-rs")
    rep = summary["reports"]["150"]
    assert rep["env_steps"] == 150 and rep["total_safety_violations"] <= summary["total_safety_violations"]
    ev = json.loads((run_dir / "eval.json").read_text())
    assert [h["env_steps"] for h in ev["history"]] == [125, 250] and ev["final"]["episodes"] == 2
    m = read_metrics(str(run_dir))
    assert len(m["env_steps"]) >= 1 and set(METRIC_COLUMNS) <= set(m) and "sac/q_loss" in m
    assert np.all(np.diff(m["total_safety_violations"]) >= 0) and np.all(m["takeover_steps"] == 0)
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["method"] == "sac-rs" and saved["gate"]["kind"] == "none" and "overrides" not in saved
    with pytest.raises(FileExistsError):
        Trainer(config(250))


def test_haco_eval_works_on_a_sac_rs_run_folder(tmp_path):
    from haco_jax.cli import main

    root = str(tmp_path)
    assert (
        main(
            [
                "train",
                "--method",
                "sac-rs",
                "--run.run_root",
                root,
                "--run.name",
                "s",
                "--run.total_steps",
                "60",
                "--sac.hidden_sizes",
                "16,16",
                "--sac.batch_size",
                "8",
                "--sac.learning_starts",
                "20",
                "--run.eval_every",
                "0",
                "--run.final_eval_episodes",
                "1",
                "--run.progress",
                "false",
                "--run.tensorboard",
                "false",
            ]
        )
        == 0
    )
    out = tmp_path / "ev.json"
    assert main(["eval", "--checkpoint", str(tmp_path / "s"), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["episodes"] == 1


def test_bc_trains_through_the_one_trainer(tmp_path):
    """``haco train --method bc``: offline on the demo buffer, as CQL; its summary, evaluation
    and policy file are every run's."""
    from haco_jax.buffer import ReplayBuffer
    from haco_jax.cli import main
    from haco_jax.envs.observation import observation_dim
    from haco_jax.runs.checkpoint import Checkpointer

    rng = np.random.default_rng(0)
    n, obs_dim = 64, observation_dim(240)
    obs = rng.uniform(-1, 1, (n, obs_dim)).astype(np.float32)
    action = np.tile(np.array([[0.5, 0.0]], np.float32), (n, 1))
    buf = ReplayBuffer(n, obs_dim, 2)
    buf.add_batch(_demo_rows(obs, action))
    buf.save(str(tmp_path / "demos.npz"))
    argv = ["train", "--method", "bc", "--bc.demos", str(tmp_path / "demos.npz"), "--bc.batch_size", "8",
            "--bc.hidden_sizes", "8", "--bc.update_block", "10", "--run.total_steps", "20", "--run.eval_every", "0",
            "--run.final_eval_episodes", "1", "--run.progress", "false", "--run.tensorboard", "false",
            "--run.run_root", str(tmp_path), "--run.name", "bc"]  # fmt: skip
    assert main(argv) == 0
    out = tmp_path / "bc"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "bc" and summary["updates"] == 20 and summary["env_steps"] == 0
    assert summary["offline"]["demo_rows"] == n and summary["total_safety_violations"] is None
    assert {"success_rate", "safe_success_rate", "mean_cost", "collisions_per_episode"} <= set(summary["test"])
    config = json.loads((out / "config.json").read_text())
    from haco_jax.config import ExperimentConfig

    template = make_learner(ExperimentConfig.from_dict(config)).create(obs_dim, 2, 0)
    _, state, _, _ = Checkpointer(out / "checkpoints").restore_latest(template)
    assert int(state.step) == 20
    _check_policy_file(out / "policy.msgpack", state, "bc")
