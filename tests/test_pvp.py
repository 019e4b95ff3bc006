"""PVP (:mod:`haco_jax.learners.pvp`): each loss against a float64 NumPy reference
(:mod:`tests.reference`), the fused objective against the separate losses, TD3's delayed
updates, the takeover-start column, the config, a run through the one trainer (resume,
policy file, ``haco eval``) and closed-loop learning on the one-step copilot task."""

from __future__ import annotations

import json
import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from haco_jax.buffer import ReplayBuffer
from haco_jax.config import ExperimentConfig, PVPConfig, RunConfig, detect_matmul_dtype
from haco_jax.learners import pvp, td3
from haco_jax.loop import Trainer
from tests import reference as ref
from tests.conftest import make_batch
from tests.run_helpers import SCHEDULE, metrics_rows, scripted_trainer
from tests.test_mixed_precision import OneStepEnv, TargetGate

OBS, ACT, B = 9, 2, 40
CONFIG = PVPConfig(hidden_sizes=(32, 24), batch_size=B, matmul_dtype="float32")


def perturbed(tree, rng, scale=0.3):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.asarray(x) + scale * rng.normal(size=np.shape(x)), jnp.float32), tree
    )


def pvp_batch(rng, batch_size=B, obs_dim=OBS):
    """A random batch: takeover rows (odd), some of them takeover starts, every end kind."""
    batch = make_batch(rng, batch_size, obs_dim, ACT)
    batch["takeover_start"] = (batch["takeover"] * (np.arange(batch_size) % 4 == 1)).astype(np.float32)
    return batch


@pytest.fixture
def setup(rng):
    state = pvp.create(CONFIG, OBS, ACT, seed=3)
    actor, critic = pvp.networks(CONFIG, ACT)
    params = {
        "actor": perturbed(state.actor.params, rng),
        "actor_t": perturbed(state.actor.params, rng),
        "q": perturbed(state.q.params, rng),
        "q_t": perturbed(state.q.params, rng),
    }
    return actor, critic, params, pvp_batch(rng), rng.normal(size=(B, ACT)).astype(np.float32)


def test_batch_has_takeover_starts_and_continued_takeovers(setup):
    *_, batch, _ = setup
    start, takeover = batch["takeover_start"], batch["takeover"]
    assert start.sum() > 0 and (takeover * (1 - start)).sum() > 0 and np.all(start <= takeover)


@pytest.mark.parametrize("noise_std, noise_clip", [(0.2, 0.5), (2.0, 0.3)])
def test_target_action_matches_reference(setup, noise_std, noise_clip):
    actor, _, params, batch, noise = setup
    got = td3.target_action(actor, params["actor_t"], batch["next_obs"], noise, noise_std, noise_clip)
    want = ref.td3_target_action(params["actor_t"], batch["next_obs"], noise, noise_std, noise_clip)
    chex.assert_shape(got, (B, ACT))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    if noise_std == 2.0:  # both clips are exercised
        assert np.any(np.abs(np.asarray(got)) == 1.0)


@pytest.mark.parametrize(
    "gamma, pv_weight, bound, stop_td", [(0.99, 1.0, 1.0, True), (0.9, 2.5, 0.5, False), (0.99, 0.0, 1.0, True)]
)
def test_critic_loss_matches_reference(setup, gamma, pv_weight, bound, stop_td):
    _, critic, params, batch, noise = setup
    next_action = np.clip(noise, -1, 1)
    settings = pvp.PVPSettings(gamma, pv_weight, bound, stop_td)
    loss, metrics = pvp.critic_loss(params["q"], params["q_t"], critic, batch, next_action, settings)
    want = ref.pvp_critic_loss(params["q"], params["q_t"], batch, next_action, gamma, pv_weight, bound, stop_td)
    np.testing.assert_allclose(float(loss), want, rtol=1e-4)
    np.testing.assert_allclose(float(metrics["pvp/td_loss"] + metrics["pvp/pv_loss"]), want, rtol=1e-4)


