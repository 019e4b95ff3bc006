"""bf16 products (``HACOConfig.matmul_dtype="bfloat16"``) against the float32 path.

Tolerances: every loss within 2% of its float32 value (measured: at most 0.6% over three random
draws) and every gradient within 10% relative L2 distance with cosine similarity > 0.995
(measured: at most 6% and at least 0.998, the proxy-Q gradient, whose conservative term is a
difference of two Q values) on random parameters and batches; one whole ``update`` gives the
same metrics within 3%; after 500 updates on a fixed
synthetic buffer the Q values of the bf16 run stay within 3% relative L2 distance of the
float32 run's (measured: 0.5%); on a one-step copilot task both dtypes learn to stop being taken
over (measured: takeover rate 0.89 over the first 200 steps, 0.00 over the last 200, both).
"""

from __future__ import annotations

import re

import chex
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax import losses
from haco_jax import train_state as ts
from haco_jax.config import ExperimentConfig, HACOConfig, RunConfig, detect_matmul_dtype
from haco_jax.human.gate import HumanGate
from haco_jax.learners import haco as haco_learner
from haco_jax.loop import Trainer
from tests.conftest import make_batch

OBS, ACT, B = 40, 2, 256
HIDDEN = (128, 128)


def configs(**kw):
    return {d: HACOConfig(hidden_sizes=HIDDEN, batch_size=B, matmul_dtype=d, **kw) for d in ("float32", "bfloat16")}


def perturbed(tree, rng, scale=0.05):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(np.asarray(x) + scale * rng.normal(size=np.shape(x)), jnp.float32), tree
    )


def rel_l2(a, b) -> float:
    """``||a - b|| / ||b||`` over all leaves of two pytrees."""
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    num = sum(float(jnp.sum((jnp.asarray(x, jnp.float32) - y) ** 2)) for x, y in zip(la, lb))
    den = sum(float(jnp.sum(jnp.asarray(y, jnp.float32) ** 2)) for y in lb)
    return (num / max(den, 1e-30)) ** 0.5


@pytest.fixture
def problem():
    rng = np.random.default_rng(5)
    cfg = configs()["float32"]
    state = haco_learner.create(cfg, OBS, ACT, seed=1)
    params = {
        "actor": perturbed(state.actor.params, rng),
        "proxy_q": perturbed(state.proxy_q.params, rng),
        "int_q": perturbed(state.int_q.params, rng),
        "temperature": {"params": {"log_alpha": jnp.asarray(-0.7, jnp.float32)}},
    }
    targets = {"q": perturbed(state.proxy_q.params, rng), "qc": perturbed(state.int_q.params, rng)}
    batch = {k: jnp.asarray(v) for k, v in make_batch(rng, B, OBS, ACT).items()}
    noise = jnp.asarray(rng.normal(size=(B, ACT)), jnp.float32)
    next_noise = jnp.asarray(rng.normal(size=(B, ACT)), jnp.float32)
    return params, targets, batch, noise, next_noise


def objectives(dtype, params, targets, batch, noise, next_noise):
    """Every HACO objective (value and gradient) with the networks of ``dtype``."""
    actor, critic, _ = ts.networks(configs()[dtype], ACT)
    na, nl = losses.policy_action(actor, params["actor"], batch["next_obs"], next_noise)
    na, nl = losses.sg(na), losses.sg(nl)
    alpha = 0.5
    fns = {
        "proxy_q": (
            lambda p: losses.proxy_q_loss(p, targets["q"], critic, batch, na, nl, alpha, 0.99, 10.0)[0],
            params["proxy_q"],
        ),
        "int_q": (
            lambda p: losses.intervention_q_loss(p, targets["qc"], critic, batch, na, 0.99, "min")[0],
            params["int_q"],
        ),
        "policy": (
            lambda p: losses.policy_loss(
                p, params["proxy_q"], params["int_q"], actor, critic, batch["obs"], noise, alpha, "min"
            )[0],
            params["actor"],
        ),
        "fused": (
            lambda p: haco_learner.haco_objective(
                p,
                {"proxy_q": targets["q"], "int_q": targets["qc"]},
                actor,
                critic,
                batch,
                haco_learner.PolicySamples(na, nl, noise),
                alpha,
                haco_learner.ObjectiveSettings(0.99, 10.0),
            )[0],
            params,
        ),
    }
    return {name: jax.jit(jax.value_and_grad(fn))(arg) for name, (fn, arg) in fns.items()}


def test_every_loss_and_gradient_agrees_with_float32(problem):
    f32 = objectives("float32", *problem)
    bf16 = objectives("bfloat16", *problem)
    for name in f32:
        (v32, g32), (v16, g16) = f32[name], bf16[name]
        assert abs(float(v16) - float(v32)) <= 0.02 * abs(float(v32)) + 1e-3, (name, float(v16), float(v32))
        assert rel_l2(g16, g32) < 0.10, (name, rel_l2(g16, g32))
        flat32 = jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(g32)])
        flat16 = jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(g16)])
        cosine = float(flat16 @ flat32 / (jnp.linalg.norm(flat16) * jnp.linalg.norm(flat32)))
        assert cosine > 0.995, (name, cosine)
        chex.assert_trees_all_equal_dtypes(g16, g32)  # f32 gradients either way


def test_bf16_really_changes_the_products(problem):
    """The check above is not vacuous: the two paths differ, by about bf16's rounding."""
    f32 = objectives("float32", *problem)
    bf16 = objectives("bfloat16", *problem)
    assert 1e-5 < rel_l2(bf16["fused"][1], f32["fused"][1])


