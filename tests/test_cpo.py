"""CPO's trust-region maths (haco_jax/baselines/cpo.py, trust_region.py) against float64 NumPy /
SciPy references: conjugate gradients, the Gaussian KL and its Fisher-vector product, the dual's
cases against a brute-force constrained solve, the line search, and one end-to-end policy step."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy import optimize

from haco_jax.config import CPOConfig
from haco_jax.learners import cpo
from haco_jax.learners import trust_region as tr
from haco_jax.networks import TanhGaussianActor, sample_tanh_gaussian
from haco_jax.train_state import train_state

DELTA = 0.01


def spd(rng, n, lo=1.0, hi=10.0):
    """A random symmetric positive-definite ``n x n`` matrix with eigenvalues in [lo, hi] (float64)."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.linspace(lo, hi, n)) @ q.T


# ------------------------------------------------------------------------------ config
def test_config_defaults_are_the_paper_table():
    config = CPOConfig()
    table = dict(kl_coeff=0.2, gae_lambda=0.95, gamma=0.99, epochs=20, rollout_length=8000)
    table.update(minibatch_size=100, value_lr=5e-5, clip=0.2, cost_limit=1.0)
    assert {k: getattr(config, k) for k in table} == table
    assert config.resolved_cost_horizon() == pytest.approx(100.0)
    assert dataclasses.replace(config, cost_horizon=7).resolved_cost_horizon() == 7.0
    with pytest.raises(ValueError, match="CPOConfig.backtrack_ratio"):
        CPOConfig(backtrack_ratio=1.0)
    with pytest.raises(ValueError, match="CPOConfig.target_kl"):
        CPOConfig(target_kl=0.0)


# ------------------------------------------------------------------------------ conjugate gradients
def test_conjugate_gradient_matches_linalg_solve(rng):
    a, b = spd(rng, 12), rng.normal(size=12)
    fvp = lambda v: jnp.asarray(a, jnp.float32) @ v
    x = jax.jit(lambda b: tr.conjugate_gradient(fvp, b, iters=40, residual_tol=1e-12))(jnp.asarray(b, jnp.float32))
    chex.assert_shape(x, (12,))
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-4, atol=1e-5)


def test_conjugate_gradient_stops_after_iters(rng):
    a, b = spd(rng, 6), rng.normal(size=6)
    fvp = lambda v: jnp.asarray(a, jnp.float32) @ v
    one = tr.conjugate_gradient(fvp, jnp.asarray(b, jnp.float32), iters=1)
    np.testing.assert_allclose(one, (b @ b) / (b @ a @ b) * b, rtol=1e-5)  # one steepest-descent step
    zero = tr.conjugate_gradient(fvp, jnp.zeros(6), iters=5)  # residual 0 at the start: x = 0, no NaN
    chex.assert_trees_all_close(zero, jnp.zeros(6))


# ------------------------------------------------------------------------------ KL and Fisher
def test_gaussian_kl_matches_covariance_formula(rng):
    mp, mq, lp, lq = (rng.normal(size=(5, 3)) * s for s in (1.0, 1.0, 0.5, 0.5))
    got = tr.gaussian_kl(*(jnp.asarray(x, jnp.float32) for x in (mp, lp, mq, lq)))
    want = []
    for i in range(5):  # 0.5 (tr(Sq^-1 Sp) + d' Sq^-1 d - k + ln det Sq / det Sp), full matrices
        sp, sq = np.diag(np.exp(2 * lp[i])), np.diag(np.exp(2 * lq[i]))
        d, sq_inv = mq[i] - mp[i], np.linalg.inv(sq)
        logdet = np.log(np.linalg.det(sq) / np.linalg.det(sp))
        want.append(0.5 * (np.trace(sq_inv @ sp) + d @ sq_inv @ d - 3 + logdet))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def jnp_actor(params, obs):
    """The actor's forward pass in plain jnp (no hand-written VJPs), so jax.hessian applies."""
    mlp = params["params"]["MLP_0"]
    x = obs
    names = sorted(mlp, key=lambda n: int(n.split("_")[-1]))
    for i, name in enumerate(names):
        x = x @ mlp[name]["weight"].T + mlp[name]["bias"]
        x = jax.nn.relu(x) if i < len(names) - 1 else x
    act = x.shape[-1] // 2
    return x[:, :act], jnp.clip(x[:, act:], -20.0, 2.0)


def tiny_actor(rng, obs_dim=3, act_dim=2, hidden=(8, 8), scale=0.3):
    """A tiny actor (hidden width 8 takes the hand-written dense layer) with perturbed parameters."""
    actor = TanhGaussianActor(hidden, act_dim)
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((1, obs_dim)))
    params = jax.tree_util.tree_map(lambda x: x + scale * rng.normal(size=x.shape).astype(np.float32), params)
    return actor, params


