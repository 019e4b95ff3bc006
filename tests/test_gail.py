"""GAIL (SAC generator): the discriminator loss, gradient penalty and learned reward vs float64
NumPy, a discriminator separating two toy distributions, tiny runs through the one trainer
(outputs, checkpoints without the demos, resume), the CLI."""

import json
import os

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax.buffer import ReplayBuffer
from haco_jax.config import ExperimentConfig, GAILConfig, RunConfig
from haco_jax.learners import gail
from tests.reference import f64
from tests.run_helpers import metrics_rows
from tests.tiny_env import TinyDriveEnv

OBS, ACT, B = 5, 2, 24
N_DEMOS = 1237  # an odd row count: no state leaf may have it


# ------------------------------------------------------------------------- float64 references
def disc_forward(params, obs, action):
    """Logits ``(B,)`` and the per-layer tanh activations of the discriminator MLP."""
    p = f64(params)["params"]
    names = sorted(p, key=lambda n: int(n.split("_")[-1]))
    x = np.concatenate([np.asarray(obs, np.float64), np.asarray(action, np.float64)], -1)
    hidden = []
    for name in names[:-1]:
        x = np.tanh(x @ p[name]["kernel"] + p[name]["bias"])
        hidden.append(x)
    return (x @ p[names[-1]]["kernel"] + p[names[-1]]["bias"])[:, 0], hidden


def disc_input_grad(params, obs, action):
    """``d logit / d concat(s, a)`` per row, by hand-written back-propagation: ``(B, O + A)``."""
    p = f64(params)["params"]
    names = sorted(p, key=lambda n: int(n.split("_")[-1]))
    _, hidden = disc_forward(params, obs, action)
    g = np.broadcast_to(p[names[-1]]["kernel"][:, 0], (len(obs), p[names[-1]]["kernel"].shape[0]))
    for name, h in zip(reversed(names[:-1]), reversed(hidden)):
        g = (g * (1.0 - h**2)) @ p[name]["kernel"].T
    return g


def softplus(x):
    return np.logaddexp(0.0, x)


def reference_loss(params, expert, agent, mix, gp):
    """Float64 ``E_E[-log D] + E_pi[-log(1 - D)] + gp * E[(||grad l(x_hat)|| - 1)^2]``."""
    l_e, _ = disc_forward(params, expert["obs"], expert["action"])
    l_a, _ = disc_forward(params, agent["obs"], agent["action"])
    d_e, d_a = 1.0 / (1.0 + np.exp(-l_e)), 1.0 / (1.0 + np.exp(-l_a))
    bce = np.mean(-np.log(d_e)) + np.mean(-np.log(1.0 - d_a))
    m = np.asarray(mix, np.float64)
    obs = m * f64(expert["obs"]) + (1 - m) * f64(agent["obs"])
    act = m * f64(expert["action"]) + (1 - m) * f64(agent["action"])
    norm = np.linalg.norm(disc_input_grad(params, obs, act), axis=-1)
    penalty = np.mean((norm - 1.0) ** 2)
    return bce + gp * penalty, bce, penalty, np.mean(d_e), np.mean(d_a)


def perturbed(params, rng, scale=0.3):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x) + scale * rng.normal(size=x.shape)), params)


def pairs(rng, n=B, shift=0.0, obs_dim=OBS):
    return {
        "obs": (rng.normal(size=(n, obs_dim)) + shift).astype(np.float32),
        "action": np.tanh(rng.normal(size=(n, ACT)) + shift).astype(np.float32),
    }


@pytest.mark.parametrize("gp", [0.0, 10.0])
def test_discriminator_loss_and_penalty_match_float64_reference(gp):
    rng = np.random.default_rng(0)
    config = GAILConfig(disc_hidden_sizes=(16, 12), grad_penalty=gp)
    state = gail.create(config, OBS, ACT, seed=2)
    params = perturbed(state.discriminator.params, rng)
    expert, agent = pairs(rng, shift=0.5), pairs(rng)
    mix = rng.uniform(size=(B, 1)).astype(np.float32)
    loss, metrics = gail.discriminator_loss(params, gail.discriminator_module(config), expert, agent, mix, gp)
    ref, bce, penalty, d_e, d_a = reference_loss(params, expert, agent, mix, gp)
    chex.assert_trees_all_close(
        (loss, metrics["gail/disc_loss"], metrics["gail/d_expert"], metrics["gail/d_agent"]),
        (ref, bce, d_e, d_a),
        rtol=2e-5,
        atol=1e-6,
    )
    if gp:
        chex.assert_trees_all_close(metrics["gail/grad_penalty"], penalty, rtol=2e-5, atol=1e-6)
        assert penalty > 1e-3  # the penalty is exercised, not ~0
    else:
        assert float(metrics["gail/grad_penalty"]) == 0.0


