"""SAC-Lag and CQL: losses against float64 NumPy references, tiny runs through the one trainer
(CQL offline, with an exact resume), the CLI flags and the config errors."""

import json
import os

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax.config import CQLConfig, ExperimentConfig, RunConfig, SACLagConfig
from haco_jax.evaluation.rollout import TEST_KEYS
from haco_jax.learners import cql, sac_lag
from haco_jax.train_state import networks
from tests import reference as ref
from tests.run_helpers import eval_record, metrics_rows
from tests.tiny_env import TinyDriveEnv

B, O, A = 6, 3, 2
TINY = dict(hidden_sizes=(8, 8))


def _batch(seed=0):
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.normal(size=(B, O)).astype(np.float32),
        "behavior_action": rng.uniform(-0.95, 0.95, (B, A)).astype(np.float32),
        "reward": rng.normal(size=B).astype(np.float32),
        "env_cost": (rng.uniform(size=B) > 0.5).astype(np.float32),
        "next_obs": rng.normal(size=(B, O)).astype(np.float32),
        "terminated": np.array([0, 1, 0, 0, 1, 0], np.float32),
    }


def _other(params, seed):
    """``params`` with every leaf perturbed (a target network that differs from its critic)."""
    leaves, tree = jax.tree_util.tree_flatten(params)
    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_unflatten(tree, [x + 0.1 * rng.normal(size=x.shape).astype(np.float32) for x in leaves])


# ------------------------------------------------------------------------------ SAC-Lag losses
def test_cost_threshold_spreads_the_episode_limit():
    assert sac_lag.cost_threshold(1.0, 0.99, 1500) == pytest.approx(1.0 * (1 - 0.99**1500) / (0.01 * 1500))
    assert sac_lag.cost_threshold(0.0, 0.99, 1500) == 0.0
    # T = 1 (no discounting within the episode): the limit itself
    assert sac_lag.cost_threshold(2.0, 0.9, 1) == pytest.approx(2.0)
    assert sac_lag.inverse_softplus(0.3) == pytest.approx(np.log(np.expm1(0.3)))


@pytest.mark.parametrize("agg", ["max", "min"])
def test_sac_lag_cost_critic_and_actor_losses_match_reference(agg):
    config = SACLagConfig(**TINY, cost_q_aggregation=agg, matmul_dtype="float32")
    state = sac_lag.create(config, O, A, seed=1)
    actor, critic, _ = networks(config, A)
    batch = _batch()
    rng = np.random.default_rng(2)
    next_action = rng.uniform(-1, 1, (B, A)).astype(np.float32)
    noise = rng.normal(size=(B, A)).astype(np.float32)
    qc_target = _other(state.cost_q.params, 3)
    gamma = 0.97

    loss, metrics = sac_lag.cost_critic_loss(state.cost_q.params, qc_target, critic, batch, next_action, gamma, agg)
    nxt = ref.critic_forward(qc_target, batch["next_obs"], next_action)
    nxt = nxt.max(0) if agg == "max" else nxt.min(0)
    y = batch["env_cost"] + gamma * (1 - batch["terminated"]) * nxt  # no entropy term
    qc = ref.critic_forward(state.cost_q.params, batch["obs"], batch["behavior_action"])
    expected = sum(np.mean(0.5 * (qc[i] - y) ** 2) for i in range(2))
    chex.assert_trees_all_close(float(loss), expected, rtol=1e-4)
    chex.assert_trees_all_close(float(metrics["cost_q/target"]), y.mean(), rtol=1e-4, atol=1e-6)

    alpha, lam = 0.3, 1.7
    loss, metrics = sac_lag.actor_loss(
        state.actor.params, state.q.params, state.cost_q.params, actor, critic, batch["obs"], noise, alpha, lam, agg
    )
    a, logp = ref.policy_sample(state.actor.params, batch["obs"], noise)
    q = ref.critic_forward(state.q.params, batch["obs"], a).min(0)
    qc_pi = ref.critic_forward(state.cost_q.params, batch["obs"], a)
    qc_pi = qc_pi.max(0) if agg == "max" else qc_pi.min(0)
    chex.assert_trees_all_close(float(loss), np.mean(alpha * logp - q + lam * qc_pi), rtol=1e-4, atol=1e-5)
    chex.assert_trees_all_close(float(metrics["lagrange/qc_policy"]), qc_pi.mean(), rtol=1e-4, atol=1e-5)


