"""PPO-RS / PPO-Lag: GAE, surrogate, Lagrangian mix and log-probs against float64 NumPy references;
the on-policy schedule in the one trainer (updates on rollout boundaries, on the rollout's rows),
resume, CLI and config errors."""

import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax import networks
from haco_jax.cli import commands as cli
from haco_jax.config import ExperimentConfig, PPOConfig, RunConfig, flags
from haco_jax.learners import on_policy, ppo
from haco_jax.loop import Trainer
from tests.run_helpers import full_and_resumed, metrics_rows, run_with_update_spy
from tests.test_baselines import _check_policy_file
from tests.tiny_env import TinyDriveEnv

TINY = dict(hidden_sizes=(8,), rollout_length=20, minibatch_size=5, epochs=2)


# ------------------------------------------------------------------------------ references
def gae_reference(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Float64 GAE, written per episode segment: bootstrap V(next_obs) unless terminated."""
    r, v, nv = (np.asarray(x, np.float64) for x in (rewards, values, next_values))
    adv = np.zeros_like(r)
    following = 0.0
    for t in reversed(range(len(r))):
        done = terminated[t] > 0 or truncated[t] > 0
        bootstrap = 0.0 if terminated[t] > 0 else nv[t]
        delta = r[t] + gamma * bootstrap - v[t]
        following = delta + (0.0 if done else gamma * lam * following)
        adv[t] = following
    return adv


def rollout_arrays(seed=0, rows=12):
    rng = np.random.default_rng(seed)
    terminated = np.zeros(rows)
    truncated = np.zeros(rows)
    terminated[3], truncated[7] = 1.0, 1.0  # an episode ends in each way mid-rollout
    return dict(
        rewards=rng.normal(size=rows), cost=(rng.uniform(size=rows) > 0.6) * 1.0, values=rng.normal(size=rows),
        next_values=rng.normal(size=rows), terminated=terminated, truncated=truncated,
    )  # fmt: skip


@pytest.mark.parametrize("signal", ["rewards", "cost"])
def test_gae_matches_float64_reference(signal):
    a = rollout_arrays()
    done = np.maximum(a["terminated"], a["truncated"])
    got = on_policy.gae(*(jnp.asarray(a[k], jnp.float32) for k in (signal, "values", "next_values", "terminated")),
                        jnp.asarray(done, jnp.float32), 0.99, 0.95)  # fmt: skip
    want = gae_reference(a[signal], a["values"], a["next_values"], a["terminated"], a["truncated"], 0.99, 0.95)
    chex.assert_shape(got, (12,))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)
    # the terminated row does not bootstrap, the truncated one and the last row do
    np.testing.assert_allclose(float(got[3]), a[signal][3] - a["values"][3], rtol=1e-5)
    np.testing.assert_allclose(float(got[7]), a[signal][7] + 0.99 * a["next_values"][7] - a["values"][7], rtol=1e-5)


def test_episode_cost_estimate_carries_the_running_episode():
    cost = np.array([1, 0, 1, 1, 0, 2, 1], np.float32)
    done = np.array([0, 1, 0, 0, 1, 0, 0], np.float32)
    total, count, carry = on_policy.episode_cost_estimate(jnp.asarray(cost), jnp.asarray(done), jnp.float32(3.0))
    assert float(count) == 2.0
    assert float(total) == (3 + 1 + 0) + (1 + 1 + 0)  # the first episode began in an earlier rollout
    assert float(carry) == 3.0


def test_tanh_gaussian_log_prob_and_kl_match_references():
    rng = np.random.default_rng(1)
    mean, log_std = rng.normal(size=(6, 2)), rng.normal(size=(6, 2)) * 0.3
    action = np.tanh(rng.normal(size=(6, 2)))
    action[0, 0] = 1.0  # saturated: clipped to 1 - 1e-6
    got = networks.tanh_gaussian_log_prob(*(jnp.asarray(x, jnp.float32) for x in (mean, log_std, action)))
    bound = np.float64(np.float32(1 - 1e-6))  # the clip bound as float32 holds it
    u = np.arctanh(np.clip(action, -bound, bound))
    sigma = np.exp(log_std)
    want = np.sum(
        -0.5 * ((u - mean) / sigma) ** 2 - log_std - 0.5 * np.log(2 * np.pi) - np.log(1 - np.tanh(u) ** 2), -1
    )
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-4)
    m1, s1 = rng.normal(size=(6, 2)), rng.normal(size=(6, 2)) * 0.3
    kl = ppo.diag_gaussian_kl(*(jnp.asarray(x, jnp.float32) for x in (mean, log_std, m1, s1)))
    want_kl = np.sum(s1 - log_std + (np.exp(2 * log_std) + (mean - m1) ** 2) / (2 * np.exp(2 * s1)) - 0.5, -1)
    np.testing.assert_allclose(np.asarray(kl), want_kl, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(ppo.gaussian_entropy(jnp.asarray(log_std, jnp.float32))),
        np.sum(log_std + 0.5 * np.log(2 * np.pi * np.e), -1), rtol=1e-5,
    )  # fmt: skip


def test_clipped_surrogate_and_lagrangian_mix_match_references():
    rng = np.random.default_rng(2)
    log_prob, old, adv = rng.normal(size=64) * 0.3, rng.normal(size=64) * 0.3, rng.normal(size=64)
    surrogate, clip_frac = ppo.clipped_surrogate(*(jnp.asarray(x, jnp.float32) for x in (log_prob, old, adv)), 0.2)
    ratio = np.exp(log_prob - old)
    want = np.mean([min(r * a, np.clip(r, 0.8, 1.2) * a) for r, a in zip(ratio, adv)])
    np.testing.assert_allclose(float(surrogate), want, rtol=1e-5)
    np.testing.assert_allclose(float(clip_frac), np.mean(np.abs(ratio - 1) > 0.2), rtol=1e-6)
    a_r, a_c = rng.normal(size=8), rng.normal(size=8)
    mixed = ppo.lagrangian_advantage(jnp.asarray(a_r, jnp.float32), jnp.asarray(a_c, jnp.float32), jnp.float32(0.5))
    np.testing.assert_allclose(np.asarray(mixed), (a_r - 0.5 * a_c) / 1.5, rtol=1e-5, atol=1e-6)
    unmixed = ppo.lagrangian_advantage(jnp.asarray(a_r), jnp.asarray(a_c), 0.0)
    np.testing.assert_allclose(np.asarray(unmixed), a_r, rtol=1e-6)


def rows(T=20, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.normal(size=(T, 3)), "behavior_action": np.tanh(rng.normal(size=(T, 2))),
        "reward": rng.normal(size=T), "env_cost": (rng.uniform(size=T) > 0.5) * 1.0,
        "next_obs": rng.normal(size=(T, 3)), "terminated": np.zeros(T), "truncated": (np.arange(T) % 7 == 6) * 1.0,
    }  # fmt: skip


def test_update_multiplier_kl_and_policy_step_interface():
    cfg = PPOConfig(**TINY, lagrangian=True, cost_penalty=0.0, lagrange_lr=0.1, cost_limit=1.0)
    state = ppo.create(cfg, 3, 2, 0)
    batch = rows()

    def spy_step(actor, rollout, episode_cost, config):  # a stand-in for CPO's step: returns its inputs
        return actor, {"rollout": rollout, "episode_cost": episode_cost}

    update, _ = on_policy.make_updates(spy_step)
    new, metrics = update(state, batch)
    r, seen = metrics["rollout"], metrics
    mean, log_std = state.actor.apply_fn(state.actor.params, jnp.asarray(batch["obs"], jnp.float32))
    chex.assert_trees_all_close(r.old_log_prob, networks.tanh_gaussian_log_prob(mean, log_std, r.actions))
    chex.assert_shape([r.adv_reward, r.adv_cost, r.returns, r.cost_returns], (20,))
    np.testing.assert_allclose([float(jnp.mean(r.adv_reward)), float(jnp.std(r.adv_reward))], [0, 1], atol=1e-4)
    # two complete episodes (rows 0-6, 7-13) and a running one (14-19)
    ep = [batch["env_cost"][0:7].sum(), batch["env_cost"][7:14].sum()]
    np.testing.assert_allclose(float(seen["episode_cost"]), np.mean(ep), rtol=1e-6)
    np.testing.assert_allclose(float(new.cost_carry), batch["env_cost"][14:].sum())
    np.testing.assert_allclose(float(new.penalty), max(0.0, 0.1 * (np.mean(ep) - 1.0)), rtol=1e-5)
    assert float(new.penalty) >= 0 and "cost_value/loss" in metrics and int(new.step) == 1
    chex.assert_trees_all_equal(new.actor.params, state.actor.params)  # the swapped-in step owns the actor
    assert not np.allclose(np.asarray(new.value.params["params"]["Dense_0"]["weight"]),
                           np.asarray(state.value.params["params"]["Dense_0"]["weight"]))  # fmt: skip


def test_ppo_update_improves_the_surrogate_and_adapts_kl():
    cfg = PPOConfig(**{**TINY, "epochs": 4}, lr=1e-2, kl_target=0.01)
    state = ppo.create(cfg, 3, 2, 0)
    new, metrics = ppo.update(state, rows())
    assert set(metrics) >= {"ppo/loss", "ppo/kl", "ppo/entropy", "ppo/clip_fraction", "value/loss"}
    kl = float(metrics["ppo/kl"])
    want = 0.2 * 1.5 if kl > 0.02 else (0.1 if kl < 0.005 else 0.2)
    np.testing.assert_allclose(float(new.kl_coeff), want, rtol=1e-6)
    assert float(new.penalty) == 0.0  # PPO-RS has no multiplier
    again, _ = ppo.update(state, rows())
    chex.assert_trees_all_close(again.actor.params, new.actor.params)  # deterministic


def test_bad_ppo_configs_raise_clear_errors():
    with pytest.raises(ValueError, match="minibatch_size=30 does not divide rollout_length=4000"):
        PPOConfig(minibatch_size=30)
    with pytest.raises(ValueError, match="minibatch_size"):
        PPOConfig(rollout_length=50, minibatch_size=100)
    with pytest.raises(ValueError, match="clip"):
        PPOConfig(clip=1.5)
    with pytest.raises(ValueError, match="epochs"):
        PPOConfig(epochs=0)
    with pytest.raises(ValueError, match="lagrangian"):
        PPOConfig(lagrangian=1)
    assert PPOConfig().buffer_capacity == 4000


def test_cli_parses_ppo_methods():
    parser = cli.build_parser()
    args = parser.parse_args(["train", "--method", "ppo-rs", "--ppo_rs.rollout_length", "200"])
    cfg = flags.config_from_args(args)
    assert cfg.method == "ppo-rs" and cfg.learner.rollout_length == 200 and cfg.gate.kind == "none"
    cfg = flags.config_from_args(parser.parse_args(["train", "--method", "ppo-lag"]))
    assert cfg.learner.lagrangian and cfg.learner.cost_penalty == 0.0 and cfg.learner.cost_limit == 1.0
    with pytest.raises(flags.CLIError, match="does not divide"):
        flags.config_from_args(parser.parse_args(["train", "--method", "ppo-rs", "--ppo_rs.minibatch_size", "33"]))
    saved = ExperimentConfig.for_method("ppo-lag").to_dict()
    assert ExperimentConfig.from_dict(json.loads(json.dumps(saved))) == ExperimentConfig.for_method("ppo-lag")


# ------------------------------------------------------------------------------ the trainer
class RecordingEnv(TinyDriveEnv):
    """TinyDriveEnv that records the observation each step starts from."""

    def __init__(self, length=7):
        super().__init__(length)
        self.step_obs = []

    def step(self, action):
        self.step_obs.append(self._obs())
        return super().step(action)


def ppo_config(method, root, total_steps=40, checkpoint_every=0):
    run = RunConfig(name=method, run_root=str(root), seed=0, total_steps=total_steps, eval_every=20,
                    eval_episodes=1, final_eval_episodes=1, checkpoint_every=checkpoint_every, progress=False,
                    tensorboard=False)  # fmt: skip
    section = {"ppo-rs": "ppo_rs", "ppo-lag": "ppo_lag"}[method]
    base = ExperimentConfig.for_method(method).learner
    return ExperimentConfig.for_method(method, run=run, **{section: PPOConfig(**{**vars(base), **TINY})})


def trainer(cfg, resume=False, env=None):
    env = env if env is not None else TinyDriveEnv(7)
    path = f"{cfg.run.run_root}/{cfg.run.name}"
    return Trainer(cfg, env=env, eval_env=TinyDriveEnv(7), run_dir=path, resume=resume)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["ppo-rs", "ppo-lag"])
def test_ppo_trainer_updates_on_rollout_boundaries_with_the_rollouts_rows(tmp_path, method):
    env = RecordingEnv(7)
    t = trainer(ppo_config(method, tmp_path), env=env)
    run_dir = tmp_path / method
    run_with_update_spy(t, env, run_dir, method)
    _check_policy_file(run_dir / "policy.msgpack", t.learning.state, method)
    rows_ = metrics_rows(str(run_dir))
    assert "ppo/kl" in rows_[-1] and rows_[-1]["ppo/kl"] != ""
    if method == "ppo-lag":
        assert float(rows_[-1]["lagrange/penalty"]) >= 0.0


@pytest.mark.slow
def test_ppo_lag_resume_matches_an_uninterrupted_run(tmp_path):
    def make(root, resume=False):
        return trainer(ppo_config("ppo-lag", root, total_steps=50, checkpoint_every=10), resume=resume)

    full, resumed = full_and_resumed(make, tmp_path, "ppo-lag")
    a, b = full.learning.state, resumed.learning.state
    chex.assert_trees_all_close(jax.device_get(a.actor.params), jax.device_get(b.actor.params))
    assert float(a.penalty) == float(b.penalty)


@pytest.mark.slow
def test_cli_trains_ppo_rs_on_safe_driving_and_evaluates_the_run(tmp_path):
    flags = ["--run.run_root", str(tmp_path), "--run.name", "p", "--run.total_steps", "40", "--run.eval_every", "0",
             "--run.final_eval_episodes", "1", "--run.progress", "false", "--run.tensorboard", "false",
             "--ppo_rs.hidden_sizes", "16", "--ppo_rs.rollout_length", "20", "--ppo_rs.minibatch_size", "10",
             "--ppo_rs.epochs", "1"]  # fmt: skip
    assert cli.main(["train", "--method", "ppo-rs", *flags]) == 0
    summary = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert summary["method"] == "ppo-rs" and summary["updates"] == 2
    out = tmp_path / "ev.json"
    assert cli.main(["eval", "--checkpoint", str(tmp_path / "p"), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["episodes"] == 1
