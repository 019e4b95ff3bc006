"""The baselines on HACO's fast path (bf16 products with f32 accumulation): CQL's update in
bfloat16 against float32 (every loss within 3% on random parameters and batches), its default
``matmul_dtype`` ("auto": bf16 where the CPU has fast bf16), and the compiled program's large
products, forward and backward, all bf16 with f32 accumulation."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from haco_jax.config import CQLConfig, detect_matmul_dtype
from haco_jax.learners import cql
from tests.conftest import make_batch

OBS, ACT = 40, 2


def large_products(hlo: str, min_macs: int) -> list[tuple[str, str, str]]:
    """``(lhs dtype, rhs dtype, output dtype)`` of every ``dot`` in an optimized HLO text with more
    than ``min_macs`` multiply-adds."""
    shape_of = dict(re.findall(r"%([\w.\-]+) = (\w+\[[\d,]*\])", hlo))
    dots = re.findall(r"= (\w+)\[([\d,]*)\]\{[^}]*\} dot\(%([\w.\-]+), %([\w.\-]+)\)", hlo)
    out = []
    for out_type, out_dims, lhs, rhs in dots:
        lhs_type, lhs_dims = re.match(r"(\w+)\[([\d,]*)\]", shape_of[lhs]).groups()
        macs = np.prod([int(d) for d in out_dims.split(",") if d]) * max(int(d) for d in lhs_dims.split(","))
        if macs > min_macs:
            out.append((lhs_type, shape_of[rhs].split("[")[0], out_type))
    return out


def test_cql_defaults_to_the_detected_product_dtype():
    assert CQLConfig().matmul_dtype == detect_matmul_dtype()
    assert CQLConfig(matmul_dtype="float32").matmul_dtype == "float32"


@pytest.mark.parametrize("seed", [0, 1])
def test_cql_bf16_update_matches_float32(seed):
    rng = np.random.default_rng(seed)
    batch = {k: jnp.asarray(v) for k, v in make_batch(rng, 128, OBS, ACT).items()}
    metrics, shift = {}, None
    for dtype in ("float32", "bfloat16"):
        cfg = CQLConfig(hidden_sizes=(128, 128), batch_size=128, matmul_dtype=dtype, bc_iterations=0)
        state = cql.create(cfg, OBS, ACT, seed=seed)
        # the same perturbed critic in both dtypes: non-zero biases, so that Q is not ~0 everywhere
        if shift is None:
            shift = jax.tree_util.tree_map(lambda x: 0.05 * jnp.asarray(rng.normal(size=x.shape), jnp.float32),
                                           state.q.params)  # fmt: skip
        params = jax.tree_util.tree_map(jnp.add, state.q.params, shift)
        state = state.replace(q=state.q.replace(params=params, target_params=params))
        _, metrics[dtype] = cql.update(state, batch)
    for key in ("cql/td_loss", "cql/conservative", "cql/q_data", "cql/soft_max", "policy/loss"):
        f32, bf16 = float(metrics["float32"][key]), float(metrics["bfloat16"][key])
        assert abs(bf16 - f32) <= 0.03 * abs(f32) + 1e-3, (key, f32, bf16)


@pytest.mark.skipif(detect_matmul_dtype() != "bfloat16", reason="bf16 kernels are chosen only where the CPU has them")
def test_every_large_product_of_the_cql_update_is_bf16():
    cfg = CQLConfig(batch_size=256, matmul_dtype="bfloat16")
    state = cql.create(cfg, 260, ACT, seed=0)
    batch = {k: jnp.asarray(v) for k, v in make_batch(np.random.default_rng(0), 256, 260, ACT).items()
             if k in cql.BATCH_KEYS}  # fmt: skip
    hlo = jax.jit(cql._update_step).lower(state, batch).compile().as_text()
    large = large_products(hlo, 2**18)
    assert len(large) >= 12, large  # actor, twin critic and its target, forward and backward
    assert all(t == ("bf16", "bf16", "f32") for t in large), large


def test_sac_lag_and_imitation_default_to_the_detected_product_dtype():
    from haco_jax.config import ExperimentConfig, ILConfig, SACConfig, SACLagConfig

    assert SACLagConfig().matmul_dtype == ILConfig().matmul_dtype == detect_matmul_dtype()
    for method in ("hg-dagger", "iwr", "sac-lag"):
        assert ExperimentConfig.for_method(method).learner.matmul_dtype == detect_matmul_dtype()
    assert SACConfig().matmul_dtype == "float32"  # SAC-RS stays the f32 reference


def _same_metrics(module, config_class, keys, rng, **fields):
    """One update of ``module`` from the same state and batch in float32 and bfloat16 products:
    every metric of ``keys`` within 3% (+1e-3)."""
    batch = {k: jnp.asarray(v) for k, v in make_batch(rng, 128, OBS, ACT).items()}
    metrics = {}
    for dtype in ("float32", "bfloat16"):
        state = module.create(config_class(hidden_sizes=(128, 128), batch_size=128, matmul_dtype=dtype, **fields),
                              OBS, ACT, seed=0)  # fmt: skip
        _, metrics[dtype] = module.update(state, batch)
    for key in keys:
        f32, bf16 = float(metrics["float32"][key]), float(metrics["bfloat16"][key])
        assert abs(bf16 - f32) <= 0.03 * abs(f32) + 1e-3, (key, f32, bf16)


def test_sac_lag_bf16_update_matches_float32(rng):
    from haco_jax.config import SACLagConfig
    from haco_jax.learners import sac_lag

    keys = ("sac/q_loss", "sac/q", "cost_q/loss", "cost_q/q", "policy/loss", "policy/log_prob")
    _same_metrics(sac_lag, SACLagConfig, keys, rng)


@pytest.mark.parametrize("takeover_only", [True, False], ids=["hg-dagger", "iwr"])
def test_imitation_bf16_update_matches_float32(rng, takeover_only):
    from haco_jax.config import ILConfig
    from haco_jax.learners import hil

    _same_metrics(hil, ILConfig, ("il/loss", "il/mse"), rng, takeover_only=takeover_only)