@pytest.mark.parametrize("kind", ["logit", "softplus"])
def test_learned_reward_matches_float64_reference(kind):
    rng = np.random.default_rng(1)
    logits = rng.normal(size=64) * 4
    d = 1.0 / (1.0 + np.exp(-logits))
    ref = np.log(d) - np.log(1.0 - d) if kind == "logit" else -np.log(1.0 - d)
    chex.assert_trees_all_close(gail.learned_reward(jnp.asarray(logits, jnp.float32), kind), ref, rtol=1e-5, atol=1e-5)
    if kind == "softplus":
        assert np.all(np.asarray(gail.learned_reward(jnp.asarray(logits, jnp.float32), kind)) > 0)


def reference_absorbing_bce(params, expert, agent, absorbing):
    """Float64 BCE with DAC's absorbing pair counted once per terminal row of each side."""
    l_e, _ = disc_forward(params, expert["obs"], expert["action"])
    l_a, _ = disc_forward(params, agent["obs"], agent["action"])
    l_abs = disc_forward(params, absorbing["obs"], absorbing["action"])[0][0]
    n_e, n_a = np.sum(expert["terminated"]), np.sum(agent["terminated"])
    side_e = (np.sum(softplus(-l_e)) + n_e * softplus(-l_abs)) / (len(l_e) + n_e)
    side_a = (np.sum(softplus(l_a)) + n_a * softplus(l_abs)) / (len(l_a) + n_a)
    return side_e + side_a, 1.0 / (1.0 + np.exp(-l_abs))


def with_indicator(p, terminated):
    return {"obs": np.asarray(gail.disc_obs(jnp.asarray(p["obs"]), True)), "action": p["action"],
            "terminated": terminated}  # fmt: skip


@pytest.mark.parametrize("gp", [0.0, 10.0])
def test_absorbing_discriminator_loss_matches_float64_reference(gp):
    """With absorbing states the discriminator reads an indicator feature (0 on real pairs), the
    absorbing pair (zeros, indicator 1) enters each side once per terminal row, and the penalty
    stays on the real pairs; without terminal rows the loss is the plain one."""
    rng = np.random.default_rng(4)
    config = GAILConfig(disc_hidden_sizes=(16, 12), grad_penalty=gp, absorbing=True)
    state = gail.create(config, OBS, ACT, seed=2)
    assert state.discriminator.params["params"]["Dense_0"]["kernel"].shape == (OBS + 1 + ACT, 16)
    params = perturbed(state.discriminator.params, rng)
    module, absorbing = gail.discriminator_module(config), gail.absorbing_pair(OBS, ACT)
    np.testing.assert_array_equal(absorbing["obs"], np.eye(OBS + 1)[-1:])
    expert = with_indicator(pairs(rng, shift=0.5), (np.arange(B) % 5 == 0).astype(np.float32))
    agent = with_indicator(pairs(rng), (np.arange(B) % 3 == 0).astype(np.float32))
    mix = rng.uniform(size=(B, 1)).astype(np.float32)
    loss, metrics = gail.discriminator_loss(params, module, expert, agent, mix, gp, absorbing)
    bce, d_abs = reference_absorbing_bce(params, expert, agent, absorbing)
    plain_ref, _, penalty, _, _ = reference_loss(params, expert, agent, mix, gp)
    chex.assert_trees_all_close(
        (metrics["gail/disc_loss"], metrics["gail/d_absorbing"], loss - gp * metrics["gail/grad_penalty"]),
        (bce, d_abs, bce),
        rtol=2e-5,
        atol=1e-6,
    )
    chex.assert_trees_all_close(metrics["gail/grad_penalty"], penalty if gp else 0.0, rtol=2e-5, atol=1e-6)
    assert abs(float(metrics["gail/disc_loss"]) - (plain_ref - gp * penalty)) > 1e-3  # the terms count
    none = {**expert, "terminated": np.zeros(B, np.float32)}, {**agent, "terminated": np.zeros(B, np.float32)}
    loss_none, _ = gail.discriminator_loss(params, module, *none, mix, gp, absorbing)
    chex.assert_trees_all_close(loss_none, plain_ref, rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["logit", "softplus"])