def test_critic_loss_reads_no_reward_and_its_masks_select_the_right_rows(setup):
    _, critic, params, batch, noise = setup
    settings = pvp.PVPSettings(0.99)
    loss, m = pvp.critic_loss(params["q"], params["q_t"], critic, batch, noise, settings)
    changed = dict(batch, reward=batch["reward"] + 5.0, env_cost=1 - batch["env_cost"],
                   intervention_cost=batch["intervention_cost"] + 3.0)  # fmt: skip
    assert float(pvp.critic_loss(params["q"], params["q_t"], critic, changed, noise, settings)[0]) == float(loss)
    # the agent's proposal on agent rows enters nothing (there a_b = a_n is the executed action)
    agent_rows = batch["takeover"] == 0
    moved = dict(batch, agent_action=np.where(agent_rows[:, None], -batch["agent_action"], batch["agent_action"]))
    np.testing.assert_allclose(float(pvp.critic_loss(params["q"], params["q_t"], critic, moved, noise, settings)[0]),
                               float(loss), rtol=1e-6)  # fmt: skip
    # the TD term on takeover starts is dropped: moving their next state changes no TD loss
    starts = batch["takeover_start"] > 0
    shifted = dict(batch, next_obs=np.where(starts[:, None], batch["next_obs"] + 1.0, batch["next_obs"]))
    td = pvp.critic_loss(params["q"], params["q_t"], critic, shifted, noise, settings)[1]["pvp/td_loss"]
    np.testing.assert_allclose(float(td), float(m["pvp/td_loss"]), rtol=1e-6)
    td_all = pvp.critic_loss(params["q"], params["q_t"], critic, shifted, noise, pvp.PVPSettings(0.99, 1.0, 1.0, False))
    assert abs(float(td_all[1]["pvp/td_loss"]) - float(m["pvp/td_loss"])) > 1e-4


def test_actor_loss_matches_reference(setup):
    actor, critic, params, batch, _ = setup
    loss, _ = pvp.actor_loss(params["actor"], params["q"], actor, critic, batch["obs"])
    np.testing.assert_allclose(float(loss), ref.pvp_actor_loss(params["actor"], params["q"], batch["obs"]), rtol=1e-4)


def test_fused_objective_equals_the_separate_losses_in_value_and_gradient(setup):
    actor, critic, params, batch, noise = setup
    settings = pvp.PVPSettings(0.99, 1.5, 1.0, True)
    batch = {k: jnp.asarray(v) for k, v in batch.items()}
    next_action = jnp.clip(jnp.asarray(noise), -1, 1)
    p = {"actor": params["actor"], "q": params["q"]}

    def separate(p):
        lq, _ = pvp.critic_loss(p["q"], params["q_t"], critic, batch, next_action, settings)
        lp, _ = pvp.actor_loss(p["actor"], p["q"], actor, critic, batch["obs"])
        return lq + lp

    fused = lambda p: pvp.pvp_objective(p, params["q_t"], actor, critic, batch, next_action, settings)[0]  # noqa: E731
    v1, g1 = jax.value_and_grad(separate)(p)
    v2, g2 = jax.value_and_grad(fused)(p)
    np.testing.assert_allclose(float(v2), float(v1), rtol=1e-5)
    chex.assert_trees_all_close(g2, g1, rtol=1e-4, atol=1e-5)
    assert optax.global_norm(g1["actor"]) > 0 and optax.global_norm(g1["q"]) > 0


def _leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def test_update_steps_the_critic_every_time_and_the_actor_and_targets_every_policy_delay(rng):
    cfg = PVPConfig(hidden_sizes=(16, 16), batch_size=B, matmul_dtype="float32", policy_delay=2, tau=0.1)
    s0 = pvp.create(cfg, OBS, ACT, seed=0)
    batch = pvp_batch(rng)
    s1, m1 = pvp.update(s0, batch)
    assert not _leaves_equal(s1.q.params, s0.q.params)
    assert _leaves_equal(s1.q.target_params, s0.q.target_params)
    assert _leaves_equal(s1.actor.params, s0.actor.params) and _leaves_equal(s1.actor.opt_state, s0.actor.opt_state)
    assert _leaves_equal(s1.actor.target_params, s0.actor.target_params)
    assert float(m1["pvp/actor_updated"]) == 0.0 and int(s1.step) == 1
    s2, m2 = pvp.update(s1, batch)
    assert float(m2["pvp/actor_updated"]) == 1.0
    assert not _leaves_equal(s2.actor.params, s1.actor.params)
    # both targets: tau * (the stepped online network) + (1 - tau) * target
    chex.assert_trees_all_close(s2.q.target_params, optax.incremental_update(s2.q.params, s1.q.target_params, 0.1))
    chex.assert_trees_all_close(
        s2.actor.target_params, optax.incremental_update(s2.actor.params, s1.actor.target_params, 0.1)
    )
    # the actor's step is Adam's first on the fused objective's actor gradient
    actor, critic = pvp.networks(cfg, ACT)
    grad = jax.grad(lambda a: pvp.actor_loss(a, s1.q.params, actor, critic, jnp.asarray(batch["obs"]))[0])(
        s1.actor.params
    )
    expected = jax.tree_util.tree_map(lambda p, g: p - cfg.actor_lr * g / (jnp.abs(g) + 1e-8), s1.actor.params, grad)
    chex.assert_trees_all_close(s2.actor.params, expected, atol=2e-6)


