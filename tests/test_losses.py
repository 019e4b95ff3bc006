"""Each HACO loss equals a float64 NumPy reference written from DESIGN §3."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax import losses
from haco_jax import train_state as ts
from haco_jax.config import HACOConfig
from haco_jax.learners import haco as haco_learner
from haco_jax.networks import tanh_log_det
from tests import reference as ref
from tests.conftest import make_batch

OBS, ACT, B = 11, 2, 48
CONFIG = HACOConfig(hidden_sizes=(32, 24), batch_size=B, matmul_dtype="float32")


def perturbed(tree, rng, scale=0.3):
    """Random parameters (biases non-zero, targets different from online networks)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.asarray(x) + scale * rng.normal(size=np.shape(x)), jnp.float32), tree
    )


@pytest.fixture
def setup(rng):
    state = haco_learner.create(CONFIG, OBS, ACT, seed=3)
    actor, critic, _ = ts.networks(CONFIG, ACT)
    params = {
        "actor": perturbed(state.actor.params, rng),
        "q": perturbed(state.proxy_q.params, rng),
        "q_t": perturbed(state.proxy_q.params, rng),
        "qc": perturbed(state.int_q.params, rng),
        "qc_t": perturbed(state.int_q.params, rng),
    }
    batch = make_batch(rng, B, OBS, ACT)
    noise = rng.normal(size=(B, ACT)).astype(np.float32)
    return actor, critic, params, batch, noise


def test_batch_covers_every_row_kind(setup):
    *_, batch, _ = setup
    kinds = {(t, d, tr) for t, d, tr in zip(batch["takeover"], batch["terminated"], batch["truncated"])}
    assert {(1, 1, 0), (0, 1, 0), (1, 0, 1), (0, 0, 1), (1, 0, 0), (0, 0, 0)} <= kinds


