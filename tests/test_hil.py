"""HG-DAgger and IWR: the weighted BC loss vs float64 NumPy, zero gradient without takeovers,
tiny runs through the one trainer (outputs, resume), ``haco eval`` on a run folder, the CLI."""

import dataclasses
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax.config import ExperimentConfig, ILConfig, RunConfig
from haco_jax.learners import hil
from haco_jax.train_state import networks
from tests.reference import actor_forward
from tests.run_helpers import SCHEDULE, metrics_rows, scripted_trainer

SECTION = {"hg-dagger": "hg_dagger", "iwr": "iwr"}
CLIP = 1.0 - 1e-6


def _device(batch):
    """The learner's batch keys as float32 device arrays (what its jitted update receives)."""
    return {k: jnp.asarray(v, jnp.float32) for k, v in batch.items() if k in hil.BATCH_KEYS}


def _batch(n=12, obs_dim=5, takeover=None, seed=0):
    rng = np.random.default_rng(seed)
    if takeover is None:
        takeover = (rng.uniform(size=n) < 0.4).astype(np.float32)
    action = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    action[0] = [1.0, -1.0]  # saturated targets are clipped
    return {"obs": rng.normal(size=(n, obs_dim)).astype(np.float32), "behavior_action": action, "takeover": takeover}


