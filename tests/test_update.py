"""The jitted HACO update: reward-free, ablation switches, scan equivalence, determinism."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from haco_jax import train_state as ts
from haco_jax.config import HACOConfig
from haco_jax.learners import haco as haco_learner
from tests.conftest import make_batch

OBS, ACT, B = 9, 2, 32
CONFIG = HACOConfig(hidden_sizes=(32, 32), batch_size=B, matmul_dtype="float32")


def params_of(state):
    return {
        "actor": state.actor.params,
        "q": state.proxy_q.params,
        "q_t": state.proxy_q.target_params,
        "qc": state.int_q.params,
        "qc_t": state.int_q.target_params,
        "alpha": state.temperature.params,
    }


def assert_trees_bit_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_update_changes_every_trained_component(rng):
    state = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    new, metrics = haco_learner.update(state, make_batch(rng, B, OBS, ACT))
    assert int(new.step) == 1
    for name in ("actor", "q", "q_t", "qc", "qc_t", "alpha"):
        before, after = params_of(state)[name], params_of(new)[name]
        diffs = [
            float(jnp.max(jnp.abs(x - y)))
            for x, y in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(after))
        ]
        assert max(diffs) > 0, name
    for key, value in metrics.items():
        chex.assert_shape(value, ())
        assert np.isfinite(float(value)), key


def test_update_is_reward_free(rng):
    """Permuting reward and env_cost leaves the update bit-identical."""
    state = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    batch = make_batch(rng, B, OBS, ACT)
    shuffled = dict(
        batch, reward=rng.permutation(batch["reward"]) * 100.0, env_cost=rng.permutation(batch["env_cost"]) + 5.0
    )
    assert not np.array_equal(shuffled["reward"], batch["reward"])
    a, ma = haco_learner.update(state, batch)
    b, mb = haco_learner.update(state, shuffled)
    assert_trees_bit_equal(params_of(a), params_of(b))
    assert_trees_bit_equal(ma, mb)


def test_update_rejects_missing_keys_and_ragged_batches(rng):
    state = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    batch = make_batch(rng, B, OBS, ACT)
    with pytest.raises(KeyError, match="takeover"):
        haco_learner.update(state, {k: v for k, v in batch.items() if k != "takeover"})
    with pytest.raises(ValueError, match="terminated"):
        haco_learner.update(state, dict(batch, terminated=batch["terminated"][:-1]))


def test_no_intervention_q_freezes_q_int_and_changes_policy_gradient(rng):
    batch = make_batch(rng, B, OBS, ACT)
    with_int = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    without = haco_learner.create(dataclasses.replace(CONFIG, use_intervention_q=False), OBS, ACT, seed=0)
    assert_trees_bit_equal(params_of(with_int), params_of(without))
    a, ma = haco_learner.update(with_int, batch)
    b, mb = haco_learner.update(without, batch)
    assert_trees_bit_equal(b.int_q.params, without.int_q.params)
    assert_trees_bit_equal(b.int_q.target_params, without.int_q.target_params)
    assert_trees_bit_equal(b.int_q.opt_state, without.int_q.opt_state)
    assert "int_q/loss" in ma and "int_q/loss" not in mb and "policy/q_int" not in mb
    # Same critics, same noise: only the Q_int term differs, so the actor step must differ.
    assert_trees_bit_equal(a.proxy_q.params, b.proxy_q.params)
    diff = max(
        float(jnp.max(jnp.abs(x - y)))
        for x, y in zip(jax.tree_util.tree_leaves(a.actor.params), jax.tree_util.tree_leaves(b.actor.params))
    )
    assert diff > 1e-7


def test_update_many_equals_repeated_update(rng):
    k = 4
    batches = [make_batch(rng, B, OBS, ACT) for _ in range(k)]
    stacked = {key: np.stack([b[key] for b in batches]) for key in batches[0]}
    state = haco_learner.create(CONFIG, OBS, ACT, seed=5)
    looped = state
    looped_metrics = []
    for b in batches:
        looped, m = haco_learner.update(looped, b)
        looped_metrics.append(m)
    scanned, scanned_metrics = haco_learner.update_many(state, stacked)
    assert int(scanned.step) == k
    chex.assert_trees_all_close(params_of(scanned), params_of(looped), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(scanned.rng), np.asarray(looped.rng))
    for key in looped_metrics[0]:
        chex.assert_shape(scanned_metrics[key], (k,))
        np.testing.assert_allclose(scanned_metrics[key], [float(m[key]) for m in looped_metrics], rtol=1e-5, atol=1e-6)


def test_same_seed_same_parameters(rng):
    batch = make_batch(rng, B, OBS, ACT)
    a = haco_learner.update(haco_learner.create(CONFIG, OBS, ACT, seed=11), batch)[0]
    b = haco_learner.update(haco_learner.create(CONFIG, OBS, ACT, seed=11), batch)[0]
    c = haco_learner.update(haco_learner.create(CONFIG, OBS, ACT, seed=12), batch)[0]
    assert_trees_bit_equal(params_of(a), params_of(b))
    assert not np.array_equal(
        np.asarray(jax.tree_util.tree_leaves(a.actor.params)[0]),
        np.asarray(jax.tree_util.tree_leaves(c.actor.params)[0]),
    )


def test_targets_follow_polyak_average(rng):
    cfg = dataclasses.replace(CONFIG, tau=0.25)
    state = haco_learner.create(cfg, OBS, ACT, seed=0)
    new, _ = haco_learner.update(state, make_batch(rng, B, OBS, ACT))
    expected = jax.tree_util.tree_map(lambda o, t: 0.25 * o + 0.75 * t, new.proxy_q.params, state.proxy_q.target_params)
    chex.assert_trees_all_close(new.proxy_q.target_params, expected, rtol=1e-6, atol=1e-7)


def test_act_shapes_bounds_and_determinism(rng):
    state = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    key = jax.random.PRNGKey(0)
    one, key2 = ts.act(state, np.zeros(OBS, np.float32), key)
    chex.assert_shape(one, (ACT,))
    assert not np.array_equal(np.asarray(key), np.asarray(key2))
    many, _ = ts.act(state, rng.normal(size=(7, OBS)), key)
    chex.assert_shape(many, (7, ACT))
    assert np.all(np.abs(np.asarray(many)) < 1)
    d1, _ = ts.act(state, np.ones(OBS), key, deterministic=True)
    d2, _ = ts.act(state, np.ones(OBS), jax.random.PRNGKey(9), deterministic=True)
    np.testing.assert_array_equal(np.asarray(d1), np.asarray(d2))
    s1, _ = ts.act(state, np.ones(OBS), key)
    s2, _ = ts.act(state, np.ones(OBS), jax.random.PRNGKey(9))
    assert not np.array_equal(np.asarray(s1), np.asarray(s2))
    with pytest.raises(ValueError, match="obs has shape"):
        ts.act(state, np.zeros(OBS + 1), key)


# ------------------------------------------------------------------ stability switches (off by default)
def adam_moments(opt_state):
    """The ``ScaleByAdamState`` inside a (possibly chained) optimizer state."""
    found = [s for s in jax.tree_util.tree_leaves(opt_state, is_leaf=lambda x: hasattr(x, "mu")) if hasattr(s, "mu")]
    assert len(found) == 1
    return found[0]


def max_change(before, after):
    return max(
        float(jnp.max(jnp.abs(x - y)))
        for x, y in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(after))
    )


def test_unclipped_optimizers_are_plain_adam(rng):
    """``grad_clip_norm=None`` is the paper's plain Adam (state layout and metrics)."""
    state = haco_learner.create(dataclasses.replace(CONFIG, grad_clip_norm=None), OBS, ACT, seed=0)
    plain = optax.adam(CONFIG.critic_lr).init(state.proxy_q.params)
    assert jax.tree_util.tree_structure(state.proxy_q.opt_state) == jax.tree_util.tree_structure(plain)
    _, metrics = haco_learner.update(state, make_batch(rng, B, OBS, ACT))
    assert not any(k.startswith("grad_norm/") or k.endswith("mse") for k in metrics)
    _, clipped = haco_learner.update(
        haco_learner.create(HACOConfig(hidden_sizes=(32, 32), batch_size=B), OBS, ACT, seed=0),
        make_batch(rng, B, OBS, ACT),
    )
    assert HACOConfig().grad_clip_norm == 10.0 and "grad_norm/proxy_q" in clipped  # the default clips