def test_generator_reward_adds_the_absorbing_value_on_terminal_rows(kind):
    rng = np.random.default_rng(6)
    logits, terminated, logit_abs = rng.normal(size=32) * 3, (rng.uniform(size=32) < 0.3).astype(np.float64), -0.7
    plain = np.asarray(gail.learned_reward(jnp.asarray(logits, jnp.float32), kind), np.float64)
    r_abs = logit_abs if kind == "logit" else softplus(logit_abs)
    got = gail.generator_reward(jnp.asarray(logits, jnp.float32), kind, jnp.asarray(terminated, jnp.float32),
                                jnp.asarray(logit_abs, jnp.float32), 0.99)  # fmt: skip
    chex.assert_trees_all_close(got, plain + terminated * 99.0 * r_abs, rtol=1e-5, atol=1e-4)
    chex.assert_trees_all_close(gail.generator_reward(jnp.asarray(logits, jnp.float32), kind), plain, rtol=1e-6)


def test_absorbing_update_pays_the_absorbing_value_on_terminal_rows_only():
    rng = np.random.default_rng(8)
    config = GAILConfig(hidden_sizes=(16, 16), disc_hidden_sizes=(16, 16), batch_size=B, absorbing=True)
    state = gail.create(config, OBS, ACT, seed=0)
    ends = (np.arange(100) % 10 == 0).astype(np.float32)  # every 10th expert row ends an episode
    demos = gail.device_demos({**pairs(rng, 100, shift=1.0), "terminated": ends}, OBS, ACT)
    batch = _agent_batch(rng)
    rewards = {}
    for ends in (0.0, 1.0):
        _, metrics = gail.update(state, {**batch, "terminated": np.full(B, ends, np.float32)}, demos)
        rewards[ends] = float(metrics["gail/reward"])
        assert 0.0 < float(metrics["gail/d_absorbing"]) < 1.0
    # softplus(l_abs) ~ log 2 at a fresh discriminator: the terminal batch earns ~99 x that more
    assert rewards[1.0] - rewards[0.0] > 20.0, rewards
    plain = gail.create(GAILConfig(hidden_sizes=(16, 16), disc_hidden_sizes=(16, 16), batch_size=B), OBS, ACT, 0)
    _, metrics = gail.update(plain, batch, demos)
    assert "gail/d_absorbing" not in metrics


def test_discriminator_separates_two_toy_distributions():
    config = GAILConfig(disc_hidden_sizes=(32, 32))
    state = gail.create(config, 2, ACT, seed=0)
    module = gail.discriminator_module(config)

    @jax.jit
    def step(disc, key):
        k_e, k_a, k_m = jax.random.split(key, 3)
        expert = {"obs": jax.random.normal(k_e, (64, 2)) + 2.0, "action": jnp.full((64, ACT), 0.5)}
        agent = {"obs": jax.random.normal(k_a, (64, 2)) - 2.0, "action": jnp.full((64, ACT), -0.5)}
        return gail.discriminator_step(disc, module, expert, agent, jax.random.uniform(k_m, (64, 1)), 10.0)

    disc, key, first = state.discriminator, jax.random.PRNGKey(0), None
    for _ in range(800):
        key, k = jax.random.split(key)
        disc, metrics = step(disc, k)
        first = first or {k: float(v) for k, v in metrics.items()}
    assert first["gail/disc_loss"] > 1.0  # ~2 log 2 at the start
    rng = np.random.default_rng(5)
    e_obs, a_obs = rng.normal(size=(500, 2)) + 2.0, rng.normal(size=(500, 2)) - 2.0
    d_e = jax.nn.sigmoid(module.apply(disc.params, jnp.asarray(e_obs, jnp.float32), jnp.full((500, ACT), 0.5)))
    d_a = jax.nn.sigmoid(module.apply(disc.params, jnp.asarray(a_obs, jnp.float32), jnp.full((500, ACT), -0.5)))
    assert float(jnp.mean(d_e)) > 0.85 and float(jnp.mean(d_a)) < 0.15
    assert float(jnp.mean((d_e > 0.5))) > 0.95 and float(jnp.mean(d_a < 0.5)) > 0.95