def test_sac_lag_multiplier_loss_raises_lambda_only_while_violated():
    mult = sac_lag.Multiplier(0.5)
    params = mult.init(jax.random.PRNGKey(0))
    chex.assert_trees_all_close(float(mult.apply(params)), 0.5, rtol=1e-6)
    nu = float(params["params"]["raw_lambda"])
    for qc_policy, threshold in ((0.9, 0.2), (0.1, 0.4)):
        loss, metrics = sac_lag.multiplier_loss(params, jnp.float32(qc_policy), threshold)
        lam = np.log1p(np.exp(np.float64(nu)))
        chex.assert_trees_all_close(float(loss), -lam * (qc_policy - threshold), rtol=1e-5)
        grad = jax.grad(lambda p, q=qc_policy, d=threshold: sac_lag.multiplier_loss(p, jnp.float32(q), d)[0])(params)
        g = float(grad["params"]["raw_lambda"])
        sigmoid = 1 / (1 + np.exp(-nu))
        chex.assert_trees_all_close(g, -sigmoid * (qc_policy - threshold), rtol=1e-5)
        assert (g < 0) == (qc_policy > threshold)  # descent raises lambda iff Q_c > d_Q
        assert float(metrics["lagrange/lambda"]) > 0


def test_sac_lag_update_moves_every_network():
    state = sac_lag.create(SACLagConfig(**TINY, lambda_lr=1e-2, matmul_dtype="float32"), O, A, seed=0)
    new, metrics = sac_lag.update(state, _batch())
    for name in ("actor", "q", "cost_q", "multiplier"):
        before = jax.tree_util.tree_leaves(getattr(state, name).params)
        after = jax.tree_util.tree_leaves(getattr(new, name).params)
        assert any(not np.array_equal(x, y) for x, y in zip(before, after)), name
    assert int(new.step) == 1 and {"lagrange/lambda", "cost_q/loss", "cost_q/q"} <= set(metrics)


# ------------------------------------------------------------------------------ CQL losses
def _cql_reference(state, target, batch, samples, alpha, config):
    """Float64 CQL(H) critic loss (the module docstring's formula)."""
    s = {k: np.asarray(v, np.float64) for k, v in vars(samples).items()}
    a_next, lp_next = ref.policy_sample(state.actor.params, batch["next_obs"], s["next_noise"])
    q_next = ref.critic_forward(target, batch["next_obs"], a_next).min(0)
    y = batch["reward"] + config.gamma * (1 - batch["terminated"]) * (q_next - alpha * lp_next)
    q_data = ref.critic_forward(state.q.params, batch["obs"], batch["behavior_action"])
    td = sum(np.mean(0.5 * (q_data[i] - y) ** 2) for i in range(2))
    n = s["uniform_actions"].shape[0]
    actions, log_density = [], []
    for k in range(n):
        actions.append(s["uniform_actions"][k])
        log_density.append(np.full(B, -A * np.log(2.0)))
    for obs, noise in ((batch["obs"], s["noise_obs"]), (batch["next_obs"], s["noise_next_obs"])):
        for k in range(n):
            a, lp = ref.policy_sample(state.actor.params, obs, noise[k])
            actions.append(a)
            log_density.append(lp)
    qs = np.stack([ref.critic_forward(state.q.params, batch["obs"], a) for a in actions], 1)  # (M, 3N, B)
    z = qs / config.cql_temperature - np.stack(log_density)[None]
    top = z.max(1, keepdims=True)
    soft = config.cql_temperature * (np.log(np.mean(np.exp(z - top), axis=1)) + top[:, 0])
    conservative = config.min_q_weight * sum(np.mean(soft[i] - q_data[i]) for i in range(2))
    return td, conservative