def test_fisher_vector_product_matches_kl_hessian(rng):
    actor, params = tiny_actor(rng)
    obs = jnp.asarray(rng.normal(size=(16, 3)), jnp.float32)
    flat, unravel = ravel_pytree(params)
    mean_k, log_std_k = jnp_actor(params, obs)
    np.testing.assert_allclose(actor.apply(params, obs)[0], mean_k, rtol=1e-5, atol=1e-5)

    def mean_kl(theta):
        mean, log_std = jnp_actor(unravel(theta), obs)
        return jnp.mean(tr.gaussian_kl(mean_k, log_std_k, mean, log_std))

    hessian = np.asarray(jax.jit(jax.hessian(mean_kl))(flat), np.float64)
    fvp = jax.jit(tr.fisher_vector_product(actor.apply, unravel, flat, obs, damping=0.1))
    for _ in range(3):
        v = rng.normal(size=flat.shape)
        got = fvp(jnp.asarray(v, jnp.float32))
        chex.assert_shape(got, flat.shape)
        want = hessian @ v + 0.1 * v
        # float32 products on both sides: an entry near zero inherits the error of the largest ones
        np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-5 * np.max(np.abs(want)))


# ------------------------------------------------------------------------------ the dual's cases
def slsqp(linear, h, c_b=None):
    """Brute force (SLSQP, float64): minimise ``linear . x`` s.t. ``0.5 x' h x <= DELTA`` and, if
    ``c_b = (c, b)`` is given, ``c + b . x <= 0``."""
    cons = [{"type": "ineq", "fun": lambda x: DELTA - 0.5 * x @ h @ x, "jac": lambda x: -h @ x}]
    if c_b is not None:
        cons.append({"type": "ineq", "fun": lambda x: -(c_b[0] + c_b[1] @ x), "jac": lambda x: -c_b[1]})
    res = optimize.minimize(
        lambda x: linear @ x,
        np.zeros(len(linear)),
        jac=lambda x: linear,
        method="SLSQP",
        constraints=cons,
        options={"ftol": 1e-12, "maxiter": 1000},
    )
    assert res.success, res.message
    return res.x


def problem(rng, kind, n=6):
    """(H, g, b, c) of a small CPO problem built to land in the named case."""
    h, g = spd(rng, n), rng.normal(size=n)
    noise = 0.3 * rng.normal(size=n)
    b = {"aligned": g + noise, "opposed": -g + noise, "random": rng.normal(size=n)}
    kinds = {  # case name: (b, c as a multiple of sqrt(2 delta s), the trust region's reach along b)
        "inactive": ("random", -3.0),
        "active_nu": ("aligned", -0.3),
        "active_no_nu": ("opposed", -0.3),
        "infeasible_nu": ("random", 0.5),
        "infeasible_no_nu": ("opposed", 0.1),
        "recovery": ("random", 2.0),
        "boundary": ("aligned", 0.0),  # c = 0 exactly: on the limit, nu > 0 where r > 0
    }
    b_name, reach = kinds[kind]
    b = b[b_name]
    s = b @ np.linalg.solve(h, b)
    return h, g, b, reach * np.sqrt(2 * DELTA * s)