def _saturating_pairs(key, n, expert: bool, obs_dim: int = 259):
    """SafeDriving-like pairs: ``obs_dim`` features near +-1 (as its lidar and navigation
    features), the agent's first 40 uniform on [-1, 1] and its actions shifted."""
    k_obs, k_agent, k_act = jax.random.split(key, 3)
    sign = jnp.where(jnp.arange(obs_dim) % 3 == 0, -1.0, 1.0)
    obs = sign * (1.0 - 0.1 * jnp.abs(jax.random.normal(k_obs, (n, obs_dim))))
    if not expert:
        obs = obs.at[:, :40].set(jax.random.uniform(k_agent, (n, 40), minval=-1.0, maxval=1.0))
    return {"obs": obs, "action": jnp.tanh(jax.random.normal(k_act, (n, ACT)) + (0.5 if expert else 0.0))}


@pytest.mark.parametrize("disc_lr, saturating", [(None, False), (5e-3, True)])
def test_default_discriminator_lr_does_not_saturate_where_the_papers_rate_does(disc_lr, saturating):
    """On SafeDriving-scale inputs the paper's 5e-3 saturates most first-layer tanh units of the
    (default-size) discriminator within 300 steps, which killed the 200K GAIL run at 5e-3
    (D = 0.5, penalty 1; ``experiments/probes/gail_disc_probe.py``); the default ``disc_lr`` keeps them
    live and separates the two sets."""
    config = GAILConfig() if disc_lr is None else GAILConfig(disc_lr=disc_lr)
    disc = gail.create(config, 259, ACT, seed=0).discriminator
    module = gail.discriminator_module(config)

    @jax.jit
    def steps(disc, key):
        def body(d, k):
            k_e, k_a, k_m = jax.random.split(k, 3)
            expert, agent = _saturating_pairs(k_e, 64, True), _saturating_pairs(k_a, 64, False)
            return gail.discriminator_step(d, module, expert, agent, jax.random.uniform(k_m, (64, 1)), 10.0)

        return jax.lax.scan(body, disc, jax.random.split(key, 300))

    disc, metrics = steps(disc, jax.random.PRNGKey(0))
    probe = _saturating_pairs(jax.random.PRNGKey(9), 512, True)
    layer = disc.params["params"]["Dense_0"]
    pre = jnp.concatenate([probe["obs"], probe["action"]], -1) @ layer["kernel"] + layer["bias"]
    saturated = float(jnp.mean(jnp.abs(jnp.tanh(pre)) > 0.99))
    if saturating:
        assert saturated > 0.5, saturated
    else:
        assert saturated < 0.2, saturated
        assert float(metrics["gail/d_expert"][-1]) > 0.8 and float(metrics["gail/d_agent"][-1]) < 0.2


def _agent_batch(rng, n=B):
    p = pairs(rng, n)
    return {
        "obs": p["obs"],
        "behavior_action": p["action"],
        "next_obs": pairs(rng, n)["obs"],
        "terminated": (rng.uniform(size=n) < 0.1).astype(np.float32),
        "reward": np.full(n, 1e6, np.float32),  # never read: GAIL learns without the env reward
        "env_cost": np.full(n, 1e6, np.float32),
    }


def test_update_is_deterministic_ignores_env_reward_and_equals_its_scan():
    rng = np.random.default_rng(3)
    config = GAILConfig(hidden_sizes=(16, 16), disc_hidden_sizes=(16, 16), batch_size=B)
    state = gail.create(config, OBS, ACT, seed=0)
    demos = gail.device_demos(pairs(rng, 100, shift=1.0), OBS, ACT)
    batches = [_agent_batch(rng) for _ in range(3)]
    one = state
    for b in batches:
        one, metrics = gail.update(one, b, demos)
    zeroed = [{**b, "reward": np.zeros(B, np.float32), "env_cost": np.zeros(B, np.float32)} for b in batches]
    many, stacked = gail.update_many(state, {k: np.stack([b[k] for b in zeroed]) for k in zeroed[0]}, demos)
    assert int(one.step) == 3 and stacked["gail/reward"].shape == (3,)
    chex.assert_trees_all_close(many, one, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(stacked["sac/q_loss"][-1]), float(metrics["sac/q_loss"]), rtol=1e-5)
    again = state
    for b in batches:
        again, _ = gail.update(again, b, demos)
    chex.assert_trees_all_equal(again, one)  # the expert minibatches come from the state's key
    assert not np.array_equal(np.asarray(state.rng), np.asarray(one.rng))


