"""``--method cpo``: the adapter from the on-policy rollout to CPO's step (centred, unscaled cost
advantages; the mean episode length as the cost horizon, carried across rollouts) against a
float64 hand computation; the update (no multiplier, the cost value trained); the one trainer
(updates on rollout boundaries, run folder, policy file, resume); CLI and config."""

import json
import types

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax import networks
from haco_jax.cli import commands as cli
from haco_jax.config import CPOConfig, ExperimentConfig, RunConfig, flags
from haco_jax.learners import cpo, cpo_learner, make_learner, on_policy
from haco_jax.learners.cpo_learner import CPOLearner
from tests.run_helpers import full_and_resumed, metrics_rows, run_with_update_spy
from tests.test_baselines import _check_policy_file
from tests.test_ppo import RecordingEnv, gae_reference, rows, trainer

TINY = dict(hidden_sizes=(8,), rollout_length=20, minibatch_size=5, epochs=2)


def values64(ts, x):
    """``V(x)`` (T,) of a value TrainState, as float64."""
    return np.asarray(ts.apply_fn(ts.params, jnp.asarray(x, jnp.float32), rows=True)[0], np.float64)


def spy_updates(monkeypatch):
    """``update`` of the CPO learner with ``cpo.cpo_policy_step`` replaced by a spy returning its inputs."""

    def spy(actor, batch, episode_cost, config, horizon=None):
        return actor, {"batch": batch, "episode_cost": episode_cost, "horizon": jnp.asarray(horizon, jnp.float32)}

    monkeypatch.setattr(cpo, "cpo_policy_step", spy)
    return on_policy.make_updates(cpo_learner.policy_step)[0]  # a fresh jit: traces the spy