def test_update_many_equals_repeated_updates(rng):
    cfg = PVPConfig(hidden_sizes=(16, 16), batch_size=B, matmul_dtype="float32")
    state = pvp.create(cfg, OBS, ACT, seed=1)
    batches = [pvp_batch(rng) for _ in range(3)]
    one = state
    for b in batches:
        one, metrics = pvp.update(one, b)
    many, stacked = pvp.update_many(state, {k: np.stack([b[k] for b in batches]) for k in batches[0]})
    chex.assert_trees_all_close(many.q.params, one.q.params, rtol=1e-5, atol=1e-6)
    chex.assert_trees_all_close(many.actor.target_params, one.actor.target_params, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(stacked["pvp/actor_updated"]), [0, 1, 0])
    np.testing.assert_allclose(float(stacked["pvp/td_loss"][-1]), float(metrics["pvp/td_loss"]), rtol=1e-5)


def test_update_refuses_a_batch_without_takeover_start(rng):
    batch = pvp_batch(rng)
    del batch["takeover_start"]
    with pytest.raises(KeyError, match="takeover_start"):
        pvp.update(pvp.create(CONFIG, OBS, ACT, seed=0), batch)


def _rows(takeover, ends, obs_dim=3, act_dim=2):
    n = len(takeover)
    z = np.zeros((n, act_dim), np.float32)
    return {"obs": np.arange(n, dtype=np.float32)[:, None] * np.ones(obs_dim, np.float32), "agent_action": z,
            "behavior_action": z, "human_action": z, "takeover": np.asarray(takeover, np.float32),
            "intervention_cost": np.zeros(n, np.float32), "next_obs": np.zeros((n, obs_dim), np.float32),
            "terminated": np.asarray([e == "t" for e in ends], np.float32),
            "truncated": np.asarray([e == "c" for e in ends], np.float32), "reward": np.zeros(n, np.float32),
            "env_cost": np.zeros(n, np.float32)}  # fmt: skip