CASES = {
    "inactive": (cpo.INACTIVE, False),
    "active_nu": (cpo.ACTIVE, True),
    "active_no_nu": (cpo.ACTIVE, False),
    "infeasible_nu": (cpo.INFEASIBLE, True),
    "infeasible_no_nu": (cpo.INFEASIBLE, False),
    "recovery": (cpo.RECOVERY, True),
    "boundary": (cpo.INFEASIBLE, True),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_cpo_direction_matches_constrained_brute_force(rng, kind):
    h, g, b, c = problem(rng, kind)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    fvp = lambda v: f32(h) @ v
    x, info = jax.jit(lambda g, b, c: cpo.cpo_direction(fvp, g, b, c, DELTA, cg_iters=30, residual_tol=1e-14))(
        f32(g), f32(b), f32(c)
    )
    case, has_nu = CASES[kind]
    assert int(info["case"]) == case
    assert (float(info["nu"]) > 1e-6) == has_nu
    if case == cpo.RECOVERY:  # infeasible: the step that decreases the cost most in the trust region
        want = slsqp(b, h)
        np.testing.assert_allclose(
            want, -np.sqrt(2 * DELTA / (b @ np.linalg.solve(h, b))) * np.linalg.solve(h, b), rtol=1e-5
        )
        assert c + b @ want > 0  # and the problem really is infeasible
    else:
        want = slsqp(-g, h, (c, b))
    scale = np.max(np.abs(want))
    np.testing.assert_allclose(x, want, rtol=0, atol=2e-3 * scale)
    np.testing.assert_allclose(info["expected_improvement"], g @ want, rtol=2e-3, atol=1e-6)
    assert 0.5 * np.asarray(x, np.float64) @ h @ np.asarray(x, np.float64) <= DELTA * (1 + 1e-3)


def test_solve_dual_inactive_is_the_trpo_step():
    lam, nu, case = cpo.solve_dual(jnp.float32(4.0), jnp.float32(1.0), jnp.float32(1.0), jnp.float32(-5.0), DELTA)
    assert int(case) == cpo.INACTIVE and float(nu) == 0.0
    np.testing.assert_allclose(lam, np.sqrt(4.0 / (2 * DELTA)), rtol=1e-6)


# ------------------------------------------------------------------------------ line search
FRACTIONS = 0.8 ** jnp.arange(10, dtype=jnp.float32)


def test_line_search_backtracks_past_a_kl_violation():
    direction = jnp.full((4,), 2.0) * jnp.sqrt(DELTA)  # KL 0.5 |x|^2 = 8 delta at the full step
    evaluate = lambda f: (jnp.sum(f), 0.0 * jnp.sum(f), 0.5 * jnp.vdot(f, f))
    new, info = cpo.line_search(evaluate, jnp.zeros(4), direction, FRACTIONS, DELTA, jnp.float32(-1.0), cpo.ACTIVE)
    first = int(np.argmax(0.8 ** np.arange(10) <= 1 / np.sqrt(8)))  # first fraction f with 8 f^2 <= 1
    assert int(info["backtracks"]) == first == 5
    np.testing.assert_allclose(info["fraction"], 0.8**first, rtol=1e-6)
    np.testing.assert_allclose(new, 0.8**first * direction, rtol=1e-6)
    assert float(info["kl"]) <= DELTA < float(evaluate(0.8 ** (first - 1) * direction)[2])


def test_line_search_rejects_when_every_step_violates_kl():
    direction = jnp.full((4,), 100.0)
    evaluate = lambda f: (jnp.sum(f), 0.0 * jnp.sum(f), 0.5 * jnp.vdot(f, f))
    start = jnp.arange(4.0) * 0.0
    new, info = cpo.line_search(evaluate, start, direction, FRACTIONS, DELTA, jnp.float32(-1.0), cpo.INACTIVE)
    chex.assert_trees_all_equal(new, start)
    assert float(info["accepted"]) == 0.0 and float(info["fraction"]) == 0.0 and int(info["backtracks"]) == 10


def test_line_search_enforces_cost_and_reward():
    direction = jnp.array([0.01, 0.0])
    evaluate = lambda f: (f[0] - 50.0 * f[0] ** 2, 10.0 * f[0], 0.0 * f[0])  # reward improves only for f0 < 0.02
    # cost rises 0.1 at the full step: over the slack -c = 0.05 until the fraction is <= 0.5
    _, info = cpo.line_search(evaluate, jnp.zeros(2), direction, FRACTIONS, DELTA, jnp.float32(-0.05), cpo.ACTIVE)
    assert float(info["fraction"]) == pytest.approx(0.8**4) and float(info["cost_change"]) <= 0.05
    # infeasible (c >= 0): the cost may not rise at all, so this direction is rejected outright
    _, info = cpo.line_search(evaluate, jnp.zeros(2), direction, FRACTIONS, DELTA, jnp.float32(0.2), cpo.INFEASIBLE)
    assert float(info["accepted"]) == 0.0
    # feasible: a step that lowers the reward surrogate is rejected (f0 = 2 * 0.01 ... gives no gain)
    _, info = cpo.line_search(evaluate, jnp.zeros(2), 3 * direction, FRACTIONS, DELTA, jnp.float32(-10.0), cpo.ACTIVE)
    assert float(info["reward_change"]) > 0.0 and float(info["fraction"]) * 0.03 < 0.02
    # ... but is allowed when theta_k is infeasible (case 1) and the cost does not rise
    _, info = cpo.line_search(
        evaluate, jnp.zeros(2), -3 * direction, FRACTIONS, DELTA, jnp.float32(0.2), cpo.INFEASIBLE
    )
    assert float(info["fraction"]) == 1.0 and float(info["reward_change"]) < 0.0


# ------------------------------------------------------------------------------ end to end
def rollout(rng, obs_dim=4, act_dim=2, rows=512):
    """A tiny actor's TrainState and a synthetic on-policy batch whose reward advantage prefers
    action direction ``w_r`` and whose cost advantage penalises direction ``w_c``."""
    actor, params = tiny_actor(rng, obs_dim, act_dim, hidden=(16,), scale=0.1)
    state = train_state(actor, params, __import__("optax").sgd(0.0))
    obs = jnp.asarray(0.5 * rng.normal(size=(rows, obs_dim)), jnp.float32)  # no saturated actions
    mean, log_std = actor.apply(params, obs)
    actions, log_prob = sample_tanh_gaussian(mean, log_std, jnp.asarray(rng.normal(size=(rows, act_dim)), jnp.float32))
    w_r, w_c = np.array([1.0, 0.5]), np.array([1.0, 0.2])
    adv = np.asarray(actions) @ w_r
    batch = {
        "obs": obs,
        "actions": actions,
        "old_log_prob": log_prob,
        "advantages": jnp.asarray((adv - adv.mean()) / adv.std(), jnp.float32),
        "cost_advantages": jnp.asarray(0.1 * np.asarray(actions) @ w_c, jnp.float32),
    }
    return actor, state, batch


def independent_surrogates(actor, params_k, params, batch, horizon):
    """Float64 reward / cost surrogates and mean KL of ``params`` against ``params_k``."""
    pre = np.arctanh(np.clip(np.asarray(batch["actions"], np.float64), -cpo.ACTION_CLIP, cpo.ACTION_CLIP))

    def dist(p):
        mean, log_std = actor.apply(p, batch["obs"])
        return np.asarray(mean, np.float64), np.asarray(log_std, np.float64)

    (mk, lk), (m, ls) = dist(params_k), dist(params)
    log_ratio = np.sum(-0.5 * ((pre - m) / np.exp(ls)) ** 2 - ls + 0.5 * ((pre - mk) / np.exp(lk)) ** 2 + lk, -1)
    ratio = np.exp(log_ratio)
    kl = np.mean(np.sum(ls - lk + (np.exp(2 * lk) + (mk - m) ** 2) / (2 * np.exp(2 * ls)) - 0.5, -1))
    reward = np.mean(ratio * np.asarray(batch["advantages"], np.float64))
    cost = horizon * np.mean(ratio * np.asarray(batch["cost_advantages"], np.float64))
    return reward, cost, kl


@pytest.mark.parametrize("episode_cost", [0.97, 0.0, 1.05, 30.0])
def test_cpo_policy_step_improves_within_trust_region_and_limit(rng, episode_cost):
    actor, state, batch = rollout(rng)
    config = CPOConfig(hidden_sizes=(16,), cost_horizon=10.0, target_kl=DELTA)
    new, metrics = cpo.cpo_policy_step(state, batch, jnp.float32(episode_cost), config)
    c = episode_cost - config.cost_limit
    reward0, cost0, _ = independent_surrogates(actor, state.params, state.params, batch, 10.0)
    reward, cost, kl = independent_surrogates(actor, state.params, new.params, batch, 10.0)
    assert int(new.step) == int(state.step) + 1
    assert float(metrics["cpo/accepted"]) == 1.0, metrics
    assert kl <= DELTA * 1.001 and kl > 0.1 * DELTA
    np.testing.assert_allclose(metrics["cpo/kl"], kl, rtol=1e-3)
    np.testing.assert_allclose(metrics["cpo/surrogate_improvement"], reward - reward0, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(metrics["cpo/cost_surrogate_change"], cost - cost0, rtol=2e-3, atol=1e-6)
    assert float(metrics["cpo/old_log_prob_gap"]) < 1e-3
    case = int(metrics["cpo/case"])
    if c < 0:  # feasible: the reward surrogate improves and the cost stays within the limit
        assert case in (cpo.ACTIVE, cpo.INACTIVE)
        assert reward > reward0 and cost - cost0 <= -c + 1e-6
        if episode_cost == 0.97:  # the slack is small: the constraint binds
            assert case == cpo.ACTIVE and float(metrics["cpo/nu"]) > 0.0
            assert c + (cost - cost0) == pytest.approx(0.0, abs=0.03)
    else:  # infeasible: the step decreases the cost surrogate
        assert case in (cpo.RECOVERY, cpo.INFEASIBLE) and cost < cost0


def test_cpo_policy_step_horizon_argument_overrides_the_config(rng):
    _, state, batch = rollout(rng)
    by_config = cpo.cpo_policy_step(state, batch, 0.97, CPOConfig(hidden_sizes=(16,), cost_horizon=10.0))[1]
    by_arg = cpo.cpo_policy_step(state, batch, 0.97, CPOConfig(hidden_sizes=(16,)), horizon=10.0)[1]
    default = cpo.cpo_policy_step(state, batch, 0.97, CPOConfig(hidden_sizes=(16,)))[1]  # 1 / (1 - 0.99) = 100
    chex.assert_trees_all_close(by_arg, by_config, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(default["cpo/s"], 100.0 * by_config["cpo/s"], rtol=1e-3)  # b scales with the horizon