def test_adapter_passes_centred_cost_advantages_and_the_episode_length_horizon(monkeypatch):
    cfg = CPOConfig(**TINY)
    state = cpo_learner.create(cfg, 3, 2, 0)
    batch = rows()  # episodes end (truncated) at rows 6 and 13; rows 14-19 run on
    new, seen = spy_updates(monkeypatch)(state, batch)
    got = {k: np.asarray(v, np.float64) for k, v in seen["batch"].items()}
    assert set(got) == set(cpo.BATCH_KEYS)
    chex.assert_shape([got["advantages"], got["cost_advantages"], got["old_log_prob"]], (20,))
    # float64 by hand: GAE of the unshaped reward (standardized) and of the cost (centred only)
    args = (batch["terminated"], batch["truncated"], 0.99, 0.95)
    v, v_next = values64(state.value, batch["obs"]), values64(state.value, batch["next_obs"])
    adv_r = gae_reference(batch["reward"], v, v_next, *args)
    vc, vc_next = values64(state.cost_value, batch["obs"]), values64(state.cost_value, batch["next_obs"])
    adv_c = gae_reference(batch["env_cost"], vc, vc_next, *args)
    np.testing.assert_allclose(got["advantages"], (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got["cost_advantages"], adv_c - adv_c.mean(), rtol=1e-4, atol=1e-5)
    assert abs(got["cost_advantages"].std() - 1.0) > 0.05  # in cost units, not standardized
    np.testing.assert_allclose(got["actions"], batch["behavior_action"], rtol=1e-6)
    np.testing.assert_allclose(got["obs"], batch["obs"], rtol=1e-6)
    mean, log_std = state.actor.apply_fn(state.actor.params, jnp.asarray(batch["obs"], jnp.float32))
    want_lp = networks.tanh_gaussian_log_prob(mean, log_std, jnp.asarray(batch["behavior_action"], jnp.float32))
    np.testing.assert_allclose(got["old_log_prob"], np.asarray(want_lp), rtol=1e-5, atol=1e-5)
    # J_c: mean cost of the two ended episodes; horizon: their mean length 7
    ep_cost = np.mean([batch["env_cost"][0:7].sum(), batch["env_cost"][7:14].sum()])
    np.testing.assert_allclose(float(seen["episode_cost"]), ep_cost, rtol=1e-6)
    assert float(seen["horizon"]) == 7.0 and float(new.length_carry) == 6.0
    assert float(new.penalty) == 0.0 and "lagrange/penalty" not in seen  # no multiplier for CPO
    assert "cost_value/loss" in seen


def test_episode_length_is_carried_across_rollouts(monkeypatch):
    update = spy_updates(monkeypatch)
    state = cpo_learner.create(CPOConfig(**TINY), 3, 2, 0)
    none_ends = {**rows(), "truncated": np.zeros(20)}
    first, seen = update(state, none_ends)
    assert float(seen["horizon"]) == 20.0  # no episode has ended yet: the running one's length
    ends = np.zeros(20)
    ends[[2, 9]] = 1.0  # the running episode (20 + 3 steps) ends at row 2, the next one (7) at row 9
    second, seen = update(first, {**rows(seed=1), "truncated": ends})
    assert float(seen["horizon"]) == pytest.approx((23 + 7) / 2) and float(second.length_carry) == 10.0
    third, seen = update(second, {**rows(seed=2), "truncated": np.zeros(20)})
    assert float(seen["horizon"]) == 15.0 and float(third.length_carry) == 30.0  # kept while none ends
    rollout = types.SimpleNamespace(episode_length=third.episode_length)
    assert float(cpo_learner.step_horizon(rollout, CPOConfig(**TINY, cost_horizon=50.0))) == 50.0  # fixed by config
    assert float(cpo_learner.step_horizon(rollout, CPOConfig(**TINY))) == 15.0


def test_cpo_update_takes_a_trust_region_step_without_a_multiplier():
    cfg = CPOConfig(**TINY)
    state = cpo_learner.create(cfg, 3, 2, 0)
    new, metrics = cpo_learner.update(state, rows())
    assert set(CPOLearner.metric_keys) <= set(metrics)
    assert float(metrics["cpo/kl"]) <= cfg.target_kl * (1 + 1e-5)
    assert float(metrics["cpo/c"]) == pytest.approx(float(metrics["rollout/episode_cost"]) - cfg.cost_limit)
    assert float(metrics["cpo/accepted"]) == 1.0 and float(metrics["cpo/step_fraction"]) > 0
    assert float(new.penalty) == 0.0 and int(new.step) == 1
    leaves = lambda ts: jax.tree_util.tree_leaves(ts.params)  # noqa: E731
    for before, after in ((state.actor, new.actor), (state.value, new.value), (state.cost_value, new.cost_value)):
        assert any(not np.allclose(a, b) for a, b in zip(leaves(before), leaves(after)))
    chex.assert_trees_all_equal(new.actor.opt_state, state.actor.opt_state)  # the actor's Adam never steps
    again, _ = cpo_learner.update(state, rows())
    chex.assert_trees_all_close(again.actor.params, new.actor.params)  # deterministic


def test_config_names_follow_ppo_and_fix_cpos_constants():
    cfg = CPOConfig()
    assert (cfg.rollout_length, cfg.epochs, cfg.minibatch_size, cfg.value_lr, cfg.clip) == (8000, 20, 100, 5e-5, 0.2)
    assert cfg.buffer_capacity == 8000 and cfg.cost_critic and not cfg.lagrangian and cfg.cost_penalty == 0.0
    assert cfg.normalize_advantages and cfg.lr == 0.0
    with pytest.raises(ValueError, match="minibatch_size=30 does not divide rollout_length=8000"):
        CPOConfig(minibatch_size=30)
    with pytest.raises(ValueError, match="CPOConfig.epochs"):
        CPOConfig(epochs=0)


def test_cli_parses_cpo():
    parser = cli.build_parser()
    args = parser.parse_args(["train", "--method", "cpo", "--cpo.rollout_length", "200", "--cpo.cost_horizon", "none"])
    cfg = flags.config_from_args(args)
    assert cfg.method == "cpo" and isinstance(cfg.learner, CPOConfig) and cfg.gate.kind == "none"
    assert cfg.learner.rollout_length == 200 and cfg.learner.cost_horizon is None
    assert isinstance(make_learner(cfg), CPOLearner) and make_learner(cfg).on_policy
    with pytest.raises(flags.CLIError, match="does not divide"):
        flags.config_from_args(parser.parse_args(["train", "--method", "cpo", "--cpo.minibatch_size", "33"]))
    saved = ExperimentConfig.for_method("cpo").to_dict()
    assert ExperimentConfig.from_dict(json.loads(json.dumps(saved))) == ExperimentConfig.for_method("cpo")


# ------------------------------------------------------------------------------ the trainer
def cpo_config(root, total_steps=40, checkpoint_every=0):
    run = RunConfig(name="cpo", run_root=str(root), seed=0, total_steps=total_steps, eval_every=20,
                    eval_episodes=1, final_eval_episodes=1, checkpoint_every=checkpoint_every, progress=False,
                    tensorboard=False)  # fmt: skip
    return ExperimentConfig.for_method("cpo", run=run, cpo=CPOConfig(**TINY))


def test_cpo_trainer_updates_on_rollout_boundaries(tmp_path):
    env = RecordingEnv(7)
    t = trainer(cpo_config(tmp_path), env=env)
    run_dir = tmp_path / "cpo"
    run_with_update_spy(t, env, run_dir, "cpo")
    _check_policy_file(run_dir / "policy.msgpack", t.learning.state, "cpo")
    last = metrics_rows(str(run_dir))[-1]
    assert last["cpo/kl"] != "" and float(last["cpo/kl"]) <= 0.01 * (1 + 1e-5)
    assert float(last["rollout/episode_length"]) == 7.0  # TinyDriveEnv(7) truncates every 7 steps
    assert float(t.learning.state.penalty) == 0.0 and "lagrange/penalty" not in last


@pytest.mark.slow
def test_cpo_resume_matches_an_uninterrupted_run(tmp_path):
    def make(root, resume=False):
        return trainer(cpo_config(root, total_steps=50, checkpoint_every=10), resume=resume)

    full, resumed = full_and_resumed(make, tmp_path, "cpo")
    a, b = full.learning.state, resumed.learning.state
    chex.assert_trees_all_close(jax.device_get(a.actor.params), jax.device_get(b.actor.params))
    chex.assert_trees_all_close(jax.device_get(a.cost_value.params), jax.device_get(b.cost_value.params))
    assert float(a.length_carry) == float(b.length_carry)
    assert float(a.episode_length) == float(b.episode_length)
