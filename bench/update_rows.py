"""The rows that ``bench/update_throughput.py`` measures: random batches (:func:`random_batch`),
one measured configuration (:class:`Runner`) and the runners of each row group (HACO fused and
unfused, SAC, the other off-policy learners of :data:`LEARNER_ROWS`, sbx's SAC)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from haco_jax.config import CQLConfig, GAILConfig, HACOConfig, ILConfig, PVPConfig, SACConfig, SACLagConfig
from haco_jax.learners import cql, gail, hil, pvp, sac, sac_lag
from haco_jax.learners import haco as haco_learner


def random_batch(rng, batch_size, obs_dim, act_dim, leading=()):
    shape = tuple(leading) + (batch_size,)
    takeover = (rng.random(shape) < 0.5).astype(np.float32)
    agent = rng.uniform(-1, 1, shape + (act_dim,)).astype(np.float32)
    human = rng.uniform(-1, 1, shape + (act_dim,)).astype(np.float32)
    batch = {
        "obs": rng.normal(size=shape + (obs_dim,)).astype(np.float32),
        "next_obs": rng.normal(size=shape + (obs_dim,)).astype(np.float32),
        "agent_action": agent,
        "behavior_action": np.where(takeover[..., None] > 0, human, agent),
        "takeover": takeover,
        "intervention_cost": (rng.random(shape) * takeover).astype(np.float32),
        "terminated": (rng.random(shape) < 0.01).astype(np.float32),
        "truncated": np.zeros(shape, np.float32),
        "reward": rng.normal(size=shape).astype(np.float32),
        "env_cost": (rng.random(shape) < 0.05).astype(np.float32),
        "takeover_start": (takeover * (rng.random(shape) < 0.2)).astype(np.float32),
    }
    return {k: jnp.asarray(v) for k, v in batch.items()}


def separate_losses_step(state, batch):
    """HACO update that differentiates the four separate pure losses (each critic call scores
    its own actions, so the state projection of ``s`` is computed per loss): the unfused
    reference for :func:`haco_jax.learners.haco.haco_objective`."""
    from haco_jax import losses
    from haco_jax.train_state import apply_all_gradients, networks, trainable

    config = state.config
    actor, critic, _ = networks(config, state.act_dim)
    rng, k_next, k_now = jax.random.split(state.rng, 3)
    shape = (batch["obs"].shape[0], state.act_dim)
    noise_next, noise_now = jax.random.normal(k_next, shape), jax.random.normal(k_now, shape)
    alpha = jnp.exp(state.temperature.params["params"]["log_alpha"])
    na, nl = losses.policy_action(actor, state.actor.params, batch["next_obs"], noise_next)
    na, nl = losses.sg(na), losses.sg(nl)

    def total(p):
        lq, _ = losses.proxy_q_loss(
            p["proxy_q"], state.proxy_q.target_params, critic, batch, na, nl, alpha, config.gamma, config.cql_weight
        )
        lc, _ = losses.intervention_q_loss(
            p["int_q"], state.int_q.target_params, critic, batch, na, config.gamma, "min"
        )
        lp, m = losses.policy_loss(
            p["actor"], p["proxy_q"], p["int_q"], actor, critic, batch["obs"], noise_now, alpha, "min"
        )
        la, _ = losses.temperature_loss(
            p["temperature"], m["policy/log_prob"], config.resolved_target_entropy(state.act_dim)
        )
        return lq + lc + lp + la, m

    (_, metrics), g = jax.value_and_grad(total, has_aux=True)(
        trainable(state, ("actor", "proxy_q", "int_q", "temperature"))
    )
    return apply_all_gradients(state, g, config.tau, rng=rng), metrics


_separate_jit = jax.jit(separate_losses_step)


class Runner:
    """One measured configuration: a state and a ``step(state) -> (state, metrics)`` call.
    ``group`` and ``dtype`` name the learner and its product dtype when it is measured in both
    (for ``ratio_to_own_f32``)."""

    def __init__(self, name, mode, updates_per_call, state, step, group=None, dtype=None):
        self.name, self.mode, self.updates_per_call = name, mode, updates_per_call
        self.group, self.dtype = group, dtype
        self.state, self.step = state, step
        t0 = time.perf_counter()
        self.state, metrics = step(self.state)
        jax.block_until_ready(metrics)
        self.compile_s = time.perf_counter() - t0
        self.samples: list[float] = []

    def measure(self, seconds: float) -> float:
        calls, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds or calls < 2:
            self.state, metrics = self.step(self.state)
            calls += 1
        jax.block_until_ready(metrics)
        rate = calls * self.updates_per_call / (time.perf_counter() - t0)
        self.samples.append(rate)
        return rate


def haco_runners(batch_size, obs_dim, act_dim, k, one, many):
    for dtype in ("bfloat16", "float32"):
        cfg = HACOConfig(batch_size=batch_size, matmul_dtype=dtype)
        state = haco_learner.create(cfg, obs_dim, act_dim, seed=0)
        yield Runner(f"HACO {dtype}", "update", 1, state, lambda s, b=one: haco_learner.update(s, b), "HACO", dtype)
        yield Runner(f"HACO {dtype}", f"update_many(K={k})", k, state, lambda s, b=many: haco_learner.update_many(s, b),
                     "HACO", dtype)  # fmt: skip
    cfg = HACOConfig(batch_size=batch_size, matmul_dtype="float32")
    state = haco_learner.create(cfg, obs_dim, act_dim, seed=0)
    yield Runner(
        "HACO-unfused float32", "update", 1, state, lambda s, b=one: _separate_jit(s, haco_learner.select_batch(b, 0))
    )


def sac_runners(batch_size, obs_dim, act_dim, k, one, many):
    """SAC(-RS) rows, float32 (the reference of every ratio) and bfloat16."""
    for dtype in ("float32", "bfloat16"):
        cfg = SACConfig(batch_size=batch_size, matmul_dtype=dtype)
        state = sac.create(cfg, obs_dim, act_dim, seed=0)
        yield Runner(f"SAC {dtype}", "update", 1, state, lambda s, b=one: sac.update(s, b), "SAC", dtype)
        yield Runner(f"SAC {dtype}", f"update_many(K={k})", k, state, lambda s, b=many: sac.update_many(s, b), "SAC",
                     dtype)  # fmt: skip


def random_demos(rng, rows, obs_dim, act_dim):
    """GAIL's device demonstrations: random expert pairs."""
    demos = {"obs": rng.normal(size=(rows, obs_dim)).astype(np.float32),
             "action": rng.uniform(-1, 1, (rows, act_dim)).astype(np.float32),
             "terminated": (rng.random(rows) < 0.01).astype(np.float32)}  # fmt: skip
    return gail.device_demos(demos, obs_dim, act_dim)