def test_demos_errors_are_one_line(tmp_path):
    from haco_jax.buffer import load_demos

    def load(path):
        return gail.demo_pairs(load_demos(path, flag="--gail.demos"))

    with pytest.raises(ValueError, match="--gail.demos is required"):
        load("")
    with pytest.raises(FileNotFoundError, match="--gail.demos .*missing.npz: not found"):
        load(str(tmp_path / "missing.npz"))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a ReplayBuffer"):
        load(str(tmp_path / "bad.npz"))
    with pytest.raises(ValueError, match="obs dim 3 and action dim 2, the env has 260 and 2"):
        load_demos(write_demos(tmp_path / "d.npz"), 260, 2, "--gail.demos")
    demos = load(write_demos(tmp_path / "d.npz"))
    assert demos["obs"].shape == (N_DEMOS, 3) and demos["action"].shape == (N_DEMOS, ACT)
    assert demos["terminated"].shape == (N_DEMOS,) and demos["terminated"].dtype == np.float32
    with pytest.raises(ValueError, match="obs dim 3 and action dim 2, the env has 260 and 2"):
        gail.device_demos(demos, 260, 2, "d.npz")


# ------------------------------------------------------------------------- through the trainer
def write_demos(path, n=N_DEMOS, seed=0, obs_dim=3):
    """A ReplayBuffer .npz of expert rows, TinyDriveEnv-shaped by default (obs 3, action 2):
    full throttle."""
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(n, obs_dim, ACT)
    obs = rng.uniform(0, 1, (n, obs_dim)).astype(np.float32)
    action = np.tile(np.array([[1.0, 0.0]], np.float32), (n, 1))
    zeros = np.zeros(n, np.float32)
    buffer.add_batch({"obs": obs, "agent_action": action, "behavior_action": action, "human_action": action,
                      "takeover": zeros + 1, "intervention_cost": zeros, "next_obs": obs, "terminated": zeros,
                      "truncated": zeros, "reward": zeros, "env_cost": zeros})  # fmt: skip
    buffer.save(path)
    return str(path)


def _config(tmp_path, name, demos, total_steps=120):
    run = RunConfig(name=name, run_root=str(tmp_path), total_steps=total_steps, eval_every=60, eval_episodes=1,
                    final_eval_episodes=1, checkpoint_every=0, progress=False, tensorboard=False)  # fmt: skip
    section = GAILConfig(demos=demos, hidden_sizes=(16, 16), disc_hidden_sizes=(16, 16), batch_size=8,
                         learning_starts=20, update_block=5)  # fmt: skip
    return ExperimentConfig.for_method("gail", run=run, gail=section)


def _trainer(cfg, resume=False):
    from haco_jax.loop import Trainer

    run_dir = os.path.join(cfg.run.run_root, cfg.run.name)
    return Trainer(cfg, env=TinyDriveEnv(7), eval_env=TinyDriveEnv(7), run_dir=run_dir, resume=resume)