def test_cql_critic_loss_matches_reference():
    config = CQLConfig(**TINY, num_sampled_actions=3, cql_temperature=5.0, min_q_weight=0.2, matmul_dtype="float32")
    state = cql.create(config, O, A, seed=4)
    actor, critic, _ = networks(config, A)
    batch = _batch(5)
    samples = cql.CQLSamples.draw(jax.random.PRNGKey(6), 3, B, A)
    chex.assert_shape(samples.uniform_actions, (3, B, A))
    target = _other(state.q.params, 7)
    alpha = 0.4
    loss, metrics = cql.critic_loss(state.q.params, target, state.actor.params, actor, critic, batch, samples, alpha,
                                    config)  # fmt: skip
    td, conservative = _cql_reference(state, target, batch, samples, alpha, config)
    chex.assert_trees_all_close(float(metrics["cql/td_loss"]), td, rtol=1e-4)
    chex.assert_trees_all_close(float(metrics["cql/conservative"]), conservative, rtol=1e-4, atol=1e-5)
    chex.assert_trees_all_close(float(loss), td + conservative, rtol=1e-4)
    # the conservative term pushes Q(s, a_data) up: its gradient through the data slot is -w / B per member
    q = jnp.asarray(ref.critic_forward(state.q.params, batch["obs"], batch["behavior_action"]), jnp.float32)
    grad = jax.grad(lambda qd: cql.conservative_term(qd, jnp.zeros((2, 4, B)), jnp.zeros((4, B)), 5.0, 0.2)[0])(q)
    chex.assert_trees_all_close(grad, jnp.full((2, B), -0.2 / B), rtol=1e-6)


def test_cql_conservative_term_is_the_soft_maximum_of_a_constant_q():
    # Q constant c at every action, proposals uniform: beta log int_{[-1,1]^A} exp(c / beta) da = c + beta A log 2
    c, beta = 1.3, 5.0
    q_sampled = jnp.full((2, 6, B), c)
    log_density = jnp.full((6, B), -A * np.log(2.0))
    loss, soft = cql.conservative_term(jnp.full((2, B), c), q_sampled, log_density, beta, 1.0)
    chex.assert_trees_all_close(soft, jnp.full((2, B), c + beta * A * np.log(2.0)), rtol=1e-6)
    chex.assert_trees_all_close(float(loss), 2 * beta * A * np.log(2.0), rtol=1e-6)