#: ``--only`` name -> (row label, learner module, config class): the learners measured in both dtypes.
LEARNER_ROWS = {
    "cql": ("CQL", cql, CQLConfig),
    "pvp": ("PVP", pvp, PVPConfig),
    "sac-lag": ("SAC-Lag", sac_lag, SACLagConfig),
    "iwr": ("IWR", hil, ILConfig),
    "gail": ("GAIL", gail, GAILConfig),
}


def learner_runners(name, batch_size, obs_dim, act_dim, k, one, many, rng):
    """Rows of one of :data:`LEARNER_ROWS`: bf16 and f32 products, ``update`` and ``update_many``."""
    label, module, config_class = LEARNER_ROWS[name]
    extra = (random_demos(rng, 4096, obs_dim, act_dim),) if module is gail else ()
    for dtype in ("bfloat16", "float32"):
        cfg = config_class(batch_size=batch_size, matmul_dtype=dtype)
        state = module.create(cfg, obs_dim, act_dim, seed=0)
        yield Runner(f"{label} {dtype}", "update", 1, state, lambda s, b=one, m=module: m.update(s, b, *extra), label,
                     dtype)  # fmt: skip
        yield Runner(f"{label} {dtype}", f"update_many(K={k})", k, state,
                     lambda s, b=many, m=module: m.update_many(s, b, *extra), label, dtype)  # fmt: skip


def sbx_runners(batch_size, obs_dim, act_dim, k, rng):
    """sbx SAC at the same sizes, or nothing when sbx is not installed."""
    try:
        import gymnasium as gym
        from sbx import SAC
        from sbx.common.type_aliases import ReplayBufferSamplesNp
    except ImportError:
        return
    env = gym.make("Pendulum-v1")
    env.observation_space = gym.spaces.Box(-1.0, 1.0, (obs_dim,), np.float32)
    env.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    model = SAC(
        "MlpPolicy",
        env,
        batch_size=batch_size,
        learning_rate=1e-4,
        policy_kwargs={"net_arch": [256, 256]},
        seed=0,
        verbose=0,
    )
    for steps, mode in ((1, "update"), (k, f"update_many(K={k})")):
        rows = steps * batch_size
        data = ReplayBufferSamplesNp(
            rng.normal(size=(rows, obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (rows, act_dim)).astype(np.float32),
            rng.normal(size=(rows, obs_dim)).astype(np.float32),
            (rng.random(rows) < 0.01).astype(np.float32),
            rng.normal(size=rows).astype(np.float32),
            np.full(rows, model.gamma, np.float32),
        )

        def step(states, data=data, steps=steps):
            qf, actor, ent, key, info = model._train(model.tau, model.target_entropy, steps, data, 1, 0, *states)
            return (qf, actor, ent, key), info

        states = (model.policy.qf_state, model.policy.actor_state, model.ent_coef_state, model.key)
        yield Runner("sbx SAC float32", mode, steps, states, step)