def test_takeover_starts_follow_the_time_order_and_episode_ends():
    buf = ReplayBuffer(10, 3, 2)
    # rows:      0  1  2  3  4  5  6  7
    takeover = [1, 1, 0, 1, 1, 1, 0, 1]
    ends = ["", "", "", "", "t", "", "", "c"]  # row 4 ends an episode: row 5 starts one
    buf.add_batch(_rows(takeover, ends))
    np.testing.assert_array_equal(buf.takeover_starts(np.arange(8)), [1, 0, 0, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(buf.takeover_starts(np.array([[1, 5], [0, 2]])), [[0, 1], [1, 0]])
    # wrap around: 4 more rows overwrite rows 0 and 1; the oldest held row (2) has no predecessor
    buf.add_batch(_rows([1, 1, 1, 1], ["", "", "", ""]))
    assert buf.pointer == 2 and len(buf) == 10
    starts = buf.takeover_starts(np.arange(10))
    # row 8 follows row 7 (truncated: a new episode), row 9 follows 8, row 0 follows 9, row 1 follows 0
    np.testing.assert_array_equal(starts, [0, 0, 0, 1, 0, 1, 0, 1, 1, 0])
    buf.data["takeover"][2] = 1.0  # the oldest row: a start whatever the row written before it (1)
    assert buf.takeover_starts(np.array([2]))[0] == 1.0


def test_learner_gather_adds_the_takeover_start_column():
    from haco_jax.learners import make_learner

    learner = make_learner(ExperimentConfig.for_method("pvp"))
    buf = ReplayBuffer(10, 3, 2)
    buf.add_batch(_rows([0, 1, 1, 0], ["", "", "", ""]))
    batch = learner.gather(buf, np.array([[1, 2], [3, 1]]))
    assert set(batch) == set(pvp.BATCH_KEYS)
    np.testing.assert_array_equal(batch["takeover_start"], [[1, 0], [0, 1]])
    np.testing.assert_array_equal(batch["obs"][:, :, 0], [[1, 2], [3, 1]])


def test_config_defaults_are_the_authors_and_invalid_values_are_refused():
    cfg = PVPConfig()
    assert (cfg.gamma, cfg.tau, cfg.actor_lr, cfg.critic_lr, cfg.batch_size) == (0.99, 0.005, 1e-4, 1e-4, 128)
    assert (cfg.takeover_fraction, cfg.learning_starts, cfg.hidden_sizes) == (0.5, 100, (256, 256))
    assert (cfg.pv_weight, cfg.q_value_bound, cfg.policy_delay) == (1.0, 1.0, 2)
    assert (cfg.target_policy_noise, cfg.target_noise_clip, cfg.exploration_noise) == (0.2, 0.5, 0.0)
    assert cfg.stop_td_at_takeover_start and cfg.matmul_dtype == detect_matmul_dtype()
    exp = ExperimentConfig.for_method("pvp")
    assert exp.learner is exp.pvp and exp.gate.kind == "simulated" and exp.needs_human
    assert ExperimentConfig.from_dict(json.loads(json.dumps(exp.to_dict()))) == exp
    for bad in ({"policy_delay": 0}, {"q_value_bound": 0.0}, {"takeover_fraction": 1.5},
                {"stop_td_at_takeover_start": 1}, {"matmul_dtype": "float16"}, {"pv_weight": -1.0}):  # fmt: skip
        with pytest.raises(ValueError, match=next(iter(bad))):
            PVPConfig(**bad)


def test_act_is_td3s_deterministic_action_with_optional_noise():
    state = pvp.create(PVPConfig(hidden_sizes=(16, 16), matmul_dtype="float32"), OBS, ACT, seed=0)
    obs = np.random.default_rng(0).normal(size=(5, OBS)).astype(np.float32)
    actor, _ = pvp.networks(state.config, ACT)
    mode = np.asarray(td3.deterministic_action(actor, state.actor.params, jnp.asarray(obs)))
    key = jax.random.PRNGKey(0)
    for deterministic in (False, True):
        action, new_key = td3.act(state, obs, key, deterministic)
        np.testing.assert_allclose(np.asarray(action), mode, rtol=1e-5, atol=1e-6)
        assert not np.array_equal(np.asarray(new_key), np.asarray(key))
    noisy = state.replace(config=PVPConfig(hidden_sizes=(16, 16), matmul_dtype="float32", exploration_noise=0.5))
    action, _ = td3.act(noisy, obs, key)
    assert np.all(np.abs(np.asarray(action)) <= 1.0) and 0.1 < np.std(np.asarray(action) - mode) < 1.0
    np.testing.assert_allclose(np.asarray(td3.act(noisy, obs, key, deterministic=True)[0]), mode, rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(detect_matmul_dtype() != "bfloat16", reason="bf16 kernels are chosen only where the CPU has them")
def test_every_large_product_of_the_update_is_bf16():
    """HACO's fast path: in the optimized HLO of the bf16 update, forward and backward, every
    product with more than 2^18 multiply-adds reads bf16 operands and accumulates to f32."""
    cfg = PVPConfig(batch_size=512, matmul_dtype="bfloat16")
    state = pvp.create(cfg, 260, 2, seed=0)
    batch = {k: jnp.asarray(v) for k, v in pvp_batch(np.random.default_rng(0), 512, 260).items() if k in pvp.BATCH_KEYS}
    hlo = jax.jit(pvp.update_step).lower(state, batch).compile().as_text()
    shape_of = dict(re.findall(r"%([\w.\-]+) = (\w+\[[\d,]*\])", hlo))
    dots = re.findall(r"= (\w+)\[([\d,]*)\]\{[^}]*\} dot\(%([\w.\-]+), %([\w.\-]+)\)", hlo)
    large = 0
    for out_type, out_dims, lhs, rhs in dots:
        lhs_type, lhs_dims = re.match(r"(\w+)\[([\d,]*)\]", shape_of[lhs]).groups()
        macs = np.prod([int(d) for d in out_dims.split(",") if d]) * max(int(d) for d in lhs_dims.split(","))
        if macs > 2**18:
            large += 1
            assert (lhs_type, shape_of[rhs].split("[")[0], out_type) == ("bf16", "bf16", "f32"), (lhs, rhs)
    assert large >= 12  # actor, target actor, twin critic and its target, forward and backward


# ------------------------------------------------------------------------------ the one trainer
def _config(tmp_path, name, total_steps=60, **pvp_fields):
    run = RunConfig(name=name, run_root=str(tmp_path), total_steps=total_steps, eval_every=20, eval_episodes=1,
                    final_eval_episodes=1, checkpoint_every=0, progress=False, tensorboard=False)  # fmt: skip
    fields = dict(hidden_sizes=(16, 16), batch_size=8, learning_starts=4, update_block=3)
    fields.update(pvp_fields)
    return ExperimentConfig.for_method("pvp", run=run, pvp=PVPConfig(**fields))


def test_tiny_run_writes_outputs_and_resumes_to_the_same_metrics(tmp_path):
    from tests.test_baselines import _check_policy_file

    full = scripted_trainer(_config(tmp_path, "full"))
    assert type(full.learning.state).__name__ == "PVPState"
    summary = full.run()
    full.close()
    run_dir = tmp_path / "full"
    for name in ("config.json", "metrics.csv", "eval.json", "summary.json", "policy.msgpack", "checkpoints"):
        assert (run_dir / name).exists(), name
    assert summary["method"] == "pvp" and summary["takeover_steps"] == len(SCHEDULE)
    assert summary["updates"] == 60 - 4 + 1 - (60 - 4 + 1) % 3
    _check_policy_file(run_dir / "policy.msgpack", full.learning.state, "pvp")
    rows = metrics_rows(run_dir)
    assert rows and {"pvp/td_loss", "pvp/pv_loss", "pvp/q_human", "pvp/q_novice", "policy/loss"} <= set(rows[0])
    pv = [float(r["pvp/pv_loss"]) for r in rows if r["pvp/pv_loss"] not in ("", "nan")]
    assert pv and all(np.isfinite(pv)) and max(pv) > 0
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["method"] == "pvp" and saved["pvp"]["batch_size"] == 8 and saved["gate"]["kind"] != "none"

    part = scripted_trainer(_config(tmp_path, "part"))
    stopped = part.run(max_steps=32)  # mid-episode, mid-block
    part.close()
    assert stopped["interrupted"] and stopped["env_steps"] == 32
    resumed = scripted_trainer(_config(tmp_path, "part"), resume=True)
    resumed_summary = resumed.run()
    resumed.close()
    assert metrics_rows(tmp_path / "part") == rows
    for key in ("env_steps", "updates", "takeover_steps", "total_safety_violations", "test"):
        assert resumed_summary[key] == summary[key], key


def test_haco_train_and_eval_on_the_command_line(tmp_path):
    from haco_jax.cli import main

    args = ["train", "--method", "pvp", "--run.run_root", str(tmp_path), "--run.name", "r", "--run.total_steps",
            "40", "--pvp.hidden_sizes", "16,16", "--pvp.batch_size", "8", "--pvp.learning_starts", "10",
            "--pvp.update_block", "5", "--pvp.q_value_bound", "2", "--run.eval_every", "0",
            "--run.final_eval_episodes", "1", "--run.progress", "false", "--run.tensorboard", "false"]  # fmt: skip
    assert main(args) == 0
    run_dir = tmp_path / "r"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["method"] == "pvp" and summary["updates"] == 30
    assert json.loads((run_dir / "config.json").read_text())["pvp"]["q_value_bound"] == 2.0
    for source in (["--checkpoint", str(run_dir)], ["--policy", str(run_dir / "policy.msgpack")]):
        out = tmp_path / "ev.json"
        assert main(["eval", *source, "--episodes", "1", "--out", str(out)]) == 0
        assert json.loads(out.read_text())["episodes"] == 1


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_copilot_task_learns_to_stop_being_taken_over(tmp_path, dtype):
    """HACO's closed-loop task (tests/test_mixed_precision.py): one decision per episode, the
    human demonstrates TARGET whenever the agent is 0.3 or more away. PVP's proxy values alone
    must teach the actor (every takeover row here is a takeover start, so TD is masked there)."""
    cfg = PVPConfig(hidden_sizes=(64, 64), batch_size=128, learning_starts=64, actor_lr=1e-3, critic_lr=1e-3,
                    update_block=8, matmul_dtype=dtype)  # fmt: skip
    run = RunConfig(name=dtype, run_root=str(tmp_path), total_steps=1200, eval_every=0, final_eval_episodes=0,
                    checkpoint_every=0, progress=False, tensorboard=False)  # fmt: skip
    trainer = Trainer(ExperimentConfig.for_method("pvp", pvp=cfg, run=run), env=OneStepEnv(), eval_env=OneStepEnv(),
                      gate=TargetGate())  # fmt: skip
    trainer.run()
    takeover = trainer.learning.buffer.data["takeover"][: len(trainer.learning.buffer)]
    trainer.close()
    early, late = takeover[:200].mean(), takeover[-200:].mean()
    assert early > 0.7, early  # the untrained policy is mostly taken over
    assert late < 0.1, (early, late)