def test_cql_actor_loss_is_bc_first_then_sac():
    config = CQLConfig(**TINY, matmul_dtype="float32")
    state = cql.create(config, O, A, seed=8)
    actor, critic, _ = networks(config, A)
    batch = _batch(9)
    noise = np.random.default_rng(10).normal(size=(B, A)).astype(np.float32)
    alpha = 0.25
    a, logp = ref.policy_sample(state.actor.params, batch["obs"], noise)
    mean, log_std = ref.actor_forward(state.actor.params, batch["obs"])
    u = np.arctanh(np.asarray(batch["behavior_action"], np.float64))
    log_gauss = np.sum(-0.5 * ((u - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * np.log(2 * np.pi), -1)
    data_logp = log_gauss - np.sum(np.log(1 - np.tanh(u) ** 2), -1)
    q = ref.critic_forward(state.q.params, batch["obs"], a).min(0)
    for phase, expected in ((True, np.mean(alpha * logp - data_logp)), (False, np.mean(alpha * logp - q))):
        loss, _ = cql.actor_loss(state.actor.params, state.q.params, actor, critic, batch, noise, alpha, phase)
        chex.assert_trees_all_close(float(loss), expected, rtol=1e-4, atol=1e-5)


def test_cql_update_switches_from_bc_after_bc_iterations():
    state = cql.create(CQLConfig(**TINY, bc_iterations=2, num_sampled_actions=2), O, A, seed=0)
    batches = {k: np.stack([v] * 4) for k, v in _batch().items()}
    state, metrics = cql.update_many(state, batches)
    np.testing.assert_array_equal(np.asarray(metrics["cql/bc_phase"]), [1, 1, 0, 0])
    assert int(state.step) == 4


# ------------------------------------------------------------------------------ trainer runs
def _run(tmp_path, name, total_steps, **run):
    settings = dict(eval_every=50, eval_episodes=1, final_eval_episodes=2, checkpoint_every=50, progress=False,
                    tensorboard=False)  # fmt: skip
    settings.update(run)
    return RunConfig(name=name, run_root=str(tmp_path), total_steps=total_steps, **settings)


def _trainer(cfg, resume=False):
    from haco_jax.loop import Trainer

    run_dir = os.path.join(cfg.run.run_root, cfg.run.name)
    return Trainer(cfg, env=TinyDriveEnv(7), eval_env=TinyDriveEnv(7), run_dir=run_dir, resume=resume)


def _finish(trainer, **kw):
    try:
        return trainer.run(**kw)
    finally:
        trainer.close()


def _check_run_folder(run_dir, method):
    for name in ("config.json", "metrics.csv", "eval.json", "summary.json", "policy.msgpack", "checkpoints"):
        assert (run_dir / name).exists(), name
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["method"] == method and saved["gate"]["kind"] == "none"


@pytest.mark.slow
def test_sac_lag_runs_through_the_one_trainer(tmp_path):
    from haco_jax.evaluation.plotting import read_metrics

    sac_cfg = SACLagConfig(hidden_sizes=(16, 16), batch_size=16, learning_starts=30, cost_limit=1.0, horizon=7)
    cfg = ExperimentConfig.for_method("sac-lag", sac_lag=sac_cfg, run=_run(tmp_path, "lag", 120, eval_every=60))
    trainer = _trainer(cfg)
    assert type(trainer.gate).__name__ == "NullGate" and type(trainer.learning.state).__name__ == "SACLagState"
    summary = _finish(trainer)
    run_dir = tmp_path / "lag"
    _check_run_folder(run_dir, "sac-lag")
    assert summary["method"] == "sac-lag" and summary["env_steps"] == 120 and summary["updates"] == 91
    assert summary["total_safety_violations"] > 0  # the random policy steers hard: TinyDriveEnv's cost
    m = read_metrics(str(run_dir))
    for key in ("lagrange/lambda", "cost_q/q", "cost_q/loss", "sac/q_loss"):
        assert key in m and np.isfinite(m[key][-1]), key
    assert np.all(m["lagrange/lambda"][np.isfinite(m["lagrange/lambda"])] > 0)


def _demo_file(tmp_path, rows=120):
    """A demo buffer on TinyDriveEnv: a noisy forward-driving expert, the reward stored."""
    from haco_jax.buffer import ReplayBuffer, buffer_row
    from haco_jax.human.gate import GateDecision

    env, buf, rng = TinyDriveEnv(7), ReplayBuffer(rows, O, A), np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    for _ in range(rows):
        action = np.clip([0.8 + 0.1 * rng.normal(), 0.1 * rng.normal()], -1, 1).astype(np.float32)
        nxt, reward, term, trunc, info = env.step(action)
        decision = GateDecision(takeover=True, human_action=action, cost=0.0, takeover_start=False)
        buf.add(**buffer_row(obs, action, action, decision, nxt, term, trunc, reward, info["cost"]))
        obs = env.reset()[0] if term or trunc else nxt
    path = tmp_path / "demos.npz"
    buf.save(path)
    return str(path)


def _cql_config(tmp_path, name, demos, total_steps=200):
    learner = CQLConfig(demos=demos, hidden_sizes=(16, 16), batch_size=16, update_block=5, bc_iterations=60,
                        num_sampled_actions=2)  # fmt: skip
    return ExperimentConfig.for_method("cql", cql=learner, run=_run(tmp_path, name, total_steps, report_at=(100,)))


@pytest.mark.slow
def test_cql_trains_offline_and_resumes_exactly(tmp_path):
    from haco_jax.runs.checkpoint import Checkpointer
    from haco_jax.runs.policy_file import load_policy

    demos = _demo_file(tmp_path)
    whole = _finish(_trainer(_cql_config(tmp_path, "whole", demos)))
    first = _trainer(_cql_config(tmp_path, "cut", demos))
    part = _finish(first, max_steps=118)  # mid-block: 3 updates owed and a prefetched block in the checkpoint
    assert part["interrupted"] and part["updates"] == 115
    resumed = _trainer(_cql_config(tmp_path, "cut", demos), resume=True)
    assert resumed.progress_steps() == 118 and len(resumed.learning.buffer) == 120
    final_state = resumed.learning.state
    cut = _finish(resumed)

    whole_dir, cut_dir = tmp_path / "whole", tmp_path / "cut"
    _check_run_folder(whole_dir, "cql")
    assert whole["method"] == "cql" and whole["env_steps"] == 0 and whole["episodes"] == 0
    assert whole["updates"] == 200 and whole["total_safety_violations"] is None
    assert whole["offline"] == {"demos": demos, "demo_rows": 120}
    assert whole["reports"]["100"]["updates"] == 100 and whole["reports"]["100"]["total_safety_violations"] is None
    ev = eval_record(str(whole_dir))
    assert set(whole["test"]) == set(TEST_KEYS) and ev["final"]["episodes"] == 2 and ev["final"]["updates"] == 200
    assert [h["updates"] for h in ev["history"]] == [50, 100, 150, 200]
    rows = metrics_rows(str(whole_dir))
    assert [int(r["updates"]) for r in rows] == [50, 100, 150, 200] and rows[0]["cql/bc_phase"] == "1.0"
    assert rows[-1]["cql/bc_phase"] == "0.0" and all(r["env_steps"] == "0" for r in rows)
    ckpt = Checkpointer(str(whole_dir / "checkpoints"), 3)
    try:
        assert ckpt.steps()[-1] == 200
        _, _, _, arrays = ckpt.restore_latest(final_state)
        assert not any(k.startswith("buffer/") for k in arrays)  # the demos are not copied
    finally:
        ckpt.close()

    # the interrupted + resumed run ends exactly where the uninterrupted one does
    assert metrics_rows(str(cut_dir)) == rows and eval_record(str(cut_dir)) == ev
    drop = ("wall_s", "updates_per_s", "interrupted")
    assert {k: v for k, v in cut.items() if k not in drop} == {k: v for k, v in whole.items() if k not in drop}
    policies = [load_policy(str(d / "policy.msgpack")).actor.params for d in (whole_dir, cut_dir)]
    chex.assert_trees_all_equal(*policies)
    w = json.loads((whole_dir / "summary.json").read_text())
    assert w["total_safety_violations"] is None and w["updates"] == 200


# ------------------------------------------------------------------------------ CLI and config
def test_make_learner_and_cli_flags_accept_the_new_methods(tmp_path):
    from haco_jax.cli import build_parser
    from haco_jax.config.flags import config_from_args
    from haco_jax.learners import make_learner
    from haco_jax.learners.cql import CQLLearner
    from haco_jax.learners.sac_lag import SACLagLearner

    parser = build_parser()
    cfg = config_from_args(parser.parse_args(["train", "--method", "sac-lag", "--sac_lag.cost_limit", "2.5"]))
    assert cfg.method == "sac-lag" and cfg.gate.kind == "none" and cfg.sac_lag.cost_limit == 2.5
    assert cfg.sac_lag.learning_starts == 10_000 and cfg.sac_lag.horizon == 1500  # the paper's table
    assert isinstance(make_learner(cfg), SACLagLearner) and not make_learner(cfg).offline
    demos = _demo_file(tmp_path, rows=10)
    cfg = config_from_args(parser.parse_args(["train", "--method", "cql", "--cql.demos", demos]))
    learner = make_learner(cfg)
    assert isinstance(learner, CQLLearner) and learner.offline and learner.learning_starts == 0
    assert (cfg.cql.bc_iterations, cfg.cql.cql_temperature, cfg.cql.min_q_weight) == (200_000, 5.0, 0.2)
    assert ExperimentConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--method", "cql"], "set --cql.demos PATH"),
        (["train", "--method", "sac-lag", "--sac_lag.cost_limit", "-1"], "cost_limit"),
        (["train", "--method", "cql", "--cql.demos", "/nonexistent/demos.npz"], "not found"),
        (["train", "--method", "sac-lag", "--gate.kind", "simulated"], "learns without a human"),
    ],
)
def test_bad_configs_are_one_line_errors(argv, message, capsys, tmp_path):
    from haco_jax.cli import main

    assert main([*argv, "--run.run_root", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert not list(tmp_path.rglob("metrics.csv"))  # no run started


def test_config_errors_raise():
    with pytest.raises(ValueError, match="cost_limit"):
        SACLagConfig(cost_limit=-0.5)
    from haco_jax.learners import make_learner

    with pytest.raises(ValueError, match="cql.demos"):
        make_learner(ExperimentConfig.for_method("cql"))
    with pytest.raises(ValueError, match="cql_temperature"):
        CQLConfig(cql_temperature=0.0)