def test_tiny_run_writes_outputs_keeps_demos_out_of_checkpoints_and_resumes(tmp_path):
    from haco_jax.runs.checkpoint import Checkpointer
    from tests.test_baselines import _check_policy_file

    demos = write_demos(tmp_path / "demos.npz")
    full = _trainer(_config(tmp_path, "full", demos))
    assert type(full.gate).__name__ == "NullGate" and full.learner.demos["obs"].shape == (N_DEMOS, 3)
    full_summary = full.run()
    full.close()
    run_dir = tmp_path / "full"
    for name in ("config.json", "metrics.csv", "eval.json", "summary.json", "policy.msgpack"):
        assert (run_dir / name).exists(), name
    assert full_summary["method"] == "gail" and full_summary["takeover_steps"] == 0
    assert full_summary["updates"] == 120 - 20 + 1 - (120 - 20 + 1) % 5
    _check_policy_file(run_dir / "policy.msgpack", full.learning.state, "gail")
    rows = metrics_rows(run_dir)
    keys = {"gail/disc_loss", "gail/grad_penalty", "gail/d_expert", "gail/d_agent", "gail/reward", "sac/q_loss"}
    assert rows and keys <= set(rows[0])
    d_expert = [float(r["gail/d_expert"]) for r in rows if r["gail/d_expert"] not in ("", "nan")]
    assert d_expert and all(0.0 < d < 1.0 for d in d_expert)
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["method"] == "gail" and saved["gail"]["demos"] == demos and saved["gate"]["kind"] == "none"
    assert ExperimentConfig.from_dict(saved) == full.config
    # the checkpoint holds no demonstration rows (the learner reads them from the path)
    ckpt = Checkpointer(run_dir / "checkpoints", writer=False)
    try:
        _, state, _, arrays = ckpt.restore_latest(full.learning.state)
    finally:
        ckpt.close()
    assert all(N_DEMOS not in np.shape(x) for x in jax.tree_util.tree_leaves(state))
    assert all(N_DEMOS not in np.shape(x) for x in arrays.values())
    chex.assert_trees_all_equal(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(full.learning.state))

    part = _trainer(_config(tmp_path, "part", demos))
    stopped = part.run(max_steps=53)  # mid-episode, mid-block
    part.close()
    assert stopped["interrupted"] and stopped["env_steps"] == 53
    resumed = _trainer(_config(tmp_path, "part", demos), resume=True)
    summary = resumed.run()
    resumed.close()
    assert metrics_rows(tmp_path / "part") == rows
    for key in ("env_steps", "updates", "takeover_steps", "total_safety_violations", "test"):
        assert summary[key] == full_summary[key], key
    leaves = jax.tree_util.tree_leaves
    chex.assert_trees_all_equal(leaves(resumed.learning.state), leaves(full.learning.state))


def _train_args(root, demos_flags):
    return ["train", "--method", "gail", "--run.run_root", root, "--run.name", "r", "--run.total_steps", "30",
            "--gail.hidden_sizes", "16,16", "--gail.disc_hidden_sizes", "8", "--gail.batch_size", "8",
            "--gail.learning_starts", "10", "--run.eval_every", "0", "--run.final_eval_episodes", "0",
            "--run.progress", "false", "--run.tensorboard", "false", *demos_flags]  # fmt: skip


def test_cli_parses_gail_and_refuses_bad_demos_in_one_line(tmp_path, capsys):
    from haco_jax.cli import build_parser, main
    from haco_jax.config.flags import config_from_args

    demos = write_demos(tmp_path / "demos.npz")
    args = build_parser().parse_args(_train_args(str(tmp_path), ["--gail.demos", demos, "--gail.reward", "logit"]))
    config = config_from_args(args)
    assert config.method == "gail" and config.learner is config.gail and config.gate.kind == "none"
    assert config.gail.demos == demos and config.gail.reward == "logit" and config.gail.disc_hidden_sizes == (8,)
    assert (
        GAILConfig().batch_size == 64
        and GAILConfig().disc_lr == 3e-4
        and GAILConfig().reward == "softplus"
        and GAILConfig().actor_lr == 1e-4
    )
    for flags, message in (([], "--gail.demos is required"), (["--gail.demos", str(tmp_path / "no.npz")], "not found")):
        assert main(_train_args(str(tmp_path), flags)) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "r").exists()
    # the SafeDriving env has 292-dim observations; the tiny demos have 3
    assert main(_train_args(str(tmp_path), ["--gail.demos", demos])) == 2
    err = capsys.readouterr().err
    assert "obs dim 3" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        main(["train", "--method", "gail", "--help"])
    out = capsys.readouterr().out
    assert "--gail.demos" in out and "--gail.grad_penalty" in out


def test_cli_trains_on_safedriving_and_haco_eval_reads_the_checkpoint(tmp_path):
    from haco_jax.cli import main
    from haco_jax.envs.observation import observation_dim

    demos = write_demos(tmp_path / "demos.npz", n=50, obs_dim=observation_dim(240))
    assert main(_train_args(str(tmp_path), ["--gail.demos", demos])) == 0
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["method"] == "gail" and summary["env_steps"] == 30 and summary["updates"] == 21
    out = tmp_path / "ev.json"
    assert main(["eval", "--checkpoint", str(tmp_path / "r"), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["episodes"] == 1