def test_grad_clip_bounds_the_gradient_adam_sees_and_the_update(rng):
    batch = make_batch(rng, B, OBS, ACT)
    free, free_metrics = haco_learner.update(
        haco_learner.create(dataclasses.replace(CONFIG, grad_clip_norm=1e12), OBS, ACT, seed=0), batch
    )
    unclipped, _ = haco_learner.update(haco_learner.create(CONFIG, OBS, ACT, seed=0), batch)
    chex.assert_trees_all_close(params_of(free), params_of(unclipped), rtol=1e-6, atol=1e-7)  # a no-op clip
    clip = 1e-3
    clipped, metrics = haco_learner.update(
        haco_learner.create(dataclasses.replace(CONFIG, grad_clip_norm=clip), OBS, ACT, seed=0), batch
    )
    for name in ("actor", "proxy_q", "int_q"):
        norm = float(metrics[f"grad_norm/{name}"])  # the pre-clip norm
        np.testing.assert_allclose(norm, float(free_metrics[f"grad_norm/{name}"]), rtol=1e-5)
        assert norm > clip, name
        # Adam's first moment after one step is (1 - b1) * g: g is the clipped gradient.
        mu_norm = float(optax.global_norm(adam_moments(getattr(clipped, name).opt_state).mu)) / 0.1
        np.testing.assert_allclose(mu_norm, clip, rtol=1e-4)
        free_mu = float(optax.global_norm(adam_moments(getattr(free, name).opt_state).mu)) / 0.1
        np.testing.assert_allclose(free_mu, norm, rtol=1e-4)
    # Adam's first step is ~lr * sign(g) whatever the gradient's scale; a clip norm far below
    # Adam's eps-scale shrinks it (the parameter change is smaller than without clipping).
    tiny, _ = haco_learner.update(
        haco_learner.create(dataclasses.replace(CONFIG, grad_clip_norm=1e-10), OBS, ACT, seed=0), batch
    )
    start = haco_learner.create(CONFIG, OBS, ACT, seed=0)
    for name in ("actor", "proxy_q", "int_q"):
        before = getattr(start, name).params
        assert max_change(before, getattr(tiny, name).params) < 0.1 * max_change(
            before, getattr(unclipped, name).params
        ), name
    # The temperature is never clipped.
    chex.assert_trees_all_close(tiny.temperature.params, unclipped.temperature.params, rtol=1e-6)


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_stability_switches_in_update_many_and_bf16(rng, dtype):
    """grad clipping + Huber TD through the scanned update, on both product dtypes."""
    k = 3
    config = dataclasses.replace(CONFIG, grad_clip_norm=0.5, td_loss="huber", huber_delta=0.5, matmul_dtype=dtype)
    batches = [make_batch(rng, B, OBS, ACT) for _ in range(k)]
    stacked = {key: np.stack([b[key] for b in batches]) for key in batches[0]}
    state = haco_learner.create(config, OBS, ACT, seed=5)
    looped = state
    for b in batches:
        looped, _ = haco_learner.update(looped, b)
    scanned, metrics = haco_learner.update_many(state, stacked)
    chex.assert_trees_all_close(params_of(scanned), params_of(looped), rtol=1e-5, atol=1e-6)
    for key in ("grad_norm/actor", "grad_norm/proxy_q", "grad_norm/int_q", "proxy_q/td_mse", "int_q/mse"):
        chex.assert_shape(metrics[key], (k,))
    for key, value in metrics.items():
        assert np.all(np.isfinite(np.asarray(value))), key
    # The Huber penalty never exceeds the MSE form of the same errors.
    assert np.all(np.asarray(metrics["proxy_q/td_loss"]) <= np.asarray(metrics["proxy_q/td_mse"]) + 1e-6)