def test_policy_action_matches_reference(setup):
    actor, _, params, batch, noise = setup
    action, log_prob = losses.policy_action(actor, params["actor"], batch["obs"], noise)
    ref_action, ref_log_prob = ref.policy_sample(params["actor"], batch["obs"], noise)
    chex.assert_shape(action, (B, ACT))
    chex.assert_shape(log_prob, (B,))
    np.testing.assert_allclose(action, ref_action, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(log_prob, ref_log_prob, rtol=1e-4, atol=1e-4)


def test_split_critic_equals_concatenated_mlp(setup):
    _, critic, params, batch, _ = setup
    actions = jnp.stack([batch["agent_action"], batch["behavior_action"], -batch["agent_action"]])
    q_many = critic.apply(params["q"], batch["obs"], actions)
    chex.assert_shape(q_many, (2, 3, B))
    for k in range(3):
        np.testing.assert_allclose(
            q_many[:, k], ref.critic_forward(params["q"], batch["obs"], actions[k]), rtol=1e-4, atol=1e-5
        )
        np.testing.assert_allclose(
            q_many[:, k], critic.apply(params["q"], batch["obs"], actions[k]), rtol=1e-6, atol=1e-6
        )


def test_split_critic_gradient_equals_reference_structure(setup):
    """The custom backward of the shared state projection equals autodiff of the plain form."""
    _, critic, params, batch, _ = setup
    actions = jnp.stack([batch["agent_action"], batch["behavior_action"]])

    def via_split(p):
        return jnp.sum(jnp.sin(critic.apply(p, batch["obs"], actions)))

    def via_separate(p):
        return sum(jnp.sum(jnp.sin(critic.apply(p, batch["obs"], actions[k]))) for k in range(2))

    chex.assert_trees_all_close(
        jax.grad(via_split)(params["q"]), jax.grad(via_separate)(params["q"]), rtol=1e-5, atol=1e-6
    )


def test_proxy_q_loss_matches_reference(setup):
    _, critic, params, batch, noise = setup
    next_action, next_log_prob = ref.policy_sample(params["actor"], batch["next_obs"], noise)
    next_action = next_action.astype(np.float32)
    next_log_prob = next_log_prob.astype(np.float32)
    loss, metrics = losses.proxy_q_loss(
        params["q"], params["q_t"], critic, batch, next_action, next_log_prob, 0.37, 0.99, 10.0
    )
    expected = ref.proxy_q_loss(params["q"], params["q_t"], batch, next_action, next_log_prob, 0.37, 0.99, 10.0)
    np.testing.assert_allclose(loss, expected, rtol=1e-4)
    np.testing.assert_allclose(metrics["proxy_q/td_loss"] + metrics["proxy_q/cql_loss"], expected, rtol=1e-4)


def test_proxy_q_loss_ignores_truncation_but_not_termination(setup):
    _, critic, params, batch, noise = setup
    na, nl = (x.astype(np.float32) for x in ref.policy_sample(params["actor"], batch["next_obs"], noise))
    base, _ = losses.proxy_q_loss(params["q"], params["q_t"], critic, batch, na, nl, 0.5, 0.99, 10.0)
    no_trunc = dict(batch, truncated=np.zeros(B, np.float32))
    same, _ = losses.proxy_q_loss(params["q"], params["q_t"], critic, no_trunc, na, nl, 0.5, 0.99, 10.0)
    no_term = dict(batch, terminated=np.zeros(B, np.float32))
    other, _ = losses.proxy_q_loss(params["q"], params["q_t"], critic, no_term, na, nl, 0.5, 0.99, 10.0)
    assert float(base) == float(same)
    assert abs(float(base) - float(other)) > 1e-4


@pytest.mark.parametrize("agg", ["min", "max"])
def test_intervention_q_loss_matches_reference(setup, agg):
    _, critic, params, batch, noise = setup
    na, _ = ref.policy_sample(params["actor"], batch["next_obs"], noise)
    na = na.astype(np.float32)
    loss, _ = losses.intervention_q_loss(params["qc"], params["qc_t"], critic, batch, na, 0.99, agg)
    expected = ref.intervention_q_loss(params["qc"], params["qc_t"], batch, na, 0.99, agg)
    np.testing.assert_allclose(loss, expected, rtol=1e-4)


@pytest.mark.parametrize("use_int,agg", [(True, "min"), (True, "max"), (False, "min")])
def test_policy_loss_matches_reference(setup, use_int, agg):
    actor, critic, params, batch, noise = setup
    qc = params["qc"] if use_int else None
    loss, metrics = losses.policy_loss(params["actor"], params["q"], qc, actor, critic, batch["obs"], noise, 0.2, agg)
    expected, expected_log_prob = ref.policy_loss(params["actor"], params["q"], qc, batch["obs"], noise, 0.2, agg)
    np.testing.assert_allclose(loss, expected, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(metrics["policy/log_prob"], expected_log_prob, rtol=1e-4, atol=1e-5)
    assert ("policy/q_int" in metrics) == use_int


def test_policy_loss_gradient_only_reaches_the_actor(setup):
    actor, critic, params, batch, noise = setup
    grads = jax.grad(
        lambda q, qc: losses.policy_loss(params["actor"], q, qc, actor, critic, batch["obs"], noise, 0.2, "min")[0],
        argnums=(0, 1),
    )(params["q"], params["qc"])
    for leaf in jax.tree_util.tree_leaves(grads):
        assert not np.any(np.asarray(leaf))


def test_temperature_loss_matches_reference():
    log_prob = np.linspace(-3, 1, 17).astype(np.float32)
    params = {"params": {"log_alpha": jnp.asarray(0.3, jnp.float32)}}
    loss, metrics = losses.temperature_loss(params, log_prob, -2.0)
    np.testing.assert_allclose(loss, ref.temperature_loss(0.3, log_prob, -2.0), rtol=1e-6)
    np.testing.assert_allclose(metrics["alpha/value"], np.exp(0.3), rtol=1e-6)
    # Entropy below target (log_prob + target > 0) must push log_alpha up.
    grad = jax.grad(lambda p: losses.temperature_loss(p, jnp.full(4, 3.0), -2.0)[0])(params)
    assert float(grad["params"]["log_alpha"]) < 0


def test_tanh_log_det_is_exact_and_stable():
    u = np.linspace(-4, 4, 41)[:, None]
    np.testing.assert_allclose(
        tanh_log_det(jnp.asarray(u, jnp.float32)), np.log(1 - np.tanh(u[:, 0]) ** 2), rtol=1e-4, atol=1e-4
    )
    big = tanh_log_det(jnp.asarray([[40.0], [-40.0]], jnp.float32))
    assert np.all(np.isfinite(big)) and np.all(np.asarray(big) < -70)


def test_one_sgd_step_raises_human_over_agent_gap(setup):
    _, critic, params, batch, noise = setup
    na, nl = (x.astype(np.float32) for x in ref.policy_sample(params["actor"], batch["next_obs"], noise))
    takeover = batch["takeover"] > 0

    def gap(q):
        q_h = critic.apply(q, batch["obs"], batch["behavior_action"])[:, takeover]
        q_n = critic.apply(q, batch["obs"], batch["agent_action"])[:, takeover]
        return float(jnp.mean(q_h - q_n))

    grads = jax.grad(lambda q: losses.proxy_q_loss(q, params["q_t"], critic, batch, na, nl, 0.2, 0.99, 10.0)[0])(
        params["q"]
    )
    stepped = jax.tree_util.tree_map(lambda p, g: p - 1e-3 * g, params["q"], grads)
    assert gap(stepped) > gap(params["q"]) + 1e-4


@pytest.mark.parametrize("pushed", ["policy", "both"])
def test_proxy_q_loss_pushing_the_policy_action_down_matches_reference(setup, pushed):
    _, critic, params, batch, noise = setup
    next_action, next_log_prob = (
        x.astype(np.float32) for x in ref.policy_sample(params["actor"], batch["next_obs"], noise)
    )
    a_pi = ref.policy_sample(params["actor"], batch["obs"], noise[::-1].copy())[0].astype(np.float32)
    loss, metrics = losses.proxy_q_loss(params["q"], params["q_t"], critic, batch, next_action, next_log_prob, 0.37,
                                        0.99, 10.0, policy_action_sample=a_pi, conservative_action=pushed)  # fmt: skip
    expected = ref.proxy_q_loss(params["q"], params["q_t"], batch, next_action, next_log_prob, 0.37, 0.99, 10.0,
                                policy_action=a_pi, pushed=pushed)  # fmt: skip
    agent_only = ref.proxy_q_loss(params["q"], params["q_t"], batch, next_action, next_log_prob, 0.37, 0.99, 10.0)
    np.testing.assert_allclose(loss, expected, rtol=1e-4)
    assert abs(expected - agent_only) > 1e-3  # the pushed-down action matters
    with pytest.raises(ValueError, match="conservative_action"):
        HACOConfig(conservative_action="human")


def _candidates(actor, params, batch, n=3, seed=11):
    rng = np.random.default_rng(seed)
    uniform = rng.uniform(-1, 1, size=(n, *batch["agent_action"].shape)).astype(np.float32)
    noise = rng.normal(size=uniform.shape).astype(np.float32)
    return losses.conservative_candidates(actor, params["actor"], batch["obs"], uniform, noise), uniform, noise


def test_conservative_candidates_are_the_uniform_draws_then_policy_samples(setup):
    actor, _, params, batch, _ = setup
    cand, uniform, noise = _candidates(actor, params, batch)
    chex.assert_shape(cand, (6, *batch["agent_action"].shape))
    np.testing.assert_array_equal(cand[:3], uniform)
    for j in range(3):
        expected = ref.policy_sample(params["actor"], batch["obs"], noise[j])[0]
        np.testing.assert_allclose(cand[3 + j], expected, rtol=1e-4, atol=1e-5)


def test_proxy_q_loss_logsumexp_push_down_matches_reference_and_hits_the_top_candidate(setup):
    actor, critic, params, batch, noise = setup
    na, nl = (x.astype(np.float32) for x in ref.policy_sample(params["actor"], batch["next_obs"], noise))
    cand = np.asarray(_candidates(actor, params, batch)[0])
    loss, _ = losses.proxy_q_loss(params["q"], params["q_t"], critic, batch, na, nl, 0.37, 0.99, 10.0,
                                  conservative_action="logsumexp", candidate_actions=cand)  # fmt: skip
    expected = ref.proxy_q_loss(params["q"], params["q_t"], batch, na, nl, 0.37, 0.99, 10.0,
                                pushed="logsumexp", candidates=list(cand))  # fmt: skip
    np.testing.assert_allclose(loss, expected, rtol=1e-4)
    agent_only = ref.proxy_q_loss(params["q"], params["q_t"], batch, na, nl, 0.37, 0.99, 10.0)
    assert abs(expected - agent_only) > 1e-3
    # on a takeover row the gradient w.r.t. the candidates' Q values is a softmax: the candidate
    # the critic scores highest is pushed down hardest, and every weight is positive
    q_every = jnp.asarray(np.random.default_rng(3).normal(size=(2, 4, 5)) * 3.0)
    weights = jax.grad(lambda q: jnp.sum(losses.pushed_down_q(q[:, 0], q[:, 1:], "logsumexp")))(q_every)
    np.testing.assert_allclose(jnp.sum(weights, axis=1), 1.0, rtol=1e-6)
    assert bool(jnp.all(jnp.argmax(weights, axis=1) == jnp.argmax(q_every, axis=1)))
    with pytest.raises(ValueError, match="logsumexp_samples"):
        HACOConfig(conservative_action="logsumexp", logsumexp_samples=0)


@pytest.mark.parametrize(
    "use_int,pushed", [(True, "agent"), (False, "agent"), (True, "policy"), (True, "both"), (True, "logsumexp")]
)
def test_fused_objective_equals_sum_of_losses_in_value_and_gradient(setup, use_int, pushed):
    actor, critic, params, batch, noise = setup
    rng = np.random.default_rng(7)
    next_noise = rng.normal(size=noise.shape).astype(np.float32)
    na, nl = losses.policy_action(actor, params["actor"], batch["next_obs"], next_noise)
    temp = {"params": {"log_alpha": jnp.asarray(-0.4, jnp.float32)}}
    alpha = float(np.exp(-0.4))
    trainable = {"actor": params["actor"], "proxy_q": params["q"], "temperature": temp}
    if use_int:
        trainable["int_q"] = params["qc"]

    cand = _candidates(actor, params, batch)[0] if pushed == "logsumexp" else None

    def separate(p):
        a_pi = losses.policy_action(actor, p["actor"], batch["obs"], noise)[0]  # the policy loss's sample
        total, _ = losses.proxy_q_loss(p["proxy_q"], params["q_t"], critic, batch, na, nl, alpha, 0.99, 10.0,
                                       policy_action_sample=a_pi, conservative_action=pushed,
                                       candidate_actions=cand)  # fmt: skip
        if use_int:
            total += losses.intervention_q_loss(p["int_q"], params["qc_t"], critic, batch, na, 0.99, "min")[0]
        pi, m = losses.policy_loss(
            p["actor"], p["proxy_q"], p["int_q"] if use_int else None, actor, critic, batch["obs"], noise, alpha, "min"
        )
        return total + pi + losses.temperature_loss(p["temperature"], losses.sg(m["policy/log_prob"]), -2.0)[0]

    def fused(p):
        return haco_learner.haco_objective(
            p,
            {"proxy_q": params["q_t"], "int_q": params["qc_t"]},
            actor,
            critic,
            batch,
            haco_learner.PolicySamples(na, nl, noise, cand),
            alpha,
            haco_learner.ObjectiveSettings(0.99, 10.0, "min", -2.0, use_int, conservative_action=pushed),
        )[0]

    np.testing.assert_allclose(fused(trainable), separate(trainable), rtol=1e-5)
    chex.assert_trees_all_close(jax.grad(fused)(trainable), jax.grad(separate)(trainable), rtol=2e-4, atol=1e-5)


# ----------------------------------------------------------------------- stability switch: Huber TD
DELTA = 0.3


def test_td_regression_huber_matches_reference_in_value_and_gradient(rng):
    pred = rng.normal(scale=1.0, size=(2, B)).astype(np.float32)
    target = rng.normal(scale=1.0, size=B).astype(np.float32)
    error = pred.astype(np.float64) - target.astype(np.float64)
    assert 0 < np.mean(np.abs(error) > DELTA) < 1  # both branches of the Huber penalty
    huber = losses.td_regression(jnp.asarray(pred), jnp.asarray(target), "huber", DELTA)
    chex.assert_shape(huber, ())
    expected = np.sum(np.mean(ref.td_penalty(error, "huber", DELTA), axis=-1))
    np.testing.assert_allclose(huber, expected, rtol=1e-5)
    mse = losses.td_regression(jnp.asarray(pred), jnp.asarray(target))
    np.testing.assert_allclose(mse, np.sum(np.mean(ref.td_penalty(error), axis=-1)), rtol=1e-5)
    # d/dpred of the Huber penalty is the error clipped to [-delta, delta] (per row, / B).
    grad = jax.grad(lambda p: losses.td_regression(p, jnp.asarray(target), "huber", DELTA))(jnp.asarray(pred))
    np.testing.assert_allclose(grad, np.clip(error, -DELTA, DELTA) / B, rtol=1e-5, atol=1e-7)
    # Where every |error| <= delta, Huber is the MSE form.
    np.testing.assert_allclose(
        losses.td_regression(jnp.asarray(pred), jnp.asarray(target), "huber", 1e3), mse, rtol=1e-6
    )
    with pytest.raises(ValueError, match="td_loss"):
        losses.td_regression(jnp.asarray(pred), jnp.asarray(target), "l1")


def test_huber_proxy_q_loss_matches_reference_and_keeps_the_conservative_term(setup):
    _, critic, params, batch, noise = setup
    na, nl = (x.astype(np.float32) for x in ref.policy_sample(params["actor"], batch["next_obs"], noise))
    args = (params["q"], params["q_t"], critic, batch, na, nl, 0.37, 0.99, 10.0)
    loss, metrics = losses.proxy_q_loss(*args, td_loss="huber", huber_delta=DELTA)
    _, mse_metrics = losses.proxy_q_loss(*args)
    expected = ref.proxy_q_loss(params["q"], params["q_t"], batch, na, nl, 0.37, 0.99, 10.0, "huber", DELTA)
    chex.assert_shape(loss, ())
    np.testing.assert_allclose(loss, expected, rtol=1e-4)
    # Same CQL-like term; the MSE-form TD term is still reported; and the Huber one is smaller.
    np.testing.assert_allclose(metrics["proxy_q/cql_loss"], mse_metrics["proxy_q/cql_loss"], rtol=1e-6)
    np.testing.assert_allclose(metrics["proxy_q/td_mse"], mse_metrics["proxy_q/td_loss"], rtol=1e-6)
    assert float(metrics["proxy_q/td_loss"]) < float(mse_metrics["proxy_q/td_loss"])
    assert "proxy_q/td_mse" not in mse_metrics


@pytest.mark.parametrize("agg", ["min", "max"])
def test_huber_intervention_q_loss_matches_reference(setup, agg):
    _, critic, params, batch, noise = setup
    na = ref.policy_sample(params["actor"], batch["next_obs"], noise)[0].astype(np.float32)
    loss, metrics = losses.intervention_q_loss(
        params["qc"], params["qc_t"], critic, batch, na, 0.99, agg, td_loss="huber", huber_delta=DELTA
    )
    expected = ref.intervention_q_loss(params["qc"], params["qc_t"], batch, na, 0.99, agg, "huber", DELTA)
    np.testing.assert_allclose(loss, expected, rtol=1e-4)
    np.testing.assert_allclose(
        metrics["int_q/mse"], ref.intervention_q_loss(params["qc"], params["qc_t"], batch, na, 0.99, agg), rtol=1e-4
    )


def test_fused_objective_with_huber_equals_sum_of_losses(setup):
    actor, critic, params, batch, noise = setup
    next_noise = np.random.default_rng(8).normal(size=noise.shape).astype(np.float32)
    na, nl = losses.policy_action(actor, params["actor"], batch["next_obs"], next_noise)
    temp = {"params": {"log_alpha": jnp.asarray(-0.4, jnp.float32)}}
    alpha = float(np.exp(-0.4))
    trainable = {"actor": params["actor"], "proxy_q": params["q"], "temperature": temp, "int_q": params["qc"]}
    huber = {"td_loss": "huber", "huber_delta": DELTA}

    def separate(p):
        total = losses.proxy_q_loss(p["proxy_q"], params["q_t"], critic, batch, na, nl, alpha, 0.99, 10.0, **huber)[0]
        total += losses.intervention_q_loss(p["int_q"], params["qc_t"], critic, batch, na, 0.99, "min", **huber)[0]
        pi, m = losses.policy_loss(
            p["actor"], p["proxy_q"], p["int_q"], actor, critic, batch["obs"], noise, alpha, "min"
        )
        return total + pi + losses.temperature_loss(p["temperature"], losses.sg(m["policy/log_prob"]), -2.0)[0]

    def fused(p):
        return haco_learner.haco_objective(
            p,
            {"proxy_q": params["q_t"], "int_q": params["qc_t"]},
            actor,
            critic,
            batch,
            haco_learner.PolicySamples(na, nl, noise),
            alpha,
            haco_learner.ObjectiveSettings(0.99, 10.0, "min", -2.0, True, **huber),
        )[0]

    np.testing.assert_allclose(fused(trainable), separate(trainable), rtol=1e-5)
    chex.assert_trees_all_close(jax.grad(fused)(trainable), jax.grad(separate)(trainable), rtol=2e-4, atol=1e-5)


def test_the_pure_losses_name_the_configs_choices_for_an_unknown_one():
    """The one-line errors list the choices from config.common, the one source of truth."""
    from haco_jax.config.common import AGGREGATIONS, CONSERVATIVE_ACTIONS, TD_LOSSES

    q = jnp.zeros((2, 3))
    for call, choices in (
        (lambda: losses.aggregate_members(q, "mean"), AGGREGATIONS),
        (lambda: losses.td_regression(q, q[0], td_loss="l1"), TD_LOSSES),
        (lambda: losses.pushed_down_q(q, None, "label"), CONSERVATIVE_ACTIONS),
    ):
        with pytest.raises(ValueError) as err:
            call()
        assert all(repr(c) in str(err.value) for c in choices)