def test_whole_update_agrees_with_float32():
    rng = np.random.default_rng(2)
    batch = make_batch(rng, B, OBS, ACT)
    out = {d: haco_learner.update(haco_learner.create(c, OBS, ACT, seed=4), batch) for d, c in configs().items()}
    (_, m32), (_, m16) = out["float32"], out["bfloat16"]
    for key in m32:
        a, b = float(m16[key]), float(m32[key])
        assert abs(a - b) <= 0.03 * abs(b) + 2e-3, (key, a, b)

    # master parameters and optimizer state stay float32
    def arrays(state):  # the static fields (tx, apply_fn) differ between the configs
        q = state.proxy_q
        return q.params, q.opt_state, q.target_params

    chex.assert_trees_all_equal_dtypes(arrays(out["bfloat16"][0]), arrays(out["float32"][0]))


def test_500_updates_track_the_float32_run():
    """Same init, same 500 batches from a fixed synthetic buffer: Q values stay close."""
    rng = np.random.default_rng(3)
    data = make_batch(rng, 4096, OBS, ACT)
    index = np.random.default_rng(4).integers(0, 4096, size=(10, 50, B))  # 10 blocks of 50 updates
    probe = {k: jnp.asarray(v[:512]) for k, v in data.items()}
    q = {}
    for dtype, cfg in configs(learning_starts=0).items():
        state = haco_learner.create(cfg, OBS, ACT, seed=0)
        for block in index:
            state, _ = haco_learner.update_many(state, {k: v[block] for k, v in data.items()})
        _, critic, _ = ts.networks(cfg, ACT)
        q[dtype] = critic.apply(state.proxy_q.params, probe["obs"], probe["behavior_action"])
        assert int(state.step) == 500
    distance = rel_l2(q["bfloat16"], q["float32"])
    assert distance < 0.03, distance
    assert float(jnp.std(q["float32"])) > 0.1  # the Q values did move: the comparison means something


# ------------------------------------------------------------------------------ closed loop
TARGET = np.array([0.6, -0.4], np.float32)


class OneStepEnv(gym.Env):
    """Each episode is one decision on a random observation; any action ends it."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.obs = self.np_random.uniform(-1, 1, 4).astype(np.float32)
        return self.obs, {}

    def step(self, action):
        return self.obs, 0.0, True, False, {"cost": 0.0, "arrived": True}


class TargetGate(HumanGate):
    """Takes over, demonstrating ``TARGET``, whenever the agent's action is 0.3 or more away."""

    def _decide(self, obs, agent_action, env):
        return bool(np.linalg.norm(agent_action - TARGET) >= 0.3), TARGET, {}


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_copilot_task_learns_with_both_dtypes(tmp_path, dtype):
    haco = HACOConfig(
        hidden_sizes=(64, 64),
        batch_size=128,
        learning_starts=64,
        actor_lr=1e-3,
        critic_lr=1e-3,
        alpha_lr=1e-3,
        update_block=8,
        matmul_dtype=dtype,
    )
    run = RunConfig(
        name=dtype,
        run_root=str(tmp_path),
        total_steps=1200,
        eval_every=0,
        final_eval_episodes=0,
        checkpoint_every=0,
        progress=False,
        tensorboard=False,
    )
    trainer = Trainer(ExperimentConfig(haco=haco, run=run), env=OneStepEnv(), eval_env=OneStepEnv(), gate=TargetGate())
    trainer.run()
    takeover = trainer.learning.buffer.data["takeover"][: len(trainer.learning.buffer)]
    trainer.close()
    early, late = takeover[:200].mean(), takeover[-200:].mean()
    assert early > 0.7, early  # the untrained policy is mostly taken over
    assert late < 0.1, (early, late)


# ------------------------------------------------------------------------------ compiled program
@pytest.mark.skipif(detect_matmul_dtype() != "bfloat16", reason="bf16 kernels are chosen only where the CPU has them")
def test_every_large_product_of_the_update_is_bf16():
    """In the optimized HLO of the bf16 update, forward *and* backward: every product with more
    than 2^16 multiply-adds reads bf16 operands and accumulates to f32."""
    cfg = HACOConfig(batch_size=512, matmul_dtype="bfloat16")
    state = haco_learner.create(cfg, 260, 2, seed=0)
    batch = haco_learner.select_batch(make_batch(np.random.default_rng(0), 512, 260, 2), 0)
    hlo = jax.jit(haco_learner._update_step).lower(state, batch).compile().as_text()
    shape_of = dict(re.findall(r"%([\w.\-]+) = (\w+\[[\d,]*\])", hlo))
    dots = re.findall(r"= (\w+)\[([\d,]*)\]\{[^}]*\} dot\(%([\w.\-]+), %([\w.\-]+)\)", hlo)
    large = 0
    for out_type, out_dims, lhs, rhs in dots:
        lhs_type, lhs_dims = re.match(r"(\w+)\[([\d,]*)\]", shape_of[lhs]).groups()
        rhs_type = shape_of[rhs].split("[")[0]
        macs = np.prod([int(d) for d in out_dims.split(",") if d]) * max(int(d) for d in lhs_dims.split(","))
        if macs > 2**16 * 4:
            large += 1
            assert (lhs_type, rhs_type, out_type) == ("bf16", "bf16", "f32"), (lhs, rhs, lhs_type, rhs_type, out_type)
    assert large >= 20  # actor, twin proxy Q, twin Q_int and targets, forward and backward