def _reference(params, batch, loss, takeover_only):
    """Float64 NumPy weighted BC loss and mode MSE."""
    mean, log_std = actor_forward(params, batch["obs"])
    # the target clipped in float32 (what the learner sees), then float64
    a = np.clip(batch["behavior_action"], np.float32(-CLIP), np.float32(CLIP)).astype(np.float64)
    sq = np.sum((np.tanh(mean) - a) ** 2, axis=-1)
    u = np.arctanh(a)
    log_n = np.sum(-0.5 * ((u - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * np.log(2 * np.pi), axis=-1)
    nll = -(log_n - np.sum(np.log(1 - np.tanh(u) ** 2), axis=-1))
    rows = nll if loss == "mle" else sq
    w = (np.asarray(batch["takeover"]) > 0.5).astype(np.float64) if takeover_only else np.ones(len(rows))
    return np.sum(w * rows) / max(w.sum(), 1.0), np.sum(w * sq) / max(w.sum(), 1.0)


@pytest.mark.parametrize("loss", ["mle", "mse"])
@pytest.mark.parametrize("takeover_only", [True, False], ids=["hg-dagger", "iwr"])
def test_weighted_loss_matches_float64_reference(loss, takeover_only):
    config = ILConfig(hidden_sizes=(16, 16), loss=loss, takeover_only=takeover_only, matmul_dtype="float32")
    state = hil.create(config, 5, 2, seed=1)
    batch = _batch()
    assert 0 < batch["takeover"].sum() < len(batch["takeover"])
    value, metrics = hil.il_loss(
        state.actor.params, networks(config, 2)[0], _device(batch), config.loss, config.takeover_only
    )
    ref, ref_mse = _reference(state.actor.params, batch, loss, takeover_only)
    np.testing.assert_allclose(float(value), ref, rtol=2e-5, atol=1e-5)
    np.testing.assert_allclose(float(metrics["il/mse"]), ref_mse, rtol=2e-5, atol=1e-6)
    assert float(metrics["il/takeover_rows"]) == pytest.approx(batch["takeover"].mean())
    if takeover_only:  # the mean over the takeover rows only
        sub = {k: v[batch["takeover"] > 0.5] for k, v in batch.items()}
        np.testing.assert_allclose(ref, _reference(state.actor.params, sub, loss, False)[0], rtol=1e-12)


def test_hg_dagger_has_zero_gradient_without_takeovermetrics_rows():
    config = ILConfig(hidden_sizes=(16, 16), matmul_dtype="float32")
    state = hil.create(config, 5, 2, seed=0)
    batch = _device(_batch(takeover=np.zeros(12, np.float32)))
    grads = jax.grad(lambda p: hil.il_loss(p, networks(config, 2)[0], batch, "mle", True)[0])(state.actor.params)
    assert all(not np.any(np.asarray(g)) for g in jax.tree_util.tree_leaves(grads))
    new, metrics = hil.update(state, batch)
    assert float(metrics["il/loss"]) == 0.0 and int(new.step) == 1
    for a, b in zip(jax.tree_util.tree_leaves(state.actor.params), jax.tree_util.tree_leaves(new.actor.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # IWR learns from the agent rows too
    iwr = ILConfig(hidden_sizes=(16, 16), takeover_only=False, matmul_dtype="float32")
    grads = jax.grad(lambda p: hil.il_loss(p, networks(iwr, 2)[0], batch, "mle", False)[0])(state.actor.params)
    assert any(np.any(np.asarray(g)) for g in jax.tree_util.tree_leaves(grads))


def test_update_many_equals_repeated_updates():
    config = ILConfig(hidden_sizes=(8,), takeover_only=False, matmul_dtype="float32")
    state = hil.create(config, 5, 2, seed=0)
    batches = [_batch(n=6, seed=s) for s in range(3)]
    stacked = {k: np.stack([b[k] for b in batches]) for k in hil.BATCH_KEYS}
    many, metrics = hil.update_many(state, stacked)
    one = state
    for b in batches:
        one, _ = hil.update(one, b)
    assert metrics["il/loss"].shape == (3,) and int(many.step) == 3
    for a, b in zip(jax.tree_util.tree_leaves(many.actor.params), jax.tree_util.tree_leaves(one.actor.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_experiment_config_sections():
    hg, iwr = ExperimentConfig.for_method("hg-dagger"), ExperimentConfig.for_method("iwr")
    assert hg.learner is hg.hg_dagger and hg.learner.takeover_fraction == 1.0 and hg.learner.takeover_only
    assert iwr.learner is iwr.iwr and iwr.learner.takeover_fraction == 0.5 and not iwr.learner.takeover_only
    assert hg.learner.lr == 4e-4 and hg.learner.batch_size == 256 and hg.gate.kind == "simulated"
    for cfg in (hg, iwr):
        assert ExperimentConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    data = iwr.to_dict()
    data["iwr"] = {"lr": 1e-3}  # missing fields take the section's own defaults
    assert ExperimentConfig.from_dict(data).iwr == ILConfig(lr=1e-3, takeover_fraction=0.5, takeover_only=False)
    with pytest.raises(ValueError):
        ILConfig(takeover_fraction=1.5)
    with pytest.raises(ValueError):
        ILConfig(takeover_only=1)


@pytest.mark.parametrize("method", ["hg-dagger", "iwr", "haco"])
def test_training_action_mode_acts_by_the_mode_and_sample_by_a_draw(method):
    from haco_jax.learners import make_learner

    obs, key = np.random.default_rng(0).normal(size=(4, 5)).astype(np.float32), jax.random.PRNGKey(3)
    exp = ExperimentConfig.for_method(method)
    config = dataclasses.replace(exp.learner, hidden_sizes=(16, 16), matmul_dtype="float32")
    section = SECTION.get(method, method)

    def learner(**changes):
        return make_learner(dataclasses.replace(exp, **{section: dataclasses.replace(config, **changes)}))

    state = learner().create(5, 2, 0)
    mode, _ = learner().act(state, obs, key, deterministic=True)
    drawn, drawn_key = learner().act(state, obs, key)
    by_mode, mode_key = learner(training_action="mode").act(state, obs, key)
    np.testing.assert_array_equal(np.asarray(by_mode), np.asarray(mode))
    assert np.abs(np.asarray(drawn) - np.asarray(mode)).max() > 1e-3  # a real draw
    np.testing.assert_array_equal(np.asarray(mode_key), np.asarray(drawn_key))  # the key advances alike
    with pytest.raises(ValueError, match="training_action"):
        dataclasses.replace(config, training_action="greedy")


def _config(tmp_path, method, name, total_steps=60):
    run = RunConfig(
        name=name,
        run_root=str(tmp_path),
        total_steps=total_steps,
        eval_every=20,
        eval_episodes=1,
        final_eval_episodes=1,
        checkpoint_every=0,
        progress=False,
        tensorboard=False,
    )
    section = getattr(ExperimentConfig.for_method(method), SECTION[method])
    il = dataclasses.replace(section, hidden_sizes=(16, 16), batch_size=8, learning_starts=4, update_block=3)
    return ExperimentConfig.for_method(method, run=run, **{SECTION[method]: il})


@pytest.mark.parametrize("method", ["hg-dagger", "iwr"])
def test_tiny_run_writes_outputs_and_resumes_to_the_same_metrics(tmp_path, method):
    full = scripted_trainer(_config(tmp_path, method, "full"))
    full_summary = full.run()
    full.close()
    run_dir = tmp_path / "full"
    for name in ("config.json", "metrics.csv", "eval.json", "summary.json", "policy.msgpack"):
        assert (run_dir / name).exists(), name
    assert full_summary["method"] == method and full_summary["takeover_steps"] == len(SCHEDULE)
    assert full_summary["updates"] == 60 - 4 + 1
    from tests.test_baselines import _check_policy_file

    _check_policy_file(run_dir / "policy.msgpack", full.learning.state, method)
    rows = metrics_rows(run_dir)
    assert rows and {"il/loss", "il/mse", "il/takeover_rows"} <= set(rows[0])
    share = [float(r["il/takeover_rows"]) for r in rows if r["il/takeover_rows"] not in ("", "nan")]
    assert share and all(0.0 <= s <= 1.0 for s in share)
    if method == "hg-dagger":  # every batch row from the takeover rows once there are any
        assert all(s == 1.0 for s in share)
    else:
        assert all(s <= 0.5 + 1 / 8 for s in share)
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["method"] == method and saved[SECTION[method]]["batch_size"] == 8

    part = scripted_trainer(_config(tmp_path, method, "part"))
    stopped = part.run(max_steps=32)  # mid-episode, mid-block
    part.close()
    assert stopped["interrupted"] and stopped["env_steps"] == 32
    resumed = scripted_trainer(_config(tmp_path, method, "part"), resume=True)
    summary = resumed.run()
    resumed.close()
    assert metrics_rows(tmp_path / "part") == rows
    for key in ("env_steps", "updates", "takeover_steps", "total_safety_violations", "test"):
        assert summary[key] == full_summary[key], key


def _train_args(root, method, *extra):
    section = SECTION[method]
    return ["train", "--method", method, "--run.run_root", root, "--run.name", "r", "--run.total_steps", "40",
            f"--{section}.hidden_sizes", "16,16", f"--{section}.batch_size", "8", f"--{section}.learning_starts",
            "10", "--run.eval_every", "0", "--run.final_eval_episodes", "1", "--run.progress", "false",
            "--run.tensorboard", "false", *extra]  # fmt: skip


@pytest.mark.parametrize("method", ["hg-dagger", "iwr"])
def test_haco_eval_works_on_a_run_folder(tmp_path, method):
    from haco_jax.cli import main

    assert main(_train_args(str(tmp_path), method)) == 0
    out = tmp_path / "ev.json"
    assert main(["eval", "--checkpoint", str(tmp_path / "r"), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["episodes"] == 1
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["method"] == method


def test_cli_refuses_no_gate_and_lists_the_section_flags(tmp_path, capsys):
    from haco_jax.cli import main

    assert main(_train_args(str(tmp_path), "iwr", "--gate.kind", "none")) == 2
    err = capsys.readouterr().err
    assert "needs a human gate" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit):
        main(["train", "--method", "hg-dagger", "--help"])
    out = capsys.readouterr().out
    assert "--hg_dagger.takeover_fraction" in out and "--iwr.takeover_only" in out
    assert "hg-dagger" in out


def test_resume_refuses_another_hidden_size(tmp_path):
    from haco_jax.training.resume import ResumeError

    t = scripted_trainer(_config(tmp_path, "iwr", "run", total_steps=20))
    t.run(max_steps=10)
    t.close()
    cfg = _config(tmp_path, "iwr", "run", total_steps=20)
    cfg = dataclasses.replace(cfg, iwr=dataclasses.replace(cfg.iwr, hidden_sizes=(32, 32)))
    with pytest.raises(ResumeError, match="iwr.hidden_sizes"):
        scripted_trainer(cfg, resume=True)


# ------------------------------------------------------------------------- the paper's warm-up
W_EXPERT = np.array([[0.9, -0.6], [-0.4, 0.8], [0.5, 0.3]], np.float32)  # obs 3 -> action 2


def _linear_demos(path, n=400, seed=0):
    """A ReplayBuffer .npz of ``n`` TinyDriveEnv-shaped rows (obs 3, action 2) of the fixed linear
    expert ``a = tanh(obs @ W_EXPERT)``, stored as collect_demos.py stores them (takeover 1)."""
    from haco_jax.buffer import ReplayBuffer

    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    action = np.tanh(obs @ W_EXPERT).astype(np.float32)
    zeros = np.zeros(n, np.float32)
    buffer = ReplayBuffer(n, 3, 2)
    buffer.add_batch({"obs": obs, "agent_action": action, "behavior_action": action, "human_action": action,
                      "takeover": zeros + 1, "intervention_cost": zeros, "next_obs": obs, "terminated": zeros,
                      "truncated": zeros, "reward": zeros, "env_cost": zeros})  # fmt: skip
    buffer.save(path)
    return str(path), obs, action


def _mode_mse(state, obs, action):
    actor = networks(state.config, state.act_dim)[0]
    mean, _ = actor.apply(state.actor.params, jnp.asarray(obs))
    return float(jnp.mean((jnp.tanh(mean) - action) ** 2))


def test_warm_up_fits_a_linear_expert_deterministically(tmp_path):
    _, obs, action = _linear_demos(tmp_path / "demos.npz")
    config = ILConfig(hidden_sizes=(32, 32), batch_size=64, lr=3e-3, matmul_dtype="float32")
    fresh = hil.create(config, 3, 2, seed=0)
    warm, metrics = hil.warm_up(fresh, obs, action, 1200, seed=0)  # chunks of 500 + a remainder
    before, after = _mode_mse(fresh, obs, action), _mode_mse(warm, obs, action)
    assert before > 0.1 and after < 0.01 * before, (before, after)
    assert int(warm.step) == 1200 and float(metrics["il/takeover_rows"]) == 1.0
    again, _ = hil.warm_up(fresh, obs, action, 1200, seed=0)
    chex.assert_trees_all_equal(warm.actor.params, again.actor.params)
    other, _ = hil.warm_up(fresh, obs, action, 1200, seed=1)  # other minibatches
    leaves = jax.tree_util.tree_leaves
    assert any(not np.array_equal(a, b) for a, b in zip(leaves(other.actor.params), leaves(warm.actor.params)))
    same, none = hil.warm_up(fresh, obs, action, 0, seed=0)
    assert same is fresh and none == {}


@pytest.mark.parametrize("method, flag", [("hg-dagger", 1.0), ("iwr", 0.0)])
def test_warm_up_rows_start_the_buffer_with_the_methods_flag_and_warm_the_actor(tmp_path, method, flag):
    from haco_jax.learners import make_learner

    path, obs, action = _linear_demos(tmp_path / "demos.npz")
    section = SECTION[method]
    il = dataclasses.replace(getattr(ExperimentConfig.for_method(method), section), hidden_sizes=(32, 32),
                             batch_size=64, lr=3e-3, warmup_demos=path, warmup_rows=300, warmup_steps=600)  # fmt: skip
    learner = make_learner(ExperimentConfig.for_method(method, **{section: il}))
    buffer = learner.initial_buffer(3, 2, total_steps=50)
    assert buffer.capacity == 300 + 50 + 1 and len(buffer) == 300
    np.testing.assert_array_equal(buffer.data["obs"][:300], obs[:300])
    np.testing.assert_array_equal(buffer.data["behavior_action"][:300], action[:300])
    assert np.all(buffer.data["takeover"][:300] == flag)
    fresh = learner.create(3, 2, seed=0)
    warm = learner.warm_start(fresh, seed=0)
    assert _mode_mse(warm, obs, action) < 0.1 * _mode_mse(fresh, obs, action)
    cold = make_learner(ExperimentConfig.for_method(method, **{section: dataclasses.replace(il, warmup_demos="")}))
    assert cold.warm_start(fresh, seed=0) is fresh and len(cold.initial_buffer(3, 2, total_steps=50)) == 0
    with pytest.raises(ValueError, match="holds only 400 rows"):
        make_learner(
            ExperimentConfig.for_method(method, **{section: dataclasses.replace(il, warmup_rows=401)})
        ).warm_start(fresh, seed=0)
    with pytest.raises(FileNotFoundError, match=f"--{section}.warmup_demos"):
        make_learner(ExperimentConfig.for_method(method, **{section: dataclasses.replace(il, warmup_demos="no.npz")}))


def test_warm_started_run_resumes_to_the_same_metrics_without_warming_up_again(tmp_path, monkeypatch):
    path, _, _ = _linear_demos(tmp_path / "demos.npz")
    calls = []
    real_warm_up = hil.warm_up
    monkeypatch.setattr(hil, "warm_up", lambda *a, **k: calls.append(1) or real_warm_up(*a, **k))

    def config(name):
        cfg = _config(tmp_path, "iwr", name)
        return dataclasses.replace(cfg, iwr=dataclasses.replace(cfg.iwr, warmup_demos=path, warmup_rows=100,
                                                                warmup_steps=40))  # fmt: skip

    full = scripted_trainer(config("full"))
    full_summary = full.run()
    full.close()
    assert full_summary["env_steps"] == 60 and full_summary["takeover_steps"] == len(SCHEDULE)  # demos not counted
    assert len(full.learning.buffer) == 100 + 60
    part = scripted_trainer(config("part"))
    assert int(part.learning.state.step) == 40  # warmed up before the first env step
    part.run(max_steps=32)
    part.close()
    assert len(calls) == 2
    resumed = scripted_trainer(config("part"), resume=True)
    assert len(calls) == 2  # the checkpoint's state, no second warm-up
    summary = resumed.run()
    resumed.close()
    assert metrics_rows(tmp_path / "part") == metrics_rows(tmp_path / "full")
    for key in ("env_steps", "updates", "takeover_steps", "total_safety_violations", "test"):
        assert summary[key] == full_summary[key], key
